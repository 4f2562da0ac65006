"""Read an MLP quantized in QDQ format (onnxruntime.quantization.quantize_static) into a quantized
model dict (the policy_model.json content) that keeps the model's own integers and grids.

A QDQ graph carries the quantization as QuantizeLinear -> DequantizeLinear pairs on the float data
path: every quantized tensor T has a grid (scale s, zero point z, int8 or uint8), and each weight
and bias is DequantizeLinear(integer constant, scale, zero point). The reader walks the data path
from the input and cuts it at every Q/DQ pair into stages; each stage is the float op(s) between
two grids and becomes one layer of the integer contract (export/README.md, "QDQ models"):

    stage (float ops between grid a and grid b)   layer
    the input x (raw units) -> Q(x)                diagonal layer: raw int16 -> grid of x
    Mul/Div/Add/Sub by a constant                  diagonal layer, weights +-127, grid a -> grid b
    Gemm / MatMul (+Add) [+ LeakyRelu/Relu/PRelu]  the model's own int8 weights and int32 bias,
                                                   activation fused (one rounding, as in the graph)
    LeakyRelu / Relu / PRelu alone                 diagonal layer, weights 127, the activation as
                                                   m_pos / m_neg (act="separate", the default), or
                                                   merged into the layer before (act="fused")
    the last grid -> (Softmax / LogSoftmax)        a last diagonal layer with weights 1: the
                                                   outputs are q - z on the last grid, the argmax
                                                   decides as the graph's quantized logits do

uint8 grids map exactly onto int8 (q - 128, z - 128: every q - z is unchanged). Every rescale is
our contract's mbqm with a 15-bit multiplier of the exact scale ratio, rounding half away from
zero where onnxruntime rounds half to even with a float32 scale: export/README.md says where
the integers can differ and by how much.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper

from export.contract import N_ACTIONS, N_RANGES, N_SENSORS
from export.emulator import INT32_MAX, PHI_RAW_MAX, quantize_multiplier, round_half_away
from export.onnx_reader import UnsupportedModelError, _nav_metadata
from export.quantize import CONTRACT_VERSION, MULT_BITS, RAW_UNIT, QuantizationError, _check_mbqm, _softmax_params

QDQ_OPS = ("QuantizeLinear", "DequantizeLinear")
ACT_MODES = ("separate", "fused")
_ACTS = ("Relu", "LeakyRelu", "PRelu")
_AFFINE = ("Mul", "Div", "Add", "Sub")
_NOOP = ("Identity", "Flatten", "Reshape", "Squeeze", "Unsqueeze")


def is_qdq(path: str | Path) -> bool:
    """True if the ONNX file has QuantizeLinear / DequantizeLinear nodes (a QDQ-quantized model)."""
    try:
        m = onnx.load(str(path), load_external_data=False)
    except Exception:  # noqa: BLE001 - the float reader reports unreadable files
        return False
    return any(n.op_type in QDQ_OPS for n in m.graph.node)


def _attrs(node) -> dict:
    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _label(node, idx) -> str:
    return f"node #{idx} {node.name or '(unnamed)'!r} (op {node.op_type})"


class _Grid:
    """One quantized tensor's grid: real = s * (q - z), q in int8 (uint8 shifted by -128)."""

    def __init__(self, s: float, z: int, dtype: str, name: str) -> None:
        self.s, self.z, self.dtype, self.name = float(s), int(z), dtype, name

    def as_dict(self) -> dict:
        return {"tensor": self.name, "scale": self.s, "zero_point": self.z, "onnx_type": self.dtype}


def _qparams(consts, node, idx, k_scale=1, k_zp=2):
    """(scale array, zero-point int array, onnx dtype name, axis) of a Q/DQ node's constant inputs."""
    if node.input[k_scale] not in consts:
        raise UnsupportedModelError(f"{_label(node, idx)}: its scale {node.input[k_scale]!r} is not a constant")
    s = np.asarray(consts[node.input[k_scale]], dtype=np.float64)
    if len(node.input) > k_zp and node.input[k_zp]:
        if node.input[k_zp] not in consts:
            raise UnsupportedModelError(f"{_label(node, idx)}: its zero point {node.input[k_zp]!r} is not a constant")
        zt = consts[node.input[k_zp]]
        z, dt = np.asarray(zt, dtype=np.int64), str(zt.dtype)
    else:
        z, dt = np.zeros(s.shape, dtype=np.int64), "uint8"  # ONNX default zero point: uint8 0
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise UnsupportedModelError(f"{_label(node, idx)}: scale {s.ravel()[:4].tolist()} is not finite and > 0")
    return s, z, dt, int(_attrs(node).get("axis", 1))


