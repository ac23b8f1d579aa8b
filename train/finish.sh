#!/usr/bin/env bash
# After a run: export its best checkpoint to models/keypoints.onnx, write models/keypoints.yaml,
# and remake the Rust-vs-Python fixture tests/fixtures/keypoints_model/ (train/fixture.sh).
#   RUN=train/runs/NAME train/finish.sh
# Environment: RUN (required), DATA (/tmp/testbed), FIXTURE_SPLIT (test), CKPT (best), SYNTH_CMD,
# DECODING (the card's rule, export.py --decoding; log_parabola by default: train/eval_val.sh
# measures each rule's poses on the val split).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/trainvenv/bin/python}
: "${RUN:?set RUN=train/runs/NAME}"
DATA=${DATA:-/tmp/testbed}
export OMP_WAIT_POLICY=PASSIVE
nice -n 5 "$PY" train/export.py --run "$RUN" --ckpt "${CKPT:-best}" --onnx models/keypoints.onnx \
  --card models/keypoints.yaml ${SYNTH_CMD:+--synth-command "$SYNTH_CMD"} ${DATA_NOTE:+--data-note "$DATA_NOTE"} \
  ${DECODING:+--decoding "$DECODING"}
train/fixture.sh
