"""make repro-check: the same seed gives the same bytes under forced CPU code paths.

    python tests/repro_check.py --root build/repro [--settings native,avx2,default] [--stages data,train,paper,export]

Runs the README's commands (`make data`, `make train`, `make train PRESET=paper`, `make export`) once
per setting, with the environment of that setting, each setting in the same BUILD folder (<root>/run:
policy.pt records its dataset's path, which must not differ) that is then renamed to <root>/<setting>;
times every stage (wall and CPU seconds of the child processes), and prints one table of sha256
prefixes per product: expert.csv, policy.pt and policy.onnx of both presets, the int8
policy_weights.h, and whether every setting gave the same bytes. Exit 1 when a product differs
between settings (the reproducibility claim is wrong), 2 on a failed command.

Settings force the code path each library would pick on another CPU:
  native   nothing forced (this CPU's own choice)
  avx512   ATEN_CPU_CAPABILITY=avx512 (torch's vectorized CPU kernels)
  avx2     ATEN_CPU_CAPABILITY=avx2
  default  ATEN_CPU_CAPABILITY=default (no vectorized ATen kernels)
  avx2cpu  an AVX2-only CPU as far as software can tell: ATen avx2, numpy without its X86_V4 /
           AVX512_ICL kernels (NPY_DISABLE_CPU_FEATURES), OpenBLAS's Haswell kernels
           (OPENBLAS_CORETYPE), MKL limited to AVX2 (MKL_ENABLE_INSTRUCTIONS), oneDNN to AVX2
The products must not depend on any of them: training/determinism.py pins the paths training takes.
--native-paths (NAVPOLICY_CPU_PATHS=native) turns that pin off, to see what it changes.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

SETTINGS: dict[str, dict[str, str]] = {
    "native": {},
    "avx512": {"ATEN_CPU_CAPABILITY": "avx512"},
    "avx2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "default": {"ATEN_CPU_CAPABILITY": "default"},
    "avx2cpu": {"ATEN_CPU_CAPABILITY": "avx2", "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
                "OPENBLAS_CORETYPE": "Haswell", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"},
}
# every variable a setting or training/determinism.py sets: the caller's values are dropped
CPU_VARS = {k for s in SETTINGS.values() for k in s} | {"MKL_CBWR", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                       "NAVPOLICY_CPU_PATHS", "NAVPOLICY_CPU_PINNED"}
# stage -> (make arguments, products relative to BUILD)
STAGES: dict[str, tuple[list[str], list[str]]] = {
    "data": (["data"], ["data/expert.csv"]),
    "train": (["train"], ["model/policy.pt", "model/policy.onnx", "model/visited.csv"]),
    "paper": (["train", "PRESET=paper"], ["model-paper/policy.pt", "model-paper/policy.onnx"]),
    "export": (["export"], ["firmware/int8/policy_weights.h"]),
}
# the demo's sizes (make demo): a quick check of the same stages
DEMO_ARGS = ["PRESET=demo", "N=6000"]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


RUN_DIR = "run"  # every setting builds in <root>/run, renamed to <root>/<setting> when its stages are done


def run_stage(setting: str, stage: str, root: Path, seed: int, demo: bool, log, native_paths: bool = False) -> dict:
    """One stage of one setting in <root>/run: the same BUILD path for every setting, so the paths a
    product records (policy.pt keeps the dataset's path) are the same too."""
    args, products = STAGES[stage]
    build = root / RUN_DIR
    extra = list(DEMO_ARGS) if demo else []
    if demo and stage == "paper":
        extra = ["N=6000"]
    if demo and stage in ("train", "export"):
        extra.append(f"TRAIN_DIR={build}/model")
    cmd = ["make", "--no-print-directory", "-C", str(REPO), *args, f"BUILD={build}", f"SEED={seed}", *extra]
    env = {k: v for k, v in os.environ.items() if k not in CPU_VARS}
    env.update(SETTINGS[setting])
    if native_paths:
        env["NAVPOLICY_CPU_PATHS"] = "native"
    log(f"[{setting}] {' '.join(f'{k}={v}' for k, v in SETTINGS[setting].items())} {' '.join(cmd)}")
    t, c = time.perf_counter(), child_cpu()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    out = {"setting": setting, "stage": stage, "returncode": r.returncode,
           "wall_s": round(time.perf_counter() - t, 2), "cpu_s": round(child_cpu() - c, 2), "sha256": {}}
    if r.returncode != 0:
        out["stderr"] = r.stderr[-2000:]
        return out
    for p in products:
        f = build / p
        out["sha256"][p] = sha256(f) if f.is_file() else None
    return out


def compare(results: list[dict], settings: list[str]) -> list[dict]:
    """One row per product: its sha256 per setting and whether they are all equal."""
    rows = []
    by = {(r["setting"], r["stage"]): r for r in results}
    for stage, (_, products) in STAGES.items():
        for p in products:
            h = {s: by[(s, stage)]["sha256"].get(p) for s in settings if (s, stage) in by}
            if not h:
                continue
            rows.append({"stage": stage, "product": p, "sha256": h,
                         "same": len(set(h.values())) == 1 and None not in h.values()})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python tests/repro_check.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=str(REPO / "build" / "repro"),
                    help="each setting builds in <root>/run, then kept as <root>/<setting>")
    ap.add_argument("--settings", default="native,avx2,default,avx2cpu", help=f"comma list of {', '.join(SETTINGS)}")
    ap.add_argument("--stages", default="data,train,paper,export", help=f"comma list of {', '.join(STAGES)}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demo", action="store_true", help="the demo's sizes (N=6000, PRESET=demo): minutes, not tens")
    ap.add_argument("--native-paths", action="store_true",
                    help="NAVPOLICY_CPU_PATHS=native: without training's pinned code paths (what the pin changes)")
    ap.add_argument("--json", default=None, help="report (default <root>/repro.json)")
    a = ap.parse_args(argv)
    settings = [s.strip() for s in a.settings.split(",") if s.strip()]
    stages = [s.strip() for s in a.stages.split(",") if s.strip()]
    for s in settings:
        if s not in SETTINGS:
            ap.error(f"--settings: {s!r} is not one of {', '.join(SETTINGS)}")
    for s in stages:
        if s not in STAGES:
            ap.error(f"--stages: {s!r} is not one of {', '.join(STAGES)}")
    if not settings:
        ap.error(f"--settings {a.settings!r}: name at least one setting (one alone: its hashes, nothing compared)")
    root = Path(a.root).resolve()
    results = []
    for s in settings:
        shutil.rmtree(root / RUN_DIR, ignore_errors=True)  # a killed check's leftovers
        for st in stages:
            r = run_stage(s, st, root, a.seed, a.demo, lambda *m: print(*m, flush=True), a.native_paths)
            results.append(r)
            print(f"  {st}: exit {r['returncode']}, {r['wall_s']} s wall, {r['cpu_s']} s CPU", flush=True)
            if r["returncode"] != 0:
                print(f"repro-check: [{s}] {st} failed:\n{r['stderr']}", file=sys.stderr)
                return 2
        shutil.rmtree(root / s, ignore_errors=True)
        (root / RUN_DIR).rename(root / s)
    rows = compare(results, settings)
    w = max(len(r["product"]) for r in rows)
    print(f"\n{'product':<{w}}  " + "  ".join(f"{s:<12}" for s in settings) + "  same")
    for r in rows:
        print(f"{r['product']:<{w}}  " + "  ".join(f"{(r['sha256'][s] or '-')[:12]:<12}" for s in settings)
              + f"  {'yes' if r['same'] else 'NO'}")
    ok = all(r["same"] for r in rows)
    out = Path(a.json) if a.json else root / "repro.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"seed": a.seed, "demo": a.demo, "native_paths": a.native_paths, "settings": {s: SETTINGS[s] for s in settings},
                               "runs": results, "products": rows, "ok": ok}, indent=1, sort_keys=True) + "\n")
    print(f"repro-check: {'OK, the same bytes under every setting' if ok else 'NOT OK, bytes differ'}; wrote {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
