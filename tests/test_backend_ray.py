"""The Ray backend (world/backend.py, --backend ray) against the local one: a local Ray instance with two CPUs
gives the same bytes as the local backend with one and with two worker processes. Ray is an optional extra
of the package (make setup-ray), which `make test` installs; without it these tests fail and say so. The evaluation's
test runs in make test; the one of collect / DAgger / parity is slow-marked and .ci/run runs it explicitly."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from host_sim.evaluate import main

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_backend import POLICIES, _eval  # noqa: E402
from test_evaluate import _model  # noqa: E402

try:
    import ray
except ImportError as e:  # the extra is not installed: a failure that says how to add it
    ray, RAY_MISSING = None, f"not installed ({e}; `make setup-ray` adds the extra, `make test` runs it)"
else:
    RAY_MISSING = None


@pytest.fixture(scope="module")
def ray_cpus2():
    if ray is None:
        yield None
        return
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture
def on_ray(request, ray_cpus2):
    if ray_cpus2 is None:
        pytest.fail(f"ray: {RAY_MISSING}", pytrace=False)
    request.node.user_properties.append(("backend", "ray"))
    assert ray_cpus2.cluster_resources().get("CPU") == 2
    return ray_cpus2


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return _model(tmp_path_factory.mktemp("ray"), 1)[1]


def test_ray_evaluation_equals_the_local_backend(on_ray, tmp_path, model, capsys):
    local1, _ = _eval(tmp_path, model, "l1", "--shard-maps", "2", "--workers", "1")
    local2, _ = _eval(tmp_path, model, "l2", "--shard-maps", "2", "--workers", "2")
    capsys.readouterr()
    on, e = _eval(tmp_path, model, "ray", "--shard-maps", "2", "--backend", "ray", "--workers", "2",
                  "--shard-dir", str(tmp_path / "shards"))
    assert on == local1 == local2
    assert e["backend"]["kind"] == "ray" and e["backend"]["shards"] == {"total": 15, "done_before": 0, "computed": 15}
    assert "ray, local instance with 2 CPUs" in capsys.readouterr().out
    assert list(json.loads(on)["summary"]) == POLICIES.split(",")


@pytest.mark.slow  # about a minute; .ci/run runs it explicitly (-m slow) after make test
def test_ray_collect_dagger_and_parity_equal_the_local_backend(on_ray, tmp_path):
    """The other users of the backend on Ray: training.collect's maps, DAgger's sharded rollouts and evaluation,
    parity tier 3 (memoryless with its visited states, and short-memory with the lockstep check)."""
    import numpy as np

    from test_backend import check_dagger_runs, check_parity_runs, dagger_runs, parity_runs
    from training.collect import collect
    from world.backend import Backend

    local, on = (collect(500, seed=2, per_map=100, progress=False, backend=b) for b in (Backend(), Backend("ray", 2)))
    assert np.array_equal(local[0], on[0]) and np.array_equal(local[1], on[1])
    check_dagger_runs(*dagger_runs([Backend("local", 1), Backend("ray", 2)]))
    args = {k: _model(tmp_path, k)[1] for k in (0, 1)}
    check_parity_runs(parity_runs(args, [Backend("local", 1), Backend("ray", 2)]))
