"""The evaluation metrics (world.metrics) on hand-built cases with known values, MultiSim against BatchSim,
the network policies (torch and C of one model, any n_prev; +shield, ~sample), and tiny end-to-end runs of
`python -m host_sim.evaluate` writing eval.json."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from export.build import export
from host_sim.binding import Policy
from host_sim.evaluate import (DEFAULT_POLICIES, PolicyArgs, MultiSim, build_policy, main, parse_network, run_policy,
                              suite_episodes)
from training.model import build_model, memory_features, save_checkpoint, seeded_net
from training.onnx_export import export_model
from world.metrics import MetricConfig, path_length, shortest_length, shortest_path, smoothness, spins, spl
from world.expert import Expert
from world.maps import map_to_dict, save_map
from world.sensors import observe
from world.shield import DEFAULT_SHIELD
from world.sim import STATUS_NAMES, BatchSim, rollout, rollout_batch
from world.suite import TIERS, make_suite
from world.world import RobotConfig, apply_actions, clearance, make_world
from world.generate import generate_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export_models as em  # noqa: E402


def _drive(start, actions, robot=RobotConfig()):
    p = [np.asarray(start, dtype=np.float64)]
    for a in actions:
        p.append(apply_actions(p[-1][None, :], np.array([a]), robot)[0])
    return np.stack(p)


def test_path_length_and_smoothness_of_a_known_sequence():
    # ahead, ahead, left, left, ahead, right, ahead: 4 x 10 px, 3 x 10 deg
    p = _drive((100, 100, 0.0), [0, 0, 1, 1, 0, 2, 0])
    assert path_length(p) == pytest.approx(40.0)
    assert smoothness(p) == pytest.approx(30.0)
    # across the +-180 seam the change is 10 deg, not 350
    q = _drive((100, 100, 175.0), [1, 1])
    assert smoothness(q) == pytest.approx(20.0)


def test_spl_is_one_for_a_straight_shortest_path():
    robot = RobotConfig()
    w = make_world([], [], (100, 400, 0.0), (420, 400))
    r = rollout(w, Expert(w, robot), robot, sense=False)
    assert r["status"] == "success" and r["steps"] == 30  # 300 px then within epsilon = 20 px
    sh = shortest_length(w, robot)
    assert sh == pytest.approx(300.0)
    assert spl(True, sh, path_length(r["path"])) == pytest.approx(1.0)
    assert spl(True, sh, 600.0) == pytest.approx(0.5)
    assert spl(False, sh, 300.0) == 0.0


def test_shortest_path_goes_around_a_wall():
    robot = RobotConfig()
    wall = np.array([[490, 200], [510, 200], [510, 600], [490, 600]], dtype=np.float64)
    w = make_world([], [wall], (300, 400, 0.0), (700, 400))
    p = shortest_path(w, robot)
    # around an end of the wall: at least via (500, 600 + radius) and at most a few % longer than that
    ideal = 2 * np.hypot(200, 200 + robot.radius)
    ln = path_length(p)
    assert ideal - 1 <= ln <= ideal * 1.04
    assert np.all(clearance(w, p) > robot.radius)


def test_spinning_definition():
    cfg = MetricConfig(spin_window=72, spin_rotation=360.0, spin_progress=20.0)
    rot = _drive((100, 100, 0.0), [1] * 36)  # a full turn in place
    assert spins(rot, np.full(37, 500.0), cfg)
    straight = _drive((100, 100, 0.0), [0] * 80)
    geo = 800.0 - 10.0 * np.arange(81)
    assert not spins(straight, geo, cfg)
    # a full turn, but the window also made 40 px of progress: not spinning
    mixed = _drive((100, 100, 0.0), [1] * 36 + [0] * 4)
    assert not spins(mixed, np.r_[np.full(37, 500.0), 490.0, 480.0, 470.0, 460.0], MetricConfig(spin_window=40))
    # left-right dithering adds up too: 36 rotations of 10 deg = 360 deg
    assert spins(_drive((100, 100, 0.0), [1, 2] * 18), np.full(37, 500.0), cfg)


def test_multisim_matches_batchsim():
    worlds = [generate_world(s) for s in range(4)]
    rng = np.random.default_rng(0)
    poses = np.stack([np.r_[rng.uniform([30, 30], [970, 770]), rng.uniform(-180, 180)] for _ in worlds])
    ms = MultiSim(worlds, poses)
    ref = np.concatenate([observe(w, p[None, :]) for w, p in zip(worlds, poses)])
    assert np.allclose(ms.observe(), ref, rtol=0, atol=1e-9)
    xy = rng.uniform([0, 0], [1000, 800], size=(4, 2))
    for _ in range(50):
        xy = rng.uniform([0, 0], [1000, 800], size=(4, 2))
        want = np.array([clearance(w, x[None, :])[0] for w, x in zip(worlds, xy)])
        assert np.allclose(ms.clearance(np.arange(4), xy), want, rtol=0, atol=1e-9)
    # statuses after the same actions
    acts = rng.integers(0, 3, size=(40, 4))
    bs = [BatchSim(w, p[None, :]) for w, p in zip(worlds, poses)]
    for a in acts:
        run = np.nonzero(ms.running)[0]
        ms.step(run, a[run])
        for b, ai in zip(bs, a):
            b.step(np.array([ai]), sense=False)
    assert [STATUS_NAMES[s] for s in ms.status] == [STATUS_NAMES[b.status[0]] for b in bs]
    assert np.allclose(ms.poses, np.concatenate([b.poses for b in bs]))


def test_suite_tiers_are_seeded_and_solvable():
    a = make_suite(6, seed=4)
    b = make_suite(6, seed=4)
    assert [t for t, _, _ in a] == ["open", "open", "cluttered", "cluttered", "traps", "traps"]
    for (_, w1, i1), (_, w2, i2) in zip(a, b):
        assert map_to_dict(w1) == map_to_dict(w2) and i1 == i2
    for tier, w, info in a:
        assert tier in TIERS
        if tier == "traps":
            assert info["trap"] in ("U", "L", "passage")
        assert np.isfinite(shortest_length(w, RobotConfig()))


def test_tiny_eval_end_to_end(tmp_path, capsys):
    robot = RobotConfig(max_steps=400)
    f = save_map(tmp_path / "maps" / "open.json", make_world([], [], (100, 400, 0.0), (420, 400)), robot, name="line")
    out = tmp_path / "eval"
    rc = main(["--n", "3", "--seed", "1", "--maps", str(f.parent), "--policies", "expert,apf,torch",
               "--model", str(tmp_path / "none.pt"), "--max-steps", "400", "--out-dir", str(out), "--show", "1"])
    text = capsys.readouterr()
    assert rc == 0
    assert "skipping torch" in text.err and "none.pt not found" in text.err
    assert "expert" in text.out and "apf" in text.out and "succ%" in text.out
    m = json.loads((out / "eval.json").read_text())
    assert m["policies"] == ["expert", "apf"] and "torch" in m["skipped"]
    s = m["summary"]
    assert {"open", "cluttered", "traps", "files", "all"} <= set(s["expert"])
    assert all(k.startswith("traps:") for k in set(s["expert"]) - {"open", "cluttered", "traps", "files", "all"})
    assert s["expert"]["all"]["episodes"] == 4
    line = [e for e in m["episodes"] if e["tier"] == "files"][0]
    assert line["results"]["expert"]["status"] == "success"
    assert line["results"]["expert"]["spl"] == pytest.approx(1.0)
    assert line["results"]["apf"]["path_length"] == pytest.approx(300.0)
    for k in ("success", "collision", "timeout", "spinning", "spl", "path_length", "smoothness", "decisions",
              "us_per_decision", "us_per_call_b1"):
        assert k in s["apf"]["all"]
    assert (out / "success.png").stat().st_size > 0 and (out / "paths.png").stat().st_size > 0


def test_eval_cli_rejects_a_malformed_map(tmp_path, capsys):
    d = map_to_dict(make_world([], [np.array([[1, 1], [2, 1], [2, 2]])], (100, 400, 0.0), (420, 400)))
    d["obstacles"][0]["vertices"] = [[1, 2]]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    assert main(["--n", "0", "--maps", str(bad), "--policies", "apf", "--out-dir", str(tmp_path / "e")]) == 2
    assert "obstacles[0].vertices: a polygon needs >= 3 vertices, got 1" in capsys.readouterr().err
    assert main(["--n", "0", "--maps", str(tmp_path / "nothing*.json"), "--policies", "apf"]) == 2


def test_saved_suite_maps_replay_identically(tmp_path):
    out1, out2, maps = tmp_path / "a", tmp_path / "b", tmp_path / "maps"
    assert main(["--n", "3", "--seed", "2", "--policies", "apf", "--max-steps", "300", "--no-figures",
                 "--save-maps", str(maps), "--out-dir", str(out1)]) == 0
    assert main(["--n", "0", "--maps", str(maps), "--policies", "apf", "--max-steps", "300", "--no-figures",
                 "--out-dir", str(out2)]) == 0
    r1 = {e["label"]: e["results"]["apf"] for e in json.loads((out1 / "eval.json").read_text())["episodes"]}
    r2 = {e["label"]: e["results"]["apf"] for e in json.loads((out2 / "eval.json").read_text())["episodes"]}
    assert r1 == r2 and len(r1) == 3


def _model(tmp_path, n_prev, seed=1, hidden=(24, 16), dtypes=("int8",)):
    """A seeded untrained model of n_prev as the pipeline leaves it: policy.pt, policy.onnx, firmware/<dtype>/."""
    net = seeded_net(n_prev, seed, hidden)
    d = tmp_path / f"k{n_prev}"
    save_checkpoint(d / "policy.pt", net, {"preset": "test"})
    rng = np.random.default_rng(seed)
    obs = np.c_[rng.uniform(0, 500, (300, 17)), rng.uniform(-180, 180, (300, 1))]
    X = memory_features(obs, rng.integers(-1, 3, (300, max(1, n_prev))), n_prev)
    export_model(net, {"preset": "test", "seed": seed}, d / "policy.onnx", X)
    calib = em.write_calib_csv(tmp_path / "calib.csv", n=400)
    for dt in dtypes:
        export(str(d / "policy.onnx"), dt, "double", calib, d / "firmware" / dt, eval_tool=False)
    return net, PolicyArgs(d / "policy.pt", d / "firmware")


def test_torch_policy_keeps_per_slot_history_and_the_shield_vetoes(tmp_path):
    net = seeded_net(1, 3, (8,))
    save_checkpoint(tmp_path / "m.pt", net, {})
    args = PolicyArgs(tmp_path / "m.pt", tmp_path / "none")
    pol = build_policy("torch", args)
    assert pol.info["n_prev"] == 1
    eps = suite_episodes(3, 5, RobotConfig(max_steps=30))
    pol.reset_episodes([e.world for e in eps], RobotConfig(max_steps=30), np.arange(3))
    obs = np.full((3, 18), 300.0)
    obs[:, 17] = [0.0, 90.0, -90.0]
    a1 = pol(np.zeros((3, 3)), obs, np.arange(3))
    np.testing.assert_array_equal(pol.prev[:, 0], a1)  # each slot remembers its own action
    a2 = pol(np.zeros((1, 3)), obs[1:2], np.array([1]))  # only slot 1 steps
    with torch.no_grad():
        want = net(torch.from_numpy(memory_features(obs[1:2], a1[1:2, None], 1))).argmax(1).numpy()
    assert a2.tolist() == want.tolist() and pol.prev[1, 0] == a2[0] and pol.prev[0, 0] == a1[0]
    assert pol.prev[2, 0] == a1[2]
    # the shield: with a wall 15 px ahead, "ahead" is never executed (nor remembered)
    sh = build_policy("torch+shield", args)
    assert sh.info["shield"] == DEFAULT_SHIELD
    sh.reset_episodes([e.world for e in eps], RobotConfig(max_steps=30), np.arange(3))
    close = np.full((3, 18), 15.0)
    close[:, 17] = 0.0
    for _ in range(3):
        a = sh(np.zeros((3, 3)), close, np.arange(3))
        assert 0 not in a.tolist() and sh.prev[:, 0].tolist() == a.tolist()
    r = run_policy(pol, eps)
    assert len(r["paths"]) == 3 and all(s in ("success", "collision", "timeout") for s in r["status"])


@pytest.mark.parametrize("n_prev", [0, 1])
def test_the_c_of_any_model_runs_under_one_name(tmp_path, n_prev):
    """c-int8 is the model's C whatever its n_prev: through the step entries it drives the same episodes as
    the binding's own closed-loop policy (sim_policy: decide for k = 0, the memory step for k = 1), and the
    float32 C the same decisions as the torch model on most episodes."""
    net, args = _model(tmp_path, n_prev, dtypes=("int8", "float32"))
    robot = RobotConfig(max_steps=80)
    eps = suite_episodes(3, 7, robot)
    pol = build_policy("c-int8", args)
    assert pol.info["n_prev"] == n_prev and pol.info["model_check"].startswith("built from")
    got = run_policy(pol, eps)
    c = Policy(args.firmware / "int8")
    for e, path, status in zip(eps, got["paths"], got["status"]):
        act = c.sim_policy("f32")
        if hasattr(act, "reset"):
            act.reset(1)
        ref = rollout_batch(e.world, act, e.world.start[None, :], robot)
        assert np.array_equal(ref["paths"][0], path) and ref["status"][0] == status
    t = run_policy(build_policy("torch", args), eps)["paths"]
    f = run_policy(build_policy("c-float32", args), eps)["paths"]
    assert sum(np.array_equal(a, b) for a, b in zip(t, f)) >= 2


def test_sampled_policies_run_and_reproduce(tmp_path, capsys):
    """The ~sample policies (C through the sampled step, torch through TorchPolicy, with and without the
    shield) give the same episodes for the same --sample-seed, other ones for another seed, other ones
    than the argmax; the C's seeds follow the episode index, not the batch."""
    _, base = _model(tmp_path, 1)
    robot = RobotConfig(max_steps=60)
    eps = suite_episodes(3, 5, robot)

    def args(seed):
        return PolicyArgs(base.model, base.firmware, sample_seed=seed)

    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(a, b))  # noqa: E731
    for spec in ("c-int8~sample", "c-int8+shield~sample", "torch~sample", "torch+shield~sample"):
        runs = [run_policy(build_policy(spec, args(s)), eps)["paths"] for s in (0, 0, 1)]
        assert build_policy(spec, args(0)).name == spec
        assert same(runs[0], runs[1]), spec
        assert not same(runs[0], runs[2]), spec
        argmax = run_policy(build_policy(spec[:-len("~sample")], args(0)), eps)["paths"]
        assert not same(runs[0], argmax), spec
    pol = build_policy("c-int8~sample", args(0))
    r_all = run_policy(pol, eps)["paths"]
    eps2 = eps[:2] + [type(eps[2])(eps[2].world, eps[2].tier, eps[2].label, RobotConfig(max_steps=61))]
    r_grp = run_policy(pol, eps2)["paths"]
    assert np.array_equal(r_all[2][:61], r_grp[2][:61]) and np.array_equal(r_all[0], r_grp[0])
    assert main(["--n", "3", "--max-steps", "5", "--no-figures", "--out-dir", str(tmp_path / "e"),
                 "--policies", "expert~sample"]) == 2
    err = capsys.readouterr().err
    assert "unknown policy 'expert~sample'" in err and "~sample" in err.split("supported:")[1]


