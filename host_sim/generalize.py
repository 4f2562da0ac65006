"""Leave-one-family-out evaluation: train with a map family held out, evaluate on it, for each family.

    python -m host_sim.generalize --families all --n 100 --seed 0 --out-dir build/generalize
    make eval-generalize [GEN_FAMILIES=all] [GEN_N=100] [SEED=0] [GEN_WORKERS=2]

One fold per held-out family F (world.families.FAMILIES):
  1. train: `python -m training.train --preset PRESET --seed SEED --map-mix <the preset's mix without F>
     --eval-families <the mix's families>` -> OUT/holdout-F/model/ (policy.pt, policy.onnx, visited.csv);
     F's maps never enter training: not as training maps, not in the validation suite that picks the
     DAgger round;
  2. export: `python -m export --dtype int8` with the dataset + the fold model's visited.csv as
     calibration -> OUT/holdout-F/firmware/int8/;
  3. evaluate: `python -m host_sim.evaluate --n 0 --families F --family-n N --seed SEED` with POLICIES
     (default: the int8 C argmax / escape / sampled, each with and without the shield, expert, DWA, APF) ->
     OUT/holdout-F/eval/ (eval.json, paths.png).
Stages are reused: a fold whose fold.json records the same training recipe (the training arguments
resolved with the preset: --train-arg=--rounds --train-arg=8 is the default preset's recipe) keeps its
model (and its firmware, unless that was made before manifests or from other firmware_c/ sources), and an
evaluation folder whose fold-eval.json records the same maps, seed, policies and goal input keeps its
figures; so a killed run continues with what it had not finished, and another --n, --policies or
--goal-input only re-evaluates.
--goal-input (host_sim.evaluate) is by default the folds' training goal input (the preset's, or a
--train-arg=--goal-input); evaluations with goal input route sit in OUT/holdout-F/eval-route/, and a
goal input other than the training's (the same models, phi pointing elsewhere) writes *-<goal input>
files below instead. Folds run in parallel processes (--workers), each with one torch thread.

Writes OUT/generalize.json (every fold's table, the intervals, the wall time), OUT/generalize.md
(the table: family x policy: success, collision, timeout, spinning, SPL, with 95 % Clopper-Pearson
intervals for success and collision, and the paired difference to DWA on the same maps with a
95 % bootstrap interval), OUT/success.png (success per family and policy) and OUT/paths-<F>.png
(each held-out family's paths). Exit status: 0 done; 2 a bad argument; 1 a fold failed (its log
OUT/holdout-F/log.txt is named).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import binomtest

from export.__main__ import main as export_main
from export.csources import FIRMWARE_C
from export.dropin import firmware_files
from host_sim.evaluate import GOAL_INPUTS, main as evaluate_main
from training.dagger import parse_map_mix
from training.train import LOOP_PRESETS, TrainError, build_parser, config_from_args, main as train_main
from world.families import FAMILIES, FamilyError, parse_families
from world.fileio import atomic_write_text, sha256_file

GEN_FORMAT = "navpolicy-generalize"
GEN_VERSION = 1
DEFAULT_POLICIES = ("c-int8+shield", "c-int8", "c-int8+shield~escape", "c-int8~escape", "c-int8+shield~sample",
                    "c-int8~sample", "expert", "dwa", "apf")
TABLE_KEYS = ("success", "collision", "timeout", "spinning", "spl")


def holdout_mix(mix: str, family: str) -> str:
    """The map mix `mix` without `family` (kind:weight list); GeneralizeError if nothing is left."""
    kept = {k: w for k, w in parse_map_mix(mix).items() if k != family}
    if not kept:
        raise ValueError(f"map mix {mix!r} without {family} is empty")
    return ",".join(f"{k}:{w:g}" for k, w in kept.items())


def trained_goal_input(preset: str, train_args: list[str]) -> str:
    """The goal input the folds are trained with: the closed-loop preset's, or the --goal-input among the extra
    training.train arguments (SystemExit / TrainError for arguments training.train would refuse)."""
    cfg = config_from_args(build_parser().parse_args(["--preset", preset] + list(train_args)))
    return getattr(cfg, "goal_input", "goal")


def mix_families(mix: str) -> list[str]:
    return [k for k in parse_map_mix(mix) if k in FAMILIES]


def _fold_args(family: str, a: argparse.Namespace) -> dict[str, Any]:
    mix = holdout_mix(a.map_mix, family)
    fams = mix_families(mix)
    train = ["--preset", a.preset, "--seed", str(a.seed), "--data", str(a.data), "--map-mix", mix,
             "--eval-families", ",".join(fams) if fams else "none", "--no-progress"] + list(a.train_arg)
    # the recipe those arguments resolve to (the preset's values too): a preset changed in the code retrains
    cfg = config_from_args(build_parser().parse_args(train))
    return {"family": family, "train": train, "config": cfg.to_dict(), "n": a.n, "seed": a.seed,
            "policies": a.policies, "data": str(a.data), "version": GEN_VERSION, "goal_input": a.goal_input}


# what a fold's model and firmware depend on: the resolved recipe (config), not how the arguments spelled it
TRAIN_KEYS = ("family", "config", "seed", "data", "version")
EVAL_KEYS = ("n", "seed", "policies", "goal_input")  # what its evaluation depends on besides those


def eval_dir_name(goal_input: str) -> str:
    """A fold's evaluation folder: eval (goal input goal, the paper's task), eval-<goal input> otherwise."""
    return "eval" if goal_input == "goal" else f"eval-{goal_input}"


def sources_current(fw_set: Path) -> bool:
    """The firmware sources copied into an export set (its src/) are those of firmware_c/ now: a set exported
    before a change of the C (a new entry, a kernel) is exported again."""
    src = Path(fw_set) / "src"
    return all((src / f).is_file() and (src / f).read_bytes() == (FIRMWARE_C / f).read_bytes() for f in firmware_files())


def _same(a: dict[str, Any] | None, b: dict[str, Any], keys: tuple[str, ...]) -> bool:
    # a record written before the goal input existed evaluated with the map's goal
    return a is not None and all(a.get(k, "goal" if k == "goal_input" else None) == b[k] for k in keys)


def run_fold(family: str, fold: dict[str, Any], out: str) -> dict[str, Any]:
    """Train, export and evaluate one held-out family (module doc) in this process -> its result.
    Stages are reused separately: the training when fold.json records the same TRAIN_KEYS and the model is
    there; the export when the firmware's manifest is there too (a set made before manifests is exported
    again); the evaluation when its folder's fold-eval.json records the same EVAL_KEYS (fold.json for
    the goal input goal). So another --goal-input, --n or --policies re-evaluates without retraining."""
    d = Path(out) / f"holdout-{family}"
    d.mkdir(parents=True, exist_ok=True)
    model = d / "model"
    ev_dir = d / eval_dir_name(fold["goal_input"])
    t0 = time.perf_counter()
    done = d / "fold.json"
    prev = json.loads(done.read_text()) if done.exists() else None
    trained = _same(prev and prev.get("args"), fold, TRAIN_KEYS) and (model / "policy.onnx").exists()
    exported = trained and (d / "firmware" / "int8" / "policy_manifest.sha256").exists() \
        and sources_current(d / "firmware" / "int8")
    ev_rec = ev_dir / "fold-eval.json"
    prev_ev = json.loads(ev_rec.read_text()) if ev_rec.exists() else (prev.get("args") if prev and fold["goal_input"] == "goal" else None)
    evaluated = exported and _same(prev_ev, fold, EVAL_KEYS) and (ev_dir / "eval.json").exists()
    t_train = prev.get("seconds") if trained and prev else None
    if not evaluated:
        with open(d / "log.txt", "w" if not trained else "a") as log, contextlib.redirect_stdout(log), \
                contextlib.redirect_stderr(log):
            if not trained:
                rc = train_main(fold["train"] + ["--out-dir", str(model)])
                if rc != 0:
                    return {"family": family, "error": f"training exited {rc}", "log": str(d / "log.txt")}
            if not exported:
                calib = f"{fold['data']},{model / 'visited.csv'}"
                rc = export_main(["--model", str(model / "policy.onnx"), "--dtype", "int8", "--calib", calib,
                                  "--build", str(d)])
                if rc != 0:
                    return {"family": family, "error": f"export exited {rc}", "log": str(d / "log.txt")}
            if not trained:
                t_train = time.perf_counter() - t0
                atomic_write_text(done, json.dumps({"args": {k: fold[k] for k in TRAIN_KEYS + EVAL_KEYS},
                                                    "seconds": t_train}, indent=1) + "\n")
            rc = evaluate_main(["--n", "0", "--families", family, "--family-n", str(fold["n"]), "--seed", str(fold["seed"]),
                                "--model", str(model / "policy.pt"), "--onnx", str(model / "policy.onnx"),
                                "--firmware", str(d / "firmware"), "--policies", fold["policies"],
                                "--goal-input", fold["goal_input"], "--out-dir", str(ev_dir)])
            if rc != 0:
                return {"family": family, "error": f"evaluate exited {rc}", "log": str(d / "log.txt")}
        atomic_write_text(ev_rec, json.dumps({k: fold[k] for k in EVAL_KEYS}, indent=1) + "\n")
    ev = json.loads((ev_dir / "eval.json").read_text())
    return {"family": family, "dir": str(d), "eval_dir": str(ev_dir), "reused": evaluated, "retrained": not trained,
            "seconds": t_train, "seconds_now": time.perf_counter() - t0,
            "eval": ev, "model_sha256": sha256_file(model / "policy.onnx"),
            "header_sha256": sha256_file(d / "firmware" / "int8" / "policy_weights.h")}


def _ci(k: int, n: int) -> list[float]:
    r = binomtest(int(k), int(n)).proportion_ci(0.95, method="exact")
    return [float(r.low), float(r.high)]


def paired_diff(a: np.ndarray, b: np.ndarray, seed: int = 0, reps: int = 10000) -> dict[str, float]:
    """Success difference a - b on the same maps (bool arrays) and its 95 % paired bootstrap interval."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    rng = np.random.default_rng([0x6E7, seed])
    idx = rng.integers(0, len(a), size=(reps, len(a)))
    d = (a[idx] - b[idx]).mean(axis=1)
    return {"diff": float((a - b).mean()), "low": float(np.quantile(d, 0.025)), "high": float(np.quantile(d, 0.975))}


