"""A short-memory policy (the paper's future work, section 6): the last action(s) as extra inputs.

    make memory                                                  # build/memory/: n_prev 0 (memoryless) vs 1 vs 2
    python -m training.memory --n-prev 0,1,2 --out-dir build/memory

Features (input width 18 + 3 k for k previous actions):
    x = [d1..d17 (px), phi (deg), onehot(a_{t-1}) (3), ..., onehot(a_{t-k}) (3)]
    an action that does not exist yet (the first decisions of an episode) is the zero vector.
The network is the paper's MLP with the same hidden widths; its fixed input rescale is 1/d_max for
the ranges, 1/360 for phi and 1 for the one-hot entries (a constant Mul, as in training.model).

Data: the previous action must come from a closed loop, not from the paper's random re-placement
(after a re-placement there is no previous action). Three sources, the same for every k:
    1. the expert's own closed-loop trajectories with noise injection: at each decision the
       executed action is the expert's with probability 1 - --noise, else a uniform random one; the
       row stores the executed history and the expert's label (so the net cannot learn "repeat the
       last action" from a perfectly consistent teacher: the history is noisy, the label is not);
    2. the base dataset (re-placement rows, --data) with "no previous action" (zeros);
    3. --dagger-iters rounds of DAgger with the variant itself driving (its own previous actions),
       the expert labeling every visited state.
Every variant (k = 0 is the memoryless model on exactly the same states) is trained the same way
and evaluated on the same seeded suite as training.dagger (success, collisions, spinning).

ONNX: `obs` [N, 18 + 3k] -> probs, logits (policy.onnx next to policy.pt); checked against
onnxruntime. The metadata n_prev / input_columns let export/ build it to C like any model (the
firmware's step API holds the previous actions; export/README.md, firmware_c/README.md).
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from host_sim.config import D_MAX, LABELS, N_ACTIONS, N_BEAMS, PHI_SCALE
from host_sim.expert import Expert
from host_sim.sim import RUNNING, BatchSim, rollout_batch
from host_sim.world import RobotConfig, World, clearance
from training.dagger import (OnPolicyData, accuracy, collect_on_policy, eval_worlds, evaluate, fmt_row, random_starts,
                             train_worlds)
from training.dataset import atomic_write_text, read_csv

MEMORY_FORMAT = "navpolicy-memory-policy"
MEMORY_VERSION = 1
MAX_PREV = 4


class MemoryError_(ValueError):
    """A bad option or checkpoint; the message names the value."""


def memory_features(obs: np.ndarray, prev: np.ndarray, n_prev: int) -> np.ndarray:
    """obs (B, 18), prev (B, >= n_prev) ints (column j = a_{t-1-j}, -1 = none) -> (B, 18 + 3 n_prev) float32."""
    obs = np.asarray(obs, dtype=np.float32).reshape(-1, N_BEAMS + 1)
    prev = np.asarray(prev, dtype=np.int64).reshape(obs.shape[0], -1)
    if not 0 <= n_prev <= MAX_PREV:
        raise MemoryError_(f"n_prev={n_prev}: supported 0..{MAX_PREV}")
    if prev.shape[1] < n_prev:
        raise MemoryError_(f"prev has {prev.shape[1]} columns, n_prev={n_prev} needs that many")
    if prev.size and (prev.min() < -1 or prev.max() >= N_ACTIONS):
        raise MemoryError_(f"previous actions must be -1 (none) or 0..{N_ACTIONS - 1}, got {np.unique(prev).tolist()}")
    out = np.zeros((obs.shape[0], N_BEAMS + 1 + N_ACTIONS * n_prev), dtype=np.float32)
    out[:, :N_BEAMS + 1] = obs
    for j in range(n_prev):
        a = prev[:, j]
        rows = np.flatnonzero(a >= 0)
        out[rows, N_BEAMS + 1 + N_ACTIONS * j + a[rows]] = 1.0
    return out


@dataclass(frozen=True)
class MemoryConfig:
    n_prev: int = 1
    hidden: tuple[int, ...] = (64, 128, 64, 32, 8)
    rrelu_lower: float = 1.0 / 8.0
    rrelu_upper: float = 1.0 / 3.0

    @property
    def n_inputs(self) -> int:
        return N_BEAMS + 1 + N_ACTIONS * self.n_prev

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


class MemoryPolicyNet(nn.Module):
    """x (N, 18 + 3k) raw units + one-hots -> logits (N, 3). Same MLP as training.model.PolicyNet."""

    def __init__(self, cfg: MemoryConfig) -> None:
        super().__init__()
        self.cfg = cfg
        s = np.ones(cfg.n_inputs, dtype=np.float32)
        s[:N_BEAMS] = 1.0 / D_MAX
        s[N_BEAMS] = 1.0 / PHI_SCALE
        self.register_buffer("input_scale", torch.from_numpy(s), persistent=True)
        layers: list[nn.Module] = []
        w = cfg.n_inputs
        for h in cfg.hidden:
            layers += [nn.Linear(w, h), nn.RReLU(cfg.rrelu_lower, cfg.rrelu_upper)]  # W (h, w) @ x (w,) -> (h,)
            w = h
        layers.append(nn.Linear(w, N_ACTIONS))  # W (3, r_k) @ x -> (3,)
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x * self.input_scale)


class MemoryPolicy:
    """Stateful adapter for host_sim.sim.rollout_batch: remembers each robot's last n_prev actions.

    reset(B) before each batch of episodes (evaluate() and collect_on_policy() call it).
    """

    def __init__(self, model: MemoryPolicyNet, mode: str = "argmax", seed: int = 0) -> None:
        self.model, self.mode, self.k = model.eval(), mode, model.cfg.n_prev
        self.gen = torch.Generator().manual_seed(seed)
        self.prev = np.full((1, max(1, self.k)), -1, dtype=np.int64)

    def reset(self, n: int = 1) -> None:
        self.prev = np.full((max(1, n), max(1, self.k)), -1, dtype=np.int64)

    def __call__(self, poses: np.ndarray, obs: np.ndarray) -> np.ndarray:
        if self.prev.shape[0] != obs.shape[0]:
            self.reset(obs.shape[0])
        x = torch.from_numpy(memory_features(obs, self.prev, self.k))
        with torch.no_grad():
            logits = self.model(x)
            if self.mode == "argmax":
                a = logits.argmax(1).numpy()
            else:
                a = torch.multinomial(torch.softmax(logits.double(), 1), 1, generator=self.gen)[:, 0].numpy()
        self.prev = np.concatenate([a[:, None], self.prev[:, :-1]], axis=1)
        return a


def noisy_expert_rollouts(worlds: Sequence[tuple[str, World]], rng: np.random.Generator, noise: float,
                          robot: RobotConfig = RobotConfig(), starts_per_map: int = 4, per_episode: int = 150,
                          max_steps: int = 600) -> OnPolicyData:
    """The expert drives, a share `noise` of the executed actions is random; rows keep the executed
    history (prev_actions, last first) and the expert's label of each visited state."""
    from host_sim.sensors import observe

    Xs, ys, Ps, Ws, As, sts = [], [], [], [], [], []
    rb = RobotConfig(robot.radius, robot.v_m, robot.v_r, robot.epsilon, max_steps)
    for wi, (_, w) in enumerate(worlds):
        ex = Expert(w, robot)
        starts = np.concatenate([w.start[None, :], random_starts(w, ex.field, rng, starts_per_map - 1, robot)])
        sim = BatchSim(w, starts, rb)
        B = starts.shape[0]
        hist = np.full((B, 2), -1, dtype=np.int64)
        P, L, H, R = [], [], [], []
        while sim.running.any():
            run = np.flatnonzero(sim.running)
            lab = ex(sim.poses)
            act = np.where(rng.random(B) < noise, rng.integers(0, N_ACTIONS, B), lab)
            P.append(sim.poses[run].copy())
            L.append(lab[run])
            H.append(hist[run].copy())
            R.append(run)
            sim.step(act, sense=False)
            hist = np.concatenate([act[:, None], hist[:, :1]], axis=1)
        sts += [["running", "success", "collision", "timeout"][s] for s in sim.status]
        P, L, H, R = np.concatenate(P), np.concatenate(L), np.concatenate(H), np.concatenate(R)
        keep = clearance(w, P[:, :2]) > robot.radius
        for b in range(B):
            idx = np.flatnonzero((R == b) & keep)
            if len(idx) > per_episode:
                idx = np.sort(rng.choice(idx, per_episode, replace=False))
            Ps.append(P[idx]); ys.append(L[idx]); As.append(H[idx]); Ws.append(np.full(len(idx), wi))
    P, W = np.concatenate(Ps), np.concatenate(Ws)
    X = np.empty((len(P), N_BEAMS + 1))
    for wi in np.unique(W):
        m = W == wi
        X[m] = observe(worlds[wi][1], P[m])
    return OnPolicyData(X, np.concatenate(ys), P, W, np.concatenate(As), sts)


