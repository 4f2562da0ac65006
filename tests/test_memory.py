"""The short-memory variant (training/memory.py): features, the stateful adapter, data, ONNX."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from host_sim.world import RobotConfig, generate_world
from host_sim.sim import rollout_batch
from training.memory import (MemoryConfig, MemoryError_, MemoryPolicy, MemoryPolicyNet, export_onnx,
                             memory_features, noisy_expert_rollouts)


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
    with pytest.raises(MemoryError_):
        memory_features(obs, np.array([[3], [0], [0]]), 1)
    with pytest.raises(MemoryError_):
        memory_features(obs, prev[:, :1], 2)


def test_adapter_feeds_back_its_own_actions():
    torch.manual_seed(0)
    net = MemoryPolicyNet(MemoryConfig(n_prev=2, hidden=(8,)))
    pol = MemoryPolicy(net)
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


def test_noisy_expert_rows_keep_the_executed_history(tmp_path):
    d = noisy_expert_rollouts([("random", generate_world(6))], np.random.default_rng(0), 0.3, starts_per_map=2,
                              per_episode=40, max_steps=50)
    assert len(d.y) > 0 and d.prev_actions.shape == (len(d.y), 2)
    assert (d.prev_actions >= -1).all() and (d.prev_actions <= 2).all()
    assert ((d.prev_actions[:, 0] == -1) <= (d.prev_actions[:, 1] == -1)).all()  # a_{t-2} exists only after a_{t-1}
    net = MemoryPolicyNet(MemoryConfig(n_prev=1, hidden=(8,)))
    info = export_onnx(net, tmp_path / "m.onnx", memory_features(d.X, d.prev_actions, 1))
    assert info["n_inputs"] == 21 and info["argmax_agree"] == len(d.y)


def test_closed_loop_rows_label_with_the_learners_history():
    from host_sim.expert import Expert
    from training.memory import TeacherConfig, closed_loop_rows

    torch.manual_seed(1)
    net = MemoryPolicyNet(MemoryConfig(n_prev=1, hidden=(8,)))
    w = generate_world(6)
    teacher = TeacherConfig(band=20.0, stop_band=45.0, safety=3.0, memory=True)
    d = closed_loop_rows([("random", w)], MemoryPolicy(net), np.random.default_rng(0), teacher,
                         starts_per_map=2, per_episode=60, max_steps=40)
    assert len(d.y) > 0 and d.X.shape == (len(d.y), 18)
    ex = Expert(w, RobotConfig(), safety=3.0, dead_band=20.0)
    np.testing.assert_array_equal(d.y, ex.label_after(d.poses, d.prev_actions[:, 0], 45.0))
    # the stateless teacher ignores the history
    d0 = closed_loop_rows([("random", w)], MemoryPolicy(net), np.random.default_rng(0),
                          TeacherConfig(memory=False), starts_per_map=2, per_episode=60, max_steps=40)
    np.testing.assert_array_equal(d0.y, Expert(w, RobotConfig(), safety=3.0, dead_band=20.0)(d0.poses))
