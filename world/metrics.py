"""Episode metrics, defined once for training and evaluation alike (world/README.md, "Metrics").

    path_length(path)           px along the pose path (T+1, 3)
    smoothness(path)            deg of accumulated |heading change|
    spins(path, geo, cfg)       a window of spin_window decisions with >= spin_rotation deg of
                                rotation and < spin_progress px of geodesic progress to the goal
    shortest_length(world, robot, start)  px of the geodesic shortest way to success
    spl(success, shortest, length)        success weighted by path length
    episode_metrics(world, robot, path, status, shortest, cfg) -> the dict of one episode
    clopper_pearson(k, n, level)          exact binomial interval of a rate k / n (e.g. collisions)
    rate_bound(k, n, level)               a rate with its two-sided interval and one-sided upper bound
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from scipy.stats import beta

from world.planner import GeodesicField, PlannerConfig
from world.world import RobotConfig, World, clearance, wrap_deg


@dataclass(frozen=True)
class MetricConfig:
    spin_window: int = 72  # W decisions
    spin_rotation: float = 360.0  # deg of accumulated |heading change| within the window
    spin_progress: float = 20.0  # px: geodesic distance to the goal improved by less than this


def path_length(path: np.ndarray) -> float:
    """Sum of the Euclidean lengths of the path's steps (px); path (T+1, >=2)."""
    p = np.asarray(path, dtype=np.float64)
    return float(np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1])).sum()) if p.shape[0] > 1 else 0.0


def smoothness(path: np.ndarray) -> float:
    """Sum of the absolute heading changes along the path (deg); path (T+1, 3)."""
    p = np.asarray(path, dtype=np.float64)
    return float(np.abs(wrap_deg(np.diff(p[:, 2]))).sum()) if p.shape[0] > 1 else 0.0


def spins(path: np.ndarray, geo: np.ndarray, cfg: MetricConfig = MetricConfig()) -> bool:
    """True when, within some window of W = spin_window decisions (the whole episode if shorter),
    the accumulated |heading change| is >= spin_rotation deg while the geodesic distance to the
    goal (geo, (T+1,) px at each pose) decreases by less than spin_progress px."""
    p = np.asarray(path, dtype=np.float64)
    T = p.shape[0] - 1
    if T < 1:
        return False
    W = min(cfg.spin_window, T)
    cs = np.concatenate([[0.0], np.cumsum(np.abs(wrap_deg(np.diff(p[:, 2]))))])
    rot = cs[W:] - cs[:-W]
    g = np.nan_to_num(np.asarray(geo, dtype=np.float64), nan=1e9, posinf=1e9)
    prog = g[:-W] - g[W:]
    return bool(np.any((rot >= cfg.spin_rotation - 1e-9) & (prog < cfg.spin_progress)))


def geodesic_field(world: World, robot: RobotConfig) -> GeodesicField:
    """The planner's field with no clearance penalty (weight 0): its cost is the grid's geodesic
    distance (px) to the goal in the map inflated by radius + margin."""
    return GeodesicField.for_world(world, robot, PlannerConfig(weight=0.0))


def shortest_path(world: World, robot: RobotConfig, start_xy: np.ndarray | None = None) -> np.ndarray:
    """The geodesic shortest path (M, 2) from start to the goal: the unpenalized field's Dijkstra path
    (cell centres), string-pulled (each vertex jumps to the farthest later vertex in straight view:
    every sample of the segment, 2 px apart, in a cell with clearance > radius), with the exact start
    and goal as its ends; the straight segment when that clears the obstacles by more than the radius."""
    s = np.asarray(world.start[:2] if start_xy is None else start_xy, dtype=np.float64).reshape(2)
    g = np.asarray(world.goal, dtype=np.float64)
    L = float(np.hypot(*(g - s)))
    n = max(2, int(np.ceil(L / 2.0)) + 1)
    line = s[None, :] + np.linspace(0, 1, n)[:, None] * (g - s)[None, :]
    if np.all(clearance(world, line) > robot.radius):
        return np.stack([s, g])
    f = geodesic_field(world, robot)
    if not f.reachable(s[None, :])[0]:
        return np.zeros((0, 2))
    chain = f.trace_paths(s[None, :], max_len=100000)
    pts = np.concatenate([s[None, :], chain, g[None, :]])
    ok = f.clear > robot.radius
    c = f.cfg.cell
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        j = np.arange(i + 1, len(pts))
        seg = pts[j] - pts[i]
        ln = np.hypot(seg[:, 0], seg[:, 1])
        m = int(max(2, np.ceil(ln.max() / 2.0)))
        t = np.linspace(0, 1, m)[None, :, None]
        sp = pts[i][None, None, :] + t * seg[:, None, :]  # (J, m, 2)
        ix = np.clip((sp[..., 0] // c).astype(np.int64), 0, f.nx - 1)
        iy = np.clip((sp[..., 1] // c).astype(np.int64), 0, f.ny - 1)
        vis = ok[iy, ix].all(axis=1)
        vis[0] = True  # neighbouring vertices are always linked
        i = int(j[np.nonzero(vis)[0].max()])
        out.append(pts[i])
    return np.array(out)


def shortest_length(world: World, robot: RobotConfig, start_xy: np.ndarray | None = None) -> float:
    """Length (px) of the shortest way to success: shortest_path length minus epsilon (success is
    reached at epsilon from the goal), >= 0; inf when the start does not reach the goal."""
    p = shortest_path(world, robot, start_xy)
    if p.shape[0] == 0:
        return float("inf")
    return max(0.0, path_length(p) - robot.epsilon)


def spl(success: bool, shortest: float, length: float) -> float:
    """Success weighted by path length: S * l / max(p, l) (Anderson et al. 2018); 1 for a success along
    a shortest path."""
    if not success or not np.isfinite(shortest):
        return 0.0
    den = max(length, shortest)
    return 1.0 if den <= 0 else float(shortest / den)


def episode_metrics(world: World, robot: RobotConfig, path: np.ndarray, status: str, shortest: float,
                    cfg: MetricConfig = MetricConfig()) -> dict[str, Any]:
    """Per-episode metrics from the pose path (T+1, 3) and the final status name."""
    geo = geodesic_field(world, robot).cost_to_go(path[:, :2])
    ln = path_length(path)
    return {"status": status, "decisions": int(path.shape[0] - 1), "path_length": ln,
            "smoothness": smoothness(path), "spl": spl(status == "success", shortest, ln),
            "spinning": spins(path, geo, cfg)}


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact (Clopper-Pearson) two-sided interval of a binomial rate with k events in n trials:
    lower = the alpha/2 quantile of Beta(k, n - k + 1) (0 when k = 0), upper = the 1 - alpha/2 quantile
    of Beta(k + 1, n - k) (1 when k = n), alpha = 1 - level. Coverage >= level for every true rate."""
    k, n = int(k), int(n)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"clopper_pearson: k={k}, n={n}: need n >= 1 and 0 <= k <= n")
    if not 0 < level < 1:
        raise ValueError(f"clopper_pearson: level {level}: must be in (0, 1)")
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def rate_bound(k: int, n: int, level: float = 0.95) -> dict[str, Any]:
    """{events, trials, rate, level, ci (two-sided Clopper-Pearson), upper (one-sided: the rate is below it
    with confidence level; Clopper-Pearson at 2 * level - 1, 3 / n for k = 0 and level 0.95 roughly)}."""
    lo, hi = clopper_pearson(k, n, level)
    return {"events": int(k), "trials": int(n), "rate": int(k) / int(n), "level": level, "ci": [lo, hi],
            "upper": clopper_pearson(k, n, 2 * level - 1)[1]}
