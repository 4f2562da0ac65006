"""`python -m host_sim.results` on a small fake build/: the figures, the commands, the stamp, the missing inputs."""
from __future__ import annotations

import hashlib
import json
import subprocess

from host_sim.results import machine, main

CPUINFO = """processor\t: 0
model name\t: Test CPU 9000 @ 3.00GHz
flags\t\t: fpu sse2 avx2 avx512f avx512vl
processor\t: 1
model name\t: Test CPU 9000 @ 3.00GHz
flags\t\t: fpu sse2 avx2 avx512f avx512vl
"""


def _write(path, doc):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


def _fake_build(root):
    b = root / "build"
    _write(b / "model" / "metrics.json", {"preset": "default", "seed": 3, "train_accuracy": 0.9512,
                                          "val_accuracy": 0.9, "test_accuracy": 0.8766, "epochs": 40,
                                          "seconds": 12.5, "model_config": {"n_prev": 1}})
    (b / "model" / "policy.pt").write_bytes(b"pt-bytes")
    (b / "model" / "policy.onnx").write_bytes(b"onnx-bytes")
    (b / "firmware" / "int8").mkdir(parents=True)
    (b / "firmware" / "int8" / "policy_weights.h").write_text("#define POLICY_N_PREV 1\n")
    _write(b / "parity.json", {"model": "build/model/policy.onnx", "n": 1000, "episodes": 20, "seed": 0, "ok": True,
                               "seconds": 4.0, "dtypes": {"int8": {"ok": True, "tiers": {
                                   "1": {"ok": True, "rows": [{"check": "decide_raw", "n": 1000, "mismatches": 0}]},
                                   "2": {"sets": {"test": {"agreement": 0.987}}},
                                   "3": {"ok": True, "identical_share": 0.95, "success_diff_pts": 1.5},
                                   "4": {"skipped": "no float32 build"}}}}})
    _write(b / "eval" / "eval.json", {
        "n_suite": 30, "seed": 2, "map_files": [], "sample_seed": 0, "tiers": ["open", "traps"],
        "policies_requested": ["c-int8+shield", "torch"], "policies": ["c-int8+shield"],
        "skipped": {"torch": "FileNotFoundError: build/model/policy.pt not found (run `make train`)"},
        "summary": {"c-int8+shield": {
            "open": {"episodes": 15, "success": 1.0}, "traps": {"episodes": 15, "success": 0.8},
            "all": {"episodes": 30, "success": 0.9, "collision": 0.0, "timeout": 0.1, "spinning": 0.0333,
                    "spl": 0.812, "path_length": 640.25, "decisions": 120.0, "us_per_decision": 1.5}}}})
    _write(b / "bench.json", {"n": 10000, "seed": 0, "ok": True, "paths": {
        "c_native_int8": {"ns_median": 250.0, "ns_p99": 300.0, "speedup_vs_torch_single": 80.0}}})
    return b


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *args], check=True,
                   capture_output=True)


