"""Decision latency of every inference path on the same inputs (`make bench`) -> build/bench.json.

    python -m host_sim.bench [--n 10000] [--seed 0] [--model build/model/policy.onnx] [--build build]

Inputs: N observations drawn with a fixed seed in the input domain, of the model's full width
18 + 3 n_prev (n_prev read from the int8 build's policy_weights.h; the ONNX input, the checkpoint and
every build must agree, else exit 2 naming the widths): ranges in [0, d_max] px with 30% at d_max,
phi in (-18000, 18000] centidegrees, then for a short-memory model n_prev one-hot blocks (ahead, left,
right) of seeded previous actions a_{t-1-j} drawn uniformly from {none, ahead, left, right} (none =
an all-zero block). The sensor columns are drawn first, so they do not depend on n_prev. Raw int16
for the integer entries, float32 px / degrees / 0-1 (the same values) for the float paths. Paths,
each timed single-threaded:

    torch_single   torch eager, one sample per call (the paper's setting), torch.set_num_threads(1)
    torch_batch    torch eager, one call per batch chunk (--batch-chunk rows)
    ort_single     onnxruntime, intra/inter_op_num_threads=1, one sample per run
    ort_batch      onnxruntime, one run per batch chunk
    emulator       export/emulator.py forward (numpy, batched), int8 build
    c_ctypes_single  host_sim.binding Policy.decide_raw on one row per call (int8 libpolicy.so)
    c_ctypes_batch   Policy.decide_raw per batch chunk (policy_decide_raw_batch)
    c_ctypes_batch_fast  the same with build/bench/fast_int8/libpolicy.so (-DPOLICY_FAST_DOT -march=native)
    c_ctypes_batch_f32   the float32 build, Policy.decide_f32 per batch chunk (float inputs, as onnxruntime)
    c_native_<dtype>  build/bench/policy_bench_<dtype> --json --obs <the same rows> (single calls, C loop)
    c_native_<dtype>_batch  the same run's policy_decide_raw_batch figure (one call per --batch-chunk rows)
    c_native_<dtype>_fast[_batch]  the same built with the host-only fast kernels (make policy_bench builds both)

SIMD path: the C libraries choose theirs once per process (firmware_c/policy_kernels.h): POLICY_SIMD in the
environment (scalar | avx2 | avx512bw | avx512vnni | auto), or --simd, else the best the CPU has; a path
the CPU lacks runs the best one below it. The table's `simd` column says what each entry ran (C: the
library's policy_simd_path, the natives' own report; torch: its ATen CPU capability; onnxruntime: its
own MLAS dispatch, not ours), and the header names the CPU model. So one machine measures every path:
    POLICY_SIMD=avx2 make bench      # the AVX2 kernels, even on an AVX-512 CPU

Timing: single-call paths are timed per chunk of --chunk rows; batched paths (torch_batch, ort_batch,
emulator, c_ctypes_batch[_fast]) one call per chunk of --batch-chunk rows (default 256; the same
row chunks for every batched path), each call one sample; all --repeats times after a warm-up. Each
figure is the median (and p99) ns per decision over those samples. Chunked batches keep every
sample short (~0.1-0.3 ms): a whole 10,000-row call (~10 ms) is often preempted on a loaded
machine and then reads ~2x slow, and a median over many short samples is robust to that. Every ratio is against torch_single / torch_batch / ort_single / ort_batch of the same run (the machine is
shared). The acceptance lines (printed and in the JSON, never a reason to fail) come from --rounds (default 7)
interleaved rounds after the table: each round times ort_batch, the ctypes batches and the natives
(policy_bench --passes --round-passes) one after the other on the same rows (every other round in reverse order), each goal's figure is computed
per round (native int8 batched / onnxruntime batched, one row per call in ns, float32 C batched /
onnxruntime batched) and reported as the median over the rounds with their range (min - max), so that a
slow minute of a shared VM moves one round, not the ratio; --rounds 0: the table's figures instead.

Agreement (the only reasons for exit 1, never speed):
    C int8 (ctypes single, ctypes batch, native checksum, _fast too) == emulator int8, bit for bit; same
    for int16; native float32_fast checksum == native float32 (reference kernels);
    torch and C float32 vs onnxruntime argmax: equal except rows whose top-2 ort logits are within
    FLOAT_TIE_TOL (near ties, printed); quantized builds vs onnxruntime: agreement printed, not checked.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from export import emulator
from export.contract import D_MAX_PX, MAX_PREV, MEM_NONE, N_ACTIONS, N_RANGES, N_SENSORS, PHI_RAW_MAX, PHI_UNIT
from host_sim.binding import SIMD_PATHS, BindingError, Policy, simd_path

FLOAT_TIE_TOL = 1e-4  # |top1 - top2| ort logit margin under which float paths may pick the other action
DTYPES = ("int8", "int16", "float32")


def make_inputs(n: int, seed: int, d_max: int = D_MAX_PX, n_prev: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """raw int16 (n, 18 + 3 n_prev) px / centidegrees / one-hot 0-1 and the same as float32 px / degrees / 0-1.

    The 18 sensor columns come first from the seeded generator (the same for every n_prev), then the
    previous actions prev (n, n_prev) uniform in {-1 none, 0, 1, 2}, one-hot encoded as the C does
    (export.emulator.memory_onehot; none -> an all-zero block)."""
    if not 0 <= n_prev <= MAX_PREV:
        raise ValueError(f"n_prev {n_prev}: must be 0..{MAX_PREV}")
    rng = np.random.default_rng(seed)
    r = rng.integers(0, d_max + 1, size=(n, N_RANGES))
    r[rng.random((n, N_RANGES)) < 0.3] = d_max
    phi = rng.integers(-PHI_RAW_MAX + 1, PHI_RAW_MAX + 1, size=(n, 1))  # (-18000, 18000]
    cols = [r, phi]
    if n_prev:
        prev = rng.integers(-1, N_ACTIONS, size=(n, n_prev))
        cols.append(emulator.memory_onehot(np.where(prev < 0, MEM_NONE, prev), n_prev)[0])
    raw = np.concatenate(cols, axis=1).astype(np.int16)
    obs = raw.astype(np.float32)
    obs[:, N_RANGES] = (raw[:, N_RANGES].astype(np.float64) / PHI_UNIT).astype(np.float32)
    return raw, obs


def cpu_info() -> dict:
    """The CPU model and its SIMD flags that matter here (/proc/cpuinfo; platform.processor() elsewhere)."""
    model, flags = platform.processor() or "unknown", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and model in ("unknown", platform.processor()):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    keep = ("avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_vnni", "avx_vnni", "avx512_bf16")
    return {"model": model, "simd_flags": [f for f in keep if f in flags]}


def force_simd(pol: Policy, request: str | None) -> str:
    """Put pol's library on the requested SIMD path, or on the best one below it that the CPU and the build
    have (what the library does with POLICY_SIMD at first use); None: leave it. -> the path in effect."""
    if request is not None and hasattr(pol.lib, "policy_simd_available"):
        want = request if request == "auto" else next(
            q for q in SIMD_PATHS[SIMD_PATHS.index(request)::-1]
            if pol.lib.policy_simd_available(SIMD_PATHS.index(q)))
        simd_path(pol, want)
    return simd_path(pol)


def checksum(actions: np.ndarray) -> int:
    """sum over rows of (index+1)*action: the policy_bench checksum."""
    a = np.asarray(actions, dtype=np.uint64)
    return int(((np.arange(1, a.size + 1, dtype=np.uint64)) * a).sum())


def _stats(ns_per_decision: list[float]) -> dict:
    v = np.asarray(ns_per_decision, dtype=np.float64)
    return {"ns_median": float(np.median(v)), "ns_p99": float(np.quantile(v, 0.99, method="higher")),
            "ns_best": float(v.min()), "samples": int(v.size)}


def round_values(rounds_ns: dict[str, list[float]], key: str, unit: str) -> list[float]:
    """One goal's figure per interleaved round: ort_batch / path ("x faster"), path / ort_batch ("x slower")
    or the path's ns ("ns"), round by round (each ratio of two figures measured side by side)."""
    ort, ns = rounds_ns["ort_batch"], rounds_ns[key]
    if len(ort) != len(ns):
        raise ValueError(f"rounds of {key} ({len(ns)}) and ort_batch ({len(ort)}) differ")
    if unit == "x faster":
        return [o / v for o, v in zip(ort, ns)]
    if unit == "x slower":
        return [v / o for o, v in zip(ort, ns)]
    return list(ns)


