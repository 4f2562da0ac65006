"""The one parallel backend for episode rollouts: shards in this process, in local worker processes, or on Ray.

    backend = Backend("local", workers=2)                 # or Backend("ray", workers=2[, address="auto"])
    results = run_shards("host_sim.evaluate:run_shard", payloads, backend, keys=keys,
                         store=ShardStore("build/eval/shards"), desc="evaluate")

A shard is one call fn(payload) of a module-level function named "module:function": the workers import
it by name (each worker loads the C library and the models itself, from the paths in its payload, and
keeps what it loaded for its next shard). Payloads and results are pickled to and from the workers;
a result is a dict of numpy arrays and JSON values (str, int, float, bool, None, lists and dicts of
them), which is what ShardStore can write.

Determinism: run_shards returns the results in the order of the payloads, whatever the order they
finish in. A shard's result must depend on its payload only (seeds in the payload, never drawn from
the shard's position or the worker), so the merged result is the same bytes for every backend and
worker count.

Backends (`--backend`, `--workers`, `--ray-address`; add_backend_args / backend_from_args):
    local, workers = 1   every shard in this process, in order (no start-up cost)
    local, workers > 1   a pool of that many spawned processes (fresh interpreters, as Ray's workers), kept
                         for the process's next run_shards
    ray                  one Ray task per shard (1 CPU each); a local Ray instance with `workers` CPUs, or the
                         cluster at --ray-address (then the cluster's CPUs); Ray's dashboard shows the tasks.
                         Ray is an optional extra (`make setup-ray`, `pip install -e .[ray]`); the nodes
                         need the project installed and the payload's files (models, firmware) at the same paths
Progress: a tqdm bar on stderr counts finished shards (done before this run, then each completion).

Resumable sweeps: with a ShardStore, each finished shard's result is written atomically to
<folder>/<key>.npz as it arrives; a later run with the same keys loads those and computes only the
others, so a killed sweep continues where it stopped and no shard is computed twice. The caller's key
must name everything the result depends on (a hash of the payload's definition). run_shards prints
"<desc>: shards N total, D done before, C computed now" and returns those counts in `counts`.
"""
from __future__ import annotations

import argparse
import atexit
import concurrent.futures as cf
import importlib
import json
import multiprocessing as mp
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from tqdm import tqdm

BACKENDS = ("local", "ray")
_JSON_KEY = "__json__"


class BackendError(RuntimeError):
    """A backend that cannot run (Ray not installed, a bad worker count, a bad shard result)."""


@dataclass(frozen=True)
class Backend:
    kind: str = "local"  # one of BACKENDS
    workers: int = 1  # local: processes (1 = this process); ray: CPUs of the local instance it starts
    address: str | None = None  # ray: an existing cluster ("auto", "ray://host:10001", "host:6379"); None: a local one

    def __post_init__(self) -> None:
        if self.kind not in BACKENDS:
            raise BackendError(f"backend {self.kind!r}: supported {', '.join(BACKENDS)}")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise BackendError(f"workers {self.workers!r}: must be an integer >= 1")
        if self.address is not None and self.kind != "ray":
            raise BackendError(f"ray address {self.address!r} given with backend {self.kind!r} (use --backend ray)")

    def describe(self) -> str:
        if self.kind == "local":
            return "local, this process" if self.workers == 1 else f"local, {self.workers} processes"
        return f"ray, cluster {self.address}" if self.address else f"ray, local instance with {self.workers} CPUs"


def add_backend_args(ap: argparse.ArgumentParser, workers: int = 1, optional: bool = False,
                     title: str = "parallel backend (world/backend.py); results do not depend on it") -> None:
    """--backend, --workers, --ray-address on a command's parser. optional: no default backend (the command's
    unsharded path unless one of them is given: backend_from_args returns None)."""
    g = ap.add_argument_group(title)
    g.add_argument("--backend", choices=BACKENDS, default=None if optional else "local",
                   help="where the shards run: local processes, or Ray (optional extra: make setup-ray)")
    g.add_argument("--workers", type=int, default=None if optional else workers,
                   help="local: worker processes (1: this process); ray: CPUs of the local Ray instance"
                        + (f" (default {workers})" if optional else ""))
    g.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="--backend ray: the address of an existing Ray cluster ('auto', host:6379, ray://host:10001) "
                        "instead of a local instance")


