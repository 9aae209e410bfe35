#!/usr/bin/env bash
# The test command of the README: set up the venv, then run every test (several of them start
# real rclpy nodes in separate processes, and one builds the package with colcon).
set -euo pipefail
cd "$(dirname "$0")/.."
source .ci/setup.sh
exec .venv/bin/python -m pytest "$@"
