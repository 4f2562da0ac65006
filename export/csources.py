"""The firmware's C sources and the host compiler flags, in one place (stdlib only).

    CORE_SRCS       policy.c, the layer kernels and policy_scan.c (the scan adapter): every build
                    (integer-only firmware needs no more)
    FLOAT_API_SRCS  policy_f32.c: the float entries (leave out with -DPOLICY_NO_FLOAT_API)
    POLICY_SRCS     CORE_SRCS + FLOAT_API_SRCS: libpolicy.so, policy_eval, policy_bench, the target images
    HOST_PROGRAMS   the host tools built from them (policy_eval.c, policy_bench.c)
    STD             -std=c99
    WARN            the warning set every compile of the firmware uses (without -Werror)
    WERROR          -Werror
    CFLAGS          STD + WARN + WERROR: the strict host flags (optimization level added by the caller)
    HOST_OPT        -O3: the host library / tools

    policy_sources(float_api=True, root=FIRMWARE_C) -> [Path]   the source paths
    host_cflags() -> [str]                                       CFLAGS + [HOST_OPT]

CLI (what the Makefile calls; space-separated, paths relative to the repository):
    python -m export.csources srcs        firmware_c/policy.c ... firmware_c/policy_f32.c
    python -m export.csources core-srcs   without policy_f32.c
    python -m export.csources cflags      -std=c99 -O3 -Wall ... -Werror
    python -m export.csources warn        -Wall ... -Wvla
"""
from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FIRMWARE_C = REPO / "firmware_c"
CORE_SRCS = ("policy.c", "policy_fc_tile.c", "policy_fc_s8.c", "policy_fc_s16.c", "policy_fc_w16.c", "policy_fc_f32.c",
             "policy_scan.c")
FLOAT_API_SRCS = ("policy_f32.c",)
POLICY_SRCS = CORE_SRCS + FLOAT_API_SRCS
HOST_PROGRAMS = {"eval": "policy_eval.c", "bench": "policy_bench.c"}
STD = ("-std=c99",)
WARN = ("-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Wvla")
WERROR = ("-Werror",)
CFLAGS = STD + WARN + WERROR
HOST_OPT = "-O3"


def policy_sources(float_api: bool = True, root: str | Path = FIRMWARE_C) -> list[Path]:
    """The firmware's C sources under root (default firmware_c/), the float API's included unless float_api=False."""
    return [Path(root) / s for s in (POLICY_SRCS if float_api else CORE_SRCS)]


def host_cflags() -> list[str]:
    """The host library's / tools' flags: -std=c99 -O3 + WARN + -Werror."""
    return [*STD, HOST_OPT, *WARN, *WERROR]


def _rel(p: Path) -> str:
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


WHAT = {
    "srcs": lambda: [_rel(p) for p in policy_sources()],
    "core-srcs": lambda: [_rel(p) for p in policy_sources(float_api=False)],
    "cflags": host_cflags,
    "warn": lambda: list(WARN),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or argv[0] not in WHAT:
        print(f"usage: python -m export.csources {{{'|'.join(WHAT)}}}", file=sys.stderr)
        return 2
    print(" ".join(WHAT[argv[0]]()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
