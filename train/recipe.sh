# The long run's recipe (train/STUDY.md, "Decision and the long run"), sourced by train/long.sh
# and train/throughput.sh so that the throughput check times the network and step that the long
# run trains. RECIPE: network and learning rates (overridable); RECIPE_STEP: batch, loss weight
# and schedule of every step.
RECIPE=${RECIPE:-"--arch lite0-fpn --lr 1e-3 --backbone-lr 2e-4"}
RECIPE_STEP="--batch 16 --fg-weight 10 --warmup-steps 300 --schedule wsd"
