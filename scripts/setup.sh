#!/usr/bin/env bash
# Create .venv beside this checkout and install mati_monitor with its runtime and test
# dependencies (numpy, cvxpy + Clarabel, PyYAML, rclpy and messages from PyPI, mcap, rosbags),
# Ray for mati fleet --engine ray, foxglove-sdk for the node's Foxglove WebSocket server,
# and Debian's chromium when apt-get is there and it is missing.
# Re-running it is cheap: pip skips what is already there.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
if [ ! -x "$here/.venv/bin/python" ]; then
  "$python" -m venv "$here/.venv"
fi
"$here/.venv/bin/python" -m pip install --quiet --upgrade pip
"$here/.venv/bin/python" -m pip install --quiet -e "$here[test,fleet,foxglove]"
# Headless Chromium renders the mati fleet --report page in the tests (Debian's package).
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  sudo_="$( [ "$(id -u)" -eq 0 ] || echo sudo )"
  $sudo_ apt-get update -q && $sudo_ apt-get install -y -q chromium \
    || echo "chromium could not be installed: the report screenshot test will be skipped" >&2
fi
echo "mati_monitor is installed in $here/.venv" >&2
