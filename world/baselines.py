"""Classical local planners on the network's own inputs: APF and a discrete DWA.

Both see only what the network sees, obs (B, n_inputs) = [d1..dN (px), phi (deg), ...] per robot
(the sensor layout's columns, world.config.SensorLayout, default the paper's 17 beams + phi; a layout
without phi cannot drive them),
plus (DWA) the actions they took themselves (dead reckoning); never the map or the pose.
Both are batch policies for world.sim.rollout_batch / host_sim.evaluate:

    apf = APF(APFConfig())            # state: the last action only (no rotation reversal)
    actions = apf(poses, obs)         # poses (B, 3) are ignored; actions (B,) in {0 ahead, 1 left, 2 right}
    dwa = DWA(DWAConfig())            # keeps per-robot state (stuck detection); dwa.reset() between batches
    actions = dwa(poses, obs)         # or dwa(poses, obs, idx) with idx (b,) the robots' slots in the batch

Robot frame: x ahead, y to the left; beam i points at layout.beam_angles_deg[i] (paper: d1 = -90 deg, right),
a reading d < d_max is a laser hit point at d * (cos b, sin b). The goal direction is phi.

APF (artificial potential field): force = attraction + repulsion,
    attraction  k_att * (cos phi, sin phi)                       (unit pull toward the goal direction)
    repulsion   sum over hits with rho = d - radius < rho0 of
                k_rep * (1/rho - 1/rho0) / rho^2 * (-hit / |hit|)   (Khatib's FIRAS term, rho >= rho_min)
(optionally each hit weighted by cos(beam angle)^taper, off by default), and
the force's direction psi (robot frame) is turned into a motion like the expert's rule: ahead when
|psi| <= dead_band (default v_r / 2), else rotate toward psi; with `commit` (default) a rotation is
never reversed on the next decision (the force seen by a front-only scan changes as the robot turns,
which otherwise makes it chatter left-right in place). No other memory: a U trap facing the goal is a
local minimum where the pull and the push cancel, and the robot stays there (timeout / spinning).

DWA (dynamic window, adapted to the three motions): the candidates are "rotate k steps
(k in -K..K, v_r each), then go ahead H steps"; each is scored on the sensed hit points
(treated as obstacles the robot disc must clear) by
    alpha * heading   1 - |wrap(phi_target - k v_r)| / 180            (final heading vs the goal direction)
  + beta  * clear     min(clearance along the H ahead steps, c_max) / c_max
  + gamma * progress  (H v_m cos(phi_target - k v_r)) / (H v_m)      (advance toward the goal)
  - delta * |k| / K                                                  (time spent rotating)
and candidates whose ahead steps come within `safety` px of a hit point (clearance
= distance to the hit - radius) are inadmissible. The first motion of the best candidate is
executed (k = 0: ahead; k > 0: left; k < 0: right). Stuck rule: when the dead-reckoned
progress toward the goal (sum of v_m cos(phi) over the ahead steps) over the last `stuck_window`
decisions is below `stuck_progress` px, the robot commits to a side for `escape_steps` decisions,
the more open one (sum of the ranges of the left vs right half of the beams): phi_target = phi
+ escape_offset (left) or - escape_offset (right), 120 deg by default (the robot turns away from the
goal direction and follows the obstacle with it on its other side); the next
escape on the same episode alternates the side and doubles the duration (up to 4x).
With no admissible candidate the robot rotates toward the more open side.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from world.config import AHEAD, D_MAX, LEFT, PAPER_LAYOUT, RIGHT, LayoutError, SensorLayout
from world.world import RobotConfig, wrap_deg


def _trig(layout: SensorLayout) -> tuple[np.ndarray, np.ndarray]:
    """cos, sin (n_beams,) of the layout's beam angles."""
    return np.cos(np.deg2rad(layout.angles)), np.sin(np.deg2rad(layout.angles))


def _need_phi(layout: SensorLayout, who: str) -> None:
    if not layout.phi:
        raise LayoutError(f"{who}: the sensor layout ({layout.describe()}) has no phi input; the planner steers by it")


