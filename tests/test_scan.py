"""The scan adapter (firmware_c/policy_scan.c) vs its numpy twin (export/scan.py), and what the twin means.

C vs twin: a set exported here from a tiny model (int8: the integer entry, its header's min rule;
float32: the float entry) plus policy_scan.c compiled with the nearest rule, on random 270 / 360 deg
scans of 270..1080 rays with NaN / inf / out-of-range rays (host_sim.scan_parity's generator; the
100,000-scan version is `python -m host_sim.scan_parity`). Properties (hypothesis): what each rule
computes, stated without the twin's code: ranges, codes, sectors, rotation, phi within 1 cdeg.
"""
from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tests.export_models as em
from export import scan as tw
from export.build import export
from host_sim.scan_parity import _Cfg, ScanLib, build_scan_lib, check, header_rule

ROOT = Path(__file__).resolve().parent.parent
SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def libs(tmp_path_factory):
    d = tmp_path_factory.mktemp("scan")
    model = em.helper_mlp(d / "m.onnx", opset=13, variant="gemm", sizes=(18, 16, 3))
    calib = em.write_calib_csv(d / "calib.csv", n=300)
    out = {}
    for dt in ("int8", "float32"):
        export(model, dt, "double", calib, d / dt, eval_tool=False)
        out[dt] = ScanLib(d / dt / "libpolicy.so")
        out[f"{dt}-dir"] = d / dt
    out["int8-nearest"] = ScanLib(build_scan_lib(d / "int8", "nearest", d / "nearest"))
    out["float32-nearest"] = ScanLib(build_scan_lib(d / "float32", "nearest", d / "nearest-f32"))
    return out


# ---------------------------------------------------------------- C vs twin

@pytest.mark.parametrize("which,rule,entry", [("int8", "min", "raw"), ("int8-nearest", "nearest", "raw"),
                                              ("float32", "min", "f32"), ("float32-nearest", "nearest", "f32"),
                                              ("float32", "min", "raw")])
def test_c_equals_twin_on_random_scans(libs, which, rule, entry):
    res = check(libs[which], rule, entry, n_scans=600, seed=11, batch=200)
    for span, r in res.items():
        assert r["identical"] == r["scans"], r["first_difference"]
        assert r["with_empty_beams"] > 0 and r["sanitized"] > r["with_empty_beams"] // 2  # the hostile cases ran


def test_header_carries_the_sector_rule_and_the_c_follows_it(libs, tmp_path):
    assert header_rule(libs["int8-dir"] / "policy_weights.h") == "min"
    # one ray per sector edge case: two rays in beam 8's sector, the nearer-to-centre one is farther away
    cfg_am, cfg_inc = tw.bam_from_deg(-4.0), tw.bam_from_deg(3.0)  # rays at -4, -1 deg
    r = np.array([[1000, 3000]], dtype=np.uint16)
    for lib, rule, want in ((libs["int8"], "min", 100), (libs["int8-nearest"], "nearest", 300)):
        s, _, _ = lib.raw(r, [cfg_am], [cfg_inc], [0], [5000], [0], [1000], [0])
        assert s[0, 8] == want, (rule, s[0].tolist())
    # the export option writes the other rule into the header
    model = em.helper_mlp(tmp_path / "m.onnx", opset=13, variant="gemm", sizes=(18, 8, 3))
    calib = em.write_calib_csv(tmp_path / "c.csv", n=200)
    export(model, "int8", "double", calib, tmp_path / "fw", eval_tool=False, scan_sector="nearest")
    assert header_rule(tmp_path / "fw" / "policy_weights.h") == "nearest"
    with pytest.raises(ValueError, match="'median'"):
        export(model, "int8", "double", calib, tmp_path / "fw2", scan_sector="median")


def test_c_atan_table_is_the_twins():
    src = (ROOT / "firmware_c" / "policy_scan.c").read_text()
    body = re.search(r"scan_atan_q3\[129\] = \{(.*?)\};", src, re.S).group(1)
    assert [int(v) for v in re.findall(r"\d+", body)] == tw.ATAN_TABLE.tolist()


def test_null_pointers(libs):
    import ctypes as C
    lib = libs["int8"].lib
    out = (C.c_int16 * 18)()
    cfg = _Cfg(0, 1 << 20, 0, 1000, 0)
    assert lib.policy_scan_raw(None, None, 0, 0, 0, out, None) == 2
    assert lib.policy_scan_raw(C.byref(cfg), None, 5, 0, 0, out, None) == 2
    assert lib.policy_scan_raw(C.byref(cfg), None, 0, 0, 0, None, None) == 2
    assert lib.policy_scan_raw(C.byref(cfg), None, 0, 1, 0, out, None) == 1  # n == 0: every beam empty


