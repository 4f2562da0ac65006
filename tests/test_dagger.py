"""DAgger (training/dagger.py): on-policy states get the teacher's labels and grow the data; the rounds."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from world.expert import Expert
from world.metrics import MetricConfig, spins
from world.sensors import observe
from world.world import RobotConfig, clearance
from world.generate import generate_world
from training.dagger import (DaggerError, LoopSettings, TeacherConfig, closed_loop_rows, dagger_rounds, evaluate,
                             finetune, noisy_expert_rollouts)
from training.model import ModelConfig, TorchPolicy, build_model, weights_sha256


def tiny_worlds():
    return [("random", generate_world(s)) for s in (3, 4)]


def test_on_policy_states_are_visited_and_teacher_labeled():
    torch.set_num_threads(1)
    worlds = tiny_worlds()
    model = build_model(ModelConfig(hidden=(8,)), seed=0)
    teacher = TeacherConfig(band=15.0, memory=False)
    d = closed_loop_rows(worlds, TorchPolicy(model), np.random.default_rng(0), teacher, starts_per_map=2,
                         per_episode=25, max_steps=40)
    assert 0 < len(d.y) <= 2 * 2 * 25 and d.X.shape == (len(d.y), 18)
    assert len(d.paths) == 4 and len(d.status) == 4
    for wi, (_, w) in enumerate(worlds):
        m = d.world_index == wi
        assert m.any()
        np.testing.assert_array_equal(teacher.expert(w, RobotConfig())(d.poses[m]), d.y[m])  # the teacher's labels
        obs = observe(w, d.poses[m])
        obs[:, 17] = np.where(obs[:, 17] < -179.9995, obs[:, 17] + 360, obs[:, 17])
        np.testing.assert_allclose(obs, d.X[m])
        assert (clearance(w, d.poses[m][:, :2]) > RobotConfig().radius).all()  # no colliding pose
        visited = np.concatenate([p[:-1] for i, p in d.paths if i == wi])  # states before a decision
        for pose in d.poses[m]:
            assert np.any(np.all(visited == pose, axis=1)), f"pose {pose} was not visited by the policy"
    # aggregation + warm start: the data grow by exactly the new rows and the weights move
    d2 = d.concat(noisy_expert_rollouts(worlds[:1], np.random.default_rng(1), 0.2, starts_per_map=1, per_episode=10,
                                        max_steps=20, teacher=teacher))
    assert len(d2.y) > len(d.y) and d2.world_index.max() == 2 and len(d2.paths) == 5
    m2 = finetune(model, d2.features(0), d2.y, epochs=1, batch=8)
    assert weights_sha256(m2) != weights_sha256(model)


def test_evaluate_counts_spinning_with_world_metrics():
    spin = np.array([[100.0, 100.0, 10.0 * t] for t in range(80)])
    go = np.array([[100.0 + 10 * t, 100.0, 0.0] for t in range(80)])
    assert spins(spin, np.full(80, 300.0), MetricConfig())  # 790 deg of rotation, no progress
    assert not spins(go, 300.0 - 10 * np.arange(80), MetricConfig())
    w = generate_world(3)

    class Rotate:
        def __call__(self, poses, obs):
            return np.full(len(poses), 1)

    r = evaluate([("random", w)], Rotate(), RobotConfig(max_steps=100))
    assert r["n"] == 1 and r["timeout"] == 1 and r["spin_episodes"] == 1 and r["per_tier"]["random"]["n"] == 1


def test_dagger_rounds_grow_the_data_and_select(tmp_path):
    torch.set_num_threads(1)
    worlds = tiny_worlds()
    teacher = TeacherConfig()
    d = noisy_expert_rollouts(worlds, np.random.default_rng(0), 0.15, starts_per_map=2, per_episode=20, max_steps=60,
                              teacher=teacher)
    test = np.random.default_rng(1).random(len(d.y)) < 0.1
    model = finetune(build_model(ModelConfig(n_prev=1, hidden=(8,)), seed=0), d.features(1)[~test], d.y[~test], 1)
    s = LoopSettings(rounds=2, maps_per_round=2, starts_per_map=2, near_starts=1, per_episode=20, max_steps=60,
                     teacher=teacher, ft_epochs=1, select="last")
    res = dagger_rounds(model, d, test, s, np.random.default_rng(2), worlds, RobotConfig(max_steps=60), log=lambda m: None)
    h = res.history
    assert [x["iter"] for x in h] == [0, 1, 2] and res.selected == 2
    for a, b in zip(h, h[1:]):
        assert b["rows"] == a["rows"] + b["new_rows"] and b["new_rows"] > 0
    assert len(res.data.y) == h[-1]["rows"] == len(res.test) and res.test.dtype == bool
    assert all(x["eval"]["n"] == 2 for x in h) and sum(h[1]["rollouts"].values()) >= 2
    best = dagger_rounds(model, d, test, LoopSettings(**{**s.__dict__, "select": "best"}), np.random.default_rng(2), worlds,
                         RobotConfig(max_steps=60), log=lambda m: None)
    scores = [(x["eval"]["success"], -x["eval"]["collision"]) for x in best.history]
    assert scores[best.selected] == max(scores) and best.selected == max(i for i, v in enumerate(scores) if v == max(scores))
    with pytest.raises(DaggerError, match="'first'"):
        dagger_rounds(model, d, test, LoopSettings(select="first"), np.random.default_rng(2), worlds)


def test_shield_veto_is_the_deployed_shields_decision():
    from training.dagger import shield_veto
    from world.config import AHEAD, LEFT
    from world.shield import DEFAULT_SHIELD, Shield

    rng = np.random.default_rng(3)
    X = np.concatenate([rng.uniform(20, 500, (4000, 17)), rng.uniform(-180, 180, (4000, 1))], axis=1)
    near = rng.random(4000) < 0.4  # one beam close by, in some rows
    X[np.flatnonzero(near), rng.integers(0, 17, near.sum())] = rng.uniform(0, 30, near.sum())
    v = shield_veto(X)
    sh = Shield(**DEFAULT_SHIELD)
    want = sh(X, np.full(len(X), AHEAD), np.ones(len(X), dtype=bool)) == LEFT
    assert np.array_equal(v, want) and 0.05 < v.mean() < 0.95  # both kinds of rows occur
    assert shield_veto(X[:0]).shape == (0,)


def test_veto_loss_pushes_ahead_down_only_where_the_shield_vetoes():
    from training.dagger import shield_veto, veto_loss

    z = torch.tensor([[3.0, 0.0, 0.0], [3.0, 0.0, 0.0], [-3.0, 1.0, 0.0]], requires_grad=True)
    veto = torch.tensor([1.0, 0.0, 1.0])
    loss = veto_loss(z, veto)
    p = torch.softmax(z, 1)
    want = (-torch.log(1 - p[0, 0]) - torch.log(1 - p[2, 0])) / 3
    assert torch.allclose(loss, want)
    loss.backward()
    assert z.grad[0, 0] > 0 and z.grad[1].abs().sum() == 0  # descent lowers z_ahead where vetoed; no pull elsewhere
    # a training run: every label "ahead", so only the veto loss can teach the vetoed rows a rotation
    torch.set_num_threads(1)
    rng = np.random.default_rng(5)
    X = np.concatenate([rng.uniform(200, 500, (600, 17)), rng.uniform(-180, 180, (600, 1))], axis=1)
    X[:300, 6:11] = rng.uniform(0, 20, (300, 5))  # something right in front: vetoed
    v = shield_veto(X)
    assert v[:300].all() and not v[300:].any()
    y = np.zeros(600, dtype=np.int64)
    model = build_model(ModelConfig(hidden=(16,)), seed=0)
    ahead = {}
    for w in (0.0, 4.0):
        m = finetune(model, X, y, epochs=20, lr=3e-3, batch=20, seed=1, veto_weight=w)
        with torch.no_grad():
            a = m(torch.from_numpy(X.astype(np.float32))).argmax(1).numpy()
        ahead[w] = ((a[:300] == 0).mean(), (a[300:] == 0).mean())
    assert ahead[0.0][0] == 1.0 and ahead[4.0][0] < 0.05  # the vetoed rows: ahead without, a rotation with
    assert ahead[4.0][1] > 0.95  # the clear rows keep their label
    with pytest.raises(DaggerError, match="veto weight -1"):
        finetune(model, X, y, epochs=1, veto_weight=-1.0)


def test_synthetic_vetoed_rows_are_vetoed_and_teach_the_veto_where_no_real_row_is():
    from training.dagger import shield_veto, synth_vetoed, veto_limits
    from world.config import SensorLayout
    from world.shield import DEFAULT_SHIELD, ahead_clear

    for lay in (None, SensorLayout(n_beams=9, fov_deg=270.0)):
        kw = {} if lay is None else {"layout": lay}
        idx, lim = veto_limits(**kw)
        n = 17 if lay is None else lay.n_beams
        for i, d in zip(idx, lim):  # the limit is the boundary of the beam's own veto: at it vetoed, one px more clear
            r = np.full((2, n), 500)
            r[:, i] = [d, d + 1]
            assert list(ahead_clear(r, **DEFAULT_SHIELD, **kw)) == [False, True]
        if lay is not None:
            assert len(idx) < n  # a 270 deg laser's rear beams are not in the cone: never shortened
    idx, lim = veto_limits()
    assert lim[8] == 26 and lim[0] == lim[16] == 12  # straight ahead: step 10 + radius 12 + margin 4
    rng = np.random.default_rng(3)
    X = torch.from_numpy(np.c_[rng.uniform(100, 500, (500, 17)), rng.uniform(-180, 180, (500, 1)),
                               np.eye(3)[rng.integers(0, 3, 500)]].astype(np.float32))
    xs = synth_vetoed(X, idx, lim, torch.Generator().manual_seed(0))
    assert shield_veto(xs.numpy()).all() and not shield_veto(X.numpy()).any()
    changed = (xs != X).sum(1)
    assert (changed <= 1).all() and torch.equal(xs[:, 17:], X[:, 17:])  # one beam per row; phi and memory kept
    assert len(set(torch.nonzero(xs != X)[:, 1].tolist())) == 17  # every cone beam drawn
    again = synth_vetoed(X, idx, lim, torch.Generator().manual_seed(0))
    assert torch.equal(xs, again)  # seeded
    # training: every real row clear and labeled ahead; the synthetic rows alone push "ahead" down in the
    # vetoed states no real row shows, and the clear rows keep most of their label
    torch.set_num_threads(1)
    Xn = np.c_[rng.uniform(150, 500, (600, 17)), rng.uniform(-180, 180, (600, 1))]
    y = np.zeros(600, dtype=np.int64)
    model = build_model(ModelConfig(hidden=(64,)), seed=0)
    probe = synth_vetoed(torch.from_numpy(Xn.astype(np.float32)), idx, lim, torch.Generator().manual_seed(9))
    ahead = {}
    for syn in (0.0, 0.5):
        m = finetune(model, Xn, y, epochs=60, lr=3e-3, batch=20, seed=1, veto_weight=1.0, veto_synth=syn)
        with torch.no_grad():
            ahead[syn] = ((m(probe).argmax(1) == 0).float().mean().item(),
                          (m(torch.from_numpy(Xn.astype(np.float32))).argmax(1) == 0).float().mean().item())
    assert ahead[0.0] == (1.0, 1.0)  # no vetoed row at all: the veto term is 0 and every state is "ahead"
    assert ahead[0.5][0] < 0.75 and ahead[0.5][1] > 0.85
    with pytest.raises(DaggerError, match="veto synth -1"):
        finetune(model, Xn, y, epochs=1, veto_weight=1.0, veto_synth=-1.0)


def test_route_goal_input_rows_sense_the_subgoal_and_keep_the_teachers_labels():
    """goal_input "route": every row's phi points at the route subgoal of its pose (world.sim.BatchSim), the
    ranges and the teacher's labels are those of the same poses in goal mode; a wall between start and goal
    makes the two phis differ."""
    from world.planner import GeodesicField
    from world.world import make_world, wrap_deg

    torch.set_num_threads(1)
    wall = np.array([[490, 150], [510, 150], [510, 650], [490, 650]], dtype=np.float64)
    worlds = [("walled", make_world([], [wall], (300, 400, 0.0), (700, 400)))] + tiny_worlds()[:1]
    teacher = TeacherConfig()
    d = noisy_expert_rollouts(worlds, np.random.default_rng(0), 0.2, starts_per_map=2, per_episode=30,
                              max_steps=60, teacher=teacher, goal_input="route")
    robot = RobotConfig()
    differ = 0
    for wi, (_, w) in enumerate(worlds):
        m = d.world_index == wi
        P = d.poses[m]
        g = GeodesicField.for_world(w, robot).subgoal(P[:, :2])
        phi = wrap_deg(np.rad2deg(np.arctan2(g[:, 1] - P[:, 1], g[:, 0] - P[:, 0])) - P[:, 2])
        phi = np.where(phi < -179.9995, phi + 360, phi)
        np.testing.assert_allclose(d.X[m, 17], phi, atol=1e-9)
        np.testing.assert_allclose(d.X[m, :17], observe(w, P)[:, :17])
        np.testing.assert_array_equal(teacher.label(teacher.expert(w, robot), P, d.prev_actions[m, 0]), d.y[m])
        goal_phi = observe(w, P)[:, 17]
        differ += int((np.abs(wrap_deg(goal_phi - d.X[m, 17])) > 5.0).sum())
    assert differ > 0
    with pytest.raises(ValueError, match="goal_input 'map'"):
        closed_loop_rows(worlds[:1], None, np.random.default_rng(0), teacher, goal_input="map")


def test_route_goal_input_reaches_the_validation_episodes():
    """evaluate(goal_input=) drives with the subgoal: the same policy gets other phis, so on the walled map a
    net that goes where phi points reaches the goal in route mode only."""
    from world.world import make_world

    wall = np.array([[490, 150], [510, 150], [510, 650], [490, 650]], dtype=np.float64)
    w = make_world([], [wall], (300, 400, 0.0), (700, 400))

    class Homing:
        """Turns toward phi (10 deg band), else ahead: reaches whatever point phi names in an open field."""
        def __call__(self, poses, obs):
            phi = obs[:, 17]
            return np.where(phi > 10, 1, np.where(phi < -10, 2, 0))

    res = {m: evaluate([("walled", w)], Homing(), RobotConfig(max_steps=400), goal_input=m)["episodes"][0]["status"]
           for m in ("goal", "route")}
    assert res == {"goal": "collision", "route": "success"}