def test_escape_policies_are_the_argmax_until_a_stall_and_reproduce(tmp_path, capsys):
    """~escape (C only): the same episodes for the same --sample-seed; with windows that never open
    (span 0) exactly the argmax policy's; an untrained net that stalls leaves the argmax's paths; the
    parser names the modes; torch~escape is not a policy."""
    _, base = _model(tmp_path, 1)
    robot = RobotConfig(max_steps=80)
    eps = suite_episodes(4, 5, robot)
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(a, b))  # noqa: E731
    assert parse_network("c-int8+shield~escape") == ("c-int8", True, "escape")
    assert parse_network("c-int8~sample") == ("c-int8", False, "sample") and parse_network("torch~escape") is None

    def run(spec, seed=0, **esc):
        a = PolicyArgs(base.model, base.firmware, sample_seed=seed, escape=dict({"after": 18, "span": 30}, **esc))
        return run_policy(build_policy(spec, a), eps)["paths"]

    argmax = run("c-int8+shield")
    assert same(run("c-int8+shield~escape", span=0), argmax)
    runs = [run("c-int8+shield~escape", s, after=2, span=6) for s in (0, 0, 1)]
    assert same(runs[0], runs[1]) and not same(runs[0], argmax) and not same(runs[0], runs[2])
    pol = build_policy("c-int8+shield~escape", PolicyArgs(base.model, base.firmware))
    assert pol.info["escape"] == {"after": 18, "span": 30} and pol.name == "c-int8+shield~escape"
    assert main(["--n", "2", "--max-steps", "5", "--no-figures", "--out-dir", str(tmp_path / "e"),
                 "--policies", "torch~escape"]) == 2
    assert "unknown policy 'torch~escape'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as ex:
        main(["--n", "2", "--max-steps", "5", "--no-figures", "--out-dir", str(tmp_path / "e"), "--escape-span", "-3"])
    assert ex.value.code == 2 and "--escape-span -3" in capsys.readouterr().err


