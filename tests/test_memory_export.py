"""Short-memory models (training.model.PolicyNet(n_prev=k), ONNX obs [N, 18 + 3k], metadata n_prev k)
through the whole toolchain: reader, quantizer, emulator, C (full-vector entries and the step API),
binding, host_sim.parity's tiers. Small random-weight models built in-test (seconds)."""
from __future__ import annotations

import ctypes as C
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export_models as em  # noqa: E402

from export import emulator as emu  # noqa: E402
from export.build import export  # noqa: E402
from export.csources import CFLAGS, FIRMWARE_C, policy_sources  # noqa: E402
from export.onnx_reader import NAV_METADATA_KEYS, UnsupportedModelError, load_model  # noqa: E402
from export.quantize import QuantizationError  # noqa: E402
from host_sim import parity  # noqa: E402
from host_sim.binding import MEM_NONE, BindingError, CMemoryPolicy, Policy  # noqa: E402
from training.model import TorchPolicy  # noqa: E402
from sysdeps import require  # noqa: E402


@pytest.fixture(scope="module")
def mw(tmp_path_factory):
    d = tmp_path_factory.mktemp("memexport")
    calib = em.write_calib_csv(d / "calib.csv", n=600)
    out = {"dir": d, "calib": calib}
    for k in (1, 2):
        out[f"k{k}"], out[f"net{k}"] = em.memory_mlp(d / f"k{k}.onnx", k, seed=k)
    return out


def _build(mw, k, dtype, rounding="double"):
    out = mw["dir"] / f"fw_k{k}_{dtype}_{rounding}"
    if not (out / "libpolicy.so").exists():
        export(mw[f"k{k}"], dtype, rounding, mw["calib"], out, eval_tool=False)
    return out


def test_reader_accepts_memory_model_and_header_constants(mw):
    fm = load_model(mw["k2"])
    assert (fm.n_in, fm.n_prev) == (24, 2)
    fw = _build(mw, 2, "int8")
    h = (fw / "policy_weights.h").read_text()
    assert "#define POLICY_N_INPUTS 24\n" in h and "#define POLICY_N_PREV 2 " in h and "#define POLICY_N_SENSORS 18 " in h
    qm = json.loads((fw / "policy_model.json").read_text())
    assert qm["n_prev"] == 2 and "synthetic" in qm["calibration"]["memory"]
    # one-hot inputs: raw 0/1 scaled by an exact power of two (2^14 with int8 first-layer weights)
    assert qm["input"]["e"][18:] == [15] * 6 and qm["input"]["raw_hi"][18:] == [1] * 6


def _with_meta(src: str, dst: Path, **meta) -> str:
    m = onnx.load(src)
    props = {p.key: p.value for p in m.metadata_props}
    props.update({k: v for k, v in meta.items() if v is not None})
    for k in [k for k, v in meta.items() if v is None]:
        props.pop(k, None)
    del m.metadata_props[:]
    for k, v in props.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(m, str(dst))
    return str(dst)


def test_mismatched_n_prev_rejected(mw, tmp_path):
    bad = _with_meta(mw["k1"], tmp_path / "bad.onnx", n_prev="2")
    with pytest.raises(UnsupportedModelError, match=r"n_prev=2 means 24 inputs.*has 21 features"):
        load_model(bad)
    with pytest.raises(UnsupportedModelError, match=r"n_prev='x'"):
        load_model(_with_meta(mw["k1"], tmp_path / "bad2.onnx", n_prev="x"))
    with pytest.raises(UnsupportedModelError, match=r"input_columns"):
        load_model(_with_meta(mw["k1"], tmp_path / "bad3.onnx", input_columns=json.dumps(["a"] * 21)))
    # navigation metadata without n_prev: the paper layout's 18 inputs, which a 21-input model is not
    plain = _with_meta(mw["k1"], tmp_path / "plain.onnx", n_prev=None)
    with pytest.raises(UnsupportedModelError, match=r"n_prev=0 means 18 inputs.*has 21 features"):
        load_model(plain)
    # no navigation metadata at all: --contract nav refuses the width (naming both numbers) and writes nothing
    bare = _with_meta(mw["k1"], tmp_path / "bare.onnx", **{k: None for k in NAV_METADATA_KEYS})
    with pytest.raises(QuantizationError, match="the model has 21 inputs; the nav contract .* is 18"):
        export(bare, "int8", "double", mw["calib"], tmp_path / "fw_plain", compile_c_too=False, contract="nav")
    assert not (tmp_path / "fw_plain").exists()


