"""The one trainer: train the policy network, export it to ONNX, record the states it visits.

    python -m training.train --preset default --data build/data/expert.csv --seed 0 --out-dir build/model
    python -m training.train --preset paper   --data build/data/expert.csv --seed 0 --out-dir build/model-paper
    python -m training.train --preset demo    --data build/data/expert.csv --seed 0 --out-dir build/demo/model

Presets (`--help` lists every value; an explicit option overrides one):
    default  the deployable policy: PolicyNet(ModelConfig(n_prev=1)), trained in closed loop
             (training.dagger): the memory-aware teacher's noisy rollouts on the map mix
             training.dagger.DEFAULT_MAP_MIX (random maps, the cluttered and trap tiers, U cups and
             the five map families of world.families) with near starts, then DAgger rounds (the net
             drives, the teacher labels, aggregate, fine-tune), each round evaluated on the validation
             suite make_suite(eval_maps, eval_seed) + eval_family_maps maps of each family of the
             mix (seed eval_seed) with the deployed shield (world.shield.DEFAULT_SHIELD),
             the best round kept. phi / goal_dist of every rollout point at the route subgoal
             on the known map (goal_input "route": the robot has a map and a global planner that
             feeds it its next waypoint; --goal-input goal: toward the map's goal, the paper's task).
             The learner drives through the shield, and the shield's veto is taught to the network
             (veto_weight 2 on the real rows, veto_synth 0.5 synthetic vetoed rows per real row);
             8 DAgger rounds.
             The dataset (--data) is not trained on; the model's accuracy on it (no history) is reported.
    demo     the same at demo size (few maps, 2 rounds), without the veto lever (--veto-weight,
             --veto-synth, --shield-rollouts): minutes on one core.
    paper    Algorithm 1 exactly (section 5.1): k = 0, 800 rows drawn from --data, 640 train /
             160 test, Adam lr 8e-4, batch 10 cut once, loss summed over the batch, 1000 epochs.
    bc       Algorithm 1 on all rows of --data (k = 0; 80/20 train/test, 10 % of train for early
             stopping, batch 64 reshuffled, Adam 2e-3 cosine): a quick behaviour-cloned model.

Writes to --out-dir (every preset):
    policy.pt     training.model checkpoint (one format for every n_prev; + train config, seed, data hash,
                  the test rows' indices, the deployed shield if any)
    policy.onnx   training.onnx_export (same metadata for every n_prev), checked against torch with
                  onnxruntime on test.csv (argmax on every row, probs to 1e-5)
    test.csv      the held-out rows (dataset format; memory columns for n_prev > 0) + test.json
    visited.csv   training.visited: the closed-loop states of the shipped policy (+ its shield), in the
                  CSV that python -m export --calib reads for that n_prev
    metrics.json  accuracies, figures per epoch or per round, the ONNX check, seconds, seed, hashes
    accuracy.png  (paper, bc) train / test accuracy per epoch (Figure 6); split.json: the row split
    iterations.png (default, demo) success / spinning / collisions per DAgger round
Deterministic: the same seed and data give the same policy.pt and policy.onnx bytes; `python -m
training.train` pins its CPU code paths first (training/determinism.py), so an AVX2 and an AVX-512
CPU run the same kernels; torch runs single-threaded unless --threads says otherwise.
"""
from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from world.backend import Backend, add_backend_args, backend_from_args
from world.config import LABELS, N_ACTIONS, PAPER_LAYOUT, SensorLayout
from world.fileio import atomic_write_text, sha256_file
from world.shield import DEFAULT_SHIELD
from world.sim import GOAL_INPUTS
from world.world import RobotConfig
from world.families import FAMILIES, FamilyError, parse_families
from training import dagger as dg
from training.dataset import Dataset, read_csv, write_csv
from training.model import (ACTIVATIONS, MAX_PREV, PAPER_HIDDEN, ModelConfig, PolicyNet, TorchPolicy, build_model,
                            load_checkpoint, memory_features, save_checkpoint, weights_sha256)
from training.onnx_export import export as onnx_export
from training.visited import write_visited

SPLIT_FORMAT_VERSION = 1


class TrainError(ValueError):
    """A training configuration or input that cannot be used; the message names the value."""


@dataclass(frozen=True)
class TrainConfig:
    preset: str = "bc"
    n_samples: int | None = None  # rows used from the dataset; None = all
    subset: str = "first"  # how n_samples rows are chosen: "first" rows, or a seeded "random" draw
    train_fraction: float = 0.8  # share of the used rows in train(+val); the rest is the test set
    val_fraction: float = 0.0  # share of train carved out for validation (early stopping); 0 = none
    lr: float = 8e-4
    batch_size: int = 10
    epochs: int = 1000  # maximum epochs
    reshuffle: bool = False  # False: batches cut once (Algorithm 1 step 3); True: new order each epoch
    lr_schedule: str = "constant"  # "constant" or "cosine" (to 0 over `epochs`)
    patience: int = 0  # stop after this many epochs without a better val accuracy; 0 = never
    weight_decay: float = 0.0
    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: str = "rrelu"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.subset not in ("first", "random"):
            raise TrainError(f"subset {self.subset!r}: use 'first' or 'random'")
        if self.lr_schedule not in ("constant", "cosine"):
            raise TrainError(f"lr_schedule {self.lr_schedule!r}: use 'constant' or 'cosine'")
        if not 0.0 < self.train_fraction < 1.0:
            raise TrainError(f"train_fraction {self.train_fraction} must be in (0, 1)")
        if not 0.0 <= self.val_fraction < 1.0:
            raise TrainError(f"val_fraction {self.val_fraction} must be in [0, 1)")
        if self.batch_size < 1 or self.epochs < 1 or self.lr <= 0:
            raise TrainError(f"batch_size={self.batch_size}, epochs={self.epochs}, lr={self.lr}: all must be > 0")
        if self.n_samples is not None and self.n_samples < 10:
            raise TrainError(f"n_samples={self.n_samples}: need at least 10 rows")
        if self.patience < 0:
            raise TrainError(f"patience={self.patience} must be >= 0")
        if self.patience and self.val_fraction == 0.0:
            raise TrainError("patience (early stopping) needs a validation split: set val_fraction > 0")
        if self.activation not in ACTIVATIONS:
            raise TrainError(f"activation {self.activation!r}: use one of {', '.join(ACTIVATIONS)}")

    def model_config(self, layout: SensorLayout = PAPER_LAYOUT) -> ModelConfig:
        return ModelConfig(hidden=self.hidden, activation=self.activation, layout=layout)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


