#!/usr/bin/env bash
# The long run of the study's winning recipe (train/STUDY.md), in stints that survive restarts
# and machines. Schedule: warm-up, constant learning rate, final anneal (--schedule wsd) over
# EPOCHS x SPE crops planned for the whole budget; each stint trains for STINT_MINUTES, ends
# itself with a checkpoint, copies it and the metrics to train/checkpoints/ and commits them, so
# that the next stint, here or on a fresh clone, continues exactly where this one stopped.
#   train/long.sh                    # one stint in the foreground (nohup it for a long one)
#   STINT_MINUTES=0 train/long.sh    # run to the end of the schedule
# A local run resumes exactly from train/runs/$NAME/last.pt; a fresh clone resumes from the
# committed checkpoint, which has no optimiser moments (they restart from zero).
# On a GPU machine the same script runs unchanged (train.py trains on CUDA when a GPU is at hand;
# checkpoints load on either).
# Data: the train split of DATA with SCENES scenes (default the 200 of /tmp/testbed,
# docs/testbed.md), remade by SYNTH_CMD; scene k is the same bytes whatever SCENES is, so a
# 600-scene DATA holds the 200-scene split's scenes first:
#   NAME=long600-lite0-fpn DATA=/tmp/testbed600 SCENES=600 EPOCHS=200 train/long.sh
# An anneal branch (FROM): a new run NAME starts from another run's committed checkpoint
# (weights, step, history) and anneals from there, while that run can go on at the constant rate
# (WSD's point: any constant-rate checkpoint can be annealed into a finished network). With
# EPOCHS=E and --anneal-frac (T - S) / (T - 300) for T = E x SPE / 16 steps and S the
# checkpoint's step, the anneal starts at the checkpoint:
#   NAME=long600-e23-anneal FROM=train/checkpoints/long600-lite0-fpn-last.pt DATA=/tmp/testbed600 \
#     SCENES=600 EPOCHS=30 STINT_MINUTES=0 EXTRA="--val-scenes ... --anneal-frac 0.228" train/long.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/trainvenv/bin/python}
NAME=${NAME:-long-lite0-fpn}
RUN=train/runs/$NAME
DATA=${DATA:-/tmp/testbed}
EPOCHS=${EPOCHS:-60}
SPE=${SPE:-10000}
STINT_MINUTES=${STINT_MINUTES:-60}
# shellcheck source=train/recipe.sh
source train/recipe.sh
SCENES=${SCENES:-200}
SYNTH_CMD="metapose synth --out $DATA --split train --scenes $SCENES --images-per-scene 25 --seed 2000 --models models"
CKPT=train/checkpoints/$NAME-last.pt
METRICS=train/checkpoints/$NAME-metrics.jsonl
export OMP_WAIT_POLICY=PASSIVE
[ -d "$DATA/train" ] || { echo "no $DATA/train: run $SYNTH_CMD"; exit 1; }
have=$(find -L "$DATA/train" -mindepth 1 -maxdepth 1 -type d | wc -l)
[ "$have" -ge "$SCENES" ] || { echo "$DATA/train has $have scenes, not $SCENES: run $SYNTH_CMD"; exit 1; }
mkdir -p "$RUN" train/logs
resume=""
if [ -f "$RUN/last.pt" ]; then
  resume="--resume"
elif [ -f "$CKPT" ] || [ -n "${FROM:-}" ]; then
  # A fresh machine continues from the committed checkpoint; a new branch starts from FROM's.
  src=$CKPT
  [ -f "$CKPT" ] || src=$FROM
  cp "$src" "$RUN/last.pt"
  [ -f "${src%-last.pt}-metrics.jsonl" ] && cp "${src%-last.pt}-metrics.jsonl" "$RUN/metrics.jsonl"
  resume="--resume"
fi
nice -n 5 "$PY" train/train.py --data "$DATA" --out "$RUN" --epochs "$EPOCHS" --samples-per-epoch "$SPE" \
  $RECIPE_STEP --anneal-frac 0.15 --val-max 400 \
  --train-eval 400 --ckpt-minutes 10 --stop-after-minutes "$STINT_MINUTES" --no-export --seed 2026 \
  $RECIPE $resume ${EXTRA:-} >> "train/logs/$NAME.log" 2>&1
# The committed copy drops the AdamW moments (2/3 of the file): weights, schedule position, RNG
# and history stay, so a fresh machine resumes at the same step with restarted moments.
"$PY" -c 'import sys, torch; ck = torch.load(sys.argv[1], weights_only=False); ck.pop("optimizer", None); torch.save(ck, sys.argv[2])' "$RUN/last.pt" "$CKPT"
cp "$RUN/metrics.jsonl" "$METRICS"
git add -f "$CKPT" "$METRICS"
git commit -q -m "keypoints long run $NAME: stint to $(grep -c '^VAL' "train/logs/$NAME.log") validated epochs, checkpoint and metrics" -- "$CKPT" "$METRICS" \
  && echo "committed $CKPT"
if grep -q "^training finished" "train/logs/$NAME.log"; then
  echo "schedule complete: RUN=$RUN train/finish.sh exports the best epoch"
fi
