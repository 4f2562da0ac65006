"""Cortex-M images under qemu (make target, small version): bit-exact with the host C, clean exits.

Fails, naming what to install, when arm-none-eabi-gcc or qemu-system-arm is missing (`make test`
installs them first: tests/sysdeps.sh). The firmware comes from a tiny model trained here (3 epochs on synthetic data) and exported
with `python -m export --dtype all`, so the test does not depend on build/. The step images use
the seeded short-memory stand-in (`--memory-model seeded`, what make target takes when
build/model/policy.onnx is missing or memoryless), exported by host_sim/target.py itself.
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
RUN = [sys.executable, "-m", "host_sim.target"]

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sysdeps import require  # noqa: E402



@pytest.fixture(scope="module", autouse=True)
def _tools():
    require("arm-none-eabi-gcc", "arm-none-eabi-objdump", "qemu-system-arm")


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
        ["-m", "training.train", "--preset", "bc", "--data", str(data), "--seed", "1",
         "--out-dir", str(d / "model"), "--epochs", "3", "--no-progress"],
        ["-m", "training.onnx_export", "--model", str(d / "model" / "policy.pt"), "--out", str(d / "model" / "policy.onnx")],
        ["-m", "export", "--model", str(d / "model" / "policy.onnx"), "--dtype", "all", "--calib", str(data),
         "--build", str(d / "build")],
    ]
    for s in steps:
        r = subprocess.run([sys.executable, *s], capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert r.returncode == 0, f"{' '.join(s)}\n{r.stdout}\n{r.stderr}"
    return d / "build" / "firmware"


def fp_libs(out: Path, variant: str) -> dict:
    """The library members a decide image's policy objects pull in (footprint.json per_object)."""
    per = json.loads((out / "footprint.json").read_text())[variant]["per_object"]
    return {k: v for k, v in per.items() if ".a(" in k}


