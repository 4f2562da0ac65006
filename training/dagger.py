"""DAgger for the policy network (any n_prev): closed-loop rows, the teacher, the training maps, the loop.

    data = noisy_expert_rollouts(worlds, rng, noise, teacher=teacher)      # the teacher drives (+ noise)
    data = closed_loop_rows(worlds, TorchPolicy(net), rng, teacher)        # the learner drives (DAgger)
    res  = dagger_rounds(net, data, test, LoopSettings(...), rng)          # the rounds (training.train calls it)
    r    = evaluate(eval_worlds(60, 2024), TorchPolicy(net, shield=...))   # success, collisions, spinning

Rows (OnPolicyData): every visited state before a decision (not a colliding one, only states
connected to the goal), the executed history (prev_actions (N, 2): a_{t-1}, a_{t-2}, -1 = none)
and the teacher's label given that history; each distinct (pose rounded to 1 px / 1 deg, history)
once per episode, at most per_episode of them (a seeded subsample).

The teacher (TeacherConfig; world.expert.Expert): the privileged expert with an "ahead" band of
`band` deg, `safety` px of clearance beyond the radius and, with memory=True (a net that sees its
last action), Expert.label_after's rule: after a rotation never the opposite one, and "ahead" as
soon as |e| <= stop_band. A memoryless net (n_prev = 0) is taught the stateless rule.

Training maps (mixed_worlds, parse_map_mix): n maps split over kinds by weight, kinds
random (world.generate.generate_world), a suite tier (open, cluttered, traps), a trap kind (U, L,
passage), a map family (world.families: pillars, maze, office, zigzag, warehouse) or a training-only
kind (world.families.TRAINING_KINDS: dense, fence); never the
evaluation seeds. Episodes per map: its start, near_per_map poses around it
(+-40 px, +-45 deg: a trap map's start faces its trap), starts_per_map - 1 random free poses.

One DAgger round i = 1..R (Ross et al. 2011, beta = 0: the learner drives): new maps
(seed base + i), the current net drives (optionally through the shield), the teacher labels every
visited state, the rows are aggregated (10 % held out by a seeded coin), the net is fine-tuned on
all training rows (warm start, Adam, cosine lr), and evaluated on the fixed evaluation suite
(world.suite.make_suite(n, seed), one episode from each map's start). select="best" keeps the
best round there (success, then fewest collisions; ties -> the later round), "last" the last.

Parallel (world/backend.py): sharded_rows(worlds, driver, seed, backend) is closed_loop_rows with one
shard per map, map j seeded SeedSequence([seed, j]) (the same rows for every backend and worker count;
other rows than closed_loop_rows' one stream over the maps); evaluate(..., backend=) runs an argmax
TorchPolicy's maps in shards (the same figures as in-process); LoopSettings(backend=) uses both.

Sensors: the rows' observations follow a sensor layout (world.config.SensorLayout): closed_loop_rows'
`layout`, default the driving net's (TorchPolicy.layout) or, for the teacher, the paper's; evaluate
drives a policy with the sensors of its `layout` attribute (the paper's if it has none).

Goal input (goal_input of closed_loop_rows, sharded_rows, evaluate, LoopSettings; world.sim.GOAL_INPUTS):
"goal" senses phi / goal_dist toward the map's goal, "route" toward the route subgoal of each pose
(world.sim.BatchSim); the teacher's labels are the same either way.

Spinning is world.metrics.spins (one definition for training and evaluation): a window of
MetricConfig.spin_window decisions with >= 360 deg of rotation and < 20 px of geodesic progress.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from world.backend import Backend, run_shards
from world.config import LEFT, N_ACTIONS, PAPER_LAYOUT, RIGHT, SensorLayout
from world.expert import Expert
from world.metrics import MetricConfig, geodesic_field, spins
from world.shield import DEFAULT_SHIELD, ahead_clear, cone, ranges_px
from world.sim import STATUS_NAMES, BatchSim, rollout_batch
from world.families import FAMILIES, TRAINING_KINDS, make_family_suite, make_kind_world
from world.suite import make_suite
from world.world import RobotConfig, World, clearance, sample_free_points, wrap_deg
from training.model import PolicyNet, TorchPolicy, memory_features

DAGGER_VERSION = 1
MAP_KINDS = ("random", "open", "cluttered", "traps", "U", "L", "passage") + FAMILIES + TRAINING_KINDS  # index = seed stream
TIER_MAP_MIX = "random:1,cluttered:1,traps:1,U:1"  # the tiers only (the mix before the map families)
DEFAULT_MAP_MIX = TIER_MAP_MIX + "," + ",".join(f"{f}:1" for f in FAMILIES)
Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]


class DaggerError(ValueError):
    """A bad option or input; the message names the value."""


# --------------------------------------------------------------------------- the teacher

@dataclass(frozen=True)
class TeacherConfig:
    """How the states are labeled (world.expert.Expert).

    band: the stateless rule's "ahead" band (deg); stop_band: after a rotation, "ahead" as soon as
    |e| <= stop_band (deg; 0 = off); memory: Expert.label_after's no-reversal / stop-early rule,
    which needs the previous action; safety: px of clearance kept beyond the radius.
    """
    band: float = 20.0
    stop_band: float = 45.0
    safety: float = 3.0
    memory: bool = True

    def expert(self, world: World, robot: RobotConfig) -> Expert:
        return Expert(world, robot, safety=self.safety, dead_band=self.band)

    def label(self, ex: Expert, poses: np.ndarray, prev: np.ndarray) -> np.ndarray:
        if not self.memory:
            return ex(poses)
        return ex.label_after(poses, prev, self.stop_band or None)


# --------------------------------------------------------------------------- maps and starts

def parse_map_mix(spec: str) -> dict[str, float]:
    """'random:2,traps:1,U:1' -> {kind: weight} (a kind without weight: 1; repeated kinds add up)."""
    mix: dict[str, float] = {}
    for part in [p.strip() for p in str(spec).split(",") if p.strip()]:
        kind, _, w = part.partition(":")
        if kind not in MAP_KINDS:
            raise DaggerError(f"--map-mix: unknown map kind {kind!r}; supported: {', '.join(MAP_KINDS)}")
        try:
            wf = float(w) if w else 1.0
        except ValueError:
            raise DaggerError(f"--map-mix: weight {w!r} of {kind} is not a number") from None
        if not (np.isfinite(wf) and wf >= 0):
            raise DaggerError(f"--map-mix: weight {wf} of {kind} must be finite and >= 0")
        mix[kind] = mix.get(kind, 0.0) + wf
    if not mix or sum(mix.values()) <= 0:
        raise DaggerError(f"--map-mix {spec!r}: no kind with a positive weight")
    return mix


def mixed_worlds(n: int, seed: int, mix: dict[str, float], robot: RobotConfig = RobotConfig()) -> list[tuple[str, World]]:
    """n training maps split over the kinds of `mix` by weight (largest remainder); the maps of a
    kind come from SeedSequence([DAGGER_VERSION, seed, 0x313, kind index]), so they do not depend
    on the other kinds' counts, and never from the evaluation suite's seeds."""
    kinds = list(mix)
    w = np.array([mix[k] for k in kinds], dtype=np.float64)
    q = n * w / w.sum()
    cnt = np.floor(q).astype(int)
    for i in np.argsort(-(q - cnt), kind="stable")[: n - int(cnt.sum())]:
        cnt[i] += 1
    out: list[tuple[str, World]] = []
    for k, c in zip(kinds, cnt):
        for sq in np.random.SeedSequence([DAGGER_VERSION, seed, 0x313, MAP_KINDS.index(k)]).spawn(int(c)):
            rng = np.random.default_rng(sq)
            out.append((k, make_kind_world(k, rng, robot)[0]))
    return out


def eval_worlds(n: int, seed: int, robot: RobotConfig = RobotConfig(), families: Sequence[str] = (),
                n_family: int = 0) -> list[tuple[str, World]]:
    """The evaluation maps: world.suite.make_suite(n, seed) (tiers open / cluttered / traps), then
    n_family maps of each of `families` (world.families.make_family_suite(families, n_family, seed))."""
    fam = make_family_suite(list(families), n_family, seed, robot) if families and n_family > 0 else []
    return [(tier, w) for tier, w, _ in make_suite(n, seed, robot)] + [(f, w) for f, w, _ in fam]


def random_starts(world: World, field, rng: np.random.Generator, k: int, robot: RobotConfig) -> np.ndarray:
    """k free poses connected to the goal, uniform heading -> (<= k, 3)."""
    if k <= 0:
        return np.zeros((0, 3))
    xy = sample_free_points(world, rng, 8 * k + 8, robot.radius + 5.0)
    xy = xy[field.reachable(xy)][:k]
    th = wrap_deg(rng.uniform(-180.0, 180.0, xy.shape[0]))
    return np.concatenate([xy, th[:, None]], axis=1)


def near_starts(world: World, field, rng: np.random.Generator, k: int, robot: RobotConfig,
                pos_px: float = 40.0, heading_deg: float = 45.0) -> np.ndarray:
    """k poses around the map's start (position uniform in +-pos_px, heading +-heading_deg), free
    and connected to the goal -> (<= k, 3): more episodes that meet the map's trap the way the
    start does."""
    if k < 0:
        raise DaggerError(f"near starts {k}: must be >= 0")
    if k == 0:
        return np.zeros((0, 3))
    s = np.asarray(world.start, dtype=np.float64)
    xy = s[None, :2] + rng.uniform(-pos_px, pos_px, (8 * k + 8, 2))
    ok = (clearance(world, xy) > robot.radius + 5.0) & field.reachable(xy)
    xy = xy[ok][:k]
    th = wrap_deg(s[2] + rng.uniform(-heading_deg, heading_deg, xy.shape[0]))
    return np.concatenate([xy, th[:, None]], axis=1)


# --------------------------------------------------------------------------- closed-loop rows

@dataclass
class OnPolicyData:
    X: np.ndarray  # (N, 18) float64 observations of the visited states
    y: np.ndarray  # (N,) teacher labels
    poses: np.ndarray  # (N, 3)
    world_index: np.ndarray  # (N,)
    prev_actions: np.ndarray  # (N, 2) the executed a_{t-1}, a_{t-2} before the state (-1: none)
    status: list[str]  # one per episode
    paths: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (world index, (T+1, 3) path) per episode

    def features(self, n_prev: int) -> np.ndarray:
        """(N, n + 3 n_prev) network inputs (training.model.memory_features; n = the sensor columns of X)."""
        return memory_features(self.X, self.prev_actions, n_prev)

    def concat(self, other: "OnPolicyData") -> "OnPolicyData":
        off = (int(self.world_index.max()) + 1) if len(self.world_index) else 0
        return OnPolicyData(np.concatenate([self.X, other.X]), np.concatenate([self.y, other.y]),
                            np.concatenate([self.poses, other.poses]),
                            np.concatenate([self.world_index, other.world_index + off]),
                            np.concatenate([self.prev_actions, other.prev_actions]), self.status + other.status,
                            self.paths + [(i + off, p) for i, p in other.paths])


def closed_loop_rows(worlds: Sequence[tuple[str, World]], driver, rng: np.random.Generator,
                     teacher: TeacherConfig = TeacherConfig(), noise: float = 0.0, robot: RobotConfig = RobotConfig(),
                     starts_per_map: int = 4, per_episode: int = 200, max_steps: int = 600,
                     near_per_map: int = 0, layout: SensorLayout | None = None,
                     goal_input: str = "goal") -> OnPolicyData:
    """Drive each world from its start + near_per_map poses around it + random starts and label
    every visited state with the teacher given the executed history. The rows' observations are of
    `layout` (None: the driver's `layout`, else the paper's), their phi / goal_dist toward the goal or, with
    goal_input "route", toward the route subgoal (world.sim.BatchSim); the labels are the teacher's either way.

    driver: None (the teacher drives) or a TorchPolicy-like callable (reset(B), (poses, obs) ->
    actions; the learner drives: DAgger). With noise > 0 a share of the executed actions is
    uniform random.
    """
    if starts_per_map < 1 or per_episode < 1:
        raise DaggerError(f"starts per map {starts_per_map} and rows per episode {per_episode} must be >= 1")
    rb = RobotConfig(robot.radius, robot.v_m, robot.v_r, robot.epsilon, int(max_steps))
    if layout is None:
        layout = getattr(driver, "layout", None) or PAPER_LAYOUT
    Xs, ys, Ps, Ws, As, sts, paths = [], [], [], [], [], [], []
    for wi, (_, w) in enumerate(worlds):
        ex = teacher.expert(w, robot)
        starts = np.concatenate([w.start[None, :], near_starts(w, ex.field, rng, near_per_map, robot),
                                 random_starts(w, ex.field, rng, starts_per_map - 1, robot)])
        B = starts.shape[0]
        sim = BatchSim(w, starts, rb, layout=layout, goal_input=goal_input)
        if driver is not None and hasattr(driver, "reset"):
            driver.reset(B)
        hist = np.full((B, 2), -1, dtype=np.int64)
        obs = sim.observe()
        P, O, L, H, R = [], [], [], [], []
        traj = [sim.poses.copy()]
        while sim.running.any():
            run = np.flatnonzero(sim.running)
            lab = teacher.label(ex, sim.poses, hist[:, 0])
            act = lab.copy() if driver is None else np.asarray(driver(sim.poses.copy(), obs), dtype=np.int64)
            if noise > 0:
                act = np.where(rng.random(B) < noise, rng.integers(0, N_ACTIONS, B), act)
            P.append(sim.poses[run].copy()); O.append(obs[run].copy()); L.append(lab[run])
            H.append(hist[run].copy()); R.append(run)
            obs, _ = sim.step(act)
            traj.append(sim.poses.copy())
            hist = np.concatenate([act[:, None], hist[:, :1]], axis=1)
        sts += [STATUS_NAMES[s] for s in sim.status]
        T = np.stack(traj)
        paths += [(wi, T[: sim.steps[b] + 1, b]) for b in range(B)]
        P, O, L, H, R = (np.concatenate(v) for v in (P, O, L, H, R))
        keep = (clearance(w, P[:, :2]) > robot.radius) & ex.field.reachable(P[:, :2])
        key = np.concatenate([R[:, None], np.rint(P).astype(np.int64), H], axis=1)
        _, first = np.unique(key, axis=0, return_index=True)
        once = np.zeros(len(P), dtype=bool)
        once[first] = True
        keep &= once
        for b in range(B):
            idx = np.flatnonzero((R == b) & keep)
            if len(idx) > per_episode:
                idx = np.sort(rng.choice(idx, per_episode, replace=False))
            Ps.append(P[idx]); Xs.append(O[idx]); ys.append(L[idx]); As.append(H[idx]); Ws.append(np.full(len(idx), wi))
    X = np.concatenate(Xs) if Xs else np.zeros((0, layout.n_inputs))
    if layout.phi:
        p = layout.phi_index
        X[:, p] = np.where(X[:, p] < -179.9995, X[:, p] + 360.0, X[:, p])
    cat = (lambda v, shape, dt: np.concatenate(v) if v else np.zeros(shape, dtype=dt))
    return OnPolicyData(X, cat(ys, (0,), np.int64), cat(Ps, (0, 3), np.float64), cat(Ws, (0,), np.int64),
                        cat(As, (0, 2), np.int64), sts, paths)


def _bare(w: World) -> World:
    """w without its cached planner fields (a worker rebuilds them; smaller payloads)."""
    c = copy.copy(w)
    c.cache = {}
    return c


def _driver_spec(driver) -> dict | None:
    """What a worker rebuilds a rollout driver from: None (the teacher) or an argmax TorchPolicy's net + shield."""
    if driver is None:
        return None
    if not isinstance(driver, TorchPolicy) or driver.mode != "argmax":
        raise DaggerError(f"driver {driver!r}: sharded rollouts take None (the teacher) or an argmax "
                          "training.model.TorchPolicy (a sampling one draws from one stream over the maps)")
    return {"net": driver.net, "shield": driver.shield}


