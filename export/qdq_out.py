"""An int8 quantized model dict -> policy_qdq.onnx: the same integers as a standard QDQ graph.

The graph (opset 21; onnxruntime loads and runs it) takes the float entry's inputs (d1..d17 px,
phi degrees[, one-hots]) and computes, in QDQ form, what the firmware computes:

    x --Mul(1 px, 100 cdeg/deg, 1)--Max(raw_lo)--Min(raw_hi)--Round--Mul(2^k)--> raw * 2^k
      --QuantizeLinear(int16, scale 1)--DequantizeLinear-->               the int16 layer-0 input
    per layer k: Gemm(DQ(q_in), DQ(w int8, per-channel scale s_w[o], axis 0),
                      DQ(bias int32, scale s_x s_w[o]))  (transB=1)
                 [LeakyRelu(alpha) | Relu | PRelu(alpha[o])]              fused: no grid in between
                 --QuantizeLinear(s_y, z_y, int8) as tensor "q<k>"--DequantizeLinear-->
    last layer:  Gemm(..., per-tensor weight scale) -> "logits" = acc * out_scale (float)
                 Softmax / LogSoftmax -> "probs" (the head of the source model)

The stored integers are the firmware's (weights, bias with the zero points unfolded:
b_q = bias + w @ z_x). Where onnxruntime's integers can differ from the C's is documented in
export/README.md ("policy_qdq.onnx") and measured by `python -m host_sim.qdq_check`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from export.contract import input_columns
from export.emulator import spec_of

QDQ_FILE = "policy_qdq.onnx"
QDQ_OPSET = 21  # int16 QuantizeLinear / DequantizeLinear


def _init(inits: list, name: str, arr) -> str:
    inits.append(numpy_helper.from_array(np.asarray(arr), name))
    return name


def qdq_model(qm: dict) -> onnx.ModelProto:
    """The QDQ ModelProto of an int8 quantized model dict (export.quantize / export.qdq_in)."""
    if qm["dtype"] != "int8":
        raise ValueError(f"policy_qdq.onnx is written for the int8 build, not {qm['dtype']!r}")
    n_in = int(qm["n_in"])
    inp = qm["input"]
    n_prev = int(qm.get("n_prev", 0))
    # float-entry units -> raw units: phi degrees -> centidegrees, generic x -> x * 2^p; ranges px,
    # goal_dist px and one-hots as they are (export.emulator.InputSpec.raw_unit)
    to_raw = (1.0 / spec_of(qm).raw_unit(n_in)).astype(np.float32)
    ks = np.asarray(inp["e"], np.int64) - 1  # q = raw * 2^k (codegen.input_shifts checks the form)
    nodes, inits = [], []
    x = qm.get("onnx_input") or "x"
    off = spec_of(qm).raw_offset(n_in).astype(np.float32)
    if np.any(off != 0):  # generic: raw units are relative to the centre c: (x - c) * 2^p
        nodes.append(helper.make_node("Sub", [x, _init(inits, "in_center", off)], ["x_c"], name="center"))
    nodes += [
        helper.make_node("Mul", ["x_c" if np.any(off != 0) else x, _init(inits, "to_raw", to_raw)], ["raw_f"],
                         name="to_raw_units"),
        helper.make_node("Max", ["raw_f", _init(inits, "raw_lo", np.asarray(inp["raw_lo"], np.float32))], ["raw_lo_c"],
                         name="clamp_lo"),
        helper.make_node("Min", ["raw_lo_c", _init(inits, "raw_hi", np.asarray(inp["raw_hi"], np.float32))],
                         ["raw_c"], name="clamp_hi"),
        helper.make_node("Round", ["raw_c"], ["raw_r"], name="round_raw"),
        helper.make_node("Mul", ["raw_r", _init(inits, "in_pow2", (2.0 ** ks).astype(np.float32))], ["x_in"],
                         name="input_shift"),
        helper.make_node("QuantizeLinear", ["x_in", _init(inits, "one", np.float32(1.0)),
                                            _init(inits, "zp16", np.int16(0))], ["q_in"], name="quantize_input"),
        helper.make_node("DequantizeLinear", ["q_in", "one", "zp16"], ["h_in"], name="dequantize_input"),
    ]
    cur = "h_in"
    layers = qm["layers"]
    z_x = np.zeros(n_in, np.int64)
    for k, L in enumerate(layers):
        W = np.asarray(L["w"], np.int64)
        s_w = np.asarray(L["s_w"], np.float64)
        b_q = np.asarray(L["bias"], np.int64) + W @ z_x  # the zero point unfolded: DQ(x) subtracts it
        wt = np.int16 if L.get("w_bits", 8) == 16 else np.int8
        last = k == len(layers) - 1
        w_s = s_w.astype(np.float32) if not last else np.float32(s_w[0])
        nodes.append(helper.make_node(
            "DequantizeLinear", [_init(inits, f"w{k}_q", W.astype(wt)), _init(inits, f"w{k}_scale", w_s),
                                 _init(inits, f"w{k}_zp", np.zeros(W.shape[0], wt) if not last else wt(0))],
            [f"w{k}"], name=f"dequantize_w{k}", **({} if last else {"axis": 0})))
        b_s = (float(L["s_x"]) * s_w).astype(np.float32)
        nodes.append(helper.make_node(
            "DequantizeLinear", [_init(inits, f"b{k}_q", b_q.astype(np.int32)), _init(inits, f"b{k}_scale", b_s),
                                 _init(inits, f"b{k}_zp", np.zeros(W.shape[0], np.int32))],
            [f"b{k}"], name=f"dequantize_b{k}", axis=0))
        out = "logits" if last else f"acc{k}"
        nodes.append(helper.make_node("Gemm", [cur, f"w{k}", f"b{k}"], [out], name=f"fc{k}", transB=1))
        if last:
            break
        alpha = np.asarray(L["alpha"], np.float64)
        y = out
        if L["act"] != "linear" and not np.all(alpha == 1.0):
            y = f"y{k}"
            if np.all(alpha == 0):
                nodes.append(helper.make_node("Relu", [out], [y], name=f"relu{k}"))
            elif np.all(alpha == alpha[0]):
                nodes.append(helper.make_node("LeakyRelu", [out], [y], name=f"leaky{k}", alpha=float(alpha[0])))
            else:
                nodes.append(helper.make_node("PRelu", [out, _init(inits, f"slope{k}", alpha.astype(np.float32))],
                                              [y], name=f"prelu{k}"))
        s_y, zy = np.float32(L["s_out"]), np.int8(L["z_out"])
        nodes.append(helper.make_node("QuantizeLinear", [y, _init(inits, f"q{k}_scale", s_y),
                                                         _init(inits, f"q{k}_zp", zy)], [f"q{k}"], name=f"quantize{k}"))
        nodes.append(helper.make_node("DequantizeLinear", [f"q{k}", f"q{k}_scale", f"q{k}_zp"], [f"h{k}"],
                                      name=f"dequantize{k}"))
        cur = f"h{k}"
        z_x = np.full(W.shape[0], int(L["z_out"]), np.int64)
    n_out = int(qm["n_out"])
    outs = [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["batch", n_out])]
    if qm["head"] in ("softmax", "logsoftmax"):
        op = "Softmax" if qm["head"] == "softmax" else "LogSoftmax"
        nodes.append(helper.make_node(op, ["logits"], ["probs"], name="head", axis=1))
        outs.insert(0, helper.make_tensor_value_info("probs", TensorProto.FLOAT, ["batch", n_out]))
    g = helper.make_graph(nodes, "navpolicy_qdq", [helper.make_tensor_value_info(x, TensorProto.FLOAT,
                                                                                  ["batch", n_in])], outs, inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", QDQ_OPSET)], producer_name="navpolicy export",
                          producer_version=str(qm["contract_version"]))
    m.ir_version = 10
    meta = {"source_onnx_sha256": qm["onnx_sha256"], "contract_version": str(qm["contract_version"]),
            "rounding": qm["rounding"], "out_scale": repr(float(qm["out_scale"]))}
    sp = spec_of(qm)
    if sp.layout is not None:  # nav: its columns (and layout); a generic model's QDQ graph carries no nav metadata
        meta["input_columns"] = json.dumps(input_columns(n_prev, sp.layout))
        if not sp.layout.is_paper:
            meta["sensor_layout"] = sp.layout.to_json()
    if n_prev:
        meta["n_prev"] = str(n_prev)
    for key, v in meta.items():
        m.metadata_props.append(onnx.StringStringEntryProto(key=key, value=v))
    onnx.checker.check_model(m)
    return m


def write_qdq(qm: dict, set_dir: str | Path) -> list[str]:
    """The export hook: write set_dir/policy_qdq.onnx for an int8 build; returns the names written."""
    if qm["dtype"] != "int8":
        return []
    p = Path(set_dir) / QDQ_FILE
    p.write_bytes(qdq_model(qm).SerializeToString(deterministic=True))
    return [QDQ_FILE]
