"""A content-addressed cache of compiled objects for export.build.compile_set.

An object is reused when everything that decides its bytes is the same: the compiler (its path and
`--version` text), every flag except the -I/-o paths, and the translation unit after preprocessing
(`-E -P`: the source with every header it includes, macros expanded, no file names). A set folder's
path therefore does not matter, and neither does a header comment such as the ONNX sha256 banner;
any change to a source, a header's code or data, a macro or a flag is a miss. The host library of a
shape is compiled once per machine, not once per export (the SIMD kernels' translation unit takes
about 8 CPU-seconds at -O3).

Location: $NAVPOLICY_CC_CACHE, else <repo>/build/.cc-cache; NAVPOLICY_CC_CACHE= (empty) switches it
off. Entries are written to a temporary name and renamed into place, so concurrent exports (pytest
workers, two `make export`) share it safely; the oldest are removed beyond MAX_ENTRIES.
"""
from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import time
from pathlib import Path

from export.csources import REPO

ENV = "NAVPOLICY_CC_CACHE"
MAX_ENTRIES = 400
KEY_VERSION = "1"


def cache_dir() -> Path | None:
    v = os.environ.get(ENV)
    if v is None:
        return REPO / "build" / ".cc-cache"
    return Path(v) if v else None


@functools.lru_cache(maxsize=8)
def _compiler_id(cc0: str) -> str:
    exe = shutil.which(cc0) or cc0
    r = subprocess.run([exe, "--version"], capture_output=True, text=True)
    return f"{os.path.realpath(exe)}\n{r.stdout}"


@functools.lru_cache(maxsize=1)
def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        return ""


def _strip_paths(cmd: list[str]) -> tuple[list[str], str]:
    """The flags without -o <file> and -I <dir> (the key), and the output path."""
    flags, out, i = [], "", 0
    while i < len(cmd):
        a = cmd[i]
        if a in ("-o", "-I"):
            if a == "-o":
                out = cmd[i + 1]
            i += 2
            continue
        if a.startswith("-I") and len(a) > 2:
            i += 1
            continue
        flags.append(a)
        i += 1
    return flags, out


def preprocess_cmd(cmd: list[str]) -> list[str]:
    """The -E -P command of a `cc ... -c src -o obj` command (output on stdout)."""
    pre, i = [], 0
    while i < len(cmd):
        if cmd[i] == "-o":
            i += 2
            continue
        pre.append(cmd[i] if cmd[i] != "-c" else "-E")
        i += 1
    return pre + ["-P"]


def key(cmd: list[str], preprocessed: bytes) -> str:
    flags, _ = _strip_paths(cmd)
    src = [a for a in flags if not a.startswith("-")]
    h = hashlib.sha256()
    h.update(KEY_VERSION.encode() + b"\0" + _compiler_id(cmd[0]).encode() + b"\0")
    opts = [a for a in flags if a.startswith("-")]
    h.update("\0".join(opts).encode() + b"\0")
    if any(a.endswith("=native") for a in opts):  # -march=native: the code depends on this CPU
        h.update(_cpu_flags().encode() + b"\0")
    h.update(" ".join(Path(s).suffix for s in src).encode() + b"\0")
    h.update(preprocessed)
    return h.hexdigest()


def fetch(root: Path, k: str, out: Path) -> bool:
    """Copy the cached object k to out; False on a miss."""
    p = root / k[:2] / (k + ".o")
    try:
        shutil.copyfile(p, out)
    except FileNotFoundError:
        return False
    try:
        os.utime(p)  # recently used: kept by prune()
    except OSError:
        pass
    return True


def store(root: Path, k: str, obj: Path) -> None:
    """Put obj under key k (atomically: a temporary name, then rename)."""
    d = root / k[:2]
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / f".{k}.tmp{os.getpid()}"
        shutil.copyfile(obj, tmp)
        os.replace(tmp, d / (k + ".o"))
    except OSError:
        return  # a read-only or full disk: the cache is an optimization, the build itself succeeded


def prune(root: Path, max_entries: int = MAX_ENTRIES) -> None:
    """Keep the max_entries most recently used objects; remove what a killed writer left (an hour old)."""
    try:
        objs = sorted(root.glob("*/*.o"), key=lambda p: p.stat().st_mtime)
        litter = [p for p in root.glob("*/.*.tmp*") if time.time() - p.stat().st_mtime > 3600]
    except OSError:
        return
    for p in litter:
        try:
            p.unlink()
        except OSError:
            pass
    for p in objs[: max(0, len(objs) - max_entries)]:
        try:
            p.unlink()
        except OSError:
            pass
