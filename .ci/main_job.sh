#!/usr/bin/env bash
# The main job of the README: set up the venv, then replay the four thesis trajectories
# (bags/thesis_a..d) through the live node suite; results in out/main_job/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash .ci/venv.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST   # DESIGN.md section 3: discover on this machine only
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
.venv/bin/python -m cdpm_twin.tools.warm_up   # numba kernels into the on-disk cache
exec .venv/bin/python -m cdpm_twin.tools.main_job "$@"
