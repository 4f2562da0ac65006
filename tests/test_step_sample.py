"""The stochastic step entries (policy_step_sample_raw / _f32 / _f32_batch) against their reference
(export.emulator.step_sample: the sampling of policy_sample_* on sensors + the memory's one-hots,
world.shield on the drawn action, the executed action pushed into the memory), for a short-memory
model and a memoryless one, int8 / int16 (bit-exact with the emulator) and float32 (against the C's
own policy_sample_f32 on numpy-built inputs: the float head has no bit-exact numpy twin)."""
from __future__ import annotations

import ctypes as C
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export_models as em  # noqa: E402

from export import emulator as emu  # noqa: E402
from world.shield import Shield as WorldShield, ranges_px, shield_action  # noqa: E402
from host_sim.binding import (MEM_NONE, BindingError, CSampledPolicy, Policy, PolicyStatusError,  # noqa: E402
                              PRNGState, Shield, prng_seed, prng_states)

SHIELD = {"step_px": 10, "radius_px": 12, "margin_px": 4}
BUILDS = [("int8", 1), ("int16", 2), ("float32", 1), ("int8", 0), ("int16", 0), ("float32", 0)]


@pytest.fixture(scope="module")
def fw(tmp_path_factory):
    d = tmp_path_factory.mktemp("stepsample")
    calib = em.write_calib_csv(d / "calib.csv", n=600)
    models = {0: em.helper_mlp(d / "k0.onnx", opset=13, sizes=(18, 32, 16, 3))}
    for k in (1, 2):
        models[k] = em.memory_mlp(d / f"k{k}.onnx", k, seed=k)[0]
    return em.policy_builder(d, models, calib)


def _sensors(rng: np.random.Generator, n: int, raw: bool) -> np.ndarray:
    """Walls close enough for the shield to act, some far rows, a few out-of-domain values."""
    s = np.c_[rng.uniform(0, 120, (n, 17)), rng.uniform(-180, 180, n)]
    s[::5, :17] = rng.uniform(0, 500, (len(s[::5]), 17))
    s[::11, 3] = -7.0
    s[::13, 17] = 250.0
    if raw:
        r = emu.raw_from_f32(s)[0]
        r[::17, 5] = 900  # beyond d_max: clamped by the network entry, as given to the shield (clamp 4096)
        return r.astype(np.int16)
    s = s.astype(np.float32)
    s[::19, 2] = np.nan
    return s


def _reference(pol: Policy, mem: np.ndarray, x: np.ndarray, states: np.ndarray, shield: dict | None):
    """(actions, probs_q16, new mem, new states) the step must give."""
    if pol.dtype != "float32":
        return emu.step_sample(pol.qm, mem, x, states, None if shield is None else WorldShield(**shield))
    full = np.c_[x, emu.memory_onehot(mem, pol.n_prev)[0]].astype(np.float32)  # the step's input vector
    _, out = pol.forward_f32(full)
    act, probs, new = np.empty(len(x), np.int64), np.empty((len(x), 3), np.int64), states.copy()
    for i in range(len(x)):
        rng = PRNGState(int(states[i]))
        a, p = pol.sample_f32(full[i:i + 1], rng)
        act[i], probs[i], new[i] = a[0], p[0], rng.value
    if shield is not None:
        act = shield_action(ranges_px(x), act, out[:, 1] >= out[:, 2], **shield)
    return act, probs, emu.memory_shift(mem, act, pol.n_prev), new


def _drive(pol: Policy, entry: str, shield: dict | None, seed: int, n_robots: int = 24, n_steps: int = 60):
    """Robots in sequence through the C step (episodes restart at random: memory reset, the state runs on)
    and through the reference from the same starting states; asserts equal actions, probabilities,
    memories and states after every step. -> counts, final states, final memories."""
    rng = np.random.default_rng(seed)
    sh = None if shield is None else Shield(**shield)
    mem_c, mem_r = pol.memory(n_robots), emu.memory_reset(n_robots, pol.n_prev)
    st_c = prng_states(seed, range(n_robots))
    st_r, st_0 = st_c.copy(), st_c.copy()
    stats = {"vetoed": 0, "not_argmax": 0, "steps": 0}
    for t in range(n_steps):
        restart = rng.random(n_robots) < 0.05
        mem_c.reset(restart)
        mem_r[restart] = MEM_NONE
        x = _sensors(rng, n_robots, raw=entry == "raw")
        full = np.c_[x, emu.memory_onehot(mem_r, pol.n_prev)[0]]
        argmax = (pol.forward_raw(full) if entry == "raw" else pol.forward_f32(full.astype(np.float32)))[0]
        if entry == "raw":
            a_c, p_c = pol.step_sample_raw(mem_c, x, st_c, sh, probs=True)
        else:
            a_c, p_c = pol.step_sample_f32_batch(mem_c, x, st_c, sh, probs=True)
        a_r, p_r, mem_next, st_next = _reference(pol, mem_r, x, st_r, shield)
        if shield is not None:
            stats["vetoed"] += int(np.sum(_reference(pol, mem_r, x, st_r, None)[0] != a_r))
        mem_r, st_r = mem_next, st_next
        where = f"{pol.dtype} k{pol.n_prev} {entry} shield={shield is not None} step {t}"
        np.testing.assert_array_equal(a_c, a_r, err_msg=where)
        np.testing.assert_array_equal(p_c, p_r, err_msg=where)
        np.testing.assert_array_equal(mem_c.prev, mem_r, err_msg=where)
        np.testing.assert_array_equal(st_c, st_r, err_msg=where)
        stats["not_argmax"] += int(np.sum(a_c != argmax))
        stats["steps"] += n_robots
    for _ in range(n_steps):  # exactly one xorshift32 step per decision of every robot
        st_0 = emu.xorshift32(st_0).astype(np.uint32)
    np.testing.assert_array_equal(st_c, st_0)
    return stats, st_c, mem_c.prev.copy()


