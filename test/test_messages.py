"""Unit tests of cdpm_twin.nodes.messages: command parsing and validation, setpoint messages."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from hypothesis import given, settings
from hypothesis import strategies as st

from cdpm_twin.model.pose import POSE_NAMES, quaternion_to_euler_xyz
from cdpm_twin.nodes.messages import (QUATERNION_UNIT_TOLERANCE, MalformedCommand,
                                      actuator_names, parse_pose_joint_state,
                                      parse_pose_stamped, parse_setpoints, pose_joint_state,
                                      pose_message, setpoint_message, stamp_text)

POSE = np.array([5.0, 5.0, 5.0, 0.1, -0.2, 0.3, 3.0])
RATE = np.array([0.1, 0.0, -0.1, 0.01, 0.02, 0.03, 0.05])


def command(**changes):
    msg = pose_joint_state(POSE, (7, 42), 'world', RATE)
    for field, value in changes.items():
        if field == 'frame_id':
            msg.header.frame_id = value
        else:
            setattr(msg, field, value)
    return msg


def reason(msg, frame='world'):
    with pytest.raises(MalformedCommand) as info:
        parse_pose_joint_state(msg, frame)
    return info.value.reason


@given(st.permutations(POSE_NAMES))
@settings(max_examples=30, deadline=None)
def test_any_name_order_gives_the_same_pose(names):
    parsed = parse_pose_joint_state(pose_joint_state(POSE, (1, 2), 'world', RATE, names), 'world')
    np.testing.assert_array_equal(parsed.pose, POSE)
    np.testing.assert_array_equal(parsed.pose_rate, RATE)
    assert parsed.stamp == (1, 2) and parsed.frame_id == 'world'


def test_velocity_is_optional():
    parsed = parse_pose_joint_state(pose_joint_state(POSE, (1, 2)), 'world')
    assert parsed.pose_rate is None


@pytest.mark.parametrize('changes, expected', [
    ({'frame_id': ''}, "header.frame_id is empty (expected 'world')"),
    ({'frame_id': 'map'}, "header.frame_id 'map' is not the configured frame 'world'"),
    ({'frame_id': '/world'}, "'/world' is not the configured frame"),
    ({'name': ['x', 'y', 'z', 'phi_x', 'phi_y', 'phi_z']}, "missing name(s) 's23'"),
    ({'name': list(POSE_NAMES) + ['w']}, "unknown name(s) 'w'"),
    ({'name': ['x', 'x', 'z', 'phi_x', 'phi_y', 'phi_z', 's23']}, "duplicate name(s) 'x'"),
    ({'name': ['X', 'y', 'z', 'phi_x', 'phi_y', 'phi_z', 's23']}, "unknown name(s) 'X'"),
    ({'position': [1.0] * 6}, 'position has 6 entries for 7 names'),
    ({'velocity': [0.0] * 3}, 'velocity has 3 entries for 7 names'),
    ({'effort': [0.0] * 7}, 'effort must be empty, has 7 entries'),
    ({'position': [5.0, 5.0, math.nan, 0.0, 0.0, 0.0, 3.0]}, "position of 'z' is nan"),
    ({'position': [5.0, 5.0, 5.0, 0.0, 0.0, 0.0, math.inf]}, "position of 's23' is inf"),
    ({'velocity': [0.0, -math.inf, 0.0, 0.0, 0.0, 0.0, 0.0]}, "velocity of 'y' is -inf"),
])
def test_malformed_joint_state_is_rejected_with_its_reason(changes, expected):
    assert expected in reason(command(**changes))


def test_first_problem_is_the_reason():
    # wrong frame and missing names: the frame is checked first
    msg = command(frame_id='map', name=['x'])
    assert 'frame' in reason(msg)


def test_stamp_nanosec_out_of_range_is_rejected():
    msg = command()
    msg.header.stamp.nanosec = 1_000_000_000
    assert 'nanosec' in reason(msg)


def pose_stamped(q=(0.0, 0.0, 0.0, 1.0), frame='world', position=(5.0, 5.0, 4.0)):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 4
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = position
    (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
     msg.pose.orientation.w) = q
    return msg


def test_pose_stamped_gives_euler_angles_and_the_stroke():
    half = 0.5 * math.pi / 8
    q = (math.sin(half), 0.0, 0.0, math.cos(half))        # phi_x = pi/8
    parsed = parse_pose_stamped(pose_stamped(q), 'world', 2.5)
    np.testing.assert_allclose(parsed.pose, [5, 5, 4, math.pi / 8, 0, 0, 2.5], atol=1e-15)
    assert parsed.pose_rate is None and parsed.stamp == (3, 4)
    np.testing.assert_array_equal(parsed.pose[3:6], quaternion_to_euler_xyz(np.array(q)))


@pytest.mark.parametrize('q, ok', [
    ((0.0, 0.0, 0.0, 1.0 + 0.9 * QUATERNION_UNIT_TOLERANCE), True),
    ((0.0, 0.0, 0.0, 1.0 + 2 * QUATERNION_UNIT_TOLERANCE), False),
    ((0.0, 0.0, 0.0, 0.0), False),
    ((0.5, 0.5, 0.5, 0.5), True),
    ((1.0, 1.0, 0.0, 0.0), False),
])
def test_quaternion_must_be_unit(q, ok):
    if ok:
        parse_pose_stamped(pose_stamped(q), 'world', 3.0)
    else:
        with pytest.raises(MalformedCommand, match='not a unit quaternion'):
            parse_pose_stamped(pose_stamped(q), 'world', 3.0)


@pytest.mark.parametrize('msg, expected', [
    (pose_stamped(frame='base'), "'base' is not the configured frame"),
    (pose_stamped(frame=''), 'frame_id is empty'),
    (pose_stamped(q=(0.0, 0.0, math.nan, 1.0)), "pose of 'orientation.z' is nan"),
    (pose_stamped(position=(5.0, math.inf, 4.0)), "pose of 'position.y' is inf"),
])
def test_malformed_pose_stamped_is_rejected(msg, expected):
    with pytest.raises(MalformedCommand) as info:
        parse_pose_stamped(msg, 'world', 3.0)
    assert expected in info.value.reason


def test_pose_message_round_trips():
    parsed = parse_pose_joint_state(command(), 'world')
    again = parse_pose_joint_state(pose_message(parsed), 'world')
    np.testing.assert_array_equal(again.pose, POSE)
    np.testing.assert_array_equal(again.pose_rate, RATE)
    assert again.stamp == (7, 42)
    assert list(pose_message(parsed).name) == list(POSE_NAMES)


def test_setpoint_message_layout_and_round_trip():
    positions = np.arange(9) + 0.5
    rates = np.linspace(-1, 1, 9)
    efforts = np.append(np.full(8, 100.0), np.nan)
    parsed = parse_pose_joint_state(command(), 'world')
    msg = setpoint_message(parsed.stamp_msg(), 'world', positions, rates, efforts)
    assert list(msg.name) == [f'winch_{i}' for i in range(1, 9)] + ['prismatic']
    assert msg.header.frame_id == 'world' and stamp_text(msg.header.stamp) == '7.000000042'
    back = parse_setpoints(msg, 8)
    np.testing.assert_array_equal(back.positions_m, positions)
    np.testing.assert_array_equal(back.rates_mps, rates)
    np.testing.assert_array_equal(back.efforts_n, efforts)   # NaN where infeasible
    empty = setpoint_message(parsed.stamp_msg(), 'world', positions)
    assert len(empty.velocity) == 0 and len(empty.effort) == 0
    assert parse_setpoints(empty, 8).rates_mps is None
    with pytest.raises(ValueError):
        setpoint_message(parsed.stamp_msg(), 'world', positions, rates[:3])


def test_parse_setpoints_any_order_and_errors():
    msg = setpoint_message(parse_pose_joint_state(command(), 'world').stamp_msg(), 'world',
                           np.arange(9.0))
    msg.name = list(reversed(msg.name))
    np.testing.assert_array_equal(parse_setpoints(msg, 8).positions_m, np.arange(9.0)[::-1])
    msg.name = msg.name[:-1] + ['winch_9']
    with pytest.raises(ValueError):
        parse_setpoints(msg, 8)


def test_stamp_text_and_names():
    assert stamp_text((12, 5)) == '12.000000005'
    assert actuator_names(2) == ('winch_1', 'winch_2', 'prismatic')


def test_rejection_notice_round_trips():
    from cdpm_twin.nodes.messages import (REJECTION_SOURCES, parse_rejection_notice,
                                          rejection_notice)
    for topic in REJECTION_SOURCES:
        notice = parse_rejection_notice(rejection_notice(
            topic, (12, 345), "position of 'y' is nan", 'thesis'))
        assert (notice.topic, notice.stamp, notice.reason) == (
            topic, '12.000000345', "position of 'y' is nan")
    # any stamp a malformed command can carry: int32 sec, uint32 nanosec (even >= 1e9)
    for stamp in [(-2**31, 0), (2**31 - 1, 2**32 - 1), (0, 10**9)]:
        notice = parse_rejection_notice(rejection_notice('pose_command', stamp, 'r', 'x'))
        assert notice.stamp == stamp_text(stamp)


def _notice(**values):
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    pairs = values.pop('pairs', None) or [KeyValue(key=k, value=v) for k, v in values.items()]
    return DiagnosticStatus(values=pairs)


def test_malformed_rejection_notice_is_rejected_with_its_reason():
    from diagnostic_msgs.msg import KeyValue

    from cdpm_twin.nodes.messages import notice_stamp, parse_rejection_notice
    good = {'topic': 'pose_command', 'stamp': '1.000000002', 'reason': 'bad'}
    cases = [
        ({'topic': 'pose_command', 'stamp': '1.000000002'}, "missing key(s) 'reason'"),
        ({**good, 'topic': 'approved_setpoints'}, "topic 'approved_setpoints' is not one of"),
        ({**good, 'stamp': '1.2'}, "stamp '1.2' is not 'sec.nanosec'"),
        ({**good, 'stamp': '1.000000002\n'}, "is not 'sec.nanosec'"),
        ({**good, 'reason': ''}, 'reason must be one printable line'),
        ({**good, 'reason': 'two\nlines'}, 'reason must be one printable line'),
        ({**good, 'reason': 'x' * 401}, 'of 1 to 400 characters'),
        ({'pairs': [KeyValue(key='topic', value='pose_command'),
                    KeyValue(key='topic', value='pose_command_6dof')]}, "duplicate key 'topic'"),
    ]
    for values, expected in cases:
        msg = _notice(**values)
        with pytest.raises(MalformedCommand) as caught:
            parse_rejection_notice(msg)
        assert expected in caught.value.reason, (values, caught.value.reason)
        assert caught.value.reason.startswith('rejection notice: ')
    assert notice_stamp(_notice(**{**good, 'topic': 'x'})) == '1.000000002'
    assert notice_stamp(_notice(**{**good, 'stamp': 'soon'})) == ''


# -- input-handling defects: size bounds, linear validation, control characters ---------------
from cdpm_twin.nodes import messages as messages_module  # noqa: E402


class CountingName(str):
    """A name that counts the comparisons and hashes the validation spends on it."""

    operations = 0

    def __eq__(self, other):
        CountingName.operations += 1
        return str.__eq__(self, other)

    def __hash__(self):
        CountingName.operations += 1
        return str.__hash__(self)


def validation_operations(names):
    CountingName.operations = 0
    msg = command(name=[CountingName(n) for n in names], position=[0.0] * len(names),
                  velocity=[])
    with pytest.raises(MalformedCommand) as info:
        parse_pose_joint_state(msg, 'world')
    return CountingName.operations, info.value.reason


def test_oversize_names_are_rejected_before_any_work():
    names = ['x'] * 100_000
    operations, why = validation_operations(names)
    assert why == (f'name has 100000 entries (at most {messages_module.COMMAND_MAX_ENTRIES}; '
                   'a 7-DOF command has 7)')
    assert operations == 0                     # not one name looked at
    for field in ('position', 'velocity', 'effort'):
        assert reason(command(**{field: [0.0] * 100_000})).startswith(
            f'{field} has 100000 entries (at most')
    # the bound leaves a slightly wrong command its precise reason
    assert reason(command(name=list(POSE_NAMES) + ['w'], position=[0.0] * 8,
                          velocity=[])).startswith("unknown name(s) 'w'")


def test_name_validation_is_linear(monkeypatch):
    # below the size bound the work per name is constant: raise the bound to see it at scale
    monkeypatch.setattr(messages_module, 'COMMAND_MAX_ENTRIES', 10**6)
    costs = {}
    for n in (1_000, 10_000):
        # the quadratic case of old: every name a duplicate of a known one
        names = list(POSE_NAMES) + ['x'] * (n - len(POSE_NAMES))
        costs[n], why = validation_operations(names)
        assert why == "duplicate name(s) 'x'"
    print(f'operations: {costs}')
    # names.count() in a loop made this ratio ~100 (10x the names, 100x the work)
    assert costs[10_000] / costs[1_000] < 12
    assert costs[10_000] < 10 * 10_000


@pytest.mark.parametrize('frame, what', [('world\0evil', 'a NUL byte'),
                                         ('world\nINFO forged', "the control character '\\n'"),
                                         ('world\x1b[2J', "the control character '\\x1b'")])
def test_control_characters_in_frame_id_are_rejected(frame, what):
    for msg in (command(frame_id=frame), pose_stamped_with_frame(frame)):
        parse = (parse_pose_joint_state if hasattr(msg, 'name')
                 else lambda m, f: parse_pose_stamped(m, f, 3.0))
        with pytest.raises(MalformedCommand) as info:
            parse(msg, 'world')
        why = info.value.reason
        assert why.startswith('header.frame_id ') and f'contains {what}' in why
        assert why.isprintable() and len(why) < 160      # escaped and bounded


def pose_stamped_with_frame(frame):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.orientation.w = 1.0
    return msg


def test_control_characters_and_long_names_are_rejected():
    names = list(POSE_NAMES)
    names[2] = 'z\0evil'
    assert reason(command(name=names)) == ("name 3 'z\\x00evil' contains a NUL byte "
                                           '(only printable characters are allowed)')
    names[2] = 'z\t'
    assert "name 3 'z\\t' contains the control character '\\t'" in reason(command(name=names))
    names[2] = 'z' * 100_000
    assert reason(command(name=names)) == (
        f'name 3 has 100000 characters (at most {messages_module.COMMAND_MAX_NAME_CHARS})')
    assert reason(command(frame_id='w' * 100_000)) == (
        f'header.frame_id has 100000 characters (at most {messages_module.FRAME_ID_MAX_CHARS})')


# -- the serialised screen: what rclpy's deserialisation would hide ---------------------------
def cdr(msg):
    from cdpm_twin.bag_io.cdr import serialize
    return serialize(msg)


def screen_reason(data, has_names=True):
    with pytest.raises(MalformedCommand) as info:
        messages_module.screen_serialized_command(data, has_names)
    return info.value


def test_nul_in_frame_id_on_the_wire_is_caught_before_deserialisation():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    # rclpy cuts a NUL when it serialises, so put one on the wire by hand
    data = cdr(command(frame_id='worldXevil')).replace(b'worldXevil', b'world\0evil')
    # the hazard: deserialised, the frame reads 'world' and the command would pass
    hidden = deserialize_message(data, JointState)
    assert hidden.header.frame_id == 'world'
    assert parse_pose_joint_state(hidden, 'world').stamp == (7, 42)
    error = screen_reason(data)
    assert error.reason == ("header.frame_id 'world\\x00evil' contains a NUL byte (only "
                            'printable characters are allowed)')
    assert error.stamp == (7, 42)
    assert messages_module.stamp_text(messages_module.error_stamp(error)) == '7.000000042'
    # the same for a PoseStamped and for a name
    pose = cdr(pose_stamped_with_frame('worldXevil')).replace(b'worldXevil', b'world\0evil')
    assert 'contains a NUL byte' in screen_reason(pose, has_names=False).reason
    names = list(POSE_NAMES)
    names[6] = 's23\x01evil'
    data = cdr(command(name=names)).replace(b's23\x01evil', b's23\0evil')
    assert deserialize_message(data, JointState).name[6] == 's23'
    assert screen_reason(data).reason.startswith("name 7 's23\\x00evil' contains a NUL byte")


def test_serialised_screen_bounds_and_passes_good_commands():
    good = cdr(command())
    assert len(good) < 400
    messages_module.screen_serialized_command(good, True)          # no exception
    messages_module.screen_serialized_command(cdr(pose_stamped_with_frame('world')), False)
    big = cdr(command(name=['x'] * 100_000, position=[], velocity=[]))
    error = screen_reason(big)
    assert error.reason.startswith(f'message of {len(big)} bytes (at most '
                                   f'{messages_module.COMMAND_MAX_BYTES}')
    assert error.stamp == (7, 42)
    # 33 names fit in the bytes but not in the name bound
    error = screen_reason(cdr(command(name=['x'] * 33, position=[], velocity=[])))
    assert error.reason.startswith('name has 33 entries (at most 32')
    # the largest command the field bounds admit fits in COMMAND_MAX_BYTES
    most = command(name=['n' * messages_module.COMMAND_MAX_NAME_CHARS] * 32,
                   position=[0.0] * 32, velocity=[0.0] * 32, effort=[0.0] * 32,
                   frame_id='f' * messages_module.FRAME_ID_MAX_CHARS)
    assert len(cdr(most)) <= messages_module.COMMAND_MAX_BYTES
    messages_module.screen_serialized_command(cdr(most), True)
    for broken in (b'', b'\x00\x01\x00\x00', good[:14], b'\x07\x07' + good[2:]):
        assert screen_reason(broken).reason


def test_serialized_stamp_reads_the_header_of_truncated_bytes():
    """A command whose CDR is cut short still gets its rejection verdict under its own stamp
    (the stamp is read from the bytes; the rest may be garbage)."""
    from cdpm_twin.bag_io.cdr import serialize
    from cdpm_twin.nodes.messages import pose_joint_state, serialized_stamp
    data = serialize(pose_joint_state([5, 5, 4.5, 0, 0, 0, 3], (1234, 567)))
    assert serialized_stamp(data[:-20]) == (1234, 567)
    assert serialized_stamp(data[:12]) == (1234, 567)
    assert serialized_stamp(data[:11]) is None
    assert serialized_stamp(b'\x07' + data[1:]) is None
