"""Keypoint pixel error against heatmap confidence, from a `metapose eval` records.jsonl.

For every scored detection, each predicted keypoint (u, v, s) is compared with the projection of
the object's model keypoint (the card's `keypoints_mm`) under the ground-truth pose (K, R_gt,
t_gt): error in image px. Prints, by confidence bin, the count, the median error, the share
within 5 px and beyond 8 px (the RANSAC threshold), and the least-squares slope of log median
error on log s over the bins from 0.4 up: with error ∝ s^-a, inverse-variance weights are s^(2a),
the `pnp_weights: confidence^P` power that fits the network.

    python train/error_by_confidence.py REPORT_DIR/records.jsonl [--card models/keypoints.yaml]
"""

import argparse
import json

import numpy as np
import yaml


def errors(records_path, card_path):
    """(error px, confidence s) of every keypoint of every record with keypoints."""
    card = yaml.safe_load(open(card_path))
    model = {o["id"]: np.array(o["keypoints_mm"], dtype=float) for o in card["objects"]}
    err, conf = [], []
    for line in open(records_path):
        r = json.loads(line)
        if not r.get("keypoints") or r.get("R_gt") is None or r["obj_id"] not in model:
            continue
        k = np.array(r["K"], dtype=float).reshape(3, 3)
        rot = np.array(r["R_gt"], dtype=float).reshape(3, 3)
        cam = model[r["obj_id"]] @ rot.T + np.array(r["t_gt"], dtype=float)
        uv = cam @ k.T
        uv = uv[:, :2] / uv[:, 2:]
        pred = np.array(r["keypoints"], dtype=float)
        err.append(np.linalg.norm(pred[:, :2] - uv, axis=1))
        conf.append(pred[:, 2])
    return np.concatenate(err), np.concatenate(conf)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records")
    ap.add_argument("--card", default="models/keypoints.yaml")
    a = ap.parse_args()
    err, conf = errors(a.records, a.card)
    print(f"{len(err)} keypoints")
    print("| confidence s | keypoints | median error px | within 5 px | beyond 8 px |")
    print("|---|---|---|---|---|")
    edges = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, np.inf]
    fit_s, fit_e = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (conf >= lo) & (conf < hi)
        if m.sum() < 20:
            continue
        med = float(np.median(err[m]))
        label = f"[{lo:.1f}, {hi:.1f})" if np.isfinite(hi) else f"≥ {lo:.1f}"
        print(f"| {label} | {m.sum()} | {med:.2f} | {np.mean(err[m] < 5):.3f} | {np.mean(err[m] > 8):.3f} |")
        if lo >= 0.4:
            fit_s.append(float(np.median(conf[m])))
            fit_e.append(med)
    if len(fit_s) >= 2:
        slope = np.polyfit(np.log(fit_s), np.log(fit_e), 1)[0]
        print(f"median error ∝ s^{slope:.2f} for s ≥ 0.4: inverse-variance weights s^{-2 * slope:.1f}")


if __name__ == "__main__":
    main()
