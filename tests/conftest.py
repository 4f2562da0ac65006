"""Shared pytest hooks: the summary of the host SIMD paths the run exercised.

Tests that run a host kernel path (tests/test_kernels_fast.py, run_path) record it in their report's
user_properties: ("simd_path", name) when it ran, ("simd_path_skipped", "name: reason") when the CPU or
the build lacks it. The reports reach the controller under pytest-xdist too, so the summary below
("SIMD paths") lists every path with the number of tests that ran it, and every skipped path with
its reason.

The same for the parallel backends (tests/test_backend_ray.py): ("backend", name) when a test ran on it;
the summary ("Parallel backends") says how many passed on each."""
from __future__ import annotations

from collections import Counter

_RAN: Counter = Counter()
_SKIPPED: dict[str, str] = {}
_BACKEND_RAN: Counter = Counter()


def pytest_runtest_logreport(report):
    if report.when not in ("call", "setup"):
        return
    for key, value in getattr(report, "user_properties", ()):
        if key == "simd_path" and report.when == "call" and report.passed:
            _RAN[value] += 1
        elif key == "simd_path_skipped" and report.skipped:
            name, _, reason = str(value).partition(": ")
            _SKIPPED[name] = reason
        elif key == "backend" and report.when == "call" and report.passed:
            _BACKEND_RAN[value] += 1


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def pytest_terminal_summary(terminalreporter):
    tr = terminalreporter
    if _BACKEND_RAN:
        tr.section("Parallel backends")
        for name in sorted(_BACKEND_RAN):
            tr.write_line(f"  ran      {name:<6} ({_BACKEND_RAN[name]} tests passed on it, equal to the local backend)")
    if not _RAN and not _SKIPPED:
        return
    tr.section("SIMD paths")
    tr.write_line(f"CPU: {_cpu_model()}")
    for name in ("scalar", "avx2", "avx512bw", "avx512vnni"):
        if _RAN[name]:
            tr.write_line(f"  ran      {name:<11} ({_RAN[name]} tests passed on it, bit-exact vs reference/emulator)")
        elif name in _SKIPPED:
            tr.write_line(f"  skipped  {name:<11} ({_SKIPPED[name]})")
    for name in sorted(set(_RAN) - {"scalar", "avx2", "avx512bw", "avx512vnni"}):
        tr.write_line(f"  ran      {name:<11} ({_RAN[name]} tests)")