# The supervised presets (Algorithm 1 on the dataset). `paper` is section 5.1 literally.
PRESETS: dict[str, TrainConfig] = {
    # 800 rows drawn at random (seeded) from the whole file -- training.collect writes the
    # rows map by map (500 per map), so the first 800 rows would be only 2 maps --, 640
    # random train / 160 test, Adam lr 0.0008, batch 10 cut once, 1000 epochs, last epoch kept.
    "paper": TrainConfig(
        preset="paper", n_samples=800, subset="random", train_fraction=0.8, val_fraction=0.0,
        lr=8e-4, batch_size=10, epochs=1000, reshuffle=False, lr_schedule="constant", patience=0,
    ),
    # All rows, 80/20 train/test; 10% of train held out as validation to pick the best epoch
    # and to stop early; batch 64 reshuffled every epoch, Adam lr 0.002 with cosine decay.
    # Numbers behind the choice: training/README.md, "Model and training".
    "bc": TrainConfig(
        preset="bc", n_samples=None, subset="first", train_fraction=0.8, val_fraction=0.1,
        lr=2e-3, batch_size=64, epochs=120, reshuffle=True, lr_schedule="cosine", patience=25,
    ),
}


@dataclass
class Split:
    """Row indices into the dataset (0-based data rows). `train` is in batch order."""

    used: np.ndarray
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray

    def to_dict(self) -> dict[str, list[int]]:
        return {k: [int(i) for i in getattr(self, k)] for k in ("train", "val", "test")}


def make_split(n_rows: int, cfg: TrainConfig, seed: int) -> Split:
    """Deterministic for (n_rows, cfg, seed): subset -> random train/test -> val carved from train."""
    rng = np.random.default_rng(seed)
    n = n_rows if cfg.n_samples is None else cfg.n_samples
    if n > n_rows:
        raise TrainError(f"preset {cfg.preset!r} wants n_samples={n} rows, the dataset has only {n_rows}")
    used = np.arange(n) if cfg.subset == "first" else np.sort(rng.choice(n_rows, size=n, replace=False))
    perm = used[rng.permutation(n)]
    n_train = int(round(cfg.train_fraction * n))
    n_val = int(round(cfg.val_fraction * n_train))
    if n_train - n_val < cfg.batch_size:
        raise TrainError(f"{n_train - n_val} training rows are fewer than one batch of {cfg.batch_size}")
    if n - n_train < 1:
        raise TrainError(f"no test rows left from {n} rows with train_fraction={cfg.train_fraction}")
    train_all, test = perm[:n_train], np.sort(perm[n_train:])
    val, train = np.sort(train_all[:n_val]), train_all[n_val:]
    return Split(used=used, train=train, val=val, test=test)


def accuracy(model: PolicyNet, X: torch.Tensor, y: torch.Tensor) -> tuple[float | None, float | None]:
    """-> (accuracy by argmax, eq. 16-17; mean cross entropy per sample). Eval mode, no grad. None if no rows."""
    if len(y) == 0:
        return None, None
    with torch.no_grad():
        logits = model(X)
        acc = (logits.argmax(dim=1) == y).double().mean().item()
        loss = F.cross_entropy(logits, y, reduction="mean").item()
    return acc, loss


def confusion(model: PolicyNet, X: torch.Tensor, y: torch.Tensor) -> list[list[int]]:
    """Confusion matrix [true][predicted] in LABELS order."""
    with torch.no_grad():
        pred = model(X).argmax(dim=1).numpy()
    m = np.zeros((N_ACTIONS, N_ACTIONS), dtype=np.int64)
    np.add.at(m, (y.numpy(), pred), 1)
    return m.tolist()


@dataclass
class TrainResult:
    model: PolicyNet
    split: Split
    history: dict[str, list[float]]
    summary: dict[str, Any]
    config: TrainConfig
    seed: int
    seconds: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