@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("dtype,rounding", [("int8", "double"), ("int8", "single"), ("int16", "double"),
                                            ("int16", "single")])
def test_memory_c_equals_emulator(mw, k, dtype, rounding):
    lib = Policy(_build(mw, k, dtype, rounding))
    rng = np.random.default_rng(3)
    n_edge = len(parity.edge_raw())
    raw18 = parity.make_raw_vectors(4000, em.random_inputs(300, 8), seed=3)
    raw = parity.add_memory(raw18, k, rng, n_edge=n_edge, hostile=0.05)
    ef = parity.edge_f32()
    Xf = parity.add_memory(np.concatenate([ef, parity.random_f32(1500, rng)]), k, rng, n_edge=len(ef), hostile=0.05,
                           f32=True)
    assert raw.shape == (n_edge * 4 ** k + len(raw18) - n_edge, 18 + 3 * k)
    t1 = parity.tier1(lib, {"raw": raw}, {"float": Xf})
    rows, first = parity.step_rows(lib, raw18[n_edge:2000], parity.random_f32(500, rng), n_robots=16, n_steps=60)
    smp = parity.tier_stochastic(lib, raw[:400], 3)
    assert len(rows) == 3 and all(r["n"] == 16 * 60 and r["resets"] > 0 for r in rows)
    for v in t1["rows"] + rows + [smp]:
        assert v["mismatches"] == 0, f"k{k} {dtype}/{rounding} {v.get('check', 'stochastic')}: {t1['first_mismatch'] or first}"
    # every memory state of every block occurs, and the memory inputs change decisions
    r = raw18[n_edge:n_edge + 300]
    a0, _ = emu.forward(lib.qm, np.c_[r, np.zeros((300, 3 * k), int)])  # no previous action
    a1, _ = emu.forward(lib.qm, np.c_[r, np.tile([0, 1, 0], (300, k))])  # "left" in every block
    assert np.any(a0 != a1)


@pytest.mark.parametrize("k", [1, 2])
def test_memory_float32_vs_onnxruntime(mw, k):
    lib = Policy(_build(mw, k, "float32"))
    X = parity.add_memory(parity.random_f32(3000, np.random.default_rng(2)), k, np.random.default_rng(3), f32=True)
    r = parity.tier4(lib, parity.OrtModel(mw[f"k{k}"], lib.qm), X)
    assert r["ok"] and r["n"] == 3000, r


@pytest.mark.parametrize("dtype", ["int8", "float32"])
def test_step_api_semantics(mw, dtype):
    pol = Policy(_build(mw, 2, dtype))
    pol.check_model(mw["k2"])
    assert (pol.n_sensors, pol.n_prev, pol.n_inputs) == (18, 2, 24)
    rng = np.random.default_rng(0)
    S = parity.random_f32(6, rng)
    mem = pol.memory(6)
    assert np.all(mem.prev == MEM_NONE)
    a1 = pol.step_f32_batch(mem, S)  # first decision: the none blocks are all zero
    assert np.array_equal(a1, pol.decide_f32(np.c_[S, np.zeros((6, 6), np.float32)]))
    assert np.array_equal(mem.prev[:, 0], a1) and np.all(mem.prev[:, 1] == MEM_NONE)
    a2 = pol.step_f32_batch(mem, S)
    oh = np.zeros((6, 6), np.float32)
    oh[np.arange(6), a1] = 1
    assert np.array_equal(a2, pol.decide_f32(np.c_[S, oh]))
    assert np.array_equal(mem.prev[:, 0], a2) and np.array_equal(mem.prev[:, 1], a1)  # shifted
    a3 = pol.step_f32_batch(mem, S)
    oh2 = np.zeros((6, 6), np.float32)
    oh2[np.arange(6), a2] = 1
    oh2[np.arange(6), 3 + a1] = 1
    assert np.array_equal(a3, pol.decide_f32(np.c_[S, oh2]))
    mem.reset([0])
    assert np.all(mem.prev[0] == MEM_NONE) and np.array_equal(mem.prev[1:, 0], a3[1:])
    # raw entry = the float entry on rounded sensors; an invalid memory entry counts as none + sanitized
    raw = emu.raw_from_f32(S)[0]
    m2 = pol.memory(6)
    assert np.array_equal(pol.step_raw_batch(m2, raw), a1) and pol.last_status == 0
    m3 = pol.memory(1)
    m3.prev[0] = [7, MEM_NONE]
    a = pol.step_raw_batch(m3, raw[:1])
    assert pol.last_status == 1 and a[0] == a1[0] and m3.prev[0, 0] == a1[0] and m3.prev[0, 1] == 7
    # NULL pointers: POLICY_ERR_NULL, nothing written
    act = (C.c_uint8 * 1)(0xEE)
    mb = (C.c_uint8 * 2)(1, 2)
    s16 = (C.c_int16 * 18)()
    assert pol.lib.policy_step_raw(None, s16, act) == 2 and act[0] == 0xEE
    assert pol.lib.policy_step_raw(mb, None, act) == 2 and list(mb) == [1, 2]
    assert pol.lib.policy_step_raw(mb, s16, None) == 2 and list(mb) == [1, 2]
    assert pol.lib.policy_step_f32_batch(None, None, 0, None) == 0
    with pytest.raises(ValueError, match="18 sensors"):
        pol.step_f32_batch(pol.memory(1), np.zeros((1, 24), np.float32))


