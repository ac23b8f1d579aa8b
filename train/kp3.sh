#!/usr/bin/env bash
# Stage 3 of the keypoint network (issue 4): the 1-stack hourglass-lite of kp2.sh, continued from
# kp2's last weights (train/checkpoints/kp2-testbed-s2000-last.pt) with a fresh warmup + cosine
# schedule over 100 epochs x 10000 crops (1 M crops; ~5-6 h of this 2-core CPU alone, so it runs
# across sessions: each session resumes exactly from the committed last.pt).
#   train/kp3.sh            # start
#   train/kp3.sh --resume   # continue exactly from train/runs/kp3-testbed-s2000/last.pt
# Data: the 200-scene train split of /tmp/testbed (docs/testbed.md: --split train --scenes 200
# --seed 2000), the same images kp1s/kp2 trained on.
set -euo pipefail
cd "$(dirname "$0")/.."
export RUN=train/runs/kp3-testbed-s2000 DATA=/tmp/testbed EPOCHS=${EPOCHS:-100} SPE=10000
INIT=""
[[ " $* " == *" --resume "* ]] || INIT="--init train/checkpoints/kp2-testbed-s2000-last.pt"
# A fresh machine has no run folder: resume from the committed checkpoint (best.pt is rewritten
# at the next epoch end that improves validation; export with CKPT=last until then).
if [[ " $* " == *" --resume "* ]] && [ ! -f "$RUN/last.pt" ] && [ -f train/checkpoints/kp3-testbed-s2000-last.pt ]; then
  mkdir -p "$RUN" && cp train/checkpoints/kp3-testbed-s2000-last.pt "$RUN/last.pt"
fi
export EXTRA="--stacks 1 --batch 16 --lr 1e-3 --warmup-steps 200 --val-max 400 --fg-weight 10 --ckpt-minutes 10 $INIT"
export SYNTH_CMD="metapose synth --out /tmp/testbed --split train --scenes 200 --images-per-scene 25 --seed 2000 --models models"
export DATA_NOTE="/tmp/testbed/train made by SYNTH_CMD (5000 images). Three stages: kp1s (15 x 4000 crops from random init), kp2 (22 x 8000 crops from kp1s), kp3 (100 x 10000 crops from kp2's last weights, fresh schedule)"
exec train/train.sh "$@"
