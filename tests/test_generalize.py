"""Leave-one-family-out (host_sim.generalize): the folds' mixes, the statistics, the table; evaluate --families."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from export.csources import FIRMWARE_C
from export.dropin import firmware_files
from host_sim.evaluate import main as evaluate_main
import host_sim.generalize as gen
from host_sim.generalize import _fold_args, fold_table, format_table, holdout_mix, main, paired_diff
from training.dagger import DEFAULT_MAP_MIX, parse_map_mix
from world.families import FAMILIES


def test_holdout_mix_drops_only_the_family_and_the_validation_follows():
    for f in FAMILIES:
        m = parse_map_mix(holdout_mix(DEFAULT_MAP_MIX, f))
        assert f not in m and set(m) == set(parse_map_mix(DEFAULT_MAP_MIX)) - {f}
    with pytest.raises(ValueError, match="empty"):
        holdout_mix("maze:1", "maze")

    class A:  # the parsed arguments a fold needs
        map_mix, preset, seed, data, n, policies, train_arg = DEFAULT_MAP_MIX, "demo", 3, "d.csv", 5, "dwa", ["--rounds", "1"]
        goal_input = "goal"
    fold = _fold_args("office", A)
    t = fold["train"]
    assert "office" not in t[t.index("--map-mix") + 1] and "office" not in t[t.index("--eval-families") + 1].split(",")
    assert t[t.index("--eval-families") + 1].split(",") == [f for f in FAMILIES if f != "office"]
    assert t[-2:] == ["--rounds", "1"] and t[t.index("--seed") + 1] == "3"


def test_the_evaluations_goal_input_defaults_to_the_folds_training_one(tmp_path, monkeypatch):
    assert gen.trained_goal_input("default", []) == gen.trained_goal_input("demo", ["--rounds", "1"]) == "route"
    assert gen.trained_goal_input("default", ["--goal-input", "goal"]) == "goal"
    seen = []

    def fold(family, f, out):  # records the fold's goal input; a failed fold stops main before any report
        seen.append(f["goal_input"])
        return {"family": family, "error": "stop", "log": "-"}

    monkeypatch.setattr(gen, "run_fold", fold)
    monkeypatch.setattr(gen, "ProcessPoolExecutor", _InProcess)
    data = tmp_path / "d.csv"
    data.write_text("x\n")
    for extra, want in (([], "route"), (["--train-arg=--goal-input", "--train-arg=goal"], "goal"),
                        (["--goal-input", "goal"], "goal")):
        assert main(["--families", "maze", "--data", str(data), "--out-dir", str(tmp_path / "g")] + extra) == 1
        assert seen[-1] == want
    with pytest.raises(SystemExit):  # training options training.train refuses: refused before any fold
        main(["--families", "maze", "--data", str(data), "--out-dir", str(tmp_path / "g"), "--train-arg=--rounds",
              "--train-arg=many"])
    assert len(seen) == 3


class _InProcess:
    """concurrent.futures.ProcessPoolExecutor's interface, run in this process."""

    def __init__(self, max_workers=None):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def submit(self, fn, *args):
        from concurrent.futures import Future
        f = Future()
        f.set_result(fn(*args))
        return f


def test_paired_difference_and_its_interval():
    a = np.array([1] * 90 + [0] * 10, dtype=bool)
    b = np.array([1] * 60 + [0] * 40, dtype=bool)
    d = paired_diff(a, b)
    assert d["diff"] == pytest.approx(0.3) and d["low"] < 0.3 < d["high"] and d["low"] > 0.15
    same = paired_diff(a, a)
    assert same == {"diff": 0.0, "low": 0.0, "high": 0.0}
    assert paired_diff(a, b) == d  # seeded


def _eval_doc(statuses: dict[str, list[str]], fam: str = "maze") -> dict:
    pols = list(statuses)
    n = len(next(iter(statuses.values())))
    summary = {p: {fam: {"episodes": n, "success": s.count("success") / n, "collision": s.count("collision") / n,
                         "timeout": s.count("timeout") / n, "spinning": 0.1, "spl": 0.5}} for p, s in statuses.items()}
    eps = [{"results": {p: {"status": statuses[p][i]} for p in pols}} for i in range(n)]
    return {"policies": pols, "summary": summary, "episodes": eps}


def test_fold_table_rates_intervals_and_the_paired_gap_to_dwa():
    ev = _eval_doc({"c-int8+shield": ["success"] * 19 + ["timeout"], "dwa": ["success"] * 10 + ["collision"] * 10})
    t = fold_table(ev, "maze")
    r = t["c-int8+shield"]
    assert r["success"] == 0.95 and r["episodes"] == 20
    assert r["success_ci"][0] < 0.95 < r["success_ci"][1] and r["collision_ci"][0] == 0.0
    assert r["vs_dwa"]["diff"] == pytest.approx(0.45) and "vs_dwa" not in t["dwa"]
    md = format_table({"maze": t})
    assert "| maze | c-int8+shield | 20 | 95.0 [" in md and "+45.0 [" in md and md.count("\n") == 3


