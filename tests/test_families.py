"""Map families (world.families): seeded, solvable, parameters in range, suites apart from training maps."""
from __future__ import annotations

import numpy as np
import pytest

from world.expert import Expert
from world.families import (FAMILIES, KINDS, TRAINING_KINDS, DenseConfig, FamilyError, FenceConfig, family_config,
                            make_family_suite, make_family_world, make_kind_world, make_training_world, parse_families)
from world.maps import load_map, save_map
from world.sim import rollout
from world.world import RobotConfig, clearance
from training.dagger import MAP_KINDS, mixed_worlds, parse_map_mix

ROBOT = RobotConfig()


def _same(a, b) -> bool:
    return (np.array_equal(a.circles, b.circles) and len(a.polygons) == len(b.polygons)
            and all(np.array_equal(p, q) for p, q in zip(a.polygons, b.polygons))
            and np.array_equal(a.start, b.start) and np.array_equal(a.goal, b.goal))


@pytest.mark.parametrize("family", FAMILIES)
def test_family_maps_are_solvable_by_the_expert_and_free_at_the_endpoints(family):
    suite = make_family_suite([family], 3, seed=11)
    assert [f for f, _, _ in suite] == [family] * 3 and [i["index"] for _, _, i in suite] == [0, 1, 2]
    for _, w, info in suite:
        assert info["family"] == family
        assert np.all(clearance(w, np.stack([w.start[:2], w.goal])) > ROBOT.radius)
        r = rollout(w, Expert(w, ROBOT, safety=3.0), ROBOT)
        assert r["status"] == "success", (family, info)


@pytest.mark.parametrize("family", FAMILIES)
def test_same_seed_same_map_other_seed_other_map(family):
    a = make_family_world(family, np.random.default_rng(5))[0]
    b = make_family_world(family, np.random.default_rng(5))[0]
    c = make_family_world(family, np.random.default_rng(6))[0]
    assert _same(a, b) and not _same(a, c)


def test_pillar_gaps_and_radii_in_their_ranges():
    cfg = family_config("pillars")
    layouts = set()
    for i in range(12):
        w, info = make_family_world("pillars", np.random.default_rng(i))
        layouts.add(info["layout"])
        assert cfg.gap_diameters[0] * 24 <= info["gap_px"] <= cfg.gap_diameters[1] * 24
        assert np.all((w.circles[:, 2] >= cfg.pillar_radius[0]) & (w.circles[:, 2] <= cfg.pillar_radius[1]))
        assert info["n_pillars"] == len(w.circles) > 10
    assert layouts == set(cfg.layouts)


def test_maze_has_dead_ends():
    # a perfect maze (loops 0) over an nx x ny grid has nx*ny - 1 open passages: some cells have one exit
    from world.families import _maze_walls
    vert, horz = _maze_walls(6, 5, np.random.default_rng(0), 0.0)
    assert (~vert).sum() + (~horz).sum() == 6 * 5 - 1
    exits = np.zeros((6, 5), dtype=int)
    exits[:-1] += ~vert
    exits[1:] += ~vert
    exits[:, :-1] += ~horz
    exits[:, 1:] += ~horz
    assert (exits == 1).sum() >= 2 and exits.min() >= 1


def test_family_suite_is_not_a_training_map():
    ev = make_family_suite(["maze"], 4, seed=0)
    tr = mixed_worlds(4, 0, parse_map_mix("maze:1"), ROBOT)
    assert all(not _same(e, t) for _, e, _ in ev for _, t in tr)


