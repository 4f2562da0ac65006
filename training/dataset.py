"""The dataset format of eq. 5: CSV rows `d1,...,d17,phi,label` plus a JSON sidecar.

    X  float32 (N, 18)  raw units: d1..d17 in px [0, D_MAX], phi in degrees (-180, 180]
    y  int64   (N,)     label per eq. 20: 0 ahead, 1 left, 2 right

The sensor columns follow the dataset's sensor layout (world.config.SensorLayout): d1..dN, then
`phi` if the layout has it, then `goal_dist` (px in [0, goal_dist_max_px]) if it has that; the
paper's layout (the default) gives the 18 columns above. A dataset of another layout records it in
its sidecar (<csv>.json, key "sensor_layout", the layout's JSON); no such key means the paper's
layout. read_csv takes the layout from the sidecar (or checks a given one against it and against
the header) and returns it as Dataset.layout.

Rows of a short-memory model (n_prev = k > 0: the closed-loop rows of training.train's memory
path, visited.csv) carry the k one-hot blocks of the previous actions between phi and the label:
`d1,...,d17,phi,prev1_ahead,prev1_left,prev1_right,...,label` (training.model.input_columns),
each cell 0 or 1, at most one 1 per block; X is then (N, n_inputs + 3k). read_csv(path, n_prev=k)
reads them (export/build.py read_inputs_csv reads the same columns for calibration).

`read_csv` validates every cell and raises `DatasetError` naming the file,
the line (1-based, the header is line 1) and the bad value. `write_csv`
writes atomically (temporary file in the same folder, then rename), so a
reader never sees a half-written file.
"""
from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from world.config import LABELS, N_ACTIONS, PAPER_LAYOUT, LayoutError, SensorLayout, layout_from_columns
from world.fileio import atomic_write_text, sha256_file


FORMAT_VERSION = 1


class DatasetError(ValueError):
    """A dataset file that does not follow the format; the message names file, line and value."""


@dataclass(frozen=True)
class Dataset:
    X: np.ndarray  # float32 (N, layout.n_inputs + 3 n_prev)
    y: np.ndarray  # int64 (N,)
    path: Path | None = None
    layout: SensorLayout = PAPER_LAYOUT

    def __len__(self) -> int:
        return int(self.y.shape[0])


def _fail(path: Path, line: int, msg: str) -> DatasetError:
    return DatasetError(f"{path}:{line}: {msg}")


def columns(n_prev: int = 0, layout: SensorLayout = PAPER_LAYOUT) -> tuple[str, ...]:
    """The CSV header for rows of the layout with n_prev previous actions (paper layout, n_prev = 0: CSV_COLUMNS)."""
    return layout.columns + tuple(f"prev{j + 1}_{a}" for j in range(n_prev) for a in LABELS) + ("label",)


def sidecar_layout(path: str | os.PathLike) -> SensorLayout | None:
    """The layout recorded in <path>.json ("sensor_layout"), PAPER_LAYOUT for a sidecar without it,
    None when there is no sidecar. Raises DatasetError for a sidecar that cannot be read."""
    side = Path(path).with_suffix(".json")
    if not side.is_file():
        return None
    try:
        meta = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise DatasetError(f"{side}: the dataset's sidecar is not readable JSON ({e})") from None
    if not isinstance(meta, dict) or "sensor_layout" not in meta:
        return PAPER_LAYOUT
    try:
        return SensorLayout.from_dict(meta["sensor_layout"], f"{side}: sensor_layout")
    except LayoutError as e:
        raise DatasetError(str(e)) from None


