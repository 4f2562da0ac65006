"""The system tools the tests need (tests/sysdeps.sh installs them; `make test` runs it first).

A test that needs one calls require(...): a missing tool is a failure that says how to install it,
never a skip (a machine without the toolchain cannot pass the suite)."""
from __future__ import annotations

import shutil
import subprocess

import pytest

PACKAGES = {  # tool -> the Debian packages that provide it (tests/sysdeps.sh lists the same)
    "arm-none-eabi-gcc": "gcc-arm-none-eabi libnewlib-arm-none-eabi",
    "arm-none-eabi-objdump": "gcc-arm-none-eabi",
    "qemu-system-arm": "qemu-system-arm",
    "clang": "clang",
    "libfuzzer": "clang libclang-rt-14-dev",
    "cppcheck": "cppcheck",
    "cmake": "cmake",
}


def _present(tool: str) -> bool:
    if tool == "libfuzzer":
        if shutil.which("clang") is None:
            return False
        r = subprocess.run(["clang", "-print-file-name=libclang_rt.fuzzer-x86_64.a"], capture_output=True, text=True)
        return r.stdout.strip().startswith("/")
    return shutil.which(tool) is not None


def missing(*tools: str) -> list[str]:
    return [t for t in tools if not _present(t)]


def require(*tools: str) -> None:
    """Fail the calling test when a tool is missing, naming it and the command that installs it."""
    gone = missing(*tools)
    if gone:
        pkgs = sorted({p for t in gone for p in PACKAGES[t].split()})
        pytest.fail(f"{', '.join(gone)} not installed: run `make sysdeps` (apt-get install -y {' '.join(pkgs)})",
                    pytrace=False)
