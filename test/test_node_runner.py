"""node_runner.spin_nodes: a stop signal that arrives while the nodes are still being built
is a normal stop (exit 0, one line, no traceback); a real error while building propagates.

Found in a clean-clone CI run: test_colcon_install sent SIGTERM as soon as the kinematics node
was in the ROS graph, which is before its constructor has created its publishers; rclpy's
signal handler shut the context down under it and create_publisher raised 'context is
invalid' (exit 1, a traceback). Each case here runs in its own process with real rclpy and a
real signal sent to that process."""
import os
import signal
import subprocess
import sys

import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# A node that, half built, gets the signal (sent to its own process, as `kill` would) and
# then goes on building: its next rcl call meets the context the handler shut down.
SCRIPT = r'''
import os, signal, sys, time
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from cdpm_twin.nodes.node_runner import spin_nodes

SIGNAL, FAIL = sys.argv[1], sys.argv[2] == 'fail'

class HalfBuilt(Node):
    def __init__(self):
        super().__init__('half_built_probe')
        if FAIL:
            raise ValueError('a bug in the constructor')
        os.kill(os.getpid(), getattr(signal, SIGNAL))
        deadline = time.monotonic() + 5.0
        while rclpy.ok() and time.monotonic() < deadline:
            time.sleep(0.01)
        self.create_publisher(String, 'half_built_topic', 10)

sys.exit(spin_nodes([HalfBuilt], 'half_built'))
'''


def _run(signal_name: str, mode: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str((int(env.get('ROS_DOMAIN_ID', '0')) + 37) % 100 + 101)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (REPO_ROOT, env.get('PYTHONPATH')) if p)
    return subprocess.run([sys.executable, '-c', SCRIPT, signal_name, mode], env=env,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize('signal_name', ['SIGTERM', 'SIGINT'])
def test_a_signal_during_start_up_is_a_normal_stop(signal_name):
    done = _run(signal_name, 'signal')
    assert done.returncode == 0, done.stderr[-2000:]
    assert '[half_built] stopped during start-up' in done.stderr
    assert 'Traceback' not in done.stderr, done.stderr[-2000:]


def test_a_real_error_while_building_is_not_swallowed():
    done = _run('SIGTERM', 'fail')
    assert done.returncode != 0
    assert 'ValueError: a bug in the constructor' in done.stderr, done.stderr[-2000:]
    assert 'stopped during start-up' not in done.stderr
