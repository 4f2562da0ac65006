"""The generator end to end: ONNX -> header/json/libpolicy.so; C vs emulator bit-exact; float vs ORT;
reproducibility; other producers; errors that name the node and write nothing."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export_models as em  # noqa: E402

from export import emulator as emu  # noqa: E402
from export.build import export  # noqa: E402
from host_sim import parity  # noqa: E402
from host_sim.binding import Policy  # noqa: E402
from export.onnx_reader import UnsupportedModelError, load_model  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    paper = em.torch_trained_mlp(d / "paper.onnx", n=3000, epochs=15)
    calib = d / "calib.csv"
    X = em.random_inputs(1500, 3)
    y = em.expert_rule(X)
    hdr = ",".join([f"d{i}" for i in range(1, 18)] + ["phi", "label"])
    calib.write_text(hdr + "\n" + "\n".join(",".join(f"{v:.3f}" for v in x) + f",{l}" for x, l in zip(X, y)) + "\n")
    return {"dir": d, "paper": paper, "calib": str(calib)}


def bitexact(pol, raw, Xf, n_sample):
    """host_sim.parity tiers 1 and S on these vectors -> (tier 1 rows by check, the stochastic tier)."""
    t1 = parity.tier1(pol, {"raw": raw}, {"float": Xf})
    return {x["check"]: x for x in t1["rows"]}, parity.tier_stochastic(pol, raw[:n_sample], 3)


def agreement(pol, model, X):
    """Tier 2's decision agreement of the C (float entry) with onnxruntime on X."""
    return parity.decision_figures(pol, parity.FloatModel(model, pol.qm, prefer_torch=False), X)["agreement"]


def float_ok(pol, model, X):
    """Tier 4: float32 C vs onnxruntime within its tolerances."""
    return parity.tier4(pol, parity.OrtModel(model, pol.qm), X)


def _build(work, dtype, rounding="double", model=None, name=None):
    out = work["dir"] / (name or f"fw_{dtype}_{rounding}")
    if not (out / "libpolicy.so").exists():
        export(model or work["paper"], dtype, rounding, work["calib"], out, eval_tool=False)
    return out


@pytest.mark.parametrize("dtype,rounding", [("int8", "double"), ("int8", "single"), ("int16", "double"),
                                            ("int16", "single")])
def test_c_equals_emulator_bit_exact(work, dtype, rounding):
    lib = Policy(_build(work, dtype, rounding))
    data_X = em.random_inputs(500, 8)
    raw = parity.make_raw_vectors(6000, data_X, seed=3)
    Xf = np.concatenate([parity.edge_f32(), parity.random_f32(2000, np.random.default_rng(4))])
    rows, smp = bitexact(lib, raw, Xf, n_sample=500)
    assert len(rows) == 3 and rows["raw entry, raw"]["n"] == len(raw)
    for k, v in rows.items():
        assert v["mismatches"] == 0, f"{dtype}/{rounding} {k}"
    assert smp["mismatches"] == 0 and smp["ok"], smp.get("first_mismatch")
    assert smp["max_q16_prob_err_vs_softmax"] < 2e-4  # the documented bound


def test_emulator_dump_has_every_layer(work):
    lib = Policy(_build(work, "int8"))
    act, acc, stages = emu.forward(lib.qm, parity.edge_raw()[:5], dump=True)
    names = [n for n, _ in stages]
    assert names[:2] == ["raw", "q_in"] and names[-1] == f"acc_{len(lib.qm['layers']) - 1}"
    for n, v in stages:
        if n.startswith("q_") and n != "q_in":
            assert v.min() >= -128 and v.max() <= 127


def test_float32_vs_onnxruntime(work):
    lib = Policy(_build(work, "float32"))
    X = np.concatenate([em.random_inputs(3000, 5), parity.random_f32(2000, np.random.default_rng(6))])
    r = float_ok(lib, work["paper"], X)
    assert r["ok"] and r["n"] == 5000, r


def test_int8_agreement_with_float_model(work):
    lib = Policy(_build(work, "int8"))
    a = agreement(lib, work["paper"], em.random_inputs(4000, 12))
    assert a >= 0.98, a  # the 99% figure is measured on the real model by host_sim.parity (tier 2)


def test_header_byte_reproducible_and_banner(work, tmp_path):
    a = _build(work, "int8")
    export(work["paper"], "int8", "double", work["calib"], tmp_path / "again", eval_tool=False)
    h1, h2 = (a / "policy_weights.h").read_bytes(), (tmp_path / "again/policy_weights.h").read_bytes()
    assert h1 == h2
    assert (a / "policy_model.json").read_bytes() == (tmp_path / "again/policy_model.json").read_bytes()
    text = h1.decode()
    sha = load_model(work["paper"]).sha256
    assert "GENERATED" in text and "DO NOT EDIT" in text and sha in text
    for k in ("POLICY_CONTRACT_VERSION 2", "POLICY_N_INPUTS 18", "POLICY_N_OUTPUTS 3", "POLICY_WEIGHT_BYTES",
              "POLICY_SCRATCH_BYTES", 'POLICY_ROUNDING_NAME "double"', 'POLICY_DTYPE_NAME "int8"'):
        assert k in text
    qm = json.loads((a / "policy_model.json").read_text())
    assert qm["layers"][0]["n_in"] == 18 and all(abs(w) <= 127 for row in qm["layers"][1]["w"] for w in row)


