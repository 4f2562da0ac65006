"""The batched simulator: advance and sense many robots on one world in one call.

    sim = BatchSim(world, poses)        # poses (B, 3) x, y, theta(deg)
    obs = sim.observe()                 # (B, layout.n_inputs): d1..dN [, phi] [, goal_dist] (raw units, float64)
    obs, status = sim.step(actions)     # actions (B,) in {0 ahead, 1 left, 2 right}

Only robots whose status is RUNNING move. After each move a robot is checked, in this
order: collision (its disc touches an obstacle or a wall: clearance <= radius), success
(centre within epsilon of the goal, eq. 4), truncation (max_steps decisions taken).
The sensors follow `layout` (world.config.SensorLayout; default the paper's 17 x 180 deg + phi:
(B, 18) d1..d17, phi).

goal_input (GOAL_INPUTS): what phi and goal_dist point at. "goal": the map's goal (the paper's task).
"route": each robot's look-ahead point on the global route of the known map
(world.planner.GeodesicField.for_world(world, robot).subgoal, taken at every observation): a global
planner feeding the policy its next waypoint. Success is the map's goal in both.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from world.config import PAPER_LAYOUT, SensorLayout
from world.planner import GeodesicField
from world.sensors import observe
from world.world import RobotConfig, World, apply_actions, clearance

RUNNING, SUCCESS, COLLISION, TIMEOUT = 0, 1, 2, 3
STATUS_NAMES: tuple[str, ...] = ("running", "success", "collision", "timeout")

GOAL_INPUTS = ("goal", "route")
Policy = Callable[[np.ndarray, np.ndarray | None], np.ndarray]  # (poses (B,3), obs (B, n_inputs) or None) -> actions (B,)


class BatchSim:
    def __init__(self, world: World, poses: np.ndarray, robot: RobotConfig = RobotConfig(),
                 goal: np.ndarray | None = None, d_max: float | None = None,
                 layout: SensorLayout = PAPER_LAYOUT, goal_input: str = "goal") -> None:
        if goal_input not in GOAL_INPUTS:
            raise ValueError(f"goal_input {goal_input!r}: must be one of {', '.join(GOAL_INPUTS)}")
        self.world, self.robot, self.layout = world, robot, layout
        self.d_max = layout.d_max_px if d_max is None else d_max
        self.goal = np.asarray(world.goal if goal is None else goal, dtype=np.float64).reshape(2)
        self.route = GeodesicField.for_world(world, robot, goal=self.goal) if goal_input == "route" else None
        self.poses = np.array(poses, dtype=np.float64).reshape(-1, 3)
        B = self.poses.shape[0]
        self.steps = np.zeros(B, dtype=np.int64)
        self.status = np.full(B, RUNNING, dtype=np.int64)
        self._check(np.ones(B, dtype=bool), count_steps=False)

    def _check(self, moved: np.ndarray, count_steps: bool = True) -> None:
        idx = np.nonzero(moved)[0]
        if idx.size == 0:
            return
        p = self.poses[idx]
        col = clearance(self.world, p[:, :2]) <= self.robot.radius
        suc = np.hypot(p[:, 0] - self.goal[0], p[:, 1] - self.goal[1]) <= self.robot.epsilon
        st = np.where(col, COLLISION, np.where(suc, SUCCESS, RUNNING))
        if count_steps:
            st = np.where((st == RUNNING) & (self.steps[idx] >= self.robot.max_steps), TIMEOUT, st)
        self.status[idx] = st

    @property
    def running(self) -> np.ndarray:
        return self.status == RUNNING

    def observe(self) -> np.ndarray:
        """(B, layout.n_inputs): d1..dN (px) [, phi (deg)] [, goal_dist (px)] of every robot (running or not);
        phi / goal_dist toward the goal, or with goal_input "route" toward each robot's route subgoal."""
        g = self.goal if self.route is None else self.route.subgoal(self.poses[:, :2])
        return observe(self.world, self.poses, g, self.d_max, self.layout)

    def step(self, actions: np.ndarray, sense: bool = True) -> tuple[np.ndarray | None, np.ndarray]:
        """Apply eq. 18 to the running robots; returns (obs (B, 18) or None, status (B,))."""
        actions = np.asarray(actions).reshape(-1)
        run = self.running
        if run.any():
            self.poses[run] = apply_actions(self.poses[run], actions[run], self.robot)
            self.steps[run] += 1
            self._check(run)
        return (self.observe() if sense else None), self.status.copy()


def rollout(world: World, policy: Policy, robot: RobotConfig = RobotConfig(), start: np.ndarray | None = None,
            sense: bool = True, layout: SensorLayout = PAPER_LAYOUT) -> dict:
    """Drive one robot from start (default world.start) until success, collision or max_steps.

    Returns {"path": (T+1, 3) poses, "actions": (T,), "status": name, "steps": T}.
    `sense=False` skips the ray casting when the policy does not use the observation.
    """
    res = rollout_batch(world, policy, np.asarray(world.start if start is None else start).reshape(1, 3), robot, sense, layout)
    return {"path": res["paths"][0], "actions": res["actions"][0], "status": res["status"][0], "steps": int(res["steps"][0])}


def rollout_batch(world: World, policy: Policy, starts: np.ndarray, robot: RobotConfig = RobotConfig(),
                  sense: bool = True, layout: SensorLayout = PAPER_LAYOUT, goal_input: str = "goal") -> dict:
    """Drive B robots at once (sensors of `layout`, goal input `goal_input`); returns paths (list of (T_i+1, 3)),
    actions, status names, steps (B,)."""
    sim = BatchSim(world, starts, robot, layout=layout, goal_input=goal_input)
    B = sim.poses.shape[0]
    hist = [sim.poses.copy()]
    acts = []
    obs = sim.observe() if sense else None
    while sim.running.any():
        a = np.asarray(policy(sim.poses, obs)).reshape(-1)
        a = np.where(sim.running, a, 0)
        acts.append(np.where(sim.running, a, -1))
        obs, _ = sim.step(a, sense=sense)
        hist.append(sim.poses.copy())
    H = np.stack(hist)  # (T+1, B, 3)
    A = np.stack(acts) if acts else np.zeros((0, B), dtype=np.int64)
    paths = [H[: sim.steps[i] + 1, i] for i in range(B)]
    actions = [A[: sim.steps[i], i] for i in range(B)]
    return {"paths": paths, "actions": actions, "status": [STATUS_NAMES[s] for s in sim.status],
            "steps": sim.steps.copy()}