@pytest.mark.parametrize("dtype,k", BUILDS)
@pytest.mark.parametrize("shielded", [False, True])
def test_sampled_step_equals_reference(fw, dtype, k, shielded):
    pol = fw(dtype, k)
    assert pol.n_prev == k
    shield = SHIELD if shielded else None
    entries = ["f32", "raw"] if dtype != "float32" else ["f32"]
    for entry in entries:
        stats, _, mem = _drive(pol, entry, shield, seed=3 + k)
        assert stats["not_argmax"] > stats["steps"] // 50, stats  # it samples: not the argmax step
        if shielded:
            assert stats["vetoed"] > stats["steps"] // 50, stats  # the shield acted on drawn aheads
        assert np.all(mem[:, 0] < 3)  # the memory records actions (memoryless builds too: prev[0])


def test_the_comparison_can_fail(fw):
    """Another seed gives another stream, and a reference that remembers the drawn (not the executed)
    action, or that shields before drawing, differs from the C: the test above would catch either."""
    pol = fw("int8", 1)
    rng = np.random.default_rng(0)
    x = _sensors(rng, 400, raw=False)
    mem = pol.memory(400)
    mem.prev[:] = rng.choice([0, 1, 2, MEM_NONE], size=mem.prev.shape).astype(np.uint8)
    m0 = mem.prev.copy()
    st = prng_states(0, range(400))
    a_c = pol.step_sample_f32_batch(mem, x, st, Shield(**SHIELD))
    a_r, _, mem_r, st_r = emu.step_sample(pol.qm, m0, x, prng_states(0, range(400)), WorldShield(**SHIELD))
    np.testing.assert_array_equal(a_c, a_r)
    np.testing.assert_array_equal(st, st_r)
    np.testing.assert_array_equal(mem.prev, mem_r)
    a_other, _, _, _ = emu.step_sample(pol.qm, m0, x, prng_states(1, range(400)), WorldShield(**SHIELD))
    assert np.mean(a_other != a_c) > 0.1
    a_drawn, _, mem_drawn, _ = emu.step_sample(pol.qm, m0, x, prng_states(0, range(400)), None)
    assert np.any(mem_drawn[:, 0] != mem.prev[:, 0])  # remembering the drawn action would be caught
    full = np.c_[x, emu.memory_onehot(m0, 1)[0]].astype(np.float32)
    a_net, out = pol.forward_f32(full)
    shield_first = shield_action(ranges_px(x), a_net, out[:, 1] >= out[:, 2], **SHIELD)
    assert np.any(shield_first != a_c)  # (shielding the argmax is not what the sampled step does)