def test_contract_version_mismatch_is_a_compile_error(work, tmp_path):
    hdr = (_build(work, "int8") / "policy_weights.h").read_text()
    (tmp_path / "policy_weights.h").write_text(hdr.replace("POLICY_CONTRACT_VERSION 2", "POLICY_CONTRACT_VERSION 99"))
    r = subprocess.run(["cc", "-std=c99", "-c", "-o", str(tmp_path / "p.o"), "-I", str(tmp_path),
                        "-I", str(REPO / "firmware_c"), str(REPO / "firmware_c/policy.c")], capture_output=True, text=True)
    assert r.returncode != 0 and "contract version" in r.stderr


@pytest.mark.parametrize("variant,opset", [("gemm", 9), ("gemm_t", 11), ("matmul", 13), ("prelu", 9),
                                           ("transA", 11), ("sub", 17), ("gemm", 7), ("gemm", 6)])
def test_onnx_helper_models(work, variant, opset):
    path = em.helper_mlp(work["dir"] / f"h_{variant}_{opset}.onnx", opset=opset, variant=variant)
    ref_path = path
    if opset < 7:  # onnxruntime implements opset 7+: the reference is the same model (same weights) at opset 9
        ref_path = em.helper_mlp(work["dir"] / f"h_{variant}_{opset}_as9.onnx", opset=9, variant=variant)
    for dtype in ("int8", "float32"):
        lib = Policy(_build(work, dtype, model=path, name=f"h_{variant}_{opset}_{dtype}"))
        X = em.random_inputs(2000, 7)
        if dtype == "float32":
            assert float_ok(lib, ref_path, X)["ok"]
        else:
            assert agreement(lib, ref_path, X) >= 0.97
            raw = parity.make_raw_vectors(2000, None, seed=1)
            assert bitexact(lib, raw, X[:500], n_sample=100)[0]["raw entry, raw"]["mismatches"] == 0


def test_fixed_batch_and_logsoftmax_head(work):
    path = em.helper_mlp(work["dir"] / "fixed.onnx", opset=13, variant="matmul", batch=1, head="LogSoftmax")
    lib = Policy(_build(work, "float32", model=path, name="fixed_f32"))
    assert lib.qm["head"] == "logsoftmax"
    run = parity.OrtModel(path, lib.qm).run
    X = em.random_inputs(200, 3)
    probs = np.concatenate([run(X[i:i + 1])[0] for i in range(len(X))])  # batch 1: one row per run
    a, out = lib.forward_f32(X)
    assert np.abs(parity.softmax(out) - probs).max() <= 1e-5 and np.array_equal(a, probs.argmax(axis=1))


def test_sklearn_mlp(work):
    path = em.sklearn_mlp(work["dir"] / "skl.onnx")
    for dtype in ("int8", "float32"):
        lib = Policy(_build(work, dtype, model=path, name=f"skl_{dtype}"))
        X = em.random_inputs(3000, 9)
        if dtype == "float32":
            assert float_ok(lib, path, X)["ok"]
        else:
            assert agreement(lib, path, X) >= 0.98


# --- errors: name the node, the op and the supported set; nothing written ---------------------

def _graph(nodes, inits, inputs=None, opset=13):
    inputs = inputs or [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, 18])]
    g = helper.make_graph(nodes, "bad", inputs, [helper.make_tensor_value_info("y", TensorProto.FLOAT, [None, 3])],
                          inits)
    return helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)])


def _w(name, shape, seed=0):
    return numpy_helper.from_array(np.random.default_rng(seed).standard_normal(shape).astype(np.float32), name)