def rollout_shard(payload: dict) -> dict:
    """One map of sharded_rows in a worker (world/backend.py): closed_loop_rows on it with its own seed."""
    d = payload["driver"]
    driver = None if d is None else TorchPolicy(d["net"], shield=d["shield"])
    torch.set_num_threads(1)
    r = closed_loop_rows([payload["world"]], driver, np.random.default_rng(payload["seed"]), **payload["kw"])
    return {"X": r.X, "y": r.y, "poses": r.poses, "prev": r.prev_actions, "status": r.status,
            "paths": np.concatenate([q for _, q in r.paths]), "path_steps": np.array([len(q) for _, q in r.paths])}


def sharded_rows(worlds: Sequence[tuple[str, World]], driver, seed: int, backend: Backend,
                 teacher: TeacherConfig = TeacherConfig(), noise: float = 0.0, robot: RobotConfig = RobotConfig(),
                 starts_per_map: int = 4, per_episode: int = 200, max_steps: int = 600,
                 near_per_map: int = 0, layout: SensorLayout | None = None,
                 goal_input: str = "goal") -> OnPolicyData:
    """closed_loop_rows with one shard per map on the backend: map j draws its starts, noise and subsample
    from default_rng(SeedSequence([seed, j])), so the rows are the same for every backend and worker count
    (and differ from closed_loop_rows' one stream over the maps). driver: None or an argmax TorchPolicy."""
    spec = _driver_spec(driver)
    if layout is None:
        layout = getattr(driver, "layout", None) or PAPER_LAYOUT
    kw = {"teacher": teacher, "noise": noise, "robot": robot, "starts_per_map": starts_per_map,
          "per_episode": per_episode, "max_steps": max_steps, "near_per_map": near_per_map, "layout": layout,
          "goal_input": goal_input}
    payloads = [{"world": (t, _bare(w)), "driver": spec, "seed": np.random.SeedSequence([seed, j]), "kw": kw}
                for j, (t, w) in enumerate(worlds)]
    run = run_shards("training.dagger:rollout_shard", payloads, backend, desc="rollouts", progress=None)
    parts = run.results
    cat = lambda k, shape, dt: np.concatenate([q[k] for q in parts]) if parts else np.zeros(shape, dtype=dt)  # noqa: E731
    wi = np.concatenate([np.full(len(q["y"]), j, dtype=np.int64) for j, q in enumerate(parts)]) if parts else np.zeros(0, np.int64)
    paths = [(j, q) for j, p in enumerate(parts)
             for q in np.split(np.asarray(p["paths"]), np.cumsum(p["path_steps"])[:-1])]
    return OnPolicyData(cat("X", (0, layout.n_inputs), np.float64), cat("y", (0,), np.int64), cat("poses", (0, 3), np.float64),
                        wi, cat("prev", (0, 2), np.int64), [st for q in parts for st in q["status"]], paths)