def test_memoryless_build_step_just_decides(mw, tmp_path):
    model = em.helper_mlp(tmp_path / "m.onnx", opset=13, variant="gemm", sizes=(18, 32, 16, 3))
    fw = tmp_path / "fw"
    export(model, "int8", "double", mw["calib"], fw, eval_tool=False)
    pol = Policy(fw)
    assert (pol.n_sensors, pol.n_prev) == (18, 0)
    S = parity.random_f32(50, np.random.default_rng(4))
    mem = pol.memory(50)
    for _ in range(3):
        assert np.array_equal(pol.step_f32_batch(mem, S), pol.decide_f32(S))
    assert np.array_equal(mem.prev[:, 0], pol.decide_f32(S))  # the last action, recorded (not an input)
    act = pol.sim_policy()
    assert callable(act) and not isinstance(act, CMemoryPolicy)
    with pytest.raises(BindingError, match="n_prev"):
        pol.check_model({"onnx_sha256": pol.model_sha256, "n_in": 18, "n_out": 3, "n_prev": 1})


# Generated by the generator at contract v2 (int16 layer multipliers, input shifts; the memory
# support changed no memoryless byte, checked against de617de at v1) from
# em.helper_mlp(opset=13, "gemm", (18, 32, 16, 3)) + em.write_calib_csv(n=500): memoryless models
# must keep these exact bytes (header and json).
GOLDEN_MODEL = "36b3f79e55dc67ec34eacd9887e149409cea7d77647cb698a15149bb2e35e764"
# the header / json of the contract; the header last changed when sensor layouts added POLICY_KIND_GENERIC,
# POLICY_N_SENSORS, POLICY_LAYOUT_PAPER, POLICY_N_BEAMS, POLICY_FOV_CDEG, POLICY_BEAM_ANGLES_CDEG_INIT,
# POLICY_HAS_PHI, POLICY_HAS_GOAL_DIST, POLICY_GOAL_DIST_MAX_PX (lines added, nothing else differs); the json
# last changed with the scan adapter's "scan_sector" (float32: with its POLICY_SCRATCH_BYTES, raw[] not counted)
GOLDEN = {("int8", "double"): ("e19eb41c3937f656d2c008c3a07235fcfec9a06d220cea6e34cc79475527ec7b",
                               "f241982b9c017fc30a5198b94b834a90591a6ddf79367141808cfd6161cdd05e"),
          ("int16", "single"): ("7349d3b4f439344b2d6d63815710ccdc7c241756da176a888b69c5fcfd80a22c",
                                "87ce9f68a59c6082c090d8641bce79df43f268c4ee40141661c46d4807b88e44"),
          ("float32", "double"): ("fda6ae65b6aa705defb55b3d31eb7c545f8d52e8e5d712adf4e6136daa595d75",
                                  "472a97e94e283fbc35dbfb62ce02386db9029e9d7c1818a3231aa2205f3be21a")}


