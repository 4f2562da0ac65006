"""The tools' outputs are written atomically: a crash mid-write (simulated: the disk fills after N
bytes) or a failing step leaves the previous output intact, no half-written file, no litter.

Writers covered: `make export` (export/build.py: the set built in out_dir's sibling .sets/<name>.<k>/,
switched to by one symlink rename; the kill at every rename of a real `make export` is
tests/malformed/kill_export_loop.py, run by the slow test here),
`make data` (training/dataset.py write_csv: the CSV and its JSON sidecar), the map writer
(world/maps.py save_map). Known gaps are strict xfails naming the line to change.
"""
from __future__ import annotations

import builtins
import errno
import hashlib
import io
import json
import shutil
import sys
import subprocess
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent

from host_sim.fuzz.headers import calib_inputs, paper_shaped_onnx  # noqa: E402


class _DiskFull(OSError):
    def __init__(self):
        super().__init__(errno.ENOSPC, "No space left on device (simulated by the test)")


@contextmanager
def disk_fills_after(monkeypatch, limit: int, only=None):
    """Files opened for writing (those whose name passes `only(name)`, if given) accept `limit` bytes
    in total, then raise ENOSPC: a crash in the middle of a write."""
    real_open = io.open
    written = {"n": 0}

    class Full:
        def __init__(self, f):
            self._f = f

        def write(self, b):
            room = limit - written["n"]
            if len(b) > room:
                self._f.write(b[:max(room, 0)])
                self._f.flush()
                written["n"] = limit
                raise _DiskFull()
            written["n"] += len(b)
            return self._f.write(b)

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self._f.close()

        def __getattr__(self, k):
            return getattr(self._f, k)

    def fake_open(file, mode="r", *a, **k):
        f = real_open(file, mode, *a, **k)
        if any(c in mode for c in "wax+") and (only is None or only(str(file))):
            return Full(f)
        return f

    monkeypatch.setattr(io, "open", fake_open)
    monkeypatch.setattr(builtins, "open", fake_open)
    monkeypatch.setattr(shutil, "_USE_CP_SENDFILE", False)  # copy through write(), not sendfile
    yield written


def _tree(d: Path) -> dict[str, str]:
    """{path relative to d: sha256 of a file, or "dir"} of everything under d (a set has src/, examples/)."""
    if not d.exists():
        return {}
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(d.rglob("*"))}


def _top(tree: dict[str, str]) -> list[str]:
    return sorted({k.split("/")[0] for k in tree})


def _install_copy(out: Path):
    """The writes into the new set folder (out's sibling .sets/<name>.<k>/): header, json, manifest."""
    return lambda name: name.startswith(str(out.parent / ".sets" / f"{out.name}."))


def _sets(out: Path) -> list[str]:
    return sorted(p.name for p in (out.parent / ".sets").iterdir())


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("atomic_models")
    return paper_shaped_onnx(d / "a.onnx", seed=1, sizes=(18, 16, 8, 3)), paper_shaped_onnx(d / "b.onnx", seed=2, sizes=(18, 16, 8, 3))


@pytest.fixture
def previous_export(models, tmp_path):
    from export.build import export

    out = tmp_path / "fw"
    export(models[0], "int8", "double", None, out, calib_X=calib_inputs(200))
    return out, _tree(out)


def test_export_failing_compile_keeps_previous_build(models, previous_export, monkeypatch):
    import export.build as eb

    out, before = previous_export

    def broken(cc, header_dir, *a, **k):  # the compile of the new set fails after writing half a library
        (Path(header_dir) / "libpolicy.so").write_bytes(b"\x7fELF half")
        raise eb.BuildError("compile failed (simulated)")

    monkeypatch.setattr(eb, "compile_set", broken)
    with pytest.raises(eb.BuildError, match="simulated"):
        eb.export(models[1], "int8", "double", None, out, calib_X=calib_inputs(200))
    assert _tree(out) == before
    assert sorted(p.name for p in out.iterdir()) == _top(before), "temporary files left in the out dir"
    assert _sets(out) == ["fw.1"], "the failed set's folder was left behind"


@pytest.mark.parametrize("limit", [100, 3000])
def test_export_disk_full_leaves_no_half_file(models, previous_export, monkeypatch, limit):
    """The copy into the out dir fails after `limit` bytes: each destination file is either the old
    one or the complete new one, never a half-written one."""
    import export.build as eb

    out, before = previous_export
    ref = out.parent / "ref"
    eb.export(models[1], "int8", "double", None, ref, calib_X=calib_inputs(200))
    new = _tree(ref)
    with disk_fills_after(monkeypatch, limit, only=_install_copy(out)):
        with pytest.raises(OSError):
            eb.export(models[1], "int8", "double", None, out, calib_X=calib_inputs(200))
    monkeypatch.undo()
    after = _tree(out)
    for name, h in before.items():
        assert after.get(name) in (h, new[name]), f"{name} is neither the old nor the new file: half-written"
    assert after == before, "the set changed although its export failed"


