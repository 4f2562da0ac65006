"""The scan adapter's specification: numpy twin of firmware_c/policy_scan.c, bit for bit (no torch).

A planar laser scan + the goal in the robot's frame -> the policy's 18 sensors in raw units
(d1..d17 px, phi centidegrees). Every rule is documented in firmware_c/policy_scan.h; the names
here mirror the C:

    phi_cdeg(gx_mm, gy_mm)                          policy_scan_phi_cdeg (integer atan2)
    scan_raw(ranges_mm, angle_min, angle_increment, range_min_mm, range_max_mm, empty_px,
             goal_x_mm, goal_y_mm, sector="min")    policy_scan_raw, vectorized over scans (S, N)
    code_f32, limit_f32, bam_f32, goal_f32           the float32 build's conversions of policy_scan_f32
    scan_f32(ranges_m, angle_min, ...)               policy_scan_f32

Angles are BAM (uint32, 2^32 = one turn); ranges uint16 mm with the codes NAN 0xFFFF,
POS_INF 0xFFFE, NEG_INF 0xFFFD (ROS REP 117's NaN, +inf, -inf); finite 0..65532.
`bam_from_deg` / `bam_from_rad` are host helpers (float64, rounded to nearest) for configs.
"""
from __future__ import annotations

import math

import numpy as np

from export.contract import D_MAX_PX, N_RANGES, N_SENSORS, PHI_RAW_MAX

NAN, POS_INF, NEG_INF, MM_MAX = 0xFFFF, 0xFFFE, 0xFFFD, 65532
SECTORS = ("min", "nearest")
SECTOR_C = {"min": 0, "nearest": 1}  # POLICY_SCAN_SECTOR_MIN / _NEAREST
TURN = 1 << 32
M32 = TURN - 1
HALF_SECTOR, SECTOR_SHIFT = 1 << 26, 27  # 5.625 deg, 11.25 deg = 2^27 BAM
NONE = 0xFFFFFFFF
BAM_PER_RAD_F32 = np.float32(683565248.0)  # 2^32 / (2 pi) in float32
TWO_62_F32 = np.float32(2.0 ** 62)
GOAL_MM_MAX_F32 = np.float32(2147483520.0)  # 2^31 - 128


def _round_half_away(x: float) -> int:
    return int(math.floor(abs(x) + 0.5)) * (1 if x >= 0 else -1)


# atan(k / 128) in 1/8 centidegree, k = 0..128 (the C's scan_atan_q3)
ATAN_TABLE = np.array([_round_half_away(math.atan(k / 128) * 18000 / math.pi * 8) for k in range(129)],
                      dtype=np.int64)


def bam_from_deg(deg) -> np.ndarray:
    """Degrees (float64) -> BAM uint32 (rounded to nearest, mod one turn)."""
    return (np.rint(np.asarray(deg, dtype=np.float64) / 360.0 * TURN).astype(np.int64) & M32).astype(np.uint32)


def bam_from_rad(rad) -> np.ndarray:
    """Radians (float64) -> BAM uint32 (rounded to nearest, mod one turn)."""
    return bam_from_deg(np.rad2deg(np.asarray(rad, dtype=np.float64)))


def bam_from_mdeg(mdeg: int) -> int:
    """POLICY_SCAN_BAM_FROM_MDEG: millidegrees -> BAM, half away from zero, C's truncating division."""
    num = int(mdeg) * TURN + (-180000 if mdeg < 0 else 180000)
    q = abs(num) // 360000 * (1 if num >= 0 else -1)
    return q & M32