def round_summary(values: list[float]) -> dict:
    """The median of per-round figures and their range."""
    v = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(v)), "lo": float(v.min()), "hi": float(v.max()), "rounds": int(v.size)}


def time_single(fn, rows: list, chunk: int, repeats: int) -> tuple[dict, np.ndarray]:
    """fn(row) -> action, over all rows (warm-up on the first chunk), then `repeats` timed passes in chunks."""
    n = len(rows)
    for r in rows[: min(chunk, n)]:
        fn(r)
    acts = np.fromiter((fn(r) for r in rows), dtype=np.int64, count=n)
    samples = []
    for _ in range(repeats):
        for c0 in range(0, n, chunk):
            part = rows[c0:c0 + chunk]
            t0 = time.perf_counter_ns()
            for r in part:
                fn(r)
            samples.append((time.perf_counter_ns() - t0) / len(part))
    return _stats(samples), acts


def time_batch(fn, x, n: int, repeats: int, chunk: int = 256) -> tuple[dict, np.ndarray]:
    """fn(rows) -> actions: one warm-up call on all n rows (its actions are returned), then `repeats`
    passes of one timed call per chunk of `chunk` rows (contiguous copies made before timing)."""
    acts = np.asarray(fn(x), dtype=np.int64)
    parts = [x[c0:c0 + chunk].contiguous() if hasattr(x, "contiguous") else np.ascontiguousarray(x[c0:c0 + chunk])
             for c0 in range(0, n, chunk)]  # torch tensors stay tensors
    samples = []
    for _ in range(repeats):
        for part in parts:
            t0 = time.perf_counter_ns()
            fn(part)
            samples.append((time.perf_counter_ns() - t0) / len(part))
    return _stats(samples), acts


