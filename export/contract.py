"""The firmware contract, defined once (firmware_c/policy.h holds its C twins).

Two kinds of contract (export/README.md, "Contracts"):

- **nav**: a navigation policy. Its inputs follow a sensor layout (SensorLayout): n_beams range
  beams d1..dN (px, [0, d_max_px]), then phi (the goal bearing, centidegrees (-18000, 18000]) if the
  layout has it, then goal_dist (px, [0, goal_dist_max_px]) if it has it, then the one-hot blocks of
  n_prev previous actions. The paper default (PAPER_LAYOUT: 17 beams over 180 deg, d_max 500 px,
  phi, no goal distance) is what a model without `sensor_layout` metadata gets.
- **generic**: any MLP without navigation metadata: a plain input vector x (n_in,), per input a
  domain [lo_i, hi_i] from the calibration data and a raw unit 2^-p_i (GenericInputs).

Module constants (the paper default; every module of export/ takes them from here):

    N_RANGES     17     range beams d1..d17, px
    N_SENSORS    18     d1..d17, phi
    N_ACTIONS    3      outputs (ahead, left, right) and the width of one previous-action one-hot block
    MAX_PREV     4      previous actions a short-memory model may take as inputs (n_prev)
    D_MAX_PX     500    range domain [0, D_MAX_PX] px
    PHI_RAW_MAX  18000  phi domain (-PHI_RAW_MAX, PHI_RAW_MAX] centidegrees
    PHI_UNIT     100    raw phi units (centidegrees) per degree
    MEM_NONE     0xFF   policy_memory_t entry: no previous action
    SENSOR_COLUMNS      the CSV / ONNX input column names of the paper's sensors
Stdlib only.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

N_RANGES = 17
N_SENSORS = N_RANGES + 1
N_ACTIONS = 3
ACTION_LABELS = ("ahead", "left", "right")
MAX_PREV = 4
D_MAX_PX = 500
PHI_RAW_MAX = 18000
PHI_UNIT = 100
MEM_NONE = 0xFF
GOAL_DIST_MAX_PX = 2000
SENSOR_COLUMNS = tuple(f"d{i}" for i in range(1, N_RANGES + 1)) + ("phi",)
MAX_BEAMS = 1024        # beams a layout may have (the C arrays are sized by it only through the header)
LAYOUT_KEYS = ("n_beams", "fov_deg", "beam_angles_deg", "d_max_px", "phi", "goal_dist", "goal_dist_max_px")


class ContractError(ValueError):
    """A sensor layout or a generic input domain that the firmware cannot take; names the value."""


def _linspace(a: float, b: float, n: int) -> tuple[float, ...]:
    if n == 1:
        return ((a + b) / 2.0,)
    return tuple(a + (b - a) * i / (n - 1) for i in range(n))


def _int_px(name: str, v) -> int:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ContractError(f"sensor layout {name}={v!r} is not a number") from None
    if not math.isfinite(f) or f != int(f) or not 1 <= f <= 32767:
        raise ContractError(f"sensor layout {name}={v!r}: must be a whole number of px in 1..32767 (int16 raw units)")
    return int(f)


@dataclass(frozen=True)
class SensorLayout:
    """What a navigation policy senses: n_beams ranges at beam_angles_deg (relative to the heading,
    ascending, d1 first), their d_max_px, and whether the goal bearing phi and the goal distance
    (px, up to goal_dist_max_px) are inputs. Inputs in order: d1..dN, [phi], [goal_dist]."""
    n_beams: int = N_RANGES
    fov_deg: float = 180.0
    beam_angles_deg: tuple = field(default_factory=lambda: _linspace(-90.0, 90.0, N_RANGES))
    d_max_px: int = D_MAX_PX
    phi: bool = True
    goal_dist: bool = False
    goal_dist_max_px: int = GOAL_DIST_MAX_PX

    def __post_init__(self) -> None:
        n = self.n_beams
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_BEAMS:
            raise ContractError(f"sensor layout n_beams={n!r}: must be an integer in 1..{MAX_BEAMS}")
        fov = float(self.fov_deg)
        if not math.isfinite(fov) or not 0.0 <= fov <= 360.0:
            raise ContractError(f"sensor layout fov_deg={self.fov_deg!r}: must be in [0, 360]")
        ang = tuple(float(a) for a in self.beam_angles_deg)
        if len(ang) != n:
            raise ContractError(f"sensor layout beam_angles_deg has {len(ang)} angles; n_beams is {n}")
        if any(not math.isfinite(a) or not -180.0 <= a <= 180.0 for a in ang):
            raise ContractError(f"sensor layout beam_angles_deg {list(ang)[:8]}...: every angle must be in [-180, 180] deg")
        if any(b <= a for a, b in zip(ang, ang[1:])):
            raise ContractError(f"sensor layout beam_angles_deg {list(ang)[:8]}...: must be strictly ascending (d1 first)")
        object.__setattr__(self, "fov_deg", fov)
        object.__setattr__(self, "beam_angles_deg", ang)
        object.__setattr__(self, "d_max_px", _int_px("d_max_px", self.d_max_px))
        object.__setattr__(self, "goal_dist_max_px", _int_px("goal_dist_max_px", self.goal_dist_max_px))
        for k in ("phi", "goal_dist"):
            if not isinstance(getattr(self, k), bool):
                raise ContractError(f"sensor layout {k}={getattr(self, k)!r}: must be true or false")

    @property
    def n_sensors(self) -> int:
        """Sensor inputs: the beams, phi and goal_dist as the layout has them."""
        return self.n_beams + int(self.phi) + int(self.goal_dist)

    @property
    def phi_index(self) -> int | None:
        return self.n_beams if self.phi else None

    @property
    def goal_index(self) -> int | None:
        return self.n_beams + int(self.phi) if self.goal_dist else None

    @property
    def is_paper(self) -> bool:
        return self == PAPER_LAYOUT

    def sensor_columns(self) -> list[str]:
        return [f"d{i}" for i in range(1, self.n_beams + 1)] + (["phi"] if self.phi else []) + \
            (["goal_dist"] if self.goal_dist else [])

    def angles_cdeg(self) -> list[int]:
        """The beam angles in centidegrees, rounded half away from zero (the header's POLICY_BEAM_ANGLES_CDEG)."""
        return [int(math.copysign(math.floor(abs(a) * PHI_UNIT + 0.5), a)) for a in self.beam_angles_deg]

    def as_dict(self) -> dict:
        return {"n_beams": self.n_beams, "fov_deg": self.fov_deg, "beam_angles_deg": list(self.beam_angles_deg),
                "d_max_px": float(self.d_max_px), "phi": self.phi, "goal_dist": self.goal_dist,
                "goal_dist_max_px": float(self.goal_dist_max_px)}

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict, where: str = "sensor_layout") -> "SensorLayout":
        if not isinstance(d, dict):
            raise ContractError(f"{where}: {d!r} is not a JSON object with the keys {list(LAYOUT_KEYS)}")
        extra = sorted(set(d) - set(LAYOUT_KEYS))
        if extra:
            raise ContractError(f"{where}: unknown key(s) {extra}; the keys are {list(LAYOUT_KEYS)}")
        n = d.get("n_beams", N_RANGES)
        if isinstance(n, float) and n == int(n):
            n = int(n)
        fov = d.get("fov_deg", 180.0)
        ang = d.get("beam_angles_deg")
        if ang is None:  # evenly over the field of view (a 360 deg field: no beam twice at +-180)
            try:
                f = float(fov)
                ang = _linspace(-f / 2, f / 2, n) if f < 360.0 else tuple(-180.0 + 360.0 * (i + 1) / n for i in range(n))
            except (TypeError, ValueError):
                raise ContractError(f"{where}: fov_deg={fov!r} is not a number") from None
        if not isinstance(ang, (list, tuple)):
            raise ContractError(f"{where}: beam_angles_deg={ang!r} is not a list of numbers")
        try:
            return cls(n_beams=n, fov_deg=float(fov), beam_angles_deg=tuple(float(a) for a in ang),
                       d_max_px=d.get("d_max_px", D_MAX_PX), phi=d.get("phi", True), goal_dist=d.get("goal_dist", False),
                       goal_dist_max_px=d.get("goal_dist_max_px", GOAL_DIST_MAX_PX))
        except ContractError as e:
            raise ContractError(f"{where}: {e}") from None
        except (TypeError, ValueError) as e:
            raise ContractError(f"{where}: {e}") from None

    @classmethod
    def from_json(cls, text: str, where: str = "sensor_layout") -> "SensorLayout":
        try:
            d = json.loads(text)
        except ValueError as e:
            raise ContractError(f"{where}: {text[:120]!r} is not JSON ({e})") from None
        return cls.from_dict(d, where)


