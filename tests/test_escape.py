"""The stall escape: firmware_c/policy_escape.h + policy_step_escape_raw / _f32_batch against their
spec world/escape.py composed with the argmax and the stochastic step entries (bit for bit), for a
short-memory and a memoryless model, int8 / int16 / float32, with and without the shield."""
from __future__ import annotations

import ctypes as C
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export_models as em  # noqa: E402

from world.config import AHEAD  # noqa: E402
from world.escape import DEFAULT_ESCAPE, Escape  # noqa: E402
from host_sim.binding import (ESCAPE_STATE, BindingError, CEscapePolicy, EscapeParams,  # noqa: E402
                              PolicyMemory, PolicyStatusError, Shield, escape_states, prng_states)

SHIELD = {"step_px": 10, "radius_px": 12, "margin_px": 4}
BUILDS = [("int8", 1), ("float32", 1), ("int16", 0)]


@pytest.fixture(scope="module")
def fw(tmp_path_factory):
    d = tmp_path_factory.mktemp("escape")
    calib = em.write_calib_csv(d / "calib.csv", n=600)
    models = {0: em.helper_mlp(d / "k0.onnx", opset=13, sizes=(18, 32, 16, 3)),
              1: em.memory_mlp(d / "k1.onnx", 1, seed=6)[0]}  # seed 6: a net that mostly turns (stalls)
    return em.policy_builder(d, models, calib)


def test_spec_opens_a_window_after_a_stall_and_counts_it_down():
    esc = Escape(after=3, span=2)
    stall, left = np.array([0]), np.array([0])
    seen = []
    for a in [1, 2, 1, 0, 1, 1, 1, 2, 2, 1]:  # three non-ahead in a row open a window of 2 draws
        drew = esc.drawing(left)
        stall, left = esc.next(stall, left, drew, np.array([a]))
        seen.append((bool(drew[0]), int(stall[0]), int(left[0])))
    assert seen == [(False, 1, 0), (False, 2, 0), (False, 0, 2), (True, 0, 1), (True, 1, 0), (False, 2, 0),
                    (False, 0, 2), (True, 1, 1), (True, 2, 0), (False, 0, 2)]
    # span 0: never a window; the stall count saturates at 65535
    s, l_ = Escape(after=1, span=0).next(np.array([65535]), np.array([0]), np.array([False]), np.array([1]))
    assert (int(s[0]), int(l_[0])) == (65535, 0)
    with pytest.raises(ValueError, match="span=-1"):
        Escape(span=-1)
    with pytest.raises(ValueError, match="after=70000"):
        Escape(after=70000)
    assert DEFAULT_ESCAPE.params() == {"after": 18, "span": 30}


def _step_reference(pol, entry, mem, x, st, esc: Escape, shield):
    """The escape step composed of the argmax / stochastic step entries and world.escape (in place)."""
    drew = esc.drawing(st["left"])
    act = np.empty(len(x), np.int64)
    for m, draw in ((~drew, False), (drew, True)):
        if not m.any():
            continue
        sub = PolicyMemory(int(m.sum()), pol.n_prev)
        sub.prev[:] = mem.prev[m]
        xs = np.ascontiguousarray(x[m])
        if draw:
            rs = np.ascontiguousarray(st["rng"][m])
            act[m] = (pol.step_sample_raw if entry == "raw" else pol.step_sample_f32_batch)(sub, xs, rs, shield)
            st["rng"][m] = rs
        elif entry == "raw":
            act[m] = pol.step_raw(sub, xs, shield)
        else:
            act[m] = pol.step_f32_batch(sub, xs, shield)
        mem.prev[m] = sub.prev
    stall, left = esc.next(st["stall"], st["left"], drew, act)
    st["stall"], st["left"] = stall, left
    return act, drew


def _sensors(rng, n, raw):
    s = np.c_[rng.uniform(0, 150, (n, 17)), rng.uniform(-180, 180, n)]
    s[::4, :17] = rng.uniform(0, 500, (len(s[::4]), 17))
    return s.round().astype(np.int16) if raw else s.astype(np.float32)


@pytest.mark.parametrize("dtype,k", BUILDS)
@pytest.mark.parametrize("shielded", [False, True])
def test_escape_step_equals_its_composition(fw, dtype, k, shielded):
    pol = fw(dtype, k)
    sh = Shield(**SHIELD) if shielded else None
    esc = Escape(after=3, span=4)
    ep = EscapeParams(**esc.params())
    for entry in (["f32", "raw"] if dtype != "float32" else ["f32"]):
        rng = np.random.default_rng(7 + k)
        n = 16
        mem_c, mem_r = pol.memory(n), pol.memory(n)
        st_c = escape_states(5, range(n))
        st_r = st_c.copy()
        drawn = opened = 0
        for t in range(80):
            x = _sensors(rng, n, entry == "raw")
            a_c = (pol.step_escape_raw if entry == "raw" else pol.step_escape_f32_batch)(mem_c, x, st_c, ep, sh)
            before = st_r["left"].copy()
            a_r, drew = _step_reference(pol, entry, mem_r, x, st_r, esc, sh)
            where = f"{dtype} k{k} {entry} shield={shielded} step {t}"
            np.testing.assert_array_equal(a_c, a_r, err_msg=where)
            np.testing.assert_array_equal(mem_c.prev, mem_r.prev, err_msg=where)
            for f in ("rng", "stall", "left"):
                np.testing.assert_array_equal(st_c[f], st_r[f], err_msg=f"{where} {f}")
            drawn += int(drew.sum())
            opened += int(np.sum((before == 0) & (st_r["left"] == esc.span)))
        assert drawn > 100 and opened > 20, (drawn, opened)  # windows open and their decisions are drawn


