#!/usr/bin/env bash
# Training throughput of the long run's recipe under the CPU settings that decide it: torch
# threads (1 or 2), OpenMP wait policy (PASSIVE, as train/long.sh sets, or ACTIVE spinning) and
# data-loader processes (1, or 0 = crops made in the training process). Each setting trains
# STEPS steps from CKPT's weights with train/long.sh's recipe (train/recipe.sh; fp32,
# channels_last) into a scratch directory, ROUNDS times in interleaved order so that a noisy
# machine's drift hits every setting alike; prints the median crops/s of each setting over its
# logged intervals (the first interval of every run, the warm-up, left out). Nothing is kept.
#   train/throughput.sh                         # defaults below, about 2 min per run of 50 steps on a Zen 1-class CPU
#   DATA=/tmp/testbed600 STEPS=60 ROUNDS=2 train/throughput.sh
# Stop any training first: two jobs on the 2 cores measure each other.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=train/recipe.sh
source train/recipe.sh
PY=${PY:-/work/trainvenv/bin/python}
DATA=${DATA:-/tmp/testbed600}
CKPT=${CKPT:-train/checkpoints/long600-lite0-fpn-last.pt}
STEPS=${STEPS:-60}
ROUNDS=${ROUNDS:-2}
SETTINGS=${SETTINGS:-"PASSIVE:2:1 ACTIVE:2:1 PASSIVE:1:1 PASSIVE:2:0"}
SCRATCH=$(mktemp -d /tmp/throughput.XXXXXX)
trap 'rm -rf "$SCRATCH"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), family $(grep -m1 'cpu family' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores"
for round in $(seq "$ROUNDS"); do
  for s in $SETTINGS; do
    IFS=: read -r policy threads workers <<< "$s"
    out=$SCRATCH/$s-$round
    OMP_WAIT_POLICY=$policy nice -n 5 "$PY" train/train.py --data "$DATA" --out "$out" --init "$CKPT" \
      --epochs 1000 --samples-per-epoch 10000 $RECIPE_STEP $RECIPE --precision fp32 \
      --threads "$threads" --workers "$workers" --max-steps "$STEPS" --log-every 10 --no-export \
      --ckpt-minutes 1000 > "$out.log" 2>&1 || { echo "$s round $round failed:"; tail -5 "$out.log"; exit 1; }
    echo "round $round $s: $(grep -o '[0-9.]* img/s' "$out.log" | tail -n +2 | cut -d' ' -f1 | xargs)"
  done
done
"$PY" - "$SCRATCH" $SETTINGS <<'EOF'
import glob, re, statistics, sys
scratch, settings = sys.argv[1], sys.argv[2:]
print("setting (OMP wait policy:threads:loader processes)  median crops/s  intervals")
for s in settings:
    v = []
    for log in sorted(glob.glob(f"{scratch}/{s}-*.log")):
        v += [float(x) for x in re.findall(r"([0-9.]+) img/s", open(log).read())[1:]]
    print(f"{s:52s} {statistics.median(v):6.1f}  {len(v)}")
EOF
