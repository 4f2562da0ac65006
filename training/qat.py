"""Quantization-aware fine-tuning: make the float policy and its int8 firmware decide alike.

    python -m training.qat --model build/model/policy.pt --data build/data/expert.csv \\
        [--visited build/parity/visited.csv] --out-dir build/model-qat
    python -m export --model build/model-qat/policy.onnx --dtype int8 --weights nearest \
        --calib build/model-qat/calib.csv --out-dir build/model-qat/firmware/int8
    python -m host_sim.parity --model build/model-qat/policy.onnx --fw-dir build/model-qat/firmware/int8

The student starts from the checkpoint and runs two paths with shared weights:
    float  the plain network (what policy.pt / policy.onnx compute)
    fq     fake quantization of the integer contract (export/quantize.py, int8):
           inputs rounded to px / centidegrees; layer-0 weights per output channel on the folded
           raw-unit grid (x * input_scale * raw unit * 2^-k, k as the generator picks it), hidden
           layers per output channel, the last layer one scale per tensor, all int8 [-127, 127];
           activations per tensor asymmetric int8 over the calibration range (percentile 99.9,
           the generator's int8 default), recomputed every epoch; gradients straight through.
Loss (distillation, so no labels are needed and visited closed-loop states can be used):
    KL(teacher || float) + KL(teacher || fq) + beta * KL(float || fq),  teacher = the original model.
The first two keep the policy what it was; the last pulls the float model and its integer twin
together where the rows are: dataset rows plus (--visited) states the policy visits in closed loop.
Writes <out-dir>/policy.pt (+ test.csv copied, qat.json), policy.onnx via training.onnx_export, and
calib.csv (the rows used; generate the firmware with CALIB=<out-dir>/calib.csv and --weights nearest,
which is what the fq path models).
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from world.config import PAPER_LAYOUT, SensorLayout
from training.dataset import read_csv
from training.model import PolicyNet, load_checkpoint, save_checkpoint
from training.onnx_export import export as onnx_export

def raw_unit(layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """Real units per raw integer unit of each sensor input: px for the ranges and goal_dist, centidegrees for phi."""
    return np.array([1.0] * layout.n_beams + ([0.01] if layout.phi else []) + ([1.0] if layout.goal_dist else []))


def raw_bound(layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """The largest raw magnitude of each sensor input: d_max_px, 18000 centidegrees, goal_dist_max_px."""
    return np.array([layout.d_max_px] * layout.n_beams + ([18000.0] if layout.phi else [])
                    + ([layout.goal_dist_max_px] if layout.goal_dist else []))


RAW_UNIT = raw_unit()  # the paper layout's
RAW_BOUND = raw_bound()


def _ste_round(x: torch.Tensor) -> torch.Tensor:
    return x + (torch.round(x) - x).detach()


def fq_weight(W: torch.Tensor, col: torch.Tensor | None, per_channel: bool, qmax: int = 127) -> torch.Tensor:
    """Fake-quantized weights: symmetric [-qmax, qmax] on W * col (the folded grid), mapped back."""
    Wf = W * col[None, :] if col is not None else W
    mx = Wf.abs().amax(dim=1, keepdim=True) if per_channel else Wf.abs().max().expand(W.shape[0], 1)
    s = (mx / qmax).clamp_min(1e-12).detach()
    q = torch.clamp(_ste_round(Wf / s), -qmax, qmax) * s
    return q / col[None, :] if col is not None else q


def fq_act(y: torch.Tensor, lo: float, hi: float, dtype: str = "int8") -> torch.Tensor:
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    if dtype == "int16":  # symmetric, z = 0 (export/quantize.py _act_params)
        s = max(-lo, hi) / 32767.0 or 1.0 / 32767.0
        return torch.clamp(_ste_round(y / s), -32768, 32767) * s
    s = (hi - lo) / 255.0 or 1.0 / 255.0
    v = -128.0 - lo / s
    z = float(np.clip(math.copysign(math.floor(abs(v) + 0.5), v), -128, 127))  # round half away, as the generator
    q = torch.clamp(_ste_round(y / s) + z, -128, 127)
    return (q - z) * s


class FakeQuant:
    """The fq path of a PolicyNet (int8 or int16 contract, generator defaults); ranges from calibrate()."""

    def __init__(self, net: PolicyNet, dtype: str = "int8", percentile: float = 99.9) -> None:
        if dtype not in ("int8", "int16"):
            raise ValueError(f"dtype {dtype!r}: QAT models the int8 or int16 contract")
        # generator defaults (calib auto): int8 percentile 99.9, int16 minmax with int16 first-layer weights
        self.net, self.dtype, self.pct = net, dtype, (percentile if dtype == "int8" else 100.0)
        self.w0_qmax = 127 if dtype == "int8" else 32767
        self.linears = [m for m in net.layers if isinstance(m, nn.Linear)]
        self.acts = [m for m in net.layers if not isinstance(m, nn.Linear)]
        if net.config.n_prev:
            raise ValueError(f"QAT models the memoryless contract; the model has n_prev={net.config.n_prev}")
        lay = net.config.layout
        self.raw_unit = raw_unit(lay)
        bound = raw_bound(lay)
        k = np.floor(np.log2(32767.0 / bound)) if dtype == "int8" else np.zeros(len(bound))
        # column factor of the folded first layer: input_scale * raw unit * 2^-k (export/quantize.py)
        self.col0 = torch.tensor(net.input_scale.numpy() * self.raw_unit * 2.0 ** -k, dtype=torch.float32)
        self.ranges: list[tuple[float, float]] = []

    def _slope(self, act: nn.Module) -> float:
        return float(self.net.config.eval_negative_slope or 0.0)

    @torch.no_grad()
    def calibrate(self, X: torch.Tensor) -> None:
        self.ranges = []
        h = X * self.net.input_scale
        for i, L in enumerate(self.linears[:-1]):
            h = nn.functional.leaky_relu(L(h), self._slope(self.acts[i]))
            f = h.numpy()
            lo = float(np.percentile(f, 100 - self.pct)) if self.pct < 100 else float(f.min())
            hi = float(np.percentile(f, self.pct)) if self.pct < 100 else float(f.max())
            self.ranges.append((lo, hi))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        unit = torch.tensor(self.raw_unit, dtype=torch.float32)
        raw = _ste_round(obs / unit) * unit
        h = raw * self.net.input_scale
        n = len(self.linears)
        for i, L in enumerate(self.linears):
            W = fq_weight(L.weight, self.col0 if i == 0 else None, per_channel=i < n - 1,
                          qmax=self.w0_qmax if i == 0 and n > 1 else 127)
            h = nn.functional.linear(h, W, L.bias)
            if i < n - 1:
                h = nn.functional.leaky_relu(h, self._slope(self.acts[i]))
                h = fq_act(h, *self.ranges[i], dtype=self.dtype)
        return h


def kl(p_logits: torch.Tensor, q_logits: torch.Tensor) -> torch.Tensor:
    """KL(softmax(p) || softmax(q)), mean over rows."""
    lp = torch.log_softmax(p_logits, dim=1)
    return (lp.exp() * (lp - torch.log_softmax(q_logits, dim=1))).sum(dim=1).mean()


def read_X(path: Path, layout: SensorLayout | None = None) -> np.ndarray:
    return read_csv(path, layout=layout).X.astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.qat", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="build/model/policy.pt")
    ap.add_argument("--data", default="build/data/expert.csv", help="dataset CSV (its train rows are used when "
                    "the checkpoint has a split)")
    ap.add_argument("--visited", default=None, help="CSV of states visited in closed loop (host_sim.parity --visited-csv)")
    ap.add_argument("--out-dir", default="build/model-qat")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--beta", type=float, default=4.0, help="weight of KL(float || fq)")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dtype", default="int8", choices=("int8", "int16"), help="integer contract to model")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(a.seed)
    teacher, ckpt = load_checkpoint(a.model)
    student, _ = load_checkpoint(a.model)
    X = read_X(Path(a.data), teacher.config.layout)  # the model's sensor layout; a dataset of another fails
    split = ckpt.get("split", {})
    if split.get("train"):
        X = X[np.asarray(split["train"], dtype=np.int64)]
    parts = [X]
    if a.visited:
        parts.append(read_X(Path(a.visited), teacher.config.layout))
    X = torch.from_numpy(np.concatenate(parts))
    with torch.no_grad():
        T = teacher(X)
    fq = FakeQuant(student, a.dtype)
    opt = torch.optim.Adam(student.parameters(), lr=a.lr)
    student.eval()  # eval-mode activations (RReLU -> fixed slope), as exported
    n = len(X)
    for ep in range(a.epochs):
        fq.calibrate(X)
        perm = torch.randperm(n)
        tot = 0.0
        for i in range(0, n, a.batch):
            idx = perm[i:i + a.batch]
            zf = student(X[idx])
            zq = fq.forward(X[idx])
            loss = kl(T[idx], zf) + kl(T[idx], zq) + a.beta * kl(zf, zq)
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += loss.item() * len(idx)
        with torch.no_grad():
            zf, zq = student(X), fq.forward(X)
            agree = float((zf.argmax(1) == zq.argmax(1)).float().mean())
            keep = float((zf.argmax(1) == T.argmax(1)).float().mean())
        print(f"qat: epoch {ep + 1}/{a.epochs} loss {tot / n:.5f}  float==fq {100 * agree:.3f}%  "
              f"float==teacher {100 * keep:.3f}%", flush=True)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    src = Path(a.model).parent
    extra = {k: v for k, v in ckpt.items() if k not in ("format", "version", "model_config", "state_dict",
                                                          "weights_sha256")}
    extra["qat"] = {"from": str(a.model), "from_weights_sha256": ckpt.get("weights_sha256"), "epochs": a.epochs,
                    "beta": a.beta, "lr": a.lr, "dtype": a.dtype, "visited": a.visited, "float_fq_agreement": agree,
                    "float_teacher_agreement": keep}
    save_checkpoint(out / "policy.pt", student, extra)
    # the rows the fq path was calibrated on: pass them to the generator (CALIB=) so the ranges match
    hdr = ",".join(teacher.config.layout.columns)
    np.savetxt(out / "calib.csv", X.numpy(), delimiter=",", header=hdr, comments="", fmt="%.3f")
    if (src / "test.csv").is_file():
        shutil.copy(src / "test.csv", out / "test.csv")
    (out / "qat.json").write_text(json.dumps(extra["qat"], indent=1) + "\n")
    onnx_export(out / "policy.pt", out / "policy.onnx", metrics_path=out / "qat_onnx.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
