"""Map families: seeded generators of maps drawn unlike the suite's tiers (generalization tests).

    world, info = make_family_world("pillars", rng)            # one solvable map; info: its drawn parameters
    world, info = make_kind_world("maze", rng)                 # any kind: random, a tier, a trap kind, a family
    suite = make_family_suite(["maze", "office"], 100, seed=0)  # [(family, World, info)]

Every map is solvable for the robot radius (the start reaches the goal in the planner's inflated
grid, as for world.generate). Each family draws its own parameters per map from the ranges of its
config dataclass (randomized parameters); `info` records the values drawn. Start headings are
uniform in (-180, 180]. Sizes in px (1 px = 1 cm); the robot radius is 12 px (diameter 24).

    pillars    a field of round pillars between a start on one side and the goal on the other;
               layout regular (a grid), jittered (a grid, each pillar moved by up to 30 % of the gap)
               or random (dart throwing with a minimum gap); gap between pillar surfaces 1.5..4 robot
               diameters, pillar radius 5..14 px
    maze       a grid maze (cells 90..140 px, walls 6..14 px) cut by a randomized depth-first search
               (a perfect maze: corridors with dead ends), then 0..15 % of the remaining walls removed
               (loops); start and goal in cells >= 400 px apart
    office     a corridor (70..110 px) across the map with rooms (150..260 px wide) on both sides, one
               doorway (50..74 px) per room into the corridor, doors between neighbouring rooms with
               probability 0..0.4, 0..2 desks (30..60 px) per room; start and goal in rooms on opposite
               halves of the map
    zigzag     narrow passages: 3..6 walls across the map, each with one gap of 2 radius + 12..36 px;
               the gaps alternate near the two ends (serpentine) or lie at random (offset), or one
               thick barrier (100..300 px) with a straight channel of that width (channel)
    warehouse  rows of shelves (30..50 px deep, 250..600 px long) with aisles of 2 radius + 30..80 px,
               1..2 cross aisles per row, pallets (20..40 px) in the aisles with probability 0..0.3 per
               aisle; horizontal or vertical rows; start and goal in different aisles

Training-only kinds (in training map mixes, not families: no suite, no leave-one-out fold):

    dense      the whole map packed with small obstacles (60 % circles, 20 % rectangles, 20 % convex
               polygons, 14..40 px) by dart throwing until saturated, every gap between bounding
               circles >= one drawn width of 1.45..2.1 robot diameters, so that the open gaps are mostly that
               narrow; start and goal anywhere (>= 500 px apart), cleared of obstacles around them
    fence      2..4 fences of round posts (radius 4..12 px) across the start -> goal axis, each tilted by
               -20..20 deg, its posts every (2 r + slit) / cos(tilt) across the map with a slit of 0.3..0.9
               robot diameters (so 0.3..1.15 along the most tilted fences: mostly closed gaps that the beams
               see through), and 1..2 openings of 1.6..3 diameters; posts that would fall into the free
               bands (120 px) at the two ends are left out, which opens some tilted fences at an end;
               start and goal in those bands

Suites: make_family_suite draws family f's maps from SeedSequence([FAMILY_SUITE_TAG, seed,
FAMILIES.index(f)]).spawn(n); training maps (training.dagger.mixed_worlds) come from other
SeedSequence entropy, so an evaluation map never appears in training.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from world.generate import generate_world
from world.planner import GeodesicField, PlannerConfig
from world.suite import TIERS, TRAP_KINDS, make_tier_world
from world.world import RobotConfig, World, WorldGenerationError, _random_obstacle, clearance, wrap_deg

FAMILIES: tuple[str, ...] = ("pillars", "maze", "office", "zigzag", "warehouse")
TRAINING_KINDS: tuple[str, ...] = ("dense", "fence")  # map kinds for training mixes only (no evaluation suite)
KINDS: tuple[str, ...] = ("random",) + TIERS + TRAP_KINDS + FAMILIES + TRAINING_KINDS
FAMILY_SUITE_TAG = 0xFA317


class FamilyError(ValueError):
    """An unknown family or a bad parameter; the message names it."""


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """An axis-aligned rectangle as a CCW polygon (4, 2)."""
    xa, xb = min(x0, x1), max(x0, x1)
    ya, yb = min(y0, y1), max(y0, y1)
    return np.array([[xa, ya], [xb, ya], [xb, yb], [xa, yb]], dtype=np.float64)


def _solvable(w: World, robot: RobotConfig, pcfg: PlannerConfig, need: float) -> bool:
    """Start and goal free by `need` px and connected for the robot; caches the goal's field."""
    if np.any(clearance(w, np.stack([w.start[:2], w.goal])) <= need):
        return False
    f = GeodesicField.build(w, w.goal, robot, pcfg)
    if not f.reachable(w.start[None, :2])[0]:
        return False
    w.cache[("field", tuple(w.goal), robot.radius, pcfg)] = f
    return True


