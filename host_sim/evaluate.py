"""The evaluation suite: several policies on the same seeded maps, metrics per policy and tier.

    python -m host_sim.evaluate                              # 300 maps (open / cluttered / traps), default policies
    python -m host_sim.evaluate --maps 'scenarios/*.json'    # + map files (tier "files")
    python -m host_sim.evaluate --n 0 --families all --family-n 100   # map families (world.families); tier = family
    python -m host_sim.evaluate --policies expert,apf,dwa,c-int16 --n 30
    make eval [EVAL_N=300] [MAPS=glob] [POLICIES=expert,torch,c-int8,apf,dwa] [SEED=0]

Policies (`--policies`, comma separated; the grammar is NET[+shield][~sample|~escape] for a network NET):
    torch                the --model checkpoint (build/model/policy.pt, any n_prev) through
                         training.model.TorchPolicy: its memory of executed actions per episode
    c-int8, c-int16, c-float32   the generated C of that model (--firmware build/firmware/<dtype>/) through
                         the binding's step entries (host_sim.binding.CMemoryPolicy), memory included
    +shield              the ahead shield (world.shield.DEFAULT_SHIELD, --shield-margin) on the network's
                         action; the C runs policy_step_shielded_f32_batch
    ~sample              the action drawn from the softmax instead of the argmax: the C through
                         policy_step_sample_f32_batch (CSampledPolicy) with episode i's xorshift32 state
                         host_sim.binding.prng_seed(--sample-seed, i); torch with torch.multinomial, one
                         generator per batch of episodes seeded by prng_seed(--sample-seed, first episode)
    ~escape              the argmax, except for a window of draws from the softmax after a stall (world/escape.py:
                         --escape-after decisions in a row without ahead open --escape-span drawn ones): the C
                         through policy_step_escape_f32_batch (CEscapePolicy), episode i's draws from
                         prng_seed(--sample-seed, i); C policies only
    expert               the privileged planner (world.expert)
    apf, dwa             the classical baselines (world.baselines)
    NAME=module:factory  factory() -> callable(poses, obs) -> actions, or a BatchPolicy (per-episode state)
Sensors: the robot senses with the sensor layout of the model (world.config.SensorLayout): the
ONNX metadata sensor_layout of --onnx (default --model with .onnx; a model without the key, or no
ONNX, means the paper's 17 x 180 deg), read by model_layout; the torch policies use their
checkpoint's layout, APF / DWA and the C builds the model's (a C build whose input width does not
fit it is skipped with the reason). Suite and family maps take the layout's d_max, map files their own.
Default: the shipped policy as a user runs it (int8 C argmax + shield, bare, escape + shield, sampled +
shield) beside the expert, APF and DWA. A policy whose artefact is missing is skipped with the reason printed. Every policy
runs every episode (one per map, from the map's start pose); all the episodes of a policy advance
together, one policy call per decision step on the running robots of every map (MultiSim).

Goal input (`--goal-input`): goal (default) senses phi (and goal_dist) toward the map's goal, the
paper's task; route toward the look-ahead point of a global route on the known map
(world.planner.GeodesicField.subgoal, recomputed before every decision), for every policy alike: a
robot with a map, whose global planner feeds the local policy its next waypoint. Success is always
the map's goal.

Metrics (per policy, per tier and over all maps; world.metrics, defined in world/README.md):
success / collision / timeout rates, spinning share, SPL, path length and smoothness (means over
the successful episodes), decisions per episode (mean over all), compute per decision (wall time
of the policy calls / decisions, this run). Writes <out-dir>/eval.json, success.png (success per
tier) and paths.png (Figure 8/9 style: a few maps with every policy's path).
"""
from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from host_sim.binding import (DTYPES, CEscapePolicy, CMemoryPolicy, CSampledPolicy, EscapeParams, Policy, Shield,
                              prng_seed, prng_states)
from world.backend import Backend, ShardStore, add_backend_args, backend_from_args, run_shards
from world.baselines import APF, DWA, APFConfig, DWAConfig
from world.config import D_MAX, N_ACTIONS, PAPER_LAYOUT, LayoutError, SensorLayout, layout_from_metadata
from world.escape import DEFAULT_ESCAPE, Escape
from world.expert import Expert
from world.fileio import atomic_write_text, sha256_file
from world.maps import MapFormatError, find_map_files, load_map, save_map
from world.metrics import MetricConfig, episode_metrics, rate_bound, shortest_length
from world.planner import GeodesicField
from world.render import render_map
from world.sensors import observe
from world.shield import DEFAULT_SHIELD
from world.sim import COLLISION, GOAL_INPUTS, RUNNING, STATUS_NAMES, SUCCESS, TIMEOUT
from world.families import FAMILIES, FamilyError, make_family_suite, parse_families
from world.suite import make_suite
from world.world import RobotConfig, World, apply_actions, sample_free_points, wrap_deg

NETWORKS = ("torch",) + tuple(f"c-{d}" for d in DTYPES)
SHIELD, SAMPLE, ESCAPE = "+shield", "~sample", "~escape"
DEFAULT_POLICIES = ("expert", "c-int8+shield", "c-int8", "c-int8+shield~escape", "c-int8+shield~sample", "apf", "dwa")
SUPPORTED = (f"expert, apf, dwa, NAME=module:factory, or a network {'|'.join(NETWORKS)} with the optional suffixes "
             f"{SHIELD} and then {SAMPLE} or {ESCAPE} (C only) (e.g. torch, c-int8+shield, c-int8{SAMPLE}, "
             f"c-int8{SHIELD}{SAMPLE}, c-int8{SHIELD}{ESCAPE})")
EVAL_FORMAT, EVAL_VERSION = "navpolicy-eval", 2
METRICS_FORMAT, METRICS_VERSION = "navpolicy-eval-metrics", 1
SHARD_MAPS = 20  # default maps per shard (--shard-maps)
# --goal-input: what the goal inputs (phi, goal_dist) of every policy point at. goal: the map's goal (the
# paper's task: the robot knows only where the goal is). route: the look-ahead point of a global route on
# the known map (world.planner.GeodesicField.subgoal, recomputed at every decision): a map-based deployment,
# a global planner feeding the policy (and APF / DWA alike) its next waypoint; success is still the map's goal.
# GOAL_INPUTS: world.sim's (training's rollouts sense the same way)
CI_LEVEL = 0.95  # the collision-rate intervals
_FAR = 1.0e6  # padding geometry lives here: never hit, never near


# ----------------------------------------------------------------------------- multi-world simulator

