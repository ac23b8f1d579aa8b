#!/usr/bin/env bash
# The run behind models/keypoints.onnx: the 1-stack hourglass-lite of kp1s.sh (15 epochs x 4000
# crops, 60k crops, val PCK@5 0.14), continued from its last weights with a fresh warmup + cosine
# schedule over 22 epochs x 8000 crops (176k crops; the schedule length was changed by --resume twice on the way: 24 -> 18 at epoch 4, 18 -> 13 at epoch 7, 13 -> 22 at epoch 7, so the learning rate is not one clean cosine), same data, same seed, same augmentation.
#   train/kp2.sh            # start (needs train/runs/kp1s-testbed-s2000/last.pt)
#   train/kp2.sh --resume   # continue exactly from train/runs/kp2-testbed-s2000/last.pt
set -euo pipefail
cd "$(dirname "$0")/.."
export RUN=train/runs/kp2-testbed-s2000 DATA=/tmp/kp-data EPOCHS=${EPOCHS:-22} SPE=8000
INIT=""
[[ " $* " == *" --resume "* ]] || INIT="--init train/runs/kp1s-testbed-s2000/last.pt"
export EXTRA="--stacks 1 --batch 16 --lr 1e-3 --warmup-steps 100 --val-max 400 --fg-weight 10 $INIT"
export SYNTH_CMD="metapose synth --out /tmp/testbed --split train --scenes 200 --images-per-scene 25 --seed 2000 --models models"
export DATA_NOTE="snapshot copy (rgb, mask_visib, depth, JSON) of /tmp/testbed/train made by SYNTH_CMD (5000 images, 24581 instances). Two stages: kp1s (train/kp1s.sh, 15 x 4000 crops from random init) then kp2 (train/kp2.sh, 22 x 8000 crops from kp1s's last weights, fresh schedule)"
exec train/train.sh "$@"
