"""`make bench` (host_sim/bench.py) and ./policy_bench on tiny N: JSON fields and agreement checks, no timing."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_binding import art  # noqa: E402,F401  (session fixture: a small model + int8/int16/float32 builds)


@pytest.fixture(scope="module")
def bench_build(art, tmp_path_factory):
    """A build folder: firmware/ -> the session's builds, bench/policy_bench_<dtype> compiled here."""
    from export.build import compile_c

    fw = art["build"] / "firmware"
    d = tmp_path_factory.mktemp("benchbuild")
    (d / "firmware").symlink_to(fw)
    (d / "bench").mkdir()
    for dt in ("int8", "int16", "float32"):
        compile_c("cc", fw / dt, d / "bench" / f"policy_bench_{dt}", "bench")
    # the host-only fast kernels (Makefile BENCH_FAST_CFLAGS), checked bit for bit by the bench
    compile_c("cc", fw / "int8", d / "bench" / "policy_bench_int8_fast", "bench",
              extra=["-DPOLICY_FAST_DOT", "-march=native"])
    return d


def test_policy_bench_obs_file_and_checksum(bench_build, tmp_path):
    from host_sim.bench import checksum, make_inputs

    exe = bench_build / "bench" / "policy_bench_int8"
    h = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=True).stdout
    for opt in ("--json", "--obs", "--passes", "--batch", "--expect-checksum", "--f32"):
        assert opt in h
    raw, _ = make_inputs(37, 3)
    f = tmp_path / "obs.i16"
    f.write_bytes(raw.astype("<i2").tobytes())
    j = json.loads(subprocess.run([str(exe), "--json", "--obs", str(f), "--passes", "2", "--batch", "8"],
                                  capture_output=True, text=True, check=True).stdout)
    assert j["n_obs"] == 37 and j["samples"] == 2 * 5 and j["match_reference"] and j["ok"]
    for k in ("ns_per_decision_median", "ns_per_decision_p99", "decisions_per_s", "batch_ns_per_decision_median"):
        assert j[k] > 0
    from export import emulator
    qm = json.loads((bench_build / "firmware" / "int8" / "policy_model.json").read_text())
    assert j["checksum"] == checksum(emulator.forward(qm, raw)[0])
    r = subprocess.run([str(exe), "--json", "--obs", str(f), "--passes", "1", "--expect-checksum",
                        str(j["checksum"] + 1)], capture_output=True, text=True)
    assert r.returncode == 1 and "NOT OK" in r.stderr and json.loads(r.stdout)["ok"] is False
    r = subprocess.run([str(exe), "--passes", "0"], capture_output=True, text=True)
    assert r.returncode == 2


