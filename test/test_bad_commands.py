"""Malformed commands, refused parameter changes, bad parameter files, a rogue publisher:
against the real kinematics_node and safety_monitor processes over DDS (no mocks).

Rejections: the kinematics node drops a malformed command (and counts it on /diagnostics) and
sends the monitor a notice on rejected_commands; the safety monitor publishes
'rejected: <reason>' on verdict (and validates pose_to_check and the notices themselves).
Nothing of a malformed command may reach approved_setpoints (checked by the recorder
process), and both nodes must go on approving good commands.
"""
import math
import subprocess
import time

import numpy as np

from cdpm_twin.model.manipulator import package_share_path
import pytest
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from sensor_msgs.msg import JointState

from cdpm_twin.model.pose import POSE_NAMES, quaternion_to_euler_xyz
from cdpm_twin.nodes.messages import (REJECTION_TOPIC, pose_joint_state, rejection_notice,
                                      stamp_text)
from cdpm_twin.nodes.processes import node_command, start
from live_helpers import (REPO_ROOT, Twin, node_env, params_path, read_log, status_values,
                          verdict_values)

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

GOOD_POSE = [5.0, 5.0, 4.5, 0.05, 0.0, 0.0, 2.5]
GOOD_STAMP = (3000, 8)
HALF = 0.5 * 0.1
GOOD_QUATERNION = (math.sin(HALF), 0.0, 0.0, math.cos(HALF))    # phi_x = 0.1 rad
GOOD_6DOF_POSITION = (5.0, 5.0, 4.0)
GOOD_6DOF_STAMP = (3001, 8)
BAD_CODE = 7
DOMAIN_ID = None   # the session's (conftest.py); test_nodes_live.py, which kills, has its own
# A SIGKILLed node stays in its domain's graph for the 20 s lease duration of Fast DDS: a stale
# monitor would look like a second publisher of approved_setpoints until then.
STALE_PUBLISHER_S = 25.0


def joint_state(stamp, **changes):
    msg = pose_joint_state(GOOD_POSE, stamp, 'world', pose_rate=np.zeros(7))
    for field, value in changes.items():
        if field == 'frame_id':
            msg.header.frame_id = value
        else:
            setattr(msg, field, value)
    return msg


def pose_stamped(stamp, q=GOOD_QUATERNION, frame='world', position=GOOD_6DOF_POSITION):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = position
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = q
    return msg


def serialized(msg) -> bytes:
    from cdpm_twin.bag_io.cdr import serialize
    return serialize(msg)


def wire_nul(msg, text):
    """The CDR bytes of msg with the 'X' in `text` (a frame id or name) made a NUL byte: rclpy
    cuts a NUL when it serialises, so a client that wants one on the wire writes bytes."""
    from cdpm_twin.bag_io.cdr import serialize
    return serialize(msg).replace(text.encode(), text.replace('X', '\0').encode())