def test_cli_refuses_bad_arguments_before_any_work(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--families", "forest", "--data", str(tmp_path / "no.csv"), "--out-dir", str(tmp_path / "g")])
    assert e.value.code == 2 and "'forest'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--families", "maze", "--data", str(tmp_path / "no.csv"), "--out-dir", str(tmp_path / "g")])
    assert "no such file" in capsys.readouterr().err and not (tmp_path / "g").exists()


def test_evaluate_on_families_labels_tiers_by_family(tmp_path):
    assert evaluate_main(["--n", "0", "--families", "zigzag,office", "--family-n", "2", "--policies", "expert",
                          "--no-figures", "--out-dir", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "eval.json").read_text())
    assert doc["families"] == ["zigzag", "office"] and doc["family_n"] == 2
    assert [e["label"] for e in doc["episodes"]] == ["zigzag-0", "zigzag-1", "office-0", "office-1"]
    assert doc["summary"]["expert"]["zigzag"]["success"] == 1.0 and doc["summary"]["expert"]["office"]["episodes"] == 2
    with pytest.raises(SystemExit):
        evaluate_main(["--n", "0", "--families", "nope", "--out-dir", str(tmp_path)])


def test_results_section_lists_every_fold_row(tmp_path):
    from host_sim.results import section_generalize
    assert section_generalize(tmp_path)[0] == [] and "eval-generalize" in section_generalize(tmp_path)[1][0]
    ev = _eval_doc({"c-int8+shield": ["success"] * 3 + ["timeout"], "dwa": ["success"] * 2 + ["timeout"] * 2})
    doc = {"families": ["maze"], "n": 4, "seed": 0, "preset": "default", "wall_seconds": 12.0,
           "folds": {"maze": {"table": fold_table(ev, "maze")}}}
    (tmp_path / "generalize").mkdir()
    (tmp_path / "generalize" / "generalize.json").write_text(json.dumps(doc))
    lines, missing = section_generalize(tmp_path)
    assert not missing and any(ln.startswith("| maze | c-int8+shield | 4 | 75.0% [") and "+25.0 [" in ln for ln in lines)
    assert sum(ln.startswith("| maze |") for ln in lines) == 2
    assert not any("goal input route" in ln for ln in lines)
    assert any("12 s wall." in ln for ln in lines) and not any("reused" in ln for ln in lines)
    # folds taken from earlier runs: this run's wall time, and their own training time beside it
    reused = dict(doc, folds={"maze": dict(doc["folds"]["maze"], reused=True, seconds=1500.4),
                              "office": dict(doc["folds"]["maze"], reused=False, seconds=1200.0)})
    (tmp_path / "generalize" / "generalize.json").write_text(json.dumps(reused))
    lines, _ = section_generalize(tmp_path)
    assert any("12 s wall (1 of 2 folds reused from earlier runs; training and export per fold: maze 1500 s, "
               "office 1200 s, 2700 s in all)." in ln for ln in lines)
    (tmp_path / "generalize" / "generalize.json").write_text(json.dumps(doc))
    (tmp_path / "generalize" / "generalize-route.json").write_text(json.dumps(dict(doc, goal_input="route")))
    lines, _ = section_generalize(tmp_path)
    assert sum(ln.startswith("| maze |") for ln in lines) == 4
    assert any(ln.startswith("### Leave-one-family-out, goal input route") for ln in lines)
    assert any("--goal-input route" in ln and "GEN_GOAL_INPUT=route" in ln for ln in lines)
    # another run (route-trained folds) in its own folder: its own table, titled by its training options, read
    # from its folds' training commands when the report predates train_args
    (tmp_path / "generalize-rt").mkdir()
    fold = {"table": fold_table(ev, "maze"), "train": ["--preset", "default", "--no-progress", "--goal-input", "route"]}
    (tmp_path / "generalize-rt" / "generalize-route.json").write_text(
        json.dumps(dict(doc, goal_input="route", folds={"maze": fold})))
    lines, _ = section_generalize(tmp_path)
    assert sum(ln.startswith("| maze |") for ln in lines) == 6
    assert any(ln.startswith("### Leave-one-family-out (generalize-rt): trained with `--goal-input route`, goal input route")
               for ln in lines)
    assert any("--train-arg=--goal-input --train-arg=route" in ln and "trained with `--goal-input route`;" in ln
               and "the same trained folds" not in ln for ln in lines)
    # without the main report: the other runs' tables, and the main one listed as not measured
    for q in (tmp_path / "generalize").iterdir():
        q.unlink()
    lines, missing = section_generalize(tmp_path)
    assert sum(ln.startswith("| maze |") for ln in lines) == 2 and "eval-generalize" in missing[0]