def test_export_disk_full_leaves_no_litter(models, previous_export, monkeypatch):
    import export.build as eb

    out, before = previous_export
    with disk_fills_after(monkeypatch, 3000, only=_install_copy(out)):
        with pytest.raises(OSError):
            eb.export(models[1], "int8", "double", None, out, calib_X=calib_inputs(200))
    monkeypatch.undo()
    assert sorted(p.name for p in out.iterdir()) == _top(before)
    assert _sets(out) == ["fw.1"]


@pytest.mark.parametrize("crash_at", [1, 2, 3])
def test_export_install_is_all_or_nothing(models, previous_export, monkeypatch, crash_at):
    """Interrupted at the k-th rename (manifest, switch, ...): the folder is the old set or the new one,
    its manifest verifies, and the next export removes what the interrupted one left."""
    import os

    import export.build as eb

    out, before = previous_export
    calls = {"n": 0}
    real = os.replace

    def crash_at_k(src, dst):
        calls["n"] += 1
        if calls["n"] == crash_at:
            raise KeyboardInterrupt("killed at a rename (simulated)")
        return real(src, dst)

    monkeypatch.setattr(eb.os, "replace", crash_at_k)
    try:
        eb.export(models[1], "int8", "double", None, out, calib_X=calib_inputs(200))
        interrupted = False
    except KeyboardInterrupt:
        interrupted = True
    monkeypatch.undo()
    after = _tree(out)
    top = {n for n in before if "/" not in n and before[n] != "dir"}  # the set's own files: each differs per model
    changed = {n for n in top if after.get(n) != before[n]}
    assert changed in (set(), top), f"mixed build: {sorted(changed)} new, the rest old"
    assert eb.verify_set(out) and (changed == set()) == interrupted
    assert "one complete set, manifest verified" in eb.set_state(out)
    eb.export(models[0], "int8", "double", None, out, calib_X=calib_inputs(200))
    assert len(_sets(out)) == 1 and not (out.parent / ".fw.switch").exists(), _sets(out)


def test_export_replaces_a_pre_manifest_folder_in_one_step(models, tmp_path):
    """An out dir of the old layout (a real folder with loose files and old temp litter) becomes the
    symlink to a verified set in one exchange; its litter is gone."""
    import export.build as eb

    out = tmp_path / "fw"
    out.mkdir()
    for n in ("policy_weights.h", "policy_model.json", "libpolicy.so", ".policy_eval.tmp"):
        (out / n).write_text("old\n")
    (out / ".export.abc123").mkdir()
    eb.export(models[1], "int8", "double", None, out, calib_X=calib_inputs(200))
    assert out.is_symlink() and eb.verify_set(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".sets", "fw"]


