"""Constants shared by every stage: the sensor layout, the labels, the dataset columns.

Units: 1 px = 1 cm. Angles in the dataset and at every API are degrees;
`phi` is the signed angle from the heading to the goal, in (-180, 180],
positive when the goal is to the robot's left (counter-clockwise, y up).

The sensor layout is a parameter (SensorLayout): n_beams ranges d1..dN at beam_angles_deg
relative to the heading (ascending: d1 is the rightmost beam), clipped to d_max_px, then phi
(if phi) and the goal distance in px clamped to [0, goal_dist_max_px] (if goal_dist). The paper's
layout PAPER_LAYOUT is the default everywhere: 17 beams over the front 180 deg, d_max 500 px, phi:
d1 is the rightmost beam (-90 deg), d9 straight ahead, d17 the leftmost (+90 deg). The module
constants N_BEAMS, D_MAX, BEAM_ANGLES_DEG, N_INPUTS, FEATURE_COLUMNS, CSV_COLUMNS are the paper
layout's.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

PHI_RANGE_DEG: tuple[float, float] = (-180.0, 180.0)  # half-open: (-180, 180]
# eq. 10: the model's input rescale (part of the model and of the ONNX graph)
PHI_SCALE: float = 360.0
RAW_INT16_MAX = 32767  # d_max_px and goal_dist_max_px reach the C API as int16 px


class LayoutError(ValueError):
    """A sensor layout that cannot be used; the message names the bad value."""


def default_beam_angles(n_beams: int, fov_deg: float) -> tuple[float, ...]:
    """The default angles (deg, ascending, d1 first): evenly spread over the fov, centred on the heading.
    fov < 360: linspace(-fov/2, fov/2, n) (n = 1: straight ahead); fov = 360: n angles 360/n apart,
    symmetric about the heading, so that -180 and +180 never both appear."""
    if n_beams == 1:
        return (0.0,)
    if fov_deg >= 360.0:
        return tuple(float((i - (n_beams - 1) / 2.0) * (360.0 / n_beams)) for i in range(n_beams))
    return tuple(float(a) for a in np.linspace(-fov_deg / 2.0, fov_deg / 2.0, n_beams))


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


@dataclass(frozen=True)
class SensorLayout:
    """What the network sees, in this column order: d1..dN (px), phi (deg) if phi, goal_dist (px) if goal_dist.

    n_beams >= 1; 0 < fov_deg <= 360; beam_angles_deg: n_beams strictly ascending angles relative to
    the heading (None: default_beam_angles), inside [-fov/2, fov/2] (fov = 360: inside [-180, 180],
    less than 360 deg apart); 0 < d_max_px <= 32767; 0 < goal_dist_max_px <= 32767."""

    n_beams: int = 17
    fov_deg: float = 180.0
    beam_angles_deg: tuple[float, ...] | None = None
    d_max_px: float = 500.0
    phi: bool = True
    goal_dist: bool = False
    goal_dist_max_px: float = 2000.0

    def __post_init__(self) -> None:
        n = self.n_beams
        if not _is_int(n) or n < 1:
            raise LayoutError(f"sensor layout: n_beams={n!r} must be an integer >= 1")
        object.__setattr__(self, "n_beams", int(n))
        fov = self.fov_deg
        if not _is_num(fov) or not math.isfinite(fov) or not 0.0 < fov <= 360.0:
            raise LayoutError(f"sensor layout: fov_deg={fov!r} must be a number in (0, 360]")
        object.__setattr__(self, "fov_deg", float(fov))
        for name in ("d_max_px", "goal_dist_max_px"):
            v = getattr(self, name)
            if not _is_num(v) or not math.isfinite(v) or not 0.0 < v <= RAW_INT16_MAX:
                raise LayoutError(f"sensor layout: {name}={v!r} must be a number in (0, {RAW_INT16_MAX}] px")
            object.__setattr__(self, name, float(v))
        for name in ("phi", "goal_dist"):
            v = getattr(self, name)
            if not isinstance(v, (bool, np.bool_)):
                raise LayoutError(f"sensor layout: {name}={v!r} must be true or false")
            object.__setattr__(self, name, bool(v))
        ang = self.beam_angles_deg
        if ang is None:
            ang = default_beam_angles(self.n_beams, self.fov_deg)
        if isinstance(ang, (str, bytes)) or not hasattr(ang, "__len__"):
            raise LayoutError(f"sensor layout: beam_angles_deg={ang!r} must be a list of {self.n_beams} numbers")
        ang = list(ang.tolist() if isinstance(ang, np.ndarray) else ang)
        if len(ang) != self.n_beams:
            raise LayoutError(f"sensor layout: beam_angles_deg has {len(ang)} angles, n_beams is {self.n_beams}")
        for i, a in enumerate(ang):
            if not _is_num(a) or not math.isfinite(a):
                raise LayoutError(f"sensor layout: beam_angles_deg[{i}]={a!r} (d{i + 1}) is not a finite number")
        ang = [float(a) for a in ang]
        half = self.fov_deg / 2.0
        for i, a in enumerate(ang):
            if not -half - 1e-9 <= a <= half + 1e-9:
                raise LayoutError(f"sensor layout: beam_angles_deg[{i}]={a!r} (d{i + 1}) is outside the field of view "
                                  f"[{-half:g}, {half:g}] deg")
        for i in range(1, len(ang)):
            if not ang[i] > ang[i - 1]:
                raise LayoutError(f"sensor layout: beam_angles_deg must ascend (d1 rightmost): d{i + 1}={ang[i]!r} "
                                  f"after d{i}={ang[i - 1]!r}")
        if ang[-1] - ang[0] >= 360.0:
            raise LayoutError(f"sensor layout: beam_angles_deg from {ang[0]!r} to {ang[-1]!r} deg: the first and the "
                              "last beam point the same way (less than 360 deg apart, please)")
        object.__setattr__(self, "beam_angles_deg", tuple(ang))

    # ---- the columns
    @property
    def angles(self) -> np.ndarray:
        """(n_beams,) float64 beam angles (deg) relative to the heading, d1 first."""
        return np.array(self.beam_angles_deg, dtype=np.float64)

    @property
    def columns(self) -> tuple[str, ...]:
        """The sensor input columns: d1..dN, then phi, then goal_dist (those present)."""
        return (tuple(f"d{i}" for i in range(1, self.n_beams + 1)) + (("phi",) if self.phi else ())
                + (("goal_dist",) if self.goal_dist else ()))

    @property
    def n_inputs(self) -> int:
        return self.n_beams + int(self.phi) + int(self.goal_dist)

    @property
    def phi_index(self) -> int | None:
        return self.n_beams if self.phi else None

    @property
    def goal_dist_index(self) -> int | None:
        return self.n_beams + int(self.phi) if self.goal_dist else None

    def input_scale(self, phi_scale: float = PHI_SCALE) -> np.ndarray:
        """(n_inputs,) float64 multipliers of eq. 10: 1/d_max_px per range, 1/phi_scale, 1/goal_dist_max_px."""
        s = [1.0 / self.d_max_px] * self.n_beams + ([1.0 / phi_scale] if self.phi else [])
        return np.array(s + ([1.0 / self.goal_dist_max_px] if self.goal_dist else []), dtype=np.float64)

    def front_cone(self, half_deg: float = 90.0) -> np.ndarray:
        """Indices (0-based) of the beams within +-half_deg of the heading (the shield's cone)."""
        return np.flatnonzero(np.abs(self.angles) <= half_deg + 1e-9)

    def describe(self) -> str:
        extra = "".join([", phi" if self.phi else "", f", goal_dist (0..{self.goal_dist_max_px:g} px)" if self.goal_dist else ""])
        return f"{self.n_beams} beams over {self.fov_deg:g} deg, d_max {self.d_max_px:g} px{extra}"

    # ---- JSON
    def to_dict(self) -> dict[str, Any]:
        return {"n_beams": self.n_beams, "fov_deg": self.fov_deg, "beam_angles_deg": list(self.beam_angles_deg),
                "d_max_px": self.d_max_px, "phi": self.phi, "goal_dist": self.goal_dist,
                "goal_dist_max_px": self.goal_dist_max_px}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: Any, where: str = "sensor layout") -> "SensorLayout":
        """The inverse of to_dict; n_beams and fov_deg are required, the other keys default. Unknown keys fail."""
        if not isinstance(d, dict):
            raise LayoutError(f"{where}: {d!r} is not a JSON object")
        unknown = sorted(set(d) - set(cls.__dataclass_fields__))
        if unknown:
            raise LayoutError(f"{where}: unknown keys {unknown}; known: {sorted(cls.__dataclass_fields__)}")
        missing = [k for k in ("n_beams", "fov_deg") if k not in d]
        if missing:
            raise LayoutError(f"{where}: missing {missing}")
        try:
            return cls(**d)
        except LayoutError as e:
            raise LayoutError(f"{where}: {str(e).removeprefix('sensor layout: ')}") from None

    @classmethod
    def from_json(cls, text: str, where: str = "sensor layout") -> "SensorLayout":
        try:
            d = json.loads(text)
        except (TypeError, ValueError) as e:
            raise LayoutError(f"{where}: not JSON ({e}): {str(text)[:80]!r}") from None
        return cls.from_dict(d, where)


