# Sourced by test.sh and main_job.sh from the repo root: the venv from requirements.txt, the
# environment every rclpy process here needs, and the numba kernels in their on-disk cache.
bash .ci/venv.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST   # discover on this machine only (doc/design.md §15)
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
.venv/bin/python -m cdpm_twin.tools.warm_up
