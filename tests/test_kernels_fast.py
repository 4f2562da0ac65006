"""The host kernels (firmware_c/policy_fc_tile.c and its AVX2 / AVX-512 headers, the float32 kernels of
policy_fc_f32.c) on every SIMD path this CPU has, forced at run time (policy_simd_select, and the
POLICY_SIMD environment variable read once at first use), against the reference path
(-DPOLICY_TILE_ROWS=1: the one-row kernels Cortex-M runs) and the numpy emulator, bit for bit: raw
int32 outputs, actions and statuses (float32: the logits, bit for bit) on edge / dataset-like / uniform
/ binary / full-int16 (saturating) vectors, single calls and batches of every size around the tiles.
A path the CPU lacks is skipped with the reason; conftest.py prints which paths ran. No timing."""
from __future__ import annotations

import ctypes as C
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export_models as em  # noqa: E402

from export import emulator  # noqa: E402
from export.build import export  # noqa: E402
from export.csources import CFLAGS, FIRMWARE_C, policy_sources  # noqa: E402
from host_sim import parity  # noqa: E402

WARN = list(CFLAGS)
PATHS = ("scalar", "avx2", "avx512bw", "avx512vnni")  # POLICY_SIMD_SCALAR .. POLICY_SIMD_AVX512VNNI
CPU_NEEDS = {"scalar": set(), "avx2": {"avx2"}, "avx512bw": {"avx512f", "avx512bw", "avx512vl"},
             "avx512vnni": {"avx512f", "avx512bw", "avx512vl", "avx512_vnni"}}

# build variants: extra compiler flags (all -O3, the library's own)
VARIANTS = {
    "reference": ["-DPOLICY_TILE_ROWS=1"],
    "default": [],                                # libpolicy.so: every path, the best chosen at first use
    "native": ["-march=native"],                  # the bench's _fast builds
    "no_simd": ["-DPOLICY_TILE_SIMD=0"],          # the portable C only
    "no_avx512": ["-DPOLICY_TILE_AVX512=0"],      # up to AVX2
    "no_vnni": ["-DPOLICY_TILE_VNNI=0"],          # up to AVX-512BW
    "no_fast_rq": ["-DPOLICY_PK_FAST_RQ=0"],      # the AVX2 packed tile kernel on the generic requantization
}
VARIANT_TOP = {"no_simd": "scalar", "no_avx512": "avx2", "no_vnni": "avx512bw"}


