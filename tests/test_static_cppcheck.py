"""cppcheck over firmware_c/*.c with each generated header (host_sim/fuzz/static_check.py):
no finding outside the named, reasoned ACCEPTED list. Fails, naming it, if cppcheck is absent.
`make cppcheck` runs the same check on the real build/firmware/<dtype>/ headers."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
from host_sim.fuzz import static_check  # noqa: E402
from host_sim.fuzz.headers import make_headers  # noqa: E402

sys.path.insert(0, str(REPO / "tests"))
from sysdeps import require  # noqa: E402



@pytest.fixture(scope="module", autouse=True)
def _tools():
    require("cppcheck")


@pytest.fixture(scope="module")
def headers(tmp_path_factory):
    # a small network: the same generated code with short arrays (cppcheck's value flow on the
    # paper-sized weight initializers takes minutes; `make cppcheck` checks the real header)
    return make_headers(tmp_path_factory.mktemp("cppcheck_headers"), sizes=(18, 24, 16, 8, 3))


@pytest.mark.parametrize("dtype", ["int8", "int16", "float32"])
def test_cppcheck_clean_or_accepted(headers, dtype):
    fs = static_check.run_cppcheck(headers / dtype, dtype, all_configs=True)  # small header: every variant
    for f in fs:
        print(f"{'accepted' if f['accepted'] else 'NEW':8} {f['file']}:{f['line']} [{f['id']}] {f['msg']}")
    new = [f for f in fs if not f["accepted"]]
    assert not new, "new cppcheck findings (fix, or accept with a reason in static_check.ACCEPTED):\n" + \
        "\n".join(f"{f['file']}:{f['line']}: {f['sev']} [{f['id']}] {f['msg']}" for f in new)


def test_cppcheck_reports_a_real_bug(tmp_path, headers):
    """The check can fail: an out-of-bounds write in a scratch file must come out as a NEW finding."""
    bad = tmp_path / "bad.c"
    bad.write_text('#include "policy.h"\nint policy_bad(void);\nint policy_bad(void)\n{\n    int a[POLICY_N_OUTPUTS];\n'
                   '    a[POLICY_N_OUTPUTS] = 1;\n    return a[0];\n}\n')
    fs = static_check.run_cppcheck(headers / "int8", "int8", srcs=[bad])
    assert any(f["id"] == "arrayIndexOutOfBounds" and not f["accepted"] for f in fs), fs
