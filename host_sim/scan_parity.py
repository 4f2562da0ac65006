"""The scan adapter's C (firmware_c/policy_scan.c) vs its numpy twin (export/scan.py), bit for bit.

    .venv/bin/python -m host_sim.scan_parity                # 100000 random scans per entry and rule
    .venv/bin/python -m host_sim.scan_parity --n 2000       # the test's small version

Random scans: 270 deg and 360 deg, 270..1080 rays, random yaw offsets and directions (a tenth
clockwise), range limits (sometimes range_min > range_max), ranges finite in and outside the limits,
NaN / +inf / -inf codes, blinded stretches (so that beams go empty), goals from the origin to the
int32 extremes, empty_px outside [0, d_max]. The float entry (float32 build) gets the same in
metres / radians plus negative ranges and bad angles (NaN, inf, huge).

The C: each set's libpolicy.so (its header's sector rule), and for every other rule of --rules
policy_scan.c compiled against a copy of that header with POLICY_SCAN_SECTOR replaced
(build/scan_parity/<dtype>-<rule>/libscan.so). The int8 set is checked through the integer entry,
the float32 set through the float entry (which ends in the same integer code). Compared: the 18 sensors, the empty-beam mask and
the status of every scan. Prints one line per (entry, rule, span) and `scan_parity {json}`; exit 1
on any difference (with the first differing scan), never on speed.
"""
from __future__ import annotations

import argparse
import ctypes as C
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

from export import scan as tw
from export.contract import N_SENSORS
from export.csources import FIRMWARE_C, REPO, host_cflags

SPANS = (270, 360)


class ScanParityError(RuntimeError):
    pass


class _Cfg(C.Structure):
    _fields_ = [("angle_min", C.c_uint32), ("angle_increment", C.c_uint32), ("range_min_mm", C.c_uint16),
                ("range_max_mm", C.c_uint16), ("empty_px", C.c_int16)]