def test_parity_command_reports_and_fails_on_a_difference(libs, monkeypatch):
    # the twin with the wrong rule must be caught (the comparison can fail)
    res = check(libs["int8"], "nearest", "raw", n_scans=100, seed=3, batch=100)
    assert all(r["identical"] < r["scans"] and "differ" in r["first_difference"] for r in res.values())
    fw = libs["int8-dir"].parent
    r = subprocess.run([sys.executable, "-m", "host_sim.scan_parity", "--n", "50", "--firmware", str(fw),
                        "--out", str(fw / "sp")], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert re.search(r"int8/libpolicy.so\s+entry raw rule min\s+270 deg: 50/50 identical", r.stdout)
    assert re.search(r"float32/policy_scan.c\s+entry f32 rule nearest\s+360 deg: 50/50 identical", r.stdout)
    assert '"ok": true' in r.stdout


# ---------------------------------------------------------------- what the twin computes

def _scan(ranges, start_deg, step_deg, lo=0, hi=tw.MM_MAX, empty=0, goal=(1000, 0), sector="min"):
    r = np.asarray(ranges, dtype=np.uint16)[None, :]
    s, e, stt = tw.scan_raw(r, tw.bam_from_deg(start_deg), tw.bam_from_deg(step_deg), lo, hi, empty,
                            goal[0], goal[1], sector=sector)
    return s[0], int(e[0]), int(stt[0])


def _reference(ranges, start_deg, step_deg, lo, hi, sector):
    """Per beam, from float angles: the usable rays whose direction rounds to the beam (11.25 deg)."""
    out = []
    ang = (start_deg + step_deg * np.arange(len(ranges)) + 180.0) % 360.0 - 180.0
    for i in range(17):
        c = (i - 8) * 11.25
        vals = []
        for a, r in zip(ang, ranges):
            off = (a - c + 180.0) % 360.0 - 180.0
            if not -5.625 <= off < 5.625:
                continue
            if r == tw.NAN or (r <= tw.MM_MAX and not lo <= r <= hi):
                continue
            mm = hi if r == tw.POS_INF else 0 if r == tw.NEG_INF else int(r)
            vals.append((abs(off), mm))
        if not vals:
            out.append(None)
        elif sector == "min":
            out.append(min(v for _, v in vals))
        else:
            out.append(min(vals, key=lambda t: t[0])[1])  # min() keeps the first of equal offsets
    return out


_codes = st.one_of(st.integers(0, 70000).map(lambda v: min(v, tw.MM_MAX)), st.sampled_from([tw.NAN, tw.POS_INF, tw.NEG_INF]))


@SETTINGS
@given(ranges=st.lists(_codes, min_size=0, max_size=200), span=st.sampled_from([270.0, 360.0]),
       yaw=st.floats(-30, 30), lo=st.integers(0, 500), hi=st.integers(100, tw.MM_MAX), cw=st.booleans(),
       sector=st.sampled_from(tw.SECTORS))
def test_twin_matches_the_sector_definition(ranges, span, yaw, lo, hi, cw, sector):
    n = len(ranges)
    step = span / max(n, 1)
    # angles on a grid of 11.25/1024 deg (2^17 BAM): the float reference sees the integer's sectors exactly
    q = 11.25 / 1024
    yaw, step = round(yaw / q) * q, round(step / q) * q * (-1 if cw else 1)
    start = (span / 2 if cw else -span / 2) + yaw
    s, empty, status = _scan(ranges, start, step, lo, hi, empty=7, sector=sector)
    ref = _reference(ranges, start, step, lo, hi, sector)
    for i, v in enumerate(ref):
        if v is None:
            assert s[i] == 7 and empty >> i & 1
        else:
            assert s[i] == min((v + 5) // 10, 500) and not empty >> i & 1
    assert status == (1 if empty else 0)


@SETTINGS
@given(r=st.integers(0, tw.MM_MAX), n=st.integers(270, 1080), span=st.sampled_from([270, 360]))
def test_a_uniform_scan_reads_its_range_on_every_beam(r, n, span):
    s, empty, status = _scan([r] * n, -span / 2, span / n)
    assert empty == 0 and status == 0
    assert np.all(s[:17] == min((r + 5) // 10, 500))  # mm rounded half up to cm, clamped to d_max


def test_rrep117_codes():
    n = 1080
    base = [3000] * n
    s, _, _ = _scan([tw.POS_INF] * n, -135, 270 / n, lo=100, hi=3500)
    assert np.all(s[:17] == 350)  # +inf = no return within range_max: range_max
    s, _, _ = _scan([tw.NEG_INF] * n, -135, 270 / n, lo=100, hi=3500)
    assert np.all(s[:17] == 0)  # -inf = too close
    s, e, st_ = _scan([tw.NAN] * n, -135, 270 / n, empty=500)
    assert np.all(s[:17] == 500) and e == (1 << 17) - 1 and st_ == 1  # NaN: not used; empty beams read empty_px
    s, e, _ = _scan([50] * n, -135, 270 / n, lo=120, empty=-5)  # below range_min: discarded, empty_px clamped to 0
    assert np.all(s[:17] == 0) and e == (1 << 17) - 1
    s, e, _ = _scan(base, -135, 270 / n, hi=2000, empty=600)  # above range_max: discarded, empty_px clamped to 500
    assert np.all(s[:17] == 500) and e == (1 << 17) - 1


@SETTINGS
@given(ranges=st.lists(st.integers(0, 8000), min_size=32 * 8, max_size=32 * 8), k=st.integers(1, 31),
       sector=st.sampled_from(tw.SECTORS))
def test_rotating_a_360_scan_by_whole_sectors_shifts_the_beams(ranges, k, sector):
    # 8 rays per 11.25 deg sector; rotating the scan's start by k sectors moves ray content k beams left
    start = -180 + 11.25 / 32  # 8 rays per sector, none on an edge, no two at the same distance from a centre
    a, _, _ = _scan(ranges, start, 360 / 256, sector=sector)
    b, _, _ = _scan(ranges, start + 11.25 * k, 360 / 256, sector=sector)
    full = np.full(32, -1)
    full[[(i - 8) % 32 for i in range(17)]] = a[:17]
    rot = np.roll(full, k)
    for i in range(17):
        if rot[(i - 8) % 32] >= 0:
            assert b[i] == rot[(i - 8) % 32]


@SETTINGS
@given(ranges=st.lists(st.integers(0, 8000), min_size=300, max_size=300), j=st.integers(0, 299),
       v=st.integers(0, 8000))
def test_min_rule_is_monotone_and_nan_only_removes(ranges, j, v):
    a, _, _ = _scan(ranges, -135, 0.9)
    lower = list(ranges)
    lower[j] = min(ranges[j], v)
    b, _, _ = _scan(lower, -135, 0.9)
    assert np.all(b[:17] <= a[:17])  # a closer reading never makes a beam read farther
    gone = list(ranges)
    gone[j] = tw.NAN
    c, _, _ = _scan(gone, -135, 0.9, empty=500)
    assert np.all(c[:17] >= a[:17])  # a ray made invalid can only remove a minimum


@SETTINGS
@given(gx=st.integers(-(1 << 31), (1 << 31) - 1), gy=st.integers(-(1 << 31), (1 << 31) - 1))
def test_phi_within_one_centidegree_of_atan2(gx, gy):
    p = int(tw.phi_cdeg(gx, gy))
    assert -18000 < p <= 18000
    if gx == 0 and gy == 0:
        assert p == 0
        return
    want = math.degrees(math.atan2(gy, gx)) * 100
    d = (p - want + 18000) % 36000 - 18000
    assert abs(d) <= 1.0, (gx, gy, p, want)


def test_phi_axes_and_sign_convention():
    assert tw.phi_cdeg([1, 0, -1, 0, 5, 5, -5, -5], [0, 1, 0, -1, 5, -5, 5, -5]).tolist() == \
        [0, 9000, 18000, -9000, 4500, -4500, 13500, -13500]
    assert int(tw.phi_cdeg(-(1 << 31), -1)) == 18000  # -18000 is returned as 18000


def test_float_conversions():
    assert tw.code_f32([np.nan, np.inf, -np.inf, -0.001, 0.0, 1.25, 0.0104, 0.0106, 65.5, 65.6, 1e9]).tolist() == \
        [tw.NAN, tw.POS_INF, tw.NEG_INF, tw.NAN, 0, 1250, 10, 11, 65500, tw.MM_MAX, tw.MM_MAX]
    assert tw.limit_f32([np.nan, -1.0, np.inf], False).tolist() == [0, 0, tw.MM_MAX]
    assert tw.limit_f32([np.nan, 3.5, np.inf], True).tolist() == [tw.MM_MAX, 3500, tw.MM_MAX]
    b, ok = tw.bam_f32([0.0, np.pi / 2, -np.pi / 2, np.nan, np.inf, 1e19])
    assert ok.tolist() == [True, True, True, False, False, False]
    assert abs(int(b[1]) - (1 << 30)) < 64 and abs(int(b[2]) - 3 * (1 << 30)) < 64
    assert tw.goal_f32([np.nan, 1.0, -0.0015, 1e12]).tolist() == [0, 1000, -2, 2147483520]
    assert tw.bam_from_mdeg(90000) == 1 << 30 and tw.bam_from_mdeg(-90000) == 3 << 30
