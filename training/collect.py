"""Expert dataset collection (section 3.1): random maps, random poses, the expert's label.

    python -m training.collect --n 20000 --seed 0 --out build/data/expert.csv [--workers 2] [--backend ray]
    python -m training.collect --n 20000 --out build/b33/data/expert.csv --beams 33 --fov 270   # another sensor layout

For each map (map j draws from SeedSequence(seed).spawn(n_maps)[j], so the bytes do not
depend on --workers or --backend: one shard per map on world/backend.py), one geodesic field is built for its goal and `--per-map` samples are
drawn, each at an independent pose (the robot is re-placed at random after every decision,
as in the paper), sensed (the sensor layout's inputs: by default the paper's 17 ranges over the
front 180 deg + phi; --beams/--fov/--d-max/--no-phi/--goal-dist choose another, recorded in the
sidecar's sensor_layout) and labeled by the stateless expert (it sees the map, never the beams).

Pose sampling (`--sampling`):
  uniform  the paper's scheme only: position uniform over the free space reachable from
           the goal (clearance > radius), heading uniform in (-180, 180].
  mixed    (default) a share of each:
           uniform   (UNIFORM share) as above;
           path      (PATH share) poses along the geodesic paths the expert tracks from
                     random starts to the goal: position jittered by N(0, 4 px), heading =
                     the expert's desired heading + U(-dead band, dead band) (half of them,
                     the expert's own closed-loop states) or + N(0, 25 deg) (the others,
                     the states of a policy that drifts off the expert's line);
           obstacle  (the rest) uniform over the free space within 40 px of an obstacle
                     surface (clearance in (radius, radius + 40]), heading uniform.
Every sampled pose is collision-free and connected to the goal.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from world.backend import Backend, add_backend_args, backend_from_args, run_shards
from world.config import PAPER_LAYOUT, LayoutError, SensorLayout
from world.expert import Expert
from world.planner import GeodesicField, PlannerConfig
from world.sensors import observe
from world.world import RobotConfig, World, WorldConfig, clearance, config_dict, sample_free_points, wrap_deg
from world.generate import generate_world
from training.dataset import write_csv

COLLECT_VERSION = 1
SAMPLING_MODES = ("uniform", "mixed")


@dataclass(frozen=True)
class SamplingConfig:
    mode: str = "mixed"  # one of SAMPLING_MODES
    uniform: float = 0.5  # mixed: share of uniform poses
    path: float = 0.3  # mixed: share of poses near the expert's own paths
    near_band: float = 40.0  # px beyond the radius for the obstacle share
    path_starts: int = 12  # random starts per map whose geodesic paths feed the path share
    path_max_steps: int = 400  # cells traced per path
    pos_jitter: float = 4.0  # px, std of the path share's position jitter
    heading_jitter: float = 25.0  # deg, std of the path share's heading jitter (half of them)
    # the labeling expert's ahead band (deg; None: world.expert's own v_r / 2 = 5). 20 = two
    # rotation steps: with a band one step wide exactly one reachable heading is "ahead", and a
    # learned boundary a few degrees off skips it (left-right two-cycles; training/README.md)
    dead_band: float | None = 20.0

    def __post_init__(self) -> None:
        if self.mode not in SAMPLING_MODES:
            raise ValueError(f"sampling mode {self.mode!r} is not one of {SAMPLING_MODES}")
        if not (0 <= self.uniform and 0 <= self.path and self.uniform + self.path <= 1):
            raise ValueError(f"sampling shares uniform={self.uniform}, path={self.path}: need >= 0 and a sum <= 1")

    def shares(self) -> tuple[float, float, float]:
        if self.mode == "uniform":
            return 1.0, 0.0, 0.0
        return self.uniform, self.path, 1.0 - self.uniform - self.path


def _reachable_free(world: World, field: GeodesicField, rng: np.random.Generator, n: int, lo: float,
                    hi: float | None = None) -> np.ndarray:
    """n positions uniform over {lo < clearance <= hi} and connected to the goal -> (n, 2)."""
    if n <= 0:
        return np.zeros((0, 2))
    out: list[np.ndarray] = []
    have = 0
    for _ in range(200):
        if have >= n:
            break
        m = max(256, 3 * (n - have))
        p = rng.uniform([0.0, 0.0], [world.width, world.height], size=(m, 2))
        c = clearance(world, p)
        keep = c > lo
        if hi is not None:
            keep &= c <= hi
        p = p[keep]
        p = p[field.reachable(p)]
        out.append(p)
        have += p.shape[0]
    if have < n:  # pathological map (tiny free space): fall back to plain free points
        out.append(sample_free_points(world, rng, n - have, lo))
    return np.concatenate(out)[:n]


def _path_poses(world: World, expert: Expert, robot: RobotConfig, rng: np.random.Generator, n: int,
                field: GeodesicField, sc: SamplingConfig) -> np.ndarray:
    """n poses along the geodesic paths the expert tracks, from random starts -> (n, 3).

    Position: a path cell centre jittered by N(0, pos_jitter); heading: the expert's desired
    heading there plus U(-dead_band, dead_band) (the expert's own tracking error) for half of
    the poses, plus N(0, heading_jitter) for the other half.
    """
    if n == 0:
        return np.zeros((0, 3))
    starts = _reachable_free(world, field, rng, sc.path_starts, robot.radius)
    pool = field.trace_paths(np.concatenate([world.start[None, :2], starts]), sc.path_max_steps)
    got: list[np.ndarray] = []
    have = 0
    for _ in range(100):
        if have >= n:
            break
        m = max(64, 2 * (n - have))
        xy = pool[rng.integers(0, pool.shape[0], m)] + rng.normal(0.0, sc.pos_jitter, (m, 2))
        h = field.desired_heading(xy)
        own = rng.random(m) < 0.5
        dth = np.where(own, rng.uniform(-expert.dead_band, expert.dead_band, m), rng.normal(0.0, sc.heading_jitter, m))
        ok = (clearance(world, xy) > robot.radius) & field.reachable(xy) & ~np.isnan(h)
        p = np.concatenate([xy, wrap_deg(np.nan_to_num(h) + dth)[:, None]], axis=1)
        got.append(p[ok])
        have += int(ok.sum())
    if have < n:
        xy = _reachable_free(world, field, rng, n - have, robot.radius)
        got.append(np.concatenate([xy, rng.uniform(-180.0, 180.0, (n - have, 1))], axis=1))
    return np.concatenate(got)[:n]


def collect_map(seed_seq: np.random.SeedSequence, n: int, wcfg: WorldConfig = WorldConfig(),
                robot: RobotConfig = RobotConfig(), sc: SamplingConfig = SamplingConfig(),
                pcfg: PlannerConfig = PlannerConfig(), return_poses: bool = False,
                layout: SensorLayout = PAPER_LAYOUT) -> tuple:
    """n labeled samples on one random map -> X (n, layout.n_inputs) float64, y (n,) int64
    (and the poses (n, 3) and the World when return_poses)."""
    rng = np.random.default_rng(seed_seq)
    world = generate_world(rng, wcfg, robot, pcfg)
    expert = Expert(world, robot, pcfg, dead_band=sc.dead_band)
    field = expert.field
    su, sp, _ = sc.shares()
    nu = int(round(n * su))
    npath = min(n - nu, int(round(n * sp)))
    nobs = n - nu - npath
    xy_u = _reachable_free(world, field, rng, nu, robot.radius)
    xy_o = _reachable_free(world, field, rng, nobs, robot.radius, robot.radius + sc.near_band)
    th = rng.uniform(-180.0, 180.0, nu + nobs)
    poses = np.concatenate([np.concatenate([xy_u, xy_o]), wrap_deg(th)[:, None]], axis=1)
    poses = np.concatenate([poses, _path_poses(world, expert, robot, rng, npath, field, sc)])
    poses = poses[rng.permutation(poses.shape[0])]
    X = observe(world, poses, layout=layout)
    # the CSV keeps 3 decimals: a phi just above -180 would print as -180.000, outside (-180, 180]
    if layout.phi:
        p = layout.phi_index
        X[:, p] = np.where(X[:, p] < -179.9995, X[:, p] + 360.0, X[:, p])
    y = expert(poses)
    return (X, y, poses, world) if return_poses else (X, y)


def collect_shard(payload: tuple) -> dict[str, np.ndarray]:
    """One map of collect() in a worker (world/backend.py): collect_map(*payload) -> {"X", "y"}."""
    X, y = collect_map(*payload)
    return {"X": X, "y": y}


def collect(n: int, seed: int = 0, per_map: int = 800, workers: int = 1, wcfg: WorldConfig = WorldConfig(),
            robot: RobotConfig = RobotConfig(), sc: SamplingConfig = SamplingConfig(),
            pcfg: PlannerConfig = PlannerConfig(), progress: bool | None = None,
            backend: Backend | None = None, layout: SensorLayout = PAPER_LAYOUT) -> tuple[np.ndarray, np.ndarray]:
    """n samples from ceil(n / per_map) maps -> X (n, layout.n_inputs) float64, y (n,) int64; identical for any backend
    and worker count (backend None: local with `workers` processes). One shard per map, merged in map order."""
    if n < 1 or per_map < 1:
        raise ValueError(f"n={n}, per_map={per_map}: both must be >= 1")
    n_maps = -(-n // per_map)
    seqs = np.random.SeedSequence(seed).spawn(n_maps)
    jobs = [(s, min(per_map, n - j * per_map), wcfg, robot, sc, pcfg, False, layout) for j, s in enumerate(seqs)]
    run = run_shards("training.collect:collect_shard", jobs, backend or Backend("local", max(1, workers)),
                     desc="collect", progress=progress, log=(lambda m: None) if progress is False else None,
                     keep_pool=False)  # its workers reaped: host_sim.bench_sim counts their CPU time
    X = np.concatenate([r["X"] for r in run.results])
    y = np.concatenate([r["y"] for r in run.results])
    return X, y


def _tool_version() -> str:
    try:
        from importlib.metadata import version

        return f"navpolicy {version('navpolicy')}, collect v{COLLECT_VERSION}"
    except Exception:
        return f"navpolicy (not installed), collect v{COLLECT_VERSION}"


def sidecar(seed: int, per_map: int, wcfg: WorldConfig, robot: RobotConfig, sc: SamplingConfig,
            pcfg: PlannerConfig, layout: SensorLayout = PAPER_LAYOUT) -> dict[str, Any]:
    return {
        "tool": "training.collect", "tool_version": _tool_version(), "seed": seed, "samples_per_map": per_map,
        "sampling": config_dict(sc), "world": config_dict(wcfg), "robot": config_dict(robot),
        "planner": config_dict(pcfg),
        "sensor": {"n_beams": layout.n_beams, "d_max": layout.d_max_px,
                   "beam_angles_deg": [float(a) for a in layout.beam_angles_deg],
                   "origin": "robot centre", "phi": "deg in (-180, 180], + = goal to the left"},
        "labels": {"0": "ahead", "1": "left", "2": "right"},
    }


def add_layout_args(ap: argparse.ArgumentParser) -> None:
    """--beams, --fov, --d-max, --no-phi, --goal-dist, --goal-dist-max: the sensor layout (world.config.SensorLayout)."""
    P = PAPER_LAYOUT
    g = ap.add_argument_group("sensor layout (default: the paper's 17 beams over 180 deg, d_max 500 px, phi)")
    g.add_argument("--beams", type=int, default=P.n_beams, help=f"number of beams N, columns d1..dN (default {P.n_beams})")
    g.add_argument("--fov", type=float, default=P.fov_deg,
                   help=f"field of view in deg, (0, 360] (default {P.fov_deg:g}); the beams spread evenly over it, "
                        "centred on the heading, d1 the rightmost")
    g.add_argument("--d-max", type=float, default=P.d_max_px, help=f"range limit in px (default {P.d_max_px:g})")
    g.add_argument("--no-phi", action="store_true", help="no goal bearing input phi")
    g.add_argument("--goal-dist", action="store_true", help="the goal distance (px, clamped) as an input, after phi")
    g.add_argument("--goal-dist-max", type=float, default=P.goal_dist_max_px,
                   help=f"the goal distance's clamp in px (default {P.goal_dist_max_px:g})")


def layout_from_args(a: argparse.Namespace, ap: argparse.ArgumentParser) -> SensorLayout:
    try:
        return SensorLayout(n_beams=a.beams, fov_deg=a.fov, d_max_px=a.d_max, phi=not a.no_phi,
                            goal_dist=a.goal_dist, goal_dist_max_px=a.goal_dist_max)
    except LayoutError as e:
        ap.error(f"--beams/--fov/--d-max/--goal-dist-max: {e}")
        raise


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.collect",
                                 description="Collect an expert-labeled dataset [d1..dN, phi, label] on random maps "
                                             "and write it as CSV plus a JSON sidecar (<out>.json). The sensor layout "
                                             "(default the paper's: 17 beams over the front 180 deg, d_max 500 px, phi) "
                                             "is a property of the dataset: training takes it from there.")
    ap.add_argument("--n", type=int, required=True, help="number of samples (rows)")
    ap.add_argument("--seed", type=int, default=0, help="root seed (default 0); same seed -> identical bytes")
    ap.add_argument("--out", type=Path, required=True, help="output CSV path, e.g. build/data/expert.csv")
    ap.add_argument("--per-map", type=int, default=800, help="samples per random map + goal (default 800)")
    ap.add_argument("--sampling", choices=SAMPLING_MODES, default="mixed",
                    help="pose sampling: 'uniform' (the paper's random re-placement only) or 'mixed' "
                         "(default: uniform + near the expert's paths + near obstacles)")
    ap.add_argument("--uniform-share", type=float, default=SamplingConfig.uniform,
                    help=f"mixed: share of uniform poses (default {SamplingConfig.uniform})")
    ap.add_argument("--path-share", type=float, default=SamplingConfig.path,
                    help=f"mixed: share of poses near the expert's paths (default {SamplingConfig.path}); the rest is near obstacles")
    ap.add_argument("--dead-band", type=float, default=SamplingConfig.dead_band,
                    help=f"the labeling expert's ahead band in deg (default {SamplingConfig.dead_band}; "
                         "world.expert's own is v_r / 2 = 5)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar (it shows only on a terminal anyway)")
    add_layout_args(ap)
    add_backend_args(ap)  # --backend, --workers, --ray-address: the output does not depend on them
    a = ap.parse_args(argv)
    backend = backend_from_args(a, ap)
    layout = layout_from_args(a, ap)
    if a.n < 1:
        ap.error(f"--n {a.n}: must be >= 1")
    if a.per_map < 1:
        ap.error(f"--per-map {a.per_map}: must be >= 1")
    try:
        if a.dead_band is not None and not 0 <= a.dead_band < 180:
            raise ValueError(f"--dead-band {a.dead_band}: must be in [0, 180)")
        sc = SamplingConfig(mode=a.sampling, uniform=a.uniform_share, path=a.path_share, dead_band=a.dead_band)
    except ValueError as e:
        ap.error(str(e))
    wcfg, robot, pcfg = WorldConfig(), RobotConfig(), PlannerConfig()
    t = time.perf_counter()
    X, y = collect(a.n, a.seed, a.per_map, a.workers, wcfg, robot, sc, pcfg,
                   progress=False if a.no_progress else None, backend=backend, layout=layout)
    dt = time.perf_counter() - t
    path = write_csv(a.out, X, y, sidecar(a.seed, a.per_map, wcfg, robot, sc, pcfg, layout), layout=layout)
    counts = np.bincount(y, minlength=3)
    print(f"collect: wrote {path} ({len(y)} rows of {layout.describe()}, ahead {counts[0]}, left {counts[1]}, right {counts[2]}) "
          f"and {path.with_suffix('.json')} in {dt:.1f} s ({len(y) / dt:.0f} samples/s)")
    return 0


if __name__ == "__main__":
    from training.determinism import pin_cpu_paths  # the CPU code paths (training/determinism.py)
    pin_cpu_paths("training.collect")
    raise SystemExit(main())
