#!/usr/bin/env bash
# Throughput of the fleet runner: the same bags (one per testbed scene) replayed on a local Ray
# with 1 and with 2 workers of one onnxruntime thread each, alternating, ROUNDS rounds; prints
# each run's replay wall time (tasks submitted → last result; Ray's start and the merged eval
# excluded) and frames/s, then the medians and the 2-worker / 1-worker throughput ratio.
#   launch-free-scripts/fleet-bench.sh      # DATA=/tmp/testbed SCENES=0,1,2,3,4,5 ROUNDS=3
set -euo pipefail
cd "$(dirname "$0")/.."
M=target/release/metapose
DATA=${DATA:-/tmp/testbed}
SCENES=${SCENES:-0,1,2,3,4,5}
ROUNDS=${ROUNDS:-3}
WORK=${WORK:-target/fleet-bench}
mkdir -p "$WORK/bags"
for s in ${SCENES//,/ }; do
  bag="$WORK/bags/scene$s.mcap"
  [ -f "$bag" ] || "$M" bag from-bop --dataset "$DATA" --split test --scenes "$s" --out "$bag" >/dev/null
done
runs="$WORK/runs.jsonl"
: > "$runs"
for round in $(seq "$ROUNDS"); do
  for w in 1 2; do
    line=$(launch-free-scripts/fleet.sh "$WORK/bags" --report "$WORK/w$w" --workers "$w" --threads 1 \
      2>/dev/null | tail -1)
    echo "{\"round\": $round, \"workers\": $w, \"run\": $line}" | tee -a "$runs"
  done
done
python3 - "$runs" <<'PY'
import json, statistics, sys
runs = [json.loads(l) for l in open(sys.argv[1])]
med = {w: statistics.median(r["run"]["frames_per_s"] for r in runs if r["workers"] == w) for w in (1, 2)}
wall = {w: statistics.median(r["run"]["wall_s"] for r in runs if r["workers"] == w) for w in (1, 2)}
frames = runs[0]["run"]["frames"]
print(f"{frames} frames; median over {len(runs) // 2} rounds: 1 worker {wall[1]:.2f} s "
      f"({med[1]:.2f} frames/s), 2 workers {wall[2]:.2f} s ({med[2]:.2f} frames/s); "
      f"throughput ratio 2/1 = {med[2] / med[1]:.2f}")
PY
