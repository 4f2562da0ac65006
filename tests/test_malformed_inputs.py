"""Every broken input of the corpus (tests/malformed/make_corpus.py) ends in a clear error.

Per case, through the CLI's main(argv) (the same argv a user types after `python -m ...`):
non-zero exit, no traceback, stderr contains the substring that names the problem and names the
broken file, and nothing is written (the output folder stays absent, the corpus and the build
root unchanged). A few cases also run as real `python -m` subprocesses. The table of
case -> message: `python tests/malformed/make_corpus.py /tmp/corpus --run`.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests/malformed"))
import make_corpus as mc  # noqa: E402

_CORPUS = Path(tempfile.mkdtemp(prefix="navpolicy-malformed-"))
CASES = mc.write_corpus(_CORPUS)

# Cases the tools do not handle yet: (case name, tool) -> the change needed (file:line). strict:
# once fixed, the XPASS fails and the entry must go.
KNOWN_GAPS: dict[tuple[str, str], str] = {}


def _id(c: mc.Case) -> str:
    return f"{c.name}|{c.tool}"


def test_corpus_is_small_and_complete():
    kinds = {c.name.split("/")[0] for c in CASES}
    assert {"onnx", "csv"} <= kinds
    assert len(CASES) >= 40, len(CASES)
    size = sum(p.stat().st_size for p in _CORPUS.iterdir())
    assert size < 400_000, f"corpus is {size} bytes"
    committed = sum(p.stat().st_size for p in (REPO / "tests/malformed/files").iterdir())
    assert committed < 4096, f"committed corpus files are {committed} bytes"


@pytest.mark.parametrize("case", [
    pytest.param(c, id=_id(c), marks=[pytest.mark.xfail(strict=True, reason=KNOWN_GAPS[(c.name, c.tool)])]
                 if (c.name, c.tool) in KNOWN_GAPS else []) for c in CASES])
def test_malformed_input_fails_clearly(case, tmp_path):
    r = mc.run_case(case, _CORPUS, tmp_path)
    print(f"{case.name} [{case.tool}] exit {r.rc}: {r.message}")
    assert isinstance(r.rc, int), f"main() raised instead of reporting:\n{r.stderr[-2000:]}"
    assert r.rc != 0, f"exit 0 on a broken input ({case.why}); wrote {r.new_files}"
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert r.ok_msg, f"error does not name the problem (expected {case.expect!r}):\n{r.stderr[-1500:]}"
    assert r.names_file, f"error does not name the file {case.file}:\n{r.stderr[-1500:]}"
    assert not r.new_files, f"partial output left behind: {r.new_files}"


@pytest.mark.parametrize("name,tool", [("onnx/truncated", "export"), ("csv/bad-label", "train"),
                                       ("map/not-json", "maps-check")])
def test_real_cli_exit_code(name, tool, tmp_path):
    """The same through `python -m ...` in a subprocess: exit code and stderr as a user sees them."""
    c = next(c for c in CASES if c.name == name and c.tool == tool)
    module, argv = mc.argv_for(c, _CORPUS, tmp_path / "out")
    p = subprocess.run([sys.executable, "-m", module, *argv], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert p.returncode not in (0, None) and "Traceback" not in p.stderr, p.stderr[-2000:]
    assert c.expect.lower() in p.stderr.lower() and not (tmp_path / "out").exists()
