"""Generate and build one firmware dtype: ONNX -> policy_weights.h, policy_model.json, libpolicy.so, policy_eval
(+ policy_qdq.onnx for int8, export/qdq_out.py; a QDQ model in goes through export/qdq_in.py).

An export is one set, installed all or nothing (a transaction):

    out_dir                    a symlink -> .sets/<name>.<k> (relative), the installed set
    <parent>/.sets/<name>.<k>/ policy_weights.h, policy_model.json, libpolicy.so, policy_eval,
                               policy_manifest.sha256 (sha256 of each, `sha256sum -c` format; written last)

The set is built in a new .sets/<name>.<k+1>/ beside the live one; the switch is one rename of a
symlink over out_dir (rename(2) is atomic), so a reader, or a kill at any instant, sees the old
set or the new one, never a mix. A pre-manifest out_dir that is a real folder is swapped with the
symlink in one renameat2(RENAME_EXCHANGE). Exports into one parent folder hold an exclusive
fcntl.flock on it: a second one waits for the first (and says so). At the start of each export,
under the lock, leftovers of killed runs are removed (sets no symlink points at, .switch links,
the .export.* folders and .<file>.tmp files of older versions). policy_eval, policy_bench and
host_sim.binding check the manifest before they run (verify_set() is the Python check).
"""
from __future__ import annotations

import ctypes
import errno
import fcntl
import hashlib
import os
import re
import shlex
import sys
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from export import cc_cache
from export.codegen import header_text, model_json_text
from export.contract import N_SENSORS, PAPER_LAYOUT, SENSOR_COLUMNS, SensorLayout, generic_inputs
from export.emulator import InputSpec
from export.csources import FIRMWARE_C, HOST_PROGRAMS, REPO, host_cflags, policy_sources
from export.onnx_reader import load_model, memory_columns
from export.qdq_in import is_qdq, quantize_qdq
from export.qdq_out import write_qdq
from export.quantize import memory_calibration, quantize
from export.dropin import write_dropin
from export.scan import SECTORS

CSV_HEADER = SENSOR_COLUMNS


class BuildError(RuntimeError):
    """A compile step failed; the message carries the command and the compiler's output."""


