"""make test-parity: the host simulator proves the C decides what torch decides.

    python -m host_sim.parity --model build/model/policy.onnx --dtype int8 --n 100000 --episodes 200

Enters: the ONNX model (and policy.pt beside it, the torch reference), its firmware builds
(build/firmware/<dtype>/ when generated from the same model, else generated into
build/parity/fw-<sha12>/<dtype>/, never overwriting build/firmware/), the dataset CSV (vectors,
calibration of generated builds) and test.csv beside the model. Leaves: one table per dtype on
stdout, build/parity.json (every figure), exit status 0 / 1 (a tier missed) / 2 (bad input).

Inputs are the model's full step input: the 18 sensors, then for a short-memory model (metadata
n_prev k > 0) k one-hot blocks (ahead, left, right) of the previous actions.

Tiers (each printed with its tolerance). Exit status 1 on a wrong result: a bit-exact mismatch (tiers 1,
S, the tier-3 lockstep), tier 4 beyond its tolerance, or tier 3's McNemar test. The agreement figures
of tiers 2 and 3 are quantization-quality targets: printed BELOW TARGET when missed, never a failure.
  1  C vs emulator, bit-exact (tolerance 0): actions and last-layer int32 outputs on edge cases,
     dataset rows, uniform random, binary {0, d_max} and full-int16 raw vectors (raw entry); the
     same plus NaN/inf/out-of-range floats through the float entry, and its float->raw conversion.
     Memory models: the edge rows crossed with all 4^k memory states, the other rows cycling
     through them, 5% with hostile memory entries (raw -1, 2, int16 extremes, two-hot blocks;
     float NaN/inf, 0.5, 1.5, -0.0). Step API: B robots x L steps of policy_step_raw_batch,
     policy_step_f32_batch and policy_step_shielded_raw (world.shield.DEFAULT_SHIELD), memory fed
     back and reset at random episode starts, vs the input built in numpy + the emulator / the C
     decide (+ world.shield.Shield): actions and memories identical (float32 builds: this row only).
     On a mismatch: the first vector, expected and actual, the emulator's layer dump and the C
     kernels rerun layer by layer (host_sim.binding.Policy.run_layers) naming the first layer whose
     integers differ.
  S  stochastic, bit-exact: with one PRNG seed, the C's sampled actions and Q16 probabilities equal
     the emulator's over N rows (one xorshift32 step each), final state equal.
  2  C vs float model, decisions (valid memory states only): argmax agreement on the test split,
     random inputs and in-domain edge cases (memory: crossed with every memory state); probability
     error (max abs, mean abs, RMSE, cosine); disagreements listed with the float model's top-2 margin.
  3  C vs float model, closed loop: episodes on seeded worlds, each run twice from the same start,
     torch deciding / the C deciding. Memoryless models: the C's float entry
     (policy_decide_f32_batch, obs cast to float32). Memory models: the firmware's step entry
     policy_step_shielded_raw (memory and DEFAULT_SHIELD in the C) vs
     training.model.TorchPolicy(shield=world.shield.Shield(**DEFAULT_SHIELD)); every C step is also
     recomputed from the numpy-built input + policy_forward_raw + world.shield (lockstep, tolerance 0).
     Both sides sense phi / goal_dist toward what the model was trained with (its ONNX metadata
     goal_input: the map's goal, or "route": each robot's route subgoal, world.sim.BatchSim).
     Figures: share of identical trajectories (a target per dtype), first divergence step, the
     float margin there, success / collision / timeout of each side. Success gate: the exact
     two-sided McNemar test on the discordant episodes (float succeeds and C not, or the reverse):
     NOT OK only when p < 0.001, so a C exactly as good as torch fails it in at most 0.1% of runs
     (false-alarm rate <= 0.001 for every number of discordant episodes; the exact test is
     conservative, the JSON records the exact rate). --success-gate report (make demo) prints a
     significant test as SIGNIFICANT and never fails on it: a demo fails on a wrong result only.
     The paired difference of the success rates (C - float) is reported with its 95% score
     interval (Newcombe's hybrid score interval for paired proportions). One shard per world on the
     parallel backend (--backend local|ray, --workers, --ray-address; world/backend.py), merged in world
     order: the figures do not depend on the backend or the worker count.
  4  float32 C vs onnxruntime: max abs difference of probabilities and logits, argmax agreement.

The float model is torch (policy.pt next to the ONNX, when its weights hash equals the ONNX
metadata's) or else onnxruntime on the ONNX (models from other producers; tier 3 then applies
world.shield.Shield to its logits' preferred turn itself).

Generic mode: a build of the generic contract (export --contract generic; any MLP, a plain input
vector), and a nav build of another sensor layout, get tiers 1, S, 2 and 4 on vectors of the build's
own input domain (edge cases per input, the calibration rows of --calib, else --data, uniform in the
domain, full int16; NaN / inf / out-of-range floats) against onnxruntime; no step API rows; tier 3
only for the nav build (as above).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from pathlib import Path
from statistics import NormalDist

import numpy as np

from export import emulator as emu
from export.build import export as export_build, read_inputs_csv
from export.contract import D_MAX_PX, MEM_NONE, N_ACTIONS, N_RANGES, N_SENSORS, PHI_RAW_MAX, input_columns
from export.quantize import CONTRACT_VERSION
from host_sim.binding import BindingError, CMemoryPolicy, Policy, PRNGState, Shield as CShield
from host_sim.evaluate import model_goal_input, model_metadata
from world.backend import Backend, add_backend_args, backend_from_args, run_shards
from world.config import D_MAX, PAPER_LAYOUT, SensorLayout, layout_from_metadata
from world.sensors import observe
from world.shield import DEFAULT_SHIELD, Shield
from world.sim import STATUS_NAMES, BatchSim, rollout_batch
from world.suite import episode_starts
from world.world import RobotConfig
from world.generate import generate_world
from world.planner import GeodesicField

REPO = Path(__file__).resolve().parent.parent

# --- thresholds (host_sim/README.md "Parity"; printed next to each result) ---------------
AGREE_TEST = {"int8": 0.99, "int16": 0.999, "float32": 0.9999}      # tier 2, test split
AGREE_RANDOM = {"int8": 0.98, "int16": 0.998, "float32": 0.9999}    # tier 2, random in-domain inputs
# tiers 2 and 3 agreement figures are targets, reported (BELOW TARGET) and never a gate: a parity run
# fails on a wrong result (a bit-exact mismatch, the step entry's lockstep, tier 4) or on the McNemar test
IDENTICAL = {"int8": 0.40, "int16": 0.95, "float32": 0.99}
MCNEMAR_ALPHA = 0.001                                               # tier 3, success: fail when p < alpha
SUCCESS_GATES = ("fail", "report")                                  # tier 3, --success-gate (make demo: report)
CI_LEVEL = 0.95                                                     # tier 3, the paired difference's interval
F32_PROB_TOL, F32_LOGIT_TOL = 1e-5, 1e-4                            # tier 4
PER_WORLD = 10                                                      # tier 3 episodes (starts) per world
HOSTILE = 0.05                                                      # tier 1: share of rows with bad memory entries
STEP_ROBOTS, STEP_STEPS = 64, 300                                   # tier 1 step API: robots x steps


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# --- builds --------------------------------------------------------------------------------
def ensure_build(model: Path, dtype: str, build: Path, calib: Path | None, log) -> Path:
    """A firmware folder for (model, dtype): build/firmware/<dtype>/ if it matches, else generate one."""
    sha = sha256(model)
    for d in (build / "firmware" / dtype, build / "parity" / f"fw-{sha[:12]}" / dtype):
        j = d / "policy_model.json"
        if (d / "libpolicy.so").is_file() and j.is_file():
            qj = json.loads(j.read_text())
            # same model and generated by this toolchain's contract (a stale cache is rebuilt)
            if qj.get("onnx_sha256") == sha and qj.get("contract_version") == CONTRACT_VERSION:
                return d
    out = build / "parity" / f"fw-{sha[:12]}" / dtype
    if dtype != "float32" and (calib is None or not all(Path(c.strip()).is_file() for c in str(calib).split(","))):
        raise SystemExit(f"parity: no {dtype} build of {model} and no calibration CSV ({calib}): "
                         f"run `make export MODEL={model} DTYPE={dtype}` or pass --calib")
    log(f"parity: generating {dtype} build of {model} -> {out}/ (calibration {calib})")
    export_build(model, dtype, "double", calib, out)
    return out


# --- the float model -----------------------------------------------------------------------
class FloatModel:
    """probs(X float32 (N, n_in)) -> (probs (N,3) float64, logits (N,3) float64 or None); decide(X)."""

    def __init__(self, model: Path, qm: dict, prefer_torch: bool = True) -> None:
        self.onnx_path = Path(model)
        self.kind, self.torch_model = "onnxruntime", None
        pt = self.onnx_path.with_name("policy.pt")
        if prefer_torch and pt.is_file():
            self._try_torch(pt)
        if self.torch_model is None:
            self._ort = OrtModel(model, qm)
        self.desc = f"torch {pt}" if self.torch_model is not None else f"onnxruntime {model}"

    def _try_torch(self, pt: Path) -> None:
        import onnx
        import torch  # torch only when a torch checkpoint is the reference

        from training.model import load_checkpoint, weights_sha256

        meta = {p.key: p.value for p in onnx.load(str(self.onnx_path), load_external_data=False).metadata_props}
        m, _ = load_checkpoint(pt)
        if meta.get("weights_sha256") == weights_sha256(m):
            torch.set_num_threads(1)
            self.torch_model, self.kind = m.eval(), "torch"

    def probs(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        X = np.ascontiguousarray(X, dtype=np.float32)
        if self.torch_model is None:
            return self._ort.run(X)
        import torch

        out = []
        with torch.no_grad():
            for i in range(0, len(X), 65536):
                out.append(self.torch_model(torch.from_numpy(X[i:i + 65536])).numpy())
        logits = np.concatenate(out).astype(np.float64) if out else np.zeros((0, 3))
        return softmax(logits), logits

    def decide(self, X: np.ndarray) -> np.ndarray:
        """Actions as the float model decides them: argmax of its logits (torch) / probs (ort)."""
        p, z = self.probs(X)
        return np.argmax(z if z is not None else p, axis=1)

    def sim_policy(self):
        def act(poses, obs):
            return self.decide(np.asarray(obs, dtype=np.float32))
        act.__name__ = self.kind
        return act


class OrtModel:
    def __init__(self, model: Path, qm: dict) -> None:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = so.inter_op_num_threads = 1
        self.sess = ort.InferenceSession(str(model), so, providers=["CPUExecutionProvider"])
        self.inp = qm.get("onnx_input") or self.sess.get_inputs()[0].name
        self.main, self.head = qm["onnx_output"], qm.get("head", "softmax")
        lg = qm.get("onnx_logits")
        self.logits = lg if lg and lg != self.main else None

    def run(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        names = [self.main] + ([self.logits] if self.logits else [])
        res = [self.sess.run(names, {self.inp: np.ascontiguousarray(X[i:i + 8192], np.float32)})
               for i in range(0, len(X), 8192)]
        main = np.concatenate([r[0] for r in res]).astype(np.float64)
        logits = np.concatenate([r[1] for r in res]).astype(np.float64) if self.logits else None
        if self.head == "softmax":
            probs = main
        elif self.head == "logsoftmax":
            probs = np.exp(main)
        else:
            logits, probs = main, softmax(main)
        return probs, logits


def softmax(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64)
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


# --- vectors -------------------------------------------------------------------------------
def edge_raw(d_max: int = D_MAX_PX) -> np.ndarray:
    """Raw int vectors at and beyond the domain edges (the raw entry's sanitizer)."""
    rows = []
    for d in (0, d_max, 1, d_max - 1, -1, d_max + 1, -32768, 32767):
        for phi in (0, 1, -1, 18000, -17999, -18000, 17999, 9000, -9000, 18001, -18001, 32767, -32768):
            rows.append([d] * 17 + [phi])
    alt = np.where(np.arange(17) % 2 == 0, 0, d_max)
    for phi in (0, 18000, -17999):
        rows += [list(alt) + [phi], list(d_max - alt) + [phi]]
    return np.array(rows, dtype=np.int64)


def edge_f32(d_max: float = D_MAX_PX) -> np.ndarray:
    """Float vectors for the float entry: limits, rounding ties, out of range, NaN and inf."""
    nan, inf = np.nan, np.inf
    ds = [0.0, -0.0, d_max, 0.49999997, 0.5, 1.5, 499.5, 500.4999, 500.5, -1.0, -inf, inf, nan, 1e30, -1e-30, 250.25]
    ps = [0.0, -0.0, 180.0, -180.0, 179.995, -179.995, -179.994, 179.99501, 0.005, -0.005, 540.0, -540.0, 1e30,
          -1e30, inf, -inf, nan, 359.99, -359.99, 1e-40, 190.0, -190.0]
    return np.array([[d] * 17 + [p] for d in ds for p in ps], dtype=np.float32)


def edge_in_domain(d_max: float = D_MAX_PX) -> np.ndarray:
    """In-domain edge vectors for the decision tiers (the float model is defined there)."""
    rows = []
    alt = np.where(np.arange(17) % 2 == 0, 0.0, d_max)
    for base in (np.zeros(17), np.full(17, d_max), alt, d_max - alt, np.full(17, 12.0)):
        for phi in (0.0, 180.0, -179.99, 179.99, 90.0, -90.0, 5.0, -5.0, 0.01, -0.01):
            rows.append(list(base) + [phi])
    return np.array(rows, dtype=np.float32)


def random_f32(n: int, rng: np.random.Generator, d_max: float = D_MAX_PX) -> np.ndarray:
    """Uniform over the domain, 30% of the ranges at d_max (as in the world: nothing hit)."""
    d = rng.uniform(0, d_max, size=(n, 17))
    d[rng.random((n, 17)) < 0.3] = d_max
    phi = 180.0 - rng.uniform(0, 360, size=n)
    return np.concatenate([d, phi[:, None]], axis=1).astype(np.float32)


def random_raw(n: int, rng: np.random.Generator, d_max: int = D_MAX_PX) -> dict[str, np.ndarray]:
    n_full = n // 20
    n_bin = n // 10
    n_uni = max(n - n_full - n_bin, 0)
    d = rng.integers(0, d_max + 1, size=(n_uni, 17))
    d[rng.random((n_uni, 17)) < 0.3] = d_max
    uni = np.concatenate([d, rng.integers(-17999, 18001, size=(n_uni, 1))], axis=1)
    db = rng.integers(0, 2, size=(n_bin, 17)) * d_max
    binary = np.concatenate([db, rng.integers(-17999, 18001, size=(n_bin, 1))], axis=1)
    full = rng.integers(-32768, 32768, size=(n_full, 18))
    return {"uniform": uni, "binary {0,d_max}": binary, "full int16": full}


def make_raw_vectors(n: int, data_X: np.ndarray | None, seed: int = 0, d_max: int = D_MAX_PX) -> np.ndarray:
    """n raw int vectors (sensors): edges, dataset rows (float entry's rounding), uniform, binary, full int16."""
    rng = np.random.default_rng(seed)
    parts = [edge_raw(d_max)]
    if data_X is not None:
        k = min(len(data_X), n // 3)
        parts.append(emu.raw_from_f32(data_X[rng.permutation(len(data_X))[:k], :N_SENSORS], d_max)[0])
    parts += list(random_raw(max(n - sum(len(v) for v in parts), 0), rng, d_max).values())
    return np.concatenate(parts)[:max(n, len(parts[0]))].astype(np.int64)


def memory_combos(n_prev: int) -> np.ndarray:
    """All 4^k memory states as one-hot rows (4^k, 3k): every block none/ahead/left/right."""
    states = np.array(np.meshgrid(*[np.arange(-1, N_ACTIONS)] * n_prev, indexing="ij")).reshape(n_prev, -1).T
    out = np.zeros((len(states), N_ACTIONS * n_prev), np.int64)
    for j in range(n_prev):
        rows = np.flatnonzero(states[:, j] >= 0)
        out[rows, N_ACTIONS * j + states[rows, j]] = 1
    return out


def add_memory(X: np.ndarray, n_prev: int, rng: np.random.Generator, n_edge: int = 0, hostile: float = 0.0,
               f32: bool = False) -> np.ndarray:
    """Sensor rows X (N, 18) -> full step inputs (N', 18 + 3k): the first n_edge rows crossed with every
    memory state, the rest cycling through them; a share `hostile` of the rest with out-of-domain memory
    entries (raw: -1, 2, int16 extremes, 100; float: NaN, inf, 0.5, 1.5, -0.0, ...; every other one also
    two-hot). n_prev 0: X unchanged."""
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
    cols = rng.integers(0, N_ACTIONS * n_prev, size=len(h))
    mr[h, cols] = rng.choice(bad, size=len(h))
    mr[h[::2], (cols[::2] + 1) % (N_ACTIONS * n_prev)] = 1  # two-hot blocks: valid 0/1 entries, not a one-hot
    return np.concatenate([edge.astype(dt), np.concatenate([rest.astype(dt), mr], axis=1)]).astype(dt)


def read_csv_X(path: Path | None, n_prev: int = 0, layout=None) -> np.ndarray | None:
    """Dataset rows (N, n_sensors) float32, or (N, n_sensors + 3k) when the CSV carries the model's memory
    columns; layout: the model's sensor layout (None: the paper's)."""
    if path is None or not Path(path).is_file():
        return None
    if layout is not None:
        return read_inputs_csv(path, n_prev, layout).astype(np.float32)
    return read_inputs_csv(path, n_prev).astype(np.float32)


def full_inputs(X: np.ndarray | None, n_prev: int, rng: np.random.Generator) -> np.ndarray | None:
    """Rows of a dataset as full step inputs with valid memory states (its own memory columns if it has them)."""
    if X is None or X.shape[1] == N_SENSORS + N_ACTIONS * n_prev:
        return X
    return add_memory(X[:, :N_SENSORS], n_prev, rng, f32=True)


# --- tier 1 --------------------------------------------------------------------------------
def _first_diff(a_c, o_c, a_e, o_e) -> np.ndarray:
    return np.flatnonzero((a_c != a_e) | np.any(np.asarray(o_c, np.int64) != o_e, axis=1))


def explain_mismatch(pol: Policy, raw_row: np.ndarray) -> dict:
    """Emulator dump vs the C kernels rerun layer by layer for one raw vector."""
    _, _, stages = emu.forward(pol.qm, raw_row[None, :].astype(np.int64), dump=True)
    st = {k: v[0] for k, v in stages}
    info = {"emulator_dump": {k: v.tolist() for k, v in st.items()}}
    c_stages = pol.run_layers(st["q_in"])
    info["first_differing_layer"] = None
    for name, v in c_stages:
        if not np.array_equal(v, st[name]):
            j = int(np.flatnonzero(v != st[name])[0])
            info["first_differing_layer"] = {"stage": name, "index": j, "expected": int(st[name][j]),
                                             "actual": int(v[j])}
            break
    if info["first_differing_layer"] is None:
        info["note"] = ("the C kernels rerun layer by layer on the emulator's q_in agree with the emulator at every "
                        "layer: the difference is before the first layer (sanitizer / input quantization), in the "
                        "compiled weights (policy_weights.h vs policy_model.json) or in the argmax")
    return info


def tier1(pol: Policy, raw_sets: dict[str, np.ndarray], f32_sets: dict[str, np.ndarray],
          step: tuple[np.ndarray, np.ndarray, int] | None = None) -> dict:
    """Bit-exactness of the full-vector entries (raw_sets, f32_sets: full inputs) and, with
    step = (raw sensors, float sensors, seed), of the step API (step_rows)."""
    qm, res = pol.qm, {"rows": []}
    first = None
    for name, raw in raw_sets.items():
        a_c, o_c = pol.forward_raw(raw)
        a_e, o_e = emu.forward(qm, raw)
        bad = _first_diff(a_c, o_c, a_e, o_e)
        row = {"check": f"raw entry, {name}", "n": int(len(raw)), "mismatches": int(len(bad))}
        if len(bad) and first is None:
            i = int(bad[0])
            first = {"set": row["check"], "index": i, "input_raw": raw[i].tolist(),
                     "expected": {"action": int(a_e[i]), "out": o_e[i].tolist()},
                     "actual": {"action": int(a_c[i]), "out": np.asarray(o_c[i], np.int64).tolist()},
                     "first_differing_output": int(np.flatnonzero(np.asarray(o_c[i], np.int64) != o_e[i])[0])
                     if np.any(np.asarray(o_c[i], np.int64) != o_e[i]) else None,
                     "max_abs_diff": int(np.abs(np.asarray(o_c[i], np.int64) - o_e[i]).max()),
                     **explain_mismatch(pol, raw[i])}
        res["rows"].append(row)
    for name, X in f32_sets.items():
        r_c, s_c = pol.raw_from_f32(X)
        r_e, s_e = emu.raw_from_f32(X, qm)
        bad = np.flatnonzero(np.any(r_c.astype(np.int64) != r_e, axis=1) | (s_c != s_e))
        row = {"check": f"float->raw conversion, {name}", "n": int(len(X)), "mismatches": int(len(bad)),
               "sanitized": int(s_c.sum())}
        if len(bad) and first is None:
            i = int(bad[0])
            first = {"set": row["check"], "index": i, "input_f32": [repr(float(v)) for v in X[i]],
                     "expected": {"raw": r_e[i].tolist(), "sanitized": bool(s_e[i])},
                     "actual": {"raw": r_c[i].astype(int).tolist(), "sanitized": bool(s_c[i])}}
        res["rows"].append(row)
        a_c, o_c = pol.forward_f32(X)
        a_e, o_e = emu.forward(qm, r_e)
        bad = _first_diff(a_c, o_c, a_e, o_e)
        row = {"check": f"float entry, {name}", "n": int(len(X)), "mismatches": int(len(bad))}
        if len(bad) and first is None:
            i = int(bad[0])
            first = {"set": row["check"], "index": i, "input_f32": [repr(float(v)) for v in X[i]],
                     "expected": {"action": int(a_e[i]), "out": o_e[i].tolist()},
                     "actual": {"action": int(a_c[i]), "out": np.asarray(o_c[i], np.int64).tolist()},
                     **explain_mismatch(pol, r_e[i])}
        res["rows"].append(row)
    if step is not None:
        rows, f = step_rows(pol, step[0], step[1], seed=step[2])
        res["rows"] += rows
        first = first or f
    res["n"] = int(sum(r["n"] for r in res["rows"]))
    res["mismatches"] = int(sum(r["mismatches"] for r in res["rows"]))
    ok = res["mismatches"] == 0
    res["first_mismatch"] = first
    res["ok"] = bool(ok)
    return res


def step_rows(pol: Policy, raw_sensors: np.ndarray, f_sensors: np.ndarray, n_robots: int = STEP_ROBOTS,
              n_steps: int = STEP_STEPS, seed: int = 0) -> tuple[list[dict], dict | None]:
    """Tier 1, the step API: n_robots x n_steps (2% of the robots start an episode at each step,
    policy_memory_reset) through policy_step_raw_batch, policy_step_f32_batch and policy_step_shielded_raw
    (DEFAULT_SHIELD), vs the full input built in numpy from the emulator's memory + the C decide and the
    emulator (integer builds; float32: the C decide only) + world.shield. -> rows, first mismatch."""
    qm, k, is_float = pol.qm, pol.n_prev, pol.is_float
    spec, c_shield = Shield(**DEFAULT_SHIELD), CShield(**DEFAULT_SHIELD)
    rows, first = [], None
    for entry, S in (("policy_step_raw_batch", raw_sensors), ("policy_step_f32_batch", f_sensors),
                     ("policy_step_shielded_raw", raw_sensors)):
        if entry == "policy_step_shielded_raw" and pol.n_outputs != 3:
            continue  # the shield needs ahead/left/right: a build of another output count has no shielded step
        rng = np.random.default_rng([seed, 7, len(rows)])
        mem_c, mem_e = pol.memory(n_robots), emu.memory_reset(n_robots, k)
        bad = resets = 0
        for t in range(n_steps):
            restart = rng.random(n_robots) < 0.02
            resets += int(restart.sum())
            pol.reset_memory(mem_c, restart)
            mem_e[restart] = MEM_NONE
            x = S[rng.integers(0, len(S), size=n_robots)]
            full, _ = emu.step_inputs(x, mem_e, k)
            if entry == "policy_step_f32_batch":
                a_c = pol.step_f32_batch(mem_c, x)
                a_d = pol.decide_f32(full)
                a_e = a_d if is_float else emu.forward(qm, emu.raw_from_f32(full, qm)[0])[0]
            else:
                a_c = pol.step_raw_batch(mem_c, x) if entry == "policy_step_raw_batch" else pol.step_raw(mem_c, x, c_shield)
                a_d, o_d = pol.forward_raw(full)
                a_e, o_e = (a_d, o_d) if is_float else emu.forward(qm, full)
                if entry == "policy_step_shielded_raw":
                    a_d = spec(x, a_d, o_d[:, 1] >= o_d[:, 2])
                    a_e = spec(x, a_e, o_e[:, 1] >= o_e[:, 2])
            mem_e = emu.memory_shift(mem_e, a_e, k)
            wrong = np.flatnonzero((a_c != a_d) | (a_c != a_e) | np.any(mem_c.prev != mem_e, axis=1))
            bad += len(wrong)
            if len(wrong) and first is None:
                i = int(wrong[0])
                first = {"set": f"step API, {entry}", "index": t * n_robots + i, "step": t, "robot": i,
                         "input_raw" if x.dtype.kind == "i" else "input_f32": np.asarray(x[i]).tolist(),
                         "expected": {"action": int(a_e[i]), "decide": int(a_d[i]), "mem": mem_e[i].tolist()},
                         "actual": {"action": int(a_c[i]), "mem": mem_c.prev[i].tolist()}}
            mem_e = mem_c.prev.copy()  # go on from the C's memory (one mismatch is counted once)
        rows.append({"check": f"step API, {entry}" + (" (shield)" if "shielded" in entry else ""),
                     "n": n_robots * n_steps, "mismatches": int(bad), "resets": resets})
    return rows, first


def xorshift_states(seed: int, n: int) -> np.ndarray:
    """The state before each of n xorshift32 steps starting from seed -> uint32 (n,)."""
    out = np.empty(n, np.uint32)
    x = seed & 0xFFFFFFFF
    for i in range(n):
        out[i] = x
        x ^= (x << 13) & 0xFFFFFFFF
        x ^= x >> 17
        x ^= (x << 5) & 0xFFFFFFFF
    return out, x


def tier_stochastic(pol: Policy, raw: np.ndarray, seed: int, X_f32: np.ndarray | None = None) -> dict:
    """C sample_raw over all rows with one state vs the emulator's sample with the same state sequence."""
    s0 = (seed * 2654435761 + 12345) & 0xFFFFFFFF or 1
    rng = PRNGState(s0)
    a_c, p_c = pol.sample_raw(raw, rng)
    states, final = xorshift_states(s0, len(raw))
    _, acc = emu.forward(pol.qm, raw)
    a_e, p_e, _ = emu.sample_from_weights(emu.softmax_q16(pol.qm, acc), states)
    bad = np.flatnonzero((a_c != a_e) | np.any(p_c != p_e, axis=1))
    res = {"n": int(len(raw)), "seed": s0, "mismatches": int(len(bad)), "final_state_c": rng.value,
           "final_state_emulator": int(final)}
    if X_f32 is not None and len(X_f32):
        rng2 = PRNGState(s0)
        a_cf, p_cf = pol.sample_f32(X_f32, rng2)
        r_e, _ = emu.raw_from_f32(X_f32, pol.qm)
        st2, fin2 = xorshift_states(s0, len(X_f32))
        _, acc2 = emu.forward(pol.qm, r_e)
        a_ef, p_ef, _ = emu.sample_from_weights(emu.softmax_q16(pol.qm, acc2), st2)
        bad_f = np.flatnonzero((a_cf != a_ef) | np.any(p_cf != p_ef, axis=1))
        res["f32_entry"] = {"n": int(len(X_f32)), "mismatches": int(len(bad_f)) + int(rng2.value != fin2)}
        res["mismatches"] += res["f32_entry"]["mismatches"]
    if len(bad):
        i = int(bad[0])
        res["first_mismatch"] = {"index": i, "input_raw": raw[i].tolist(), "state_before": int(states[i]),
                                 "expected": {"action": int(a_e[i]), "probs_q16": p_e[i].tolist()},
                                 "actual": {"action": int(a_c[i]), "probs_q16": p_c[i].tolist()}}
    p_true = softmax(acc * pol.out_scale)
    res["max_q16_prob_err_vs_softmax"] = float(np.abs(p_e / 65536.0 - p_true).max())
    freq = np.bincount(a_c, minlength=pol.n_outputs) / max(1, len(a_c))
    res["sampled_freq"] = freq.tolist()
    res["mean_prob"] = (p_c.mean(axis=0) / 65536.0).tolist()
    res["ok"] = bool(res["mismatches"] == 0 and rng.value == final)
    return res


# --- tier 2 --------------------------------------------------------------------------------
def decision_figures(pol: Policy, fm: FloatModel, X: np.ndarray, n_list: int = 8) -> dict:
    p_f, z_f = fm.probs(X)
    a_f = np.argmax(z_f if z_f is not None else p_f, axis=1)
    a_c, o_c = pol.forward_f32(X)
    p_c = pol.probs(o_c)
    d = p_c - p_f
    srt = np.sort(p_f, axis=1)
    margin = srt[:, -1] - srt[:, -2]
    cos = np.sum(p_c * p_f, axis=1) / (np.linalg.norm(p_c, axis=1) * np.linalg.norm(p_f, axis=1))
    dis = np.flatnonzero(a_c != a_f)
    res = {"n": int(len(X)), "agree": int(len(X) - len(dis)), "agreement": float(1 - len(dis) / max(1, len(X))),
           "prob_max_abs": float(np.abs(d).max()) if d.size else 0.0,
           "prob_mean_abs": float(np.abs(d).mean()) if d.size else 0.0,
           "prob_rmse": float(np.sqrt(np.mean(d ** 2))) if d.size else 0.0,
           "cosine_mean": float(cos.mean()) if cos.size else 1.0, "cosine_min": float(cos.min()) if cos.size else 1.0,
           "disagreements": int(len(dis))}
    if len(dis):
        mm = margin[dis]
        res["disagree_margin_max"] = float(mm.max())
        res["disagree_margin_median"] = float(np.median(mm))
        res["share_of_all_with_margin_le_max"] = float(np.mean(margin <= mm.max()))
        order = dis[np.argsort(-margin[dis])][:n_list]  # the widest margins first: the worst cases
        res["listed"] = [{"index": int(i), "float_action": int(a_f[i]), "c_action": int(a_c[i]),
                          "float_probs": [round(float(v), 4) for v in p_f[i]],
                          "c_probs": [round(float(v), 4) for v in p_c[i]], "float_margin": round(float(margin[i]), 4)}
                         for i in order]
    res["median_margin_all"] = float(np.median(margin)) if len(margin) else 0.0
    return res


# --- tier 3 --------------------------------------------------------------------------------
def mcnemar_exact(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value for b and c discordant pairs: 2 P(X <= min(b, c)), X ~ Bin(b + c, 1/2)."""
    n = int(b) + int(c)
    if n == 0:
        return 1.0
    k = min(int(b), int(c))
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return float(min(1.0, 2.0 * tail))


def wilson_interval(k: int, n: int, level: float = CI_LEVEL) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n at `level` (two-sided)."""
    if n <= 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + level / 2)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def paired_diff_interval(both: int, f_only: int, c_only: int, neither: int,
                         level: float = CI_LEVEL) -> tuple[float, float]:
    """Score interval of the paired difference p_C - p_float (Newcombe 1998, paired data, method 10):
    the Wilson intervals of the two success rates, combined through the phi correlation of the paired
    2x2 table (C success / failure x float success / failure); phi's cross product C*F - C_only*F_only
    is shrunk by n/2 towards 0 when positive, kept when negative, and phi is 0 when a margin is empty.
    Unlike the Wald interval it is never empty-width at 0 discordant pairs and stays inside [-1, 1]."""
    n = both + f_only + c_only + neither
    if n <= 0:
        return -1.0, 1.0
    p_c, p_f = (both + c_only) / n, (both + f_only) / n
    lc, uc = wilson_interval(both + c_only, n, level)
    lf, uf = wilson_interval(both + f_only, n, level)
    margins = (both + c_only) * (f_only + neither) * (both + f_only) * (c_only + neither)
    cross = both * neither - c_only * f_only
    adj = cross - n / 2 if cross > n / 2 else (cross if cross < 0 else 0.0)
    phi = adj / math.sqrt(margins) if margins > 0 else 0.0
    d = p_c - p_f
    lo = d - math.sqrt(max((p_c - lc) ** 2 - 2 * phi * (p_c - lc) * (uf - p_f) + (uf - p_f) ** 2, 0.0))
    hi = d + math.sqrt(max((uc - p_c) ** 2 - 2 * phi * (uc - p_c) * (p_f - lf) + (p_f - lf) ** 2, 0.0))
    return max(-1.0, lo), min(1.0, hi)


def mcnemar_false_alarm(n_discordant: int, alpha: float = MCNEMAR_ALPHA) -> float:
    """The exact probability that the McNemar test is significant (p < alpha) for a C exactly as good as
    the float model, given n discordant episodes (each the C's or the float model's with probability
    1/2). The rejection region is k <= k* or k >= n - k*, k* the largest k with 2 P(X <= k) < alpha;
    its probability is <= alpha for every n."""
    m = int(n_discordant)
    total, tail, k_star = 2 ** m, 0, -1
    for k in range(m + 1):
        if 2 * (tail + math.comb(m, k)) >= alpha * total or 2 * k > m:
            break
        tail += math.comb(m, k)
        k_star = k
    return float(2 * tail / total) if k_star >= 0 else 0.0


def paired_success(status_f: list[str], status_c: list[str], alpha: float = MCNEMAR_ALPHA,
                   gate: str = "fail") -> dict:
    """The success check of tier 3 on paired episodes (same start, float model vs C): McNemar's exact
    test on the discordant episodes (significant when p < alpha; a failure only with gate "fail"), and
    the paired difference of the success rates (C - float) in points with its 95% score interval
    (`paired_diff_interval`)."""
    sf = np.array([s == "success" for s in status_f], bool)
    sc = np.array([s == "success" for s in status_c], bool)
    n = len(sf)
    both, neither = int(np.sum(sf & sc)), int(np.sum(~sf & ~sc))
    b, c = int(np.sum(sf & ~sc)), int(np.sum(sc & ~sf))
    diff = (c - b) / n if n else 0.0
    lo, hi = paired_diff_interval(both, b, c, neither)
    p = mcnemar_exact(b, c)
    mc = {"episodes": n, "both_success": both, "neither_success": neither, "float_only_success": b,
          "c_only_success": c, "p_value": p, "alpha": alpha, "false_alarm_rate_at_most": alpha,
          "false_alarm_rate_exact": mcnemar_false_alarm(b + c, alpha), "diff_pts": 100.0 * diff,
          "ci95_pts": [100.0 * lo, 100.0 * hi], "ci_method": "Newcombe paired score (method 10)",
          "significant": bool(p < alpha)}
    return set_success_gate(mc, gate)


def set_success_gate(mc: dict, gate: str) -> dict:
    """Tier 3's success verdict: with gate "fail" a significant McNemar test is NOT OK (exit 1); with
    "report" (make demo) it is printed SIGNIFICANT and never fails the run."""
    if gate not in SUCCESS_GATES:
        raise ValueError(f"success gate {gate!r} is not one of {', '.join(SUCCESS_GATES)}")
    mc["gate"] = gate
    mc["ok"] = bool(not mc["significant"] or gate == "report")
    return mc


def closed_loop_summary(ident: list, first_div: list, status: dict, steps_f: list, div_margin: list,
                        div_kind: list, n_worlds: int) -> dict:
    """Tier 3's figures from its paired episodes (float model vs C from the same starts)."""
    n = len(ident)

    def rates(st):
        return {s: float(np.mean([x == s for x in st])) if st else 0.0 for s in ("success", "collision", "timeout")}

    r_f, r_c = rates(status["float"]), rates(status["c"])
    by_outcome = {}
    for s_ in ("success", "collision", "timeout"):
        sel = [i for i, x in enumerate(status["float"]) if x == s_]
        if sel:
            by_outcome[s_] = {"episodes": len(sel), "identical": int(sum(ident[i] for i in sel))}
    return {"episodes": n, "worlds": n_worlds, "identical": int(sum(ident)),
            "identical_share": float(np.mean(ident)) if n else 1.0,
            "first_divergence_step": {"median": float(np.median(first_div)) if first_div else None,
                                      "min": int(min(first_div)) if first_div else None, "all": first_div},
            "float": r_f, "c": r_c, "success_diff_pts": 100.0 * abs(r_f["success"] - r_c["success"]),
            "mcnemar": paired_success(status["float"], status["c"]),
            "mean_steps_float": float(np.mean(steps_f)) if steps_f else 0.0,
            "identical_by_float_outcome": by_outcome,
            "float_margin_at_divergence": {"n": len(div_margin),
                                           "median": float(np.median(div_margin)) if div_margin else None,
                                           "max": float(np.max(div_margin)) if div_margin else None,
                                           "kinds": {k_: div_kind.count(k_) for k_ in sorted(set(div_kind))}}}


_META: dict[tuple, tuple[SensorLayout, str]] = {}


def _model_inputs(onnx_path: Path) -> tuple[SensorLayout, str]:
    key = _stamp(Path(onnx_path))
    if key not in _META:
        meta = model_metadata(onnx_path)
        _META[key] = (layout_from_metadata(meta, str(onnx_path)), model_goal_input(onnx_path, meta))
    return _META[key]


def model_layout(onnx_path: Path) -> SensorLayout:
    """The sensor layout tier 3 senses with: the ONNX metadata sensor_layout of the model
    (world.config.layout_from_metadata; absent: the paper's 17 x 180 deg), read once per file version."""
    return _model_inputs(onnx_path)[0]


def goal_input(onnx_path: Path) -> str:
    """What tier 3's phi / goal_dist point at: the goal input the model was trained with (its ONNX metadata
    goal_input, host_sim.evaluate.model_goal_input; absent: the map's goal), read once per file version."""
    return _model_inputs(onnx_path)[1]


def raw_from_layout_obs(obs: np.ndarray, layout: SensorLayout) -> np.ndarray:
    """Simulator obs (B, >= layout.n_inputs) float -> the raw int16 sensors of the C API: ranges and
    goal_dist in px, phi in centidegrees (float64, round half away from zero; a phi of -18000 is +18000),
    clipped to int16. The paper's layout: raw_from_sim_obs's numbers."""
    o = np.asarray(obs, dtype=np.float64)[:, :layout.n_inputs]
    unit = np.ones(layout.n_inputs)
    if layout.phi:
        unit[layout.phi_index] = 100.0
    r = np.sign(o) * np.floor(np.abs(o) * unit + 0.5)
    if layout.phi:
        p = layout.phi_index
        r[:, p] = np.where(r[:, p] <= -PHI_RAW_MAX, r[:, p] + 2 * PHI_RAW_MAX, r[:, p])
    return np.clip(r, -32768, 32767).astype(np.int16)


def _tier3_world(pol: Policy, fm: FloatModel, seed: int, w: int, k: int, want_visited: bool) -> dict:
    """World w of tier 3 for a memoryless model: its k starts run twice (float model, C float entry),
    sensed with the model's sensor layout (model_layout)."""
    robot = RobotConfig()
    lay = model_layout(fm.onnx_path)
    c_act = pol.sim_policy("f32")
    out = {"ident": [], "first_div": [], "status_f": [], "status_c": [], "steps_f": [], "on_traj_agree": 0,
           "on_traj_n": 0, "div_margin": [], "div_kind": []}
    visited: list[np.ndarray] = []
    world = generate_world(np.random.SeedSequence([seed, 0x70A1, w]), robot=robot)
    rng = np.random.default_rng([seed, 0x5747, w])
    starts = episode_starts(world, rng, k, robot)
    k = len(starts)

    sim = BatchSim(world, np.concatenate([starts, starts]), robot, layout=lay, goal_input=goal_input(fm.onnx_path))
    obs = sim.observe()
    hist = []
    same = np.ones(k, dtype=bool)  # pair i identical so far
    while sim.running.any():
        run = sim.running
        x = obs.astype(np.float32)  # what a robot passes to the float entry
        a = np.zeros(2 * k, dtype=np.int64)
        rf = np.flatnonzero(run[:k])
        rc = k + np.flatnonzero(run[k:])
        if rf.size:
            a[rf] = fm.decide(x[rf])
            # on-trajectory agreement: what the C would decide on the states the float model visits
            out["on_traj_agree"] += int(np.sum(pol.decide_f32(x[rf]) == a[rf]))
            out["on_traj_n"] += int(rf.size)
            if want_visited:
                visited.append(x[rf])
        if rc.size:
            a[rc] = c_act(sim.poses[rc], obs[rc])
        hist.append(np.where(run, a, -1))
        # the first divergence of a pair happens on one shared state: record the float model's margin there
        both = same & run[:k] & run[k:]
        split = np.flatnonzero(both & (a[:k] != a[k:]))
        if split.size:
            pf, _ = fm.probs(x[split])
            srt = np.sort(pf, axis=1)
            out["div_margin"].extend((srt[:, -1] - srt[:, -2]).tolist())
            for j in split:
                out["div_kind"].append("left<->right" if {int(a[j]), int(a[k + j])} == {1, 2} else "ahead<->turn")
        same &= ~(run[:k] ^ run[k:]) & ((a[:k] == a[k:]) | ~run[:k])
        sim.step(a, sense=False)
        still = sim.running
        if still.any():  # sense only the robots still driving (BatchSim.observe would cast for all)
            g = sim.goal if sim.route is None else sim.route.subgoal(sim.poses[still, :2])
            obs[still] = observe(world, sim.poses[still], g, sim.d_max, lay)
    H = np.stack(hist) if hist else np.zeros((0, 2 * k), dtype=np.int64)
    for i in range(k):
        af, ac = H[: sim.steps[i], i], H[: sim.steps[k + i], k + i]
        same_i = len(af) == len(ac) and np.array_equal(af, ac)
        out["ident"].append(bool(same_i))
        if not same_i:
            m = min(len(af), len(ac))
            dv = np.flatnonzero(af[:m] != ac[:m])
            out["first_div"].append(int(dv[0]) if len(dv) else m)
        out["status_f"].append(STATUS_NAMES[sim.status[i]])
        out["status_c"].append(STATUS_NAMES[sim.status[k + i]])
        out["steps_f"].append(int(sim.steps[i]))
    out["visited"] = np.concatenate(visited) if visited else np.zeros((0, lay.n_inputs), dtype=np.float32)
    return out


_LOADED: dict[tuple, tuple] = {}  # a worker's (Policy, FloatModel), kept for its next tier-3 shard


def _stamp(p: Path) -> tuple:
    st = Path(p).stat()
    return (str(p), st.st_size, st.st_mtime_ns)


def _loaded_key(fw_dir: Path, model: Path) -> tuple:
    fw = Path(fw_dir).resolve()
    return (str(fw), _stamp(fw / "libpolicy.so"), _stamp(Path(model)))


def tier3_shard(payload: dict) -> dict:
    """One tier-3 world in a worker (world/backend.py): the C build and the float model loaded from their
    paths (once per worker), world payload["w"] run as tier3 / tier3_memory run it."""
    key = _loaded_key(payload["fw_dir"], payload["model"])
    if key not in _LOADED:
        pol = Policy(payload["fw_dir"])
        _LOADED[key] = (pol, FloatModel(Path(payload["model"]), pol.qm))
    pol, fm = _LOADED[key]
    if payload["memory"]:
        return _tier3_memory_world(pol, fm, payload["seed"], payload["w"], payload["k"], payload["shield"])
    return _tier3_world(pol, fm, payload["seed"], payload["w"], payload["k"], payload["visited"])


def _tier3_shards(pol: Policy, fm: FloatModel, episodes: int, seed: int, backend: Backend, memory: bool,
                  want_visited: bool = False, shield: dict | None = None) -> tuple[list[dict], int]:
    """Tier 3's worlds as shards on the backend, in world order -> (per-world results, number of worlds)."""
    n_worlds = max(1, math.ceil(episodes / PER_WORLD))
    payloads, left = [], episodes
    for w in range(n_worlds):
        k = min(PER_WORLD, left)
        left -= k
        payloads.append({"fw_dir": str(pol.fw_dir), "model": str(fm.onnx_path), "seed": seed, "w": w, "k": k,
                         "memory": memory, "visited": want_visited, "shield": shield})
    key = _loaded_key(pol.fw_dir, fm.onnx_path)
    fresh = key not in _LOADED
    if fresh:  # this process runs its shards with the objects it has
        _LOADED[key] = (pol, fm)
    try:
        run = run_shards("host_sim.parity:tier3_shard", payloads, backend, desc="parity tier 3",
                         progress=False if backend.kind == "local" and backend.workers == 1 else None)
    finally:
        if fresh:
            _LOADED.pop(key, None)
    return run.results, n_worlds


def tier3(pol: Policy, fm: FloatModel, episodes: int, seed: int, visited_out: Path | None = None,
          log=print, backend: Backend = Backend()) -> dict:
    """Closed loop of a memoryless model: the float model vs the C's float entry, pair by pair; one shard per
    world on the backend (the figures do not depend on it)."""
    if pol.n_prev:
        return tier3_memory(pol, fm, episodes, seed, log, backend=backend)
    parts, n_worlds = _tier3_shards(pol, fm, episodes, seed, backend, False, visited_out is not None)
    cat = lambda name: [x for p in parts for x in p[name]]  # noqa: E731
    status = {"float": cat("status_f"), "c": cat("status_c")}
    on_traj_agree = sum(p["on_traj_agree"] for p in parts)
    on_traj_n = sum(p["on_traj_n"] for p in parts)
    res = closed_loop_summary(cat("ident"), cat("first_div"), status, cat("steps_f"), cat("div_margin"),
                              cat("div_kind"), n_worlds)
    res.update({"on_trajectory_agreement": float(on_traj_agree / max(1, on_traj_n)), "on_trajectory_decisions": on_traj_n,
                "entry": "float entry (policy_decide_f32_batch), obs float64 from observe cast to float32",
                "goal_input": goal_input(fm.onnx_path)})
    visited = [p["visited"] for p in parts if len(p["visited"])]
    if visited_out is not None and visited:
        V = np.concatenate(visited).astype(np.float64)
        lay = model_layout(fm.onnx_path)
        hdr = ",".join(list(lay.columns) + ["label"])
        lab = fm.decide(V.astype(np.float32))
        visited_out.parent.mkdir(parents=True, exist_ok=True)
        np.savetxt(visited_out, np.c_[V, lab], delimiter=",", header=hdr, comments="",
                   fmt=["%.3f"] * lay.n_inputs + ["%d"])
        res["visited_csv"] = str(visited_out)
    return res


class FloatStepPolicy:
    """The float model as a stateful closed-loop policy on the full step input (onnxruntime models of other
    producers; torch checkpoints use training.model.TorchPolicy): argmax of the logits on the sensors + the
    one-hots of its own last k executed actions, then `shield` (world.shield.Shield) on the preferred turn."""

    def __init__(self, fm: FloatModel, n_prev: int, shield: Shield | None = None) -> None:
        self.fm, self.k, self.shield = fm, n_prev, shield
        self.prev = emu.memory_reset(1, n_prev)

    def reset(self, n: int = 1) -> None:
        self.prev = emu.memory_reset(n, self.k)

    def __call__(self, poses: np.ndarray, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if len(self.prev) != len(obs):
            self.reset(len(obs))
        x = np.concatenate([obs, emu.memory_onehot(self.prev, self.k)[0].astype(np.float32)], axis=1)
        p, z = self.fm.probs(x)
        s = z if z is not None else p
        a = np.argmax(s, axis=1)
        if self.shield is not None:
            a = self.shield(obs, a, s[:, 1] >= s[:, 2])
        self.prev = emu.memory_shift(self.prev, a, self.k)
        return np.asarray(a, np.int64)


class LockstepStep:
    """The C side of tier 3 for memory models: CMemoryPolicy through policy_step_shielded_raw (the entry
    firmware calls), each decision recomputed the reference way: raw sensors (raw_from_layout_obs) + the
    one-hots of the memory before the step -> policy_forward_raw -> world.shield.Shield. Any differing
    action is a mismatch (tolerance 0). layout: the sensors (raw_from_layout_obs, the shield's cone)."""

    def __init__(self, pol: Policy, shield: dict, layout: SensorLayout = PAPER_LAYOUT) -> None:
        self.layout = layout
        self.pol, self.spec = pol, Shield(**shield, layout=layout)
        self.c = CMemoryPolicy(pol, "raw", CShield(**shield))
        self.decisions = self.mismatches = 0
        self.first: dict | None = None

    def reset(self, n: int) -> None:
        self.c.reset(n)

    def __call__(self, poses: np.ndarray, obs: np.ndarray) -> np.ndarray:
        raw = raw_from_layout_obs(obs, self.layout)
        before = self.c.mem.prev.copy() if len(self.c.mem) == len(raw) else emu.memory_reset(len(raw), self.pol.n_prev)
        a = self.c(poses, obs)
        full, _ = emu.step_inputs(raw.astype(np.int64), before, self.pol.n_prev)
        a_net, out = self.pol.forward_raw(full)
        ref = self.spec(raw, a_net, out[:, 1] >= out[:, 2])
        bad = np.flatnonzero(a != ref)
        if len(bad) and self.first is None:
            i = int(bad[0])
            self.first = {"decision": self.decisions + i, "sensors_raw": raw[i].tolist(), "memory": before[i].tolist(),
                          "step_entry": int(a[i]), "forward_raw_then_shield": int(ref[i])}
        self.mismatches += len(bad)
        self.decisions += len(a)
        return a


def _torch_step_policy(fm: FloatModel, shield: dict):
    """training.model.TorchPolicy (argmax, the shield on the logits' preferred turn) of the torch reference."""
    from training.model import TorchPolicy  # torch: only when a torch checkpoint is the reference

    return TorchPolicy(fm.torch_model, mode="argmax", seed=0, shield=Shield(**shield))


def _tier3_memory_world(pol: Policy, fm: FloatModel, seed: int, w: int, n: int, shield: dict) -> dict:
    """World w of tier 3 for a short-memory model: torch / FloatStepPolicy vs the lockstep-checked step entry."""
    robot = RobotConfig()
    k = pol.n_prev
    lay = model_layout(fm.onnx_path)  # the sensors of the model
    out = {"ident": [], "first_div": [], "status_f": [], "status_c": [], "steps_f": [], "div_margin": [],
           "div_kind": [], "lock_decisions": 0, "lock_mismatches": 0, "lock_first": None}
    world = generate_world(np.random.SeedSequence([seed, 0x70A1, w]), robot=robot)
    starts = episode_starts(world, np.random.default_rng([seed, 0x5747, w]), n, robot)
    if not len(starts):
        return out
    lock = LockstepStep(pol, shield, lay)
    flt = (_torch_step_policy(fm, shield) if fm.kind == "torch"
           else FloatStepPolicy(fm, k, Shield(**shield, layout=lay)))
    flt.reset(len(starts))
    gi = goal_input(fm.onnx_path)
    rf = rollout_batch(world, flt, starts, robot, layout=lay, goal_input=gi)
    lock.reset(len(starts))
    rc = rollout_batch(world, lock, starts, robot, layout=lay, goal_input=gi)
    route = None  # the route input's field, built at the first divergence that needs it
    for i in range(len(starts)):
        af, ac = np.asarray(rf["actions"][i]), np.asarray(rc["actions"][i])
        same = len(af) == len(ac) and np.array_equal(af, ac)
        out["ident"].append(bool(same))
        if not same:
            m = min(len(af), len(ac))
            dv = np.flatnonzero(af[:m] != ac[:m])
            t = int(dv[0]) if len(dv) else m
            out["first_div"].append(t)
            if t < m:  # the state both sides decided on: the float model's margin there
                pose = rf["paths"][i][t][None, :]
                if gi == "route" and route is None:
                    route = GeodesicField.for_world(world, robot, goal=world.goal)
                g = world.goal if gi != "route" else route.subgoal(pose[:, :2])
                o = observe(world, pose, g, None, lay).astype(np.float32)
                mem = emu.memory_reset(1, k)
                for a_prev in af[max(0, t - k):t]:
                    mem = emu.memory_shift(mem, [a_prev], k)
                pf, zf = fm.probs(np.concatenate([o, emu.memory_onehot(mem, k)[0].astype(np.float32)], axis=1))
                srt = np.sort(pf, axis=1)
                out["div_margin"].append(float(srt[0, -1] - srt[0, -2]))
                out["div_kind"].append("left<->right" if {int(af[t]), int(ac[t])} == {1, 2} else "ahead<->turn")
        out["status_f"].append(rf["status"][i])
        out["status_c"].append(rc["status"][i])
        out["steps_f"].append(len(af))
    out.update(lock_decisions=lock.decisions, lock_mismatches=lock.mismatches, lock_first=lock.first)
    return out


def tier3_memory(pol: Policy, fm: FloatModel, episodes: int, seed: int, log=print,
                 shield: dict | None = None, backend: Backend = Backend()) -> dict:
    """Closed loop of a short-memory model: torch (TorchPolicy + world.shield) vs the firmware's step entry
    policy_step_shielded_raw, on the same starts (world.sim.rollout_batch), plus the lockstep check; one
    shard per world on the backend (the figures do not depend on it)."""
    shield = dict(DEFAULT_SHIELD if shield is None else shield)
    k = pol.n_prev
    parts, n_worlds = _tier3_shards(pol, fm, episodes, seed, backend, True, shield=shield)
    cat = lambda name: [x for p in parts for x in p[name]]  # noqa: E731
    status = {"float": cat("status_f"), "c": cat("status_c")}
    res = closed_loop_summary(cat("ident"), cat("first_div"), status, cat("steps_f"), cat("div_margin"),
                              cat("div_kind"), n_worlds)
    first, offset = None, 0  # the first lockstep mismatch, its decision counted over the worlds in order
    for p in parts:
        if first is None and p["lock_first"] is not None:
            first = dict(p["lock_first"], decision=offset + p["lock_first"]["decision"])
        offset += p["lock_decisions"]
    res.update({"lockstep": {"decisions": offset, "mismatches": sum(p["lock_mismatches"] for p in parts), "first": first,
                             "check": "policy_step_shielded_raw vs policy_forward_raw on the numpy-built input + world.shield"},
                "shield": shield, "float_side": "training.model.TorchPolicy" if fm.kind == "torch" else "FloatStepPolicy",
                "entry": f"step entry policy_step_shielded_raw (memory k={k}, shield {shield}), obs rounded by "
                         "raw_from_layout_obs", "sensor_layout": model_layout(fm.onnx_path).to_dict(),
                "goal_input": goal_input(fm.onnx_path)})
    return res


# --- tier 4 --------------------------------------------------------------------------------
def tier4(pol32: Policy, ort: OrtModel, X: np.ndarray) -> dict:
    p_o, z_o = ort.run(X)
    a_c, o_c = pol32.forward_f32(X)
    p_c = softmax(o_c)
    a_o = np.argmax(z_o if z_o is not None else p_o, axis=1)
    res = {"n": int(len(X)), "prob_max_abs": float(np.abs(p_c - p_o).max()),
           "argmax_agree": int(np.sum(a_c == a_o)), "argmax_agreement": float(np.mean(a_c == a_o))}
    if z_o is not None:
        res["logit_max_abs"] = float(np.abs(o_c.astype(np.float64) - z_o).max())
    res["ok"] = bool(res["prob_max_abs"] <= F32_PROB_TOL and res.get("logit_max_abs", 0.0) <= F32_LOGIT_TOL
                     and res["argmax_agree"] == res["n"])
    return res


# --- vectors from a contract's input domain (generic models, other sensor layouts) ---------
def domain_raw_sets(pol: Policy, data_raw: np.ndarray | None, n: int, rng: np.random.Generator) -> dict:
    """Tier 1 raw-entry vectors over the build's raw domain (export.emulator.InputSpec.raw_bounds):
    edge cases (every input at lo, hi, lo - 1, hi + 1 and the int16 extremes, one at a time and all
    together), the calibration / dataset rows as the float entry rounds them, uniform in the domain,
    full int16."""
    m = pol.n_inputs
    lo, hi = pol.spec.raw_bounds(m)
    mid = (lo + hi) // 2
    rows = [lo, hi, mid]
    for v in (lo - 1, hi + 1, np.full(m, -32768), np.full(m, 32767)):
        rows.append(np.clip(v, -32768, 32767))
        for i in range(m):
            r = mid.copy()
            r[i] = np.clip(v[i], -32768, 32767)
            rows.append(r)
    sets = {"edge cases": np.array(rows, dtype=np.int64)}
    if data_raw is not None and len(data_raw):
        sets["dataset / calibration"] = data_raw[: max(1, n // 3)].astype(np.int64)
    rest = max(n - sum(len(v) for v in sets.values()), 0)
    n_full = rest // 20
    sets["uniform"] = rng.integers(lo, hi + 1, size=(rest - n_full, m))
    sets["full int16"] = rng.integers(-32768, 32768, size=(n_full, m))
    return sets


def domain_f32_edges(pol: Policy) -> np.ndarray:
    """Float-entry edge vectors: per input NaN, +-inf, lo, hi, just outside, -0.0, rounding ties
    ((k + 0.5) raw units), huge values; one input at a time on the domain's middle, and all at once."""
    m = pol.n_inputs
    unit = pol.spec.raw_unit(m).astype(np.float32)
    lo, hi = (b.astype(np.float32) * unit for b in pol.spec.raw_bounds(m))
    if pol.spec.generic is not None:
        lo, hi = np.asarray(pol.spec.generic.lo, np.float32), np.asarray(pol.spec.generic.hi, np.float32)
    mid = ((lo + hi) / 2).astype(np.float32)
    specials = [np.nan, np.inf, -np.inf, -0.0, 1e30, -1e30]
    cols = [lo, hi, lo - np.abs(lo) * 1e-3 - unit, hi + np.abs(hi) * 1e-3 + unit, mid + 0.5 * unit, mid - 0.5 * unit,
            mid + 0.49999997 * unit]
    rows = [c.astype(np.float32) for c in cols] + [np.full(m, v, np.float32) for v in specials]
    for v in specials:
        for i in range(m):
            r = mid.copy()
            r[i] = v
            rows.append(r)
    for c in cols:
        for i in range(m):
            r = mid.copy()
            r[i] = c[i]
            rows.append(r)
    return np.array(rows, dtype=np.float32)


def domain_random_f32(pol: Policy, n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform in-domain float inputs (the decision tiers' random set): generic: per input uniform in
    [lo, hi]; nav layouts: ranges uniform in [0, d_max] (30 % at d_max), phi in (-180, 180], goal_dist
    in [0, max], and valid one-hot memory blocks (none / ahead / left / right)."""
    sp, m = pol.spec, pol.n_inputs
    if sp.generic is not None:
        lo, hi = np.asarray(sp.generic.lo, np.float64), np.asarray(sp.generic.hi, np.float64)
        return rng.uniform(lo, hi, size=(n, m)).astype(np.float32)
    d = rng.uniform(0, sp.d_max, size=(n, sp.nb))
    d[rng.random(d.shape) < 0.3] = sp.d_max
    cols = [d]
    if sp.phi is not None:
        cols.append((180.0 - rng.uniform(0, 360, size=n))[:, None])
    if sp.goal is not None:
        cols.append(rng.uniform(0, sp.goal_max, size=(n, 1)))
    X = np.concatenate(cols, axis=1)
    if pol.n_prev:
        X = add_memory(X, pol.n_prev, rng, f32=True)
    return X.astype(np.float32)


def domain_tier_sets(pol: Policy, data_X: np.ndarray | None, n: int, rng: np.random.Generator):
    """(raw_sets, f32_sets, decision sets) of tiers 1 and 2 for a build of any contract."""
    if data_X is not None and pol.n_prev and data_X.shape[1] == pol.n_sensors:
        data_X = add_memory(data_X, pol.n_prev, rng, f32=True)
    data_X = None if data_X is None else data_X[rng.permutation(len(data_X))[: max(1, n // 4)]].astype(np.float32)
    data_raw = None if data_X is None else emu.raw_from_f32(data_X, pol.qm)[0]
    raw_sets = domain_raw_sets(pol, data_raw, n, rng)
    f32_sets = {"edge cases (NaN/inf/out of range)": domain_f32_edges(pol)}
    if data_X is not None:
        f32_sets["dataset / calibration"] = data_X
    rnd = domain_random_f32(pol, max(n - sum(len(v) for v in f32_sets.values()), 1), rng)
    f32_sets["random"] = rnd
    sets2 = {}
    if data_X is not None:
        sets2["dataset / calibration"] = data_X
    sets2["random"] = rnd
    return raw_sets, f32_sets, sets2


def generic_data(pol: Policy, data: Path | None, calib) -> np.ndarray | None:
    """A generic build's calibration rows (export.build.read_generic_calib), for the dataset vectors."""
    from export.build import read_generic_calib

    src = calib or data
    if src is None or not all(Path(c.strip()).is_file() for c in str(src).split(",") if c.strip()):
        return None
    return read_generic_calib(src, pol.n_inputs).astype(np.float32)


def _integer_tiers(T: dict, pol: Policy, raw_sets: dict, f32_sets: dict, step, n: int, seed: int) -> None:
    """Tiers 1 (with the step sets, if any) and S of an integer build into T, each with its seconds."""
    t = time.time()
    T["1"] = tier1(pol, raw_sets, f32_sets, step)
    T["1"]["seconds"] = round(time.time() - t, 2)
    t = time.time()
    all_raw = np.concatenate(list(raw_sets.values()))
    T["S"] = tier_stochastic(pol, all_raw[:n], seed, np.concatenate(list(f32_sets.values()))[: max(1, n // 10)])
    T["S"]["seconds"] = round(time.time() - t, 2)


def run_domain_dtype(dtype: str, model: Path, build: Path, n: int, seed: int, data: Path | None, calib,
                     fw: Path, pol: Policy, log=print, episodes: int = 0, visited_out: Path | None = None,
                     success_gate: str = "fail", backend: Backend = Backend()) -> dict:
    """Tiers 1, S, 2 and 4 of a build of the generic contract (or any contract: the vectors come from its
    input domain), against onnxruntime on the ONNX as the float model. No step API rows. Tier 3 only for a
    nav build with episodes > 0 (tier3(), as run_dtype calls it)."""
    t0 = time.time()
    fm = FloatModel(model, pol.qm, prefer_torch=False)
    out: dict = {"dtype": dtype, "fw_dir": str(fw), "rounding": pol.rounding, "model": str(model),
                 "model_sha256": pol.model_sha256, "float_model": fm.desc, "n_prev": pol.n_prev,
                 "contract": pol.kind, "tiers": {}}
    rng = np.random.default_rng([seed, 1])
    data_X = generic_data(pol, data, calib) if pol.kind == "generic" else read_csv_X(data, pol.n_prev, pol.layout)
    raw_sets, f32_sets, sets2 = domain_tier_sets(pol, data_X, n, rng)
    T = out["tiers"]
    if dtype != "float32":
        _integer_tiers(T, pol, raw_sets, f32_sets, None, n, seed)
    else:
        T["1"] = {"skipped": "float32 build: no integer contract (tier 4)", "ok": True}
        T["S"] = {"skipped": "float32 build: float softmax (expf) has no bit-exact specification", "ok": True}
    t = time.time()
    T["2"] = {"sets": {name: decision_figures(pol, fm, v) for name, v in sets2.items()}}
    first = next(iter(T["2"]["sets"]))
    T["2"]["threshold_test"] = AGREE_TEST[dtype]
    T["2"]["threshold_random"] = AGREE_RANDOM[dtype]
    T["2"]["target_met"] = bool(T["2"]["sets"][first]["agreement"] >= AGREE_TEST[dtype]
                                and T["2"]["sets"]["random"]["agreement"] >= AGREE_RANDOM[dtype])
    T["2"]["ok"] = True
    T["2"]["seconds"] = round(time.time() - t, 2)
    if pol.kind == "nav" and episodes > 0:
        t = time.time()
        T["3"] = tier3(pol, FloatModel(model, pol.qm), episodes, seed, visited_out, log, backend=backend)
        T["3"]["threshold_identical"] = IDENTICAL[dtype]
        T["3"]["target_met"] = bool(T["3"]["identical_share"] >= IDENTICAL[dtype])
        set_success_gate(T["3"]["mcnemar"], success_gate)
        T["3"]["ok"] = bool(T["3"]["mcnemar"]["ok"] and T["3"].get("lockstep", {}).get("mismatches", 0) == 0)
        T["3"]["seconds"] = round(time.time() - t, 2)
    else:
        T["3"] = {"skipped": f"{pol.kind} contract: no closed loop" if pol.kind == "generic" else "EPISODES=0",
                  "ok": True}
    t = time.time()
    fw32 = fw if dtype == "float32" else ensure_build(model, "float32", build, calib, log)
    pol32 = Policy(fw32)
    pol32.check_model(model)
    T["4"] = tier4(pol32, OrtModel(model, pol32.qm), np.concatenate(list(sets2.values())))
    T["4"]["fw_dir"] = str(fw32)
    T["4"]["seconds"] = round(time.time() - t, 2)
    out["ok"] = bool(all(v.get("ok", True) for v in T.values()))
    out["seconds"] = round(time.time() - t0, 2)
    return out


# --- driver --------------------------------------------------------------------------------
def run_dtype(dtype: str, model: Path, build: Path, n: int, episodes: int, seed: int, data: Path | None,
              calib: Path | None, test_csv: Path | None, visited_out: Path | None, fw_dir: Path | None,
              log=print, success_gate: str = "fail", backend: Backend = Backend()) -> dict:
    t0 = time.time()
    fw = fw_dir or ensure_build(model, dtype, build, calib, log)
    pol = Policy(fw)
    pol.check_model(model)
    if pol.kind == "generic":  # tiers 1, S, 2, 4 on the generic contract's input domain
        return run_domain_dtype(dtype, model, build, n, seed, data, calib, fw, pol, log)
    if not pol.layout.is_paper:  # another sensor layout: tiers 1, S, 2, 4 on its domain (+ tier 3)
        return run_domain_dtype(dtype, model, build, n, seed, data, calib, fw, pol, log, episodes, visited_out,
                                success_gate, backend)
    fm = FloatModel(model, pol.qm)
    k = pol.n_prev
    out: dict = {"dtype": dtype, "fw_dir": str(fw), "rounding": pol.rounding, "model": str(model),
                 "model_sha256": pol.model_sha256, "float_model": fm.desc, "n_prev": k,
                 "input_columns": input_columns(k), "tiers": {}}
    rng = np.random.default_rng([seed, 1])
    mrng = np.random.default_rng([seed, 2])
    data_X = read_csv_X(data, k)
    test_X = full_inputs(read_csv_X(test_csv, k), k, np.random.default_rng([seed, 3]))
    d_max = pol.d_max_px
    # sensor vector sets (tier 1 raw entry: edges, dataset, random; float entry: edges incl. NaN, dataset, random)
    k_data = 0 if data_X is None else min(len(data_X), n // 4)
    data_sel = None if data_X is None else data_X[rng.permutation(len(data_X))[:k_data]]
    raw_sets = {"edge cases": edge_raw(d_max)}
    if data_sel is not None:
        raw_sets["dataset"] = emu.raw_from_f32(data_sel[:, :N_SENSORS], d_max)[0]
    raw_sets.update(random_raw(max(n - sum(len(v) for v in raw_sets.values()), 0), rng, d_max))
    f32_sets = {"edge cases (NaN/inf/out of range)": edge_f32(d_max)}
    if data_sel is not None:
        f32_sets["dataset"] = data_sel[:, :N_SENSORS]
    f32_sets["random"] = random_f32(max(n - sum(len(v) for v in f32_sets.values()), 0), rng, d_max)
    # the step API's sensors (in domain) before the memory columns are added
    step_raw_s = np.concatenate([raw_sets.get("dataset", raw_sets["uniform"][:0]), raw_sets["uniform"]])
    step_f_s = f32_sets["random"]
    if k:  # full step inputs: edges x every memory state, the rest cycling through them, 5% hostile
        def mem_sets(sets, f32):
            return {name: add_memory(X, k, mrng, n_edge=len(X) if name.startswith("edge") else 0,
                                     hostile=0.0 if name.startswith("edge") else HOSTILE, f32=f32)
                    for name, X in sets.items()}
        raw_sets, f32_sets_full = mem_sets(raw_sets, False), mem_sets(f32_sets, True)
    else:
        f32_sets_full = f32_sets
    T = out["tiers"]
    step = (step_raw_s, step_f_s, seed) if len(step_raw_s) and len(step_f_s) else None
    if dtype != "float32":
        _integer_tiers(T, pol, raw_sets, f32_sets_full, step, n, seed)
    else:
        t = time.time()
        T["1"] = tier1(pol, {}, {}, step)  # the step API vs the numpy-built input + the C decide
        T["1"]["note"] = "float32 build: no integer contract (tier 4 checks it against onnxruntime); step API only"
        T["1"]["seconds"] = round(time.time() - t, 2)
        T["S"] = {"skipped": "float32 build: float softmax (expf) has no bit-exact specification", "ok": True}
    # tier 2 (valid memory states only)
    t = time.time()
    sets2 = {}
    if test_X is not None:
        sets2["test split"] = test_X
    elif data_X is not None:
        sets2["dataset (no test split found)"] = full_inputs(data_X[: max(1, n // 4)], k, mrng)
    sets2["random"] = full_inputs(f32_sets["random"], k, mrng)
    ed = edge_in_domain(d_max)
    sets2["edge cases"] = add_memory(ed, k, mrng, n_edge=len(ed), f32=True)
    T["2"] = {"sets": {name: decision_figures(pol, fm, v) for name, v in sets2.items()}}
    first = next(iter(T["2"]["sets"]))
    T["2"]["threshold_test"] = AGREE_TEST[dtype]
    T["2"]["threshold_random"] = AGREE_RANDOM[dtype]
    # a quantization-quality target, reported: the gate of a parity run is a wrong result, not a statistic
    T["2"]["target_met"] = bool(T["2"]["sets"][first]["agreement"] >= AGREE_TEST[dtype]
                                and T["2"]["sets"]["random"]["agreement"] >= AGREE_RANDOM[dtype])
    T["2"]["ok"] = True
    T["2"]["seconds"] = round(time.time() - t, 2)
    # tier 3
    if episodes > 0:
        t = time.time()
        T["3"] = tier3(pol, fm, episodes, seed, visited_out, log, backend=backend)
        T["3"]["threshold_identical"] = IDENTICAL[dtype]
        T["3"]["target_met"] = bool(T["3"]["identical_share"] >= IDENTICAL[dtype])  # reported, not a gate
        set_success_gate(T["3"]["mcnemar"], success_gate)
        T["3"]["ok"] = bool(T["3"]["mcnemar"]["ok"] and T["3"].get("lockstep", {}).get("mismatches", 0) == 0)
        T["3"]["seconds"] = round(time.time() - t, 2)
    else:
        T["3"] = {"skipped": "EPISODES=0", "ok": True}
    # tier 4
    t = time.time()
    fw32 = fw if dtype == "float32" else ensure_build(model, "float32", build, calib, log)
    pol32 = Policy(fw32)
    pol32.check_model(model)
    X4 = np.concatenate(list(sets2.values()))
    T["4"] = tier4(pol32, OrtModel(model, pol32.qm), X4)
    T["4"]["fw_dir"] = str(fw32)
    T["4"]["seconds"] = round(time.time() - t, 2)
    out["ok"] = bool(all(v.get("ok", True) for v in T.values()))
    out["seconds"] = round(time.time() - t0, 2)
    return out


def _pct(x: float) -> str:
    return f"{100 * x:.3f}%"


def print_table(r: dict, file=sys.stdout) -> None:
    def p(*a):
        print(*a, file=file)

    T = r["tiers"]
    p(f"\n== parity {r['dtype']} (rounding {r['rounding']})  C: {r['fw_dir']}/libpolicy.so  "
      f"model: {r['model']} ({r['model_sha256'][:12]})  float model: {r['float_model']}")
    p(f"{'tier':<5}{'check':<52}{'vectors':>9}  {'result':<58}{'tolerance':<22}status")
    line = "-" * 154

    def row(tier, check, n, result, tol, ok, target=False, status=None):
        status = status or ("OK" if ok else ("BELOW TARGET" if target else "NOT OK"))
        p(f"{tier:<5}{check:<52}{n:>9}  {result:<58}{tol:<22}{status}")

    p(line)
    t1 = T["1"]
    if "skipped" in t1:
        row("1", "C vs emulator, bit-exact", "-", "n/a: " + t1["skipped"][:44], "-", True)
    else:
        for x in t1["rows"]:
            row("1", x["check"][:51], x["n"], f"{x['mismatches']} mismatches"
                + (f" ({x['sanitized']} sanitized)" if "sanitized" in x else ""), "0 (bit-exact)", x["mismatches"] == 0)
    ts = T["S"]
    if "skipped" in ts:
        row("S", "stochastic: C vs emulator, same seed", "-", "n/a", "-", True)
    else:
        row("S", f"stochastic: sample_raw, one seed (0x{ts['seed']:08x})", ts["n"],
            f"{ts['mismatches'] - ts.get('f32_entry', {}).get('mismatches', 0)} mismatches, final state "
            + ("equal" if ts["final_state_c"] == ts["final_state_emulator"] else "DIFFERS"), "0 (bit-exact)",
            ts["ok"])
        if "f32_entry" in ts:
            row("S", "stochastic: sample_f32, same seed", ts["f32_entry"]["n"],
                f"{ts['f32_entry']['mismatches']} mismatches", "0 (bit-exact)", ts["f32_entry"]["mismatches"] == 0)
    p(line)
    t2 = T["2"]
    for i, (name, x) in enumerate(t2["sets"].items()):
        thr = t2["threshold_test"] if i == 0 else (t2["threshold_random"] if name == "random" else None)
        ok = True if thr is None else x["agreement"] >= thr
        row("2", f"decisions vs float model, {name}"[:51], x["n"],
            f"agree {_pct(x['agreement'])} ({x['disagreements']} differ)",
            f">= {_pct(thr)} (target)" if thr is not None else "(reported)", ok, target=True)
        row("", "  probabilities", "", f"max {x['prob_max_abs']:.4f} mean {x['prob_mean_abs']:.1e} "
            f"rmse {x['prob_rmse']:.1e} cos {x['cosine_mean']:.5f}", "(reported)", True)
        if x["disagreements"]:
            row("", "  disagreements: float top-2 margin", "",
                f"max {x['disagree_margin_max']:.4f} median {x['disagree_margin_median']:.4f}",
                f"({_pct(x['share_of_all_with_margin_le_max'])} <= max)", True)
            for d in x.get("listed", [])[:3]:  # the widest float margins: the worst disagreements
                p(f"{'':5}{'':52}{'':9}    #{d['index']}: float {d['float_probs']} -> {d['float_action']}, "
                  f"C {d['c_probs']} -> {d['c_action']}, margin {d['float_margin']:.4f}")
    p(line)
    t3 = T["3"]
    if "skipped" in t3:
        row("3", "closed loop", "-", "n/a: " + t3["skipped"], "-", True)
    else:
        row("3", "closed loop: identical trajectories", t3["episodes"],
            f"{t3['identical']}/{t3['episodes']} = {_pct(t3['identical_share'])}",
            f">= {_pct(t3['threshold_identical'])} (target)",
            t3["identical_share"] >= t3["threshold_identical"], target=True)
        fd = t3["first_divergence_step"]
        row("", "  first divergence step (diverging episodes)", len(fd["all"]),
            "-" if fd["median"] is None else f"median {fd['median']:.0f}, min {fd['min']}", "(reported)", True)
        bo = t3.get("identical_by_float_outcome", {})
        if bo:
            row("", "  identical, by the float model's outcome", "",
                ", ".join(f"{k} {v['identical']}/{v['episodes']}" for k, v in bo.items()), "(reported)", True)
        dm = t3.get("float_margin_at_divergence", {})
        if dm.get("n"):
            row("", "  float top-2 margin at the divergence state", dm["n"],
                f"median {dm['median']:.4f}, max {dm['max']:.4f}; "
                + ", ".join(f"{k} {v}" for k, v in dm.get("kinds", {}).items()), "(reported)", True)
        if "on_trajectory_agreement" in t3:
            row("", "  on-trajectory decision agreement", t3["on_trajectory_decisions"],
                _pct(t3["on_trajectory_agreement"]), "(reported)", True)
        if "lockstep" in t3:
            ls = t3["lockstep"]
            row("3", "step entry vs forward_raw + shield, lockstep", ls["decisions"], f"{ls['mismatches']} mismatches",
                "0 (bit-exact)", ls["mismatches"] == 0)
        f, c = t3["float"], t3["c"]
        row("", "  success / collision / timeout, float model", t3["episodes"],
            f"{_pct(f['success'])} / {_pct(f['collision'])} / {_pct(f['timeout'])}", "", True)
        row("", "  success / collision / timeout, C", t3["episodes"],
            f"{_pct(c['success'])} / {_pct(c['collision'])} / {_pct(c['timeout'])}", "", True)
        mc = t3["mcnemar"]
        row("", "  success C - float (paired), 95% score interval", t3["episodes"],
            f"{mc['diff_pts']:+.2f} points [{mc['ci95_pts'][0]:+.2f}, {mc['ci95_pts'][1]:+.2f}]", "(reported)", True)
        gate = mc.get("gate", "fail")
        row("3", "closed loop: success, exact McNemar (discordant)", mc["float_only_success"] + mc["c_only_success"],
            f"float only {mc['float_only_success']}, C only {mc['c_only_success']}: p = {mc['p_value']:.3g}",
            f"p >= {mc['alpha']:g} (false alarm <= {mc['alpha']:g})" if gate == "fail" else f"p >= {mc['alpha']:g} (reported)",
            mc["ok"],
            status="SIGNIFICANT" if mc["significant"] and gate == "report" else None)
    p(line)
    t4 = T["4"]
    row("4", "float32 C vs onnxruntime, probabilities", t4["n"], f"max |dp| {t4['prob_max_abs']:.2e}",
        f"<= {F32_PROB_TOL:g}", t4["prob_max_abs"] <= F32_PROB_TOL)
    if "logit_max_abs" in t4:
        row("4", "float32 C vs onnxruntime, logits", t4["n"], f"max |dz| {t4['logit_max_abs']:.2e}",
            f"<= {F32_LOGIT_TOL:g}", t4["logit_max_abs"] <= F32_LOGIT_TOL)
    row("4", "float32 C vs onnxruntime, argmax", t4["n"], f"agree {_pct(t4['argmax_agreement'])}", "100%",
        t4["argmax_agree"] == t4["n"])
    p(line)
    p(f"{r['dtype']}: {'OK' if r['ok'] else 'NOT OK'} ({r['seconds']:.1f} s)")
    _print_failures(r, p)


def _print_failures(r: dict, p) -> None:
    T = r["tiers"]
    fm = T["1"].get("first_mismatch")
    if fm:
        p(f"tier 1 FAILED: first mismatch in [{fm['set']}] vector {fm['index']}")
        p(f"  input    {fm.get('input_raw', fm.get('input_f32'))}")
        p(f"  expected {fm['expected']}  (emulator)")
        p(f"  actual   {fm['actual']}  (C)")
        if fm.get("max_abs_diff") is not None:
            p(f"  max |diff| {fm['max_abs_diff']}, first differing output {fm.get('first_differing_output')}")
        if fm.get("first_differing_layer"):
            L = fm["first_differing_layer"]
            p(f"  C kernels rerun layer by layer: first difference at stage {L['stage']} index {L['index']}: "
              f"expected {L['expected']}, actual {L['actual']}")
        elif "note" in fm:
            p(f"  {fm['note']}")
        if "emulator_dump" in fm:
            p("  emulator dump: " + "; ".join(f"{k} {v[:8]}{'...' if len(v) > 8 else ''}"
                                              for k, v in fm["emulator_dump"].items()))
        raw = fm.get("input_raw") or (fm.get("emulator_dump", {}).get("raw"))
        if raw:
            p(f"  next: python -m host_sim.parity --explain {r['fw_dir']} --raw {','.join(str(v) for v in raw)}")
    if T["S"].get("first_mismatch"):
        x = T["S"]["first_mismatch"]
        p(f"stochastic FAILED: row {x['index']} (state before 0x{x['state_before']:08x}) input {x['input_raw']}: "
          f"expected {x['expected']}, actual {x['actual']}")
    if not T["2"].get("target_met", True):
        p(f"tier 2 below target: decisions differ on near-ties or worse; listed disagreements (widest float margin first):")
        for name, x in T["2"]["sets"].items():
            for d in x.get("listed", [])[:5]:
                p(f"  [{name}] {d}")
        p("  next: recalibrate (make export CALIB=<visited states CSV>), try DTYPE=int16, or QAT (training/qat.py)")
    mc = T["3"].get("mcnemar", {})
    if mc.get("significant"):
        p(f"tier 3 success differs (McNemar p = {mc['p_value']:.3g} < {mc['alpha']:g}): C {mc['diff_pts']:+.2f} points vs "
          f"the float model, 95% interval [{mc['ci95_pts'][0]:+.2f}, {mc['ci95_pts'][1]:+.2f}]"
          + (" (reported: --success-gate report)" if mc.get("gate") == "report" else "")
          + "; levers as for a missed identical-trajectory target below")
    ls = T["3"].get("lockstep", {})
    if ls.get("mismatches"):
        p(f"tier 3 FAILED: the step entry differs from policy_forward_raw + world.shield on {ls['mismatches']} "
          f"decisions; first: {ls['first']}")
    if not T["3"].get("target_met", True):
        p("tier 3 below target: trajectories split on near-ties (see the float margin at the divergence state; "
          "every figure is in the JSON). Levers: DTYPE=int16; quantization-aware fine-tuning (python -m training.qat "
          "--visited <csv>, host_sim/README.md); calibration on visited states (--visited-csv build/parity/visited.csv, "
          "then python -m export ... --calib build/parity/visited.csv --out-dir <dir>, and --fw-dir <dir>)")
    if not T["4"].get("ok", True):
        p(f"tier 4 FAILED: float32 C vs onnxruntime beyond tolerance: {T['4']}; "
          f"next: python -m host_sim.parity --dtype float32 --model {r.get('model', '<model.onnx>')}")


def explain(fw_dir: str, raw: str) -> int:
    pol = Policy(fw_dir)
    try:
        v = np.array([int(s) for s in (raw or "").split(",")], dtype=np.int64)
    except ValueError:
        v = None
    if v is None or v.shape != (pol.n_inputs,) or np.any(v < -32768) or np.any(v > 32767):
        print(f"parity: error: --raw {raw!r}: expected {pol.n_inputs} comma-separated int16 integers (px, "
              f"centidegrees{', one-hots' if pol.n_prev else ''})", file=sys.stderr)
        return 2
    a_c, o_c = pol.forward_raw(v[None, :])
    a_e, o_e = emu.forward(pol.qm, v[None, :])
    print(f"C        action {a_c[0]} out {o_c[0].tolist()}")
    print(f"emulator action {a_e[0]} out {o_e[0].tolist()}")
    info = explain_mismatch(pol, v)
    c_st = dict(pol.run_layers(np.array(info["emulator_dump"]["q_in"])))
    for k, e in info["emulator_dump"].items():
        c = c_st.get(k)
        mark = "" if c is None else ("  C kernels: equal" if np.array_equal(c, e) else f"  C kernels: {c.tolist()}")
        print(f"  {k:6s} {e}{mark}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host_sim.parity", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(REPO / "build/model/policy.onnx"))
    ap.add_argument("--dtype", default="int8", help="int8 | int16 | float32 | a comma list | all (default int8)")
    ap.add_argument("--build", default=str(REPO / "build"), help="build root (default %(default)s)")
    ap.add_argument("--fw-dir", default=None, help="check this firmware folder instead of finding/building one")
    ap.add_argument("--n", type=int, default=100000, help="tier 1/2/S vectors (default %(default)s)")
    ap.add_argument("--episodes", type=int, default=200, help="tier 3 episodes (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--success-gate", default="fail", choices=SUCCESS_GATES,
                    help="tier 3's McNemar test: fail = exit 1 when p < %g (false-alarm rate <= %g); report = print "
                         "it (SIGNIFICANT) and never fail on it, as make demo does (default %%(default)s)"
                         % (MCNEMAR_ALPHA, MCNEMAR_ALPHA))
    ap.add_argument("--data", default=str(REPO / "build/data/expert.csv"), help="dataset CSV (vectors)")
    ap.add_argument("--calib", default=None, help="calibration CSV(s, comma-separated) when a build is generated (default --data)")
    ap.add_argument("--test-csv", default=None, help="test split CSV (default test.csv next to --model)")
    ap.add_argument("--json", default=None, help="report (default <build>/parity.json)")
    ap.add_argument("--visited-csv", default=None, help="write the states the float model visits in tier 3 (CSV)")
    ap.add_argument("--explain", default=None, metavar="FW_DIR", help="with --raw: one vector layer by layer")
    ap.add_argument("--raw", default=None, help="18 comma-separated raw ints for --explain")
    add_backend_args(ap)  # tier 3's worlds as shards; the figures do not depend on it
    a = ap.parse_args(argv)
    backend = backend_from_args(a, ap)
    if a.explain:
        return explain(a.explain, a.raw)
    model = Path(a.model)
    if not model.is_file():
        print(f"parity: {model}: no such model (make train writes build/model/policy.onnx; or pass MODEL=)",
              file=sys.stderr)
        return 2
    dtypes = ["int8", "int16", "float32"] if a.dtype == "all" else [d.strip() for d in a.dtype.split(",")]
    for d in dtypes:
        if d not in AGREE_TEST:
            ap.error(f"--dtype {d!r} is not int8, int16, float32 or all")
    build = Path(a.build)
    data = Path(a.data) if a.data else None
    calib = a.calib if a.calib else data  # one CSV or a comma list (export.build.read_calib)
    test_csv = Path(a.test_csv) if a.test_csv else model.with_name("test.csv")
    if not test_csv.is_file():
        test_csv = None
    t0 = time.time()
    report = {"model": str(model), "seed": a.seed, "n": a.n, "episodes": a.episodes, "success_gate": a.success_gate,
              "thresholds": {"tier1": 0, "stochastic": 0, "tier2_test": AGREE_TEST, "tier2_random": AGREE_RANDOM,
                             "tier3_identical": IDENTICAL, "tier3_mcnemar_alpha": MCNEMAR_ALPHA,
                             "tier4_prob": F32_PROB_TOL, "tier4_logit": F32_LOGIT_TOL},
              "dtypes": {}}
    ok = True
    for d in dtypes:
        try:
            r = run_dtype(d, model, build, a.n, a.episodes, a.seed, data, calib, test_csv,
                          Path(a.visited_csv) if a.visited_csv else None, Path(a.fw_dir) if a.fw_dir else None,
                          success_gate=a.success_gate, backend=backend)
        except BindingError as e:
            print(f"parity: {e}", file=sys.stderr)
            return 2
        print_table(r)
        report["dtypes"][d] = r
        ok &= r["ok"]
    report["ok"] = bool(ok)
    report["seconds"] = round(time.time() - t0, 2)
    out = Path(a.json) if a.json else build / "parity.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1, sort_keys=True, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)) + "\n")
    print(f"parity: {'OK' if ok else 'NOT OK'} in {report['seconds']:.1f} s; wrote {out}")
    print("PARITY_JSON " + json.dumps({d: {"ok": r["ok"], **{f"tier{k}": v.get("ok") for k, v in r["tiers"].items()}}
                                       for d, r in report["dtypes"].items()}, sort_keys=True))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
