"""make test-parity, fast: every tier on a small model built in a tmp dir (see test_binding.build_artifacts).

The commands are the README's: `make test-parity MODEL=... DTYPE=... N=... EPISODES=...` and
`python -m host_sim.parity --explain <fw_dir> --raw <18 ints>`.
"""
from __future__ import annotations

import io
import math
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_binding import art  # noqa: E402,F401  (the session fixture: one build per test process)

from export import emulator as emu  # noqa: E402
from host_sim import parity  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def _run(art, dtype, n=3000, episodes=6, **kw):
    return parity.run_dtype(dtype, art["model"], art["build"], n, episodes, 0, art["calib"], art["calib"],
                            art["test_csv"], kw.get("visited"), None, log=lambda *a: None)


def test_make_test_parity_runs_every_tier_and_writes_the_json(art):
    build = art["root"] / "mk"
    cmd = ["make", "--no-print-directory", "-C", str(REPO), "test-parity", f"MODEL={art['model']}", "DTYPE=all",
           "N=3000", "PARITY_N=3000", "EPISODES=6", f"BUILD={build}", f"DATA={art['calib']}", "SEED=1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    out = r.stdout
    js = json.loads((build / "parity.json").read_text())
    assert (r.returncode == 0) == js["ok"], out + r.stderr
    for dt in ("int8", "int16", "float32"):
        assert f"== parity {dt}" in out
        T = js["dtypes"][dt]["tiers"]
        assert set(T) == {"1", "S", "2", "3", "4"}
        assert T["4"]["ok"] and T["3"]["episodes"] == 6 and T["3"]["mcnemar"]["episodes"] == 6
        assert any(x["check"].startswith("step API") and x["mismatches"] == 0 for x in T["1"]["rows"])
        if dt != "float32":
            assert T["1"]["ok"] and T["1"]["mismatches"] == 0 and T["1"]["n"] >= 2 * 3000
            assert T["S"]["ok"] and T["S"]["n"] == 3000
    # the table prints each tolerance next to its result
    for tol in ("0 (bit-exact)", ">= 99.000%", "p >= 0.001 (false alarm <= 0.001)", "<= 1e-05"):
        assert tol in out
    # every dtype was checked on a build of this model (make builds BUILD/firmware/<dtype>/ from MODEL first)
    import hashlib

    sha = hashlib.sha256(Path(art["model"]).read_bytes()).hexdigest()
    for dt in ("int8", "int16", "float32"):
        fw = Path(js["dtypes"][dt]["fw_dir"])
        assert fw.is_relative_to(build) and json.loads((fw / "policy_model.json").read_text())["onnx_sha256"] == sha


def test_a_build_of_another_model_is_never_used_and_a_fresh_one_is_generated(art, tmp_path):
    """build/firmware/<dtype>/ of another model: parity generates build/parity/fw-<sha12>/<dtype>/ instead."""
    import shutil

    build = tmp_path / "b"
    shutil.copytree(art["int8"], build / "firmware" / "int8")
    other = tmp_path / "other.onnx"
    sys.path.insert(0, str(REPO / "tests"))
    import export_models as em

    em.helper_mlp(other, opset=13, variant="gemm", sizes=(18, 16, 3))
    fw = parity.ensure_build(other, "int8", build, art["calib"], lambda *a: None)
    assert fw.parent.parent == build / "parity" and fw.parent.name.startswith("fw-") and (fw / "libpolicy.so").is_file()
    assert parity.ensure_build(art["model"], "int8", build, art["calib"], lambda *a: None) == build / "firmware" / "int8"


def test_tier1_and_stochastic_are_bit_exact_including_bad_floats(art):
    r = _run(art, "int8", n=4000, episodes=0)
    t1 = r["tiers"]["1"]
    rows = {x["check"]: x for x in t1["rows"]}
    assert rows["float->raw conversion, edge cases (NaN/inf/out of range)"]["sanitized"] > 100
    assert t1["mismatches"] == 0 and t1["first_mismatch"] is None
    s = r["tiers"]["S"]
    assert s["mismatches"] == 0 and s["final_state_c"] == s["final_state_emulator"]
    assert s["max_q16_prob_err_vs_softmax"] <= 2e-4  # policy.h: |p - softmax(logits)| <= 2e-4
    assert np.allclose(s["sampled_freq"], s["mean_prob"], atol=0.03)


def test_tier2_lists_disagreements_with_their_float_margin(art):
    r = _run(art, "int8", n=20000, episodes=0)
    t2 = r["tiers"]["2"]
    for name, x in t2["sets"].items():
        assert 0.0 <= x["prob_max_abs"] <= 1.0 and x["cosine_min"] <= x["cosine_mean"] <= 1.0 + 1e-12
        assert x["agree"] + x["disagreements"] == x["n"]
        for d in x.get("listed", []):
            assert d["float_action"] != d["c_action"] and d["float_margin"] <= x["disagree_margin_max"] + 1e-4
    rnd = t2["sets"]["random"]
    assert rnd["agreement"] > 0.95
    if rnd["disagreements"]:  # disagreements sit on decision boundaries: far smaller margins than typical
        assert rnd["disagree_margin_median"] < rnd["median_margin_all"]


def test_tier3_float32_c_drives_exactly_like_torch_and_writes_visited_states(art, tmp_path):
    v = tmp_path / "visited.csv"
    r = _run(art, "float32", n=2000, episodes=6, visited=v)
    t3 = r["tiers"]["3"]
    assert t3["episodes"] == 6 and t3["identical_share"] >= 5 / 6
    assert abs(sum(t3["c"].values()) - 1.0) < 1e-9 and abs(sum(t3["float"].values()) - 1.0) < 1e-9
    X = np.loadtxt(v, delimiter=",", skiprows=1)
    assert X.shape[1] == 19 and len(X) == t3["on_trajectory_decisions"]
    assert r["float_model"].startswith("torch")


def test_tier3_senses_toward_what_the_model_was_trained_with(art, monkeypatch, tmp_path):
    """The goal input comes from the ONNX metadata (absent: the map's goal); with route, both sides' phi
    point at the route subgoal at every decision, and the figures record it."""
    import onnx

    assert parity.goal_input(art["model"]) == "goal"
    m = onnx.load(str(art["model"]))
    onnx.helper.set_model_props(m, {**{p.key: p.value for p in m.metadata_props}, "goal_input": "route"})
    route_model = tmp_path / "route.onnx"
    onnx.save(m, str(route_model))
    assert parity.goal_input(route_model) == "route"
    sims, targets = [], []
    real_sim, real_observe = parity.BatchSim, parity.observe

    def sim(*a, **kw):
        sims.append(real_sim(*a, **kw))
        return sims[-1]

    def observe(world, poses, goal, *a, **kw):
        targets.append((np.asarray(goal, dtype=float).reshape(-1, 2), sims[-1].route.subgoal(poses[:, :2])))
        return real_observe(world, poses, goal, *a, **kw)

    monkeypatch.setattr(parity, "BatchSim", sim)
    monkeypatch.setattr(parity, "observe", observe)
    monkeypatch.setattr(parity, "goal_input", lambda path: "route")  # the art build's model, read as a route model
    t3 = _run(art, "float32", n=2000, episodes=4)["tiers"]["3"]
    assert t3["goal_input"] == "route" and t3["episodes"] == 4
    assert sims and all(s.route is not None for s in sims) and targets
    assert all(np.array_equal(g, want) for g, want in targets)


def test_tier1_failure_names_vector_layer_expected_actual_and_next_step(art, monkeypatch, capsys):
    """Inject an emulator fault in layer 1: the report must localize it there."""
    real = emu.requantize
    target = {}

    def faulty(layer, acc, rounding, qmin, qmax):
        y = real(layer, acc, rounding, qmin, qmax)
        if layer is target.get("layer"):
            y = np.clip(y + 3, qmin, qmax)
        return y

    from host_sim.binding import Policy

    pol = Policy(art["int8"])
    target["layer"] = pol.qm["layers"][1]
    monkeypatch.setattr(emu, "requantize", faulty)
    raw_sets = {"uniform": np.array([[250] * 17 + [4500], [100] * 17 + [-9000]])}
    res = parity.tier1(pol, raw_sets, {})
    assert not res["ok"] and res["mismatches"] >= 1
    fm = res["first_mismatch"]
    assert fm["index"] == 0 and fm["first_differing_layer"]["stage"] == "q_1"
    parity._print_failures({"tiers": {"1": res, "S": {}, "2": {}, "3": {}, "4": {}}, "fw_dir": str(art["int8"])},
                           print)
    out = capsys.readouterr().out
    for s in ("tier 1 FAILED", "vector 0", "expected", "actual", "first difference at stage q_1",
              "next: python -m host_sim.parity --explain"):
        assert s in out


def test_explain_prints_the_layers(art, capsys):
    assert parity.main(["--explain", str(art["int16"]), "--raw", ",".join(["250"] * 17 + ["4500"])]) == 0
    out = capsys.readouterr().out
    assert "q_in" in out and "C kernels: equal" in out and "acc_2" in out


def test_a_missed_target_is_reported_and_a_wrong_result_fails(art, monkeypatch, tmp_path):
    """Tier 2's agreement is a target: missed -> BELOW TARGET, exit 0. Tier 4 beyond its tolerance is a
    wrong result: exit 1."""
    args = ["--model", str(art["model"]), "--dtype", "int8", "--build", str(art["build"]), "--n", "1000",
            "--episodes", "0", "--data", str(art["calib"]), "--json", str(tmp_path / "p.json")]
    monkeypatch.setattr(parity, "AGREE_RANDOM", {"int8": 1.01, "int16": 1.01, "float32": 1.01})
    rc = parity.main(args)
    js = json.loads((tmp_path / "p.json").read_text())
    assert rc == 0 and js["ok"] and js["dtypes"]["int8"]["tiers"]["2"]["target_met"] is False
    table = io.StringIO()
    parity.print_table(js["dtypes"]["int8"], file=table)
    assert "BELOW TARGET" in table.getvalue() and "NOT OK" not in table.getvalue()
    monkeypatch.setattr(parity, "F32_PROB_TOL", -1.0)
    rc = parity.main(args)
    js = json.loads((tmp_path / "p.json").read_text())
    assert rc == 1 and not js["ok"] and not js["dtypes"]["int8"]["tiers"]["4"]["ok"]


def test_qat_fine_tune_re_exports_a_model_that_passes_tier1(art, tmp_path):
    from export.build import export
    from training import qat

    out = tmp_path / "qat"
    assert qat.main(["--model", str(art["pt"]), "--data", str(art["calib"]), "--out-dir", str(out), "--epochs", "1"]) == 0
    meta = json.loads((out / "qat.json").read_text())
    assert meta["float_teacher_agreement"] > 0.9 and (out / "policy.onnx").is_file()
    export(out / "policy.onnx", "int8", "double", out / "calib.csv", out / "fw" / "int8", weights="nearest")
    r = parity.run_dtype("int8", out / "policy.onnx", tmp_path / "b", 1000, 0, 0, art["calib"], art["calib"],
                         None, None, out / "fw" / "int8", log=lambda *a: None)
    assert r["tiers"]["1"]["mismatches"] == 0 and r["float_model"].startswith("torch")


# --- tier 3: the success statistics ---------------------------------------------------------
def test_mcnemar_p_value_is_the_exact_binomial_test_and_its_false_alarm_rate_is_at_most_alpha():
    """The gate's p-value equals scipy's exact two-sided binomial test at 1/2 on the discordant pairs, and
    the probability that a C exactly as good as the float model fails the gate is <= 0.001 for every
    number of discordant episodes (host_sim/README.md: the false-alarm rate)."""
    from scipy.stats import binomtest

    for m in range(0, 41):
        for k in range(m + 1):
            ref = binomtest(k, m, 0.5).pvalue if m else 1.0
            assert abs(parity.mcnemar_exact(k, m - k) - ref) < 1e-12, (k, m - k)
    rates = [parity.mcnemar_false_alarm(m) for m in range(0, 401)]
    assert max(rates) <= parity.MCNEMAR_ALPHA
    assert max(rates) > parity.MCNEMAR_ALPHA / 2  # the region is not empty: the gate can fire
    for m in (0, 9, 10, 11, 25, 60):  # the rejection region counted outcome by outcome
        brute = sum(math.comb(m, k) for k in range(m + 1) if parity.mcnemar_exact(k, m - k) < parity.MCNEMAR_ALPHA)
        assert parity.mcnemar_false_alarm(m) == brute / 2 ** m
    assert parity.mcnemar_false_alarm(10) == 0.0 and parity.mcnemar_false_alarm(11) == 2 / 2 ** 11


def test_the_paired_score_interval_covers_the_true_difference():
    """Newcombe's paired score interval: Wilson limits equal scipy's, the interval holds the point
    estimate, has width at 0 discordant episodes (the Wald interval's [0, 0] there is what it replaces),
    stays inside [-1, 1], and covers the true difference in >= 93% of simulated paired runs."""
    from scipy.stats import binomtest

    for k, n in ((0, 20), (7, 20), (20, 20), (55, 60), (113, 200)):
        ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
        lo, hi = parity.wilson_interval(k, n)
        assert abs(lo - ci.low) < 1e-9 and abs(hi - ci.high) < 1e-9
    lo, hi = parity.paired_diff_interval(10, 0, 0, 10)
    assert lo < 0 < hi and abs(lo + hi) < 1e-12
    lo, hi = parity.paired_diff_interval(0, 60, 0, 0)
    assert -1.0 <= lo < -0.9 and hi < -0.8
    rng = np.random.default_rng(11)
    for p_both, p_f, p_c, n in ((0.5, 0.05, 0.05, 60), (0.5, 0.10, 0.03, 200), (0.9, 0.02, 0.0, 200), (0.3, 0.15, 0.1, 100)):
        covered = 0
        for _ in range(2000):
            a, b, c, d = rng.multinomial(n, [p_both, p_f, p_c, 1 - p_both - p_f - p_c])
            lo, hi = parity.paired_diff_interval(int(a), int(b), int(c), int(d))
            assert lo <= (c - b) / n <= hi
            covered += lo <= p_c - p_f <= hi
        assert covered / 2000 >= 0.93, (p_both, p_f, p_c, n, covered)


def test_paired_success_counts_the_table_and_the_gate_decides_only_in_fail_mode():
    worse = parity.paired_success(["success"] * 20, ["success"] * 8 + ["collision"] * 12)
    assert (worse["both_success"], worse["float_only_success"], worse["c_only_success"], worse["neither_success"]) == (8, 12, 0, 0)
    assert worse["significant"] and not worse["ok"] and worse["diff_pts"] == -60.0 and worse["ci95_pts"][1] < 0
    assert worse["false_alarm_rate_exact"] == 2 / 2 ** 12
    shown = parity.paired_success(["success"] * 20, ["success"] * 8 + ["collision"] * 12, gate="report")
    assert shown["significant"] and shown["ok"]
    same = parity.paired_success(["success", "timeout"] * 10, ["success", "timeout"] * 10)
    assert same["ok"] and not same["significant"] and same["p_value"] == 1.0
    assert same["ci95_pts"][0] < 0 < same["ci95_pts"][1]
    try:
        parity.set_success_gate(dict(same), "warn")
    except ValueError as e:
        assert "'warn'" in str(e) and "report" in str(e)
    else:
        raise AssertionError("an unknown gate was accepted")


def test_a_significant_success_difference_fails_only_with_the_fail_gate(art, monkeypatch, tmp_path):
    """--success-gate fail: a significant McNemar test is NOT OK, exit 1; report (make demo): the same run
    prints SIGNIFICANT beside the interval and exits 0."""
    monkeypatch.setattr(parity, "mcnemar_exact", lambda b, c: 0.0)  # every run is significant
    base = ["--model", str(art["model"]), "--dtype", "int8", "--build", str(art["build"]), "--n", "500",
            "--episodes", "6", "--data", str(art["calib"]), "--json", str(tmp_path / "p.json")]
    assert parity.main(base) == 1
    js = json.loads((tmp_path / "p.json").read_text())
    mc = js["dtypes"]["int8"]["tiers"]["3"]["mcnemar"]
    assert mc["significant"] and not mc["ok"] and mc["gate"] == "fail" and not js["ok"]
    assert parity.main(base + ["--success-gate", "report"]) == 0
    js = json.loads((tmp_path / "p.json").read_text())
    t3 = js["dtypes"]["int8"]["tiers"]["3"]
    assert t3["mcnemar"]["significant"] and t3["mcnemar"]["ok"] and t3["ok"] and js["success_gate"] == "report"
    table = io.StringIO()
    parity.print_table(js["dtypes"]["int8"], file=table)
    out = table.getvalue()
    line = next(x for x in out.splitlines() if "exact McNemar" in x)
    assert line.rstrip().endswith("SIGNIFICANT") and "95% score interval" in out and "success differs" in out


def test_make_demo_settings_are_the_defaults_of_its_build_directory(tmp_path):
    """make demo writes build/demo/settings.mk; a later make BUILD=build/demo <target> runs on the demo's preset,
    model directory and sizes (not a full-size retraining), an explicit VAR= still wins, other builds keep theirs."""
    mk = lambda *a: subprocess.run(["make", "--no-print-directory", "-C", str(REPO), *a], capture_output=True,  # noqa: E731
                                   text=True, timeout=300)
    demo = tmp_path / "demo"
    w = mk(f"BUILD={tmp_path}", f"{demo}/settings.mk")
    assert w.returncode == 0 and (demo / "settings.mk").is_file(), w.stderr

    def commands(*a):
        r = mk("-n", *a)
        assert r.returncode == 0, r.stderr[-2000:]
        return [x for x in r.stdout.replace("\\\n", " ").splitlines() if "training." in x and "--recipe-stamp" not in x]

    cmds = commands(f"BUILD={demo}", "bench")
    train = next(x for x in cmds if "training.train" in x)
    collect = next(x for x in cmds if "training.collect" in x)
    assert "--preset demo" in train and f"--out-dir {demo}/model" in train and "--n 6000" in collect, cmds
    assert "--preset paper" in next(x for x in commands(f"BUILD={demo}", "train", "PRESET=paper") if "training.train" in x)
    other = next(x for x in commands(f"BUILD={tmp_path / 'other'}", "train") if "training.train" in x)
    assert "--preset default" in other, other


def test_make_demo_reports_the_success_statistic_and_test_parity_gates_on_it(tmp_path):
    """The commands make runs: demo passes --success-gate report to parity, test-parity fail by default."""
    demo = subprocess.run(["make", "-n", "--no-print-directory", "-C", str(REPO), "demo", f"BUILD={tmp_path}"],
                          capture_output=True, text=True, timeout=300)
    cmd = [x for x in demo.stdout.replace("\\\n", " ").splitlines() if "host_sim.parity" in x]
    assert demo.returncode == 0 and cmd and all("--success-gate report" in x for x in cmd), demo.stdout[-3000:]
    tp = subprocess.run(["make", "-n", "--no-print-directory", "-C", str(REPO), "test-parity", f"BUILD={tmp_path}"],
                        capture_output=True, text=True, timeout=300)
    cmd = [x for x in tp.stdout.replace("\\\n", " ").splitlines() if "host_sim.parity" in x]
    assert cmd and all("--success-gate fail" in x for x in cmd), tp.stdout[-3000:]
