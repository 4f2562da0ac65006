"""The memory path of the one trainer: features, the stateful adapter (+ shield), the teacher's closed-loop
rows, the map mix, and `python -m training.train --preset demo` end to end (k = 1, DAgger, ONNX, visited.csv)."""
from __future__ import annotations

from dataclasses import replace

import json

import numpy as np
import onnx
import pytest
import torch

from world.shield import DEFAULT_SHIELD, Shield
from world.sim import rollout_batch
from world.world import RobotConfig
from world.generate import generate_world
from training.dagger import DEFAULT_MAP_MIX
from training.dagger import (DaggerError, TeacherConfig, closed_loop_rows, mixed_worlds, near_starts,
                             noisy_expert_rollouts, parse_map_mix)
from training.model import ModelConfig, ModelError, PolicyNet, TorchPolicy, memory_features


def test_features_one_hot_of_previous_actions():
    obs = np.arange(3 * 18, dtype=np.float64).reshape(3, 18)
    prev = np.array([[0, -1], [2, 1], [-1, -1]])
    f1 = memory_features(obs, prev, 1)
    assert f1.shape == (3, 21) and f1.dtype == np.float32
    np.testing.assert_array_equal(f1[:, :18], obs.astype(np.float32))
    np.testing.assert_array_equal(f1[:, 18:], [[1, 0, 0], [0, 0, 1], [0, 0, 0]])
    f2 = memory_features(obs, prev, 2)
    np.testing.assert_array_equal(f2[:, 18:], [[1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 1, 0], [0] * 6])
    assert memory_features(obs, prev, 0).shape == (3, 18)
    with pytest.raises(ModelError, match=r"\[0, 3\]"):
        memory_features(obs, np.array([[3], [0], [0]]), 1)
    with pytest.raises(ModelError, match="n_prev=2"):
        memory_features(obs, prev[:, :1], 2)


def test_adapter_feeds_back_its_own_actions():
    torch.manual_seed(0)
    net = PolicyNet(ModelConfig(n_prev=2, hidden=(8,)))
    pol = TorchPolicy(net)
    seen = []
    orig = net.forward
    net.forward = lambda x: (seen.append(x.clone()), orig(x))[1]
    w = generate_world(5)
    r = rollout_batch(w, pol, w.start[None, :], RobotConfig(max_steps=6))
    acts = r["actions"][0]
    assert len(seen) == len(acts)
    np.testing.assert_array_equal(seen[0][0, 18:].numpy(), np.zeros(6))  # no history at the start
    for t in range(1, len(acts)):
        assert seen[t][0, 18 + acts[t - 1]] == 1.0  # a_{t-1}
        if t >= 2:
            assert seen[t][0, 21 + acts[t - 2]] == 1.0  # a_{t-2}


def test_adapter_shield_vetoes_ahead_and_remembers_the_executed_action():
    torch.manual_seed(0)
    net = PolicyNet(ModelConfig(n_prev=1, hidden=(4,)))
    with torch.no_grad():  # a net that always says "ahead", preferring left over right
        for m in net.layers:
            if isinstance(m, torch.nn.Linear):
                m.weight.zero_()
                m.bias.zero_()
        net.layers[-1].bias.copy_(torch.tensor([5.0, 1.0, 0.0]))
    obs = np.concatenate([np.full((2, 17), 400.0), np.zeros((2, 1))], axis=1)
    obs[1, 8] = 15.0  # an obstacle 15 px straight ahead of robot 1
    for sh in (Shield(**DEFAULT_SHIELD), DEFAULT_SHIELD):
        pol = TorchPolicy(net, shield=sh)
        pol.reset(2)
        a = pol(np.zeros((2, 3)), obs)
        np.testing.assert_array_equal(a, [0, 1])  # ahead kept where clear, vetoed to the preferred left
        np.testing.assert_array_equal(pol.prev[:, 0], [0, 1])  # the memory holds the executed action
    np.testing.assert_array_equal(TorchPolicy(net)(np.zeros((2, 3)), obs), [0, 0])  # bare: ahead into it
    with pytest.raises(ModelError, match="'greedy'"):
        TorchPolicy(net, mode="greedy")


