#!/usr/bin/env bash
# The node with real DDS traffic and no ROS installation: starts `metapose node`, records its
# outputs with `metapose bag record`, plays the demo bag into it with `metapose bag play` (the
# way `ros2 bag play` would), stops both, and prints what the node did.
# Everything stays on 127.0.0.1 (loopback only), on ROS_DOMAIN_ID (default 42 here).
# Output: target/node-demo/outputs.mcap (open it in Foxglove beside bags/demo.mcap).
# Extra arguments go to the node's --ros-args, e.g. Meta Pose-Full:
#   launch-free-scripts/node-demo.sh -p full:=true -p detectors:=config/detectors-full
set -euo pipefail
cd "$(dirname "$0")/.."
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
out=target/node-demo
mkdir -p "$out"
bin=./target/release/metapose
"$bin" bag record -o "$out/outputs.mcap" --loopback-only > "$out/record.json" 2> "$out/record.log" &
rec=$!
"$bin" node --ros-args --params-file config/node.yaml -p loopback_only:=true \
  -p image_transport:=compressed -p overlay:=true \
  -r image:=/camera/image_raw -r camera_info:=/camera/camera_info "$@" \
  > "$out/node.json" 2> "$out/node.log" &
node=$!
trap 'kill -INT $node $rec 2>/dev/null || true' EXIT
until grep -q "metapose node running" "$out/node.log"; do
  kill -0 $node 2>/dev/null || { cat "$out/node.log"; exit 1; }
  sleep 0.2
done
# Outputs are volatile: start the data only once the recorder has found the node's publishers.
until grep -q "publisher found on /metapose/pose_failures" "$out/record.log"; do sleep 0.2; done
sleep 1
echo "node-demo: playing bags/demo.mcap (10 s) into the node"
"$bin" bag play bags/demo.mcap --loopback-only --wait-for-subscribers 20 \
  --topics /camera/image_raw/compressed,/camera/camera_info,/detections > "$out/play.json"
sleep 2
kill -INT $node; wait $node
sleep 1
kill -INT $rec; wait $rec
trap - EXIT
echo "node: $(cat "$out/node.json")"
echo "recorded: $(cat "$out/record.json")"
echo "outputs: $out/outputs.mcap"
