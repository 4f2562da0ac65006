"""The policy network of section 3.2 (+ an optional short memory): a fully connected classifier on raw units.

    x    (N, n + 3k) float32: the sensor layout's n inputs (ModelConfig.layout, world.config.SensorLayout;
         the paper's: n = 18, d1..d17 in px [0, D_MAX], phi in degrees (-180, 180]), then for
         k = n_prev previous actions a_{t-1}..a_{t-k} one one-hot block (ahead, left, right) each
         (an action that does not exist yet, the first decisions of an episode, is the zero block);
         k = 0 is the paper's 18-input model (memory_features builds x from obs and the history)
    x = x * input_scale                        eq. 10: d_i / d_max, phi / 360, goal_dist / goal_dist_max, 1 for the one-hots
    for each hidden width r_i:                 eq. 11-13
        x = act(W_i (r_i, r_{i-1}) @ x + b_i)  act: RReLU (paper), LeakyReLU, ReLU or PReLU
    logits = W_out (3, r_k) @ x + b_out        (N, 3)
    probs = softmax(logits)                    eq. 14-15, (N, 3), classes in LABELS order

`forward` returns the logits (training uses cross entropy on them); `probs` applies
the softmax. The rescale is a fixed, persistent buffer, so the checkpoint and the ONNX
graph (a `Mul` by a constant before the first `Gemm`) both consume raw units.

    TorchPolicy(net, "argmax"|"sample", seed, shield)   the rollout adapter of world.sim: it keeps each
                                                        robot's last k executed actions (reset(B))
    save_checkpoint / load_checkpoint                   policy.pt, one format for every k

RReLU: in training mode the negative slope is drawn per element from U(lower, upper)
(torch's default 1/8, 1/3); in eval mode (and in the ONNX graph) it is the fixed slope
(lower + upper) / 2 = 0.2291667, i.e. a LeakyReLU.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

import dataclasses

from world.config import LABELS, N_ACTIONS, PAPER_LAYOUT, PHI_SCALE, LayoutError, SensorLayout
from world.shield import Shield
from training.dataset import columns as dataset_columns

CHECKPOINT_FORMAT = "navpolicy-policy"
CHECKPOINT_VERSION = 1
ACTIVATIONS: tuple[str, ...] = ("rrelu", "leakyrelu", "relu", "prelu")
PAPER_HIDDEN: tuple[int, ...] = (64, 128, 64, 32, 8)  # eq. 21
MAX_PREV = 4  # previous actions a model may take as inputs (export/onnx_reader.py reads 0..4)


class ModelError(ValueError):
    """A model configuration or checkpoint that cannot be used; the message names the value."""


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild the network (stored in policy.pt). n_prev = k previous actions;
    layout: the sensor layout of the inputs (d_max None: the layout's d_max_px; a d_max given must equal it)."""

    n_prev: int = 0
    hidden: tuple[int, ...] = PAPER_HIDDEN
    n_outputs: int = N_ACTIONS
    activation: str = "rrelu"
    rrelu_lower: float = 1.0 / 8.0  # torch defaults
    rrelu_upper: float = 1.0 / 3.0
    leaky_slope: float = 0.01  # for activation="leakyrelu"
    prelu_init: float = 0.25  # for activation="prelu" (one slope per layer)
    d_max: float | None = None
    phi_scale: float = PHI_SCALE
    labels: tuple[str, ...] = field(default=LABELS)
    layout: SensorLayout = PAPER_LAYOUT

    def __post_init__(self) -> None:
        if not isinstance(self.layout, SensorLayout):
            raise ModelError(f"layout {self.layout!r}: a world.config.SensorLayout")
        if self.d_max is None:
            object.__setattr__(self, "d_max", self.layout.d_max_px)
        elif float(self.d_max) != self.layout.d_max_px:
            raise ModelError(f"d_max={self.d_max} differs from the sensor layout's d_max_px={self.layout.d_max_px:g}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "labels", tuple(str(s) for s in self.labels))
        if self.activation not in ACTIVATIONS:
            raise ModelError(f"activation {self.activation!r} is not supported; use one of {', '.join(ACTIVATIONS)}")
        if any(h < 1 for h in self.hidden):
            raise ModelError(f"hidden widths {list(self.hidden)} must all be >= 1")
        if isinstance(self.n_prev, bool) or not isinstance(self.n_prev, (int, np.integer)) or not 0 <= self.n_prev <= MAX_PREV:
            raise ModelError(f"n_prev={self.n_prev!r}: supported 0..{MAX_PREV} previous actions")
        object.__setattr__(self, "n_prev", int(self.n_prev))
        if self.n_outputs != len(self.labels):
            raise ModelError(f"n_outputs={self.n_outputs} does not match the {len(self.labels)} labels {self.labels}")
        if not (0.0 <= self.rrelu_lower <= self.rrelu_upper):
            raise ModelError(f"RReLU bounds lower={self.rrelu_lower}, upper={self.rrelu_upper} need 0 <= lower <= upper")
        if self.d_max <= 0 or self.phi_scale <= 0:
            raise ModelError(f"d_max={self.d_max} and phi_scale={self.phi_scale} must be > 0")

    @property
    def n_inputs(self) -> int:
        """layout.n_inputs + 3 n_prev (paper: 18 + 3 n_prev): the sensor columns, one one-hot block per previous action."""
        return self.layout.n_inputs + N_ACTIONS * self.n_prev

    @property
    def input_columns(self) -> list[str]:
        return input_columns(self.n_prev, self.layout)

    @property
    def eval_negative_slope(self) -> float | None:
        """Slope for x < 0 at inference (None for PReLU, where it is a learned parameter)."""
        return {
            "rrelu": (self.rrelu_lower + self.rrelu_upper) / 2.0,
            "leakyrelu": self.leaky_slope,
            "relu": 0.0,
            "prelu": None,
        }[self.activation]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        d["labels"] = list(self.labels)
        d["layout"] = self.layout.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        d = dict(d)
        known = set(cls.__dataclass_fields__)
        if "layout" in d:  # absent (a checkpoint from before the layout was a parameter): the paper's
            try:
                d["layout"] = SensorLayout.from_dict(d["layout"], "model config layout")
            except LayoutError as e:
                raise ModelError(str(e)) from None
        lay = d.get("layout", PAPER_LAYOUT)
        if "n_inputs" in d:  # derived (layout.n_inputs + 3 n_prev); accepted when consistent
            n = d.pop("n_inputs")
            if n != lay.n_inputs + N_ACTIONS * int(d.get("n_prev", 0)):
                raise ModelError(f"model config n_inputs={n} does not match n_prev={d.get('n_prev', 0)}")
        unknown = set(d) - known
        if unknown:
            raise ModelError(f"unknown model config keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**d)


def input_columns(n_prev: int, layout: SensorLayout = PAPER_LAYOUT) -> list[str]:
    """The input column names for n_prev previous actions (the ONNX metadata input_columns, the CSV
    header of memory rows): the layout's d1..dN [, phi] [, goal_dist], prev<j>_ahead/left/right for
    j = 1..n_prev (a_{t-j})."""
    return list(dataset_columns(n_prev, layout)[:-1])


def input_scale(config: ModelConfig) -> np.ndarray:
    """(n + 3k,) float32 multipliers of eq. 10: 1/d_max per range, 1/phi_scale for phi, 1/goal_dist_max_px
    for goal_dist, 1 for the one-hots."""
    s = np.ones(config.n_inputs, dtype=np.float64)
    s[:config.layout.n_inputs] = config.layout.input_scale(config.phi_scale)
    return s.astype(np.float32)


def memory_features(obs: np.ndarray, prev: np.ndarray, n_prev: int, n_sensors: int | None = None) -> np.ndarray:
    """obs (B, n) raw units (n sensor inputs; default: obs's width, a 1-D obs: the paper's 18), prev (B, >= n_prev)
    ints (column j = a_{t-1-j}, -1 = none) -> (B, n + 3 n_prev) float32 network inputs."""
    obs = np.asarray(obs, dtype=np.float32)
    ns = n_sensors if n_sensors is not None else obs.shape[1] if obs.ndim == 2 else PAPER_LAYOUT.n_inputs
    obs = obs.reshape(-1, ns)
    prev = np.asarray(prev, dtype=np.int64).reshape(obs.shape[0], -1)
    if not 0 <= n_prev <= MAX_PREV:
        raise ModelError(f"n_prev={n_prev}: supported 0..{MAX_PREV}")
    if prev.shape[1] < n_prev:
        raise ModelError(f"prev has {prev.shape[1]} columns, n_prev={n_prev} needs that many")
    if prev.size and (prev.min() < -1 or prev.max() >= N_ACTIONS):
        raise ModelError(f"previous actions must be -1 (none) or 0..{N_ACTIONS - 1}, got {np.unique(prev).tolist()}")
    out = np.zeros((obs.shape[0], ns + N_ACTIONS * n_prev), dtype=np.float32)
    out[:, :ns] = obs
    for j in range(n_prev):
        a = prev[:, j]
        rows = np.flatnonzero(a >= 0)
        out[rows, ns + N_ACTIONS * j + a[rows]] = 1.0
    return out


def _activation(config: ModelConfig) -> nn.Module:
    if config.activation == "rrelu":
        return nn.RReLU(lower=config.rrelu_lower, upper=config.rrelu_upper)
    if config.activation == "leakyrelu":
        return nn.LeakyReLU(negative_slope=config.leaky_slope)
    if config.activation == "relu":
        return nn.ReLU()
    return nn.PReLU(num_parameters=1, init=config.prelu_init)


class PolicyNet(nn.Module):
    """MLP on raw units (+ one-hots); forward (N, 18 + 3k) -> logits (N, n_outputs)."""

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        # eq. 10 as a fixed multiply: x (N, 18 + 3k) * input_scale (18 + 3k,) -> (N, 18 + 3k)
        self.register_buffer("input_scale", torch.from_numpy(input_scale(self.config)), persistent=True)
        layers: list[nn.Module] = []
        width = self.config.n_inputs
        for h in self.config.hidden:
            layers.append(nn.Linear(width, h))  # W (h, width) @ x (width,) -> (h,)
            layers.append(_activation(self.config))
            width = h
        layers.append(nn.Linear(width, self.config.n_outputs))  # W (3, r_k) @ x -> (3,)
        self.layers = nn.Sequential(*layers)

    @property
    def n_prev(self) -> int:
        return self.config.n_prev

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs * self.input_scale)

    def probs(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.forward(obs), dim=-1)


class PolicyWithProbs(nn.Module):
    """Export wrapper: obs (N, 18 + 3k) -> (probs (N, 3), logits (N, 3))."""

    def __init__(self, net: PolicyNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.net(obs)
        return torch.softmax(logits, dim=-1), logits


def build_model(config: ModelConfig | None = None, seed: int | None = None) -> PolicyNet:
    """A freshly initialised network; `seed` makes the initial weights reproducible."""
    if seed is not None:
        torch.manual_seed(seed)
    return PolicyNet(config or ModelConfig())


def seeded_net(n_prev: int = 1, seed: int = 1, hidden: Sequence[int] | None = None) -> PolicyNet:
    """An untrained net of the deployed shape (PAPER_HIDDEN unless given), for firmware images without
    a trained model (host_sim/target.py): He-normal weights and N(0, 0.1) biases so that its decisions
    vary with the sensors and the memory (PyTorch's default init of this deep RReLU net answers the
    same action everywhere), the memory inputs' weights x4. Same seed, same weights."""
    torch.manual_seed(seed)
    net = PolicyNet(ModelConfig(n_prev=n_prev, hidden=PAPER_HIDDEN if hidden is None else tuple(hidden)))
    with torch.no_grad():
        for m in net.layers:
            if isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.normal_(m.bias, std=0.1)
        net.layers[0].weight[:, net.config.layout.n_inputs:] *= 4.0
    return net.eval()


class TorchPolicy:
    """The rollout adapter for world.sim.rollout_batch: callable(poses (B,3), obs (B,18)) -> actions (B,).

    mode "argmax", or "sample": torch.multinomial with a torch.Generator seeded by `seed`, one draw
    per robot per decision (reproducible for a seed and an episode order). It keeps each robot's
    last n_prev executed actions (reset(B) before each batch of episodes; a batch of another size
    resets it too). shield (a world.shield.Shield, or its parameters as a dict, or None): an "ahead"
    the shield vetoes becomes the rotation the logits prefer (left if z_left >= z_right), as the
    firmware's policy_step_shielded_* do; the memory records the executed (shielded) action.
    """

    def __init__(self, net: PolicyNet, mode: str = "argmax", seed: int = 0,
                 shield: Shield | dict | None = None) -> None:
        if mode not in ("argmax", "sample"):
            raise ModelError(f"mode {mode!r}: use 'argmax' or 'sample'")
        self.net, self.mode, self.k = net.eval(), mode, int(net.config.n_prev)
        self.layout = net.config.layout
        self.shield = Shield(**shield, layout=self.layout) if isinstance(shield, dict) else shield
        if self.shield is not None and not callable(self.shield):
            raise ModelError(f"shield {shield!r}: a world.shield.Shield, a dict of its parameters or None")
        if isinstance(self.shield, Shield) and self.shield.layout != self.layout:  # the net's sensors
            self.shield = dataclasses.replace(self.shield, layout=self.layout)
        self.gen = torch.Generator().manual_seed(int(seed))
        self.prev = np.full((1, max(1, self.k)), -1, dtype=np.int64)

    def reset(self, n: int = 1) -> None:
        self.prev = np.full((max(1, int(n)), max(1, self.k)), -1, dtype=np.int64)

    def __call__(self, poses: np.ndarray, obs: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """Decide for every robot (obs (B, 18)), or, with idx, for the robots idx of the batch that reset(B)
        made (obs (len(idx), 18)): only their memories are read and advanced."""
        obs = np.asarray(obs)
        if idx is None:
            if self.prev.shape[0] != obs.shape[0]:
                self.reset(obs.shape[0])
            idx = slice(None)
        prev = self.prev[idx]
        x = torch.from_numpy(memory_features(obs, prev, self.k, self.layout.n_inputs))
        with torch.no_grad():
            logits = self.net(x)
            if self.mode == "argmax":
                a = logits.argmax(1).numpy()
            else:
                a = torch.multinomial(torch.softmax(logits.double(), 1), 1, generator=self.gen)[:, 0].numpy()
        if self.shield is not None:
            z = logits.numpy()
            a = np.asarray(self.shield(obs, a, z[:, 1] >= z[:, 2]), dtype=np.int64)
        self.prev[idx] = np.concatenate([a[:, None], prev[:, :-1]], axis=1)  # the executed action
        return a


def weights_sha256(model: nn.Module) -> str:
    """Hash of every state_dict tensor (names, dtypes, shapes, bytes) in order: equal hash = equal weights."""
    h = hashlib.sha256()
    for name, t in model.state_dict().items():
        a = t.detach().cpu().contiguous().numpy()
        h.update(f"{name}|{a.dtype.str}|{a.shape}\n".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_checkpoint(path: str | os.PathLike, model: PolicyNet, extra: dict[str, Any] | None = None) -> Path:
    """Write policy.pt atomically: {format, version, model_config, state_dict, weights_sha256, **extra}."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ckpt: dict[str, Any] = dict(extra or {})
    ckpt.update(
        format=CHECKPOINT_FORMAT,
        version=CHECKPOINT_VERSION,
        model_config=model.config.to_dict(),
        state_dict={k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        weights_sha256=weights_sha256(model),
    )
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        torch.save(ckpt, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | os.PathLike) -> tuple[PolicyNet, dict[str, Any]]:
    """Load policy.pt -> (model in eval mode, the whole checkpoint dict), for every n_prev. Checks format and version."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: no such checkpoint (make train writes build/model/policy.pt)")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ModelError(f"{path}: not a navpolicy checkpoint (format {ckpt.get('format') if isinstance(ckpt, dict) else type(ckpt)!r})")
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise ModelError(f"{path}: checkpoint version {ckpt.get('version')!r}, this code reads version {CHECKPOINT_VERSION}")
    model = PolicyNet(ModelConfig.from_dict(ckpt["model_config"]))
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    return model, ckpt