def test_span_zero_is_the_argmax_step_and_a_window_changes_decisions(fw):
    pol = fw("int8", 1)
    rng = np.random.default_rng(3)
    n, sh = 32, Shield(**SHIELD)
    mem_e, mem_a, mem_d = pol.memory(n), pol.memory(n), pol.memory(n)
    st0, std = escape_states(1, range(n)), escape_states(1, range(n))
    rng0 = st0["rng"].copy()
    differ = 0
    for _ in range(40):
        x = _sensors(rng, n, False)
        a_e = pol.step_escape_f32_batch(mem_e, x, st0, EscapeParams(after=1, span=0), sh)
        np.testing.assert_array_equal(a_e, pol.step_f32_batch(mem_a, x, sh))
        differ += int(np.sum(pol.step_escape_f32_batch(mem_d, x, std, EscapeParams(after=1, span=5), sh) != a_e))
    np.testing.assert_array_equal(st0["rng"], rng0)  # no draw, no state step
    assert np.all(st0["left"] == 0) and differ > 0  # with windows the decisions are not all the argmax's


def test_errors_name_the_bad_argument_and_write_nothing(fw):
    pol = fw("int8", 1)
    mem = pol.memory(2)
    x = _sensors(np.random.default_rng(0), 2, False)
    st = escape_states(0, range(2))
    st["rng"][1] = 0
    before = (mem.prev.copy(), st.copy())
    with pytest.raises(PolicyStatusError, match="RNG_STATE"):
        pol.step_escape_f32_batch(mem, x, st, EscapeParams())
    np.testing.assert_array_equal(mem.prev, before[0])
    assert st.tobytes() == before[1].tobytes()
    with pytest.raises(TypeError, match="ESCAPE_STATE"):
        pol.step_escape_f32_batch(mem, x, np.zeros(2, np.uint32), EscapeParams())
    with pytest.raises(ValueError, match="span=70000"):
        EscapeParams(span=70000)
    # the C entries themselves: NULL escape / state -> POLICY_ERR_NULL, a zero rng -> POLICY_ERR_RNG_STATE
    L = pol.lib
    s1 = np.zeros(1, ESCAPE_STATE)
    s1["rng"] = 9
    raw = np.zeros(18, np.int16)
    a = C.c_uint8(7)
    m8 = mem.prev[0].ctypes.data_as(C.POINTER(C.c_uint8))
    r16 = raw.ctypes.data_as(C.POINTER(C.c_int16))
    assert L.policy_step_escape_raw(m8, None, None, s1.ctypes.data, r16, C.byref(a)) == 2
    assert L.policy_step_escape_raw(m8, None, C.byref(EscapeParams()), None, r16, C.byref(a)) == 2
    s1["rng"] = 0
    assert L.policy_step_escape_raw(m8, None, C.byref(EscapeParams()), s1.ctypes.data, r16, C.byref(a)) == 3
    assert a.value == 7 and int(s1["stall"][0]) == 0


def test_closed_loop_policy_resets_states_per_batch(fw):
    pol = CEscapePolicy(fw("int8", 1), Shield(**SHIELD), EscapeParams(after=2, span=3), seed=4)
    pol.reset(5)
    np.testing.assert_array_equal(pol.states["rng"], prng_states(4, range(5)))
    x = _sensors(np.random.default_rng(1), 5, False)
    a = pol(None, x)
    assert a.shape == (5,) and set(a.tolist()) <= {0, 1, 2}
    a2 = pol(None, x[[1, 3]], np.array([1, 3]))  # a subset steps; the others keep their states
    assert a2.shape == (2,)
    pol.reset(2, seeds=[11, 12])
    assert pol.states["rng"].tolist() == [11, 12] and pol.states["left"].tolist() == [0, 0]
    with pytest.raises(ValueError, match="3 seeds for 2"):
        pol.reset(2, seeds=[1, 2, 3])
    assert AHEAD == 0  # the C's "ahead" (policy_escape_next tests executed == 0)


def test_an_old_library_says_to_rebuild(fw):
    pol = fw("int8", 1)
    missing = pol._missing_escape
    pol._missing_escape = ["policy_step_escape_raw"]
    try:
        with pytest.raises(BindingError, match="predates the escape step"):
            pol.check_step_escape()
    finally:
        pol._missing_escape = missing
