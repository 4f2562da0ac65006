"""python -m host_sim.qdq_check: the C of an int8 export set vs onnxruntime on a QDQ model of it.

Two uses (export/README.md, "QDQ models"):

    # QDQ in: the set was exported from a QDQ model (make export MODEL=q.onnx); the C vs that model
    python -m host_sim.qdq_check --fw-dir build/firmware/int8 --model q.onnx --n 100000
    # QDQ out: the C vs the policy_qdq.onnx the export wrote into the set (the default --model)
    python -m host_sim.qdq_check --fw-dir build/firmware/int8 --n 100000
    # a QDQ model made by onnxruntime's quantizer from a float model (then: make export MODEL=q.onnx)
    python -m host_sim.qdq_check --make-qdq build/model/policy.onnx --out q.onnx [--per-channel] [--activation uint8]

The vectors are the parity vectors (host_sim.parity.make_raw_vectors: edges, dataset rows, uniform,
binary, full-int16 rows, then the firmware's sanitizing, memory one-hots cycling through every
state): the C takes them raw (policy_forward_raw_batch), onnxruntime the same values in the model's
float units (px, degrees, one-hots). Printed per onnxruntime optimization level (all: its fused
integer kernels; none: the float reference path of the QDQ graph):

  decision   agreement of the C's action with argmax of onnxruntime's logits (ties: lowest index)
  output     |C output - onnxruntime logits / LSB|: max and share of rows that differ, in LSBs of the
             C's outputs (QDQ in: the model's last grid, its int8 steps; QDQ out: the int32 accumulator)
  layer k    the integers of each quantized tensor: share differing, max |difference|

and one JSON line. Exit 1 only if the C and the numpy emulator disagree (wrong results), 2 on bad
arguments; the figures themselves are reported, not judged.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

from export import emulator as emu
from export.contract import N_SENSORS
from export.qdq_out import QDQ_FILE
from host_sim.binding import Policy
from host_sim.parity import add_memory, make_raw_vectors, read_csv_X

LEVELS = {"all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL, "none": ort.GraphOptimizationLevel.ORT_DISABLE_ALL}


def parity_vectors(qm: dict, n: int, seed: int = 0, data: Path | None = None) -> np.ndarray:
    """n raw int rows (n_in wide) in the firmware's domain (sanitized as the C does)."""
    n_prev = int(qm.get("n_prev", 0))
    X = read_csv_X(data, 0) if data is not None else None
    raw = make_raw_vectors(n, X[:, :N_SENSORS] if X is not None else None, seed, qm["d_max_px"])[:n]
    raw = emu.sanitize_raw(raw, qm["d_max_px"])[0]
    if n_prev:
        raw = add_memory(raw, n_prev, np.random.default_rng(seed))
    return emu.sanitize_raw(raw, qm["d_max_px"])[0].astype(np.int64)


def float_inputs(raw: np.ndarray) -> np.ndarray:
    """raw (px, centidegrees, one-hots) -> the model's float units (px, degrees, one-hots), float32."""
    x = raw.astype(np.float64)
    x[:, N_SENSORS - 1] /= 100.0
    return x.astype(np.float32)


def _q_outputs(m: onnx.ModelProto, qm: dict, mode: str) -> list[tuple[int, str]]:
    """(layer index, QuantizeLinear output name) of every layer whose output grid the graph holds."""
    q_of = {n.input[0]: n.output[0] for n in m.graph.node if n.op_type == "QuantizeLinear"}
    out = []
    for k, L in enumerate(qm["layers"][:-1]):
        if mode == "out":
            out.append((k, f"q{k}"))
        elif "grid" in L and L["grid"]["tensor"] in q_of:
            out.append((k, q_of[L["grid"]["tensor"]]))
    return out


def _elem_type(m: onnx.ModelProto, name: str) -> int:
    zp = {n.output[0]: n.input[2] for n in m.graph.node if n.op_type == "QuantizeLinear" and len(n.input) > 2}
    init = {i.name: i.data_type for i in m.graph.initializer}
    return init.get(zp.get(name, ""), onnx.TensorProto.UINT8)


