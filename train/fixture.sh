#!/usr/bin/env bash
# Remakes the Rust-vs-Python fixture tests/fixtures/keypoints_model/ from the shipped
# models/keypoints.onnx: run by train/finish.sh, and again after train/export_mask.py (which adds
# the features output and so changes the model's sha256, not its heatmaps).
#   train/fixture.sh
# Environment: DATA (/tmp/testbed), FIXTURE_DATA (/tmp/testbed), FIXTURE_SPLIT (test).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/trainvenv/bin/python}
DATA=${DATA:-/tmp/testbed}
# Fixture crop: from the protocol test split when there is one (FIXTURE_DATA, default /tmp/testbed).
FDATA=${FIXTURE_DATA:-/tmp/testbed}
SPLIT=${FIXTURE_SPLIT:-test}
[ -d "$FDATA/$SPLIT" ] || { FDATA=$DATA; SPLIT=train; }
export OMP_WAIT_POLICY=PASSIVE
rm -rf tests/fixtures/keypoints_model
nice -n 5 "$PY" train/reference_heatmaps.py --model models/keypoints.onnx --card models/keypoints.yaml \
  --dataset "$FDATA" --split "$SPLIT" --cut --out tests/fixtures/keypoints_model
cat > tests/fixtures/keypoints_model/README.md <<EOR
# Keypoint network fixture (Rust ort vs Python onnxruntime)

Made by \`train/fixture.sh\` (\`train/reference_heatmaps.py --cut\`; run by finish.sh and after export_mask.py) from models/keypoints.onnx
(sha256 in meta.json; remake the fixture whenever the model changes).

- \`source.png\`: the image the crop is taken from (a cut-out of a $SPLIT image of $FDATA; the box in
  meta.json is in its coordinates, the original box and offset under meta.source).
- \`crop_rgb.npy\`: 128x128x3 float32, the bilinear resampled 0..255 values (crop rule of the card).
- \`crop_input.npy\`: 1x3x128x128 float32, the exact network input (normalised, NCHW, RGB).
- \`heatmaps_ref.npy\`: 1xCx32x32 float32, Python onnxruntime's output for that input.
- \`meta.json\`: box, crop origin/side, object and channel range, decoded keypoints (u, v, s) in
  source.png pixels by the card's decoding rule, and the heatmap positions by both rules
  (\`keypoints_heatmap_xy\`: log-parabola, \`keypoints_heatmap_xy_modulated\`: modulated, blur
  \`modulated_sigma_cells\`).
EOR
du -sh tests/fixtures/keypoints_model