def read_csv(path: str | os.PathLike, d_max: float | None = None, n_prev: int = 0,
             layout: SensorLayout | None = None) -> Dataset:
    """Read and validate a dataset CSV (n_prev > 0: with the memory columns). Raises DatasetError on
    the first bad cell. The layout: `layout` if given (it must agree with the sidecar's, if any),
    else the sidecar's (sidecar_layout), else the paper's; the header must be its columns. d_max
    (default the layout's d_max_px) bounds the ranges."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file (make data writes build/data/expert.csv)")
    side = sidecar_layout(path)
    if layout is not None and side is not None and side != layout:
        raise DatasetError(f"{path}: the dataset's sensor layout ({side.describe()}, {path.with_suffix('.json')}) "
                           f"is not the expected one ({layout.describe()})")
    layout = layout or side or PAPER_LAYOUT
    rows_x: list[list[float]] = []
    rows_y: list[int] = []
    try:
        return _read_rows(path, layout.d_max_px if d_max is None else d_max, rows_x, rows_y, int(n_prev), layout)
    except UnicodeDecodeError as e:
        raise DatasetError(f"{path}: not a text (UTF-8) file ({e.reason} at byte {e.start})") from None


def _header_hint(header: list[str], layout: SensorLayout) -> str:
    try:
        n, phi, gd = layout_from_columns(header)
    except LayoutError:
        return ""
    if (n, phi, gd) == (layout.n_beams, layout.phi, layout.goal_dist):
        return ""
    got = f"{n} beams" + (", phi" if phi else "") + (", goal_dist" if gd else "")
    return (f" (the header has {got}; the layout {layout.describe()} is the sidecar's or the paper's: "
            "a dataset of another layout needs its sidecar <csv>.json with its sensor_layout)")


def _read_rows(path: Path, d_max: float, rows_x: list[list[float]], rows_y: list[int], n_prev: int = 0,
               layout: SensorLayout = PAPER_LAYOUT) -> Dataset:
    cols = columns(n_prev, layout)
    nb, ns = layout.n_beams, layout.n_inputs
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            raise DatasetError(f"{path}:1: empty file, expected the header {','.join(cols)}") from None
        header = [h.strip() for h in header]
        if tuple(header) != cols:
            raise _fail(path, 1, f"header {','.join(header)!r} is not the expected {','.join(cols)!r}"
                        + _header_hint(header, layout))
        for lineno, row in enumerate(reader, start=2):
            if not row:
                continue  # tolerate a trailing blank line
            if len(row) != len(cols):
                text = ",".join(row)
                text = text if len(text) <= 100 else text[:40] + " ... " + text[-40:]
                raise _fail(path, lineno, f"{len(row)} columns, expected {len(cols)}: {text!r}")
            vals: list[float] = []
            for col, cell in zip(cols, row):
                try:
                    v = float(cell)
                except ValueError:
                    raise _fail(path, lineno, f"column {col}: {cell!r} is not a number") from None
                if not math.isfinite(v):
                    raise _fail(path, lineno, f"column {col}: {cell!r} is not finite")
                vals.append(v)
            d, sens, mem, lab = vals[:nb], vals[:ns], vals[ns:-1], vals[-1]
            for i, di in enumerate(d):
                if not 0.0 <= di <= d_max:
                    raise _fail(path, lineno, f"column d{i + 1}: range {row[i]!r} outside [0, {d_max:g}]")
            if layout.phi and not -180.0 < vals[layout.phi_index] <= 180.0:
                raise _fail(path, lineno, f"column phi: {row[layout.phi_index]!r} outside (-180, 180]")
            if layout.goal_dist and not 0.0 <= vals[layout.goal_dist_index] <= layout.goal_dist_max_px:
                raise _fail(path, lineno, f"column goal_dist: {row[layout.goal_dist_index]!r} outside "
                                          f"[0, {layout.goal_dist_max_px:g}]")
            for j in range(n_prev):
                block = mem[N_ACTIONS * j:N_ACTIONS * (j + 1)]
                if any(v not in (0.0, 1.0) for v in block) or sum(block) > 1:
                    raise _fail(path, lineno, f"columns prev{j + 1}_*: {block} is not a one-hot block (0/1, at most one 1)")
            if lab != int(lab) or not 0 <= int(lab) < N_ACTIONS:
                raise _fail(path, lineno, f"column label: {row[-1]!r} is not one of 0 (ahead), 1 (left), 2 (right)")
            rows_x.append(sens + mem)
            rows_y.append(int(lab))
    if not rows_y:
        raise DatasetError(f"{path}: header only, no rows")
    return Dataset(np.asarray(rows_x, dtype=np.float32), np.asarray(rows_y, dtype=np.int64), path, layout)


def _format_row(x: np.ndarray, label: int, ns: int, phi_index: int | None) -> str:
    # ranges, phi and goal_dist with 3 decimals (0.01 mm / 0.001 deg): more than the sensors resolve.
    # A phi that rounds to -180.000 is written as +180.000, the same direction inside (-180, 180].
    # The one-hot memory cells (if any) as integers 0 / 1.
    cells = [f"{v:.3f}" for v in x[:ns]] + [str(int(v)) for v in x[ns:]]
    if phi_index is not None and cells[phi_index] == "-180.000":
        cells[phi_index] = "180.000"
    return ",".join(cells) + f",{int(label)}\n"


def write_csv(path: str | os.PathLike, X: np.ndarray, y: np.ndarray, sidecar: dict[str, Any] | None = None,
              layout: SensorLayout = PAPER_LAYOUT) -> Path:
    """Write X (N, n_inputs + 3k) and y (N,) as a dataset CSV of the layout (k > 0: with the memory
    columns), and `sidecar` as <path>.json if given.

    The sidecar gets `format_version`, `n`, `counts_per_label`, the CSV's sha256 and, for a layout other
    than the paper's, `sensor_layout` added. Both files are written atomically; the CSV first, so a
    sidecar never describes a missing CSV. A layout other than the paper's needs the sidecar (it is
    where readers find the layout).
    """
    X = np.asarray(X)
    y = np.asarray(y)
    ns = layout.n_inputs
    if X.ndim != 2 or X.shape[1] < ns or (X.shape[1] - ns) % N_ACTIONS:
        raise DatasetError(f"X has shape {X.shape}, expected (N, {ns} + {N_ACTIONS} k) for the layout {layout.describe()}")
    if y.shape != (X.shape[0],):
        raise DatasetError(f"y has shape {y.shape}, expected ({X.shape[0]},)")
    if sidecar is None and layout != PAPER_LAYOUT:
        raise DatasetError(f"{path}: a dataset of the layout {layout.describe()} needs its sidecar (the layout is recorded there)")
    mem = X[:, ns:]
    if mem.size and not np.isin(mem, (0.0, 1.0)).all():
        raise DatasetError("the memory columns of X (after the sensor columns) must be 0 or 1 (one-hot blocks)")
    pi = layout.phi_index
    text = (",".join(columns((X.shape[1] - ns) // N_ACTIONS, layout)) + "\n"
            + "".join(_format_row(x, l, ns, pi) for x, l in zip(X, y)))
    path = Path(path)
    atomic_write_text(path, text)
    if sidecar is not None:
        meta = dict(sidecar)
        if layout != PAPER_LAYOUT:
            meta["sensor_layout"] = layout.to_dict()
        meta["format_version"] = FORMAT_VERSION
        meta["n"] = int(X.shape[0])
        meta["counts_per_label"] = {name: int((y == i).sum()) for i, name in enumerate(LABELS)}
        meta["sha256"] = sha256_file(path)
        atomic_write_text(path.with_suffix(".json"), json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return path
