"""A fleet's bags on Ray: one `metapose replay` per bag as a Ray task, then one merged
`metapose eval --records` over every bag's records, and optionally `metapose train-detectors`
on their union. See `launch-free-scripts/fleet.sh --help`.

Writes, in the report folder DIR:
  report.json, report.md, records.jsonl, plots  the merged evaluation (`eval --records`)
  bags.json                                      one entry per bag: path, status (ok | damaged |
                                                 failed), error, frames, detections
  records/<i>-<bag>.jsonl                        each bag's records (the driver writes them)
  results/<i>-<bag>.mcap                         each bag's results bag (written by the worker)

A damaged bag (truncated, corrupt) contributes the records before its damage and is reported as
damaged with the replay's own error. A replay that crashes (killed by a signal) is retried; one
that fails otherwise is reported as failed. On a cluster the bags, the metapose binary and DIR
must be at the same paths on every node (a shared file system); records travel back through
Ray's object store.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import ray
from tqdm import tqdm

REPO = Path(__file__).resolve().parent.parent


class ReplayCrashed(Exception):
    """The replay process died of a signal (out of memory, a crash): worth another try."""


def find_bags(paths):
    """Bag files from paths and folders (every *.mcap below a folder), in a stable order."""
    bags = []
    for p in map(Path, paths):
        if p.is_dir():
            bags.extend(sorted(p.rglob("*.mcap")))
        elif p.is_file():
            bags.append(p)
        else:
            sys.exit(f"fleet: {p}: no such bag or folder")
    seen, out = set(), []
    for b in bags:
        r = b.resolve()
        if r not in seen:
            seen.add(r)
            out.append(r)
    if not out:
        sys.exit("fleet: no bags found")
    return out


def summary_line(stdout):
    """The replay's JSON summary (its last stdout line that parses), or None."""
    for line in reversed(stdout.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    return None


def replay_bag(metapose, bag, results, threads, flags, cwd):
    """One `metapose replay` of `bag` (run in `cwd`, the driver's working directory): its
    status entry and its records' text."""
    records = Path(f"{results}.records.jsonl")
    cmd = [metapose, "replay", str(bag), "--out", str(results), "--records", str(records),
           "--no-overlays", "--threads", str(threads), *flags]
    run = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    if run.returncode < 0:
        raise ReplayCrashed(f"{bag}: replay killed by signal {-run.returncode}")
    summary = summary_line(run.stdout) or {}
    text = records.read_text() if records.exists() else ""
    records.unlink(missing_ok=True)
    error = ""
    if run.returncode == 0:
        status = "ok"
    elif summary.get("damage"):
        status, error = "damaged", summary["damage"]
    else:
        status = "failed"
        error = run.stderr.strip().splitlines()[-1] if run.stderr.strip() else f"exit {run.returncode}"
    entry = {"path": str(bag), "status": status, "error": error,
             "frames": summary.get("frames", 0), "detections": summary.get("detections", 0)}
    return entry, text


def main():
    ap = argparse.ArgumentParser(
        prog="fleet.sh", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bags", nargs="+", metavar="BAG_OR_DIR", help="bag files or folders of them")
    ap.add_argument("--report", required=True, type=Path, help="output folder")
    ap.add_argument("--workers", type=int, default=None,
                    help="replays at once on a local Ray (default: CPUs / threads)")
    ap.add_argument("--address", default=None,
                    help="a running Ray cluster (e.g. ray://head:10001 or auto); local by default")
    ap.add_argument("--threads", type=int, default=1,
                    help="onnxruntime threads per replay = CPUs per Ray task (default 1)")
    ap.add_argument("--retries", type=int, default=2, help="tries again for a crashed replay")
    ap.add_argument("--train-detectors", type=Path, default=None, metavar="OUT",
                    help="also train failure detectors on the union of the records, into OUT")
    ap.add_argument("--metapose", default=str(REPO / "target/release/metapose"),
                    help="the metapose binary (default: the repo's release build)")
    ap.add_argument("--model", type=Path, default=REPO / "models/keypoints.yaml",
                    help="model card of the keypoint network (replay, eval, train-detectors)")
    ap.add_argument("--detectors", type=Path, default=REPO / "config/detectors",
                    help="failure detectors the replays apply")
    ap.add_argument("--folds", type=int, default=5, help="folds of the merged protocol")
    ap.add_argument("--models", type=Path, default=REPO / "models",
                    help="BOP models folder for translation rows and detectors")
    ap.epilog = "After --: more `metapose replay` flags (e.g. -- --params-file config/node.yaml)."
    argv = sys.argv[1:]
    cut = argv.index("--") if "--" in argv else len(argv)
    args = ap.parse_args(argv[:cut])
    args.replay_args = argv[cut + 1:]
    model = str(args.model.resolve())
    flags = ["--model", model, "--detectors", str(args.detectors.resolve()),
             *args.replay_args]
    bags = find_bags(args.bags)
    report = args.report.resolve()
    (report / "records").mkdir(parents=True, exist_ok=True)
    (report / "results").mkdir(parents=True, exist_ok=True)
    if args.address:
        ray.init(address=args.address, log_to_driver=False)
    else:
        cpus = os.cpu_count() or 1
        workers = args.workers or max(1, cpus // args.threads)
        ray.init(num_cpus=workers * args.threads, include_dashboard=False, log_to_driver=False,
                 object_store_memory=200 * 1024 * 1024)
    task = ray.remote(num_cpus=args.threads, max_retries=args.retries,
                      retry_exceptions=[ReplayCrashed])(replay_bag)
    names = [f"{i:03d}-{b.stem}" for i, b in enumerate(bags)]
    pending = {
        task.remote(args.metapose, b, report / "results" / f"{n}.mcap", args.threads, flags,
                    os.getcwd()): i
        for i, (b, n) in enumerate(zip(bags, names))
    }
    entries = [None] * len(bags)
    frames, start = 0, time.monotonic()
    bar = tqdm(total=len(bags), unit="bag", file=sys.stderr)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        i = pending.pop(done[0])
        try:
            entry, text = ray.get(done[0])
        except Exception as e:  # a crash that outlived its retries, or Ray itself
            entry, text = {"path": str(bags[i]), "status": "failed", "error": str(e).strip().splitlines()[-1],
                           "frames": 0, "detections": 0}, ""
        if text:
            (report / "records" / f"{names[i]}.jsonl").write_text(text)
        entries[i] = entry
        frames += entry["frames"]
        bar.update(1)
        bar.set_postfix_str(f"{frames / max(time.monotonic() - start, 1e-9):.1f} frames/s")
    bar.close()
    wall = time.monotonic() - start
    ray.shutdown()
    (report / "bags.json").write_text(json.dumps(entries, indent=2) + "\n")
    for e in entries:
        print(f"{e['status']:8} {e['frames']:6} frames {e['detections']:6} detections  {e['path']}"
              + (f"  ({e['error']})" if e["error"] else ""), file=sys.stderr)
    files = sorted(str(p) for p in (report / "records").glob("*.jsonl"))
    counts = {s: sum(e["status"] == s for e in entries) for s in ("ok", "damaged", "failed")}
    print(json.dumps({"bags": len(entries), **counts, "frames": frames, "wall_s": round(wall, 3),
                      "frames_per_s": round(frames / max(wall, 1e-9), 3)}))
    if not files:
        sys.exit("fleet: no bag gave records (ground truth in the bags?): no report")
    subprocess.run([args.metapose, "eval", "--records", *files, "--report", str(report),
                    "--model", model, "--folds", str(args.folds), "--models", str(args.models)],
                   check=True, stdout=subprocess.DEVNULL)
    if args.train_detectors:
        cmd = [args.metapose, "train-detectors", "--records", str(report / "records.jsonl"),
               "--model", model, "--out", str(args.train_detectors)]
        if (args.models / "models_info.json").is_file():
            cmd += ["--models-info", str(args.models / "models_info.json")]
        subprocess.run(cmd, check=True)
    sys.exit(2 if counts["failed"] else 0)


if __name__ == "__main__":
    main()
