"""The Cortex-M layer loops' requantization under qemu, on cases chosen to hit its edges.

The shipped model's accumulators rarely land on a rounding tie, and never on most exponents. Here one
layer of n_in = 1 with x = 0 makes every accumulator its row's bias, so each output row is one case
(acc, m16, e) of its own: ties and near-ties of the second rounding at every right shift 1..30 for
both signs, right = 0 (e >= 0, up to the domain bound |acc| * 2^e <= INT32_MAX), the domain's extreme
accumulators, negative and small multipliers, results far outside int8 (the clamp), four zero points,
row counts that leave 1, 2 and 3 rows in the last block, int8 and int16 inputs (policy_fc_s8,
policy_fc_s16_s8). Every output must equal export/emulator.py's requantize. Built per core and
optimization level (the M4F -O2 assembly loop, the M4F -Os two-row loop, the Cortex-M3's portable C,
the M0's narrow multiply), double rounding; single rounding on the M4F -O2 (the C loop it takes
there) and the M0.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from export import emulator as emu

ROOT = Path(__file__).resolve().parent.parent
FW = ROOT / "firmware_c"
TARGET = FW / "target"

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sysdeps import require  # noqa: E402

INT32_MAX = 2**31 - 1
CORES = {
    "m4f": (["-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"], "mps2.ld", "mps2-an386"),
    "m3": (["-mcpu=cortex-m3", "-mfloat-abi=soft"], "mps2.ld", "mps2-an385"),
    "m0": (["-mcpu=cortex-m0", "-mfloat-abi=soft"], "microbit.ld", "microbit"),
}
ZS = (-128, -3, 0, 127)


@pytest.fixture(scope="module", autouse=True)
def _tools():
    require("arm-none-eabi-gcc", "qemu-system-arm")


@pytest.fixture(scope="module")
def weights_dirs(tmp_path_factory) -> dict[str, Path]:
    """policy.h includes a generated policy_weights.h: a tiny seeded model's, per rounding."""
    from export.build import export
    from training.onnx_export import export_seeded
    import export_models as em

    d = tmp_path_factory.mktemp("rq_fw")
    calib = em.write_calib_csv(d / "calib.csv", n=200)
    export_seeded(d / "tiny.onnx", n_prev=0, seed=1, hidden=(8,))
    out = {}
    for rounding in ("double", "single"):
        out[rounding] = d / rounding
        export(d / "tiny.onnx", "int8", rounding=rounding, calib=calib, out_dir=out[rounding],
               compile_c_too=False, eval_tool=False)
    return out


