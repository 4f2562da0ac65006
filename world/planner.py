"""The privileged planner: a geodesic cost-to-go field per map + goal, and a desired heading.

Built once per (world, goal, robot radius):
1. A grid of `cell` px cells; the exact clearance (world.world.clearance) at every cell
   centre. A cell is valid when its clearance > radius + margin (the map inflated by the
   robot radius plus a safety margin).
2. Dijkstra (scipy.sparse.csgraph, 8 neighbours) from the goal cell over the valid cells.
   An edge costs its length times the mean clearance penalty of its two cells,
   penalty = 1 + w * max(0, (radius + band - clearance) / band)^2, so paths keep away
   from obstacles where there is room and take the middle of narrow passages.
3. A look-ahead point per cell: the farthest of the points lookahead * (1, 2, 4) px along
   the predecessor chain toward the goal that is in straight view of the cell (segment
   samples in cells with clearance > radius + vis_margin), else the nearest; the cell's
   geodesic direction is the unit vector from its centre to that point. Invalid cells
   (too close to an obstacle) borrow the look-ahead point of their nearest valid cell.
4. A per-cell flag `near_goal`: head straight at the goal. Set where the goal is in
   straight view (a fan of rays from the goal), within the first look-ahead of the goal,
   or where the goal bearing is within goal_cone deg of the geodesic direction and the
   first goal_clear px toward the goal are in view. Both headings decrease the
   cost-to-go, so the switch between them cannot make the robot cycle.

`desired_heading(xy)`: straight at the goal (from the exact position) when the containing
cell has `near_goal`; else the geodesic directions of the 4 surrounding cells interpolated
bilinearly, or the containing cell's own when they disagree (a ridge of the field, where
two ways round an obstacle cost the same). It is a pure function of the position.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from world.world import RobotConfig, World, clearance_capped


@dataclass(frozen=True)
class PlannerConfig:
    cell: float = 5.0  # px per grid cell
    margin: float = 3.0  # px added to the robot radius for the valid (inflated) free space
    band: float = 30.0  # px beyond radius over which the clearance penalty acts
    weight: float = 4.0  # penalty at zero extra clearance is 1 + weight
    lookahead: float = 35.0  # px along the geodesic path: the nearest look-ahead point
    lookahead_levels: int = 3  # look-ahead points at lookahead * 1, 2, 4 px (the farthest in view wins)
    vis_margin: float = 8.0  # px beyond the radius: clearance of a straight view line
    fan_rays: int = 1024  # rays from the goal for its straight-view region
    goal_cone: float = 45.0  # deg: head straight at the goal when within this of the geodesic direction (0: off)
    goal_clear: float = 80.0  # px toward the goal that must be in view for that
    consistency: float = 0.5  # min dot product between corner vectors to interpolate


_NEIGH8 = ((0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))  # (dy, dx)


class GeodesicField:
    """Cost-to-go to one goal on one world, and the desired heading at any position."""

    def __init__(self, world: World, goal: np.ndarray, robot: RobotConfig, cfg: PlannerConfig,
                 clear: np.ndarray, valid: np.ndarray, cost: np.ndarray, lvec: np.ndarray,
                 near_goal: np.ndarray) -> None:
        self.world, self.goal, self.robot, self.cfg = world, np.asarray(goal, dtype=np.float64), robot, cfg
        self.clear = clear  # (ny, nx) clearance at cell centres, px, capped at radius + band + 1
        self.valid = valid  # (ny, nx) bool
        self.cost = cost  # (ny, nx) cost-to-go (inf when unreachable), for every cell via its nearest valid cell
        self.lvec = lvec  # (ny, nx, 2) unit desired direction (0 when unreachable)
        self.near_goal = near_goal  # (ny, nx) bool: the goal is in straight view (or within the first look-ahead)
        self.ny, self.nx = valid.shape

    @classmethod
    def build(cls, world: World, goal: np.ndarray | None = None, robot: RobotConfig = RobotConfig(),
              cfg: PlannerConfig = PlannerConfig()) -> "GeodesicField":
        goal = np.asarray(world.goal if goal is None else goal, dtype=np.float64).reshape(2)
        c = cfg.cell
        nx, ny = int(np.ceil(world.width / c)), int(np.ceil(world.height / c))
        cx = (np.arange(nx) + 0.5) * c
        cy = (np.arange(ny) + 0.5) * c
        X, Y = np.meshgrid(cx, cy)  # (ny, nx)
        centres = np.stack([X.ravel(), Y.ravel()], axis=1)
        cap = robot.radius + max(cfg.band, cfg.margin, cfg.vis_margin) + 1.0  # nothing depends on values beyond
        clear = clearance_capped(world, centres, cap).reshape(ny, nx)
        valid = clear > robot.radius + cfg.margin
        pen = 1.0 + cfg.weight * np.clip((robot.radius + cfg.band - clear) / cfg.band, 0.0, None) ** 2
        n = nx * ny
        idx = np.arange(n).reshape(ny, nx)
        # fixed-degree CSR: 8 slots per cell; a missing edge (off the grid or an invalid end)
        # points back at the cell itself with an infinite weight, which Dijkstra never relaxes
        vp = np.pad(valid, 1, constant_values=False)
        pp = np.pad(pen, 1, mode="edge")
        nbr = np.empty((ny, nx, 8), dtype=np.int32)
        wgt = np.empty((ny, nx, 8), dtype=np.float64)
        for k, (dy, dx) in enumerate(_NEIGH8):
            ok = valid & vp[1 + dy:1 + dy + ny, 1 + dx:1 + dx + nx]
            nbr[:, :, k] = np.where(ok, idx + (dy * nx + dx), idx)
            wgt[:, :, k] = np.where(ok, (np.hypot(dx, dy) * c * 0.5) * (pen + pp[1 + dy:1 + dy + ny, 1 + dx:1 + dx + nx]), np.inf)
        G = csr_matrix((wgt.ravel(), nbr.ravel(), np.arange(0, 8 * n + 1, 8)), shape=(n, n))
        # the goal's cell, or the nearest valid cell to it
        gi = int(np.clip(goal[1] // c, 0, ny - 1)), int(np.clip(goal[0] // c, 0, nx - 1))
        if not valid[gi]:
            if not valid.any():
                raise ValueError("the map has no free cell for this robot radius")
            vy, vx = np.nonzero(valid)
            k = int(np.argmin((vy - gi[0]) ** 2 + (vx - gi[1]) ** 2))
            gi = (int(vy[k]), int(vx[k]))
        g = int(idx[gi])
        dist, pred = dijkstra(G, directed=True, indices=g, return_predecessors=True)
        pred = np.where(pred < 0, np.arange(n), pred)
        # look-ahead points: along the predecessor chain (the geodesic path), take the farthest
        # of the points `lookahead * 2^i` px ahead that is in straight view of the cell
        # (every sample of the segment in cells with clearance > radius + vis_margin);
        # the nearest one otherwise. The exact goal replaces a chain point that reached it.
        vis = (clear > robot.radius + cfg.vis_margin).ravel()
        k = max(1, int(round(cfg.lookahead / c)))
        act = np.nonzero(valid.ravel() & np.isfinite(dist))[0]  # cells that need a look-ahead
        ax_, ay_ = centres[act, 0], centres[act, 1]
        la = act.copy()
        hit = la == g
        for _ in range(k):
            la = pred[la]
            hit |= la == g
        hit1 = hit.copy()
        lxa = np.where(hit, goal[0], (la % nx + 0.5) * c)
        lya = np.where(hit, goal[1], (la // nx + 0.5) * c)
        inv_c = 1.0 / c
        for level in range(1, cfg.lookahead_levels):
            for _ in range(k * (2 ** (level - 1))):
                la = pred[la]
                hit |= la == g
            px_ = np.where(hit, goal[0], (la % nx + 0.5) * c)
            py_ = np.where(hit, goal[1], (la // nx + 0.5) * c)
            m = int(np.ceil(k * (2 ** level) * 1.42 / 3))  # segment samples every <= 3 cells
            t = (np.arange(1, m + 1, dtype=np.float32) / np.float32(m + 1))[None, :]
            x0, y0 = (ax_ * inv_c).astype(np.float32), (ay_ * inv_c).astype(np.float32)
            sx = (x0[:, None] + t * ((px_ * inv_c).astype(np.float32) - x0)[:, None]).astype(np.int32)
            sy = (y0[:, None] + t * ((py_ * inv_c).astype(np.float32) - y0)[:, None]).astype(np.int32)
            seen = vis[sy * nx + sx].all(axis=1)
            lxa, lya = np.where(seen, px_, lxa), np.where(seen, py_, lya)
        lx = np.zeros(n)
        ly = np.zeros(n)
        lx[act], ly[act] = lxa, lya
        # the goal in straight view: a fan of rays from the goal, sampled every cell through
        # the cells with clearance > radius + vis_margin (samples off the map land on the
        # border cells, which are never in view); a cell sees the goal when its ray is not
        # blocked before the cell's distance
        K = cfg.fan_rays
        nr = int(np.hypot(world.width, world.height) / c) + 2
        ang = np.arange(K) * (2 * np.pi / K)
        rr = np.arange(nr, dtype=np.float32)
        fx = np.clip(np.float32(goal[0] / c) + rr[None, :] * np.cos(ang).astype(np.float32)[:, None], 0, nx - 1)
        fy = np.clip(np.float32(goal[1] / c) + rr[None, :] * np.sin(ang).astype(np.float32)[:, None], 0, ny - 1)
        blocked = ~vis[fy.astype(np.int32) * nx + fx.astype(np.int32)]  # (K, nr)
        first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), nr)  # first blocked sample per ray
        dgx, dgy = ax_ - goal[0], ay_ - goal[1]
        ai = np.rint(np.arctan2(dgy, dgx) / (2 * np.pi / K)).astype(np.int64) % K
        ri = (np.hypot(dgx, dgy) / c).astype(np.int64)
        sees = np.zeros(n, dtype=bool)
        sees[act] = (ri < first[ai]) & vis[act]
        # within the first look-ahead of the goal (the chain reached it): also straight at the goal
        sees[act[hit1]] = True
        # straight at the goal also where that is a descent direction of the field: the goal
        # bearing within goal_cone deg of the geodesic direction, and the first goal_clear px
        # toward the goal in view. Both choices decrease the cost-to-go, so switching between
        # them cannot cycle; the label then depends on phi alone in more of the map.
        if cfg.goal_cone > 0:
            gdx, gdy = lxa - ax_, lya - ay_
            gn = np.hypot(gdx, gdy)
            bdx, bdy = -dgx, -dgy
            bn = np.hypot(bdx, bdy)
            ok = (gn > 1e-9) & (bn > 1e-9)
            cosang = np.where(ok, (gdx * bdx + gdy * bdy) / np.where(ok, gn * bn, 1.0), -1.0)
            m = max(2, int(np.ceil(cfg.goal_clear / (3 * c))))
            t = (np.arange(1, m + 1, dtype=np.float32) / np.float32(m))[None, :]
            reach_px = np.minimum(cfg.goal_clear, bn)
            ux, uy = bdx / np.where(ok, bn, 1.0), bdy / np.where(ok, bn, 1.0)
            sx = ((ax_ * inv_c)[:, None] + t * ((reach_px * ux) * inv_c)[:, None]).astype(np.int32)
            sy = ((ay_ * inv_c)[:, None] + t * ((reach_px * uy) * inv_c)[:, None]).astype(np.int32)
            np.clip(sx, 0, nx - 1, out=sx)
            np.clip(sy, 0, ny - 1, out=sy)
            clear_ahead = vis[sy * nx + sx].all(axis=1)
            sees[act] |= (cosang >= np.cos(np.deg2rad(cfg.goal_cone))) & clear_ahead & vis[act]
        # invalid cells borrow their nearest valid cell's look-ahead point and cost
        if valid.all():
            near = idx.ravel()
        else:
            _, ind = ndimage.distance_transform_edt(~valid, return_indices=True)
            near = (ind[0] * nx + ind[1]).ravel()
        reach = np.isfinite(dist[near])
        vx_ = lx[near] - centres[:, 0]
        vy_ = ly[near] - centres[:, 1]
        norm = np.hypot(vx_, vy_)
        ok = reach & (norm > 1e-9)
        inv = np.where(ok, 1.0 / np.where(ok, norm, 1.0), 0.0)
        lvec = np.stack([vx_ * inv, vy_ * inv], axis=1).reshape(ny, nx, 2)
        cost = dist[near].reshape(ny, nx)
        near_goal = (sees[near] & reach).reshape(ny, nx)
        f = cls(world, goal, robot, cfg, clear, valid, cost, lvec, near_goal)
        f.pred, f.near_index, f.goal_index = pred, near, g
        # the look-ahead point itself (the goal where it is in view or nothing is reachable): subgoal()
        look = np.stack([lx[near], ly[near]], axis=1)
        look[~reach] = goal
        f.look = look.reshape(ny, nx, 2).astype(np.float32)  # grid points: exact in float32
        return f

    @classmethod
    def for_world(cls, world: World, robot: RobotConfig = RobotConfig(), cfg: PlannerConfig = PlannerConfig(),
                  goal: np.ndarray | None = None) -> "GeodesicField":
        """The field for world.goal (or goal), cached on the world."""
        g = np.asarray(world.goal if goal is None else goal, dtype=np.float64).reshape(2)
        key = ("field", tuple(g), robot.radius, cfg)
        f = world.cache.get(key)
        if f is None:
            f = cls.build(world, g, robot, cfg)
            world.cache[key] = f
        return f

    def _cell(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg.cell
        ix = np.clip((xy[:, 0] // c).astype(np.int64), 0, self.nx - 1)
        iy = np.clip((xy[:, 1] // c).astype(np.int64), 0, self.ny - 1)
        return iy, ix

    def cost_to_go(self, xy: np.ndarray) -> np.ndarray:
        """Geodesic cost (px, clearance-weighted) of the cell containing each point -> (N,)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        iy, ix = self._cell(xy)
        return self.cost[iy, ix]

    def reachable(self, xy: np.ndarray) -> np.ndarray:
        """bool (N,): the point's cell is connected to the goal for the robot radius."""
        return np.isfinite(self.cost_to_go(xy))

    def trace_paths(self, xy: np.ndarray, max_len: int = 400) -> np.ndarray:
        """Cell centres (M, 2) along the geodesic paths from each point (N, 2) to the goal
        (following the Dijkstra predecessors, at most max_len cells each; unreachable points
        contribute nothing)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        iy, ix = self._cell(xy)
        cur = self.near_index[iy * self.nx + ix]
        cur = cur[np.isfinite(self.cost.ravel()[cur])]
        out = []
        for _ in range(max_len):
            if cur.size == 0:
                break
            out.append(cur)
            cur = cur[cur != self.goal_index]
            cur = self.pred[cur]
        if not out:
            return np.zeros((0, 2))
        cells = np.concatenate(out)
        c = self.cfg.cell
        return np.stack([(cells % self.nx + 0.5) * c, (cells // self.nx + 0.5) * c], axis=1)

    def subgoal(self, xy: np.ndarray) -> np.ndarray:
        """The route's look-ahead point (N, 2) for each point (N, 2): the goal where the containing cell
        sees it (near_goal) or cannot reach it, else the cell's look-ahead point on the geodesic path
        (the farthest of lookahead * 1, 2, 4 px along it in straight view). A global planner's carrot:
        the heading toward it is the cell's own desired direction, without desired_heading's smoothing."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        iy, ix = self._cell(xy)
        out = self.look[iy, ix].astype(np.float64)
        ng = self.near_goal[iy, ix]
        out[ng] = self.goal
        return out

    def desired_heading(self, xy: np.ndarray) -> np.ndarray:
        """Desired heading (deg, (-180, 180]) at each point (N, 2) -> (N,); nan when unreachable."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = self.cfg.cell
        gx = xy[:, 0] / c - 0.5
        gy = xy[:, 1] / c - 0.5
        x0 = np.floor(gx).astype(np.int64)
        y0 = np.floor(gy).astype(np.int64)
        fx = (gx - x0)[:, None]
        fy = (gy - y0)[:, None]
        xa, xb = np.clip(x0, 0, self.nx - 1), np.clip(x0 + 1, 0, self.nx - 1)
        ya, yb = np.clip(y0, 0, self.ny - 1), np.clip(y0 + 1, 0, self.ny - 1)
        v00, v01 = self.lvec[ya, xa], self.lvec[ya, xb]
        v10, v11 = self.lvec[yb, xa], self.lvec[yb, xb]
        v = (1 - fy) * ((1 - fx) * v00 + fx * v01) + fy * ((1 - fx) * v10 + fx * v11)
        iy, ix = self._cell(xy)
        vn = self.lvec[iy, ix]  # the containing cell's own vector
        corners = np.stack([v00, v01, v10, v11], axis=1)  # (N, 4, 2)
        dots = np.einsum("nkd,nd->nk", corners, vn)
        agree = dots.min(axis=1) >= self.cfg.consistency
        v = np.where(agree[:, None], v, vn)
        ng = self.near_goal[iy, ix]
        to_goal = self.goal[None, :] - xy
        v = np.where(ng[:, None], to_goal, v)
        norm = np.hypot(v[:, 0], v[:, 1])
        h = np.rad2deg(np.arctan2(v[:, 1], v[:, 0]))
        h = np.where(h <= -180.0, h + 360.0, h)
        return np.where(norm > 1e-9, h, np.nan)
