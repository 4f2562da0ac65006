"""Build the policy for Cortex-M, run it under qemu, compare bit for bit with the host C.

    .venv/bin/python -m host_sim.target            # what `make target` runs
    .venv/bin/python -m host_sim.target --quick    # the small version the test runs

Enters: the generated firmware of `make export` (build/firmware/<dtype>/policy_weights.h and
        libpolicy.so for int8, int16, float32), the firmware sources firmware_c/*.c, and for the
        step images the shipped short-memory model (build/model/policy.onnx of `make train` when its
        n_prev > 0, else the seeded untrained stand-in training.onnx_export.export_seeded of the
        deployed shape), exported here for int8 and int16. Sources and warning flags:
        export.csources; the host reference: host_sim.binding on the export's libpolicy.so.
Leaves: build/target/vectors.{csv,h}       the test vectors (fixed seed), C array in the image
        build/target/steps.{csv,h}         the step sequences (episodes with resets), same seed
        build/target/<dtype>-<core>-<opt>/  objects, .su/.ci, image.elf/.map, qemu output
        build/target/step-<dtype>-<core>-<opt>/  the same for the step images (short-memory model)
        build/target/memory/               the memory model's export (firmware/<dtype>/), the stand-in
        build/target/footprint.json         flash / static RAM / worst-case stack per variant
        build/target/target.json            mismatches, exit statuses, instructions per decision / step
        and the tables on stdout. Exit status 1 on any mismatch, failed run or missing tool.

Instructions are instructions under emulation (qemu -icount), not cycles: see README.md.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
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

from export import emulator as emu
from export.build import export as export_build
from export.contract import D_MAX_PX, N_ACTIONS, N_RANGES, N_SENSORS, PHI_RAW_MAX, input_columns
from export.csources import REPO as ROOT, STD, WARN as CSOURCES_WARN, policy_sources as csources_policy_sources
from export.onnx_reader import load_model
from host_sim import footprint as fpr
from host_sim.binding import EscapeParams, Policy, Shield as CShield, escape_states, prng_seed
from host_sim.parity import HOSTILE, add_memory
from world.shield import DEFAULT_SHIELD, shield_action

FIRMWARE_C = ROOT / "firmware_c"
HERE = FIRMWARE_C / "target"  # the harness C sources and linker scripts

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
WARN = list(CSOURCES_WARN)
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


def decide_vectors(n: int, seed: int, n_prev: int) -> np.ndarray:
    """(n, 18 + 3 n_prev) int16 full inputs of the decide images: make_vectors' sensor rows, then for a
    memory model the memory one-hots cycling through every state, a share with hostile entries (the
    parity harness's host_sim.parity.add_memory)."""
    obs = make_vectors(n, seed)
    return add_memory(obs.astype(np.int64), n_prev, np.random.default_rng([seed, 0x3E3]), hostile=HOSTILE).astype(np.int16)


def write_vectors(obs: np.ndarray, out_dir: Path, seed: int) -> str:
    """vectors.csv (the host's input) and vectors.h (the image's); returns the sha256 of the data."""
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256(obs.astype("<i2").tobytes()).hexdigest()
    header = ",".join(input_columns((obs.shape[1] - N_SENSORS) // N_ACTIONS))
    csv = header + "\n" + "".join(",".join(str(int(v)) for v in row) + "\n" for row in obs)
    (out_dir / "vectors.csv").write_text(csv)
    lines = [
        f"/* GENERATED by host_sim/target.py (seed {seed}) - DO NOT EDIT.",
        f" * {len(obs)} raw observation rows (policy.h units: px, centidegrees), sha256 {digest}. */",
        "#ifndef TV_VECTORS_H",
        "#define TV_VECTORS_H",
        "#include <stdint.h>",
        f"#define TV_N {len(obs)}u",
        f"static const int16_t tv_obs[TV_N][{obs.shape[1]}] = {{",
    ]
    lines += ["    {" + ", ".join(str(int(v)) for v in row) + "}," for row in obs]
    lines += ["};", "#endif", ""]
    (out_dir / "vectors.h").write_text("\n".join(lines))
    return digest


# step sequences (step_main.c): an operation before each step
OP_NONE, OP_RESET, OP_BAD_MEM = 0, 1, 2
BAD_MEM = 0x7F   # written into prev[0] by OP_BAD_MEM: neither an action nor POLICY_MEM_NONE


# the escape stream's policy_escape_t: windows far shorter than the deployed 18 / 30 (world.escape.DEFAULT_ESCAPE),
# so that they open, draw and close within the 2..24-step episodes
STEP_ESCAPE = {"after": 3, "span": 4}


def step_escape(seed: int) -> dict:
    """The step image's escape parameters and its seed rule: the episode that starts at step i starts
    from the xorshift32 state seed_base + i (odd and below 2**31, so nonzero for any i < 2**31)."""
    return {**STEP_ESCAPE, "seed_base": (prng_seed(seed, 0) % (1 << 31)) | 1}


@dataclass(frozen=True)
class Steps:
    sensors: np.ndarray   # (n, 18) int16, policy.h units
    ops: np.ndarray       # (n,) OP_*
    shield: dict          # policy_shield_t fields in px (world.shield.DEFAULT_SHIELD)
    escape: dict          # step_escape(seed): policy_escape_t fields and the episodes' rng seed_base


def make_steps(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n steps in episodes of 2..24 steps, each started by OP_RESET; returns (sensors, ops).

    An episode starts from a row of make_vectors (edge cases and out-of-domain rows included) and
    drifts: each step moves every range by -12..12 px (clamped to [0, d_max]) and phi by
    -15..15 deg (wrapped into the domain), so ranges close in and open again and the shield has
    obstacles to veto; one step in 10 jumps to another row of the pool instead. One step in 50
    (not an episode start) gets OP_BAD_MEM.
    """
    rng = np.random.default_rng(seed + 1)
    pool = make_vectors(max(400, n), seed).astype(np.int64)
    sensors = np.zeros((n, N_SENSORS), np.int64)
    ops = np.zeros(n, np.uint8)
    i = 0
    while i < n:
        length = int(rng.integers(2, 25))
        ops[i] = OP_RESET
        row = pool[int(rng.integers(0, len(pool)))].copy()
        for t in range(i, min(n, i + length)):
            if t > i:
                if rng.random() < 0.1:
                    row = pool[int(rng.integers(0, len(pool)))].copy()
                else:
                    row[:17] = np.clip(row[:17] + rng.integers(-12, 13, 17), 0, D_MAX_PX)
                    phi = int(row[17]) + int(rng.integers(-1500, 1501))
                    row[17] = (phi + PHI_RAW_MAX - 1) % (2 * PHI_RAW_MAX) - PHI_RAW_MAX + 1  # (-18000, 18000]
                if rng.random() < 0.02:
                    ops[t] = OP_BAD_MEM
            sensors[t] = row
        i += length
    return sensors.astype(np.int16), ops


def write_steps(st: Steps, out_dir: Path, seed: int) -> str:
    """steps.csv (op + sensors) and steps.h (the step image's arrays); returns the sha256 of the data."""
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256(st.ops.tobytes() + st.sensors.astype("<i2").tobytes()).hexdigest()
    header = ",".join(["op"] + [f"d{i}" for i in range(1, 18)] + ["phi"])
    (out_dir / "steps.csv").write_text(header + "\n" + "".join(
        f"{int(o)}," + ",".join(str(int(v)) for v in row) + "\n" for o, row in zip(st.ops, st.sensors)))
    sh = st.shield
    lines = [
        f"/* GENERATED by host_sim/target.py (seed {seed}) - DO NOT EDIT.",
        f" * {len(st.ops)} steps: sensors in policy.h units (px, centidegrees) and an operation before",
        f" * each step (1: episode start, memory reset; 2: prev[0] = ST_BAD_MEM), sha256 {digest}. */",
        "#ifndef ST_STEPS_H",
        "#define ST_STEPS_H",
        "#include <stdint.h>",
        f"#define ST_N {len(st.ops)}u",
        f"#define ST_OP_RESET {OP_RESET}u",
        f"#define ST_OP_BAD_MEM {OP_BAD_MEM}u",
        f"#define ST_BAD_MEM {BAD_MEM}u",
        f"#define ST_SHIELD_STEP {sh['step_px']}",
        f"#define ST_SHIELD_RADIUS {sh['radius_px']}",
        f"#define ST_SHIELD_MARGIN {sh['margin_px']}",
        f"#define ST_ESCAPE_AFTER {st.escape['after']}u",
        f"#define ST_ESCAPE_SPAN {st.escape['span']}u",
        f"#define ST_ESCAPE_SEED {st.escape['seed_base']}u",
        "static const uint8_t st_op[ST_N] = {",
    ]
    lines += ["    " + ", ".join(str(int(o)) for o in st.ops[i:i + 32]) + "," for i in range(0, len(st.ops), 32)]
    lines += ["};", f"static const int16_t st_sensors[ST_N][{N_SENSORS}] = {{"]
    lines += ["    {" + ", ".join(str(int(v)) for v in row) + "}," for row in st.sensors]
    lines += ["};", "#endif", ""]
    (out_dir / "steps.h").write_text("\n".join(lines))
    return digest


# ---------------------------------------------------------------- build

@dataclass(frozen=True)
class Variant:
    dtype: str
    core: str
    opt: str
    kind: str = "decide"   # decide: tv_main.c on the vectors; step: step_main.c on the step sequences

    @property
    def name(self) -> str:
        return ("step-" if self.kind == "step" else "") + f"{self.dtype}-{self.core}-{self.opt}"


def which_or_fail(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        raise TargetError(f"{tool} not found: apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm")
    return path


FIRMWARE_OUT = ROOT / "build" / "firmware"   # --firmware overrides (tests use a stand-in)
MEMORY_FIRMWARE_OUT = ROOT / "build" / "target" / "memory" / "firmware"   # the memory model's export


def firmware_dir(dtype: str, kind: str = "decide") -> Path:
    return (MEMORY_FIRMWARE_OUT if kind == "step" else FIRMWARE_OUT) / dtype


def policy_sources() -> list[Path]:
    """The firmware's C sources (export.csources.POLICY_SRCS) under FIRMWARE_C (--src), not host programs."""
    srcs = csources_policy_sources(root=FIRMWARE_C)
    missing = [p for p in srcs if not p.is_file()]
    if missing:
        raise TargetError(f"firmware sources missing: {', '.join(map(str, missing))} (export.csources lists them)")
    return srcs


def run(cmd: list[str], cwd: Path | None = None, timeout: float | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def compile_one(src: Path, obj: Path, flags: list[str], extra: list[str]) -> str:
    """Compile; returns the warnings text (empty if none). Raises on an error."""
    r = run([GCC, *flags, *extra, "-c", str(src), "-o", str(obj)])
    if r.returncode != 0:
        raise TargetError(f"{GCC} failed on {src}:\n{r.stderr}")
    return r.stderr.strip()


# per kind: (image, harness source, object stem, extra flags); "image" is the one qemu runs, the
# others are footprint images (linked and measured only)
IMAGES = {
    "decide": (("image", "tv_main.c", "tv_main", []), ("footprint", "fp_main.c", "fp_main", []),
               ("footprint_all", "fp_main.c", "fp_main_all", ["-DFP_ALL_RAW"])),
    "step": (("image", "step_main.c", "step_main", []), ("footprint", "fp_main.c", "fp_step", ["-DFP_STEP"]),
             ("footprint_shielded", "fp_main.c", "fp_step_shielded", ["-DFP_STEP_SHIELDED"]),
             ("footprint_escape", "fp_main.c", "fp_step_escape", ["-DFP_STEP_ESCAPE"])),
}


def build_variant(v: Variant, vec_dir: Path, build_root: Path) -> dict:
    core = CORES[v.core]
    machine, cpu_flags = core.machine, list(core.cflags)
    out = build_root / v.name
    if out.exists():
        shutil.rmtree(out)
    (out / "policy").mkdir(parents=True)
    (out / "harness").mkdir()
    wdir = firmware_dir(v.dtype, v.kind)
    base = ["-mthumb", *cpu_flags, f"-{v.opt}", "-g", *STD, "-ffunction-sections", "-fdata-sections",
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
    # the harness: no library calls of its own (no loop-to-memcpy), a fault handler without
    # number printing in the footprint image (startup_lean), so the map's libraries are the policy's
    har_flags = ["-Werror", "-ffreestanding", "-fno-tree-loop-distribute-patterns", f"-I{vec_dir}"]

    def harness(name: str, stem: str, extra: list[str]) -> Path:
        obj = out / "harness" / (stem + ".o")
        w = compile_one(HERE / name, obj, base, har_flags + extra)
        if w:
            warnings[name] = w
        return obj

    startup, semih = harness("startup.c", "startup", []), harness("semihost.c", "semihost", [])
    startup_lean = harness("startup.c", "startup_lean", ["-DSTARTUP_LEAN"])
    ld = ["-mthumb", *cpu_flags, "-nostartfiles", "--specs=nano.specs", "-T", str(HERE / core.ldscript),
          "-Wl,--gc-sections", "-Wl,--no-warn-rwx-segments"]
    libs = ["-Wl,--start-group", "-lc", "-lm", "-lgcc", "-Wl,--end-group"]
    images = {}
    for kind, main_obj, start_obj in ((k, harness(src, stem, extra), startup if k == "image" else startup_lean)
                                      for k, src, stem, extra in IMAGES[v.kind]):
        elf = out / f"{kind}.elf"
        r = run([GCC, *ld, f"-Wl,-Map={out / (kind + '.map')}", "-o", str(elf),
                 str(start_obj), str(semih), str(main_obj), *map(str, pol_objs), *libs])
        if r.returncode != 0:
            hint = ""
            if "overflowed" in r.stderr:
                hint = (f"\n{core.machine}'s memory ({core.ldscript}) is too small for this many vectors "
                        f"(36 B each, in flash): lower --n / --steps or leave the core out with --cores")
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
    layer_rows: np.ndarray = None     # (m,) the vectors timed layer by layer
    layer_ticks: np.ndarray = None    # (m, n_layers) SysTick ticks per layer call


def _parse_lines(text: str, tag: str, cols: int, n: int) -> tuple[list[list[str]], dict[str, list[str]]]:
    """The image's result lines (`tag` with `cols` fields, numbered 0..n-1, in order) and its other
    lines by first word (calib, stack, done, mem)."""
    rows: dict[int, list[str]] = {}
    other: dict[str, list[str]] = {}
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == tag and len(parts) == cols:
            rows[int(parts[1])] = parts
        elif parts[0] == "l":  # tv_main.c's per-layer lines: l <vector> <ticks per layer>
            other.setdefault("l", []).append(" ".join(parts[1:]))
        elif parts[0] != tag:
            other[parts[0]] = parts[1:]
    if sorted(rows) != list(range(n)):
        missing = sorted(set(range(n)) - set(rows))
        raise TargetError(f"target output has {len(rows)} of {n} {'vector' if tag == 'v' else 'step'} lines "
                          f"(first missing: {missing[:5]})")
    return [rows[i] for i in range(n)], other


def _trailer(other: dict[str, list[str]]) -> tuple[int, int, int, int, str]:
    """calib, the two stack figures, done's count and checksum (-1 / "" where a line is missing)."""
    calib = int(other["calib"][0]) if len(other.get("calib", [])) == 1 else -1
    stack = other.get("stack", [])
    sa, sb = (int(stack[0]), int(stack[1])) if len(stack) == 3 else (-1, -1)
    done = other.get("done", [])
    n_done, checksum = (int(done[0]), done[1]) if len(done) == 2 else (-1, "")
    return calib, sa, sb, n_done, checksum


def _column(rows: list[list[str]], k: int) -> np.ndarray:
    return np.array([int(r[k]) for r in rows], dtype=np.int64)


def parse_output(text: str, n: int, n_out: int, is_float: bool) -> TargetRun:
    a, other = _parse_lines(text, "v", 4 + n_out + 4, n)
    out = np.array([[int(x, 16) if is_float else int(x) for x in r[4:4 + n_out]] for r in a],
                   dtype=np.uint32 if is_float else np.int64)
    k0 = 4 + n_out
    calib, stack_fwd, stack_dec, n_done, checksum = _trailer(other)
    lay = [[int(x) for x in line.split()] for line in other.get("l", [])]
    if len({len(r) for r in lay}) > 1:
        raise TargetError("target output has per-layer lines of different lengths")
    lay_arr = np.array(lay, dtype=np.int64).reshape(len(lay), -1)
    return TargetRun(_column(a, 2), _column(a, 3), out, _column(a, k0), _column(a, k0 + 1), _column(a, k0 + 2),
                     _column(a, k0 + 3), calib, stack_fwd, stack_dec, checksum, n_done,
                     lay_arr[:, 0], lay_arr[:, 1:])


STEP_STREAMS = ("plain", "shielded", "escape")   # policy_step_raw, policy_step_shielded_raw, policy_step_escape_raw


@dataclass
class StepStream:
    """One memory's results over the steps (the plain, shielded or escape step)."""
    status: np.ndarray
    action: np.ndarray
    mem: np.ndarray          # (n, k): the memory after each step
    final_mem: np.ndarray    # (k,)
    ticks: np.ndarray
    state: np.ndarray | None = None   # escape: (n, 3) rng, stall, left after each step


@dataclass
class StepRun:
    plain: StepStream
    shielded: StepStream
    escape: StepStream
    calib: int
    stack: int
    stack_shielded: int
    stack_escape: int
    checksum: str
    n_done: int


def parse_step_output(text: str, n: int, k: int) -> StepRun:
    """The step image's lines: per step the three streams' fields (step_main.c), the final memories,
    the escape step's stack and the trailer."""
    a, other = _parse_lines(text, "s", 2 + 3 * (k + 3) + 3, n)
    final = other.get("mem", [])
    if len(final) != 3 * k:
        raise TargetError(f"target output has no final 'mem' line of {3 * k} entries")
    fin = np.array([int(x) for x in final], dtype=np.int64)
    stack_es = other.get("stack_escape", [])
    if len(stack_es) != 1:
        raise TargetError("target output has no 'stack_escape' line of 1 entry")
    cols = lambda lo, w: np.array([[int(x) for x in r[lo:lo + w]] for r in a], dtype=np.int64).reshape(n, w)  # noqa: E731
    calib, stack, stack_sh, n_done, checksum = _trailer(other)
    streams = []
    for s in range(3):
        j = 2 + s * (k + 3)  # first field of stream s
        state = cols(j + 2 + k, 3) if s == 2 else None
        ticks = _column(a, j + 2 + k + (3 if s == 2 else 0))
        streams.append(StepStream(_column(a, j), _column(a, j + 1), cols(j + 2, k), fin[s * k:(s + 1) * k], ticks,
                                  state))
    return StepRun(*streams, calib, stack, stack_sh, int(stack_es[0]), checksum, n_done)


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


def step_checksum_of(r: StepRun) -> str:
    words = []
    streams = [getattr(r, name) for name in STEP_STREAMS]
    for i in range(len(r.plain.status)):
        for s in streams:
            words += [s.status[i], s.action[i]] + [int(x) for x in s.mem[i]]
            if s.state is not None:
                words += [int(x) for x in s.state[i]]
    return fnv1a_words(words + [int(x) for s in streams for x in s.final_mem])


# ---------------------------------------------------------------- host reference

def header_constants(path: Path) -> dict[str, int]:
    """Integer #defines of the generated header (POLICY_N_OUTPUTS, POLICY_WEIGHT_BYTES, ...)."""
    consts = {}
    for m in re.finditer(r"^#define\s+(POLICY_\w+)\s+\(?\s*(-?\d+)[uUlL]*\s*\)?\s*(?:/\*.*)?$",
                         path.read_text(), re.M):
        consts[m.group(1)] = int(m.group(2))
    return consts


def host_reference(dtype: str, obs: np.ndarray, n_out: int) -> dict[str, np.ndarray]:
    """Run the host build (libpolicy.so of `make export`) on the same vectors, one policy_forward_raw per row
    (host_sim.binding); float32 outputs as their uint32 bit patterns."""
    so = firmware_dir(dtype) / "libpolicy.so"
    if not so.is_file():
        raise TargetError(f"{so} missing: run `make export` first")
    pol = Policy(firmware_dir(dtype), probe=False)  # the comparison itself is the check
    action, out, status = pol.forward_raw_rows(np.asarray(obs, np.int16))
    if pol.is_float:
        out = np.ascontiguousarray(out, np.float32).view(np.uint32)
    return {"status": status, "action": action, "out": np.asarray(out)[:, :n_out].astype(np.uint32 if pol.is_float
                                                                                         else np.int64)}


def host_step_reference(dtype: str, st: Steps, k: int) -> dict:
    """The same step sequences through the host build of the memory model (policy_step_raw,
    policy_step_shielded_raw and policy_step_escape_raw of its libpolicy.so through host_sim.binding,
    the operations and the escape seeds applied as the image does), and what the sequences exercise:
    steps whose action the memory changed (vs the same sensors with no previous action,
    policy_forward_raw), the network's "ahead"s that the shield turned, checked against world/shield.py
    (the shield's Python specification) on the network's outputs, and the escape's windows and drawn
    decisions."""
    so = firmware_dir(dtype, "step") / "libpolicy.so"
    if not so.is_file():
        raise TargetError(f"{so} missing: run `make export` first")
    pol = Policy(firmware_dir(dtype, "step"), probe=False)
    shield = CShield(**st.shield)
    n = len(st.ops)
    res = {name: {"status": np.zeros(n, np.int64), "action": np.zeros(n, np.int64), "mem": np.zeros((n, k), np.int64)}
           for name in STEP_STREAMS}
    res["escape"]["state"] = np.zeros((n, 3), np.int64)
    mems = {name: pol.memory(1) for name in STEP_STREAMS}
    escape = EscapeParams(st.escape["after"], st.escape["span"])
    es = escape_states(0, [0])
    memory_changed = vetoes = spec_mismatches = windows = drawn = 0
    for i in range(n):
        sensors = st.sensors[i:i + 1].astype(np.int16)
        for name, m in mems.items():
            if st.ops[i] == OP_RESET:
                pol.reset_memory(m, [0])
            elif st.ops[i] == OP_BAD_MEM:
                m.prev[0, 0] = BAD_MEM
            before = m.prev.copy()
            if name == "escape":
                if st.ops[i] == OP_RESET:
                    es[0] = (st.escape["seed_base"] + i, 0, 0)
                left = int(es["left"][0])
                a, s = pol.step_escape_raw(m, sensors, es, escape, shield, statuses=True)
                drawn += int(left > 0)
                windows += int(left == 0 and es["left"][0] > 0)
                res[name]["state"][i] = (es["rng"][0], es["stall"][0], es["left"][0])
            elif name == "plain":
                a, s = pol.step_raw(m, sensors, None, statuses=True)
                a_net, _ = pol.forward_raw(np.c_[sensors.astype(np.int64), np.zeros((1, N_ACTIONS * k), np.int64)])
                memory_changed += int(a_net[0] != a[0])
            else:
                full, _ = emu.step_inputs(sensors.astype(np.int64), before, k)
                a_net, o = pol.forward_raw(full)
                a, s = pol.step_raw(m, sensors, shield, statuses=True)
                want = int(shield_action(sensors[:, :N_RANGES], a_net, o[:, 1] >= o[:, 2], **st.shield)[0])
                vetoes += int(a_net[0] == 0 and a[0] != 0)
                spec_mismatches += int(want != a[0])
            r = res[name]
            r["status"][i], r["action"][i], r["mem"][i] = s[0], a[0], m.prev[0, :k]
    for name, m in mems.items():
        res[name]["final_mem"] = m.prev[0, :k].astype(np.int64)
    res["exercised"] = {"steps": n, "episodes": int((st.ops == OP_RESET).sum()),
                        "bad_memory_entries": int((st.ops == OP_BAD_MEM).sum()),
                        "memory_changed_action": memory_changed, "shield_vetoes": vetoes,
                        "host_shielded_vs_shield_spec_mismatches": spec_mismatches,
                        "escape_windows": windows, "escape_drawn": drawn}
    return res


def compare_steps(t: StepRun, h: dict) -> dict:
    """Exact: every step's status, action and memory after the step, and the final memories, per stream."""
    res = {"n": int(len(t.plain.status)), "tolerance": "exact", "first_mismatches": []}
    for name in STEP_STREAMS:
        ts, hs = getattr(t, name), h[name]
        bad = (ts.status != hs["status"]) | (ts.action != hs["action"]) | (ts.mem != hs["mem"]).any(axis=1)
        if ts.state is not None:  # the escape state after the step too
            bad |= (ts.state != hs["state"]).any(axis=1)
        res[f"{name}_mismatches"] = int(bad.sum())
        res[f"{name}_final_memory_ok"] = bool(np.array_equal(ts.final_mem, hs["final_mem"]))
        for i in np.flatnonzero(bad)[:3]:
            tgt = {"status": int(ts.status[i]), "action": int(ts.action[i]), "mem": ts.mem[i].tolist()}
            hst = {"status": int(hs["status"][i]), "action": int(hs["action"][i]), "mem": hs["mem"][i].tolist()}
            if ts.state is not None:
                tgt["state"], hst["state"] = ts.state[i].tolist(), hs["state"][i].tolist()
            res["first_mismatches"].append({"stream": name, "step": int(i), "target": tgt, "host": hst})
    res["mismatches"] = (sum(res[f"{name}_mismatches"] + (not res[f"{name}_final_memory_ok"]) for name in STEP_STREAMS)
                         + h["exercised"]["host_shielded_vs_shield_spec_mismatches"])
    return res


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


def layer_shapes(weights_h: Path) -> list[tuple[int, int]]:
    """(n_in, n_out) of each layer, from the generated header's policy_layers table."""
    return [(int(a), int(b)) for a, b in re.findall(r"\{ \.n_in = (\d+), \.n_out = (\d+)", weights_h.read_text())]


def layer_kernels(dtype: str, n_layers: int, first_w16: bool) -> list[str]:
    """The kernel policy_forward_one (policy.c) calls for each layer, as tv_main.c's tv_layers does."""
    if dtype == "float32":
        return ["policy_fc_f32"] * n_layers
    act = "s8" if dtype == "int8" else "s16"
    first = f"policy_fc_w16_{act}" if first_w16 else ("policy_fc_s16_s8" if dtype == "int8" else "policy_fc_s16")
    if n_layers == 1:
        return ["policy_fc_acc_w16" if first_w16 else "policy_fc_acc_s16"]
    return [first] + [f"policy_fc_{act}"] * (n_layers - 2) + [f"policy_fc_acc_{act}"]


def layer_budget(t: "TargetRun", consts: dict[str, int], weights_h: Path, dtype: str, core: Core) -> dict:
    """Instructions per layer call (tv_main.c's l lines: the same SysTick / -icount measure as the
    decision, calib subtracted), and what the decision spends outside the layers (sanitizing,
    input scaling, argmax, calls) on the same vectors."""
    shapes = layer_shapes(weights_h)
    if t.layer_ticks is None or not len(t.layer_rows):
        return {"n_vectors": 0, "layers": []}
    if t.layer_ticks.shape[1] != len(shapes):
        raise TargetError(f"target printed {t.layer_ticks.shape[1]} layers per line, {weights_h} has {len(shapes)}")
    ins = insns(t.layer_ticks, t.calib, core)
    kernels = layer_kernels(dtype, len(shapes), bool(consts.get("POLICY_FIRST_W16", 0)))
    layers = []
    for k, ((n_in, n_out), name) in enumerate(zip(shapes, kernels)):
        col = ins[:, k]
        layers.append({"layer": k, "kernel": name, "n_in": n_in, "n_out": n_out, "macs": n_in * n_out,
                       "mean": float(col.mean()), "min": int(col.min()), "max": int(col.max()),
                       "per_mac": float(col.mean()) / (n_in * n_out)})
    dec = insns(t.ticks_dec[t.layer_rows], t.calib, core)
    return {"n_vectors": int(len(t.layer_rows)), "layers": layers,
            "layers_mean": float(ins.sum(axis=1).mean()), "decide_mean": float(dec.mean()),
            "outside_layers_mean": float((dec - ins.sum(axis=1)).mean())}


def _insn_stats(name: str, i: np.ndarray) -> dict:
    return {f"{name}_mean": float(i.mean()), f"{name}_min": int(i.min()), f"{name}_max": int(i.max())}


def do_variant(v: Variant, inputs: "np.ndarray | Steps", vec_dir: Path, build_root: Path, timeout: float) -> dict:
    """Build, run under qemu, compare with the host, measure. inputs: the vectors (decide images) or
    the step sequences (step images)."""
    b = build_variant(v, vec_dir, build_root)
    consts = header_constants(b["weights_h"])
    n_out = consts.get("POLICY_N_OUTPUTS", 3)
    core = CORES[v.core]
    rc, text, secs = run_image(b["images"]["image"], core, timeout)
    (b["dir"] / "qemu_stdout.txt").write_text(text)
    res = {"variant": v.name, "kind": v.kind, "dtype": v.dtype, "core": v.core, "opt": v.opt,
           "machine": b["machine"], "exit_status": rc, "qemu_seconds": round(secs, 2), "warnings": b["warnings"],
           "policy_sources": b["sources"]}
    step = v.kind == "step"
    k = consts.get("POLICY_N_PREV", 0)
    n = len(inputs.ops) if step else len(inputs)
    try:
        t = parse_step_output(text, n, k) if step else parse_output(text, n, n_out, v.dtype == "float32")
    except TargetError as e:
        res["error"] = f"{e}; qemu exit {rc}; output in {b['dir'] / 'qemu_stdout.txt'}"
        return res
    res["checksum_ok"] = (step_checksum_of(t) if step else checksum_of(t)) == t.checksum and t.n_done == n
    res["checksum"] = t.checksum
    res["instructions"] = {
        "what": f"guest instructions under emulation (qemu -icount shift={core.icount_shift}), not cycles",
        "icount_shift": core.icount_shift, "systick_hz": core.cpu_hz, "calib_ticks": t.calib}
    if step:
        h = host_step_reference(v.dtype, inputs, k)
        res["n_prev"] = k
        res["compare"] = compare_steps(t, h)
        res["exercised"] = h["exercised"]
        res["instructions"].update(**_insn_stats("step", insns(t.plain.ticks, t.calib, core)),
                                   **_insn_stats("step_shielded", insns(t.shielded.ticks, t.calib, core)),
                                   **_insn_stats("step_escape", insns(t.escape.ticks, t.calib, core)),
                                   n_steps=n)
        res["stack_measured"] = {"step": t.stack, "step_shielded": t.stack_shielded, "step_escape": t.stack_escape}
    else:
        res["compare"] = compare(v.dtype, t, host_reference(v.dtype, inputs, n_out))
        res["instructions"].update(**_insn_stats("decide", insns(t.ticks_dec, t.calib, core)),
                                   **_insn_stats("forward", insns(t.ticks_fwd, t.calib, core)), n_decisions=n)
        try:
            res["instructions"]["per_layer"] = layer_budget(t, consts, b["weights_h"], v.dtype, core)
        except TargetError as e:
            res["error"] = str(e)
        res["stack_measured"] = {"forward": t.stack_fwd, "decide": t.stack_dec}
    try:
        if step:
            res["footprint"] = policy_footprint(b, consts, "policy_step_raw")
            res["footprint"]["shielded"] = policy_footprint(b, consts, "policy_step_shielded_raw",
                                                            "footprint_shielded")
            res["footprint"]["escape"] = policy_footprint(b, consts, "policy_step_escape_raw", "footprint_escape")
        else:
            res["footprint"] = policy_footprint(b, consts)
            full = policy_footprint(b, consts, None, "footprint_all")
            res["footprint"]["all_raw_api"] = {k: full[k] for k in ("policy", "libs", "flash", "ram")}
    except fpr.FootprintError as e:
        res["error"] = f"footprint: {e}"
    return res


def footprint_header(name: str, w: int) -> str:
    return (f"  {name:<{w}}{'text':>7}{'rodata':>8}{'data':>6}{'bss':>5}{'+libgcc':>8}{'flash':>7}"
            f"{'RAM':>5}{'stack':>7}{'meas.':>7}  header says")


FOOTPRINT_NOTE = ("  flash = text + rodata + data of the policy objects + the libgcc/libc helpers they pull in;\n"
                  "  RAM = data + bss; stack = static worst case (.su + call graph); meas. = painted high-water mark")


def footprint_row(name: str, w: int, f: dict, measured: int | None) -> str:
    p = f["policy"]
    hdr = ", ".join(f"{k.removeprefix('POLICY_')}={v}" for k, v in f["header"].items())
    return (f"  {name:<{w}}{p['text']:>7}{p['rodata']:>8}{p['data']:>6}{p['bss']:>5}"
            f"{f['libs']['flash']:>8}{f['flash']:>7}{f['ram']:>5}{f['stack']:>7}{'-' if measured is None else measured:>7}"
            f"  {hdr}")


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
    print(footprint_header("variant", 18))
    for r in results:
        if "footprint" in r:
            print(footprint_row(r["variant"], 18, r["footprint"], r["stack_measured"]["decide"]))
    print(FOOTPRINT_NOTE)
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
    print_layer_table(results)


def print_layer_table(results: list[dict]) -> None:
    """Instructions per layer (mean per call) and outside the layers, per variant; per MAC below."""
    rows = [r for r in results if r.get("instructions", {}).get("per_layer", {}).get("layers")]
    if not rows:
        return
    n_layers = max(len(r["instructions"]["per_layer"]["layers"]) for r in rows)
    first = rows[0]["instructions"]["per_layer"]
    print()
    print(f"Instructions per layer (the same SysTick / -icount measure, each kernel call timed on its own; mean over "
          f"{first['n_vectors']} vectors per variant); outside = decide - layers on those vectors")
    shapes = "  ".join(f"L{x['layer']} {x['n_in']}x{x['n_out']}" for x in first["layers"])
    print(f"  shapes: {shapes}")
    print(f"  {'variant':<18}" + "".join(f"{'L' + str(k):>9}" for k in range(n_layers))
          + f"{'outside':>9}{'decide':>9}   instructions per multiply-accumulate, by layer")
    for r in rows:
        pl = r["instructions"]["per_layer"]
        cells = "".join(f"{x['mean']:>9.0f}" for x in pl["layers"]) + " " * 9 * (n_layers - len(pl["layers"]))
        per_mac = " ".join(f"{x['per_mac']:.2f}" for x in pl["layers"])
        print(f"  {r['variant']:<18}{cells}{pl['outside_layers_mean']:>9.0f}{pl['decide_mean']:>9.0f}   {per_mac}")


def print_step_tables(results: list[dict], memory: dict, steps: dict, out_dir: Path) -> None:
    sh = steps["shield"]
    print()
    print(f"Short-memory step images: {memory['description']}")
    model = f"model {_rel(memory['model'])} (" if memory["model"] else "("
    print(f"  {model}onnx sha256 {memory['onnx_sha256'][:16]}, n_prev {memory['n_prev']}); "
          f"firmware {_rel(memory['firmware'])}/<dtype>/")
    print(f"  {steps['n']} steps in {steps['episodes']} episodes (reset at each start), {steps['bad_memory_entries']} "
          f"steps after an invalid memory entry; shield step {sh['step_px']}, radius {sh['radius_px']}, "
          f"margin {sh['margin_px']} px; escape (with the shield) after {steps['escape']['after']}, span "
          f"{steps['escape']['span']}, episode rng seed_base + its first step")
    w = 28
    print()
    print("Parity with the host C (the memory model's libpolicy.so: policy_step_raw, policy_step_shielded_raw, "
          "policy_step_escape_raw)")
    print(f"  {'variant':<{w}}{'steps':>6}{'mismatch':>9}{'shielded':>9}{'escape':>7}{'final mem':>10}{'exit':>6}"
          f"{'checksum':>10}  exercised")
    for r in results:
        if "compare" not in r:
            print(f"  {r['variant']:<{w}}  FAILED: {r.get('error', '?')}")
            continue
        c, e = r["compare"], r["exercised"]
        fin = "ok" if all(c[f"{name}_final_memory_ok"] for name in STEP_STREAMS) else "BAD"
        print(f"  {r['variant']:<{w}}{c['n']:>6}{c['plain_mismatches']:>9}{c['shielded_mismatches']:>9}"
              f"{c['escape_mismatches']:>7}{fin:>10}{r['exit_status']:>6}{'ok' if r['checksum_ok'] else 'BAD':>10}"
              f"  memory changed {e['memory_changed_action']} actions, shield turned {e['shield_vetoes']} aheads "
              f"(host vs world/shield.py: {e['host_shielded_vs_shield_spec_mismatches']} mismatches), "
              f"{e['escape_windows']} escape windows, {e['escape_drawn']} drawn decisions")
        for m in c["first_mismatches"]:
            print(f"      NOT OK {m['stream']} step {m['step']} (row {m['step'] + 2} of {out_dir / 'steps.csv'}): "
                  f"target {m['target']} | host {m['host']}; the image's output: "
                  f"{out_dir / r['variant'] / 'qemu_stdout.txt'}")
    print()
    print("Footprint of the policy (step entries policy_step_raw / policy_step_shielded_raw / policy_step_escape_raw; "
          "bytes)")
    print(footprint_header("variant, entry", w))
    for r in results:
        if "footprint" in r:
            f = r["footprint"]
            print(footprint_row(f"{r['variant']} step", w, f, r["stack_measured"]["step"]))
            print(footprint_row(f"{r['variant']} shielded", w, f["shielded"], r["stack_measured"]["step_shielded"]))
            if "escape" in f:
                print(footprint_row(f"{r['variant']} escape", w, f["escape"], r["stack_measured"]["step_escape"]))
    print(FOOTPRINT_NOTE)
    print()
    print("Instructions per step: guest instructions under emulation (qemu -icount), not cycles")
    print(f"  {'variant':<{w}}{'step mean':>12}{'min':>8}{'max':>8}{'shielded mean':>15}{'min':>8}{'max':>8}"
          f"{'escape mean':>13}{'min':>8}{'max':>8}")
    for r in results:
        if "instructions" in r:
            i = r["instructions"]
            print(f"  {r['variant']:<{w}}" + "".join(
                f"{i[f'{e}_mean']:>{m}.1f}{i[f'{e}_min']:>8}{i[f'{e}_max']:>8}"
                for e, m in (("step", 12), ("step_shielded", 15), ("step_escape", 13))))


SHIPPED_MODEL = ROOT / "build" / "model" / "policy.onnx"   # make train: the shipped model
MEMORY_DTYPES = ("int8", "int16")
SEEDED_MEMORY_SEED = 1   # training.onnx_export.export_seeded: the stand-in when the shipped model has no memory


def _check_header(path: Path, want: dict[str, int], what: str) -> dict[str, int]:
    c = header_constants(path)
    bad = {k: c.get(k) for k, v in want.items() if c.get(k) != v}
    if bad:
        raise TargetError(f"{path}: {', '.join(f'{k} {v}' for k, v in bad.items())}; {what} "
                          f"{', '.join(f'{k} {v}' for k, v in want.items())}")
    return c


def shipped_memory_model() -> Path | None:
    """build/model/policy.onnx when it exists and remembers previous actions (metadata n_prev > 0), else None."""
    if not SHIPPED_MODEL.is_file():
        return None
    return SHIPPED_MODEL if load_model(SHIPPED_MODEL).n_prev > 0 else None


def resolve_memory_model(model: str) -> str:
    """--memory-model auto -> the shipped model (build/model/policy.onnx) when its n_prev > 0, else "seeded"."""
    if model != "auto":
        return model
    shipped = shipped_memory_model()
    return str(shipped) if shipped is not None else "seeded"


def prepare_memory(model: str, calib: Path, given_fw: Path | None, dtypes: list[str], out: Path,
                   jobs: int) -> dict:
    """The short-memory model's firmware for the step images; returns what was used.

    given_fw: an export folder (<dtype>/policy_weights.h, libpolicy.so) taken as it is. Else model:
    auto = build/model/policy.onnx when its n_prev > 0 (make train), else the seeded stand-in;
    seeded = the stand-in; or an ONNX path. It is exported for each dtype with python -m export's
    defaults (export.build.export, calibration CSV calib) into out/memory/firmware/<dtype>/.
    """
    global MEMORY_FIRMWARE_OUT
    if given_fw is not None:
        MEMORY_FIRMWARE_OUT = given_fw.resolve()
        model_path, desc = "", f"the export given with --memory-firmware {given_fw}"
    else:
        model = resolve_memory_model(model)
        if model == "seeded":
            from training.onnx_export import export_seeded  # torch: only when the stand-in is needed
            path = out / "memory" / f"seeded_k1_seed{SEEDED_MEMORY_SEED}.onnx"
            path.parent.mkdir(parents=True, exist_ok=True)
            export_seeded(path, n_prev=1, seed=SEEDED_MEMORY_SEED)
            why = (f"{_rel(SHIPPED_MODEL)} missing (make train writes it)" if not SHIPPED_MODEL.is_file()
                   else f"{_rel(SHIPPED_MODEL)} is memoryless (n_prev 0)")
            desc = (f"seeded UNTRAINED stand-in (training.onnx_export.export_seeded, n_prev 1, seed "
                    f"{SEEDED_MEMORY_SEED}, the deployed shape): {why}")
        else:
            path = Path(model)
            if not path.is_file():
                raise TargetError(f"--memory-model {model}: no such file")
            desc = ("the shipped short-memory model (make train)" if path.resolve() == SHIPPED_MODEL.resolve()
                    else "the model given with --memory-model")
        if not calib.is_file():
            raise TargetError(f"calibration {calib} missing: run `make data` or pass --memory-calib")
        MEMORY_FIRMWARE_OUT = (out / "memory" / "firmware").resolve()
        model_path = str(path)

        def export_one(d: str) -> None:  # python -m export's defaults; no policy_eval (not needed here)
            try:
                export_build(path, d, calib=calib, out_dir=MEMORY_FIRMWARE_OUT / d, eval_tool=False)
            except Exception as e:  # the generator's errors say what is wrong with the model
                raise TargetError(f"export of {path} ({d}) failed: {type(e).__name__}: {e}") from e

        with cf.ThreadPoolExecutor(max_workers=jobs) as ex:
            list(ex.map(export_one, dtypes))
    n_prev = set()
    for d in dtypes:
        c = _check_header(firmware_dir(d, "step") / "policy_weights.h",
                          {"POLICY_N_SENSORS": N_SENSORS, "POLICY_N_OUTPUTS": N_ACTIONS, "POLICY_D_MAX_PX": D_MAX_PX},
                          "the step sequences are made for")
        if c.get("POLICY_N_PREV", 0) < 1:
            raise TargetError(f"{firmware_dir(d, 'step') / 'policy_weights.h'}: POLICY_N_PREV "
                              f"{c.get('POLICY_N_PREV', 0)}: not a short-memory model")
        n_prev.add(c["POLICY_N_PREV"])
    qm = json.loads((firmware_dir(dtypes[0], "step") / "policy_model.json").read_text())
    return {"description": desc, "model": model_path, "onnx_sha256": qm.get("onnx_sha256", ""),
            "n_prev": sorted(n_prev)[0] if len(n_prev) == 1 else sorted(n_prev),
            "firmware": str(MEMORY_FIRMWARE_OUT), "dtypes": dtypes}


def _rel(p: str | Path) -> str:
    """p relative to the repository when inside it (for the printed tables)."""
    try:
        return str(Path(p).resolve().relative_to(ROOT))
    except ValueError:
        return str(p)


def _names(arg: str, allowed, what: str) -> list[str]:
    names = [x for x in arg.split(",") if x]
    for x in names:
        if x not in allowed:
            raise TargetError(f"{what} {x!r} not supported; choose from {', '.join(allowed)}")
    return names


def main(argv: list[str] | None = None) -> int:
    global FIRMWARE_C, FIRMWARE_OUT, FLOAT_CONTRACT
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=3000, help="test vectors (default 3000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true",
                    help="few vectors and steps, -O2 only (the test's small version)")
    ap.add_argument("--dtypes", default=",".join(DTYPES), help="decide images ('' for none)")
    ap.add_argument("--cores", default=",".join(CORES))
    ap.add_argument("--opts", default=",".join(OPTS))
    ap.add_argument("--n-soft-float", type=int, default=None,
                    help="fewer vectors for float32 on the FPU-less M3 (soft float: ~15x the instructions); "
                         "default all")
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "target")
    ap.add_argument("--src", type=Path, default=ROOT / "firmware_c", help="firmware C sources (default firmware_c/)")
    ap.add_argument("--firmware", type=Path, default=ROOT / "build" / "firmware",
                    help="make export's output, one folder per dtype (default build/firmware/)")
    ap.add_argument("--float-contract", choices=("off", "fast"), default="off",
                    help="float32 builds: -ffp-contract (off: bit-exact; fast: FMA, compared with a tolerance)")
    ap.add_argument("--steps", type=int, default=2000, help="steps of the step images (default 2000)")
    ap.add_argument("--memory-model", default="auto",
                    help="short-memory ONNX of the step images: auto (build/model/policy.onnx if its n_prev > 0, "
                         "else the seeded stand-in), seeded, none (no step images), or a path")
    ap.add_argument("--memory-calib", type=Path, default=ROOT / "build" / "data" / "expert.csv",
                    help="calibration CSV of the memory model's export (default build/data/expert.csv, "
                         "as make export)")
    ap.add_argument("--memory-firmware", type=Path, default=None,
                    help="an export of a short-memory model (<dtype>/policy_weights.h, libpolicy.so) to use "
                         "as it is instead of exporting --memory-model")
    ap.add_argument("--memory-dtypes", default=",".join(MEMORY_DTYPES), help="step images ('' for none)")
    ap.add_argument("--memory-cores", default=",".join(CORES))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per qemu run")
    args = ap.parse_args(argv)
    FIRMWARE_C, FIRMWARE_OUT = args.src.resolve(), args.firmware.resolve()
    FLOAT_CONTRACT = args.float_contract
    if args.quick:
        args.n = min(args.n, 300)
        args.steps = min(args.steps, 300)
        args.opts = "O2"
        if args.n_soft_float is None:
            args.n_soft_float = 100
    try:
        for tool in (GCC, QEMU, "arm-none-eabi-objdump"):
            which_or_fail(tool)
        dtypes = _names(args.dtypes, DTYPES, "dtype")
        for d in dtypes:
            if not (firmware_dir(d) / "policy_weights.h").is_file():
                raise TargetError(f"{firmware_dir(d) / 'policy_weights.h'} missing: run `make export` "
                                  f"(it writes int8, int16 and float32)")
        cores, opts = _names(args.cores, CORES, "core"), _names(args.opts, OPTS, "opt")
        mem_dtypes = _names(args.memory_dtypes, MEMORY_DTYPES, "memory dtype") if args.memory_model != "none" else []
        mem_cores = _names(args.memory_cores, CORES, "core")
        variants = [Variant(d, c, o) for d in dtypes for c in cores for o in opts if d in CORES[c].dtypes]
        n_prev = header_constants(firmware_dir(dtypes[0]) / "policy_weights.h").get("POLICY_N_PREV", 0)
        for d in dtypes:  # one model for every dtype: one input width
            _check_header(firmware_dir(d) / "policy_weights.h",
                          {"POLICY_N_INPUTS": N_SENSORS + N_ACTIONS * n_prev, "POLICY_D_MAX_PX": D_MAX_PX},
                          f"the vectors are made for (the {dtypes[0]} build's inputs)")
        obs = decide_vectors(args.n, args.seed, n_prev)
        digest = write_vectors(obs, args.out, args.seed)
        n_soft = min(args.n_soft_float if args.n_soft_float is not None else args.n, args.n)
        obs_soft, soft_dir = obs, args.out
        if n_soft < len(obs):  # the first n_soft rows (edge cases first) for float32 without an FPU
            obs_soft, soft_dir = obs[:n_soft], args.out / "soft_float"
            write_vectors(obs_soft, soft_dir, args.seed)
        memory, steps, step_variants = None, None, []
        if mem_dtypes and mem_cores:
            memory = prepare_memory(args.memory_model, args.memory_calib, args.memory_firmware, mem_dtypes,
                                    args.out, args.jobs)
            steps = Steps(*make_steps(args.steps, args.seed), dict(DEFAULT_SHIELD), step_escape(args.seed))
            step_digest = write_steps(steps, args.out, args.seed)
            step_variants = [Variant(d, c, o, "step") for d in mem_dtypes for c in mem_cores for o in opts]
        t0 = time.monotonic()
        with cf.ThreadPoolExecutor(max_workers=args.jobs) as ex:
            futs = []
            for v in variants:
                soft = v.dtype == "float32" and not CORES[v.core].has_fpu
                futs.append(ex.submit(do_variant, v, obs_soft if soft else obs, soft_dir if soft else args.out,
                                      args.out, args.timeout))
            futs += [ex.submit(do_variant, v, steps, args.out, args.out, args.timeout) for v in step_variants]
            all_results = [f.result() for f in futs]
    except TargetError as e:
        print(f"host_sim.target: {e}", file=sys.stderr)
        return 1
    results = [r for r in all_results if r["kind"] == "decide"]
    step_results = [r for r in all_results if r["kind"] == "step"]
    print_tables(results, args.out)
    if step_results:
        step_info = {"n": int(len(steps.ops)), "seed": args.seed, "sha256": step_digest, "shield": steps.shield,
                     "escape": steps.escape,
                     "episodes": int((steps.ops == OP_RESET).sum()),
                     "bad_memory_entries": int((steps.ops == OP_BAD_MEM).sum())}
        print_step_tables(step_results, memory, step_info, args.out)
    ok = all("compare" in r and r["compare"]["mismatches"] == 0 and r["exit_status"] == 0 and r["checksum_ok"]
             and "error" not in r for r in all_results)
    summary = {"vectors": {"n": int(len(obs)), "seed": args.seed, "sha256": digest,
                           "n_float32_soft": int(n_soft)},
               "cores": {k: {"machine": c.machine, "cflags": list(c.cflags), "systick_hz": c.cpu_hz,
                             "icount_shift": c.icount_shift} for k, c in CORES.items()}, "ok": ok,
               "seconds": round(time.monotonic() - t0, 1), "variants": results}
    if step_results:
        summary.update(steps=step_info, memory_model=memory, step_variants=step_results)
    fp = {r["variant"]: r["footprint"] for r in all_results if "footprint" in r}
    (args.out / "footprint.json").write_text(json.dumps(fp, indent=2, sort_keys=True) + "\n")
    slim = {k: [{kk: vv for kk, vv in r.items() if kk != "footprint"} for r in summary[k]]
            for k in ("variants", "step_variants") if k in summary}
    (args.out / "target.json").write_text(json.dumps({**summary, **slim}, indent=2, sort_keys=True) + "\n")
    line = {"ok": ok, "variants": len(results),
            "mismatches": sum(r.get("compare", {}).get("mismatches", 1) for r in results),
            "vectors_sha256": digest[:16],
            "checksums": {r["variant"]: r.get("checksum", "") for r in results},
            "insns_per_decision": {r["variant"]: round(r["instructions"]["decide_mean"], 1)
                                   for r in results if "instructions" in r}}
    if step_results:
        line.update(step_variants=len(step_results), memory_model=memory["model"] or memory["firmware"],
                    step_mismatches=sum(r.get("compare", {}).get("mismatches", 1) for r in step_results),
                    insns_per_step={r["variant"]: [round(r["instructions"][f"{e}_mean"], 1)
                                                   for e in ("step", "step_shielded", "step_escape")]
                                    for r in step_results if "instructions" in r})
    print()
    print("target " + json.dumps(line, sort_keys=True))
    print(f"wrote {args.out / 'footprint.json'} and {args.out / 'target.json'}")
    if not ok:
        print("host_sim.target: FAILED (see the tables; per-variant qemu output in build/target/<variant>/qemu_stdout.txt)",
              file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
