#!/usr/bin/env bash
# Fine-tuning arms from the shipped long run (train/checkpoints/long-lite0-fpn-last.pt): each arm
# trains the same 6 x 8000 crops (batch 16, cosine after 100 warm-up steps, head lr 5e-4,
# backbone 1e-4, seed 2026) and validates on the same 400 instances of the same 20 held-out
# scenes, so that the arms differ only in the lever named:
#   ft128-control  the same data and crop size as the long run (what more training alone buys)
#   ft192          192x192 crops, 48x48 heatmaps (sigma 1.875 cells = the same Gaussian in px)
#   ft128-data     3x the training images: the 200 train scenes plus scenes 200-599 of the same
#                  synth seed (DATA600, made by SYNTH600), the same held-out val scenes
#   ft128-offsets  ft128-data's data plus an offset head (3x3 conv, ReLU, 1x1: (dx, dy) per keypoint at each cell,
#                  L1 within 2 cells of the keypoint, weight 0.01, zero-initialised)
#   train/finetune_study.sh ft128-control [ft128-data ...]     # train, foreground, one after the other
#   THREADS=1 train/finetune_study.sh ft128-data &             # two arms side by side, 1 thread each
#   EVAL=1 train/finetune_study.sh ft128-control ...           # export best.pt, `metapose eval --split val`
# Each arm: train/runs/<arm>/ (best.pt, metrics.jsonl), log train/logs/<arm>.log. The evaluation
# is train/eval_val.sh: best.pt exported to train/runs/<arm>/export/, the val split through the
# Rust pipeline with each decoding rule: train/runs/<arm>/eval-val-<rule>/report.json.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/trainvenv/bin/python}
DATA=${DATA:-/tmp/testbed}
DATA600=${DATA600:-/tmp/testbed600}
SYNTH600="mkdir -p $DATA600/train; ln -s $DATA/train/0* $DATA600/train/; metapose synth --out $DATA600 --split train --first-scene 200 --scenes 400 --images-per-scene 25 --seed 2000"
# The 20 scenes train.py holds out of the 200-scene train split (seed 2026, --val-frac 0.1).
VAL_SCENES=1,19,21,23,26,40,75,83,84,106,113,120,135,140,156,157,160,177,186,190
INIT=train/checkpoints/long-lite0-fpn-last.pt
THREADS=${THREADS:-auto}
export OMP_WAIT_POLICY=PASSIVE
COMMON="--arch lite0-fpn --lr 5e-4 --backbone-lr 1e-4 --init $INIT --epochs 6 --samples-per-epoch 8000
  --batch 16 --fg-weight 10 --schedule cosine --warmup-steps 100 --val-max 400 --train-eval 400
  --ckpt-minutes 10 --no-export --seed 2026 --val-scenes $VAL_SCENES --threads $THREADS"
declare -A ARMS=(
  [ft128-control]="--data $DATA"
  [ft192]="--data $DATA --input-size 192 --heatmap-size 48 --sigma 1.875"
  [ft128-data]="--data $DATA600"
  [ft128-offsets]="--data $DATA600 --offset-head --offset-weight 0.01 --offset-radius 2"
)
for arm in "$@"; do
  [ -n "${ARMS[$arm]:-}" ] || { echo "unknown arm $arm (${!ARMS[*]})"; exit 1; }
  if [ -n "${EVAL:-}" ]; then DATA=$DATA train/eval_val.sh "train/runs/$arm"; continue; fi
  case " ${ARMS[$arm]} " in
    *" --data $DATA600 "*) [ -d "$DATA600/train/000599" ] || { echo "no $DATA600: $SYNTH600"; exit 1; } ;;
  esac
  resume=""
  [ -f "train/runs/$arm/last.pt" ] && resume="--resume"
  mkdir -p train/logs
  # shellcheck disable=SC2086
  nice -n 5 "$PY" train/train.py --out "train/runs/$arm" $COMMON ${ARMS[$arm]} $resume >> "train/logs/$arm.log" 2>&1
done
