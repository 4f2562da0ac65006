"""cppcheck over the firmware sources (firmware_c/*.c), once per generated header (dtype build).

    python -m host_sim.fuzz.static_check --fw-dir build/firmware --dtypes int8,int16,float32
(`make cppcheck` runs this; tests/test_static_cppcheck.py too.) Checks enabled: warning, style,
performance, portability, information (plus cppcheck's always-on errors), C99; the configuration
the generated header selects (--all-configs: every #ifdef variant, minutes on the real header). Every finding
not in ACCEPTED fails (exit 1); each accepted one is named here with its reason, and in
firmware_c/fuzz/README.md. Exit 2 if cppcheck or a header is missing.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

from export.csources import FIRMWARE_C, HOST_PROGRAMS, REPO, policy_sources

HERE = REPO / "firmware_c" / "fuzz"  # the fuzz harness C sources
ENABLE = "warning,style,performance,portability,information"
TEMPLATE = "{file}:{line}: {severity} [{id}] {message}"
LINE = re.compile(r"^(?P<file>[^:]+):(?P<line>\d+): (?P<sev>\w+) \[(?P<id>\w+)\] (?P<msg>.*)$")

# (file name, "nofile", or None for any file; cppcheck id; dtypes or None for all) -> why it is accepted
ACCEPTED = {
    ("nofile", "missingIncludeSystem", None):
        "cppcheck is not given the system headers (stdint.h, math.h, stdio.h) on purpose: it would "
        "analyse libc instead of the firmware",
    (None, "toomanyconfigs", None):
        "information only: with --max-configs=1 (the default) cppcheck checks the configuration the "
        "generated header selects and says so once per file",
    ("policy_shield.h", "ConfigurationNotChecked", None):
        "information only: POLICY_SHIELD_COS_Q14_INIT is defined by the headers of sensor layouts other than "
        "the paper's; the checked (paper) header uses the built-in 17-beam tables; tests/test_generic.py checks "
        "the layout configuration against its numpy rule",
    ("policy_manifest.h", "ConfigurationNotChecked", None):
        "information only: POLICY_HEADER_SHA256 and POLICY_SET_DIR are defined by the build of the host "
        "tools (policy_eval, policy_bench) from the export set; cppcheck checks the configuration without them",
    ("policy.c", "legacyUninitvar", ("float32",)):
        "false positive in policy_net_f32: buf[k & 1] is only passed as the output pointer of "
        "policy_fc_f32 (another translation unit), which writes every element before the next "
        "layer reads it (the fuzzer under ASan and the tier-1 vectors exercise this path)",
}


def accepted(f: dict, dtype: str) -> str | None:
    name = Path(f["file"]).name if f["file"] != "nofile" else "nofile"
    for (fn, fid, dts), why in ACCEPTED.items():
        if fn in (None, name) and fid == f["id"] and (dts is None or dtype in dts):
            return why
    return None


class CheckError(RuntimeError):
    """cppcheck missing, a header missing, or cppcheck too slow: the message says what to do."""


def run_cppcheck(header_dir: Path, dtype: str, srcs: list[Path] | None = None, all_configs: bool = False,
                 timeout: float = 900) -> list[dict]:
    """-> findings [{file, line, sev, id, msg, accepted}] for one header.

    By default only the configuration the generated header selects is checked (--max-configs=1:
    cppcheck's value flow over all #ifdef variants of the paper-sized weight tables takes many
    minutes); all_configs=True also checks POLICY_NO_FLOAT_API and the other variants."""
    exe = shutil.which("cppcheck")
    if not exe:
        raise CheckError("cppcheck not found: apt-get install -y cppcheck")
    if not (header_dir / "policy_weights.h").is_file():
        raise CheckError(f"{header_dir}/policy_weights.h: no generated header (run `make export DTYPE=all`)")
    srcs = srcs or [*policy_sources(), *(FIRMWARE_C / s for s in HOST_PROGRAMS.values())]
    cmd = [exe, f"--enable={ENABLE}", "--std=c99", "--inline-suppr", "--quiet", f"--template={TEMPLATE}",
           *([] if all_configs else ["--max-configs=1"]), "-I", str(header_dir), "-I", str(FIRMWARE_C), *map(str, srcs)]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise CheckError(f"cppcheck on {header_dir} did not finish in {timeout:g} s ({' '.join(cmd[:8])} ...); "
                         "rerun with a larger --timeout or without --all-configs") from None
    out = []
    for ln in (r.stdout + r.stderr).splitlines():
        m = LINE.match(ln.strip())
        if m:
            f = m.groupdict()
            f["accepted"] = accepted(f, dtype)
            out.append(f)
        elif ln.strip():
            out.append({"file": "?", "line": "0", "sev": "unparsed", "id": "unparsed", "msg": ln, "accepted": None})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host_sim.fuzz.static_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fw-dir", default=str(REPO / "build/firmware"), help="holds <dtype>/policy_weights.h")
    ap.add_argument("--dtypes", default="int8,int16,float32", help="comma or space separated")
    ap.add_argument("--all-configs", action="store_true", help="check every #ifdef configuration (slow)")
    ap.add_argument("--timeout", type=float, default=900, help="seconds per header")
    a = ap.parse_args(argv)
    bad = 0
    for d in a.dtypes.replace(",", " ").split():
        try:
            fs = run_cppcheck(Path(a.fw_dir) / d, d, all_configs=a.all_configs, timeout=a.timeout)
        except CheckError as e:
            print(f"static_check: error: {e}", file=sys.stderr)
            return 2
        new = [f for f in fs if not f["accepted"]]
        bad += len(new)
        print(f"== cppcheck {d}: {len(fs)} findings, {len(fs) - len(new)} accepted, {len(new)} new")
        n_cfg = sum(f["id"] == "toomanyconfigs" for f in fs)
        if n_cfg:
            print(f"  accepted [toomanyconfigs] x{n_cfg}: the header's own configuration checked (--all-configs for all)")
        for f in fs:
            if f["id"] == "toomanyconfigs":
                continue
            tag = "accepted" if f["accepted"] else "NEW"
            print(f"  {tag:8} {f['file']}:{f['line']}: {f['sev']} [{f['id']}] {f['msg']}")
    print("cppcheck: " + ("OK" if not bad else f"NOT OK ({bad} new findings)"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
