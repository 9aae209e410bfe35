"""Regression: replaying a committed bag's commands through the live suite reproduces the
outputs recorded with it (approved setpoints, clearances, verdicts), within 1e-12.

The bags in bags/ were made with `python -m cdpm_twin.tools.thesis_bags`: the thesis
trajectories' commands replayed through the suite with the recorder on.
"""
import os
import threading

import numpy as np
import pytest

from cdpm_twin.bag_io.reader import read_bag_messages
from cdpm_twin.model.manipulator import package_share_path
from cdpm_twin.tools.live_run import Listener, command_steps, run_trajectory, stamp_ns
from domains import domain

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

DOMAIN_ID = domain(2)
TOLERANCE = 1e-12


def recorded_outputs(bag):
    approved, clearances, verdicts = {}, {}, {}
    for topic, _type, _t, msg in read_bag_messages(bag, ['approved_setpoints', 'clearances',
                                                         'verdict']):
        if topic.endswith('approved_setpoints'):
            approved[stamp_ns(msg.header.stamp)] = (list(msg.position), list(msg.velocity),
                                                    list(msg.effort))
        elif topic.endswith('clearances'):
            clearances[stamp_ns(msg.header.stamp)] = list(msg.position)
        else:
            values = {kv.key: kv.value for kv in msg.values}
            if 'stamp' in values:
                sec, _, nsec = values['stamp'].partition('.')
                level = (msg.level if isinstance(msg.level, int)
                         else int.from_bytes(msg.level, 'little'))
                verdicts[int(sec) * 1_000_000_000 + int(nsec)] = (level, msg.message)
    return approved, clearances, verdicts


@pytest.fixture(scope='module')
def live(tmp_path_factory):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    old = os.environ.get('ROS_DOMAIN_ID')
    os.environ['ROS_DOMAIN_ID'] = str(DOMAIN_ID)   # inherited by the nodes started below
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    listener = Listener(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener.node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield context, listener, tmp_path_factory.mktemp('regression')
    finally:
        executor.shutdown()
        listener.node.destroy_node()
        rclpy.shutdown(context=context)
        os.environ['ROS_DOMAIN_ID'] = old


@pytest.mark.parametrize('name', ['d', 'b'])
def test_replaying_a_committed_bag_reproduces_its_outputs(live, name):
    context, listener, tmp = live
    bag = package_share_path('bags', f'thesis_{name}')
    approved, clearances, verdicts = recorded_outputs(bag)
    assert approved and clearances and verdicts
    # no robot (commissioned) and no recorder: the kinematics node is the one subscriber of
    # the replayed commands
    run = run_trajectory(name, bag, context, listener, str(tmp), rate_factor=4.0,
                         commission=True, command_subscribers=1)
    out = run.outputs
    # the approvals of the commands (the holds carry the monitor's clock: not reproducible)
    commands = set(command_steps(bag))
    approved = {s: v for s, v in approved.items() if s in commands}
    assert {s for s in out['approved'] if s in commands} == set(approved)
    for stamp, (position, velocity, effort) in approved.items():
        live_position, live_velocity, live_effort = out['approved'][stamp]
        assert np.max(np.abs(np.subtract(live_position, position))) <= TOLERANCE
        assert len(live_velocity) == len(velocity)
        assert np.allclose(live_effort, effort, rtol=0, atol=TOLERANCE, equal_nan=True)
    assert sorted(out['clearances']) == sorted(clearances)
    worst = max(np.max(np.abs(np.subtract(out['clearances'][s], c)))
                for s, c in clearances.items())
    assert worst <= TOLERANCE
    for stamp, (level, message) in verdicts.items():
        assert out['verdicts'][stamp][0] == level
        # same verdict and reason; figures printed to 4 digits may not differ either
        assert out['verdicts'][stamp][1] == message


@pytest.mark.parametrize('name', ['a', 'b', 'c', 'd'])
def test_committed_bags_read_back_completely_with_both_readers(name):
    from cdpm_twin.bag_io.metadata import read_metadata
    from cdpm_twin.tools.main_job import bag_counts
    bag = package_share_path('bags', f'thesis_{name}')
    counts = bag_counts(bag)
    meta = read_metadata(bag)
    meta = meta.get('rosbag2_bagfile_information', meta)
    listed = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    # topics recorded without a message (the measured state: no robot here) list 0 messages
    assert counts['rosbags'] == counts['mcap'] == {t: n for t, n in listed.items() if n}
    steps = {'a': 201, 'b': 201, 'c': 101, 'd': 101}[name]
    assert listed['/pose_command'] == listed['/verdict'] == listed['/clearances'] == steps
    # the approvals and one hold: after the first veto (b, c, d), when the stream went stale (a)
    assert listed['/approved_setpoints'] == {'a': 201, 'b': 125, 'c': 70, 'd': 27}[name] + 1