def compare(fw_dir: Path, model: Path | None = None, n: int = 100000, seed: int = 0,
            data: Path | None = None, levels=("all", "none")) -> dict:
    """The figures of the module docstring as a dict (see main)."""
    fw_dir = Path(fw_dir)
    qm = json.loads((fw_dir / "policy_model.json").read_text())
    if qm["dtype"] != "int8":
        raise ValueError(f"{fw_dir}: dtype {qm['dtype']!r}; the QDQ check is for the int8 build")
    model = Path(model) if model is not None else fw_dir / QDQ_FILE
    data_bytes = model.read_bytes()
    if model.resolve() == (fw_dir / QDQ_FILE).resolve() or model.name == QDQ_FILE:
        mode = "out"
        src = {p.key: p.value for p in onnx.load_from_string(data_bytes).metadata_props}.get("source_onnx_sha256")
        if src != qm["onnx_sha256"]:
            raise ValueError(f"{model}: written for the model {src}, the set {fw_dir} is of {qm['onnx_sha256']}")
    else:
        mode = "in"
        if hashlib.sha256(data_bytes).hexdigest() != qm["onnx_sha256"] or "qdq" not in qm:
            raise ValueError(f"{model}: not the QDQ model the set {fw_dir} was exported from (its sha256 differs, "
                             "or the set is not of a QDQ model): export it first (make export MODEL=...)")
    pol = Policy(fw_dir)
    raw = parity_vectors(qm, n, seed, data)
    act_c, out_c = pol.forward_raw(raw)
    out_c = out_c.astype(np.int64)
    act_e, acc_e, stages = emu.forward(qm, raw, dump=True)
    c_ok = bool(np.array_equal(act_c, act_e) and np.array_equal(out_c, acc_e))
    ints = {name: v for name, v in stages}

    m = onnx.load_from_string(data_bytes)
    logits = "logits" if mode == "out" else qm["qdq"]["logits_tensor"]
    lsb = float(qm["out_scale"])
    qouts = _q_outputs(m, qm, mode)
    extra = [logits] + [q for _, q in qouts]
    have = {o.name for o in m.graph.output}
    for name in extra:
        if name not in have:
            vi = onnx.helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT if name == logits
                                                    else _elem_type(m, name), None)
            m.graph.output.append(vi)
    x = float_inputs(raw)
    res = {"mode": mode, "model": str(model), "fw_dir": str(fw_dir), "n": int(len(raw)), "seed": seed,
           "c_equals_emulator": c_ok, "rounding": qm["rounding"], "onnxruntime": ort.__version__,
           "lsb": lsb, "lsb_unit": "last grid step" if mode == "in" else "int32 accumulator", "levels": {}}
    for lv in levels:
        so = ort.SessionOptions()
        so.graph_optimization_level = LEVELS[lv]
        so.intra_op_num_threads = 1
        sess = ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])
        vals = sess.run(extra, {sess.get_inputs()[0].name: x})
        lo = vals[0].astype(np.float64) / lsb
        act_o = np.argmax(lo, axis=1)
        d = np.abs(lo - out_c)
        r = {"decision_agreement": float(np.mean(act_o == act_c)), "n_disagree": int(np.sum(act_o != act_c)),
             "max_lsb": float(d.max()), "rows_differing": float(np.mean(np.any(d > 0.5, axis=1))), "layers": {}}
        r["max_dlogit"] = float(d.max() * lsb)
        q_ort = {}
        for (k, _), v in zip(qouts, vals[1:]):
            q = v.astype(np.int64) - (128 if v.dtype == np.uint8 else 0)
            q_ort[k] = q
            dq = np.abs(q - ints[f"q_{k}"])
            r["layers"][str(k)] = {"differ": float(np.mean(dq > 0)), "max": int(dq.max())}
        n_l = len(qm["layers"])
        if sorted(q_ort) == list(range(n_l - 1)):  # each layer alone, on onnxruntime's own input integers
            iso = {}
            for k, L in enumerate(qm["layers"]):
                xin = ints["q_in"] if k == 0 else q_ort[k - 1]
                acc = emu.fc_acc(L, xin)
                if k < n_l - 1:
                    dq = np.abs(emu.requantize(L, acc, qm["rounding"], qm["qmin"], qm["qmax"]) - q_ort[k])
                    iso[str(k)] = {"differ": float(np.mean(dq > 0)), "max": int(dq.max())}
                else:
                    iso["out_max_lsb"] = float(np.abs(lo - acc).max())
            r["isolated"] = iso
        res["levels"][lv] = r
    return res


def report(res: dict) -> str:
    lines = [f"qdq_check ({'QDQ in: the C vs the QDQ model it was exported from' if res['mode'] == 'in' else 'QDQ out: the C vs ' + QDQ_FILE}): "
             f"{res['model']} vs {res['fw_dir']}, {res['n']} parity vectors (seed {res['seed']}), rounding "
             f"{res['rounding']}, onnxruntime {res['onnxruntime']}",
             f"  C == emulator (bit for bit): {'OK' if res['c_equals_emulator'] else 'NOT OK'}"]
    for lv, r in res["levels"].items():
        lines.append(f"  onnxruntime optimizations {lv:4s}: decision agreement {100 * r['decision_agreement']:.3f} % "
                     f"({r['n_disagree']} differ), output max |diff| {r['max_lsb']:.3f} LSB "
                     f"({res['lsb_unit']} = {res['lsb']:.6g}), rows with an output off by > 0.5 LSB "
                     f"{100 * r['rows_differing']:.3f} %")
        lines[-1] += f"; max |d logit| {r['max_dlogit']:.4g}"
        lay = ", ".join(f"{k}: {100 * v['differ']:.2f} % max {v['max']}" for k, v in r["layers"].items())
        if lay:
            lines.append(f"    int8 layer outputs differing (share of values, max |diff|): {lay}")
        if "isolated" in r:
            iso = ", ".join(f"{k}: {100 * v['differ']:.2f} % max {v['max']}" for k, v in r["isolated"].items()
                            if k != "out_max_lsb")
            lines.append(f"    each layer alone on onnxruntime's input integers: {iso}; outputs max |diff| "
                         f"{r['isolated']['out_max_lsb']:.3f} LSB")
    return "\n".join(lines)