def _run_identity(cfg: TrainConfig, data: Dataset, seed: int, split: Split) -> str:
    """Hash of what determines a run (config, seed, split, data bytes): a resume state must match it."""
    h = hashlib.sha256(json.dumps({"cfg": cfg.to_dict(), "seed": seed, "split": split.to_dict()}, sort_keys=True).encode())
    h.update(np.ascontiguousarray(data.X, dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(data.y, dtype=np.int64).tobytes())
    return h.hexdigest()


def train(cfg: TrainConfig, data: Dataset, seed: int = 0, progress: bool = True, threads: int = 1,
          split: Split | None = None, state_path: str | Path | None = None, checkpoint_every: int = 0,
          resume: bool = False) -> TrainResult:
    """Run Algorithm 1 on `data` with `cfg`. Returns the model (eval mode, best/last epoch) and the figures.

    `split` (default: make_split(len(data), cfg, seed)) fixes the rows of train / val / test instead.
    `state_path` + `checkpoint_every` k > 0: every k epochs the whole training state (weights, Adam,
    schedule, every RNG, history, best epoch) is written there atomically; `resume=True` continues
    from it (if it exists) and gives the same weights, bit for bit, as an uninterrupted run.
    """
    torch.set_num_threads(threads)
    if split is None:
        split = make_split(len(data), cfg, seed)
    X = torch.from_numpy(np.ascontiguousarray(data.X, dtype=np.float32))
    y = torch.from_numpy(np.ascontiguousarray(data.y, dtype=np.int64))
    Xtr, ytr = X[split.train], y[split.train]
    Xte, yte = X[split.test], y[split.test]
    Xva, yva = X[split.val], y[split.val]

    model = build_model(cfg.model_config(data.layout), seed=seed)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs) if cfg.lr_schedule == "cosine" else None
    gen = torch.Generator().manual_seed(seed + 1)  # batch order when reshuffling
    n_train = len(ytr)
    n_batches = n_train // cfg.batch_size  # int(eta / n_batch): a remainder is left out
    fixed = torch.arange(n_train)

    hist: dict[str, list[float]] = {k: [] for k in ("loss", "train_accuracy", "test_accuracy", "val_accuracy", "val_loss", "lr")}
    best = (-1.0, math.inf)  # (val accuracy, val loss)
    best_epoch, best_state = 0, None
    stopped_early = False
    start_epoch = 1
    ident = _run_identity(cfg, data, seed, split) if state_path is not None else ""
    if state_path is not None:
        remove_stale_temps(Path(state_path))
    if resume and state_path is not None and Path(state_path).is_file():
        unreadable = (f"{state_path}: not a readable training state ({{}}); delete it to start over, "
                      "or run without --resume")
        try:
            st = torch.load(state_path, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated, foreign or corrupt file: torch raises several types
            first = (str(e).splitlines() or [""])[0][:160]
            raise TrainError(unreadable.format(f"{type(e).__name__}: {first}")) from None
        if not isinstance(st, dict) or st.get("identity") != ident:
            raise TrainError(f"{state_path}: a training state of another run (config, seed, split or data differ); "
                             "delete it or run without --resume")
        try:
            model.load_state_dict(st["model"])
            opt.load_state_dict(st["opt"])
            if sched is not None:
                sched.load_state_dict(st["sched"])
            gen.set_state(st["gen"])
            torch.set_rng_state(st["torch_rng"])  # RReLU draws its training slopes from the global generator
            hist = {k: list(v) for k, v in st["hist"].items()}
            best, best_epoch, best_state = (float(st["best"][0]), float(st["best"][1])), int(st["best_epoch"]), st["best_state"]
            start_epoch = int(st["epoch"]) + 1
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as e:
            raise TrainError(unreadable.format(f"incomplete: {type(e).__name__}: {e}")) from None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.epochs, initial=start_epoch - 1, desc=f"train[{cfg.preset}]", unit="epoch",
                   dynamic_ncols=True, file=sys.stderr)
    t0 = time.perf_counter()
    for epoch in range(start_epoch, cfg.epochs + 1):
        model.train()
        order = torch.randperm(n_train, generator=gen) if cfg.reshuffle else fixed
        total = torch.zeros((), dtype=torch.float64)
        for j in range(n_batches):
            bi = order[j * cfg.batch_size:(j + 1) * cfg.batch_size]
            loss = F.cross_entropy(model(Xtr[bi]), ytr[bi], reduction="sum")  # eq. 7 summed over the batch
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.detach()
        hist["lr"].append(opt.param_groups[0]["lr"])
        if sched is not None:
            sched.step()
        model.eval()
        tr_acc, _ = accuracy(model, Xtr, ytr)
        te_acc, _ = accuracy(model, Xte, yte)
        va_acc, va_loss = accuracy(model, Xva, yva)
        hist["loss"].append(total.item() / (n_batches * cfg.batch_size))
        hist["train_accuracy"].append(tr_acc)
        hist["test_accuracy"].append(te_acc)
        hist["val_accuracy"].append(va_acc)
        hist["val_loss"].append(va_loss)
        if va_acc is not None and (va_acc, -va_loss) > (best[0], -best[1]):
            best, best_epoch, best_state = (va_acc, va_loss), epoch, copy.deepcopy(model.state_dict())
        if bar is not None:
            post = {"loss": f"{hist['loss'][-1]:.4f}", "train": f"{tr_acc:.4f}", "test": f"{te_acc:.4f}"}
            if len(yva):
                post["val"] = f"{va_acc:.4f}"
            bar.set_postfix(post, refresh=False)
            bar.update(1)
        if cfg.patience and epoch - best_epoch >= cfg.patience:
            stopped_early = True
            break
        if state_path is not None and checkpoint_every > 0 and epoch % checkpoint_every == 0 and epoch < cfg.epochs:
            _save_state(Path(state_path), {
                "identity": ident, "epoch": epoch, "model": model.state_dict(), "opt": opt.state_dict(),
                "sched": sched.state_dict() if sched is not None else {}, "gen": gen.get_state(),
                "torch_rng": torch.get_rng_state(), "hist": hist, "best": list(best), "best_epoch": best_epoch,
                "best_state": best_state})
    seconds = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    epochs_run = len(hist["loss"])
    if best_state is not None:
        model.load_state_dict(best_state)
    else:
        best_epoch = epochs_run
    model.eval()
    tr_acc, tr_loss = accuracy(model, Xtr, ytr)
    te_acc, te_loss = accuracy(model, Xte, yte)
    va_acc, _ = accuracy(model, Xva, yva)
    summary = {
        "train_accuracy": tr_acc,
        "test_accuracy": te_acc,
        "val_accuracy": va_acc,
        "train_loss": tr_loss,
        "test_loss": te_loss,
        "epochs": epochs_run,
        "selected_epoch": best_epoch,
        "stopped_early": stopped_early,
        "n_train": int(len(ytr)),
        "n_val": int(len(yva)),
        "n_test": int(len(yte)),
        "confusion_test": confusion(model, Xte, yte),
        "confusion_train": confusion(model, Xtr, ytr),
        "confusion_labels": list(LABELS),
        "weights_sha256": weights_sha256(model),
    }
    return TrainResult(model=model, split=split, history=hist, summary=summary, config=cfg, seed=seed, seconds=seconds)


def remove_stale_temps(path: Path) -> list[Path]:
    """Delete the `.NAME.tmp<pid>` files a killed writer of `path` left (a SIGKILL runs no cleanup)
    whose process is gone; a live writer's file is kept. Returns what was removed."""
    removed = []
    prefix = f".{path.name}.tmp"
    if not path.parent.is_dir():
        return removed
    for f in path.parent.iterdir():
        if not f.name.startswith(prefix) or not f.name[len(prefix):].isdigit():
            continue
        pid = int(f.name[len(prefix):])
        if pid != os.getpid():
            try:
                os.kill(pid, 0)
                continue  # its writer still runs
            except ProcessLookupError:
                pass
            except PermissionError:
                continue  # another user's live process
        f.unlink(missing_ok=True)
        removed.append(f)
    return removed


def _save_state(path: Path, state: dict[str, Any]) -> None:
    """Write the resume state atomically (temporary file + rename): a kill leaves the previous one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def plot_accuracy(result: TrainResult, path: Path) -> None:
    """Figure 6: accuracy on train and test (and val) per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = result.history
    ep = np.arange(1, len(h["loss"]) + 1)
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    ax.plot(ep, h["train_accuracy"], label=f"train ({result.summary['n_train']})", lw=1.2)
    ax.plot(ep, h["test_accuracy"], label=f"test ({result.summary['n_test']})", lw=1.2)
    if result.summary["n_val"]:
        ax.plot(ep, h["val_accuracy"], label=f"val ({result.summary['n_val']})", lw=1.0, alpha=0.7)
        ax.axvline(result.summary["selected_epoch"], color="grey", ls=":", lw=1, label=f"selected epoch {result.summary['selected_epoch']}")
    ax.set_xlabel("epoch")
    ax.set_ylabel("accuracy (eq. 16)")
    ax.set_title(
        f"preset {result.config.preset}, seed {result.seed}: train {result.summary['train_accuracy']:.3f}, "
        f"test {result.summary['test_accuracy']:.3f}"
    )
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, metadata={"Software": None})
    plt.close(fig)
    tmp.replace(path)


