#!/usr/bin/env bash
# Waits for a background training (bash wrapper PID) to end; if its log shows a finished
# training and a written card, commits models/keypoints.{onnx,yaml} and the fixture to the
# current branch.   nohup train/commit_when_done.sh PID LOG > train/logs/commit.log 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
PID=$1 LOG=$2
while kill -0 "$PID" 2>/dev/null; do sleep 60; done
if grep -q "^training finished" "$LOG" && sed -n '/^training finished/,$p' "$LOG" | grep -q "^wrote models/keypoints.yaml"; then
  git add models/keypoints.onnx models/keypoints.yaml tests/fixtures/keypoints_model
  git commit -m "keypoints: final model of $(basename "$LOG" .log) ($(grep -c '^VAL' "$LOG") epochs validated), card, parity fixture" \
    -- models/keypoints.onnx models/keypoints.yaml tests/fixtures/keypoints_model
  echo "committed"
else
  echo "training or export did not finish; nothing committed (see $LOG)"
fi
