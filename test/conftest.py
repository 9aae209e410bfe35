"""Test set-up shared by every test module.

Every process that starts rclpy here must discover only on this machine (doc/design.md §15),
so the environment is set before any test imports rclpy, and subprocesses inherit it.
"""
import os
import re
import sys
import tempfile

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# A domain of its own per test session, so that two sessions on one machine (a developer's
# and CI's, or parallel helpers) never see each other's nodes.
# (slot 0 of this process's block of domain ids, test/domains.py: each xdist worker has its own)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from domains import domain  # noqa: E402 - needs the path above

os.environ['ROS_DOMAIN_ID'] = str(domain(0))
os.environ.setdefault('ROS_LOG_DIR', os.path.join(tempfile.gettempdir(), 'cdpm_twin_ros_log'))
# The monitors' default state files (the last approved pose, per user) of this session only:
# a test never starts from a pose approved by another run, nor touches the user's own
os.environ['XDG_STATE_HOME'] = tempfile.mkdtemp(prefix='cdpm_twin_state_')
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
# every process of the tests with the suite's 1 s DDS participant lease (node_runner sets it
# for the nodes too): a killed process is dropped by its peers within ~1 s, not 20 s
os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'params', 'fastdds_profile.xml'))
# ament_index_python (ros2 run's lookup) needs the venv in AMENT_PREFIX_PATH.
_prefix = os.environ.get('AMENT_PREFIX_PATH', '')
if sys.prefix not in _prefix.split(os.pathsep):
    os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join(p for p in (sys.prefix, _prefix) if p)

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)


# A module whose tests start nodes, DDS participants or benchmark chains carries the `ros`
# marker. .ci/test.sh runs the others, and the `ros` modules that also carry `timing_free`
# (nothing in them depends on CPU headroom: no rate, latency or "within N s" figure), on two
# pytest-xdist workers, a module per worker at a time (each worker has its own block of DDS
# domains, test/domains.py); then the other `ros` modules one at a time, where the CPU is
# theirs alone.
_STARTS_NODES = re.compile(r"rclpy\.init\(|create_node\(|\bTwin\(|\bProbe\(|\bspawn_\w*\("
                           r"|reliability_helpers|'-m', 'cdpm_twin\.(nodes|tools\.bench)")


def pytest_collection_modifyitems(config, items):
    unmarked = {}
    for item in items:
        path = str(item.path)
        if item.get_closest_marker('timing_free') is not None:
            item.add_marker(pytest.mark.xdist_group('live_timing_free'))
        elif item.get_closest_marker('ros') is None:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))   # a module per worker
        if item.get_closest_marker('ros') is None and path not in unmarked:
            with open(path, encoding='utf-8') as stream:
                unmarked[path] = bool(_STARTS_NODES.search(stream.read()))
    offenders = sorted(os.path.basename(p) for p, starts in unmarked.items() if starts)
    if offenders:
        raise pytest.UsageError(
            f'{", ".join(offenders)}: start nodes but some of their tests lack the ros marker '
            '(pytestmark = pytest.mark.ros): they would run in the parallel phase')