def _heading(rng: np.random.Generator) -> float:
    return float(wrap_deg(rng.uniform(-180.0, 180.0)))


# --------------------------------------------------------------------------- pillars

@dataclass(frozen=True)
class PillarsConfig:
    width: float = 1000.0
    height: float = 800.0
    layouts: tuple[str, ...] = ("regular", "jittered", "random")
    gap_diameters: tuple[float, float] = (1.5, 4.0)  # gap between pillar surfaces, in robot diameters
    pillar_radius: tuple[float, float] = (5.0, 14.0)
    margin: tuple[float, float] = (110.0, 180.0)  # free band at the start and goal sides (px)


def _pillars(rng: np.random.Generator, robot: RobotConfig, cfg: PillarsConfig) -> tuple[World, dict[str, Any]]:
    W, H = cfg.width, cfg.height
    layout = cfg.layouts[int(rng.integers(len(cfg.layouts)))]
    gap = _u(rng, cfg.gap_diameters) * 2 * robot.radius
    pr = _u(rng, cfg.pillar_radius)
    m = _u(rng, cfg.margin)
    vertical = bool(rng.uniform() < 0.3)  # start at the bottom, goal at the top (else left -> right)
    L, S = (H, W) if vertical else (W, H)  # along the start -> goal axis, across it
    pitch = 2 * pr + gap
    pts: list[tuple[float, float]] = []
    if layout in ("regular", "jittered"):
        stagger = bool(rng.uniform() < 0.5)
        a, b_off = m + pr + _u(rng, (0.0, pitch / 2)), _u(rng, (0.0, pitch))
        i = 0
        while a < L - m - pr:
            b = ((b_off + (pitch / 2 if (stagger and i % 2) else 0.0)) % pitch) + pr
            while b < S - pr:
                pts.append((a, b))
                b += pitch
            a += pitch * (0.866 if stagger else 1.0)
            i += 1
        P = np.array(pts, dtype=np.float64).reshape(-1, 2)
        if layout == "jittered" and len(P):
            P = P + rng.uniform(-0.3, 0.3, P.shape) * gap
    else:
        area = (L - 2 * m) * S
        target = int(area / (pitch * pitch))
        P = np.zeros((0, 2))
        for _ in range(30 * max(target, 1)):
            if len(P) >= target:
                break
            q = np.array([_u(rng, (m + pr, L - m - pr)), _u(rng, (pr, S - pr))])
            need = 2 * pr + gap * rng.uniform(0.6, 1.0)
            if len(P) == 0 or np.min(np.hypot(*(P - q).T)) >= need:
                P = np.vstack([P, q])
    s_ab = np.array([_u(rng, (40.0, m - 30.0)), _u(rng, (60.0, S - 60.0))])
    g_ab = np.array([_u(rng, (L - m + 30.0, L - 40.0)), _u(rng, (60.0, S - 60.0))])
    if rng.uniform() < 0.5:  # goal on the left / bottom instead
        s_ab[0], g_ab[0] = L - s_ab[0], L - g_ab[0]
        P = P.copy()
        P[:, 0] = L - P[:, 0]
    sw = (lambda v: v[::-1]) if vertical else (lambda v: v)
    C = np.array([[*sw(p), pr] for p in P], dtype=np.float64).reshape(-1, 3)
    s, g = sw(s_ab), sw(g_ab)
    w = World(W, H, C, [], ["circle"] * len(C), np.array([s[0], s[1], _heading(rng)]), g)
    return w, {"layout": layout, "gap_px": round(gap, 1), "pillar_radius": round(pr, 1), "vertical": vertical,
               "n_pillars": int(len(C))}


# --------------------------------------------------------------------------- maze

@dataclass(frozen=True)
class MazeConfig:
    width: float = 1000.0
    height: float = 800.0
    cell: tuple[float, float] = (90.0, 140.0)
    wall: tuple[float, float] = (6.0, 14.0)
    loops: tuple[float, float] = (0.0, 0.15)  # share of the perfect maze's walls removed afterwards
    min_start_goal_dist: float = 400.0


