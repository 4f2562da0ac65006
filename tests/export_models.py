"""Test ONNX models and calibration data for the export tests (torch / skl2onnx / onnx.helper)."""
from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

N_IN, N_OUT = 18, 3


def random_inputs(n: int, seed: int = 0) -> np.ndarray:
    """Raw-unit inputs over the domain: ranges [0, 500] px (some clustered at d_max), phi (-180, 180]."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0, 500, size=(n, 17))
    far = rng.random((n, 17)) < 0.3
    d[far] = 500.0
    phi = 180.0 - rng.uniform(0, 360, size=n)  # (-180, 180]
    return np.concatenate([d, phi[:, None]], axis=1).astype(np.float32)


def memory_mlp(path, k: int, seed: int = 0):
    """A small random-weight short-memory model (training.model.PolicyNet(ModelConfig(n_prev=k)), hidden 24-16),
    its memory-input weights scaled up so that they matter, exported to ONNX (training.onnx_export.export_model,
    checked by onnxruntime) -> (path str, net in eval mode)."""
    import torch

    from training.model import ModelConfig, PolicyNet, memory_features
    from training.onnx_export import export_model

    torch.manual_seed(seed)
    net = PolicyNet(ModelConfig(n_prev=k, hidden=(24, 16)))
    with torch.no_grad():
        net.layers[0].weight[:, 18:] *= 4.0
    X = memory_features(random_inputs(200, 5), np.random.default_rng(1).integers(-1, 3, (200, max(k, 1))), k)
    export_model(net.eval(), {"preset": "test", "seed": seed}, path, X)
    return str(path), net.eval()


def write_calib_csv(path, n: int = 2000, seed: int = 1) -> str:
    X = random_inputs(n, seed)
    y = np.zeros(n, dtype=int)
    hdr = ",".join([f"d{i}" for i in range(1, 18)] + ["phi", "label"])
    rows = "\n".join(",".join(f"{v:.3f}" for v in x) + ",0" for x, _ in zip(X, y))
    with open(path, "w") as f:
        f.write(hdr + "\n" + rows + "\n")
    return str(path)


def torch_paper_mlp(path, seed: int = 0, with_logits: bool = True) -> str:
    """The paper MLP 18-64-128-64-32-8-3 with RReLU and the d/500, phi/360 rescale (legacy exporter)."""
    import torch

    torch.manual_seed(seed)

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            sizes = [18, 64, 128, 64, 32, 8, 3]
            self.fc = torch.nn.ModuleList(torch.nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
            self.act = torch.nn.RReLU()
            scale = torch.tensor([1 / 500.0] * 17 + [1 / 360.0])
            self.register_buffer("scale", scale)

        def forward(self, x):
            h = x * self.scale
            for f in self.fc[:-1]:
                h = self.act(f(h))
            logits = self.fc[-1](h)
            return (torch.softmax(logits, dim=1), logits) if with_logits else torch.softmax(logits, dim=1)

    net = Net().eval()
    names = ["probs", "logits"] if with_logits else ["probs"]
    torch.onnx.export(net, (torch.zeros(1, 18),), str(path), input_names=["obs"], output_names=names,
                      dynamic_axes={"obs": {0: "batch"}}, opset_version=17, dynamo=False)
    return str(path)


def sklearn_mlp(path, seed: int = 0) -> str:
    """scikit-learn MLPClassifier (ReLU) on raw-unit inputs via skl2onnx (zipmap off)."""
    from sklearn.neural_network import MLPClassifier
    from skl2onnx import to_onnx

    X = random_inputs(2000, seed)
    y = np.where(X[:, 17] > 20, 1, np.where(X[:, 17] < -20, 2, 0))
    y[(X[:, 6:11].min(axis=1) < 60)] = 1
    Xs = X / np.array([500.0] * 17 + [180.0], dtype=np.float32)
    clf = MLPClassifier(hidden_layer_sizes=(32, 16), max_iter=120, random_state=seed).fit(Xs, y)
    # put the input scaling into the first layer so the model takes raw units
    clf.coefs_[0] = clf.coefs_[0] / np.array([500.0] * 17 + [180.0])[:, None]
    onx = to_onnx(clf, X[:1], options={id(clf): {"zipmap": False}}, target_opset=13)
    with open(path, "wb") as f:
        f.write(onx.SerializeToString())
    return str(path)


def helper_mlp(path, opset: int = 9, variant: str = "gemm", seed: int = 0, sizes=(18, 24, 16, 3),
               batch: int | None = None, head: str = "Softmax") -> str:
    """A small MLP built with onnx.helper. variant: gemm (transB=1, alpha/beta), gemm_t (transB=0),
    matmul (MatMul+Add), prelu, transA (Transpose + Gemm transA=1), sub (input Sub/Div affine)."""
    rng = np.random.default_rng(seed)
    nodes, inits = [], []
    cur = "x"
    x_shape = [batch, sizes[0]]
    if variant == "sub":
        inits += [numpy_helper.from_array(np.array([250.0] * 17 + [0.0], np.float32), "mu"),
                  numpy_helper.from_array(np.array([250.0] * 17 + [180.0], np.float32), "sd")]
        nodes += [helper.make_node("Sub", [cur, "mu"], ["xc"], name="center"),
                  helper.make_node("Div", ["xc", "sd"], ["xs"], name="scale")]
        cur = "xs"
    else:
        inits.append(numpy_helper.from_array(np.array([1 / 500.0] * 17 + [1 / 360.0], np.float32), "inscale"))
        nodes.append(helper.make_node("Mul", [cur, "inscale"], ["xs"], name="rescale"))
        cur = "xs"
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        W = (rng.standard_normal((b, a)) * np.sqrt(2.0 / a)).astype(np.float32)
        bias = (rng.standard_normal(b) * 0.1).astype(np.float32)
        out = f"z{k}"
        if variant in ("gemm", "prelu"):
            inits += [numpy_helper.from_array(W / 2, f"W{k}"), numpy_helper.from_array(bias / 4, f"b{k}")]
            extra = {"broadcast": 1} if opset < 7 else {}
            nodes.append(helper.make_node("Gemm", [cur, f"W{k}", f"b{k}"], [out], name=f"gemm{k}",
                                          alpha=2.0, beta=4.0, transB=1, **extra))
        elif variant == "gemm_t":
            inits += [numpy_helper.from_array(W.T.copy(), f"W{k}"), numpy_helper.from_array(bias[None, :], f"b{k}")]
            nodes.append(helper.make_node("Gemm", [cur, f"W{k}", f"b{k}"], [out], name=f"gemm{k}"))
        elif variant == "transA":
            inits += [numpy_helper.from_array(W, f"W{k}"), numpy_helper.from_array(bias, f"b{k}")]
            nodes.append(helper.make_node("Transpose", [cur], [f"t{k}"], name=f"tr{k}", perm=[1, 0]))
            nodes.append(helper.make_node("Gemm", [f"t{k}", f"W{k}", f"b{k}"], [out], name=f"gemm{k}",
                                          transA=1, transB=1))
        else:  # matmul
            inits += [numpy_helper.from_array(W.T.copy(), f"W{k}"), numpy_helper.from_array(bias, f"b{k}")]
            nodes.append(helper.make_node("MatMul", [cur, f"W{k}"], [f"m{k}"], name=f"matmul{k}"))
            nodes.append(helper.make_node("Add", [f"m{k}", f"b{k}"], [out], name=f"add{k}"))
        cur = out
        if k < len(sizes) - 2:
            if variant == "prelu":
                inits.append(numpy_helper.from_array(rng.uniform(0.05, 0.4, b).astype(np.float32), f"slope{k}"))
                nodes.append(helper.make_node("PRelu", [cur, f"slope{k}"], [f"h{k}"], name=f"prelu{k}"))
            elif k % 2 == 0:
                nodes.append(helper.make_node("Relu", [cur], [f"h{k}"], name=f"relu{k}"))
            else:
                nodes.append(helper.make_node("LeakyRelu", [cur], [f"h{k}"], name=f"leaky{k}", alpha=0.2291667))
            cur = f"h{k}"
    nodes.append(helper.make_node(head, [cur], ["probs"], name="head", axis=1))
    g_inputs = [helper.make_tensor_value_info("x", TensorProto.FLOAT, x_shape)]
    if opset < 9:  # IR version 3: every initializer is also a graph input
        g_inputs += [helper.make_tensor_value_info(t.name, t.data_type, list(t.dims)) for t in inits]
    g = helper.make_graph(nodes, "mlp", g_inputs,
                          [helper.make_tensor_value_info("probs", TensorProto.FLOAT, [batch, sizes[-1]])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)], producer_name="onnx.helper")
    m.ir_version = 3 if opset < 9 else 7
    onnx.checker.check_model(m)
    onnx.save(m, str(path))
    return str(path)


def expert_rule(X: np.ndarray) -> np.ndarray:
    """A stand-in labeling rule with real decision boundaries: steer toward the goal, avoid near obstacles."""
    phi = X[:, 17]
    y = np.where(phi > 12, 1, np.where(phi < -12, 2, 0))
    front = X[:, 6:11].min(axis=1)
    left_space = X[:, 9:17].mean(axis=1)
    right_space = X[:, 0:8].mean(axis=1)
    blocked = front < 90
    y = np.where(blocked, np.where(left_space >= right_space, 1, 2), y)
    return y


def torch_trained_mlp(path, seed: int = 0, n: int = 12000, epochs: int = 60) -> str:
    """The paper MLP (RReLU, d/500 phi/360 rescale) trained briefly on expert_rule: decision boundaries
    like the real policy's, for agreement figures before the real model exists."""
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    X = random_inputs(n, seed + 7)
    y = expert_rule(X)
    sizes = [18, 64, 128, 64, 32, 8, 3]
    layers: list = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [torch.nn.Linear(a, b), torch.nn.RReLU()]
    body = torch.nn.Sequential(*layers[:-1])

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.body = body
            self.register_buffer("scale", torch.tensor([1 / 500.0] * 17 + [1 / 360.0]))

        def forward(self, x):
            logits = self.body(x * self.scale)
            return torch.softmax(logits, dim=1), logits

    net = Net()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    Xt, yt = torch.tensor(X), torch.tensor(y)
    for _ in range(epochs):
        perm = torch.randperm(n)
        for i in range(0, n, 256):
            idx = perm[i:i + 256]
            opt.zero_grad()
            loss = torch.nn.functional.cross_entropy(net(Xt[idx])[1], yt[idx])
            loss.backward()
            opt.step()
    net.eval()
    torch.onnx.export(net, (torch.zeros(1, 18),), str(path), input_names=["obs"], output_names=["probs", "logits"],
                      dynamic_axes={"obs": {0: "batch"}}, opset_version=17, dynamo=False)
    return str(path)


