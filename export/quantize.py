"""FloatModel (onnx_reader) + calibration inputs -> quantized model dict (the policy_model.json content).

Integer builds (dtype "int8" | "int16"):
  input      per feature i: raw int (px / centidegrees) -> q_i = clamp(z_i + mbqm(raw_i, m_i, e_i))
             with the scale s_i chosen from the known input domain (d in [0, d_max] px,
             phi in [-18000, 18000] cdeg, memory one-hots in [0, 1]); q = raw * 2^k, z = 0.
             The model's input affine (d/500, phi/360, any Mul/Div/Add/Sub) and s_i fold into
             the first layer's weight columns before its per-channel weight quantization.
  hidden     weights int8 symmetric per output channel; bias int32 with the input zero points
             folded in (bias = round(b / (s_x s_w)) - sum_i w_i z_i); outputs per-tensor,
             int8 asymmetric / int16 symmetric, range calibrated on the calibration inputs
             ("minmax" or "percentile"); LeakyReLU/ReLU/PRelu fused (m_pos/m_neg per channel,
             15 significant bits: M = m16 * 2^16, stored as int16 m16 in the header).
  last       weights int8 symmetric per tensor (one scale), so the int32 accumulators of all
             outputs share one scale (out_scale) and their argmax is the decision.
Every accumulator and rescale is bounded at generation; QuantizationError if a bound fails.
"""
from __future__ import annotations

import math
import sys
import time
import warnings

import numpy as np

from export.contract import D_MAX_PX, GENERIC_RAW_BOUND, N_ACTIONS, N_RANGES, N_SENSORS, PHI_UNIT
from export.emulator import (INT32_MAX, PHI_RAW_MAX, InputSpec, quantize_multiplier, raw_from_f32, round_half_away,
                             sanitize_raw, spec_of)
from export.onnx_reader import FloatModel

CONTRACT_VERSION = 2  # 2: layer multipliers M = m16 * 2^16 (int16 m16 stored), input as shifts
MULT_BITS = 15  # significant bits of the layer requantization multipliers (export/README.md)
DTYPES = ("int8", "int16", "float32")
ROUNDINGS = ("double", "single")
CALIB_METHODS = ("auto", "minmax", "percentile")
WEIGHT_METHODS = ("gptq", "nearest")
N_INPUTS = N_SENSORS  # the sensors d1..d17, phi; a memory model adds N_ACTIONS one-hot inputs per previous action
RAW_UNIT = np.array([1.0] * N_RANGES + [1.0 / PHI_UNIT])  # real units (px, degrees) per raw integer unit of the sensors
MEMORY_CALIB_SEED = 0  # synthetic previous actions for a calibration CSV without memory columns


def memory_calibration(n_rows: int, n_prev: int, seed: int = MEMORY_CALIB_SEED) -> np.ndarray:
    """Plausible one-hot memory columns (n_rows, 3 n_prev) for calibration data that has none: each
    block independently a seeded uniform choice of none / ahead / left / right (export/README.md)."""
    rng = np.random.default_rng([seed, n_prev])
    choice = rng.integers(-1, N_ACTIONS, size=(n_rows, n_prev))  # -1 = none
    out = np.zeros((n_rows, N_ACTIONS * n_prev))
    for j in range(n_prev):
        rows = np.flatnonzero(choice[:, j] >= 0)
        out[rows, N_ACTIONS * j + choice[rows, j]] = 1.0
    return out


MIN_CALIB_ROWS = 100  # fewer calibration rows: a warning (one row: int8 agreement 94.5 % vs 99.2 %)
GPTQ_PROGRESS_COLS = 1024  # GPTQ on a layer this wide (inputs) prints its progress on stderr


class CalibrationWarning(UserWarning):
    """The calibration set is too small to set the activation ranges reliably."""


class QuantizationError(ValueError):
    """A bound that the integer arithmetic needs could not be proven; names the layer and value."""


def _act_params(lo: float, hi: float, dtype: str) -> tuple[float, int]:
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    if dtype == "int8":
        s = (hi - lo) / 255.0
        if s <= 0:
            s = 1.0 / 255.0
        z = int(np.clip(round_half_away(-128.0 - lo / s), -128, 127))
        return s, z
    m = max(-lo, hi)
    return (m / 32767.0 if m > 0 else 1.0 / 32767.0), 0