# (id, topic, builder(stamp) -> message or CDR bytes, expected words of the reason)
BAD_COMMANDS = [
    # oversize: rejected before deserialisation (the byte bound), by the node and the monitor
    ('names_100k', 'pose_command', lambda s: joint_state(
        s, name=['x'] * 100_000, position=[], velocity=[]), 'bytes (at most 8192'),
    ('names_100k_to_check', 'pose_to_check', lambda s: joint_state(
        s, name=['x'] * 100_000, position=[], velocity=[]), 'bytes (at most 8192'),
    # a NUL on the wire, which deserialisation would cut to a valid 'world' / 's23'
    ('nul_frame', 'pose_command', lambda s: wire_nul(joint_state(s, frame_id='worldXevil'),
                                                     'worldXevil'),
     "header.frame_id 'world\\x00evil' contains a NUL byte"),
    ('nul_frame_6dof', 'pose_command_6dof', lambda s: wire_nul(
        pose_stamped(s, frame='worldXevil'), 'worldXevil'),
     "header.frame_id 'world\\x00evil' contains a NUL byte"),
    ('nul_frame_to_check', 'pose_to_check', lambda s: wire_nul(
        joint_state(s, frame_id='worldXevil'), 'worldXevil'),
     "header.frame_id 'world\\x00evil' contains a NUL byte"),
    ('nul_name', 'pose_command', lambda s: wire_nul(joint_state(
        s, name=['x', 'y', 'z', 'phi_x', 'phi_y', 'phi_z', 's23Xevil']), 's23Xevil'),
     "name 7 's23\\x00evil' contains a NUL byte"),
    # 10 MB: refused from its size alone, before anything is deserialised
    ('payload_10mb', 'pose_command', lambda s: serialized(joint_state(
        s, effort=[0.0] * 1_310_720)), 'bytes (at most 8192'),
    ('payload_10mb_to_check', 'pose_to_check', lambda s: serialized(joint_state(
        s, effort=[0.0] * 1_310_720)), 'bytes (at most 8192'),
    # truncated CDR: the names are intact, the arrays end early
    ('truncated_cdr', 'pose_command', lambda s: serialized(joint_state(s))[:-20],
     'does not deserialise as JointState'),
    ('truncated_cdr_to_check', 'pose_to_check', lambda s: serialized(joint_state(s))[:-20],
     'does not deserialise as JointState'),
    # garbage after a valid encapsulation header and stamp
    ('garbage_cdr', 'pose_to_check', lambda s: serialized(joint_state(s))[:12]
     + bytes(range(7, 250)), 'header.frame_id is not a terminated string'),
    ('nan', 'pose_command', lambda s: joint_state(
        s, position=[5.0, math.nan, 4.5, 0.0, 0.0, 0.0, 2.5]), "position of 'y' is nan"),
    ('inf', 'pose_command', lambda s: joint_state(
        s, position=[5.0, 5.0, 4.5, 0.0, 0.0, math.inf, 2.5]), "position of 'phi_z' is inf"),
    ('inf_velocity', 'pose_command', lambda s: joint_state(
        s, velocity=[0.0, 0.0, -math.inf, 0.0, 0.0, 0.0, 0.0]), "velocity of 'z' is -inf"),
    ('missing_name', 'pose_command', lambda s: joint_state(
        s, name=list(POSE_NAMES[:6]), position=GOOD_POSE[:6], velocity=[]),
     "missing name(s) 's23'"),
    ('extra_name', 'pose_command', lambda s: joint_state(
        s, name=list(POSE_NAMES) + ['w'], position=GOOD_POSE + [1.0], velocity=[]),
     "unknown name(s) 'w'"),
    ('duplicate_name', 'pose_command', lambda s: joint_state(
        s, name=['x', 'y', 'z', 'phi_x', 'phi_x', 'phi_z', 's23']), "duplicate name(s) 'phi_x'"),
    ('position_length', 'pose_command', lambda s: joint_state(s, position=GOOD_POSE[:5]),
     'position has 5 entries for 7 names'),
    ('velocity_length', 'pose_command', lambda s: joint_state(s, velocity=[0.0, 0.0]),
     'velocity has 2 entries for 7 names'),
    ('effort_given', 'pose_command', lambda s: joint_state(s, effort=[1.0] * 7),
     'effort must be empty'),
    ('wrong_frame', 'pose_command', lambda s: joint_state(s, frame_id='map'),
     "header.frame_id 'map' is not the configured frame 'world'"),
    ('empty_frame', 'pose_command', lambda s: joint_state(s, frame_id=''),
     'header.frame_id is empty'),
    ('non_unit_quaternion', 'pose_command_6dof', lambda s: pose_stamped(
        s, q=(0.0, 0.0, 0.1, 1.0)), 'not a unit quaternion: |q| = 1.00498756'),
    ('zero_quaternion', 'pose_command_6dof', lambda s: pose_stamped(s, q=(0.0, 0.0, 0.0, 0.0)),
     'not a unit quaternion: |q| = 0'),
    ('nan_6dof', 'pose_command_6dof', lambda s: pose_stamped(
        s, position=(5.0, 5.0, math.nan)), "pose of 'position.z' is nan"),
    ('wrong_frame_6dof', 'pose_command_6dof', lambda s: pose_stamped(s, frame='base_link'),
     "header.frame_id 'base_link' is not the configured frame"),
    # the monitor trusts no input, not even the kinematics node's
    ('bad_pose_to_check', 'pose_to_check', lambda s: joint_state(
        s, position=[5.0, 5.0, math.nan, 0.0, 0.0, 0.0, 2.5]), "position of 'z' is nan"),
    # nor a rejection notice that names a topic the kinematics node does not validate
    ('bad_rejection_notice', 'rejected_commands', lambda s: rejection_notice(
        'pose_to_check', s, 'forged', 'x'), "rejection notice: topic 'pose_to_check' is not one"),
    ('notice_without_reason', 'rejected_commands', lambda s: rejection_notice(
        'pose_command', s, '', 'x'), 'rejection notice: reason must be one printable line'),
]


