"""Build the policy for Cortex-M, run it under qemu, compare bit for bit with the host C.

    .venv/bin/python firmware_c/target/run_target.py            # what `make target` runs
    .venv/bin/python firmware_c/target/run_target.py --quick    # the small version the test runs

Enters: the generated firmware of `make export` (build/firmware/<dtype>/policy_weights.h and
        libpolicy.so for int8, int16, float32) and the firmware sources firmware_c/*.c.
Leaves: build/target/vectors.{csv,h}       the test vectors (fixed seed), C array in the image
        build/target/<dtype>-<core>-<opt>/  objects, .su/.ci, image.elf/.map, qemu output
        build/target/footprint.json         flash / static RAM / worst-case stack per variant
        build/target/target.json            mismatches, exit statuses, instructions per decision
        and the tables on stdout. Exit status 1 on any mismatch, failed run or missing tool.

Instructions are instructions under emulation (qemu -icount), not cycles: see README.md.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import ctypes
import hashlib
import json
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import footprint as fpr  # noqa: E402  (same folder, not a package)

ROOT = HERE.parent.parent
FIRMWARE_C = HERE.parent

N_INPUTS = 18          # d1..d17, phi (policy.h)
D_MAX_PX = 500
PHI_RAW_MAX = 18000    # centidegrees, domain (-18000, 18000]

@dataclass(frozen=True)
class Core:
    machine: str          # qemu -M
    cflags: tuple         # gcc -mcpu/-mfpu/-mfloat-abi
    has_fpu: bool
    ldscript: str         # memory map (this folder)
    cpu_hz: int           # SysTick core clock qemu gives the board
    icount_shift: int     # 2^shift ns of virtual time per guest instruction
    dtypes: tuple         # what runs on it by default


CORES = {
    # mps2: 25 MHz SysTick, shift 7 = 128 ns per instruction = 3.2 ticks: exact per call after
    # rounding; the 24-bit counter wraps after 5.2 M instructions (> one soft-float decision).
    "m4f": Core("mps2-an386", ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"), True,
                "mps2.ld", 25_000_000, 7, ("int8", "int16", "float32")),
    "m3": Core("mps2-an385", ("-mcpu=cortex-m3", "-mfloat-abi=soft"), False,
               "mps2.ld", 25_000_000, 7, ("int8", "int16", "float32")),
    # micro:bit (nRF51, Cortex-M0): 16 MHz SysTick, shift 6 = 64 ns = 1.024 ticks per
    # instruction: +-1 instruction per call, wraps after 16 M; integer builds only (v6-M soft
    # float would cost minutes of emulation for 3000 rows).
    "m0": Core("microbit", ("-mcpu=cortex-m0", "-mfloat-abi=soft"), False,
               "microbit.ld", 16_000_000, 6, ("int8", "int16")),
}
OPTS = ("Os", "O2")
DTYPES = ("int8", "int16", "float32")
WARN = ["-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Wvla"]
FLOAT_CONTRACT = "off"  # --float-contract
# float32 with --float-contract fast only: |target - host| <= FLOAT_TOL * max(1, max_k |host_k|) per
# row, and the same action unless the host's top two logits are closer than that.
FLOAT_TOL = 1e-5
GCC = "arm-none-eabi-gcc"
QEMU = "qemu-system-arm"


class TargetError(RuntimeError):
    """Something the run cannot go on without; the message says what to run."""


# ---------------------------------------------------------------- vectors

def make_vectors(n: int, seed: int) -> np.ndarray:
    """(n, 18) int16 raw observations: edge cases first, then uniform over the domain.

    Edge cases: all-zero and all-d_max ranges, one short beam at each position, the phi
    domain ends and quadrants, and out-of-domain input (negative ranges, > d_max, the int16
    extremes, phi = -18000 and beyond +-18000), which the API sanitizes (POLICY_OK_SANITIZED).
    """
    rng = np.random.default_rng(seed)
    rows: list[list[int]] = []
    phis = [18000, -17999, 0, 1, -1, 9000, -9000, 4500, -4500, 17999, 100, -100]
    for phi in phis:
        rows.append([0] * 17 + [phi])
        rows.append([D_MAX_PX] * 17 + [phi])
    for b in range(17):
        r = [D_MAX_PX] * 17
        r[b] = 0
        rows.append(r + [0])
        r = [D_MAX_PX] * 17
        r[b] = 20
        rows.append(r + [int(rng.integers(-17999, 18001))])
    bad = [-1, D_MAX_PX + 1, -32768, 32767, 1000]
    for v in bad:
        rows.append([v] * 17 + [0])
        r = [int(x) for x in rng.integers(0, D_MAX_PX + 1, 17)]
        r[int(rng.integers(0, 17))] = v
        rows.append(r + [int(rng.integers(-17999, 18001))])
    for phi in (-18000, 18001, -18001, 32767, -32768, 36000, -27000):
        rows.append([int(x) for x in rng.integers(0, D_MAX_PX + 1, 17)] + [phi])
    # corridors: short ranges on one side, open on the other
    for k in range(40):
        left = rng.integers(0, 60, 8)
        right = rng.integers(200, D_MAX_PX + 1, 8)
        mid = rng.integers(0, D_MAX_PX + 1, 1)
        d = np.concatenate([right, mid, left]) if k % 2 else np.concatenate([left, mid, right])
        rows.append([int(x) for x in d] + [int(rng.integers(-17999, 18001))])
    edge = np.asarray(rows, dtype=np.int64)
    if n <= len(edge):
        return edge[:n].astype(np.int16)
    m = n - len(edge)
    d = rng.integers(0, D_MAX_PX + 1, (m, 17))
    phi = rng.integers(-PHI_RAW_MAX + 1, PHI_RAW_MAX + 1, (m, 1))
    return np.concatenate([edge, np.concatenate([d, phi], axis=1)]).astype(np.int16)


def write_vectors(obs: np.ndarray, out_dir: Path, seed: int) -> str:
    """vectors.csv (the host's input) and vectors.h (the image's); returns the sha256 of the data."""
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256(obs.astype("<i2").tobytes()).hexdigest()
    header = ",".join([f"d{i}" for i in range(1, 18)] + ["phi"])
    csv = header + "\n" + "".join(",".join(str(int(v)) for v in row) + "\n" for row in obs)
    (out_dir / "vectors.csv").write_text(csv)
    lines = [
        f"/* GENERATED by firmware_c/target/run_target.py (seed {seed}) - DO NOT EDIT.",
        f" * {len(obs)} raw observation rows (policy.h units: px, centidegrees), sha256 {digest}. */",
        "#ifndef TV_VECTORS_H",
        "#define TV_VECTORS_H",
        "#include <stdint.h>",
        f"#define TV_N {len(obs)}u",
        f"static const int16_t tv_obs[TV_N][{N_INPUTS}] = {{",
    ]
    lines += ["    {" + ", ".join(str(int(v)) for v in row) + "}," for row in obs]
    lines += ["};", "#endif", ""]
    (out_dir / "vectors.h").write_text("\n".join(lines))
    return digest


# ---------------------------------------------------------------- build

@dataclass(frozen=True)
class Variant:
    dtype: str
    core: str
    opt: str

    @property
    def name(self) -> str:
        return f"{self.dtype}-{self.core}-{self.opt}"


def which_or_fail(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        raise TargetError(f"{tool} not found: apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm")
    return path


FIRMWARE_OUT = ROOT / "build" / "firmware"   # --firmware overrides (tests use a stand-in)


def firmware_dir(dtype: str) -> Path:
    return FIRMWARE_OUT / dtype


def policy_sources() -> list[Path]:
    """The firmware's C sources (policy.c, kernels, policy_f32.c), not host programs."""
    srcs = sorted(p for p in FIRMWARE_C.glob("*.c") if not _is_host_program(p))
    kern = FIRMWARE_C / "kernels"
    if kern.is_dir():
        srcs += sorted(p for p in kern.glob("*.c") if not _is_host_program(p))
    if not srcs:
        raise TargetError(f"no firmware sources in {FIRMWARE_C}: the firmware generator is not in this tree")
    return srcs


