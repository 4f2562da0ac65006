"""python -m export.check: the parity tiers of the firmware, measured.

  tier 1  C (libpolicy.so) vs the numpy emulator, integer builds: bit-exact (tolerance 0) on
          actions and int32 outputs, for the raw entry, the float entry (incl. its float->raw
          conversion) and the stochastic entry.
  tier 2  float32 C vs onnxruntime: max |diff| of the probabilities <= 1e-5, of the logits (if the model
          outputs them) <= 1e-5 * max(1, max |logit|), argmax identical.
  tier 3  integer decisions vs the float model (onnxruntime): agreement rate (targets int8 >= 99%,
          int16 >= 99.9%) and max probability error, on the dataset and on random inputs.

Vectors: edge cases (zeros, all d_max, phi at both limits, out-of-domain and NaN/inf floats),
the dataset rows, uniform random over the domain, binary {0, d_max} range patterns and
full-int16 raw vectors (saturating activations). Short-memory builds (n_prev k > 0): the edge
rows are crossed with all 4^k memory states (each block none/ahead/left/right), the other rows
cycle through them, and 5% get hostile memory entries (raw -1, 2, int16 extremes, two-hot
blocks; float NaN/inf, 0.5, 1.5, -0.0); tier 3 uses valid memory states only.
Step API (all builds): B robots x L steps of policy_step_{raw,f32}_batch with the memory
feeding back, vs building the input in numpy + policy_decide_raw_batch / policy_decide_f32 and
vs the emulator's step_raw: 0 mismatches (actions and final memories).
Exit 1 if tier 1, the step check or tier 2 fails.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from export import emulator as emu
from export.build import REPO, read_inputs_csv
from export.clib import PolicyLib

TARGETS = {"int8": 0.99, "int16": 0.999}
F32_TOL = 1e-5


def edge_raw(d_max: int = 500) -> np.ndarray:
    rows = []
    for d in (0, d_max, 1, d_max - 1, -1, d_max + 1, -32768, 32767):
        for phi in (0, 1, -1, 18000, -17999, -18000, 17999, 9000, -9000, 32767, -32768, 18001):
            rows.append([d] * 17 + [phi])
    return np.array(rows, dtype=np.int64)


def edge_f32(d_max: float = 500.0) -> np.ndarray:
    nan, inf = np.float32(np.nan), np.float32(np.inf)
    ds = [0.0, -0.0, d_max, 0.49999997, 0.5, 1.5, 499.5, 500.4999, 500.5, -1.0, -inf, inf, nan, 1e30, -1e-30, 250.25]
    ps = [0.0, -0.0, 180.0, -180.0, 179.995, -179.995, -179.994, 179.99501, 0.005, -0.005, 540.0, -540.0, 1e30,
          -1e30, inf, -inf, nan, 359.99, -359.99, 1e-40]
    rows = [[d] * 17 + [p] for d in ds for p in ps]
    return np.array(rows, dtype=np.float32)


def random_f32(n: int, rng: np.random.Generator, d_max: float = 500.0) -> np.ndarray:
    d = rng.uniform(0, d_max, size=(n, 17))
    d[rng.random((n, 17)) < 0.3] = d_max
    phi = 180.0 - rng.uniform(0, 360, size=n)
    return np.concatenate([d, phi[:, None]], axis=1).astype(np.float32)


def make_raw_vectors(n: int, data_X: np.ndarray | None, seed: int = 0, d_max: int = 500) -> np.ndarray:
    """n raw int vectors: edges, dataset (rounded), uniform, binary patterns, full int16."""
    rng = np.random.default_rng(seed)
    parts = [edge_raw(d_max)]
    if data_X is not None:
        k = min(len(data_X), n // 3)
        parts.append(emu.raw_from_f32(data_X[rng.permutation(len(data_X))[:k]], d_max)[0])
    rest = max(n - sum(len(p) for p in parts), 0)
    n_bin, n_full = rest // 10, rest // 20
    n_uni = rest - n_bin - n_full
    d = rng.integers(0, d_max + 1, size=(n_uni, 17))
    d[rng.random((n_uni, 17)) < 0.3] = d_max
    parts.append(np.concatenate([d, rng.integers(-17999, 18001, size=(n_uni, 1))], axis=1))
    db = rng.integers(0, 2, size=(n_bin, 17)) * d_max
    parts.append(np.concatenate([db, rng.integers(-17999, 18001, size=(n_bin, 1))], axis=1))
    parts.append(rng.integers(-32768, 32768, size=(n_full, 18)))
    return np.concatenate(parts)[:max(n, len(parts[0]))].astype(np.int64)


def memory_combos(n_prev: int) -> np.ndarray:
    """All 4^k memory states as one-hot rows (4^k, 3k): every block none/ahead/left/right."""
    states = np.array(np.meshgrid(*[np.arange(-1, 3)] * n_prev, indexing="ij")).reshape(n_prev, -1).T
    out = np.zeros((len(states), 3 * n_prev), np.int64)
    for j in range(n_prev):
        rows = np.flatnonzero(states[:, j] >= 0)
        out[rows, 3 * j + states[rows, j]] = 1
    return out


def add_memory(X: np.ndarray, n_prev: int, rng: np.random.Generator, n_edge: int = 0, hostile: float = 0.0,
               f32: bool = False) -> np.ndarray:
    """X (N, 18) -> (N', 18 + 3k): the first n_edge rows crossed with every memory state, the rest
    cycling through them; a share `hostile` of the rest with out-of-domain memory entries."""
    if n_prev == 0:
        return X
    M = memory_combos(n_prev)
    dt = np.float32 if f32 else np.int64
    edge = np.concatenate([np.repeat(X[:n_edge], len(M), axis=0), np.tile(M, (n_edge, 1))], axis=1)
    rest = X[n_edge:]
    mr = M[np.arange(len(rest)) % len(M)].astype(dt)
    h = np.flatnonzero(rng.random(len(rest)) < hostile)
    if f32:
        bad = np.array([np.nan, np.inf, -np.inf, 0.5, 0.49999997, 1.5, -0.0, 0.7, 2.0, -1.0, 1e30], np.float32)
    else:
        bad = np.array([-1, 2, 32767, -32768, 1, 0, 100])
    cols = rng.integers(0, 3 * n_prev, size=len(h))
    mr[h, cols] = rng.choice(bad, size=len(h))
    mr[h[::2], (cols[::2] + 1) % (3 * n_prev)] = 1  # two-hot blocks: valid 0/1 entries, not a one-hot
    return np.concatenate([edge.astype(dt), np.concatenate([rest.astype(dt), mr], axis=1)]).astype(dt)


def check_step(lib: PolicyLib, raw_sensors: np.ndarray, f_sensors: np.ndarray, n_robots: int = 64,
               n_steps: int = 500, seed: int = 0) -> dict:
    """Step API over n_robots x n_steps (episodes of random length, reset at each start): C step vs
    numpy-built input + C decide, vs the emulator's step_raw. Mismatches in actions or memories."""
    qm, k = lib.qm, lib.n_prev
    rng = np.random.default_rng(seed + 7)
    res = {}
    for name, S in (("step_raw", raw_sensors), ("step_f32", f_sensors)):
        f32 = name == "step_f32"
        mem_c = lib.memory(n_robots)
        mem_e = emu.memory_reset(n_robots, k)
        bad = 0
        first = None
        resets = 0
        for t in range(n_steps):
            restart = rng.random(n_robots) < 0.02
            resets += int(restart.sum())
            for r in np.flatnonzero(restart):
                lib.lib.policy_memory_reset(mem_c[r].ctypes.data)
            mem_e[restart] = emu.MEM_NONE
            x = S[rng.integers(0, len(S), size=n_robots)]
            full, _ = emu.step_inputs(x, mem_e, k)
            a_c, _ = lib.step(mem_c, x, f32=f32)
            if qm["dtype"] == "float32":  # no integer emulator: the C step vs the C decide on numpy's input
                a_d = lib.forward_f32(full)[0] if f32 else lib.forward_raw(full)[0]
                a_e = a_d
                mem_e = emu.memory_shift(mem_e, a_d, k)
            elif f32:
                a_d, _, _ = lib.forward_f32(full)
                a_e, _ = emu.forward(qm, emu.raw_from_f32(full, qm["d_max_px"])[0])
                mem_e = emu.memory_shift(mem_e, a_e, k)
            else:
                a_d = lib.decide_raw(full)
                a_e, mem_e, _ = emu.step_raw(qm, mem_e, x)
            wrong = np.flatnonzero((a_c != a_d) | (a_c != a_e) | np.any(mem_c != mem_e, axis=1))
            bad += len(wrong)
            if len(wrong) and first is None:
                i = int(wrong[0])
                first = {"step": t, "robot": i, "sensors": x[i].tolist(), "c": int(a_c[i]), "decide": int(a_d[i]),
                         "emulator": int(a_e[i]), "mem_c": mem_c[i].tolist(), "mem_emulator": mem_e[i].tolist()}
                mem_e = mem_c.copy()
        res[name] = {"n": n_robots * n_steps, "mismatches": int(bad), "resets": resets}
        if first:
            res[name]["first"] = first
    return res


def ort_model(model: str | Path, qm: dict):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(model), so, providers=["CPUExecutionProvider"])
    outs = [qm["onnx_output"]] + ([qm["onnx_logits"]] if qm.get("onnx_logits") and qm["onnx_logits"] != qm["onnx_output"] else [])

    def run(X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        res = []
        for i in range(0, len(X), 8192):
            res.append(sess.run(outs, {qm["onnx_input"]: np.asarray(X[i:i + 8192], np.float32)}))
        main = np.concatenate([r[0] for r in res])
        logits = np.concatenate([r[1] for r in res]) if len(outs) > 1 else None
        head = qm["head"]
        if head == "softmax":
            probs = main
        elif head == "logsoftmax":
            probs = np.exp(main)
        else:
            logits = main
            probs = softmax(main)
        return probs.astype(np.float64), (None if logits is None else logits.astype(np.float64))

    return run


def softmax(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64)
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def check_bitexact(lib: PolicyLib, raw: np.ndarray, Xf: np.ndarray, n_sample: int = 2000,
                   n_conv: int = 20000) -> dict:
    """Tier 1. Returns counts and the first mismatch (vector index, expected, actual)."""
    qm = lib.qm
    res: dict = {}
    a_c, o_c, _ = lib.forward_raw(raw)
    a_e, o_e = emu.forward(qm, raw)
    bad = np.flatnonzero((a_c != a_e) | np.any(o_c.astype(np.int64) != o_e, axis=1))
    res["raw"] = {"n": int(len(raw)), "mismatches": int(len(bad))}
    if len(bad):
        i = int(bad[0])
        res["raw"]["first"] = {"index": i, "input": raw[i].tolist(), "expected": [int(a_e[i])] + o_e[i].tolist(),
                               "actual": [int(a_c[i])] + o_c[i].astype(int).tolist()}
    # float entry: conversion + forward
    r_c, b_c = lib.raw_from_f32(Xf[:n_conv])
    r_e, b_e = emu.raw_from_f32(Xf[:n_conv], qm["d_max_px"])
    cb = np.flatnonzero(np.any(r_c != r_e, axis=1) | (b_c != b_e))
    res["raw_from_f32"] = {"n": int(min(len(Xf), n_conv)), "mismatches": int(len(cb))}
    if len(cb):
        i = int(cb[0])
        res["raw_from_f32"]["first"] = {"index": i, "input": Xf[i].tolist(), "expected": r_e[i].tolist(),
                                        "actual": r_c[i].tolist()}
    a_c, o_c, _ = lib.forward_f32(Xf)
    a_e, o_e = emu.forward(qm, emu.raw_from_f32(Xf, qm["d_max_px"])[0])
    bad = np.flatnonzero((a_c != a_e) | np.any(o_c.astype(np.int64) != o_e, axis=1))
    res["f32_entry"] = {"n": int(len(Xf)), "mismatches": int(len(bad))}
    if len(bad):
        i = int(bad[0])
        res["f32_entry"]["first"] = {"index": i, "input": Xf[i].tolist(), "expected": [int(a_e[i])] + o_e[i].tolist(),
                                     "actual": [int(a_c[i])] + o_c[i].astype(int).tolist()}
    # stochastic entry: one state threaded through the rows, in C and in numpy
    rs = raw[:n_sample]
    a_c, p_c, st_c = lib.sample_raw(rs, seed=12345)
    _, acc = emu.forward(qm, rs)
    w = emu.softmax_q16(qm, acc)
    st = np.uint32(12345)
    a_e = np.zeros(len(rs), np.int64)
    p_e = np.zeros((len(rs), qm["n_out"]), np.int64)
    for r in range(len(rs)):
        a, p, s = emu.sample_from_weights(w[r:r + 1], np.array([st], np.uint32))
        a_e[r], p_e[r], st = a[0], p[0], s[0]
    sb = np.flatnonzero((a_c != a_e) | np.any(p_c != p_e, axis=1))
    res["sample"] = {"n": int(len(rs)), "mismatches": int(len(sb)) + int(st_c != int(st))}
    if len(sb):
        i = int(sb[0])
        res["sample"]["first"] = {"index": i, "expected": [int(a_e[i])] + p_e[i].tolist(),
                                  "actual": [int(a_c[i])] + p_c[i].tolist()}
    # softmax error bound vs the exact softmax of the quantized logits
    p_true = softmax(acc * qm["out_scale"])
    res["sample"]["max_prob_err_vs_softmax_of_int_logits"] = float(np.abs(p_e / 65536.0 - p_true).max())
    return res


def check_agreement(lib: PolicyLib, run_ort, X: np.ndarray) -> dict:
    """Tier 3 on float inputs X: decisions and probabilities of the C build vs onnxruntime."""
    probs, _ = run_ort(X)
    a_c, o_c, _ = lib.forward_f32(X)
    p_c = softmax(o_c.astype(np.float64) * lib.qm["out_scale"])
    ref = np.argmax(probs, axis=1)
    return {"n": int(len(X)), "agreement": float(np.mean(a_c == ref)), "disagree": int(np.sum(a_c != ref)),
            "max_prob_err": float(np.abs(p_c - probs).max()), "mean_prob_err": float(np.abs(p_c - probs).mean())}


def check_float(lib: PolicyLib, run_ort, X: np.ndarray) -> dict:
    """Tier 2: float32 C vs onnxruntime."""
    probs, logits = run_ort(X)
    a_c, o_c, _ = lib.forward_f32(X)
    p_c = softmax(o_c)
    res = {"n": int(len(X)), "max_abs_diff_probs": float(np.abs(p_c - probs).max()),
           "argmax_identical": bool(np.all(a_c == np.argmax(logits if logits is not None else probs, axis=1))),
           "argmax_mismatches": int(np.sum(a_c != np.argmax(logits if logits is not None else probs, axis=1)))}
    logit_tol = F32_TOL
    if logits is not None:
        res["max_abs_diff_logits"] = float(np.abs(o_c - logits).max())
        # logits: the same 1e-5 up to |logit| 1, relative beyond (float32 sums of |logit| ~ 10 differ
        # by a few ulp between any two summation orders, onnxruntime's included)
        logit_tol = F32_TOL * max(1.0, float(np.abs(logits).max()))
        res["logit_tol"] = logit_tol
    res["ok"] = res["max_abs_diff_probs"] <= F32_TOL and res.get("max_abs_diff_logits", 0.0) <= logit_tol \
        and res["argmax_identical"]
    return res


def run(fw_dir: Path, model: Path, data: Path | None, n: int, seed: int = 0, quiet: bool = False) -> dict:
    lib = PolicyLib(fw_dir)
    qm = lib.qm
    data_X = None
    if data is not None and Path(data).is_file():
        data_X = read_inputs_csv(data).astype(np.float32)
    rng = np.random.default_rng(seed + 1)
    k = int(qm.get("n_prev", 0))
    Xr = random_f32(max(n // 2, 1000), rng, qm["d_max_px"])
    ef = edge_f32(qm["d_max_px"])
    Xf = np.concatenate([ef] + ([data_X] if data_X is not None else []) + [Xr])[:max(n, 1000)]
    Xs_f = Xf[len(ef):]  # in-domain sensor rows for the step check
    if k:  # memory builds: every memory state with the edges, cycled through the rest, 5% hostile
        mrng = np.random.default_rng(seed + 2)
        Xf = add_memory(Xf, k, mrng, n_edge=len(ef), hostile=0.05, f32=True)
        Xr = add_memory(Xr, k, mrng, f32=True)
        if data_X is not None:
            data_X = add_memory(data_X, k, mrng, f32=True)
    report: dict = {"dtype": qm["dtype"], "rounding": qm["rounding"], "model_sha256": qm["onnx_sha256"],
                    "fw_dir": str(fw_dir), "n_prev": k}
    import hashlib

    if Path(model).is_file():
        sha = hashlib.sha256(Path(model).read_bytes()).hexdigest()
        if sha != qm["onnx_sha256"]:
            raise SystemExit(f"check: {model} (sha256 {sha[:12]}) is not the model {fw_dir} was built from "
                             f"({qm['onnx_sha256'][:12]}); run `make export` or pass --model")
        run_ort = ort_model(model, qm)
    else:
        run_ort = None
    ok = True
    if qm["dtype"] != "float32":
        raw = make_raw_vectors(n, data_X[:, :18] if data_X is not None else None, seed, qm["d_max_px"])
        n_edge = len(edge_raw(qm["d_max_px"]))
        raw_s = raw[n_edge:n_edge + len(raw) // 2]  # dataset + uniform rows, in domain
        if k:
            raw = add_memory(raw, k, np.random.default_rng(seed + 3), n_edge=n_edge, hostile=0.05)
        be = check_bitexact(lib, raw, Xf)
        be.update(check_step(lib, raw_s, Xs_f, seed=seed))
        report["bitexact"] = be
        ok &= all(v["mismatches"] == 0 for v in be.values())
        if run_ort is not None:
            ag = {}
            if data_X is not None:
                ag["dataset"] = check_agreement(lib, run_ort, data_X)
            ag["random"] = check_agreement(lib, run_ort, Xr)
            report["agreement"] = ag
            report["agreement_target"] = TARGETS[qm["dtype"]]
    elif run_ort is not None:
        Xin = np.concatenate(([data_X] if data_X is not None else []) + [Xr, add_memory(
            random_f32(max(n - len(Xr), 0), rng), k, np.random.default_rng(seed + 4), f32=True)])
        report["float_vs_ort"] = check_float(lib, run_ort, Xin[:max(n, 1000)])
        ok &= report["float_vs_ort"]["ok"]
    if qm["dtype"] == "float32":
        raw_s = emu.raw_from_f32(Xs_f, qm["d_max_px"])[0]
        report["step"] = check_step(lib, raw_s, Xs_f, seed=seed)
        ok &= all(v["mismatches"] == 0 for v in report["step"].values())
    report["ok"] = bool(ok)
    if not quiet:
        print_report(report)
    return report


def print_report(r: dict) -> None:
    print(f"== check {r['dtype']} (rounding {r['rounding']}), build {r['fw_dir']}, model {r['model_sha256'][:12]}"
          + (f", n_prev {r['n_prev']} ({18 + 3 * r['n_prev']} inputs)" if r.get("n_prev") else ""))
    for k, v in {**r.get("bitexact", {}), **r.get("step", {})}.items():
        st = "OK" if v["mismatches"] == 0 else "NOT OK"
        what = "C step vs numpy input + C decide" if "bitexact" not in r else "C vs emulator"
        print(f"  {what} [{k:12s}] {v['n']:7d} vectors, {v['mismatches']} mismatches  {st}")
        if "first" in v:
            print(f"    first mismatch: {v['first']}")
    if "bitexact" in r:
        print(f"  integer softmax: max |p - softmax(int logits)| = "
              f"{r['bitexact']['sample']['max_prob_err_vs_softmax_of_int_logits']:.2e}")
    for k, v in r.get("agreement", {}).items():
        tgt = r["agreement_target"]
        st = "meets target" if v["agreement"] >= tgt else "BELOW TARGET"
        print(f"  decisions vs onnxruntime [{k:8s}] {v['n']:7d} vectors: agreement {100 * v['agreement']:.3f}% "
              f"({v['disagree']} differ; target {100 * tgt:g}%: {st}), max prob err {v['max_prob_err']:.4f}, "
              f"mean {v['mean_prob_err']:.2e}")
    if "float_vs_ort" in r:
        v = r["float_vs_ort"]
        print(f"  float32 C vs onnxruntime: {v['n']} vectors, max |dp| {v['max_abs_diff_probs']:.2e}"
              + (f", max |dlogit| {v['max_abs_diff_logits']:.2e}" if "max_abs_diff_logits" in v else "")
              + f", argmax identical {v['argmax_identical']} (tol {F32_TOL:g}"
              + (f", logits {v['logit_tol']:.1e}" if "logit_tol" in v else "") + f")  {'OK' if v['ok'] else 'NOT OK'}")
    print(("  OK" if r["ok"] else "  NOT OK: see the first mismatch above; dump the layers with "
           "`python -m export.emulator --fw-dir <dir> --raw <n_in ints>`"))
    print("CHECK_JSON " + json.dumps(r, sort_keys=True, default=str))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m export.check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dtype", default="int8", help="int8 | int16 | float32 (build/firmware/<dtype>/)")
    ap.add_argument("--fw-dir", default=None, help="firmware build folder (default build/firmware/<dtype>)")
    ap.add_argument("--model", default=str(REPO / "build/model/policy.onnx"), help="the ONNX the build came from")
    ap.add_argument("--data", default=str(REPO / "build/data/expert.csv"), help="dataset CSV for test vectors")
    ap.add_argument("--n", type=int, default=100000, help="number of vectors (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    fw = Path(a.fw_dir) if a.fw_dir else REPO / "build/firmware" / a.dtype
    r = run(fw, Path(a.model), Path(a.data) if a.data else None, a.n, a.seed)
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
