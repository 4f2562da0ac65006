"""`make asan` in CI: the C under ASan + UBSan on vectors whose expected outputs the emulator wrote
(host_sim/fuzz/asan_check.py + asan_vectors.c, llm.c style): OK / NOT OK per entry, max diff.
Tolerance 0 for the integer builds, asan_vectors.c FLOAT_TOL for float32."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
from host_sim.fuzz import asan_check  # noqa: E402
from host_sim.fuzz.headers import make_headers  # noqa: E402

sys.path.insert(0, str(REPO / "tests"))
from sysdeps import require  # noqa: E402

CC = "clang"  # clang's UBSan also sees x * (1 << e) overflows (gcc 12's misses them)


@pytest.fixture(scope="module", autouse=True)
def _tools():
    require("clang")


@pytest.fixture(scope="module")
def headers(tmp_path_factory):
    return make_headers(tmp_path_factory.mktemp("asan_headers"))


# int8 and int16 are slow-marked (a minute or two each; .ci/run runs them after make test): float32 stays in make
# test, and tests/test_firmware.py runs the integer builds under gcc's ASan + UBSan there
@pytest.mark.parametrize("dtype", [pytest.param("int8", marks=pytest.mark.slow), pytest.param("int16", marks=pytest.mark.slow),
                                   "float32"])
def test_c_under_sanitizers_equals_emulator(headers, tmp_path, dtype):
    r = asan_check.run_dtype(CC, headers / dtype, tmp_path / dtype, n=2000)
    print(r["stdout"])
    assert r["ok"], f"{dtype}: exit {r['returncode']}\n{r['stdout']}\n{r['stderr']}"
    assert "NOT OK" not in r["stdout"] and r["stdout"].count(" OK ") >= 3
    assert r["counts"]["R"] >= 2000


@pytest.mark.slow  # a second sanitizer build: .ci/run runs it after make test
def test_asan_vectors_detects_a_wrong_expectation(headers, tmp_path):
    """The C side really compares: flip one expected output and it must say NOT OK with the line."""
    r = asan_check.run_dtype(CC, headers / "int8", tmp_path, n=300)
    assert r["ok"]
    vec = tmp_path / "vectors.txt"
    lines = vec.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("R "))
    parts = lines[i].split()
    parts[-1] = str(int(parts[-1]) + 1)
    lines[i] = " ".join(parts)
    vec.write_text("\n".join(lines) + "\n")
    p = subprocess.run([str(tmp_path / "asan_vectors"), str(vec)], capture_output=True, text=True)
    assert p.returncode == 1 and "raw    NOT OK" in p.stdout and f"line {i + 1}:" in p.stdout, p.stdout
    assert "max |diff| 1" in p.stdout



@pytest.mark.slow  # a sanitized library and tier 1 under it, about a minute: .ci/run runs it after make test
def test_parity_tier1_on_sanitized_library(headers, tmp_path):
    """host_sim.parity's tier 1 + stochastic tier (libpolicy.so vs emulator via host_sim.binding) on an ASan+UBSan libpolicy.so."""
    t = asan_check.tier1_under_asan(headers / "int8", tmp_path, 2000)
    print(t.get("tiers"))
    assert t["ok"], f"exit {t['returncode']}: {t.get('tiers')}\n{t['stderr']}"
    assert sum(v["n"] for v in t["tiers"].values()) >= 2000 and "stochastic" in t["tiers"]
    assert any(k.startswith("step API") for k in t["tiers"])
