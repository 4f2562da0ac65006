"""QDQ ONNX in and out (export/qdq_in.py, export/qdq_out.py, host_sim/qdq_check.py).

In: a small MLP is quantized by onnxruntime's own quantizer inside the test (quantize_static, QDQ
format; per tensor and per channel; int8 weights; int8 and uint8 activations), exported, and the C
checked bit for bit against the emulator and against onnxruntime on the same QDQ model.
Out: an int8 export writes policy_qdq.onnx into its set (in the manifest), onnxruntime runs it,
and its integers agree with the C's within the documented differences.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

sys.path.insert(0, str(Path(__file__).resolve().parent))
from export_models import helper_mlp, memory_mlp, random_inputs, write_calib_csv  # noqa: E402

from export.build import REPO, export, verify_set  # noqa: E402
from export.onnx_reader import UnsupportedModelError  # noqa: E402
from export.qdq_in import is_qdq, load_qdq, quantize_qdq  # noqa: E402
from export.qdq_out import QDQ_FILE  # noqa: E402
from host_sim import qdq_check  # noqa: E402

N_CHECK = 6000


class _Rows(CalibrationDataReader):
    def __init__(self, X: np.ndarray, name: str = "x") -> None:
        self.it = iter([{name: X[i:i + 1]} for i in range(len(X))])

    def get_next(self):
        return next(self.it, None)


def qdq_quantize(src: str, out, per_channel: bool, act: QuantType, weight: QuantType = QuantType.QInt8) -> str:
    """onnxruntime's static quantizer on 300 calibration rows -> a QDQ model at out."""
    quantize_static(src, str(out), _Rows(random_inputs(300, 3)), quant_format=QuantFormat.QDQ,
                    per_channel=per_channel, activation_type=act, weight_type=weight)
    return str(out)


@pytest.fixture(scope="module")
def float_model(tmp_path_factory):
    d = tmp_path_factory.mktemp("qdq")
    return helper_mlp(d / "f.onnx", opset=13, sizes=(18, 20, 12, 3)), d


VARIANTS = [(False, QuantType.QInt8), (True, QuantType.QInt8), (False, QuantType.QUInt8), (True, QuantType.QUInt8)]


@pytest.fixture(scope="module", params=VARIANTS, ids=lambda v: f"{'per_channel' if v[0] else 'per_tensor'}-{v[1].name}")
def qdq_set(request, float_model):
    src, d = float_model
    pc, at = request.param
    tag = f"{int(pc)}{at.name}"
    q = qdq_quantize(src, d / f"q{tag}.onnx", pc, at)
    out = d / f"fw{tag}"
    qm = export(q, "int8", out_dir=out, eval_tool=False)
    return {"model": q, "out": out, "qm": qm, "per_channel": pc, "act": at}