def noisy_expert_rollouts(worlds: Sequence[tuple[str, World]], rng: np.random.Generator, noise: float,
                          robot: RobotConfig = RobotConfig(), starts_per_map: int = 4, per_episode: int = 150,
                          max_steps: int = 600, teacher: TeacherConfig = TeacherConfig(),
                          near_per_map: int = 0, layout: SensorLayout = PAPER_LAYOUT,
                          goal_input: str = "goal") -> OnPolicyData:
    """The teacher drives, a share `noise` of the executed actions is random; rows keep the executed
    history (prev_actions, last first) and the teacher's label of each visited state (sensors of `layout`,
    goal input `goal_input`)."""
    return closed_loop_rows(worlds, None, rng, teacher, noise, robot, starts_per_map, per_episode, max_steps,
                            near_per_map, layout, goal_input)


# --------------------------------------------------------------------------- evaluation

EVAL_SHARD_MAPS = 10  # maps per shard of a sharded evaluate()


def _episodes(worlds: Sequence[tuple[str, World]], policy: Policy, robot: RobotConfig, metric: MetricConfig,
              keep_paths: bool, goal_input: str = "goal") -> tuple[list[dict[str, Any]], list[np.ndarray]]:
    eps = []
    paths = []
    for tier, w in worlds:
        if hasattr(policy, "reset"):
            policy.reset(1)
        r = rollout_batch(w, policy, w.start[None, :], robot, layout=getattr(policy, "layout", None) or PAPER_LAYOUT,
                          goal_input=goal_input)
        path = r["paths"][0]
        geo = geodesic_field(w, robot).cost_to_go(path[:, :2])
        eps.append({"tier": tier, "status": r["status"][0], "steps": int(r["steps"][0]),
                    "spin": bool(spins(path, geo, metric))})
        if keep_paths:
            paths.append(path)
    return eps, paths