def phi_cdeg(gx, gy) -> np.ndarray:
    """policy_scan_phi_cdeg: goal (int32 mm, x ahead, y left) -> phi in centidegrees (-18000, 18000], int16."""
    gx = np.asarray(gx, dtype=np.int64)
    gy = np.asarray(gy, dtype=np.int64)
    gx, gy = np.broadcast_arrays(gx, gy)
    ax, ay = np.abs(gx), np.abs(gy)
    swap = ay > ax
    ax, ay = np.where(swap, ay, ax), np.where(swap, ax, ay)
    zero = ax == 0
    ax = np.where(zero, 1 << 15, ax)
    for _ in range(17):  # while ax >= 65536: both >>= 1 (at most 16 times for |int32| <= 2^31)
        big = ax >= 65536
        ax, ay = np.where(big, ax >> 1, ax), np.where(big, ay >> 1, ay)
    for _ in range(16):  # while ax < 32768: both <<= 1
        small = ax < 32768
        ax, ay = np.where(small, ax << 1, ax), np.where(small, ay << 1, ay)
    t = (ay << 16) // ax
    idx = t >> 9
    i0 = np.minimum(idx, 127)
    lo, hi = ATAN_TABLE[i0], ATAN_TABLE[i0 + 1]
    v = np.where(idx >= 128, ATAN_TABLE[128], lo + (((hi - lo) * (t & 511) + 256) >> 9))
    v = np.where(swap, 72000 - v, v)
    v = np.where(gx < 0, 144000 - v, v)
    c = (v + 4) >> 3
    c = np.where((gy < 0) & (c != PHI_RAW_MAX), -c, c)
    return np.where(zero, 0, c).astype(np.int16)


def _col(v, S: int, dtype) -> np.ndarray:
    a = np.asarray(v).astype(dtype)
    return np.broadcast_to(a.reshape(-1), (S,)) if a.size == 1 else a.reshape(S)