class MultiSim:
    """B robots, robot i on worlds[i], sensed and stepped in one vectorized call (padded geometry).

    Same model as world.sim.BatchSim (the tests check equal observations and statuses):
    eq. 18 motion, exact ray casting of walls, polygon edges and circles from the robot centre,
    collision when the exact signed clearance <= radius, checked before success. The sensors are
    those of `layout` (d_max None: the layout's d_max_px).
    """

    def __init__(self, worlds: list[World], starts: np.ndarray, robot: RobotConfig = RobotConfig(),
                 d_max: float | None = None, layout: SensorLayout = PAPER_LAYOUT) -> None:
        self.worlds, self.robot, self.layout = list(worlds), robot, layout
        self.d_max = float(layout.d_max_px if d_max is None else d_max)
        B = len(self.worlds)
        self.poses = np.array(starts, dtype=np.float64).reshape(B, 3)
        E = max(w.segments.shape[0] for w in self.worlds)
        Cn = max(1, max(w.circles.shape[0] for w in self.worlds))
        P = max(1, max(len(w.polygons) for w in self.worlds))
        self.seg = np.full((B, E, 4), _FAR)
        self.owner = np.full((B, E), P, dtype=np.int64)  # P = the padding column (walls and padding)
        self.circ = np.tile(np.array([_FAR, _FAR, 1.0]), (B, Cn, 1))
        self.size = np.zeros((B, 2))
        self.goal = np.zeros((B, 2))
        for i, w in enumerate(self.worlds):
            e = w.segments.shape[0]
            self.seg[i, :e] = w.segments
            self.owner[i, World.N_WALLS:e] = w.seg_owner[World.N_WALLS:]
            self.circ[i, : w.circles.shape[0]] = w.circles
            self.size[i] = (w.width, w.height)
            self.goal[i] = w.goal
        self.sense_goal = self.goal.copy()  # the point phi / goal_dist are sensed toward (run_policy's goal input)
        self.is_wall = np.zeros(E, dtype=bool)
        self.is_wall[: World.N_WALLS] = True
        self.P = P
        self.steps = np.zeros(B, dtype=np.int64)
        self.status = np.full(B, RUNNING, dtype=np.int64)
        self._check(np.arange(B), count_steps=False)

    @property
    def running(self) -> np.ndarray:
        return self.status == RUNNING

    def clearance(self, idx: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Exact signed clearance (as world.world.clearance) of points xy (b, 2) on worlds idx."""
        px, py = xy[:, 0], xy[:, 1]
        w, h = self.size[idx, 0], self.size[idx, 1]
        d = np.minimum(np.minimum(px, w - px), np.minimum(py, h - py))
        seg = self.seg[idx][:, World.N_WALLS:]  # (b, E', 4)
        if seg.shape[1]:
            x0, y0, x1, y1 = seg[..., 0], seg[..., 1], seg[..., 2], seg[..., 3]
            ex, ey = x1 - x0, y1 - y0
            ll = ex * ex + ey * ey
            ll = np.where(ll > 0, ll, 1.0)
            dx, dy = px[:, None] - x0, py[:, None] - y0
            t = np.clip((dx * ex + dy * ey) / ll, 0.0, 1.0)
            rx, ry = dx - t * ex, dy - t * ey
            dp = np.sqrt(rx * rx + ry * ry).min(axis=1)
            cond = (y0 > py[:, None]) != (y1 > py[:, None])
            den = np.where(y1 != y0, y1 - y0, 1.0)
            xc = x0 + (py[:, None] - y0) * ((x1 - x0) / den)
            cross = (cond & (px[:, None] < xc)).astype(np.int64)  # (b, E')
            own = self.owner[idx][:, World.N_WALLS:]
            counts = np.zeros((idx.shape[0], self.P + 1), dtype=np.int64)
            np.add.at(counts, (np.repeat(np.arange(idx.shape[0]), own.shape[1]), own.ravel()), cross.ravel())
            inside = np.any(counts[:, : self.P] % 2 == 1, axis=1)
            d = np.minimum(d, np.where(inside, -dp, dp))
        c = self.circ[idx]
        dc = np.hypot(px[:, None] - c[..., 0], py[:, None] - c[..., 1]) - c[..., 2]
        return np.minimum(d, dc.min(axis=1))

    def observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        """(b, layout.n_inputs) [d1..dN px, phi deg, goal_dist px] of robots idx (default all), as world.sensors.observe."""
        idx = np.arange(self.poses.shape[0]) if idx is None else np.asarray(idx)
        L = self.layout
        out = np.empty((idx.shape[0], L.n_inputs))
        angles = L.angles
        step = 64
        for a in range(0, idx.shape[0], step):
            ii = idx[a:a + step]
            p = self.poses[ii]
            o = p[:, :2]
            th = np.deg2rad(p[:, 2:3] + angles[None, :])
            ux, uy = np.cos(th)[:, :, None], np.sin(th)[:, :, None]  # (b, K, 1)
            seg = self.seg[ii]
            a0x, a0y = seg[:, :, 0], seg[:, :, 1]
            ex, ey = seg[:, :, 2] - a0x, seg[:, :, 3] - a0y  # (b, E)
            wx, wy = a0x - o[:, 0:1], a0y - o[:, 1:2]
            denom = ux * ey[:, None, :] - uy * ex[:, None, :]
            wxe = (wx * ey - wy * ex)[:, None, :]
            wxu = wx[:, None, :] * uy - wy[:, None, :] * ux
            with np.errstate(divide="ignore", invalid="ignore"):
                t = wxe / denom
                s = wxu / denom
            ok = (denom != 0) & (t >= 0) & (s >= -1e-9) & (s <= 1 + 1e-9)
            best = np.where(ok, t, np.inf).min(axis=2)
            c = self.circ[ii]
            dx = (o[:, 0:1] - c[:, :, 0])[:, None, :]
            dy = (o[:, 1:2] - c[:, :, 1])[:, None, :]
            bb = ux * dx + uy * dy
            q = dx * dx + dy * dy - c[:, None, :, 2] ** 2
            disc = bb * bb - q
            sq = np.sqrt(np.maximum(disc, 0.0))
            t1, t2 = -bb - sq, -bb + sq
            tc = np.where(t1 >= 0, t1, np.where(t2 >= 0, t2, np.inf))
            tc = np.where(disc >= 0, tc, np.inf)
            best = np.minimum(best, tc.min(axis=2))
            out[a:a + step, :L.n_beams] = np.minimum(best, self.d_max)
            g = self.sense_goal[ii]
            if L.phi:
                bearing = np.rad2deg(np.arctan2(g[:, 1] - p[:, 1], g[:, 0] - p[:, 0]))
                out[a:a + step, L.phi_index] = wrap_deg(bearing - p[:, 2])
            if L.goal_dist:
                out[a:a + step, L.goal_dist_index] = np.minimum(np.hypot(g[:, 0] - p[:, 0], g[:, 1] - p[:, 1]),
                                                                L.goal_dist_max_px)
        return out

    def _check(self, idx: np.ndarray, count_steps: bool = True) -> None:
        if idx.size == 0:
            return
        p = self.poses[idx]
        col = self.clearance(idx, p[:, :2]) <= self.robot.radius
        g = self.goal[idx]
        suc = np.hypot(p[:, 0] - g[:, 0], p[:, 1] - g[:, 1]) <= self.robot.epsilon
        st = np.where(col, COLLISION, np.where(suc, SUCCESS, RUNNING))
        if count_steps:
            st = np.where((st == RUNNING) & (self.steps[idx] >= self.robot.max_steps), TIMEOUT, st)
        self.status[idx] = st

    def step(self, idx: np.ndarray, actions: np.ndarray) -> None:
        """Apply eq. 18 to robots idx (all RUNNING) with actions (b,), then check them."""
        self.poses[idx] = apply_actions(self.poses[idx], actions, self.robot)
        self.steps[idx] += 1
        self._check(idx)


# ----------------------------------------------------------------------------- policies

class BatchPolicy:
    """The evaluation's policy interface: __call__(poses (b,3), obs (b, layout.n_inputs), idx (b,)) -> actions (b,);
    `layout` is the sensor layout the policy reads (run_policy senses with it; default the paper's);
    idx are the robots' slots (0..B-1) in the batch, so stateful policies keep per-episode state.
    Before a batch of episodes (robot i on worlds[i]) run_policy calls reset_episodes(worlds, robot,
    episode_ids), which also says which episodes the slots run (the ~sample policies seed by them);
    its default calls reset(worlds, robot). reset_state(n) gives n slots fresh per-episode state and
    keeps the rest (per-map caches): single_call_us times with it."""

    name = "policy"
    info: dict = {}
    layout: SensorLayout = PAPER_LAYOUT

    def reset(self, worlds: list[World], robot: RobotConfig) -> None:
        pass

    def reset_episodes(self, worlds: list[World], robot: RobotConfig, episode_ids: np.ndarray) -> None:
        self.reset(worlds, robot)

    def reset_state(self, n: int) -> None:
        pass

    def __call__(self, poses: np.ndarray, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class Stateless(BatchPolicy):
    """Wrap a plain callable(poses (B,3), obs (B,18)) -> actions (B,) (plugins)."""

    def __init__(self, name: str, fn: Callable, info: dict | None = None) -> None:
        self.name, self.fn, self.info = name, fn, info or {}

    def __call__(self, poses, obs, idx):
        return self.fn(poses, obs)


class ExpertPolicy(BatchPolicy):
    """The privileged expert: one Expert per world (their fields are cached on the worlds)."""

    name = "expert"

    def reset(self, worlds, robot):
        self.worlds, self.robot = worlds, robot
        self.experts: dict[int, Any] = {}
        self.wid = np.array([id(w) for w in worlds])

    def __call__(self, poses, obs, idx):
        out = np.empty(idx.shape[0], dtype=np.int64)
        keys = self.wid[idx]
        for k in np.unique(keys):
            m = keys == k
            e = self.experts.get(int(k))
            if e is None:
                e = self.experts[int(k)] = Expert(self.worlds[int(idx[m][0])], self.robot)
            out[m] = e(poses[m])
        return out


class Baseline(BatchPolicy):
    """A policy object made per batch: make(robot) -> impl with reset(n) and __call__(poses, obs, idx)
    (world.baselines APF / DWA, host_sim.binding CMemoryPolicy / CSampledPolicy)."""

    def __init__(self, name: str, make: Callable[[RobotConfig], Any], info: dict | None = None) -> None:
        self.name, self.make, self.info = name, make, info or {}
        self.impl = None

    def reset(self, worlds, robot):
        self.impl = self.make(robot)
        self.impl.reset(len(worlds))

    def reset_state(self, n):
        self.impl.reset(n)

    def __call__(self, poses, obs, idx):
        return self.impl(poses, obs, idx)


class CSampled(Baseline):
    """A ~sample C policy (CSampledPolicy): fresh memories per batch, episode i's PRNG state prng_seed(seed, i)."""

    def __init__(self, name: str, pol: Policy, shield: Shield | None, seed: int, info: dict) -> None:
        pol.check_step_sample()  # an older library: skipped with the reason, before the run
        self.seed = int(seed)
        super().__init__(name, lambda robot: CSampledPolicy(pol, shield, self.seed), info)

    def reset_episodes(self, worlds, robot, episode_ids):
        self.impl = self.make(robot)
        self.impl.reset(len(worlds), seeds=prng_states(self.seed, episode_ids))


class CEscaped(CSampled):
    """A ~escape C policy (CEscapePolicy), seeded as CSampled: episode i's draws from prng_seed(seed, i)."""

    def __init__(self, name: str, pol: Policy, shield: Shield | None, escape: EscapeParams, seed: int,
                 info: dict) -> None:
        pol.check_step_escape()
        self.seed = int(seed)
        Baseline.__init__(self, name, lambda robot: CEscapePolicy(pol, shield, escape, self.seed), info)


class TorchNet(BatchPolicy):
    """The torch model (any n_prev) through training.model.TorchPolicy, argmax or sampled, with or without the
    shield; only the running slots idx step (TorchPolicy keeps every slot's memory)."""

    def __init__(self, name: str, model_path: Path, shield: dict | None, sample_seed: int | None) -> None:
        import torch  # keeps torch out of the C / baseline evaluations

        from training.model import TorchPolicy, load_checkpoint

        torch.set_num_threads(1)
        self.TorchPolicy = TorchPolicy
        self.net, ckpt = load_checkpoint(model_path)
        self.layout = self.net.config.layout  # its own sensors
        self.name, self.shield, self.sample_seed = name, shield, sample_seed
        self.k = int(self.net.n_prev)
        self.info = {"model": str(model_path), "n_prev": self.k, "weights_sha256": ckpt.get("weights_sha256"),
                     "shield": shield, "sample_seed": sample_seed}
        self.reset_episodes([], RobotConfig(), np.zeros(1, dtype=np.int64))

    def reset_episodes(self, worlds, robot, episode_ids):
        seed = 0 if self.sample_seed is None else prng_seed(self.sample_seed, int(np.asarray(episode_ids)[0]))
        self.pol = self.TorchPolicy(self.net, "argmax" if self.sample_seed is None else "sample", seed, self.shield)
        self.reset_state(len(worlds))

    @property
    def prev(self) -> np.ndarray:
        """(B, max(1, k)) each slot's last executed actions (TorchPolicy's memory), -1 = none."""
        return self.pol.prev

    def reset_state(self, n):
        self.pol.reset(max(1, n))

    def __call__(self, poses, obs, idx):
        return self.pol(poses, obs, idx)


def _c_policy(name: str, dtype: str, args: "PolicyArgs", shield: dict | None, sample_seed: int | None,
              escape: dict | None = None) -> BatchPolicy:
    """c-<dtype>[+shield][~sample|~escape]: the build in args.firmware/<dtype>/ through the step entries
    (escape: world.escape.Escape parameters of a ~escape policy)."""
    fw = args.firmware / dtype
    if not (fw / "libpolicy.so").is_file():
        raise FileNotFoundError(f"{fw}/libpolicy.so not found (run `make export DTYPE={dtype}`)")
    pol = Policy(fw)
    want = args.layout.n_inputs + N_ACTIONS * pol.n_prev
    if pol.n_inputs != want:
        raise ValueError(f"{fw}: the C build takes {pol.n_inputs} inputs; the model's sensor layout "
                         f"({args.layout.describe()}) with n_prev {pol.n_prev} means {want}")
    info: dict[str, Any] = {"firmware": str(fw), "n_prev": pol.n_prev, "shield": shield, "sample_seed": sample_seed}
    if escape is not None:
        info["escape"] = dict(escape)
    onnx = args.onnx if args.onnx is not None else args.model.with_suffix(".onnx")
    if onnx.is_file():
        try:
            pol.check_model(onnx)
            info["model_check"] = f"built from {onnx}"
        except Exception as e:  # reported, not fatal: the C is still evaluated as built
            info["model_check"] = f"MISMATCH with {onnx}: {e}"
            print(f"evaluate: warning: {name}: {e}", file=sys.stderr)
    cshield = Shield(**shield) if shield else None
    if escape is not None:
        out: BatchPolicy = CEscaped(name, pol, cshield, EscapeParams(**escape), int(sample_seed or 0), info)
    elif sample_seed is not None:
        out = CSampled(name, pol, cshield, sample_seed, info)
    else:
        out = Baseline(name, lambda robot: CMemoryPolicy(pol, "f32", cshield), info)
    out.layout = args.layout
    return out


@dataclass
class PolicyArgs:
    model: Path = Path("build/model/policy.pt")
    firmware: Path = Path("build/firmware")
    onnx: Path | None = None  # the ONNX the C builds are checked against; None: model with .onnx
    shield: dict = field(default_factory=lambda: dict(DEFAULT_SHIELD))  # world.shield args of the +shield policies
    sample_seed: int = 0  # the ~sample policies: episode i starts from binding.prng_seed(sample_seed, i)
    layout: SensorLayout = PAPER_LAYOUT  # the robot's sensors (main: model_layout, the model's)
    goal_input: str = "goal"  # what phi / goal_dist point at: GOAL_INPUTS (run_policy)
    escape: dict = field(default_factory=DEFAULT_ESCAPE.params)  # world.escape.Escape of the ~escape policies


def model_metadata(onnx_path: Path | None) -> dict[str, str]:
    """The metadata_props of an ONNX model ({} for a path that is None or no file)."""
    if onnx_path is None or not Path(onnx_path).is_file():
        return {}
    import onnx

    m = onnx.load(str(onnx_path), load_external_data=False)
    return {p.key: p.value for p in m.metadata_props}


def model_layout(onnx_path: Path | None, meta: dict[str, str] | None = None) -> SensorLayout:
    """The sensor layout of an ONNX model (metadata sensor_layout, world.config.layout_from_metadata);
    the paper's for a model without the key or a path that is None or no file. meta: its model_metadata."""
    meta = model_metadata(onnx_path) if meta is None else meta
    return layout_from_metadata(meta, str(onnx_path))


def model_goal_input(onnx_path: Path | None, meta: dict[str, str] | None = None) -> str:
    """What the model was trained to read in phi / goal_dist: its ONNX metadata goal_input (training.train
    --goal-input route writes it), "goal" for a model without the key or a path that is None or no file."""
    meta = model_metadata(onnx_path) if meta is None else meta
    g = meta.get("goal_input", "goal")
    if g not in GOAL_INPUTS:
        raise ValueError(f"{onnx_path}: metadata goal_input {g!r}: must be one of {', '.join(GOAL_INPUTS)}")
    return g


def parse_network(spec: str) -> tuple[str, bool, str] | None:
    """'c-int8+shield~sample' -> ('c-int8', True, 'sample'); the mode is 'argmax', 'sample' or 'escape'
    (C networks only); None when spec is not a network policy."""
    mode = "sample" if spec.endswith(SAMPLE) else "escape" if spec.endswith(ESCAPE) else "argmax"
    base = spec.removesuffix(SAMPLE) if mode == "sample" else spec.removesuffix(ESCAPE)
    net = base.removesuffix(SHIELD)
    if net not in NETWORKS or (mode == "escape" and not net.startswith("c-")):
        return None
    return net, net != base, mode


def build_policy(spec: str, args: PolicyArgs = PolicyArgs()) -> BatchPolicy:
    """A BatchPolicy for a --policies entry; ValueError for an unknown name, FileNotFoundError (or the
    loader's error) when its artefact is missing."""
    if "=" in spec:
        name, target = spec.split("=", 1)
        mod, _, attr = target.partition(":")
        if not attr:
            raise ValueError(f"policy {spec!r}: expected NAME=module:factory")
        fn = getattr(importlib.import_module(mod), attr)()
        if isinstance(fn, BatchPolicy):  # stateful plugins: reset(worlds, robot) + __call__(poses, obs, idx)
            fn.name = name
            fn.spec = spec
            return fn
        pol = Stateless(name, fn, {"factory": target})
        pol.spec = spec
        pol.layout = args.layout
        return pol
    pol = _build_named(spec, args)
    pol.spec = spec  # what a worker rebuilds it from (run_shard)
    return pol


def _build_named(spec: str, args: PolicyArgs) -> BatchPolicy:
    if spec == "expert":
        return ExpertPolicy()
    lay = args.layout
    if spec in ("apf", "dwa"):
        if not lay.phi:
            raise LayoutError(f"{spec}: the sensor layout ({lay.describe()}) has no phi input; the planner steers by it")
        cls, cfg = (APF, APFConfig()) if spec == "apf" else (DWA, DWAConfig())
        b = Baseline(spec, lambda robot: cls(robot=robot, layout=lay), {"config": asdict(cfg)})
        b.layout = lay
        return b
    parsed = parse_network(spec)
    if parsed is None:
        hint = (" (the -mem policies are gone: the model is the model, and c-<dtype> / torch evaluate it "
                "whatever its n_prev)" if "-mem" in spec else "")
        raise ValueError(f"unknown policy {spec!r}{hint}; supported: {SUPPORTED}")
    net, shielded, mode = parsed
    shield = dict(args.shield) if shielded else None
    seed = args.sample_seed if mode != "argmax" else None
    if net == "torch":
        if not args.model.is_file():
            raise FileNotFoundError(f"{args.model} not found (run `make train`)")
        return TorchNet(spec, args.model, shield, seed)
    return _c_policy(spec, net[2:], args, shield, seed, args.escape if mode == "escape" else None)


# ----------------------------------------------------------------------------- running

@dataclass
class Episode:
    """One map of the suite: its world, tier, the robot / d_max it runs with (None: the policy's layout's), a label."""

    world: World
    tier: str
    label: str
    robot: RobotConfig = RobotConfig()
    d_max: float | None = None
    info: dict = field(default_factory=dict)


def run_policy(policy: BatchPolicy, episodes: list[Episode], episode_ids: np.ndarray | None = None,
               goal_input: str = "goal") -> dict[str, Any]:
    """Every episode with the policy (grouped by robot / d_max); returns paths, status names, timing.
    episode_ids (default 0..n-1): the episodes' indices in the whole run (the ~sample policies seed by them).
    goal_input (GOAL_INPUTS): "route" senses phi / goal_dist toward each robot's route subgoal, updated
    before every decision (the subgoal computation is not counted in the policy's time)."""
    if goal_input not in GOAL_INPUTS:
        raise ValueError(f"goal_input {goal_input!r}: must be one of {', '.join(GOAL_INPUTS)}")
    gid = np.arange(len(episodes)) if episode_ids is None else np.asarray(episode_ids, dtype=np.int64)
    paths: list[np.ndarray | None] = [None] * len(episodes)
    status: list[str] = [""] * len(episodes)
    t_pol, n_dec = 0.0, 0
    groups: dict[tuple, list[int]] = {}
    for i, e in enumerate(episodes):
        groups.setdefault((e.robot, e.d_max), []).append(i)
    for (robot, d_max), ids in groups.items():
        worlds = [episodes[i].world for i in ids]
        sim = MultiSim(worlds, np.stack([w.start for w in worlds]), robot, d_max, layout=policy_layout(policy))
        if hasattr(policy, "reset_episodes"):  # with the episode indices: the ~sample policies' seeds
            policy.reset_episodes(worlds, robot, gid[ids])
        else:  # a plugin with reset(worlds, robot) only
            policy.reset(worlds, robot)
        fields = [GeodesicField.for_world(w, robot) for w in worlds] if goal_input == "route" else None
        hist = [sim.poses.copy()]
        while sim.running.any():
            idx = np.nonzero(sim.running)[0]
            if fields is not None:
                for k in idx:
                    sim.sense_goal[k] = fields[k].subgoal(sim.poses[k, :2])[0]
            obs = sim.observe(idx)
            t0 = time.perf_counter()
            a = np.asarray(policy(sim.poses[idx].copy(), obs, idx)).reshape(-1).astype(np.int64)
            t_pol += time.perf_counter() - t0
            n_dec += idx.shape[0]
            sim.step(idx, a)
            hist.append(sim.poses.copy())
        H = np.stack(hist)
        for k, i in enumerate(ids):
            paths[i] = H[: sim.steps[k] + 1, k].copy()
            status[i] = STATUS_NAMES[int(sim.status[k])]
    return {"paths": paths, "status": status, "policy_seconds": t_pol, "decisions": n_dec}


def policy_layout(policy: Any) -> SensorLayout:
    """The sensors a policy reads: its `layout` attribute, the paper's if it has none."""
    lay = getattr(policy, "layout", None)
    return lay if isinstance(lay, SensorLayout) else PAPER_LAYOUT


def single_call_us(policy: BatchPolicy, episodes: list[Episode], k: int = 100, seed: int = 0) -> float:
    """Mean wall time (us) of one policy call on one robot (B = 1), over k free poses drawn on the
    first maps (after the batched run, so it does not disturb the episodes), after an untimed warm-up
    pass over the same calls."""
    rng = np.random.default_rng(seed)
    eps = [episodes[i % len(episodes)] for i in range(k)]
    worlds = [e.world for e in eps]
    robot = eps[0].robot
    poses = np.stack([np.r_[sample_free_points(w, rng, 1, robot.radius + 5)[0], rng.uniform(-180, 180)] for w in worlds])
    lay = policy_layout(policy)
    obs = np.concatenate([observe(w, p[None, :], d_max=e.d_max, layout=lay) for w, p, e in zip(worlds, poses, eps)])
    t = 0.0
    for timed in (False, True):  # a warm-up pass first (lazy initialisation, per-map set-up of the expert)
        if timed:
            policy.reset_state(k)  # fresh per-robot state, keep the rest
        elif hasattr(policy, "reset_episodes"):
            policy.reset_episodes(worlds, robot, np.arange(k))
        else:
            policy.reset(worlds, robot)
        for i in range(k):
            ii = np.array([i])
            t0 = time.perf_counter()
            policy(poses[ii].copy(), obs[ii], ii)
            t += (time.perf_counter() - t0) if timed else 0.0
    return 1e6 * t / k


def _mean(v: list[float]) -> float | None:
    return float(np.mean(v)) if v else None


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Rates and means over a list of episode_metrics dicts."""
    n = len(rows)
    if n == 0:
        return {"episodes": 0}
    st = [r["status"] for r in rows]
    ok = [r for r in rows if r["status"] == "success"]
    return {
        "episodes": n,
        "success": st.count("success") / n, "collision": st.count("collision") / n, "timeout": st.count("timeout") / n,
        "spinning": sum(r["spinning"] for r in rows) / n,
        "spl": float(np.mean([r["spl"] for r in rows])),
        "path_length": _mean([r["path_length"] for r in ok]),
        "smoothness": _mean([r["smoothness"] for r in ok]),
        "decisions": float(np.mean([r["decisions"] for r in rows])),
    }


# ----------------------------------------------------------------------------- shards (world/backend.py)

_POLICIES: dict[tuple, BatchPolicy] = {}  # a worker's loaded policies, kept for its next shard


def _file_stamp(path: Path) -> list:
    """What identifies a file's contents cheaply within a run (a rewritten model reloads): size, mtime."""
    try:
        st = path.stat()
        return [str(path), st.st_size, st.st_mtime_ns]
    except OSError:
        return [str(path), None, None]


def _policy_key(spec: str, args: PolicyArgs) -> tuple:
    files = [args.model, args.onnx or args.model.with_suffix(".onnx")]
    files += [args.firmware / d / "libpolicy.so" for d in DTYPES]
    return (spec, json.dumps(asdict(args), default=str, sort_keys=True), json.dumps([_file_stamp(f) for f in files]))


def _digest_world(h, w: World) -> None:
    h.update(np.float64([w.width, w.height]).tobytes())
    for arr in [w.circles, w.start, w.goal, *w.polygons]:
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        h.update(b"|")


def _code_digest() -> str:
    """sha256 over the sources an evaluation's numbers come from (a changed simulator, binding or model
    code never reuses an old shard)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for f in sorted([*root.glob("world/*.py"), root / "host_sim" / "evaluate.py", root / "host_sim" / "binding.py",
                     root / "training" / "model.py"]):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _artefact_digest(spec: str, args: PolicyArgs) -> dict[str, Any]:
    """sha256 of the files a policy loads (checkpoint, the C build's files), for the shard keys."""
    out: dict[str, Any] = {}
    parsed = parse_network(spec) if "=" not in spec else None
    if parsed and parsed[0] == "torch" and args.model.is_file():
        out["model"] = sha256_file(args.model)
    elif parsed:
        fw = args.firmware / parsed[0][2:]
        out["firmware"] = {f.name: sha256_file(f) for f in sorted(fw.iterdir()) if f.is_file()} if fw.is_dir() else None
    return out


def shard_plan(policies: list[BatchPolicy], episodes: list[Episode], args: PolicyArgs, metric_cfg: MetricConfig,
               shard_maps: int = SHARD_MAPS) -> tuple[list[dict], list[str]]:
    """The shards of an evaluation, in merge order: for each policy, the episodes in chunks of shard_maps
    (episode ids = positions in the run). -> (payloads, keys); a key is the sha256 of everything its result
    depends on (policy spec and arguments, the artefacts' sha256, the maps, robots, ids, metric config, code)."""
    if shard_maps < 1:
        raise ValueError(f"shard_maps {shard_maps}: must be >= 1")
    code = _code_digest()
    ep_digest = []
    for e in episodes:
        h = hashlib.sha256()
        _digest_world(h, e.world)
        h.update(json.dumps([e.label, e.tier, asdict(e.robot), e.d_max], sort_keys=True).encode())
        ep_digest.append(h.hexdigest())
    payloads, keys = [], []
    for pol in policies:
        spec = getattr(pol, "spec", None)
        if spec is None:
            raise ValueError(f"policy {pol.name!r} has no spec: build it with build_policy (workers rebuild it from the spec)")
        base = {"code": code, "spec": spec, "args": asdict(args), "artefacts": _artefact_digest(spec, args),
                "metric_config": asdict(metric_cfg), "eval_version": EVAL_VERSION}
        for a in range(0, len(episodes), shard_maps):
            ids = list(range(a, min(a + shard_maps, len(episodes))))
            kd = dict(base, ids=ids, episodes=[ep_digest[i] for i in ids])
            keys.append(hashlib.sha256(json.dumps(kd, sort_keys=True, default=str).encode()).hexdigest()[:32])
            payloads.append({"spec": spec, "args": args, "metric_config": metric_cfg, "ids": ids,
                             "episodes": [replace(episodes[i], world=replace(episodes[i].world, cache={}))
                                          for i in ids]})
    return payloads, keys


def run_shard(payload: dict[str, Any]) -> dict[str, Any]:
    """One shard in a worker: the policy (built from its spec, kept for the next shard) on the payload's
    episodes -> per-episode metrics (status, decisions, path_length, smoothness, spl, spinning), the shortest
    lengths, the paths (concatenated, with their lengths), the policy's seconds and decisions."""
    t = time.perf_counter()
    key = _policy_key(payload["spec"], payload["args"])
    pol = _POLICIES.get(key)
    if pol is None:
        pol = _POLICIES[key] = build_policy(payload["spec"], payload["args"])
    eps: list[Episode] = payload["episodes"]
    res = run_policy(pol, eps, np.asarray(payload["ids"], dtype=np.int64), payload["args"].goal_input)
    shortest = [shortest_length(e.world, e.robot) for e in eps]
    rows = [episode_metrics(e.world, e.robot, p, st, sh, payload["metric_config"])
            for e, p, st, sh in zip(eps, res["paths"], res["status"], shortest)]
    rows = [{k: (bool(v) if isinstance(v, (bool, np.bool_)) else v) for k, v in r.items()} for r in rows]
    return {"rows": rows, "shortest": [float(x) if np.isfinite(x) else None for x in shortest],
            "paths": np.concatenate(res["paths"]), "path_steps": np.array([len(p) for p in res["paths"]], dtype=np.int64),
            "policy_seconds": float(res["policy_seconds"]), "decisions": int(res["decisions"]),
            "shard_seconds": time.perf_counter() - t}


def evaluate(policies: list[BatchPolicy], episodes: list[Episode], metric_cfg: MetricConfig = MetricConfig(),
             progress: bool = True, args: PolicyArgs = PolicyArgs(), backend: Backend = Backend(),
             store: ShardStore | None = None, shard_maps: int = SHARD_MAPS) -> dict[str, Any]:
    """Run every policy on every episode, sharded (shard_plan) on the backend, merged in shard order;
    returns {"summary", "episodes", "paths", "timing", "shortest", "tiers", "collision", "shards"}.
    The policies are rebuilt from their specs in the workers (PolicyArgs args); in this process (local,
    one worker) the given objects run. The figures other than timing do not depend on the backend."""
    tiers = list(dict.fromkeys(e.tier for e in episodes))
    payloads, keys = shard_plan(policies, episodes, args, metric_cfg, shard_maps)
    seeded = []
    for pol in policies:  # this process reuses the loaded policies (workers load their own)
        k = _policy_key(pol.spec, args)
        if k not in _POLICIES:
            _POLICIES[k] = pol
            seeded.append(k)
    try:
        run = run_shards("host_sim.evaluate:run_shard", payloads, backend, keys=keys if store else None, store=store,
                         desc="evaluate", progress=None if progress else False,
                         log=(lambda m: print(m, file=sys.stderr)) if progress else (lambda m: None))
    finally:
        for k in seeded:
            _POLICIES.pop(k, None)
    per_shard = len(payloads) // max(1, len(policies))
    summary: dict[str, Any] = {}
    per_ep: dict[str, list[dict]] = {}
    paths: dict[str, list[np.ndarray]] = {}
    timing: dict[str, Any] = {}
    collision: dict[str, Any] = {}
    shortest: list[float] = []
    for j, pol in enumerate(policies):
        parts = run.results[j * per_shard:(j + 1) * per_shard]
        rows = [r for p in parts for r in p["rows"]]
        sh = [float("inf") if x is None else float(x) for p in parts for x in p["shortest"]]
        if j == 0:
            shortest = sh
        per_ep[pol.name] = rows
        paths[pol.name] = [q for p in parts for q in np.split(np.asarray(p["paths"]), np.cumsum(p["path_steps"])[:-1])]
        pol_s = sum(p["policy_seconds"] for p in parts)
        n_dec = sum(p["decisions"] for p in parts)
        us = 1e6 * pol_s / max(1, n_dec)
        us1 = single_call_us(pol, episodes)
        timing[pol.name] = {"policy_seconds": pol_s, "decisions": n_dec, "us_per_decision": us, "us_per_call_b1": us1,
                            "wall_seconds": sum(p["shard_seconds"] for p in parts), "shards": len(parts)}
        s = {tier: aggregate([r for r, e in zip(rows, episodes) if e.tier == tier]) for tier in tiers}
        for kind in dict.fromkeys(e.info.get("trap") for e in episodes if e.info.get("trap")):
            s[f"traps:{kind}"] = aggregate([r for r, e in zip(rows, episodes) if e.info.get("trap") == kind])
        s["all"] = aggregate(rows)
        for v in s.values():
            v["us_per_decision"], v["us_per_call_b1"] = us, us1
        summary[pol.name] = s
        collision[pol.name] = rate_bound(sum(r["status"] == "collision" for r in rows), len(rows), CI_LEVEL)
        if progress:
            a = s["all"]
            print(f"evaluate: {pol.name}: {a['episodes']} episodes, success {100 * a['success']:.1f}%, "
                  f"{n_dec} decisions, {us:.1f} us/decision, {timing[pol.name]['wall_seconds']:.1f} s in {len(parts)} shards",
                  file=sys.stderr)
    return {"summary": summary, "episodes": per_ep, "paths": paths, "timing": timing, "shortest": shortest,
            "tiers": tiers, "collision": collision, "shards": run.counts}


TIMING_FIELDS = ("us_per_decision", "us_per_call_b1")


def metrics_doc(res: dict[str, Any], episodes: list[Episode], head: dict[str, Any]) -> dict[str, Any]:
    """The figures of an evaluation without its timing (metrics.json): equal bytes for equal inputs, whatever
    the backend, the worker count or the machine's load."""
    summary = {n: {t: {k: v for k, v in a.items() if k not in TIMING_FIELDS} for t, a in s.items()}
               for n, s in res["summary"].items()}
    return {"format": METRICS_FORMAT, "version": METRICS_VERSION, **head, "summary": summary,
            "collision": res["collision"],
            "episodes": [{"label": e.label, "tier": e.tier,
                          "shortest": (res["shortest"][i] if np.isfinite(res["shortest"][i]) else None),
                          "results": {n: res["episodes"][n][i] for n in res["episodes"]}} for i, e in enumerate(episodes)]}


def format_collision(collision: dict[str, Any]) -> str:
    """One line per policy: collisions / episodes, the rate, its two-sided Clopper-Pearson interval and the
    one-sided upper bound."""
    lines = []
    for name, c in collision.items():
        lo, hi = c["ci"]
        lines.append(f"collision rate {name}: {c['events']}/{c['trials']} = {100 * c['rate']:.2f}%, "
                     f"{100 * c['level']:.0f}% Clopper-Pearson [{100 * lo:.3f}%, {100 * hi:.3f}%], "
                     f"one-sided upper {100 * c['upper']:.3f}%")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- output

def _fmt(v: Any, pct: bool = False, nd: int = 1) -> str:
    if v is None:
        return "-"
    return f"{100 * v:.1f}" if pct else f"{v:.{nd}f}"


def format_table(summary: dict[str, Any], tiers: list[str]) -> str:
    """One table: a row per (tier, policy)."""
    head = ("tier", "policy", "n", "succ%", "coll%", "tout%", "spin%", "SPL", "path px", "smooth deg", "decisions",
            "us/dec", "us/call@1")
    rows = [head]
    for tier in tiers + ["all"]:
        for name, s in summary.items():
            a = s.get(tier)
            if not a or not a.get("episodes"):
                continue
            rows.append((tier, name, str(a["episodes"]), _fmt(a["success"], True), _fmt(a["collision"], True),
                         _fmt(a["timeout"], True), _fmt(a["spinning"], True), _fmt(a["spl"], nd=3),
                         _fmt(a["path_length"]), _fmt(a["smoothness"], nd=0), _fmt(a["decisions"]),
                         _fmt(a["us_per_decision"], nd=1), _fmt(a.get("us_per_call_b1"), nd=1)))
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w[i]) if i < 2 else c.rjust(w[i]) for i, c in enumerate(r)) for r in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(lines)


def plot_success(summary: dict[str, Any], tiers: list[str], out: Path) -> None:
    import matplotlib  # keeps matplotlib out of --no-figures runs and of the importers of this module

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summary)
    groups = tiers + ["all"]
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(groups) * max(1, len(names)) / 4, 4.0), dpi=100)
    wbar = 0.8 / max(1, len(names))
    for k, name in enumerate(names):
        y = [100 * (summary[name].get(t) or {}).get("success", 0.0) for t in groups]
        x = np.arange(len(groups)) + (k - (len(names) - 1) / 2) * wbar
        ax.bar(x, y, wbar, label=name)
    ax.set_xticks(np.arange(len(groups)))
    ax.set_xticklabels([f"{t} (n={(summary[names[0]].get(t) or {}).get('episodes', 0)})" for t in groups])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title("success per tier")
    ax.legend(fontsize=8, ncol=min(5, len(names)), loc="upper center", bbox_to_anchor=(0.5, -0.1))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, metadata={"Software": None})
    plt.close(fig)


