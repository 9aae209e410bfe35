"""Live tests of the reference winch driver (cdpm_twin/nodes/winch_driver.py): real processes
over DDS, no mocks. The safety monitor and the driver run as processes; the test process's
node sends pose_to_check to the monitor, records approved_setpoints, the driver's output and
its /diagnostics, and plays the rogue publisher.

1. the output follows the approved setpoints; after `kill -9` of the monitor it holds (zero
   velocity, the last accepted positions) within gate_timeout_s + one control period;
2. a rogue publisher on approved_setpoints that lives ~30 ms: none of its positions is ever
   output, it is counted and reported, and the driver follows the monitor again afterwards;
3. before any gate_state (no monitor): no output, holding, and /diagnostics says why;
plus, in-process (the driver node in the test process, real DDS, its executor held by the
test): a rogue that is gone before its message is taken (the count and the graph are clean
again by then) is not followed; and a bad parameter stops start-up (exit 2, the key named).
"""
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from cdpm_twin.model.actuators import centre_pose
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.nodes.bringup import node_command
from cdpm_twin.nodes.messages import actuator_names, pose_joint_state
from live_helpers import (REPO_ROOT, ProbeNode, node_env, params_path, read_log, spawn_node,
                          stop_process, wait_until)
from domains import domain

pytestmark = pytest.mark.ros

MANIP = thesis_manipulator()
NAMES = list(actuator_names(MANIP.cable_count))
START_POSE = centre_pose(MANIP)                 # (5, 5, 4.5, 0, 0, 0, 3)
GATE_TIMEOUT_S = 0.25
CONTROL_RATE_HZ = 100.0
PERIOD_S = 1.0 / CONTROL_RATE_HZ
# the promised bound is gate_timeout_s + one control period, counted from the last gate_state
# (at most GATE_STATE_PERIOD_S before the kill); slack for delivery to the test on 2 shared
# cores
HOLD_SLACK_S = 0.15
COMMAND_PERIOD_S = 0.02
# a slow move along x: 0.1 m/s, well within the rate limits
POSE_RATE = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
STATUS_NAME = '/winch_driver'
DOMAIN_ID = domain(15)
ROGUE_DOMAIN_ID = domain(16)
ALONE_DOMAIN_ID = domain(17)
INPROCESS_DOMAIN_ID = domain(18)
CHAIN_DOMAIN_ID = domain(19)


def status_values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


class DriverProbe(ProbeNode):
    """The test's node: sends pose_to_check, records approved_setpoints, the driver's output
    (actuator_commands) and its /diagnostics, each with the monotonic time of arrival."""

    def __init__(self, domain_id: int, name: str = 'driver_probe'):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                              reliability=ReliabilityPolicy.RELIABLE)
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                          reliability=ReliabilityPolicy.RELIABLE)
        super().__init__(f'{name}_{os.getpid()}', domain_id)
        self.outputs, self.approved, self.statuses, self.gates = [], [], [], []
        self.check_pub = self.node.create_publisher(JointState, 'pose_to_check', self.qos)
        self.node.create_subscription(JointState, 'actuator_commands',
                                      self._store(self.outputs), deep)
        self.node.create_subscription(JointState, 'approved_setpoints',
                                      self._store(self.approved), deep)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      deep)
        from diagnostic_msgs.msg import DiagnosticStatus

        from cdpm_twin.nodes.gate_state import GATE_STATE_QOS
        self.node.create_subscription(DiagnosticStatus, 'gate_state', self._store(self.gates),
                                      GATE_STATE_QOS)
        self.start_spinning()

    def _on_diagnostics(self, array):
        now = time.monotonic()
        with self.lock:
            for status in array.status:
                if status.name == STATUS_NAME:
                    self.statuses.append((now, status))

    def snapshot(self, which):
        with self.lock:
            return list(getattr(self, which))

    def last_status(self):
        statuses = self.snapshot('statuses')
        return statuses[-1][1] if statuses else None

    def wait_status(self, predicate, timeout, what, since=0.0):
        def found():
            for t, status in reversed(self.snapshot('statuses')):
                if t >= since and predicate(status):
                    return status
            return None
        return wait_until(found, timeout, what=what)


