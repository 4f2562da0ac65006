"""python -m export: ONNX MLP -> fixed-point (or float32) C firmware in build/firmware/<dtype>/.

    python -m export --model build/model/policy.onnx --dtype int8 --rounding double \\
                     --calib build/data/expert.csv
writes policy_weights.h, policy_model.json, libpolicy.so, policy_eval, for int8 policy_qdq.onnx (the
same integers as a QDQ graph), and policy_manifest.sha256 (their sha256) as one set: build/firmware/<dtype> becomes a symlink to the new set folder
build/firmware/.sets/<dtype>.<k>/ in one atomic rename (the int8 build is also linked from
build/firmware/<file>). On an error, or a kill at any instant, the folder keeps the previous set
(exit 1; the message says what the folder holds; dtypes after it in a list are not attempted).
Exports into one folder queue on a lock. With several dtypes, --out-dir D writes D/<dtype>.
A model quantized in QDQ format (onnxruntime quantize_static) exports as int8 with its own integers,
scales and zero points; --calib is not read (export/README.md, "QDQ models").
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from export.build import REPO, BuildError, ManifestError, default_out_dir, export, set_state
from export.codegen import scratch_bytes, weight_bytes
from export.onnx_reader import UnsupportedModelError
from export.quantize import CALIB_METHODS, DTYPES, ROUNDINGS, QuantizationError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m export", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(REPO / "build/model/policy.onnx"), help="ONNX model (default %(default)s)")
    ap.add_argument("--dtype", default="int8",
                    help=f"one of {', '.join(DTYPES)}, a comma list, or 'all' (default %(default)s)")
    ap.add_argument("--rounding", default="double", choices=ROUNDINGS,
                    help="requantization rounding, written into the header (default %(default)s)")
    ap.add_argument("--calib", default=None,
                    help="calibration dataset CSV (nav: the layout's d1..dN[,phi][,goal_dist][,label]; generic: numeric columns), or several separated by commas (rows "
                         "concatenated); default build/data/expert.csv (make export adds the model's visited.csv)")
    ap.add_argument("--calib-method", default="auto", choices=CALIB_METHODS,
                    help="activation ranges from the calibration outputs; auto = percentile for int8, "
                         "minmax for int16 (default %(default)s)")
    ap.add_argument("--percentile", type=float, default=None,
                    help="for the percentile method: keep [100-p, p] of each layer's outputs (default 99.9)")
    ap.add_argument("--weights", default="gptq", choices=("gptq", "nearest"),
                    help="int8 weight rounding: error-compensating (gptq) or round-to-nearest (default %(default)s)")
    ap.add_argument("--first-weights", default="auto", choices=("auto", "int8", "int16"),
                    help="first layer's weights; auto = int16 for the int16 build, int8 otherwise")
    ap.add_argument("--scan-sector", default="min", choices=("min", "nearest"),
                    help="scan adapter (policy_scan.h): each beam reads the minimum over its sector's rays, or "
                         "the ray nearest its direction; written into the header (default %(default)s)")
    ap.add_argument("--qdq-act", default="separate", choices=("separate", "fused"),
                    help="a QDQ model's activation between two grids: its own layer (separate, honours both grids) "
                         "or fused into the layer before (one rounding; export/README.md) (default %(default)s)")
    ap.add_argument("--contract", default="auto", choices=("auto", "nav", "generic"),
                    help="nav: a navigation policy (inputs of its sensor_layout metadata, the paper's without it); "
                         "generic: any MLP, a plain input vector with ranges from --calib (a CSV of numeric columns, "
                         "header optional, optional trailing label column); auto (default): nav when the model "
                         "carries navpolicy metadata, or has none and the paper's 18 inputs, else generic")
    ap.add_argument("--output", default=None, help="graph output to compile (default: probs/logits/first)")
    ap.add_argument("--out-dir", default=None, help="output folder (default build/firmware/<dtype>/); with several "
                    "dtypes the parent of one <dtype>/ folder each")
    ap.add_argument("--build", default=str(REPO / "build"), help="build root (default %(default)s)")
    ap.add_argument("--cc", default=None, help="host C compiler (default $CC or cc)")
    a = ap.parse_args(argv)
    dtypes = list(DTYPES) if a.dtype == "all" else [d.strip() for d in a.dtype.split(",")]
    for d in dtypes:
        if d not in DTYPES:
            ap.error(f"--dtype {d!r} is not one of {', '.join(DTYPES)} or 'all'")
    for d in dtypes:
        if a.out_dir:
            out = Path(a.out_dir) / d if len(dtypes) > 1 else Path(a.out_dir)
        else:
            out = default_out_dir(a.build, d)
        mirror = (Path(a.build) / "firmware",) if (d == "int8" and not a.out_dir) else ()
        try:
            qm = export(a.model, d, a.rounding, a.calib, out, a.cc, a.calib_method, a.percentile, a.output, mirror,
                        weights=a.weights, first_weights=a.first_weights, scan_sector=a.scan_sector, qdq_act=a.qdq_act,
                        contract=a.contract)
        except (UnsupportedModelError, QuantizationError, BuildError, ManifestError, OSError, ValueError) as e:
            msg = str(e)
            if not isinstance(e, OSError) and str(a.model) not in msg and not (a.calib and any(p.strip() and p.strip() in msg for p in str(a.calib).split(","))):
                msg = f"{a.model}: {msg}"  # reader/quantizer errors name the node, not the file
            print(f"export: error: {msg}", file=sys.stderr)
            print(f"export: nothing was written for {d}: {set_state(out)}", file=sys.stderr)
            return 1
        kind = qm.get("kind", "nav")
        print(f"export: contract {kind}" + (" (chosen by --contract auto)" if a.contract == "auto" else ""))
        print(f"export: {d} ({qm['rounding']}) -> {set_state(out)}  [{qm['n_in']} -> "
              f"{' -> '.join(str(L['n_out']) for L in qm['layers'])}; {weight_bytes(qm)} B constants, "
              f"{scratch_bytes(qm)} B scratch]" + (f" (+ mirrored to {mirror[0]}/)" if mirror else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