def train_memory(model: MemoryPolicyNet, Xf: np.ndarray, y: np.ndarray, epochs: int, lr: float, seed: int,
                 batch: int = 64) -> MemoryPolicyNet:
    """Adam + cosine lr on features Xf (N, 18 + 3k); continues from `model`'s weights."""
    torch.manual_seed(seed)
    Xt = torch.from_numpy(np.asarray(Xf, dtype=np.float32))
    yt = torch.from_numpy(np.asarray(y, dtype=np.int64))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    gen = torch.Generator().manual_seed(seed + 1)
    n = len(yt)
    for _ in range(epochs):
        model.train()
        order = torch.randperm(n, generator=gen)
        for j in range(0, n - batch + 1, batch):
            bi = order[j:j + batch]
            loss = F.cross_entropy(model(Xt[bi]), yt[bi])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        sched.step()
    return model.eval()


def save_memory_model(path: Path, model: MemoryPolicyNet, extra: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    ck = dict(extra, format=MEMORY_FORMAT, version=MEMORY_VERSION, config=model.cfg.to_dict(),
              state_dict={k: v.detach().clone() for k, v in model.state_dict().items()})
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(ck, tmp)
    os.replace(tmp, path)


def load_memory_model(path: str | os.PathLike) -> MemoryPolicyNet:
    ck = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ck, dict) or ck.get("format") != MEMORY_FORMAT or ck.get("version") != MEMORY_VERSION:
        raise MemoryError_(f"{path}: not a {MEMORY_FORMAT} v{MEMORY_VERSION} checkpoint (python -m training.memory writes one)")
    c = ck["config"]
    m = MemoryPolicyNet(MemoryConfig(n_prev=int(c["n_prev"]), hidden=tuple(c["hidden"]),
                                     rrelu_lower=c["rrelu_lower"], rrelu_upper=c["rrelu_upper"]))
    m.load_state_dict(ck["state_dict"])
    return m.eval()


