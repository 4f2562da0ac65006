"""Read an MLP from ONNX (the `onnx` package only) into a FloatModel of folded dense layers.

    FloatModel
      in_scale, in_offset  (n_in,)   elementwise input affine x' = in_scale * x + in_offset
                                     (the model's own rescale, e.g. d/500, phi/360)
      layers               list of FloatLayer: y = act(W @ x + b), W (n_out, n_in) float64
      head                 "softmax" | "logsoftmax" | "none"

Supported nodes (anything else raises UnsupportedModelError naming the node):
  Gemm (transA/transB/alpha/beta), MatMul (+ Add), Relu, LeakyRelu, PRelu,
  Softmax / LogSoftmax as the head, Flatten / Reshape / Identity / Transpose
  (no-ops on the data path, or constant-folded), Mul / Div / Add / Sub by a
  constant (folded into the neighbouring layer), Constant. Opsets 6+.
The graph must be a chain from the one data input to the chosen output; the
subgraph that does not feed the chosen output (e.g. skl2onnx's ArgMax/label
branch) is ignored.

Navigation metadata (training/onnx_export.py; metadata_props): `sensor_layout` (JSON, the sensor
layout of export/contract.py; absent = the paper's 17 x 180 deg, phi), `n_prev` = k (0..MAX_PREV:
k one-hot blocks of N_ACTIONS after the sensors, a_{t-1} .. a_{t-k}), `input_columns`, `n_inputs`.
When the model has any of them the input width must be the layout's sensors + N_ACTIONS * k (and
`input_columns`, if present, name exactly those columns: d1..dN, [phi], [goal_dist], prev<j>_<a>),
else UnsupportedModelError naming the numbers. FloatModel.nav_meta says whether it has them,
FloatModel.layout is the parsed layout (None without `sensor_layout`), FloatModel.n_prev is 0
for every other model. A model without them is a nav model or a generic one as the exporter's
--contract decides (export/build.py choose_contract).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper

from export.contract import MAX_PREV, N_ACTIONS, PAPER_LAYOUT, ContractError, SensorLayout, input_columns

SUPPORTED_OPS = (
    "Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Relu", "LeakyRelu", "PRelu",
    "Softmax", "LogSoftmax", "Flatten", "Reshape", "Identity", "Transpose", "Constant", "Cast (to float)",
)
_FOLDABLE = {"Identity", "Transpose", "Reshape", "Flatten", "Mul", "Div", "Add", "Sub", "Cast", "Squeeze", "Unsqueeze"}


NAV_METADATA_KEYS = ("sensor_layout", "n_prev", "input_columns", "n_inputs", "navpolicy.metadata_version")


def memory_columns(n_prev: int, layout: SensorLayout = PAPER_LAYOUT) -> list[str]:
    """The input column names of a model with n_prev previous actions (the ONNX `input_columns`)."""
    return input_columns(n_prev, layout)


class UnsupportedModelError(ValueError):
    """The ONNX model is outside the supported MLP subset; the message names the node and op."""


@dataclass
class FloatLayer:
    W: np.ndarray  # float64 (n_out, n_in)
    b: np.ndarray  # float64 (n_out,)
    act: str  # "linear" | "relu" | "leaky" (relu/leaky/prelu all become "leaky" with alpha per channel)
    alpha: np.ndarray  # float64 (n_out,): slope for x < 0 (1 for linear, 0 for relu)
    source: list[str] = field(default_factory=list)  # ONNX node names folded into this layer

    @property
    def n_in(self) -> int:
        return int(self.W.shape[1])

    @property
    def n_out(self) -> int:
        return int(self.W.shape[0])


@dataclass
class FloatModel:
    in_scale: np.ndarray
    in_offset: np.ndarray
    layers: list[FloatLayer]
    head: str
    input_name: str
    output_name: str
    logits_name: str | None
    sha256: str
    opset: int
    producer: str
    n_prev: int = 0  # previous actions among the inputs (metadata n_prev; 0 = memoryless)
    layout: SensorLayout | None = None  # metadata sensor_layout (None: not given)
    nav_meta: bool = False  # the model carries navigation metadata (NAV_METADATA_KEYS)

    @property
    def n_in(self) -> int:
        return self.layers[0].n_in

    @property
    def n_out(self) -> int:
        return self.layers[-1].n_out

    def forward(self, X: np.ndarray) -> np.ndarray:
        """Reference float64 forward: raw inputs (N, n_in) -> logits (N, n_out) (head not applied)."""
        h = np.asarray(X, dtype=np.float64) * self.in_scale + self.in_offset
        for L in self.layers:
            z = h @ L.W.T + L.b
            h = np.where(z >= 0, z, L.alpha * z)
        return h

    def layer_outputs(self, X: np.ndarray) -> list[np.ndarray]:
        """Per layer the post-activation output (float64) for raw inputs X: calibration data."""
        h = np.asarray(X, dtype=np.float64) * self.in_scale + self.in_offset
        outs = []
        for L in self.layers:
            z = h @ L.W.T + L.b
            h = np.where(z >= 0, z, L.alpha * z)
            outs.append(h)
        return outs


def _node_label(node: onnx.NodeProto, idx: int) -> str:
    return f"node #{idx} {node.name or '(unnamed)'!r} (op {node.op_type})"


def _err(node: onnx.NodeProto, idx: int, msg: str) -> UnsupportedModelError:
    return UnsupportedModelError(
        f"{_node_label(node, idx)}: {msg}. Supported: {', '.join(SUPPORTED_OPS)} in a single chain "
        "with constant weights (see export/README.md)"
    )


def _attrs(node: onnx.NodeProto) -> dict:
    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _fold_const(node: onnx.NodeProto, vals: list[np.ndarray]) -> np.ndarray:
    a = _attrs(node)
    op = node.op_type
    if op in ("Identity", "Cast"):
        return vals[0]
    if op == "Transpose":
        perm = a.get("perm")
        return np.transpose(vals[0], perm) if perm is not None else vals[0].T
    if op == "Reshape":
        shape = list(a["shape"]) if "shape" in a else [int(s) for s in vals[1]]
        shape = [vals[0].shape[i] if s == 0 else s for i, s in enumerate(shape)]
        return vals[0].reshape(shape)
    if op == "Flatten":
        ax = int(a.get("axis", 1))
        x = vals[0]
        ax = ax if ax >= 0 else ax + x.ndim
        return x.reshape(int(np.prod(x.shape[:ax], dtype=np.int64)), -1)
    if op == "Squeeze":
        axes = a.get("axes") or ([int(v) for v in vals[1]] if len(vals) > 1 else None)
        return np.squeeze(vals[0], axis=tuple(axes) if axes else None)
    if op == "Unsqueeze":
        axes = a.get("axes") or [int(v) for v in vals[1]]
        x = vals[0]
        for ax in sorted(axes):
            x = np.expand_dims(x, ax)
        return x
    fn = {"Mul": np.multiply, "Div": np.divide, "Add": np.add, "Sub": np.subtract}[op]
    return fn(vals[0], vals[1])


def _vec(c: np.ndarray, n: int, node, idx, what: str) -> np.ndarray:
    """A constant broadcastable to one row of n features -> (n,) float64."""
    c = np.asarray(c, dtype=np.float64)
    if c.size == 1:
        return np.full(n, float(c.reshape(-1)[0]))
    if c.ndim >= 1 and c.shape[-1] == n and c.size == n:
        return c.reshape(n)
    raise _err(node, idx, f"{what} constant of shape {list(c.shape)} does not broadcast to one row of {n} features")


def load_model(path: str | Path, output: str | None = None) -> FloatModel:
    """Parse the ONNX file at `path`; `output` picks the graph output to compile (default: probs/logits)."""
    path = Path(path)
    if not path.is_file():
        raise UnsupportedModelError(f"{path}: no such ONNX file (the training stage writes build/model/policy.onnx)")
    data = path.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    try:
        m = onnx.load_from_string(data)
    except Exception as e:  # noqa: BLE001 - onnx raises several types
        raise UnsupportedModelError(f"{path}: not a readable ONNX model ({e})") from None
    g = m.graph
    if not g.node and not g.input and not g.output:
        raise UnsupportedModelError(f"{path}: empty model (no graph: {len(data)} bytes); expected an ONNX MLP")
    opset = max([o.version for o in m.opset_import if o.domain in ("", "ai.onnx")] or [0])
    if opset < 6:
        raise UnsupportedModelError(f"{path}: opset {opset} is older than the supported 6+")

    consts: dict[str, np.ndarray] = {}
    for i in g.initializer:
        if i.data_location == onnx.TensorProto.EXTERNAL:
            loc = {e.key: e.value for e in i.external_data}.get("location", "?")
            raise UnsupportedModelError(
                f"{path}: initializer {i.name!r} stores its data in the external file {loc!r}, which the exporter "
                f"does not read ({'missing' if not (path.parent / loc).is_file() else 'present'}); save the model "
                "with its weights inside (onnx.save(model, path, save_as_external_data=False))")
        try:
            consts[i.name] = numpy_helper.to_array(i).astype(np.float64)
        except Exception as e:  # noqa: BLE001 - onnx/numpy raise several types
            raise UnsupportedModelError(f"{path}: initializer {i.name!r} (dims {list(i.dims)}) cannot be read: {e}") from None
    data_inputs = [i for i in g.input if i.name not in consts]
    if len(data_inputs) != 1:
        raise UnsupportedModelError(
            f"{path}: {len(data_inputs)} non-constant graph inputs {[i.name for i in data_inputs]}; an MLP has exactly one")
    inp = data_inputs[0]

    outputs = [o.name for o in g.output]
    if output is None:
        pref = [o for o in outputs if o in ("probs", "probabilities", "logits", "output_probability")]
        output = pref[0] if pref else outputs[0]
    if output not in outputs:
        raise UnsupportedModelError(f"{path}: no graph output named {output!r}; outputs are {outputs}")

    # keep only the ancestors of the chosen output
    producer_of = {}
    for idx, n in enumerate(g.node):
        for o in n.output:
            producer_of[o] = idx
    need, stack = set(), [output]
    while stack:
        t = stack.pop()
        if t in producer_of and producer_of[t] not in need:
            need.add(producer_of[t])
            stack.extend(x for x in g.node[producer_of[t]].input if x)
    nodes = [(idx, g.node[idx]) for idx in sorted(need)]

    # constant folding
    chain: list[tuple[int, onnx.NodeProto]] = []
    for idx, n in nodes:
        if n.op_type == "Constant":
            a = _attrs(n)
            if "value" in a:
                consts[n.output[0]] = numpy_helper.to_array(a["value"]).astype(np.float64)
            elif "value_float" in a:
                consts[n.output[0]] = np.array(a["value_float"], dtype=np.float64)
            elif "value_floats" in a:
                consts[n.output[0]] = np.array(a["value_floats"], dtype=np.float64)
            else:
                raise _err(n, idx, "Constant with an unsupported value attribute")
            continue
        ins = [x for x in n.input if x]
        if n.op_type in _FOLDABLE and ins and all(x in consts for x in ins):
            try:
                consts[n.output[0]] = np.asarray(_fold_const(n, [consts[x] for x in ins]), dtype=np.float64)
            except Exception as e:  # noqa: BLE001
                raise _err(n, idx, f"cannot constant-fold ({e})") from None
            continue
        chain.append((idx, n))

    # walk the data path
    n_feat: int | None = None
    shp = inp.type.tensor_type.shape.dim
    if len(shp) >= 1 and shp[-1].HasField("dim_value"):
        n_feat = int(shp[-1].dim_value)
    if len(shp) not in (1, 2):
        raise UnsupportedModelError(f"{path}: input {inp.name!r} has rank {len(shp)}; expected (batch, features)")
    if n_feat is None:
        raise UnsupportedModelError(f"{path}: input {inp.name!r} has no fixed feature dimension")
    n_prev, layout, nav_meta = _nav_metadata(path, m, inp.name, n_feat)

    in_scale = np.ones(n_feat)
    in_offset = np.zeros(n_feat)
    layers: list[FloatLayer] = []
    state = "input"  # "input" | "open" (layer before activation) | "closed" (after activation) | "head"
    pend_scale, pend_offset = None, None  # affine after an activation, folded into the next layer's columns
    transposed = False
    head = "none"
    cur = inp.name
    width = n_feat
    logits_name: str | None = None
    pre_head_name: str | None = None
    consumers: dict[str, list[tuple[int, onnx.NodeProto]]] = {}
    for idx, n in chain:
        for x in n.input:
            if x and x not in consts:
                consumers.setdefault(x, []).append((idx, n))
    done = set()

    while cur != output:
        cs = [c for c in consumers.get(cur, []) if c[0] not in done]
        if not cs:
            raise UnsupportedModelError(f"{path}: tensor {cur!r} does not lead to the output {output!r}")
        if len(cs) > 1:
            i0, n0 = cs[1]
            raise _err(n0, i0, f"tensor {cur!r} feeds {len(cs)} nodes "
                       f"({', '.join(_node_label(c[1], c[0]) for c in cs)}): the graph is not a chain")
        idx, n = cs[0]
        done.add(idx)
        a = _attrs(n)
        op = n.op_type
        dyn = [x for x in n.input if x and x not in consts]
        if len(dyn) != 1:
            raise _err(n, idx, f"{len(dyn)} non-constant inputs {dyn}: the graph is not a chain of one-input layers")
        if state == "head" and op not in ("Identity", "Cast", "Flatten", "Reshape"):
            raise _err(n, idx, "only Identity/Cast/Flatten/Reshape may follow the Softmax/LogSoftmax head")

        def const_in(k: int) -> np.ndarray:
            name = n.input[k]
            if name not in consts:
                raise _err(n, idx, f"input {k} {name!r} is not a constant (weights must be initializers/constants)")
            return consts[name]

        def new_layer(W: np.ndarray, b: np.ndarray) -> None:
            nonlocal state, pend_scale, pend_offset, width
            if W.shape[1] != width:
                raise _err(n, idx, f"weight has {W.shape[1]} inputs but the data path has {width} features")
            if state == "open":  # two linear layers in a row: the first gets an identity activation
                layers[-1].act = "linear"
            if pend_scale is not None:
                b = b + W @ pend_offset
                W = W * pend_scale[None, :]
                pend_scale, pend_offset = None, None
            layers.append(FloatLayer(W, b, "linear", np.ones(W.shape[0]), [n.name or f"#{idx}"]))
            state = "open"
            width = W.shape[0]

        if op == "Gemm":
            if n.input[0] != cur:
                raise _err(n, idx, "the data must be input A; a constant A with data as B is not an MLP layer")
            tA, tB = int(a.get("transA", 0)), int(a.get("transB", 0))
            if bool(tA) != transposed:
                raise _err(n, idx, f"transA={tA} does not match the data layout (expected {int(transposed)})")
            transposed = False
            B = const_in(1)
            if B.ndim != 2:
                raise _err(n, idx, f"B has rank {B.ndim}, expected 2")
            Bp = B.T if tB else B  # (K, M)
            W = float(a.get("alpha", 1.0)) * Bp.T
            if len(n.input) > 2 and n.input[2]:
                C = const_in(2)
                b = float(a.get("beta", 1.0)) * _vec(C, W.shape[0], n, idx, "C")
            else:
                b = np.zeros(W.shape[0])
            new_layer(W, b)
        elif op == "MatMul":
            if n.input[0] != cur:
                raise _err(n, idx, "the data must be the first input; constant @ data is not supported")
            if transposed:
                raise _err(n, idx, "MatMul on transposed data")
            B = const_in(1)
            if B.ndim != 2:
                raise _err(n, idx, f"weight has rank {B.ndim}, expected 2")
            new_layer(B.T.copy(), np.zeros(B.shape[1]))
        elif op in ("Add", "Sub", "Mul", "Div"):
            if transposed:
                raise _err(n, idx, "elementwise op on transposed data")
            k = 1 if n.input[0] == cur else 0
            c = _vec(const_in(k), width, n, idx, op)
            if op == "Add":
                s, o = np.ones(width), c
            elif op == "Sub":
                s, o = (np.ones(width), -c) if k == 1 else (-np.ones(width), c)
            elif op == "Mul":
                s, o = c, np.zeros(width)
            else:
                if k == 0:
                    raise _err(n, idx, "constant / data is not affine")
                if np.any(c == 0):
                    raise _err(n, idx, "division by a zero constant")
                s, o = 1.0 / c, np.zeros(width)
            if state == "input":
                in_scale, in_offset = s * in_scale, s * in_offset + o
            elif state == "open":
                L = layers[-1]
                L.W, L.b = s[:, None] * L.W, s * L.b + o
                L.source.append(n.name or f"#{idx}")
            else:
                if pend_scale is None:
                    pend_scale, pend_offset = np.ones(width), np.zeros(width)
                pend_scale, pend_offset = s * pend_scale, s * pend_offset + o
        elif op in ("Relu", "LeakyRelu", "PRelu"):
            if state != "open":
                raise _err(n, idx, "an activation must follow a linear layer (Gemm/MatMul) directly")
            if op == "Relu":
                alpha = np.zeros(width)
            elif op == "LeakyRelu":
                alpha = np.full(width, float(a.get("alpha", 0.01)))
            else:
                alpha = _vec(const_in(1), width, n, idx, "PRelu slope")
            L = layers[-1]
            L.act, L.alpha = ("relu" if op == "Relu" else "leaky"), alpha
            L.source.append(n.name or f"#{idx}")
            state = "closed"
        elif op in ("Softmax", "LogSoftmax"):
            ax = int(a.get("axis", 1 if opset < 13 else -1))
            if ax not in (1, -1):
                raise _err(n, idx, f"axis={ax}; the head must act on the feature axis (1 or -1)")
            if state != "open":
                raise _err(n, idx, "the head must follow a linear last layer (no activation before it)")
            pre_head_name = cur
            head = op.lower()
            state = "head"
        elif op == "Cast":
            if int(a.get("to", 1)) not in (1, 10, 11):  # float, float16, double
                raise _err(n, idx, f"Cast to ONNX type {a.get('to')} on the data path (only to float types)")
        elif op in ("Identity", "Flatten", "Reshape", "Dropout"):
            if op == "Dropout":
                raise _err(n, idx, "Dropout is not supported (export the model in eval mode)")
            if op == "Flatten" and int(a.get("axis", 1)) not in (1, -1):
                raise _err(n, idx, f"Flatten axis={a.get('axis')} would merge the batch axis")
            if op == "Reshape":
                shape = list(a["shape"]) if "shape" in a else [int(s) for s in const_in(1)]
                if len(shape) != 2 or shape[-1] not in (width, -1):
                    raise _err(n, idx, f"Reshape to {shape} is not a no-op on (batch, {width})")
        elif op == "Transpose":
            perm = a.get("perm")
            if perm is not None and list(perm) not in ([1, 0], [0, 1]):
                raise _err(n, idx, f"Transpose perm={list(perm)} on the data path")
            if perm is None or list(perm) == [1, 0]:
                transposed = not transposed
        else:
            raise _err(n, idx, f"op {op} is not supported")
        cur = n.output[0]

    if not layers:
        raise UnsupportedModelError(f"{path}: no Gemm/MatMul layer between input and output {output!r}")
    if transposed:
        raise UnsupportedModelError(f"{path}: the output {output!r} is transposed data")
    if state == "closed":
        raise UnsupportedModelError(
            f"{path}: the last layer ends in an activation ({layers[-1].act}); the argmax head needs a linear last layer")
    if pend_scale is not None:
        raise UnsupportedModelError(f"{path}: an elementwise op after the last activation cannot be folded")
    layers[-1].act = "linear"
    layers[-1].alpha = np.ones(layers[-1].n_out)
    if head == "none":
        logits_name = output
    elif pre_head_name in outputs:
        logits_name = pre_head_name
    for k, L in enumerate(layers):
        for what, a in (("weight", L.W), ("bias", L.b), ("activation slope", L.alpha)):
            bad = np.argwhere(~np.isfinite(a))
            if len(bad):
                raise UnsupportedModelError(
                    f"{path}: layer {k} ({'/'.join(L.source)}): {len(bad)} non-finite {what} value(s), first "
                    f"{a[tuple(bad[0])]} at index {bad[0].tolist()}; the model is broken (NaN/inf weights)")
    if n_prev and layers[-1].n_out != N_ACTIONS:
        raise UnsupportedModelError(
            f"{path}: metadata n_prev={n_prev} (one-hot blocks of the {N_ACTIONS} actions) but the model has "
            f"{layers[-1].n_out} outputs: a memory model must output the {N_ACTIONS} actions it remembers")
    return FloatModel(in_scale, in_offset, layers, head, inp.name, output, logits_name, sha, opset,
                      f"{m.producer_name} {m.producer_version}".strip(), n_prev, layout, nav_meta)


def _nav_metadata(path: Path, m: onnx.ModelProto, input_name: str,
                  n_feat: int) -> tuple[int, SensorLayout | None, bool]:
    """metadata_props sensor_layout / n_prev (absent -> the paper layout, 0) checked against the input
    width and input_columns -> (n_prev, layout or None, whether any navigation metadata is present)."""
    meta = {p.key: p.value for p in m.metadata_props}
    nav_meta = any(k in meta for k in NAV_METADATA_KEYS)
    if not nav_meta:
        return 0, None, False
    layout = None
    if "sensor_layout" in meta:
        try:
            layout = SensorLayout.from_json(meta["sensor_layout"], f"{path}: metadata sensor_layout")
        except ContractError as e:
            raise UnsupportedModelError(str(e)) from None
    lay = layout or PAPER_LAYOUT
    k = 0
    if "n_prev" in meta:
        raw = meta["n_prev"]
        try:
            k = int(raw.strip())
        except ValueError:
            raise UnsupportedModelError(f"{path}: metadata n_prev={raw!r} is not an integer (0..{MAX_PREV})") from None
        if not 0 <= k <= MAX_PREV:
            raise UnsupportedModelError(f"{path}: metadata n_prev={k}: supported 0..{MAX_PREV} previous actions")
    ns = lay.n_sensors
    want = ns + N_ACTIONS * k
    if n_feat != want:
        raise UnsupportedModelError(
            f"{path}: metadata n_prev={k} means {want} inputs ({ns} sensors of the "
            f"{'sensor_layout' if layout else 'paper layout'}: {lay.n_beams} beams{', phi' if lay.phi else ''}"
            f"{', goal_dist' if lay.goal_dist else ''}; + {N_ACTIONS} x {k} one-hot), but input {input_name!r} "
            f"has {n_feat} features")
    if "input_columns" in meta:
        import json

        try:
            cols = json.loads(meta["input_columns"])
        except ValueError:
            cols = None
        if cols != memory_columns(k, lay):
            raise UnsupportedModelError(
                f"{path}: metadata input_columns {meta['input_columns'][:120]!r} with n_prev={k}; expected "
                f"{memory_columns(k, lay)[:24]} (d1..d{lay.n_beams}, [phi], [goal_dist], then prev<j>_ahead/left/right "
                f"for a_(t-1)..a_(t-{k}))")
    return k, layout, True
