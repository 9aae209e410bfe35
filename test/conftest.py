"""Test set-up shared by every test module.

Every process that starts rclpy here must discover only on this machine (doc/design.md §15),
so the environment is set before any test imports rclpy, and subprocesses inherit it.
"""
import os
import random
import sys
import tempfile

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# A domain of its own per test session, so that two sessions on one machine (a developer's
# and CI's, or parallel helpers) never see each other's nodes.
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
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