def test_bench_tiny(art, bench_build, tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "host_sim.bench", "--n", "60", "--repeats", "1", "--chunk", "20",
                        "--native-passes", "1", "--build", str(bench_build), "--model",
                        str(art["model"]), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    j = json.loads(out.read_text())
    assert j["ok"] and j["n"] == 60
    for p in ("torch_single", "torch_batch", "ort_single", "ort_batch", "emulator", "c_ctypes_single",
              "c_ctypes_batch", "c_native_int8"):
        assert j["paths"][p]["ns_median"] > 0 and "speedup_vs_torch_single" in j["paths"][p]
    names = [c["check"] for c in j["checks"]]
    assert "c_ctypes_batch int8 == emulator int8" in names and "c_native_int8 checksum == emulator int8" in names
    assert "c_native_int8_fast checksum == emulator int8" in names
    assert all(c["ok"] for c in j["checks"])
    assert j["paths"]["c_native_int8"]["checksum"] == j["checksum_emulator_int8"]
    assert "BENCH " in r.stdout and "NOT OK" not in r.stdout
    assert set(j["acceptance"]) >= {"native_int8_ns", "ctypes_batch_faster_than_ort_batch"}
    # the CPU model, the SIMD path of every C entry, the batched native row, ratios to torch and ort
    from host_sim.bench import cpu_info

    assert j["cpu"] == cpu_info() and j["cpu"]["model"] in r.stdout
    c_paths = [k for k in j["paths"] if k.startswith("c_")]
    assert {"c_native_int8_batch", "c_ctypes_batch_f32"} <= set(c_paths)
    assert all(j["paths"][k]["simd"] in ("scalar", "avx2", "avx512bw", "avx512vnni") for k in c_paths)
    assert j["paths"]["c_native_int8_batch"]["ns_median"] == j["native"]["int8"]["batch_ns_per_decision_median"]
    for k, p in j["paths"].items():
        assert p["speedup_vs_torch_batch"] == pytest.approx(j["paths"]["torch_batch"]["ns_median"] / p["ns_median"])
    assert {g["path"] for g in j["goals"]} >= {"c_native_int8_batch", "c_native_int8", "c_native_float32_batch"}
    # the goal figures of the interleaved rounds (default 7): each a median with its range, from 7 figures a path
    rounds = j["rounds"]["ns_median"]
    for g in j["goals"]:
        if g["path"] in ("c_native_int8_batch", "c_native_int8", "c_native_float32_batch", "c_ctypes_batch"):
            assert g["source"] == "interleaved rounds" and g["rounds"] == 7 and g["lo"] <= g["value"] <= g["hi"]
            assert len(rounds[g["path"]]) == 7 and len(rounds["ort_batch"]) == 7
    assert any(c["check"].startswith("interleaved rounds") and c["ok"] for c in j["checks"])
    assert "median of 7 interleaved rounds" in r.stdout
    assert "goal " in r.stdout and "native int8 batched vs onnxruntime batched" in r.stdout


@pytest.mark.parametrize("path", ["scalar", "avx2"])
def test_bench_forced_simd_path(art, bench_build, tmp_path, path):
    """POLICY_SIMD=<path> reaches every C entry of the run (ctypes libraries and the natives), the table
    says so, and the results still equal the emulator's; a path the CPU lacks is skipped with the reason."""
    import os

    from test_kernels_fast import cpu_has

    if not cpu_has(path):
        pytest.skip(f"SIMD path {path}: this CPU lacks it")
    out = tmp_path / "bench.json"
    env = dict(os.environ, POLICY_SIMD=path)
    r = subprocess.run([sys.executable, "-m", "host_sim.bench", "--n", "40", "--repeats", "1", "--chunk", "20",
                        "--native-passes", "1", "--build", str(bench_build), "--model", str(art["model"]),
                        "--out", str(out)], capture_output=True, text=True, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    j = json.loads(out.read_text())
    assert j["ok"] and j["simd_request"] == path
    assert {j["paths"][k]["simd"] for k in j["paths"] if k.startswith("c_")} == {path}
    assert f"simd={path}" in r.stdout.splitlines()[-1]


def test_bench_rejects_an_unknown_simd_path(art, bench_build, tmp_path):
    r = subprocess.run([sys.executable, "-m", "host_sim.bench", "--n", "10", "--simd", "avx9",
                        "--build", str(bench_build), "--model", str(art["model"]), "--out", str(tmp_path / "b.json")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode != 0 and "'avx9'" in r.stderr and not (tmp_path / "b.json").exists()
    exe = bench_build / "bench" / "policy_bench_int8"
    for args, env in ((["--simd", "avx9"], {}), ([], {"POLICY_SIMD": "avx9"})):
        import os

        r = subprocess.run([str(exe), "--passes", "1", "--n", "8", *args], capture_output=True, text=True,
                           env=dict(os.environ, **env))
        assert r.returncode == 2 and "avx9" in r.stderr, (args, env, r.stderr)
    r = subprocess.run([str(exe), "--passes", "1", "--n", "8", "--simd", "scalar", "--json"], capture_output=True,
                       text=True, check=True)
    assert json.loads(r.stdout)["simd_path"] == "scalar"


def test_goal_figures_are_per_round_ratios():
    """The goals take each round's ratio (two figures measured side by side), then the median: not the
    ratio of two medians taken at different minutes."""
    from host_sim.bench import round_summary, round_values

    rounds = {"ort_batch": [100.0, 400.0, 300.0], "c": [50.0, 100.0, 300.0]}
    assert round_values(rounds, "c", "x faster") == [2.0, 4.0, 1.0]
    assert round_values(rounds, "c", "x slower") == [0.5, 0.25, 1.0]
    assert round_values(rounds, "c", "ns") == [50.0, 100.0, 300.0]
    s = round_summary(round_values(rounds, "c", "x faster"))
    assert s == {"median": 2.0, "lo": 1.0, "hi": 4.0, "rounds": 3}  # the ratio of the medians would be 3.0
    with pytest.raises(ValueError, match="rounds of c"):
        round_values({"ort_batch": [1.0], "c": [1.0, 2.0]}, "c", "x faster")


def test_bench_agreement_helpers():
    from host_sim.bench import checksum, float_agreement

    assert checksum(np.array([0, 1, 2])) == 0 + 2 + 6
    logits = np.array([[1.0, 0.0, 0.0], [0.5, 0.50001, 0.0], [0.0, 2.0, 1.0]], dtype=np.float32)
    a = float_agreement(logits, np.array([0, 0, 1]))  # row 1 differs but is a near tie
    assert a["n_diff"] == 1 and a["n_unexplained"] == 0
    b = float_agreement(logits, np.array([0, 1, 2]))  # row 2 is not a tie
    assert b["n_unexplained"] == 1 and b["first_unexplained"] == 2


@pytest.fixture(scope="module")
def memory_build(tmp_path_factory):
    """A short-memory (n_prev=1, 21 inputs) model: policy.onnx + policy.pt beside it, firmware/<dtype>/ for
    every dtype and bench/policy_bench_int8 compiled against the int8 build."""
    import export_models as em

    from export.build import compile_c, export
    from training.model import save_checkpoint

    d = tmp_path_factory.mktemp("benchmem")
    (d / "model").mkdir()
    onnx_path, net = em.memory_mlp(d / "model" / "policy.onnx", 1, seed=1)
    save_checkpoint(d / "model" / "policy.pt", net)
    calib = em.write_calib_csv(d / "calib.csv", n=600)
    for dt in ("int8", "int16", "float32"):
        export(onnx_path, dt, "double", calib, d / "build" / "firmware" / dt, eval_tool=False)
    (d / "build" / "bench").mkdir()
    compile_c("cc", d / "build" / "firmware" / "int8", d / "build" / "bench" / "policy_bench_int8", "bench")
    return {"model": Path(onnx_path), "build": d / "build", "root": d}


def test_make_inputs_memory_columns():
    from host_sim.bench import make_inputs

    raw0, obs0 = make_inputs(500, 3)
    raw, obs = make_inputs(500, 3, n_prev=2)
    assert raw.shape == (500, 24) and obs.shape == (500, 24) and raw.dtype == np.int16
    assert np.array_equal(raw[:, :18], raw0) and np.array_equal(obs[:, :18], obs0)  # sensors drawn first
    blocks = raw[:, 18:].reshape(500, 2, 3)
    assert set(np.unique(blocks)) == {0, 1} and blocks.sum(axis=2).max() == 1
    per_block = blocks.sum(axis=2)  # 0 = no previous action, else one of the three actions
    assert 0 < (per_block == 0).mean() < 0.5 and all(blocks[:, :, a].sum() > 50 for a in range(3))
    assert np.array_equal(obs[:, 18:], raw[:, 18:].astype(np.float32))
    with pytest.raises(ValueError, match="n_prev 5"):
        make_inputs(3, 0, n_prev=5)


def test_bench_memory_model(memory_build, tmp_path):
    from export import emulator
    from host_sim.bench import checksum, make_inputs

    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "host_sim.bench", "--n", "200", "--seed", "4", "--repeats", "1",
                        "--chunk", "50", "--batch-chunk", "64", "--native-passes", "1",
                        "--build", str(memory_build["build"]), "--model", str(memory_build["model"]),
                        "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    j = json.loads(out.read_text())
    assert j["ok"] and (j["n"], j["n_prev"], j["n_inputs"]) == (200, 1, 21)
    assert "n_prev=1" in r.stdout and "NOT OK" not in r.stdout
    for p in ("torch_single", "torch_batch", "ort_single", "ort_batch", "emulator", "c_ctypes_single",
              "c_ctypes_batch", "c_native_int8"):
        assert j["paths"][p]["ns_median"] > 0
    names = {c["check"] for c in j["checks"]}
    assert {"c_ctypes_single int8 == emulator int8", "c_ctypes_batch int8 == emulator int8",
            "c_native_int8 checksum == emulator int8", "c_ctypes int16 == emulator int16",
            "torch_single == torch_batch", "ort_single == ort_batch"} <= names
    assert all(c["ok"] for c in j["checks"])
    assert j["float_agreement"]["torch vs ort"]["n_unexplained"] == 0
    assert j["float_agreement"]["c float32 vs ort"]["n_unexplained"] == 0
    # the rows the C read are the full-width ones, and the memory columns change decisions
    raw, _ = make_inputs(200, 4, n_prev=1)
    assert Path(j["inputs_file"]).read_bytes() == raw.astype("<i2").tobytes()
    qm = json.loads((memory_build["build"] / "firmware" / "int8" / "policy_model.json").read_text())
    acts = emulator.forward(qm, raw)[0]
    assert j["checksum_emulator_int8"] == checksum(acts) == j["paths"]["c_native_int8"]["checksum"]
    no_mem = raw.copy()
    no_mem[:, 18:] = 0
    assert not np.array_equal(emulator.forward(qm, no_mem)[0], acts)


def test_bench_rejects_a_model_of_another_width(art, memory_build, tmp_path):
    """The memoryless builds of `art` with the 21-input model: exit before timing, naming both widths."""
    import shutil

    model = tmp_path / "policy.onnx"
    shutil.copy(memory_build["model"], model)
    shutil.copy(memory_build["model"].with_suffix(".pt"), tmp_path / "policy.pt")
    r = subprocess.run([sys.executable, "-m", "host_sim.bench", "--n", "10", "--build", str(art["build"]),
                        "--model", str(model), "--out", str(tmp_path / "b.json")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode != 0 and not (tmp_path / "b.json").exists()
    assert "POLICY_N_INPUTS = 18" in r.stderr and "input width = 21" in r.stderr