def float_agreement(ref_logits: np.ndarray, acts: np.ndarray) -> dict:
    """Agreement of acts with argmax(ref_logits); disagreements outside near ties are 'unexplained'."""
    ref = np.argmax(ref_logits, axis=1)
    top2 = np.sort(ref_logits, axis=1)[:, -2:]
    near_tie = (top2[:, 1] - top2[:, 0]) < FLOAT_TIE_TOL
    diff = acts != ref
    return {"agree": float(np.mean(~diff)), "n_diff": int(diff.sum()),
            "n_unexplained": int((diff & ~near_tie).sum()),
            "first_unexplained": int(np.argmax(diff & ~near_tie)) if (diff & ~near_tie).any() else None}


def run_native(exe: Path, obs_file: Path, expect: int | None, passes: int, batch: int = 256) -> dict:
    cmd = [str(exe), "--json", "--obs", str(obs_file), "--passes", str(passes), "--batch", str(batch)]
    if expect is not None:
        cmd += ["--expect-checksum", str(expect)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode not in (0, 1) or not r.stdout.strip():
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()} (run `make policy_bench`)")
    j = json.loads(r.stdout)
    j["returncode"], j["cmd"] = r.returncode, " ".join(cmd)
    return j


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host_sim.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=10000, help="observations (default 10000)")
    ap.add_argument("--seed", type=int, default=0, help="input seed (default 0)")
    ap.add_argument("--model", default="build/model/policy.onnx", help="ONNX model; torch loads the .pt beside it")
    ap.add_argument("--build", default="build", help="build folder: firmware/<dtype>/, bench/policy_bench_<dtype>")
    ap.add_argument("--repeats", type=int, default=5, help="timed passes per path (default 5)")
    ap.add_argument("--chunk", type=int, default=250, help="rows per timed chunk of the single-call paths")
    ap.add_argument("--batch-chunk", type=int, default=256,
                    help="rows per timed call of the batched paths (default 256; the same chunks for all)")
    ap.add_argument("--native-passes", type=int, default=20, help="--passes of policy_bench (default 20)")
    ap.add_argument("--rounds", type=int, default=7,
                    help="interleaved rounds of ort_batch, the C batches and the natives for the goal ratios "
                    "(default 7; 0: the table's figures)")
    ap.add_argument("--round-passes", type=int, default=5, help="--passes of policy_bench per round (default 5)")
    ap.add_argument("--out", default=None, help="JSON output (default <build>/bench.json)")
    ap.add_argument("--simd", default=os.environ.get("POLICY_SIMD") or None,
                    help="host SIMD path of every C entry: " + " | ".join(SIMD_PATHS)
                    + " | auto (default: the environment's POLICY_SIMD, else auto = the best the CPU has; "
                    "a path the CPU lacks runs the best one below it, and the table says which ran)")
    a = ap.parse_args(argv)
    if a.simd is not None and a.simd not in (*SIMD_PATHS, "auto"):
        raise SystemExit(f"--simd / POLICY_SIMD {a.simd!r}: must be one of {', '.join(SIMD_PATHS)} or auto")
    if a.simd is not None:
        os.environ["POLICY_SIMD"] = a.simd  # the natives read it at their first call
    if a.n < 1 or a.repeats < 1 or a.chunk < 1 or a.batch_chunk < 1 or a.round_passes < 1:
        raise SystemExit(f"--n {a.n}, --repeats {a.repeats}, --chunk {a.chunk}, --batch-chunk {a.batch_chunk}, "
                         f"--round-passes {a.round_passes}: all must be >= 1")
    if a.rounds < 0:
        raise SystemExit(f"--rounds {a.rounds}: must be >= 0")
    build = Path(a.build)
    out_path = Path(a.out) if a.out else build / "bench.json"
    onnx_path = Path(a.model)
    pt_path = onnx_path.with_suffix(".pt")
    for f in (onnx_path, pt_path, build / "firmware" / "int8" / "libpolicy.so"):
        if not f.is_file():
            raise SystemExit(f"{f}: missing (run `make train` and `make export DTYPE=all`)")

    import onnxruntime as ort
    import torch

    from training.model import load_checkpoint

    torch.set_num_threads(1)
    # the builds, the checkpoint and the ONNX model must take the same inputs: 18 sensors + 3 n_prev one-hots
    pols = {dt: Policy(build / "firmware" / dt) for dt in DTYPES
            if (build / "firmware" / dt / "libpolicy.so").is_file()}
    pol = pols["int8"]
    for p in pols.values():
        force_simd(p, a.simd)
    n_prev, width = pol.n_prev, pol.n_inputs
    model, _ = load_checkpoint(pt_path)
    model.eval()
    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = 1, 1
    sess = ort.InferenceSession(str(onnx_path), sess_options=so, providers=["CPUExecutionProvider"])
    ort_width = sess.get_inputs()[0].shape[-1]
    widths = {f"{build / 'firmware' / dt}/policy_weights.h POLICY_N_INPUTS": p.n_inputs for dt, p in pols.items()}
    widths[f"{pt_path} model_config n_inputs (n_prev {model.n_prev})"] = model.config.n_inputs
    widths[f"{onnx_path} input width"] = ort_width
    if any(w != width for w in widths.values()):
        raise SystemExit("bench: the paths take different inputs: "
                         + ", ".join(f"{k} = {w}" for k, w in widths.items())
                         + f" (expected {N_SENSORS} + 3 x n_prev everywhere; re-run `make export DTYPE=all`)")
    try:
        for p in pols.values():
            p.check_model(onnx_path)
    except BindingError as e:
        raise SystemExit(f"bench: {e} (re-run `make export DTYPE=all`)") from None
    raw, obs = make_inputs(a.n, a.seed, n_prev=n_prev)
    n = a.n
    cpu = cpu_info()
    (build / "bench").mkdir(parents=True, exist_ok=True)
    obs_file = build / "bench" / f"obs_seed{a.seed}_n{n}.i16"
    obs_file.write_bytes(raw.astype("<i2").tobytes())

    rows_f = [obs[i:i + 1] for i in range(n)]
    paths: dict[str, dict] = {}

    # torch eager
    xt = torch.from_numpy(obs)
    rows_t = [xt[i:i + 1] for i in range(n)]
    with torch.inference_mode():
        paths["torch_single"], a_torch1 = time_single(lambda r: int(model(r).argmax(1)), rows_t, a.chunk, a.repeats)
        paths["torch_batch"], a_torch = time_batch(lambda x: model(x).argmax(1).numpy(), xt, n, a.repeats,
                                                   a.batch_chunk)

    # onnxruntime, one thread
    iname = sess.get_inputs()[0].name
    onames = [o.name for o in sess.get_outputs()]
    lname = "logits" if "logits" in onames else onames[-1]
    ort_logits = sess.run([lname], {iname: obs})[0]
    paths["ort_single"], a_ort1 = time_single(lambda r: int(sess.run([lname], {iname: r})[0].argmax()), rows_f,
                                              a.chunk, a.repeats)
    paths["ort_batch"], a_ort = time_batch(lambda x: sess.run([lname], {iname: x})[0].argmax(1), obs, n, a.repeats,
                                           a.batch_chunk)

    # emulator + C per integer dtype available
    emu_acts = {}
    paths["emulator"], emu_acts["int8"] = time_batch(lambda x: emulator.forward(pol.qm, x)[0], raw, n,
                                                     max(1, min(a.repeats, 3)))
    for dt in ("int16",):
        if dt in pols:
            emu_acts[dt] = emulator.forward(pols[dt].qm, raw)[0]
    rows_r = [raw[i] for i in range(n)]
    paths["c_ctypes_single"], a_c1 = time_single(lambda r: int(pol.decide_raw(r)[0]), rows_r, a.chunk, a.repeats)
    paths["c_ctypes_batch"], a_cb = time_batch(pol.decide_raw, raw, n, a.repeats, a.batch_chunk)
    for k in ("emulator", "c_ctypes_single", "c_ctypes_batch"):
        paths[k]["dtype"] = "int8"
    for k in ("c_ctypes_single", "c_ctypes_batch"):
        paths[k]["simd"] = simd_path(pol)
    if "float32" in pols:
        paths["c_ctypes_batch_f32"], a_cbf32 = time_batch(pols["float32"].decide_f32, obs, n, a.repeats,
                                                          a.batch_chunk)
        paths["c_ctypes_batch_f32"].update(dtype="float32", simd=simd_path(pols["float32"]))
    paths["emulator"]["simd"] = "numpy"
    cap = getattr(getattr(torch.backends, "cpu", None), "get_cpu_capability", lambda: "?")()
    for k in ("torch_single", "torch_batch"):
        paths[k]["simd"] = f"aten {cap}".lower()
    for k in ("ort_single", "ort_batch"):
        paths[k]["simd"] = "ort mlas"

    checks: list[dict] = []

    def check(name: str, ok: bool, detail: str) -> None:
        checks.append({"check": name, "ok": bool(ok), "detail": detail})

    def exact(name: str, got: np.ndarray, want: np.ndarray) -> None:
        diff = np.flatnonzero(np.asarray(got) != np.asarray(want))
        detail = "identical" if diff.size == 0 else (f"{diff.size} rows differ, first row {diff[0]}: "
                                                     f"got {int(got[diff[0]])} expected {int(want[diff[0]])}")
        check(name, diff.size == 0, detail)

    exact("c_ctypes_single int8 == emulator int8", a_c1, emu_acts["int8"])
    exact("c_ctypes_batch int8 == emulator int8", a_cb, emu_acts["int8"])
    exact("torch_single == torch_batch", a_torch1, a_torch)
    exact("ort_single == ort_batch", a_ort1, a_ort)

    # C with the host-only fast kernels (-DPOLICY_FAST_DOT -march=native), ctypes: build/bench/fast_int8/
    fast_dir = build / "bench" / "fast_int8"
    if (fast_dir / "libpolicy.so").is_file():
        polf = Policy(fast_dir)
        force_simd(polf, a.simd)
        paths["c_ctypes_batch_fast"], a_cbf = time_batch(polf.decide_raw, raw, n, a.repeats, a.batch_chunk)
        paths["c_ctypes_batch_fast"].update(dtype="int8", simd=simd_path(polf))
        exact("c_ctypes_batch_fast int8 == emulator int8", a_cbf, emu_acts["int8"])

    # native C, one binary per dtype (make policy_bench), reference kernels and _fast
    natives = {}
    native_runs: dict[str, tuple[Path, int | None]] = {}
    for dt, suffix in [(d, x) for d in DTYPES for x in ("", "_fast")]:
        name = f"c_native_{dt}{suffix}"
        exe = build / "bench" / f"policy_bench_{dt}{suffix}"
        if not exe.is_file() and dt == "int8" and not suffix and Path("policy_bench").is_file():
            exe = Path("policy_bench")
        if not exe.is_file():
            check(name, True, f"skipped: {exe} missing (make policy_bench after make export DTYPE=all)")
            continue
        expect = checksum(emu_acts[dt]) if dt in emu_acts else natives.get(dt, {}).get("checksum")
        j = run_native(exe, obs_file, expect, a.native_passes, a.batch_chunk)
        natives[dt + suffix] = j
        native_runs[name] = (exe, expect)
        check(f"{name} built from {onnx_path.name}", j["model_sha256"] == pol.model_sha256,
              f"model sha256 {j['model_sha256'][:12]} vs {pol.model_sha256[:12]} (make policy_bench)")
        simd = j.get("simd_path", "?")
        paths[name] = {"ns_median": j["ns_per_decision_median"], "ns_p99": j["ns_per_decision_p99"],
                       "ns_best": j["ns_per_decision_best"], "samples": j["samples"], "dtype": dt,
                       "checksum": j["checksum"], "batch_ns_median": j["batch_ns_per_decision_median"],
                       "simd": simd}
        paths[name + "_batch"] = {"ns_median": j["batch_ns_per_decision_median"],
                                  "ns_p99": j["batch_ns_per_decision_p99"], "samples": j["samples"], "dtype": dt,
                                  "checksum": j["checksum"], "simd": simd}
        if dt in emu_acts:
            check(f"{name} checksum == emulator {dt}", j["checksum"] == expect and j["ok"],
                  f"native {j['checksum']} emulator {expect} (reference check {j['match_reference']})")
        elif expect is not None:
            check(f"{name} checksum == c_native_{dt}", j["checksum"] == expect and j["ok"],
                  f"native {j['checksum']} reference kernels {expect}")
        else:
            check(f"{name} own reference path", j["match_reference"], f"checksum {j['checksum']}")
    if "int16" in pols:
        exact("c_ctypes int16 == emulator int16", pols["int16"].decide_raw(raw), emu_acts["int16"])

    agreement = {"torch vs ort": float_agreement(ort_logits, a_torch)}
    if "float32" in pols:
        a_f32, _ = pols["float32"].forward_f32(obs)
        agreement["c float32 vs ort"] = float_agreement(ort_logits, a_f32)
        exact("c_ctypes_batch_f32 == c float32 forward_f32", a_cbf32, a_f32)
    for k, v in agreement.items():
        check(f"{k} argmax (near ties < {FLOAT_TIE_TOL} excepted)", v["n_unexplained"] == 0,
              f"agree {v['agree']:.4%}, {v['n_diff']} differ, {v['n_unexplained']} not near a tie"
              + (f" (first row {v['first_unexplained']})" if v["first_unexplained"] is not None else ""))
    quant_agree = {"c int8 vs ort": float(np.mean(a_cb == a_ort))}
    if "int16" in emu_acts:
        quant_agree["c int16 vs ort"] = float(np.mean(emu_acts["int16"] == a_ort))

    # interleaved rounds: the goal paths side by side, round after round (ratios per round)
    ort_fn = lambda x: sess.run([lname], {iname: x})[0].argmax(1)  # noqa: E731
    round_fns = {"ort_batch": (ort_fn, obs), "c_ctypes_batch": (pol.decide_raw, raw)}
    if "float32" in pols:
        round_fns["c_ctypes_batch_f32"] = (pols["float32"].decide_f32, obs)
    round_natives = {k: v for k, v in native_runs.items() if k in ("c_native_int8", "c_native_float32")}
    rounds_ns: dict[str, list[float]] = {k: [] for k in round_fns}
    for k in round_natives:
        rounds_ns[k], rounds_ns[k + "_batch"] = [], []
    rounds_ok = True
    steps = [(k, None) for k in round_fns] + [(k, True) for k in round_natives]
    for rnd in range(a.rounds):
        for k, native in (steps if rnd % 2 == 0 else steps[::-1]):  # every other round in reverse order
            if native is None:
                fn, x = round_fns[k]
                rounds_ns[k].append(time_batch(fn, x, n, 1, a.batch_chunk)[0]["ns_median"])
                continue
            exe, expect = round_natives[k]
            j = run_native(exe, obs_file, expect, a.round_passes, a.batch_chunk)
            rounds_ok &= bool(j["ok"])
            rounds_ns[k].append(j["ns_per_decision_median"])
            rounds_ns[k + "_batch"].append(j["batch_ns_per_decision_median"])
    if a.rounds and round_natives:
        check("interleaved rounds: every native run == its reference", rounds_ok,
              f"{a.rounds} rounds of {', '.join(round_natives)} (checksums and reference checks)")

    base_t, base_o = paths["torch_single"]["ns_median"], paths["ort_single"]["ns_median"]
    base_ob, base_tb = paths["ort_batch"]["ns_median"], paths["torch_batch"]["ns_median"]
    for p in paths.values():
        p["speedup_vs_torch_single"] = base_t / p["ns_median"]
        p["speedup_vs_torch_batch"] = base_tb / p["ns_median"]
        p["speedup_vs_ort_single"] = base_o / p["ns_median"]
        p["speedup_vs_ort_batch"] = base_ob / p["ns_median"]

    ok = all(c["ok"] for c in checks)
    nat8 = paths.get("c_native_int8", {})
    acceptance = {
        "native_int8_ns": nat8.get("ns_median"),
        "native_int8_below_1us": bool(nat8) and nat8["ns_median"] < 1000.0,
        "native_int8_vs_torch_single": nat8.get("speedup_vs_torch_single"),
        "native_int8_vs_ort_single": nat8.get("speedup_vs_ort_single"),
        "ctypes_batch_faster_than_ort_batch": paths["c_ctypes_batch"]["ns_median"] < base_ob,
        "ctypes_batch_faster_than_ort_single": paths["c_ctypes_batch"]["ns_median"] < base_o,
        "native_int8_fast_ns": paths.get("c_native_int8_fast", {}).get("ns_median"),
        "ctypes_batch_fast_faster_than_ort_batch": ("c_ctypes_batch_fast" in paths
                                                    and paths["c_ctypes_batch_fast"]["ns_median"] < base_ob),
        "simd_path": paths["c_ctypes_batch"]["simd"],
    }
    # the issue's host figures, from this run (printed, never a reason to fail)
    goals = [("native int8 batched vs onnxruntime batched", "c_native_int8_batch", "x faster", 2.0),
             ("ctypes int8 batched vs onnxruntime batched", "c_ctypes_batch", "x faster", 2.0),
             ("one row per call (native int8)", "c_native_int8", "ns", 600.0),
             ("one row per call (ctypes int8)", "c_ctypes_single", "ns", None),
             ("float32 C batched (native) / onnxruntime batched", "c_native_float32_batch", "x slower", 1.5),
             ("float32 C batched (ctypes) / onnxruntime batched", "c_ctypes_batch_f32", "x slower", 1.5)]
    goal_rows = []
    for label, key, unit, bound in goals:
        if key not in paths:
            continue
        ns = paths[key]["ns_median"]
        row = {"goal": label, "path": key, "simd": paths[key].get("simd"), "unit": unit, "bound": bound}
        if rounds_ns.get(key):
            summ = round_summary(round_values(rounds_ns, key, unit))
            v = summ["median"]
            row.update(source="interleaved rounds", lo=summ["lo"], hi=summ["hi"], rounds=summ["rounds"])
        else:
            v = base_ob / ns if unit == "x faster" else (ns / base_ob if unit == "x slower" else ns)
            row.update(source="table", rounds=0)
        met = None if bound is None else (v >= bound if unit == "x faster" else v <= bound)
        row.update(value=v, met=met)
        goal_rows.append(row)
        acceptance[key + ("_ns" if unit == "ns" else "_vs_ort_batch")] = v
    report = {"bench": "host_sim.bench", "n": n, "seed": a.seed, "n_prev": n_prev, "n_inputs": width, "repeats": a.repeats, "chunk": a.chunk,
              "batch_chunk": a.batch_chunk,
              "model": str(onnx_path), "model_sha256": pol.model_sha256, "inputs_file": str(obs_file),
              "cpu": cpu, "simd_request": a.simd or "auto", "goals": goal_rows,
              "rounds": {"n": a.rounds, "passes": a.round_passes, "ns_median": rounds_ns},
              "host": {"machine": platform.machine(), "python": platform.python_version(),
                       "torch": torch.__version__, "onnxruntime": ort.__version__, "cpus": os.cpu_count(),
                       "loadavg": list(os.getloadavg())},
              "checksum_emulator_int8": checksum(emu_acts["int8"]), "paths": paths, "checks": checks,
              "float_agreement": agreement, "quantized_agreement_vs_ort": quant_agree,
              "acceptance": acceptance, "native": natives, "ok": ok}
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(report, indent=1) + "\n")
    os.replace(tmp, out_path)

    print(f"bench: n={n} seed={a.seed} n_prev={n_prev} ({width} inputs) repeats={a.repeats}, one thread per path, load {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cpus; median ns per decision (p99 over chunks/calls)")
    print(f"  cpu: {cpu['model']} ({' '.join(cpu['simd_flags']) or 'no AVX2'}); C SIMD path requested: "
          f"{a.simd or 'auto'} (POLICY_SIMD / --simd)")
    print(f"  {'path':<26} {'dtype':<8} {'simd':<12} {'median ns':>10} {'p99 ns':>10} {'x torch1':>9} {'x torchB':>9} "
          f"{'x ort1':>7} {'x ortB':>7}")
    for k, p in paths.items():
        print(f"  {k:<26} {p.get('dtype', 'float32'):<8} {p.get('simd', '-'):<12} {p['ns_median']:>10.1f} "
              f"{p['ns_p99']:>10.1f} {p['speedup_vs_torch_single']:>9.1f} {p['speedup_vs_torch_batch']:>9.2f} "
              f"{p['speedup_vs_ort_single']:>7.1f} {p['speedup_vs_ort_batch']:>7.2f}")
    print("  (x torch1 / x torchB / x ort1 / x ortB: how many times faster than torch_single / torch_batch / "
          "ort_single / ort_batch of this run)")
    for g in goal_rows:
        mark = "-     " if g["met"] is None else ("met   " if g["met"] else "missed")
        bound = "" if g["bound"] is None else (f" (goal >= {g['bound']})" if g["unit"] == "x faster"
                                              else f" (goal <= {g['bound']})")
        spread = (f", median of {g['rounds']} interleaved rounds, range {g['lo']:.2f}-{g['hi']:.2f}"
                  if g["rounds"] else ", this run's table")
        print(f"  goal {mark} {g['goal']} [{g['simd']}]: {g['value']:.2f} {g['unit']}{bound}{spread}")
    for c in checks:
        print(f"  {'OK    ' if c['ok'] else 'NOT OK'} {c['check']}: {c['detail']}")
    print("  quantized vs ort argmax (not checked): " + ", ".join(f"{k} {v:.4%}" for k, v in quant_agree.items()))
    print(f"BENCH n={n} seed={a.seed} n_prev={n_prev} simd={paths['c_ctypes_batch']['simd']} "
          f"native_int8_ns={acceptance['native_int8_ns']} "
          f"native_int8_batch_ns={paths.get('c_native_int8_batch', {}).get('ns_median')} "
          f"ctypes_batch_ns={paths['c_ctypes_batch']['ns_median']:.1f} ort_batch_ns={base_ob:.1f} "
          f"ort_single_ns={base_o:.1f} torch_single_ns={base_t:.1f} checksum={report['checksum_emulator_int8']} "
          f"ok={int(ok)} json={out_path}")
    if not ok:
        print("bench: NOT OK: a path decided differently from its reference (above); run `make test-parity`",
              file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
