#!/usr/bin/env bash
# The whole test suite: unit, property, integration (CLI on real files) and interop tests
# (OpenCV peers from .venv). Run launch-free-scripts/setup.sh first.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -f launch-free-scripts/env-render.sh ] && source launch-free-scripts/env-render.sh
cargo test --release "$@"