def _expect_error(tmp_path, model, *needles):
    p = tmp_path / "bad.onnx"
    onnx.save(model, str(p))
    out = tmp_path / "out"
    with pytest.raises(UnsupportedModelError) as ei:
        export(p, "int8", "double", None, out, calib_X=np.zeros((4, 18)))
    for n in needles:
        assert n in str(ei.value), str(ei.value)
    assert "Supported" in str(ei.value) or "supported" in str(ei.value)
    assert not out.exists() or not any(out.iterdir())
    # the CLI says so too and exits 1
    r = subprocess.run([sys.executable, "-m", "export", "--model", str(p), "--out-dir", str(out), "--calib",
                        str(p)], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 1 and "nothing was written" in r.stderr


def test_unsupported_op_names_node(tmp_path):
    m = _graph([helper.make_node("Gemm", ["x", "W", "b"], ["h"], name="fc1", transB=1),
                helper.make_node("Sigmoid", ["h"], ["s"], name="squash"),
                helper.make_node("Gemm", ["s", "W2"], ["y"], name="fc2", transB=1)],
               [_w("W", (8, 18)), _w("b", (8,)), _w("W2", (3, 8))])
    _expect_error(tmp_path, m, "squash", "Sigmoid", "Gemm", "LeakyRelu")


def test_non_chain_names_node(tmp_path):
    m = _graph([helper.make_node("Gemm", ["x", "W", "b"], ["h"], name="fc1", transB=1),
                helper.make_node("Relu", ["h"], ["r"], name="relu1"),
                helper.make_node("Add", ["h", "r"], ["s"], name="skip"),
                helper.make_node("Gemm", ["s", "W2"], ["y"], name="fc2", transB=1)],
               [_w("W", (8, 18)), _w("b", (8,)), _w("W2", (3, 8))])
    _expect_error(tmp_path, m, "not a chain")


def test_non_constant_weight_names_node(tmp_path):
    inputs = [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, 18]),
              helper.make_tensor_value_info("W", TensorProto.FLOAT, [18, 3])]
    m = _graph([helper.make_node("MatMul", ["x", "W"], ["y"], name="mm")], [], inputs=inputs)
    with pytest.raises(UnsupportedModelError, match="non-constant graph inputs"):
        p = tmp_path / "nc.onnx"
        onnx.save(m, str(p))
        load_model(p)
    # a weight produced by a non-constant op on the data path
    m = _graph([helper.make_node("Relu", ["x"], ["r"], name="r0"),
                helper.make_node("MatMul", ["x", "r"], ["y"], name="mm_dyn")], [])
    _expect_error(tmp_path, m, "mm_dyn")


def test_last_layer_activation_rejected(tmp_path):
    m = _graph([helper.make_node("Gemm", ["x", "W"], ["h"], name="fc1", transB=1),
                helper.make_node("Relu", ["h"], ["y"], name="relu_out")], [_w("W", (3, 18))])
    p = tmp_path / "m.onnx"
    onnx.save(m, str(p))
    with pytest.raises(UnsupportedModelError, match="linear last layer"):
        load_model(p)


def test_cli_export_then_parity(work, tmp_path):
    """The commands of the README: python -m export ..., then python -m host_sim.parity --fw-dir ... (exit 0)."""
    out = tmp_path / "cli"
    r = subprocess.run([sys.executable, "-m", "export", "--model", work["paper"], "--dtype", "int16",
                        "--rounding", "single", "--calib", work["calib"], "--out-dir", str(out)],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert {p.name for p in out.iterdir()} == {"policy_weights.h", "policy_model.json", "libpolicy.so", "policy_eval",
                                               "policy_manifest.sha256",  # + the drop-in library (export/dropin.py)
                                               "CMakeLists.txt", "library.json", "library.properties", "src", "examples"}
    r = subprocess.run([sys.executable, "-m", "host_sim.parity", "--fw-dir", str(out), "--model", work["paper"],
                        "--dtype", "int16", "--data", work["calib"], "--n", "3000", "--episodes", "0",
                        "--build", str(tmp_path / "b"), "--json", str(tmp_path / "p.json")],
                       capture_output=True, text=True, cwd=REPO)
    T = json.loads((tmp_path / "p.json").read_text())["dtypes"]["int16"]["tiers"]
    t1 = T["1"]
    # the bit-exact tiers and float32 vs onnxruntime pass (tier 2's int16 target is a figure of the real model)
    assert r.returncode in (0, 1) and T["S"]["ok"] and T["4"]["ok"], r.stdout + r.stderr
    assert t1["ok"] and t1["mismatches"] == 0 and t1["n"] >= 3000, r.stdout + r.stderr
    assert (r.returncode == 0) == all(v["ok"] for v in T.values())
    assert "0 mismatches" in r.stdout and "PARITY_JSON" in r.stdout


def test_unprovable_accumulator_bound_fails_generation(tmp_path):
    """A bias that cannot be held in the int32 accumulator at the chosen scales: generation fails."""
    from export.quantize import QuantizationError

    rng = np.random.default_rng(0)
    W1 = (rng.standard_normal((8, 18)) * 1e-3).astype(np.float32)
    b1 = np.full(8, 1e6, np.float32)  # 1e6 / (s_x * s_w) is far outside int32
    m = _graph([helper.make_node("Gemm", ["x", "W1", "b1"], ["h"], name="fc1", transB=1),
                helper.make_node("Relu", ["h"], ["r"], name="relu1"),
                helper.make_node("Gemm", ["r", "W2"], ["y"], name="fc2", transB=1)],
               [numpy_helper.from_array(W1, "W1"), numpy_helper.from_array(b1, "b1"), _w("W2", (3, 8))])
    p = tmp_path / "big.onnx"
    onnx.save(m, str(p))
    out = tmp_path / "out"
    with pytest.raises(QuantizationError, match="layer 0"):
        export(p, "int8", "double", None, out, calib_X=em.random_inputs(50, 1))
    assert not out.exists() or not any(out.iterdir())