def test_default_policies_evaluate_the_shipped_model(tmp_path, capsys):
    """Without --policies: the expert, the model's int8 C argmax + shield, bare and sampled + shield, APF, DWA;
    eval.json names the requested policies and the model; a -mem name says why it is gone."""
    _, args = _model(tmp_path, 1)
    out = tmp_path / "eval"
    assert main(["--n", "3", "--seed", "3", "--max-steps", "60", "--no-figures", "--model", str(args.model),
                 "--firmware", str(args.firmware), "--out-dir", str(out)]) == 0
    m = json.loads((out / "eval.json").read_text())
    assert m["policies"] == list(DEFAULT_POLICIES) == m["policies_requested"] and not m["skipped"]
    assert {"c-int8+shield", "c-int8", "c-int8+shield~sample"} <= set(m["summary"])
    assert m["policy_info"]["c-int8+shield"]["n_prev"] == 1
    assert m["policy_info"]["c-int8+shield"]["shield"] == DEFAULT_SHIELD
    assert m["model"] == str(args.model)
    table = capsys.readouterr().out
    assert "c-int8+shield~sample" in table and "dwa" in table
    assert main(["--n", "1", "--policies", "c-int8-mem", "--out-dir", str(out)]) == 2
    assert "the -mem policies are gone" in capsys.readouterr().err