def fold_table(ev: dict[str, Any], family: str) -> dict[str, Any]:
    """{policy: {success, collision, timeout, spinning, spl, episodes, success_ci, collision_ci, vs_dwa}}."""
    eps = ev["episodes"]
    out: dict[str, Any] = {}
    ok = {p: np.array([e["results"][p]["status"] == "success" for e in eps]) for p in ev["policies"]}
    for p in ev["policies"]:
        s = ev["summary"][p][family]
        n = int(s["episodes"])
        row = {k: s[k] for k in TABLE_KEYS} | {"episodes": n}
        row["success_ci"] = _ci(round(s["success"] * n), n)
        row["collision_ci"] = _ci(round(s["collision"] * n), n)
        if "dwa" in ok and p != "dwa":
            row["vs_dwa"] = paired_diff(ok[p], ok["dwa"])
        out[p] = row
    return out


def format_table(tables: dict[str, dict[str, Any]]) -> str:
    head = "| held-out family | policy | maps | success % [95 % CI] | collision % [95 % CI] | timeout % | spinning % | SPL | success - DWA, pts [95 % CI] |"
    lines = [head, "|" + "---|" * 9]
    for fam, t in tables.items():
        for p, r in t.items():
            v = r.get("vs_dwa")
            lines.append(f"| {fam} | {p} | {r['episodes']} | {100 * r['success']:.1f} [{100 * r['success_ci'][0]:.1f}, "
                         f"{100 * r['success_ci'][1]:.1f}] | {100 * r['collision']:.1f} [{100 * r['collision_ci'][0]:.1f}, "
                         f"{100 * r['collision_ci'][1]:.1f}] | {100 * r['timeout']:.1f} | {100 * r['spinning']:.1f} | "
                         f"{r['spl']:.3f} | " + (f"{100 * v['diff']:+.1f} [{100 * v['low']:+.1f}, {100 * v['high']:+.1f}]" if v else "-")
                         + " |")
    return "\n".join(lines)


