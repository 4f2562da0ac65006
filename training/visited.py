"""The states a trained model visits in closed loop: calibration data for the firmware.

    python -m training.visited --model build/model/policy.pt --out build/model/visited.csv   # training.train runs it

The re-placement dataset (make data) samples poses the way the paper does; a policy driving
itself spends its time elsewhere: hovering on the ahead/turn boundary, turning in place in
front of obstacles. Calibrating the quantizer's activation ranges on those states too is what
keeps the integer builds on the float model's trajectory (make test-parity, tier 3).

The policy is the shipped one: training.model.TorchPolicy (argmax) of the checkpoint, with the
shield stored in the checkpoint (key "shield", world.shield parameters) if it has one, and its
memory (n_prev = k). Maps: --maps generate_world maps from SeedSequence([seed, 0xCA1B, map]),
--starts per map (the map's start, then reachable poses >= 400 px from the goal, uniform
heading). These seeds are disjoint from host_sim.parity's tier-3 episodes (SeedSequence([seed,
0x70A1, map])), so a build calibrated on them is still tested on episodes it has not seen. Each
distinct state (pose rounded to 1 px / 1 deg, and the remembered actions) is kept once per
episode: a 1500-step left-right cycle is a few states, not 1500 copies.

Output: a dataset CSV (training.dataset) of the network's inputs, 18 + 3k columns (d1..d17, phi,
then prev<j>_ahead/left/right for k > 0: what export/build.py read_calib(n_prev=k) reads), the
label column being the model's own argmax (calibration ignores labels), + a .json sidecar.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from world.config import N_ACTIONS
from world.sim import BatchSim
from world.suite import episode_starts
from world.world import RobotConfig
from world.generate import generate_world
from training.dataset import write_csv
from training.model import TorchPolicy, load_checkpoint, memory_features

VISITED_TAG = 0xCA1B  # seed tag of the calibration maps (parity's tier 3 uses 0x70A1)


def visited_states(model, maps: int = 20, starts: int = 10, seed: int = 0, progress: bool = False,
                   shield=None, goal_input: str = "goal") -> np.ndarray:
    """(N, 18 + 3k) float64 network inputs the model meets driving itself (TorchPolicy argmax,
    through `shield` if given: a world.shield.Shield or its parameters; phi toward goal_input's point)."""
    pol = TorchPolicy(model, "argmax", shield=shield)
    k, ns = pol.k, pol.layout.n_inputs
    robot = RobotConfig()
    out: list[np.ndarray] = []
    it = range(maps)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="visited", unit="map", file=sys.stderr)
    for w in it:
        world = generate_world(np.random.SeedSequence([seed, VISITED_TAG, w]), robot=robot)
        st = episode_starts(world, np.random.default_rng([seed, VISITED_TAG, w]), starts, robot)
        sim = BatchSim(world, st, robot, layout=pol.layout, goal_input=goal_input)
        pol.reset(len(st))
        obs = sim.observe()
        seen: set[tuple] = set()
        while sim.running.any():
            run = np.flatnonzero(sim.running)
            x = memory_features(obs, pol.prev, k, ns).astype(np.float64)  # the inputs of this decision
            x[:, :ns] = obs
            a = pol(sim.poses, obs)
            for b in run:
                key = (int(b),) + tuple(np.rint(sim.poses[b]).astype(np.int64).tolist()) + tuple(x[b, ns:].tolist())
                if key not in seen:
                    seen.add(key)
                    out.append(x[b])
            obs, _ = sim.step(a)
    return np.array(out, dtype=np.float64).reshape(-1, ns + N_ACTIONS * k)


def write_visited(model, out: Path, maps: int = 20, starts: int = 10, seed: int = 0, shield=None,
                  progress: bool = False, source: str = "", goal_input: str = "goal") -> dict:
    """visited_states -> a dataset CSV at out (+ sidecar). -> {"path", "rows", "seconds"}."""
    t = time.perf_counter()
    X = visited_states(model, maps, starts, seed, progress=progress, shield=shield, goal_input=goal_input)
    lay = model.config.layout
    if lay.phi:
        p = lay.phi_index
        X[:, p] = np.where(X[:, p] <= -180.0, X[:, p] + 360.0, X[:, p])
    with torch.no_grad():
        y = model(torch.from_numpy(X.astype(np.float32))).argmax(1).numpy()
    write_csv(Path(out), X, y, sidecar={"source": "training.visited: closed-loop states of the model (labels: its argmax)",
                                        "model": source, "maps": maps, "starts": starts, "seed": seed,
                                        "seed_tag": VISITED_TAG, "n_prev": int(model.config.n_prev),
                                        "shield": None if shield is None else dict(shield) if isinstance(shield, dict)
                                        else shield.params()}, layout=lay)
    return {"path": str(out), "rows": int(len(X)), "maps": maps, "starts": starts, "seed": seed,
            "seconds": round(time.perf_counter() - t, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.visited", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--model", default="build/model/policy.pt", help="checkpoint (make train)")
    ap.add_argument("--out", default="build/model/visited.csv", help="CSV in the dataset format")
    ap.add_argument("--maps", type=int, default=20, help="calibration maps")
    ap.add_argument("--starts", type=int, default=10, help="episodes per map")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.maps < 1 or a.starts < 1:
        print(f"training.visited: error: --maps {a.maps} and --starts {a.starts} must be >= 1", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    try:
        net, ckpt = load_checkpoint(a.model)
    except (OSError, ValueError) as e:
        print(f"training.visited: error: {a.model}: {e}", file=sys.stderr)
        return 2
    r = write_visited(net, Path(a.out), a.maps, a.starts, a.seed, shield=ckpt.get("shield"),
                      progress=not a.no_progress and sys.stderr.isatty(), source=str(a.model))
    print(f"visited: {r['rows']} distinct states on {a.maps} maps x {a.starts} starts -> {a.out} "
          f"(n_prev {net.config.n_prev}, shield {ckpt.get('shield')}) [{r['seconds']} s]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
