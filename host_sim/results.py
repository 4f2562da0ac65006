"""RESULTS.md from the JSON reports under build/: the measured figures in one generated file.

    python -m host_sim.results                          # build/*.json -> build/RESULTS.md   (make results)
    python -m host_sim.results --build B --out docs/RESULTS.md

Reads whichever of these exist (a missing one is listed under "Not measured" with the command that
writes it; none at all is an error):
    build/model*/metrics.json      training (make train, make train PRESET=paper)
    build/parity.json              parity tiers (make test-parity)
    build/eval/eval.json           closed-loop evaluation (make eval)
    build/bench.json               decision latency per path (make bench)
    build/bench_sim.json           simulator throughput (make bench-sim)
    build/target/target.json       Cortex-M under qemu (make target), + footprint.json
The file is stamped with the machine (CPU model, SIMD flags from /proc/cpuinfo), the git commit (and
whether the tree had changes) and the sha256 of the model files (policy.pt, policy.onnx, every
build/firmware/*/policy_weights.h). Every figure names the command that produced it. Same inputs,
same bytes: there is no timestamp. Exit status: 0 written; 2 no report found, or a report that is not
JSON (the message names the file).
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

from world.escape import DEFAULT_ESCAPE
from world.fileio import atomic_write_text, sha256_file

SIMD_FLAGS = ("avx2", "avx512f", "avx512bw", "avx512vl", "avx512_vnni")
REPO = Path(__file__).resolve().parent.parent


class ResultsError(RuntimeError):
    """A report that cannot be read (the message names the file), or no report at all."""


# ----------------------------------------------------------------------------- stamp

def machine(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict[str, Any]:
    """{"cpu": model name, "logical_cpus": n, "simd": {flag: bool}} from a /proc/cpuinfo text
    (first "model name" line, first "flags" line); unknown fields when the file is unreadable."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return {"cpu": f"unknown ({cpuinfo} unreadable)", "logical_cpus": None, "simd": {}}
    model, flags, n = None, None, 0
    for line in text.splitlines():
        key, _, val = line.partition(":")
        key = key.strip()
        if key == "processor":
            n += 1
        elif key == "model name" and model is None:
            model = val.strip()
        elif key == "flags" and flags is None:
            flags = set(val.split())
    return {"cpu": model or "unknown (no model name line)", "logical_cpus": n or None,
            "simd": {f: f in flags for f in SIMD_FLAGS} if flags is not None else {}}


def git_state(repo: Path, ignore: tuple[str, ...] = ("RESULTS.md",)) -> dict[str, Any]:
    """{"commit": sha or None, "dirty": bool or None} of the checkout at repo (git rev-parse, git status);
    the results file itself (ignore) does not make the tree dirty."""
    def git(*args: str) -> str | None:
        try:
            r = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return r.stdout if r.returncode == 0 else None

    head = git("rev-parse", "HEAD")
    if head is None:
        return {"commit": None, "dirty": None}
    status = git("status", "--porcelain")
    changed = None if status is None else [ln[3:] for ln in status.splitlines() if ln[3:].strip() not in ignore]
    return {"commit": head.strip(), "dirty": None if changed is None else bool(changed)}


def model_files(build: Path) -> list[Path]:
    """The model files whose hashes stamp the results: policy.pt / policy.onnx of every build/model*/,
    policy_weights.h of every build/firmware/<dtype>/ (and build/firmware/ itself)."""
    out: list[Path] = []
    for d in sorted(build.glob("model*")):
        out += [d / n for n in ("policy.pt", "policy.onnx") if (d / n).is_file()]
    fw = build / "firmware"
    out += sorted(p for p in [fw / "policy_weights.h", *fw.glob("*/policy_weights.h")] if p.is_file())
    return out


# ----------------------------------------------------------------------------- formatting

def _num(v: Any, nd: int = 1) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _pct(v: Any, nd: int = 1) -> str:
    return "-" if v is None else f"{100 * float(v):.{nd}f}%"


