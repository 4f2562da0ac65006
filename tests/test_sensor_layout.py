"""The sensor layout as a parameter (world.config.SensorLayout): validation and JSON, the sensors of a
33 x 270 deg laser on a hand-made map, the shield's front cone chosen by angle, the dataset / model /
ONNX columns of a 9-beam layout trained end to end, and the paper layout's products unchanged."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from training.dataset import DatasetError, read_csv, write_csv
from world.config import (BEAM_ANGLES_DEG, FEATURE_COLUMNS, PAPER_LAYOUT, LayoutError, SensorLayout,
                          default_beam_angles, layout_from_metadata)
from world.sensors import observe
from world.shield import Shield, ahead_clear
from world.world import make_world

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------ the layout itself

def test_paper_layout_is_the_default_and_the_module_constants():
    assert SensorLayout() == PAPER_LAYOUT == SensorLayout(17, 180.0)
    assert np.array_equal(PAPER_LAYOUT.angles, BEAM_ANGLES_DEG)
    assert PAPER_LAYOUT.columns == FEATURE_COLUMNS
    assert PAPER_LAYOUT.n_inputs == 18 and PAPER_LAYOUT.d_max_px == 500.0
    assert PAPER_LAYOUT.phi and not PAPER_LAYOUT.goal_dist


def test_default_angles_spread_over_the_fov():
    a = SensorLayout(33, 270.0).beam_angles_deg
    assert a[0] == -135.0 and a[-1] == 135.0 and a[16] == 0.0
    assert np.allclose(np.diff(a), 270.0 / 32)
    assert SensorLayout(1, 90.0).beam_angles_deg == (0.0,)
    # 360 deg: n angles 360/n apart, symmetric about the heading, never both -180 and +180
    assert default_beam_angles(4, 360.0) == (-135.0, -45.0, 45.0, 135.0)
    b = SensorLayout(5, 360.0).beam_angles_deg
    assert b == (-144.0, -72.0, 0.0, 72.0, 144.0)
    c = np.array(SensorLayout(64, 360.0).beam_angles_deg)
    assert np.allclose(np.diff(c), 360.0 / 64) and c[-1] - c[0] < 360.0


def test_columns_order_and_rescale():
    L = SensorLayout(3, 90.0, phi=False, goal_dist=True, goal_dist_max_px=1000.0, d_max_px=250.0)
    assert L.columns == ("d1", "d2", "d3", "goal_dist")
    assert L.phi_index is None and L.goal_dist_index == 3
    assert np.allclose(L.input_scale(), [1 / 250.0] * 3 + [1 / 1000.0])
    M = SensorLayout(2, 60.0, goal_dist=True)
    assert M.columns == ("d1", "d2", "phi", "goal_dist") and M.phi_index == 2 and M.goal_dist_index == 3
    assert np.allclose(M.input_scale(), [1 / 500.0, 1 / 500.0, 1 / 360.0, 1 / 2000.0])


@pytest.mark.parametrize("kw, word", [
    ({"n_beams": 0}, "n_beams=0"),
    ({"n_beams": True}, "n_beams=True"),
    ({"n_beams": 3.0}, "n_beams=3.0"),
    ({"fov_deg": 0.0}, "fov_deg=0.0"),
    ({"fov_deg": 361.0}, "fov_deg=361.0"),
    ({"fov_deg": float("nan")}, "fov_deg=nan"),
    ({"d_max_px": -1.0}, "d_max_px=-1.0"),
    ({"d_max_px": 40000.0}, "d_max_px=40000.0"),
    ({"goal_dist_max_px": 0}, "goal_dist_max_px=0"),
    ({"phi": "yes"}, "phi='yes'"),
    ({"n_beams": 3, "fov_deg": 90.0, "beam_angles_deg": [0.0, 1.0]}, "has 2 angles"),
    ({"n_beams": 3, "fov_deg": 90.0, "beam_angles_deg": [-10.0, 10.0, 5.0]}, "d3=5.0"),
    ({"n_beams": 3, "fov_deg": 90.0, "beam_angles_deg": [-10.0, 10.0, 60.0]}, "beam_angles_deg[2]=60.0"),
    ({"n_beams": 2, "fov_deg": 90.0, "beam_angles_deg": [0.0, "x"]}, "beam_angles_deg[1]='x'"),
    ({"n_beams": 2, "fov_deg": 360.0, "beam_angles_deg": [-180.0, 180.0]}, "point the same way"),
])
def test_bad_layouts_name_the_value(kw, word):
    with pytest.raises(LayoutError) as e:
        SensorLayout(**kw)
    assert word in str(e.value)


@pytest.mark.parametrize("layout", [
    PAPER_LAYOUT,
    SensorLayout(33, 270.0),
    SensorLayout(64, 360.0, d_max_px=1200.0, goal_dist=True, goal_dist_max_px=3000.0),
    SensorLayout(3, 100.0, beam_angles_deg=(-50.0, 0.1, 49.9), phi=False, goal_dist=True),
])
def test_json_round_trip(layout):
    text = layout.to_json()
    back = SensorLayout.from_json(text)
    assert back == layout and back.beam_angles_deg == layout.beam_angles_deg
    d = json.loads(text)
    assert set(d) == {"n_beams", "fov_deg", "beam_angles_deg", "d_max_px", "phi", "goal_dist", "goal_dist_max_px"}
    assert layout_from_metadata({"sensor_layout": text}) == layout


def test_from_dict_and_metadata_errors():
    assert layout_from_metadata({}) == PAPER_LAYOUT  # no key: the paper's
    assert SensorLayout.from_dict({"n_beams": 9, "fov_deg": 120}) == SensorLayout(9, 120.0)
    with pytest.raises(LayoutError, match="missing"):
        SensorLayout.from_dict({"n_beams": 9})
    with pytest.raises(LayoutError, match="unknown keys.*'beams'"):
        SensorLayout.from_dict({"n_beams": 9, "fov_deg": 120, "beams": 3})
    with pytest.raises(LayoutError, match="m.onnx: metadata sensor_layout: not JSON"):
        layout_from_metadata({"sensor_layout": "{oops"}, "m.onnx")
    with pytest.raises(LayoutError, match="fov_deg=400"):
        layout_from_metadata({"sensor_layout": json.dumps({"n_beams": 3, "fov_deg": 400})})


# ------------------------------------------------------------------ sensors of a 33 x 270 laser

def test_sensors_of_a_33_by_270_layout_on_a_hand_made_map():
    # robot at (500, 400) facing +y (90 deg) in the empty 1000 x 800 box, plus a small circle on beam d1's
    # ray (d1 = -135 deg from the heading = -45 deg absolute) 100 px out, radius 10 -> d1 = 90
    c = (500 + 100 * math.cos(math.radians(-45)), 400 + 100 * math.sin(math.radians(-45)))
    w = make_world([[c[0], c[1], 10.0]], [], start=(500, 400, 90), goal=(900, 700))
    L = SensorLayout(33, 270.0, d_max_px=1000.0, goal_dist=True, goal_dist_max_px=300.0)
    pose = np.array([[500.0, 400.0, 90.0]])
    obs = observe(w, pose, layout=L)[0]
    assert obs.shape == (35,)
    d = obs[:33]
    assert d[0] == pytest.approx(90.0)                       # d1: the circle behind on the right
    assert d[16] == pytest.approx(400.0)                     # d17 straight ahead: the top wall y = 800
    assert d[32] == pytest.approx(400 * math.sqrt(2))        # d33, +135 deg (225 abs): the bottom wall
    assert d[8] == pytest.approx(500.0 / math.cos(math.radians(22.5)))  # d9, -67.5 deg (22.5 abs): the right wall
    # every beam of the empty part: the box boundary along its absolute angle
    for i in range(1, 33):
        a = math.radians(90.0 + L.beam_angles_deg[i])
        ts = []
        for comp, lo, hi, p in ((math.cos(a), 0, 1000, 500), (math.sin(a), 0, 800, 400)):
            if comp > 1e-12:
                ts.append((hi - p) / comp)
            elif comp < -1e-12:
                ts.append((lo - p) / comp)
        assert d[i] == pytest.approx(min(min(ts), 1000.0)), f"d{i + 1}"
    assert obs[33] == pytest.approx(math.degrees(math.atan2(300, 400)) - 90.0)  # phi: the goal right-forward
    assert obs[34] == 300.0                                                     # goal_dist 500 clamped to 300
    # d_max clips
    short = observe(w, pose, layout=SensorLayout(33, 270.0, d_max_px=200.0))[0]
    assert short.shape == (34,) and short[0] == pytest.approx(90.0) and short[16] == 200.0


def test_paper_default_equals_the_explicit_paper_layout_and_the_old_order():
    from world.generate import generate_world
    from world.sensors import goal_angle, sense_ranges
    w = generate_world(np.random.default_rng(4))
    rng = np.random.default_rng(1)
    poses = np.c_[rng.uniform(50, 950, (40, 2)), rng.uniform(-180, 180, 40)]
    a = observe(w, poses)
    b = observe(w, poses, layout=SensorLayout(17, 180.0))
    assert np.array_equal(a, b)
    assert np.array_equal(a, np.c_[sense_ranges(w, poses), goal_angle(poses, w.goal)])


def test_multisim_senses_like_the_simulator_for_any_layout():
    from host_sim.evaluate import MultiSim
    from world.generate import generate_world
    L = SensorLayout(33, 270.0, goal_dist=True)
    worlds = [generate_world(np.random.default_rng(s)) for s in (2, 3)]
    ms = MultiSim(worlds, np.stack([w.start for w in worlds]), layout=L)
    got = ms.observe()
    want = np.concatenate([observe(w, w.start[None, :], layout=L) for w in worlds])
    assert got.shape == (2, 35)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_gym_observation_space_follows_the_layout():
    from world.env import NavEnv
    L = SensorLayout(9, 360.0, goal_dist=True, goal_dist_max_px=1500.0)
    env = NavEnv(layout=L)
    assert env.observation_space.shape == (11,)
    assert env.observation_space.high[9] == 180.0 and env.observation_space.high[10] == 1500.0
    obs, _ = env.reset(seed=0)
    assert obs.shape == (11,) and env.observation_space.contains(obs)


# ------------------------------------------------------------------ the shield's cone

def test_shield_cone_is_chosen_by_angle_on_a_270_layout():
    # 25 beams 11.25 deg apart over 270 deg: beams 4..20 are exactly the paper's -90..+90
    L = SensorLayout(25, 270.0)
    assert np.array_equal(L.angles[4:21], BEAM_ANGLES_DEG)
    assert list(L.front_cone()) == list(range(4, 21))
    rng = np.random.default_rng(0)
    r = rng.integers(0, 60, (500, 25))
    np.testing.assert_array_equal(ahead_clear(r, layout=L), ahead_clear(r[:, 4:21]))
    # a wall touching the robot's back (rear beams d1..d4 at 5 px) does not veto "ahead";
    # the same reading on the beam straight ahead (d13, 0 deg) does
    free = np.full((1, 25), 500)
    back = free.copy()
    back[0, :4] = 5
    front = free.copy()
    front[0, 12] = 15
    assert ahead_clear(back, layout=L)[0] and not ahead_clear(front, layout=L)[0]
    # the first 17 beams by index (-135..+45 deg) would have vetoed the back wall
    assert not ahead_clear(back[:, :17])[0]
    sh = Shield(layout=L)
    assert list(sh(back.astype(np.float64), [0], [True])) == [0]
    assert list(sh(front.astype(np.float64), [0], [True])) == [1]


# ------------------------------------------------------------------ dataset -> training -> ONNX of a 9-beam layout

def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_nine_beam_dataset_trains_and_exports_with_its_layout(tmp_path):
    csv = tmp_path / "nine.csv"
    r = _run("training.collect", "--n", "300", "--per-map", "150", "--seed", "2", "--out", str(csv), "--no-progress",
             "--beams", "9", "--fov", "120", "--d-max", "400", "--goal-dist")
    assert r.returncode == 0, r.stderr
    L = SensorLayout(9, 120.0, d_max_px=400.0, goal_dist=True)
    header = csv.read_text().splitlines()[0]
    assert header == ",".join([f"d{i}" for i in range(1, 10)] + ["phi", "goal_dist", "label"])
    side = json.loads(csv.with_suffix(".json").read_text())
    assert SensorLayout.from_dict(side["sensor_layout"]) == L
    data = read_csv(csv)
    assert data.layout == L and data.X.shape == (300, 11)
    assert data.X[:, :9].max() <= 400.0 and 0.0 <= data.X[:, 10].min() and data.X[:, 10].max() <= 2000.0
    out = tmp_path / "model"
    r = _run("training.train", "--preset", "paper", "--data", str(csv), "--out-dir", str(out), "--epochs", "2",
             "--n-samples", "300", "--hidden", "8", "--visited-maps", "1", "--visited-starts", "1",
             "--no-progress", "--checkpoint-every", "0")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "sensor layout 9 beams over 120 deg" in r.stdout
    m = onnx.load(str(out / "policy.onnx"))
    meta = {p.key: p.value for p in m.metadata_props}
    assert layout_from_metadata(meta) == L
    cols = [f"d{i}" for i in range(1, 10)] + ["phi", "goal_dist"]
    assert json.loads(meta["input_columns"]) == cols and json.loads(meta["n_inputs"]) == 11
    assert json.loads(meta["n_beams"]) == 9 and json.loads(meta["d_max"]) == 400.0
    assert json.loads(meta["beam_angles_deg"]) == list(L.beam_angles_deg)
    np.testing.assert_allclose(json.loads(meta["input_rescale_float32"]),
                               np.float32(L.input_scale()), rtol=0, atol=0)
    dim = m.graph.input[0].type.tensor_type.shape.dim
    assert dim[1].dim_value == 11
    # the checkpoint records the layout; visited.csv and test.csv are datasets of it
    from training.model import load_checkpoint
    net, _ = load_checkpoint(out / "policy.pt")
    assert net.config.layout == L
    assert read_csv(out / "visited.csv").layout == L and read_csv(out / "test.csv").X.shape[1] == 11
    # the evaluation senses with the model's layout (its ONNX metadata): torch and APF drive 9 beams + phi + goal_dist
    r = _run("host_sim.evaluate", "--n", "3", "--policies", "torch+shield,apf", "--model", str(out / "policy.pt"),
             "--out-dir", str(tmp_path / "eval"), "--no-figures")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "sensor layout 9 beams over 120 deg" in r.stderr
    doc = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert SensorLayout.from_dict(doc["sensor_layout"]) == L and doc["policies"] == ["torch+shield", "apf"]


def test_a_dataset_of_another_layout_without_or_against_its_sidecar_is_refused(tmp_path):
    L = SensorLayout(9, 120.0)
    X = np.c_[np.full((4, 9), 100.0), np.zeros(4)]
    p = write_csv(tmp_path / "d.csv", X, np.zeros(4, dtype=np.int64), sidecar={"source": "test"}, layout=L)
    assert read_csv(p).layout == L
    with pytest.raises(DatasetError, match=r"sensor layout \(9 beams over 120 deg.*not the expected one \(17 beams"):
        read_csv(p, layout=PAPER_LAYOUT)
    p.with_suffix(".json").unlink()  # no sidecar: the paper's layout is assumed, the header says otherwise
    with pytest.raises(DatasetError, match="header has 9 beams, phi.*sidecar"):
        read_csv(p)
    with pytest.raises(DatasetError, match="needs its sidecar"):
        write_csv(tmp_path / "e.csv", X, np.zeros(4, dtype=np.int64), layout=L)
    r = _run("training.train", "--preset", "paper", "--data", str(p), "--out-dir", str(tmp_path / "m"))
    assert r.returncode == 2 and "header has 9 beams" in r.stderr


# ------------------------------------------------------------------ the paper layout's products unchanged

# Goldens computed once with the code of main before the layout became a parameter (commit d25b1f9,
# /work/main/.venv): `python -m training.collect --n 300 --seed 5 --per-map 150` and, on that CSV,
# `python -m training.train --preset paper --epochs 2 --n-samples 300 --hidden 8 --visited-maps 1
# --visited-starts 1 --checkpoint-every 0` (metrics.json weights_sha256) and the closed-loop
# `--preset demo --goal-input goal --no-shield-rollouts --veto-weight 0 --veto-synth 0 --maps 2 --dagger-maps 1 --rounds 1 --epochs 2 --ft-epochs 1 --eval-maps 2
# --eval-family-maps 1 --eval-families none --starts-per-map 1 --near-starts 0 --per-episode 50
# --hidden 8 --visited-maps 1 --visited-starts 1` (goal input, rollouts and loss: the recipe of when they were recorded). (The full `make data` CSV, sha256 4d25279fdc43...,
# was checked the same way by hand; it takes longer than a test should.)
GOLDEN_CSV = "111ada977c88b1dd611ac0563f061c64e2b63112e08a740d5f889e8562efe6e0"
GOLDEN_PAPER_WEIGHTS = "a7b0676fbc25d58e35fae270fb21adabc5a8ebf1cbcfc657fe689a5e62176616"
GOLDEN_LOOP_WEIGHTS = "d8d154165385848fc67fb0e7592ff5877377e4ec18427eebf5e654bc0b01bdaa"


def test_paper_layout_products_are_those_of_before(tmp_path):
    import hashlib
    csv = tmp_path / "expert.csv"
    r = _run("training.collect", "--n", "300", "--seed", "5", "--per-map", "150", "--out", str(csv), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert hashlib.sha256(csv.read_bytes()).hexdigest() == GOLDEN_CSV
    assert "sensor_layout" not in json.loads(csv.with_suffix(".json").read_text())  # absent = the paper's
    # the explicit paper layout on the command line: the same bytes
    csv2 = tmp_path / "explicit.csv"
    r = _run("training.collect", "--n", "300", "--seed", "5", "--per-map", "150", "--out", str(csv2), "--no-progress",
             "--beams", "17", "--fov", "180", "--d-max", "500")
    assert r.returncode == 0 and csv2.read_bytes() == csv.read_bytes()
    common = ["--data", str(csv), "--epochs", "2", "--hidden", "8", "--visited-maps", "1", "--visited-starts", "1"]
    r = _run("training.train", "--preset", "paper", "--out-dir", str(tmp_path / "p"), "--n-samples", "300",
             "--no-progress", "--checkpoint-every", "0", *common)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "p" / "metrics.json").read_text())["weights_sha256"] == GOLDEN_PAPER_WEIGHTS
    r = _run("training.train", "--preset", "demo", "--goal-input", "goal", "--no-shield-rollouts", "--veto-weight", "0",
             "--veto-synth", "0", "--out-dir", str(tmp_path / "l"), "--maps", "2", "--dagger-maps", "1",
             "--rounds", "1", "--ft-epochs", "1", "--eval-maps", "2", "--eval-family-maps", "1", "--eval-families", "none",
             "--starts-per-map", "1", "--near-starts", "0", "--per-episode", "50", *common)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "l" / "metrics.json").read_text())["weights_sha256"] == GOLDEN_LOOP_WEIGHTS
    meta = {p.key: p.value for p in onnx.load(str(tmp_path / "l" / "policy.onnx")).metadata_props}
    assert SensorLayout.from_json(meta["sensor_layout"]) == PAPER_LAYOUT
    assert json.loads(meta["n_beams"]) == 17 and json.loads(meta["input_columns"])[:18] == list(FEATURE_COLUMNS)