def _maze_walls(nx: int, ny: int, rng: np.random.Generator, loops: float) -> tuple[np.ndarray, np.ndarray]:
    """Randomized depth-first search over an nx x ny grid -> (vert (nx-1, ny), horz (nx, ny-1)) bool:
    vert[i, j] the wall between cells (i, j) and (i+1, j); horz[i, j] between (i, j) and (i, j+1)."""
    vert = np.ones((nx - 1, ny), dtype=bool)
    horz = np.ones((nx, ny - 1), dtype=bool)
    seen = np.zeros((nx, ny), dtype=bool)
    stack = [(int(rng.integers(nx)), int(rng.integers(ny)))]
    seen[stack[0]] = True
    while stack:
        i, j = stack[-1]
        nb = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
              if 0 <= i + di < nx and 0 <= j + dj < ny and not seen[i + di, j + dj]]
        if not nb:
            stack.pop()
            continue
        a, b = nb[int(rng.integers(len(nb)))]
        if a != i:
            vert[min(a, i), j] = False
        else:
            horz[i, min(b, j)] = False
        seen[a, b] = True
        stack.append((a, b))
    for arr in (vert, horz):
        idx = np.flatnonzero(arr)
        k = int(round(loops * len(idx)))
        if k:
            arr.flat[rng.choice(idx, size=k, replace=False)] = False
    return vert, horz


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True in a 1-D bool array -> [(first, last)]."""
    out, start = [], None
    for k, v in enumerate(list(mask) + [False]):
        if v and start is None:
            start = k
        elif not v and start is not None:
            out.append((start, k - 1))
            start = None
    return out


def _maze(rng: np.random.Generator, robot: RobotConfig, cfg: MazeConfig) -> tuple[World, dict[str, Any]]:
    c, t, loops = _u(rng, cfg.cell), _u(rng, cfg.wall), _u(rng, cfg.loops)
    nx, ny = int(cfg.width // c), int(cfg.height // c)
    W, H = nx * c, ny * c
    vert, horz = _maze_walls(nx, ny, rng, loops)
    polys = []
    for i in range(nx - 1):  # vertical walls at x = (i+1) c, merged along y
        for a, b in _runs(vert[i]):
            polys.append(_rect((i + 1) * c - t / 2, a * c - t / 2, (i + 1) * c + t / 2, (b + 1) * c + t / 2))
    for j in range(ny - 1):  # horizontal walls at y = (j+1) c, merged along x
        for a, b in _runs(horz[:, j]):
            polys.append(_rect(a * c - t / 2, (j + 1) * c - t / 2, (b + 1) * c + t / 2, (j + 1) * c + t / 2))
    centres = np.array([[(i + 0.5) * c, (j + 0.5) * c] for i in range(nx) for j in range(ny)])
    for _ in range(50):
        si, gi = rng.choice(len(centres), size=2, replace=False)
        if np.hypot(*(centres[si] - centres[gi])) >= cfg.min_start_goal_dist:
            break
    jit = (c - t) / 2 - robot.radius - 12.0
    s = centres[si] + rng.uniform(-jit, jit, 2)
    g = centres[gi] + rng.uniform(-jit, jit, 2)
    w = World(W, H, np.zeros((0, 3)), polys, ["rect"] * len(polys), np.array([s[0], s[1], _heading(rng)]), g)
    return w, {"cell_px": round(c, 1), "wall_px": round(t, 1), "loops": round(loops, 3), "grid": [nx, ny]}


# --------------------------------------------------------------------------- office

@dataclass(frozen=True)
class OfficeConfig:
    width: float = 1000.0
    height: float = 800.0
    corridor: tuple[float, float] = (70.0, 110.0)
    room_width: tuple[float, float] = (150.0, 260.0)
    wall: tuple[float, float] = (8.0, 14.0)
    door: tuple[float, float] = (50.0, 74.0)
    side_door_p: tuple[float, float] = (0.0, 0.4)
    desks: tuple[int, int] = (0, 2)
    desk_size: tuple[float, float] = (30.0, 60.0)


def _office(rng: np.random.Generator, robot: RobotConfig, cfg: OfficeConfig) -> tuple[World, dict[str, Any]]:
    W, H = cfg.width, cfg.height
    cw, t = _u(rng, cfg.corridor), _u(rng, cfg.wall)
    pside = _u(rng, cfg.side_door_p)
    yc = H / 2 + _u(rng, (-0.1, 0.1)) * H
    y_lo, y_hi = yc - cw / 2, yc + cw / 2  # the corridor's walls
    polys: list[np.ndarray] = []
    rooms: list[tuple[float, float, float, float]] = []  # x0, x1, y0, y1 (inside)
    for side in (0, 1):  # 0: below the corridor, 1: above
        xs = [0.0]
        while xs[-1] < W:
            xs.append(xs[-1] + _u(rng, cfg.room_width))
        xs[-1] = W
        if xs[-1] - xs[-2] < cfg.room_width[0] and len(xs) > 2:  # no room narrower than the range: merge it
            del xs[-2]
        wall_y = y_lo if side == 0 else y_hi
        far_y = 0.0 if side == 0 else H
        # the corridor wall with one doorway per room
        cuts = []
        for x0, x1 in zip(xs[:-1], xs[1:]):
            d = _u(rng, cfg.door)
            dx = _u(rng, (x0 + t + 6.0, x1 - t - 6.0 - d))
            cuts.append((dx, dx + d))
            rooms.append((x0, x1, min(wall_y, far_y), max(wall_y, far_y)))
        edges = [0.0] + [v for cut in cuts for v in cut] + [W]
        for a, b in zip(edges[0::2], edges[1::2]):
            if b - a > 1.0:
                polys.append(_rect(a, wall_y - t / 2, b, wall_y + t / 2))
        # partitions between neighbouring rooms, some with a door
        y0, y1 = sorted((wall_y, far_y))
        for x in xs[1:-1]:
            if rng.uniform() < pside:
                d = _u(rng, cfg.door)
                dy = _u(rng, (y0 + t + 6.0, max(y0 + t + 6.0, y1 - t - 6.0 - d)))
                polys.append(_rect(x - t / 2, y0, x + t / 2, dy))
                if y1 - (dy + d) > 1.0:
                    polys.append(_rect(x - t / 2, dy + d, x + t / 2, y1))
            else:
                polys.append(_rect(x - t / 2, y0, x + t / 2, y1))
    # desks: away from the walls by a robot diameter
    for (x0, x1, y0, y1) in rooms:
        for _ in range(int(rng.integers(cfg.desks[0], cfg.desks[1] + 1))):
            a, b = _u(rng, cfg.desk_size), _u(rng, cfg.desk_size)
            lo_x, hi_x = x0 + t + 2 * robot.radius + 10, x1 - t - 2 * robot.radius - 10 - a
            lo_y, hi_y = y0 + t + 2 * robot.radius + 10, y1 - t - 2 * robot.radius - 10 - b
            if hi_x > lo_x and hi_y > lo_y:
                x, y = _u(rng, (lo_x, hi_x)), _u(rng, (lo_y, hi_y))
                polys.append(_rect(x, y, x + a, y + b))
    # start and goal: rooms on opposite halves (left / right)
    left = [r for r in rooms if (r[0] + r[1]) / 2 < W / 2]
    right = [r for r in rooms if (r[0] + r[1]) / 2 >= W / 2]
    rs, rg = left[int(rng.integers(len(left)))], right[int(rng.integers(len(right)))]
    if rng.uniform() < 0.5:
        rs, rg = rg, rs

    def inside(r):
        x0, x1, y0, y1 = r
        pad = t + robot.radius + 14.0
        return np.array([_u(rng, (x0 + pad, x1 - pad)), _u(rng, (y0 + pad, y1 - pad))])

    s, g = inside(rs), inside(rg)
    w = World(W, H, np.zeros((0, 3)), polys, ["rect"] * len(polys), np.array([s[0], s[1], _heading(rng)]), g)
    return w, {"corridor_px": round(cw, 1), "wall_px": round(t, 1), "rooms": len(rooms), "side_door_p": round(pside, 2)}


# --------------------------------------------------------------------------- zigzag

@dataclass(frozen=True)
class ZigzagConfig:
    width: float = 1000.0
    height: float = 800.0
    variants: tuple[str, ...] = ("serpentine", "offset", "channel")
    n_walls: tuple[int, int] = (3, 6)
    gap_extra: tuple[float, float] = (12.0, 36.0)  # gap = 2 radius + this
    wall: tuple[float, float] = (10.0, 24.0)
    channel_length: tuple[float, float] = (100.0, 300.0)


def _zigzag(rng: np.random.Generator, robot: RobotConfig, cfg: ZigzagConfig) -> tuple[World, dict[str, Any]]:
    W, H = cfg.width, cfg.height
    variant = cfg.variants[int(rng.integers(len(cfg.variants)))]
    vertical = bool(rng.uniform() < 0.3)
    L, S = (H, W) if vertical else (W, H)
    t = _u(rng, cfg.wall)
    rects: list[tuple[float, float, float, float]] = []  # (a0, b0, a1, b1) in the along/across frame
    info: dict[str, Any] = {"variant": variant, "vertical": vertical}
    if variant == "channel":
        gap = 2 * robot.radius + _u(rng, cfg.gap_extra)
        ln = _u(rng, cfg.channel_length)
        a0 = _u(rng, (0.25 * L, max(0.25 * L, 0.75 * L - ln)))
        b = _u(rng, (gap, S - 2 * gap))
        rects += [(a0, 0.0, a0 + ln, b), (a0, b + gap, a0 + ln, S)]
        info.update(gap_px=round(gap, 1), channel_px=round(ln, 1))
        a_first, a_last = a0, a0 + ln
    else:
        n = int(rng.integers(cfg.n_walls[0], cfg.n_walls[1] + 1))
        a_first, a_last = 0.2 * L, 0.8 * L
        pos = np.linspace(a_first, a_last, n)
        gaps = []
        flip = bool(rng.uniform() < 0.5)
        for k, a in enumerate(pos):
            gap = 2 * robot.radius + _u(rng, cfg.gap_extra)
            gaps.append(round(gap, 1))
            if variant == "serpentine":
                near_hi = (k % 2 == 0) != flip
                edge = _u(rng, (10.0, 60.0))
                b = S - edge - gap if near_hi else edge
            else:
                b = _u(rng, (20.0, S - 20.0 - gap))
            rects += [(a - t / 2, 0.0, a + t / 2, b), (a - t / 2, b + gap, a + t / 2, S)]
        info.update(n_walls=n, gaps_px=gaps)
    info["wall_px"] = round(t, 1)
    s_ab = np.array([_u(rng, (40.0, max(50.0, a_first - 50.0))), _u(rng, (60.0, S - 60.0))])
    g_ab = np.array([_u(rng, (min(L - 50.0, a_last + 50.0), L - 40.0)), _u(rng, (60.0, S - 60.0))])
    mirror = bool(rng.uniform() < 0.5)

    def to_xy(a: float, b: float) -> tuple[float, float]:
        a = L - a if mirror else a
        return (b, a) if vertical else (a, b)

    polys = []
    for a0, b0, a1, b1 in rects:
        if a1 - a0 > 0.5 and b1 - b0 > 0.5:
            p0, p1 = to_xy(a0, b0), to_xy(a1, b1)
            polys.append(_rect(p0[0], p0[1], p1[0], p1[1]))
    s, g = np.array(to_xy(*s_ab)), np.array(to_xy(*g_ab))
    w = World(W, H, np.zeros((0, 3)), polys, ["rect"] * len(polys), np.array([s[0], s[1], _heading(rng)]), g)
    return w, info


# --------------------------------------------------------------------------- warehouse

@dataclass(frozen=True)
class WarehouseConfig:
    width: float = 1000.0
    height: float = 800.0
    shelf_depth: tuple[float, float] = (30.0, 50.0)
    shelf_length: tuple[float, float] = (250.0, 600.0)
    aisle_extra: tuple[float, float] = (30.0, 80.0)  # aisle = 2 radius + this
    cross_aisles: tuple[int, int] = (1, 2)
    pallet_p: tuple[float, float] = (0.0, 0.3)
    pallet_size: tuple[float, float] = (20.0, 40.0)


def _warehouse(rng: np.random.Generator, robot: RobotConfig, cfg: WarehouseConfig) -> tuple[World, dict[str, Any]]:
    W, H = cfg.width, cfg.height
    vertical = bool(rng.uniform() < 0.4)  # shelves run along y (else along x)
    L, S = (H, W) if vertical else (W, H)  # along the shelves, across them
    dpt, aisle = _u(rng, cfg.shelf_depth), 2 * robot.radius + _u(rng, cfg.aisle_extra)
    pp = _u(rng, cfg.pallet_p)
    rects: list[tuple[float, float, float, float]] = []
    aisles: list[float] = []  # across-coordinate of each aisle's centre
    b = aisle
    while b + dpt + aisle <= S:
        aisles.append(b - aisle / 2)
        # one row of shelves from a0 to a1 along, with cross aisles cut into it
        a0, a1 = _u(rng, (40.0, 120.0)), L - _u(rng, (40.0, 120.0))
        ncut = int(rng.integers(cfg.cross_aisles[0], cfg.cross_aisles[1] + 1))
        cuts = sorted(_u(rng, (a0 + 60.0, a1 - 60.0 - aisle)) for _ in range(ncut))
        edges, last = [], a0
        for c in cuts:
            if c > last + 20.0:
                edges.append((last, c))
                last = c + aisle
        edges.append((last, a1))
        for e0, e1 in edges:
            if e1 - e0 > 20.0:
                rects.append((e0, b, e1, b + dpt))
        b += dpt + aisle
    aisles.append(b - aisle / 2)
    # pallets: in an aisle, leaving it passable on one side or blocking it (the map stays solvable or is redrawn)
    for ac in aisles:
        if rng.uniform() < pp:
            sz = _u(rng, cfg.pallet_size)
            a = _u(rng, (100.0, L - 100.0))
            rects.append((a, ac - sz / 2, a + sz, ac + sz / 2))
    ia, ib = rng.choice(len(aisles), size=2, replace=False) if len(aisles) > 1 else (0, 0)
    s_ab = np.array([_u(rng, (60.0, L - 60.0)), aisles[ia]])
    g_ab = np.array([_u(rng, (60.0, L - 60.0)), aisles[ib]])

    def to_xy(a: float, bb: float) -> tuple[float, float]:
        return (bb, a) if vertical else (a, bb)

    polys = []
    for a0, b0, a1, b1 in rects:
        p0, p1 = to_xy(a0, b0), to_xy(a1, b1)
        polys.append(_rect(p0[0], p0[1], p1[0], p1[1]))
    s, g = np.array(to_xy(*s_ab)), np.array(to_xy(*g_ab))
    w = World(W, H, np.zeros((0, 3)), polys, ["rect"] * len(polys), np.array([s[0], s[1], _heading(rng)]), g)
    return w, {"vertical": vertical, "aisle_px": round(aisle, 1), "shelf_depth_px": round(dpt, 1),
               "aisles": len(aisles), "pallet_p": round(pp, 2)}


# --------------------------------------------------------------------------- dense (training only)

@dataclass(frozen=True)
class DenseConfig:
    width: float = 1000.0
    height: float = 800.0
    gap_diameters: tuple[float, float] = (1.45, 2.1)  # least gap between bounding circles, robot diameters
    size: tuple[float, float] = (14.0, 40.0)  # obstacle extent (diameter / long side)
    shapes: tuple[str, ...] = ("circle", "rect", "convex")
    shape_weights: tuple[float, ...] = (0.6, 0.2, 0.2)
    darts: int = 6000  # placement attempts (saturates the packing at these sizes)
    min_start_goal: float = 500.0
    clear: float = 40.0  # obstacle-free radius around start and goal (px, beyond the gap)


def _dense(rng: np.random.Generator, robot: RobotConfig, cfg: DenseConfig) -> tuple[World, dict[str, Any]]:
    W, H = cfg.width, cfg.height
    gap = _u(rng, cfg.gap_diameters) * 2 * robot.radius
    edge = robot.radius + 10.0
    while True:
        s = rng.uniform([edge, edge], [W - edge, H - edge])
        g = rng.uniform([edge, edge], [W - edge, H - edge])
        if np.hypot(*(s - g)) >= cfg.min_start_goal:
            break
    cx = rng.uniform(0.0, W, cfg.darts)
    cy = rng.uniform(0.0, H, cfg.darts)
    size = rng.uniform(cfg.size[0], cfg.size[1], cfg.darts)
    pw = np.asarray(cfg.shape_weights, dtype=np.float64)
    kind = rng.choice(len(cfg.shapes), size=cfg.darts, p=pw / pw.sum())
    keep_c: list[list[float]] = []
    keep_p: list[np.ndarray] = []
    pshape: list[str] = []
    placed = np.zeros((0, 3))  # bounding circles (x, y, r)
    ends = np.stack([s, g])
    for i in range(cfg.darts):
        q = np.array([cx[i], cy[i]])
        shape = cfg.shapes[int(kind[i])]
        if shape == "circle":
            poly, r = None, 0.5 * size[i]
        else:
            poly = _random_obstacle(rng, shape, float(size[i]), q)
            r = float(np.max(np.hypot(*(poly - q).T)))
        if np.min(np.hypot(*(ends - q).T)) < r + cfg.clear + robot.radius:
            continue
        if len(placed) and np.min(np.hypot(*(placed[:, :2] - q).T) - placed[:, 2]) < r + gap:
            continue
        placed = np.vstack([placed, [q[0], q[1], r]])
        if poly is None:
            keep_c.append([q[0], q[1], r])
        else:
            keep_p.append(poly)
            pshape.append(shape)
    C = np.array(keep_c, dtype=np.float64).reshape(-1, 3)
    w = World(W, H, C, keep_p, ["circle"] * len(C) + pshape, np.array([s[0], s[1], _heading(rng)]), g)
    return w, {"gap_px": round(gap, 1), "n_obstacles": int(len(placed))}


# --------------------------------------------------------------------------- fence (training only)

@dataclass(frozen=True)
class FenceConfig:
    """Fences of posts whose slits the beams see through but the robot cannot pass, with a few openings."""
    width: float = 1000.0
    height: float = 800.0
    fences: tuple[int, int] = (2, 4)  # fences across the start -> goal axis
    post_radius: tuple[float, float] = (4.0, 12.0)
    slit_diameters: tuple[float, float] = (0.3, 0.9)  # post spacing - 2 r across the map, robot diameters
    openings: tuple[int, int] = (1, 2)  # passable openings per fence
    opening_diameters: tuple[float, float] = (1.6, 3.0)
    tilt_deg: float = 20.0
    margin: float = 120.0  # free band at the start and goal sides (px)


def _fence(rng: np.random.Generator, robot: RobotConfig, cfg: FenceConfig) -> tuple[World, dict[str, Any]]:
    W, H = cfg.width, cfg.height
    vertical = bool(rng.uniform() < 0.3)
    L, S = (H, W) if vertical else (W, H)
    n = int(rng.integers(cfg.fences[0], cfg.fences[1] + 1))
    xs = np.sort(rng.uniform(cfg.margin + 40.0, L - cfg.margin - 40.0, n))
    pts: list[tuple[float, float, float]] = []
    slits = []
    for a0 in xs:
        pr = _u(rng, cfg.post_radius)
        slit = _u(rng, cfg.slit_diameters) * 2 * robot.radius
        slits.append(slit)
        tilt = np.deg2rad(_u(rng, (-cfg.tilt_deg, cfg.tilt_deg)))
        k = int(rng.integers(cfg.openings[0], cfg.openings[1] + 1))
        opens = [(c, _u(rng, cfg.opening_diameters) * 2 * robot.radius)
                 for c in rng.uniform(0.1 * S, 0.9 * S, k)]
        b = -S * 0.2  # posts along the tilted line across the whole map (those outside it dropped)
        while b < 1.2 * S:
            if all(abs(b - c) > 0.5 * wdt + pr for c, wdt in opens):
                a = a0 + (b - S / 2) * np.tan(tilt)
                if 0.0 <= b <= S and cfg.margin <= a <= L - cfg.margin:
                    pts.append((a, b, pr))
            b += (2 * pr + slit) / np.cos(tilt)
    s_ab = np.array([_u(rng, (40.0, cfg.margin - 30.0)), _u(rng, (60.0, S - 60.0))])
    g_ab = np.array([_u(rng, (L - cfg.margin + 30.0, L - 40.0)), _u(rng, (60.0, S - 60.0))])
    if rng.uniform() < 0.5:
        s_ab, g_ab = g_ab, s_ab
    sw = (lambda v: v[::-1]) if vertical else (lambda v: v)
    C = np.array([[*sw(np.array(p[:2])), p[2]] for p in pts], dtype=np.float64).reshape(-1, 3)
    s, g = sw(s_ab), sw(g_ab)
    w = World(W, H, C, [], ["circle"] * len(C), np.array([s[0], s[1], _heading(rng)]), g)
    return w, {"fences": n, "slit_px": [round(float(x), 1) for x in slits], "n_posts": int(len(C)),
               "vertical": vertical}


_TRAINING_GENERATORS: dict[str, tuple[Callable, Any]] = {"dense": (_dense, DenseConfig()),
                                                         "fence": (_fence, FenceConfig())}


def make_training_world(kind: str, rng: np.random.Generator, robot: RobotConfig = RobotConfig(),
                        planner_cfg: PlannerConfig = PlannerConfig(), cfg: Any = None,
                        max_tries: int = 100) -> tuple[World, dict[str, Any]]:
    """One solvable map of a training-only kind (TRAINING_KINDS) -> (world, info: drawn parameters + "kind")."""
    if kind not in TRAINING_KINDS:
        raise FamilyError(f"unknown training kind {kind!r}; supported: {', '.join(TRAINING_KINDS)}")
    gen, default = _TRAINING_GENERATORS[kind]
    return _draw_solvable(gen, cfg or default, {"kind": kind}, rng, robot, planner_cfg, max_tries)


def _draw_solvable(gen: Callable, cfg: Any, tag: dict[str, str], rng: np.random.Generator, robot: RobotConfig,
                   planner_cfg: PlannerConfig, max_tries: int) -> tuple[World, dict[str, Any]]:
    """gen(rng, robot, cfg) until a draw is solvable (start and goal free by radius + 6 px, connected)
    -> (world, info + tag); WorldGenerationError after max_tries."""
    need = robot.radius + 6.0
    for _ in range(max_tries):
        w, info = gen(rng, robot, cfg)
        if _solvable(w, robot, planner_cfg, need):
            return w, dict(info, **tag)
    raise WorldGenerationError(f"no solvable {next(iter(tag.values()))} map in {max_tries} draws with {cfg}")


# --------------------------------------------------------------------------- registry

_GENERATORS: dict[str, tuple[Callable, Any]] = {
    "pillars": (_pillars, PillarsConfig()),
    "maze": (_maze, MazeConfig()),
    "office": (_office, OfficeConfig()),
    "zigzag": (_zigzag, ZigzagConfig()),
    "warehouse": (_warehouse, WarehouseConfig()),
}


def family_config(family: str) -> Any:
    """The default parameter ranges of a family (a frozen dataclass)."""
    check_family(family)
    return _GENERATORS[family][1]


def check_family(family: str) -> str:
    if family not in FAMILIES:
        raise FamilyError(f"unknown map family {family!r}; supported: {', '.join(FAMILIES)}")
    return family


def parse_families(spec: str) -> list[str]:
    """'maze,office' -> ['maze', 'office']; 'all' -> every family; each name checked."""
    if str(spec).strip() == "all":
        return list(FAMILIES)
    out = [check_family(p.strip()) for p in str(spec).split(",") if p.strip()]
    if not out:
        raise FamilyError(f"no family in {spec!r}; supported: {', '.join(FAMILIES)} or 'all'")
    return out


def make_family_world(family: str, rng: np.random.Generator, robot: RobotConfig = RobotConfig(),
                      planner_cfg: PlannerConfig = PlannerConfig(), cfg: Any = None,
                      max_tries: int = 100) -> tuple[World, dict[str, Any]]:
    """One solvable map of `family` -> (world, info: the drawn parameters + "family").
    Unsolvable draws are redrawn; WorldGenerationError after max_tries."""
    gen, default = _GENERATORS[check_family(family)]
    return _draw_solvable(gen, cfg or default, {"family": family}, rng, robot, planner_cfg, max_tries)


def make_kind_world(kind: str, rng: np.random.Generator, robot: RobotConfig = RobotConfig(),
                    planner_cfg: PlannerConfig = PlannerConfig()) -> tuple[World, dict[str, Any]]:
    """One map of any kind: 'random' (world.generate), a suite tier or trap kind, a family, or a
    training-only kind."""
    if kind == "random":
        return generate_world(rng, robot=robot, planner_cfg=planner_cfg), {}
    if kind in FAMILIES:
        return make_family_world(kind, rng, robot, planner_cfg)
    if kind in TIERS or kind in TRAP_KINDS:
        return make_tier_world(kind, rng, robot, planner_cfg)
    if kind in TRAINING_KINDS:
        return make_training_world(kind, rng, robot, planner_cfg)
    raise FamilyError(f"unknown map kind {kind!r}; supported: {', '.join(KINDS)}")


def make_family_suite(families: list[str] | tuple[str, ...], n: int, seed: int = 0,
                      robot: RobotConfig = RobotConfig()) -> list[tuple[str, World, dict[str, Any]]]:
    """n seeded maps of each family -> [(family, world, info with "index")], families in the given order."""
    out = []
    for f in families:
        for i, sq in enumerate(np.random.SeedSequence([FAMILY_SUITE_TAG, int(seed), FAMILIES.index(check_family(f))]).spawn(int(n))):
            w, info = make_family_world(f, np.random.default_rng(sq), robot)
            out.append((f, w, dict(info, index=i)))
    return out