def pose_at(k: int) -> np.ndarray:
    return START_POSE + k * COMMAND_PERIOD_S * POSE_RATE


def stamp_of(k: int) -> tuple[int, int]:
    ns = 100 * 10**9 + k * int(COMMAND_PERIOD_S * 1e9)
    return divmod(ns, 10**9)


class Commander:
    """Sends pose_to_check every COMMAND_PERIOD_S (stamps and rates consistent with it) from a
    thread, from command `first` on, until stopped."""

    def __init__(self, probe: DriverProbe, first: int = 1):
        self.probe, self.k = probe, first
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        next_time = time.monotonic()
        while not self.stop_event.is_set():
            self.probe.check_pub.publish(pose_joint_state(pose_at(self.k), stamp_of(self.k),
                                                          'world', POSE_RATE))
            self.k += 1
            next_time += COMMAND_PERIOD_S
            time.sleep(max(0.0, next_time - time.monotonic()))

    def stop(self):
        self.stop_event.set()
        self.thread.join(timeout=2.0)


def start_monitor(tmp_path, domain_id):
    initial = '[' + ','.join(repr(float(v)) for v in START_POSE) + ']'
    return spawn_node('safety_monitor', params_path('safety_monitor.yaml'),
                      str(tmp_path / 'monitor.log'), domain_id,
                      ['-p', f'state_file:={tmp_path / "monitor_state.json"}',
                       '-p', f'initial_pose:={initial}'])


def start_driver(tmp_path, domain_id):
    return spawn_node('winch_driver', None, str(tmp_path / 'driver.log'), domain_id,
                      ['-p', f'gate_timeout_s:={GATE_TIMEOUT_S}',
                       '-p', f'control_rate_hz:={CONTROL_RATE_HZ}'])


def assert_alive(*procs):
    for proc in procs:
        if proc.poll() is not None:
            raise AssertionError(f'exited with {proc.returncode}:\n{read_log(proc)}')


def is_zero(values) -> bool:
    return len(values) == len(NAMES) and all(v == 0.0 for v in values)


def approved_positions(probe) -> list[tuple]:
    return [tuple(m.position) for _, m in probe.snapshot('approved')]


def start_following(tmp_path, domain_id):
    """Monitor, driver and probe; commands streaming until the driver's output follows."""
    monitor = start_monitor(tmp_path, domain_id)
    driver = start_driver(tmp_path, domain_id)
    probe = DriverProbe(domain_id)
    try:
        wait_until(lambda: probe.check_pub.get_subscription_count() >= 1, 30.0,
                   what='the monitor to subscribe pose_to_check')
        probe.wait_status(lambda s: status_values(s)['state'] == 'following', 60.0,
                          'the driver to follow (gate_state from the monitor)')
        commander = Commander(probe)
        wait_until(lambda: len(probe.snapshot('outputs')) >= 20, 30.0,
                   what='the driver to output approved setpoints')
        assert_alive(monitor, driver)
    except BaseException:
        probe.close()
        for proc in (monitor, driver):
            stop_process(proc)
        print(read_log(monitor)[-3000:], read_log(driver)[-3000:])
        raise
    return monitor, driver, probe, commander


