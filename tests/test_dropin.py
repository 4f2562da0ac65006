"""The drop-in library of an export set (export/dropin.py): in the set and its manifest, built by CMake for
the host (the example runs and agrees with the twin and the host C) and for the Cortex-M4F through
firmware_c/target/cortex-m4.cmake, linked into the scan image that runs under qemu (host_sim.scan_target).

The CMake and Cortex-M tests fail, naming what to install, when cmake, arm-none-eabi-gcc or qemu-system-arm
is missing (`make test` installs them first: tests/sysdeps.sh).
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tests.export_models as em
from export import scan as tw
from export.build import ManifestError, export, read_manifest, verify_set
from export.dropin import EXAMPLE, firmware_files
from host_sim.scan_target import host_steps
from tests.sysdeps import require

ROOT = Path(__file__).resolve().parent.parent
FIRMWARE_C = ROOT / "firmware_c"
WARN = ["-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Wvla", "-Werror"]


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    d = tmp_path_factory.mktemp("dropin")
    model = em.memory_mlp(d / "m.onnx", k=1)[0]  # a short-memory model: the step entry carries a memory
    calib = em.write_calib_csv(d / "calib.csv", n=300)
    for dt in ("int8", "float32"):
        export(model, dt, "double", calib, d / dt)
    return {"dir": d, "model": model, "calib": calib, "int8": d / "int8", "float32": d / "float32"}


def test_dropin_files_are_in_the_set_and_its_manifest(sets):
    s = sets["int8"]
    man = verify_set(s)
    src = [f"src/{f}" for f in firmware_files()]
    want = {"CMakeLists.txt", "library.json", "library.properties", EXAMPLE, "src/policy_weights.h", *src}
    assert want <= set(man), sorted(want - set(man))
    assert {"policy_scan.c", "policy_scan.h", "policy.h", "policy_shield.h", "policy_f32.c"} <= set(firmware_files())
    for f in firmware_files():  # the firmware as it is in the repository, the header as the set's
        assert (s / "src" / f).read_bytes() == (FIRMWARE_C / f).read_bytes(), f
    assert (s / "src" / "policy_weights.h").read_bytes() == (s / "policy_weights.h").read_bytes()
    pio = json.loads((s / "library.json").read_text())
    assert pio["name"] == "navpolicy" and pio["build"]["srcDir"] == "src" and pio["build"]["includeDir"] == "src"
    assert pio["examples"] == [EXAMPLE]
    props = dict(line.split("=", 1) for line in (s / "library.properties").read_text().splitlines()
                 if line and not line.startswith("#"))
    for key in ("name", "version", "author", "maintainer", "sentence", "paragraph", "category", "url", "architectures"):
        assert props.get(key), key
    assert re.fullmatch(r"\d+\.\d+\.\d+", props["version"]) and props["includes"] == "policy.h,policy_scan.h"
    assert "add_library(navpolicy STATIC" in (s / "CMakeLists.txt").read_text()


def test_dropin_files_are_reproducible_and_checked(sets, tmp_path):
    again = tmp_path / "again"
    export(sets["model"], "int8", "double", sets["calib"], again)
    a, b = read_manifest(sets["int8"]), read_manifest(again)
    same = [n for n in a if n not in ("libpolicy.so", "policy_eval")]
    assert [a[n] for n in same] == [b[n] for n in same]  # byte-identical for identical inputs
    # a changed library file: the Python check and the set's own policy_eval (C) refuse the set
    f = again / "src" / "policy_scan.c"
    f.write_bytes(f.read_bytes() + b"\n")
    with pytest.raises(ManifestError, match="src/policy_scan.c"):
        verify_set(again)
    r = subprocess.run([str(again / "policy_eval")], input=b"", capture_output=True)
    assert r.returncode == 3 and b"src/policy_scan.c" in r.stderr


@pytest.mark.parametrize("bad", ["../policy_eval", "src/../policy_eval", "/etc/passwd", "src//x", "./x"])
def test_manifest_names_stay_inside_the_set(sets, tmp_path, bad):
    d = tmp_path / "set"
    shutil.copytree(sets["int8"], d, symlinks=True)
    man = (d / "policy_manifest.sha256").read_text()
    (d / "policy_manifest.sha256").write_text(man + "0" * 64 + "  " + bad + "\n")
    with pytest.raises(ManifestError, match="is not `<sha256>  <file name>`"):
        verify_set(d)
    r = subprocess.run([str(d / "policy_eval")], input=b"", capture_output=True)
    assert r.returncode == 3 and b"not `<sha256>  <file name>`" in r.stderr


def _example_expected(set_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """What examples/scan_step/main.c computes, from the twin (scan) and the host C (steps)."""
    j = np.arange(1080)
    a = np.abs(-135000 + j * 250)
    rows = []
    for step in range(5):
        r = np.where(a > 100000, tw.POS_INF, np.where(a <= 20000, 2000 - 300 * step, 1500))
        r[540] = tw.NAN
        rows.append(r)
    s, e, st = tw.scan_raw(np.array(rows, dtype=np.uint16), tw.bam_from_mdeg(-135000), tw.bam_from_mdeg(250), 20,
                           12000, 0, 3000, 1000)
    _, act = host_steps(set_dir, s)
    return s, act


def _cmake(src: Path, build: Path, *args: str) -> None:
    require("cmake")
    for cmd in (["cmake", "-S", str(src), "-B", str(build), *args], ["cmake", "--build", str(build), "-j", "2"]):
        r = subprocess.run(cmd, capture_output=True, text=True)
        assert r.returncode == 0, f"{' '.join(cmd)}\n{r.stdout[-3000:]}{r.stderr[-3000:]}"


@pytest.mark.parametrize("dtype", ["int8", "float32"])
def test_cmake_host_build_runs_the_example(sets, tmp_path, dtype):
    s = sets[dtype]
    _cmake(s, tmp_path / "b", "-DNAVPOLICY_EXAMPLE=ON", f"-DCMAKE_C_FLAGS={' '.join(WARN)}")
    r = subprocess.run([str(tmp_path / "b" / "navpolicy_example")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = [ln.split() for ln in r.stdout.splitlines()]
    got = np.array([[int(v) for v in ln[3:21]] for ln in lines], dtype=np.int16)
    act = np.array([int(ln[-1]) for ln in lines])
    want, want_act = _example_expected(s)
    assert len(lines) == 5 and np.array_equal(got, want) and np.array_equal(act, want_act), r.stdout


def test_cmake_integer_only_build_has_no_float_entries(sets, tmp_path):
    _cmake(sets["int8"], tmp_path / "b", "-DNAVPOLICY_FLOAT_API=OFF", f"-DCMAKE_C_FLAGS={' '.join(WARN)}")
    syms = subprocess.run(["nm", str(tmp_path / "b" / "libnavpolicy.a")], capture_output=True, text=True).stdout
    assert " T policy_scan_raw" in syms and " T policy_step_raw" in syms
    assert "policy_decide_f32" not in syms and "policy_scan_f32" not in syms


def test_add_subdirectory_from_a_firmware_project(sets, tmp_path):
    proj = tmp_path / "app"
    proj.mkdir()
    (proj / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(app C)\n"
        f"add_subdirectory({sets['int8'].resolve()} navpolicy)\n"
        "add_executable(app main.c)\ntarget_link_libraries(app PRIVATE navpolicy::navpolicy)\n")
    (proj / "main.c").write_text(
        '#include "policy_scan.h"\nint main(void) {\n'
        "    const uint16_t r[3] = {1000u, POLICY_SCAN_NAN, 2000u};\n"
        "    const policy_scan_config_t cfg = {POLICY_SCAN_BAM_FROM_MDEG(-1000), POLICY_SCAN_BAM_FROM_MDEG(1000), 0u, 5000u, 7};\n"
        "    int16_t s[POLICY_N_SENSORS];\n"
        "    const policy_status_t st = policy_scan_raw(&cfg, r, 3, 100, 0, s, 0);\n"
        "    return st == POLICY_OK_SANITIZED && s[8] == 100 && s[0] == 7 && s[17] == 0 ? 0 : 1;\n}\n")
    _cmake(proj, tmp_path / "b")
    assert subprocess.run([str(tmp_path / "b" / "app")]).returncode == 0


def test_cortex_m4_cmake_library_linked_into_the_scan_image_runs_under_qemu(sets, tmp_path):
    require("arm-none-eabi-gcc", "qemu-system-arm", "cmake")
    out = tmp_path / "scan"
    r = subprocess.run([sys.executable, "-m", "host_sim.scan_target", "--set", str(sets["int8"]), "--out", str(out),
                        "--sizes", "270,1080", "--per-size", "3", "--seed", "5"],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads((out / "scan_target.json").read_text())
    assert res["ok"] and res["exit_status"] == 0 and res["mismatches"] == 0 and res["checksum_ok"] and res["scans"] == 12
    assert (out / "cmake-m4" / "libnavpolicy.a").is_file()
    # the image's policy code is the CMake library's: its map names libnavpolicy.a members
    assert "libnavpolicy.a(policy_scan.c" in (out / "image.map").read_text()
    fit = res["instructions"]["fit"]
    assert fit["per_ray"] > 0 and all(row["min"] > 0 for row in res["instructions"]["policy_scan_raw"])
    assert "0 mismatches" in r.stdout and "scan_target {" in r.stdout