def _cpu_flags() -> set[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


CPU = _cpu_flags()


def cpu_has(path: str) -> bool:
    return CPU_NEEDS[path] <= CPU


def run_path(request, path: str, build_top: str = "avx512vnni") -> None:
    """Record the path this test exercises (conftest.py's summary), or skip with the reason."""
    missing = sorted(CPU_NEEDS[path] - CPU)
    if PATHS.index(path) > PATHS.index(build_top):
        request.node.user_properties.append(("simd_path_skipped", f"{path}: not in this build (top {build_top})"))
        pytest.skip(f"SIMD path {path}: not in this build (its top path is {build_top})")
    if missing:
        request.node.user_properties.append(("simd_path_skipped", f"{path}: CPU lacks {' '.join(missing)}"))
        pytest.skip(f"SIMD path {path}: this CPU lacks {' '.join(missing)} (/proc/cpuinfo flags)")
    request.node.user_properties.append(("simd_path", path))


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """Shapes that reach every path: inputs not a multiple of 16, outputs not a multiple of 8 / 6 / 2."""
    d = tmp_path_factory.mktemp("tile")
    calib = em.write_calib_csv(d / "calib.csv", n=400)
    out = {}
    for name, sizes in (("a", (18, 40, 24, 3)), ("b", (18, 64, 128, 8, 5)), ("c", (18, 33, 7, 3))):
        out[name] = (em.helper_mlp(d / f"{name}.onnx", opset=13, variant="gemm", sizes=sizes, seed=3), calib)
    return d, out


def _compile(hdr_dir: Path, out: Path, extra: list[str], float_api: bool = False) -> C.CDLL:
    srcs = [str(p) for p in policy_sources(float_api=float_api)]
    cmd = ["cc", *WARN, "-O3", "-fPIC", "-shared", *([] if float_api else ["-DPOLICY_NO_FLOAT_API"]), *extra,
           "-I", str(hdr_dir), "-I", str(FIRMWARE_C), "-o", str(out), *srcs, "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, " ".join(cmd) + "\n" + r.stderr
    lib = C.CDLL(str(out))
    lib.policy_forward_raw_batch.argtypes = [C.c_void_p, C.c_size_t, C.c_void_p, C.c_void_p]
    lib.policy_forward_raw.argtypes = [C.c_void_p, C.c_void_p, C.c_void_p]
    if hasattr(lib, "policy_simd_path"):  # every host build with tiles (not the -DPOLICY_TILE_ROWS=1 reference)
        lib.policy_simd_name.restype = C.c_char_p
    if hasattr(lib, "policy_net_wide"):
        lib.policy_net_wide.argtypes = [C.c_void_p, C.c_int32, C.c_void_p, C.c_int32, C.c_int32, C.c_void_p, C.c_int32]
        lib.policy_net_one.argtypes = [C.c_void_p, C.c_int32, C.c_void_p, C.c_void_p]
        lib.policy_net_packed_rows.argtypes = [C.c_void_p, C.c_int32, C.c_void_p, C.c_int32, C.c_int32, C.c_void_p,
                                               C.c_int32]
        lib.policy_packed_select.argtypes = [C.c_int]
    if float_api:
        lib.policy_forward_f32_batch.argtypes = [C.c_void_p, C.c_size_t, C.c_void_p, C.c_void_p]
        lib.policy_forward_f32.argtypes = [C.c_void_p, C.c_void_p, C.c_void_p]
    return lib


@pytest.fixture(scope="module")
def builds(models, tmp_path_factory):
    """(model, dtype, rounding) -> (qm, {variant: CDLL}), exported and compiled once per module."""
    d, ms = models
    cache: dict = {}

    def get(model: str, dtype: str, rounding: str, variants=tuple(VARIANTS)):
        key = (model, dtype, rounding)
        if key not in cache:
            onnx, calib = ms[model]
            root = tmp_path_factory.mktemp(f"fw_{model}_{dtype}_{rounding}")
            qm = export(onnx, dtype, rounding, calib, root / "fw", compile_c_too=False)
            cache[key] = (qm, root, {})
        qm, root, libs = cache[key]
        for v in variants:
            if v not in libs:
                libs[v] = _compile(root / "fw", root / f"lib_{v}.so", VARIANTS[v], float_api=dtype == "float32")
        return qm, libs

    return get


def _batch(lib, raw: np.ndarray, n_out: int, chunk: int, out_dtype=np.int32):
    acts = np.zeros(len(raw), np.uint8)
    out = np.zeros((len(raw), n_out), out_dtype)
    st = []
    for r0 in range(0, len(raw), chunk):
        part = np.ascontiguousarray(raw[r0:r0 + chunk], dtype=np.int16)
        st.append(lib.policy_forward_raw_batch(part.ctypes.data, len(part), acts[r0:].ctypes.data,
                                               out[r0:].ctypes.data))
    return acts, out, st


def _force(lib, path: str) -> None:
    got = lib.policy_simd_select(PATHS.index(path))
    assert got == PATHS.index(path) and lib.policy_simd_path() == got, (
        f"policy_simd_select({path}) -> {got}, path in effect {lib.policy_simd_path()}")


def _vectors(n: int, seed: int) -> np.ndarray:
    raw = parity.make_raw_vectors(n, None, seed=seed)
    return np.ascontiguousarray(np.clip(raw, -32768, 32767).astype(np.int16))


CASES = [("a", "int8", "double"), ("a", "int16", "single"), ("b", "int8", "single"), ("b", "int16", "double"),
         ("c", "int8", "double")]


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("model,dtype,rounding", CASES)
def test_every_path_equals_reference_and_emulator(request, builds, model, dtype, rounding, path):
    """Batches of every size around the tiles (8 rows; 16 / 32 rows in lanes) and single rows, on the path
    forced in the default library, bit for bit against the reference build and the emulator; statuses too."""
    run_path(request, path)
    qm, libs = builds(model, dtype, rounding, ("reference", "default"))
    raw16 = _vectors(3000, 5)
    acts_e, out_e = emulator.forward(qm, raw16.astype(np.int64))[:2]
    ref = _batch(libs["reference"], raw16, qm["n_out"], len(raw16))
    assert np.array_equal(ref[1].astype(np.int64), np.asarray(out_e, np.int64)), "reference C != emulator"
    assert np.array_equal(ref[0], np.asarray(acts_e)), "reference C actions != emulator"
    lib = libs["default"]
    _force(lib, path)
    for chunk in (1, 3, 7, 8, 9, 15, 16, 17, 31, 32, 33, 256, len(raw16)):
        a, o, st = _batch(lib, raw16, qm["n_out"], chunk)
        bad = np.flatnonzero(np.any(o != ref[1], axis=1) | (a != ref[0]))
        assert bad.size == 0, (f"path {path} (chunk {chunk}): row {bad[0]} {raw16[bad[0]].tolist()}: outputs "
                               f"{o[bad[0]].tolist()} vs reference {ref[1][bad[0]].tolist()}; {bad.size} rows differ")
        if chunk in (8, 32, 256):  # a chunk is POLICY_OK_SANITIZED (1) iff one of its rows was sanitized
            want = [int(any(emulator.sanitize_raw(raw16[r0:r0 + chunk].astype(np.int64))[1]))
                    for r0 in range(0, len(raw16), chunk)]
            assert st == want, f"path {path} (chunk {chunk}): statuses {st[:8]}... vs {want[:8]}..."
    one = np.zeros(qm["n_out"], np.int32)
    act = C.c_uint8()
    sanitized = emulator.sanitize_raw(raw16.astype(np.int64), qm)[1]
    assert 0 < int(np.sum(sanitized)) < len(raw16), "the vectors must hold sanitized and clean rows"
    for r in range(0, len(raw16), 3):
        st = lib.policy_forward_raw(raw16[r].ctypes.data, C.addressof(act), one.ctypes.data)
        assert np.array_equal(one, ref[1][r]) and act.value == ref[0][r] and st == int(bool(sanitized[r])), (
            f"path {path} single row {r} {raw16[r].tolist()}: {one.tolist()} vs reference {ref[1][r].tolist()}, "
            f"status {st} (sanitized: {bool(sanitized[r])})")
    assert lib.policy_simd_path() == PATHS.index(path), "the path changed during the calls"


@pytest.mark.parametrize("path", PATHS[1:])
@pytest.mark.parametrize("model,dtype,rounding", CASES[:3])
def test_packed_kernels_off_every_path_equals_reference(request, builds, model, dtype, rounding, path):
    """With the packed kernels off (policy_packed_select(0)) the batch entries run the rows-in-lanes kernels
    (policy_net_wide) and single rows a tile of one row (policy_fc_rows_avx2): the reference's integers too.
    Then on again: the packed kernels' results once more, on the same library (packed once per path)."""
    run_path(request, path)
    qm, libs = builds(model, dtype, rounding, ("reference", "default"))
    raw16 = _vectors(1200, 11)
    ref = _batch(libs["reference"], raw16, qm["n_out"], len(raw16))
    lib = libs["default"]
    _force(lib, path)
    try:
        for on in (0, 1):
            lib.policy_packed_select(on)
            for chunk in (1, 3, 8, 9, 32, 33, len(raw16)):
                a, o, _ = _batch(lib, raw16, qm["n_out"], chunk)
                assert np.array_equal(o, ref[1]) and np.array_equal(a, ref[0]), f"path {path} packed {on} chunk {chunk}"
            one = np.zeros(qm["n_out"], np.int32)
            act = C.c_uint8()
            for r in range(0, len(raw16), 7):
                lib.policy_forward_raw(raw16[r].ctypes.data, C.addressof(act), one.ctypes.data)
                assert np.array_equal(one, ref[1][r]) and act.value == ref[0][r], f"path {path} packed {on} row {r}"
    finally:
        lib.policy_packed_select(1)


@pytest.mark.parametrize("path", PATHS)
def test_first_layer_int16_weights_on_every_path(request, models, tmp_path, path):
    """A POLICY_FIRST_W16 first layer (int16 weights): the wide and one-row kernels' int16-weight forms."""
    run_path(request, path)
    d, ms = models
    onnx, calib = ms["b"]
    qm = export(onnx, "int8", "double", calib, tmp_path / "fw", compile_c_too=False, first_weights="int16")
    ref_lib = _compile(tmp_path / "fw", tmp_path / "ref.so", VARIANTS["reference"])
    lib = _compile(tmp_path / "fw", tmp_path / "lib.so", [])
    raw16 = _vectors(1000, 9)
    ref = _batch(ref_lib, raw16, qm["n_out"], len(raw16))
    assert np.array_equal(ref[1].astype(np.int64), np.asarray(emulator.forward(qm, raw16.astype(np.int64))[1]))
    _force(lib, path)
    for chunk in (1, 8, 33, len(raw16)):
        a, o, _ = _batch(lib, raw16, qm["n_out"], chunk)
        assert np.array_equal(o, ref[1]) and np.array_equal(a, ref[0]), f"path {path} chunk {chunk}"


@pytest.fixture(scope="module")
def memory_builds(tmp_path_factory):
    """(dtype, rounding) -> (qm, raw rows, reference (actions, outputs), {variant: CDLL}) of a short-memory
    model (21 inputs: 18 + 3 one-hot), exported and compiled once per module."""
    d = tmp_path_factory.mktemp("memory")
    onnx = em.memory_mlp(d / "m.onnx", 1, seed=4)[0]
    calib = em.write_calib_csv(d / "calib.csv", n=400)
    raw18 = _vectors(1500, 13)
    prev = np.random.default_rng(2).integers(0, 4, len(raw18))  # none / one of three previous actions
    onehot = (prev[:, None] == np.arange(1, 4)[None, :]).astype(np.int16)
    raw = np.ascontiguousarray(np.concatenate([raw18, onehot], axis=1), dtype=np.int16)
    cache: dict = {}

    def get(dtype: str, rounding: str):
        if (dtype, rounding) not in cache:
            root = d / f"{dtype}_{rounding}"
            qm = export(onnx, dtype, rounding, calib, root / "fw", compile_c_too=False)
            libs = {v: _compile(root / "fw", root / f"{v}.so", VARIANTS[v]) for v in ("reference", "default", "no_fast_rq")}
            ref = _batch(libs["reference"], raw, qm["n_out"], len(raw))
            cache[(dtype, rounding)] = (qm, ref, libs)
        return (raw, *cache[(dtype, rounding)])

    return get


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("dtype,rounding", [("int8", "double"), ("int8", "single"), ("int16", "double")])
def test_memory_model_odd_inputs_on_every_path(request, memory_builds, dtype, rounding, path):
    """A short-memory model (21 inputs: an odd layer-0 width, the shipped model's shape of input), batches
    of every size around the tiles, with the AVX2 packed tile kernel's 16-bit requantization on (default)
    and off (no_fast_rq): the reference's integers, which equal the emulator's."""
    run_path(request, path)
    raw, qm, ref, libs = memory_builds(dtype, rounding)
    assert qm["n_in"] == 21
    assert np.array_equal(ref[1].astype(np.int64), np.asarray(emulator.forward(qm, raw.astype(np.int64))[1]))
    for v in ("default", "no_fast_rq"):
        lib = libs[v]
        _force(lib, path)
        for chunk in (1, 5, 8, 13, 16, 17, 24, 32, 33, 100, len(raw)):
            a, o, _ = _batch(lib, raw, qm["n_out"], chunk)
            bad = np.flatnonzero(np.any(o != ref[1], axis=1) | (a != ref[0]))
            assert bad.size == 0, (f"{v} path {path} chunk {chunk}: row {bad[0]} {raw[bad[0]].tolist()}: "
                                   f"{o[bad[0]].tolist()} vs reference {ref[1][bad[0]].tolist()}; {bad.size} rows")


@pytest.mark.parametrize("path", PATHS[:3])
@pytest.mark.parametrize("model", ["a", "b"])
def test_float32_every_path_equals_reference_bit_for_bit(request, builds, model, path):
    """float32 build: the vectorized batch kernels (rows in lanes: each lane sums in the reference's order,
    multiply then add, no FMA) give the reference's logits bit for bit, float and raw entries."""
    run_path(request, path, build_top="avx512bw")
    qm, libs = builds(model, "float32", "double", ("reference", "default"))
    raw16 = _vectors(2000, 7)
    n_out = qm["n_out"]
    ref = _batch(libs["reference"], raw16, n_out, len(raw16), np.float32)
    lib = libs["default"]
    _force(lib, path)
    obs = raw16.astype(np.float32)
    obs[:, 17] = (raw16[:, 17].astype(np.float64) / 100.0).astype(np.float32)
    obs[::97, 3] = np.nan  # sanitized rows inside the batches
    ref_f = np.zeros((len(obs), n_out), np.float32)
    acts_rf = np.zeros(len(obs), np.uint8)
    libs["reference"].policy_forward_f32_batch(obs.ctypes.data, len(obs), acts_rf.ctypes.data, ref_f.ctypes.data)
    for chunk in (1, 7, 8, 15, 16, 17, 33, 256, len(raw16)):
        a, o, _ = _batch(lib, raw16, n_out, chunk, np.float32)
        assert np.array_equal(o.view(np.uint32), ref[1].view(np.uint32)) and np.array_equal(a, ref[0]), (
            f"path {path} raw chunk {chunk}: max |d| {np.abs(o - ref[1]).max()}")
        of = np.zeros_like(ref_f)
        af = np.zeros(len(obs), np.uint8)
        sts = []
        for r0 in range(0, len(obs), chunk):
            part = np.ascontiguousarray(obs[r0:r0 + chunk])
            sts.append(lib.policy_forward_f32_batch(part.ctypes.data, len(part), af[r0:].ctypes.data,
                                                    of[r0:].ctypes.data))
        assert np.array_equal(of.view(np.uint32), ref_f.view(np.uint32)) and np.array_equal(af, acts_rf), (
            f"path {path} f32 chunk {chunk}: max |d| {np.abs(of - ref_f).max()}")
        want = [libs["reference"].policy_forward_f32_batch(obs[r0:r0 + chunk].ctypes.data, len(obs[r0:r0 + chunk]),
                                                           af.ctypes.data, None) for r0 in range(0, len(obs), chunk)]
        assert sts == want and 1 in want, f"path {path} f32 chunk {chunk}: statuses {sts[:8]} vs {want[:8]}"


def test_dispatch_select_query_and_build_switches(builds):
    """policy_simd_select forces exactly the paths the CPU and the build have (else -1, nothing changed);
    policy_net_wide / policy_net_one answer their query (out == NULL) as the path in effect says; the
    build switches cap the paths."""
    qm, libs = builds("a", "int8", "double")
    for v in ("default", "native", "no_simd", "no_avx512", "no_vnni"):
        lib = libs[v]
        top = VARIANT_TOP.get(v, "avx512vnni")
        assert lib.policy_simd_select(-1) == lib.policy_simd_path()  # auto = the best available
        best = max((p for p in PATHS if cpu_has(p) and PATHS.index(p) <= PATHS.index(top)), key=PATHS.index)
        assert lib.policy_simd_path() == PATHS.index(best), f"{v}: auto -> {lib.policy_simd_path()}, want {best}"
        for i, p in enumerate(PATHS):
            assert lib.policy_simd_name(i).decode() == p
            can = cpu_has(p) and i <= PATHS.index(top)
            assert lib.policy_simd_available(i) == int(can), f"{v}: available({p})"
            before = lib.policy_simd_path()
            got = lib.policy_simd_select(i)
            if not can:
                assert got == -1 and lib.policy_simd_path() == before, f"{v}: select({p}) -> {got}"
                continue
            assert got == i and lib.policy_simd_path() == i, f"{v}: select({p}) -> {got}"
            assert lib.policy_net_wide(None, 0, None, 0, 0, None, 0) == int(p != "scalar"), f"{v} {p}: net_wide"
            assert lib.policy_net_one(None, 0, None, None) == int(p != "scalar"), f"{v} {p}: net_one"
            assert lib.policy_net_packed_rows(None, 0, None, 0, 0, None, 0) == 0, f"{v} {p}: no layers, nothing packed"
        assert lib.policy_simd_select(7) == -1 and lib.policy_simd_name(7).decode() == "unknown"
        lib.policy_simd_select(-1)
        on = int(v != "no_simd")  # the packed kernels: on at start in a SIMD build, absent without
        assert lib.policy_packed_select(0) == on and lib.policy_packed_select(1) == 0 and lib.policy_packed_select(1) == on
    assert not hasattr(libs["reference"], "policy_simd_path")  # Cortex-M / reference: no dispatch, no state


def test_environment_selects_the_path_once_at_first_use(builds):
    """POLICY_SIMD=<path> is read at the first call: that path, or the best available below it when the
    CPU lacks it; an unknown name or auto gives the best path. Each run is a fresh process."""
    qm, libs = builds("a", "int8", "double", ("default",))
    so = libs["default"]._name
    code = ("import ctypes, sys; lib = ctypes.CDLL(sys.argv[1]); "
            "print(lib.policy_simd_path(), lib.policy_simd_path())")
    best = max((i for i, p in enumerate(PATHS) if cpu_has(p)))
    for val in (*PATHS, "auto", "bogus", ""):
        env = {k: v for k, v in os.environ.items() if k != "POLICY_SIMD"}
        env["POLICY_SIMD"] = val
        r = subprocess.run([sys.executable, "-c", code, so], capture_output=True, text=True, env=env, check=True)
        got = [int(x) for x in r.stdout.split()]
        want = (max(i for i in range(PATHS.index(val) + 1) if cpu_has(PATHS[i])) if val in PATHS else best)
        assert got == [want, want], f"POLICY_SIMD={val!r}: {got}, want {want}"
