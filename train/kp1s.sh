#!/usr/bin/env bash
# The run behind models/keypoints.onnx: 1-stack hourglass-lite, batch 16, AdamW 1e-3,
# foreground-weighted MSE, 15 epochs x 4000 crops, seed 2026, on a snapshot of the testbed's
# train split (/tmp/kp-data = /tmp/testbed/train made by the SYNTH_CMD below, copied at 03:07 UTC).
#   train/kp1s.sh --resume     # continue from train/runs/kp1s-testbed-s2000/last.pt (exact)
#   EPOCHS=30 train/kp1s.sh --resume   # train longer (the cosine schedule is stretched from here on)
# When all epochs are done, train.sh runs finish.sh: models/keypoints.onnx + .yaml + the fixture.
# To recreate the data: metapose synth (below), then copy rgb, mask_visib, depth and the JSON
# files of /tmp/testbed/train and /tmp/testbed/models to /tmp/kp-data/.
set -euo pipefail
cd "$(dirname "$0")/.."
export RUN=train/runs/kp1s-testbed-s2000 DATA=/tmp/kp-data EPOCHS=${EPOCHS:-15} SPE=4000
export EXTRA="--stacks 1 --batch 16 --lr 1e-3 --warmup-steps 150 --val-max 400 --fg-weight 10"
export SYNTH_CMD="metapose synth --out /tmp/testbed --split train --scenes 200 --images-per-scene 25 --seed 2000 --models models"
export DATA_NOTE="snapshot copy (rgb, mask_visib, depth, JSON) of /tmp/testbed/train taken 2026-12-14 03:07 UTC right after that synth run finished (5000 images, 24581 instances; JSON md5-identical); models from /tmp/testbed/models. Schedule extended from 12 to 15 epochs at epoch 3 step ~60 (resume)"
exec train/train.sh "$@"
