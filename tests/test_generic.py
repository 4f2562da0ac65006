"""The generic contract (any MLP, a plain input vector) and other sensor layouts (issue 20):
export -> C vs emulator bit-exact, C vs onnxruntime, sanitization, the header, the binding, the tools."""
from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import onnx
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import export_models as em  # noqa: E402
from export import emulator as emu  # noqa: E402
from export.build import export, read_generic_csv  # noqa: E402
from export.contract import SensorLayout, generic_inputs  # noqa: E402
from export.onnx_reader import UnsupportedModelError, load_model  # noqa: E402
from export.quantize import QuantizationError  # noqa: E402
from host_sim import generic_check as gc  # noqa: E402
from host_sim import parity  # noqa: E402
from host_sim.binding import BindingError, Policy, Shield  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
N = 6000


@pytest.fixture(scope="module")
def g6(tmp_path_factory):
    """The 6-16-2 MLP of onnx.helper (Sub/Div standardization), its CSV (header + label), built per dtype."""
    d = tmp_path_factory.mktemp("g6")
    X = em.generic_data(6, 800, seed=2)
    model = em.generic_mlp(d / "g6.onnx", sizes=(6, 16, 2), X=X)
    calib = em.write_generic_csv(d / "g6.csv", X, label=np.zeros(len(X)))
    fws = {dt: d / dt for dt in ("int8", "int16", "float32")}
    qms = {dt: export(model, dt, "double", calib, fw) for dt, fw in fws.items()}
    return {"dir": d, "model": model, "calib": calib, "X": X, "fw": fws, "qm": qms}


@pytest.fixture(scope="module")
def gemm(tmp_path_factory):
    """The ONNX backend test data's Gemm 10 -> 8 (host_sim.generic_check.build_gemm)."""
    d = tmp_path_factory.mktemp("gemm")
    model, calib, held = gc.build_gemm(d)
    fws = {dt: d / dt for dt in ("int8", "float32")}
    for dt, fw in fws.items():
        export(model, dt, "single" if dt == "int8" else "double", calib, fw)
    return {"model": model, "calib": calib, "held": held, "fw": fws}


def _tier1(pol: Policy, calib, n=N, seed=0) -> dict:
    data_X = parity.generic_data(pol, None, calib)
    raw_sets, f32_sets, _ = parity.domain_tier_sets(pol, data_X, n, np.random.default_rng(seed))
    return parity.tier1(pol, raw_sets, f32_sets, None)


@pytest.mark.parametrize("dtype", ["int8", "int16"])
def test_generic_c_equals_emulator(g6, dtype):
    pol = Policy(g6["fw"][dtype])
    assert pol.kind == "generic" and pol.n_inputs == 6 and pol.n_outputs == 2
    t1 = _tier1(pol, g6["calib"])
    assert t1["n"] >= N and t1["mismatches"] == 0, t1["first_mismatch"]
    # edge cases did reach the sanitizer: NaN / inf / out of range rows are flagged
    edges = next(r for r in t1["rows"] if r["check"].startswith("float->raw conversion, edge"))
    assert 0 < edges["sanitized"] < edges["n"]


def test_generic_stochastic_head_bit_exact(g6):
    pol = Policy(g6["fw"]["int8"])
    raw = emu.raw_from_f32(g6["X"], pol.qm)[0]
    ts = parity.tier_stochastic(pol, raw, seed=3, X_f32=g6["X"][:200])
    assert ts["ok"] and ts["mismatches"] == 0


def test_generic_decisions_and_float32_vs_onnxruntime(g6):
    ort = parity.OrtModel(Path(g6["model"]), g6["qm"]["float32"])
    X = g6["X"].astype(np.float32)
    pol32 = Policy(g6["fw"]["float32"])
    t4 = parity.tier4(pol32, ort, X)
    assert t4["ok"], t4
    fm = parity.FloatModel(Path(g6["model"]), g6["qm"]["int16"], prefer_torch=False)
    d = parity.decision_figures(Policy(g6["fw"]["int16"]), fm, X)
    assert d["agreement"] >= 0.98, d