def hit_points(obs: np.ndarray, d_max: float = D_MAX,
               layout: SensorLayout = PAPER_LAYOUT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robot-frame hit points of obs (B, n_inputs): hx, hy (B, n_beams) and valid (B, n_beams) (d < d_max)."""
    d = np.asarray(obs, dtype=np.float64)[:, :layout.n_beams]
    bc, bs = _trig(layout)
    return d * bc[None, :], d * bs[None, :], d < d_max


def _rule(psi: np.ndarray, dead_band: float) -> np.ndarray:
    """Motion toward robot-frame direction psi (deg): ahead within the band, else rotate toward it."""
    return np.where(np.abs(psi) <= dead_band, AHEAD, np.where(psi > 0, LEFT, RIGHT)).astype(np.int64)


@dataclass(frozen=True)
class APFConfig:
    k_att: float = 1.0  # attraction gain (the pull is a unit vector toward phi, times k_att)
    k_rep: float = 300.0  # repulsion gain (px^2 units): k_rep (1/rho - 1/rho0) / rho^2 per hit
    rho0: float = 60.0  # px: influence range of a hit, measured from the robot's surface (d - radius)
    rho_min: float = 2.0  # px: floor on rho (avoids an infinite push at contact)
    dead_band: float | None = None  # deg; None: v_r / 2, like the expert
    taper: float = 0.0  # hit weight cos(beam angle)^taper (0: all beams alike; > 0 fades hits at the scan edge)
    commit: bool = True  # never reverse a rotation (left right left ... chatter): keep turning the same way
    d_max: float = D_MAX  # px: readings >= d_max are "nothing hit"


class APF:
    """Artificial potential field on the layout's ranges + phi; batch policy (state: the last action, for `commit`)."""

    def __init__(self, cfg: APFConfig = APFConfig(), robot: RobotConfig = RobotConfig(),
                 layout: SensorLayout = PAPER_LAYOUT) -> None:
        _need_phi(layout, "APF")
        self.cfg, self.robot, self.layout = cfg, robot, layout
        self._bc, self._bs = _trig(layout)
        self.dead_band = robot.v_r / 2.0 if cfg.dead_band is None else float(cfg.dead_band)
        self.reset(0)

    def force(self, obs: np.ndarray) -> np.ndarray:
        """The APF force (B, 2) in the robot frame."""
        c = self.cfg
        L = self.layout
        obs = np.asarray(obs, dtype=np.float64).reshape(-1, L.n_inputs)
        phi = np.deg2rad(obs[:, L.phi_index])
        fx, fy = c.k_att * np.cos(phi), c.k_att * np.sin(phi)
        d = obs[:, :L.n_beams]
        rho = np.maximum(d - self.robot.radius, c.rho_min)
        mag = np.where((d < min(c.d_max, L.d_max_px)) & (rho < c.rho0), c.k_rep * (1.0 / rho - 1.0 / c.rho0) / rho ** 2, 0.0)
        if c.taper:
            mag = mag * np.maximum(self._bc, 0.0)[None, :] ** c.taper
        fx = fx - (mag * self._bc[None, :]).sum(axis=1)
        fy = fy - (mag * self._bs[None, :]).sum(axis=1)
        return np.stack([fx, fy], axis=1)

    def __call__(self, poses: np.ndarray | None, obs: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        f = self.force(obs)
        psi = np.rad2deg(np.arctan2(f[:, 1], f[:, 0]))
        a = _rule(psi, self.dead_band)
        if not self.cfg.commit:
            return a
        idx = np.arange(a.shape[0]) if idx is None else np.asarray(idx, dtype=np.int64).reshape(-1)
        if idx.size and int(idx.max()) >= self._last.shape[0]:
            self._last = np.concatenate([self._last, np.full(int(idx.max()) + 1 - self._last.shape[0], AHEAD)])
        prev = self._last[idx]
        a = np.where(((a == LEFT) & (prev == RIGHT)) | ((a == RIGHT) & (prev == LEFT)), prev, a)
        self._last[idx] = a
        return a

    def reset(self, n: int = 0) -> None:
        """Forget the last actions (call between batches of episodes)."""
        self._last = np.full(n, AHEAD, dtype=np.int64)


@dataclass(frozen=True)
class DWAConfig:
    max_rot_steps: int = 18  # K: candidates rotate k in -K..K steps of v_r (18 x 10 deg = 180 deg)
    horizon: int = 6  # H: ahead steps after the rotation (6 x 10 px = 60 px look-ahead)
    alpha: float = 1.0  # weight of the heading term
    beta: float = 0.6  # weight of the clearance term
    gamma: float = 0.4  # weight of the progress term
    delta: float = 0.3  # weight of the rotation-time cost
    c_max: float = 60.0  # px: clearance beyond this scores the same
    safety: float = 3.0  # px: a candidate whose ahead steps come closer than radius + safety to a hit is rejected
    stuck_window: int = 40  # decisions over which progress is measured
    stuck_progress: float = 30.0  # px of dead-reckoned progress toward the goal below which the robot is stuck
    escape_steps: int = 60  # decisions of the first escape (doubling on each new one, up to 4x)
    escape_offset: float = 120.0  # deg added to phi (toward the chosen side) while escaping
    d_max: float = D_MAX


class DWA:
    """Discrete dynamic-window planner on the layout's ranges + phi with a stuck rule; batch policy with state."""

    def __init__(self, cfg: DWAConfig = DWAConfig(), robot: RobotConfig = RobotConfig(),
                 layout: SensorLayout = PAPER_LAYOUT) -> None:
        _need_phi(layout, "DWA")
        self.cfg, self.robot, self.layout = cfg, robot, layout
        self._left = layout.angles > 0  # the beams of the left / right half (open side)
        self._right = layout.angles < 0
        K, H = cfg.max_rot_steps, cfg.horizon
        self.k = np.arange(-K, K + 1)  # (nc,)
        self.rot = self.k * robot.v_r  # deg, robot frame direction of each candidate
        th = np.deg2rad(self.rot)
        j = np.arange(1, H + 1) * robot.v_m
        self.px = j[None, :] * np.cos(th)[:, None]  # (nc, H) ahead positions, robot frame
        self.py = j[None, :] * np.sin(th)[:, None]
        self.reset(0)

    def reset(self, n: int = 0) -> None:
        """Forget every robot's state (call between batches of episodes); n pre-sizes the slots."""
        self._hist = np.zeros((n, self.cfg.stuck_window))  # progress per decision, ring buffer
        self._t = np.zeros(n, dtype=np.int64)  # decisions taken
        self._esc_left = np.zeros(n, dtype=np.int64)  # escape decisions remaining
        self._esc_side = np.zeros(n)  # +1 left, -1 right
        self._n_esc = np.zeros(n, dtype=np.int64)
        self._since = np.zeros(n, dtype=np.int64)  # decisions since the last escape ended

    def _grow(self, n: int) -> None:
        m = self._t.shape[0]
        if n <= m:
            return
        pad = n - m
        self._hist = np.concatenate([self._hist, np.zeros((pad, self.cfg.stuck_window))])
        for name in ("_t", "_esc_left", "_n_esc", "_since"):
            setattr(self, name, np.concatenate([getattr(self, name), np.zeros(pad, dtype=np.int64)]))
        self._esc_side = np.concatenate([self._esc_side, np.zeros(pad)])

    def scores(self, obs: np.ndarray, phi_target: np.ndarray) -> np.ndarray:
        """Candidate scores (B, nc); -inf for inadmissible ones."""
        c, r = self.cfg, self.robot
        hx, hy, valid = hit_points(obs, min(c.d_max, self.layout.d_max_px), self.layout)  # (B, n_beams)
        dx = self.px[None, :, :, None] - hx[:, None, None, :]  # (B, nc, H, n_beams)
        dy = self.py[None, :, :, None] - hy[:, None, None, :]
        dist = np.sqrt(dx * dx + dy * dy)
        dist = np.where(valid[:, None, None, :], dist, np.inf)
        clear = dist.min(axis=(2, 3)) - r.radius  # (B, nc)
        err = wrap_deg(phi_target[:, None] - self.rot[None, :])  # final heading vs target
        heading = 1.0 - np.abs(err) / 180.0
        progress = np.cos(np.deg2rad(err))
        s = (c.alpha * heading + c.beta * np.minimum(clear, c.c_max) / c.c_max + c.gamma * progress
             - c.delta * np.abs(self.k)[None, :] / max(1, c.max_rot_steps))
        return np.where(clear > c.safety, s, -np.inf)

    def __call__(self, poses: np.ndarray | None, obs: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        c = self.cfg
        L = self.layout
        obs = np.asarray(obs, dtype=np.float64).reshape(-1, L.n_inputs)
        B = obs.shape[0]
        idx = np.arange(B) if idx is None else np.asarray(idx, dtype=np.int64).reshape(-1)
        self._grow(int(idx.max()) + 1 if idx.size else 0)
        phi = obs[:, L.phi_index]
        d = obs[:, :L.n_beams]
        open_left = d[:, self._left].sum(axis=1) >= d[:, self._right].sum(axis=1)
        # stuck rule: too little progress over the window and not escaping -> start an escape
        prog = self._hist[idx].sum(axis=1)
        full = self._t[idx] >= c.stuck_window
        start = full & (prog < c.stuck_progress) & (self._esc_left[idx] == 0) & (self._since[idx] >= c.stuck_window)
        if start.any():
            si = idx[start]
            first = self._n_esc[si] == 0
            side = np.where(first, np.where(open_left[start], 1.0, -1.0), -self._esc_side[si])
            self._esc_side[si] = side
            self._esc_left[si] = c.escape_steps * (2 ** np.minimum(self._n_esc[si], 2))
            self._n_esc[si] += 1
        esc = self._esc_left[idx] > 0
        target = np.where(esc, wrap_deg(phi + c.escape_offset * self._esc_side[idx]), phi)
        s = self.scores(obs, target)
        best = np.argmax(s, axis=1)
        none = ~np.isfinite(s.max(axis=1))
        kbest = self.k[best]
        a = np.where(kbest == 0, AHEAD, np.where(kbest > 0, LEFT, RIGHT))
        a = np.where(none, np.where(open_left, LEFT, RIGHT), a).astype(np.int64)
        # bookkeeping: dead-reckoned progress toward the goal of this decision
        p = np.where(a == AHEAD, self.robot.v_m * np.cos(np.deg2rad(phi)), 0.0)
        self._hist[idx, self._t[idx] % c.stuck_window] = p
        self._t[idx] += 1
        self._esc_left[idx] = np.maximum(self._esc_left[idx] - esc, 0)
        self._since[idx] = np.where(esc, 0, self._since[idx] + 1)
        return a


def config_doc(cfg: APFConfig | DWAConfig) -> dict:
    """The config as a JSON-able dict (for metrics.json)."""
    return asdict(cfg)
