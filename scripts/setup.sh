#!/usr/bin/env bash
# Create .venv beside this checkout and install mati_monitor with its runtime and test
# dependencies (numpy, cvxpy + Clarabel, PyYAML, rclpy and messages from PyPI, mcap).
# Re-running it is cheap: pip skips what is already there.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
if [ ! -x "$here/.venv/bin/python" ]; then
  "$python" -m venv "$here/.venv"
fi
"$here/.venv/bin/python" -m pip install --quiet --upgrade pip
"$here/.venv/bin/python" -m pip install --quiet -e "$here[test]"
echo "mati_monitor is installed in $here/.venv" >&2