def test_generic_sanitization_is_the_documented_clamp(g6):
    pol = Policy(g6["fw"]["int8"])
    gi = emu.spec_of(pol.qm).generic
    lo, hi = np.array(gi.lo, np.float32), np.array(gi.hi, np.float32)
    mid = (lo + hi) / 2
    rows = np.stack([mid, mid, mid, mid, mid]).astype(np.float32)
    rows[0, 0] = np.nan                         # NaN -> clamp(0, lo, hi)
    rows[1, 1] = np.inf                         # +inf -> hi
    rows[2, 2] = -np.inf                        # -inf -> lo
    rows[3, 3] = hi[3] + abs(hi[3]) + 1.0       # above -> hi
    raw, bad = pol.raw_from_f32(rows)
    assert bad.tolist() == [True, True, True, True, False]
    want = rows.copy()
    want[0, 0] = np.clip(0.0, lo[0], hi[0])
    want[1, 1], want[2, 2], want[3, 3] = hi[1], lo[2], hi[3]
    raw_want, bad_want = pol.raw_from_f32(want)
    assert np.array_equal(raw, raw_want) and not bad_want.any()
    assert np.array_equal(raw[:, :], emu.raw_from_f32(rows, pol.qm)[0])
    # the raw entry clamps to [raw_lo, raw_hi]; outside -> sanitized, the same decision as the clamped row
    r_lo, r_hi = np.array(gi.raw_lo()), np.array(gi.raw_hi())
    over = np.stack([r_hi + 5, r_lo - 5]).astype(np.int64)
    a_c, o_c, sts = pol.forward_raw_rows(over)
    a_k, o_k, sts_k = pol.forward_raw_rows(np.stack([r_hi, r_lo]))
    assert sts.tolist() == [1, 1] and sts_k.tolist() == [0, 0] and np.array_equal(o_c, o_k)


def test_generic_header_and_binding(g6):
    h = (g6["fw"]["int8"] / "policy_weights.h").read_text()
    assert "#define POLICY_KIND_GENERIC 1" in h and "#define POLICY_IN_LO_INIT {" in h
    assert "POLICY_N_BEAMS" not in h and "POLICY_D_MAX_PX" not in h
    pol = Policy(g6["fw"]["int8"])
    assert not hasattr(pol.lib, "policy_step_raw") and not hasattr(pol.lib, "policy_memory_reset")
    with pytest.raises(BindingError, match="generic build"):
        pol.memory(2)
    with pytest.raises(BindingError, match="generic build"):
        pol.sim_policy()
    # footprint: the header's constant count matches its banner and the json
    qm = g6["qm"]["int8"]
    assert f"#define POLICY_WEIGHT_BYTES {pol.header['POLICY_WEIGHT_BYTES']}" in h
    assert f"footprint: {pol.header['POLICY_WEIGHT_BYTES']} bytes of constants" in h and qm["n_in"] == 6


