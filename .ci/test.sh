#!/usr/bin/env bash
# The test command of the README: set up the venv, then run every test (several of them start
# real rclpy nodes in separate processes, and one builds the package with colcon).
set -euo pipefail
cd "$(dirname "$0")/.."
bash .ci/venv.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST   # DESIGN.md section 3: discover on this machine only
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
.venv/bin/python -m cdpm_twin.tools.warm_up   # numba kernels into the on-disk cache
exec .venv/bin/python -m pytest "$@"