def make_qdq(src: Path, out: Path, calib: str, per_channel: bool = False, activation: str = "int8",
             n_calib: int = 1000, seed: int = 0) -> Path:
    """Quantize the float ONNX src with onnxruntime's own quantizer (quantize_static, QDQ format, int8
    weights, `activation` int8 | uint8, MinMax calibration on n_calib rows of the calibration CSVs)."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    from export.build import read_calib
    from export.onnx_reader import load_model

    if activation not in ("int8", "uint8"):
        raise ValueError(f"--activation {activation!r}: int8 or uint8")
    fm = load_model(src)
    X = read_calib(calib, fm.n_prev)
    if X.shape[1] < fm.n_in:
        from export.quantize import memory_calibration

        X = np.concatenate([X, memory_calibration(len(X), fm.n_prev)], axis=1)
    X = X[np.random.default_rng(seed).permutation(len(X))[:n_calib]].astype(np.float32)

    class Rows(CalibrationDataReader):
        def __init__(self) -> None:
            self.it = iter([{fm.input_name: X[i:i + 1]} for i in range(len(X))])

        def get_next(self):
            return next(self.it, None)

    out.parent.mkdir(parents=True, exist_ok=True)
    quantize_static(str(src), str(out), Rows(), quant_format=QuantFormat.QDQ, per_channel=per_channel,
                    activation_type=QuantType.QUInt8 if activation == "uint8" else QuantType.QInt8,
                    weight_type=QuantType.QInt8)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host_sim.qdq_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fw-dir", default="build/firmware/int8", help="the int8 export set (default %(default)s)")
    ap.add_argument("--model", default=None, help=f"the QDQ model: the one the set was exported from (QDQ in), or "
                    f"the set's {QDQ_FILE} (QDQ out, the default)")
    ap.add_argument("--n", type=int, default=100000, help="parity vectors (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="vector seed (default %(default)s)")
    ap.add_argument("--data", default="build/data/expert.csv",
                    help="dataset CSV whose rows join the vectors; '' for none (default %(default)s)")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    g = ap.add_argument_group("making a QDQ model (instead of checking one): onnxruntime.quantization.quantize_static")
    g.add_argument("--make-qdq", metavar="SRC", default=None, help="quantize this float ONNX into --out, then exit")
    g.add_argument("--out", default=None, help="the QDQ model to write (with --make-qdq)")
    g.add_argument("--calib", default="build/data/expert.csv", help="calibration CSV(s), comma-separated "
                   "(default %(default)s)")
    g.add_argument("--per-channel", action="store_true", help="per-channel weight scales (default per tensor)")
    g.add_argument("--activation", default="int8", choices=("int8", "uint8"), help="activation type (default %(default)s)")
    g.add_argument("--n-calib", type=int, default=1000, help="calibration rows (default %(default)s)")
    a = ap.parse_args(argv)
    if a.make_qdq:
        if not a.out:
            ap.error("--make-qdq needs --out")
        try:
            p = make_qdq(Path(a.make_qdq), Path(a.out), a.calib, a.per_channel, a.activation, a.n_calib, a.seed)
        except (OSError, ValueError) as e:
            print(f"qdq_check: error: {e}", file=sys.stderr)
            return 2
        print(f"qdq_check: {a.make_qdq} -> {p} (quantize_static, QDQ, weights int8 "
              f"{'per channel' if a.per_channel else 'per tensor'}, activations {a.activation})")
        return 0
    if a.n < 1:
        ap.error(f"--n {a.n}: at least 1 vector")
    data = Path(a.data) if a.data else None
    try:
        res = compare(Path(a.fw_dir), Path(a.model) if a.model else None, a.n, a.seed,
                      data if data is not None and data.is_file() else None)
    except (OSError, ValueError) as e:
        print(f"qdq_check: error: {e}", file=sys.stderr)
        return 2
    print(report(res))
    print(json.dumps(res, sort_keys=True))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    return 0 if res["c_equals_emulator"] else 1


if __name__ == "__main__":
    sys.exit(main())
