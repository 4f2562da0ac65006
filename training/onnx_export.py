"""Export policy.pt to ONNX (the handoff to export/ and other tools) and check it against torch.

    python -m training.onnx_export --model build/model/policy.pt --out build/model/policy.onnx

Graph (legacy exporter, opset 17, weights inline, eval mode), the same for every n_prev = k:
    obs (N, n + 3k) float32 raw units (+ one-hots; n = the sensor layout's inputs, 18 for the paper's) -> Mul(input_scale) -> [Gemm, LeakyRelu] x depth
        -> Gemm -> logits (N, 3) -> Softmax -> probs (N, 3)
Outputs in this order: probs, logits. N is a dynamic batch dimension. metadata_props (strings,
JSON for lists) describe the input for every k: n_prev, input_columns (training.model.input_columns:
d1..dN [, phi] [, goal_dist], prev<j>_ahead/left/right), labels, input_rescale_float32, d_max,
phi_scale, n_beams, beam_angles_deg, and sensor_layout: the layout's JSON (world.config.SensorLayout
to_json: n_beams, fov_deg, beam_angles_deg, d_max_px, phi, goal_dist, goal_dist_max_px), which the
other keys agree with; a model without sensor_layout is of the paper's layout (build_metadata).
export/onnx_reader.py checks n_prev and input_columns against the input width.

Check (before the file appears): onnxruntime on the test set saved by training (test.csv
next to the checkpoint, with the memory columns for k > 0, sha256 checked against the
checkpoint) must give the same argmax as torch on every row and max |probs_ort - probs_torch|
<= 1e-5. Otherwise the export fails with exit code 3, prints the numbers, and leaves no file
behind. The figures are printed and stored in metrics.json (key "onnx") next to the checkpoint.

    export_seeded(out, n_prev=1, seed=1)   an untrained net of the deployed shape (training.model.seeded_net),
                                           checked on 500 seeded random rows: firmware images without a trained model
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import onnx
import torch

from world.config import N_ACTIONS, PAPER_LAYOUT, PHI_SCALE
from training.dataset import read_csv
from world.fileio import atomic_write_text, sha256_file
from training.model import PolicyNet, PolicyWithProbs, load_checkpoint, memory_features, seeded_net, weights_sha256

OPSET = 17
PROBS_ATOL = 1e-5
INPUT_NAME = "obs"
OUTPUT_NAMES = ("probs", "logits")
METADATA_VERSION = 1


class ExportCheckError(RuntimeError):
    """onnxruntime and torch disagree beyond the tolerance; the message has the numbers."""


def export_bytes(model: PolicyNet, opset: int = OPSET) -> bytes:
    """Serialize `model` (eval mode) to ONNX bytes with a dynamic batch dimension."""
    model.eval()
    wrapper = PolicyWithProbs(model).eval()
    dummy = torch.zeros(2, model.config.n_inputs, dtype=torch.float32)
    buf = io.BytesIO()
    dyn = {INPUT_NAME: {0: "N"}, **{name: {0: "N"} for name in OUTPUT_NAMES}}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the legacy exporter is chosen on purpose (RReLU)
        torch.onnx.export(
            wrapper, (dummy,), buf, input_names=[INPUT_NAME], output_names=list(OUTPUT_NAMES),
            dynamic_axes=dyn, opset_version=opset, do_constant_folding=True, dynamo=False,
        )
    return buf.getvalue()


def build_metadata(model: PolicyNet, ckpt: dict[str, Any]) -> dict[str, str]:
    """metadata_props for the firmware side: all values are strings (JSON for lists and dicts)."""
    cfg = model.config
    scale = model.input_scale.numpy()
    summary = ckpt.get("summary", {})
    slope = cfg.eval_negative_slope
    L = cfg.layout
    units = (f"d1..d{L.n_beams}: px (1 px = 1 cm), 0..d_max; " + ("phi: degrees in (-180, 180]; " if L.phi else "")
             + (f"goal_dist: px, 0..{L.goal_dist_max_px:g} (clamped); " if L.goal_dist else ""))
    if L == PAPER_LAYOUT:
        order = "d1 rightmost (-90 deg) .. d9 ahead .. d17 leftmost (+90 deg), relative to the heading"
    else:
        order = (f"d1 rightmost ({L.beam_angles_deg[0]:+g} deg) .. d{L.n_beams} leftmost ({L.beam_angles_deg[-1]:+g} deg), "
                 "ascending angles relative to the heading (beam_angles_deg)")
    meta: dict[str, Any] = {
        "navpolicy.metadata_version": METADATA_VERSION,
        "input_name": INPUT_NAME,
        "n_prev": cfg.n_prev,
        "n_inputs": cfg.n_inputs,
        "input_columns": cfg.input_columns,
        "input_units": units + "prev<j>_<label>: one-hot of the action a_(t-j) (all 0: none yet)",
        "phi_convention": "signed angle from heading to goal, positive = goal to the left (counter-clockwise, y up)",
        "n_beams": L.n_beams,
        "beam_angles_deg": [float(a) for a in L.beam_angles_deg],
        "beam_order": order,
        "sensor_layout": L.to_json(),
        "d_max": float(cfg.d_max),
        "phi_scale": float(cfg.phi_scale),
        "input_rescale": "x = obs * input_rescale_float32 (eq. 10: d_i / d_max, phi / phi_scale, "
                         + ("goal_dist / goal_dist_max_px, " if L.goal_dist else "") + "1 for the one-hots), first node of the graph",
        "input_rescale_float32": [float(v) for v in scale],
        "output_names": list(OUTPUT_NAMES),
        "labels": list(cfg.labels),
        "label_ids": {name: i for i, name in enumerate(cfg.labels)},
        "decision": "argmax(logits) == argmax(probs); ties -> lowest index",
        "hidden": list(cfg.hidden),
        "activation": cfg.activation,
        "activation_eval_negative_slope": "learned (PReLU)" if slope is None else repr(float(slope)),
        "rrelu_lower_upper": [cfg.rrelu_lower, cfg.rrelu_upper],
        "seed": ckpt.get("seed"),
        "preset": ckpt.get("preset"),
        "train_accuracy": summary.get("train_accuracy"),
        "test_accuracy": summary.get("test_accuracy"),
        "val_accuracy": summary.get("val_accuracy"),
        "epochs": summary.get("epochs"),
        "data_sha256": ckpt.get("data", {}).get("sha256"),
        "data_n_rows": ckpt.get("data", {}).get("n_rows"),
        "test_csv_sha256": ckpt.get("test_csv_sha256"),
        "n_test": len(ckpt.get("split", {}).get("test", [])),
        "shield": ckpt.get("shield"),
        "weights_sha256": weights_sha256(model),
        "torch_version": str(torch.__version__),
        "opset": OPSET,
    }
    goal_input = (ckpt.get("train_config") or {}).get("goal_input", "goal")
    if goal_input != "goal":  # phi / goal_dist point at a route subgoal (training.train --goal-input); absent: the goal
        meta["goal_input"] = goal_input
    if cfg.phi_scale != PHI_SCALE:
        meta["warning"] = f"phi_scale differs from world.config ({PHI_SCALE})"
    return {k: (v if isinstance(v, str) else json.dumps(v)) for k, v in meta.items()}


def add_metadata(model_bytes: bytes, meta: dict[str, str], doc: str) -> onnx.ModelProto:
    m = onnx.load_from_string(model_bytes)
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    m.producer_name = "navpolicy.training.onnx_export"
    m.doc_string = doc
    m.graph.name = "navpolicy_policy"
    return m


def run_onnxruntime(model_bytes: bytes, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """-> (probs, logits) from onnxruntime, single-threaded CPU."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(model_bytes, sess_options=so, providers=["CPUExecutionProvider"])
    probs, logits = sess.run(list(OUTPUT_NAMES), {INPUT_NAME: np.ascontiguousarray(X, dtype=np.float32)})
    return probs, logits