def expected_commands():
    from cdpm_twin.analyses.redundancy import resolve_stroke
    from cdpm_twin.model.manipulator import thesis_manipulator
    from cdpm_twin.model.safety import load_thresholds
    good_6dof = list(GOOD_6DOF_POSITION) + list(quaternion_to_euler_xyz(
        np.array(GOOD_QUATERNION)))
    # the automatic stroke, within 0.05 m (params/kinematics_node.yaml) of the last command's
    choice = resolve_stroke(thesis_manipulator(), good_6dof, load_thresholds(
        package_share_path('params', 'safety_monitor.yaml')), previous_stroke=GOOD_POSE[6],
        max_stroke_step_m=0.05)
    good_6dof.append(choice.stroke)
    return {stamp_text(GOOD_STAMP): {'pose': GOOD_POSE, 'rate': [0.0] * 7},
            stamp_text(GOOD_6DOF_STAMP): {'pose': good_6dof, 'rate': None}}


@pytest.fixture(scope='module')
def twin(tmp_path_factory):
    twin = Twin(tmp_path_factory.mktemp('bad_commands'), expected_commands(), DOMAIN_ID)
    try:
        yield twin.start()
    finally:
        twin.close()


def publisher(twin, topic):
    if topic == REJECTION_TOPIC:
        if not hasattr(twin, 'notice_pub'):   # a forger of rejection notices
            from diagnostic_msgs.msg import DiagnosticStatus
            from live_helpers import wait_until
            from cdpm_twin.nodes.kinematics_node import REJECTION_QOS
            twin.notice_pub = twin.probe.node.create_publisher(DiagnosticStatus, topic,
                                                               REJECTION_QOS)
            wait_until(lambda: twin.notice_pub.get_subscription_count() >= 1, 10.0,
                       what='the monitor on rejected_commands')
        return twin.notice_pub
    return {'pose_command': twin.probe.pose_pub, 'pose_command_6dof': twin.probe.pose6_pub,
            'pose_to_check': twin.probe.check_pub}[topic]


@pytest.mark.parametrize('index', range(len(BAD_COMMANDS)),
                         ids=[case[0] for case in BAD_COMMANDS])
def test_bad_command_is_rejected_with_its_reason(twin, index):
    _, topic, build, expected = BAD_COMMANDS[index]
    stamp = (1000 + index, BAD_CODE)
    publisher(twin, topic).publish(build(stamp))
    verdict = twin.probe.wait_verdict(stamp_text(stamp), timeout=5.0)
    assert verdict.level == verdict.ERROR
    assert verdict.message.startswith('rejected: ')
    assert expected in verdict.message
    values = verdict_values(verdict)
    assert values['topic'] == topic and expected in values['reason']
    assert verdict.name == '/safety_monitor'
    twin.assert_alive()


