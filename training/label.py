"""The human labeling tool of section 3.1 / Figure 4: a person decides, the dataset grows.

    make label                                               # build/data/human.csv, SEED=0
    python -m training.label --out build/data/human.csv --seed 0
    python -m training.label --out /tmp/h.csv --seed 0 --screenshot build/label/screen.png --max-rows 0

The window shows only what the robot senses, heading up (the robot's frame): the half
disc of radius d_max in front of it (the rear half is covered, as in the paper), the 17
beams (another sensor layout: --beams/--fov/..., its sector and beams, recorded in the
sidecar's sensor_layout) coloured per eq. 19 (green > 0.6 d_max, yellow > 0.3 d_max, red below), the obstacle
surface only where a beam hits it, and an arrow at phi towards the goal. The arrow keys
record the decision (eq. 20): Up = 0 ahead, Left = 1 rotate left, Right = 2 rotate right.
The robot is then re-placed at a new random free pose (uniform position connected to the
goal, uniform heading), on a new random map with probability --new-map-prob. Esc or
closing the window quits. Any other key is ignored.

Durability: each confirmed decision is one CSV line (dataset format, `d1..d17,phi,label`,
3 decimals as training.dataset writes them) written with a single os.write on an
O_APPEND descriptor, then fsync, BEFORE the next scene is drawn. A crash, a closed window
or `kill -9` loses at most the scene on screen, never a confirmed row, and never leaves a
partial line (a file whose last byte is not a newline is refused on open). A new file gets
the header; an existing one must have the exact header. The sidecar <out>.json (seed,
configuration, one entry per session) is written atomically at the start and at a clean
exit (then with the row count, counts per label and the CSV sha256); the CSV is the truth.

The scene sequence depends on --seed only (not on the keys pressed), so a session can be
replayed: `LabelSession(seed=S).next_scene()` yields the same observations in the same order.

Scripted input (tests, demos): --script FILE posts one pygame KEYDOWN per line (up, left,
right, esc) through pygame.event.post, one every --script-interval seconds; after the
script, the tool waits for real keys. Each confirmed row is also printed to stdout as
`row <n>` after its fsync. pygame is optional: it is imported only when the window opens.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from world.config import CSV_COLUMNS, LABELS, PAPER_LAYOUT, SensorLayout
from world.planner import GeodesicField
from world.sensors import observe
from world.world import RobotConfig, World, WorldConfig, config_dict, sample_free_points, wrap_deg
from world.generate import generate_world
from training.dataset import FORMAT_VERSION
from world.fileio import atomic_write_text, sha256_file

LABEL_VERSION = 1
KEY_NAMES: dict[str, int] = {"up": 0, "left": 1, "right": 2}  # eq. 20
QUIT_KEYS = ("esc", "escape")
HEADER = ",".join(CSV_COLUMNS) + "\n"  # the paper layout's; another layout: header(layout)


def header(layout: SensorLayout = PAPER_LAYOUT) -> str:
    """The dataset header line of the layout (the paper's: HEADER)."""
    return ",".join(layout.columns + ("label",)) + "\n"


class LabelError(ValueError):
    """A bad output file, option or script; the message names the value and what to do."""


# --------------------------------------------------------------------------- the logic (no pygame)

@dataclass
class Scene:
    index: int  # 0-based scene number in this session
    map_index: int  # how many maps were drawn before this one in this session (0-based)
    world: World
    pose: np.ndarray  # (3,) x, y, theta (deg)
    obs: np.ndarray  # (n_inputs,) the layout's d1..dN (px), phi (deg), ..., float64, as written to the CSV (before rounding)
    layout: SensorLayout = PAPER_LAYOUT


def format_row(obs: np.ndarray, label: int, layout: SensorLayout = PAPER_LAYOUT) -> str:
    """One dataset line, as training.dataset writes it: 3 decimals, then the label."""
    obs = np.asarray(obs, dtype=np.float64).reshape(-1)
    if obs.shape[0] != layout.n_inputs:
        raise LabelError(f"observation of length {obs.shape[0]}, expected {layout.n_inputs} "
                         f"({','.join(layout.columns[:2])}..{layout.columns[-1]})")
    if int(label) not in (0, 1, 2):
        raise LabelError(f"label {label!r} is not one of 0 (ahead), 1 (left), 2 (right)")
    return ",".join(f"{v:.3f}" for v in obs) + f",{int(label)}\n"


class CsvAppender:
    """Append-only dataset CSV: one os.write + fsync per row on an O_APPEND descriptor."""

    def __init__(self, path: str | os.PathLike, layout: SensorLayout = PAPER_LAYOUT) -> None:
        self.path, self.layout, self.header = Path(path), layout, header(layout)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existed = self.path.is_file() and self.path.stat().st_size > 0
        if existed:
            self._check_existing()
        self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        if not existed:
            self._write(self.header)
            dfd = os.open(self.path.parent, os.O_RDONLY)  # make the new file's directory entry durable too
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        self.rows_before = self._count_rows() if existed else 0
        self.rows_written = 0

    def _check_existing(self) -> None:
        with open(self.path, "rb") as f:
            first = f.readline().decode("utf-8", "replace")
            f.seek(-1, os.SEEK_END)
            last = f.read(1)
        if first.strip().replace(" ", "") != self.header.strip():
            raise LabelError(f"{self.path}:1: header {first.strip()!r} is not the dataset header {self.header.strip()!r}; "
                             f"choose another --out or fix the file")
        if last != b"\n":
            raise LabelError(f"{self.path}: the last line is not terminated by a newline (a partial row?); "
                             f"inspect `tail -c 200 {self.path}` and remove the partial line before appending")

    def _count_rows(self) -> int:
        with open(self.path, "rb") as f:
            return sum(1 for line in f if line.strip()) - 1

    def _write(self, text: str) -> None:
        data = text.encode("ascii")
        n = os.write(self.fd, data)  # one write: with O_APPEND the line lands whole at the end
        if n != len(data):  # only a full disk does this; say so rather than leave a torn line unnoticed
            raise OSError(f"{self.path}: short write ({n} of {len(data)} bytes); disk full?")
        os.fsync(self.fd)

    def append(self, obs: np.ndarray, label: int) -> str:
        line = format_row(obs, label, self.layout)
        self._write(line)
        self.rows_written += 1
        return line

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class LabelSession:
    """Scenes from a seed (independent of the labels) and the CSV they are written to.

    out=None: scenes only (replay, tests). Otherwise `record(label)` appends the row of the
    current scene (fsync'd) and returns it; call `next_scene()` for the next one.
    """

    def __init__(self, out: str | os.PathLike | None = None, seed: int = 0, new_map_prob: float = 0.1,
                 wcfg: WorldConfig = WorldConfig(), robot: RobotConfig = RobotConfig(),
                 layout: SensorLayout = PAPER_LAYOUT) -> None:
        if not 0.0 <= new_map_prob <= 1.0:
            raise LabelError(f"new_map_prob={new_map_prob}: must be in [0, 1]")
        self.seed, self.new_map_prob, self.wcfg, self.robot = int(seed), float(new_map_prob), wcfg, robot
        self.layout = layout
        ss = np.random.SeedSequence(self.seed)
        self._map_seeds, self._pose_seed = ss.spawn(2)
        self._rng = np.random.default_rng(self._pose_seed)  # poses and the new-map coin
        self._map_seq = self._map_seeds
        self.world: World | None = None
        self.field: GeodesicField | None = None
        self.n_maps = 0
        self.n_scenes = 0
        self.scene: Scene | None = None
        self.counts = [0, 0, 0]
        self.appender = CsvAppender(out, layout) if out is not None else None
        self._sidecar_slot: int | None = None  # this session's entry in the sidecar's "sessions"

    def _new_map(self) -> None:
        (child,) = self._map_seq.spawn(1)
        self.world = generate_world(np.random.default_rng(child), self.wcfg, self.robot)
        self.field = GeodesicField.for_world(self.world, self.robot)
        self.n_maps += 1

    def _random_pose(self) -> np.ndarray:
        assert self.world is not None and self.field is not None
        for _ in range(100):
            xy = sample_free_points(self.world, self._rng, 16, self.robot.radius)
            xy = xy[self.field.reachable(xy)]
            if len(xy):
                theta = float(wrap_deg(self._rng.uniform(-180.0, 180.0)))
                return np.array([xy[0, 0], xy[0, 1], theta])
        raise LabelError("no free pose connected to the goal found on this map")

    def next_scene(self) -> Scene:
        """Re-place the robot: a new map on the first scene and with probability new_map_prob."""
        coin = self._rng.random()
        if self.world is None or coin < self.new_map_prob:
            self._new_map()
        assert self.world is not None
        pose = self._random_pose()
        L = self.layout
        obs = observe(self.world, pose[None, :], layout=L)[0]
        if L.phi and obs[L.phi_index] < -179.9995:  # prints as -180.000, outside (-180, 180]: it is +180
            obs[L.phi_index] += 360.0
        self.scene = Scene(self.n_scenes, self.n_maps - 1, self.world, pose, obs, L)
        self.n_scenes += 1
        return self.scene

    def record(self, label: int) -> str:
        """Append the current scene with `label` (fsync'd before returning) -> the CSV line."""
        if self.scene is None:
            raise LabelError("no scene to label: call next_scene() first")
        if self.appender is None:
            raise LabelError("this session has no output file")
        line = self.appender.append(self.scene.obs, label)
        self.counts[int(label)] += 1
        return line

    def sidecar(self, final: bool) -> dict[str, Any]:
        return {
            "tool": "training.label", "tool_version": f"label v{LABEL_VERSION}", "format_version": FORMAT_VERSION,
            "seed": self.seed, "new_map_prob": self.new_map_prob,
            "world": config_dict(self.wcfg), "robot": config_dict(self.robot),
            "sensor": {"n_beams": self.layout.n_beams, "d_max": self.layout.d_max_px,
                       "beam_angles_deg": [float(a) for a in self.layout.beam_angles_deg],
                       "origin": "robot centre", "phi": "deg in (-180, 180], + = goal to the left"},
            "labels": {str(i): name for i, name in enumerate(LABELS)},
            "keys": {"up": 0, "left": 1, "right": 2, "esc": "quit"},
            "pose_sampling": "uniform over the free space connected to the goal (clearance > radius), heading uniform",
            "session_complete": final,
            "session_rows": self.appender.rows_written if self.appender else 0,
            "session_counts_per_label": dict(zip(LABELS, self.counts)),
            "session_maps": self.n_maps,
        }

    def write_sidecar(self, final: bool) -> None:
        if self.appender is None:
            return
        path = self.appender.path.with_suffix(".json")
        old: dict[str, Any] = {}
        if path.is_file():
            try:
                old = json.loads(path.read_text())
            except (OSError, ValueError):
                old = {}
        sessions = [s for s in old.get("sessions", []) if isinstance(s, dict)]
        me = self.sidecar(final)
        if self._sidecar_slot is None or self._sidecar_slot >= len(sessions):
            self._sidecar_slot = len(sessions)
            sessions.append(me)
        else:
            sessions[self._sidecar_slot] = me
        meta: dict[str, Any] = {"tool": "training.label", "format_version": FORMAT_VERSION, "sessions": sessions}
        if self.layout != PAPER_LAYOUT:  # where training.dataset.read_csv finds it (absent: the paper's)
            meta["sensor_layout"] = self.layout.to_dict()
        if final:
            n = self.appender.rows_before + self.appender.rows_written
            meta["n"] = n
            meta["sha256"] = sha256_file(self.appender.path)
        atomic_write_text(path, json.dumps(meta, indent=2, sort_keys=True) + "\n")

    def close(self) -> None:
        if self.appender is not None:
            self.appender.close()


# --------------------------------------------------------------------------- the window (pygame)

def import_pygame():
    """pygame, imported only when a window is needed; a clear error if it is missing."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame  # noqa: PLC0415
    except ImportError as e:
        raise LabelError(f"the labeling tool needs pygame (an optional extra): "
                         f"{e}; install it with `.venv/bin/pip install pygame==2.6.1`") from None
    return pygame


def beam_colour(d: float, d_max: float = PAPER_LAYOUT.d_max_px) -> tuple[int, int, int]:
    """Eq. 19: green if d > 0.6 d_max, yellow if d > 0.3 d_max, red otherwise."""
    if d > 0.6 * d_max:
        return (40, 170, 60)
    if d > 0.3 * d_max:
        return (230, 190, 30)
    return (215, 40, 40)


def key_to_label(pygame, key: int) -> int | str | None:
    """pygame key -> 0/1/2 (eq. 20), 'quit' for Esc, None for any other key."""
    if key == pygame.K_UP:
        return 0
    if key == pygame.K_LEFT:
        return 1
    if key == pygame.K_RIGHT:
        return 2
    if key == pygame.K_ESCAPE:
        return "quit"
    return None


def read_script(path: str | os.PathLike) -> list[str]:
    """Key names, one a line (up, left, right, esc); '#' comments and blank lines are skipped."""
    keys = []
    for n, raw in enumerate(Path(path).read_text().splitlines(), start=1):
        k = raw.split("#", 1)[0].strip().lower()
        if not k:
            continue
        if k not in KEY_NAMES and k not in QUIT_KEYS:
            raise LabelError(f"{path}:{n}: key {k!r} is not one of up, left, right, esc")
        keys.append(k)
    return keys


class LabelWindow:
    """Draws a Scene as in Figure 4 (robot frame, heading up) into a pygame surface."""

    W, H = 800, 560
    SCALE = 0.72  # screen px per world px (d_max = 500 px -> 360 px on screen)

    def __init__(self, pygame, headless: bool = False) -> None:
        self.pg = pygame
        pygame.display.init()
        pygame.font.init()
        pygame.display.set_caption("navpolicy labeling: Up = ahead, Left / Right = rotate, Esc = quit")
        self.screen = pygame.display.set_mode((self.W, self.H))
        self.font = pygame.font.Font(None, 24)
        self.small = pygame.font.Font(None, 20)
        self.cx, self.cy = self.W // 2, 440  # robot centre on screen

    def _to_screen(self, rel_deg: float, dist: float) -> tuple[float, float]:
        """A point at `dist` world px, `rel_deg` from the heading (+ = left), -> screen (x, y), heading up."""
        a = math.radians(rel_deg)
        r = dist * self.SCALE
        return self.cx - r * math.sin(a), self.cy - r * math.cos(a)

    def draw(self, scene: Scene, n_labeled: int, last: str = "") -> None:
        pg, s = self.pg, self.screen
        s.fill((60, 60, 64))  # outside the sensed region: nothing is known
        L = scene.layout
        dm = L.d_max_px
        R = dm * self.SCALE
        d = scene.obs[:L.n_beams]
        phi = float(scene.obs[L.phi_index]) if L.phi else None
        # the sensed sector (the paper's: the front half disc); the rest is covered
        half = L.fov_deg / 2.0
        front = [self._to_screen(a, dm) for a in np.linspace(-half, half, 181)]
        pg.draw.polygon(s, (235, 235, 228), [(self.cx, self.cy)] + front)
        # free space as far as the beams see: the polygon through the beam end points
        ends = [self._to_screen(float(a), float(di)) for a, di in zip(L.beam_angles_deg, d)]
        pg.draw.polygon(s, (250, 250, 250), [(self.cx, self.cy)] + ends)
        # obstacle surface where beams hit it: dots at the hits, joined between neighbouring hits
        hit = d < dm - 1e-6
        for i in range(L.n_beams - 1):
            if hit[i] and hit[i + 1] and abs(d[i] - d[i + 1]) < 60.0:
                pg.draw.line(s, (25, 25, 25), ends[i], ends[i + 1], 4)
        for i in np.flatnonzero(hit):
            pg.draw.circle(s, (25, 25, 25), (int(ends[i][0]), int(ends[i][1])), 5)
        # the beams, coloured per eq. 19
        for i in range(L.n_beams):
            pg.draw.line(s, beam_colour(float(d[i]), dm), (self.cx, self.cy), ends[i], 2)
        if L.fov_deg <= 180.0:
            pg.draw.arc(s, (120, 120, 120), pg.Rect(self.cx - R, self.cy - R, 2 * R, 2 * R), 0, math.pi, 1)
            # the covered rear half (the beams do not see behind the robot)
            pg.draw.rect(s, (60, 60, 64), pg.Rect(0, self.cy + 1, self.W, self.H - self.cy))
            pg.draw.circle(s, (45, 45, 48), (self.cx, self.cy), int(R), draw_bottom_left=True, draw_bottom_right=True)
            s.blit(self.small.render("rear half: not sensed", True, (150, 150, 150)), (self.cx + 40, self.cy + 30))
        # the robot disc and its heading
        rr = max(4, int(RobotConfig().radius * self.SCALE))
        pg.draw.circle(s, (30, 90, 200), (self.cx, self.cy), rr)
        pg.draw.line(s, (255, 255, 255), (self.cx, self.cy), (self.cx, self.cy - rr), 2)
        # the goal direction: an arrow at phi (drawn over the cover when the goal is behind)
        self._goal_arrow(phi)
        self._text(scene, n_labeled, last, phi)

    def _goal_arrow(self, phi: float | None) -> None:
        if phi is None:  # a layout without phi: no goal direction to show
            return
        pg, s = self.pg, self.screen
        tip = self._to_screen(phi, 150.0)
        base = self._to_screen(phi, 25.0)
        pg.draw.line(s, (30, 60, 230), base, tip, 5)
        for side in (-1, 1):
            wing = (tip[0] - 22 * math.sin(math.radians(phi + 180 + side * 25)),
                    tip[1] - 22 * math.cos(math.radians(phi + 180 + side * 25)))
            pg.draw.line(s, (30, 60, 230), tip, wing, 5)

    def _text(self, scene: Scene, n_labeled: int, last: str, phi: float | None) -> None:
        pg, s = self.pg, self.screen
        d = scene.obs[:scene.layout.n_beams]
        goal = f"goal direction phi = {phi:+.1f} deg   " if phi is not None else ""
        lines = [f"scene {scene.index + 1}   labeled {n_labeled}   map {scene.map_index + 1}",
                 f"{goal}nearest obstacle {float(d.min()):.0f} px"]
        for k, t in enumerate(lines):
            s.blit(self.font.render(t, True, (255, 255, 255)), (12, 10 + 24 * k))
        help_ = "Up: ahead (0)   Left: rotate left (1)   Right: rotate right (2)   Esc: quit"
        s.blit(self.small.render(help_, True, (220, 220, 220)), (12, self.H - 50))
        legend = "beams: green > 0.6 d_max, yellow > 0.3 d_max, red below; blue arrow: goal"
        s.blit(self.small.render(legend, True, (220, 220, 220)), (12, self.H - 26))
        if last:
            s.blit(self.small.render(last, True, (255, 230, 120)), (self.W - 230, 12))
        pg.display.flip()

    def screenshot(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.pg.image.save(self.screen, str(path))
        return path

    def close(self) -> None:
        self.pg.display.quit()


def run(session: LabelSession, script: Sequence[str] = (), script_interval: float = 0.05,
        screenshot: str | os.PathLike | None = None, max_rows: int | None = None,
        on_row: Callable[[int, str], None] | None = None, poll_s: float = 0.01) -> int:
    """The labeling loop. Returns the number of rows written in this session.

    Order per decision: KEYDOWN -> label -> append + fsync -> `on_row` -> next scene -> draw.
    `script` key names are posted as KEYDOWN events (pygame.event.post) every script_interval s.
    """
    pg = import_pygame()
    win = LabelWindow(pg)
    names = {"up": pg.K_UP, "left": pg.K_LEFT, "right": pg.K_RIGHT, "esc": pg.K_ESCAPE, "escape": pg.K_ESCAPE}
    pending = list(script)
    next_post = time.monotonic()
    session.write_sidecar(final=False)
    written = 0
    last = ""
    try:
        scene = session.next_scene()
        win.draw(scene, written)
        if screenshot is not None:
            win.screenshot(screenshot)
        running = max_rows is None or written < max_rows
        while running:
            if pending and time.monotonic() >= next_post:
                k = pending.pop(0)
                code = names[k] if k in names else pg.key.key_code(k)  # other keys: pygame's name ("a", "space")
                pg.event.post(pg.event.Event(pg.KEYDOWN, key=code, mod=0, unicode="", scancode=0))
                next_post = time.monotonic() + script_interval
            ev = pg.event.poll()
            if ev.type == pg.NOEVENT:
                time.sleep(poll_s)
                continue
            if ev.type == pg.QUIT:
                break
            if ev.type != pg.KEYDOWN:
                continue
            lab = key_to_label(pg, ev.key)
            if lab is None:
                continue
            if lab == "quit":
                break
            session.record(int(lab))  # durable before anything else happens
            written += 1
            if on_row is not None:
                on_row(written, LABELS[int(lab)])
            last = f"last: {LABELS[int(lab)]} ({int(lab)})"
            if max_rows is not None and written >= max_rows:
                break
            scene = session.next_scene()
            win.draw(scene, written, last)
    finally:
        win.close()
        session.write_sidecar(final=True)
        session.close()
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.label",
                                 description="Label random scenes by hand (Figure 4): arrow keys Up/Left/Right "
                                             "= ahead/left/right (eq. 20), Esc quits. Rows are appended to --out.")
    ap.add_argument("--out", type=Path, default=Path("build/data/human.csv"), help="dataset CSV to append to (created with the header if new)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the scene sequence (maps, poses); independent of the keys")
    ap.add_argument("--new-map-prob", type=float, default=0.1, help="probability of a new random map at each re-placement")
    ap.add_argument("--screenshot", type=Path, default=None, help="save the first scene's window as PNG")
    ap.add_argument("--max-rows", type=int, default=None, help="quit after this many rows (0: draw the first scene, then quit)")
    ap.add_argument("--script", type=Path, default=None, help="file of key names (up/left/right/esc), posted as key events")
    ap.add_argument("--script-interval", type=float, default=0.05, help="seconds between scripted key events")
    from training.collect import add_layout_args, layout_from_args

    add_layout_args(ap)
    a = ap.parse_args(argv)
    layout = layout_from_args(a, ap)
    try:
        script = read_script(a.script) if a.script is not None else []
        if a.max_rows is not None and a.max_rows < 0:
            raise LabelError(f"--max-rows {a.max_rows}: must be >= 0")
        session = LabelSession(a.out, seed=a.seed, new_map_prob=a.new_map_prob, layout=layout)
    except (LabelError, OSError) as e:
        print(f"training.label: error: {e}", file=sys.stderr)
        return 2

    def on_row(n: int, name: str) -> None:
        print(f"row {n} {name}", flush=True)

    try:
        n = run(session, script, a.script_interval, a.screenshot, a.max_rows, on_row)
    except LabelError as e:
        print(f"training.label: error: {e}", file=sys.stderr)
        return 2
    total = session.appender.rows_before + n if session.appender else n
    print(f"label: {n} rows this session ({dict(zip(LABELS, session.counts))}), {total} rows in {a.out}"
          + (f"; screenshot {a.screenshot}" if a.screenshot else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