def test_fold_stages_are_reused_apart_train_export_evaluate(tmp_path, monkeypatch):
    """run_fold: the same arguments reuse everything; another goal input or --n only evaluates again;
    a firmware set without its manifest (made before manifests) is exported again, the model kept."""
    calls = []

    def fake_train(argv):
        out = tmp_path / "g" / "holdout-maze" / "model"
        assert argv[argv.index("--out-dir") + 1] == str(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "policy.onnx").write_bytes(b"onnx")
        calls.append("train")
        return 0

    def fake_export(argv):
        fw = tmp_path / "g" / "holdout-maze" / "firmware" / "int8"
        fw.mkdir(parents=True, exist_ok=True)
        (fw / "policy_weights.h").write_text("// h\n")
        (fw / "policy_manifest.sha256").write_text("m\n")
        (fw / "src").mkdir(exist_ok=True)
        for f in firmware_files():  # the set's copy of the firmware sources, as export.dropin writes it
            (fw / "src" / f).write_bytes((FIRMWARE_C / f).read_bytes())
        calls.append("export")
        return 0

    def fake_eval(argv):
        out = argv[argv.index("--out-dir") + 1]
        gi = argv[argv.index("--goal-input") + 1]
        (tmp_path / out).mkdir(parents=True, exist_ok=True)
        (tmp_path / out / "eval.json").write_text(json.dumps({"goal_input": gi, "n": argv[argv.index("--family-n") + 1]}))
        calls.append(f"eval:{gi}")
        return 0

    monkeypatch.setattr(gen, "train_main", fake_train)
    monkeypatch.setattr(gen, "export_main", fake_export)
    monkeypatch.setattr(gen, "evaluate_main", fake_eval)

    class A:
        map_mix, preset, seed, data, n, policies, train_arg = DEFAULT_MAP_MIX, "demo", 0, "d.csv", 5, "dwa", []
        goal_input = "goal"

    out = str(tmp_path / "g")

    def run(**kw):
        a = A()
        for k, v in kw.items():
            setattr(a, k, v)
        calls.clear()
        r = gen.run_fold("maze", _fold_args("maze", a), out)
        assert "error" not in r
        return list(calls), r

    c, r = run()
    assert c == ["train", "export", "eval:goal"] and r["retrained"] and not r["reused"]
    assert r["eval"]["goal_input"] == "goal" and r["eval_dir"].endswith("holdout-maze/eval")
    c, r = run()
    assert c == [] and r["reused"]
    c, r = run(goal_input="route")
    assert c == ["eval:route"] and not r["retrained"] and r["eval_dir"].endswith("holdout-maze/eval-route")
    c, r = run(goal_input="route")
    assert c == [] and r["eval"]["goal_input"] == "route"
    c, r = run(n=7)
    assert c == ["eval:goal"] and r["eval"]["n"] == "7"
    import training.train as tt
    c, _ = run(n=7, train_arg=["--rounds", str(tt.LOOP_PRESETS["demo"].rounds)])  # the preset's value spelled out
    assert c == []
    c, _ = run(train_arg=["--rounds", "1"])  # other training arguments: everything again
    assert c == ["train", "export", "eval:goal"]
    monkeypatch.setitem(tt.LOOP_PRESETS, "demo", replace(tt.LOOP_PRESETS["demo"], ft_epochs=3))
    c, _ = run(train_arg=["--rounds", "1"])  # the same arguments, the preset changed in the code: again
    assert c == ["train", "export", "eval:goal"]
    # a record from before the goal input, and a firmware set from before manifests
    d = tmp_path / "g" / "holdout-maze"
    rec = json.loads((d / "fold.json").read_text())
    del rec["args"]["goal_input"]
    (d / "fold.json").write_text(json.dumps(rec))
    (d / "eval" / "fold-eval.json").unlink()
    (d / "firmware" / "int8" / "policy_manifest.sha256").unlink()
    c, _ = run(train_arg=["--rounds", "1"])
    assert c == ["export", "eval:goal"]
    # a set exported from other firmware sources (a C change since: a new entry) is exported again
    src = d / "firmware" / "int8" / "src" / "policy.c"
    src.write_bytes(src.read_bytes() + b"/* older */\n")
    c, _ = run(train_arg=["--rounds", "1"])
    assert c == ["export", "eval:goal"]
    c, _ = run(train_arg=["--rounds", "1"])
    assert c == []