def test_follows_approved_setpoints_and_holds_when_the_monitor_is_killed(tmp_path):
    monitor, driver, probe, commander = start_following(tmp_path, DOMAIN_ID)
    try:
        time.sleep(0.5)                          # a stretch of following
        assert not is_zero(probe.snapshot('outputs')[-1][1].velocity), \
            'the stream is moving: the driver outputs the approved velocity'
        t_kill = time.monotonic()
        monitor.send_signal(signal.SIGKILL)
        monitor.wait()
        time.sleep(GATE_TIMEOUT_S + 0.6)
        commander.stop()
        outputs = probe.snapshot('outputs')
        approved = approved_positions(probe)
        # every output is an approved setpoint's positions, exactly
        assert all(tuple(m.position) in approved for _, m in outputs)
        before = [(t, m) for t, m in outputs if t < t_kill]
        after = [(t, m) for t, m in outputs if t >= t_kill]
        assert len(before) >= 40 and len(after) >= 30
        first_hold = next(i for i, (_, m) in enumerate(after) if is_zero(m.velocity))
        hold_time = after[first_hold][0] - t_kill
        last_gate = max(t for t, _ in probe.snapshot('gates') if t < t_kill)
        since_gate = after[first_hold][0] - last_gate
        print(f'\nhold after kill -9: {hold_time * 1e3:.1f} ms; after the last gate_state '
              f'(received {(t_kill - last_gate) * 1e3:.1f} ms before the kill): '
              f'{since_gate * 1e3:.1f} ms (bound gate_timeout_s {GATE_TIMEOUT_S * 1e3:.0f} ms '
              f'+ one period {PERIOD_S * 1e3:.0f} ms)')
        assert hold_time <= GATE_TIMEOUT_S + PERIOD_S + HOLD_SLACK_S
        assert GATE_TIMEOUT_S - 0.05 <= since_gate <= GATE_TIMEOUT_S + PERIOD_S + HOLD_SLACK_S
        last_accepted = tuple(after[first_hold - 1][1].position) if first_hold else \
            tuple(before[-1][1].position)
        held = after[first_hold:]
        # positions = the last accepted, velocity zero, from then on
        assert all(tuple(m.position) == last_accepted and is_zero(m.velocity)
                   for _, m in held)
        assert all(not is_zero(m.velocity) for _, m in after[:first_hold])
        status = probe.wait_status(lambda s: status_values(s)['state'] == 'holding', 2.0,
                                   'the driver to report the hold', since=t_kill)
        assert 'gate_state stale' in status.message, status.message
        values = status_values(status)
        assert int(values['holds']) >= 1 and int(values['accepted']) >= 20
        assert float(values['gate_state_age_s']) > GATE_TIMEOUT_S
        assert len(values['announced_gid']) == 32, values['announced_gid']
        print(f"driver: accepted {values['accepted']}, graph check mean "
              f"{values['graph_check_mean_us']} us, max {values['graph_check_max_us']} us over "
              f"{values['graph_refreshes']} refreshes")
        assert_alive(driver)
    finally:
        commander.stop()
        probe.close()
        stop_process(monitor)
        assert stop_process(driver) == 0, read_log(driver)[-3000:]


def test_a_short_lived_rogue_publisher_is_never_followed(tmp_path):
    from sensor_msgs.msg import JointState

    monitor, driver, probe, commander = start_following(tmp_path, ROGUE_DOMAIN_ID)
    try:
        import rclpy
        rogue_node = rclpy.create_node(f'rogue_{os.getpid()}', context=probe.context)
        far = [p + 1.0 for p in probe.snapshot('approved')[-1][1].position]
        rogue_msg = JointState(name=NAMES, position=far, velocity=[0.5] * len(NAMES))
        rogue_msg.header.frame_id = 'world'
        subscribers = probe.node.count_subscribers('approved_setpoints')   # driver + probe
        assert subscribers >= 2
        t0 = time.monotonic()
        rogue = rogue_node.create_publisher(JointState, 'approved_setpoints', probe.qos)
        wait_until(lambda: rogue.get_subscription_count() >= subscribers, 5.0, period=0.001,
                   what='the rogue to match the driver')
        rogue.publish(rogue_msg)
        time.sleep(max(0.0, 0.03 - (time.monotonic() - t0)))
        rogue_node.destroy_publisher(rogue)
        lifetime = time.monotonic() - t0
        rogue_node.destroy_node()
        t_gone = time.monotonic()
        # afterwards the driver follows the monitor again
        status = probe.wait_status(
            lambda s: status_values(s)['state'] == 'following'
            and int(status_values(s)['ignored_foreign_publisher']) >= 1, 10.0,
            'the driver to follow again, the rogue counted', since=t_gone)
        n_after = len(probe.snapshot('outputs'))
        wait_until(lambda: len(probe.snapshot('outputs')) >= n_after + 20, 5.0,
                   what='more output')
        commander.stop()
        outputs = probe.snapshot('outputs')
        print(f'\nrogue lived {lifetime * 1e3:.1f} ms; driver: {status.message}; '
              f"ignored_foreign_publisher {status_values(status)['ignored_foreign_publisher']}")
        # the rogue's message was delivered (the probe got it too) ...
        assert any(list(m.position) == far for _, m in probe.snapshot('approved'))
        # ... and no output ever came near its positions
        worst = min(float(np.max(np.abs(np.array(m.position) - far))) for _, m in outputs)
        assert worst > 0.5, worst
        approved = [p for p in approved_positions(probe) if list(p) != far]
        assert all(tuple(m.position) in approved for _, m in outputs)
        # reported: counted, and the finding named
        assert 'publisher' in status_values(status)['last_foreign_publisher']
        assert int(status_values(status)['ignored_foreign_publisher']) >= 1
        # following again: outputs after the rogue are new approved setpoints
        later = [tuple(m.position) for t, m in outputs if t > status_time(probe, status)]
        assert len(set(later)) >= 5
        assert "approved_setpoints: " in read_log(driver)
        assert_alive(monitor, driver)
    finally:
        commander.stop()
        probe.close()
        stop_process(monitor)
        assert stop_process(driver) == 0, read_log(driver)[-3000:]