_NUMERIC = re.compile(r"^(-|[-+]?\d[\d.,]*(e[-+]?\d+)?%?)$")


def table(head: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table: a column of numbers (or "-") right-aligned, the others left-aligned."""
    num = [bool(rows) and all(_NUMERIC.match(str(r[i])) for r in rows) for i in range(len(head))]
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---:" if n else ":---" for n in num) + "|"]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return out


def _rel(p: Path, build: Path) -> str:
    try:
        return str(Path(build.name) / p.relative_to(build))
    except ValueError:
        return str(p)


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ResultsError(f"{path}: not JSON ({e.msg} at line {e.lineno} column {e.colno})") from e
    except OSError as e:
        raise ResultsError(f"{path}: cannot read ({e.strerror})") from e


# ----------------------------------------------------------------------------- sections

def section_training(build: Path) -> tuple[list[str], list[str]]:
    """(lines, missing) from build/model*/metrics.json."""
    files = sorted(build.glob("model*/metrics.json"))
    if not files:
        return [], [f"{build.name}/model/metrics.json: training (`make train`)"]
    rows = []
    for f in files:
        m = read_json(f)
        d = f.parent.name
        cmd = "make train PRESET=paper" if d == "model-paper" else (
            "make train" if d == "model" else f"python -m training.train --out-dir {build.name}/{d}")
        mc = m.get("model_config") or {}
        rows.append([f"`{_rel(f.parent, build)}`", str(m.get("preset", "-")), _num(mc.get("n_prev", 0)),
                     _num(m.get("seed")), _pct(m.get("train_accuracy")), _pct(m.get("val_accuracy")),
                     _pct(m.get("test_accuracy")), _num(m.get("epochs")), _num(m.get("seconds")), f"`{cmd}`"])
    return (["## Training", "",
             *table(["model", "preset", "n_prev", "seed", "train acc", "val acc", "test acc", "epochs", "seconds",
                     "command"], rows), ""], [])


_PARITY_KEYS = (("mismatches", "mismatches", _num), ("agreement", "agree", _pct),
                ("identical_share", "identical", _pct), ("success_diff_pts", "|d success| pts", _num),
                ("prob_max_abs", "max |dp|", lambda v: f"{v:.2e}"), ("logit_max_abs", "max |dz|", lambda v: f"{v:.2e}"),
                ("argmax_agreement", "argmax agree", _pct))


def _tier_figures(t: dict) -> str:
    """The headline figures of one parity tier: its known keys, and those of its named sets."""
    if "skipped" in t:
        return "skipped: " + str(t["skipped"])
    parts = [f"{label} {fmt(t[k])}" for k, label, fmt in _PARITY_KEYS if isinstance(t.get(k), (int, float))]
    for name, s in (t.get("sets") or {}).items():
        if isinstance(s, dict):
            parts += [f"{name}: {label} {fmt(s[k])}" for k, label, fmt in _PARITY_KEYS
                      if isinstance(s.get(k), (int, float))]
    for r in t.get("rows") or []:
        if isinstance(r, dict) and "check" in r and "mismatches" in r:
            parts.append(f"{r['check']}: {r['mismatches']} mismatches of {r.get('n', '?')}")
    return "; ".join(parts) or "-"


def section_parity(build: Path) -> tuple[list[str], list[str]]:
    f = build / "parity.json"
    if not f.is_file():
        return [], [f"{build.name}/parity.json: parity tiers (`make test-parity`)"]
    r = read_json(f)
    cmd = (f"python -m host_sim.parity --model {r.get('model', '?')} --n {r.get('n', '?')} "
           f"--episodes {r.get('episodes', '?')} --seed {r.get('seed', '?')}")
    rows = []
    for dtype, d in (r.get("dtypes") or {}).items():
        for tier, t in (d.get("tiers") or {}).items():
            if isinstance(t, dict):
                ok = "-" if "skipped" in t else ("NOT OK" if not t.get("ok", True) else
                                                 "OK, BELOW TARGET" if t.get("target_met") is False else "OK")
                rows.append([dtype, str(tier), ok, _tier_figures(t)])
    overall = "OK" if r.get("ok") else "NOT OK"
    return (["## Parity", "", f"`{cmd}` (`make test-parity`): {overall}"
             + (f" in {r['seconds']:.1f} s" if isinstance(r.get("seconds"), (int, float)) else "") + ".", "",
             *table(["dtype", "tier", "status", "figures"], rows), ""], [])


def eval_command(e: dict) -> str:
    """The `python -m host_sim.evaluate` command line that wrote an eval.json."""
    parts = ["python -m host_sim.evaluate", f"--n {e.get('n_suite', '?')}", f"--seed {e.get('seed', '?')}"]
    if e.get("families"):
        parts.append(f"--families {','.join(e['families'])} --family-n {e.get('family_n', '?')}")
    parts += [f"--maps '{m}'" for m in e.get("map_files") or []]
    asked = e.get("policies_requested") or (e.get("policies", []) + list(e.get("skipped") or {}))
    parts.append("--policies " + ",".join(asked))
    if e.get("sample_seed"):
        parts.append(f"--sample-seed {e['sample_seed']}")
    esc = e.get("escape") or DEFAULT_ESCAPE.params()
    if any("~escape" in p for p in asked) and esc != DEFAULT_ESCAPE.params():
        parts.append(f"--escape-after {esc['after']} --escape-span {esc['span']}")
    if e.get("goal_input", "goal") != "goal":
        parts.append(f"--goal-input {e['goal_input']}")
    return " ".join(parts)


def section_eval(build: Path) -> tuple[list[str], list[str]]:
    f = build / "eval" / "eval.json"
    if not f.is_file():
        return [], [f"{build.name}/eval/eval.json: closed-loop evaluation (`make eval`)"]
    e = read_json(f)
    summary = e.get("summary") or {}
    rows = []
    for name, s in summary.items():
        a = s.get("all") or {}
        rows.append([name, _num(a.get("episodes")), _pct(a.get("success")), _pct(a.get("collision")),
                     _pct(a.get("timeout")), _pct(a.get("spinning")), _num(a.get("spl"), 3),
                     _num(a.get("path_length")), _num(a.get("decisions")), _num(a.get("us_per_decision"))])
    tiers = [t for t in e.get("tiers") or [] if t != "all"] or sorted(
        {t for s in summary.values() for t in s if t != "all" and not t.startswith("traps:")})
    by_tier = [[name] + [_pct((s.get(t) or {}).get("success")) for t in tiers] for name, s in summary.items()]
    gi = e.get("goal_input", "goal")
    how = ("phi toward the map's goal" if gi == "goal" else
           "goal input route: every policy's phi toward the route subgoal on the known map")
    lines = ["## Closed-loop evaluation", "", f"`{eval_command(e)}` (`make eval`; {how}); metrics "
             "defined in world/README.md (Metrics).", "",
             *table(["policy", "episodes", "success", "collision", "timeout", "spinning", "SPL", "path px",
                     "decisions", "us/decision"], rows), ""]
    if tiers:
        lines += ["Success per tier:", "", *table(["policy"] + tiers, by_tier), ""]
    coll = e.get("collision") or {}
    if coll:
        c0 = next(iter(coll.values()))
        lines += [f"Collision rate per policy, {100 * float(c0.get('level', 0.95)):.0f} % Clopper-Pearson interval and "
                  "one-sided upper bound (`world.metrics.rate_bound`):", "",
                  *table(["policy", "collisions", "episodes", "rate", "interval", "upper bound"],
                         [[name, _num(c.get("events")), _num(c.get("trials")), _pct(c.get("rate")),
                           f"[{_pct((c.get('ci') or [None, None])[0], 3)}, {_pct((c.get('ci') or [None, None])[1], 3)}]",
                           _pct(c.get("upper"), 3)] for name, c in coll.items()]), ""]
    for spec, why in (e.get("skipped") or {}).items():
        lines.append(f"- skipped `{spec}`: {why}")
    if e.get("skipped"):
        lines.append("")
    return lines, []


def _generalize_lines(g: dict, title: str, goal_input: str) -> list[str]:
    rows = []
    for fam, fold in (g.get("folds") or {}).items():
        for p, r in (fold.get("table") or {}).items():
            v = r.get("vs_dwa")
            ci = r.get("success_ci") or [None, None]
            cc = r.get("collision_ci") or [None, None]
            rows.append([fam, p, _num(r.get("episodes")), f"{_pct(r.get('success'))} [{_pct(ci[0])}, {_pct(ci[1])}]",
                         f"{_pct(r.get('collision'))} [{_pct(cc[0])}, {_pct(cc[1])}]", _pct(r.get("timeout")),
                         _pct(r.get("spinning")), _num(r.get("spl"), 3),
                         f"{100 * v['diff']:+.1f} [{100 * v['low']:+.1f}, {100 * v['high']:+.1f}]" if v else "-"])
    targs = train_args(g)
    trained_gi = g.get("trained_goal_input") or trained_goal_input(targs)
    reeval = trained_gi != goal_input  # the same folds, phi pointing elsewhere
    gi = f" --goal-input {goal_input}" if reeval else ""
    gi += "".join(f" --train-arg={t}" for t in targs)
    mk = f" GEN_GOAL_INPUT={goal_input}" if reeval else ""
    mk += f" GEN_ARGS='{' '.join(f'--train-arg={t}' for t in targs)}'" if targs else ""
    trained = f" trained with `{' '.join(targs)}`;" if targs else ""
    folds = g.get("folds") or {}
    wall = f"{_num(g.get('wall_seconds'), 0)} s wall"
    reused = [f for f, v in folds.items() if v.get("reused")]
    if reused:  # this run's wall time leaves out the folds it took from earlier runs: their own training time
        took = {f: v["seconds"] for f, v in folds.items() if v.get("seconds") is not None}
        wall += (f" ({len(reused)} of {len(folds)} folds reused from earlier runs"
                 + (f"; training and export per fold: {', '.join(f'{f} {t:.0f} s' for f, t in took.items())}, "
                    f"{sum(took.values()):.0f} s in all" if took else "") + ")")
    what = ("" if goal_input == "goal" else
            " phi points at a global route's look-ahead point on the known map (`host_sim.evaluate --goal-input route`), "
            "for every policy alike;" + (" the same trained folds;" if reeval else ""))
    return [title, "",
            f"`python -m host_sim.generalize --families {','.join(g.get('families') or [])} --n {g.get('n')} "
            f"--seed {g.get('seed')} --preset {g.get('preset')}{gi}` (`make eval-generalize{mk}`): each family evaluated by "
            f"the model trained without it;{trained}{what} {wall}. Intervals: 95 % "
            "Clopper-Pearson; the difference to DWA on the same maps, 95 % paired bootstrap.", "",
            *table(["held-out family", "policy", "maps", "success [CI]", "collision [CI]", "timeout", "spinning", "SPL",
                    "success - DWA, pts [CI]"], rows), ""]


def trained_goal_input(targs: list[str]) -> str:
    """The folds' training goal input of a report without trained_goal_input: its --goal-input training option,
    else goal (the presets' goal input when such reports were written)."""
    return targs[targs.index("--goal-input") + 1] if "--goal-input" in targs[:-1] else "goal"


def train_args(g: dict) -> list[str]:
    """The extra training.train options of a generalize report (its train_args, else what its first fold's
    training command has after generalize's own options, which end with --no-progress)."""
    if g.get("train_args") is not None:
        return list(g["train_args"])
    for fold in (g.get("folds") or {}).values():
        t = list(fold.get("train") or [])
        if "--no-progress" in t:
            return t[t.index("--no-progress") + 1:]
    return []


def section_generalize(build: Path) -> tuple[list[str], list[str]]:
    """build/generalize/generalize.json (+ generalize-<goal input>.json: the same folds, another goal input), then every
    other leave-one-family-out report build/generalize-*/generalize*.json (other training options), by name."""
    f = build / "generalize" / "generalize.json"
    others = sorted(build.glob("generalize-*/generalize*.json"))
    if not f.is_file():
        missing = [f"{build.name}/generalize/generalize.json: leave-one-family-out (`make eval-generalize`)"]
        if not others:
            return [], missing
        lines = ["## Leave-one-family-out", ""]
    else:
        missing = []
        g = read_json(f)
        lines = _generalize_lines(g, "## Leave-one-family-out", g.get("goal_input", "goal"))
        for r in sorted((build / "generalize").glob("generalize-*.json")):  # optional: the same folds, another goal input
            gr = read_json(r)
            gi = gr.get("goal_input", r.stem.removeprefix("generalize-"))
            lines += _generalize_lines(gr, f"### Leave-one-family-out, goal input {gi}: the same folds", gi)
    for o in others:
        g = read_json(o)
        gi = g.get("goal_input", "goal")
        targs = train_args(g)
        title = (f"### Leave-one-family-out ({o.parent.name}): trained with `{' '.join(targs) or 'the preset'}`, "
                 f"goal input {gi}")
        lines += _generalize_lines(g, title, gi)
    return lines, missing


def section_bench(build: Path) -> tuple[list[str], list[str]]:
    lines, missing = [], []
    f = build / "bench.json"
    if f.is_file():
        b = read_json(f)
        cmd = f"python -m host_sim.bench --n {b.get('n', '?')} --seed {b.get('seed', '?')}"
        rows = [[name, _num(p.get("ns_median")), _num(p.get("ns_p99")), _num(p.get("speedup_vs_torch_single"), 2)]
                for name, p in (b.get("paths") or {}).items() if isinstance(p, dict)]
        ok = "all checks OK" if b.get("ok") else "a check FAILED"
        lines += ["## Decision latency", "", f"`{cmd}` (`make bench`): {ok}; ns per decision, median over chunks.",
                  "", *table(["path", "ns median", "ns p99", "x torch single"], rows), ""]
    else:
        missing.append(f"{build.name}/bench.json: decision latency (`make bench`)")
    f = build / "bench_sim.json"
    if f.is_file():
        s = read_json(f)
        cmd = (f"python -m host_sim.bench_sim --seed {s.get('seed', '?')} --n {s.get('n', '?')} "
               f"--workers {s.get('workers', '?')} --robots {s.get('robots', '?')}")
        lines += ["## Simulator throughput", "", f"`{cmd}` (`make bench-sim`):", "",
                  *table(["figure", "per second"],
                         [["labeled samples (wall)", _num(s.get("samples_per_s"), 0)],
                          ["labeled samples per CPU-s", _num(s.get("samples_per_cpu_s"), 0)],
                          ["sensed robot-steps", _num(s.get("robot_steps_per_s"), 0)]]), ""]
    else:
        missing.append(f"{build.name}/bench_sim.json: simulator throughput (`make bench-sim`)")
    return lines, missing


def section_target(build: Path) -> tuple[list[str], list[str]]:
    f = build / "target" / "target.json"
    if not f.is_file():
        return [], [f"{build.name}/target/target.json: Cortex-M under qemu (`make target`)"]
    t = read_json(f)
    fp_file = f.with_name("footprint.json")
    fp = read_json(fp_file) if fp_file.is_file() else {}
    cmd = f"python -m host_sim.target --seed {(t.get('vectors') or {}).get('seed', '?')}"
    esc_p = (t.get("steps") or {}).get("escape") or {}
    rows = []
    for r in (t.get("variants") or []) + (t.get("step_variants") or []):
        ins = r.get("instructions") or {}
        per = ins.get("decide_mean", ins.get("step_mean"))
        c = r.get("compare") or {}
        p = fp.get(r.get("variant"), {})
        sh, esc = p.get("shielded") or {}, p.get("escape") or {}
        rows.append([str(r.get("variant")), str(r.get("kind", "-")), _num(c.get("n")),
                     "FAILED: " + str(r["error"]) if "error" in r else _num(c.get("mismatches")),
                     _num(per, 0), _num(ins.get("step_shielded_mean"), 0), _num(ins.get("step_escape_mean"), 0),
                     _num(p.get("flash")), _num(p.get("ram")),
                     _num(p.get("stack")), _num(sh.get("flash")), _num(sh.get("stack")), _num(esc.get("flash")),
                     _num(esc.get("stack"))])
    return (["## Cortex-M (qemu)", "", f"`{cmd}` (`make target`): {'OK' if t.get('ok') else 'NOT OK'}; "
             "instructions are guest instructions under emulation (qemu -icount), not cycles; flash / RAM / "
             "stack in bytes (host_sim/footprint.py). Step images: flash and stack of the images that link "
             "policy_step_raw (flash, stack), policy_step_shielded_raw (shielded) and policy_step_escape_raw "
             "(escape: the shielded step + the sampling head; run in the step images with short windows, "
             f"after {esc_p.get('after', '?')} / span {esc_p.get('span', '?')}, so that they draw).", "",
             *table(["variant", "kind", "vectors", "mismatches", "insns / call", "insns / shielded step",
                     "insns / escape step", "flash", "RAM", "stack", "shielded flash", "shielded stack",
                     "escape flash", "escape stack"], rows), ""], [])


SECTIONS: tuple[Callable[[Path], tuple[list[str], list[str]]], ...] = (
    section_training, section_parity, section_eval, section_generalize, section_bench, section_target)


def render(build: Path, repo: Path = REPO, cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The RESULTS.md text; ResultsError when build/ holds no report at all."""
    body, missing = [], []
    for sec in SECTIONS:
        lines, miss = sec(build)
        body += lines
        missing += miss
    if not body:
        raise ResultsError(f"{build}: no report found (looked for model*/metrics.json, parity.json, "
                           "eval/eval.json, bench.json, bench_sim.json, target/target.json); run `make train` "
                           "and `make eval` first")
    m, g = machine(cpuinfo), git_state(repo)
    simd = ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in m["simd"].items()) or "unknown"
    commit = "unknown (not a git checkout)" if g["commit"] is None else (
        f"`{g['commit']}`" + (" with uncommitted changes" if g["dirty"] else " (clean tree)"))
    head = ["# Results", "",
            f"GENERATED by `python -m host_sim.results` (`make results`) from the reports under {build.name}/. "
            "DO NOT EDIT: re-run the commands named below, then this one.", "",
            f"- machine: {m['cpu']}, {_num(m['logical_cpus'])} logical CPUs; SIMD: {simd}",
            f"- commit: {commit}"]
    files = model_files(build)
    if files:
        head.append("- model files (sha256):")
        head += [f"  - `{_rel(p, build)}` `{sha256_file(p)}`" for p in files]
    else:
        head.append("- model files: none found")
    tail = ["## Not measured", ""] + [f"- {x}" for x in missing] + [""] if missing else []
    return "\n".join(head + [""] + body + tail).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host_sim.results",
                                 description="Write RESULTS.md from the JSON reports under the build folder, stamped "
                                             "with the machine, the commit and the model hashes.",
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--build", type=Path, default=Path("build"), help="the build folder the reports are in")
    ap.add_argument("--out", type=Path, default=None, help="output file (default <build>/RESULTS.md)")
    ap.add_argument("--cpuinfo", type=Path, default=Path("/proc/cpuinfo"), help="CPU description to stamp")
    ap.add_argument("--repo", type=Path, default=REPO, help="git checkout whose commit is stamped")
    a = ap.parse_args(argv)
    out = a.out if a.out is not None else a.build / "RESULTS.md"
    try:
        text = render(a.build, a.repo, a.cpuinfo)
    except ResultsError as e:
        print(f"results: error: {e}", file=sys.stderr)
        return 2
    atomic_write_text(out, text)
    print(f"results: wrote {out}")
    for line in text.split("## Not measured", 1)[1].strip().splitlines() if "## Not measured" in text else []:
        print(f"results: not measured: {line.removeprefix('- ')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
