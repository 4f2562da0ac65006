"""training.visited: the closed-loop states that make train adds to the firmware's calibration."""
import numpy as np
import torch

from export.build import read_calib
from training.dataset import read_csv
from training.model import build_model, save_checkpoint
from training.visited import main, visited_states


def test_visited_states_are_distinct_closed_loop_observations():
    torch.manual_seed(0)
    net = build_model(seed=0).eval()
    X = visited_states(net, maps=1, starts=2, seed=3)
    assert X.ndim == 2 and X.shape[1] == 18 and len(X) > 0
    assert (X[:, :17] >= 0).all() and (X[:, :17] <= 500).all()
    np.testing.assert_array_equal(X, visited_states(net, maps=1, starts=2, seed=3))  # seeded
    assert not np.array_equal(X[:5], visited_states(net, maps=1, starts=2, seed=4)[:5])


def test_cli_writes_a_dataset_csv_that_export_reads_with_the_dataset(tmp_path):
    net = build_model(seed=0).eval()
    save_checkpoint(tmp_path / "p.pt", net, {})
    out = tmp_path / "visited.csv"
    assert main(["--model", str(tmp_path / "p.pt"), "--out", str(out), "--maps", "1", "--starts", "2",
                 "--no-progress"]) == 0
    d = read_csv(out)
    assert len(d.y) > 0
    both = read_calib(f"{out},{out}")
    assert both.shape == (2 * len(d.y), 18)
    np.testing.assert_allclose(both[: len(d.y)], d.X, atol=5e-4)
    assert main(["--model", str(tmp_path / "missing.pt"), "--out", str(out)]) == 2
