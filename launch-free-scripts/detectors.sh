#!/usr/bin/env bash
# The shipped failure detectors: config/detectors (Meta Pose) and config/detectors-full (Meta
# Pose-Full), trained on the testbed's val split and calibrated for the risk gate (`gate_risk`)
# on its calib split; each object's file also holds its translation detector (translation error
# above 10 % of the diameter). Neither split is the test split nor the demo bag's. Labels are
# symmetry-aware (rotation error up to the object's discrete symmetries): for a symmetric object
# either twin is a good pose for a grasp, and which twin the ground truth is cannot be seen.
#   launch-free-scripts/detectors.sh          # DATA=/tmp/testbed, made when missing
# Takes about 10 minutes on 2 CPU cores (two evaluations with Meta Pose-Full on lavapipe).
set -euo pipefail
cd "$(dirname "$0")/.."
source launch-free-scripts/env-render.sh
M=${M:-target/release/metapose}
DATA=${DATA:-/tmp/testbed}
WORK=${WORK:-target/detectors}
[ -d "$DATA/val" ] || "$M" synth --out "$DATA" --split val --scenes 40 --seed 3000 --models models
[ -d "$DATA/calib" ] || "$M" synth --out "$DATA" --split calib --scenes 40 --images-per-scene 25 \
  --seed 4000 --models models
for split in val calib; do
  "$M" eval --dataset "$DATA" --split "$split" --report "$WORK/$split" --calibration-split none \
    --full --no-risk-gate > /dev/null
done
"$M" train-detectors --records "$WORK/val/records.jsonl" --calibration "$WORK/calib/records.jsonl" \
  --models-info "$DATA/models/models_info.json" --symmetry-aware --out config/detectors
"$M" train-detectors --records "$WORK/val/records.jsonl" --calibration "$WORK/calib/records.jsonl" \
  --models-info "$DATA/models/models_info.json" --symmetry-aware --method metapose-full \
  --out config/detectors-full