def _check_mbqm(where: str, bound: int, m: int, e: int, rounding: str, z: int = 0) -> None:
    """Prove mbqm(x, m, e) for |x| <= bound stays in int32 on every intermediate."""
    if rounding == "double" and e > 0 and bound * (1 << e) > INT32_MAX:
        raise QuantizationError(f"{where}: |x| <= {bound} shifted left by {e} overflows int32")
    if e > 30:  # double: 1 << e in int32; single: 1 << (30 - e)
        raise QuantizationError(f"{where}: multiplier exponent {e} > 30 (rescale factor >= 2^30)")
    out = math.ceil(bound * abs(m) * 2.0 ** (e - 31)) + 2 + abs(z)
    if out > INT32_MAX:
        raise QuantizationError(f"{where}: rescaled value up to {out} overflows int32")


def quantize(fm: FloatModel, X_calib: np.ndarray, dtype: str = "int8", rounding: str = "double",
             calib: str = "auto", percentile: float | None = None, d_max: int = D_MAX_PX, weights: str = "gptq",
             first_weights: str = "auto", spec: InputSpec | None = None) -> dict:
    """Build the quantized model dict for one dtype. X_calib: float-entry inputs (N, n_in), or
    (N, n_sensors) sensors only for a memory model (memory columns then from memory_calibration).
    spec: the contract's input domain (export.emulator.InputSpec); None = nav with the model's
    sensor layout (fm.layout; the paper's when it has none, with d_max as given)."""
    if dtype not in DTYPES:
        raise QuantizationError(f"dtype {dtype!r} is not one of {DTYPES}")
    if rounding not in ROUNDINGS:
        raise QuantizationError(f"rounding {rounding!r} is not one of {ROUNDINGS}")
    if calib not in CALIB_METHODS:
        raise QuantizationError(f"calibration method {calib!r} is not one of {CALIB_METHODS}")
    if calib == "auto":  # measured on the paper model (export/README.md): int8 clips, int16 does not
        calib = "percentile" if dtype == "int8" else "minmax"
    if percentile is None:
        percentile = 99.9
    if not 50.0 < percentile <= 100.0:
        raise QuantizationError(f"percentile {percentile!r} is outside (50, 100]")
    if first_weights not in ("auto", "int8", "int16"):
        raise QuantizationError(f"first-layer weights {first_weights!r} is not one of auto, int8, int16")
    w16 = first_weights == "int16" or (first_weights == "auto" and dtype == "int16")
    if weights not in WEIGHT_METHODS:
        raise QuantizationError(f"weight rounding {weights!r} is not one of {WEIGHT_METHODS}")
    n_prev = int(getattr(fm, "n_prev", 0))
    if spec is None:
        layout = getattr(fm, "layout", None)
        spec = spec_of(layout) if layout is not None else spec_of(int(d_max))
    generic = spec.generic is not None
    if generic:
        n_prev = 0
        n_sens = n_in = spec.generic.n_in
        if fm.n_in != n_in:
            raise QuantizationError(f"the model has {fm.n_in} inputs; its generic input domain has {n_in}")
    else:
        d_max = spec.d_max
        n_sens = spec.n_sensors
        n_in = n_sens + N_ACTIONS * n_prev
        lay = spec.layout
        what = ", ".join(lay.sensor_columns()[:3]) + (", ..." if n_sens > 3 else "")
        if fm.n_in != n_in:
            if n_prev:
                raise QuantizationError(f"the model has {fm.n_in} inputs; with n_prev={n_prev} the firmware contract "
                                        f"is {n_in} ({n_sens} sensors + {N_ACTIONS} x {n_prev} one-hot)")
            raise QuantizationError(
                f"the model has {fm.n_in} inputs; the nav contract of its sensor layout ({lay.n_beams} beams"
                f"{', phi' if lay.phi else ''}{', goal_dist' if lay.goal_dist else ''}) is {n_sens} ({what})"
                + (" (a short-memory model declares n_prev in its ONNX metadata)" if fm.n_in > n_sens else "")
                + "; a model that is no navigation policy: export --contract generic")
    if fm.n_out < 1 or fm.n_out > 255:
        raise QuantizationError(f"the model has {fm.n_out} outputs; 1..255 supported (uint8 action)")
    X_calib = np.asarray(X_calib, dtype=np.float64)
    mem_calib = None
    if n_prev and X_calib.ndim == 2 and X_calib.shape[1] == n_sens and len(X_calib):
        X_calib = np.concatenate([X_calib, memory_calibration(len(X_calib), n_prev)], axis=1)
        mem_calib = f"synthetic: per block uniform none/ahead/left/right, seed {MEMORY_CALIB_SEED}"
    elif n_prev:
        mem_calib = "from the calibration inputs"
    if X_calib.ndim != 2 or X_calib.shape[1] != n_in or len(X_calib) == 0:
        raise QuantizationError(f"calibration inputs have shape {X_calib.shape}, expected (N>0, {n_in})"
                                + (f" or (N>0, {n_sens}) (sensors only)" if n_prev else ""))
    if dtype != "float32" and len(X_calib) < MIN_CALIB_ROWS:
        warnings.warn(f"calibration: {len(X_calib)} row(s); fewer than {MIN_CALIB_ROWS} set the activation ranges "
                      "poorly (a one-row calibration: int8 agreement 94.5 % instead of 99.2 %): pass the dataset",
                      CalibrationWarning, stacklevel=2)
    raw_unit = spec.raw_unit(n_in)
    base = {
        "contract_version": CONTRACT_VERSION, "dtype": dtype, "rounding": rounding if dtype != "float32" else "none",
        "n_in": fm.n_in, "n_out": fm.n_out, "head": fm.head, "d_max_px": 0 if generic else int(d_max),
        "onnx_sha256": fm.sha256, "onnx_opset": fm.opset, "onnx_producer": fm.producer,
        "onnx_input": fm.input_name, "onnx_output": fm.output_name, "onnx_logits": fm.logits_name,
    }
    if generic:  # keys only where they say something: a paper-layout nav model's json bytes stay as before
        base["kind"] = "generic"
        base["generic_inputs"] = spec.generic.as_dict()
    elif not spec.layout.is_paper:
        base["sensor_layout"] = spec.layout.as_dict()
    if n_prev:  # only memory models carry the key: memoryless json/header bytes stay as before
        base["n_prev"] = n_prev
    if dtype == "float32":
        return _quantize_f32(fm, base, spec)

    qmin, qmax = (-128, 127) if dtype == "int8" else (-32768, 32767)
    qabs = -qmin
    base.update({"qmin": qmin, "qmax": qmax, "weight_rounding": weights, "first_w16": bool(w16),
                 "calibration": {"method": calib, "n": int(len(X_calib)),
                 "percentile": percentile if calib == "percentile" else None}})
    if mem_calib:
        base["calibration"]["memory"] = mem_calib

    # input "quantization": raw int (px / centidegrees, known domain) scaled by an exact power of two
    # to int16 (q = raw * 2^k_i, z = 0, no rounding); the first layer has int16 inputs in every
    # integer build, so the only input error is the px / centidegree resolution itself.
    # memory one-hots: raw 0/1 (bound 1), the same exact power of two (2^14 with int8 weights)
    lo_raw, hi_raw = (b.astype(np.float64) for b in spec.raw_bounds(n_in))
    ref = GENERIC_RAW_BOUND if generic else d_max
    zin, min_, ein, s_in = [], [], [], []
    for i in range(n_in):
        bound = int(max(abs(lo_raw[i]), abs(hi_raw[i])))
        # int8 first-layer weights: scale each feature up to the int16 range (balances the weight
        # columns); int16 first-layer weights: up to the ranges' bound d_max only (keeps the int32
        # accumulator bound small): ranges and phi raw as is, memory one-hots x 2^8 (else their
        # columns, 500x the ranges' per unit, would set every row's weight scale)
        k = max(0, int(math.floor(math.log2(ref / bound)))) if w16 else int(math.floor(math.log2(32767 / bound)))
        m, e = 1 << 30, k + 1  # mbqm(x, 2^30, k + 1) == x * 2^k exactly, both roundings
        _check_mbqm(f"input {i}", bound, m, e, rounding)
        zin.append(0), min_.append(m), ein.append(e), s_in.append(2.0 ** -k)
    s_in = np.array(s_in)
    base["input"] = {"z": zin, "m": min_, "e": ein, "scale_raw": s_in.tolist(),
                     "raw_lo": lo_raw.astype(int).tolist(), "raw_hi": hi_raw.astype(int).tolist(),
                     "qmin": -32768, "qmax": 32767}

    outs = fm.layer_outputs(X_calib)

    raw_c, _ = raw_from_f32(X_calib.astype(np.float32), spec)
    h_cal = sanitize_raw(raw_c, spec)[0].astype(np.float64) / s_in  # layer 0 inputs in q units
    layers = []
    s_x = 1.0  # layer 0: the per-feature scales are folded into W
    z_x = np.array(zin, dtype=np.int64)
    n = len(fm.layers)
    for k, L in enumerate(fm.layers):
        W = L.W.astype(np.float64)
        b = L.b.astype(np.float64)
        if k == 0:  # the real input of raw r is offset + r * unit (generic: the centre; nav: 0)
            b = b + W @ (fm.in_offset + fm.in_scale * spec.raw_offset(n_in))
            W = W * (fm.in_scale * raw_unit * s_in)[None, :]
        last = k == n - 1
        if last:
            mx = np.abs(W).max()
            s_w = np.full(W.shape[0], mx / 127.0 if mx > 0 else 1.0 / 127.0)
        else:
            mx = np.abs(W).max(axis=1)
            s_w = np.where(mx > 0, mx / 127.0, 1.0 / 127.0)
        wmax = 127
        if k == 0 and w16:
            wmax = 32767
            s_w = np.broadcast_to(np.where(mx > 0, mx / 32767.0, 1.0 / 32767.0), (W.shape[0],)).astype(np.float64)
            qw = np.clip(round_half_away(W / s_w[:, None]), -wmax, wmax).astype(np.int64)
        elif weights == "gptq":
            qw, b = _gptq(W, b, h_cal * s_x, s_w)
        else:
            qw = np.clip(round_half_away(W / s_w[:, None]), -127, 127).astype(np.int64)
        qb = round_half_away(b / (s_x * s_w))
        if np.any(np.abs(qb) > INT32_MAX):
            o = int(np.argmax(np.abs(qb)))
            raise QuantizationError(f"layer {k} ({'/'.join(L.source)}): bias[{o}] = {b[o]:g} quantizes to "
                                    f"{qb[o]:.0f}, outside int32")
        bias = qb.astype(np.int64) - qw @ (z_x if np.ndim(z_x) else np.full(W.shape[1], z_x))
        xmax = np.maximum(np.abs(lo_raw), np.abs(hi_raw)) / s_in if k == 0 else np.full(W.shape[1], qabs)
        bound_row = np.abs(bias) + np.abs(qw) @ np.ceil(xmax).astype(np.int64)
        bound = int(bound_row.max())
        if bound > INT32_MAX:
            o = int(np.argmax(bound_row))
            raise QuantizationError(f"layer {k} ({'/'.join(L.source)}): accumulator bound {bound} for output {o} "
                                    "exceeds int32")
        lay = {"n_in": int(W.shape[1]), "n_out": int(W.shape[0]), "act": L.act, "alpha": L.alpha.tolist(),
               "source": L.source, "w": qw.tolist(), "bias": bias.tolist(), "s_x": s_x,
               "s_w": s_w.tolist(), "acc_bound": bound, "w_bits": 16 if wmax > 127 else 8}
        if last:
            lay.update({"z_out": 0, "s_out": float(s_x * s_w[0])})
            base["out_scale"] = float(s_x * s_w[0])
            base["acc_bound"] = bound
        else:
            y = outs[k]
            if calib == "minmax":
                lo, hi = float(y.min()), float(y.max())
            else:
                lo, hi = float(np.percentile(y, 100 - percentile)), float(np.percentile(y, percentile))
            s_y, z_y = _act_params(lo, hi, dtype)
            mp, ep, mn, en = [], [], [], []
            for o in range(W.shape[0]):
                r = s_x * s_w[o] / s_y
                a, c = quantize_multiplier(r, MULT_BITS)
                d_, f = quantize_multiplier(float(L.alpha[o]) * r, MULT_BITS)
                _check_mbqm(f"layer {k} output {o} (x>=0)", int(bound_row[o]), a, c, rounding, z_y)
                _check_mbqm(f"layer {k} output {o} (x<0)", int(bound_row[o]), d_, f, rounding, z_y)
                mp.append(a), ep.append(c), mn.append(d_), en.append(f)
            lay.update({"z_out": z_y, "s_out": s_y, "range": [lo, hi],
                        "m_pos": mp, "e_pos": ep, "m_neg": mn, "e_neg": en})
            # calibration inputs of the next layer, through this layer as quantized (in real units / s_y)
            zc = (h_cal * s_x) @ (qw * s_w[:, None]).T + qb * s_x * s_w
            yc = np.where(zc >= 0, zc, L.alpha * zc)
            h_cal = np.clip(round_half_away(yc / s_y) + z_y, qmin, qmax) - z_y
            s_x, z_x = s_y, z_y
        layers.append(lay)
    base["layers"] = layers
    base["max_width"] = int(max(max(l["n_out"] for l in layers[:-1] or layers), fm.n_in))
    base["softmax"] = _softmax_params(base["out_scale"], rounding)
    return base