def test_quantize_static_makes_a_qdq_graph_the_reader_takes(qdq_set):
    m = onnx.load(qdq_set["model"])
    ops = {n.op_type for n in m.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear", "Gemm"} <= ops and is_qdq(qdq_set["model"])
    P = load_qdq(qdq_set["model"])
    qzp = {n.input[2] for n in m.graph.node if n.op_type == "QuantizeLinear"}  # the activations' grids
    zps = [i for i in m.graph.initializer if i.name in qzp]
    want = "uint8" if qdq_set["act"] == QuantType.QUInt8 else "int8"
    assert {str(numpy_helper.to_array(z).dtype) for z in zps} == {want}
    assert sum(1 for it in P["items"] if it[0] == "op" and it[1] == "dense") == 3


def test_the_models_own_integers_and_grids_are_in_the_header(qdq_set):
    """Weights: the int8 initializers themselves; zero points: the model's (uint8 shifted by -128);
    per-channel weight scales kept per output channel."""
    m = onnx.load(qdq_set["model"])
    init = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    dense = [L for L in qdq_set["qm"]["layers"] if any(s.startswith("gemm") for s in L["source"])]
    assert len(dense) == 3
    for k, L in enumerate(dense):
        assert np.array_equal(np.asarray(L["w"]), init[f"W{k}_quantized"].astype(np.int64))
        sc = init[f"W{k}_scale"].astype(np.float64).ravel()
        assert len(sc) == (L["n_out"] if qdq_set["per_channel"] else 1)
        np.testing.assert_allclose(L["s_w"], 2.0 * np.broadcast_to(sc, (L["n_out"],)), rtol=1e-12)  # Gemm alpha=2
    for L in qdq_set["qm"]["layers"][:-1]:
        g = L["grid"]
        zp = int(init[f"{g['tensor']}_zero_point"])
        assert L["z_out"] == zp - (128 if qdq_set["act"] == QuantType.QUInt8 else 0)
        assert L["s_out"] == pytest.approx(float(init[f"{g['tensor']}_scale"]), rel=1e-7)


def test_qdq_in_c_vs_emulator_and_onnxruntime(qdq_set, capsys):
    """C == emulator bit for bit; C vs onnxruntime on the same QDQ model: decisions agree on >= 99.5 %,
    outputs within a few steps of the last grid, the first grid (the input quantization) within 1 step."""
    res = qdq_check.compare(qdq_set["out"], qdq_set["model"], n=N_CHECK, data=None)
    assert res["mode"] == "in" and res["c_equals_emulator"]
    for lv, r in res["levels"].items():
        assert r["decision_agreement"] >= 0.995, (lv, r)
        assert r["max_lsb"] <= 8, (lv, r)
        assert r["layers"]["0"]["max"] <= 1 and r["layers"]["0"]["differ"] < 0.01, (lv, r)
        assert len(r["layers"]) == len(qdq_set["qm"]["layers"]) - 1
        # each layer alone on onnxruntime's own input integers: one requantization, at most 1 step apart
        assert all(v["max"] <= 1 for k, v in r["isolated"].items() if k != "out_max_lsb"), (lv, r["isolated"])
    print(qdq_check.report(res))


def test_fused_activation_drops_the_grid_between_gemm_and_leakyrelu(float_model):
    src, d = float_model
    q = qdq_quantize(src, d / "qf.onnx", True, QuantType.QInt8)
    sep, fus = quantize_qdq(q, act="separate"), quantize_qdq(q, act="fused")
    assert len(fus["layers"]) == len(sep["layers"]) - 1 and fus["qdq"]["notes"]
    assert [L["act"] for L in sep["layers"]].count("leaky") == 1 and [L["act"] for L in fus["layers"]].count("leaky") == 1
    out = d / "fwf"
    export(q, "int8", out_dir=out, eval_tool=False, qdq_act="fused")
    res = qdq_check.compare(out, q, n=N_CHECK, data=None, levels=("all",))
    assert res["c_equals_emulator"] and res["levels"]["all"]["decision_agreement"] >= 0.98


def test_qdq_refusals_name_the_value(float_model, tmp_path):
    src, d = float_model
    q = qdq_quantize(src, tmp_path / "q.onnx", False, QuantType.QInt8)
    with pytest.raises(ValueError, match="--dtype int8, not 'int16'"):
        export(q, "int16", out_dir=tmp_path / "fw", compile_c_too=False)
    assert not (tmp_path / "fw").exists()
    qa = qdq_quantize(src, tmp_path / "qa.onnx", False, QuantType.QUInt8, weight=QuantType.QUInt8)
    with pytest.raises(UnsupportedModelError, match=r"W0_DequantizeLinear_Output|W0.*uint8"):
        quantize_qdq(qa)


def test_make_export_of_a_qdq_model_cli(float_model, tmp_path):
    """The command make export runs (python -m export --model q.onnx ... --calib ...): the QDQ model
    needs no calibration (the CSV is not read), and the set holds policy_qdq.onnx in its manifest."""
    src, d = float_model
    q = qdq_quantize(src, tmp_path / "q.onnx", True, QuantType.QUInt8)
    out = tmp_path / "fw"
    r = subprocess.run([sys.executable, "-m", "export", "--model", q, "--dtype", "int8", "--calib",
                        str(tmp_path / "none.csv"), "--out-dir", str(out)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    man = verify_set(out)
    top = {n for n in man if "/" not in n} - {"CMakeLists.txt", "library.json", "library.properties"}  # - drop-in
    assert top == {"policy_weights.h", "policy_model.json", QDQ_FILE, "libpolicy.so", "policy_eval"}, sorted(man)
    assert "calibration: qdq" in (out / "policy_weights.h").read_text()
    assert qdq_check.main(["--fw-dir", str(out), "--model", q, "--n", "3000", "--data", ""]) == 0


@pytest.fixture(scope="module")
def float_set(tmp_path_factory):
    d = tmp_path_factory.mktemp("qdq_out")
    src = helper_mlp(d / "f.onnx", opset=13, variant="prelu", sizes=(18, 24, 16, 3))
    calib = write_calib_csv(d / "calib.csv", n=800)
    out = d / "fw"
    qm = export(src, "int8", calib=calib, out_dir=out, eval_tool=False)
    return {"out": out, "qm": qm, "calib": calib, "src": src}


def test_policy_qdq_onnx_is_in_the_set_and_holds_the_firmware_integers(float_set):
    out, qm = float_set["out"], float_set["qm"]
    assert QDQ_FILE in verify_set(out)
    m = onnx.load(str(out / QDQ_FILE))
    onnx.checker.check_model(m)
    init = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    meta = {p.key: p.value for p in m.metadata_props}
    assert meta["source_onnx_sha256"] == qm["onnx_sha256"]
    z_x = np.zeros(qm["n_in"], np.int64)
    for k, L in enumerate(qm["layers"]):
        assert init[f"w{k}_q"].dtype == np.int8 and np.array_equal(init[f"w{k}_q"], np.asarray(L["w"]))
        # the bias of the QDQ graph is the firmware's with the input zero point unfolded
        assert np.array_equal(init[f"b{k}_q"].astype(np.int64) - np.asarray(L["w"]) @ z_x, np.asarray(L["bias"]))
        if k < len(qm["layers"]) - 1:
            assert int(init[f"q{k}_zp"]) == L["z_out"]
            z_x = np.full(L["n_out"], L["z_out"], np.int64)
    assert "PRelu" in {n.op_type for n in m.graph.node}  # per-channel slopes stay per channel


def test_policy_qdq_onnx_vs_c(float_set):
    """onnxruntime on policy_qdq.onnx vs the C: >= 99.5 % decisions; layer 0's int8 outputs within 1 step
    (one requantization of the same int32 accumulator); C == emulator bit for bit."""
    res = qdq_check.compare(float_set["out"], None, n=N_CHECK, data=None)
    assert res["mode"] == "out" and res["c_equals_emulator"]
    for lv, r in res["levels"].items():
        assert r["decision_agreement"] >= 0.995, (lv, r)
        assert r["layers"]["0"]["max"] <= 1 and r["layers"]["0"]["differ"] < 0.005, (lv, r)
        iso = r["isolated"]  # each layer on onnxruntime's own inputs: <= 1 step; the float32 last Gemm ~exact
        assert all(v["max"] <= 1 for k, v in iso.items() if k != "out_max_lsb") and iso["out_max_lsb"] < 0.5, iso
    print(qdq_check.report(res))


def test_policy_qdq_onnx_of_a_memory_model(tmp_path):
    src, _ = memory_mlp(tmp_path / "mem.onnx", 2)
    out = tmp_path / "fw"
    export(src, "int8", calib=write_calib_csv(tmp_path / "c.csv", n=500), out_dir=out, eval_tool=False)
    m = onnx.load(str(out / QDQ_FILE))
    meta = {p.key: p.value for p in m.metadata_props}
    assert meta["n_prev"] == "2" and json.loads(meta["input_columns"])[-1] == "prev2_right"
    res = qdq_check.compare(out, None, n=3000, data=None, levels=("all",))
    assert res["c_equals_emulator"] and res["levels"]["all"]["decision_agreement"] >= 0.99


def test_only_int8_sets_get_a_qdq_file(float_set, tmp_path):
    out = tmp_path / "fw16"
    export(float_set["src"], "int16", calib=float_set["calib"], out_dir=out, compile_c_too=False)
    assert QDQ_FILE not in verify_set(out)
