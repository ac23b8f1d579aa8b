#!/usr/bin/env bash
# Poses of a training run's best checkpoint on the val split, through the Rust pipeline
# (STUDY.md's solver protocol), once per heatmap decoding rule of the card (offsets too for a run
# with an offset head):
#   train/eval_val.sh train/runs/NAME [CKPT]      # CKPT: best (default) | last | a path
# Exports CKPT to RUN/export/ (ONNX + card, one card per rule: keypoints-<rule>.yaml) and writes
# RUN/eval-val-<rule>/report.json; logs in train/logs/<name>-eval-<rule>.log.
# Environment: DATA (/tmp/testbed, with its val split), METAPOSE (target/release/metapose).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/trainvenv/bin/python}
DATA=${DATA:-/tmp/testbed}
METAPOSE=${METAPOSE:-target/release/metapose}
run=${1:?usage: train/eval_val.sh train/runs/NAME [CKPT]}
ckpt=${2:-best}
name=$(basename "$run")
out=$run/export
export OMP_WAIT_POLICY=PASSIVE
# shellcheck disable=SC1091
source launch-free-scripts/env-render.sh
mkdir -p "$out" train/logs
"$PY" train/export.py --run "$run" --ckpt "$ckpt" --onnx "$out/keypoints.onnx" --card "$out/keypoints.yaml"
# One card per rule the network supports, each the exported card with export.py's decoding section.
rules=$("$PY" - "$run" "$ckpt" "$out/keypoints.yaml" <<'PYEOF'
import sys
import torch
import yaml
sys.path.insert(0, "train")
from export import checkpoint_path, decoding_rules, decoding_section
run, ckpt, card_path = sys.argv[1:]
a = torch.load(checkpoint_path(run, ckpt), weights_only=False, map_location="cpu")["args"]
rules = decoding_rules(a)
card = yaml.safe_load(open(card_path))
for rule in rules:
    card["output"]["decoding"] = decoding_section(rule, a["sigma"], a.get("offset_radius"))
    yaml.safe_dump(card, open(card_path.replace(".yaml", f"-{rule}.yaml"), "w"), sort_keys=False)
print(" ".join(rules))
PYEOF
)
for rule in $rules; do
  "$METAPOSE" eval --dataset "$DATA" --split val --calibration-split none --no-risk-gate --no-repair \
    --no-translation --no-temporal --model "$out/keypoints-$rule.yaml" --report "$run/eval-val-$rule" \
    > "train/logs/$name-eval-$rule.log" 2>&1
  "$PY" - "$run/eval-val-$rule/report.json" "$rule" <<'PYEOF'
import json, sys
r = json.load(open(sys.argv[1]))
acc = {tuple(a["occlusion_pct"]): a for a in r["accuracy"]}
auroc = {(x["tau_deg"], x["method"]): x["auroc"]["mean"] for x in r["results"]
         if x["object"] == "all" and x["labels"] == "geodesic"}
row = lambda a: f'{a["eps5"]:.3f} / {a["eps10"]:.3f} / {a["median_rot_deg"]:.1f}'
print(f"{sys.argv[2]}: eps5 / eps10 / median deg {row(acc[(0.0, 100.0)])}, 0-20 % occlusion {row(acc[(0.0, 20.0)])}; "
      "AUROC 5/10: Meta Pose " + " / ".join(f'{100 * auroc.get((t, "metapose"), float("nan")):.1f}' for t in (5.0, 10.0))
      + ", max confidence " + " / ".join(f'{100 * auroc.get((t, "max-confidence"), float("nan")):.1f}' for t in (5.0, 10.0)))
PYEOF
done
echo "$name: rules $rules; reports in $run/eval-val-*"