def test_sampling_adapter_is_seeded():
    torch.manual_seed(0)
    net = PolicyNet(ModelConfig(n_prev=1, hidden=(8,)))
    obs = np.random.default_rng(0).uniform(0, 180, (50, 18))
    a1 = TorchPolicy(net, "sample", seed=3)(np.zeros((50, 3)), obs)
    a2 = TorchPolicy(net, "sample", seed=3)(np.zeros((50, 3)), obs)
    a3 = TorchPolicy(net, "sample", seed=4)(np.zeros((50, 3)), obs)
    np.testing.assert_array_equal(a1, a2)
    assert not np.array_equal(a1, a3)


def test_noisy_expert_rows_keep_the_executed_history(tmp_path):
    from training.onnx_export import export_model

    d = noisy_expert_rollouts([("random", generate_world(6))], np.random.default_rng(0), 0.3, starts_per_map=2,
                              per_episode=40, max_steps=50)
    assert len(d.y) > 0 and d.prev_actions.shape == (len(d.y), 2)
    assert (d.prev_actions >= -1).all() and (d.prev_actions <= 2).all()
    assert ((d.prev_actions[:, 0] == -1) <= (d.prev_actions[:, 1] == -1)).all()  # a_{t-2} exists only after a_{t-1}
    net = PolicyNet(ModelConfig(n_prev=1, hidden=(8,))).eval()
    info = export_model(net, {}, tmp_path / "m.onnx", d.features(1))
    assert info["n_inputs"] == 21 and info["argmax_agree"] == len(d.y)


def test_closed_loop_rows_label_with_the_learners_history():
    from world.expert import Expert

    torch.manual_seed(1)
    net = PolicyNet(ModelConfig(n_prev=1, hidden=(8,)))
    w = generate_world(6)
    teacher = TeacherConfig(band=20.0, stop_band=45.0, safety=3.0, memory=True)
    d = closed_loop_rows([("random", w)], TorchPolicy(net), np.random.default_rng(0), teacher,
                         starts_per_map=2, per_episode=60, max_steps=40)
    assert len(d.y) > 0 and d.X.shape == (len(d.y), 18)
    ex = Expert(w, RobotConfig(), safety=3.0, dead_band=20.0)
    np.testing.assert_array_equal(d.y, ex.label_after(d.poses, d.prev_actions[:, 0], 45.0))
    # the stateless teacher ignores the history
    d0 = closed_loop_rows([("random", w)], TorchPolicy(net), np.random.default_rng(0),
                          TeacherConfig(memory=False), starts_per_map=2, per_episode=60, max_steps=40)
    np.testing.assert_array_equal(d0.y, Expert(w, RobotConfig(), safety=3.0, dead_band=20.0)(d0.poses))


def test_map_mix_parses_weights_and_names_bad_entries():
    assert parse_map_mix("random:2,U:1,U:0.5,traps") == {"random": 2.0, "U": 1.5, "traps": 1.0}
    for bad, word in [("cave:1", "'cave'"), ("U:x", "'x'"), ("U:-1", "-1"), ("U:0", "positive"), ("", "positive"),
                      ("U:nan", "nan")]:
        with pytest.raises(DaggerError, match=word):
            parse_map_mix(bad)


def test_mixed_worlds_follow_the_weights_and_a_kind_does_not_move_the_others():
    a = mixed_worlds(6, 3, {"random": 1.0, "U": 2.0})
    assert [k for k, _ in a] == ["random"] * 2 + ["U"] * 4
    assert all(any(s == "U" for s in w.shapes) for k, w in a if k == "U")
    b = mixed_worlds(9, 3, {"random": 1.0, "U": 2.0})  # more maps: the first ones of each kind stay
    for (k, w), (k2, w2) in zip([x for x in a if x[0] == "U"], [x for x in b if x[0] == "U"]):
        np.testing.assert_array_equal(w.start, w2.start)
    assert not np.array_equal(mixed_worlds(1, 4, {"U": 1.0})[0][1].start, a[2][1].start)  # another seed, another map


def test_near_starts_are_free_reachable_and_around_the_start():
    from world.expert import Expert
    from world.world import clearance, wrap_deg

    w = mixed_worlds(1, 0, {"U": 1.0})[0][1]
    ex = Expert(w)
    p = near_starts(w, ex.field, np.random.default_rng(0), 5, RobotConfig())
    assert p.shape == (5, 3)
    assert (np.abs(p[:, :2] - w.start[None, :2]) <= 40.0).all()
    assert (np.abs(wrap_deg(p[:, 2] - w.start[2])) <= 45.0).all()
    assert (clearance(w, p[:, :2]) > RobotConfig().radius).all() and ex.field.reachable(p[:, :2]).all()
    assert near_starts(w, ex.field, np.random.default_rng(0), 0, RobotConfig()).shape == (0, 3)