class _Probs(nn.Module):
    def __init__(self, net: MemoryPolicyNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor):
        z = self.net(x)
        return torch.softmax(z, dim=-1), z


def export_onnx(model: MemoryPolicyNet, out: Path, X_check: np.ndarray) -> dict[str, Any]:
    """obs [N, 18 + 3k] -> probs, logits; onnxruntime must agree (argmax on every row, probs to 1e-5)."""
    import onnx
    import onnxruntime as ort

    model.eval()
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(_Probs(model).eval(), (torch.zeros(2, model.cfg.n_inputs),), buf, input_names=["obs"],
                          output_names=["probs", "logits"], opset_version=17, do_constant_folding=True, dynamo=False,
                          dynamic_axes={"obs": {0: "N"}, "probs": {0: "N"}, "logits": {0: "N"}})
    model.eval()  # export restores the wrapper's (training) mode on every child
    m = onnx.load_from_string(buf.getvalue())
    cols = [f"d{i}" for i in range(1, N_BEAMS + 1)] + ["phi"] + [f"prev{j + 1}_{l}" for j in range(model.cfg.n_prev) for l in LABELS]
    for k, v in {"navpolicy.memory_version": str(MEMORY_VERSION), "input_columns": json.dumps(cols),
                 "n_prev": str(model.cfg.n_prev), "labels": json.dumps(list(LABELS))}.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(m)
    blob = m.SerializeToString()
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(blob, so, providers=["CPUExecutionProvider"])
    X = np.ascontiguousarray(X_check, dtype=np.float32)
    po, lo = sess.run(["probs", "logits"], {"obs": X})
    with torch.no_grad():
        lt = model(torch.from_numpy(X)).numpy()
    pt = torch.softmax(torch.from_numpy(lt), 1).numpy()
    agree = int((po.argmax(1) == pt.argmax(1)).sum())
    dmax = float(np.abs(po - pt).max())
    if agree != len(X) or dmax > 1e-5:
        raise RuntimeError(f"onnxruntime vs torch: argmax agree {agree}/{len(X)}, max |probs diff| {dmax:.3g} (tol 1e-5)")
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_bytes(blob)
    os.replace(tmp, out)
    return {"onnx": str(out), "sha256": hashlib.sha256(blob).hexdigest(), "rows": len(X), "argmax_agree": agree,
            "max_abs_probs_diff": dmax, "n_inputs": model.cfg.n_inputs, "input_columns": cols}