def _act_grid(consts, node, idx, name) -> _Grid:
    s, z, dt, _ = _qparams(consts, node, idx)
    if s.size != 1:
        raise UnsupportedModelError(f"{_label(node, idx)}: activation {name!r} has {s.size} scales; the contract "
                                    "quantizes activations per tensor (one scale, one zero point)")
    if dt not in ("int8", "uint8"):
        raise UnsupportedModelError(f"{_label(node, idx)}: activation {name!r} is {dt}; supported int8 and uint8")
    zz = int(z.ravel()[0]) - (128 if dt == "uint8" else 0)
    return _Grid(float(s.ravel()[0]), zz, dt, name)


def load_qdq(path: str | Path, output: str | None = None) -> dict:
    """Parse the QDQ graph into stages: {"input", "n_in", "stages": [...], "head", ...} (see module doc)."""
    path = Path(path)
    data = path.read_bytes()
    m = onnx.load_from_string(data)
    g = m.graph
    opset = max([o.version for o in m.opset_import if o.domain in ("", "ai.onnx")] or [0])
    consts: dict[str, np.ndarray] = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    wq: dict[str, tuple] = {}  # DQ of a constant: float output -> (int values, scale, zero point, axis)
    for idx, n in enumerate(g.node):  # constant nodes in graph order (a DQ of constants is a weight)
        if n.op_type == "Constant":
            consts[n.output[0]] = numpy_helper.to_array(_attrs(n)["value"])
        elif n.op_type == "DequantizeLinear" and n.input[0] in consts:
            s, z, dt, axis = _qparams(consts, n, idx)
            q = np.asarray(consts[n.input[0]])
            qi = q.astype(np.int64)
            shape = [1] * q.ndim
            if s.size > 1:
                ax = axis if axis >= 0 else axis + q.ndim
                shape[ax] = s.size
            real = (qi - z.reshape(shape)) * s.reshape(shape)
            consts[n.output[0]] = real
            wq[n.output[0]] = (qi, s, z, str(q.dtype), axis if s.size > 1 else None, n.name or f"#{idx}")
    inputs = [i for i in g.input if i.name not in consts]
    if len(inputs) != 1:
        raise UnsupportedModelError(f"{path}: {len(inputs)} data inputs {[i.name for i in inputs]}; an MLP has one")
    inp = inputs[0]
    dims = inp.type.tensor_type.shape.dim
    if not dims or not dims[-1].HasField("dim_value"):
        raise UnsupportedModelError(f"{path}: input {inp.name!r} has no fixed feature dimension")
    n_in = int(dims[-1].dim_value)
    n_prev, layout, _ = _nav_metadata(path, m, inp.name, n_in)
    if layout is not None and not layout.is_paper:
        raise UnsupportedModelError(f"{path}: a QDQ model with the sensor layout {layout.to_json()[:120]}: QDQ models "
                                    "take the paper layout only (17 beams, phi); export the float model instead")
    outputs = [o.name for o in g.output]
    if output is None:
        pref = [o for o in outputs if o in ("probs", "probabilities", "logits", "output_probability")]
        output = pref[0] if pref else outputs[0]
    if output not in outputs:
        raise UnsupportedModelError(f"{path}: no graph output named {output!r}; outputs are {outputs}")

    consumers: dict[str, list[tuple[int, onnx.NodeProto]]] = {}
    for idx, n in enumerate(g.node):
        if n.op_type == "Constant" or (n.op_type == "DequantizeLinear" and n.input[0] in consts):
            continue
        for x in n.input:
            if x and x not in consts:
                consumers.setdefault(x, []).append((idx, n))

    # walk the data path: a list of ("grid", _Grid) and ("op", kind, payload, label) items
    items: list[tuple] = []
    cur, width = inp.name, n_in
    seen = 0
    while cur != output:
        cs = consumers.get(cur, [])
        if len(cs) != 1:
            if not cs:
                raise UnsupportedModelError(f"{path}: tensor {cur!r} does not lead to the output {output!r}")
            raise UnsupportedModelError(f"{path}: tensor {cur!r} feeds {len(cs)} nodes "
                                        f"({', '.join(_label(n, i) for i, n in cs)}): the graph is not a chain")
        idx, n = cs[0]
        seen += 1
        if seen > len(g.node):
            raise UnsupportedModelError(f"{path}: the data path loops")
        op, a, lab = n.op_type, _attrs(n), _label(n, idx)
        dyn = [x for x in n.input if x and x not in consts]
        if len(dyn) != 1:
            raise UnsupportedModelError(f"{lab}: {len(dyn)} non-constant inputs: not a chain of one-input layers")
        if op == "QuantizeLinear":
            grid = _act_grid(consts, n, idx, cur)
            nxt = consumers.get(n.output[0], [])
            if len(nxt) != 1 or nxt[0][1].op_type != "DequantizeLinear":
                raise UnsupportedModelError(f"{lab}: a QuantizeLinear must feed exactly one DequantizeLinear")
            di, dn = nxt[0]
            dg = _act_grid(consts, dn, di, cur)
            if (dg.s, dg.z) != (grid.s, grid.z):
                raise UnsupportedModelError(f"{_label(dn, di)}: dequantizes {cur!r} with scale {dg.s} zero point "
                                            f"{dg.z}, its QuantizeLinear used {grid.s}, {grid.z}")
            items.append(("grid", grid))
            cur = dn.output[0]
            continue
        if op == "DequantizeLinear":
            raise UnsupportedModelError(f"{lab}: a DequantizeLinear of data without its QuantizeLinear")
        if op in ("Gemm", "MatMul"):
            if n.input[0] != cur:
                raise UnsupportedModelError(f"{lab}: the data must be the first input")
            wname = n.input[1]
            if wname not in wq:
                raise UnsupportedModelError(f"{lab}: weight {wname!r} is not a DequantizeLinear of integers: the "
                                            "model is not quantized (quantize_static with QuantFormat.QDQ)")
            qi, s, z, wdt, axis, _ = wq[wname]
            if wdt != "int8" or np.any(z != 0):
                raise UnsupportedModelError(f"{lab}: weight {wname!r} is {wdt} with zero point(s) "
                                            f"{np.unique(z)[:4].tolist()}: the contract takes symmetric int8 weights "
                                            "(weight_type=QuantType.QInt8, zero point 0)")
            if qi.ndim != 2:
                raise UnsupportedModelError(f"{lab}: weight of rank {qi.ndim}, expected 2")
            tB = int(a.get("transB", 0)) if op == "Gemm" else 0
            if op == "Gemm" and int(a.get("transA", 0)):
                raise UnsupportedModelError(f"{lab}: transA=1 on the data path")
            Wq = qi if tB else qi.T  # (n_out, n_in)
            if s.size == 1:
                sw = np.full(Wq.shape[0], float(s.ravel()[0]))
            else:
                ax = axis if axis >= 0 else axis + 2
                if (ax == 0) != bool(tB):
                    raise UnsupportedModelError(f"{lab}: weight scales along axis {axis} are not per output channel")
                sw = s.astype(np.float64).ravel()
            alpha = float(a.get("alpha", 1.0)) if op == "Gemm" else 1.0
            if alpha <= 0:
                raise UnsupportedModelError(f"{lab}: Gemm alpha={alpha}; supported alpha > 0")
            if Wq.shape[1] != width:
                raise UnsupportedModelError(f"{lab}: weight has {Wq.shape[1]} inputs, the data path has {width}")
            b = np.zeros(Wq.shape[0])
            if op == "Gemm" and len(n.input) > 2 and n.input[2]:
                b = float(a.get("beta", 1.0)) * np.broadcast_to(np.asarray(consts[n.input[2]], np.float64).ravel()
                                                                  if np.size(consts[n.input[2]]) > 1 else
                                                                  float(np.ravel(consts[n.input[2]])[0]),
                                                                  (Wq.shape[0],))
            items.append(("op", "dense", {"w": Wq, "s_w": sw * alpha, "b": np.array(b, dtype=np.float64)},
                          n.name or f"#{idx}"))
            width = Wq.shape[0]
        elif op in _AFFINE:
            k = 1 if n.input[0] == cur else 0
            c = np.asarray(consts[n.input[k]], dtype=np.float64)
            c = np.full(width, float(c.ravel()[0])) if c.size == 1 else c.reshape(-1)
            if c.size != width:
                raise UnsupportedModelError(f"{lab}: constant of {c.size} values on {width} features")
            if op == "Div" and (k == 0 or np.any(c == 0)):
                raise UnsupportedModelError(f"{lab}: division by data or by zero is not affine")
            if items and items[-1][0] == "op" and items[-1][1] == "dense" and op == "Add":
                items[-1][2]["b"] = items[-1][2]["b"] + c  # MatMul + Add: the bias (float, quantized below)
            else:
                sc = {"Mul": c, "Div": 1.0 / c, "Add": np.ones(width), "Sub": np.ones(width) * (1 if k == 1 else -1)}[op]
                of = {"Mul": 0 * c, "Div": 0 * c, "Add": c, "Sub": -c if k == 1 else c}[op]
                items.append(("op", "affine", {"c": sc, "d": of}, n.name or f"#{idx}"))
        elif op in _ACTS:
            if op == "Relu":
                al = np.zeros(width)
            elif op == "LeakyRelu":
                al = np.full(width, float(a.get("alpha", 0.01)))
            else:
                sl = np.asarray(consts[n.input[1]], dtype=np.float64).ravel()
                al = np.full(width, float(sl[0])) if sl.size == 1 else sl
            items.append(("op", "act", {"alpha": al, "kind": op}, n.name or f"#{idx}"))
        elif op in ("Softmax", "LogSoftmax"):
            items.append(("op", "head", {"kind": op.lower(), "input": cur}, n.name or f"#{idx}"))
        elif op in _NOOP or (op == "Cast" and int(a.get("to", 1)) in (1, 10, 11)):
            pass
        else:
            raise UnsupportedModelError(f"{lab}: op {op} is not supported in a QDQ MLP (supported: QuantizeLinear/"
                                        "DequantizeLinear pairs around Gemm, MatMul(+Add), Relu, LeakyRelu, PRelu, "
                                        "Mul/Div/Add/Sub by constants, Softmax/LogSoftmax as the head)")
        cur = n.output[0]
    return {"items": items, "n_in": n_in, "n_prev": n_prev, "sha256": hashlib.sha256(data).hexdigest(),
            "opset": opset, "producer": f"{m.producer_name} {m.producer_version}".strip(), "input": inp.name,
            "output": output}


