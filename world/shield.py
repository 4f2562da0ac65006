"""The ahead shield: an integer veto of "ahead" when a sensed hit point would come too close.

    clear = ahead_clear(ranges_px, step_px=10, radius_px=12, margin_px=2)     # (B,) bool
    action = shield_action(ranges_px, action, prefer_left, ...)               # AHEAD -> a rotation if not clear

The executable specification of firmware_c/policy_shield.h (bit for bit; tests/test_shield.py).
The shield looks at the beams of the sensor layout (world/config.py SensorLayout, default the
paper's: beam i = 0..16 at -90 + 11.25 i deg from the heading) in its front cone, the beams with
|angle| <= 90 deg, chosen by angle, not by index (a 270 or 360 deg laser's rear beams do not vote).
A cone beam's hit point, in the robot frame after one step ahead, in whole px:
    d  = min(max(range_i, 0), 4096)                  (raw int px; the clamp keeps int32 exact)
    hx = (d * C_i + 2^13) >> 14,  hy = (d * S_i + 2^13) >> 14     (C_i, S_i = round(2^14 cos / sin))
    dist2 = (hx - step_px)^2 + hy^2
Ahead is clear when every cone beam has dist2 > (radius_px + margin_px)^2. The shield replaces an
"ahead" that is not clear by a rotation: left if prefer_left else right (the firmware passes the
network's own preference, out[left] >= out[right]). Points between beams are not seen: the
shield lowers the collision rate of a policy, it is not a proof of safety.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from world.config import AHEAD, BEAM_ANGLES_DEG, LEFT, PAPER_LAYOUT, RIGHT, SensorLayout

Q = 14
CONE_HALF_DEG = 90.0  # the front cone: beams with |angle| <= 90 deg
BEAM_DEG = tuple(float(a) for a in BEAM_ANGLES_DEG)  # the paper's: -90 + 11.25 i, exact in binary
D_CLAMP = 4096


def q14_trig(angles_deg) -> tuple[np.ndarray, np.ndarray]:
    """round(2^14 cos a), round(2^14 sin a) (int64) of angles in deg."""
    c = np.array([int(round(math.cos(math.radians(float(a))) * (1 << Q))) for a in angles_deg], dtype=np.int64)
    s = np.array([int(round(math.sin(math.radians(float(a))) * (1 << Q))) for a in angles_deg], dtype=np.int64)
    return c, s


COS_Q14, SIN_Q14 = q14_trig(BEAM_DEG)  # the paper layout's (all 17 beams are in its cone)


def cone(layout: SensorLayout = PAPER_LAYOUT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shield's beams of a layout: (indices (0-based), COS_Q14, SIN_Q14) of the beams with |angle| <= 90."""
    idx = layout.front_cone(CONE_HALF_DEG)
    c, s = q14_trig(layout.angles[idx])
    return idx, c, s


def ahead_clear(ranges_px, step_px: int = 10, radius_px: int = 12, margin_px: int = 2,
                layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """(B,) bool for integer ranges (B, n_beams) in px (a layout without a beam in the cone: always clear)."""
    idx, cq, sq = cone(layout)
    d = np.clip(np.asarray(ranges_px, dtype=np.int64).reshape(-1, layout.n_beams)[:, idx], 0, D_CLAMP)
    hx = (d * cq + (1 << (Q - 1))) >> Q
    hy = (d * sq + (1 << (Q - 1))) >> Q
    dist2 = (hx - int(step_px)) ** 2 + hy ** 2
    lim = (int(radius_px) + int(margin_px)) ** 2
    return np.all(dist2 > lim, axis=1)


def shield_action(ranges_px, action, prefer_left, step_px: int = 10, radius_px: int = 12,
                  margin_px: int = 2, layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """(B,) actions: "ahead" where it is not clear becomes left (prefer_left) or right."""
    a = np.asarray(action, dtype=np.int64).reshape(-1)
    clear = ahead_clear(ranges_px, step_px, radius_px, margin_px, layout)
    turn = np.where(np.asarray(prefer_left, dtype=bool).reshape(-1), LEFT, RIGHT)
    return np.where((a == AHEAD) & ~clear, turn, a)


def ranges_px(obs: np.ndarray, d_max: int | None = None, layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """Float observations (B, >= n_beams) in px -> the integer px the firmware's float entry passes on
    (firmware_c/policy_f32.c: NaN -> 0, clamp to [0, d_max] (default the layout's), then (int)(x + 0.5f) in float32)."""
    d_max = int(layout.d_max_px) if d_max is None else d_max
    d = np.asarray(obs, dtype=np.float32)[:, :layout.n_beams]
    d = np.where(np.isnan(d), np.float32(0), d)
    d = np.clip(d, np.float32(0), np.float32(d_max)).astype(np.float32)
    return np.floor((d + np.float32(0.5)).astype(np.float32)).astype(np.int64)


@dataclass(frozen=True)
class Shield:
    """The shield's parameters (px) as one callable: shield(sensors, action, prefer_left) -> actions.
    Integer sensors are taken as the raw px the firmware's raw entries see; float sensors are
    rounded as the float entry does (ranges_px). The firmware's default is DEFAULT. layout: the
    sensors' (the shield reads d1..dN and votes with the beams of its front cone)."""
    step_px: int = 10
    radius_px: int = 12
    margin_px: int = 2
    d_max: int | None = None  # None: the layout's d_max_px
    layout: SensorLayout = PAPER_LAYOUT

    def params(self) -> dict[str, int]:
        return {"step_px": self.step_px, "radius_px": self.radius_px, "margin_px": self.margin_px}

    def __call__(self, sensors, action, prefer_left) -> np.ndarray:
        s = np.atleast_2d(np.asarray(sensors))
        n = self.layout.n_beams
        r = s[:, :n] if np.issubdtype(s.dtype, np.integer) else ranges_px(s, self.d_max, self.layout)
        return shield_action(r, action, prefer_left, **self.params(), layout=self.layout)


# the deployed shield (make eval's +shield policies, the firmware images): the paper's robot
# (RobotConfig: step 10 px, radius 12 px) + a 4 px margin
DEFAULT_SHIELD: dict[str, int] = {"step_px": 10, "radius_px": 12, "margin_px": 4}
