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
from domains import domain

from cdpm_twin.nodes.processes import node_environment, start

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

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
    env = node_environment(domain_id=domain(3))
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


# A short-lived node with the nodes' draining subscription (its 20 ms timer, a handler that
# publishes) and a 100 Hz timer of its own, under a 1 kHz command stream. SIGINT used to
# reach it inside a callback: rclpy's handler shut the context down under the callback, or
# Python raised KeyboardInterrupt in it ('[FATAL] Exception in 'timers' callback', or exit 1
# with 'Unable to convert call argument'), in 1 of 12 to 7 of 20 stops measured.
DRAINING_NODE = r'''
import sys
from rclpy.node import Node
from sensor_msgs.msg import JointState
from cdpm_twin.nodes.draining import DrainingSubscription
from cdpm_twin.nodes.node_runner import spin_nodes

LANE = sys.argv[1]

class Drainer(Node):
    def __init__(self):
        super().__init__(f'clean_stop_probe_{LANE}')
        self.echo = self.create_publisher(JointState, f'clean_stop_echo_{LANE}', 10)
        self.commands = DrainingSubscription(self, JointState, f'clean_stop_commands_{LANE}',
                                             self.on_command)
        self.create_timer(0.01, lambda: self.echo.publish(JointState()))

    def on_command(self, msg):
        sum(range(200))          # some work, so that a signal can land in the callback
        self.echo.publish(msg)

sys.exit(spin_nodes([Drainer], f'clean_stop_probe_{LANE}'))
'''
STOP_RUNS = 20
# probes stopped side by side, each on a lane (topic) of its own: 5 rounds of 4 stops. Most
# of a stop's time is the probe's start-up and discovery, which overlap; each stop still
# has its own stream, signal timing and exit code.
LANES = 4


def test_sigint_under_a_command_stream_stops_cleanly_every_time():
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    env = node_environment(domain_id=domain(4))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('clean_stop_streamer', context=context)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    lanes = [node.create_publisher(JointState, f'clean_stop_commands_{k}', qos)
             for k in range(LANES)]
    streaming = threading.Event()
    streaming.set()

    def stream():
        while streaming.is_set():
            for commands in lanes:
                commands.publish(JointState(name=['a'], position=[1.0]))
            time.sleep(0.001)

    def stop_one(run: int, lane: int) -> str | None:
        """Start a probe on `lane`, SIGINT it (twice on odd runs) under the stream; a
        failure's description, or None for a clean stop."""
        commands = lanes[lane]
        proc = start([sys.executable, '-c', DRAINING_NODE, str(lane)], env=env,
                     stdout=subprocess.PIPE)
        deadline = time.monotonic() + 60
        # until the node takes the stream (then its callbacks run when SIGINT comes)
        while commands.get_subscription_count() < 1 and proc.poll() is None:
            if time.monotonic() > deadline:
                proc.kill()
                return f'run {run}: the probe node never subscribed'
            time.sleep(0.02)
        time.sleep(0.2 + 0.05 * (run % 5))     # vary where in its work the signal lands
        proc.send_signal(signal.SIGINT)
        if run % 2:
            # a second one while it stops (Ctrl-C reaches the whole process group, then
            # bringup sends its own): still a clean stop
            time.sleep(0.01 * (run % 7))
            proc.send_signal(signal.SIGINT)
        output = proc.communicate(timeout=30)[0].decode(errors='replace')
        # the lane's next run must not count the old (dead) subscription as the new one
        while commands.get_subscription_count() > 0:
            if time.monotonic() > deadline + 30:
                return f'run {run}: the old subscription stayed'
            time.sleep(0.02)
        if proc.returncode != 0 or 'FATAL' in output or 'Traceback' in output:
            return f'run {run}: exit {proc.returncode}\n{output[-1500:]}'
        return None

    thread = threading.Thread(target=stream, daemon=True)
    thread.start()
    try:
        # a thread per lane, each running its lane's stops one after another
        with ThreadPoolExecutor(LANES) as pool:
            per_lane = pool.map(lambda lane: [stop_one(run, lane)
                                              for run in range(lane, STOP_RUNS, LANES)],
                                range(LANES))
            failures = [f for lane in per_lane for f in lane if f]
    finally:
        streaming.clear()
        thread.join(timeout=2)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert not failures, f'{len(failures)} of {STOP_RUNS} stops were not clean:\n' + \
        '\n'.join(failures)


def _draining_node(handler):
    """A node with a draining subscription (handler as given) and 5 commands waiting in it."""
    import time

    import rclpy
    from sensor_msgs.msg import JointState

    from cdpm_twin.nodes.draining import RECEIVE_QOS, DrainingSubscription
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('draining_shutdown_probe', context=context)
    drain = DrainingSubscription(node, JointState, 'draining_shutdown_commands', handler)
    commands = node.create_publisher(JointState, 'draining_shutdown_commands', RECEIVE_QOS)
    deadline = time.monotonic() + 10
    while commands.get_subscription_count() < 1:
        assert time.monotonic() < deadline, 'the subscription never matched'
        time.sleep(0.02)
    for _ in range(5):
        commands.publish(JointState())
    time.sleep(0.3)
    return context, node, drain


def test_a_draining_callback_while_the_context_shuts_down_does_not_raise():
    """Another executor (not node_runner's) may run the timer after the context is shut
    down: the handler's publish then fails, and that is no error of the node."""
    import rclpy
    from sensor_msgs.msg import JointState
    handled = []
    echo = []

    def handler(msg):
        handled.append(msg)
        echo[0].publish(msg)      # raises RCLError 'context is invalid' after shutdown

    context, node, drain = _draining_node(handler)
    echo.append(node.create_publisher(JointState, 'draining_shutdown_echo', 10))
    rclpy.shutdown(context=context)
    drain._on_timer()             # the timer callback, as the executor would call it
    assert len(handled) == 1      # it did run the handler, whose publish failed
    node.destroy_node()


def test_a_draining_callback_error_with_the_context_up_still_raises():
    import rclpy

    def handler(_msg):
        raise ValueError('a bug in the handler')

    context, node, drain = _draining_node(handler)
    try:
        with pytest.raises(ValueError, match='a bug in the handler'):
            drain._on_timer()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
