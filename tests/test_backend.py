"""The parallel backend (world/backend.py) on the local processes: an evaluation gives the same metrics.json
bytes for 1 and 2 workers and any shard size (the per-robot policies), the shard store resumes a stopped sweep
without recomputing a shard, bad backend options exit 2 naming the value; the collision rate's
Clopper-Pearson interval (world.metrics) against its closed forms and scipy's exact binomial interval."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

from host_sim.evaluate import PolicyArgs, main
from host_sim.results import main as results_main
from world.backend import Backend, BackendError, ShardStore, run_shards
from world.metrics import clopper_pearson, rate_bound

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_evaluate import _model  # noqa: E402  (a seeded short-memory model, its ONNX and int8 C)

POLICIES = "expert,c-int8+shield,c-int8,c-int8+shield~sample,apf"


def _eval(tmp_path: Path, args: PolicyArgs, name: str, *extra: str) -> tuple[bytes, dict]:
    out = tmp_path / name
    assert main(["--n", "6", "--seed", "4", "--max-steps", "250", "--no-figures", "--policies", POLICIES,
                 "--model", str(args.model), "--firmware", str(args.firmware), "--out-dir", str(out), *extra]) == 0
    return (out / "metrics.json").read_bytes(), json.loads((out / "eval.json").read_text())


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return _model(tmp_path_factory.mktemp("backend"), 1)[1]


def test_local_workers_and_shard_sizes_give_the_same_bytes(tmp_path, model):
    one, e1 = _eval(tmp_path, model, "w1", "--workers", "1", "--shard-maps", "2")
    two, e2 = _eval(tmp_path, model, "w2", "--workers", "2", "--shard-maps", "2")
    big, e3 = _eval(tmp_path, model, "big", "--shard-maps", "50")  # one shard per policy: the whole batch at once
    assert one == two
    m, mb = json.loads(one), json.loads(big)
    assert (m.pop("shard_maps"), mb.pop("shard_maps")) == (2, 50) and m == mb
    assert m["format"] == "navpolicy-eval-metrics" and list(m["summary"]) == POLICIES.split(",")
    assert e1["backend"]["shards"] == {"total": 15, "done_before": 0, "computed": 15}
    assert e3["backend"]["shards"]["total"] == 5
    assert e2["backend"]["workers"] == 2 and e2["timing"]["expert"]["shards"] == 3
    assert m["summary"]["expert"]["all"]["success"] > 0.5  # episodes that do something
    # the merged episodes are the maps in order, and no timing figure is in metrics.json
    assert [e["label"] for e in m["episodes"]] == [e["label"] for e in e1["episodes"]]
    assert "us_per_decision" not in m["summary"]["expert"]["all"] and "us_per_decision" in e1["summary"]["expert"]["all"]
    for name in POLICIES.split(","):
        k = sum(e["results"][name]["status"] == "collision" for e in m["episodes"])
        assert m["collision"][name]["events"] == k and m["collision"][name]["trials"] == 6
        assert m["collision"][name]["ci"] == list(clopper_pearson(k, 6))
    # RESULTS.md's evaluation section lists them
    (tmp_path / "build").mkdir()
    (tmp_path / "w1").rename(tmp_path / "build" / "eval")
    assert results_main(["--build", str(tmp_path / "build"), "--out", str(tmp_path / "R.md")]) == 0
    text = (tmp_path / "R.md").read_text()
    c = m["collision"]["c-int8"]
    assert "95 % Clopper-Pearson" in text
    assert f"| c-int8 | {c['events']} | 6 | {100 * c['rate']:.1f}% | [{100 * c['ci'][0]:.3f}%, {100 * c['ci'][1]:.3f}%] |" in text


def test_a_stopped_sweep_resumes_without_recomputing(tmp_path, model, capsys):
    shards = tmp_path / "shards"
    full, _ = _eval(tmp_path, model, "a", "--shard-maps", "2", "--shard-dir", str(shards))
    files = sorted(shards.glob("*.npz"))
    assert len(files) == 15
    for f in files[::3]:  # 5 shards lost, as if the sweep had been killed before they finished
        f.unlink()
    (shards / ".deadbeef.123.tmp").write_bytes(b"half a shard")  # a write cut short is not a finished shard
    capsys.readouterr()
    again, e = _eval(tmp_path, model, "b", "--shard-maps", "2", "--shard-dir", str(shards), "--workers", "2")
    assert again == full
    assert e["backend"]["shards"] == {"total": 15, "done_before": 10, "computed": 5}
    assert "shards: 15 total, 10 done before, 5 computed now" in capsys.readouterr().out
    _, e = _eval(tmp_path, model, "c", "--shard-maps", "2", "--shard-dir", str(shards))
    assert e["backend"]["shards"] == {"total": 15, "done_before": 15, "computed": 0}
    # another setting is another shard: nothing reused
    _, e = _eval(tmp_path, model, "d", "--shard-maps", "2", "--shard-dir", str(shards), "--spin-window", "50")
    assert e["backend"]["shards"]["done_before"] == 0


def flaky_shard(payload: dict) -> dict:
    """A shard function for the tests: fails on the payload marked fail, else its square."""
    if payload.get("fail"):
        raise RuntimeError(f"shard {payload['i']} failed")
    return {"i": payload["i"], "sq": np.array([payload["i"] ** 2])}


def test_run_shards_keeps_what_finished_before_a_failure(tmp_path):
    store = ShardStore(tmp_path / "s")
    keys = [f"k{i}" for i in range(5)]
    with pytest.raises(RuntimeError, match="shard 3 failed"):
        run_shards(f"{__name__}:flaky_shard", [{"i": i, "fail": i == 3} for i in range(5)], keys=keys, store=store,
                   progress=False)
    assert sorted(p.stem for p in (tmp_path / "s").glob("*.npz")) == ["k0", "k1", "k2"]
    run = run_shards(f"{__name__}:flaky_shard", [{"i": i} for i in range(5)], keys=keys, store=store, progress=False)
    assert run.counts == {"total": 5, "done_before": 3, "computed": 2}
    assert [r["i"] for r in run.results] == [0, 1, 2, 3, 4] and [int(r["sq"][0]) for r in run.results] == [0, 1, 4, 9, 16]


def test_shard_store_round_trip_and_bad_input(tmp_path):
    st = ShardStore(tmp_path)
    res = {"a": np.arange(6, dtype=np.int16).reshape(2, 3), "rows": [{"s": "ok", "x": 1.5, "n": None}], "t": (1, 2)}
    st.save("k", res)
    back = st.load("k")
    assert back["a"].dtype == np.int16 and np.array_equal(back["a"], res["a"]) and back["rows"] == res["rows"]
    assert back["t"] == [1, 2]  # JSON: what a fresh shard gives too (world.backend.normalize)
    with pytest.raises(BackendError, match="plain file name"):
        st.path("../x")
    with pytest.raises(BackendError, match="object arrays"):
        st.save("o", {"a": np.array([None, 1], dtype=object)})
    with pytest.raises(BackendError, match="one unique key per shard"):
        run_shards(f"{__name__}:flaky_shard", [{"i": 0}, {"i": 1}], keys=["a", "a"], store=st, progress=False)


@pytest.mark.parametrize("argv, msg", [
    (["--workers", "0"], "workers 0"),
    (["--backend", "dask"], "invalid choice: 'dask'"),
    (["--ray-address", "auto"], "ray address 'auto' given with backend 'local'"),
    (["--shard-maps", "0"], "--shard-maps 0"),
])
def test_bad_backend_options_exit_2_naming_the_value(argv, msg, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--n", "1", "--policies", "apf", *argv])
    assert e.value.code == 2 and msg in capsys.readouterr().err
    with pytest.raises(BackendError):
        Backend("local", 1, "auto")


def test_backend_ray_without_the_extra_exits_2_saying_how_to_install(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError, as without the extra
    with pytest.raises(SystemExit) as e:
        main(["--n", "1", "--policies", "apf", "--backend", "ray"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "ray is not installed" in err and "make setup-ray" in err


def test_clopper_pearson_closed_forms_and_scipy():
    for n in (1, 7, 60, 1000):
        lo, hi = clopper_pearson(0, n)
        assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / n), rel=1e-9)
        lo, hi = clopper_pearson(n, n)
        assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / n), rel=1e-9)
        assert rate_bound(0, n)["upper"] == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)  # one-sided 95 %
        for k in sorted({1, n // 3, n - 1}):
            if 0 < k < n:
                r = binomtest(k, n).proportion_ci(0.95, method="exact")
                assert clopper_pearson(k, n) == pytest.approx((r.low, r.high), rel=1e-7)
    with pytest.raises(ValueError, match="k=5, n=3"):
        clopper_pearson(5, 3)


# ----------------------------------------------------------------------------- the other users of the backend

def _same_rows(a, b):
    for f in ("X", "y", "poses", "world_index", "prev_actions"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.status == b.status and len(a.paths) == len(b.paths)
    assert all(i == j and np.array_equal(p, q) for (i, p), (j, q) in zip(a.paths, b.paths))


def dagger_runs(backends):
    """training.dagger with each backend: the sharded rollouts (learner and teacher) and the sharded evaluation."""
    import torch

    from training.dagger import TeacherConfig, evaluate as dg_evaluate, mixed_worlds, parse_map_mix, sharded_rows
    from training.model import ModelConfig, TorchPolicy, build_model
    from world.world import RobotConfig

    torch.set_num_threads(1)
    worlds = mixed_worlds(3, 11, parse_map_mix("random:1,U:1"), RobotConfig())
    net = build_model(ModelConfig(n_prev=1, hidden=(8,)), seed=0)
    kw = dict(teacher=TeacherConfig(), starts_per_map=2, per_episode=20, max_steps=50, near_per_map=1)
    out = []
    for b in backends:
        learner = sharded_rows(worlds, TorchPolicy(net), 5, b, **kw)
        teacher = sharded_rows(worlds, None, 5, b, noise=0.2, **kw)
        ev = dg_evaluate(worlds, TorchPolicy(net), RobotConfig(max_steps=60), keep_paths=True, backend=b)
        out.append((learner, teacher, ev))
    seq = dg_evaluate(worlds, TorchPolicy(net), RobotConfig(max_steps=60), keep_paths=True)
    return out, seq


def check_dagger_runs(out, seq):
    base = out[0]
    assert len(base[0].y) > 0 and len(base[1].y) > 0 and sorted(set(base[0].world_index)) == [0, 1, 2]
    for learner, teacher, ev in out[1:]:
        _same_rows(learner, base[0])
        _same_rows(teacher, base[1])
        assert {k: v for k, v in ev.items() if k != "paths"} == {k: v for k, v in base[2].items() if k != "paths"}
    # the sharded evaluation equals the sequential one (every map's episode is independent)
    assert {k: v for k, v in base[2].items() if k != "paths"} == {k: v for k, v in seq.items() if k != "paths"}
    assert all(np.array_equal(p, q) for p, q in zip(base[2]["paths"], seq["paths"]))


def test_dagger_rollouts_and_evaluation_are_the_same_for_1_and_2_workers():
    check_dagger_runs(*dagger_runs([Backend("local", 1), Backend("local", 2)]))


def parity_runs(args_by_k, backends):
    """host_sim.parity tier 3 (memoryless with its visited states, and short-memory) with each backend."""
    from host_sim.parity import FloatModel, tier3
    from host_sim.binding import Policy

    out = []
    for b in backends:
        row = {}
        for k, args in args_by_k.items():
            pol = Policy(args.firmware / "int8")
            fm = FloatModel(args.model.with_suffix(".onnx"), pol.qm)
            visited = args.model.parent / f"visited-{b.kind}{b.workers}.csv" if k == 0 else None
            r = tier3(pol, fm, 11, 3, visited, backend=b)  # two worlds: 10 + 1 episodes
            r.pop("seconds", None)
            assert (r.pop("visited_csv", None) is not None) == (k == 0)
            row[k] = (r, visited.read_bytes() if visited else None)
        out.append(row)
    return out


def check_parity_runs(out):
    for k, (r, v) in out[0].items():
        assert r["episodes"] == 11 and r["worlds"] == 2, r
        if k:
            assert r["lockstep"]["mismatches"] == 0 and r["lockstep"]["decisions"] > 0
        else:
            assert v and v.count(b"\n") > 1
    for row in out[1:]:
        assert row == out[0]


def test_parity_tier3_is_the_same_for_1_and_2_workers(tmp_path):
    args = {0: _model(tmp_path, 0)[1]}  # the memoryless path (+ visited states); tests/test_backend_ray.py: both
    check_parity_runs(parity_runs(args, [Backend("local", 1), Backend("local", 2)]))


def test_dagger_rounds_on_the_backend_give_the_same_model_for_1_and_2_workers():
    """LoopSettings(backend=): the rounds' rollouts sharded per map, the evaluations in shards; the
    selected model's weights are the same bytes for 1 and 2 workers."""
    import torch

    from training.dagger import LoopSettings, TeacherConfig, dagger_rounds, finetune, noisy_expert_rollouts
    from training.model import ModelConfig, build_model, weights_sha256
    from world.generate import generate_world
    from world.world import RobotConfig

    torch.set_num_threads(1)
    worlds = [("random", generate_world(s)) for s in (3, 4)]
    d = noisy_expert_rollouts(worlds, np.random.default_rng(0), 0.15, starts_per_map=2, per_episode=20, max_steps=50)
    test = np.random.default_rng(1).random(len(d.y)) < 0.1
    model = finetune(build_model(ModelConfig(n_prev=1, hidden=(8,)), seed=0), d.features(1)[~test], d.y[~test], 1)
    runs = []
    for b in (Backend("local", 1), Backend("local", 2)):
        s = LoopSettings(rounds=1, maps_per_round=2, starts_per_map=2, near_starts=1, per_episode=20, max_steps=50,
                         teacher=TeacherConfig(), ft_epochs=1, select="last", backend=b)
        res = dagger_rounds(model, d, test, s, np.random.default_rng(2), worlds, RobotConfig(max_steps=50),
                            log=lambda m: None)
        runs.append((weights_sha256(res.model), res.data.y.tolist(), [h["eval"] for h in res.history]))
    assert runs[0] == runs[1] and runs[0][1] != d.y.tolist()