# --- other sensor layouts and generic MLPs (issue 20) -------------------------------------------

def layout_inputs(layout, n: int, seed: int = 0, n_prev: int = 0) -> np.ndarray:
    """Float-entry inputs over a sensor layout's domain: ranges [0, d_max] (30 % at d_max), phi (-180, 180],
    goal_dist [0, max], then n_prev one-hot blocks (each none/ahead/left/right at random)."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0, layout.d_max_px, size=(n, layout.n_beams))
    d[rng.random(d.shape) < 0.3] = layout.d_max_px
    cols = [d]
    if layout.phi:
        cols.append((180.0 - rng.uniform(0, 360, size=n))[:, None])
    if layout.goal_dist:
        cols.append(rng.uniform(0, layout.goal_dist_max_px, size=(n, 1)))
    for _ in range(n_prev):
        oh = np.zeros((n, 3))
        a = rng.integers(-1, 3, size=n)
        oh[a >= 0, a[a >= 0]] = 1.0
        cols.append(oh)
    return np.concatenate(cols, axis=1).astype(np.float32)


def layout_csv(path, layout, n: int = 1500, seed: int = 1) -> str:
    """A calibration CSV with the layout's sensor columns and a label column."""
    X = layout_inputs(layout, n, seed)
    hdr = ",".join(layout.sensor_columns() + ["label"])
    with open(path, "w") as f:
        f.write(hdr + "\n" + "\n".join(",".join(f"{v:.3f}" for v in x) + ",0" for x in X) + "\n")
    return str(path)