def test_concurrent_exports_queue_on_the_lock(models, tmp_path):
    """A second export into the same parent waits for the first (it says so), then installs its set."""
    import os
    import subprocess
    import textwrap

    import export.build as eb

    out = tmp_path / "fw"
    eb.export(models[0], "int8", "double", None, out, calib_X=calib_inputs(200))
    fd = os.open(tmp_path, os.O_RDONLY)
    import fcntl
    fcntl.flock(fd, fcntl.LOCK_EX)  # as a running export holds it
    code = textwrap.dedent(f"""
        from export.build import export
        from host_sim.fuzz.headers import calib_inputs
        export({str(models[1])!r}, "int8", "double", None, {str(out)!r}, calib_X=calib_inputs(200))
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True, cwd=REPO)
    line = p.stderr.readline()
    assert "another export into" in line and "waiting" in line, line
    assert p.poll() is None  # still queued
    os.close(fd)  # the first export ends
    assert p.wait(timeout=120) == 0, p.stderr.read()
    assert eb.verify_set(out) and hashlib.sha256(Path(models[1]).read_bytes()).hexdigest() in (out / "policy_weights.h").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("syscalls", ["rename,renameat,renameat2",
                                      # + the unlinks: a kill while the old set is removed, after the switch, once
                                      # made make delete the new set's libpolicy.so (fixed by .PRECIOUS)
                                      "rename,renameat,renameat2,unlink,unlinkat,symlink"])
def test_make_export_killed_at_every_rename(tmp_path, syscalls):
    """The acceptance loop: strace kills `make export` at its N-th rename (or unlink), N = 1, 2, ... until
    one run finishes; each time the folder holds one complete set, old or new, its manifest verified."""
    sys.path.insert(0, str(REPO / "tests" / "malformed"))
    from kill_export_loop import run

    if "unlink" not in syscalls:
        ok, rows = run(tmp_path / "w", max_n=30, syscalls=syscalls)
        assert ok and rows[-1]["make_rc"] == 0 and any(r["killed"] for r in rows), rows
        return
    # with the unlinks (the compilers' temp files count too) the N that kills nothing lies far out: judge
    # the first 16 kills, which reach past the switch (some leave the new set)
    ok, rows = run(tmp_path / "w", max_n=16, syscalls=syscalls)
    assert all(r["ok"] for r in rows) and any(r["int8"] == "new" for r in rows), rows


def _dataset(n, seed):
    rng = np.random.default_rng(seed)
    X = np.concatenate([rng.uniform(0, 500, (n, 17)), rng.uniform(-179, 180, (n, 1))], axis=1).astype(np.float32)
    return X, rng.integers(0, 3, n)


@pytest.mark.parametrize("limit", [10, 5000])
def test_make_data_writer_disk_full_keeps_old_dataset(tmp_path, monkeypatch, limit):
    """training.collect (make data) writes through training.dataset.write_csv."""
    from training.dataset import read_csv, write_csv
    from world.fileio import sha256_file

    p = tmp_path / "expert.csv"
    write_csv(p, *_dataset(50, 0), sidecar={"seed": 0})
    before = _tree(tmp_path)
    with disk_fills_after(monkeypatch, limit):
        with pytest.raises(OSError):
            write_csv(p, *_dataset(80, 1), sidecar={"seed": 1})
    monkeypatch.undo()
    assert _tree(tmp_path) == before, "old dataset changed or temporary files left"
    assert len(read_csv(p)) == 50
    assert json.loads(p.with_suffix(".json").read_text())["sha256"] == sha256_file(p)


def test_make_data_cli_writes_consistent_pair(tmp_path):
    """`python -m training.collect` (what `make data` runs): the CSV and the sidecar describe each other."""
    from training.collect import main
    from training.dataset import read_csv
    from world.fileio import sha256_file

    out = tmp_path / "d" / "expert.csv"
    assert main(["--n", "40", "--seed", "3", "--out", str(out)]) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["sha256"] == sha256_file(out) and meta["n"] == len(read_csv(out)) == 40
    assert sorted(p.name for p in out.parent.iterdir()) == ["expert.csv", "expert.json"]


def test_save_map_disk_full_keeps_old_map(tmp_path, monkeypatch):
    from world.maps import load_map, save_map
    from world.generate import generate_world

    p = tmp_path / "m.json"
    save_map(p, generate_world(0))
    before = p.read_bytes()
    w1 = generate_world(1)
    with disk_fills_after(monkeypatch, 200):
        with pytest.raises(OSError):
            save_map(p, w1)
    monkeypatch.undo()
    assert p.read_bytes() == before
    load_map(p)


def test_make_export_model_and_calib_paths_with_spaces(tmp_path):
    """`make export MODEL='a b/m.onnx' CALIB='c d/x.csv'`: before, make split the paths on the space
    and found no rule for the firmware set ("No rule to make target .../libpolicy.so"); now one
    complete set is built from those files, and make sees it up to date afterwards."""
    import export.build as eb
    sys.path.insert(0, str(REPO / "tests" / "malformed"))
    from make_corpus import _csv, _good_model, _good_rows

    src = tmp_path / "my models"
    src.mkdir()
    model = _good_model(src / "good model.onnx")
    calib = tmp_path / "calib data" / "rows 1.csv"
    calib.parent.mkdir()
    _csv(calib, _good_rows(60))
    build = tmp_path / "build"
    p = subprocess.run(["make", "--no-print-directory", "-C", str(REPO), "export", f"MODEL={model}", f"CALIB={calib}",
                        f"BUILD={build}", "DTYPE=int8"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
    man = eb.verify_set(build / "firmware" / "int8")
    assert "policy_weights.h" in man
    assert hashlib.sha256(model.read_bytes()).hexdigest() in (build / "firmware" / "int8" / "policy_weights.h").read_text()
    # a second call is up to date: the escaped prerequisites name the same files
    q = subprocess.run(["make", "--no-print-directory", "-C", str(REPO), "-q", f"{build}/firmware/int8/libpolicy.so",
                        f"MODEL={model}", f"CALIB={calib}", f"BUILD={build}", "DTYPE=int8"], capture_output=True, text=True)
    assert q.returncode == 0, q.stdout + q.stderr
