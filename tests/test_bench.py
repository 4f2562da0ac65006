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


def test_bench_agreement_helpers():
    from host_sim.bench import checksum, float_agreement

    assert checksum(np.array([0, 1, 2])) == 0 + 2 + 6
    logits = np.array([[1.0, 0.0, 0.0], [0.5, 0.50001, 0.0], [0.0, 2.0, 1.0]], dtype=np.float32)
    a = float_agreement(logits, np.array([0, 0, 1]))  # row 1 differs but is a near tie
    assert a["n_diff"] == 1 and a["n_unexplained"] == 0
    b = float_agreement(logits, np.array([0, 1, 2]))  # row 2 is not a tie
    assert b["n_unexplained"] == 1 and b["first_unexplained"] == 2
