"""Make the committed bags bags/thesis_<t>/ of the thesis trajectories a-d (section 4.2).

  python -m cdpm_twin.tools.thesis_bags [--out bags] [--trajectories a b c d]

Each bag is a recording of the live suite: the trajectory's pose commands (sensor_msgs/
JointState on pose_command, 100 Hz, stamps t0 + 10 ms per step with a fixed t0 so that the
bag is reproducible) replayed through a fresh kinematics node and safety monitor, with the
recorder recording every twin topic. So a bag holds both the commands and the outputs they
produced, and the regression test can replay its commands and compare the outputs.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from ..analyses.trajectory import THESIS_TRAJECTORY_NAMES, thesis_trajectory  # noqa: E402
from ..model.manipulator import package_share_path  # noqa: E402
from ..model.pose import POSE_NAMES  # noqa: E402

STAMP_ORIGIN_S = 1_600_000_000     # 2020-09-13, the year of the thesis; any fixed value works
COMMAND_PERIOD_NS = 10_000_000     # 100 Hz
FRAME_ID = 'world'


def write_command_bag(name: str, path: str) -> int:
    """A bag with only the pose commands of thesis trajectory `name`; returns their count."""
    from sensor_msgs.msg import JointState

    from ..bag_io.cdr import serialize
    from ..bag_io.qos import make_qos
    from ..bag_io.writer import BagWriter
    poses = thesis_trajectory(name).poses()
    writer = BagWriter(path)
    writer.open()
    topic = writer.add_topic('pose_command', 'sensor_msgs/msg/JointState',
                             offered_qos_profiles=[make_qos(depth=100)])
    for k, pose in enumerate(poses):
        t_ns = STAMP_ORIGIN_S * 1_000_000_000 + k * COMMAND_PERIOD_NS
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        msg.header.frame_id = FRAME_ID
        msg.name = list(POSE_NAMES)
        msg.position = [float(v) for v in pose]
        writer.write(topic, serialize(msg), t_ns, t_ns)
    writer.close()
    return len(poses)


def record_through_suite(command_bag: str, out_bag: str, log_dir: str, first_pose) -> None:
    """Replay a command bag through a fresh suite whose recorder writes `out_bag`; the monitor
    is commissioned at the trajectory's first pose (msg_docs/safety_monitor.md)."""
    import rclpy

    from ..bag_io.replay import replay_bag
    from ..nodes.bringup import commissioning_parameters, start_suite
    from .live_run import wait_for_graph
    state_file = os.path.join(log_dir, f'safety_monitor_state_{os.path.basename(out_bag)}.json')
    suite = start_suite(bag_dir=out_bag, log_dir=log_dir, node_parameters={
        'safety_monitor': commissioning_parameters(first_pose, state_file)})
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('thesis_bags_replay', context=context)
    try:
        # the kinematics node on pose_command, monitor and recorder on pose_to_check, the
        # monitor on rejected_commands and the recorder on the monitor's outputs, before the
        # first command; the recorder subscribes to pose_command once the replay's publisher
        # exists (2 subscribers)
        wait_for_graph(node, {'pose_command': 1, 'pose_to_check': 2, 'rejected_commands': 1,
                              'approved_setpoints': 1, 'verdict': 1, 'clearances': 1})
        time.sleep(0.5)
        replay_bag(node, command_bag, ['pose_command'], wait_for_subscribers=2,
                   wait_timeout_s=20.0)
        time.sleep(1.0)   # the last outputs reach the recorder
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        codes = suite.stop()
    if any(code not in (0, None) for code in codes.values()):
        raise RuntimeError(f'a node of the suite failed: {codes} (logs in {log_dir})')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='thesis_bags', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default=package_share_path('bags'))
    parser.add_argument('--trajectories', nargs='+', default=list(THESIS_TRAJECTORY_NAMES),
                        choices=THESIS_TRAJECTORY_NAMES)
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.trajectories:
            commands = os.path.join(tmp, f'commands_{name}')
            count = write_command_bag(name, commands)
            target = os.path.join(args.out, f'thesis_{name}')
            if os.path.exists(target):
                shutil.rmtree(target)
            record_through_suite(commands, target, tmp, thesis_trajectory(name).poses()[0])
            print(f'{target}: {count} commands recorded with the outputs of the live suite')
    return 0


if __name__ == '__main__':
    sys.exit(main())
