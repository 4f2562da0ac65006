"""Rounding primitives: the numpy emulator vs hand values at the edges, and the C twins vs numpy."""
from __future__ import annotations

import ctypes
import subprocess
from pathlib import Path

import numpy as np
import pytest

from export import emulator as emu

REPO = Path(__file__).resolve().parent.parent
MIN, MAX = emu.INT32_MIN, emu.INT32_MAX


def test_srdhm_hand_values():
    assert emu.srdhm(MIN, MIN) == MAX  # the one overflow saturates
    assert emu.srdhm(MAX, MAX) == MAX - 1  # (2^31-1)^2 / 2^31 = 2^31 - 2 + 2^-31 -> 2^31 - 2
    assert emu.srdhm(MIN, MAX) == MIN + 1
    assert emu.srdhm(1 << 30, 1 << 30) == 1 << 29  # 0.5 * 0.5 = 0.25
    assert emu.srdhm(1, 1 << 30) == 1  # 0.5 rounds up (ties toward +inf)
    assert emu.srdhm(-1, 1 << 30) == 0  # -0.5 rounds up to 0
    assert emu.srdhm(3, 1 << 30) == 2  # 1.5 -> 2
    assert emu.srdhm(-3, 1 << 30) == -1  # -1.5 -> -1
    assert emu.srdhm(0, MIN) == 0


def test_srdhm_equals_gemmlowp_nudge_form():
    rng = np.random.default_rng(0)
    a = rng.integers(MIN, MAX, 20000, endpoint=True)
    b = rng.integers(MIN, MAX, 20000, endpoint=True)
    a[:4], b[:4] = [MIN, MAX, MIN, 7], [MIN, MAX, 1 << 30, MIN]
    ab = [int(x) * int(y) for x, y in zip(a, b)]
    ref = []
    for x, y, p in zip(a, b, ab):
        if x == MIN and y == MIN:
            ref.append(MAX)
            continue
        nudge = (1 << 30) if p >= 0 else 1 - (1 << 30)
        q = abs(p + nudge) // (1 << 31)  # C truncating division
        ref.append(q if p + nudge >= 0 else -q)
    assert np.array_equal(emu.srdhm(a, b), np.array(ref))


def test_rdbpot_hand_values():
    assert emu.rdbpot(5, 1) == 3 and emu.rdbpot(-5, 1) == -3  # ties away from zero
    assert emu.rdbpot(3, 1) == 2 and emu.rdbpot(-3, 1) == -2
    assert emu.rdbpot(4, 1) == 2 and emu.rdbpot(-4, 1) == -2
    assert emu.rdbpot(7, 0) == 7 and emu.rdbpot(MIN, 0) == MIN  # shift 0 is the identity
    assert emu.rdbpot(MAX, 31) == 1 and emu.rdbpot(MIN, 31) == -1  # +-1.0 -> +-1
    assert emu.rdbpot(1 << 30, 31) == 1 and emu.rdbpot(-(1 << 30), 31) == -1  # +-0.5: away from zero
    assert emu.rdbpot((1 << 30) - 1, 31) == 0 and emu.rdbpot(-(1 << 30) + 1, 31) == 0


def test_quantize_multiplier_edges():
    assert emu.quantize_multiplier(0.0) == (0, 0)
    assert emu.quantize_multiplier(1.0) == (1 << 30, 1)
    assert emu.quantize_multiplier(0.5) == (1 << 30, 0)
    M, e = emu.quantize_multiplier(1.0 - 2.0 ** -40)  # rounds up to 2^31 -> halved, e + 1
    assert (M, e) == (1 << 30, 1)
    assert emu.quantize_multiplier(2.0 ** -40) == (0, 0)  # e < -31 flushes to zero
    assert emu.quantize_multiplier(-0.75) == (-(3 << 29), 0)
    for r in (0.2291667, 1e-3, 3.7, 0.999):
        M, e = emu.quantize_multiplier(r)
        assert abs(M * 2.0 ** (e - 31) - r) <= r * 2.0 ** -30


def test_mbqm_double_vs_single_and_real():
    rng = np.random.default_rng(1)
    x = rng.integers(-(1 << 24), 1 << 24, 50000)
    for r in (0.2291667, 0.00390625, 0.7, 1.9):
        M, e = emu.quantize_multiplier(r)
        d = emu.mbqm(x, M, e, "double")
        s = emu.mbqm(x, M, e, "single")
        assert np.abs(d - x * r).max() <= 1.0 and np.abs(s - x * r).max() <= 0.5 + 1e-3
        assert np.abs(d - s).max() <= 1  # the two differ by at most one LSB
    # exact powers of two are exact in both (the input scaling relies on it)
    for k in range(0, 7):
        assert np.array_equal(emu.mbqm(x[:1000] >> 8, 1 << 30, k + 1, "double"), (x[:1000] >> 8) << k)
        assert np.array_equal(emu.mbqm(x[:1000] >> 8, 1 << 30, k + 1, "single"), (x[:1000] >> 8) << k)


SHIM = r"""
#include <stdint.h>
#define POLICY_ROUNDING_SINGLE MODE
#include "policy_rescale.h"
int32_t t_srdhm(int32_t a, int32_t b) { return policy_srdhm(a, b); }
int32_t t_rdbpot(int32_t x, int32_t e) { return policy_rdbpot(x, e); }
int32_t t_mbqm(int32_t x, int32_t m, int32_t e) { return policy_mbqm(x, m, e); }
"""


@pytest.fixture(scope="module", params=["double", "single"])
def cshim(request, tmp_path_factory):
    d = tmp_path_factory.mktemp("shim")
    src = d / "shim.c"
    src.write_text(SHIM.replace("MODE", "1" if request.param == "single" else "0"))
    so = d / "shim.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror",
                    "-Wno-missing-prototypes", "-fPIC", "-shared", "-I", str(REPO / "firmware_c"), "-o", str(so),
                    str(src)], check=True)
    lib = ctypes.CDLL(str(so))
    for f, n in (("t_srdhm", 2), ("t_rdbpot", 2), ("t_mbqm", 3)):
        getattr(lib, f).argtypes = [ctypes.c_int32] * n
        getattr(lib, f).restype = ctypes.c_int32
    return request.param, lib


def test_c_primitives_equal_numpy(cshim):
    rounding, lib = cshim
    rng = np.random.default_rng(2)
    edges = [MIN, MIN + 1, -1, 0, 1, MAX - 1, MAX, 1 << 30, -(1 << 30)]
    a = np.concatenate([edges, rng.integers(MIN, MAX, 3000, endpoint=True)])
    b = np.concatenate([edges[::-1], rng.integers(MIN, MAX, 3000, endpoint=True)])
    for x, y in zip(a, b):
        assert lib.t_srdhm(int(x), int(y)) == int(emu.srdhm(x, y)), (x, y)
    for x in a[:1500]:
        for e in (0, 1, 7, 30, 31):
            assert lib.t_rdbpot(int(x), e) == int(emu.rdbpot(x, e)), (x, e)
    for r in (0.2291667, 3e-4, 0.9, 1.5, 1e-9):
        M, e = emu.quantize_multiplier(r)
        xs = rng.integers(-(1 << 20), 1 << 20, 2000)
        want = emu.mbqm(xs, M, e, rounding)
        got = [lib.t_mbqm(int(x), M, e) for x in xs]
        assert np.array_equal(np.array(got), want), (r, rounding)