def pick_showcase(episodes: list[Episode], result: dict[str, Any], per_tier: int = 2) -> list[int]:
    """Maps for the path figure: per tier, the first map where the policies' outcomes differ most
    (then the first maps), per_tier maps each."""
    names = list(result["episodes"])
    pick: list[int] = []
    for tier in result["tiers"]:
        ids = [i for i, e in enumerate(episodes) if e.tier == tier]
        diff = sorted(ids, key=lambda i: (-len({result["episodes"][n][i]["status"] for n in names}), i))
        pick += diff[:per_tier]
    return pick


def plot_paths(episodes: list[Episode], result: dict[str, Any], ids: list[int], out: Path) -> list[str]:
    """Each chosen map rendered by world.render.render_map with every policy's path, then one grid PNG."""
    import matplotlib  # keeps matplotlib out of --no-figures runs and of the importers of this module

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    single = out.parent / "paths"
    single.mkdir(parents=True, exist_ok=True)
    files = []
    for i in ids:
        e = episodes[i]
        named = {f"{n} ({result['episodes'][n][i]['status']})": result["paths"][n][i] for n in result["paths"]}
        f = single / f"{i:03d}_{e.tier}.png"
        render_map(e.world, named, robot_pose=e.world.start, out=f, robot=e.robot, show_beams=False,
                   title=f"{e.label} ({e.tier}{', ' + e.info['trap'] if 'trap' in e.info else ''})", dpi=60)
        files.append(str(f))
    cols = min(3, len(files))
    rows = int(np.ceil(len(files) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 5.2 * rows), dpi=100, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, f in zip(axes.ravel(), files):
        ax.imshow(plt.imread(f))
    fig.tight_layout()
    fig.savefig(out, metadata={"Software": None})
    plt.close(fig)
    return files


def suite_episodes(n: int, seed: int, robot: RobotConfig = RobotConfig()) -> list[Episode]:
    """The n suite maps of world.suite.make_suite(n, seed) as episodes (labels <tier>-<index>)."""
    return [Episode(w, t, f"{t}-{info['index']}", robot, None, info) for t, w, info in make_suite(n, seed, robot)]


def family_episodes(families: list[str], n: int, seed: int, robot: RobotConfig = RobotConfig()) -> list[Episode]:
    """n maps of each world.families family (make_family_suite(families, n, seed)); labels <family>-<index>."""
    return [Episode(w, f, f"{f}-{info['index']}", robot, None, info) for f, w, info in make_family_suite(families, n, seed, robot)]


def file_episodes(specs: list[str]) -> list[Episode]:
    """Episodes from map files (files, folders, globs); MapFormatError on a bad file, FileNotFoundError on none."""
    out = []
    for spec in specs:
        files = find_map_files(spec)
        if not files:
            raise FileNotFoundError(f"--maps {spec!r}: no map file matches")
        for f in files:
            sc = load_map(f)
            out.append(Episode(sc.world, "files", sc.name or f.stem, sc.robot, sc.d_max, {"file": str(f)}))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m host_sim.evaluate",
        description="Evaluate policies on the same seeded maps (tiers open / cluttered / traps, plus map files): "
                    "success, collision, timeout, spinning, SPL, path length, smoothness, decisions and compute per "
                    "decision per policy and tier. Prints one table; writes eval.json, success.png, paths.png.",
        epilog="A policy whose artefact is missing is skipped with the reason printed. Metrics are defined in "
               "world/README.md (Metrics). Exit status: 0 done; 2 a bad map file (the message "
               "names the field), an unknown policy, or nothing to run.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--n", type=int, default=300, help="number of suite maps, split evenly over open/cluttered/traps "
                                                      "(0: only the --maps files)")
    ap.add_argument("--seed", type=int, default=0, help="suite seed (the maps depend only on it and the tier counts)")
    ap.add_argument("--families", default="", metavar="LIST",
                    help=f"also FAMILY_N maps of each map family (comma-separated, or 'all': {', '.join(FAMILIES)}); tier = family")
    ap.add_argument("--family-n", type=int, default=100, help="maps per family of --families")
    ap.add_argument("--maps", action="append", default=[], metavar="GLOB",
                    help="map files (navpolicy-map JSON): a file, a folder or a glob; repeatable; tier 'files'")
    ap.add_argument("--policies", default=",".join(DEFAULT_POLICIES),
                    help=f"comma-separated: {SUPPORTED}")
    ap.add_argument("--model", type=Path, default=Path("build/model/policy.pt"),
                    help="the torch checkpoint of the torch policies (any n_prev)")
    ap.add_argument("--onnx", type=Path, default=None,
                    help="ONNX the C builds should come from (checked, mismatch warned); default: --model with .onnx")
    ap.add_argument("--firmware", type=Path, default=Path("build/firmware"), help="folder of the <dtype>/ C builds")
    ap.add_argument("--shield-margin", type=int, default=DEFAULT_SHIELD["margin_px"],
                    help="the ahead shield's extra clearance in px for the +shield policies (radius 12, step 10 fixed)")
    ap.add_argument("--sample-seed", type=int, default=0,
                    help="the ~sample policies: episode i (its index in the run: suite maps, family maps, then map files) starts "
                         "from the xorshift32 state host_sim.binding.prng_seed(SAMPLE_SEED, i), its own stream")
    ap.add_argument("--escape-after", type=int, default=DEFAULT_ESCAPE.after,
                    help="the ~escape policies: executed decisions in a row without ahead that open a window of draws")
    ap.add_argument("--escape-span", type=int, default=DEFAULT_ESCAPE.span,
                    help="the ~escape policies: decisions drawn from the softmax per window (0: never, the argmax)")
    ap.add_argument("--goal-input", default=None, choices=GOAL_INPUTS,
                    help="what phi (and goal_dist) point at, for every policy: goal = the map's goal (the paper's task); "
                         "route = the look-ahead point of a global route planned on the known map (a map-based "
                         "deployment: global planner + local policy); success is always reaching the map's goal. "
                         "Default: what the model was trained with (its ONNX metadata goal_input), else goal")
    ap.add_argument("--out-dir", type=Path, default=Path("build/eval"), help="eval.json and the pictures go here")
    ap.add_argument("--max-steps", type=int, default=None, help="override RobotConfig.max_steps (decisions per episode, default 1500) for every map")
    ap.add_argument("--spin-window", type=int, default=MetricConfig.spin_window, help="spinning: window W (decisions)")
    ap.add_argument("--spin-progress", type=float, default=MetricConfig.spin_progress,
                    help="spinning: geodesic progress (px) below which a >= 360 deg window counts")
    ap.add_argument("--save-maps", type=Path, default=None, metavar="DIR",
                    help="also write every suite map as a map file DIR/<tier>-<i>.json (re-run them with --maps DIR)")
    ap.add_argument("--no-figures", action="store_true", help="skip success.png and paths.png")
    ap.add_argument("--show", type=int, default=2, help="maps per tier in paths.png")
    ap.add_argument("--shard-maps", type=int, default=SHARD_MAPS,
                    help="maps per shard: the work is split into (policy, consecutive maps) shards, merged in that order; "
                         "the figures do not depend on the backend or --workers (torch~sample: one generator per shard, "
                         "seeded by the shard's first episode, so they depend on this)")
    ap.add_argument("--shard-dir", type=Path, default=None, metavar="DIR",
                    help="resumable sweep: each finished shard is written to DIR/<key>.npz as it arrives; a rerun with "
                         "the same inputs loads those and computes only the missing shards (the key hashes the policy, "
                         "its files, the maps, the metric settings and the evaluation's code)")
    add_backend_args(ap)
    a = ap.parse_args(argv)
    backend = backend_from_args(a, ap)
    if a.shard_maps < 1:
        ap.error(f"--shard-maps {a.shard_maps}: must be >= 1")
    if a.n < 0:
        ap.error(f"--n {a.n}: must be >= 0")
    if a.family_n < 1:
        ap.error(f"--family-n {a.family_n}: must be >= 1")
    try:
        families = parse_families(a.families) if a.families.strip() else []
    except FamilyError as e:
        ap.error(str(e))
    try:
        escape = Escape(after=a.escape_after, span=a.escape_span)
    except ValueError as e:
        ap.error(str(e).replace("Escape.after=", "--escape-after ").replace("Escape.span=", "--escape-span "))
    if not 0 <= a.shield_margin <= 100:
        ap.error(f"--shield-margin {a.shield_margin}: must be in [0, 100] px")
    if a.max_steps is not None and a.max_steps < 1:
        ap.error(f"--max-steps {a.max_steps}: must be >= 1")
    robot = RobotConfig() if a.max_steps is None else RobotConfig(max_steps=a.max_steps)
    try:
        files = file_episodes(a.maps)
    except (MapFormatError, FileNotFoundError) as e:
        print(f"evaluate: error: {e}", file=sys.stderr)
        return 2
    if a.max_steps is not None:
        for e in files:
            e.robot = RobotConfig(**dict(asdict(e.robot), max_steps=a.max_steps))
    t0 = time.perf_counter()
    episodes = suite_episodes(a.n, a.seed, robot) + family_episodes(families, a.family_n, a.seed, robot) + files
    if not episodes:
        print("evaluate: error: no maps (--n 0, no --families and no --maps)", file=sys.stderr)
        return 2
    t_maps = time.perf_counter() - t0
    if a.save_maps is not None:
        for e in episodes[: len(episodes) - len(files)]:
            save_map(a.save_maps / f"{e.label}.json", e.world, e.robot, D_MAX if e.d_max is None else e.d_max, name=e.label, tier=e.tier,
                     meta={k: v for k, v in e.info.items()} | {"suite_seed": a.seed, "suite_n": a.n})
    onnx_path = a.onnx if a.onnx is not None else a.model.with_suffix(".onnx")
    try:
        meta = model_metadata(onnx_path)
        layout = model_layout(onnx_path, meta)
        trained_goal_input = model_goal_input(onnx_path, meta)
    except (LayoutError, OSError, ValueError) as e:
        print(f"evaluate: error: {e}", file=sys.stderr)
        return 2
    if a.goal_input is None:
        a.goal_input = trained_goal_input
    elif a.goal_input != trained_goal_input:
        print(f"evaluate: warning: --goal-input {a.goal_input}, but {onnx_path} was trained with goal input "
              f"{trained_goal_input}", file=sys.stderr)
    if a.goal_input != "goal":
        print(f"evaluate: goal input {a.goal_input}: phi points at each robot's route subgoal on the known map", file=sys.stderr)
    print(f"evaluate: sensor layout {layout.describe()} (of {onnx_path if onnx_path.is_file() else 'the paper: no ONNX'})",
          file=sys.stderr)
    pargs = PolicyArgs(a.model, a.firmware, a.onnx, dict(DEFAULT_SHIELD, margin_px=a.shield_margin), a.sample_seed,
                       layout, a.goal_input, escape.params())
    policies, skipped = [], {}
    requested = [s.strip() for s in a.policies.split(",") if s.strip()]
    for spec in requested:
        try:
            policies.append(build_policy(spec, pargs))
        except ValueError as e:
            print(f"evaluate: error: {e}", file=sys.stderr)
            return 2
        except Exception as e:  # a missing artefact or binding: skip, say why
            skipped[spec] = f"{type(e).__name__}: {e}"
            print(f"evaluate: skipping {spec}: {skipped[spec]}", file=sys.stderr)
    if not policies:
        print("evaluate: error: no policy could be loaded", file=sys.stderr)
        return 2
    print(f"evaluate: {len(episodes)} maps ({', '.join(f'{t} {sum(e.tier == t for e in episodes)}' for t in dict.fromkeys(e.tier for e in episodes))}) "
          f"built in {t_maps:.1f} s; policies {', '.join(p.name for p in policies)}", file=sys.stderr)
    mcfg = MetricConfig(spin_window=a.spin_window, spin_progress=a.spin_progress)
    store = ShardStore(a.shard_dir) if a.shard_dir is not None else None
    res = evaluate(policies, episodes, mcfg, args=pargs, backend=backend, store=store, shard_maps=a.shard_maps)
    table = format_table(res["summary"], res["tiers"])
    print(table)
    print(format_collision(res["collision"]))
    c = res["shards"]
    print(f"shards: {c['total']} total, {c['done_before']} done before, {c['computed']} computed now ({backend.describe()})")
    for spec, why in skipped.items():
        print(f"skipped {spec}: {why}")
    a.out_dir.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": EVAL_FORMAT, "version": EVAL_VERSION, "seed": a.seed, "n_suite": a.n, "map_files": a.maps,
        "families": families, "family_n": a.family_n if families else 0,
        "sample_seed": a.sample_seed, "escape": escape.params(), "model": str(a.model), "firmware": str(a.firmware),
        "sensor_layout": layout.to_dict(), "goal_input": a.goal_input,
        "policies_requested": requested, "policies": [p.name for p in policies], "skipped": skipped,
        "policy_info": {p.name: getattr(p, "info", {}) for p in policies},
        "robot": asdict(robot), "metric_config": asdict(mcfg),
        "baseline_config": {"apf": asdict(APFConfig()), "dwa": asdict(DWAConfig())},
        "summary": res["summary"], "collision": res["collision"], "timing": res["timing"],
        "backend": {"kind": backend.kind, "workers": backend.workers, "address": backend.address,
                    "shard_maps": a.shard_maps, "shard_dir": None if a.shard_dir is None else str(a.shard_dir),
                    "shards": res["shards"]},
        "episodes": [{"label": e.label, "tier": e.tier, "info": e.info, "shortest": (res["shortest"][i] if np.isfinite(res["shortest"][i]) else None),
                      "results": {n: res["episodes"][n][i] for n in res["episodes"]}} for i, e in enumerate(episodes)],
        "total_seconds": time.perf_counter() - t0,
    }
    mpath = a.out_dir / "eval.json"
    atomic_write_text(mpath, json.dumps(doc, indent=1, default=float) + "\n")
    head = {k: doc[k] for k in ("seed", "n_suite", "map_files", "families", "family_n", "sample_seed",
                                "policies", "robot", "metric_config", "goal_input")}
    head["shard_maps"] = a.shard_maps
    metrics = a.out_dir / "metrics.json"
    atomic_write_text(metrics, json.dumps(metrics_doc(res, episodes, head), indent=1, default=float) + "\n")
    written = [str(mpath), str(metrics)]
    if not a.no_figures:
        plot_success(res["summary"], res["tiers"], a.out_dir / "success.png")
        plot_paths(episodes, res, pick_showcase(episodes, res, a.show), a.out_dir / "paths.png")
        written += [str(a.out_dir / "success.png"), str(a.out_dir / "paths.png")]
    print(f"evaluate: wrote {', '.join(written)} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