def run(a: argparse.Namespace) -> dict[str, Any]:
    torch.set_num_threads(1)
    robot = RobotConfig()
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ks = [int(k) for k in str(a.n_prev).split(",")]
    rng = np.random.default_rng([7, a.seed])
    t0 = time.perf_counter()
    tw = train_worlds(a.maps, a.seed * 1000 + 500, robot)
    d = noisy_expert_rollouts(tw, rng, a.noise, robot, a.starts_per_map, a.per_episode)
    base = read_csv(a.data) if a.base_rows else None
    print(f"memory: {len(d.y)} closed-loop rows (noisy expert, noise {a.noise}) on {len(tw)} maps"
          + (f" + {min(a.base_rows, len(base))} re-placement rows of {a.data}" if base is not None else "")
          + f" [{time.perf_counter() - t0:.0f} s]", flush=True)
    X0, y0, H0 = d.X, d.y, d.prev_actions
    if base is not None:
        nb = min(a.base_rows, len(base))
        X0 = np.concatenate([X0, base.X[:nb].astype(np.float64)])
        y0 = np.concatenate([y0, base.y[:nb]])
        H0 = np.concatenate([H0, np.full((nb, 2), -1, dtype=np.int64)])
    ev = eval_worlds(a.eval_maps, a.eval_seed, robot)
    results: dict[str, Any] = {}
    for k in ks:
        t = time.perf_counter()
        X, y, H = X0.copy(), y0.copy(), H0.copy()
        test = np.random.default_rng([8, a.seed]).random(len(y)) < 0.1
        torch.manual_seed(a.seed)
        model = MemoryPolicyNet(MemoryConfig(n_prev=k))
        model = train_memory(model, memory_features(X[~test], H[~test], k), y[~test], a.epochs, 2e-3, a.seed)
        hist = []
        for it in range(1, a.dagger_iters + 1):
            r = evaluate(ev, MemoryPolicy(model), robot) if a.eval_every_iter else None
            if r is not None:
                hist.append({"iter": it - 1, **{kk: v for kk, v in r.items() if kk not in ("episodes",)}})
                print(fmt_row(f"k={k} iter {it - 1}", r), flush=True)
            dd = collect_on_policy(train_worlds(a.maps, a.seed * 1000 + 600 + it, robot), MemoryPolicy(model), rng,
                                   robot, a.starts_per_map, a.per_episode)
            X = np.concatenate([X, dd.X]); y = np.concatenate([y, dd.y]); H = np.concatenate([H, dd.prev_actions])
            test = np.concatenate([test, rng.random(len(dd.y)) < 0.1])
            model = train_memory(model, memory_features(X[~test], H[~test], k), y[~test], a.ft_epochs, 1e-3, a.seed + it)
        rows = {}
        for mode in ("argmax", "sample"):
            rows[mode] = evaluate(ev, MemoryPolicy(model, mode, seed=a.seed), robot)
            print(fmt_row(f"k={k} {mode}", rows[mode]), flush=True)
        acc = accuracy(model, memory_features(X[test], H[test], k), y[test])
        vdir = out / f"k{k}"
        save_memory_model(vdir / "policy.pt", model, {"seed": a.seed, "rows": int(len(y)), "test_accuracy": acc})
        onnx_info = export_onnx(model, vdir / "policy.onnx", memory_features(X[test][:2000], H[test][:2000], k))
        results[f"k{k}"] = {
            "n_prev": k, "rows": int(len(y)), "test_accuracy": acc, "history": hist,
            **{mode: {kk: v for kk, v in r.items() if kk != "episodes"} for mode, r in rows.items()},
            "onnx": onnx_info, "seconds": round(time.perf_counter() - t, 1),
        }
        print(f"memory k={k}: test accuracy {acc:.4f}, {len(y)} rows, wrote {vdir}/policy.pt, policy.onnx "
              f"({onnx_info['n_inputs']} inputs) [{results[f'k{k}']['seconds']} s]", flush=True)
    res = {"tool": "training.memory", "version": MEMORY_VERSION, "args": vars(a),
           "eval_suite": {"n": a.eval_maps, "seed": a.eval_seed}, "variants": results}
    atomic_write_text(out / "memory.json", json.dumps(res, indent=1, default=float) + "\n")
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.memory", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--n-prev", default="0,1,2", help="previous actions as inputs, comma list (0 = memoryless)")
    ap.add_argument("--data", default="build/data/expert.csv", help="re-placement rows added with no previous action")
    ap.add_argument("--base-rows", type=int, default=20000, help="rows of --data to add (0 = none)")
    ap.add_argument("--out-dir", default="build/memory", help="output folder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--maps", type=int, default=24, help="closed-loop maps for the noisy-expert data and each DAgger round")
    ap.add_argument("--starts-per-map", type=int, default=4)
    ap.add_argument("--per-episode", type=int, default=150)
    ap.add_argument("--noise", type=float, default=0.25, help="share of random executed actions in the expert's rollouts")
    ap.add_argument("--epochs", type=int, default=20, help="epochs from scratch")
    ap.add_argument("--ft-epochs", type=int, default=8, help="fine-tuning epochs per DAgger round")
    ap.add_argument("--dagger-iters", type=int, default=3, help="DAgger rounds with the variant driving")
    ap.add_argument("--eval-maps", type=int, default=60)
    ap.add_argument("--eval-seed", type=int, default=2024)
    ap.add_argument("--eval-every-iter", action="store_true", help="also evaluate before each DAgger round")
    a = ap.parse_args(argv)
    try:
        run(a)
    except (MemoryError_, ValueError) as e:
        print(f"training.memory: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
