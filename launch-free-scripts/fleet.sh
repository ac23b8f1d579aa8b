#!/usr/bin/env bash
# A fleet's bags on Ray: one `metapose replay` per bag as a Ray task, one merged report.
#   launch-free-scripts/fleet.sh BAG_OR_DIR... --report DIR [--workers N] [--address ADDR]
#       [--threads T] [--train-detectors OUT] [-- more replay flags]
# Local Ray by default (`ray.init()` with N workers of T CPUs each); a cluster with --address.
# Needs launch-free-scripts/setup.sh (the release build and .venv-fleet with Ray).
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
PY="$REPO/.venv-fleet/bin/python"
[ -x "$PY" ] || { echo "fleet: no $PY: run launch-free-scripts/setup.sh" >&2; exit 1; }
exec "$PY" "$REPO/launch-free-scripts/fleet.py" "$@"