def test_memoryless_header_bytes_unchanged(tmp_path):
    sha = lambda p: hashlib.sha256(Path(p).read_bytes()).hexdigest()  # noqa: E731
    model = em.helper_mlp(tmp_path / "m.onnx", opset=13, variant="gemm", sizes=(18, 32, 16, 3))
    calib = em.write_calib_csv(tmp_path / "calib.csv", n=500)
    assert sha(model) == GOLDEN_MODEL, ("the helper model's bytes differ from the recorded ones: torch/onnx "
                                        "are not the versions pinned in requirements.txt")
    for (dt, r), (h, j) in GOLDEN.items():
        out = tmp_path / f"{dt}_{r}"
        export(model, dt, r, calib, out, compile_c_too=False)
        text = (out / "policy_weights.h").read_text()
        assert "POLICY_N_PREV" not in text and "n_prev" not in json.loads((out / "policy_model.json").read_text())
        assert (sha(out / "policy_weights.h"), sha(out / "policy_model.json")) == (h, j), f"{dt}/{r}"


def test_c_memory_policy_matches_torch_adapter_in_closed_loop(mw):
    """The C step adapter (float32 build) drives like training.model.TorchPolicy (torch) on a map."""
    from world.sim import rollout_batch
    from world.world import RobotConfig
    from world.generate import generate_world

    pol = Policy(_build(mw, 1, "float32"))
    pol.check_model(mw["net1"])
    robot = RobotConfig(max_steps=150)
    world = generate_world(np.random.SeedSequence([0, 1]), robot=robot)
    starts = np.repeat(world.start[None, :], 4, axis=0)
    starts[:, 2] = [0.0, 90.0, -90.0, 180.0]
    cp, tp = pol.sim_policy(), TorchPolicy(mw["net1"])
    cp.reset(4), tp.reset(4)
    rc, rt = rollout_batch(world, cp, starts, robot), rollout_batch(world, tp, starts, robot)
    same = [np.array_equal(x, y) for x, y in zip(rc["actions"], rt["actions"])]
    assert sum(same) >= 3, same
    # host_sim.evaluate style: only the running robots (idx) step, the others keep their memory
    cp.reset(3)
    obs = np.c_[np.full((3, 17), 300.0), np.zeros(3)]
    cp(None, obs[:2], np.array([0, 2]))
    assert cp.mem.prev[1, 0] == MEM_NONE and cp.mem.prev[0, 0] != MEM_NONE and cp.mem.prev[2, 0] != MEM_NONE


ARM = "arm-none-eabi-gcc"
M0_STEP_MAIN = r"""
#include "policy.h"
int main(void);
int main(void)
{
    static const int16_t s[POLICY_N_SENSORS] = {500, 0, 500, 250, 500, 500, 500, 500, 500, 500, 500, 500, 500,
                                                500, 500, 500, 500, -9000};
    static const policy_shield_t shield = {10, 12, 4};
    policy_memory_t mem[2];
    uint8_t a[2] = {0, 0};
    uint32_t rng = 12345u, probs[POLICY_N_OUTPUTS];
    policy_memory_reset(&mem[0]);
    policy_memory_reset(&mem[1]);
    (void)policy_step_raw(&mem[0], s, &a[0]);
    (void)policy_step_sample_raw(&mem[1], &shield, s, &rng, &a[1], probs);
    return (int)policy_step_raw_batch(mem, s, 1, a) + a[0] + a[1] + mem[0].prev[0] + (int)(probs[0] & 1u);
}
"""


