#!/usr/bin/env bash
# Starts the live node the way `ros2 run` would, without ROS: parameters from config/node.yaml,
# anything after it passed on as ROS arguments, e.g.
#   launch-free-scripts/node.sh -r image:=/camera/image_raw -r camera_info:=/camera/camera_info
#   launch-free-scripts/node.sh -p image_transport:=compressed -p overlay:=true -r __ns:=/robot
# ROS_DOMAIN_ID picks the DDS domain (default 0). Stop with Ctrl-C (it flushes what is in flight).
set -euo pipefail
cd "$(dirname "$0")/.."
exec ./target/release/metapose node --ros-args --params-file config/node.yaml "$@"