def layout_mlp(path, layout, n_prev: int = 0, hidden=(24, 16), seed: int = 0, metadata: bool = True) -> str:
    """A random-weight nav MLP for a sensor layout (onnx.helper): the input rescale d / d_max, phi / 360,
    goal_dist / max as a Mul, Gemm+Relu layers, a Softmax head; metadata sensor_layout / n_prev /
    input_columns as training.onnx_export writes them (export/contract.py)."""
    import json

    from export.contract import input_columns

    n_in = layout.n_sensors + 3 * n_prev
    scale = [1.0 / layout.d_max_px] * layout.n_beams + ([1 / 360.0] if layout.phi else []) + \
        ([1.0 / layout.goal_dist_max_px] if layout.goal_dist else []) + [1.0] * (3 * n_prev)
    rng = np.random.default_rng(seed)
    sizes = (n_in, *hidden, 3)
    inits = [numpy_helper.from_array(np.array(scale, np.float32), "inscale")]
    nodes = [helper.make_node("Mul", ["obs", "inscale"], ["xs"], name="rescale")]
    cur = "xs"
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        W = (rng.standard_normal((b, a)) * np.sqrt(2.0 / a)).astype(np.float32)
        inits += [numpy_helper.from_array(W, f"W{k}"),
                  numpy_helper.from_array((rng.standard_normal(b) * 0.1).astype(np.float32), f"b{k}")]
        nodes.append(helper.make_node("Gemm", [cur, f"W{k}", f"b{k}"], [f"z{k}"], name=f"gemm{k}", transB=1))
        cur = f"z{k}"
        if k < len(sizes) - 2:
            nodes.append(helper.make_node("Relu", [cur], [f"h{k}"], name=f"relu{k}"))
            cur = f"h{k}"
    nodes.append(helper.make_node("Softmax", [cur], ["probs"], name="head", axis=1))
    g = helper.make_graph(nodes, "nav", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [None, n_in])],
                          [helper.make_tensor_value_info("probs", TensorProto.FLOAT, [None, 3])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)], producer_name="onnx.helper")
    m.ir_version = 7
    if metadata:
        helper.set_model_props(m, {"sensor_layout": layout.to_json(), "n_prev": str(n_prev),
                                   "input_columns": json.dumps(input_columns(n_prev, layout)), "n_inputs": str(n_in)})
    onnx.checker.check_model(m)
    onnx.save(m, str(path))
    return str(path)


