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
