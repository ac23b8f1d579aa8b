#!/usr/bin/env bash
# Recipe study at equal crops (issue: a keypoint network that succeeds as often as LM-O's).
# Every arm trains on the same split (/tmp/testbed/train, docs/testbed.md) for the same number of
# crops (EPOCHS x SPE, batch 16), from the same seed, with per-epoch validation (GT and noisy
# boxes) and a training-set probe; the last weights are exported and run through the Rust
# pipeline on the val split (`metapose eval --split val`), so that arms compare on poses (ε5),
# not only on pixels. Arms that change no weights (the pose solver) only re-run the evaluation.
#   train/study.sh                 # every arm not done yet (a finished arm has its eval report)
#   train/study.sh hg-control      # one arm
#   /work/trainvenv/bin/python train/study_table.py > train/STUDY.md
# Runs in the foreground; start it with nohup for a long study (log: train/logs/study.log).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/trainvenv/bin/python}
DATA=${DATA:-/tmp/testbed}
EPOCHS=${EPOCHS:-3}
SPE=${SPE:-4000}
VAL_IMAGES=${VAL_IMAGES:-300}
METAPOSE=${METAPOSE:-target/release/metapose}
export OMP_WAIT_POLICY=PASSIVE
COMMON="--data $DATA --epochs $EPOCHS --samples-per-epoch $SPE --batch 16 --val-max 400 --train-eval 400 --fg-weight 10 --warmup-steps 100 --ckpt-minutes 5 --no-export --seed 2026"

declare -A ARMS=(
  [hg-control]="--arch hourglass --stacks 1 --lr 1e-3"
  [hg-kp3-continued]="--arch hourglass --stacks 1 --lr 3e-4 --init train/checkpoints/kp3-testbed-s2000-best.pt"
  [lite-s4]="--arch lite0-fpn --lr 1e-3 --backbone-lr 2e-4"
  [lite-s2]="--arch lite0-fpn --lr 1e-3 --backbone-lr 2e-4 --heatmap-size 64 --sigma 2.5"
  [lite-s4-192]="--arch lite0-fpn --lr 1e-3 --backbone-lr 2e-4 --input-size 192 --heatmap-size 48 --sigma 1.875"
)
ORDER=(hg-control lite-s4 lite-s2 hg-kp3-continued lite-s4-192)
# Solver arms: the shipped network, evaluated with other PnP settings (no training).
declare -A SOLVER=(
  [solver-paper]=""
  [solver-weighted]="--pnp-weights confidence"
  [solver-thr4]="--reprojection-px 4"
  [solver-thr12]="--reprojection-px 12"
  [solver-conf0.1]="--min-confidence 0.1"
  [solver-weighted-thr4]="--pnp-weights confidence --reprojection-px 4"
  [solver-weighted-thr6]="--pnp-weights confidence --reprojection-px 6"
)
SOLVER_ORDER=(solver-paper solver-weighted solver-thr4 solver-thr12 solver-conf0.1 solver-weighted-thr4 solver-weighted-thr6)

evaluate() {  # card report [extra eval flags]
  local card=$1 report=$2; shift 2
  "$METAPOSE" eval --dataset "$DATA" --split val --calibration-split none --report "$report" \
    --model "$card" --max-images "$VAL_IMAGES" "$@" > "$report.md.log" 2>&1 || { echo "eval failed: $report"; tail -5 "$report.md.log"; return 1; }
}

want=("$@")
[ ${#want[@]} -eq 0 ] && want=("${ORDER[@]}" "${SOLVER_ORDER[@]}")
mkdir -p train/runs train/logs
for arm in "${want[@]}"; do
  run=train/runs/study-$arm
  mkdir -p "$run"
  if [ -n "${SOLVER[$arm]+x}" ]; then
    [ -f "$run/eval-val/report.json" ] && { echo "$arm: done"; continue; }
    echo "== $arm (solver): $(date -u +%FT%TZ)"
    evaluate models/keypoints.yaml "$run/eval-val" ${SOLVER[$arm]}
    continue
  fi
  [ -f "$run/eval-val/report.json" ] && { echo "$arm: done"; continue; }
  echo "== $arm: $(date -u +%FT%TZ) ${ARMS[$arm]}"
  resume=""
  [ -f "$run/last.pt" ] && resume="--resume"
  if [ ! -f "$run/trained" ]; then
    nice -n 5 "$PY" train/train.py $COMMON --out "$run" ${ARMS[$arm]} $resume > "$run/train.log" 2>&1
    grep -q "^training finished" "$run/train.log" && touch "$run/trained"
  fi
  "$PY" train/export.py --run "$run" --ckpt last --onnx "$run/keypoints.onnx" --card "$run/keypoints.yaml" > "$run/export.log" 2>&1
  evaluate "$run/keypoints.yaml" "$run/eval-val"
  echo "$arm: $(grep '^VAL' "$run/train.log" | tail -1 | cut -c1-120)"
done
echo "study done: $(date -u +%FT%TZ)"