def test_generic_policy_eval_rows(g6):
    pol = Policy(g6["fw"]["int8"])
    X = g6["X"][:5]
    lines = ["x0,x1,x2,x3,x4,x5,label"] + [",".join(repr(float(v)) for v in x) + ",1" for x in X] + ["nan,0,0,0,0,0"]
    r = subprocess.run([str(g6["fw"]["int8"] / "policy_eval")], input="\n".join(lines) + "\n", capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    out = [ln.split(",") for ln in r.stdout.strip().splitlines()]
    a, o = pol.forward_f32(np.concatenate([X, np.array([[np.nan, 0, 0, 0, 0, 0]], np.float32)]))
    assert [int(x[0]) for x in out] == a.tolist()
    assert [[int(v) for v in x[1:3]] for x in out] == o.astype(np.int64).tolist()
    assert [x[3] for x in out][-1] == "sanitized"


@pytest.mark.parametrize("dtype", ["int8", "float32"])
def test_generic_policy_bench_checks_itself(g6, tmp_path, dtype):
    """policy_bench on a generic set: its random vectors come from the header's input domains, and its
    reference check (single and batch == policy_forward_* on every row) passes; the footprint line is the header's."""
    from export.build import compile_c

    exe = tmp_path / "policy_bench"
    compile_c("cc", g6["fw"][dtype], exe, "bench")
    r = subprocess.run([str(exe), "--n", "512"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "reference     OK" in r.stdout and " ok=1" in r.stdout
    h = Policy(g6["fw"][dtype]).header
    assert f"footprint     {h['POLICY_WEIGHT_BYTES']} B constants, {h['POLICY_SCRATCH_BYTES']} B scratch" in r.stdout


def test_generic_cli_says_which_contract(g6, tmp_path):
    r = subprocess.run([sys.executable, "-m", "export", "--model", g6["model"], "--calib", g6["calib"], "--dtype", "int8",
                        "--out-dir", str(tmp_path / "fw")], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert "export: contract generic (chosen by --contract auto)" in r.stdout


def test_contract_choice(g6, tmp_path):
    calib18 = em.write_calib_csv(tmp_path / "c18.csv", n=300)
    paper = em.helper_mlp(tmp_path / "p.onnx", opset=13, sizes=(18, 16, 3))  # no metadata, 18 -> 3: nav
    assert "kind" not in export(paper, "int8", "double", calib18, tmp_path / "nav", compile_c_too=False)
    X18 = em.random_inputs(300, 4)
    gcsv = em.write_generic_csv(tmp_path / "g18.csv", X18, header=False)
    qm = export(paper, "int8", "double", gcsv, tmp_path / "gen", compile_c_too=False, contract="generic")
    assert qm["kind"] == "generic" and qm["d_max_px"] == 0
    with pytest.raises(QuantizationError, match="the model has 6 inputs; the nav contract"):
        export(g6["model"], "int8", "double", calib18, tmp_path / "x", compile_c_too=False, contract="nav")
    with pytest.raises(ValueError, match="--contract 'both'"):
        export(g6["model"], "int8", "double", g6["calib"], tmp_path / "y", compile_c_too=False, contract="both")


def test_generic_csv_header_and_label_detection(tmp_path):
    X = np.arange(12, dtype=float).reshape(4, 3) - 5.5
    for header, label in ((True, None), (False, None), (True, np.ones(4)), (False, np.ones(4))):
        p = em.write_generic_csv(tmp_path / f"{header}_{label is not None}.csv", X, header=header, label=label)
        assert np.array_equal(read_generic_csv(p, 3), X)
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n1,2,3,4,5\n")
    with pytest.raises(ValueError, match=r"bad.csv:2: 5 columns; the model has 3 inputs \(expected 3, or 4"):
        read_generic_csv(bad, 3)
    bad.write_text("1,2,3\n1,x,3\n")
    with pytest.raises(ValueError, match=r"bad.csv:2: column 2: 'x' is not a number"):
        read_generic_csv(bad, 3)


def test_generic_domain_rule():
    gi = generic_inputs([0.49, -3.0, 7.0, 0.0], [0.51, 5.0, 7.0, 0.0])
    assert gi.lo[2] == 6.0 and gi.hi[2] == 8.0  # a constant column c: [c - 1, c + 1]
    for lo, hi, c, p, rl, rh in zip(gi.lo, gi.hi, gi.center, gi.p, gi.raw_lo(), gi.raw_hi()):
        assert lo <= c <= hi
        assert max(abs(rl), abs(rh)) <= 1024 and max(abs(rl), abs(rh)) > 512  # the unit uses the range
    assert gi.raw_hi()[0] - gi.raw_lo()[0] > 1024  # resolution from the width (0.02), not the offset 0.5


def test_sklearn_40_inputs_5_classes(tmp_path):
    from sklearn.datasets import make_classification
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPClassifier
    from skl2onnx import to_onnx

    X, y = make_classification(n_samples=1500, n_features=40, n_informative=20, n_classes=5, random_state=0)
    X = X.astype(np.float32)
    clf = MLPClassifier(hidden_layer_sizes=(24,), max_iter=60, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        clf.fit(X, y)
    onx = to_onnx(clf, X[:1], options={id(clf): {"zipmap": False}}, target_opset={"": 17, "ai.onnx.ml": 3})
    path = tmp_path / "skl.onnx"
    path.write_bytes(onx.SerializeToString())
    assert [o.name for o in onx.graph.output] == ["label", "probabilities"]
    fm = load_model(path)
    assert (fm.n_in, fm.n_out, fm.head, fm.output_name, fm.nav_meta) == (40, 5, "softmax", "probabilities", False)
    calib = gc.write_csv(tmp_path / "c.csv", X, y)
    export(path, "int8", "double", calib, tmp_path / "int8")
    pol = Policy(tmp_path / "int8")
    t1 = _tier1(pol, calib, n=3000)
    assert t1["mismatches"] == 0, t1["first_mismatch"]
    ort = parity.FloatModel(path, pol.qm, prefer_torch=False)
    assert parity.decision_figures(pol, ort, X)["agreement"] >= 0.97
    assert np.mean(pol.decide_f32(X) == clf.predict(X)) >= 0.97  # the label output of the same model


def test_onnx_test_data_gemm_10x8(gemm):
    pol8, pol32 = Policy(gemm["fw"]["int8"]), Policy(gemm["fw"]["float32"])
    assert (pol8.n_inputs, pol8.n_outputs, pol8.kind) == (10, 8, "generic")
    x0 = onnx.numpy_helper.to_array(onnx.load_tensor(str(gc.ONNX_GEMM_TEST / "test_data_set_0/input_0.pb")))
    y0 = onnx.numpy_helper.to_array(onnx.load_tensor(str(gc.ONNX_GEMM_TEST / "test_data_set_0/output_0.pb")))
    _, o32 = pol32.forward_f32(x0)
    assert np.abs(o32 - y0).max() <= 1e-5
    _, o8 = pol8.forward_f32(x0)
    assert np.abs(o8 * pol8.out_scale - y0).max() <= 0.05 * np.abs(y0).max()
    t1 = _tier1(pol8, gemm["calib"], n=4000)
    assert t1["mismatches"] == 0, t1["first_mismatch"]
    ort = parity.OrtModel(Path(gemm["model"]), pol32.qm)
    X = parity.generic_data(pol32, None, gemm["calib"])
    assert parity.tier4(pol32, ort, X)["ok"]


# --- other sensor layouts ---------------------------------------------------------------------

LAYOUTS = {"9x360_goal": ({"n_beams": 9, "fov_deg": 360, "goal_dist": True}, 1),
           "33x270": ({"n_beams": 33, "fov_deg": 270, "d_max_px": 800}, 0)}


@pytest.fixture(scope="module", params=list(LAYOUTS))
def lay(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(request.param)
    spec, k = LAYOUTS[request.param]
    L = SensorLayout.from_dict(spec)
    model = em.layout_mlp(d / "m.onnx", L, n_prev=k)
    calib = em.layout_csv(d / "c.csv", L)
    fws = {dt: d / dt for dt in ("int8", "int16", "float32")}
    for dt, fw in fws.items():
        export(model, dt, "double", calib, fw)
    return {"layout": L, "n_prev": k, "model": model, "calib": calib, "fw": fws}


@pytest.mark.parametrize("dtype", ["int8", "int16"])
def test_layout_c_equals_emulator(lay, dtype):
    pol = Policy(lay["fw"][dtype])
    L = lay["layout"]
    assert pol.kind == "nav" and pol.layout == L and pol.n_sensors == L.n_sensors and pol.n_prev == lay["n_prev"]
    data = parity.read_csv_X(Path(lay["calib"]), 0, L)
    raw_sets, f32_sets, _ = parity.domain_tier_sets(pol, data, N, np.random.default_rng(1))
    t1 = parity.tier1(pol, raw_sets, f32_sets, None)
    assert t1["mismatches"] == 0, t1["first_mismatch"]


def test_layout_float32_vs_onnxruntime(lay):
    pol = Policy(lay["fw"]["float32"])
    X = parity.domain_random_f32(pol, 3000, np.random.default_rng(2))
    assert parity.tier4(pol, parity.OrtModel(Path(lay["model"]), pol.qm), X)["ok"]


def test_layout_header_macros(lay):
    L = lay["layout"]
    h = Policy(lay["fw"]["int8"]).header
    assert (h["POLICY_N_BEAMS"], h["POLICY_FOV_CDEG"], h["POLICY_D_MAX_PX"]) == (L.n_beams, round(L.fov_deg * 100),
                                                                                L.d_max_px)
    assert (h["POLICY_HAS_PHI"], h["POLICY_HAS_GOAL_DIST"], h["POLICY_N_SENSORS"]) == (int(L.phi), int(L.goal_dist),
                                                                                      L.n_sensors)
    assert h["POLICY_LAYOUT_PAPER"] == 0 and h["POLICY_KIND_GENERIC"] == 0
    text = (lay["fw"]["int8"] / "policy_weights.h").read_text()
    assert "#define POLICY_BEAM_ANGLES_CDEG_INIT { " + ", ".join(str(a) for a in L.angles_cdeg()) + " }" in text


def test_layout_simulator_adapters_round_with_the_layout(lay):
    """The simulator-side raw entry (Policy.sim_policy("raw"), CMemoryPolicy "raw": what parity tier 3's
    lockstep and host_sim.evaluate drive) rounds phi at the layout's phi column, not at the paper's 17:
    its decisions equal the raw entry on emulator-rounded inputs (export.emulator.raw_from_f32)."""
    pol = Policy(lay["fw"]["int8"])
    L, k = lay["layout"], lay["n_prev"]
    obs = parity.domain_random_f32(pol, 500, np.random.default_rng(9))[:, :L.n_sensors].astype(np.float64)
    raw = emu.raw_from_f32(obs.astype(np.float32), pol.qm)[0]
    poses = np.zeros((len(obs), 3))
    sim = pol.sim_policy("raw")
    if k:
        sim.reset(len(obs))
        want = pol.step_raw_batch(pol.memory(len(obs)), raw)
    else:
        want = pol.decide_raw(raw)
    assert np.array_equal(sim(poses, obs), want)


def test_layout_shield_uses_the_front_beams(lay):
    """policy_step_shielded_raw of another layout vetoes "ahead" exactly by the rule on the beams with
    |angle| <= 90 deg (round(2^14 cos / sin) of their angles), computed here in numpy."""
    pol = Policy(lay["fw"]["int8"])
    L, k = lay["layout"], lay["n_prev"]
    rng = np.random.default_rng(5)
    n = 400
    sens = emu.raw_from_f32(parity.domain_random_f32(pol, n, rng)[:, :L.n_sensors], pol.qm)[0]
    sens[:, :L.n_beams] = np.where(rng.random((n, L.n_beams)) < 0.15, rng.integers(0, 30, (n, L.n_beams)),
                                   sens[:, :L.n_beams])
    sh = Shield(10, 12, 4)
    a_sh = pol.step_raw(pol.memory(n), sens, sh)
    a_net, out = emu.forward(pol.qm, np.concatenate([sens, np.zeros((n, 3 * k), np.int64)], axis=1))
    ang = np.radians(np.array(L.beam_angles_deg))
    front = np.flatnonzero(np.abs(np.array(L.beam_angles_deg)) <= 90.0)
    c = np.array([round(np.cos(a) * 16384) for a in ang[front]], np.int64)
    s = np.array([round(np.sin(a) * 16384) for a in ang[front]], np.int64)
    d = np.clip(sens[:, front], 0, 4096)
    hx = ((d * c + 8192) >> 14) - 10
    hy = (d * s + 8192) >> 14
    clear = np.all(hx * hx + hy * hy > 16 * 16, axis=1)
    want = np.where((a_net == 0) & ~clear, np.where(out[:, 1] >= out[:, 2], 1, 2), a_net)
    assert np.array_equal(a_sh, want) and np.sum(want != a_net) > 0


def test_layout_width_checked_against_metadata(tmp_path):
    L = SensorLayout.from_dict({"n_beams": 9, "fov_deg": 360, "goal_dist": True})
    m = onnx.load(em.layout_mlp(tmp_path / "m.onnx", L, n_prev=0))
    for p in m.metadata_props:
        if p.key == "sensor_layout":
            p.value = SensorLayout.from_dict({"n_beams": 12, "fov_deg": 360}).to_json()
        if p.key == "input_columns":
            p.value = "[]"
    onnx.save(m, str(tmp_path / "bad.onnx"))
    with pytest.raises(UnsupportedModelError, match=r"n_prev=0 means 13 inputs \(13 sensors of the sensor_layout: "
                                                     r"12 beams, phi.*has 11 features"):
        load_model(tmp_path / "bad.onnx")
    for p in m.metadata_props:
        if p.key == "sensor_layout":
            p.value = '{"n_beams": 3, "beam_angles_deg": [10, 0, 20]}'
    onnx.save(m, str(tmp_path / "bad2.onnx"))
    with pytest.raises(UnsupportedModelError, match="strictly ascending"):
        load_model(tmp_path / "bad2.onnx")
