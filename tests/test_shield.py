"""The ahead shield: firmware_c/policy_shield.h vs its spec world/shield.py, and its geometry."""
import ctypes
import subprocess

import numpy as np
import pytest

from world.shield import AHEAD, LEFT, RIGHT, ahead_clear, ranges_px, shield_action

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


class Shield(ctypes.Structure):
    _fields_ = [("step_px", ctypes.c_int16), ("radius_px", ctypes.c_int16), ("margin_px", ctypes.c_int16)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    d = tmp_path_factory.mktemp("shield")
    so, src = d / "libshield.so", d / "shield_so.c"
    src.write_text('#include "policy_shield.h"\n'  # exported wrappers around the header-only functions
                   "int shield_clear(const policy_shield_t *s, const int16_t *r);\n"
                   "uint8_t shield_apply(const policy_shield_t *s, const int16_t *r, uint8_t a, int l);\n"
                   "int shield_clear(const policy_shield_t *s, const int16_t *r) { return policy_shield_ahead_clear(s, r); }\n"
                   "uint8_t shield_apply(const policy_shield_t *s, const int16_t *r, uint8_t a, int l) "
                   "{ return policy_shield_apply(s, r, a, l); }\n")
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Wvla",
                    "-Werror", "-shared", "-fPIC", "-I", str(ROOT / "firmware_c"), "-o", str(so), str(src)], check=True)
    L = ctypes.CDLL(str(so))
    L.shield_clear.argtypes = [ctypes.POINTER(Shield), ctypes.POINTER(ctypes.c_int16)]
    L.shield_clear.restype = ctypes.c_int
    L.shield_apply.argtypes = [ctypes.POINTER(Shield), ctypes.POINTER(ctypes.c_int16), ctypes.c_uint8, ctypes.c_int]
    L.shield_apply.restype = ctypes.c_uint8
    return L


def test_c_equals_the_spec_bit_for_bit(lib):
    rng = np.random.default_rng(0)
    R = np.concatenate([rng.integers(0, 501, (20000, 17)), rng.integers(10, 120, (20000, 17)),
                        rng.integers(-32768, 32768, (2000, 17))]).astype(np.int16)
    for cfg in ((10, 12, 2), (10, 12, 0), (5, 20, 7)):
        s = Shield(*cfg)
        want = ahead_clear(R, *cfg)
        got = np.array([lib.shield_clear(ctypes.byref(s), r.ctypes.data_as(ctypes.POINTER(ctypes.c_int16)))
                        for r in R])
        np.testing.assert_array_equal(got.astype(bool), want)
        assert 0.05 < want.mean() < 0.95  # both answers occur
        acts = rng.integers(0, 3, len(R))
        pl = rng.integers(0, 2, len(R))
        want_a = shield_action(R, acts, pl, *cfg)
        got_a = np.array([lib.shield_apply(ctypes.byref(s), r.ctypes.data_as(ctypes.POINTER(ctypes.c_int16)),
                                                  int(a), int(p)) for r, a, p in zip(R[:5000], acts, pl)])
        np.testing.assert_array_equal(got_a, want_a[:5000])


def test_geometry():
    free = np.full((1, 17), 500)
    assert ahead_clear(free).all()
    front = free.copy()
    front[0, 8] = 22  # a wall 22 px ahead: after 10 px it is 12 px from the centre (= radius)
    assert not ahead_clear(front).any()
    front[0, 8] = 25  # 15 px after the step: clear with margin 2 (> 14)
    assert ahead_clear(front).all()
    side = free.copy()
    side[0, 0] = side[0, 16] = 15  # walls at the sides: stepping ahead moves away from them
    assert ahead_clear(side).all()
    assert shield_action(front * 0 + 5, [AHEAD, LEFT, RIGHT], [1, 0, 0]).tolist() == [LEFT, LEFT, RIGHT]
    assert shield_action(np.full((3, 17), 5), [AHEAD] * 3, [1, 0, 1]).tolist() == [LEFT, RIGHT, LEFT]


def test_float_ranges_round_like_the_float_entry():
    obs = np.array([[0.49, 0.5, 1.5, 499.6, 600.0, -3.0, np.nan] + [10.0] * 10 + [0.0]])
    assert ranges_px(obs)[0, :7].tolist() == [0, 1, 2, 500, 500, 0, 0]


def test_c_equals_the_spec_at_extreme_parameters(lib):
    """|radius + margin| near the hit points' largest distance (beam 8 at 4096 px with step -32768:
    36,864 px), both signs, around the clamp of the C's square (46,341) and at the int16 ends."""
    rng = np.random.default_rng(1)
    R = np.concatenate([rng.integers(-32768, 32768, (3000, 17)), rng.integers(3000, 4097, (3000, 17))])
    R[:, 8] = np.where(np.arange(len(R)) % 3 == 0, 4096, R[:, 8])
    R = R.astype(np.int16)
    cfgs = [(-32768, 32767, 4097), (-32768, 32767, 4096), (-32768, -32768, -4096), (-32768, -32768, -4095),
            (-32768, 20000, 16864), (-32768, -20000, -16863), (0, 23170, 23170), (0, 23170, 23171),
            (0, -23171, -23171), (10, 32767, 32767), (10, -32768, -32768), (32767, 0, 0), (-32768, 0, 1)]
    seen = set()
    for cfg in cfgs:
        s = Shield(*cfg)
        want = ahead_clear(R, *cfg)
        got = np.array([lib.shield_clear(ctypes.byref(s), r.ctypes.data_as(ctypes.POINTER(ctypes.c_int16)))
                        for r in R])
        np.testing.assert_array_equal(got.astype(bool), want, err_msg=str(cfg))
        seen.update(want.tolist())
    assert seen == {True, False}