def eval_shard(payload: dict) -> dict:
    """Maps of a sharded evaluate() in a worker (world/backend.py): an argmax TorchPolicy on them."""
    torch.set_num_threads(1)
    d = payload["driver"]
    eps, paths = _episodes(payload["worlds"], TorchPolicy(d["net"], shield=d["shield"]), payload["robot"],
                           payload["metric"], payload["keep_paths"], payload.get("goal_input", "goal"))
    out: dict[str, Any] = {"eps": eps}
    if payload["keep_paths"]:
        out["paths"] = np.concatenate(paths)
        out["path_steps"] = np.array([len(p) for p in paths])
    return out


def evaluate(worlds: Sequence[tuple[str, World]], policy: Policy, robot: RobotConfig = RobotConfig(),
             metric: MetricConfig = MetricConfig(), keep_paths: bool = False,
             backend: Backend | None = None, goal_input: str = "goal") -> dict[str, Any]:
    """One episode per map from its start pose -> rates overall and per tier (+ per-episode records);
    phi / goal_dist sensed toward goal_input's point (world.sim.GOAL_INPUTS).
    Spinning: world.metrics.spins on the geodesic distance of world.metrics.geodesic_field.
    backend: the maps in shards of EVAL_SHARD_MAPS on it (an argmax TorchPolicy only: every map's episode
    is independent, so the figures equal the sequential run's); None, or another policy: in this process."""
    if backend is not None and isinstance(policy, TorchPolicy) and policy.mode == "argmax":
        spec = _driver_spec(policy)
        payloads = [{"worlds": [(t, _bare(w)) for t, w in worlds[a:a + EVAL_SHARD_MAPS]], "driver": spec,
                     "robot": robot, "metric": metric, "keep_paths": keep_paths, "goal_input": goal_input}
                    for a in range(0, len(worlds), EVAL_SHARD_MAPS)]
        parts = run_shards("training.dagger:eval_shard", payloads, backend, desc="dagger eval", progress=False,
                           log=lambda m: None).results
        eps = [e for p in parts for e in p["eps"]]
        paths = [q for p in parts if keep_paths for q in np.split(np.asarray(p["paths"]), np.cumsum(p["path_steps"])[:-1])]
    else:
        eps, paths = _episodes(worlds, policy, robot, metric, keep_paths, goal_input)
    out = summarize(eps)
    out["per_tier"] = {t: summarize([e for e in eps if e["tier"] == t]) for t in dict.fromkeys(e["tier"] for e in eps)}
    out["episodes"] = eps
    if keep_paths:
        out["paths"] = paths
    return out