def write_outputs(result: TrainResult, data: Dataset, data_path: Path, out_dir: Path) -> dict[str, Any]:
    """Write policy.pt, metrics.json, split.json, test.csv (+ test.json), accuracy.png. -> metrics dict."""
    out_dir.mkdir(parents=True, exist_ok=True)
    data_sha = sha256_file(data_path)
    data_info = {"path": str(data_path), "sha256": data_sha, "n_rows": len(data)}
    split = {
        "format_version": SPLIT_FORMAT_VERSION,
        "note": "0-based data-row indices into data.path (CSV line = index + 2); train in batch order",
        "data": data_info,
        "seed": result.seed,
        "preset": result.config.preset,
        **result.split.to_dict(),
    }
    atomic_write_text(out_dir / "split.json", json.dumps(split) + "\n")
    test_csv = write_csv(
        out_dir / "test.csv", data.X[result.split.test], data.y[result.split.test],
        sidecar={"source": "training.train: the test split", "data": data_info, "seed": result.seed, "preset": result.config.preset},
        layout=data.layout,
    )
    test_sha = sha256_file(test_csv)
    extra = {
        "train_config": result.config.to_dict(),
        "preset": result.config.preset,
        "seed": result.seed,
        "data": data_info,
        "split": result.split.to_dict(),
        "test_csv_sha256": test_sha,
        "summary": {k: result.summary[k] for k in ("train_accuracy", "test_accuracy", "val_accuracy", "epochs", "selected_epoch")},
        "torch_version": str(torch.__version__),
    }
    save_checkpoint(out_dir / "policy.pt", result.model, extra)
    metrics = {
        **result.summary,
        "seconds": round(result.seconds, 3),
        "seconds_per_epoch": round(result.seconds / max(1, result.summary["epochs"]), 5),
        "seed": result.seed,
        "preset": result.config.preset,
        "data_sha256": data_sha,
        "data_path": str(data_path),
        "test_csv_sha256": test_sha,
        "train_config": result.config.to_dict(),
        "model_config": result.model.config.to_dict(),
        "torch_version": str(torch.__version__),
        "torch_threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "history": result.history,
    }
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=1) + "\n")
    plot_accuracy(result, out_dir / "accuracy.png")
    return metrics


@dataclass(frozen=True)
class LoopConfig:
    """The closed-loop recipe (training.dagger): what `--preset default` / `demo` train."""
    preset: str = "default"
    n_prev: int = 1
    hidden: tuple[int, ...] = PAPER_HIDDEN
    activation: str = "rrelu"
    maps: int = 40  # maps of the teacher's noisy rollouts (the start data)
    dagger_maps: int = 60  # new maps per DAgger round
    rounds: int = 5  # DAgger rounds
    map_mix: str = dg.DEFAULT_MAP_MIX
    starts_per_map: int = 4  # episodes per map: its start + this - 1 random free poses
    near_starts: int = 3  # + this many poses around its start
    per_episode: int = 200  # max labeled states kept per episode
    noise: float = 0.15  # share of random executed actions in the teacher's rollouts
    band: float = 20.0  # teacher: ahead band (deg)
    stop_band: float = 45.0  # teacher: after a rotation, ahead within this (deg; 0 = off)
    safety: float = 3.0  # teacher: clearance beyond the radius (px)
    epochs: int = 30  # epochs from scratch on the start data
    lr: float = 2e-3
    batch_size: int = 64
    ft_epochs: int = 12  # fine-tuning epochs per round (all rows)
    ft_lr: float = 1e-3
    eval_maps: int = 60  # the validation suite that picks the round
    eval_seed: int = 2024
    eval_families: str = "mix"  # + eval_family_maps maps of these families in it: "mix" (the map mix's), "none", a list
    eval_family_maps: int = 8
    select: str = "best"
    shield: bool = True  # ship the policy with world.shield.DEFAULT_SHIELD: rounds evaluated, states visited through it
    shield_rollouts: bool = False  # the DAgger learner drives through the shield too
    veto_weight: float = 0.0  # the shield's veto distilled into the net (training.dagger.veto_loss; 0: off)
    veto_synth: float = 0.0  # + synthetic vetoed rows per real row of a batch (training.dagger.synth_vetoed; 0: none)
    goal_input: str = "goal"  # what phi / goal_dist of every rollout point at (world.sim.GOAL_INPUTS): the map's goal,
    # or "route": the route subgoal on the known map (the deployment of host_sim.evaluate --goal-input route)
    visited_maps: int = 20
    visited_starts: int = 10

    def validation_families(self) -> list[str]:
        """The map families in the validation suite (eval_families: 'mix', 'none' or a list)."""
        if self.eval_families == "mix":
            return [k for k in dg.parse_map_mix(self.map_mix) if k in FAMILIES]
        if self.eval_families == "none":
            return []
        try:
            return parse_families(self.eval_families)
        except FamilyError as e:
            raise TrainError(f"eval_families: {e}") from None

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not 0 <= self.n_prev <= MAX_PREV:
            raise TrainError(f"n_prev={self.n_prev}: supported 0..{MAX_PREV}")
        for name in ("maps", "dagger_maps", "starts_per_map", "per_episode", "epochs", "batch_size", "eval_maps",
                     "visited_maps", "visited_starts"):
            if getattr(self, name) < 1:
                raise TrainError(f"{name}={getattr(self, name)} must be >= 1")
        for name in ("rounds", "near_starts", "ft_epochs"):
            if getattr(self, name) < 0:
                raise TrainError(f"{name}={getattr(self, name)} must be >= 0")
        if not 0.0 <= self.noise <= 1.0:
            raise TrainError(f"noise={self.noise} must be in [0, 1]")
        if self.goal_input not in GOAL_INPUTS:
            raise TrainError(f"goal_input {self.goal_input!r}: use one of {', '.join(GOAL_INPUTS)}")
        if not self.veto_weight >= 0.0:
            raise TrainError(f"veto_weight={self.veto_weight} must be >= 0")
        if not self.veto_synth >= 0.0:
            raise TrainError(f"veto_synth={self.veto_synth} must be >= 0")
        if self.veto_synth > 0 and self.veto_weight == 0:
            raise TrainError(f"veto_synth={self.veto_synth} needs veto_weight > 0 (the synthetic rows only enter the veto loss)")
        if self.select not in ("best", "last"):
            raise TrainError(f"select {self.select!r}: use 'best' or 'last'")
        if self.activation not in ACTIVATIONS:
            raise TrainError(f"activation {self.activation!r}: use one of {', '.join(ACTIVATIONS)}")
        dg.parse_map_mix(self.map_mix)
        self.validation_families()
        if self.eval_family_maps < 1:
            raise TrainError(f"eval_family_maps={self.eval_family_maps} must be >= 1")

    @property
    def teacher(self) -> dg.TeacherConfig:
        return dg.TeacherConfig(self.band, self.stop_band, self.safety, memory=self.n_prev > 0)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        if d["goal_input"] == "goal":  # the default is the absent key: a goal-input recipe's records keep their bytes
            del d["goal_input"]
        if d["veto_synth"] == 0.0:  # likewise
            del d["veto_synth"]
        return d