def test_rejections_are_counted_and_nothing_is_approved(twin):
    count = {t: sum(1 for c in BAD_COMMANDS if c[1] == t)
             for t in ('pose_command', 'pose_command_6dof', 'pose_to_check', REJECTION_TOPIC)}
    since = time.monotonic()
    monitor = status_values(twin.probe.wait_status(
        '/safety_monitor: verdicts', lambda s: True, timeout=3.0, since=since))
    assert int(monitor['rejected']) == len(BAD_COMMANDS)
    for topic, n in count.items():
        assert int(monitor[f'rejected_{topic}']) == n
    kinematics = status_values(twin.probe.wait_status(
        '/kinematics_node: commands', lambda s: True, timeout=3.0, since=since))
    assert int(kinematics['dropped_pose_command']) == count['pose_command']
    assert int(kinematics['dropped_pose_command_6dof']) == count['pose_command_6dof']
    # one notice per command the kinematics node dropped, plus the forged ones
    assert int(monitor['rejection_notices']) == (
        count['pose_command'] + count['pose_command_6dof'] + count[REJECTION_TOPIC])
    assert int(monitor['rejection_notices_dropped']) == 0
    # no bad command produced a pose to check, candidates or an approval
    assert not [m for _, m in twin.probe.candidates if m.header.stamp.nanosec == BAD_CODE]
    assert not [m for _, m in twin.probe.clearances if m.header.stamp.nanosec == BAD_CODE]
    assert twin.approved(code=BAD_CODE) == []


def test_good_commands_still_approved_afterwards(twin):
    twin.probe.pose_pub.publish(joint_state(GOOD_STAMP))
    assert twin.probe.wait_verdict(stamp_text(GOOD_STAMP)).message == 'approved'
    twin.probe.pose6_pub.publish(pose_stamped(GOOD_6DOF_STAMP))
    assert twin.probe.wait_verdict(stamp_text(GOOD_6DOF_STAMP)).message == 'approved'
    deadline = time.monotonic() + 5.0
    while len(twin.approved(code=8)) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    rows = twin.approved(code=8)
    assert sorted(r['stamp'] for r in rows) == sorted(
        [stamp_text(GOOD_STAMP), stamp_text(GOOD_6DOF_STAMP)])
    assert all(r['ok'] for r in rows), rows
    twin.assert_alive()


def call(twin, service_type, name, request, timeout=5.0):
    client = twin.probe.node.create_client(service_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout), f'{name} not available'
        future = client.call_async(request)
        twin.probe.wait_for(future.done, timeout, f'reply of {name}')
        return future.result()
    finally:
        twin.probe.node.destroy_client(client)


def double(name, value):
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                     double_value=value))


def test_threshold_change_is_refused(twin):
    request = SetParameters.Request(parameters=[
        double('sigma_min_threshold', 0.5), double('clearance_min_m', 0.2),
        double('force_closure_margin_min', 0.0)])
    results = call(twin, SetParameters, '/safety_monitor/set_parameters', request).results
    assert len(results) == 3
    for result in results:
        assert not result.successful
        assert 'read-only' in result.reason
    values = call(twin, GetParameters, '/safety_monitor/get_parameters',
                  GetParameters.Request(names=['sigma_min_threshold'])).values
    assert values[0].double_value == 0.001


def test_kinematics_default_stroke_is_settable_within_its_range(twin):
    ok = call(twin, SetParameters, '/kinematics_node/set_parameters',
              SetParameters.Request(parameters=[double('default_stroke_m', 2.5)])).results[0]
    assert ok.successful
    out = call(twin, SetParameters, '/kinematics_node/set_parameters',
               SetParameters.Request(parameters=[double('default_stroke_m', 9.0)])).results[0]
    assert not out.successful and 'out of range' in out.reason
    frame = call(twin, SetParameters, '/kinematics_node/set_parameters', SetParameters.Request(
        parameters=[Parameter(name='frame_id', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value='map'))])).results[0]
    assert not frame.successful and 'read-only' in frame.reason


