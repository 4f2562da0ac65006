"""Render a world to PNG (matplotlib, Agg): obstacles, start (red), goal (green), the
robot with the beams of its sensor layout (default the paper's 17) coloured per eq. 19, and any number of named paths.

    render_map(world, paths={"expert": path, "policy": path2}, out="build/map.png")

CLI (used by `make demo`): `python -m world.render --seed S --out build/demo/map.png`
draws a random map with the expert's closed-loop path from start to goal.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from world.config import D_MAX, PAPER_LAYOUT, SensorLayout
from world.expert import Expert
from world.sensors import beam_angles, sense_ranges
from world.sim import rollout
from world.world import RobotConfig, World
from world.generate import generate_world

PATH_COLOURS = ("tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:cyan", "tab:olive", "tab:gray")


def beam_colours(d: np.ndarray, d_max: float = D_MAX) -> list[str]:
    """Eq. 19: green above 0.6 d_max, yellow above 0.3 d_max, red below."""
    return ["green" if v > 0.6 * d_max else "gold" if v > 0.3 * d_max else "red" for v in np.asarray(d).reshape(-1)]


def render_map(world: World, paths: np.ndarray | Mapping[str, np.ndarray] | None = None,
               robot_pose: Sequence[float] | None = None, out: str | Path | None = None,
               robot: RobotConfig = RobotConfig(), show_beams: bool = True, title: str | None = None,
               d_max: float | None = None, dpi: int = 100, layout: SensorLayout = PAPER_LAYOUT):
    """Draw the world; returns the matplotlib Figure (and writes a PNG when `out` is given).

    paths       one (T, 3) or (T, 2) array, or {name: array} drawn in distinct colours with a legend
    robot_pose  where the robot disc and its beams are drawn; default: the end of the first
                path, else the world's start pose
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    if paths is None:
        named: dict[str, np.ndarray] = {}
    elif isinstance(paths, Mapping):
        named = {str(k): np.asarray(v, dtype=np.float64) for k, v in paths.items()}
    else:
        named = {"path": np.asarray(paths, dtype=np.float64)}
    w, h = float(world.width), float(world.height)
    fig, ax = plt.subplots(figsize=(10.0, 10.0 * h / w + 0.4), dpi=dpi)
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=2.5, ec="black"))
    for cx, cy, r in world.circles:
        ax.add_patch(Circle((cx, cy), r, fc="0.35", ec="black", lw=0.8))
    for p in world.polygons:
        ax.add_patch(Polygon(p, closed=True, fc="0.35", ec="black", lw=0.8))
    for i, (name, p) in enumerate(named.items()):
        if p.size:
            ax.plot(p[:, 0], p[:, 1], "-", lw=1.6, color=PATH_COLOURS[i % len(PATH_COLOURS)], label=name)
    if robot_pose is None:
        first = next(iter(named.values()), None)
        robot_pose = first[-1] if first is not None and first.size and first.shape[1] == 3 else world.start
    pose = np.asarray(robot_pose, dtype=np.float64).reshape(3)
    if show_beams:
        d_max = layout.d_max_px if d_max is None else d_max
        d = sense_ranges(world, pose[None, :], d_max, layout)[0]
        ang = np.deg2rad(beam_angles(pose[2:3], layout)[0])
        for di, ai, ci in zip(d, ang, beam_colours(d, d_max)):
            ax.plot([pose[0], pose[0] + di * np.cos(ai)], [pose[1], pose[1] + di * np.sin(ai)], "-", lw=0.8, color=ci)
    ax.add_patch(Circle((pose[0], pose[1]), robot.radius, fc="tab:blue", ec="black", lw=0.8, alpha=0.8, zorder=5))
    th = np.deg2rad(pose[2])
    ax.plot([pose[0], pose[0] + 1.6 * robot.radius * np.cos(th)], [pose[1], pose[1] + 1.6 * robot.radius * np.sin(th)],
            "-", color="black", lw=1.5, zorder=6)
    ax.plot(*world.start[:2], "o", color="red", ms=9, zorder=7, label="start")
    ax.plot(*world.goal, "o", color="limegreen", ms=9, zorder=7, label="goal")
    ax.add_patch(Circle(tuple(world.goal), robot.epsilon, fill=False, ec="limegreen", lw=1.0, ls="--", zorder=7))
    ax.set_xlim(-5, w + 5)
    ax.set_ylim(-5, h + 5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (px = cm)")
    ax.set_ylabel("y (px = cm)")
    if title:
        ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    fig.tight_layout()
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi, metadata={"Software": None})
        plt.close(fig)
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m world.render",
                                 description="Draw a random map (seeded) with the expert's closed-loop path from "
                                             "start (red) to goal (green) and the robot's beams, as a PNG.")
    ap.add_argument("--seed", type=int, default=0, help="map seed (default 0): generate_world(seed)")
    ap.add_argument("--out", type=Path, required=True, help="output PNG path, e.g. build/demo/map.png")
    a = ap.parse_args(argv)
    robot = RobotConfig()
    world = generate_world(a.seed, robot=robot)
    r = rollout(world, Expert(world, robot), robot, sense=False)
    render_map(world, {"expert": r["path"]}, out=a.out, robot=robot,
               title=f"seed {a.seed}: expert {r['status']} in {r['steps']} steps")
    print(f"render: wrote {a.out} (seed {a.seed}, expert {r['status']} in {r['steps']} steps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
