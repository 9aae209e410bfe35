#!/usr/bin/env bash
# The main job of the README: set up the venv, then replay the four thesis trajectories
# (bags/thesis_a..d) through the live node suite; results in out/main_job/.
set -euo pipefail
cd "$(dirname "$0")/.."
source .ci/setup.sh
exec .venv/bin/python -m cdpm_twin.tools.main_job "$@"