TINY_LOOP = ["--maps", "2", "--dagger-maps", "2", "--rounds", "1", "--starts-per-map", "2", "--near-starts", "1",
             "--per-episode", "30", "--epochs", "1", "--ft-epochs", "1", "--eval-maps", "3", "--eval-family-maps", "1", "--hidden", "16,8",
             "--visited-maps", "1", "--visited-starts", "2", "--no-progress"]


@pytest.fixture(scope="module")
def syn_csv(tmp_path_factory):
    from training.dataset import write_csv
    from training.synthetic import make_synthetic

    X, y = make_synthetic(200, seed=3)
    return write_csv(tmp_path_factory.mktemp("mem") / "syn.csv", X, y)


def test_trainer_memory_path_end_to_end_small(tmp_path, syn_csv, capsys):
    from export.build import read_calib
    from export.onnx_reader import load_model
    from training.dataset import read_csv
    from training.model import load_checkpoint
    from training.train import main

    out = tmp_path / "mem"
    args = ["--preset", "demo", "--data", str(syn_csv), "--seed", "0", "--out-dir", str(out)] + TINY_LOOP
    assert main(args) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert [h["iter"] for h in m["history"]] == [0, 1] and m["selected_round"] in (0, 1)
    assert m["history"][1]["rows"] == m["history"][0]["rows"] + m["history"][1]["new_rows"] > m["history"][0]["rows"]
    assert m["train_config"]["map_mix"] == DEFAULT_MAP_MIX and m["n_prev"] == 1
    assert m["shield"] == DEFAULT_SHIELD and {"argmax+shield", "argmax", "sample+shield"} <= set(m["final"])
    assert m["onnx"]["n_inputs"] == 21 and m["onnx"]["argmax_agree"] == m["onnx"]["n_rows"] == m["n_test"]
    assert (out / "iterations.png").stat().st_size > 1000
    net, ckpt = load_checkpoint(out / "policy.pt")
    assert net.n_prev == 1 and ckpt["shield"] == DEFAULT_SHIELD and ckpt["preset"] == "demo"
    meta = {p.key: p.value for p in onnx.load(str(out / "policy.onnx")).metadata_props}
    assert meta["n_prev"] == "1" and json.loads(meta["input_columns"])[18:] == ["prev1_ahead", "prev1_left", "prev1_right"]
    assert load_model(out / "policy.onnx").n_prev == 1  # export/ reads it as a memory model
    test = read_csv(out / "test.csv", n_prev=1)
    assert test.X.shape == (m["n_test"], 21)
    vis = read_calib(str(out / "visited.csv"), n_prev=1)  # what python -m export --calib reads for k = 1
    assert vis.shape == (m["visited"]["rows"], 21) and set(np.unique(vis[:, 18:])) <= {0.0, 1.0}
    # an option of the supervised presets, a bad map mix: clear errors, nothing written
    capsys.readouterr()
    assert main(["--preset", "demo", "--data", str(syn_csv), "--val-fraction", "0.1", "--out-dir", str(tmp_path / "b1")]) == 2
    assert "--val-fraction" in capsys.readouterr().err
    assert main(args[:6] + ["--map-mix", "U:1,cave:2", "--out-dir", str(tmp_path / "bad")]) == 2
    assert "'cave'" in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_trainer_route_goal_input_reaches_the_rollouts_and_the_onnx(tmp_path, monkeypatch):
    """--goal-input route: the config has it, the teacher's rollouts and the DAgger rounds get it, the ONNX
    metadata says so and host_sim.evaluate reads it back as its default; the goal-input default records no
    key (the shipped recipe's bytes stay)."""
    from host_sim.evaluate import model_goal_input
    import training.train as tt
    from training.onnx_export import add_metadata, build_metadata, export_bytes
    from training.model import ModelConfig, build_model

    ap = tt.build_parser()
    cfg = tt.config_from_args(ap.parse_args(["--preset", "demo", "--goal-input", "route", "--maps", "1",
                                             "--starts-per-map", "1", "--near-starts", "0", "--per-episode", "10",
                                             "--epochs", "1", "--hidden", "8"]))
    assert cfg.goal_input == "route" and cfg.to_dict()["goal_input"] == "route"
    # the shipped presets are route models; the goal input goal records no key
    assert tt.LOOP_PRESETS["default"].goal_input == tt.LOOP_PRESETS["demo"].goal_input == "route"
    goal = tt.config_from_args(ap.parse_args(["--preset", "default", "--goal-input", "goal"]))
    assert goal.goal_input == "goal" and "goal_input" not in goal.to_dict()
    with pytest.raises(tt.TrainError, match="goal_input 'map'"):
        replace(tt.LOOP_PRESETS["demo"], goal_input="map")
    seen = {}
    real = tt.dg.noisy_expert_rollouts

    def rollouts(*args, **kw):
        seen["rollouts"] = kw.get("goal_input")
        return real(*args, **kw)

    class Stop(Exception):
        pass

    def rounds(model, data, test, st, *args, **kw):
        seen["rounds"] = st.goal_input
        raise Stop

    monkeypatch.setattr(tt.dg, "noisy_expert_rollouts", rollouts)
    monkeypatch.setattr(tt.dg, "dagger_rounds", rounds)
    with pytest.raises(Stop):
        tt.train_closed_loop(cfg, seed=0, log=lambda m: None)
    assert seen == {"rollouts": "route", "rounds": "route"}
    net = build_model(ModelConfig(n_prev=1, hidden=(8,)), seed=0)
    for train_config, want in (({"goal_input": "route"}, "route"), ({}, "goal")):
        meta = build_metadata(net, {"train_config": train_config})
        assert meta.get("goal_input", "goal") == want
        path = tmp_path / f"{want}.onnx"
        path.write_bytes(add_metadata(export_bytes(net), meta, "test").SerializeToString())
        assert model_goal_input(path) == want
    assert "goal_input" not in build_metadata(net, {"train_config": {}})
    assert model_goal_input(None) == "goal" and model_goal_input(tmp_path / "none.onnx") == "goal"