def read_inputs_csv(path: str | os.PathLike, n_prev: int = 0, layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """Float-entry inputs (N, n_sensors) float64 from a dataset CSV (the layout's sensor columns
    d1..dN[,phi][,goal_dist], then optional columns such as label); no training import.

    n_prev > 0 (a short-memory model): if the columns after the sensors are the model's memory columns
    (prev1_ahead, prev1_left, prev1_right, ..., the ONNX `input_columns`), they are read too and
    must be 0/1: (N, n_sensors + 3 n_prev). Otherwise only the sensor columns are returned and the
    quantizer adds synthetic memory columns (export.quantize.memory_calibration)."""
    CSV_HEADER = tuple(layout.sensor_columns())
    N_SENSORS = len(CSV_HEADER)
    N_RANGES, D_MAX_PX = layout.n_beams, layout.d_max_px
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such calibration CSV (make data writes build/data/expert.csv; "
                                "or pass CALIB=<dataset.csv>)")
    try:
        with open(path) as f:
            first = f.readline()
            header = tuple(h.strip() for h in first.strip().split(","))
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a text (UTF-8) file ({e.reason} at byte {e.start})") from None
    if not first:
        raise ValueError(f"{path}:1: empty file, expected the header {','.join(CSV_HEADER)},label")
    if header[:N_SENSORS] != CSV_HEADER:
        raise ValueError(f"{path}:1: header {','.join(header)!r} does not start with {','.join(CSV_HEADER)}")
    try:
        X = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a text (UTF-8) file ({e.reason} at byte {e.start})") from None
    except ValueError as e:  # numpy's row numbers are not file lines: find the line and say it
        raise ValueError(_first_bad_line(path, e)) from None
    if X.shape[0] == 0:
        raise ValueError(f"{path}: no rows")
    if X.shape[1] < N_SENSORS:
        raise ValueError(f"{path}:2: {X.shape[1]} columns, expected {N_SENSORS} ({','.join(CSV_HEADER[:2])}.."
                         f"{CSV_HEADER[-1]}) or {N_SENSORS + 1} (+label)")
    mem_names = tuple(memory_columns(n_prev, layout)[N_SENSORS:]) if n_prev else ()
    n_mem = len(mem_names) if mem_names and header[N_SENSORS:N_SENSORS + len(mem_names)] == mem_names else 0
    if n_mem and X.shape[1] < N_SENSORS + n_mem:
        raise ValueError(f"{path}:2: {X.shape[1]} columns, the header names {N_SENSORS + n_mem} (+ memory columns)")
    M = X[:, N_SENSORS:N_SENSORS + n_mem]
    X = X[:, :N_SENSORS]
    if not np.all(np.isfinite(X)):
        r = int(np.argwhere(~np.isfinite(X))[0][0])
        raise ValueError(f"{path}:{r + 2}: non-finite value")
    bad_d = np.argwhere((X[:, :N_RANGES] < 0) | (X[:, :N_RANGES] > D_MAX_PX))
    if len(bad_d):
        r, c = (int(v) for v in bad_d[0])
        raise ValueError(f"{path}:{r + 2}: column d{c + 1}: range {X[r, c]:g} outside [0, {D_MAX_PX}]")
    if layout.phi:
        bad_p = np.argwhere(~((X[:, N_RANGES] > -180) & (X[:, N_RANGES] <= 180)))
        if len(bad_p):
            r = int(bad_p[0][0])
            raise ValueError(f"{path}:{r + 2}: column phi: {X[r, N_RANGES]:g} outside (-180, 180]")
    if layout.goal_dist:
        g = layout.goal_index
        bad_g = np.argwhere((X[:, g] < 0) | (X[:, g] > layout.goal_dist_max_px))
        if len(bad_g):
            r = int(bad_g[0][0])
            raise ValueError(f"{path}:{r + 2}: column goal_dist: {X[r, g]:g} outside [0, {layout.goal_dist_max_px}]")
    if n_mem:
        bad_m = np.argwhere(~((M == 0) | (M == 1)))
        if len(bad_m):
            r, c = (int(v) for v in bad_m[0])
            raise ValueError(f"{path}:{r + 2}: column {mem_names[c]}: {M[r, c]:g} is not a one-hot 0/1")
        X = np.concatenate([X, M], axis=1)
    return X


def _csv_parts(calib) -> list[Path]:
    if isinstance(calib, (list, tuple)):
        parts = [Path(p) for p in calib]
    else:
        parts = [Path(p.strip()) for p in str(calib).split(",") if p.strip()]
    if not parts:
        raise ValueError(f"--calib {calib!r}: no CSV named")
    return parts


def read_generic_csv(path: str | os.PathLike, n_in: int) -> np.ndarray:
    """A generic model's calibration rows (N, n_in) float64 from a CSV of plain numeric columns.
    Header: optional, detected as a first line with a cell that is not a number (its names are not
    checked). Label: a row of n_in + 1 columns has a trailing label column, which is dropped (any
    other width is an error naming it). Every input value must be finite."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such calibration CSV")
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a text (UTF-8) file ({e.reason} at byte {e.start})") from None
    rows, start = [], 0
    if lines:
        try:
            [float(c) for c in lines[0].split(",")]
        except ValueError:
            start = 1  # a header line
    for lineno, line in enumerate(lines[start:], start=start + 1):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) not in (n_in, n_in + 1):
            raise ValueError(f"{path}:{lineno}: {len(cells)} columns; the model has {n_in} inputs "
                             f"(expected {n_in}, or {n_in + 1} with a trailing label)")
        try:
            v = [float(c) for c in cells[:n_in]]
        except ValueError:
            bad = next(i for i, c in enumerate(cells[:n_in]) if not _is_float(c))
            raise ValueError(f"{path}:{lineno}: column {bad + 1}: {cells[bad].strip()!r} is not a number") from None
        if not all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.isfinite(v))[0])
            raise ValueError(f"{path}:{lineno}: column {bad + 1}: non-finite value {cells[bad].strip()!r}")
        rows.append(v)
    if not rows:
        raise ValueError(f"{path}: no rows")
    return np.asarray(rows, dtype=np.float64)


def _is_float(c: str) -> bool:
    try:
        float(c)
        return True
    except ValueError:
        return False


def read_generic_calib(calib, n_in: int) -> np.ndarray:
    """read_generic_csv of one CSV or several (a list or a comma-separated string), rows concatenated."""
    return np.concatenate([read_generic_csv(p, n_in) for p in _csv_parts(calib)])


CONTRACTS = ("auto", "nav", "generic")


def choose_contract(fm, contract: str = "auto") -> str:
    """auto: nav when the model carries navigation metadata (onnx_reader NAV_METADATA_KEYS), or has
    none and the paper's 18 inputs (d1..d17, phi; any number of outputs, as before the generic contract);
    generic otherwise."""
    if contract not in CONTRACTS:
        raise ValueError(f"--contract {contract!r} is not one of {', '.join(CONTRACTS)}")
    if contract != "auto":
        if contract == "generic" and fm.n_prev:
            raise ValueError(f"--contract generic: the model declares n_prev={fm.n_prev} (a short-memory navigation "
                             "policy); export it with --contract nav")
        return contract
    if fm.nav_meta:
        return "nav"
    return "nav" if fm.n_in == N_SENSORS else "generic"


def read_calib(calib: str | os.PathLike | list | tuple, n_prev: int = 0, layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """Calibration inputs (N, 18) from one CSV, or several: a list or a comma-separated string
    ("build/data/expert.csv,build/model/visited.csv"), rows concatenated in that order. For a memory
    model, a sensors-only CSV beside one with the memory columns gets synthetic memory columns
    (export.quantize.memory_calibration), as a sensors-only calibration as a whole does."""
    parts = _csv_parts(calib)
    blocks = [read_inputs_csv(p, n_prev, layout) for p in parts]
    if len({b.shape[1] for b in blocks}) > 1:  # sensors-only CSVs beside ones with the memory columns
        blocks = [b if b.shape[1] > layout.n_sensors else np.concatenate([b, memory_calibration(len(b), n_prev)], axis=1)
                  for b in blocks]
    return np.concatenate(blocks)


def _first_bad_line(path: Path, err: Exception) -> str:
    """The first data line np.loadtxt cannot read, as 'path:line: what'."""
    n_first = None
    with open(path) as f:
        next(f, None)
        for lineno, line in enumerate(f, start=2):
            if not line.strip():
                continue
            cells = line.rstrip("\r\n").split(",")
            n_first = n_first or len(cells)
            if len(cells) != n_first:
                return f"{path}:{lineno}: {len(cells)} columns, expected {n_first}"
            for i, c in enumerate(cells):
                try:
                    float(c)
                except ValueError:
                    return f"{path}:{lineno}: column {i + 1}: {c.strip()!r} is not a number"
    return f"{path}: {err}"


def default_out_dir(build: str | os.PathLike, dtype: str) -> Path:
    """build/firmware/<dtype>/ ; the int8 build is also mirrored to build/firmware/ (the default)."""
    return Path(build) / "firmware" / dtype


def compile_c(cc: str, header_dir: Path, out: Path, kind: str, extra: list[str] | None = None,
              float_api: bool = True) -> None:
    """kind "so": libpolicy.so; "eval": policy_eval; "bench": policy_bench. Each source is compiled to an
    object (side by side, through the cache of export/cc_cache.py), then linked; extra goes to both."""
    extra = list(extra or [])
    base = shlex.split(cc) + host_cflags() + ["-fPIC"] + extra + ["-I", str(header_dir), "-I", str(FIRMWARE_C)]
    srcs = policy_sources(float_api)
    with tempfile.TemporaryDirectory(prefix="navpolicy-objs-") as td:
        objs = [Path(td) / f"{i}_{p.stem}.o" for i, p in enumerate(srcs)]
        cmds = [base + ["-c", str(p), "-o", str(o)] for p, o in zip(srcs, objs)]
        if kind != "so":  # the tool checks its set's manifest and that it was built from this very header
            tool = [f'-DPOLICY_HEADER_SHA256="{_sha256(header_dir / "policy_weights.h")}"']
            if out.parent.resolve() != header_dir.resolve():  # a tool outside its set: name the set folder
                tool += [f'-DPOLICY_SET_DIR="{header_dir.absolute()}"']
            objs.append(Path(td) / f"{kind}_main.o")
            cmds.append(base + tool + ["-c", str(FIRMWARE_C / HOST_PROGRAMS[kind]), "-o", str(objs[-1])])
        _compile_objects(cmds)
        link = shlex.split(cc) + extra + (["-shared"] if kind == "so" else []) + ["-o", str(out)]
        r = subprocess.run(link + [str(o) for o in objs] + ["-lm"], capture_output=True, text=True)
        if r.returncode != 0:
            raise BuildError(f"link failed ({r.returncode}): {' '.join(link)} ...\n{r.stdout}{r.stderr}")


def _compile_objects(cmds: list[list[str]]) -> None:
    """Run `cc ... -c src -o obj` commands side by side; an object already in the cache is copied instead."""
    cache = cc_cache.cache_dir()
    keys: list[str | None] = [None] * len(cmds)
    if cache is not None:  # the preprocessed units name the cached objects (export/cc_cache.py)
        for i, (rc, out) in enumerate(_run_side_by_side([cc_cache.preprocess_cmd(c) for c in cmds], binary=True)):
            if rc == 0:
                keys[i] = cc_cache.key(cmds[i], out)
    todo = [i for i, c in enumerate(cmds)
            if keys[i] is None or not cc_cache.fetch(cache, keys[i], Path(c[c.index("-o") + 1]))]
    for i, (rc, out) in zip(todo, _run_side_by_side([cmds[i] for i in todo])):
        if rc != 0:
            raise BuildError(f"compile failed ({rc}): {' '.join(cmds[i])}\n{out}")
        if keys[i] is not None:
            cc_cache.store(cache, keys[i], Path(cmds[i][cmds[i].index("-o") + 1]))
    if cache is not None and todo:
        cc_cache.prune(cache)


def _run_side_by_side(cmds: list[list[str]], binary: bool = False) -> list[tuple[int, bytes | str]]:
    """Run the commands, as many at once as there are CPUs; [(exit status, stdout + stderr)] in order."""
    width = max(1, min(len(cmds), os.cpu_count() or 1))
    results: list = [None] * len(cmds)
    pending, running = list(enumerate(cmds)), []
    while pending or running:
        while pending and len(running) < width:
            i, c = pending.pop(0)
            err = subprocess.DEVNULL if binary else subprocess.STDOUT
            running.append((i, subprocess.Popen(c, stdout=subprocess.PIPE, stderr=err, text=not binary)))
        i, pr = running.pop(0)
        out, _ = pr.communicate()
        results[i] = (pr.returncode, out)
    return results


def compile_set(cc: str, header_dir: Path, eval_tool: bool = True) -> list[str]:
    """libpolicy.so (and policy_eval) into header_dir: the firmware sources compiled once, as -fPIC
    objects in a temporary folder (the compiles run side by side), then linked into both. Returns the
    names built. The same sources and flags as compile_c "so" / "eval" (+ -fPIC for the tool). An object
    whose preprocessed unit, flags and compiler were compiled before comes from export/cc_cache.py."""
    base = shlex.split(cc) + host_cflags() + ["-fPIC", "-I", str(header_dir), "-I", str(FIRMWARE_C)]
    srcs = policy_sources()
    with tempfile.TemporaryDirectory(prefix="navpolicy-objs-") as td:
        objs = [Path(td) / f"{i}_{p.stem}.o" for i, p in enumerate(srcs)]
        cmds = [base + ["-c", str(p), "-o", str(o)] for p, o in zip(srcs, objs)]
        if eval_tool:
            eo = Path(td) / "policy_eval.o"
            cmds.append(base + [f'-DPOLICY_HEADER_SHA256="{_sha256(header_dir / "policy_weights.h")}"',
                                "-c", str(FIRMWARE_C / HOST_PROGRAMS["eval"]), "-o", str(eo)])
        _compile_objects(cmds)
        links = [(shlex.split(cc) + ["-shared", "-o", str(header_dir / "libpolicy.so")] + [str(o) for o in objs] + ["-lm"],
                  "libpolicy.so")]
        if eval_tool:
            links.append((shlex.split(cc) + ["-o", str(header_dir / "policy_eval"), str(eo)] + [str(o) for o in objs]
                          + ["-lm"], "policy_eval"))
        for cmd, _ in links:
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                raise BuildError(f"link failed ({r.returncode}): {' '.join(cmd)}\n{r.stdout}{r.stderr}")
    return [name for _, name in links]


MANIFEST = "policy_manifest.sha256"
SETS = ".sets"
SET_FILES = ("policy_weights.h", "policy_model.json", "libpolicy.so", "policy_eval")


class ManifestError(RuntimeError):
    """A firmware folder is not one complete export: no manifest, a file missing or changed."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for b in iter(lambda: f.read(1 << 20), b""):
            h.update(b)
    return h.hexdigest()


def read_manifest(fw_dir: str | os.PathLike) -> dict[str, str]:
    """{file name: sha256} of fw_dir/policy_manifest.sha256 (lines `<64 hex>  <name>`)."""
    p = Path(fw_dir) / MANIFEST
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ManifestError(f"{p}: missing: {fw_dir} is not a complete export (interrupted, or made before "
                            "manifests): rerun `make export`") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ManifestError(f"{p}: unreadable ({e})") from None
    out: dict[str, str] = {}
    for i, line in enumerate(text.splitlines(), start=1):
        m = re.fullmatch(r"([0-9a-f]{64}) [ *]([A-Za-z0-9_.-]+(?:/[A-Za-z0-9_.-]+)*)", line)
        if not m or m.group(2) in out or any(c in (".", "..") for c in m.group(2).split("/")):
            raise ManifestError(f"{p}:{i}: {line[:80]!r} is not `<sha256>  <file name>` (a name or a relative path "
                                "without . or .. parts; or it names a file twice)")
        out[m.group(2)] = m.group(1)
    if not out:
        raise ManifestError(f"{p}: empty")
    return out


def verify_set(fw_dir: str | os.PathLike, need: tuple = ("policy_weights.h", "policy_model.json")) -> dict[str, str]:
    """Check fw_dir against its manifest: every listed file present with its sha256, and `need` listed.
    Returns the manifest; raises ManifestError naming the file, expected and actual hash."""
    fw_dir = Path(fw_dir)
    man = read_manifest(fw_dir)
    miss = [n for n in need if n not in man]
    if miss:
        raise ManifestError(f"{fw_dir / MANIFEST} does not list {', '.join(miss)}: rerun `make export`")
    for name, want in man.items():
        f = fw_dir / name
        if not f.is_file():
            raise ManifestError(f"{f}: missing, the manifest lists it: the set is incomplete; rerun `make export`")
        got = _sha256(f)
        if got != want:
            raise ManifestError(f"{f}: sha256 {got[:16]}..., the manifest says {want[:16]}...: the file changed "
                                "after the export (or comes from another one); rerun `make export`")
    return man


def set_state(out_dir: str | os.PathLike) -> str:
    """One line on what out_dir holds now: the installed set (its folder, manifest checked) or nothing."""
    out_dir = Path(out_dir)
    if not out_dir.exists() and not out_dir.is_symlink():
        return f"{out_dir} does not exist (no set installed)"
    where = f" -> {os.readlink(out_dir)}" if out_dir.is_symlink() else ""
    try:
        verify_set(out_dir)
    except ManifestError as e:
        return f"{out_dir}{where}: NOT a verified set ({e})"
    return f"{out_dir}{where}: one complete set, manifest verified"


def _fsync_path(p: Path) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_manifest(d: Path, names: list[str]) -> None:
    """d/policy_manifest.sha256 for names (each file fsynced first), written to a temp name and renamed."""
    lines = []
    for nm in names:
        _fsync_path(d / nm)
        lines.append(f"{_sha256(d / nm)}  {nm}\n")
    t = d / f".{MANIFEST}.tmp"
    with open(t, "w") as f:
        f.write("".join(lines))
        f.flush()
        os.fsync(f.fileno())
    os.replace(t, d / MANIFEST)
    _fsync_path(d)


class _ExportLock:
    """Exclusive flock on the parent folder of the out dirs: concurrent exports into it queue."""

    def __init__(self, parent: Path) -> None:
        self.parent = parent
        self.fd = -1

    def __enter__(self) -> "_ExportLock":
        self.fd = os.open(self.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"export: another export into {self.parent}/ is running: waiting for it", file=sys.stderr)
            fcntl.flock(self.fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc) -> None:
        os.close(self.fd)  # releases the lock


_SET_RE = r"\.(\d+)"


def _sets_of(sets: Path, name: str) -> list[tuple[int, Path]]:
    if not sets.is_dir():
        return []
    out = []
    for p in sets.iterdir():
        m = re.fullmatch(re.escape(name) + _SET_RE, p.name)
        if m:
            out.append((int(m.group(1)), p))
    return sorted(out)


def _current_set(out_dir: Path) -> Path | None:
    """The .sets/ folder out_dir points at (None: absent, or not a symlink into .sets/)."""
    if out_dir.is_symlink():
        t = Path(os.readlink(out_dir))
        if t.parent.name == SETS and len(t.parts) == 2:
            return out_dir.parent / t
    return None


def clean_stale(out_dir: Path, mirror_dirs: tuple = ()) -> list[str]:
    """Under the lock: remove what killed exports into out_dir left behind. Returns the names removed."""
    parent, name = out_dir.parent, out_dir.name
    cur = _current_set(out_dir)
    gone = []
    for _, p in _sets_of(parent / SETS, name):
        if cur is None or p.name != cur.name:
            shutil.rmtree(p, ignore_errors=True)
            gone.append(f"{SETS}/{p.name}")
    for p in (parent / f".{name}.switch",):
        if p.is_symlink() or p.exists():
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
            gone.append(p.name)
    for d in (out_dir, *mirror_dirs):  # the temp files of the one-file-at-a-time installer this replaced
        if d.is_dir() and not d.is_symlink():
            for p in d.iterdir():
                if p.name.startswith(".export.") and p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
                    gone.append(p.name)
                elif re.fullmatch(r"\.(policy_weights\.h|policy_model\.json|libpolicy\.so|policy_eval|"
                                  r"policy_manifest\.sha256)\.tmp", p.name):
                    p.unlink()
                    gone.append(p.name)
    return gone


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> None:
    """Swap a and b in one renameat2(RENAME_EXCHANGE) (Linux >= 3.15, glibc >= 2.28)."""
    libc = ctypes.CDLL(None, use_errno=True)
    fn = getattr(libc, "renameat2", None)
    if fn is None:
        raise OSError(errno.ENOSYS, "renameat2 not in this libc")
    AT_FDCWD = -100
    if fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) != 0:
        e = ctypes.get_errno()
        raise OSError(e, f"renameat2({a}, {b}, RENAME_EXCHANGE): {os.strerror(e)}")


