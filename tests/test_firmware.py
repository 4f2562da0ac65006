"""The hand-written C: strict cross-compiles, no float helpers on Cortex-M0, sanitizers, API statuses,
policy_eval and policy_bench."""
from __future__ import annotations

import ctypes as C
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export_models as em  # noqa: E402

from export.build import export  # noqa: E402
from export.csources import CFLAGS, FIRMWARE_C, policy_sources  # noqa: E402
from host_sim import parity  # noqa: E402
from host_sim.binding import Policy  # noqa: E402
from sysdeps import require  # noqa: E402

WARN = list(CFLAGS)

ARM = "arm-none-eabi-gcc"
DTYPES = ("int8", "int16", "float32")


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    d = tmp_path_factory.mktemp("fw")
    model = em.helper_mlp(d / "m.onnx", opset=13, variant="gemm", sizes=(18, 32, 16, 3))
    calib = em.write_calib_csv(d / "calib.csv", n=500)
    out = {}
    for dt in DTYPES:
        out[dt] = d / dt
        export(model, dt, "double", calib, out[dt])
    out["model"] = model
    return out


def _srcs(float_api: bool) -> list[str]:
    return [str(p) for p in policy_sources(float_api)]


@pytest.mark.parametrize("cpu", ["cortex-m4", "cortex-m0"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_arm_compiles_without_warnings(builds, tmp_path, cpu, dtype):
    require("arm-none-eabi-gcc")
    fl = ["-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"] if cpu == "cortex-m4" else ["-mfloat-abi=soft"]
    cmd = [ARM, *WARN, "-Os", f"-mcpu={cpu}", "-mthumb", *fl, "-I", str(builds[dtype]), "-I", str(FIRMWARE_C), "-c"]
    r = subprocess.run(cmd + _srcs(True), capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr


M0_MAIN = r"""
#include "policy.h"
int main(void);
int main(void)
{
    static const int16_t obs[POLICY_N_INPUTS] = {500, 0, 500, 250, 500, 500, 500, 500, 500, 500, 500, 500, 500,
                                                 500, 500, 500, 500, -9000};
    uint8_t a = 0;
    uint32_t st = 1;
    uint32_t probs[POLICY_N_OUTPUTS];
    int32_t out[POLICY_N_OUTPUTS];
    (void)policy_forward_raw_batch(obs, 1, &a, out);
    (void)policy_sample_raw(obs, &st, &a, probs);
    return (int)policy_decide_raw(obs, &a) + a;
}
"""


@pytest.mark.parametrize("dtype", ["int8", "int16"])
def test_cortex_m0_integer_build_links_no_float_helper(builds, tmp_path, dtype):
    require("arm-none-eabi-gcc")
    (tmp_path / "main.c").write_text(M0_MAIN)
    elf = tmp_path / "m0.elf"
    cmd = [ARM, *WARN, "-Os", "-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft", "--specs=nosys.specs", "-DPOLICY_NO_FLOAT_API",
           "-I", str(builds[dtype]), "-I", str(FIRMWARE_C), "-o", str(elf), *_srcs(False), str(tmp_path / "main.c")]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    nm = subprocess.run([ARM.replace("gcc", "nm"), str(elf)], capture_output=True, text=True, check=True).stdout
    syms = [line.split()[-1] for line in nm.splitlines() if line.strip()]
    assert any(s == "policy_decide_raw" for s in syms)
    bad = [s for s in syms if s.startswith(("__aeabi_f", "__aeabi_d", "__addsf", "__mulsf", "__adddf", "__muldf"))]
    assert not bad, f"floating-point helpers linked into the {dtype} Cortex-M0 build: {bad}"


@pytest.mark.parametrize("dtype", DTYPES)
def test_sanitizers_on_edge_inputs(builds, tmp_path, dtype):
    exe = tmp_path / "eval_san"
    cmd = ["cc", *WARN, "-O1", "-g", "-fsanitize=address,undefined,float-cast-overflow,float-divide-by-zero", "-fno-sanitize-recover=all",
           "-I", str(builds[dtype]), "-I", str(FIRMWARE_C), "-o", str(exe), *_srcs(True),
           str(FIRMWARE_C / "policy_eval.c"), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True)
    raw = parity.make_raw_vectors(3000, None, seed=5)
    r = subprocess.run([str(exe), "--raw"], input="\n".join(",".join(map(str, x)) for x in raw) + "\n",
                       capture_output=True, text=True)
    assert r.returncode == 0 and len(r.stdout.splitlines()) == len(raw), r.stderr[-2000:]
    rows = ["1," * 17 + "1", "nan," * 17 + "nan", "inf," * 17 + "-inf", "-inf," * 17 + "1e38", "1e38," * 17 + "-1e38",
            "-0," * 17 + "-180", "500.5," * 17 + "540", "3," * 17 + "-179.995"]
    r = subprocess.run([str(exe)], input="\n".join(rows) + "\n", capture_output=True, text=True)
    assert r.returncode == 0 and len(r.stdout.splitlines()) == len(rows), r.stderr[-2000:]


def test_api_statuses(builds):
    lib = Policy(builds["int8"])
    L = lib.lib
    assert lib.status_str(0) == "POLICY_OK" and lib.status_str(3) == "POLICY_ERR_RNG_STATE"
    assert lib.status_str(99) == "POLICY_STATUS_UNKNOWN" and lib.status_str(-1) == "POLICY_STATUS_UNKNOWN"
    obs = np.array([500] * 17 + [0], np.int16)
    a = np.zeros(1, np.uint8)
    i16, u8 = C.POINTER(C.c_int16), C.POINTER(C.c_uint8)
    assert L.policy_decide_raw(None, a.ctypes.data_as(u8)) == 2
    assert L.policy_decide_raw(obs.ctypes.data_as(i16), None) == 2
    assert L.policy_decide_raw(obs.ctypes.data_as(i16), a.ctypes.data_as(u8)) == 0
    bad = np.array([-5] + [500] * 16 + [0], np.int16)
    assert L.policy_decide_raw(bad.ctypes.data_as(i16), a.ctypes.data_as(u8)) == 1  # sanitized, decision still made
    assert L.policy_forward_raw_batch(None, 0, None, None) == 0  # n == 0: no-op
    st = (C.c_uint32 * 1)(0)
    assert L.policy_sample_raw(obs.ctypes.data_as(i16), st, a.ctypes.data_as(u8), None) == 3
    st[0] = 7
    assert L.policy_sample_raw(obs.ctypes.data_as(i16), st, a.ctypes.data_as(u8), None) == 0 and st[0] != 7
    f = np.array([np.nan] + [500.0] * 16 + [0.0], np.float32)
    assert L.policy_forward_f32_batch(f.ctypes.data_as(C.POINTER(C.c_float)), 1, a.ctypes.data_as(u8), None) == 1
    # sanitization is the documented mapping: negative / NaN range -> 0, phi wrapped
    raw, badm = lib.raw_from_f32(np.array([[np.nan, -3, 1e9, np.inf, -np.inf] + [250.4] * 12 + [540.0]], np.float32))
    assert raw[0, :5].tolist() == [0, 0, 500, 500, 0] and raw[0, 5] == 250 and raw[0, 17] == 18000 and badm[0]


@pytest.mark.parametrize("dtype", DTYPES)
def test_policy_eval_matches_library(builds, dtype):
    lib = Policy(builds[dtype])
    X = em.random_inputs(300, 2)
    text = "d1,...\n" + "\n".join(",".join(f"{v:.4f}" for v in x) + ",1" for x in X) + "\n"
    r = subprocess.run([str(builds[dtype] / "policy_eval")], input=text, capture_output=True, text=True, check=True)
    assert all(line.endswith(",ok") for line in r.stdout.splitlines())  # the status column
    got = np.array([[float(v) for v in line.split(",")[:-1]] for line in r.stdout.splitlines()])
    Xr = np.array([[np.float32(f"{v:.4f}") for v in x] for x in X], np.float32)
    a, out = lib.forward_f32(Xr)
    assert np.array_equal(got[:, 0], a)
    if dtype == "float32":
        assert np.allclose(got[:, 1:], out, rtol=1e-7, atol=1e-7)
    else:
        assert np.array_equal(got[:, 1:], out)
    r = subprocess.run([str(builds[dtype] / "policy_eval")], input="1,2,3\n", capture_output=True, text=True)
    assert r.returncode == 1 and "stdin:1" in r.stderr


def test_policy_bench_runs(builds, tmp_path):
    from export.build import compile_c

    exe = tmp_path / "policy_bench"
    compile_c("cc", builds["int8"], exe, "bench")
    r = subprocess.run([str(exe), "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--json" in r.stdout
    j = json.loads(subprocess.run([str(exe), "--json", "--passes", "2"], capture_output=True, text=True,
                                  check=True).stdout)
    assert j["dtype"] == "int8" and j["ns_per_decision_mean"] > 0 and isinstance(j["checksum"], int)
    j2 = json.loads(subprocess.run([str(exe), "--json", "--passes", "1"], capture_output=True, text=True,
                                   check=True).stdout)
    assert j2["checksum"] == j["checksum"]


@pytest.mark.parametrize("dtype", ["int8", "int16"])
def test_no_float_in_integer_build(builds, dtype):
    """The integer build's core (policy.c + kernels, preprocessed with its header) names no float type."""
    import re

    for src in _srcs(False):
        r = subprocess.run(["cc", "-std=c99", "-E", "-DPOLICY_NO_FLOAT_API", "-I", str(builds[dtype]), "-I", str(FIRMWARE_C), src],
                           capture_output=True, text=True, check=True)
        ours, keep = [], False
        for line in r.stdout.splitlines():
            if line.startswith("# "):
                f = line.split('"')[1] if '"' in line else ""
                keep = str(FIRMWARE_C) in f or str(builds[dtype]) in f
                continue
            if keep:
                ours.append(line)
        hits = [l for l in ours if re.search(r"\b(float|double)\b", l)]
        assert not hits, f"{src}: {hits[:3]}"
