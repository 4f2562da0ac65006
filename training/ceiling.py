"""How well can the labels be learned from the 18 local inputs at all? A ceiling analysis.

    python -m training.ceiling --data build/data/expert.csv --split build/model/split.json --out build/model/ceiling.json

The expert labels from privileged information (the geodesic field of the whole map), the
model sees only d1..d17 and phi. Where two nearly identical inputs carry different labels,
no function of the inputs gets both right. Measured here, in the model's input space
(eq. 10: d_i / d_max, phi / 360):
  1. exact duplicate inputs with conflicting labels;
  2. for each row, its nearest other row: the share within a distance r, and how often
     that neighbour's label differs (label noise as seen from the inputs);
  3. held-out accuracy, on the same test split as the model (split.json), of other
     learners: k-NN for several k, gradient-boosted trees, and a much bigger MLP trained
     with the default preset's recipe. Their best is an empirical ceiling for the policy.
Prints one table and one JSON line; writes the JSON to --out.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from world.config import LABELS, PAPER_LAYOUT, SensorLayout
from training.dataset import Dataset, read_csv
from world.fileio import atomic_write_text, sha256_file

RADII = (0.005, 0.01, 0.02, 0.05, 0.1)


def rescale(X: np.ndarray, layout: SensorLayout = PAPER_LAYOUT) -> np.ndarray:
    """eq. 10 on the sensor columns of the layout (training.model.input_scale's factors)."""
    s = layout.input_scale()
    return (X.astype(np.float64) * s).astype(np.float32)


def duplicate_conflicts(X: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    _, inv, counts = np.unique(X, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    n_groups = int((counts > 1).sum())
    conflict_rows = 0
    for g in np.flatnonzero(counts > 1):
        labs = y[inv == g]
        if len(np.unique(labs)) > 1:
            conflict_rows += len(labs)
    return {"rows_in_duplicate_groups": int(counts[counts > 1].sum()), "duplicate_groups": n_groups,
            "rows_in_conflicting_groups": conflict_rows}


def neighbour_conflicts(Z: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    from sklearn.neighbors import NearestNeighbors

    nn = NearestNeighbors(n_neighbors=2).fit(Z)
    dist, idx = nn.kneighbors(Z)
    d1, j = dist[:, 1], idx[:, 1]  # nearest other row
    differ = y[j] != y
    out: dict[str, Any] = {"median_nn_distance": float(np.median(d1)), "nn_label_differs": float(differ.mean()), "by_radius": []}
    for r in RADII:
        close = d1 <= r
        out["by_radius"].append({"r": r, "share_with_nn_within_r": float(close.mean()),
                                 "label_differs_among_them": float(differ[close].mean()) if close.any() else None})
    return out


PHI_BINS = (0.0, 10.0, 30.0, 60.0, 90.0, 135.0, 180.0)


def by_abs_phi(phi: np.ndarray, correct: np.ndarray) -> list[dict[str, Any]]:
    """Accuracy per |phi| bin: where the goal is behind, the turn direction depends on the map beyond the sensors."""
    out = []
    a = np.abs(phi)
    for lo, hi in zip(PHI_BINS[:-1], PHI_BINS[1:]):
        m = (a >= lo) & (a < hi) if hi < 180 else (a >= lo)
        out.append({"abs_phi": [lo, hi], "share": float(m.mean()), "accuracy": float(correct[m].mean()) if m.any() else None})
    return out


def turn_toward_goal(phi: np.ndarray, band: float) -> np.ndarray:
    """The local rule a human might use: ahead if |phi| <= band, else turn toward the goal."""
    return np.where(np.abs(phi) <= band, 0, np.where(phi > 0, 1, 2))


def held_out(data: Dataset, Z: np.ndarray, train_idx: np.ndarray, test_idx: np.ndarray, big_mlp: bool,
             mlp_epochs: int, seed: int) -> dict[str, Any]:
    from sklearn.neighbors import KNeighborsClassifier

    y = data.y
    res: dict[str, Any] = {}
    phi = data.X[:, data.layout.phi_index]
    rule = max((float((turn_toward_goal(phi[train_idx], b) == y[train_idx]).mean()), b) for b in (0.0, 2.5, 5.0, 10.0, 20.0))
    ok = turn_toward_goal(phi[test_idx], rule[1]) == y[test_idx]
    res["rule_turn_toward_goal"] = {"band_deg": rule[1], "test_accuracy": float(ok.mean()),
                                    "test_accuracy_by_abs_phi": by_abs_phi(phi[test_idx], ok), "seconds": 0.0}
    for k in (1, 5, 15, 31):
        t = time.perf_counter()
        knn = KNeighborsClassifier(n_neighbors=k, weights="distance").fit(Z[train_idx], y[train_idx])
        res[f"knn_k{k}"] = {"test_accuracy": float((knn.predict(Z[test_idx]) == y[test_idx]).mean()),
                            "seconds": round(time.perf_counter() - t, 2)}
    t = time.perf_counter()
    gb = _gb(seed).fit(Z[train_idx], y[train_idx])
    gb_pred = gb.predict(Z[test_idx])
    res["gradient_boosting"] = {"test_accuracy": float((gb_pred == y[test_idx]).mean()),
                                "test_accuracy_by_abs_phi": by_abs_phi(data.X[test_idx, data.layout.phi_index], gb_pred == y[test_idx]),
                                "train_accuracy": float((gb.predict(Z[train_idx]) == y[train_idx]).mean()),
                                "seconds": round(time.perf_counter() - t, 2)}
    if big_mlp:
        from training.train import PRESETS, Split, train

        cfg = replace(PRESETS["default"], preset="ceiling-big-mlp", hidden=(256, 256, 256, 128), epochs=mlp_epochs,
                      patience=max(10, mlp_epochs // 4), batch_size=128)
        t = time.perf_counter()
        perm = np.random.default_rng(seed).permutation(train_idx)
        n_val = int(round(cfg.val_fraction * len(perm)))
        sp = Split(used=np.sort(np.concatenate([train_idx, test_idx])), train=perm[n_val:], val=np.sort(perm[:n_val]),
                   test=np.sort(test_idx))
        r = train(cfg, data, seed=seed, progress=sys.stderr.isatty(), split=sp)
        res["big_mlp_256x3_128"] = {"test_accuracy": r.summary["test_accuracy"], "train_accuracy": r.summary["train_accuracy"],
                                    "epochs": r.summary["epochs"], "seconds": round(time.perf_counter() - t, 1)}
    return res


def _gb(seed: int):
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(max_iter=400, learning_rate=0.1, max_leaf_nodes=63, early_stopping=True,
                                          validation_fraction=0.1, random_state=seed)


def map_grouped(Z: np.ndarray, y: np.ndarray, per_map: int, seed: int) -> dict[str, Any]:
    """Gradient boosting trained on 80% of the maps, tested on the other maps' rows (rows come map by map)."""
    maps = np.arange(len(y)) // per_map
    ids = np.unique(maps)
    if len(ids) < 5:
        return {"skipped": f"only {len(ids)} maps"}
    test_maps = np.random.default_rng(seed).permutation(ids)[: max(1, int(round(0.2 * len(ids))))]
    te = np.isin(maps, test_maps)
    gb = _gb(seed).fit(Z[~te], y[~te])
    return {"samples_per_map": per_map, "n_maps": int(len(ids)), "n_test_maps": int(len(test_maps)),
            "n_train": int((~te).sum()), "n_test": int(te.sum()),
            "gradient_boosting_test_accuracy_unseen_maps": float((gb.predict(Z[te]) == y[te]).mean())}


def more_data(Z: np.ndarray, y: np.ndarray, train_idx: np.ndarray, test_idx: np.ndarray, extra: Dataset,
              seed: int) -> list[dict[str, Any]]:
    """Gradient boosting on the train rows plus growing shares of other rows, tested on the same test rows."""
    Ze = rescale(extra.X, extra.layout)
    out = []
    for n in sorted({0, len(extra) // 4, len(extra) // 2, len(extra)}):
        gb = _gb(seed).fit(np.concatenate([Z[train_idx], Ze[:n]]), np.concatenate([y[train_idx], extra.y[:n]]))
        out.append({"n_train": int(len(train_idx) + n), "extra_rows": int(n),
                    "test_accuracy": float((gb.predict(Z[test_idx]) == y[test_idx]).mean())})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.ceiling", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--data", default="build/data/expert.csv", help="dataset CSV")
    ap.add_argument("--split", default=None, help="split.json from training.train (same test rows); default: seeded 80/20")
    ap.add_argument("--seed", type=int, default=0, help="seed for the fallback split and the learners")
    ap.add_argument("--out", default="build/model/ceiling.json", help="JSON to write")
    ap.add_argument("--no-big-mlp", action="store_true", help="skip the bigger MLP (the slowest part)")
    ap.add_argument("--mlp-epochs", type=int, default=60, help="max epochs of the bigger MLP")
    ap.add_argument("--model", default=None, help="policy.pt to break down by |phi| next to the others "
                    "(default: policy.pt next to --split, if there)")
    ap.add_argument("--extra-data", default=None, help="another dataset CSV (other maps/seed): learning curve of "
                    "gradient boosting with its rows added to train, on the same test rows")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    try:
        data = read_csv(a.data)
        if not data.layout.phi:
            raise ValueError(f"{a.data}: its sensor layout ({data.layout.describe()}) has no phi; the study needs it")
    except ValueError as e:
        print(f"training.ceiling: error: {e}", file=sys.stderr)
        return 2
    Z = rescale(data.X, data.layout)
    if a.split:
        sp = json.loads(Path(a.split).read_text())
        if sp["data"]["sha256"] != sha256_file(a.data):
            print(f"training.ceiling: error: {a.split} was made for another data file ({sp['data']['path']})", file=sys.stderr)
            return 2
        train_idx = np.asarray(sp["train"] + sp["val"], dtype=np.int64)
        test_idx = np.asarray(sp["test"], dtype=np.int64)
    else:
        perm = np.random.default_rng(a.seed).permutation(len(data))
        cut = int(round(0.8 * len(data)))
        train_idx, test_idx = perm[:cut], perm[cut:]
    t0 = time.perf_counter()
    counts = np.bincount(data.y, minlength=len(LABELS))
    res: dict[str, Any] = {
        "data": {"path": str(a.data), "sha256": sha256_file(a.data), "n_rows": len(data)},
        "label_share": {n: float(c / len(data)) for n, c in zip(LABELS, counts)},
        "majority_class_accuracy": float(counts.max() / len(data)),
        "duplicates": duplicate_conflicts(data.X, data.y),
        "nearest_neighbour": neighbour_conflicts(Z, data.y),
        "n_train": int(len(train_idx)), "n_test": int(len(test_idx)),
    }
    res["held_out"] = held_out(data, Z, train_idx, test_idx, not a.no_big_mlp, a.mlp_epochs, a.seed)
    sidecar = Path(a.data).with_suffix(".json")
    per_map = json.loads(sidecar.read_text()).get("samples_per_map") if sidecar.is_file() else None
    if per_map:
        res["map_grouped"] = map_grouped(Z, data.y, int(per_map), a.seed)
    if a.extra_data:
        res["more_data"] = more_data(Z, data.y, train_idx, test_idx, read_csv(a.extra_data, layout=data.layout), a.seed)
    model_path = Path(a.model) if a.model else (Path(a.split).with_name("policy.pt") if a.split else None)
    if model_path is not None and model_path.is_file():
        from training.model import load_checkpoint

        model, _ = load_checkpoint(model_path)
        with torch.no_grad():
            pred = model(torch.from_numpy(data.X[test_idx])).argmax(1).numpy()
        ok = pred == data.y[test_idx]
        res["policy"] = {"model": str(model_path), "test_accuracy": float(ok.mean()),
                         "test_accuracy_by_abs_phi": by_abs_phi(data.X[test_idx, data.layout.phi_index], ok)}
    res["best_held_out"] = max(((k, v["test_accuracy"]) for k, v in res["held_out"].items()), key=lambda kv: kv[1])
    res["seconds"] = round(time.perf_counter() - t0, 1)
    atomic_write_text(a.out, json.dumps(res, indent=1) + "\n")

    print(f"labels: " + ", ".join(f"{k} {v:.3f}" for k, v in res["label_share"].items()) + f" (majority {res['majority_class_accuracy']:.3f})")
    dup = res["duplicates"]
    print(f"exact duplicate inputs: {dup['rows_in_duplicate_groups']} rows, {dup['rows_in_conflicting_groups']} with conflicting labels")
    nn = res["nearest_neighbour"]
    print(f"nearest other row (eq. 10 units): median distance {nn['median_nn_distance']:.4f}, label differs for {nn['nn_label_differs']:.3f} of rows")
    for b in nn["by_radius"]:
        ld = "-" if b["label_differs_among_them"] is None else f"{b['label_differs_among_them']:.3f}"
        print(f"  within r={b['r']:<6}: {b['share_with_nn_within_r']:.3f} of rows, label differs for {ld} of them")
    print(f"held-out test accuracy ({res['n_test']} rows):")
    for k, v in res["held_out"].items():
        print(f"  {k:<22} {v['test_accuracy']:.4f}  ({v['seconds']} s)")
    if "policy" in res:
        print(f"  {'policy (' + Path(res['policy']['model']).name + ')':<22} {res['policy']['test_accuracy']:.4f}")
    pol = res.get("policy", {}).get("test_accuracy_by_abs_phi", [None] * (len(PHI_BINS) - 1))
    print("accuracy by |phi| (deg): share of test rows, gradient boosting, turn-toward-goal rule" + (", policy" if "policy" in res else ""))
    for g, r, p in zip(res["held_out"]["gradient_boosting"]["test_accuracy_by_abs_phi"],
                       res["held_out"]["rule_turn_toward_goal"]["test_accuracy_by_abs_phi"], pol):
        f = lambda v: "-" if v is None else f"{v:.3f}"
        print(f"  [{g['abs_phi'][0]:>5.0f}, {g['abs_phi'][1]:>5.0f}): {g['share']:.3f}  {f(g['accuracy'])}  {f(r['accuracy'])}"
              + ("" if p is None else f"  {f(p['accuracy'])}"))
    if "map_grouped" in res and "skipped" not in res["map_grouped"]:
        g = res["map_grouped"]
        print(f"gradient boosting on unseen maps ({g['n_test_maps']} of {g['n_maps']} maps held out, {g['n_test']} rows): "
              f"{g['gradient_boosting_test_accuracy_unseen_maps']:.4f}")
    for r in res.get("more_data", []):
        print(f"gradient boosting with {r['extra_rows']} extra rows ({r['n_train']} train): test {r['test_accuracy']:.4f}")
    print(json.dumps({"best_held_out": res["best_held_out"], "nn_label_differs": nn["nn_label_differs"], "out": a.out}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
