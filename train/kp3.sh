#!/usr/bin/env bash
# Stage 3 of the keypoint network (issue 4): the 1-stack hourglass-lite of kp2.sh, continued from
# kp2's last weights (train/checkpoints/kp2-testbed-s2000-last.pt) with a fresh warmup + cosine
# schedule over 35 epochs x 10000 crops (350 k crops, ~1 h 45 min of this 2-core CPU alone). It
# ran in two parts: started with a 100-epoch schedule, stopped at epoch 14 step 399, and
# resumed with EPOCHS=35 (the learning rate dropped there from 9.5e-4 to 6.4e-4 and followed the shorter cosine), the
# schedule below; the best epoch (32) is models/keypoints.onnx.
#   train/kp3.sh            # start
#   train/kp3.sh --resume   # continue exactly from train/runs/kp3-testbed-s2000/last.pt (EPOCHS=N)
# Data: the 200-scene train split of /tmp/testbed (docs/testbed.md: --split train --scenes 200
# --seed 2000), the same images kp1s/kp2 trained on.
set -euo pipefail
cd "$(dirname "$0")/.."
export RUN=train/runs/kp3-testbed-s2000 DATA=/tmp/testbed EPOCHS=${EPOCHS:-35} SPE=10000
INIT=""
[[ " $* " == *" --resume "* ]] || INIT="--init train/checkpoints/kp2-testbed-s2000-last.pt"
# The run is complete: its best epoch (32) is committed as train/checkpoints/kp3-testbed-s2000-best.pt
# (model, optimiser, scheduler, RNG, history), the checkpoint models/keypoints.onnx came from.
# To continue from it on a fresh machine: mkdir -p $RUN && cp that file $RUN/last.pt, raise
# EPOCHS and pass --resume.
export EXTRA="--stacks 1 --batch 16 --lr 1e-3 --warmup-steps 200 --val-max 400 --fg-weight 10 --ckpt-minutes 10 $INIT"
export SYNTH_CMD="metapose synth --out /tmp/testbed --split train --scenes 200 --images-per-scene 25 --seed 2000 --models models"
export DATA_NOTE="/tmp/testbed/train made by SYNTH_CMD (5000 images). Three stages: kp1s (15 x 4000 crops from random init), kp2 (22 x 8000 crops from kp1s), kp3 (35 x 10000 crops from kp2's last weights, fresh schedule; the first 14 epochs under a 100-epoch cosine)"
exec train/train.sh "$@"
