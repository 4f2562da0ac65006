"""NavEnv (the registered gymnasium.Env), the batched rollouts and the PNG renderer."""
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from world.config import AHEAD
from world.env import ENV_ID, NavEnv
from world.families import FamilyError
from world.maps import MapFormatError, save_map
from world.expert import Expert
from world.render import beam_colours, render_map
from world.sim import rollout, rollout_batch
from world.world import RobotConfig, make_world
from world.generate import generate_world

ROOT = Path(__file__).resolve().parents[1]
R = RobotConfig()


def test_navenv_reset_step_spaces_and_expert_episode():
    env = NavEnv(expert=True)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (18,)
    assert env.observation_space.shape == (18,) and env.action_space.n == 3
    assert env.observation_space.contains(obs)
    o2, _ = NavEnv().reset(seed=3)
    assert np.array_equal(obs, o2)  # reset(seed) is reproducible
    for _ in range(R.max_steps):
        obs, reward, terminated, truncated, info = env.step(info["expert_action"])
        if terminated or truncated:
            break
    assert info["status"] == "success" and reward == 1.0 and terminated and not truncated
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(0)


def test_navenv_collision_terminates_with_negative_reward():
    w = make_world([[200, 400, 50]], [], start=(130, 400, 0.0), goal=(900, 700))
    env = NavEnv(world=w)
    env.reset()
    out = None
    for _ in range(10):
        out = env.step(AHEAD)
        if out[2]:
            break
    assert out[4]["status"] == "collision" and out[1] == -1.0 and out[2]
    env2 = NavEnv(world=w)
    env2.reset()
    with pytest.raises(ValueError, match="action 5"):
        env2.step(5)


def test_rollout_batch_matches_single_rollouts():
    w = generate_world(8)
    e = Expert(w, R)
    starts = np.array([w.start, [w.start[0], w.start[1], 0.0]])
    res = rollout_batch(w, e, starts, R)
    for i in range(2):
        one = rollout(w, e, R, start=starts[i])
        assert np.array_equal(one["path"], res["paths"][i])
        assert one["status"] == res["status"][i]


def test_beam_colours_eq19():
    assert beam_colours(np.array([500, 301, 300, 151, 150, 1])) == ["green", "green", "gold", "gold", "red", "red"]


def test_render_map_with_named_paths(tmp_path):
    w = generate_world(1)
    p1 = rollout(w, Expert(w, R), R, sense=False)["path"]
    p2 = p1.copy()
    p2[:, 1] += 5
    out = tmp_path / "m.png"
    fig = render_map(w, {"expert": p1, "shifted": p2}, out=out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels[:2] == ["expert", "shifted"]


def test_render_cli_as_typed(tmp_path):
    out = tmp_path / "demo" / "map.png"
    r = subprocess.run([sys.executable, "-m", "world.render", "--seed", "0", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "expert success" in r.stdout and out.stat().st_size > 10000


@pytest.mark.parametrize("kwargs", [{}, {"family": "maze"}, {"expert": True, "render_mode": "rgb_array"}])
def test_navenv_passes_gymnasium_check_env(kwargs):
    env = NavEnv(**kwargs)
    assert isinstance(env, gymnasium.Env)
    check_env(env, skip_render_check=not kwargs.get("render_mode"))


def test_navenv_registered_id_and_map_options(tmp_path):
    assert ENV_ID in gymnasium.registry
    env = gymnasium.make(ENV_ID, family="office")
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    # the family's generator drew the map: office maps are made of polygons (rooms, desks), no circles
    w_office = env.unwrapped.world
    assert len(w_office.polygons) > 0
    env.reset(seed=1)
    assert np.array_equal(env.unwrapped.world.segments, w_office.segments)  # reset(seed) reproduces the map
    # a map file, once through the constructor, once as a reset option
    w = generate_world(4)
    path = tmp_path / "m.json"
    save_map(path, w)
    fixed = gymnasium.make(ENV_ID, map_file=str(path))
    for _ in range(2):
        o, inf = fixed.reset()
        assert np.array_equal(fixed.unwrapped.world.segments, w.segments) and np.array_equal(inf["pose"], w.start)
    o_opt, inf_opt = env.reset(seed=2, options={"map_file": str(path)})
    assert np.array_equal(o_opt, o) and np.array_equal(env.unwrapped.world.segments, w.segments)
    env.reset(seed=2, options={"family": "pillars"})
    assert len(env.unwrapped.world.circles) > 0 and not np.array_equal(env.unwrapped.world.segments, w.segments)


def test_navenv_bad_options_name_the_value(tmp_path):
    with pytest.raises(FamilyError, match="'mazes'"):
        NavEnv(family="mazes")
    with pytest.raises(ValueError, match="one of map_file, family, world"):
        NavEnv(family="maze", world=generate_world(1))
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(MapFormatError, match="bad.json"):
        NavEnv(map_file=bad)
    with pytest.raises(ValueError, match=r"\['seeds'\]"):
        NavEnv().reset(options={"seeds": 1})
    with pytest.raises(ValueError, match="render_mode 'human'"):
        NavEnv(render_mode="human")


def test_navenv_rgb_array_render():
    env = NavEnv(render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.std() > 0
    assert NavEnv().render() is None
