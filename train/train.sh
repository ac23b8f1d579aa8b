#!/usr/bin/env bash
# Full training run in the background (nice, nohup), then export + model card.
#   train/train.sh                 # new run NAME (default kp-$(date)), data /tmp/testbed
#   train/train.sh --resume        # continue RUN (set RUN=train/runs/NAME) from its last checkpoint
# Environment: DATA (/tmp/testbed), RUN (train/runs/<name>), EPOCHS (12), SPE (samples per
# epoch, 0 = all), PY (/work/trainvenv/bin/python), SYNTH_CMD (for the card), EXTRA (more flags).
# Any further arguments go to train.py as well.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/trainvenv/bin/python}
DATA=${DATA:-/tmp/testbed}
RUN=${RUN:-train/runs/kp-$(date +%Y%m%d-%H%M)}
EPOCHS=${EPOCHS:-12}
SPE=${SPE:-0}
mkdir -p train/logs "$RUN"
LOG=train/logs/$(basename "$RUN").log
export LOG
# With other jobs on the 2 cores, OpenMP threads that spin while waiting for a descheduled
# sibling cost a 2-5x slowdown; passive waiting avoids it (train.py also picks 1 or 2 threads).
export OMP_WAIT_POLICY=PASSIVE
# Training, then (if it finished all epochs) export + card + Rust fixture via finish.sh.
export RUN DATA PY SYNTH_CMD EXTRA DATA_NOTE
nohup bash -c 'nice -n 5 "$PY" train/train.py --data "$DATA" --out "$RUN" --epochs "$0" \
    --samples-per-epoch "$1" --no-export ${EXTRA:-} "${@:2}" \
  && grep -q "^training finished" "$LOG" && train/finish.sh' "$EPOCHS" "$SPE" "$@" >> "$LOG" 2>&1 &
echo "pid $! log $LOG run $RUN"
