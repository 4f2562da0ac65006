"""The single-robot Gymnasium environment over the batched simulator, registered as "navpolicy/Nav-v0".

    import gymnasium, world.env                       # importing world.env registers the id
    env = gymnasium.make("navpolicy/Nav-v0")          # a new random solvable map on every reset
    env = gymnasium.make("navpolicy/Nav-v0", family="maze")          # a new maze per reset (world/families.py)
    env = gymnasium.make("navpolicy/Nav-v0", map_file="floor.json")  # always this map file (world/maps.py)
    obs, info = env.reset(seed=0, options={"family": "office"})      # or per reset: "family" / "map_file" / "world"
    obs, reward, terminated, truncated, info = env.step(action)     # action 0 ahead, 1 left, 2 right

A gymnasium.Env: observation_space Box(layout.n_inputs) float32 in the sensor layout's columns
(world.config.SensorLayout, `layout=`; default the paper's Box(18): d1..d17 in [0, d_max] px, phi in
[-180, 180] deg; goal_dist, if the layout has it, in [0, goal_dist_max_px] px), action_space Discrete(3). Maps: `map_file` (a map JSON, loaded and checked by
world.maps.load_map, with its own robot and d_max), `family` (one of world.families.FAMILIES, or
"random" / a suite tier / a trap kind: world.families.make_kind_world), or `world` (a World); at most
one, else a new random map (world.generate) per reset. A reset option of the same name replaces the
constructor's for that and the following resets. A map file's d_max must equal the environment's
(the observation space is fixed at construction). reset(seed) seeds np_random (the maps drawn);
a fixed map starts at its own start pose.

Reward: +1 on success, -1 on collision, -0.001 per step otherwise (the training here is
supervised; the reward is only for RL-style tools). terminated = success or collision,
truncated = RobotConfig.max_steps reached (no TimeLimit wrapper is needed). info: status, steps,
pose, and expert_action (the expert's label for the current pose) when expert=True; the current
map is env.unwrapped.world.
render_mode "rgb_array": render() returns the map, robot and beams as an (H, W, 3) uint8 array;
save_png(path) writes the same picture as a PNG.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from world.config import N_ACTIONS, PAPER_LAYOUT, SensorLayout
from world.expert import Expert
from world.families import make_kind_world
from world.generate import generate_world
from world.maps import load_map
from world.render import render_map
from world.sim import COLLISION, RUNNING, STATUS_NAMES, SUCCESS, TIMEOUT, BatchSim
from world.world import RobotConfig, World, WorldConfig

ENV_ID = "navpolicy/Nav-v0"
_MAP_OPTIONS = ("map_file", "family", "world")


class NavEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, world_cfg: WorldConfig = WorldConfig(), robot: RobotConfig = RobotConfig(),
                 world: World | None = None, expert: bool = False, map_file: str | Path | None = None,
                 family: str | None = None, d_max: float | None = None, render_mode: str | None = None,
                 layout: SensorLayout = PAPER_LAYOUT) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: supported {self.metadata['render_modes']} or None")
        if not isinstance(layout, SensorLayout):
            raise ValueError(f"layout {layout!r}: a world.config.SensorLayout")
        if d_max is not None and float(d_max) != layout.d_max_px:
            layout = SensorLayout(**{**layout.to_dict(), "d_max_px": float(d_max)})
        self.layout = layout
        self.world_cfg, self.robot, self.d_max, self.with_expert = world_cfg, robot, layout.d_max_px, expert
        self.render_mode = render_mode
        self._source: dict[str, Any] = {}
        self._set_source({"map_file": map_file, "family": family, "world": world})
        low = np.zeros(layout.n_inputs, dtype=np.float32)
        high = np.full(layout.n_inputs, self.d_max, dtype=np.float32)
        if layout.phi:
            low[layout.phi_index], high[layout.phi_index] = -180.0, 180.0
        if layout.goal_dist:
            high[layout.goal_dist_index] = layout.goal_dist_max_px
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.world: World | None = None
        self._sim: BatchSim | None = None
        self._expert = None

    def _set_source(self, opts: dict[str, Any]) -> None:
        given = {k: v for k, v in opts.items() if k in _MAP_OPTIONS and v is not None}
        if len(given) > 1:
            raise ValueError(f"give one of map_file, family, world; got {', '.join(sorted(given))}")
        if "family" in given:
            make_kind_world(given["family"], np.random.default_rng(0), self.robot)  # FamilyError names a bad one
        if "map_file" in given:
            sc = load_map(given["map_file"])  # MapFormatError names the file and the field
            if sc.d_max != self.d_max:
                raise ValueError(f"map_file {given['map_file']}: d_max {sc.d_max:g}, the environment's "
                                 f"observation space is for d_max {self.d_max:g} (pass d_max=)")
            given["scenario"] = sc
        if given or not self._source:
            self._source = given

    def _info(self) -> dict[str, Any]:
        sim = self._sim
        info = {"status": STATUS_NAMES[int(sim.status[0])], "steps": int(sim.steps[0]), "pose": sim.poses[0].copy()}
        if self._expert is not None:
            info["expert_action"] = int(self._expert(sim.poses)[0])
        return info

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32).reshape(self.layout.n_inputs)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            unknown = sorted(set(options) - set(_MAP_OPTIONS))
            if unknown:
                raise ValueError(f"reset options {unknown}: supported {', '.join(_MAP_OPTIONS)}")
            self._set_source(dict(options))
        src, robot = self._source, self.robot
        if "scenario" in src:
            self.world, robot = src["scenario"].world, src["scenario"].robot
        elif "world" in src:
            self.world = src["world"]
        elif "family" in src:
            self.world, _ = make_kind_world(src["family"], self.np_random, robot)
        else:
            self.world = generate_world(self.np_random, self.world_cfg, robot)
        self._robot_now = robot
        self._sim = BatchSim(self.world, self.world.start[None, :], robot, layout=self.layout)
        self._expert = Expert(self.world, robot) if self.with_expert else None
        return self._obs(self._sim.observe()[0]), self._info()

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._sim is None:
            raise RuntimeError("call reset() before step()")
        if int(self._sim.status[0]) != RUNNING:
            raise RuntimeError(f"episode is over ({STATUS_NAMES[int(self._sim.status[0])]}); call reset()")
        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action {action!r}: must be 0 (ahead), 1 (left) or 2 (right)")
        obs, st = self._sim.step(np.array([a]))
        s = int(st[0])
        reward = 1.0 if s == SUCCESS else -1.0 if s == COLLISION else -0.001
        return self._obs(obs[0]), reward, s in (SUCCESS, COLLISION), s == TIMEOUT, self._info()

    def _figure(self, out: str | Path | None = None):
        if self._sim is None:
            raise RuntimeError("call reset() before render()")
        return render_map(self.world, robot_pose=self._sim.poses[0], out=out, robot=self._robot_now, layout=self.layout)

    def render(self) -> np.ndarray | None:
        """rgb_array: (H, W, 3) uint8 of the map, robot and beams; render_mode None: None."""
        if self.render_mode is None:
            return None
        import matplotlib.pyplot as plt
        fig = self._figure()
        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        plt.close(fig)
        return img

    def save_png(self, out: str | Path):
        """Write the current map, robot and beams as a PNG; returns the matplotlib Figure."""
        return self._figure(out)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="world.env:NavEnv")