def test_chain_command_gate_driver_sim_robot(tmp_path):
    """monitor -> driver -> sim_robot (setpoints_topic:=actuator_commands): the robot ends
    exactly at the last approved positions, and it moves only while the driver outputs."""
    from rclpy.qos import qos_profile_system_default
    from sensor_msgs.msg import JointState

    sim = spawn_node('sim_robot', params_path('sim_robot.yaml'), str(tmp_path / 'sim.log'),
                     CHAIN_DOMAIN_ID, ['-p', 'setpoints_topic:=actuator_commands'])
    monitor = driver = probe = commander = None
    try:
        monitor, driver, probe, commander = start_following(tmp_path, CHAIN_DOMAIN_ID)
        measured = []
        probe.node.create_subscription(JointState, 'measured_joint_states',
                                       lambda m: measured.append(np.array(m.position)),
                                       qos_profile_system_default)
        time.sleep(0.5)
        commander.stop()
        # the monitor's stream goes stale: its explicit hold, followed by the driver
        wait_until(lambda: probe.snapshot('approved')
                   and is_zero(probe.snapshot('approved')[-1][1].velocity), 5.0,
                   what="the monitor's hold")
        last = np.array(probe.snapshot('approved')[-1][1].position)
        wait_until(lambda: measured and np.array_equal(measured[-1], last), 10.0,
                   what='the robot to reach the last approved positions')
        assert np.array_equal(measured[-1], last)
        assert float(np.max(np.abs(last - measured[0]))) > 0.01     # it did move
        assert 'following /actuator_commands' in read_log(sim)
        assert_alive(monitor, driver, sim)
    finally:
        if commander is not None:
            commander.stop()
        if probe is not None:
            probe.close()
        for proc in (monitor, driver):
            if proc is not None:
                stop_process(proc)
        assert stop_process(sim) == 0, read_log(sim)[-3000:]


def status_time(probe, status) -> float:
    return next(t for t, s in probe.snapshot('statuses') if s is status)