def _walled_world():
    """A wall between start and goal: the straight line is blocked, the route goes around an end."""
    wall = np.array([[490, 150], [510, 150], [510, 650], [490, 650]], dtype=np.float64)
    return make_world([], [wall], (300, 400, 0.0), (700, 400))


def test_route_subgoal_leads_around_the_wall_and_is_the_goal_in_view():
    from world.planner import GeodesicField

    robot = RobotConfig()
    w = _walled_world()
    f = GeodesicField.for_world(w, robot)
    start = w.start[None, :2]
    sg = f.subgoal(start)[0]
    assert not np.allclose(sg, w.goal)  # the goal is behind the wall
    assert f.cost_to_go(sg[None, :])[0] < f.cost_to_go(start)[0]  # a step along the route
    # at most 4 look-aheads of chain steps (diagonal steps: sqrt 2 cells each)
    assert np.hypot(*(sg - start[0])) <= 4 * f.cfg.lookahead * np.sqrt(2) + 2 * f.cfg.cell
    assert clearance(w, sg[None, :])[0] > robot.radius
    # from past the wall the goal is in straight view: the subgoal is the goal itself
    assert np.allclose(f.subgoal(np.array([[620.0, 400.0]]))[0], w.goal)
    # an open map: the goal everywhere
    o = make_world([], [], (100, 400, 0.0), (800, 400))
    pts = np.array([[100.0, 400.0], [300.0, 200.0], [700, 600]])
    assert np.allclose(GeodesicField.for_world(o, robot).subgoal(pts), o.goal)