def generic_data(n_in: int, n: int, seed: int = 0) -> np.ndarray:
    """Inputs of a generic model: features on different scales and offsets (the per-input domain matters)."""
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.uniform(-2, 2, n_in)
    off = rng.uniform(-3, 3, n_in) * scale
    return (rng.standard_normal((n, n_in)) * scale + off).astype(np.float32)


def generic_mlp(path, sizes=(6, 16, 2), seed: int = 0, head: str | None = "Softmax",
                X: np.ndarray | None = None) -> str:
    """A small generic MLP (no navigation metadata) with onnx.helper: per-input standardization
    (Sub, Div by the data's mean / std), Gemm + Relu hidden layers, [Softmax]; random weights."""
    rng = np.random.default_rng(seed)
    X = generic_data(sizes[0], 2000, seed + 1) if X is None else X
    mu, sd = X.mean(axis=0).astype(np.float32), X.std(axis=0).astype(np.float32)
    inits = [numpy_helper.from_array(mu, "mu"), numpy_helper.from_array(sd, "sd")]
    nodes = [helper.make_node("Sub", ["x", "mu"], ["xc"], name="center"),
             helper.make_node("Div", ["xc", "sd"], ["xs"], name="scale")]
    cur = "xs"
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        W = (rng.standard_normal((b, a)) * np.sqrt(2.0 / a)).astype(np.float32)
        inits += [numpy_helper.from_array(W, f"W{k}"),
                  numpy_helper.from_array((rng.standard_normal(b) * 0.1).astype(np.float32), f"b{k}")]
        nodes.append(helper.make_node("Gemm", [cur, f"W{k}", f"b{k}"], [f"z{k}"], name=f"gemm{k}", transB=1))
        cur = f"z{k}"
        if k < len(sizes) - 2:
            nodes.append(helper.make_node("Relu", [cur], [f"h{k}"], name=f"relu{k}"))
            cur = f"h{k}"
    out = "logits"
    if head:
        nodes.append(helper.make_node(head, [cur], ["probs"], name="head", axis=1))
        out = "probs"
    else:
        nodes.append(helper.make_node("Identity", [cur], ["logits"], name="out"))
    g = helper.make_graph(nodes, "generic", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, sizes[0]])],
                          [helper.make_tensor_value_info(out, TensorProto.FLOAT, [None, sizes[-1]])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)], producer_name="onnx.helper")
    m.ir_version = 7
    onnx.checker.check_model(m)
    onnx.save(m, str(path))
    return str(path)


def write_generic_csv(path, X: np.ndarray, header: bool = True, label: np.ndarray | None = None) -> str:
    """Calibration CSV of a generic model: numeric columns x0..x{n-1}, [header], [trailing label]."""
    n = X.shape[1]
    lines = [",".join([f"x{i}" for i in range(n)] + (["label"] if label is not None else []))] if header else []
    for r, x in enumerate(X):
        lines.append(",".join(repr(float(v)) for v in x) + (f",{int(label[r])}" if label is not None else ""))
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return str(path)


def policy_builder(d, models: dict, calib: str):
    """build(dtype, k) -> host_sim.binding.Policy of models[k] exported as dtype into d (once per pair)."""
    from export.build import export
    from host_sim.binding import Policy

    cache: dict = {}

    def build(dtype: str, k: int):
        if (dtype, k) not in cache:
            out = d / f"fw_k{k}_{dtype}"
            export(models[k], dtype, "double", calib, out, eval_tool=False)
            cache[dtype, k] = Policy(out)
        return cache[dtype, k]

    return build
