"""The main job: the thesis manipulator and its four trajectories through the live node suite.

  python -m cdpm_twin.tools.main_job [--out out/main_job] [--trajectories a b c d]

The loop is closed: a simulated robot (`sim_robot`, one for the whole job) follows the
approved setpoints within the actuators' rate limits and publishes its measured joint states,
from which the monitor knows where the robot is (forward kinematics). For each thesis
trajectory (section 4.2 a-d) it starts a fresh kinematics node and safety monitor (separate
processes, with no state file and no commissioning pose: the measured state tells them where
the robot is), moves the robot to the trajectory's first pose through the gate (homing),
replays the trajectory's pose commands from the committed command bag bags/thesis_<t>/ with
their recorded timing, and listens to the verdicts, approved setpoints, measured state and
tracking error like a winch driver would. One recorder records every twin topic of the whole
job into <out>/bag. Then it prints, per trajectory: commands, approved, vetoed, rejected, the
first veto with its step and reason, the measured states and the tracking error; and writes
<out>/report.json, <out>/report.md, the live plots <out>/live_<t>.png and the offline
simulation of each trajectory under <out>/simulate/<t>/ (CSV, summary, plots) for comparison.
Every rclpy process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (set here by default).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import threading

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from ..analyses.trajectory import THESIS_TRAJECTORY_NAMES  # noqa: E402
from ..model.manipulator import package_share_path  # noqa: E402
from .live_run import Listener, LiveRun, run_trajectory  # noqa: E402


def plot_live_run(run: LiveRun, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4))
    steps = sorted(run.min_clearance)
    ax.plot(steps, [run.min_clearance[s] for s in steps], color='tab:blue',
            label='smallest clearance (live, clearances topic)')
    vetoed = sorted(run.vetoed)
    if vetoed:
        ax.scatter(vetoed, [run.min_clearance.get(s, 0.0) for s in vetoed], color='tab:red',
                   s=10, zorder=3, label='vetoed command')
    ax.axhline(0.0, color='k', lw=0.8, ls='--')
    ax.set_xlabel('step')
    ax.set_ylabel('min clearance [m]')
    ax.set_title(f'thesis {run.trajectory}: {len(run.approved_steps)} approved, '
                 f'{len(run.vetoed)} vetoed of {run.commands}')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def bag_counts(bag_dir: str) -> dict:
    """Messages per topic as read by rosbags (AnyReader) and by mcap-ros2-support."""
    from pathlib import Path

    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    counts = {'rosbags': {}, 'mcap': {}}
    with AnyReader([Path(bag_dir)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _t, _raw in reader.messages():
            counts['rosbags'][connection.topic] = counts['rosbags'].get(connection.topic, 0) + 1
    for name in sorted(os.listdir(bag_dir)):
        if name.endswith('.mcap'):
            with open(os.path.join(bag_dir, name), 'rb') as stream:
                for _schema, channel, _message in make_reader(stream).iter_messages():
                    counts['mcap'][channel.topic] = counts['mcap'].get(channel.topic, 0) + 1
    return counts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='main_job', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', default=os.path.join('out', 'main_job'))
    parser.add_argument('--trajectories', nargs='+', default=list(THESIS_TRAJECTORY_NAMES),
                        choices=THESIS_TRAJECTORY_NAMES)
    parser.add_argument('--bags-dir', default=package_share_path('bags'),
                        help='folder with the command bags thesis_<t>/')
    parser.add_argument('--rate', type=float, default=1.0, help='replay rate factor')
    args = parser.parse_args(argv)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ..nodes.bringup import start_node, stop_nodes
    from .simulate import simulate, write_outputs
    from ..model.manipulator import thesis_manipulator
    from ..model.safety import load_thresholds
    from ..analyses.trajectory import thesis_trajectory

    if os.path.exists(args.out):
        shutil.rmtree(args.out)
    os.makedirs(args.out)
    bag_dir = os.path.join(args.out, 'bag')
    recorder = start_node('recorder', package_share_path('params', 'recorder.yaml'),
                          {'output_dir': bag_dir},
                          log_path=os.path.join(args.out, 'recorder.log'))
    robot = start_node('sim_robot', package_share_path('params', 'sim_robot.yaml'),
                       log_path=os.path.join(args.out, 'sim_robot.log'))
    context = rclpy.Context()
    rclpy.init(context=context)
    listener = Listener(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener.node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    runs = []
    try:
        for name in args.trajectories:
            bag = os.path.join(args.bags_dir, f'thesis_{name}')
            runs.append(run_trajectory(name, bag, context, listener, args.out, args.rate))
            print(_line(runs[-1].summary()), flush=True)
    finally:
        executor.shutdown()
        listener.node.destroy_node()
        rclpy.shutdown(context=context)
        stop_nodes([robot, recorder])

    manipulator = thesis_manipulator()
    thresholds = load_thresholds(package_share_path('params', 'safety_monitor.yaml'))
    report = {'trajectories': [], 'bag': bag_dir, 'bag_messages': bag_counts(bag_dir)}
    for run in runs:
        traj = thesis_trajectory(run.trajectory)
        sim = simulate(manipulator, traj.poses(), traj.name, thresholds)
        offline = write_outputs(sim, os.path.join(args.out, 'simulate', run.trajectory))
        plot = os.path.join(args.out, f'live_{run.trajectory}.png')
        plot_live_run(run, plot)
        report['trajectories'].append(dict(
            run.summary(), offline_unsafe_steps=offline['unsafe_steps'],
            offline_first_collision_step=offline['first_collision_step'], live_plot=plot))
    with open(os.path.join(args.out, 'report.json'), 'w', encoding='utf-8') as stream:
        json.dump(report, stream, indent=2)
    with open(os.path.join(args.out, 'report.md'), 'w', encoding='utf-8') as stream:
        stream.write(report_markdown(report))
    counts = report['bag_messages']
    same = 'equal' if counts['rosbags'] == counts['mcap'] else 'DIFFERENT'
    print(f'bag: {bag_dir} ({sum(counts["rosbags"].values())} messages, '
          f'read back by rosbags and mcap: {same})')
    print(f'report: {os.path.join(args.out, "report.md")}; plots: {args.out}/live_*.png, '
          f'{args.out}/simulate/*/')
    return 0


def _line(s: dict) -> str:
    first = (f"first veto at step {s['first_veto_step']}: {s['first_veto_reason']}"
             if s['first_veto_step'] else 'no veto')
    return (f"thesis {s['trajectory']}: {s['commands']} commands, {s['approved']} approved, "
            f"{s['vetoed']} vetoed, {s['rejected']} rejected; {first}\n"
            f"  measured: {s['measured']} states ({s['measured_inconsistent']} inconsistent, "
            f"{s['measured_unsafe']} unsafe); tracking error max "
            f"{s['tracking_error_max_m']:.4f} m, rms {s['tracking_error_rms_m']:.4f} m, "
            f"after settling {s['final_tracking_error_m']:.1e} m"
            + ('' if s['homed'] else '; not homed'))


def report_markdown(report: dict) -> str:
    lines = ['# Main job: thesis trajectories through the live twin', '',
             '| trajectory | commands | approved | vetoed | rejected | first veto | reason | '
             'vetoed steps | offline unsafe steps | measured (inconsistent, unsafe) | '
             'tracking error max / rms / settled, m |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for t in report['trajectories']:
        lines.append(f"| {t['trajectory']} | {t['commands']} | {t['approved']} | {t['vetoed']} | "
                     f"{t['rejected']} | {t['first_veto_step'] or '-'} | "
                     f"{(t['first_veto_reason'] or '-').replace('|', '/')} | "
                     f"{t['vetoed_steps']} | {t['offline_unsafe_steps']} | "
                     f"{t['measured']} ({t['measured_inconsistent']}, {t['measured_unsafe']}) | "
                     f"{t['tracking_error_max_m']:.4f} / {t['tracking_error_rms_m']:.4f} / "
                     f"{t['final_tracking_error_m']:.1e} |")
    lines += ['', f"Bag: `{report['bag']}`; messages per topic (rosbags / mcap):", '']
    for topic, n in sorted(report['bag_messages']['rosbags'].items()):
        lines.append(f"- `{topic}`: {n} / {report['bag_messages']['mcap'].get(topic)}")
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    sys.exit(main())