class _Recorder:
    """A policy that drives ahead and keeps what it was shown."""
    name, spec, info = "rec", "rec", {}
    from world.config import PAPER_LAYOUT as layout

    def __init__(self):
        self.poses, self.obs = [], []

    def reset(self, worlds, robot):
        pass

    def __call__(self, poses, obs, idx):
        self.poses.append(poses.copy())
        self.obs.append(obs.copy())
        return np.zeros(len(idx), dtype=np.int64)


def test_route_goal_input_points_phi_at_the_subgoal_and_success_stays_the_goal():
    from host_sim.evaluate import Episode
    from world.planner import GeodesicField
    from world.world import wrap_deg

    robot = RobotConfig(max_steps=30)
    w = _walled_world()
    ep = Episode(w, "files", "walled", robot)
    f = GeodesicField.for_world(w, robot)
    want = {}
    for mode in ("goal", "route"):
        rec = _Recorder()
        res = run_policy(rec, [ep], goal_input=mode)
        P = np.concatenate(rec.poses)
        O = np.concatenate(rec.obs)
        g = f.subgoal(P[:, :2]) if mode == "route" else np.repeat(w.goal[None, :], len(P), axis=0)
        phi = wrap_deg(np.rad2deg(np.arctan2(g[:, 1] - P[:, 1], g[:, 0] - P[:, 0])) - P[:, 2])
        assert np.allclose(O[:, 17], phi, atol=1e-9)
        assert np.allclose(O[:, :17], observe(w, P)[:, :17], atol=1e-9)  # the ranges do not change
        want[mode] = O[0, 17]
        assert res["status"] == ["collision"]  # straight ahead into the wall, in both modes
    assert abs(want["goal"]) < 1e-9 and abs(want["route"]) > 5.0  # at the start: goal dead ahead, route off it
    with pytest.raises(ValueError, match="goal_input 'map'"):
        run_policy(_Recorder(), [ep], goal_input="map")


