"""Synthetic rule-labelled data in the dataset format, for tests and development only.

Not the expert: ranges are random, phi uniform, and the label follows a simple rule
(obstacle close ahead -> turn to the freer side, else turn toward the goal unless it
is within 15 deg of the heading), with an optional share of flipped labels.

    python -m training.synthetic --n 2000 --seed 0 --out build/data/synthetic.csv
"""
from __future__ import annotations

import argparse

import numpy as np

from world.config import AHEAD, LEFT, PAPER_LAYOUT, RIGHT, LayoutError, SensorLayout
from training.dataset import write_csv


def make_synthetic(n: int, seed: int = 0, noise: float = 0.0,
                   layout: SensorLayout = PAPER_LAYOUT) -> tuple[np.ndarray, np.ndarray]:
    """-> X float32 (n, layout.n_inputs) raw units, y int64 (n,). `noise`: share of labels replaced at random.
    The layout needs phi (the rule steers by it) and a beam within +-22.5 deg of the heading."""
    L = layout
    ang = L.angles
    if not L.phi or not (np.abs(ang) <= 22.5).any():
        raise LayoutError(f"synthetic data: the layout ({L.describe()}) needs phi and a beam within +-22.5 deg of ahead")
    rng = np.random.default_rng(seed)
    # ranges: a mix of open space (d_max) and obstacles at random distances
    d = rng.uniform(20.0, L.d_max_px, size=(n, L.n_beams))
    d[rng.random((n, L.n_beams)) < 0.3] = L.d_max_px
    phi = rng.uniform(-179.999, 180.0, size=n)
    front = d[:, np.abs(ang) <= 22.5].min(axis=1)  # within +-22.5 deg of ahead (paper: d7..d11)
    left_space = d[:, ang > 0].mean(axis=1) if (ang > 0).any() else np.zeros(n)  # left side (paper: d10..d17)
    right_space = d[:, ang < 0].mean(axis=1) if (ang < 0).any() else np.zeros(n)  # right side (paper: d1..d8)
    y = np.where(phi > 15.0, LEFT, np.where(phi < -15.0, RIGHT, AHEAD))
    blocked = front < 150.0
    y = np.where(blocked, np.where(left_space >= right_space, LEFT, RIGHT), y)
    if noise > 0:
        flip = rng.random(n) < noise
        y = np.where(flip, rng.integers(0, 3, size=n), y)
    cols = [d, phi[:, None]]
    if L.goal_dist:
        cols.append(rng.uniform(0.0, L.goal_dist_max_px, size=(n, 1)))
    X = np.concatenate(cols, axis=1)
    X = np.round(X, 3).astype(np.float32)  # what the CSV stores
    return X, y.astype(np.int64)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.synthetic", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="rows (default 2000)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--noise", type=float, default=0.0, help="share of labels replaced at random (default 0)")
    ap.add_argument("--out", required=True, help="CSV to write (a .json sidecar is written next to it)")
    a = ap.parse_args(argv)
    X, y = make_synthetic(a.n, a.seed, a.noise)
    write_csv(a.out, X, y, sidecar={"source": "training.synthetic", "seed": a.seed, "noise": a.noise})
    print(f"wrote {a.out}: {a.n} rows, labels {np.bincount(y, minlength=3).tolist()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