GPTQ_ORDER = "act"  # columns by decreasing input second moment (measured better than natural order)


def _gptq(W: np.ndarray, b: np.ndarray, X: np.ndarray, s_w: np.ndarray, damp: float = 0.001):
    """Error-compensating rounding of W (n_out, n_in) to int8 with the fixed scales s_w (GPTQ/OBQ):
    columns are rounded in order, and each rounding error is pushed onto the not yet rounded
    columns and finally the bias, weighted by the inverse input second moment of the
    calibration inputs X (N, n_in, real units). Returns (q_w int64, corrected bias)."""
    n_in = W.shape[1]
    perm = np.arange(n_in)
    if GPTQ_ORDER == "act":
        perm = np.argsort(-np.mean(X * X, axis=0), kind="stable")
    W, X = W[:, perm], X[:, perm]
    Wa = np.concatenate([W, b[:, None]], axis=1).astype(np.float64)
    Xa = np.concatenate([X, np.ones((len(X), 1))], axis=1)
    H = Xa.T @ Xa / len(Xa)
    dead = np.diag(H) <= 0
    H[dead, dead] = 1.0
    H += damp * np.mean(np.diag(H)) * np.eye(n_in + 1)
    U = np.linalg.cholesky(np.linalg.inv(H)).T  # upper: inv(H) = U^T U
    Q = np.zeros((W.shape[0], n_in), dtype=np.int64)
    t0, step = time.perf_counter(), max(1, n_in // 10)
    for j in range(n_in):
        if n_in >= GPTQ_PROGRESS_COLS and j % step == 0 and j:
            el = time.perf_counter() - t0
            print(f"export: GPTQ {W.shape[0]}x{n_in}: column {j}/{n_in}, {el:.0f} s, about "
                  f"{el * (n_in - j) / j:.0f} s left", file=sys.stderr, flush=True)
        w = Wa[:, j]
        q = np.clip(round_half_away(w / s_w), -127, 127)
        Q[:, j] = q.astype(np.int64)
        err = (w - q * s_w) / U[j, j]
        Wa[:, j + 1:] -= np.outer(err, U[j, j + 1:])
    Qo = np.zeros_like(Q)
    Qo[:, perm] = Q
    return Qo, Wa[:, n_in]


def _softmax_params(out_scale: float, rounding: str) -> dict:
    """Integer softmax: x = mbqm(max - acc, m, e) in Q12 nats (< 16 nats), w = T_hi[x>>8]*T_lo[x&255] >> 44."""
    r = out_scale * 4096.0
    m, e = quantize_multiplier(r)
    dcap = min(int(math.ceil(16.0 / out_scale)), INT32_MAX)
    _check_mbqm("softmax", dcap, m, e, rounding)
    exp_hi = [int(round_half_away(math.exp(-i / 16.0) * (1 << 30))) for i in range(256)]
    exp_lo = [int(round_half_away(math.exp(-j / 4096.0) * (1 << 30))) for j in range(256)]
    return {"m": m, "e": e, "dcap": dcap, "exp_hi": exp_hi, "exp_lo": exp_lo}


FLT32_MAX = float(np.finfo(np.float32).max)


def _f32_input_box(n_in: int, spec: InputSpec) -> tuple[np.ndarray, np.ndarray]:
    """The float entry's input domain after its sanitizing (firmware_c/policy_f32.c): ranges [0, d_max]
    px, phi [-180, 180] deg, goal_dist [0, its max] px, memory one-hots [0, 1]; generic [lo, hi]."""
    if spec.generic is not None:
        return np.asarray(spec.generic.lo, dtype=np.float64), np.asarray(spec.generic.hi, dtype=np.float64)
    lo, hi = (b.astype(np.float64) for b in spec.raw_bounds(n_in))
    u = spec.raw_unit(n_in)
    return lo * u, hi * u


def _quantize_f32(fm: FloatModel, base: dict, spec: InputSpec) -> dict:
    """The float32 build, refused unless an interval bound proves every value the C computes finite:
    for each layer, every partial sum of W @ x + b over the input box stays below float32's max / 2
    (|W| @ max(|lo|, |hi|) + |b|), and the box is carried through the activation to the next layer."""
    layers = []
    lo, hi = _f32_input_box(fm.n_in, spec)
    center = np.zeros(fm.n_in)
    if spec.generic is not None:  # the first layer sees x - center (float32 of the domain's middle): no
        # cancellation of W * in_scale * x against a large input offset in float32
        center = np.asarray(spec.generic.center, dtype=np.float64)
        lo, hi = lo - center, hi - center
    for k, L in enumerate(fm.layers):
        W, b = L.W.astype(np.float64), L.b.astype(np.float64)
        if k == 0:
            b = b + W @ (fm.in_offset + fm.in_scale * center)
            W = W * fm.in_scale[None, :]
        where = f"layer {k} ({'/'.join(L.source)})"
        with np.errstate(over="ignore"):
            W32, b32 = W.astype(np.float32), b.astype(np.float32)
        if not (np.all(np.isfinite(W32)) and np.all(np.isfinite(b32))):
            raise QuantizationError(f"{where}: a weight or bias (max |w| {np.max(np.abs(W)):.3g}) is beyond "
                                    f"float32's {FLT32_MAX:.3g}: the float32 build would compute inf/NaN")
        Wd, bd = W32.astype(np.float64), b32.astype(np.float64)
        mag = np.abs(Wd) @ np.maximum(np.abs(lo), np.abs(hi)) + np.abs(bd)
        if not np.all(mag < FLT32_MAX / 2):
            o = int(np.argmax(np.where(np.isfinite(mag), mag, np.inf)))
            raise QuantizationError(f"{where}: output {o} can reach {mag[o]:.3g} over the input domain (ranges 0..d_max "
                                    f"px, phi -180..180 deg, one-hots 0/1, generic inputs [lo, hi]; interval bound), beyond float32's "
                                    f"{FLT32_MAX:.3g} / 2: the float32 build would compute inf/NaN; refused")
        c, r = (lo + hi) / 2, (hi - lo) / 2
        zc, zr = Wd @ c + bd, np.abs(Wd) @ r
        zlo, zhi = zc - zr, zc + zr
        if L.act != "linear":  # leaky with per-channel alpha: f(z) = z (z >= 0), alpha z (z < 0)
            a = L.alpha.astype(np.float64)
            cand = np.stack([np.where(zlo >= 0, zlo, a * zlo), np.where(zhi >= 0, zhi, a * zhi),
                             np.where((zlo < 0) & (zhi > 0), 0.0, np.where(zlo >= 0, zlo, a * zlo))])
            zlo, zhi = cand.min(axis=0), cand.max(axis=0)
        lo, hi = zlo, zhi
        layers.append({"n_in": int(W.shape[1]), "n_out": int(W.shape[0]), "act": L.act, "source": L.source,
                       "w": W.astype(np.float32).tolist(), "bias": b.astype(np.float32).tolist(),
                       "alpha": L.alpha.astype(np.float32).tolist()})
    base["layers"] = layers
    base["max_width"] = int(max(max(l["n_out"] for l in layers[:-1] or layers), fm.n_in))
    base["out_scale"] = 1.0
    return base