def test_second_publisher_on_approved_setpoints_is_reported(twin):
    name = '/safety_monitor: approved_setpoints publishers'
    rogue = twin.probe.node.create_publisher(JointState, 'approved_setpoints', 10)
    try:
        status = twin.probe.wait_status(name, lambda s: s.level == s.ERROR, timeout=5.0,
                                        since=time.monotonic())
        assert twin.probe.node.get_name() in status.message
    finally:
        twin.probe.node.destroy_publisher(rogue)
    twin.probe.wait_status(name, lambda s: s.level == s.OK, timeout=STALE_PUBLISHER_S,
                           since=time.monotonic())
    assert 'another publisher on /approved_setpoints' in read_log(twin.monitor)


BAD_PARAMETERS = [
    ('manipulator_file', 'manipulator_file: /nonexistent/manipulator.yaml', 'cannot read'),
    ('bad_manipulator_key', 'manipulator_file: {bad_manipulator}', "'tension_maxx'"),
    ('sigma_min_threshold', 'sigma_min_threshold: .nan', 'must be finite'),
    ('sigma_min_treshold', 'sigma_min_treshold: 0.01', 'unknown'),
    ('clearance_min_m', 'clearance_min_m: -0.5', 'out of range'),
]


def test_bad_parameter_file_stops_the_monitor(tmp_path):
    text = open(params_path('thesis_manipulator.yaml'), encoding='utf-8').read()
    bad_manipulator = tmp_path / 'bad_manipulator.yaml'
    bad_manipulator.write_text(text.replace('tension_max:', 'tension_maxx:'))
    procs = []
    for key, line, _ in BAD_PARAMETERS:
        path = tmp_path / f'{key}.yaml'
        path.write_text('safety_monitor:\n  ros__parameters:\n    '
                        + line.format(bad_manipulator=bad_manipulator) + '\n')
        procs.append(start(node_command('safety_monitor', str(path)), cwd=REPO_ROOT,
                           env=node_env(DOMAIN_ID), stdout=subprocess.PIPE, text=True))
    for (key, _, words), proc in zip(BAD_PARAMETERS, procs):
        output, _ = proc.communicate(timeout=30)
        assert proc.returncode not in (0, None), output
        shown = 'tension_maxx' if key == 'bad_manipulator_key' else key
        assert f"'{shown}'" in output and words in output, output
        assert 'Traceback' not in output, output


def test_bad_parameter_file_stops_the_twin_container(tmp_path):
    """Composed (nodes/twin_container.py), a bad key in either node's file stops the process
    with exit code 2 and a message that names the key, as each node does alone."""
    monitor = tmp_path / 'safety_monitor.yaml'
    monitor.write_text('safety_monitor:\n  ros__parameters:\n    sigma_min_threshold: .nan\n')
    kinematics = tmp_path / 'kinematics_node.yaml'
    kinematics.write_text('kinematics_node:\n  ros__parameters:\n    stroke_resolution: bogus\n')
    cases = [(params_path('kinematics_node.yaml'), monitor, "'sigma_min_threshold'"),
             (kinematics, params_path('safety_monitor.yaml'), "'stroke_resolution'")]
    procs = [start(node_command('twin_container', [str(kin), str(mon)]), cwd=REPO_ROOT,
                   env=node_env(DOMAIN_ID), stdout=subprocess.PIPE, text=True)
             for kin, mon, _ in cases]
    for (_, _, key), proc in zip(cases, procs):
        output, _ = proc.communicate(timeout=60)
        assert proc.returncode == 2, output
        assert key in output and '[twin_container] start-up failed' in output, output
        assert 'Traceback' not in output, output