LOOP_PRESETS: dict[str, LoopConfig] = {
    # the shipped recipe: phi / goal_dist toward the route subgoal on the known map (a robot with a map and a
    # global planner; --goal-input goal trains the paper's task, phi toward the map's goal, instead), and the
    # shield's veto taught to the network (the learner drives through the shield; the veto loss on the real
    # rows and on synthetic vetoed rows), 8 DAgger rounds
    "default": LoopConfig(goal_input="route", shield_rollouts=True, veto_weight=2.0, veto_synth=0.5, rounds=8),
    # the same recipe at demo size (minutes on one core), without the veto lever: on 12 + 2 x 16 maps the network
    # does not learn the veto's edge and refuses most narrow passages (training/README.md)
    "demo": LoopConfig(preset="demo", maps=12, dagger_maps=16, rounds=2, starts_per_map=3, near_starts=2,
                       per_episode=150, epochs=20, ft_epochs=8, eval_maps=20, eval_family_maps=3, visited_maps=6,
                       visited_starts=6, goal_input="route"),
}


def train_closed_loop(cfg: LoopConfig, seed: int = 0, log=print,
                      backend: Backend | None = None,
                      layout: SensorLayout = PAPER_LAYOUT) -> tuple[dg.LoopResult, dict[str, Any]]:
    """The closed-loop recipe (module doc) -> (the loop's result, the final evaluation rows).
    layout: the sensors of the rollouts and the net's inputs (main: the dataset's).
    backend (world/backend.py): the rollouts one shard per map, each seeded by its own stream
    (training.dagger.sharded_rows), the evaluations in shards; the same bytes for every backend and worker
    count, other bytes than backend None (the rollouts' one stream over the maps, in this process)."""
    torch.set_num_threads(1)
    robot = RobotConfig()
    k = cfg.n_prev
    t0 = time.perf_counter()
    ev = dg.eval_worlds(cfg.eval_maps, cfg.eval_seed, robot, cfg.validation_families(), cfg.eval_family_maps)
    mix = dg.parse_map_mix(cfg.map_mix)
    rng = np.random.default_rng([7, seed, k])
    start_maps = dg.mixed_worlds(cfg.maps, seed * 1000 + 500, mix, robot)
    if backend is None:
        d = dg.noisy_expert_rollouts(start_maps, rng, cfg.noise, robot, cfg.starts_per_map, cfg.per_episode,
                                     teacher=cfg.teacher, near_per_map=cfg.near_starts, layout=layout,
                                     goal_input=cfg.goal_input)
    else:
        d = dg.sharded_rows(start_maps, None, int(rng.integers(2**63)), backend, cfg.teacher, cfg.noise, robot,
                            cfg.starts_per_map, cfg.per_episode, 600, cfg.near_starts, layout=layout,
                            goal_input=cfg.goal_input)
    test = np.random.default_rng([8, seed, k]).random(len(d.y)) < 0.1
    log(f"train[{cfg.preset}] k={k}: {len(d.y)} closed-loop rows from the teacher ({cfg.teacher}, noise {cfg.noise}) "
        f"on {cfg.maps} maps [{time.perf_counter() - t0:.0f} s]")
    model = build_model(ModelConfig(n_prev=k, hidden=cfg.hidden, activation=cfg.activation, layout=layout), seed=seed)
    Xf = d.features(k)
    model = dg.finetune(model, Xf[~test], d.y[~test], cfg.epochs, cfg.lr, cfg.batch_size, seed, veto_weight=cfg.veto_weight,
                          veto_synth=cfg.veto_synth)
    shield = DEFAULT_SHIELD if cfg.shield else None
    st = dg.LoopSettings(rounds=cfg.rounds, maps_per_round=cfg.dagger_maps, map_mix=mix, map_seed=seed * 1000 + 600,
                         starts_per_map=cfg.starts_per_map, near_starts=cfg.near_starts, per_episode=cfg.per_episode,
                         teacher=cfg.teacher, ft_epochs=cfg.ft_epochs, ft_lr=cfg.ft_lr, batch=cfg.batch_size, seed=seed,
                         shield_rollouts=shield if cfg.shield_rollouts else None, shield_eval=shield, select=cfg.select,
                         backend=backend, veto_weight=cfg.veto_weight, veto_synth=cfg.veto_synth,
                         goal_input=cfg.goal_input)
    res = dg.dagger_rounds(model, d, test, st, rng, ev, robot, log=log)
    log(f"train[{cfg.preset}] k={k}: final model = round {res.selected} ({cfg.select}: success, then fewest "
        f"collisions, on the {cfg.eval_maps} maps of seed {cfg.eval_seed}, a validation suite: quote make eval's)")
    finals: dict[str, Any] = {}
    variants = [("argmax+shield", "argmax", shield), ("argmax", "argmax", None), ("sample+shield", "sample", shield)]
    for name, mode, sh in variants:
        if sh is None and name.endswith("+shield"):
            continue
        if name == ("argmax+shield" if shield else "argmax"):
            r = res.history[res.selected]["eval"]  # the selection's own row
        else:
            r = dg.evaluate(ev, TorchPolicy(res.model, mode, seed=seed, shield=sh), robot, backend=backend,
                            goal_input=cfg.goal_input)
            r = {kk: v for kk, v in r.items() if kk != "episodes"}
        finals[name] = r
        log(dg.fmt_row(f"final {name}", r))
    return res, finals


