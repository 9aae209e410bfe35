#!/usr/bin/env bash
# The test command of the README: set up the venv, then run every test in two phases:
#   1. on two worker processes (pytest-xdist), a test module per worker at a time (module
#      fixtures are built once; each worker has its own block of DDS domains,
#      test/domains.py): the tests that start no node, and the live modules marked
#      `timing_free` (nothing in them depends on CPU headroom);
#   2. the other tests marked `ros` (real rclpy nodes in separate processes with rate,
#      latency or "within N s" figures), one at a time: the CPU is theirs.
# Each phase ends with its slowest tests (--durations): where a run's time went.
# Arguments go to both phases (e.g. -q, -x, -k EXPR). `--simd` instead runs the tests of the
# optional SIMD batch kernel alone (its first compile takes minutes and several GB).
# The exit code is the first failing phase's (5, no test collected, only if both collect none).
set -uo pipefail
cd "$(dirname "$0")/.."
set -e
source .ci/setup.sh
set +e
pytest=(.venv/bin/python -m pytest)
if [ "${1:-}" = "--simd" ]; then
  shift
  exec "${pytest[@]}" -m simd "$@"
fi
start=$(date +%s)
"${pytest[@]}" -n 2 --dist loadfile -m "not simd and (not ros or timing_free)" --durations=12 "$@"
parallel=$?
echo "test.sh: parallel phase exit $parallel after $(( $(date +%s) - start )) s"
"${pytest[@]}" -m "not simd and ros and not timing_free" --durations=8 "$@"
serial=$?
echo "test.sh: serial phase exit $serial after $(( $(date +%s) - start )) s in all"
if [ "$parallel" -eq 5 ] && [ "$serial" -eq 5 ]; then exit 5; fi
for status in "$parallel" "$serial"; do
  if [ "$status" -ne 0 ] && [ "$status" -ne 5 ]; then exit "$status"; fi
done
exit 0