PAPER_LAYOUT = SensorLayout()


def layout_from_metadata(meta: dict[str, str], where: str = "model") -> SensorLayout:
    """The layout of an ONNX model's metadata_props (as a dict of strings): its `sensor_layout` JSON,
    or the paper's layout when the key is absent."""
    text = meta.get("sensor_layout")
    return PAPER_LAYOUT if text is None else SensorLayout.from_json(text, f"{where}: metadata sensor_layout")


def layout_from_columns(header: tuple[str, ...] | list[str]) -> tuple[int, bool, bool]:
    """(n_beams, phi, goal_dist) of a header that starts d1..dN [phi] [goal_dist]. Raises LayoutError."""
    n = 0
    while n < len(header) and header[n] == f"d{n + 1}":
        n += 1
    if n == 0:
        raise LayoutError(f"header {','.join(header)[:80]!r}: does not start with the beam column d1")
    phi = n < len(header) and header[n] == "phi"
    gd = n + int(phi) < len(header) and header[n + int(phi)] == "goal_dist"
    return n, phi, gd


N_BEAMS: int = PAPER_LAYOUT.n_beams
D_MAX: float = PAPER_LAYOUT.d_max_px  # px: 5 m at 1 px = 1 cm
BEAM_ANGLES_DEG: np.ndarray = np.linspace(-90.0, 90.0, N_BEAMS)
N_INPUTS: int = PAPER_LAYOUT.n_inputs  # d1..d17, phi

# eq. 20
LABELS: tuple[str, ...] = ("ahead", "left", "right")
AHEAD, LEFT, RIGHT = 0, 1, 2
N_ACTIONS: int = len(LABELS)

FEATURE_COLUMNS: tuple[str, ...] = PAPER_LAYOUT.columns
CSV_COLUMNS: tuple[str, ...] = FEATURE_COLUMNS + ("label",)