def write_closed_loop_outputs(cfg: LoopConfig, res: dg.LoopResult, finals: dict[str, Any], data: Dataset,
                              data_path: Path, out_dir: Path, seed: int, seconds: float) -> dict[str, Any]:
    """policy.pt, test.csv, metrics.json, iterations.png -> the metrics dict (ONNX and visited come after)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    k = cfg.n_prev
    data_sha = sha256_file(data_path)
    data_info = {"path": str(data_path), "sha256": data_sha, "n_rows": len(data), "trained_on": False}
    Xf = res.data.features(k)
    te = np.flatnonzero(res.test)
    test_csv = write_csv(out_dir / "test.csv", Xf[te], res.data.y[te],
                         sidecar={"source": f"training.train[{cfg.preset}]: the held-out closed-loop rows",
                                  "n_prev": k, "seed": seed, "preset": cfg.preset}, layout=res.model.config.layout)
    test_sha = sha256_file(test_csv)
    acc = {"train_accuracy": dg.accuracy(res.model, Xf[~res.test], res.data.y[~res.test]),
           "test_accuracy": dg.accuracy(res.model, Xf[te], res.data.y[te]),
           "dataset_accuracy": dg.accuracy(res.model, memory_features(data.X, np.full((len(data), max(1, k)), -1), k),
                                           data.y)}
    shield = dict(DEFAULT_SHIELD) if cfg.shield else None
    extra = {
        "train_config": cfg.to_dict(), "preset": cfg.preset, "seed": seed, "data": data_info,
        "split": {"train": np.flatnonzero(~res.test).tolist(), "val": [], "test": te.tolist()},
        "test_csv_sha256": test_sha, "shield": shield,
        "summary": {**acc, "val_accuracy": None, "epochs": cfg.epochs, "selected_epoch": None,
                    "rounds": cfg.rounds, "selected_round": res.selected, "rows": int(len(res.data.y))},
        "torch_version": str(torch.__version__),
    }
    save_checkpoint(out_dir / "policy.pt", res.model, extra)
    metrics = {
        **acc, "preset": cfg.preset, "seed": seed, "n_prev": k, "rows": int(len(res.data.y)), "n_test": int(len(te)),
        "selected_round": res.selected, "shield": shield, "seconds": round(seconds, 1),
        "eval_suite": {"n": cfg.eval_maps, "seed": cfg.eval_seed, "families": cfg.validation_families(),
                       "family_maps": cfg.eval_family_maps,
                       "note": "validation suite (it picks the round); make eval's seed-0 suite is the figure to quote"},
        "final": finals, "history": res.history, "data_sha256": data_sha, "data_path": str(data_path),
        "test_csv_sha256": test_sha, "train_config": cfg.to_dict(), "model_config": res.model.config.to_dict(),
        "weights_sha256": weights_sha256(res.model), "torch_version": str(torch.__version__),
        "torch_threads": torch.get_num_threads(), "machine": platform.machine(),
    }
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=1, default=float) + "\n")
    dg.plot_iterations(res.history, res.selected, out_dir / "iterations.png",
                       f"train[{cfg.preset}] k={k}, seed {seed}: argmax{' + shield' if shield else ''} per round")
    return metrics


def finish(out_dir: Path, seed: int, visited_maps: int, visited_starts: int, log=print) -> dict[str, Any]:
    """policy.pt -> policy.onnx (checked by onnxruntime) and visited.csv; both recorded in metrics.json."""
    fig = onnx_export(out_dir / "policy.pt", out_dir / "policy.onnx", metrics_path=out_dir / "metrics.json",
                      verbose=False)
    log(f"onnx: {out_dir / 'policy.onnx'} ({fig['n_inputs']} inputs, n_prev {fig['n_prev']}): onnxruntime vs torch on "
        f"{fig['n_rows']} test rows: argmax agree {fig['argmax_agree']}/{fig['n_rows']}, max |probs diff| "
        f"{fig['max_abs_probs_diff']:.3g}")
    net, ckpt = load_checkpoint(out_dir / "policy.pt")
    vis = write_visited(net, out_dir / "visited.csv", visited_maps, visited_starts, seed, shield=ckpt.get("shield"),
                        source=str(out_dir / "policy.pt"),
                        goal_input=(ckpt.get("train_config") or {}).get("goal_input", "goal"))
    log(f"visited: {vis['rows']} distinct closed-loop states on {visited_maps} maps x {visited_starts} starts -> "
        f"{vis['path']} [{vis['seconds']} s]")
    mp = out_dir / "metrics.json"
    m = json.loads(mp.read_text())
    m["visited"] = vis
    atomic_write_text(mp, json.dumps(m, indent=1, default=float) + "\n")
    return m


def _int_list(s: str) -> tuple[int, ...]:
    try:
        v = tuple(int(x) for x in s.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a comma-separated list of widths, e.g. 64,128,64,32,8") from None
    if not v:
        raise argparse.ArgumentTypeError("need at least one hidden width")
    return v


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


def _presets_epilog() -> str:
    keys = ("n_samples", "subset", "train_fraction", "val_fraction", "lr", "batch_size", "epochs", "reshuffle",
            "lr_schedule", "patience", "hidden", "activation")
    lines = ["presets (an option given explicitly replaces one value):"]
    for name, p in sorted(LOOP_PRESETS.items()):
        lines.append(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in p.to_dict().items() if k != "preset"))
    for name, p in sorted(PRESETS.items()):
        d = p.to_dict()
        lines.append(f"  {name}: " + ", ".join(f"{k}={'all' if k == 'n_samples' and d[k] is None else d[k]}" for k in keys))
    return "\n".join(lines)


SUPERVISED_OPTS = ("subset", "train_fraction", "val_fraction", "lr_schedule", "patience", "reshuffle")
LOOP_OPTS = ("n_prev", "maps", "dagger_maps", "rounds", "map_mix", "starts_per_map", "near_starts", "per_episode",
             "noise", "band", "stop_band", "safety", "ft_epochs", "ft_lr", "eval_maps", "eval_seed", "eval_families",
             "eval_family_maps", "select",
             "shield", "shield_rollouts", "veto_weight", "veto_synth", "goal_input")
SHARED_OPTS = ("epochs", "lr", "batch_size", "hidden", "activation")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m training.train",
        description="Train the navigation policy and write policy.pt, policy.onnx, test.csv, visited.csv, "
        "metrics.json and the figures to --out-dir. Options given explicitly override the preset.",
        epilog=_presets_epilog(),
        formatter_class=_Formatter,
    )
    ap.add_argument("--preset", default="default", choices=sorted(LOOP_PRESETS) + sorted(PRESETS),
                    help="default: the deployable short-memory DAgger policy; demo: the same, small; paper: section 5.1 "
                         "exactly (k = 0); bc: Algorithm 1 on all rows, quick")
    ap.add_argument("--data", default="build/data/expert.csv", help="dataset CSV (make data writes it)")
    ap.add_argument("--seed", type=int, default=0, help="seed of every draw: maps, starts, subset, split, weights, batches")
    ap.add_argument("--out-dir", default="build/model", help="folder for the outputs")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest for this model)")
    ap.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    ap.add_argument("--checkpoint-every", type=int, default=5,
                    help="paper/bc: write <out-dir>/train_state.pt every N epochs (0 = never); removed when training ends")
    ap.add_argument("--resume", action="store_true",
                    help="paper/bc: continue from <out-dir>/train_state.pt if present (same result as an uninterrupted run)")
    ap.add_argument("--recipe-stamp", metavar="PATH", default=None,
                    help="train nothing: write the resolved recipe (the preset with the options given, as JSON) to PATH, "
                         "only if PATH holds another one; dated like --out-dir's model when that model's metrics.json "
                         "records the same recipe (make train's prerequisite: a recipe changed in the code retrains)")
    ap.add_argument("--visited-maps", type=int, default=None, help="maps of visited.csv (default 20; demo 6)")
    ap.add_argument("--visited-starts", type=int, default=None, help="episodes per map of visited.csv (default 10; demo 6)")
    g = ap.add_argument_group("overrides of the preset, every preset (default: the preset's value, listed below)")
    g.argument_default = argparse.SUPPRESS
    g.add_argument("--epochs", type=int, help="maximum epochs (default/demo: epochs from scratch on the teacher's rows)")
    g.add_argument("--lr", type=float, help="Adam learning rate")
    g.add_argument("--batch-size", type=int, help="rows per batch (paper/bc: the loss is summed over a batch)")
    g.add_argument("--hidden", type=_int_list, help="hidden widths, comma-separated (paper: 64,128,64,32,8)")
    g.add_argument("--activation", choices=ACTIVATIONS, help="hidden activation")
    g = ap.add_argument_group("overrides of the supervised presets (paper, bc)")
    g.argument_default = argparse.SUPPRESS
    g.add_argument("--n-samples", type=int, help="rows used (0 = all)")
    g.add_argument("--subset", choices=("first", "random"), help="which n-samples rows: the first ones or a seeded draw")
    g.add_argument("--train-fraction", type=float, help="share of used rows in train (+val); the rest is test")
    g.add_argument("--val-fraction", type=float, help="share of train held out for early stopping (0 = none)")
    g.add_argument("--lr-schedule", choices=("constant", "cosine"), help="learning-rate schedule")
    g.add_argument("--patience", type=int, help="early-stopping patience in epochs (0 = off)")
    g.add_argument("--reshuffle", action=argparse.BooleanOptionalAction, help="new batch order every epoch")
    g = ap.add_argument_group("overrides of the closed-loop presets (default, demo)")
    g.argument_default = argparse.SUPPRESS
    g.add_argument("--n-prev", type=int, help=f"previous actions as inputs (0..{MAX_PREV}; 0 = memoryless, stateless teacher)")
    g.add_argument("--maps", type=int, help="maps of the teacher's noisy rollouts (the start data)")
    g.add_argument("--dagger-maps", type=int, help="new maps per DAgger round")
    g.add_argument("--rounds", type=int, help="DAgger rounds")
    g.add_argument("--map-mix", help=f"training maps by kind:weight (kinds: {', '.join(dg.MAP_KINDS)})")
    g.add_argument("--starts-per-map", type=int, help="episodes per map: its start + this - 1 random free poses")
    g.add_argument("--near-starts", type=int, help="+ this many episodes from poses around the start (+-40 px, +-45 deg)")
    g.add_argument("--per-episode", type=int, help="max labeled states kept per episode")
    g.add_argument("--noise", type=float, help="share of random executed actions in the teacher's rollouts")
    g.add_argument("--band", type=float, help="teacher: ahead band of the stateless rule (deg)")
    g.add_argument("--stop-band", type=float, help="teacher: after a rotation, ahead within this (deg; 0 = off)")
    g.add_argument("--safety", type=float, help="teacher: clearance kept beyond the radius (px)")
    g.add_argument("--ft-epochs", type=int, help="fine-tuning epochs per round")
    g.add_argument("--ft-lr", type=float, help="fine-tuning Adam learning rate (cosine)")
    g.add_argument("--eval-maps", type=int, help="maps of the validation suite that picks the round")
    g.add_argument("--eval-seed", type=int, help="seed of that suite (make eval's suite is seed 0: keep them apart)")
    g.add_argument("--eval-families", help="map families in the validation suite: 'mix' (those of --map-mix), "
                   "'none', or a comma-separated list (never a held-out family)")
    g.add_argument("--eval-family-maps", type=int, help="validation maps per family of --eval-families")
    g.add_argument("--select", choices=("best", "last"), help="the best round on the validation suite, or the last")
    g.add_argument("--shield", action=argparse.BooleanOptionalAction,
                   help="ship with world.shield.DEFAULT_SHIELD (rounds evaluated and states visited through it)")
    g.add_argument("--shield-rollouts", action=argparse.BooleanOptionalAction,
                   help="the DAgger learner drives through the shield too")
    g.add_argument("--veto-weight", type=float,
                   help="weight of the shield-veto loss (training.dagger.veto_loss): in every training row where the "
                        "deployed shield would veto ahead, -log(1 - p_ahead) is added, so the bare network learns the "
                        "veto itself (0 = off)")
    g.add_argument("--veto-synth", type=float,
                   help="with --veto-weight: add this many synthetic vetoed rows per real row to every batch's veto "
                        "term (a row of the batch with one front-cone beam shortened until the shield vetoes; "
                        "training.dagger.synth_vetoed), so the veto is learned beyond the states the rollouts reach "
                        "(0 = none)")
    g.add_argument("--goal-input", choices=GOAL_INPUTS,
                   help="what phi / goal_dist point at in every rollout and validation episode (default, demo: route): "
                        "goal (the map's goal, the paper's task) or route (the look-ahead point of the global route on the known map, "
                        "world.planner.GeodesicField.subgoal; deploy with host_sim.evaluate --goal-input route); the "
                        "teacher's labels are the same either way; the ONNX records it (metadata goal_input)")
    add_backend_args(ap, optional=True, title="parallel backend of the closed-loop presets' rollouts and evaluations "
                     "(world/backend.py): any of these shards the rollouts per map, each map seeded by its own stream, "
                     "equal bytes for every backend and worker count; without them the rollouts draw from one stream "
                     "over the maps in this process (other bytes)")
    return ap


def config_from_args(a: argparse.Namespace) -> TrainConfig | LoopConfig:
    """The preset with the options given explicitly; an option of the other kind of preset is an error."""
    given = {k for k in vars(a) if k in SUPERVISED_OPTS + LOOP_OPTS + SHARED_OPTS + ("n_samples",)}
    if a.preset in LOOP_PRESETS:
        wrong = sorted(given & set(SUPERVISED_OPTS + ("n_samples",)))
        if wrong:
            raise TrainError(f"--preset {a.preset}: {', '.join('--' + w.replace('_', '-') for w in wrong)} apply to "
                             "the supervised presets (paper, bc) only")
        over = {k: getattr(a, k) for k in given}
        return replace(LOOP_PRESETS[a.preset], **over) if over else LOOP_PRESETS[a.preset]
    wrong = sorted(given & set(LOOP_OPTS))
    if wrong:
        raise TrainError(f"--preset {a.preset}: {', '.join('--' + w.replace('_', '-') for w in wrong)} apply to "
                         "the closed-loop presets (default, demo) only (the dataset has no memory columns)")
    over = {k: getattr(a, k) for k in given if k != "n_samples"}
    if "n_samples" in given:
        over["n_samples"] = None if a.n_samples == 0 else a.n_samples
    cfg = PRESETS[a.preset]
    return replace(cfg, **over) if over else cfg


def recipe_text(recipe: TrainConfig | LoopConfig | dict[str, Any]) -> str:
    """A resolved recipe (a config, or the train_config dict metrics.json records) as one canonical JSON line."""
    return json.dumps(recipe if isinstance(recipe, dict) else recipe.to_dict(), sort_keys=True, default=float)


MODEL_FILES = ("policy.pt", "policy.onnx", "visited.csv")  # the products of one training (make train's targets)


def write_recipe_stamp(cfg: TrainConfig | LoopConfig, stamp: Path, out_dir: Path) -> str:
    """make train's recipe prerequisite: stamp holds recipe_text(cfg). Left alone when it already does
    ("same"); else written, and dated like the oldest model file of out_dir when that model's metrics.json
    records this recipe ("model": make keeps the model), else dated now ("new": make retrains)."""
    text = recipe_text(cfg) + "\n"
    if stamp.is_file() and stamp.read_text() == text:
        return "same"
    atomic_write_text(stamp, text)
    try:
        recorded = json.loads((out_dir / "metrics.json").read_text()).get("train_config")
        times = [(out_dir / f).stat().st_mtime_ns for f in MODEL_FILES]
    except (OSError, ValueError, AttributeError):
        return "new"
    if not isinstance(recorded, dict) or recipe_text(recorded) + "\n" != text:
        return "new"
    os.utime(stamp, ns=(min(times), min(times)))
    return "model"


def warn_missing_classes(data: Dataset, path: Path) -> list[str]:
    """A dataset without some action trains a model that never takes it: say so on stderr (the run
    goes on; a one-class set is legal input, only a useless one). Returns the missing labels."""
    counts = np.bincount(np.asarray(data.y, dtype=np.int64), minlength=N_ACTIONS)
    missing = [LABELS[i] for i in range(N_ACTIONS) if counts[i] == 0]
    if missing:
        have = ", ".join(f"{LABELS[i]} {counts[i]}" for i in range(N_ACTIONS) if counts[i])
        print(f"training.train: warning: {path}: no row of class {', '.join(missing)} ({len(data.y)} rows: {have}); "
              "a model trained on it never chooses " + ("it" if len(missing) == 1 else "them"), file=sys.stderr)
    return missing


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    out_dir = Path(a.out_dir)
    try:
        cfg = config_from_args(a)
        if a.recipe_stamp is not None:
            how = write_recipe_stamp(cfg, Path(a.recipe_stamp), out_dir)
            said = {"same": "unchanged", "model": f"the recipe of the model in {out_dir}",
                    "new": f"not the recipe of a model in {out_dir}: make train retrains"}[how]
            print(f"training.train: recipe of preset {a.preset} -> {a.recipe_stamp} ({said})")
            return 0
        data_path = Path(a.data)
        data = read_csv(data_path)  # its sensor layout: the sidecar's (training.dataset.read_csv), checked on the header
        warn_missing_classes(data, data_path)
        print(f"training.train: sensor layout {data.layout.describe()} (the dataset's, {data_path})", flush=True)
        for name in ("policy.pt", "policy.onnx", "train_state.pt"):
            remove_stale_temps(out_dir / name)  # what a killed run of this folder left
        if out_dir.exists() and not out_dir.is_dir():
            raise TrainError(f"--out-dir {a.out_dir}: exists and is not a folder")
        if a.checkpoint_every < 0:
            raise TrainError(f"--checkpoint-every {a.checkpoint_every}: must be >= 0")
        for name in ("visited_maps", "visited_starts"):
            if getattr(a, name) is not None and getattr(a, name) < 1:
                raise TrainError(f"--{name.replace('_', '-')} {getattr(a, name)}: must be >= 1")
        backend = backend_from_args(a, build_parser())
        if backend is not None and not isinstance(cfg, LoopConfig):
            raise TrainError(f"--preset {a.preset}: --backend / --workers / --ray-address apply to the closed-loop "
                             "presets (default, demo) only")
        if isinstance(cfg, LoopConfig):
            torch.set_num_threads(a.threads)
            res, finals = train_closed_loop(cfg, a.seed, log=lambda m: print(m, flush=True), backend=backend,
                                            layout=data.layout)
        else:
            state_path = out_dir / "train_state.pt"
            result = train(cfg, data, seed=a.seed, progress=not a.no_progress, threads=a.threads,
                           state_path=state_path, checkpoint_every=a.checkpoint_every, resume=a.resume)
    except (TrainError, ValueError) as e:
        print(f"training.train: error: {e}", file=sys.stderr)
        return 2
    if isinstance(cfg, LoopConfig):
        write_closed_loop_outputs(cfg, res, finals, data, data_path, out_dir, a.seed, time.perf_counter() - t0)
        vm, vs = a.visited_maps or cfg.visited_maps, a.visited_starts or cfg.visited_starts
        m = finish(out_dir, a.seed, vm, vs, log=lambda s: print(s, flush=True))
        f = finals["argmax+shield" if cfg.shield else "argmax"]
        print(f"train[{cfg.preset}] seed {a.seed}: k={cfg.n_prev}, {m['rows']} rows, round {m['selected_round']} of "
              f"{cfg.rounds}; validation suite ({cfg.eval_maps} maps, seed {cfg.eval_seed}) argmax"
              f"{'+shield' if cfg.shield else ''}: {100 * f['success_rate']:.1f}% success, {f['collision']} collisions, "
              f"{f['spin_episodes']} spinning | test accuracy {m['test_accuracy']:.4f} | "
              f"{time.perf_counter() - t0:.0f} s | wrote {out_dir}/policy.pt policy.onnx test.csv visited.csv "
              "metrics.json iterations.png")
        return 0
    write_outputs(result, data, data_path, out_dir)
    state_path.unlink(missing_ok=True)  # the run is complete: its outputs replace the resume state
    finish(out_dir, a.seed, a.visited_maps or 20, a.visited_starts or 10, log=lambda s: print(s, flush=True))
    s = result.summary
    print(
        f"train[{cfg.preset}] seed {a.seed}: train {s['train_accuracy']:.4f} test {s['test_accuracy']:.4f}"
        + (f" val {s['val_accuracy']:.4f}" if s["val_accuracy"] is not None else "")
        + f" | {s['n_train']}/{s['n_val']}/{s['n_test']} rows | epochs {s['epochs']} (selected {s['selected_epoch']})"
        f" | {time.perf_counter() - t0:.1f} s | wrote {out_dir}/policy.pt policy.onnx metrics.json split.json test.csv "
        "visited.csv accuracy.png"
    )
    print("confusion (test, rows true, cols predicted, " + "/".join(LABELS) + "): " + json.dumps(s["confusion_test"]))
    return 0


if __name__ == "__main__":
    from training.determinism import pin_cpu_paths  # the CPU code paths (training/determinism.py)
    pin_cpu_paths("training.train")
    raise SystemExit(main())
