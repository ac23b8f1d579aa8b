"""Prints the recipe study's table (train/STUDY.md's body) from train/runs/study-*/:
per arm the last epoch's train-probe and val PCK@2 / PCK@5 and median px (GT boxes), the val
PCK@5 with noisy boxes, the median training throughput, and the pose failure rates ε5 / ε10 on
the val split through the Rust pipeline (`metapose eval`, 5 % box noise; every detection,
one without a pose counting as a failure), with the median rotation error of the posed ones."""

import glob
import json
import os
import statistics
import sys


def eps(report, tau):
    """ε_τ over every detection (one without a pose counts as a failure), the report's
    accuracy table's "all" row, as the README's per-occlusion table."""
    row = report["accuracy"][-1]
    return row[f"eps{int(tau)}"]


def fmt(v, spec=".3f"):
    return "–" if v is None else format(v, spec)


def main(root="train/runs"):
    rows = []
    for run in sorted(glob.glob(os.path.join(root, "study-*"))):
        arm = os.path.basename(run)[len("study-"):]
        rep_path = os.path.join(run, "eval-val", "report.json")
        rep = json.load(open(rep_path)) if os.path.exists(rep_path) else None
        metrics = os.path.join(run, "metrics.jsonl")
        epochs, ips, cfg = [], [], {}
        if os.path.exists(metrics):
            for line in open(metrics):
                rec = json.loads(line)
                if "val" in rec:
                    epochs.append(rec)
                elif "images_per_s" in rec:
                    ips.append(rec["images_per_s"])
        if os.path.exists(os.path.join(run, "config.json")):
            cfg = json.load(open(os.path.join(run, "config.json")))
        last = epochs[-1] if epochs else None
        g = last["val"]["gt_box"] if last else {}
        nb = last["val"]["noisy_box"] if last else {}
        tp = last.get("train_probe", {}) if last else {}
        crops = (last["global_step"] * cfg["args"]["batch"]) if last and cfg else None
        curve = " / ".join(fmt(e["val"]["gt_box"]["pck5"], ".3f") for e in epochs) or "–"
        rows.append([
            arm,
            fmt(cfg.get("params", 0) / 1e6 if cfg else None, ".2f"),
            str(crops) if crops else "–",
            fmt(statistics.median(ips) if ips else None, ".1f"),
            fmt(tp.get("pck2")), fmt(tp.get("pck5")), fmt(tp.get("median_px"), ".1f"),
            fmt(g.get("pck2")), fmt(g.get("pck5")), fmt(g.get("median_px"), ".1f"), fmt(nb.get("pck5")),
            curve,
            fmt(eps(rep, 5) if rep else None), fmt(eps(rep, 10) if rep else None),
            fmt(rep["accuracy"][-1]["median_rot_deg"], ".1f") if rep else "–",
            str(rep["scored"]) + "/" + str(rep["detections"]) if rep else "–",
        ])
    head = ["arm", "M params", "crops", "crops/s", "train PCK@2", "train PCK@5", "train median px",
            "val PCK@2", "val PCK@5", "val median px", "val PCK@5 noisy box", "val PCK@5 by epoch",
            "val ε5", "val ε10", "val median rot. err. °", "posed/detections"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:])
