#!/usr/bin/env bash
# Run the test suite. ROS 2 discovery stays on loopback: every process that calls
# rclpy.init here inherits ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
export MPLBACKEND=Agg
cd "$here"
"$here/.venv/bin/python" -m ruff check .
# pytest exits 5 when it collects nothing: that is a failure here, and it stays one.
"$here/.venv/bin/python" -m pytest "$@"