def compare(torch_probs: np.ndarray, torch_logits: np.ndarray, ort_probs: np.ndarray, ort_logits: np.ndarray,
            atol: float = PROBS_ATOL) -> dict[str, Any]:
    """Figures of ort vs torch; raises ExportCheckError if an argmax differs or max |probs diff| > atol."""
    if ort_probs.shape != torch_probs.shape or ort_logits.shape != torch_logits.shape:
        raise ExportCheckError(f"output shapes differ: ort probs {ort_probs.shape} logits {ort_logits.shape}, "
                               f"torch {torch_probs.shape} {torch_logits.shape}")
    dp = np.abs(ort_probs.astype(np.float64) - torch_probs.astype(np.float64))
    dl = np.abs(ort_logits.astype(np.float64) - torch_logits.astype(np.float64))
    a_t = torch_probs.argmax(axis=1)
    a_o = ort_probs.argmax(axis=1)
    a_ol = ort_logits.argmax(axis=1)
    bad = np.flatnonzero((a_t != a_o) | (a_t != a_ol))
    fig = {
        "n_rows": int(len(a_t)),
        "argmax_agree": int(len(a_t) - len(bad)),
        "argmax_agreement": float(1.0 - len(bad) / max(1, len(a_t))),
        "max_abs_probs_diff": float(dp.max()) if dp.size else 0.0,
        "max_abs_logits_diff": float(dl.max()) if dl.size else 0.0,
        "mean_abs_probs_diff": float(dp.mean()) if dp.size else 0.0,
        "probs_atol": atol,
    }
    if len(bad) or not fig["max_abs_probs_diff"] <= atol:
        first = ""
        if len(bad):
            i = int(bad[0])
            first = (f"; first disagreeing row {i}: torch probs {torch_probs[i].tolist()} argmax {int(a_t[i])}, "
                     f"ort probs {ort_probs[i].tolist()} argmax {int(a_o[i])}")
        i = int(dp.max(axis=1).argmax()) if dp.size else 0
        raise ExportCheckError(
            f"onnxruntime vs torch: argmax differs on {len(bad)} of {len(a_t)} rows, "
            f"max |probs diff| {fig['max_abs_probs_diff']:.3g} (row {i}, tolerance {atol:g}), "
            f"max |logits diff| {fig['max_abs_logits_diff']:.3g}{first}"
        )
    return fig


