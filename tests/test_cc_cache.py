"""export/cc_cache.py: compile_set reuses an object only when its preprocessed unit, flags and compiler
match, and the library it links is byte-identical to one compiled without the cache."""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export_models as em  # noqa: E402

from export import cc_cache  # noqa: E402
from export.build import compile_set, export  # noqa: E402


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("ccmodels")
    calib = em.write_calib_csv(d / "calib.csv", n=400)
    a = em.helper_mlp(d / "a.onnx", seed=0)
    b = em.helper_mlp(d / "b.onnx", seed=1)  # same shape, other weights
    c = em.helper_mlp(d / "c.onnx", seed=0, sizes=(18, 20, 16, 3))  # another shape
    return d, calib, a, b, c


def _objs(root: Path) -> set[str]:
    return {p.name for p in root.glob("*/*.o")}


def test_hits_misses_and_the_same_bytes(models, tmp_path, monkeypatch):
    d, calib, a, b, c = models
    monkeypatch.setenv(cc_cache.ENV, str(tmp_path / "cache"))
    export(a, "int8", calib=calib, out_dir=tmp_path / "a1")
    first = _objs(tmp_path / "cache")
    assert len(first) >= 8  # every source (and policy_eval.c) stored
    export(a, "int8", calib=calib, out_dir=tmp_path / "a2")
    assert _objs(tmp_path / "cache") == first  # the same model: every object a hit, nothing new
    export(b, "int8", calib=calib, out_dir=tmp_path / "b1")
    new_b = _objs(tmp_path / "cache") - first
    # other weights, same shape: only the units that include the weight data (policy.c) and the tool that
    # embeds the header's sha256 (policy_eval.c) are new; the kernels' units are reused
    assert 1 <= len(new_b) <= 3, new_b
    export(c, "int8", calib=calib, out_dir=tmp_path / "c1")
    assert len(_objs(tmp_path / "cache") - first - new_b) > len(new_b)  # another shape: the kernels' units too
    # the library linked from cached objects equals one compiled with the cache off
    monkeypatch.setenv(cc_cache.ENV, "")
    export(a, "int8", calib=calib, out_dir=tmp_path / "a3")
    for name in ("libpolicy.so", "policy_eval"):
        assert _sha(tmp_path / "a2" / name) == _sha(tmp_path / "a3" / name) == _sha(tmp_path / "a1" / name)


def test_a_flag_or_a_source_change_is_a_miss(models, tmp_path, monkeypatch):
    d, calib, a, *_ = models
    monkeypatch.setenv(cc_cache.ENV, str(tmp_path / "cache"))
    export(a, "int8", calib=calib, out_dir=tmp_path / "s")
    n0 = len(_objs(tmp_path / "cache"))
    compile_set("cc -DNAVPOLICY_TEST_FLAG=1", tmp_path / "s", eval_tool=False)  # another flag: all misses
    n1 = len(_objs(tmp_path / "cache"))
    assert n1 - n0 == n0 - 1  # every library unit again (the tool's unit not built here)
    # a header whose code changed (a macro the kernels use) is a miss for the units that expand it
    h = tmp_path / "s" / "policy_weights.h"
    text = h.read_text()
    h.chmod(0o644)
    h.write_text(text.replace("#define POLICY_QMIN (-128)", "#define POLICY_QMIN (-127)"))
    compile_set("cc", tmp_path / "s", eval_tool=False)
    assert len(_objs(tmp_path / "cache")) > n1


def test_empty_variable_switches_it_off_and_prune_keeps_the_newest(models, tmp_path, monkeypatch):
    d, calib, a, *_ = models
    monkeypatch.setenv(cc_cache.ENV, "")
    assert cc_cache.cache_dir() is None
    monkeypatch.delenv(cc_cache.ENV)
    assert cc_cache.cache_dir() == Path(cc_cache.REPO) / "build" / ".cc-cache"
    # prune keeps the newest entries
    root = tmp_path / "p"
    for i in range(5):
        (root / "ab").mkdir(parents=True, exist_ok=True)
        f = root / "ab" / f"{i:02d}.o"
        f.write_bytes(b"x")
        os.utime(f, (1000 + i, 1000 + i))
    cc_cache.prune(root, max_entries=2)
    assert sorted(p.name for p in root.glob("*/*.o")) == ["03.o", "04.o"]