@pytest.mark.parametrize("k", [0, 2])
@pytest.mark.parametrize("dtype", ["int8", "int16", "float32"])
def test_arm_strict_and_m0_step_api_links_no_float_helper(mw, tmp_path, k, dtype):
    """Memory and memoryless headers compile warning-free for Cortex-M4F/M0 with the step API, and the
    integer M0 image with the step API (argmax and sampled, with the shield) links no soft-float helper."""
    require("arm-none-eabi-gcc")
    import subprocess

    WARN = list(CFLAGS)
    if k == 0:
        fw = tmp_path / "fw0"
        export(em.helper_mlp(tmp_path / "m.onnx", opset=13, sizes=(18, 32, 16, 3)), dtype, "double", mw["calib"], fw,
               compile_c_too=False)
    else:
        fw = _build(mw, k, dtype)
    srcs = [str(p) for p in policy_sources(float_api=False)]
    for cpu, fl in (("cortex-m4", ["-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]), ("cortex-m0", ["-mfloat-abi=soft"])):
        cmd = [ARM, *WARN, "-Os", f"-mcpu={cpu}", "-mthumb", *fl, "-I", str(fw), "-I", str(FIRMWARE_C), "-c",
               *srcs, str(FIRMWARE_C / "policy_f32.c")]
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    if dtype == "float32":
        return
    (tmp_path / "main.c").write_text(M0_STEP_MAIN)
    elf = tmp_path / "m0.elf"
    cmd = [ARM, *WARN, "-Os", "-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft", "--specs=nosys.specs",
           "-DPOLICY_NO_FLOAT_API", "-I", str(fw), "-I", str(FIRMWARE_C), "-o", str(elf), *srcs, str(tmp_path / "main.c")]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    nm = subprocess.run([ARM.replace("gcc", "nm"), str(elf)], capture_output=True, text=True, check=True).stdout
    syms = [line.split()[-1] for line in nm.splitlines() if line.strip()]
    assert "policy_step_raw" in syms and "policy_step_sample_raw" in syms
    bad = [s for s in syms if s.startswith(("__aeabi_f", "__aeabi_d", "__addsf", "__mulsf", "__adddf", "__muldf"))]
    assert not bad, f"floating-point helpers linked into the {dtype} n_prev {k} Cortex-M0 build: {bad}"


def test_calibration_csv_with_memory_columns(mw, tmp_path):
    from export.build import read_inputs_csv
    from export.onnx_reader import memory_columns

    X = em.random_inputs(300, 2)
    M = np.eye(3, dtype=int)[np.random.default_rng(0).integers(0, 3, 300)]
    csv = tmp_path / "mem.csv"
    csv.write_text(",".join(memory_columns(1) + ["label"]) + "\n" + "\n".join(
        ",".join(f"{v:.3f}" for v in x) + "," + ",".join(map(str, m)) + ",0" for x, m in zip(X, M)) + "\n")
    assert read_inputs_csv(csv, 1).shape == (300, 21) and read_inputs_csv(csv).shape == (300, 18)
    qm = export(mw["k1"], "int8", "double", csv, tmp_path / "fw", compile_c_too=False)
    assert qm["calibration"]["memory"] == "from the calibration inputs"
    csv.write_text(csv.read_text().replace(",1,0,0,0\n", ",2,0,0,0\n", 1))
    with pytest.raises(ValueError, match="prev1_ahead: 2 is not a one-hot"):
        read_inputs_csv(csv, 1)


@pytest.mark.parametrize("dtype,k", [("int8", 1), ("int16", 2), ("float32", 1)])
def test_shielded_step_is_network_then_shield_then_memory(mw, dtype, k):
    """policy_step_shielded_f32_batch == forward on (sensors + one-hots), world.shield on the
    ranges as the float entry rounds them (the turn the network prefers), then the memory push."""
    from host_sim.binding import Shield
    from world.shield import ranges_px, shield_action

    pol = Policy(_build(mw, k, dtype))
    rng = np.random.default_rng(k)
    n = 3000
    sens = np.c_[rng.uniform(0, 120, (n, 17)), rng.uniform(-180, 180, n)]  # close walls: the shield acts
    sens[::7, :17] = rng.uniform(0, 500, (len(sens[::7]), 17))
    sens[5, 3] = np.nan
    mem = pol.memory(n)
    mem.prev[:] = rng.choice([0, 1, 2, MEM_NONE], size=mem.prev.shape).astype(np.uint8)
    before = mem.prev.copy()
    x = np.c_[sens, pol.memory_inputs(mem)].astype(np.float32)
    a_net, out = pol.forward_f32(x)
    sh = Shield(10, 12, 2)
    want = shield_action(ranges_px(sens), a_net, out[:, 1] >= out[:, 2], 10, 12, 2)
    got = pol.step_f32_batch(mem, sens, shield=sh)
    np.testing.assert_array_equal(got, want)
    assert (got != a_net).sum() > 50  # the shield acted on many rows, and only on "ahead" ones
    assert set(a_net[got != a_net].tolist()) == {0} and 0 not in set(got[got != a_net].tolist())
    np.testing.assert_array_equal(mem.prev[:, 0], got)  # the executed action is remembered
    if k > 1:
        np.testing.assert_array_equal(mem.prev[:, 1], before[:, 0])


def test_parity_runs_every_tier_on_a_memory_model(tmp_path):
    """host_sim.parity on a short-memory model (torch checkpoint beside the ONNX): tiers 1 and S on the full
    step input (edges x every memory state, hostile entries) and the step API, tier 2 on valid memory states,
    tier 3 in closed loop through policy_step_shielded_raw vs TorchPolicy + DEFAULT_SHIELD, with the lockstep
    check, the McNemar gate and the paired interval."""
    from training.model import memory_features, save_checkpoint, seeded_net, load_checkpoint
    from training.onnx_export import export_model
    from world.shield import DEFAULT_SHIELD

    d = tmp_path / "model"
    d.mkdir()
    save_checkpoint(d / "policy.pt", seeded_net(1, 1, hidden=(32, 16)))
    net, ck = load_checkpoint(d / "policy.pt")
    rng = np.random.default_rng(0)
    export_model(net, ck, d / "policy.onnx", memory_features(em.random_inputs(300, 1).astype(np.float64),
                                                            rng.integers(-1, 3, (300, 1)), 1))
    calib = em.write_calib_csv(tmp_path / "calib.csv", n=600)
    r = parity.run_dtype("int16", d / "policy.onnx", tmp_path / "b", 2000, 10, 0, calib, calib, None, None, None,
                         log=lambda *a: None)
    assert r["n_prev"] == 1 and r["float_model"].startswith("torch") and len(r["input_columns"]) == 21
    T = r["tiers"]
    assert T["1"]["ok"] and T["1"]["mismatches"] == 0 and T["S"]["ok"]
    rows = {x["check"]: x for x in T["1"]["rows"]}
    assert rows["raw entry, edge cases"]["n"] == 4 * len(parity.edge_raw())  # every memory state
    assert rows["step API, policy_step_shielded_raw (shield)"]["mismatches"] == 0
    t3 = T["3"]
    assert t3["episodes"] == 10 and t3["shield"] == DEFAULT_SHIELD and t3["float_side"] == "training.model.TorchPolicy"
    assert t3["lockstep"]["mismatches"] == 0 and t3["lockstep"]["decisions"] > 10
    mc = t3["mcnemar"]
    assert mc["alpha"] == 0.001 and mc["ci95_pts"][0] <= mc["diff_pts"] <= mc["ci95_pts"][1]
    assert t3["ok"] == (t3["identical_share"] >= t3["threshold_identical"] and mc["ok"])
    assert T["4"]["ok"]


def test_mcnemar_exact_and_the_paired_interval():
    """The tier-3 success gate: exact two-sided binomial on the discordant pairs."""
    assert parity.mcnemar_exact(0, 0) == 1.0 and parity.mcnemar_exact(3, 3) == 1.0
    assert abs(parity.mcnemar_exact(0, 5) - 2 / 32) < 1e-12  # 2 * (1/2)^5
    assert abs(parity.mcnemar_exact(1, 9) - 2 * 11 / 1024) < 1e-12
    assert parity.mcnemar_exact(0, 12) < 0.001 < parity.mcnemar_exact(1, 12)
    ok = parity.paired_success(["success"] * 20, ["success"] * 8 + ["collision"] * 12)
    assert not ok["ok"] and ok["float_only_success"] == 12 and ok["c_only_success"] == 0
    assert ok["diff_pts"] == -60.0 and ok["ci95_pts"][1] < 0
    same = parity.paired_success(["success", "timeout"] * 10, ["success", "timeout"] * 10)
    assert same["ok"] and same["p_value"] == 1.0 and same["ci95_pts"][0] < 0 < same["ci95_pts"][1]  # score interval: width at b = c = 0
