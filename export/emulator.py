"""The integer arithmetic of the firmware in numpy: the specification the C must equal bit for bit.

Every function here has a C twin of the same name (policy_<name> in firmware_c/policy_rescale.h,
policy_fc_s8.c, policy_fc_s16.c, policy.c, policy_f32.c). All integer work is done on int64
arrays holding values the generator proved to fit the C types (int32 accumulators, int16/int8
activations). Right shifts are arithmetic (numpy `>>` on signed ints), never `//`.

    raw_from_f32(X float32 (N,n_in))          -> raw int16 (N,n_in), sanitized mask (N,)
    sanitize_raw(raw int (N,n_in))            -> raw int16 (N,n_in), sanitized mask (N,)
    forward(qm, raw (N,n_in), dump=False)     -> actions (N,), acc int32 (N,n_out) [, per-layer ints]
    sample(qm, raw (N,n_in), rng_state (N,))  -> actions, probs_q16 (N,n_out), new state
    memory_reset(n, n_prev)                   -> mem uint8 (n, max(n_prev,1)) all MEM_NONE
    memory_onehot(mem (N,k), n_prev)          -> one-hot int (N, 3 n_prev), sanitized mask (N,)
    step_raw(qm, mem, sensors (N,18))         -> actions (N,), new mem, sanitized mask (N,)
    step_sample(qm, mem, sensors, state (N,), shield=None)  # shield: a callable, e.g. world.shield.Shield
                                              -> executed actions, probs_q16, new mem, new state

Nav contract, the paper layout: n_in = 18 + 3 n_prev: columns 0..16 ranges (px), 17 phi
(centidegrees / degrees), then n_prev one-hot blocks (ahead, left, right) of the previous actions
a_{t-1}..a_{t-k} (0/1; an all-zero block = no previous action). The memory columns are sanitized like
a range with d_max = 1. Another sensor layout: its beams, [phi], [goal_dist (px)], then the blocks.
Generic contract: a plain vector, each input clamped to its domain (InputSpec, export/README.md).
The sanitizers take the input domain as an int d_max (the paper layout), a SensorLayout, an
InputSpec or the quantized model dict (spec_of).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from dataclasses import replace

from export.contract import (D_MAX_PX, MEM_NONE, N_ACTIONS, N_SENSORS, PAPER_LAYOUT, PHI_RAW_MAX,  # noqa: F401
                             PHI_UNIT, GenericInputs, SensorLayout)

INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1


def _i64(x) -> np.ndarray:
    return np.asarray(x, dtype=np.int64)


# --- rounding primitives (C: policy_rescale.h) -------------------------------------------

def round_half_away(x) -> np.ndarray:
    """Round to nearest, ties away from zero (C lround); float -> float64."""
    x = np.asarray(x, dtype=np.float64)
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def srdhm(a, b) -> np.ndarray:
    """Saturating rounding doubling high multiply: (a*b + 2^30) >> 31, INT32_MIN*INT32_MIN -> INT32_MAX."""
    a, b = _i64(a), _i64(b)
    r = (a * b + (1 << 30)) >> 31
    return np.where((a == INT32_MIN) & (b == INT32_MIN), INT32_MAX, r)


def rdbpot(x, e) -> np.ndarray:
    """Rounding divide by 2^e (0 <= e <= 31), ties away from zero."""
    x, e = _i64(x), _i64(e)
    mask = (np.int64(1) << e) - 1
    rem = x & mask
    thr = (mask >> 1) + (x < 0)
    return (x >> e) + (rem > thr)


def mbqm_double(x, m, e) -> np.ndarray:
    """rdbpot(srdhm(x * 2^max(e,0), m), max(-e,0)): TFLite Micro / CMSIS-NN double rounding."""
    x, m, e = _i64(x), _i64(m), _i64(e)
    left = np.maximum(e, 0)
    right = np.maximum(-e, 0)
    return rdbpot(srdhm(x * (np.int64(1) << left), m), right)


def mbqm_single(x, m, e) -> np.ndarray:
    """(x*m + 2^(30-e)) >> (31-e): single rounding (e <= 30, proven at generation)."""
    x, m, e = _i64(x), _i64(m), _i64(e)
    return (x * m + (np.int64(1) << (30 - e))) >> (31 - e)


def mbqm(x, m, e, rounding: str) -> np.ndarray:
    """Multiply by quantized multiplier m * 2^(e-31) with the named rounding ("double" | "single")."""
    return mbqm_double(x, m, e) if rounding == "double" else mbqm_single(x, m, e)


def quantize_multiplier(r: float, bits: int = 31) -> tuple[int, int]:
    """Real r -> (M, e) with r ~= M * 2^(e-31), 2^30 <= |M| < 2^31; r == 0 -> (0, 0); sign kept in M.

    bits: significant bits of |M| below its sign (31: the full int32 multiplier; 15: a multiple of
    2^16, M = m16 * 2^16 with m16 an int16, what the layer requantization stores, contract v2).
    """
    import math

    if not 1 <= bits <= 31:
        raise ValueError(f"multiplier bits {bits} is outside 1..31")
    if r == 0.0:
        return 0, 0
    sign = -1 if r < 0 else 1
    q, e = math.frexp(abs(r))
    M = int(round_half_away(q * (1 << bits)))
    if M == (1 << bits):
        M //= 2
        e += 1
    if e < -31:
        return 0, 0
    return sign * (M << (31 - bits)), e


# --- input sanitization (C: policy.c policy_sanitize_raw, policy_f32.c policy_raw_from_f32) --

class InputSpec:
    """The input domain of one contract (export/contract.py): a nav layout (+ n_prev one-hot blocks)
    or a generic model's per-input [lo, hi] and raw units. spec_of() builds it from a quantized model
    dict, a SensorLayout or a d_max (the paper layout with that d_max)."""

    def __init__(self, layout: SensorLayout | None = PAPER_LAYOUT, generic: GenericInputs | None = None) -> None:
        self.layout, self.generic = (None, generic) if generic is not None else (layout or PAPER_LAYOUT, None)
        self.kind = "generic" if generic is not None else "nav"
        if self.layout is not None:
            L = self.layout
            self.nb, self.d_max, self.phi, self.goal = L.n_beams, L.d_max_px, L.phi_index, L.goal_index
            self.goal_max, self.n_sensors = L.goal_dist_max_px, L.n_sensors
        else:
            self.raw_lo = np.asarray(generic.raw_lo(), dtype=np.int64)
            self.raw_hi = np.asarray(generic.raw_hi(), dtype=np.int64)
            self.lo32 = np.asarray(generic.lo, dtype=np.float32)
            self.hi32 = np.asarray(generic.hi, dtype=np.float32)
            self.scale32 = np.asarray([2.0 ** p for p in generic.p], dtype=np.float32)
            self.center32 = np.asarray(generic.center, dtype=np.float32)
            self.nan32 = np.clip(np.float32(0), self.lo32, self.hi32).astype(np.float32)

    def raw_bounds(self, n_in: int) -> tuple[np.ndarray, np.ndarray]:
        """The raw domain per input (int): ranges [0, d_max], phi [-18000, 18000], goal [0, max], one-hots [0, 1]."""
        if self.generic is not None:
            return self.raw_lo.copy(), self.raw_hi.copy()
        lo, hi = np.zeros(n_in, dtype=np.int64), np.ones(n_in, dtype=np.int64)
        hi[:self.nb] = self.d_max
        if self.phi is not None:
            lo[self.phi], hi[self.phi] = -PHI_RAW_MAX, PHI_RAW_MAX
        if self.goal is not None:
            hi[self.goal] = self.goal_max
        return lo, hi

    def raw_offset(self, n_in: int) -> np.ndarray:
        """The float-entry value of raw 0: generic c_i (the centre), nav 0."""
        if self.generic is not None:
            return np.asarray(self.generic.center, dtype=np.float64)
        return np.zeros(n_in)

    def raw_unit(self, n_in: int) -> np.ndarray:
        """Real (float-entry) units per raw unit: px 1, phi 1/100 deg, one-hots 1; generic 2^-p."""
        if self.generic is not None:
            return np.asarray([2.0 ** -p for p in self.generic.p])
        u = np.ones(n_in)
        if self.phi is not None:
            u[self.phi] = 1.0 / PHI_UNIT
        return u


def spec_of(arg) -> InputSpec:
    """InputSpec from a quantized model dict (its `sensor_layout` / `generic_inputs`), an InputSpec,
    a SensorLayout, or an int d_max (the paper layout with that range bound)."""
    if isinstance(arg, InputSpec):
        return arg
    if isinstance(arg, SensorLayout):
        return InputSpec(arg)
    if isinstance(arg, dict):
        if arg.get("kind") == "generic":
            return InputSpec(None, GenericInputs.from_dict(arg["generic_inputs"]))
        if "sensor_layout" in arg:
            return InputSpec(SensorLayout.from_dict(arg["sensor_layout"]))
        arg = arg.get("d_max_px", D_MAX_PX)
    d = int(arg)
    return InputSpec(PAPER_LAYOUT if d == D_MAX_PX else replace(PAPER_LAYOUT, d_max_px=d))


def sanitize_raw(raw, d_max=D_MAX_PX) -> tuple[np.ndarray, np.ndarray]:
    """Integer entry (d_max: an int, a model dict or an InputSpec, spec_of): nav: ranges clamped to
    [0, d_max] px, phi wrapped once into (-18000, 18000], goal_dist clamped to [0, goal_dist_max] px,
    memory one-hot entries (after the sensors) clamped to [0, 1]; generic: each input clamped to its
    raw domain [raw_lo, raw_hi]."""
    sp = spec_of(d_max)
    r = _i64(raw).copy()
    if sp.generic is not None:
        rc = np.clip(r, sp.raw_lo, sp.raw_hi)
        return rc, np.any(rc != r, axis=1)
    nb, ns = sp.nb, sp.n_sensors
    d = r[:, :nb]
    dc = np.clip(d, 0, sp.d_max)
    bad = np.any(dc != d, axis=1)
    r[:, :nb] = dc
    if sp.phi is not None:
        p = r[:, sp.phi]
        pw = np.where(p > PHI_RAW_MAX, p - 2 * PHI_RAW_MAX, np.where(p <= -PHI_RAW_MAX, p + 2 * PHI_RAW_MAX, p))
        bad |= pw != p
        r[:, sp.phi] = pw
    if sp.goal is not None:
        g = r[:, sp.goal]
        gc = np.clip(g, 0, sp.goal_max)
        bad |= gc != g
        r[:, sp.goal] = gc
    m = r[:, ns:]
    mc = np.clip(m, 0, 1)
    bad |= np.any(mc != m, axis=1)
    r[:, ns:] = mc
    return r, bad


def _round_clamped_f32(d: np.ndarray, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """NaN / < 0 -> 0, > hi -> hi, then floor(x + 0.5) in float32 (C: (int16_t)(x + 0.5f)); + changed mask."""
    f0, fh = np.float32(0.0), np.float32(0.5)
    dm = np.float32(hi)
    with np.errstate(invalid="ignore"):
        nan_d = np.isnan(d)
        lo = d < f0
        over = d > dm
        dd = np.where(nan_d | lo, f0, np.where(over, dm, d)).astype(np.float32)
        rd = np.floor((dd + fh).astype(np.float32)).astype(np.int64)
    return rd, np.any(nan_d | lo | over, axis=1)


def _round_half_away_f32(c: np.ndarray) -> np.ndarray:
    """C: c >= 0 ? (int32)(c + 0.5f) : -(int32)(-c + 0.5f), in float32."""
    fh = np.float32(0.5)
    pos = np.floor((c + fh).astype(np.float32))
    neg = -np.floor((-c + fh).astype(np.float32))
    return np.where(c >= np.float32(0), pos, neg).astype(np.int64)


def sanitize_f32(X, d_max=D_MAX_PX) -> tuple[np.ndarray, np.ndarray]:
    """The float entry's sanitizing of a generic model (C: policy_f32.c policy_sanitize_f32):
    NaN -> clamp(0, lo, hi), then clamp to [lo, hi] (float32); + changed mask. Nav models: see
    raw_from_f32 (the float32 build's nav sanitizing is policy_sanitize_f32 too, not mirrored here)."""
    sp = spec_of(d_max)
    if sp.generic is None:
        raise ValueError("sanitize_f32 is the generic contract's; a nav model's float entry is raw_from_f32")
    X = np.asarray(X, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        nan = np.isnan(X)
        x = np.where(nan, sp.nan32, X).astype(np.float32)
        xc = np.minimum(np.maximum(x, sp.lo32), sp.hi32).astype(np.float32)
        bad = np.any(nan | (xc != x), axis=1)
    return xc, bad


def raw_from_f32(X, d_max=D_MAX_PX) -> tuple[np.ndarray, np.ndarray]:
    """Float entry (px, degrees[, px][, one-hots]) -> raw int (px, centidegrees[, px][, 0/1]), float32
    arithmetic exactly as the C. Memory entries: NaN / < 0 -> 0, > 1 -> 1, then rounded half up to 0 / 1.
    goal_dist: as a range with its own max. Generic: sanitize_f32, then round_half_away((x - c) * 2^p)
    in float32."""
    sp = spec_of(d_max)
    X = np.asarray(X, dtype=np.float32)
    if sp.generic is not None:
        xc, bad = sanitize_f32(X, sp)
        return _round_half_away_f32(((xc - sp.center32).astype(np.float32) * sp.scale32).astype(np.float32)), bad
    nb, ns = sp.nb, sp.n_sensors
    rd, bad = _round_clamped_f32(X[:, :nb], sp.d_max)
    cols = [rd]
    if sp.phi is not None:
        phi = X[:, sp.phi]
        f0 = np.float32(0.0)
        with np.errstate(invalid="ignore"):
            fin = np.isfinite(phi)
            p = np.where(fin, phi, f0).astype(np.float32)
            out = fin & ((p > np.float32(180)) | (p <= np.float32(-180)))
            w = np.fmod(p, np.float32(360)).astype(np.float32)
            w = np.where(w > np.float32(180), (w - np.float32(360)).astype(np.float32), w)
            w = np.where(w <= np.float32(-180), (w + np.float32(360)).astype(np.float32), w).astype(np.float32)
            p = np.where(out, w, p).astype(np.float32)
            c = (p * np.float32(100)).astype(np.float32)
            rp = _round_half_away_f32(c)
        rp = np.where(rp <= -PHI_RAW_MAX, rp + 2 * PHI_RAW_MAX, rp)
        bad = bad | ~fin | out
        cols.append(rp[:, None])
    if sp.goal is not None:
        rg, bad_g = _round_clamped_f32(X[:, sp.goal:sp.goal + 1], sp.goal_max)
        bad = bad | bad_g
        cols.append(rg)
    rm, bad_m = _round_clamped_f32(X[:, ns:], 1)
    cols.append(rm)
    return np.concatenate(cols, axis=1), bad | bad_m


# --- the step API's memory (C: policy.c policy_memory_reset, policy_step_raw) -------------

def memory_reset(n: int, n_prev: int) -> np.ndarray:
    """n fresh policy_memory_t: prev (n, max(n_prev, 1)) uint8, all MEM_NONE (no previous action)."""
    return np.full((int(n), max(int(n_prev), 1)), MEM_NONE, dtype=np.uint8)


def memory_onehot(mem, n_prev: int) -> tuple[np.ndarray, np.ndarray]:
    """mem (N, >= n_prev) -> one-hot columns (N, 3 n_prev) int64: block j is onehot(prev[j]) for
    prev[j] in 0..2, zeros otherwise; sanitized mask: some prev[j] was neither 0..2 nor MEM_NONE."""
    mem = np.asarray(mem, dtype=np.int64).reshape(len(mem), -1)[:, :n_prev]
    out = np.zeros((mem.shape[0], N_ACTIONS * n_prev), dtype=np.int64)
    for j in range(n_prev):
        a = mem[:, j]
        rows = np.flatnonzero(a < N_ACTIONS)
        out[rows, N_ACTIONS * j + a[rows]] = 1
    bad = np.any((mem >= N_ACTIONS) & (mem != MEM_NONE), axis=1)
    return out, bad


def memory_shift(mem, actions, n_prev: int) -> np.ndarray:
    """The memory after deciding `actions`: prev[j] <- prev[j-1], prev[0] <- action (n_prev 0: the one
    entry prev[0] records the last action, which a memoryless model does not read)."""
    mem = np.array(mem, dtype=np.uint8, copy=True)
    if n_prev > 1:
        mem[:, 1:n_prev] = mem[:, :n_prev - 1].copy()
    mem[:, 0] = np.asarray(actions, dtype=np.uint8)
    return mem


def step_inputs(sensors, mem, n_prev: int) -> tuple[np.ndarray, np.ndarray]:
    """Full input rows (N, 18 + 3 n_prev) from sensors (N, 18) and the memories (int64 for integer
    sensors, float32 otherwise); + the memory-sanitized mask."""
    s = np.asarray(sensors)
    oh, bad = memory_onehot(mem, n_prev)
    if np.issubdtype(s.dtype, np.integer):
        return np.concatenate([s.astype(np.int64), oh], axis=1), bad
    return np.concatenate([s.astype(np.float32), oh.astype(np.float32)], axis=1), bad


def step_raw(qm: dict, mem, sensors) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """policy_step_raw for N independent memories: build the input, decide (argmax), shift the action in."""
    k = int(qm.get("n_prev", 0))
    x, bad_m = step_inputs(_i64(np.atleast_2d(sensors)), mem, k)
    _, bad_s = sanitize_raw(x, qm)
    act, _ = forward(qm, x)
    return act, memory_shift(mem, act, k), bad_s | bad_m


# --- the network (C: policy_quantize_input, policy_fc_s8 / policy_fc_s16, policy_argmax) ----

def quantize_input(qm: dict, raw: np.ndarray) -> np.ndarray:
    """raw int (N, n_in) -> q int16 (N, n_in): clamp(z_in + mbqm(raw, m_in, e_in), -32768, 32767)."""
    inp = qm["input"]
    q = _i64(inp["z"]) + mbqm(raw, _i64(inp["m"]), _i64(inp["e"]), qm["rounding"])
    return np.clip(q, inp["qmin"], inp["qmax"])


def fc_acc(layer: dict, x: np.ndarray) -> np.ndarray:
    """acc (N, n_out) = bias + x @ W.T in exact integers (int32 proven by the generator)."""
    W = _i64(layer["w"])
    return x @ W.T + _i64(layer["bias"])


def requantize(layer: dict, acc: np.ndarray, rounding: str, qmin: int, qmax: int) -> np.ndarray:
    """Fused activation: acc >= 0 -> mbqm(acc, m_pos, e_pos), else mbqm(acc, m_neg, e_neg); + z, clamp."""
    pos = acc >= 0
    m = np.where(pos, _i64(layer["m_pos"]), _i64(layer["m_neg"]))
    e = np.where(pos, _i64(layer["e_pos"]), _i64(layer["e_neg"]))
    return np.clip(int(layer["z_out"]) + mbqm(acc, m, e, rounding), qmin, qmax)


def argmax_first(acc: np.ndarray) -> np.ndarray:
    """Index of the maximum per row, ties -> lowest index (np.argmax returns the first)."""
    return np.argmax(acc, axis=1).astype(np.int64)


def forward(qm: dict, raw, dump: bool = False, sanitize: bool = True):
    """Integer forward of a quantized model (dict as in policy_model.json) on raw int inputs (N, n_in).

    Returns (actions (N,), acc (N, n_out) int64 holding int32) and with dump=True a list of every
    stage's integers: [raw, q_in, (acc_0, q_0), ..., acc_last].
    """
    if qm["dtype"] == "float32":
        raise ValueError("forward() is the integer emulator; use forward_f32 for the float32 build")
    raw = _i64(np.atleast_2d(raw))
    if sanitize:
        raw, _ = sanitize_raw(raw, qm)
    x = quantize_input(qm, raw)
    stages = [("raw", raw), ("q_in", x)]
    n = len(qm["layers"])
    for k, L in enumerate(qm["layers"]):
        acc = fc_acc(L, x)
        stages.append((f"acc_{k}", acc))
        if k < n - 1:
            x = requantize(L, acc, qm["rounding"], qm["qmin"], qm["qmax"])
            stages.append((f"q_{k}", x))
    act = argmax_first(acc)
    return (act, acc, stages) if dump else (act, acc)


def forward_f32(qm: dict, X) -> tuple[np.ndarray, np.ndarray]:
    """float32 build reference (float32 numpy; the C matches within 1e-5, not bit for bit) on sanitized
    float inputs; a generic model's first layer sees X - in_center (policy_f32.c policy_center_f32)."""
    h = np.asarray(X, dtype=np.float32)
    if qm.get("kind") == "generic":
        h = (h - np.asarray(qm["generic_inputs"]["in_center"], dtype=np.float32)).astype(np.float32)
    for L in qm["layers"]:
        z = h @ np.asarray(L["w"], dtype=np.float32).T + np.asarray(L["bias"], dtype=np.float32)
        h = np.where(z >= 0, z, np.asarray(L["alpha"], dtype=np.float32) * z).astype(np.float32)
    return argmax_first(h), h


# --- stochastic head (C: policy.c policy_softmax_q16, policy_xorshift32) -----------------

def xorshift32(state) -> np.ndarray:
    """One xorshift32 step (13, 17, 5) on uint32 states; returns the new state (also the draw)."""
    x = np.asarray(state, dtype=np.uint64) & 0xFFFFFFFF
    x ^= (x << np.uint64(13)) & 0xFFFFFFFF
    x ^= x >> np.uint64(17)
    x ^= (x << np.uint64(5)) & 0xFFFFFFFF
    return x


def softmax_q16(qm: dict, acc) -> np.ndarray:
    """Integer softmax weights (N, n_out) in Q16 (max element exactly 65536) from int32 accumulators."""
    sm = qm["softmax"]
    acc = _i64(acc)
    diff = acc.max(axis=1, keepdims=True) - acc  # >= 0, < 2^32 (int64 in C too)
    small = diff < int(sm["dcap"])
    x = mbqm(np.where(small, diff, 0), int(sm["m"]), int(sm["e"]), qm["rounding"])
    x = np.clip(x, 0, 65535)
    hi = np.asarray(sm["exp_hi"], dtype=np.uint64)[(x >> 8).astype(np.int64)]
    lo = np.asarray(sm["exp_lo"], dtype=np.uint64)[(x & 255).astype(np.int64)]
    w = (hi * lo + np.uint64(1 << 43)) >> np.uint64(44)
    return np.where(small, w.astype(np.int64), 0)


def sample_from_weights(w: np.ndarray, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw with one xorshift32 step: t = (u * sum) >> 32, action = first o with t < cumsum[o]."""
    w = np.asarray(w, dtype=np.uint64)
    s = w.sum(axis=1)
    new = xorshift32(state)
    t = (new * s) >> np.uint64(32)
    cum = np.cumsum(w, axis=1)
    act = np.argmax(t[:, None] < cum, axis=1).astype(np.int64)
    probs = (w * np.uint64(65536) + (s // np.uint64(2))[:, None]) // s[:, None]
    return act, probs.astype(np.int64), new.astype(np.uint32)


def sample(qm: dict, raw, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integer stochastic decision per row (state: uint32 (N,), nonzero)."""
    _, acc = forward(qm, raw)
    return sample_from_weights(softmax_q16(qm, acc), state)


def step_sample(qm: dict, mem, sensors, state, shield: Callable | None = None):
    """policy_step_sample_raw (integer sensors (N, 18)) / policy_step_sample_f32 (float sensors) for N
    independent robots, each with its own memory row and uint32 state (nonzero): the full input
    (sensors + the memory's one-hots), sample() on it (the float entry first through raw_from_f32),
    then the shield, if any: shield(sensors, drawn actions, prefer_left) -> executed actions, with
    prefer_left = the network's preferred turn (acc[1] >= acc[2]) (world.shield.Shield is the rule
    the firmware implements); the executed action is shifted into mem.
    -> (executed actions (N,), probs_q16 (N, n_out), new mem, new state uint32 (N,))."""
    k = int(qm.get("n_prev", 0))
    s = np.atleast_2d(np.asarray(sensors))
    x, _ = step_inputs(s, mem, k)
    raw = x if np.issubdtype(x.dtype, np.integer) else raw_from_f32(x, qm)[0]
    _, acc = forward(qm, raw)
    act, probs, new = sample_from_weights(softmax_q16(qm, acc), state)
    if shield is not None:
        act = np.asarray(shield(s[:, :spec_of(qm).nb], act, acc[:, 1] >= acc[:, 2]), dtype=np.int64)
    return act, probs, memory_shift(mem, act, k), new


def main(argv: list[str] | None = None) -> int:
    """python -m export.emulator: dump every stage's integers for one observation (debugging)."""
    import argparse
    import json
    from pathlib import Path

    ap = argparse.ArgumentParser(prog="python -m export.emulator", description=main.__doc__)
    ap.add_argument("--fw-dir", default="build/firmware", help="folder with policy_model.json (default %(default)s)")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--raw", help="n_in comma-separated integers: d1..d17 px, phi centidegrees[, one-hots 0/1]")
    g.add_argument("--obs", help="n_in comma-separated floats: d1..d17 px, phi degrees[, one-hots 0/1]")
    a = ap.parse_args(argv)
    qm = json.loads((Path(a.fw_dir) / "policy_model.json").read_text())
    if qm["dtype"] == "float32":
        ap.error("the float32 build has no integers to dump")
    try:
        vals = [int(v) if a.raw else float(v) for v in (a.raw or a.obs).split(",")]
    except ValueError as e:
        ap.error(f"{'--raw' if a.raw else '--obs'} {(a.raw or a.obs)!r}: {e}")
    if len(vals) != qm["n_in"]:
        ap.error(f"{'--raw' if a.raw else '--obs'}: expected {qm['n_in']} values, got {len(vals)}")
    if a.raw:
        raw = np.array([vals])
    else:
        raw, bad = raw_from_f32(np.array([vals], dtype=np.float32), qm)
        print(f"raw_from_f32: {raw[0].tolist()} (sanitized: {bool(bad[0])})")
    if raw.shape != (1, qm["n_in"]):
        ap.error(f"expected {qm['n_in']} values, got {raw.shape[1]}")
    act, acc, stages = forward(qm, raw, dump=True)
    for name, v in stages:
        print(f"{name:8s} ({v.shape[1]:3d}) {v[0].tolist()}")
    print(f"action   {int(act[0])}   (real logits = acc * {qm['out_scale']:.6g})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
