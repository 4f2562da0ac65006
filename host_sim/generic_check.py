"""make generic-check: three MLPs that are not navigation policies, through the generic contract.

    python -m host_sim.generic_check [--out build/generic] [--n 20000] [--dtype int8,int16,float32]

Writes under --out, per model, the ONNX file, its calibration CSV and one firmware set per dtype
(python -m export --contract auto, which picks the generic contract for all three), then checks
each set and prints one table:

  mlp6     6 inputs -> 2 outputs: a 6-16-2 ReLU MLP trained here with numpy (full-batch gradient
           descent, seed 0) on a seeded two-class problem, written with onnx.helper (standardizing
           Sub / Div, Gemm, Relu, Gemm, Softmax)
  sklearn  scikit-learn MLPClassifier (hidden 64, 32, ReLU) on make_classification(40 features, 5
           classes, random_state 0), converted by skl2onnx (zipmap off: outputs label + probabilities;
           the export compiles the probabilities, the ArgMax label branch is left out)
  gemm     the ONNX backend test data's single Gemm of 10 inputs and 8 outputs (transB=1, alpha = beta
           = 1), onnx/backend/test/data/pytorch-converted/test_Linear of the installed onnx package:
           its weights are initializers that the graph also lists as inputs (IR 3) and its batch is
           fixed at 4; written here as the same node and initializers with a dynamic batch and the
           initializers out of the input list (so onnxruntime treats them as constants), at opset 13 (its
           opset 6, which onnxruntime has no Gemm kernel for; the `broadcast` attribute dropped, implicit
           since opset 7). The installed
           wheel ships no data/node/test_gemm_* folders. Calibration: the test's input_0.pb rows and
           2000 seeded N(0, 1) rows; its output_0.pb is compared as well.

Figures per model and dtype: C vs emulator mismatches (integer builds: host_sim.parity tier 1 over the
generic domain's edge cases, calibration rows, uniform and full-int16 raw vectors, NaN / inf / out of
range floats; must be 0), C vs onnxruntime on calibration rows and random in-range inputs (argmax
agreement; max abs difference of the outputs: probabilities, or for the Gemm its outputs, int builds as
out * POLICY_OUT_SCALE), float32 vs onnxruntime within tier 4's tolerance (host_sim.parity), and the
footprint line of the generated header. Exit status 1 when a C vs emulator mismatch or a tier-4 miss
occurs, else 0; the figures also go to <out>/generic_check.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from export.build import export
from host_sim import parity
from host_sim.binding import Policy

REPO = Path(__file__).resolve().parent.parent
ONNX_GEMM_TEST = Path(onnx.__file__).parent / "backend/test/data/pytorch-converted/test_Linear"


def _save(m: onnx.ModelProto, path: Path) -> str:
    onnx.checker.check_model(m)
    onnx.save(m, str(path))
    return str(path)


def write_csv(path: Path, X: np.ndarray, y: np.ndarray | None = None) -> str:
    """Calibration CSV: header x0..x{n-1}[,label], then the rows (repr of each float: exact)."""
    cols = [f"x{i}" for i in range(X.shape[1])] + (["label"] if y is not None else [])
    lines = [",".join(cols)] + [",".join(repr(float(v)) for v in x) + (f",{int(y[r])}" if y is not None else "")
                                for r, x in enumerate(X)]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def build_mlp6(d: Path, seed: int = 0) -> tuple[str, str, np.ndarray]:
    """6-16-2 ReLU MLP trained with numpy on a seeded two-class problem (a ring in two features, a
    linear rule in two others, two noise features; features on scales 0.01..100)."""
    rng = np.random.default_rng(seed)
    n = 4000
    Z = rng.standard_normal((n, 6))
    y = ((Z[:, 0] ** 2 + Z[:, 1] ** 2 > 1.4) ^ (Z[:, 2] - 0.5 * Z[:, 3] > 0.3)).astype(np.int64)
    scale = np.array([0.01, 1.0, 100.0, 5.0, 0.2, 30.0])
    off = np.array([0.5, -2.0, 300.0, 0.0, 1.0, -40.0])
    X = (Z * scale + off).astype(np.float32)
    mu, sd = X.mean(axis=0), X.std(axis=0)
    Xs = (X - mu) / sd
    W1 = rng.standard_normal((16, 6)) * np.sqrt(2 / 6)
    b1 = np.zeros(16)
    W2 = rng.standard_normal((2, 16)) * np.sqrt(2 / 16)
    b2 = np.zeros(2)
    Y = np.eye(2)[y]
    for _ in range(1500):  # full-batch gradient descent on the softmax cross-entropy
        h = np.maximum(Xs @ W1.T + b1, 0)
        z = h @ W2.T + b2
        p = np.exp(z - z.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        g = (p - Y) / n
        gW2, gb2 = g.T @ h, g.sum(axis=0)
        gh = (g @ W2) * (h > 0)
        gW1, gb1 = gh.T @ Xs, gh.sum(axis=0)
        for P, G in ((W1, gW1), (b1, gb1), (W2, gW2), (b2, gb2)):
            P -= 0.5 * G
    f32 = np.float32
    inits = [numpy_helper.from_array(mu.astype(f32), "mu"), numpy_helper.from_array(sd.astype(f32), "sd"),
             numpy_helper.from_array(W1.astype(f32), "W1"), numpy_helper.from_array(b1.astype(f32), "b1"),
             numpy_helper.from_array(W2.astype(f32), "W2"), numpy_helper.from_array(b2.astype(f32), "b2")]
    nodes = [helper.make_node("Sub", ["x", "mu"], ["xc"], name="center"),
             helper.make_node("Div", ["xc", "sd"], ["xs"], name="standardize"),
             helper.make_node("Gemm", ["xs", "W1", "b1"], ["z1"], name="fc1", transB=1),
             helper.make_node("Relu", ["z1"], ["h1"], name="relu1"),
             helper.make_node("Gemm", ["h1", "W2", "b2"], ["logits"], name="fc2", transB=1),
             helper.make_node("Softmax", ["logits"], ["probs"], name="head", axis=1)]
    g = helper.make_graph(nodes, "mlp6", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, 6])],
                          [helper.make_tensor_value_info("probs", TensorProto.FLOAT, [None, 2]),
                           helper.make_tensor_value_info("logits", TensorProto.FLOAT, [None, 2])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)], producer_name="navpolicy generic_check")
    m.ir_version = 8
    return _save(m, d / "model.onnx"), write_csv(d / "calib.csv", X[:2000], y[:2000]), X[2000:]


def build_sklearn(d: Path, seed: int = 0) -> tuple[str, str, np.ndarray]:
    """MLPClassifier (64, 32) on make_classification(n_features=40, n_classes=5, random_state=seed)."""
    import warnings

    from sklearn.datasets import make_classification
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPClassifier
    from skl2onnx import to_onnx

    X, y = make_classification(n_samples=6000, n_features=40, n_informative=24, n_redundant=8, n_classes=5,
                               n_clusters_per_class=2, random_state=seed)
    X = X.astype(np.float32)
    clf = MLPClassifier(hidden_layer_sizes=(64, 32), max_iter=200, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        clf.fit(X[:4000], y[:4000])
    onx = to_onnx(clf, X[:1], options={id(clf): {"zipmap": False}}, target_opset={"": 17, "ai.onnx.ml": 3})
    path = d / "model.onnx"
    path.write_bytes(onx.SerializeToString())
    return str(path), write_csv(d / "calib.csv", X[:4000], y[:4000]), X[4000:]


def build_gemm(d: Path, seed: int = 0) -> tuple[str, str, np.ndarray]:
    """The ONNX test data's Gemm 10 -> 8 (test_Linear) with a dynamic batch; calibration rows: its test
    input and 2000 seeded N(0, 1) rows. Returns the held-out random rows as the third item."""
    src = onnx.load(str(ONNX_GEMM_TEST / "model.onnx"))
    init_names = {i.name for i in src.graph.initializer}
    node = src.graph.node[0]
    if node.op_type != "Gemm" or len(src.graph.node) != 1:
        raise SystemExit(f"{ONNX_GEMM_TEST}/model.onnx: expected one Gemm node, found {[n.op_type for n in src.graph.node]}")
    data_in = [i for i in src.graph.input if i.name not in init_names][0]
    n_in = data_in.type.tensor_type.shape.dim[-1].dim_value
    n_out = src.graph.output[0].type.tensor_type.shape.dim[-1].dim_value
    attrs = [x for x in node.attribute if x.name != "broadcast"]  # opset 6's attribute, implicit since opset 7
    node = helper.make_node("Gemm", list(node.input), list(node.output), name=node.name or "gemm")
    node.attribute.extend(attrs)
    g = helper.make_graph([node], "gemm_10x8",
                          [helper.make_tensor_value_info(data_in.name, TensorProto.FLOAT, [None, n_in])],
                          [helper.make_tensor_value_info(src.graph.output[0].name, TensorProto.FLOAT, [None, n_out])],
                          list(src.graph.initializer))
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)],
                          producer_name="onnx backend test data test_Linear")
    m.ir_version = 7  # initializers need not be graph inputs
    x0 = numpy_helper.to_array(onnx.load_tensor(str(ONNX_GEMM_TEST / "test_data_set_0/input_0.pb")))
    rng = np.random.default_rng(seed)
    X = np.concatenate([x0, rng.standard_normal((2000, n_in))]).astype(np.float32)
    return _save(m, d / "model.onnx"), write_csv(d / "calib.csv", X), rng.standard_normal((2000, n_in)).astype(np.float32)


MODELS = {"mlp6": build_mlp6, "sklearn": build_sklearn, "gemm": build_gemm}


def footprint(fw: Path) -> str:
    for line in (fw / "policy_weights.h").read_text().splitlines():
        if line.startswith(" * footprint:"):
            return line[len(" * footprint: "):]
    return "?"


def outputs_vs_ort(pol: Policy, ort: parity.OrtModel, X: np.ndarray) -> dict:
    """C (float entry) vs onnxruntime on X: argmax agreement and the max abs difference of the model's
    main output (probabilities for a softmax head, else the outputs themselves)."""
    p_o, z_o = ort.run(X)
    a_c, o_c = pol.forward_f32(X)
    out_c = o_c.astype(np.float64) * (1.0 if pol.is_float else pol.out_scale)
    if ort.head == "none":
        main_c, main_o, what = out_c, z_o, "outputs"
    else:
        main_c, main_o, what = parity.softmax(out_c), p_o, "probabilities"
    a_o = np.argmax(z_o if z_o is not None else p_o, axis=1)
    return {"n": int(len(X)), "argmax_agreement": float(np.mean(a_c == a_o)),
            "max_abs_diff": float(np.abs(main_c - main_o).max()), "compared": what}


def check_model(name: str, d: Path, dtypes: list[str], n: int, seed: int, log=print) -> dict:
    d.mkdir(parents=True, exist_ok=True)
    model, calib, held = MODELS[name](d, seed)
    res: dict = {"model": model, "calib": calib, "dtypes": {}}
    ort = None
    for dt in dtypes:
        fw = d / "fw" / dt
        qm = export(model, dt, "double", calib, fw, contract="auto")
        pol = Policy(fw)
        if ort is None:
            ort = parity.OrtModel(Path(model), pol.qm)
        rng = np.random.default_rng([seed, 1])
        data_X = parity.generic_data(pol, None, calib)
        raw_sets, f32_sets, sets2 = parity.domain_tier_sets(pol, data_X, n, rng)
        r: dict = {"contract": qm.get("kind", "nav"), "footprint": footprint(fw),
                   "weight_bytes": int(pol.header["POLICY_WEIGHT_BYTES"]),
                   "scratch_bytes": int(pol.header["POLICY_SCRATCH_BYTES"])}
        if dt != "float32":
            t1 = parity.tier1(pol, raw_sets, f32_sets, None)
            r["c_vs_emulator"] = {"n": t1["n"], "mismatches": t1["mismatches"]}
        r["c_vs_onnxruntime"] = {k: outputs_vs_ort(pol, ort, v) for k, v in sets2.items()}
        # held-out rows of the model's own data: may leave the calibrated domain and then are clamped
        r["c_vs_onnxruntime"]["held-out rows"] = outputs_vs_ort(pol, ort, held)
        r["c_vs_onnxruntime"]["held-out rows"]["sanitized"] = int(pol.raw_from_f32(held)[1].sum())
        if dt == "float32":  # tier 4 on the in-domain sets (calibration rows, uniform in [lo, hi])
            t4 = parity.tier4(pol, ort, np.concatenate(list(sets2.values())))
            r["tier4"] = {k: t4[k] for k in ("n", "prob_max_abs", "argmax_agreement", "ok")}
            if "logit_max_abs" in t4:
                r["tier4"]["logit_max_abs"] = t4["logit_max_abs"]
        if name == "gemm":  # the test's own expected output
            x0 = numpy_helper.to_array(onnx.load_tensor(str(ONNX_GEMM_TEST / "test_data_set_0/input_0.pb")))
            y0 = numpy_helper.to_array(onnx.load_tensor(str(ONNX_GEMM_TEST / "test_data_set_0/output_0.pb")))
            _, o = pol.forward_f32(x0)
            got = o.astype(np.float64) * (1.0 if pol.is_float else pol.out_scale)
            r["vs_output_0_pb"] = {"n": int(len(x0)), "max_abs_diff": float(np.abs(got - y0).max())}
        res["dtypes"][dt] = r
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host_sim.generic_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(REPO / "build/generic"), help="output folder (default %(default)s)")
    ap.add_argument("--n", type=int, default=20000, help="C vs emulator vectors per set (default %(default)s)")
    ap.add_argument("--dtype", default="int8,int16,float32", help="comma list (default %(default)s)")
    ap.add_argument("--models", default=",".join(MODELS), help=f"comma list of {', '.join(MODELS)}")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    dtypes = [x.strip() for x in a.dtype.split(",") if x.strip()]
    names = [x.strip() for x in a.models.split(",") if x.strip()]
    for nm in names:
        if nm not in MODELS:
            ap.error(f"--models: {nm!r} is not one of {', '.join(MODELS)}")
    for dt in dtypes:
        if dt not in ("int8", "int16", "float32"):
            ap.error(f"--dtype {dt!r} is not int8, int16 or float32")
    out = Path(a.out)
    t0 = time.time()
    report, ok = {}, True
    hdr = (f"{'model':<9}{'dtype':<9}{'C vs emulator':<22}C vs onnxruntime per set: argmax agreement, max |d| of the "
           "outputs (probabilities; gemm: outputs)")
    print(hdr)
    print("-" * 150)
    for nm in names:
        r = check_model(nm, out / nm, dtypes, a.n, a.seed)
        report[nm] = r
        for dt, x in r["dtypes"].items():
            ce = x.get("c_vs_emulator")
            em = "-" if ce is None else f"{ce['mismatches']} / {ce['n']}"
            ok &= ce is None or ce["mismatches"] == 0
            ort = "; ".join(f"{k.split(' ')[0]} {v['argmax_agreement'] * 100:.2f}% {v['max_abs_diff']:.2e}"
                            + (f" ({v['sanitized']} clamped)" if v.get("sanitized") else "")
                            for k, v in x["c_vs_onnxruntime"].items())
            if "tier4" in x:
                ok &= x["tier4"]["ok"]
                ort += f"; tier 4 {'OK' if x['tier4']['ok'] else 'NOT OK'}"
            if "vs_output_0_pb" in x:
                ort += f"; output_0.pb {x['vs_output_0_pb']['max_abs_diff']:.2e}"
            print(f"{nm:<9}{dt:<9}{em:<22}{ort}\n{'':<40}footprint: {x['footprint']}")
    (out / "generic_check.json").write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    print(f"generic-check: {'OK' if ok else 'NOT OK'} in {time.time() - t0:.1f} s; wrote {out / 'generic_check.json'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