def test_without_gate_state_nothing_is_output(tmp_path):
    from diagnostic_msgs.msg import DiagnosticStatus
    driver = start_driver(tmp_path, ALONE_DOMAIN_ID)
    probe = DriverProbe(ALONE_DOMAIN_ID)
    try:
        status = probe.wait_status(lambda s: True, 30.0, 'a driver status')
        t0 = time.monotonic()
        time.sleep(1.0)                    # 100 control periods
        assert_alive(driver)
        assert probe.snapshot('outputs') == []
        status = probe.last_status()
        values = status_values(status)
        assert status.level == DiagnosticStatus.WARN and values['state'] == 'holding'
        assert 'no gate_state yet (unknown means hold)' in status.message
        assert 'no setpoint accepted yet: publishing nothing' in status.message
        assert values['has_setpoint'] == 'false' and values['published'] == '0'
        # the driver's output publisher is matched with the probe: "nothing" is not a lost
        # message
        assert probe.node.count_publishers('actuator_commands') == 1
        assert probe.snapshot('statuses')[-1][0] > t0
        assert 'holding (no setpoint accepted yet: publishing nothing)' in read_log(driver)
    finally:
        probe.close()
        assert stop_process(driver) == 0, read_log(driver)[-3000:]


@pytest.mark.timing_free     # starts nodes; no figure depends on CPU headroom
@pytest.mark.parametrize('args, key', [
    (['-p', 'gate_timeout_s:=0.0'], 'gate_timeout_s'),
    (['-p', 'gate_timeout_s:=nan'], 'gate_timeout_s'),
    (['-p', 'control_rate_hz:=100'], 'control_rate_hz'),
    (['-p', 'control_rate_hz:=5000.0'], 'control_rate_hz'),
    (['-p', 'output_topic:=approved_setpoints'], 'output_topic'),
    (['-p', "approved_topic:=''"], 'approved_topic'),
    (['-p', 'approved_topic:=bad//name'], 'approved_topic'),
    (['-p', 'gate_timout_s:=0.3'], 'gate_timout_s'),
])
def test_a_bad_parameter_stops_start_up_naming_the_key(args, key):
    out = subprocess.run(node_command('winch_driver') + args, cwd=REPO_ROOT,
                         env=node_env(ALONE_DOMAIN_ID), capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and f"parameter '{key}'" in lines[0], out.stderr
    assert 'Traceback' not in out.stderr


# -- in-process: the driver node in the test process, its executor held by the test ---------
class Spinner:
    """Spins the driver's EventsExecutor (as node_runner does) until paused."""

    def __init__(self, executor):
        self.executor, self.run = executor, threading.Event()
        self.run.set()
        self.done = False
        self.idle = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        import rclpy
        never = rclpy.Future()
        while not self.done:
            if not self.run.is_set():
                self.idle.set()
                self.run.wait(0.05)
                continue
            self.idle.clear()
            self.executor.spin_until_future_complete(never, timeout_sec=0.02)

    def pause(self):
        self.run.clear()
        wait_until(self.idle.is_set, 5.0, what='the executor to pause')

    def resume(self):
        self.run.set()

    def stop(self):
        self.done = True
        self.run.set()
        self.thread.join(timeout=5.0)


def test_a_rogue_gone_before_its_message_is_taken_is_not_followed():
    """The driver's executor is held while a rogue matches, publishes and is destroyed; when
    it runs again the matched count is 1 and the graph shows only the announced publisher, so
    only the cumulative match count can tell that the message came from someone else."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState

    from cdpm_twin.nodes import gate_state
    from cdpm_twin.nodes.winch_driver import STREAM_QOS as DRIVER_QOS, WinchDriver

    driver_ctx, gate_ctx = Context(), Context()
    rclpy.init(context=driver_ctx, domain_id=INPROCESS_DOMAIN_ID)
    rclpy.init(context=gate_ctx, domain_id=INPROCESS_DOMAIN_ID)
    driver = WinchDriver(context=driver_ctx)
    executor = EventsExecutor(context=driver_ctx)
    executor.add_node(driver)
    spinner = Spinner(executor)
    # the legitimate side: a gate_state publisher announcing its approved_setpoints publisher
    gate_node = rclpy.create_node('fake_monitor', context=gate_ctx)
    approved_pub = gate_node.create_publisher(JointState, 'approved_setpoints', DRIVER_QOS)
    gate_pub = gate_node.create_publisher(DiagnosticStatus, gate_state.GATE_STATE_TOPIC,
                                          gate_state.GATE_STATE_QOS)
    rogue_node = rclpy.create_node('rogue', context=gate_ctx)
    outputs = []
    stoppers = []
    lock = threading.Lock()

    def on_output(msg):
        with lock:
            outputs.append(msg)
    gate_node.create_subscription(JointState, 'actuator_commands', on_output, DRIVER_QOS)
    gate_exec = SingleThreadedExecutor(context=gate_ctx)
    gate_exec.add_node(gate_node)
    gate_exec.add_node(rogue_node)
    gate_thread = threading.Thread(target=lambda: _spin_quietly(gate_exec), daemon=True)
    gate_thread.start()
    try:
        gid = wait_until(lambda: next((gate_state.gid_hex(i.endpoint_gid) for i in
                                       gate_node.get_publishers_info_by_topic(
                                           '/approved_setpoints')
                                       if i.node_name == 'fake_monitor'), None), 10.0,
                         what='own GID')
        sequence = [0]
        stop = threading.Event()

        def gate_loop():                       # gate_state at 20 Hz, as the monitor
            while not stop.is_set():
                sequence[0] += 1
                gate_pub.publish(gate_state.gate_state_message(
                    '/fake_monitor', 'test', gate_state.ACTIVE, '', sequence[0], 0, '',
                    False, gid))
                time.sleep(gate_state.GATE_STATE_PERIOD_S)
        gate_thread2 = threading.Thread(target=gate_loop, daemon=True)
        stoppers.append(lambda: (stop.set(), gate_thread2.join(timeout=2.0)))
        gate_thread2.start()
        legit = [float(v) for v in range(1, len(NAMES) + 1)]
        wait_until(lambda: approved_pub.get_subscription_count() >= 1, 10.0, what='match')
        sub = driver._approved.subscription

        def publish_until_followed(positions):
            def followed():
                approved_pub.publish(JointState(name=NAMES, position=positions))
                with lock:
                    return bool(outputs) and list(outputs[-1].position) == positions
            wait_until(followed, 10.0, period=0.05, what=f'the driver to follow {positions}')
        publish_until_followed(legit)
        spinner.pause()
        rogue = rogue_node.create_publisher(JointState, 'approved_setpoints', DRIVER_QOS)
        wait_until(lambda: rogue.get_subscription_count() >= 1, 5.0, period=0.001,
                   what='the rogue to match')
        far = [v + 10.0 for v in legit]
        rogue.publish(JointState(name=NAMES, position=far))
        time.sleep(0.03)
        rogue_node.destroy_publisher(rogue)
        # what a check of the count and the graph alone would see once the executor runs:
        wait_until(lambda: sub.get_publisher_count() == 1, 5.0, period=0.005,
                   what='the rogue to be unmatched')
        wait_until(lambda: len(driver.get_publishers_info_by_topic('/approved_setpoints')) == 1,
                   5.0, period=0.005, what='the rogue to leave the graph')
        with lock:
            n_before = len(outputs)
        spinner.resume()
        second = [v + 0.01 for v in legit]
        publish_until_followed(second)
        with lock:
            after = list(outputs[n_before:])
        assert after and all(list(m.position) != far for m in after)
        assert all(float(np.max(np.abs(np.array(m.position) - far))) > 5.0 for m in after)
        counts = driver._counts
        print(f"\nin-process: ignored_foreign_publisher {counts['ignored_foreign_publisher']}, "
              f"verifications {counts['verifications']}, matches {driver._approved.total}")
        assert counts['ignored_foreign_publisher'] >= 1
        assert driver._approved.total >= 2
    finally:
        for stopper in stoppers:
            stopper()
        spinner.stop()
        executor.shutdown()
        driver.destroy_node()
        gate_exec.shutdown(timeout_sec=1.0)
        rogue_node.destroy_node()
        gate_node.destroy_node()
        rclpy.try_shutdown(context=gate_ctx)
        rclpy.try_shutdown(context=driver_ctx)


def _spin_quietly(executor):
    try:
        executor.spin()
    except Exception:  # noqa: BLE001 - shutting down
        pass