def _switch(out_dir: Path, new_set: Path) -> None:
    """Make out_dir point at new_set in one atomic step."""
    link = out_dir.parent / f".{out_dir.name}.switch"
    if link.is_symlink() or link.exists():
        link.unlink()
    os.symlink(f"{SETS}/{new_set.name}", link)
    if out_dir.is_dir() and not out_dir.is_symlink():  # a folder of the pre-manifest layout
        _exchange(link, out_dir)
        shutil.rmtree(link)  # the old folder, now under the link's name
    else:
        os.replace(link, out_dir)
    _fsync_path(out_dir.parent)


def _link_mirror(m: Path, out_dir: Path, names: list[str]) -> None:
    """m/<name> -> <out_dir>/<name> symlinks (made once; they follow out_dir's switch)."""
    m.mkdir(parents=True, exist_ok=True)
    for nm in names:
        want = os.path.relpath(out_dir / nm, m)
        p = m / nm
        if p.is_symlink() and os.readlink(p) == want:
            continue
        t = m / f".{nm}.tmp"
        t.unlink(missing_ok=True)
        os.symlink(want, t)
        os.replace(t, p)


def export(model: str | os.PathLike, dtype: str = "int8", rounding: str = "double",
           calib: str | os.PathLike | None = None, out_dir: str | os.PathLike | None = None,
           cc: str | None = None, calib_method: str = "auto", percentile: float | None = None,
           output: str | None = None, mirror_dirs: tuple = (), compile_c_too: bool = True,
           calib_X: np.ndarray | None = None, weights: str = "gptq", first_weights: str = "auto",
           eval_tool: bool = True, scan_sector: str = "min", qdq_act: str = "separate",
           contract: str = "auto") -> dict:
    """Run the whole export for one dtype; returns the quantized model dict (its "kind" key is
    "generic" for the generic contract; choose_contract). Raises on any error, and then out_dir
    holds what it held before (set_state(out_dir) says what)."""
    cc = cc or os.environ.get("CC", "cc")
    if scan_sector not in SECTORS:
        raise ValueError(f"scan sector rule {scan_sector!r}: supported {', '.join(SECTORS)}")
    if is_qdq(model):  # already quantized (QDQ): its own integers and grids, no calibration (export/qdq_in.py)
        if dtype != "int8":
            raise ValueError(f"{model}: a QDQ model carries its own int8 quantization; export it with --dtype int8, "
                             f"not {dtype!r}")
        qm = quantize_qdq(model, rounding=rounding, act=qdq_act, output=output)
    else:
        fm = load_model(model, output=output)
        kind = choose_contract(fm, contract)
        layout = fm.layout or PAPER_LAYOUT
        if kind == "generic":  # the input domain comes from the calibration rows (also for float32)
            if calib_X is None:
                if calib is None:
                    raise ValueError(f"{model}: a generic model ({fm.n_in} inputs, {fm.n_out} outputs) needs --calib: "
                                     "its input ranges come from the calibration CSV")
                try:
                    calib_X = read_generic_calib(calib, fm.n_in)
                except ValueError as e:  # name the model too: its width decided the generic contract
                    why = "--contract generic" if contract == "generic" else (
                        f"--contract auto: no navigation metadata and {fm.n_in} inputs, not the paper's {N_SENSORS}")
                    raise ValueError(f"{model}: exported as a generic model ({why}); its calibration CSV does not "
                                     f"fit: {e}") from None
            calib_X = np.asarray(calib_X, dtype=np.float64)
            if calib_X.ndim != 2 or calib_X.shape[1] != fm.n_in or not len(calib_X):
                raise ValueError(f"calibration inputs have shape {calib_X.shape}, expected (N>0, {fm.n_in})")
            spec = InputSpec(None, generic_inputs(calib_X.min(axis=0), calib_X.max(axis=0)))
        else:
            spec = InputSpec(layout)
            if calib_X is None:
                if dtype == "float32":  # no calibration in the float build
                    calib_X = np.zeros((1, layout.n_sensors))
                else:
                    calib_X = read_calib(calib if calib is not None else REPO / "build/data/expert.csv", fm.n_prev,
                                         layout)
        qm = quantize(fm, calib_X, dtype=dtype, rounding=rounding, calib=calib_method, percentile=percentile,
                      weights=weights, first_weights=first_weights, spec=spec)
    qm["scan_sector"] = scan_sector  # policy_weights.h POLICY_SCAN_SECTOR (firmware_c/policy_scan.h)
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir(REPO / "build", dtype)
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(f"--out-dir {out_dir}: exists and is not a folder")
    mirrors = tuple(Path(m) for m in mirror_dirs)
    parent, sets = out_dir.parent, out_dir.parent / SETS
    created = [p for p in (sets, parent, *parent.parents) if not p.exists()]  # removed again if the export fails
    sets.mkdir(parents=True, exist_ok=True)
    new_set = None
    ok = False
    try:
        with _ExportLock(parent):
            clean_stale(out_dir, mirrors)
            k = max([n for n, _ in _sets_of(sets, out_dir.name)] + [0]) + 1
            new_set = sets / f"{out_dir.name}.{k}"
            new_set.mkdir()
            (new_set / "policy_weights.h").write_text(header_text(qm))
            (new_set / "policy_model.json").write_text(model_json_text(qm))
            names = ["policy_weights.h", "policy_model.json"] + write_qdq(qm, new_set)  # + policy_qdq.onnx (int8)
            if compile_c_too:
                names += compile_set(cc, new_set, eval_tool)  # libpolicy.so (+ policy_eval)
            dropin = write_dropin(new_set, qm)  # export/dropin.py: CMake / PlatformIO / Arduino library files
            write_manifest(new_set, names + dropin)
            verify_set(new_set)
            old = _current_set(out_dir)
            _switch(out_dir, new_set)  # the one step that installs the set
            ok = True
            if old is not None and old.name != new_set.name:
                shutil.rmtree(old, ignore_errors=True)
            for m in mirrors:
                _link_mirror(m, out_dir, names + sorted({n.split("/")[0] for n in dropin}) + [MANIFEST])
    finally:
        if not ok:
            if new_set is not None:
                shutil.rmtree(new_set, ignore_errors=True)
            for p in created:  # innermost first; only folders this call created and left empty
                try:
                    p.rmdir()
                except OSError:
                    break
    return qm