def test_quick_target_run_is_bit_exact(firmware, tmp_path):
    """host_sim.target --quick: every dtype on the M4F and the M3, int8/int16 on the M0, -O2: zero mismatches,
    exit 0; and the step images of the seeded short-memory stand-in (what make target takes without make
    memory), checked in the same run (one heavy test, so that pytest-xdist does not build the firmware
    twice): policy_step_raw, policy_step_shielded_raw and policy_step_escape_raw, int8/int16 on the M4F and
    the M0, every step's status, action and memory (and the escape state) and the final memories equal to
    the host C over episodes with resets and invalid memory entries, and the sequences exercise the memory,
    the shield and the escape's drawn decisions (the sampling head)."""
    out = tmp_path / "target"
    r = subprocess.run([*RUN, "--quick", "--n", "200", "--n-soft-float", "40", "--steps", "240",
                        "--firmware", str(firmware), "--out", str(out), "--memory-model", "seeded",
                        "--memory-calib", str(firmware.parent.parent / "syn.csv"), "--memory-cores", "m4f,m0"],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "target.json").read_text())
    assert summary["ok"] is True
    n_layers = len(json.loads((firmware / "int8" / "policy_model.json").read_text())["layers"])
    names = {v["variant"] for v in summary["variants"]}
    assert names == {f"{d}-{c}-O2" for d in ("int8", "int16", "float32") for c in ("m4f", "m3")} | {
        "int8-m0-O2", "int16-m0-O2"}
    for v in summary["variants"]:
        assert v["exit_status"] == 0, v
        assert v["checksum_ok"], v
        assert v["compare"]["mismatches"] == 0, v["compare"]
        assert v["compare"]["n"] == (40 if v["variant"] == "float32-m3-O2" else 200)
        assert v["instructions"]["decide_mean"] > 1000
        # the per-layer budget: every layer of the model timed on its own (the image also checks that
        # the chain of layer calls reproduces policy_forward_raw's outputs, else it exits 1)
        pl = v["instructions"]["per_layer"]
        assert pl["n_vectors"] > 0 and len(pl["layers"]) == n_layers, pl
        for x in pl["layers"]:
            assert x["macs"] == x["n_in"] * x["n_out"] and x["mean"] > 0.5 * x["macs"], x
            assert x["min"] <= x["mean"] <= x["max"], x
        assert 0 < pl["outside_layers_mean"] < pl["decide_mean"], pl
    # Cortex-M0: the requantization needs no 64-bit multiply helper (policy_mbqm16_narrow)
    for d in ("int8", "int16"):
        assert summary["variants"] and fp_libs(out, f"{d}-m0-O2") == {}, fp_libs(out, f"{d}-m0-O2")
    fp = json.loads((out / "footprint.json").read_text())
    for name, f in fp.items():
        for e in (f, f.get("shielded", f), f.get("escape", f)):
            assert e["flash"] > e["header"]["POLICY_WEIGHT_BYTES"] // 2, name
            assert e["ram"] == 0, name  # no global mutable state
            assert e["stack"] >= e["header"]["POLICY_SCRATCH_BYTES"], name
    assert "target {" in r.stdout and "not cycles" in r.stdout and "Instructions per layer" in r.stdout
    # the step images
    assert "seeded" in summary["memory_model"]["description"] and summary["memory_model"]["n_prev"] == 1
    assert "Short-memory step images: seeded UNTRAINED stand-in" in r.stdout and "Instructions per step" in r.stdout
    assert summary["steps"]["n"] == 240
    assert summary["steps"]["shield"] == {"step_px": 10, "radius_px": 12, "margin_px": 4}
    assert summary["steps"]["escape"]["after"] == 3 and summary["steps"]["escape"]["span"] == 4
    steps = summary["step_variants"]
    assert {v["variant"] for v in steps} == {f"step-{d}-{c}-O2" for d in ("int8", "int16") for c in ("m4f", "m0")}
    for v in steps:
        c, e = v["compare"], v["exercised"]
        assert v["exit_status"] == 0 and v["checksum_ok"], v
        assert c["mismatches"] == 0 and c["n"] == 240, c
        assert c["plain_final_memory_ok"] and c["shielded_final_memory_ok"] and c["escape_final_memory_ok"], c
        assert c["plain_mismatches"] == c["shielded_mismatches"] == c["escape_mismatches"] == 0, c
        assert e["episodes"] > 5 and e["bad_memory_entries"] > 0, e
        assert e["memory_changed_action"] > 0 and e["shield_vetoes"] > 0, e
        assert e["host_shielded_vs_shield_spec_mismatches"] == 0, e
        assert e["escape_windows"] > 5 and e["escape_drawn"] > 20, e
        i = v["instructions"]
        assert i["step_mean"] > 1000 and i["step_shielded_mean"] > 1000 and i["step_escape_mean"] > 1000, i
        # a drawn decision adds the sampling head (exp, sums, the draw) to the shielded step
        assert i["step_escape_max"] > i["step_shielded_max"], i
        assert 0 < v["stack_measured"]["step_escape"] <= fp[v["variant"]]["escape"]["stack"], v["stack_measured"]
    assert fp["step-int8-m4f-O2"]["entry"] == "policy_step_raw"
    assert fp["step-int8-m4f-O2"]["shielded"]["entry"] == "policy_step_shielded_raw"
    # the escape step links the sampling head (its exp tables) on top of the shielded step
    esc, sh = fp["step-int8-m4f-O2"]["escape"], fp["step-int8-m4f-O2"]["shielded"]
    assert esc["entry"] == "policy_step_escape_raw" and esc["flash"] > sh["flash"] + 1024, (esc["flash"], sh["flash"])
    assert any(c["function"] == "policy_sample_draw" for c in esc["stack_chain"]) or esc["stack"] >= sh["stack"]
    # its draw computes no probabilities: no 64-bit division helper (the sampled step, with probs_q16, has one)
    for name in ("step-int8-m4f-O2", "step-int8-m0-O2"):
        libs = fp[name]["escape"]["per_object"]
        assert not [k for k in libs if "divmod" in k or "divdi" in k], (name, [k for k in libs if ".a(" in k])


@pytest.fixture(scope="module")
def memory_firmware(tmp_path_factory):
    """int8/int16 exports of a small seeded short-memory model (hidden 24, 16: seconds)."""
    from export.build import export
    from training.onnx_export import export_seeded

    sys.path.insert(0, str(ROOT / "tests"))
    import export_models as em

    d = tmp_path_factory.mktemp("target_mem")
    calib = em.write_calib_csv(d / "calib.csv", n=600)
    export_seeded(d / "k1.onnx", n_prev=1, seed=2, hidden=(24, 16))
    for dtype in ("int8", "int16"):
        export(d / "k1.onnx", dtype, calib=calib, out_dir=d / "firmware" / dtype, eval_tool=False)
    return d / "firmware"