def backend_from_args(a: argparse.Namespace, ap: argparse.ArgumentParser | None = None,
                      workers: int = 1) -> Backend | None:
    """The Backend of parsed add_backend_args options (None: optional ones, none given); a bad value exits 2
    through ap.error (if given)."""
    if a.backend is None and a.workers is None and a.ray_address is None:
        return None
    try:
        b = Backend(a.backend or ("ray" if a.ray_address else "local"), workers if a.workers is None else a.workers,
                    a.ray_address)
        if b.kind == "ray":
            _ray_module()  # not installed: say so before any work
        return b
    except BackendError as e:
        if ap is not None:
            ap.error(str(e))
        raise


# ----------------------------------------------------------------------------- the shard store

def _check_result(res: Any, where: str) -> None:
    if not isinstance(res, dict) or not all(isinstance(k, str) and k != _JSON_KEY for k in res):
        raise BackendError(f"{where}: a shard result must be a dict with str keys (not {_JSON_KEY!r}), got {type(res).__name__}")


class ShardStore:
    """A folder of finished shards, one <key>.npz each (numpy arrays as arrays, the rest as one JSON string;
    read without pickle). Writes are atomic (a temporary file in the folder, then os.replace)."""

    def __init__(self, folder: Path | str) -> None:
        self.folder = Path(folder)

    def path(self, key: str) -> Path:
        if not key or any(c in key for c in "/\\\0") or key.startswith("."):
            raise BackendError(f"shard key {key!r}: must be a plain file name")
        return self.folder / f"{key}.npz"

    def has(self, key: str) -> bool:
        return self.path(key).is_file()

    def save(self, key: str, result: dict[str, Any]) -> Path:
        _check_result(result, f"shard {key}")
        arrays = {k: v for k, v in result.items() if isinstance(v, np.ndarray)}
        rest = {k: v for k, v in result.items() if not isinstance(v, np.ndarray)}
        if any(a.dtype == object for a in arrays.values()):
            raise BackendError(f"shard {key}: object arrays cannot be stored")
        arrays[_JSON_KEY] = np.array(json.dumps(rest, sort_keys=True, allow_nan=True))
        self.folder.mkdir(parents=True, exist_ok=True)
        dst = self.path(key)
        tmp = self.folder / f".{key}.{os.getpid()}.tmp"
        try:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, dst)
        finally:
            tmp.unlink(missing_ok=True)
        return dst

    def load(self, key: str) -> dict[str, Any]:
        with np.load(self.path(key), allow_pickle=False) as z:
            out = {k: z[k] for k in z.files if k != _JSON_KEY}
            out.update(json.loads(str(z[_JSON_KEY])))
        return out


# ----------------------------------------------------------------------------- running shards

def resolve(fn: str) -> Callable[[Any], dict[str, Any]]:
    """'package.module:function' -> the function (imported)."""
    mod, _, name = fn.partition(":")
    if not mod or not name:
        raise BackendError(f"shard function {fn!r}: expected 'module:function'")
    return getattr(importlib.import_module(mod), name)


def normalize(res: dict[str, Any], where: str = "shard") -> dict[str, Any]:
    """A result as the store gives it back: arrays kept, the rest through JSON (tuples become lists, ...),
    so a computed shard and a loaded one are the same values."""
    _check_result(res, where)
    rest = {k: v for k, v in res.items() if not isinstance(v, np.ndarray)}
    try:
        back = json.loads(json.dumps(rest, sort_keys=True, allow_nan=True))
    except TypeError as e:
        raise BackendError(f"{where}: the result's non-array values must be JSON values: {e}") from None
    return {k: (v if isinstance(v, np.ndarray) else back[k]) for k, v in res.items()}


def call_shard(fn: str, payload: Any) -> dict[str, Any]:
    """What a worker runs: import fn by name, call it on the payload."""
    return normalize(resolve(fn)(payload), fn)


@dataclass
class ShardRun:
    """run_shards' answer: the results in payload order, and the shard counts."""
    results: list[dict[str, Any]]
    counts: dict[str, int] = field(default_factory=dict)  # total, done_before, computed


def _ray_module():
    try:
        import ray  # the optional extra: make setup-ray
    except ImportError as e:
        raise BackendError(f"--backend ray: ray is not installed ({e}); install the extra with `make setup-ray` "
                           "(pip install -e '.[ray]')") from None
    return ray