def _requant(r: np.ndarray, alpha: np.ndarray) -> tuple[list, list, list, list]:
    mp, ep, mn, en = [], [], [], []
    for o in range(len(r)):
        a, c = quantize_multiplier(float(r[o]), MULT_BITS)
        d, f = quantize_multiplier(float(alpha[o] * r[o]), MULT_BITS)
        mp.append(a), ep.append(c), mn.append(d), en.append(f)
    return mp, ep, mn, en


def quantize_qdq(path: str | Path, rounding: str = "double", act: str = "separate", output: str | None = None,
                 d_max: int = 500) -> dict:
    """The quantized model dict (int8 contract) of a QDQ model; see the module docstring."""
    if act not in ACT_MODES:
        raise QuantizationError(f"QDQ activation mapping {act!r} is not one of {ACT_MODES}")
    P = load_qdq(path, output)
    n_in, n_prev = P["n_in"], P["n_prev"]
    if n_in != N_SENSORS + N_ACTIONS * n_prev:
        raise QuantizationError(f"the model has {n_in} inputs; the firmware contract is {N_SENSORS} (d1..d17 in px, phi)"
                                + (f" + {N_ACTIONS} x {n_prev} one-hot" if n_prev else ""))
    items = P["items"]
    head, logits_tensor = "none", P["output"]
    heads = [i for i, it in enumerate(items) if it[0] == "op" and it[1] == "head"]
    if heads:  # the head and what follows it (its output grid: the probabilities, not used by the decision)
        head, logits_tensor = items[heads[0]][2]["kind"], items[heads[0]][2]["input"]
        items = items[:heads[0]]
    # group: each stage = the ops between two grids
    stages, ops, grids = [], [], []
    for it in items:
        if it[0] == "grid":
            stages.append((ops, it[1]))
            ops = []
        else:
            if it[1] == "head":
                raise UnsupportedModelError(f"{path}: {it[3]}: Softmax/LogSoftmax only as the head")
            ops.append(it)
    if ops:  # float ops after the last grid: the last layer is a dense with float output (per-tensor scale needed)
        stages.append((ops, None))
    if not stages or stages[0][1] is None:
        raise UnsupportedModelError(f"{path}: the input is never quantized (no QuantizeLinear on the data path)")

    raw_unit = np.concatenate([RAW_UNIT, np.ones(N_ACTIONS * n_prev)])
    lo_raw = np.array([0.0] * N_RANGES + [-PHI_RAW_MAX] + [0.0] * (N_ACTIONS * n_prev))
    hi_raw = np.array([float(d_max)] * N_RANGES + [PHI_RAW_MAX] + [1.0] * (N_ACTIONS * n_prev))
    layers: list[dict] = []
    prev: _Grid | None = None  # grid of the current data (None: raw int16 inputs, layer 0)
    width = n_in
    notes = []

    def add_layer(Wq, s_w, b_real, alpha, actname, out: _Grid | None, source, s_x):
        """Append one layer: int weights Wq (n_out, n_in), per-channel real weight scale s_w, float bias."""
        nonlocal prev, width
        z_x = np.zeros(Wq.shape[1], dtype=np.int64) if prev is None else np.full(Wq.shape[1], prev.z)
        qb = round_half_away(b_real / (s_x * s_w))
        if np.any(np.abs(qb) > INT32_MAX):
            raise QuantizationError(f"layer {len(layers)} ({source}): bias outside int32")
        bias = qb.astype(np.int64) - Wq @ z_x
        xmax = np.maximum(np.abs(lo_raw), np.abs(hi_raw)) if prev is None else np.full(Wq.shape[1], 128.0)
        bound_row = np.abs(bias) + np.abs(Wq) @ np.ceil(xmax).astype(np.int64)
        bound = int(bound_row.max())
        if bound > INT32_MAX:
            raise QuantizationError(f"layer {len(layers)} ({source}): accumulator bound {bound} exceeds int32")
        lay = {"n_in": int(Wq.shape[1]), "n_out": int(Wq.shape[0]), "act": actname, "alpha": np.asarray(alpha).tolist(),
               "source": [source], "w": Wq.astype(np.int64).tolist(), "bias": bias.tolist(), "s_x": float(s_x),
               "s_w": np.asarray(s_w, dtype=np.float64).tolist(), "acc_bound": bound, "w_bits": 8}
        if out is None:
            lay.update({"z_out": 0, "s_out": float(s_x * s_w[0])})
        else:
            mp, ep, mn, en = _requant(s_x * s_w / out.s, np.asarray(alpha, dtype=np.float64))
            for o in range(Wq.shape[0]):
                _check_mbqm(f"layer {len(layers)} output {o} (x>=0)", int(bound_row[o]), mp[o], ep[o], rounding, out.z)
                _check_mbqm(f"layer {len(layers)} output {o} (x<0)", int(bound_row[o]), mn[o], en[o], rounding, out.z)
            lay.update({"z_out": out.z, "s_out": out.s, "m_pos": mp, "e_pos": ep, "m_neg": mn, "e_neg": en,
                        "grid": out.as_dict()})
        layers.append(lay)
        prev, width = out, Wq.shape[0]

    def diag_affine(c, d, out, source):
        if prev is None:  # raw int16 (k = 0): real input i = raw_unit_i * raw_i
            s_x, unit = 1.0, raw_unit * np.abs(c)
        else:
            s_x, unit = prev.s, np.abs(c)
        sgn = np.where(c < 0, -1, np.where(c > 0, 1, 0))
        s_w = np.where(unit > 0, unit, 1.0) / 127.0
        add_layer(np.diag(127 * sgn).astype(np.int64), s_w, np.asarray(d, np.float64), np.ones(width), "linear", out,
                  source, s_x)

    for si, (sops, out) in enumerate(stages):
        c, d = np.ones(width), np.zeros(width)
        dense = None
        acts = []
        for it in sops:
            kind, p, src = it[1], it[2], it[3]
            if kind == "affine":
                if dense is not None or acts:
                    raise UnsupportedModelError(f"{path}: {src}: an elementwise op after a Gemm/activation before its "
                                                "QuantizeLinear is not supported")
                c, d = p["c"] * c, p["c"] * d + p["d"]
            elif kind == "dense":
                if dense is not None or acts:
                    raise UnsupportedModelError(f"{path}: {src}: two layers without a QuantizeLinear between them")
                dense = (p, src)
            else:
                acts.append((p, src))
        if len(acts) > 1:
            raise UnsupportedModelError(f"{path}: {acts[1][1]}: two activations in a row")
        if dense is not None:
            p, src = dense
            if np.any(c != 1) or np.any(d != 0):  # an affine on the grid before the Gemm: fold into its columns
                raise UnsupportedModelError(f"{path}: {src}: an elementwise op between a DequantizeLinear and a Gemm")
            if prev is None:
                raise UnsupportedModelError(f"{path}: {src}: the first layer's input is not quantized "
                                            "(no QuantizeLinear on the input)")
            alpha = acts[0][0]["alpha"] if acts else np.ones(p["w"].shape[0])
            actname = ("relu" if acts[0][0]["kind"] == "Relu" else "leaky") if acts else "linear"
            if out is None and np.ptp(p["s_w"]) > 1e-12 * np.max(p["s_w"]):
                raise UnsupportedModelError(f"{path}: {src}: the last layer has per-channel weight scales and no "
                                            "QuantizeLinear on its output: its outputs would not share one scale")
            add_layer(p["w"], p["s_w"], p["b"], alpha, actname, out, src + ("/" + acts[0][1] if acts else ""), prev.s)
        elif acts:
            p, src = acts[0]
            if prev is None:
                raise UnsupportedModelError(f"{path}: {src}: an activation on the raw input")
            if np.any(c != 1) or np.any(d != 0):
                raise UnsupportedModelError(f"{path}: {src}: an elementwise op before an activation")
            L = layers[-1]
            if act == "fused" and out is not None and "m_pos" in L and L["act"] == "linear":
                r = np.asarray(L["s_x"]) * np.asarray(L["s_w"]) / out.s
                mp, ep, mn, en = _requant(r, p["alpha"])
                for o in range(L["n_out"]):
                    _check_mbqm(f"layer {len(layers) - 1} output {o}", L["acc_bound"], mn[o], en[o], rounding, out.z)
                L.update({"act": "relu" if p["kind"] == "Relu" else "leaky", "alpha": np.asarray(p["alpha"]).tolist(),
                          "z_out": out.z, "s_out": out.s, "m_pos": mp, "e_pos": ep, "m_neg": mn, "e_neg": en,
                          "grid": out.as_dict()})
                L["source"].append(src)
                notes.append(f"{src}: fused into {L['source'][0]} (the grid {L['grid']['tensor']} between them dropped)")
                prev = out
            else:
                add_layer(127 * np.eye(width, dtype=np.int64), np.full(width, 1 / 127), np.zeros(width), p["alpha"],
                          "relu" if p["kind"] == "Relu" else "leaky", out, src, prev.s)
        else:  # only elementwise ops (or none: the input's own QuantizeLinear)
            if out is None:
                raise UnsupportedModelError(f"{path}: elementwise ops after the last QuantizeLinear")
            diag_affine(c, d, out, "+".join(it[3] for it in sops) or f"quantize {out.name}")
    if prev is not None:  # the last grid: outputs q - z through a diagonal layer of ones (per-tensor scale)
        add_layer(np.eye(width, dtype=np.int64), np.ones(width), np.zeros(width), np.ones(width), "linear", None,
                  f"dequantize {prev.name}", prev.s)
    if n_prev and layers[-1]["n_out"] != N_ACTIONS:
        raise UnsupportedModelError(f"{path}: n_prev={n_prev} but {layers[-1]['n_out']} outputs")
    last = layers[-1]
    qm = {
        "contract_version": CONTRACT_VERSION, "dtype": "int8", "rounding": rounding,
        "n_in": n_in, "n_out": last["n_out"], "head": head, "d_max_px": int(d_max),
        "onnx_sha256": P["sha256"], "onnx_opset": P["opset"], "onnx_producer": P["producer"],
        "onnx_input": P["input"], "onnx_output": P["output"], "onnx_logits": None,
        "qmin": -128, "qmax": 127, "weight_rounding": "qdq", "first_w16": False,
        "calibration": {"method": "qdq", "n": 0, "percentile": None},
        "qdq": {"act": act, "notes": notes, "logits_tensor": logits_tensor,
                "out_grid": layers[-2]["grid"] if len(layers) > 1 and "grid" in layers[-2] else None},
        "input": {"z": [0] * n_in, "m": [1 << 30] * n_in, "e": [1] * n_in, "scale_raw": [1.0] * n_in,
                  "raw_lo": lo_raw.astype(int).tolist(), "raw_hi": hi_raw.astype(int).tolist(),
                  "qmin": -32768, "qmax": 32767},
        "layers": layers, "out_scale": float(last["s_out"]), "acc_bound": last["acc_bound"],
    }
    if n_prev:
        qm["n_prev"] = n_prev
    qm["max_width"] = int(max(max(L["n_out"] for L in layers[:-1] or layers), n_in))
    qm["softmax"] = _softmax_params(qm["out_scale"], rounding)
    return qm