def test_veto_synth_option_is_checked_recorded_only_when_set_and_reaches_every_finetune(monkeypatch):
    import training.train as tt

    ap = tt.build_parser()
    with pytest.raises(tt.TrainError, match="veto_synth=0.5 needs veto_weight > 0"):
        tt.config_from_args(ap.parse_args(["--preset", "demo", "--veto-weight", "0", "--veto-synth", "0.5"]))
    with pytest.raises(tt.TrainError, match="veto_synth=-1"):
        tt.config_from_args(ap.parse_args(["--preset", "demo", "--veto-weight", "1", "--veto-synth", "-1"]))
    plain = tt.config_from_args(ap.parse_args(["--preset", "demo", "--veto-weight", "0", "--veto-synth", "0"]))
    assert "veto_synth" not in plain.to_dict()  # none records no key
    cfg = tt.config_from_args(ap.parse_args(["--preset", "demo", "--veto-weight", "2", "--veto-synth", "0.5", "--maps", "1",
                                             "--starts-per-map", "1", "--near-starts", "0", "--per-episode", "10",
                                             "--epochs", "1", "--hidden", "8"]))
    assert cfg.to_dict()["veto_synth"] == 0.5
    seen = {}

    class Stop(Exception):
        pass

    def finetune(model, *args, **kw):
        seen["start"] = (kw["veto_weight"], kw["veto_synth"])
        return model

    def rounds(model, data, test, st, *args, **kw):
        seen["rounds"] = (st.veto_weight, st.veto_synth)
        raise Stop

    monkeypatch.setattr(tt.dg, "finetune", finetune)
    monkeypatch.setattr(tt.dg, "dagger_rounds", rounds)
    with pytest.raises(Stop):
        tt.train_closed_loop(cfg, seed=0, log=lambda m: None)
    assert seen == {"start": (2.0, 0.5), "rounds": (2.0, 0.5)}


@pytest.mark.slow  # two trainings, about a minute: .ci/run runs it after make test (tests/test_sensor_layout.py's
# golden weights check the same-seed bytes of the paper and demo presets in make test)
def test_trainer_memory_path_same_seed_same_bytes(tmp_path, syn_csv):
    from training.train import main

    for d in ("a", "b"):
        assert main(["--preset", "demo", "--data", str(syn_csv), "--seed", "2", "--out-dir", str(tmp_path / d)] + TINY_LOOP) == 0
    for f in ("policy.pt", "policy.onnx", "visited.csv", "test.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
