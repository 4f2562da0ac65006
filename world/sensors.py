"""The robot's sensors: the laser ranges of a sensor layout (exact ray casting), the goal bearing phi
and, if the layout has it, the goal distance.

    observe(world, poses, layout=PAPER_LAYOUT)   # (B, layout.n_inputs): d1..dN px, [phi deg], [goal_dist px]

Beams start at the robot centre. Beam i (1-based, column d<i>) points at
theta + layout.beam_angles_deg[i-1] (world/config.py SensorLayout; the paper's 17 beams: d1
rightmost at -90 deg, d9 ahead, d17 leftmost at +90 deg; any angle in (-180, 180] works, e.g. a
270 or 360 deg laser). The goal distance is the Euclidean distance from the centre to the goal,
clamped to [0, goal_dist_max_px].
A range is the distance from the centre to the first wall, polygon edge or circle the
ray meets, clipped to d_max (d_max when nothing is hit within d_max). A robot touching
an obstacle therefore reads its radius along the normal, not 0; 0 appears only when
the centre itself lies on a surface. A beam exactly collinear with an edge does not
hit that edge (zero cross product); it hits the adjacent edges at the shared vertex.

The intersection is analytic (ray vs segment by 2D cross products, ray vs circle by
the quadratic), vectorized over robots x beams x segments in numpy.
"""
from __future__ import annotations

import numpy as np

from world.config import D_MAX, PAPER_LAYOUT, SensorLayout
from world.world import World, wrap_deg

_EPS_S = 1e-9  # tolerance on the segment parameter, so a ray through a vertex hits


def ray_cast(world: World, origins: np.ndarray, angles_deg: np.ndarray, d_max: float = D_MAX,
             chunk_elems: int = 1 << 16) -> np.ndarray:
    """Ranges (px) of rays from origins (B, 2) at absolute angles (B, K) or (K,) deg -> (B, K) float64."""
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    angles_deg = np.asarray(angles_deg, dtype=np.float64)
    if angles_deg.ndim == 1:  # the same K angles for every origin
        angles_deg = np.broadcast_to(angles_deg[None, :], (origins.shape[0], angles_deg.shape[0]))
    B, K = angles_deg.shape
    if B != origins.shape[0]:
        raise ValueError(f"angles for {B} rays, origins for {origins.shape[0]}")
    seg = world.segments
    circ = world.circles
    E, C = seg.shape[0], circ.shape[0]
    out = np.empty((B, K), dtype=np.float64)
    step = max(1, chunk_elems // max(1, K * max(E, C, 1)))
    a0, a1 = seg[:, 0:2], seg[:, 2:4]
    e = a1 - a0  # (E, 2)
    for a in range(0, B, step):
        o = origins[a:a + step]  # (b, 2)
        th = np.deg2rad(angles_deg[a:a + step])
        ux, uy = np.cos(th)[:, :, None], np.sin(th)[:, :, None]  # (b, K, 1)
        # ray o + t u meets segment a0 + s e:  t = (w x e) / (u x e),  s = (w x u) / (u x e),  w = a0 - o
        wx = a0[None, :, 0] - o[:, 0:1]  # (b, E)
        wy = a0[None, :, 1] - o[:, 1:2]
        denom = ux * e[None, None, :, 1] - uy * e[None, None, :, 0]  # (b, K, E)
        wxe = (wx * e[None, :, 1] - wy * e[None, :, 0])[:, None, :]  # (b, 1, E)
        wxu = wx[:, None, :] * uy - wy[:, None, :] * ux  # (b, K, E)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / denom  # parallel (denom = 0): inf, so t and s are +-inf or nan and never hit
            t = wxe * inv
            s = wxu * inv
            ok = (t >= 0) & (s >= -_EPS_S) & (s <= 1 + _EPS_S)
        best = np.where(ok, t, np.inf).min(axis=2)  # (b, K)
        if C:
            # |o + t u - c|^2 = r^2:  t^2 + 2 b t + q = 0,  b = u.(o - c),  q = |o - c|^2 - r^2
            dx = (o[:, 0:1] - circ[None, :, 0])[:, None, :]  # (b, 1, C)
            dy = (o[:, 1:2] - circ[None, :, 1])[:, None, :]
            bb = ux * dx + uy * dy  # (b, K, C)
            q = dx * dx + dy * dy - circ[None, None, :, 2] ** 2
            disc = bb * bb - q
            sq = np.sqrt(np.maximum(disc, 0.0))
            t1 = -bb - sq
            t2 = -bb + sq
            tc = np.where(t1 >= 0, t1, np.where(t2 >= 0, t2, np.inf))
            tc = np.where(disc >= 0, tc, np.inf)
            best = np.minimum(best, tc.min(axis=2))
        out[a:a + step] = np.minimum(best, d_max)
    return out


def beam_angles(theta_deg: np.ndarray, layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """Absolute beam angles (deg) for headings (B,) -> (B, n_beams), d1 first (rightmost)."""
    return np.asarray(theta_deg, dtype=np.float64).reshape(-1, 1) + layout.angles[None, :]


def sense_ranges(world: World, poses: np.ndarray, d_max: float | None = None,
                 layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """The ranges d1..dN (px) for poses (B, 3) -> (B, n_beams) float64 in [0, d_max] (default layout.d_max_px)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    return ray_cast(world, poses[:, :2], beam_angles(poses[:, 2], layout), layout.d_max_px if d_max is None else d_max)


def goal_angle(poses: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """phi (deg) in (-180, 180]: signed angle from the heading to the goal, + = goal to the left."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    goal = np.asarray(goal, dtype=np.float64).reshape(-1, 2)
    bearing = np.rad2deg(np.arctan2(goal[:, 1] - poses[:, 1], goal[:, 0] - poses[:, 0]))
    return wrap_deg(bearing - poses[:, 2])


def goal_distance(poses: np.ndarray, goal: np.ndarray, dist_max: float) -> np.ndarray:
    """The goal distance (px) from the robot centre, clamped to [0, dist_max] -> (B,) float64."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    goal = np.asarray(goal, dtype=np.float64).reshape(-1, 2)
    return np.minimum(np.hypot(goal[:, 0] - poses[:, 0], goal[:, 1] - poses[:, 1]), dist_max)


def observe(world: World, poses: np.ndarray, goal: np.ndarray | None = None, d_max: float | None = None,
            layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """The network input [d1..dN, phi?, goal_dist?] of the layout for poses (B, 3)
    -> (B, layout.n_inputs) float64 (raw units; the paper's layout: (B, 18) d1..d17, phi)."""
    g = world.goal if goal is None else goal
    parts = [sense_ranges(world, poses, d_max, layout)]
    if layout.phi:
        parts.append(goal_angle(poses, g)[:, None])
    if layout.goal_dist:
        parts.append(goal_distance(poses, g, layout.goal_dist_max_px)[:, None])
    return np.concatenate(parts, axis=1)