def test_route_goal_input_helps_dwa_around_a_wall_and_is_recorded(tmp_path, capsys):
    robot = RobotConfig(max_steps=600)
    f = save_map(tmp_path / "maps" / "walled.json", _walled_world(), robot, name="walled")
    runs = {}
    for mode in ("goal", "route"):
        out = tmp_path / mode
        assert main(["--n", "0", "--maps", str(f), "--policies", "expert,dwa", "--goal-input", mode,
                     "--out-dir", str(out), "--no-figures"]) == 0
        runs[mode] = json.loads((out / "eval.json").read_text())
        assert runs[mode]["goal_input"] == mode
        assert json.loads((out / "metrics.json").read_text())["goal_input"] == mode
    # the privileged expert ignores the goal input; DWA follows the route to the goal, past the wall's end
    # instead of along its face
    res = {m: {e["label"]: e["results"] for e in r["episodes"]} for m, r in runs.items()}
    assert res["goal"]["walled"]["expert"] == res["route"]["walled"]["expert"]
    assert res["route"]["walled"]["dwa"]["status"] == "success"
    assert res["route"]["walled"]["dwa"]["decisions"] < res["goal"]["walled"]["dwa"]["decisions"]
    assert "goal input route" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--n", "0", "--maps", str(f), "--goal-input", "map"])