def test_a_wrong_host_reference_is_caught(firmware, memory_firmware, tmp_path):
    """The comparison is not vacuous: the int8 images (decide, and step of a memory model) against
    the int16 host library mismatch."""
    from export.build import write_manifest

    for src, dst in ((firmware, tmp_path / "fw"), (memory_firmware, tmp_path / "mem")):
        bad = dst / "int8"
        bad.mkdir(parents=True)
        shutil.copy(src / "int8" / "policy_weights.h", bad)
        shutil.copy(src / "int8" / "policy_model.json", bad)
        shutil.copy(src / "int16" / "libpolicy.so", bad)
        write_manifest(bad, ["policy_weights.h", "policy_model.json", "libpolicy.so"])  # a set the binding loads
    out = tmp_path / "target"
    r = subprocess.run([*RUN, "--n", "40", "--dtypes", "int8", "--cores", "m3", "--opts", "O2",
                        "--firmware", str(tmp_path / "fw"), "--out", str(out), "--steps", "300",
                        "--memory-firmware", str(tmp_path / "mem"), "--memory-dtypes", "int8", "--memory-cores", "m3"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 1, r.stdout + r.stderr
    summary = json.loads((out / "target.json").read_text())
    v = summary["variants"][0]
    assert v["compare"]["mismatches"] > 0 and v["compare"]["first_mismatches"]
    s = summary["step_variants"][0]
    assert s["variant"] == "step-int8-m3-O2" and s["exit_status"] == 0 and s["checksum_ok"]
    assert s["compare"]["mismatches"] > 0 and s["compare"]["first_mismatches"], s["compare"]
    assert "NOT OK" in r.stdout and "steps.csv" in r.stdout


def test_memory_model_auto_takes_the_shipped_memory_model_else_the_stand_in(tmp_path, monkeypatch):
    """--memory-model auto: build/model/policy.onnx when it remembers actions (n_prev > 0), else the seeded
    stand-in (a fresh clone, or a memoryless shipped model)."""
    from host_sim import target as run_target
    from training.onnx_export import export_seeded

    sys.path.insert(0, str(ROOT / "tests"))
    import export_models as em

    shipped = tmp_path / "model" / "policy.onnx"
    monkeypatch.setattr(run_target, "SHIPPED_MODEL", shipped)
    assert run_target.resolve_memory_model("auto") == "seeded"  # missing
    shipped.parent.mkdir()
    em.helper_mlp(shipped, opset=13, variant="gemm", sizes=(18, 16, 3))
    assert run_target.resolve_memory_model("auto") == "seeded"  # memoryless
    export_seeded(shipped, n_prev=1, seed=2, hidden=(24, 16))
    assert run_target.resolve_memory_model("auto") == str(shipped)
    assert run_target.resolve_memory_model("seeded") == "seeded"


def test_kernel_block_edges_are_bit_exact(tmp_path):
    """The Cortex-M layer loops on shapes the shipped model lacks, each layer of a seeded model with hidden
    20, 13, 7, 6: inputs 21 (int16: 5 quads + 1), 20 (5 quads: an odd count, the -O2 int8 loop entered in
    the middle of its two-quad body), 13 (3 quads + 1), 7 (1 quad + 3), 6 (accumulators); last row blocks of
    1 (13 outputs), 3 (7) and 2 (6) rows. int8 and int16 on the M4F (DSP loops: 4-row -O2, 2-row -Os) and
    the M0 (Thumb-1), -Os and -O2: every output equal to the host C, per-layer chain included."""
    from export.build import export
    from training.onnx_export import export_seeded

    sys.path.insert(0, str(ROOT / "tests"))
    import export_models as em

    calib = em.write_calib_csv(tmp_path / "calib.csv", n=600)
    export_seeded(tmp_path / "edges.onnx", n_prev=1, seed=3, hidden=(20, 13, 7, 6))
    fw = tmp_path / "firmware"
    for dtype in ("int8", "int16"):
        export(tmp_path / "edges.onnx", dtype, calib=calib, out_dir=fw / dtype, eval_tool=False)
    out = tmp_path / "target"
    r = subprocess.run([*RUN, "--n", "150", "--dtypes", "int8,int16", "--cores", "m4f,m0", "--opts", "Os,O2",
                        "--firmware", str(fw), "--out", str(out), "--memory-model", "none"],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "target.json").read_text())
    assert summary["ok"] is True
    assert {v["variant"] for v in summary["variants"]} == {
        f"{d}-{c}-{o}" for d in ("int8", "int16") for c in ("m4f", "m0") for o in ("Os", "O2")}
    for v in summary["variants"]:
        assert v["exit_status"] == 0 and v["checksum_ok"], v
        assert v["compare"]["mismatches"] == 0 and v["compare"]["n"] == 150, v["compare"]
        shapes = [(x["n_in"], x["n_out"]) for x in v["instructions"]["per_layer"]["layers"]]
        assert shapes == [(21, 20), (20, 13), (13, 7), (7, 6), (6, 3)], shapes


def test_worst_stack_skips_a_helper_the_image_does_not_link():
    """gcc's .ci graph can name a libgcc helper that the emitted code never calls (__aeabi_ldivmod beside
    the __aeabi_uldivmod of one 64-bit division): the image linked without it, so it is no callee; any
    other function without a frame is still an error."""
    from host_sim.footprint import FootprintError, Func, worst_stack
    funcs = {"entry": Func("entry", 16, "static", {"mid", "__aeabi_ldivmod"}),
             "mid": Func("mid", 40, "static", {"__aeabi_uldivmod"})}
    dis = {"__aeabi_uldivmod": Func("__aeabi_uldivmod", 24, "disasm", set())}
    total, chain = worst_stack("entry", funcs, dis)
    assert total == 16 + 40 + 24 and [c[0] for c in chain] == ["entry", "mid", "__aeabi_uldivmod"]
    funcs["mid"].callees.add("policy_lost")
    with pytest.raises(FootprintError, match="policy_lost: no .su frame"):
        worst_stack("entry", funcs, dis)