PAPER_LAYOUT = SensorLayout()


def n_inputs(n_prev: int, layout: SensorLayout = PAPER_LAYOUT) -> int:
    """Input width of a nav model remembering n_prev previous actions: the sensors + 3 one-hots each."""
    return layout.n_sensors + N_ACTIONS * int(n_prev)


def input_columns(n_prev: int, layout: SensorLayout = PAPER_LAYOUT) -> list[str]:
    """The input column names of a nav model with n_prev previous actions (the ONNX `input_columns`)."""
    return layout.sensor_columns() + [f"prev{j + 1}_{a}" for j in range(int(n_prev)) for a in ACTION_LABELS]


# --- the generic contract ------------------------------------------------------------------------

GENERIC_RAW_BOUND = 1024  # a generic input's raw domain: max |raw| in (512, 1024] (the unit is 2^-p)
GENERIC_P_RANGE = (-100, 100)  # raw unit exponents (2^p must be a normal float32 with room)


@dataclass(frozen=True)
class GenericInputs:
    """The input domain of a generic model: per input i, [lo_i, hi_i] and the centre c_i (float32
    values), and the raw unit 2^-p_i of the integer entry: raw_i = round_half_away((x_i - c_i) * 2^p_i)
    in float32, |raw_i| <= 1024; the real value of raw_i is c_i + raw_i * 2^-p_i."""
    lo: tuple
    hi: tuple
    p: tuple
    center: tuple

    @property
    def n_in(self) -> int:
        return len(self.lo)

    def raw_lo(self) -> list[int]:
        return [_round_f32_scaled(_f32(lo - c), p) for lo, c, p in zip(self.lo, self.center, self.p)]

    def raw_hi(self) -> list[int]:
        return [_round_f32_scaled(_f32(hi - c), p) for hi, c, p in zip(self.hi, self.center, self.p)]

    def as_dict(self) -> dict:
        return {"kind": "generic", "in_lo": list(self.lo), "in_hi": list(self.hi), "in_p": list(self.p),
                "in_center": list(self.center), "raw_lo": self.raw_lo(), "raw_hi": self.raw_hi()}

    @classmethod
    def from_dict(cls, d: dict) -> "GenericInputs":
        return cls(tuple(float(v) for v in d["in_lo"]), tuple(float(v) for v in d["in_hi"]),
                   tuple(int(v) for v in d["in_p"]), tuple(float(v) for v in d["in_center"]))


