"""The stall escape: argmax decisions, except for a window of drawn ones after a stall.

    esc = Escape(after=18, span=30)
    drew = esc.drawing(left)                            # (B,) bool: this decision is drawn from the softmax
    stall, left = esc.next(stall, left, drew, executed)  # the state after it

A robot that executes `after` decisions in a row without "ahead" (it turns in place: half a turn at
the 10 deg rotation step for the default 18) decides the next `span` decisions by a draw from the
network's softmax instead of its argmax, then returns to the argmax. The argmax policy is
deterministic, so a state in which it turns back and forth stays one; the draws leave it.

The executable specification of firmware_c/policy_escape.h and of policy_step_escape_* (bit for
bit; tests/test_escape.py). State per robot: stall (executed non-ahead actions in a row, saturating
at 65535), left (drawn decisions left in the window) and the xorshift32 state of the draws (advanced
only by drawn decisions). After each decision:
    if drew: left -= 1
    stall = 0 if executed == AHEAD else stall + 1
    if left == 0 and span > 0 and stall >= after: left = span, stall = 0
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from world.config import AHEAD

STALL_MAX = 0xFFFF


@dataclass(frozen=True)
class Escape:
    after: int = 18  # executed non-ahead actions in a row that open a window
    span: int = 30  # drawn decisions per window (0: never)

    def __post_init__(self) -> None:
        for k in ("after", "span"):
            v = getattr(self, k)
            if not (isinstance(v, (int, np.integer)) and 0 <= int(v) <= STALL_MAX):
                raise ValueError(f"Escape.{k}={v!r}: must be an integer in [0, {STALL_MAX}]")

    def params(self) -> dict[str, int]:
        return {"after": int(self.after), "span": int(self.span)}

    @staticmethod
    def drawing(left) -> np.ndarray:
        return np.asarray(left) > 0

    def next(self, stall, left, drew, executed) -> tuple[np.ndarray, np.ndarray]:
        """(stall, left) after decisions that executed `executed`; drew: drawing(left) before them."""
        stall = np.asarray(stall, dtype=np.int64)
        left = np.asarray(left, dtype=np.int64) - np.asarray(drew, dtype=np.int64)
        stall = np.where(np.asarray(executed) == AHEAD, 0, np.minimum(stall + 1, STALL_MAX))
        opens = (left == 0) & (self.span > 0) & (stall >= self.after)
        return np.where(opens, 0, stall), np.where(opens, int(self.span), left)


DEFAULT_ESCAPE = Escape()