def summarize(eps: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(eps)
    st = [e["status"] for e in eps]
    succ = [e["steps"] for e in eps if e["status"] == "success"]
    return {
        "n": n,
        "success": st.count("success"), "collision": st.count("collision"), "timeout": st.count("timeout"),
        "success_rate": st.count("success") / max(1, n),
        "spin_episodes": int(sum(e["spin"] for e in eps)),
        "spin_rate": float(sum(e["spin"] for e in eps) / max(1, n)),
        "mean_steps_success": float(np.mean(succ)) if succ else None,
    }


def fmt_row(name: str, r: dict[str, Any]) -> str:
    tiers = " ".join(f"{t}:{v['success']}/{v['n']}" for t, v in r.get("per_tier", {}).items())
    ms = f"{r['mean_steps_success']:.0f}" if r["mean_steps_success"] is not None else "-"
    return (f"{name:<22} {100 * r['success_rate']:6.1f}% {r['success']:4d}/{r['n']:<4d} coll {r['collision']:3d} "
            f"timeout {r['timeout']:3d} spin {r['spin_episodes']:3d} steps {ms:>5}  {tiers}")


# --------------------------------------------------------------------------- warm-start training

def shield_veto(X: np.ndarray, layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """(N,) bool: the deployed shield (world.shield.DEFAULT_SHIELD) vetoes "ahead" in the states of the raw
    network inputs X (N, >= layout.n_beams; the beams rounded as the firmware's float entry does)."""
    X = np.asarray(X)
    if len(X) == 0:
        return np.zeros(0, dtype=bool)
    return ~ahead_clear(ranges_px(X, layout=layout), **DEFAULT_SHIELD, layout=layout)


def veto_nll(logits: torch.Tensor) -> torch.Tensor:
    """-log(1 - p_ahead) = logsumexp(z) - logsumexp(z_left, z_right) per row: the cost of "ahead" in a vetoed state."""
    return torch.logsumexp(logits, dim=1) - torch.logsumexp(logits[:, [LEFT, RIGHT]], dim=1)


def veto_loss(logits: torch.Tensor, veto: torch.Tensor) -> torch.Tensor:
    """mean over the batch of veto * veto_nll: in a state where the shield would veto "ahead", any rotation is
    right and "ahead" is the one wrong answer."""
    return (veto * veto_nll(logits)).mean()


def veto_limits(layout: SensorLayout = PAPER_LAYOUT) -> tuple[np.ndarray, np.ndarray]:
    """The shield's cone beams of `layout` (0-based indices) and, for each, the largest whole-px range at
    which that beam alone makes the deployed shield veto ahead (-1: never), the others at d_max."""
    idx = cone(layout)[0]
    d = np.arange(0, int(layout.d_max_px) + 1, dtype=np.int64)
    lim = np.full(len(idx), -1, dtype=np.int64)
    for n, i in enumerate(idx):
        r = np.full((len(d), layout.n_beams), int(layout.d_max_px), dtype=np.int64)
        r[:, i] = d
        vetoed = d[~ahead_clear(r, **DEFAULT_SHIELD, layout=layout)]
        lim[n] = int(vetoed.max()) if len(vetoed) else -1
    return np.asarray(idx, dtype=np.int64), lim


def synth_vetoed(X: torch.Tensor, idx: np.ndarray, lim: np.ndarray, gen: torch.Generator) -> torch.Tensor:
    """Copies of the rows X (raw network inputs) with one cone beam each, drawn uniformly among the beams that
    can veto alone, shortened to a whole px drawn uniformly in [0, its limit] (veto_limits): states in which
    the deployed shield vetoes ahead, whatever the rest of the row (phi, the other beams, the memory) is."""
    ok = lim >= 0
    beams = torch.from_numpy(idx[ok])
    top = torch.from_numpy(lim[ok] + 1).to(torch.float32)
    pick = torch.randint(len(beams), (len(X),), generator=gen)
    d = torch.floor(torch.rand(len(X), generator=gen) * top[pick])
    out = X.clone()
    out[torch.arange(len(X)), beams[pick]] = d
    return out


def finetune(model: PolicyNet, X: np.ndarray, y: np.ndarray, epochs: int, lr: float = 1e-3, batch: int = 64,
             seed: int = 0, class_weight: np.ndarray | None = None, veto_weight: float = 0.0,
             veto_synth: float = 0.0) -> PolicyNet:
    """Continue training `model` (a copy) on inputs X (N, 18 + 3k) and labels y: Adam, cosine lr,
    mean cross entropy, batches reshuffled each epoch (a remainder smaller than a batch is left out).
    class_weight (3,): per-class weights of the cross entropy (None: plain mean).
    veto_weight > 0 adds veto_weight * veto_loss: the shield's veto distilled into the network (the rows where
    shield_veto holds are pushed away from "ahead", whatever rotation their label is); 0: plain cross entropy.
    veto_synth > 0 (with veto_weight > 0) adds round(veto_synth * batch) synthetic vetoed rows to every batch's
    veto term (synth_vetoed of rows of the batch; each weighs as one real vetoed row): the veto is a function of
    the inputs alone, so it is taught on states the rollouts seldom reach, not only on those they do."""
    if veto_weight < 0:
        raise DaggerError(f"veto weight {veto_weight}: must be >= 0")
    if veto_synth < 0:
        raise DaggerError(f"veto synth {veto_synth}: must be >= 0")
    n_syn = int(round(veto_synth * batch)) if veto_weight > 0 else 0
    torch.manual_seed(seed)  # RReLU's random slopes
    m = copy.deepcopy(model)
    Xt = torch.from_numpy(np.asarray(X, dtype=np.float32))
    yt = torch.from_numpy(np.asarray(y, dtype=np.int64))
    vt = (torch.from_numpy(shield_veto(X, model.config.layout).astype(np.float32)) if veto_weight > 0 else None)
    opt = torch.optim.Adam(m.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    gen = torch.Generator().manual_seed(seed + 1)
    if n_syn:
        syn_idx, syn_lim = veto_limits(model.config.layout)
        syn_gen = torch.Generator().manual_seed(seed + 2)
    n = len(yt)
    cw = None if class_weight is None else torch.tensor(np.asarray(class_weight), dtype=torch.float32)
    for _ in range(epochs):
        m.train()
        order = torch.randperm(n, generator=gen)
        for j in range(0, n - batch + 1, batch):
            bi = order[j:j + batch]
            if n_syn:
                xs = synth_vetoed(Xt[bi[torch.randint(len(bi), (n_syn,), generator=syn_gen)]], syn_idx, syn_lim,
                                  syn_gen)
                z_all = m(torch.cat([Xt[bi], xs]))
                z = z_all[:len(bi)]
            else:
                z = m(Xt[bi])
            loss = F.cross_entropy(z, yt[bi], weight=cw)
            if n_syn:  # the real rows' and the synthetic rows' veto terms, each row weighing 1 / batch
                v = torch.cat([vt[bi], torch.ones(n_syn)])
                loss = loss + veto_weight * (v * veto_nll(z_all)).sum() / len(bi)
            elif vt is not None:
                loss = loss + veto_weight * veto_loss(z, vt[bi])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        if n >= batch:  # fewer rows than a batch: no step was taken, nothing to schedule
            sched.step()
    return m.eval()


def accuracy(model: torch.nn.Module, X: np.ndarray, y: np.ndarray) -> float | None:
    if len(y) == 0:
        return None
    with torch.no_grad():
        return float((model(torch.from_numpy(np.asarray(X, dtype=np.float32))).argmax(1).numpy() == y).mean())


# --------------------------------------------------------------------------- the loop

@dataclass(frozen=True)
class LoopSettings:
    """What one run of dagger_rounds needs beyond the start model and rows."""
    rounds: int = 4
    maps_per_round: int = 60
    map_mix: dict[str, float] | None = None  # None: parse_map_mix(DEFAULT_MAP_MIX)
    map_seed: int = 600  # round i uses mixed_worlds(maps_per_round, map_seed + i)
    starts_per_map: int = 4
    near_starts: int = 3
    per_episode: int = 200
    max_steps: int = 600
    teacher: TeacherConfig = TeacherConfig()
    ft_epochs: int = 12
    ft_lr: float = 1e-3
    batch: int = 64
    seed: int = 0
    shield_rollouts: dict[str, int] | None = None  # the learner drives through this shield (None: bare)
    shield_eval: dict[str, int] | None = None  # the rounds are evaluated / selected through this shield
    select: str = "best"  # "best" on the evaluation suite, or "last"
    veto_weight: float = 0.0  # finetune's weight of the shield-veto loss (0: off)
    veto_synth: float = 0.0  # finetune's synthetic vetoed rows per real row of a batch (0: none)
    goal_input: str = "goal"  # what the rollouts' and evaluations' phi / goal_dist point at (world.sim.GOAL_INPUTS)
    # None: the rounds' rollouts draw from the loop's one rng stream, map after map, in this process; a
    # world/backend.py Backend: one shard per map (sharded_rows, map j seeded [round seed, j], the round seed
    # one draw of the loop's rng) and the evaluations in shards; equal rows for every backend and worker count
    backend: Backend | None = None


@dataclass
class LoopResult:
    model: PolicyNet
    data: OnPolicyData
    test: np.ndarray  # (N,) bool: held-out rows
    history: list[dict[str, Any]]
    selected: int
    seconds: float


def dagger_rounds(model: PolicyNet, data: OnPolicyData, test: np.ndarray, s: LoopSettings,
                  rng: np.random.Generator, ev: Sequence[tuple[str, World]], robot: RobotConfig = RobotConfig(),
                  log: Callable[[str], None] = print) -> LoopResult:
    """Round 0 = `model` as given (trained on `data`); then s.rounds DAgger rounds (module doc)."""
    if s.select not in ("best", "last"):
        raise DaggerError(f"select {s.select!r}: use 'best' or 'last'")
    if s.rounds < 0 or s.maps_per_round < 1:
        raise DaggerError(f"rounds {s.rounds} must be >= 0 and maps per round {s.maps_per_round} >= 1")
    k = model.config.n_prev
    mix = s.map_mix or parse_map_mix(DEFAULT_MAP_MIX)
    t0 = time.perf_counter()
    hist: list[dict[str, Any]] = []

    def record(it: int, new_rows: int, rollouts: dict[str, int] | None) -> None:
        r = evaluate(ev, TorchPolicy(model, shield=s.shield_eval), robot, backend=s.backend, goal_input=s.goal_input)
        Xf = data.features(k)
        hist.append({"iter": it, "rows": int(len(data.y)), "new_rows": new_rows, "rollouts": rollouts,
                     "test_accuracy": accuracy(model, Xf[test], data.y[test]),
                     "seconds": round(time.perf_counter() - t0, 1),
                     "eval": {kk: v for kk, v in r.items() if kk != "episodes"}})
        log(fmt_row(f"k={k} round {it}", r) + f" | {len(data.y)} rows [{time.perf_counter() - t0:.0f} s]")

    record(0, 0, None)
    best = ((hist[-1]["eval"]["success"], -hist[-1]["eval"]["collision"]), 0, copy.deepcopy(model))
    for it in range(1, s.rounds + 1):
        driver = TorchPolicy(model, shield=s.shield_rollouts)
        maps = mixed_worlds(s.maps_per_round, s.map_seed + it, mix, robot)
        if s.backend is None:
            d = closed_loop_rows(maps, driver, rng, s.teacher, 0.0, robot, s.starts_per_map, s.per_episode,
                                 s.max_steps, near_per_map=s.near_starts, goal_input=s.goal_input)
        else:
            d = sharded_rows(maps, driver, int(rng.integers(2**63)), s.backend, s.teacher, 0.0, robot,
                             s.starts_per_map, s.per_episode, s.max_steps, near_per_map=s.near_starts,
                             goal_input=s.goal_input)
        data = data.concat(d)
        test = np.concatenate([test, rng.random(len(d.y)) < 0.1])
        Xf = data.features(k)
        model = finetune(model, Xf[~test], data.y[~test], s.ft_epochs, s.ft_lr, s.batch, s.seed + it,
                         veto_weight=s.veto_weight, veto_synth=s.veto_synth)
        record(it, int(len(d.y)), {st: d.status.count(st) for st in ("success", "collision", "timeout")})
        score = (hist[-1]["eval"]["success"], -hist[-1]["eval"]["collision"])
        if score >= best[0]:  # ties -> the later round (more data)
            best = (score, it, copy.deepcopy(model))
    selected = best[1] if s.select == "best" else s.rounds
    if s.select == "best":
        model = best[2]
    return LoopResult(model, data, test, hist, selected, time.perf_counter() - t0)


def plot_iterations(history: list[dict[str, Any]], selected: int, path, title: str) -> None:
    """Success / spinning / collisions per DAgger round on the evaluation suite (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    it = [d["iter"] for d in history]
    ev = [d["eval"] for d in history]
    ax.plot(it, [100 * e["success_rate"] for e in ev], "o-", label="success")
    ax.plot(it, [100 * e["spin_rate"] for e in ev], "s--", label="episodes that spin")
    ax.plot(it, [100 * e["collision"] / max(1, e["n"]) for e in ev], "x:", label="collisions")
    ax.axvline(selected, color="grey", ls=":", lw=1, label=f"selected round {selected}")
    ax.set_xlabel("DAgger round (0 = trained on the teacher's noisy rollouts)")
    ax.set_ylabel(f"% of the {ev[0]['n'] if ev else 0} evaluation maps")
    ax.set_ylim(-2, 102)
    ax.set_xticks(it)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="center right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, metadata={"Software": None})
    plt.close(fig)
    tmp.replace(path)
