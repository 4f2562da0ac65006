"""Algorithm 1 on small synthetic data: determinism, summed loss, learning, the CLI and its outputs."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from training.dataset import Dataset, read_csv, write_csv
from world.fileio import sha256_file
from training.model import load_checkpoint, weights_sha256
from training.synthetic import make_synthetic
from training.train import PRESETS, TrainConfig, TrainError, make_split, train

TINY = TrainConfig(preset="tiny", n_samples=None, train_fraction=0.8, val_fraction=0.0, lr=3e-3,
                   batch_size=16, epochs=4, reshuffle=True, hidden=(16, 8))


def _data(n=600, seed=0):
    X, y = make_synthetic(n, seed=seed)
    return Dataset(X, y)


def test_paper_preset_is_section_5_1():
    p = PRESETS["paper"]
    assert (p.n_samples, p.train_fraction, p.lr, p.batch_size, p.epochs) == (800, 0.8, 8e-4, 10, 1000)
    assert p.hidden == (64, 128, 64, 32, 8) and p.activation == "rrelu" and p.val_fraction == 0.0
    s = make_split(20000, p, seed=0)
    assert (len(s.train), len(s.val), len(s.test)) == (640, 0, 160)
    assert len(set(s.train) | set(s.test)) == 800 and not set(s.train) & set(s.test)
    assert p.subset == "random" and max(s.test) >= 800  # a seeded draw over the whole file, not the first rows


def test_default_preset_is_the_deployable_memory_recipe():
    from world.shield import DEFAULT_SHIELD
    from training.dagger import DEFAULT_MAP_MIX, parse_map_mix
    from training.train import LOOP_PRESETS, build_parser, config_from_args
    from world.families import FAMILIES

    d, demo = LOOP_PRESETS["default"], LOOP_PRESETS["demo"]
    assert d.n_prev == 1 and d.rounds >= 1 and d.map_mix == DEFAULT_MAP_MIX and d.near_starts > 0
    assert set(FAMILIES) < set(parse_map_mix(d.map_mix)) and d.eval_families == "mix"
    assert d.shield and d.teacher.memory and d.hidden == (64, 128, 64, 32, 8)
    assert demo.n_prev == 1 and demo.rounds < d.rounds and demo.maps < d.maps and demo.dagger_maps < d.dagger_maps
    # the shipped recipe: the route input and the shield's veto taught to the network; the demo: the route input
    assert (d.goal_input, d.shield_rollouts, d.veto_weight > 0, d.veto_synth > 0) == ("route", True, True, True)
    assert (demo.goal_input, demo.shield_rollouts, demo.veto_weight, demo.veto_synth) == ("route", False, 0.0, 0.0)
    ap = build_parser()
    assert config_from_args(ap.parse_args([])) == d  # python -m training.train = the default preset
    c = config_from_args(ap.parse_args(["--preset", "demo", "--rounds", "3", "--no-shield", "--hidden", "8"]))
    assert (c.rounds, c.shield, c.hidden, c.maps) == (3, False, (8,), demo.maps)
    with pytest.raises(TrainError, match="--n-prev"):
        config_from_args(ap.parse_args(["--preset", "paper", "--n-prev", "1"]))
    with pytest.raises(TrainError, match="n_prev=7"):
        config_from_args(ap.parse_args(["--n-prev", "7"]))
    assert DEFAULT_SHIELD["margin_px"] == 4


def test_split_is_seeded_and_disjoint():
    cfg = PRESETS["bc"]
    a, b, c = make_split(1000, cfg, 1), make_split(1000, cfg, 1), make_split(1000, cfg, 2)
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("train", "val", "test"))
    assert not np.array_equal(a.test, c.test)
    assert (len(a.train), len(a.val), len(a.test)) == (720, 80, 200)
    assert len(set(a.train) | set(a.val) | set(a.test)) == 1000
    with pytest.raises(TrainError, match="800"):
        make_split(500, PRESETS["paper"], 0)


def test_same_seed_same_weights_other_seed_other_weights():
    d = _data()
    r1 = train(TINY, d, seed=5, progress=False)
    r2 = train(TINY, d, seed=5, progress=False)
    r3 = train(TINY, d, seed=6, progress=False)
    for (k, v1), v2 in zip(r1.model.state_dict().items(), r2.model.state_dict().values()):
        assert v1.numpy().tobytes() == v2.numpy().tobytes(), k
    assert r1.summary["weights_sha256"] == r2.summary["weights_sha256"] != r3.summary["weights_sha256"]
    assert r1.history == r2.history


def test_loss_is_summed_over_the_batch(monkeypatch):
    import torch.nn.functional as F

    seen = []
    real = F.cross_entropy

    def spy(*a, **k):
        seen.append(k.get("reduction"))
        return real(*a, **k)

    monkeypatch.setattr("training.train.F.cross_entropy", spy)
    cfg = replace(TINY, epochs=1)
    r = train(cfg, _data(200), seed=0, progress=False)
    n_batches = r.summary["n_train"] // cfg.batch_size
    assert seen.count("sum") == n_batches  # one summed loss per batch (Algorithm 1 step 6)


def test_learns_well_above_chance():
    d = _data(1500, seed=1)
    cfg = replace(TINY, epochs=25, hidden=(32, 16), lr=4e-3, batch_size=32)
    r = train(cfg, d, seed=0, progress=False)
    chance = np.bincount(d.y).max() / len(d.y)  # majority class share
    assert r.summary["test_accuracy"] > chance + 0.15, (r.summary["test_accuracy"], chance)
    assert r.summary["train_accuracy"] > chance + 0.15
    assert len(r.history["test_accuracy"]) == 25  # accuracy on both sets after every epoch


def test_early_stopping_restores_best_val_epoch():
    cfg = replace(TINY, val_fraction=0.2, patience=2, epochs=30, lr=0.05)
    r = train(cfg, _data(400), seed=0, progress=False)
    s = r.summary
    assert s["n_val"] > 0 and 1 <= s["selected_epoch"] <= s["epochs"]
    assert s["val_accuracy"] == pytest.approx(max(r.history["val_accuracy"]))


def test_cli_writes_outputs(tmp_path):
    X, y = make_synthetic(300, seed=2)
    data = write_csv(tmp_path / "syn.csv", X, y)
    out = tmp_path / "model"
    cmd = [sys.executable, "-m", "training.train", "--preset", "bc", "--data", str(data), "--seed", "3",
           "--out-dir", str(out), "--epochs", "2", "--hidden", "8,8", "--no-progress", "--visited-maps", "1",
           "--visited-starts", "2"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "test" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    for k in ("train_accuracy", "test_accuracy", "epochs", "seconds", "confusion_test", "seed", "data_sha256", "preset"):
        assert k in m, k
    assert m["seed"] == 3 and m["preset"] == "bc" and m["data_sha256"] == sha256_file(data)
    assert sum(map(sum, m["confusion_test"])) == m["n_test"]
    split = json.loads((out / "split.json").read_text())
    test = read_csv(out / "test.csv")
    np.testing.assert_array_equal(test.X, X[split["test"]])
    np.testing.assert_array_equal(test.y, y[split["test"]])
    model, ckpt = load_checkpoint(out / "policy.pt")
    assert ckpt["split"]["test"] == split["test"] and ckpt["model_config"]["hidden"] == [8, 8]
    assert ckpt["train_config"]["epochs"] == 2 and weights_sha256(model) == m["weights_sha256"]
    assert (out / "accuracy.png").stat().st_size > 1000
    # one command: the ONNX (checked on the test rows) and the closed-loop states come with it
    assert m["onnx"]["argmax_agree"] == m["onnx"]["n_rows"] == m["n_test"] and m["onnx"]["n_prev"] == 0
    assert (out / "policy.onnx").is_file() and len(read_csv(out / "visited.csv")) == m["visited"]["rows"] > 0


def test_cli_help_and_bad_input(tmp_path, capsys):
    from training.train import main

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and "--preset" in out and "paper: n_samples=800" in out and "default: n_prev=1" in out
    assert main(["--data", str(tmp_path / "none.csv"), "--no-progress"]) == 2
    assert "none.csv" in capsys.readouterr().err


def _model_dir(path, recipe: dict, mtime_ns: int):
    """A model folder as make train leaves it: the three products + metrics.json recording recipe."""
    from training.train import MODEL_FILES
    path.mkdir(parents=True, exist_ok=True)
    (path / "metrics.json").write_text(json.dumps({"train_config": recipe}))
    for i, name in enumerate(MODEL_FILES):
        (path / name).write_bytes(b"x")
        os.utime(path / name, ns=(mtime_ns + i, mtime_ns + i))


def test_recipe_stamp_is_dated_like_the_model_of_its_recipe_and_new_otherwise(tmp_path):
    """write_recipe_stamp: the model's own recipe -> the stamp is not newer than the model (no retraining);
    the same stamp again -> untouched; a recipe the model was not trained with -> a new stamp (retraining)."""
    from training.train import LOOP_PRESETS, recipe_text, write_recipe_stamp
    cfg = LOOP_PRESETS["demo"]
    old = 1_700_000_000 * 10**9
    _model_dir(tmp_path / "m", cfg.to_dict(), old)
    stamp = tmp_path / "stamp"
    assert write_recipe_stamp(cfg, stamp, tmp_path / "m") == "model"
    assert stamp.read_text() == recipe_text(cfg) + "\n" and stamp.stat().st_mtime_ns == old
    assert write_recipe_stamp(cfg, stamp, tmp_path / "m") == "same" and stamp.stat().st_mtime_ns == old
    other = replace(cfg, rounds=cfg.rounds + 1)
    assert write_recipe_stamp(other, stamp, tmp_path / "m") == "new"
    assert json.loads(stamp.read_text())["rounds"] == cfg.rounds + 1 and stamp.stat().st_mtime_ns > old
    assert write_recipe_stamp(cfg, tmp_path / "s2", tmp_path / "none") == "new"  # no model there


def test_make_train_retrains_when_the_presets_recipe_changes_and_not_otherwise(tmp_path):
    """make's view: a model whose metrics.json records the preset's recipe is up to date (no training
    command runs); a stamp of an older recipe (the code's preset changed since) makes make train run training.
    PY is a wrapper that runs the recipe step for real and reports (instead of running) any training."""
    from training.train import LOOP_PRESETS
    repo = Path(__file__).resolve().parents[1]
    build, data = tmp_path / "b", tmp_path / "rows.csv"
    data.write_text("x\n")
    old = 1_700_000_000 * 10**9
    os.utime(data, ns=(old - 10**9, old - 10**9))
    (build / ".args").mkdir(parents=True)
    args = build / ".args" / "train-demo"
    args.write_text(f"demo 0 {data}")
    os.utime(args, ns=(old - 10**9, old - 10**9))
    _model_dir(build / "model-demo", LOOP_PRESETS["demo"].to_dict(), old)
    py = tmp_path / "py"
    py.write_text(f'#!/bin/bash\nfor a in "$@"; do [ "$a" = --recipe-stamp ] && exec {sys.executable} "$@"; done\n'
                  'echo WOULD-TRAIN "$@"; exit 3\n')
    py.chmod(0o755)
    mk = lambda: subprocess.run(["make", "--no-print-directory", "-C", str(repo), "train", f"BUILD={build}",  # noqa: E731
                                 "PRESET=demo", f"DATA={data}", f"PY={py}"], capture_output=True, text=True, timeout=300)
    for _ in range(2):  # the stamp written, then unchanged
        r = mk()
        assert r.returncode == 0 and "WOULD-TRAIN" not in r.stdout, r.stdout + r.stderr
    stamp = build / ".args" / "recipe-demo"
    older = dict(LOOP_PRESETS["demo"].to_dict(), rounds=LOOP_PRESETS["demo"].rounds + 1)
    stamp.write_text(json.dumps(older, sort_keys=True) + "\n")
    _model_dir(build / "model-demo", older, old)  # the model of that older recipe
    r = mk()
    assert r.returncode != 0 and "WOULD-TRAIN" in r.stdout and "--preset demo" in r.stdout, r.stdout + r.stderr