@pytest.mark.parametrize("k", [1, 0])
def test_single_row_entries_errors_and_nothing_written(fw, k):
    pol = fw("int8", k)
    L, w = pol.lib, max(k, 1)
    rng = np.random.default_rng(1)
    x = _sensors(rng, 8, raw=False)
    mem = pol.memory(8)
    st = prng_states(5, range(8))
    m0, s0 = mem.prev.copy(), st.copy()
    a_b, p_b = pol.step_sample_f32_batch(mem, x, st, Shield(**SHIELD), probs=True)
    # the single-row float entry gives row i of the batch
    sh = Shield(**SHIELD)
    for i in range(8):
        m = (C.c_uint8 * w)(*m0[i])
        s = C.c_uint32(int(s0[i]))
        a, p = C.c_uint8(0xEE), (C.c_uint32 * 3)()
        xi = np.ascontiguousarray(x[i])
        assert L.policy_step_sample_f32(m, C.byref(sh), xi.ctypes.data_as(C.POINTER(C.c_float)), C.byref(s),
                                        C.byref(a), p) in (0, 1)
        assert (a.value, list(p), list(m), s.value) == (a_b[i], p_b[i].tolist(), mem.prev[i].tolist(), st[i])
    # a zero state anywhere: POLICY_ERR_RNG_STATE, no row computed, nothing written
    m1, s1 = mem.prev.copy(), st.copy()
    bad = st.copy()
    bad[5] = 0
    with pytest.raises(PolicyStatusError) as e:
        pol.step_sample_f32_batch(mem, x, bad)
    assert e.value.status == 3 and e.value.function == "policy_step_sample_f32_batch"
    np.testing.assert_array_equal(mem.prev, m1)
    np.testing.assert_array_equal(bad[:5], s1[:5])
    with pytest.raises(PolicyStatusError) as e:
        pol.step_sample_raw(mem, emu.raw_from_f32(x)[0], np.zeros(8, np.uint32))
    assert e.value.status == 3 and e.value.function == "policy_step_sample_raw"
    np.testing.assert_array_equal(mem.prev, m1)
    # NULL pointers: POLICY_ERR_NULL, nothing written; the shield is optional
    act, mb, s16 = (C.c_uint8 * 1)(0xEE), (C.c_uint8 * w)(*([1] * w)), (C.c_int16 * 18)(*([300] * 18))
    one = C.c_uint32(9)
    assert L.policy_step_sample_raw(None, None, s16, C.byref(one), act, None) == 2
    assert L.policy_step_sample_raw(mb, None, None, C.byref(one), act, None) == 2
    assert L.policy_step_sample_raw(mb, None, s16, None, act, None) == 2
    assert L.policy_step_sample_raw(mb, None, s16, C.byref(one), None, None) == 2
    assert act[0] == 0xEE and list(mb) == [1] * w and one.value == 9
    zero = C.c_uint32(0)
    assert L.policy_step_sample_raw(mb, None, s16, C.byref(zero), act, None) == 3 and act[0] == 0xEE
    assert L.policy_step_sample_raw(mb, None, s16, C.byref(one), act, None) == 0
    assert act[0] < 3 and mb[0] == act[0] and one.value == int(emu.xorshift32(9))
    assert L.policy_step_sample_f32_batch(None, None, None, 0, None, None, None) == 0
    # binding argument checks
    with pytest.raises(TypeError, match="uint32"):
        pol.step_sample_f32_batch(pol.memory(2), x[:2], [1, 2])
    with pytest.raises(ValueError, match=r"\(3,\)"):
        pol.step_sample_f32_batch(pol.memory(3), x[:3], prng_states(0, range(2)))
    # a library built before the stochastic step still loads; its sampled step says to rebuild
    pol._missing = ["policy_step_sample_f32_batch"]
    try:
        with pytest.raises(BindingError, match="predates the stochastic step"):
            CSampledPolicy(pol)
        with pytest.raises(BindingError, match="make export"):
            pol.step_sample_f32_batch(pol.memory(1), x[:1], prng_states(0, range(1)))
    finally:
        pol._missing = []


def test_seed_rule_and_closed_loop_policy(fw):
    """CSampledPolicy: seeded per slot at each reset, reproducible, another seed drives otherwise;
    with idx only the running slots draw (the others keep their state and memory)."""
    from world.sim import rollout_batch
    from world.world import RobotConfig
    from world.generate import generate_world

    assert prng_seed(0, 0) == prng_seed(0, 0) != prng_seed(0, 1) != prng_seed(1, 0)
    assert all(prng_seed(s, i) != 0 for s in range(3) for i in range(50))
    pol = fw("int8", 1)
    robot = RobotConfig(max_steps=120)
    world = generate_world(np.random.SeedSequence([0, 2]), robot=robot)
    starts = np.repeat(world.start[None, :], 4, axis=0)
    runs = {}
    for seed in (0, 0, 1):
        cp = CSampledPolicy(pol, Shield(**SHIELD), seed=seed)
        cp.reset(4)
        np.testing.assert_array_equal(cp.states, prng_states(seed, range(4)))
        runs.setdefault(seed, []).append(rollout_batch(world, cp, starts, robot)["actions"])
    same = lambda a, b: all(np.array_equal(x, y) for x, y in zip(a, b))  # noqa: E731
    assert same(runs[0][0], runs[0][1]) and not same(runs[0][0], runs[1][0])
    # the four robots start alike but draw from their own streams
    assert len({tuple(a[:40].tolist()) for a in runs[0][0]}) > 1
    cp = CSampledPolicy(pol, None, seed=3)
    cp.reset(3, seeds=[7, 8, 9])
    obs = np.c_[np.full((3, 17), 300.0), np.zeros(3)]
    cp(None, obs[:2], np.array([0, 2]))
    assert cp.states[1] == 8 and cp.mem.prev[1, 0] == MEM_NONE
    assert cp.states[0] == int(emu.xorshift32(7)) and cp.states[2] == int(emu.xorshift32(9))
    with pytest.raises(ValueError, match="2 seeds for 3 robots"):
        cp.reset(3, seeds=[1, 2])