def _run_ray(fn: str, todo: list[tuple[int, Any]], backend: Backend, on_done: Callable[[int, dict], None]) -> None:
    ray = _ray_module()
    if not ray.is_initialized():
        if backend.address:
            ray.init(address=backend.address, log_to_driver=False)
        else:
            ray.init(num_cpus=backend.workers, include_dashboard=False, log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=0)(call_shard)
    pending = {task.remote(fn, payload): i for i, payload in todo}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            i = pending.pop(ref)
            on_done(i, ray.get(ref))


_POOLS: dict[int, cf.ProcessPoolExecutor] = {}  # local worker pools, kept for the next run_shards of the process


def _watch_parent(parent: int) -> None:
    """A pool worker's initializer: end the worker when the process that started it is gone (killed with
    kill -9 the pool cannot shut its workers down; they would wait for work forever)."""
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _pool(workers: int) -> cf.ProcessPoolExecutor:
    """The process's pool of `workers` spawned processes (started once: a command that runs shards
    several times, as the DAgger rounds do, pays the interpreters' start-up once; shut down at exit)."""
    pool = _POOLS.get(workers)
    if pool is None:
        pool = _POOLS[workers] = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                                        initializer=_watch_parent, initargs=(os.getpid(),))
    return pool


@atexit.register
def close_pools() -> None:
    """Shut the kept local pools down (their workers end and are reaped: RUSAGE_CHILDREN then counts them)."""
    while _POOLS:
        _POOLS.popitem()[1].shutdown(wait=True, cancel_futures=True)


def _run_pool(fn: str, todo: list[tuple[int, Any]], backend: Backend, on_done: Callable[[int, dict], None]) -> None:
    pool = _pool(backend.workers)
    futs = {pool.submit(call_shard, fn, payload): i for i, payload in todo}
    try:
        for f in cf.as_completed(futs):
            on_done(futs[f], f.result())
    except BaseException as e:
        for f in futs:
            f.cancel()
        if isinstance(e, (cf.process.BrokenProcessPool, KeyboardInterrupt)):  # a dead worker: a fresh pool next time
            _POOLS.pop(backend.workers, None)
            pool.shutdown(wait=False, cancel_futures=True)
        else:
            cf.wait(futs)  # the pool stays usable: let the started shards end
        raise


def run_shards(fn: str, payloads: Sequence[Any], backend: Backend = Backend(), keys: Sequence[str] | None = None,
               store: ShardStore | None = None, desc: str = "shards", progress: bool | None = None,
               log: Callable[[str], None] | None = None, keep_pool: bool = True) -> ShardRun:
    """fn(payload) for every payload on the backend -> ShardRun(results in payload order, counts).

    keys (one per payload, unique) with store: a shard whose key is in the store is loaded, not computed;
    every computed shard is saved as soon as it arrives. progress: None = a bar when stderr is a terminal.
    keep_pool=False: the local pool is shut down at the end (a one-off call, e.g. a collection)."""
    n = len(payloads)
    if keys is not None and (len(keys) != n or len(set(keys)) != n):
        raise BackendError(f"{desc}: {len(keys)} keys for {n} shards, or keys repeated: need one unique key per shard")
    if store is not None and keys is None:
        raise BackendError(f"{desc}: a shard store needs keys")
    results: list[dict[str, Any] | None] = [None] * n
    if store is not None:
        for i, k in enumerate(keys):
            if store.has(k):
                results[i] = store.load(k)
    done_before = sum(r is not None for r in results)
    todo = [(i, payloads[i]) for i in range(n) if results[i] is None]
    bar = tqdm(total=n, initial=done_before, desc=desc, unit="shard", file=sys.stderr,
               disable=None if progress is None else not progress, dynamic_ncols=True)

    def on_done(i: int, res: dict[str, Any]) -> None:
        _check_result(res, f"{desc} shard {i}")
        if store is not None:
            store.save(keys[i], res)
        results[i] = res
        bar.update(1)

    try:
        if todo:
            if backend.kind == "ray":
                _run_ray(fn, todo, backend, on_done)
            elif backend.workers > 1 and len(todo) > 1:
                _run_pool(fn, todo, backend, on_done)
            else:
                for i, payload in todo:
                    on_done(i, call_shard(fn, payload))
    finally:
        bar.close()
        if not keep_pool:
            close_pools()
    counts = {"total": n, "done_before": done_before, "computed": len(todo)}
    (log or (lambda s: print(s, file=sys.stderr)))(
        f"{desc}: shards {n} total, {done_before} done before, {len(todo)} computed now ({backend.describe()})")
    return ShardRun(results, counts)  # type: ignore[arg-type]