def test_dense_kind_packs_narrow_gaps_and_the_expert_solves_it():
    cfg = DenseConfig()
    for i in range(3):
        w, info = make_kind_world("dense", np.random.default_rng([8, i]))
        assert info["kind"] == "dense" and cfg.gap_diameters[0] * 24 <= info["gap_px"] <= cfg.gap_diameters[1] * 24
        assert info["n_obstacles"] == len(w.circles) + len(w.polygons) > 80
        # circles keep the drawn gap between their surfaces, and some pair is within 20 % of it (a packed field)
        c = w.circles
        d = np.hypot(*(c[:, None, :2] - c[None, :, :2]).transpose(2, 0, 1)) - c[:, None, 2] - c[None, :, 2]
        d = d[~np.eye(len(c), dtype=bool)]
        assert d.min() >= info["gap_px"] - 1e-9 and d.min() <= 1.2 * info["gap_px"], (i, d.min(), info)
        assert np.hypot(*(w.start[:2] - w.goal)) >= cfg.min_start_goal
        assert np.all(clearance(w, np.stack([w.start[:2], w.goal])) > ROBOT.radius + cfg.clear / 2)
        assert rollout(w, Expert(w, ROBOT, safety=3.0), ROBOT)["status"] == "success", info
    a, b = (make_training_world("dense", np.random.default_rng(4))[0] for _ in range(2))
    assert _same(a, b) and not _same(a, make_training_world("dense", np.random.default_rng(5))[0])
    with pytest.raises(FamilyError, match="'pillars'.*dense"):
        make_training_world("pillars", np.random.default_rng(0))
    # a training kind: in the mixes, never an evaluation family
    assert set(TRAINING_KINDS) <= set(MAP_KINDS) and not set(TRAINING_KINDS) & set(FAMILIES)
    assert [k for k, _ in mixed_worlds(3, 0, parse_map_mix("dense:1,maze:2"), ROBOT)] == ["dense", "maze", "maze"]


def test_fence_kind_has_see_through_slits_the_robot_cannot_pass_and_the_expert_solves_it():
    cfg = FenceConfig()
    for i in range(3):
        w, info = make_kind_world("fence", np.random.default_rng([9, i]))
        assert info["kind"] == "fence" and cfg.fences[0] <= info["fences"] == len(info["slit_px"]) <= cfg.fences[1]
        assert all(cfg.slit_diameters[0] * 24 <= x <= cfg.slit_diameters[1] * 24 for x in info["slit_px"]), info
        c = w.circles
        assert len(c) == info["n_posts"] > 30 and not w.polygons
        assert np.all((c[:, 2] >= cfg.post_radius[0]) & (c[:, 2] <= cfg.post_radius[1]))
        # most posts have a neighbour closer than the robot's diameter: slits the beams see through, closed
        d = np.hypot(*(c[:, None, :2] - c[None, :, :2]).transpose(2, 0, 1)) - c[:, None, 2] - c[None, :, 2]
        np.fill_diagonal(d, np.inf)
        assert (d.min(axis=1) < 2 * ROBOT.radius).mean() > 0.75, (i, info)
        assert rollout(w, Expert(w, ROBOT, safety=3.0), ROBOT)["status"] == "success", info
    a, b = (make_training_world("fence", np.random.default_rng(4))[0] for _ in range(2))
    assert _same(a, b) and not _same(a, make_training_world("fence", np.random.default_rng(5))[0])
    assert [k for k, _ in mixed_worlds(3, 0, parse_map_mix("fence:2,dense:1"), ROBOT)] == ["fence", "fence", "dense"]


def test_family_maps_round_trip_through_map_files(tmp_path):
    for f in FAMILIES:
        w, info = make_family_world(f, np.random.default_rng(3))
        assert _same(load_map(save_map(tmp_path / f"{f}.json", w, meta=info)).world, w)


def test_names_and_errors():
    assert parse_families("all") == list(FAMILIES) and parse_families("maze, office") == ["maze", "office"]
    with pytest.raises(FamilyError, match="'forest'.*pillars"):
        parse_families("maze,forest")
    with pytest.raises(FamilyError, match="no family"):
        parse_families(" , ")
    with pytest.raises(FamilyError, match="unknown map kind 'x'"):
        make_kind_world("x", np.random.default_rng(0))
    assert set(FAMILIES) <= set(MAP_KINDS) and set(KINDS) == set(MAP_KINDS)
    # the seed stream of the kinds that existed before the families did not move
    assert MAP_KINDS[:7] == ("random", "open", "cluttered", "traps", "U", "L", "passage")
    assert MAP_KINDS[7:12] == FAMILIES and MAP_KINDS[12:] == TRAINING_KINDS


@pytest.mark.parametrize("family", FAMILIES)
def test_every_parameter_draw_builds_a_map(family):
    # the generators alone (no solvability check), over many seeds: every drawn parameter set is usable
    from world.families import _GENERATORS
    gen, cfg = _GENERATORS[family]
    for i in range(300):
        w, info = gen(np.random.default_rng([99, i]), ROBOT, cfg)
        assert 0 <= w.start[0] <= w.width and 0 <= w.goal[1] <= w.height, (family, i, info)