def scan_raw(ranges_mm, angle_min, angle_increment, range_min_mm, range_max_mm, empty_px, goal_x_mm, goal_y_mm,
             sector: str = "min", usable_angles: np.ndarray | None = None):
    """policy_scan_raw for S scans of N rays: ranges_mm (S, N) uint16 codes; the others scalars or (S,).
    Returns (sensors (S, 18) int16, empty_beams (S,) uint32, status (S,) int: 0 POLICY_OK, 1 _SANITIZED).
    usable_angles (S,) bool, default all True: False = no ray used (policy_scan_f32's bad angles)."""
    if sector not in SECTORS:
        raise ValueError(f"sector rule {sector!r}: supported {', '.join(SECTORS)}")
    r = np.asarray(ranges_mm)
    if r.ndim == 1:
        r = r[None, :]
    S, N = r.shape
    r = r.astype(np.int64)
    am = _col(angle_min, S, np.uint64)
    inc = _col(angle_increment, S, np.uint64)
    lo = _col(range_min_mm, S, np.int64)[:, None]
    hi = _col(range_max_mm, S, np.int64)[:, None]
    fill = np.clip(_col(empty_px, S, np.int64), 0, D_MAX_PX)
    a = (am[:, None] + np.arange(N, dtype=np.uint64)[None, :] * inc[:, None]) & np.uint64(M32)
    beam = ((((a + np.uint64(HALF_SECTOR)) & np.uint64(M32)) >> np.uint64(SECTOR_SHIFT)) + np.uint64(8)) & np.uint64(31)
    beam = beam.astype(np.int64)
    fin = r <= MM_MAX
    use = (fin & (r >= lo) & (r <= hi)) | (r == POS_INF) | (r == NEG_INF)
    use &= beam < N_RANGES
    if usable_angles is not None:
        use &= np.asarray(usable_angles, dtype=bool).reshape(S, 1)
    mm = np.where(fin, r, np.where(r == POS_INF, hi, 0))
    best = np.full((S, N_RANGES), NONE, dtype=np.int64)
    if sector == "nearest":
        d = (a.astype(np.int64) - (((beam - 8) << SECTOR_SHIFT) & M32)) & M32
        off = np.where(d >= 1 << 31, TURN - d, d)
    for b in range(N_RANGES):
        m = use & (beam == b)
        if sector == "min":
            best[:, b] = np.where(m, mm, NONE).min(axis=1, initial=NONE)
        else:
            key = np.where(m, off, NONE + 1)
            if N:
                j = np.argmin(key, axis=1)  # first of the smallest offsets
                got = m[np.arange(S), j]
                best[:, b] = np.where(got, mm[np.arange(S), j], NONE)
    empty_m = best == NONE
    px = np.minimum((best + 5) // 10, D_MAX_PX)
    sensors = np.empty((S, N_SENSORS), dtype=np.int16)
    sensors[:, :N_RANGES] = np.where(empty_m, fill[:, None], px)
    gx = _col(goal_x_mm, S, np.int64)
    gy = _col(goal_y_mm, S, np.int64)
    sensors[:, N_RANGES] = phi_cdeg(gx, gy)
    empty = (empty_m.astype(np.uint64) << np.arange(N_RANGES, dtype=np.uint64)[None, :]).sum(axis=1).astype(np.uint32)
    status = ((empty != 0) | ((gx == 0) & (gy == 0))).astype(np.int64)
    return sensors, empty, status


# ---------------------------------------------------------------- the float32 build's conversions

def code_f32(r) -> np.ndarray:
    """Range (m, float32) -> uint16 code, as policy_scan_f32 converts it."""
    r = np.asarray(r, dtype=np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        m = r * np.float32(1000.0)
        fin = np.where(m >= np.float32(65531.5), MM_MAX,
                       np.floor(np.where(np.isfinite(m), m, 0) + np.float32(0.5)).astype(np.int64))
    out = np.where(np.isnan(r), NAN, np.where(r == np.inf, POS_INF, np.where(r == -np.inf, NEG_INF,
                   np.where(r < 0, NAN, fin))))
    return out.astype(np.uint16)


def limit_f32(r, is_max: bool) -> np.ndarray:
    """range_min / range_max (m, float32) -> mm, as policy_scan_f32 converts them."""
    c = code_f32(r).astype(np.int64)
    if is_max:
        c = np.where((c == POS_INF) | (c == NAN), MM_MAX, c)
    else:
        c = np.where(c == POS_INF, MM_MAX, c)
    return np.where(c > MM_MAX, 0, c)


def bam_f32(x) -> tuple[np.ndarray, np.ndarray]:
    """Angle (rad, float32) -> (BAM uint32, usable bool), as policy_scan_f32 converts it (truncation)."""
    x = np.asarray(x, dtype=np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        v = x * BAM_PER_RAD_F32
        ok = (v < TWO_62_F32) & (v > -TWO_62_F32)
        b = np.where(ok, v, 0).astype(np.int64) & M32
    return b.astype(np.uint32), ok


def goal_f32(g) -> np.ndarray:
    """Goal coordinate (m, float32) -> int32 mm, as policy_scan_f32 converts it."""
    g = np.asarray(g, dtype=np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        v = np.clip(np.where(np.isnan(g), 0, g * np.float32(1000.0)), -GOAL_MM_MAX_F32, GOAL_MM_MAX_F32)
        v = v.astype(np.float32)
        w = v + np.where(v < 0, np.float32(-0.5), np.float32(0.5)).astype(np.float32)
    return np.where(np.isnan(g), 0, np.trunc(w).astype(np.int64))


def scan_f32(ranges_m, angle_min, angle_increment, range_min, range_max, goal_x_m, goal_y_m, empty_px,
             sector: str = "min"):
    """policy_scan_f32 (float32 build) for S scans: the conversions above, then scan_raw."""
    r = np.asarray(ranges_m, dtype=np.float32)
    if r.ndim == 1:
        r = r[None, :]
    S = r.shape[0]
    am, ok1 = bam_f32(_col(angle_min, S, np.float32))
    inc, ok2 = bam_f32(_col(angle_increment, S, np.float32))
    return scan_raw(code_f32(r), am, inc, limit_f32(_col(range_min, S, np.float32), False),
                    limit_f32(_col(range_max, S, np.float32), True), empty_px,
                    goal_f32(_col(goal_x_m, S, np.float32)), goal_f32(_col(goal_y_m, S, np.float32)),
                    sector, usable_angles=ok1 & ok2)