def _f32(v: float) -> float:
    import struct
    return struct.unpack("<f", struct.pack("<f", v))[0]


def _round_f32_scaled(x: float, p: int) -> int:
    """round_half_away(x * 2^p) for a float32 x (x * 2^p is exact: a power of two)."""
    c = math.ldexp(x, p)
    return int(math.copysign(math.floor(abs(c) + 0.5), c))


def generic_inputs(lo, hi) -> GenericInputs:
    """The generic domain from per-input calibration minima / maxima (export/README.md, "Generic
    contract"): [lo_i, hi_i] rounded outward to float32; a constant column c gets [c - 1, c + 1];
    the centre c_i = float32((lo_i + hi_i) / 2); p_i the largest exponent with
    max(|lo_i - c_i|, |hi_i - c_i|) * 2^p_i <= GENERIC_RAW_BOUND (differences in float32)."""
    los, his, ps, cs = [], [], [], []
    for i, (a, b) in enumerate(zip(lo, hi)):
        a, b = float(a), float(b)
        if not (math.isfinite(a) and math.isfinite(b)) or a > b:
            raise ContractError(f"input {i}: calibration range [{a!r}, {b!r}] is not a finite interval")
        if a == b:
            a, b = a - 1.0, b + 1.0
        a32, b32 = _f32(a), _f32(b)
        if a32 > a:
            a32 = _f32(a32 - abs(a32) * 2.0 ** -23 - 1e-45)
        if b32 < b:
            b32 = _f32(b32 + abs(b32) * 2.0 ** -23 + 1e-45)
        if not (math.isfinite(a32) and math.isfinite(b32)):
            raise ContractError(f"input {i}: calibration range [{a!r}, {b!r}] is beyond float32")
        c = _f32((a32 + b32) / 2.0)
        m = max(abs(_f32(a32 - c)), abs(_f32(b32 - c)))
        p = GENERIC_P_RANGE[1] if m == 0 else int(math.floor(math.log2(GENERIC_RAW_BOUND / m)))
        while m * 2.0 ** p > GENERIC_RAW_BOUND:
            p -= 1
        while m > 0 and m * 2.0 ** (p + 1) <= GENERIC_RAW_BOUND and p < GENERIC_P_RANGE[1]:
            p += 1
        if not GENERIC_P_RANGE[0] <= p <= GENERIC_P_RANGE[1]:
            raise ContractError(f"input {i}: calibration range [{a!r}, {b!r}] needs a raw unit 2^{-p}, outside "
                                f"2^{-GENERIC_P_RANGE[1]}..2^{-GENERIC_P_RANGE[0]}")
        los.append(a32), his.append(b32), ps.append(p), cs.append(c)
    return GenericInputs(tuple(los), tuple(his), tuple(ps), tuple(cs))