def check_graph(m: onnx.ModelProto) -> None:
    """checker + the interface the firmware side relies on; raises ExportCheckError naming what is off."""
    onnx.checker.check_model(m, full_check=True)
    ins = [i.name for i in m.graph.input]
    outs = [o.name for o in m.graph.output]
    if ins != [INPUT_NAME] or outs != list(OUTPUT_NAMES):
        raise ExportCheckError(f"graph inputs {ins} / outputs {outs}, expected [{INPUT_NAME}] / {list(OUTPUT_NAMES)}")
    first = m.graph.node[0].op_type if m.graph.node else None
    if first not in ("Mul", "Div"):
        raise ExportCheckError(f"first node is {first}, expected the input rescale Mul")
    if any(t.data_location == onnx.TensorProto.EXTERNAL for t in m.graph.initializer):
        raise ExportCheckError("an initializer uses external data; weights must be inline")


def export_model(model: PolicyNet, ckpt: dict[str, Any], out_path: str | os.PathLike, X: np.ndarray,
                 y: np.ndarray | None = None, atol: float = PROBS_ATOL) -> dict[str, Any]:
    """Export `model` with the metadata of `ckpt`, check it against torch on the inputs X (N, 18 + 3k)
    and write it atomically. -> the agreement figures. Raises ExportCheckError (no file written)."""
    out_path = Path(out_path)
    model.eval()
    X = np.ascontiguousarray(X, dtype=np.float32)
    if X.ndim != 2 or X.shape[1] != model.config.n_inputs:
        raise ExportCheckError(f"check rows have shape {X.shape}, the model takes {model.config.n_inputs} inputs")
    meta = build_metadata(model, ckpt)
    k = model.config.n_prev
    L = model.config.layout
    doc = (f"navpolicy policy: obs float32 [N,{model.config.n_inputs}] raw units (d1..d{L.n_beams} px"
           + (", phi deg" if L.phi else "") + (", goal_dist px" if L.goal_dist else "")
           + (f", {k} one-hot block(s) of the previous actions" if k else "")
           + ") -> probs [N,3], logits [N,3]; labels ahead/left/right. See metadata_props.")
    m = add_metadata(export_bytes(model), meta, doc)
    check_graph(m)
    blob = m.SerializeToString()
    with torch.no_grad():
        t_logits = model(torch.from_numpy(X)).numpy()
        t_probs = torch.softmax(torch.from_numpy(t_logits), dim=1).numpy()
    o_probs, o_logits = run_onnxruntime(blob, X)
    fig = compare(t_probs, t_logits, o_probs, o_logits, atol=atol)  # raises before anything is written
    fig["onnx_sha256"] = hashlib.sha256(blob).hexdigest()
    fig["onnx_path"] = str(out_path)
    fig["opset"] = OPSET
    fig["n_prev"] = k
    fig["n_inputs"] = model.config.n_inputs
    fig["input_columns"] = model.config.input_columns
    if y is not None:
        fig["torch_test_accuracy"] = float((t_probs.argmax(1) == y).mean())
        fig["ort_test_accuracy"] = float((o_probs.argmax(1) == y).mean())
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(blob)
        os.replace(tmp, out_path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return fig


def export(model_path: str | os.PathLike, out_path: str | os.PathLike, test_csv: str | os.PathLike | None = None,
           metrics_path: str | os.PathLike | None = None, atol: float = PROBS_ATOL, verbose: bool = True) -> dict[str, Any]:
    """Export policy.pt (any n_prev), check it on its test set and write it atomically. -> the agreement
    figures. Raises ExportCheckError (no file written)."""
    model_path, out_path = Path(model_path), Path(out_path)
    model, ckpt = load_checkpoint(model_path)
    test_csv = Path(test_csv) if test_csv is not None else model_path.with_name("test.csv")
    data = read_csv(test_csv, n_prev=model.config.n_prev, layout=model.config.layout)
    want = ckpt.get("test_csv_sha256")
    got = sha256_file(test_csv)
    if want is not None and got != want:
        raise ExportCheckError(f"{test_csv}: sha256 {got[:12]}... is not the test set of {model_path} ({want[:12]}...); "
                               f"retrain (make train) or pass --test-csv")
    fig = export_model(model, ckpt, out_path, data.X, data.y, atol=atol)
    fig["test_csv"] = str(test_csv)
    mp = Path(metrics_path) if metrics_path is not None else model_path.with_name("metrics.json")
    if mp.is_file():
        metrics = json.loads(mp.read_text())
        metrics["onnx"] = fig
        atomic_write_text(mp, json.dumps(metrics, indent=1) + "\n")
    if verbose:
        print(
            f"onnx_export: wrote {out_path} ({fig['n_inputs']} inputs, n_prev {fig['n_prev']}, opset {OPSET}, sha256 "
            f"{fig['onnx_sha256'][:12]}); ort vs torch on {fig['n_rows']} test rows ({test_csv}): argmax agree "
            f"{fig['argmax_agree']}/{fig['n_rows']}, max |probs diff| {fig['max_abs_probs_diff']:.3g} (tol {atol:g}), "
            f"max |logits diff| {fig['max_abs_logits_diff']:.3g}; "
            f"test accuracy torch {fig['torch_test_accuracy']:.4f} ort {fig['ort_test_accuracy']:.4f}"
        )
    return fig


def export_seeded(out: str | os.PathLike, n_prev: int = 1, seed: int = 1,
                  hidden: Sequence[int] | None = None) -> dict[str, Any]:
    """training.model.seeded_net(n_prev, seed, hidden) -> ONNX at out, checked by onnxruntime on 500
    seeded random rows (uniform ranges and phi, random histories). Same seed, same bytes."""
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    L = PAPER_LAYOUT  # seeded_net's
    obs = np.c_[rng.uniform(0, L.d_max_px, (500, L.n_beams)), rng.uniform(-180, 180, (500, 1))]
    X = memory_features(obs, rng.integers(-1, N_ACTIONS, (500, max(n_prev, 1))), n_prev)
    net = seeded_net(n_prev, seed, hidden)
    return export_model(net, {"preset": "seeded (untrained)", "seed": seed}, out, X)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.onnx_export", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--model", default="build/model/policy.pt", help="checkpoint written by training.train")
    ap.add_argument("--out", default="build/model/policy.onnx", help="ONNX file to write")
    ap.add_argument("--test-csv", default=None, help="rows for the ort-vs-torch check (default: test.csv next to --model)")
    ap.add_argument("--metrics", default=None, help="metrics.json to add the figures to (default: next to --model, if present)")
    ap.add_argument("--atol", type=float, default=PROBS_ATOL, help="max |probs diff| allowed between onnxruntime and torch")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        export(a.model, a.out, a.test_csv, a.metrics, atol=a.atol)
    except ExportCheckError as e:
        print(f"onnx_export: FAILED, nothing written to {a.out}: {e}", file=sys.stderr)
        return 3
    except (ValueError, onnx.checker.ValidationError) as e:
        print(f"onnx_export: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