def plot_success(tables: dict[str, dict[str, Any]], out: Path, goal_input: str = "goal") -> None:
    import matplotlib  # noqa: PLC0415 (figures only)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    fams = list(tables)
    pols = list(dict.fromkeys(p for t in tables.values() for p in t))
    x = np.arange(len(fams))
    wd = 0.8 / max(1, len(pols))
    fig, ax = plt.subplots(figsize=(max(7.0, 1.6 * len(fams) + 2), 4.2), dpi=100)
    for i, p in enumerate(pols):
        y = np.array([100 * tables[f].get(p, {}).get("success", 0.0) for f in fams])
        lo = np.array([100 * tables[f][p]["success_ci"][0] if p in tables[f] else 0.0 for f in fams])
        hi = np.array([100 * tables[f][p]["success_ci"][1] if p in tables[f] else 0.0 for f in fams])
        ax.bar(x + (i - (len(pols) - 1) / 2) * wd, y, wd, yerr=[y - lo, hi - y], capsize=2, label=p)
    ax.set_xticks(x, [f"{f}\n(held out)" for f in fams])
    ax.set_ylabel("success % (95 % CI)")
    ax.set_ylim(0, 105)
    ax.axhline(95, color="grey", lw=0.8, ls="--")
    ax.legend(fontsize=7, ncol=min(4, len(pols)), loc="lower left")
    ax.set_title("Leave-one-family-out: each family evaluated by the model trained without it"
                 + ("" if goal_input == "goal" else f"\n(goal input: {goal_input})"), fontsize=10)
    fig.tight_layout()
    fig.savefig(out, metadata={"Software": None})
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host_sim.generalize", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--families", default="all", help=f"held-out families, comma-separated or 'all' ({', '.join(FAMILIES)})")
    ap.add_argument("--n", type=int, default=100, help="evaluation maps per held-out family")
    ap.add_argument("--seed", type=int, default=0, help="training seed and evaluation-suite seed")
    ap.add_argument("--preset", default="default", choices=sorted(LOOP_PRESETS), help="training preset of every fold")
    ap.add_argument("--map-mix", default=None, help="the training mix before the held-out family is removed "
                                                     "(default: the preset's)")
    ap.add_argument("--data", type=Path, default=Path("build/data/expert.csv"), help="the dataset (calibration rows)")
    ap.add_argument("--policies", default=",".join(DEFAULT_POLICIES), help="policies evaluated on each held-out family")
    ap.add_argument("--train-arg", action="append", default=[], metavar="ARG",
                    help="extra argument for training.train (repeatable, e.g. --train-arg=--rounds --train-arg=6)")
    ap.add_argument("--workers", type=int, default=2, help="folds in parallel (processes)")
    ap.add_argument("--goal-input", default=None, choices=GOAL_INPUTS,
                    help="what phi points at in the evaluations (host_sim.evaluate --goal-input): goal = the map's goal "
                         "(the paper's task); route = a global route's look-ahead point on the known map. Default: "
                         "what the folds are trained with (the preset's goal input, or --train-arg=--goal-input "
                         "--train-arg=X). Training is not changed by it: a fold trained before is reused, only "
                         "evaluated again; a goal input other than the training's writes *-<goal input> files")
    ap.add_argument("--out-dir", type=Path, default=Path("build/generalize"))
    a = ap.parse_args(argv)
    try:
        fams = parse_families(a.families)
    except FamilyError as e:
        ap.error(str(e))
    if a.n < 1 or a.workers < 1:
        ap.error(f"--n {a.n} and --workers {a.workers} must be >= 1")
    if not a.data.is_file():
        ap.error(f"--data {a.data}: no such file (make data writes it)")
    a.map_mix = a.map_mix or LOOP_PRESETS[a.preset].map_mix
    try:
        a.trained_goal_input = trained_goal_input(a.preset, a.train_arg)
    except (SystemExit, TrainError) as e:
        ap.error(f"--train-arg {' '.join(a.train_arg)}: not options of training.train ({e})")
    a.goal_input = a.goal_input or a.trained_goal_input
    try:
        folds = {f: _fold_args(f, a) for f in fams}
    except ValueError as e:
        ap.error(str(e))
    a.out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict[str, Any] = {}
    print(f"generalize: {len(fams)} folds ({', '.join(fams)}), {a.n} maps each, {a.workers} workers -> {a.out_dir}",
          file=sys.stderr)
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        futs = {pool.submit(run_fold, f, folds[f], str(a.out_dir)): f for f in fams}
        for k, fut in enumerate(as_completed(futs), 1):
            r = fut.result()
            results[r["family"]] = r
            msg = r.get("error") or ("reused" if r["reused"] else f"{r['seconds_now']:.0f} s"
                                     + ("" if r["retrained"] else " (evaluation only: the trained fold reused)"))
            print(f"generalize: [{k}/{len(fams)}] holdout {r['family']}: {msg}", file=sys.stderr)
    failed = [r for r in results.values() if "error" in r]
    for r in failed:
        print(f"generalize: error: fold {r['family']}: {r['error']} (log {r['log']})", file=sys.stderr)
    if failed:
        return 1
    tables = {f: fold_table(results[f]["eval"], f) for f in fams}
    wall = time.perf_counter() - t0
    doc = {"format": GEN_FORMAT, "version": GEN_VERSION, "families": fams, "n": a.n, "seed": a.seed, "preset": a.preset,
           "map_mix": a.map_mix, "policies": a.policies.split(","), "goal_input": a.goal_input,
           "train_args": list(a.train_arg), "trained_goal_input": a.trained_goal_input, "wall_seconds": wall,
           "folds": {f: {"train": folds[f]["train"], "seconds": results[f]["seconds"], "reused": results[f]["reused"],
                         "model_sha256": results[f]["model_sha256"], "header_sha256": results[f]["header_sha256"],
                         "table": tables[f]} for f in fams}}
    sfx = "" if a.goal_input == a.trained_goal_input else f"-{a.goal_input}"
    atomic_write_text(a.out_dir / f"generalize{sfx}.json", json.dumps(doc, indent=1) + "\n")
    md = format_table(tables)
    if a.goal_input != "goal":
        md = f"Goal input: {a.goal_input} (phi points at a global route's look-ahead point on the known map).\n\n" + md
    atomic_write_text(a.out_dir / f"generalize{sfx}.md", md + "\n")
    plot_success(tables, a.out_dir / f"success{sfx}.png", a.goal_input)
    for f in fams:
        src = Path(results[f]["eval_dir"]) / "paths.png"
        if src.exists():
            shutil.copyfile(src, a.out_dir / f"paths{sfx}-{f}.png")
    print(md)
    print(f"generalize: wrote {a.out_dir}/generalize{sfx}.json, generalize{sfx}.md, success{sfx}.png, "
          f"paths{sfx}-<family>.png in {wall:.0f} s (folds: {sum(r['retrained'] for r in results.values())} trained, "
          f"{sum(not r['reused'] for r in results.values())} evaluated, {sum(r['reused'] for r in results.values())} reused)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