def cases(rounding: str, seed: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(acc, m16, e) int64 arrays in policy_mbqm's domain for `rounding`."""
    rng = np.random.default_rng(seed)
    acc, m16, e = [], [], []
    # m16 = 16384 (M = 2^30): srdhm(a, M) = floor((a + 1) / 2), so acc = 2 v - 1 and 2 v put the first
    # rounding's result at v: v on and next to the ties of the second rounding by 2^right
    for right in range(1, 31):
        h = 1 << (right - 1)
        for k in (0, 1, 3):
            for v in (k * 2 * h + h, k * 2 * h + h - 1, k * 2 * h + h + 1):
                for s in (1, -1):
                    for a in (2 * s * v - 1, 2 * s * v):
                        if abs(a) <= INT32_MAX:
                            acc.append(a), m16.append(16384), e.append(-right)
    # right = 0: e >= 0, |acc| * 2^e at and below the bound
    for ex in range(0, 31):
        lim = INT32_MAX >> ex
        for a in (lim, -lim, lim - 1, 1, -1, 0, int(rng.integers(-lim, lim + 1))):
            for m in (16384, 32767, -32768, 3):
                acc.append(a), m16.append(m), e.append(ex)
    # random over the whole domain, extreme accumulators, every kind of multiplier
    n = 1200
    ex = rng.integers(-31, 31, n)
    lim = INT32_MAX >> np.maximum(ex, 0)
    a = (rng.integers(-(2**31), 2**31, n) % (2 * lim + 1)) - lim
    a[:40] = lim[:40]
    a[40:80] = -lim[40:80]
    m = rng.integers(-32768, 32768, n)
    m[::7] = rng.integers(16384, 32768, len(m[::7]))
    m[::11] = 0
    acc += a.tolist()
    m16 += m.tolist()
    e += ex.tolist()
    acc, m16, e = (np.asarray(v, np.int64) for v in (acc, m16, e))
    # the C adds the zero point in int32: results within 128 of the int32 ends are left out (single
    # rounding's domain also needs e <= 30)
    r = emu.mbqm(acc, m16 * 65536, e, rounding)
    keep = (np.abs(r) <= INT32_MAX - 128) & (e <= (30 if rounding == "single" else 31))
    return acc[keep], m16[keep], e[keep]


def _c_array(ctype: str, name: str, values) -> str:
    return f"static const {ctype} {name}[] = {{{', '.join(str(int(v)) for v in values)}}};\n"


def harness(acc: np.ndarray, m16: np.ndarray, e: np.ndarray, sizes: list[int]) -> str:
    """main.c: the cases split into layers of `sizes` rows (zero point ZS[k] for layer k); the same
    value as both m_pos / e_pos and m_neg / e_neg rows, two signs apart: each case's own sign picks it."""
    n = len(acc)
    src = ['#include <stdint.h>\n#include "semihost.h"\n#include "policy_kernels.h"\n',
           _c_array("int32_t", "bias", acc), _c_array("int16_t", "mq", m16), _c_array("int8_t", "eq", e),
           f"static const int8_t w[{n}];\nstatic const int8_t x8[1];\nstatic const int16_t x16[1];\n",
           f"static int8_t y[{max(sizes)}];\n",
           "static void run(int32_t o, int32_t n_out, int32_t z, int32_t in16)\n{\n"
           "    const policy_fc_q_params_t p = {1, n_out, w + o, 0, bias + o, mq + o, eq + o, mq + o, eq + o, z};\n"
           "    if (in16) {\n        policy_fc_s16_s8(&p, x16, y);\n    } else {\n        policy_fc_s8(&p, x8, y);\n    }\n"
           "    for (int32_t i = 0; i < n_out; i++) {\n        sh_put_i32(y[i]);\n        sh_putc(' ');\n    }\n"
           "    sh_puts(\"\\n\");\n}\n",
           "int main(void)\n{\n"]
    o = 0
    for k, s in enumerate(sizes):
        src.append(f"    run({o}, {s}, {ZS[k % len(ZS)]}, 0);\n    run({o}, {s}, {ZS[k % len(ZS)]}, 1);\n")
        o += s
    src.append("    return 0;\n}\n")
    return "".join(src)


def expected(acc, m16, e, sizes: list[int], rounding: str) -> list[list[int]]:
    out, o = [], 0
    for k, s in enumerate(sizes):
        sl = slice(o, o + s)
        layer = {"m_pos": m16[sl] * 65536, "e_pos": e[sl], "m_neg": m16[sl] * 65536, "e_neg": e[sl],
                 "z_out": ZS[k % len(ZS)]}
        y = emu.requantize(layer, acc[sl], rounding, -128, 127).tolist()
        out += [y, y]
        o += s
    return out


def run_variant(tmp: Path, core: str, opt: str, rounding: str, main_c: str, wdir: Path) -> list[list[int]]:
    cflags, ld, machine = CORES[core]
    d = tmp / f"{core}-{opt}-{rounding}"
    d.mkdir()
    (d / "main.c").write_text(main_c)
    elf = d / "rq.elf"
    cmd = ["arm-none-eabi-gcc", "-mthumb", *cflags, f"-{opt}", "-std=c99", "-ffunction-sections", "-fdata-sections",
           "-ffreestanding", "-fno-tree-loop-distribute-patterns",
           f"-I{wdir}", f"-I{FW}", f"-I{TARGET}",
           str(TARGET / "startup.c"), str(TARGET / "semihost.c"), str(d / "main.c"),
           str(FW / "policy_fc_s8.c"), str(FW / "policy_fc_s16.c"),
           "-nostartfiles", "-T", str(TARGET / ld), "-Wl,--gc-sections", "-Wl,--no-warn-rwx-segments",
           "-o", str(elf), "-lgcc"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(["qemu-system-arm", "-M", machine, "-nographic", "-monitor", "none",
                        "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)],
                       stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    return [[int(v) for v in line.split()] for line in (r.stdout + r.stderr).splitlines() if line.strip()]


@pytest.mark.parametrize("core,opt,rounding", [
    ("m4f", "O2", "double"), ("m4f", "Os", "double"), ("m3", "O2", "double"), ("m3", "Os", "double"),
    ("m0", "O2", "double"), ("m0", "Os", "double"), ("m4f", "O2", "single"), ("m0", "O2", "single")])
def test_requantization_edges_match_the_emulator(tmp_path, weights_dirs, core, opt, rounding):
    acc, m16, e = cases(rounding)
    # four layers; the first three leave 1, 2 and 3 rows past their last full block of 4, the fourth the rest
    q = (len(acc) - 6) // 16 * 4
    sizes = [q + 1, q + 2, q + 3, len(acc) - 3 * q - 6]
    assert sizes[-1] > 0 and sum(sizes) == len(acc)
    want = expected(acc, m16, e, sizes, rounding)
    assert f"#define POLICY_ROUNDING_SINGLE {int(rounding == 'single')}" in (
        weights_dirs[rounding] / "policy_weights.h").read_text()
    got = run_variant(tmp_path, core, opt, rounding, harness(acc, m16, e, sizes), weights_dirs[rounding])
    assert len(got) == len(want)
    for k, (g, w) in enumerate(zip(got, want)):
        bad = [i for i, (a, b) in enumerate(zip(g, w)) if a != b]
        assert len(g) == len(w) and not bad, (
            f"call {k} (layer {k // 2}, {'int16' if k % 2 else 'int8'} inputs): {len(bad)} outputs differ, first "
            f"row {bad[:1]}: target {[g[i] for i in bad[:5]]} emulator {[w[i] for i in bad[:5]]}")
