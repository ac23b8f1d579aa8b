#!/usr/bin/env bash
# The main job on shipped data. Today: robust PnP on 200 shipped LM-O-shaped keypoint problems
# (tests/fixtures/pnp_lmo_shaped.jsonl), scored against their ground truth.
# Run launch-free-scripts/setup.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p target/demo
./target/release/metapose pnp < tests/fixtures/pnp_lmo_shaped.jsonl > target/demo/pnp_answers.jsonl
.venv/bin/python launch-free-scripts/score_pnp.py tests/fixtures/pnp_lmo_shaped.jsonl target/demo/pnp_answers.jsonl
