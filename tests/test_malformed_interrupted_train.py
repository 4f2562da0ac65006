"""An interrupted training run resumes from its last checkpoint with the same result as an
uninterrupted run (issue 8), bit for bit, in-process (an exception at a chosen epoch) and through
the CLI (SIGKILL, then `python -m training.train ... --resume`)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parent.parent
import training.train as tt
from training.dataset import Dataset, write_csv
from training.model import load_checkpoint, weights_sha256


def _data(n=400, seed=0) -> Dataset:
    rng = np.random.default_rng(seed)
    X = np.concatenate([rng.uniform(0, 500, (n, 17)), rng.uniform(-179, 180, (n, 1))], axis=1).astype(np.float32)
    y = np.where(X[:, 17] > 15, 1, np.where(X[:, 17] < -15, 2, 0)).astype(np.int64)
    return Dataset(X, y)


CFG = replace(tt.PRESETS["bc"], epochs=8, patience=0, hidden=(16, 8), batch_size=32)


class _Killed(Exception):
    pass


@pytest.mark.parametrize("kill_epoch,every", [(5, 1), (7, 3)])
def test_resume_equals_uninterrupted(tmp_path, monkeypatch, kill_epoch, every):
    data = _data()
    ref = tt.train(CFG, data, seed=3, progress=False)
    state = tmp_path / "train_state.pt"
    real_accuracy, calls = tt.accuracy, {"n": 0}

    def dying_accuracy(*a, **k):  # 3 calls per epoch (train, test, val): die inside epoch kill_epoch
        calls["n"] += 1
        if calls["n"] == 3 * (kill_epoch - 1) + 2:
            raise _Killed()
        return real_accuracy(*a, **k)

    monkeypatch.setattr(tt, "accuracy", dying_accuracy)
    with pytest.raises(_Killed):
        tt.train(CFG, data, seed=3, progress=False, state_path=state, checkpoint_every=every)
    monkeypatch.setattr(tt, "accuracy", real_accuracy)
    assert state.is_file()
    res = tt.train(CFG, data, seed=3, progress=False, state_path=state, checkpoint_every=every, resume=True)
    assert weights_sha256(res.model) == weights_sha256(ref.model)
    assert res.history == ref.history and res.summary["selected_epoch"] == ref.summary["selected_epoch"]


def test_resume_refuses_another_runs_state(tmp_path):
    data = _data()
    state = tmp_path / "train_state.pt"
    tt.train(replace(CFG, epochs=4), data, seed=1, progress=False, state_path=state, checkpoint_every=1)
    assert state.is_file()  # last checkpoint (epoch 3) kept: train() itself does not delete it
    with pytest.raises(tt.TrainError, match="another run"):
        tt.train(replace(CFG, epochs=4), data, seed=2, progress=False, state_path=state, checkpoint_every=1, resume=True)


@pytest.mark.slow  # three torch processes: make test-slow
def test_cli_sigkill_then_resume(tmp_path):
    data = _data(600)
    csv = write_csv(tmp_path / "d.csv", data.X, data.y)
    args = ["--preset", "bc", "--data", str(csv), "--epochs", "40", "--visited-maps", "1", "--visited-starts", "1", "--hidden", "16,8", "--patience", "0", "--batch-size", "32",
            "--no-progress", "--checkpoint-every", "2", "--seed", "5"]
    env = dict(os.environ, PYTHONHASHSEED="0")
    ref = subprocess.run([sys.executable, "-m", "training.train", *args, "--out-dir", str(tmp_path / "ref")],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert ref.returncode == 0, ref.stderr[-2000:]
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "training.train", *args, "--out-dir", str(out)], cwd=REPO, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    state = out / "train_state.pt"
    deadline = time.monotonic() + 240
    while p.poll() is None and not state.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert p.poll() is None, "the run ended before its first training state appeared (2 of 40 epochs)"
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (out / "policy.pt").exists()
    r = subprocess.run([sys.executable, "-m", "training.train", *args, "--out-dir", str(out), "--resume"], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    m_ref, _ = load_checkpoint(tmp_path / "ref" / "policy.pt")
    m_run, _ = load_checkpoint(out / "policy.pt")
    assert weights_sha256(m_run) == weights_sha256(m_ref)
    assert not state.exists(), "train_state.pt should be removed once the run completed"
    torch.set_num_threads(1)


@pytest.mark.parametrize("kind", ["garbage", "truncated", "foreign-dict"])
def test_corrupt_state_is_a_message(tmp_path, kind):
    """A train_state.pt that torch cannot read (or that lacks fields) ends in a TrainError naming the
    file and the way out, not in torch's traceback (before: UnpicklingError / EOFError / KeyError)."""
    data = _data()
    state = tmp_path / "train_state.pt"
    if kind == "garbage":
        state.write_bytes(b"\x00not a torch file\xff" * 7)
    elif kind == "truncated":
        tt.train(replace(CFG, epochs=3), data, seed=1, progress=False, state_path=state, checkpoint_every=1)
        state.write_bytes(state.read_bytes()[: state.stat().st_size // 2])
    else:  # a readable dict with this run's identity but not the fields of a state
        split = tt.make_split(len(data), CFG, 1)
        torch.save({"identity": tt._run_identity(CFG, data, 1, split)}, state)
    with pytest.raises(tt.TrainError, match="not a readable training state") as e:
        tt.train(CFG, data, seed=1, progress=False, state_path=state, checkpoint_every=1, resume=True)
    assert str(state) in str(e.value) and "without --resume" in str(e.value)


def test_cli_corrupt_state_exit_2(tmp_path, capsys):
    csv = write_csv(tmp_path / "d.csv", *(lambda d: (d.X, d.y))(_data(200)))
    out = tmp_path / "run"
    out.mkdir()
    (out / "train_state.pt").write_bytes(b"PK\x03\x04 half a zip")
    rc = tt.main(["--preset", "bc", "--data", str(csv), "--out-dir", str(out), "--epochs", "2", "--hidden", "8",
                  "--batch-size", "32", "--no-progress", "--checkpoint-every", "1", "--resume"])
    err = capsys.readouterr().err
    assert rc == 2 and "train_state.pt: not a readable training state" in err and "Traceback" not in err


def test_stale_temp_of_a_killed_writer_is_removed(tmp_path):
    """A SIGKILL during torch.save leaves `.train_state.pt.tmp<pid>` (0 bytes or partial): the next
    run of the folder removes it when that pid is gone, and keeps a live writer's file."""
    data = _data()
    state = tmp_path / "train_state.pt"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".train_state.pt.tmp{dead.pid}"
    stale.write_bytes(b"")
    live = tmp_path / f".train_state.pt.tmp{os.getppid()}"
    live.write_bytes(b"")
    other = tmp_path / ".train_state.pt.tmpXYZ"  # not a pid: not ours to delete
    other.write_bytes(b"")
    tt.train(replace(CFG, epochs=2), data, seed=1, progress=False, state_path=state, checkpoint_every=1)
    assert not stale.exists() and live.exists() and other.exists()


def test_cli_killed_during_state_write_leaves_nothing_after_resume(tmp_path):
    """The CLI path: a real process SIGKILLed while it writes the state; the resumed run ends with
    no temp file in the folder."""
    csv = write_csv(tmp_path / "d.csv", *(lambda d: (d.X, d.y))(_data(200)))
    out = tmp_path / "run"
    out.mkdir()
    code = ("import os, signal, training.train as tt\n"
            "real = tt.torch.save\n"
            "def save(obj, f, *a, **k):\n"
            "    open(f, 'wb').close()\n"  # the file exists, empty, as torch.save opens it first
            "    os.kill(os.getpid(), signal.SIGKILL)\n"
            "tt.torch.save = save\n"
            f"tt.main(['--preset', 'bc', '--data', {str(csv)!r}, '--out-dir', {str(out)!r}, '--epochs', '3',"
            " '--hidden', '8', '--batch-size', '32', '--no-progress', '--checkpoint-every', '1',"
            " '--visited-maps', '1', '--visited-starts', '1'])\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
    left = sorted(f.name for f in out.iterdir())
    assert len(left) == 1 and left[0].startswith(".train_state.pt.tmp"), left  # the 0-byte file of the killed run
    rc = tt.main(["--preset", "bc", "--data", str(csv), "--out-dir", str(out), "--epochs", "3", "--hidden", "8",
                  "--batch-size", "32", "--no-progress", "--checkpoint-every", "1", "--resume",
                  "--visited-maps", "1", "--visited-starts", "1"])
    assert rc == 0
    assert not [f for f in out.iterdir() if ".tmp" in f.name]


def test_one_class_dataset_warns(tmp_path, capsys):
    d = _data(200)
    one = type(d)(d.X, np.zeros_like(d.y))
    csv = write_csv(tmp_path / "one.csv", one.X, one.y)
    rc = tt.main(["--preset", "bc", "--data", str(csv), "--out-dir", str(tmp_path / "m"), "--epochs", "1",
                  "--hidden", "8", "--batch-size", "32", "--no-progress", "--visited-maps", "1", "--visited-starts", "1"])
    err = capsys.readouterr().err
    assert rc == 0
    assert "warning" in err and "no row of class left, right" in err and str(csv) in err
    assert tt.warn_missing_classes(d, csv) == []