def test_results_md_holds_the_figures_commands_and_stamp(tmp_path, capsys):
    b = _fake_build(tmp_path)
    (tmp_path / "cpuinfo").write_text(CPUINFO)
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.txt").write_text("a\n")
    _git(repo, "add", "a.txt")
    _git(repo, "commit", "-q", "-m", "one")
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    out = tmp_path / "docs" / "RESULTS.md"
    assert main(["--build", str(b), "--out", str(out), "--cpuinfo", str(tmp_path / "cpuinfo"), "--repo", str(repo)]) == 0
    text = out.read_text()
    # the stamp
    assert "- machine: Test CPU 9000 @ 3.00GHz, 2 logical CPUs; SIMD: avx2 yes, avx512f yes, avx512bw no, " \
           "avx512vl yes, avx512_vnni no" in text
    assert f"- commit: `{head}` (clean tree)" in text
    assert f"`build/model/policy.pt` `{hashlib.sha256(b'pt-bytes').hexdigest()}`" in text
    assert f"`build/model/policy.onnx` `{hashlib.sha256(b'onnx-bytes').hexdigest()}`" in text
    wh = (b / "firmware" / "int8" / "policy_weights.h").read_bytes()
    assert f"`build/firmware/int8/policy_weights.h` `{hashlib.sha256(wh).hexdigest()}`" in text
    # training, with its command
    assert "| `build/model` | default | 1 | 3 | 95.1% | 90.0% | 87.7% | 40 | 12.5 | `make train` |" in text
    # parity: the command from the report, and the tier figures
    assert "`python -m host_sim.parity --model build/model/policy.onnx --n 1000 --episodes 20 --seed 0` " \
           "(`make test-parity`): OK in 4.0 s." in text
    assert "| int8 | 1 | OK | decide_raw: 0 mismatches of 1000 |" in text
    assert "| int8 | 2 | OK | test: agree 98.7% |" in text
    assert "| int8 | 3 | OK | identical 95.0%; \\|d success\\| pts 1.5 |" in text
    assert "| int8 | 4 | - | skipped: no float32 build |" in text
    # evaluation: the command line rebuilt from eval.json, requested policies included
    assert ("`python -m host_sim.evaluate --n 30 --seed 2 --policies c-int8+shield,torch` (`make eval`; phi toward "
            "the map's goal)") in text
    from host_sim.results import eval_command
    route = {"n_suite": 30, "seed": 2, "policies": ["dwa"], "goal_input": "route"}
    assert eval_command(route) == "python -m host_sim.evaluate --n 30 --seed 2 --policies dwa --goal-input route"
    assert "| c-int8+shield | 30 | 90.0% | 0.0% | 10.0% | 3.3% | 0.812 | 640.2 | 120.0 | 1.5 |" in text
    assert "| c-int8+shield | 100.0% | 80.0% |" in text
    assert "- skipped `torch`: FileNotFoundError" in text
    assert "`python -m host_sim.bench --n 10000 --seed 0` (`make bench`): all checks OK" in text
    assert "| c_native_int8 | 250.0 | 300.0 | 80.00 |\n" in text
    assert "| path | ns median | ns p99 | x torch single |\n|:---|---:|---:|---:|\n" in text  # numbers right-aligned
    # what is missing is said, with the command that makes it
    assert "## Not measured" in text
    assert "- build/target/target.json: Cortex-M under qemu (`make target`)" in text
    assert "- build/bench_sim.json: simulator throughput (`make bench-sim`)" in text
    assert "results: not measured: build/target/target.json" in capsys.readouterr().err
    # same inputs, same bytes; a change in the tree is stamped
    assert main(["--build", str(b), "--out", str(tmp_path / "again.md"), "--cpuinfo", str(tmp_path / "cpuinfo"),
                 "--repo", str(repo)]) == 0
    assert (tmp_path / "again.md").read_text() == text
    (repo / "a.txt").write_text("b\n")
    assert main(["--build", str(b), "--out", str(out), "--cpuinfo", str(tmp_path / "cpuinfo"), "--repo", str(repo)]) == 0
    assert f"- commit: `{head}` with uncommitted changes" in out.read_text()


def test_default_output_target_section_and_no_git(tmp_path):
    b = tmp_path / "build"
    _write(b / "target" / "target.json", {"ok": False, "vectors": {"seed": 4}, "variants": [
        {"variant": "m4f-int8-O2", "kind": "decide", "compare": {"n": 100, "mismatches": 2},
         "instructions": {"decide_mean": 1234.4}}],
        "step_variants": [{"variant": "m4f-int8-O2-step", "kind": "step", "compare": {"n": 50, "mismatches": 0},
                           "instructions": {"step_mean": 1500.0, "step_shielded_mean": 1600.0,
                                            "step_escape_mean": 1700.0}}]})
    _write(b / "target" / "footprint.json", {"m4f-int8-O2": {"flash": 9000, "ram": 12, "stack": 200}})
    assert main(["--build", str(b), "--repo", str(tmp_path), "--cpuinfo", str(tmp_path / "none")]) == 0
    text = (b / "RESULTS.md").read_text()
    assert "`python -m host_sim.target --seed 4` (`make target`): NOT OK" in text
    assert "| m4f-int8-O2 | decide | 100 | 2 | 1234 | - | - | 9000 | 12 | 200 |" in text
    assert "| m4f-int8-O2-step | step | 50 | 0 | 1500 | 1600 | 1700 | - | - | - |" in text
    assert "- commit: unknown (not a git checkout)" in text
    assert f"- machine: unknown ({tmp_path / 'none'} unreadable)" in text
    assert "- model files: none found" in text
    assert "- build/model/metrics.json: training (`make train`)" in text


def test_missing_or_broken_inputs_are_named(tmp_path, capsys):
    assert main(["--build", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "no report found" in err and "empty" in err and "make train" in err
    b = tmp_path / "build"
    (b / "eval").mkdir(parents=True)
    (b / "eval" / "eval.json").write_text("{not json")
    assert main(["--build", str(b)]) == 2
    err = capsys.readouterr().err
    assert f"{b / 'eval' / 'eval.json'}: not JSON" in err and "line 1" in err
    assert not (b / "RESULTS.md").exists()


def test_machine_reads_the_simd_flags(tmp_path):
    (tmp_path / "c").write_text("model name : X\nflags : avx512bw avx512_vnni\n")
    m = machine(tmp_path / "c")
    assert m["cpu"] == "X" and m["simd"] == {"avx2": False, "avx512f": False, "avx512bw": True, "avx512vl": False,
                                            "avx512_vnni": True}
    (tmp_path / "noflags").write_text("model name : Y\n")
    assert machine(tmp_path / "noflags")["simd"] == {}