class ScanLib:
    """policy_scan_raw / policy_scan_f32 of one shared library (a set's libpolicy.so or a libscan.so)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.lib = C.CDLL(str(self.path.resolve()))
        f = self.lib.policy_scan_raw
        f.restype = C.c_int
        f.argtypes = [C.POINTER(_Cfg), C.c_void_p, C.c_size_t, C.c_int32, C.c_int32, C.c_void_p,
                      C.POINTER(C.c_uint32)]
        self.has_f32 = hasattr(self.lib, "policy_scan_f32")
        if self.has_f32:
            g = self.lib.policy_scan_f32
            g.restype = C.c_int
            g.argtypes = [C.c_void_p, C.c_size_t] + [C.c_float] * 6 + [C.c_int16, C.c_void_p, C.POINTER(C.c_uint32)]
        p = self.lib.policy_scan_phi_cdeg
        p.restype, p.argtypes = C.c_int16, [C.c_int32, C.c_int32]

    def raw(self, ranges: np.ndarray, am, inc, rmin, rmax, empty_px, gx, gy):
        S = ranges.shape[0]
        out = np.zeros((S, N_SENSORS), dtype=np.int16)
        empty = np.zeros(S, dtype=np.uint32)
        st = np.zeros(S, dtype=np.int64)
        ranges = np.ascontiguousarray(ranges, dtype=np.uint16)
        e = C.c_uint32()
        for s in range(S):
            cfg = _Cfg(int(am[s]), int(inc[s]), int(rmin[s]), int(rmax[s]), int(empty_px[s]))
            st[s] = self.lib.policy_scan_raw(C.byref(cfg), ranges[s].ctypes.data, ranges.shape[1], int(gx[s]),
                                             int(gy[s]), out[s].ctypes.data, C.byref(e))
            empty[s] = e.value
        return out, empty, st

    def f32(self, ranges: np.ndarray, am, inc, rmin, rmax, gx, gy, empty_px):
        S = ranges.shape[0]
        out = np.zeros((S, N_SENSORS), dtype=np.int16)
        empty = np.zeros(S, dtype=np.uint32)
        st = np.zeros(S, dtype=np.int64)
        ranges = np.ascontiguousarray(ranges, dtype=np.float32)
        e = C.c_uint32()
        for s in range(S):
            st[s] = self.lib.policy_scan_f32(ranges[s].ctypes.data, ranges.shape[1], float(am[s]), float(inc[s]),
                                             float(rmin[s]), float(rmax[s]), float(gx[s]), float(gy[s]),
                                             int(empty_px[s]), out[s].ctypes.data, C.byref(e))
            empty[s] = e.value
        return out, empty, st


def build_scan_lib(header_dir: Path, rule: str, out_dir: Path, cc: str = "cc") -> Path:
    """policy_scan.c against a copy of header_dir/policy_weights.h with POLICY_SCAN_SECTOR = rule."""
    text = (Path(header_dir) / "policy_weights.h").read_text()
    line = f"#define POLICY_SCAN_SECTOR {tw.SECTOR_C[rule]} /* scan adapter: {rule} over each beam's sector */"
    text, k = re.subn(r"^#define POLICY_SCAN_SECTOR .*$", line, text, flags=re.M)
    if k != 1:
        raise ScanParityError(f"{header_dir}/policy_weights.h has no POLICY_SCAN_SECTOR line: rerun `make export`")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "policy_weights.h").write_text(text)
    so = out_dir / "libscan.so"
    cmd = shlex.split(cc) + host_cflags() + ["-fPIC", "-shared", "-I", str(out_dir), "-I", str(FIRMWARE_C),
                                             "-o", str(so), str(FIRMWARE_C / "policy_scan.c")]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise ScanParityError(f"compile failed: {' '.join(cmd)}\n{r.stderr}")
    return so


def header_rule(header: Path) -> str:
    m = re.search(r"^#define POLICY_SCAN_SECTOR (\d+)", Path(header).read_text(), flags=re.M)
    if not m:
        raise ScanParityError(f"{header}: no POLICY_SCAN_SECTOR: rerun `make export`")
    return {v: k for k, v in tw.SECTOR_C.items()}[int(m.group(1))]


# ---------------------------------------------------------------- random scans

def _goals(rng: np.random.Generator, S: int) -> tuple[np.ndarray, np.ndarray]:
    kind = rng.integers(0, 6, S)
    mag = np.where(kind == 0, 0, np.where(kind == 1, 30, np.where(kind == 2, 20000,
                   np.where(kind == 3, 1 << 24, 1 << 31))))
    gx = rng.integers(-(1 << 31), 1 << 31, S, dtype=np.int64)
    gy = rng.integers(-(1 << 31), 1 << 31, S, dtype=np.int64)
    small = kind < 5
    gx = np.where(small, gx % (2 * mag + 1) - mag, gx)
    gy = np.where(small, gy % (2 * mag + 1) - mag, gy)
    axis = rng.random(S) < 0.1  # goals on the axes (octant and half-turn edges)
    gy = np.where(axis & (rng.random(S) < 0.5), 0, gy)
    gx = np.where(axis & (gy != 0), 0, gx)
    return np.clip(gx, -(1 << 31), (1 << 31) - 1), np.clip(gy, -(1 << 31), (1 << 31) - 1)


def random_raw_scans(rng: np.random.Generator, S: int, n: int, span: int) -> dict:
    """S scans of n rays over span deg (270 or 360) in the integer entry's units."""
    yaw = np.where(rng.random(S) < 0.5, 0.0, rng.uniform(-20, 20, S))
    cw = rng.random(S) < 0.1
    step = span / (n if span == 360 else n - 1)
    start = np.where(cw, span / 2, -span / 2) + yaw
    am = tw.bam_from_deg(start)
    inc = tw.bam_from_deg(np.where(cw, -step, step))
    rmin = rng.integers(0, 400, S)
    rmax = np.where(rng.random(S) < 0.3, tw.MM_MAX, rng.integers(1500, 40000, S))
    swap = rng.random(S) < 0.03
    rmin, rmax = np.where(swap, rmax, rmin), np.where(swap, rmin, rmax)
    r = (rng.random((S, n)) * (rmax[:, None] * 1.2 + 500)).astype(np.int64)
    r = np.minimum(r, tw.MM_MAX)
    u = rng.random((S, n))
    p_bad = rng.choice([0.0, 0.02, 0.2, 0.6], S)[:, None]
    r = np.where(u < p_bad * 0.4, tw.NAN, np.where(u < p_bad * 0.7, tw.POS_INF, np.where(u < p_bad * 0.8, tw.NEG_INF, r)))
    blind = rng.random(S) < 0.3  # a blinded stretch of NaN (empty beams)
    a0 = rng.integers(0, n, S)
    ln = rng.integers(1, max(2, n // 4), S)
    j = np.arange(n)[None, :]
    r = np.where(blind[:, None] & (j >= a0[:, None]) & (j < (a0 + ln)[:, None]), tw.NAN, r)
    gx, gy = _goals(rng, S)
    return {"ranges": r.astype(np.uint16), "am": am, "inc": inc, "rmin": rmin, "rmax": rmax,
            "empty_px": rng.integers(-20, 620, S), "gx": gx, "gy": gy}


def random_f32_scans(rng: np.random.Generator, S: int, n: int, span: int) -> dict:
    """S scans of n rays in the float entry's units (m, rad, float32), hostile values included."""
    yaw = np.where(rng.random(S) < 0.5, 0.0, rng.uniform(-0.3, 0.3, S))
    cw = rng.random(S) < 0.1
    step = np.deg2rad(span) / (n if span == 360 else n - 1)
    am = (np.where(cw, np.deg2rad(span) / 2, -np.deg2rad(span) / 2) + yaw).astype(np.float32)
    inc = np.where(cw, -step, step).astype(np.float32)
    bad = rng.random(S) < 0.02
    am = np.where(bad, rng.choice(np.array([np.nan, np.inf, -np.inf, 1e19, 7.0], np.float32), S), am)
    rmin = rng.choice(np.array([0.0, 0.02, 0.12, 0.3, np.nan, -1.0], np.float32), S, p=[.3, .2, .2, .2, .05, .05])
    rmax = rng.choice(np.array([3.5, 8.0, 12.0, 30.0, 100.0, np.inf, np.nan], np.float32), S,
                      p=[.25, .2, .2, .2, .05, .05, .05])
    top = np.where(np.isfinite(rmax), rmax, 40.0)
    r = (rng.random((S, n)) * (top[:, None] * 1.2 + 0.5) - 0.05).astype(np.float32)
    u = rng.random((S, n))
    p_bad = rng.choice([0.0, 0.02, 0.2, 0.6], S)[:, None]
    r = np.where(u < p_bad * 0.4, np.float32(np.nan), np.where(u < p_bad * 0.7, np.float32(np.inf),
                 np.where(u < p_bad * 0.8, np.float32(-np.inf), r))).astype(np.float32)
    gx, gy = _goals(rng, S)
    scale = rng.choice(np.array([1e-3, 1e-6, 1.0], np.float64), S)
    gxf, gyf = (gx * scale).astype(np.float32), (gy * scale).astype(np.float32)
    gxf = np.where(rng.random(S) < 0.01, np.float32(np.nan), gxf)
    return {"ranges": r, "am": am, "inc": inc, "rmin": rmin, "rmax": rmax, "gx": gxf, "gy": gyf,
            "empty_px": rng.integers(-20, 620, S)}


def _first_diff(name: str, got, want, batch: dict) -> str:
    bad = np.flatnonzero((got[0] != want[0]).any(axis=1) | (got[1] != want[1]) | (got[2] != want[2]))
    s = int(bad[0])
    cfg = {k: (v[s].tolist() if k != "ranges" else f"({v.shape[1]} rays)") for k, v in batch.items()}
    return (f"{name}: {len(bad)} scans differ; first {s}: {cfg}\n  C    sensors {got[0][s].tolist()} "
            f"empty {int(got[1][s]):#x} status {int(got[2][s])}\n  twin sensors {want[0][s].tolist()} "
            f"empty {int(want[1][s]):#x} status {int(want[2][s])}")


def check(lib: ScanLib, rule: str, entry: str, n_scans: int, seed: int, batch: int = 500) -> dict:
    """n_scans random scans through lib's entry (raw | f32) vs the twin; per span the counts."""
    rng = np.random.default_rng(seed)
    res = {}
    for span in SPANS:
        done = same = empty_beams = sanitized = 0
        first = None
        while done < n_scans:
            S = min(batch, n_scans - done)
            n = int(rng.integers(270, 1081))
            if entry == "raw":
                b = random_raw_scans(rng, S, n, span)
                got = lib.raw(b["ranges"], b["am"], b["inc"], b["rmin"], b["rmax"], b["empty_px"], b["gx"], b["gy"])
                want = tw.scan_raw(b["ranges"], b["am"], b["inc"], b["rmin"], b["rmax"], b["empty_px"], b["gx"],
                                   b["gy"], sector=rule)
            else:
                b = random_f32_scans(rng, S, n, span)
                got = lib.f32(b["ranges"], b["am"], b["inc"], b["rmin"], b["rmax"], b["gx"], b["gy"], b["empty_px"])
                want = tw.scan_f32(b["ranges"], b["am"], b["inc"], b["rmin"], b["rmax"], b["gx"], b["gy"],
                                   b["empty_px"], sector=rule)
            ok = (got[0] == want[0]).all(axis=1) & (got[1] == want[1]) & (got[2] == want[2])
            same += int(ok.sum())
            if first is None and not ok.all():
                first = _first_diff(f"{entry}/{rule}/{span}", got, want, b)
            empty_beams += int(np.count_nonzero(want[1]))
            sanitized += int(want[2].sum())
            done += S
        res[str(span)] = {"scans": done, "identical": same, "with_empty_beams": empty_beams,
                          "sanitized": sanitized, "first_difference": first}
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host_sim.scan_parity", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=100000, help="random scans per span, entry and rule (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--firmware", type=Path, default=REPO / "build" / "firmware",
                    help="make export's sets: <dir>/int8 (integer entry) and <dir>/float32 (float entry, if present)")
    ap.add_argument("--rules", default=",".join(tw.SECTORS), help="sector rules to compile and check (default %(default)s)")
    ap.add_argument("--out", type=Path, default=REPO / "build" / "scan_parity")
    ap.add_argument("--cc", default="cc")
    a = ap.parse_args(argv)
    rules = [r.strip() for r in a.rules.split(",") if r.strip()]
    for r in rules:
        if r not in tw.SECTORS:
            ap.error(f"--rules: {r!r} is not one of {', '.join(tw.SECTORS)}")
    runs = []  # (label, lib, rule, entry)
    try:
        for dtype, entry in (("int8", "raw"), ("float32", "f32")):
            d = a.firmware / dtype
            if not (d / "policy_weights.h").is_file():
                if dtype == "int8":
                    raise ScanParityError(f"{d}/policy_weights.h missing: run `make export`")
                print(f"scan_parity: {d} missing: the float entry is not checked (make export DTYPE=all)")
                continue
            from export.build import verify_set
            verify_set(d, need=("policy_weights.h", "libpolicy.so"))
            own = header_rule(d / "policy_weights.h")
            runs.append((f"{dtype}/libpolicy.so", ScanLib(d / "libpolicy.so"), own, entry))
            for rule in rules:  # the other rules: policy_scan.c against the set's header, the rule replaced
                if rule != own:
                    so = build_scan_lib(d, rule, a.out / f"{dtype}-{rule}", a.cc)
                    runs.append((f"{dtype}/policy_scan.c", ScanLib(so), rule, entry))
    except (ScanParityError, OSError) as e:
        print(f"scan_parity: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # ManifestError
        print(f"scan_parity: {e}", file=sys.stderr)
        return 1
    summary, ok = [], True
    for k, (label, lib, rule, entry) in enumerate(runs):
        res = check(lib, rule, entry, a.n, a.seed + k)
        for span, r in res.items():
            good = r["identical"] == r["scans"]
            ok &= good
            print(f"  {label:<22} entry {entry:<3} rule {rule:<7} {span} deg: {r['identical']}/{r['scans']} identical "
                  f"(with empty beams {r['with_empty_beams']}, sanitized {r['sanitized']})  {'OK' if good else 'NOT OK'}")
            if r["first_difference"]:
                print("    " + r["first_difference"])
        summary.append({"lib": label, "entry": entry, "rule": rule, "spans": res})
    print("scan_parity " + json.dumps({"ok": ok, "n": a.n, "seed": a.seed,
                                        "identical": {f"{s['lib']}:{s['entry']}:{s['rule']}":
                                                      {sp: v["identical"] for sp, v in s["spans"].items()}
                                                      for s in summary}}, sort_keys=True))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
