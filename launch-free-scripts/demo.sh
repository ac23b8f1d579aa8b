#!/usr/bin/env bash
# The main job on shipped data: replay the demo bag (bags/demo.mcap: 100 testbed images with
# camera info, simulated 2D detections and ground truth) through the pipeline the node runs,
# write the results bag (open it in Foxglove) and print the evaluation report; then robust PnP
# on 200 shipped LM-O-shaped keypoint problems scored against their ground truth.
# Run launch-free-scripts/setup.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p target/demo
./target/release/metapose replay bags/demo.mcap --out target/demo/demo-results.mcap \
  --report target/demo/report > target/demo/replay-summary.json
echo "results bag: target/demo/demo-results.mcap; report: target/demo/report/report.md"
./target/release/metapose pnp < tests/fixtures/pnp_lmo_shaped.jsonl > target/demo/pnp_answers.jsonl
.venv/bin/python launch-free-scripts/score_pnp.py tests/fixtures/pnp_lmo_shaped.jsonl target/demo/pnp_answers.jsonl
