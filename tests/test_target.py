"""Cortex-M images under qemu (make target, small version): bit-exact with the host C, clean exits.

Skipped, with the reason, when arm-none-eabi-gcc or qemu-system-arm is missing (.ci/run installs
them). The firmware comes from a tiny model trained here (3 epochs on synthetic data) and exported
with `python -m export --dtype all`, so the test does not depend on build/.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TARGET = ROOT / "firmware_c" / "target"
RUN = [sys.executable, str(TARGET / "run_target.py")]

_missing = [t for t in ("arm-none-eabi-gcc", "arm-none-eabi-objdump", "qemu-system-arm") if shutil.which(t) is None]
pytestmark = pytest.mark.skipif(
    bool(_missing),
    reason=f"{', '.join(_missing)} not installed: apt-get install -y gcc-arm-none-eabi "
           "libnewlib-arm-none-eabi qemu-system-arm (.ci/run does this)")

M3 = ["-mthumb", "-mcpu=cortex-m3", "-mfloat-abi=soft"]
QEMU = ["qemu-system-arm", "-M", "mps2-an385", "-nographic", "-monitor", "none",
        "-semihosting-config", "enable=on,target=native"]


def _image(tmp: Path, body: str) -> Path:
    """A bare-metal image of the harness (startup, semihosting) with `body` as main.c."""
    (tmp / "main.c").write_text(body)
    elf = tmp / "probe.elf"
    cmd = ["arm-none-eabi-gcc", *M3, "-O2", "-ffreestanding", "-fno-tree-loop-distribute-patterns",
           "-Wall", "-Wextra", "-Werror", f"-I{TARGET}", str(TARGET / "startup.c"), str(TARGET / "semihost.c"),
           str(tmp / "main.c"), "-nostartfiles", "-T", str(TARGET / "mps2.ld"), "-Wl,--gc-sections",
           "-Wl,--no-warn-rwx-segments", "-o", str(elf), "-lgcc"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return elf


_SYSTICK = """
#include <stdint.h>
#include "semihost.h"
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define NOP10 "nop\\n\\tnop\\n\\tnop\\n\\tnop\\n\\tnop\\n\\tnop\\n\\tnop\\n\\tnop\\n\\tnop\\n\\tnop\\n\\t"
int main(void)
{
    SYST_RVR = 0xFFFFFFu; SYST_CVR = 0u; SYST_CSR = 5u;
    uint32_t a = SYST_CVR;
    uint32_t b = SYST_CVR;
    uint32_t c = SYST_CVR;
    __asm__ volatile(NOP10 NOP10 NOP10 NOP10 NOP10 NOP10 NOP10 NOP10 NOP10 NOP10 ::: "memory");
    uint32_t d = SYST_CVR;
    sh_puts("empty "); sh_put_u32((a - b) & 0xFFFFFFu);
    sh_puts(" nop100 "); sh_put_u32((c - d) & 0xFFFFFFu); sh_puts("\\n");
    return 42;
}
"""


def test_exit_status_and_instruction_count(tmp_path):
    """The image's return value is qemu's exit status; SysTick under -icount counts instructions."""
    elf = _image(tmp_path, _SYSTICK)
    r = subprocess.run([*QEMU, "-icount", "shift=7", "-kernel", str(elf)], stdin=subprocess.DEVNULL,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 42, r.stdout + r.stderr
    out = (r.stdout + r.stderr).split()
    empty, nop100 = int(out[out.index("empty") + 1]), int(out[out.index("nop100") + 1])
    # 25 MHz SysTick = 40 ns per tick, 2^7 ns per instruction: 100 nops + the second read = 101
    assert round((nop100 - empty) * 40 / 128) == 100


def test_fault_exits_nonzero(tmp_path):
    """A crash ends the run with status 100 + exception number, never hangs or looks like success."""
    elf = _image(tmp_path, "int main(void)\n{\n    __asm__ volatile(\"udf #0\");\n    return 0;\n}\n")
    r = subprocess.run([*QEMU, "-kernel", str(elf)], stdin=subprocess.DEVNULL, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode in (103, 106), r.stdout + r.stderr  # HardFault (UsageFault escalated) or UsageFault
    assert "FAULT exception" in r.stdout + r.stderr


@pytest.fixture(scope="module")
def firmware(tmp_path_factory):
    """build/firmware-like folder (int8, int16, float32) from a tiny model trained here."""
    d = tmp_path_factory.mktemp("target_fw")
    from training.dataset import write_csv
    from training.synthetic import make_synthetic
    X, y = make_synthetic(400, seed=4)
    data = write_csv(d / "syn.csv", X, y)
    steps = [
        ["-m", "training.train", "--preset", "default", "--data", str(data), "--seed", "1",
         "--out-dir", str(d / "model"), "--epochs", "3", "--no-progress"],
        ["-m", "training.onnx_export", "--model", str(d / "model" / "policy.pt"), "--out", str(d / "model" / "policy.onnx")],
        ["-m", "export", "--model", str(d / "model" / "policy.onnx"), "--dtype", "all", "--calib", str(data),
         "--build", str(d / "build")],
    ]
    for s in steps:
        r = subprocess.run([sys.executable, *s], capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert r.returncode == 0, f"{' '.join(s)}\n{r.stdout}\n{r.stderr}"
    return d / "build" / "firmware"


def test_quick_target_run_is_bit_exact(firmware, tmp_path):
    """run_target.py --quick: every dtype on the M4F and the M3, int8/int16 on the M0, -O2: zero mismatches, exit 0."""
    out = tmp_path / "target"
    r = subprocess.run([*RUN, "--quick", "--n", "200", "--n-soft-float", "40", "--firmware", str(firmware),
                        "--out", str(out)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "target.json").read_text())
    assert summary["ok"] is True
    names = {v["variant"] for v in summary["variants"]}
    assert names == {f"{d}-{c}-O2" for d in ("int8", "int16", "float32") for c in ("m4f", "m3")} | {
        "int8-m0-O2", "int16-m0-O2"}
    for v in summary["variants"]:
        assert v["exit_status"] == 0, v
        assert v["checksum_ok"], v
        assert v["compare"]["mismatches"] == 0, v["compare"]
        assert v["compare"]["n"] == (40 if v["variant"] == "float32-m3-O2" else 200)
        assert v["instructions"]["decide_mean"] > 1000
    fp = json.loads((out / "footprint.json").read_text())
    for name, f in fp.items():
        assert f["flash"] > f["header"]["POLICY_WEIGHT_BYTES"] // 2, name
        assert f["ram"] == 0, name  # no global mutable state
        assert f["stack"] >= f["header"]["POLICY_SCRATCH_BYTES"], name
    assert "target {" in r.stdout and "not cycles" in r.stdout


def test_a_wrong_host_reference_is_caught(firmware, tmp_path):
    """The comparison is not vacuous: the int8 image against the int16 host library mismatches."""
    bad = tmp_path / "fw" / "int8"
    bad.mkdir(parents=True)
    shutil.copy(firmware / "int8" / "policy_weights.h", bad)
    shutil.copy(firmware / "int16" / "libpolicy.so", bad)
    out = tmp_path / "target"
    r = subprocess.run([*RUN, "--n", "40", "--dtypes", "int8", "--cores", "m3", "--opts", "O2",
                        "--firmware", str(tmp_path / "fw"), "--out", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 1, r.stdout + r.stderr
    v = json.loads((out / "target.json").read_text())["variants"][0]
    assert v["compare"]["mismatches"] > 0 and v["compare"]["first_mismatches"]