def _is_host_program(p: Path) -> bool:
    return re.search(r"^\s*int\s+main\s*\(", p.read_text(errors="replace"), re.M) is not None


def run(cmd: list[str], cwd: Path | None = None, timeout: float | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def compile_one(src: Path, obj: Path, flags: list[str], extra: list[str]) -> str:
    """Compile; returns the warnings text (empty if none). Raises on an error."""
    r = run([GCC, *flags, *extra, "-c", str(src), "-o", str(obj)])
    if r.returncode != 0:
        raise TargetError(f"{GCC} failed on {src}:\n{r.stderr}")
    return r.stderr.strip()


def build_variant(v: Variant, vec_dir: Path, build_root: Path) -> dict:
    core = CORES[v.core]
    machine, cpu_flags = core.machine, list(core.cflags)
    out = build_root / v.name
    if out.exists():
        shutil.rmtree(out)
    (out / "policy").mkdir(parents=True)
    (out / "harness").mkdir()
    wdir = firmware_dir(v.dtype)
    base = ["-mthumb", *cpu_flags, f"-{v.opt}", "-g", "-std=c99", "-ffunction-sections", "-fdata-sections",
            "-fno-common", "-fstack-usage", "-fcallgraph-info=su", *WARN,
            f"-I{wdir}", f"-I{FIRMWARE_C}", f"-I{FIRMWARE_C / 'kernels'}", f"-I{HERE}"]
    if v.dtype == "float32":
        # off (the default, and what -std=c99 implies): no fused multiply-add, each float op
        # is rounded as on the host (x86-64 SSE), so the float32 build is bit-exact.
        # fast: the M4F's vfma.f32 fuses w*x+acc; compared with FLOAT_TOL (README).
        base.append(f"-ffp-contract={FLOAT_CONTRACT}")
    warnings: dict[str, str] = {}
    pol_objs = []
    for src in policy_sources():
        obj = out / "policy" / (src.stem + ".o")
        w = compile_one(src, obj, base, [])
        if w:
            warnings[src.name] = w
        pol_objs.append(obj)
    har_objs = []
    # the harness: no library calls of its own (no loop-to-memcpy), a fault handler without
    # number printing in the footprint image (startup_lean), so the map's libraries are the policy's
    har_flags = ["-Werror", "-ffreestanding", "-fno-tree-loop-distribute-patterns", f"-I{vec_dir}"]
    for name, stem, extra in (("startup.c", "startup", []), ("semihost.c", "semihost", []),
                              ("tv_main.c", "tv_main", []), ("fp_main.c", "fp_main", []),
                              ("startup.c", "startup_lean", ["-DSTARTUP_LEAN"]),
                              ("fp_main.c", "fp_main_all", ["-DFP_ALL_RAW"])):
        obj = out / "harness" / (stem + ".o")
        w = compile_one(HERE / name, obj, base, har_flags + extra)
        har_objs.append(obj)
        if w:
            warnings[name] = w
    startup, semih, tv_main, fp_main, startup_lean, fp_main_all = har_objs
    ld = ["-mthumb", *cpu_flags, "-nostartfiles", "--specs=nano.specs", "-T", str(HERE / core.ldscript),
          "-Wl,--gc-sections", "-Wl,--no-warn-rwx-segments"]
    libs = ["-Wl,--start-group", "-lc", "-lm", "-lgcc", "-Wl,--end-group"]
    images = {}
    for kind, main_obj, start_obj in (("image", tv_main, startup), ("footprint", fp_main, startup_lean),
                                      ("footprint_all", fp_main_all, startup_lean)):
        elf = out / f"{kind}.elf"
        r = run([GCC, *ld, f"-Wl,-Map={out / (kind + '.map')}", "-o", str(elf),
                 str(start_obj), str(semih), str(main_obj), *map(str, pol_objs), *libs])
        if r.returncode != 0:
            hint = ""
            if "overflowed" in r.stderr:
                hint = (f"\n{core.machine}'s memory ({core.ldscript}) is too small for this many vectors "
                        f"(36 B each, in flash): lower --n or leave the core out with --cores")
            raise TargetError(f"link of {elf} failed:\n{r.stderr}{hint}")
        images[kind] = elf
    return {"dir": out, "machine": machine, "images": images, "warnings": warnings,
            "sources": [str(p.relative_to(FIRMWARE_C)) for p in policy_sources()],
            "policy_objs": pol_objs, "weights_h": wdir / "policy_weights.h"}


# ---------------------------------------------------------------- run

def run_image(elf: Path, core: Core, timeout: float) -> tuple[int, str, float]:
    cmd = [QEMU, "-M", core.machine, "-nographic", "-monitor", "none",
           "-semihosting-config", "enable=on,target=native",
           "-icount", f"shift={core.icount_shift}", "-kernel", str(elf)]
    t = time.monotonic()
    try:
        r = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
        return -1, out + f"\nTIMEOUT after {timeout:.0f} s: {' '.join(cmd)}\n", time.monotonic() - t
    return r.returncode, r.stdout + r.stderr, time.monotonic() - t


@dataclass
class TargetRun:
    status: np.ndarray
    action: np.ndarray
    out: np.ndarray          # int64 (integer builds) or uint32 float bits
    ticks_fwd: np.ndarray
    dec_status: np.ndarray
    dec_action: np.ndarray
    ticks_dec: np.ndarray
    calib: int
    stack_fwd: int
    stack_dec: int
    checksum: str
    n_done: int


def parse_output(text: str, n: int, n_out: int, is_float: bool) -> TargetRun:
    cols = 4 + n_out + 4
    rows: dict[int, list[str]] = {}
    calib = stack_fwd = stack_dec = n_done = -1
    checksum = ""
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v" and len(parts) == cols:
            rows[int(parts[1])] = parts
        elif parts[0] == "calib" and len(parts) == 2:
            calib = int(parts[1])
        elif parts[0] == "stack" and len(parts) == 4:
            stack_fwd, stack_dec = int(parts[1]), int(parts[2])
        elif parts[0] == "done" and len(parts) == 3:
            n_done, checksum = int(parts[1]), parts[2]
    if sorted(rows) != list(range(n)):
        missing = sorted(set(range(n)) - set(rows))
        raise TargetError(f"target output has {len(rows)} of {n} vector lines (first missing: {missing[:5]})")
    a = [rows[i] for i in range(n)]
    out = np.array([[int(x, 16) if is_float else int(x) for x in r[4:4 + n_out]] for r in a],
                   dtype=np.uint32 if is_float else np.int64)
    col = lambda k: np.array([int(r[k]) for r in a], dtype=np.int64)  # noqa: E731
    k0 = 4 + n_out
    return TargetRun(col(2), col(3), out, col(k0), col(k0 + 1), col(k0 + 2), col(k0 + 3),
                     calib, stack_fwd, stack_dec, checksum, n_done)


def fnv1a_words(words) -> str:
    h = 2166136261
    for w in words:
        w = int(w) & 0xFFFFFFFF
        for k in range(4):
            h ^= (w >> (8 * k)) & 0xFF
            h = (h * 16777619) & 0xFFFFFFFF
    return f"{h:08x}"


def checksum_of(r: TargetRun) -> str:
    words = []
    for i in range(len(r.status)):
        words += [r.status[i], r.action[i]] + [int(x) for x in r.out[i]]
    return fnv1a_words(words)


# ---------------------------------------------------------------- host reference

def header_constants(path: Path) -> dict[str, int]:
    """Integer #defines of the generated header (POLICY_N_OUTPUTS, POLICY_WEIGHT_BYTES, ...)."""
    consts = {}
    for m in re.finditer(r"^#define\s+(POLICY_\w+)\s+\(?\s*(-?\d+)[uUlL]*\s*\)?\s*(?:/\*.*)?$",
                         path.read_text(), re.M):
        consts[m.group(1)] = int(m.group(2))
    return consts


def host_reference(dtype: str, obs: np.ndarray, n_out: int) -> dict[str, np.ndarray]:
    """Run the host build (libpolicy.so of `make export`) on the same vectors, row by row."""
    so = firmware_dir(dtype) / "libpolicy.so"
    if not so.is_file():
        raise TargetError(f"{so} missing: run `make export` first")
    lib = ctypes.CDLL(str(so))
    is_float = dtype == "float32"
    out_t = ctypes.c_float if is_float else ctypes.c_int32
    fwd = lib.policy_forward_raw
    fwd.restype = ctypes.c_int
    fwd.argtypes = [ctypes.POINTER(ctypes.c_int16), ctypes.POINTER(ctypes.c_uint8), ctypes.POINTER(out_t)]
    n = len(obs)
    status = np.zeros(n, np.int64)
    action = np.zeros(n, np.int64)
    out = np.zeros((n, n_out), np.uint32 if is_float else np.int64)
    o = (out_t * n_out)()
    act = ctypes.c_uint8(0)
    for i in range(n):
        row = (ctypes.c_int16 * N_INPUTS)(*[int(x) for x in obs[i]])
        status[i] = fwd(row, ctypes.byref(act), o)
        action[i] = act.value
        if is_float:
            out[i] = np.frombuffer(bytes(o), dtype=np.uint32)
        else:
            out[i] = list(o)
    return {"status": status, "action": action, "out": out}


def compare(dtype: str, t: TargetRun, h: dict[str, np.ndarray]) -> dict:
    """Mismatch counts. Integer builds: exact. float32: exact too (see README), reported with
    the max |difference| so a tolerance could be set if a compiler ever contracted to FMA."""
    bad_status = t.status != h["status"]
    bad_action = t.action != h["action"]
    bad_out = (t.out != h["out"]).any(axis=1)
    bad_dec = (t.dec_action != t.action) | (t.dec_status != t.status)
    bad = bad_status | bad_action | bad_out | bad_dec
    res = {"n": int(len(bad)), "mismatches": int(bad.sum()), "status_mismatches": int(bad_status.sum()),
           "action_mismatches": int(bad_action.sum()), "output_mismatches": int(bad_out.sum()),
           "decide_vs_forward_mismatches": int(bad_dec.sum()), "tolerance": "exact (bitwise)",
           "first_mismatches": []}
    if dtype == "float32":
        tf = t.out.view(np.float32).astype(np.float64)
        hf = h["out"].view(np.float32).astype(np.float64)
        res["max_abs_diff"] = float(np.max(np.abs(tf - hf))) if len(tf) else 0.0
        res["bit_exact_rows"] = int((~bad_out).sum())
        if FLOAT_CONTRACT != "off":
            scale = np.maximum(1.0, np.abs(hf).max(axis=1))
            tol = FLOAT_TOL * scale
            bad_out = (np.abs(tf - hf) > tol[:, None]).any(axis=1)
            top2 = np.sort(hf, axis=1)
            near_tie = (top2[:, -1] - top2[:, -2]) <= tol
            bad_action = bad_action & ~near_tie
            bad = bad_status | bad_action | bad_out | bad_dec
            res.update(mismatches=int(bad.sum()), action_mismatches=int(bad_action.sum()),
                       output_mismatches=int(bad_out.sum()), near_ties=int(near_tie.sum()),
                       tolerance=f"|diff| <= {FLOAT_TOL:g} * max(1, max|logit|); action equal unless a near-tie")
    else:
        res["max_abs_diff"] = int(np.max(np.abs(t.out - h["out"]))) if len(t.out) else 0
    for i in np.flatnonzero(bad)[:5]:
        res["first_mismatches"].append({
            "vector": int(i), "target": {"status": int(t.status[i]), "action": int(t.action[i]),
                                         "out": [int(x) for x in t.out[i]]},
            "host": {"status": int(h["status"][i]), "action": int(h["action"][i]),
                     "out": [int(x) for x in h["out"][i]]}})
    return res


# ---------------------------------------------------------------- footprint

def policy_footprint(b: dict, consts: dict[str, int], entry: str | None = "policy_decide_raw",
                     image: str = "footprint") -> dict:
    pol_dir = str(b["dir"] / "policy")
    har_dir = str(b["dir"] / "harness")

    req = fpr.archive_requesters(b["dir"] / f"{image}.map")

    def group(obj: str) -> str | None:
        if obj.startswith(pol_dir):
            return "policy"
        if obj.startswith(har_dir):
            return "harness"
        if ".a(" in obj:
            # a library member counts for the policy when a policy object pulled it in
            root = fpr.root_requester(obj, req)
            return "libs" if root.startswith(pol_dir) else "harness_libs"
        return "other"

    secs = fpr.parse_map(b["dir"] / f"{image}.map")
    groups = fpr.sizes_by_group(secs, group)
    per_obj = fpr.sizes_by_group(secs, lambda o: Path(o.split("(")[0]).name + (
        "(" + o.split("(", 1)[1] if "(" in o else "") if group(o) in ("policy", "libs") else None)
    # the weights: rodata of the policy objects (the generated header's const arrays)
    funcs: dict[str, fpr.Func] = {}
    pol = Path(pol_dir)
    fpr.read_su(sorted(pol.glob("*.su")), funcs)
    fpr.read_ci(sorted(pol.glob("*.ci")), funcs)
    stack, chain = None, []
    if entry is not None:
        dis = fpr.disasm_functions(b["images"][image])
        stack, chain = fpr.worst_stack(entry, funcs, dis)
    pol_sz = groups.get("policy", {"text": 0, "rodata": 0, "data": 0, "bss": 0, "flash": 0, "ram": 0})
    lib_sz = groups.get("libs", {"text": 0, "rodata": 0, "data": 0, "bss": 0, "flash": 0, "ram": 0})
    return {
        "entry": entry,
        "policy": pol_sz, "libs": lib_sz,
        "flash": pol_sz["flash"] + lib_sz["flash"], "ram": pol_sz["ram"] + lib_sz["ram"],
        "per_object": per_obj,
        "stack": stack, "stack_chain": [{"function": f, "frame": s, "kind": k} for f, s, k in chain],
        "header": {k: v for k, v in consts.items() if "BYTES" in k},
    }


# ---------------------------------------------------------------- main

def insns(ticks: np.ndarray | int, calib: int, core: Core) -> np.ndarray:
    """SysTick ticks -> guest instructions: ticks * (1e9 / cpu_hz) ns / 2^shift ns, minus the
    empty measurement (two back-to-back SysTick reads)."""
    ns_per_tick = 1e9 / core.cpu_hz
    return np.rint((np.asarray(ticks) - calib) * ns_per_tick / (1 << core.icount_shift))


def do_variant(v: Variant, obs: np.ndarray, vec_dir: Path, build_root: Path, timeout: float) -> dict:
    b = build_variant(v, vec_dir, build_root)
    consts = header_constants(b["weights_h"])
    n_out = consts.get("POLICY_N_OUTPUTS", 3)
    core = CORES[v.core]
    rc, text, secs = run_image(b["images"]["image"], core, timeout)
    (b["dir"] / "qemu_stdout.txt").write_text(text)
    res = {"variant": v.name, "dtype": v.dtype, "core": v.core, "opt": v.opt, "machine": b["machine"],
           "exit_status": rc, "qemu_seconds": round(secs, 2), "warnings": b["warnings"],
           "policy_sources": b["sources"]}
    try:
        t = parse_output(text, len(obs), n_out, v.dtype == "float32")
    except TargetError as e:
        res["error"] = f"{e}; qemu exit {rc}; output in {b['dir'] / 'qemu_stdout.txt'}"
        return res
    res["checksum_ok"] = checksum_of(t) == t.checksum and t.n_done == len(obs)
    res["checksum"] = t.checksum
    h = host_reference(v.dtype, obs, n_out)
    res["compare"] = compare(v.dtype, t, h)
    i_fwd, i_dec = insns(t.ticks_fwd, t.calib, core), insns(t.ticks_dec, t.calib, core)
    res["instructions"] = {
        "what": f"guest instructions under emulation (qemu -icount shift={core.icount_shift}), not cycles",
        "icount_shift": core.icount_shift, "systick_hz": core.cpu_hz,
        "decide_mean": float(i_dec.mean()), "decide_min": int(i_dec.min()), "decide_max": int(i_dec.max()),
        "forward_mean": float(i_fwd.mean()), "forward_min": int(i_fwd.min()), "forward_max": int(i_fwd.max()),
        "n_decisions": int(len(i_dec)), "calib_ticks": t.calib}
    res["stack_measured"] = {"forward": t.stack_fwd, "decide": t.stack_dec}
    try:
        res["footprint"] = policy_footprint(b, consts)
        full = policy_footprint(b, consts, None, "footprint_all")
        res["footprint"]["all_raw_api"] = {k: full[k] for k in ("policy", "libs", "flash", "ram")}
    except fpr.FootprintError as e:
        res["error"] = f"footprint: {e}"
    return res


def print_tables(results: list[dict], out_dir: Path) -> None:
    print()
    print("Parity with the host C (build/firmware/<dtype>/libpolicy.so) on the same vectors")
    print(f"  {'variant':<18}{'vectors':>8}{'mismatch':>9}{'exit':>6}{'checksum':>10}  tolerance")
    for r in results:
        if "compare" not in r:
            print(f"  {r['variant']:<18}  FAILED: {r.get('error', '?')}")
            continue
        c = r["compare"]
        print(f"  {r['variant']:<18}{c['n']:>8}{c['mismatches']:>9}{r['exit_status']:>6}"
              f"{'ok' if r['checksum_ok'] else 'BAD':>10}  {c['tolerance']}")
        for m in c["first_mismatches"]:
            print(f"      NOT OK vector {m['vector']} (row {m['vector'] + 2} of {out_dir / 'vectors.csv'}): "
                  f"target status {m['target']['status']} action {m['target']['action']} out {m['target']['out']}"
                  f" | host status {m['host']['status']} action {m['host']['action']} out {m['host']['out']}")
        if c["first_mismatches"]:
            print(f"      max |out difference| {c['max_abs_diff']}; rebuild both sides with `make target` "
                  f"(it re-runs make export); the image's output: {out_dir / r['variant'] / 'qemu_stdout.txt'}")
    print()
    print("Footprint of the policy (decision entry policy_decide_raw; bytes)")
    print(f"  {'variant':<18}{'text':>7}{'rodata':>8}{'data':>6}{'bss':>5}{'+libgcc':>8}{'flash':>7}"
          f"{'RAM':>5}{'stack':>7}{'meas.':>7}  header says")
    for r in results:
        if "footprint" not in r:
            continue
        f = r["footprint"]
        p = f["policy"]
        hdr = ", ".join(f"{k.removeprefix('POLICY_')}={v}" for k, v in f["header"].items())
        print(f"  {r['variant']:<18}{p['text']:>7}{p['rodata']:>8}{p['data']:>6}{p['bss']:>5}"
              f"{f['libs']['flash']:>8}{f['flash']:>7}{f['ram']:>5}{f['stack']:>7}"
              f"{r['stack_measured']['decide']:>7}  {hdr}")
    print("  flash = text + rodata + data of the policy objects + the libgcc/libc helpers they pull in;")
    print("  RAM = data + bss; stack = static worst case (.su + call graph); meas. = painted high-water mark")
    print()
    print("Against the generated header (POLICY_WEIGHT_BYTES counts the exp tables of the sampling head,")
    print("2 x 256 x 4 B in the integer builds, which a decide-only link drops; rodata also holds the")
    print("per-layer descriptors; POLICY_SCRATCH_BYTES counts data buffers, the stack adds frames and saved registers)")
    print(f"  {'variant':<18}{'WEIGHT_BYTES':>13}{'rodata decide':>14}{'rodata all-raw':>15}"
          f"{'SCRATCH_BYTES':>14}{'stack static':>13}{'measured':>9}")
    for r in results:
        if "footprint" not in r:
            continue
        f = r["footprint"]
        h = f["header"]
        print(f"  {r['variant']:<18}{h.get('POLICY_WEIGHT_BYTES', -1):>13}{f['policy']['rodata']:>14}"
              f"{f['all_raw_api']['policy']['rodata']:>15}{h.get('POLICY_SCRATCH_BYTES', -1):>14}"
              f"{f['stack']:>13}{r['stack_measured']['decide']:>9}")
    print()
    print("Instructions per decision: guest instructions under emulation (qemu -icount), not cycles")
    print(f"  {'variant':<18}{'decide mean':>12}{'min':>8}{'max':>8}{'forward mean':>14}")
    for r in results:
        if "instructions" not in r:
            continue
        i = r["instructions"]
        print(f"  {r['variant']:<18}{i['decide_mean']:>12.1f}{i['decide_min']:>8}{i['decide_max']:>8}"
              f"{i['forward_mean']:>14.1f}")


def main(argv: list[str] | None = None) -> int:
    global FIRMWARE_C, FIRMWARE_OUT, FLOAT_CONTRACT
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=3000, help="test vectors (default 3000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="few vectors, -O2 only (the test's small version)")
    ap.add_argument("--dtypes", default=",".join(DTYPES))
    ap.add_argument("--cores", default=",".join(CORES))
    ap.add_argument("--opts", default=",".join(OPTS))
    ap.add_argument("--n-soft-float", type=int, default=None,
                    help="fewer vectors for float32 on the FPU-less M3 (soft float: ~15x the instructions); "
                         "default all")
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "target")
    ap.add_argument("--src", type=Path, default=HERE.parent, help="firmware C sources (default firmware_c/)")
    ap.add_argument("--firmware", type=Path, default=ROOT / "build" / "firmware",
                    help="make export's output, one folder per dtype (default build/firmware/)")
    ap.add_argument("--float-contract", choices=("off", "fast"), default="off",
                    help="float32 builds: -ffp-contract (off: bit-exact; fast: FMA, compared with a tolerance)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per qemu run")
    args = ap.parse_args(argv)
    FIRMWARE_C, FIRMWARE_OUT = args.src.resolve(), args.firmware.resolve()
    FLOAT_CONTRACT = args.float_contract
    if args.quick:
        args.n = min(args.n, 300)
        args.opts = "O2"
        if args.n_soft_float is None:
            args.n_soft_float = 100
    try:
        for tool in (GCC, QEMU, "arm-none-eabi-objdump"):
            which_or_fail(tool)
        dtypes = [d for d in args.dtypes.split(",") if d]
        for d in dtypes:
            if d not in DTYPES:
                raise TargetError(f"dtype {d!r} not supported; choose from {', '.join(DTYPES)}")
            if not (firmware_dir(d) / "policy_weights.h").is_file():
                raise TargetError(f"{firmware_dir(d) / 'policy_weights.h'} missing: run `make export` "
                                  f"(it writes int8, int16 and float32)")
        cores, opts = [c for c in args.cores.split(",") if c], [o for o in args.opts.split(",") if o]
        for c in cores:
            if c not in CORES:
                raise TargetError(f"core {c!r} not supported; choose from {', '.join(CORES)}")
        for o in opts:
            if o not in OPTS:
                raise TargetError(f"opt {o!r} not supported; choose from {', '.join(OPTS)}")
        variants = [Variant(d, c, o) for d in dtypes for c in cores for o in opts if d in CORES[c].dtypes]
        for d in dtypes:
            c = header_constants(firmware_dir(d) / "policy_weights.h")
            if c.get("POLICY_N_INPUTS") != N_INPUTS or c.get("POLICY_D_MAX_PX") != D_MAX_PX:
                raise TargetError(f"{firmware_dir(d) / 'policy_weights.h'}: POLICY_N_INPUTS "
                                  f"{c.get('POLICY_N_INPUTS')}, POLICY_D_MAX_PX {c.get('POLICY_D_MAX_PX')}; "
                                  f"the vectors are made for {N_INPUTS} inputs and d_max {D_MAX_PX} px")
        obs = make_vectors(args.n, args.seed)
        digest = write_vectors(obs, args.out, args.seed)
        n_soft = min(args.n_soft_float if args.n_soft_float is not None else args.n, args.n)
        obs_soft, soft_dir = obs, args.out
        if n_soft < len(obs):  # the first n_soft rows (edge cases first) for float32 without an FPU
            obs_soft, soft_dir = obs[:n_soft], args.out / "soft_float"
            write_vectors(obs_soft, soft_dir, args.seed)
        t0 = time.monotonic()
        with cf.ThreadPoolExecutor(max_workers=args.jobs) as ex:
            futs = []
            for v in variants:
                soft = v.dtype == "float32" and not CORES[v.core].has_fpu
                futs.append(ex.submit(do_variant, v, obs_soft if soft else obs, soft_dir if soft else args.out,
                                      args.out, args.timeout))
            results = [f.result() for f in futs]
    except TargetError as e:
        print(f"run_target: {e}", file=sys.stderr)
        return 1
    print_tables(results, args.out)
    ok = all("compare" in r and r["compare"]["mismatches"] == 0 and r["exit_status"] == 0 and r["checksum_ok"]
             and "error" not in r for r in results)
    summary = {"vectors": {"n": int(len(obs)), "seed": args.seed, "sha256": digest,
                           "n_float32_soft": int(n_soft)},
               "cores": {k: {"machine": c.machine, "cflags": list(c.cflags), "systick_hz": c.cpu_hz,
                             "icount_shift": c.icount_shift} for k, c in CORES.items()}, "ok": ok,
               "seconds": round(time.monotonic() - t0, 1), "variants": results}
    fp = {r["variant"]: r["footprint"] for r in results if "footprint" in r}
    (args.out / "footprint.json").write_text(json.dumps(fp, indent=2, sort_keys=True) + "\n")
    slim = [{k: v for k, v in r.items() if k != "footprint"} for r in results]
    (args.out / "target.json").write_text(json.dumps({**summary, "variants": slim}, indent=2, sort_keys=True) + "\n")
    line = {"ok": ok, "variants": len(results),
            "mismatches": sum(r.get("compare", {}).get("mismatches", 1) for r in results),
            "vectors_sha256": digest[:16],
            "checksums": {r["variant"]: r.get("checksum", "") for r in results},
            "insns_per_decision": {r["variant"]: round(r["instructions"]["decide_mean"], 1)
                                   for r in results if "instructions" in r}}
    print()
    print("target " + json.dumps(line, sort_keys=True))
    print(f"wrote {args.out / 'footprint.json'} and {args.out / 'target.json'}")
    if not ok:
        print("run_target: FAILED (see the tables; per-variant qemu output in build/target/<variant>/qemu_stdout.txt)",
              file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
