"""Bring-up: start the whole twin (kinematics node, safety monitor, recorder) as separate
processes, and stop it cleanly.

  ros2 run cdpm_twin bringup [--params-dir DIR] [--bag-dir DIR] [--no-recorder] [--composed]

Each node runs in its own process (`python -m cdpm_twin.nodes.<node> --ros-args
--params-file <params-dir>/<node>.yaml`), so a crash of one cannot take another down and the
safety monitor stays the only gate. With --composed the kinematics node and the monitor run
in one twin_container process instead (both parameter files; less CPU per command, no fault
isolation between the two: nodes/twin_container.py), the recorder still in its own.
SIGINT/SIGTERM stop the children in reverse order (the recorder last, so that it closes its
bag with everything the others published). The environment is inherited;
ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import subprocess
import sys
import time

from ..model.manipulator import package_share_path

SUITE_NODES = ('recorder', 'safety_monitor', 'kinematics_node')   # start order
COMPOSED_SUITE = ('recorder', 'twin_container')
# the parameter files of a process: its own, or for the container both nodes' (in its order)
PARAMETER_FILES = {'twin_container': ('safety_monitor', 'kinematics_node')}


@dataclasses.dataclass
class NodeProcess:
    name: str
    process: subprocess.Popen

    @property
    def alive(self) -> bool:
        return self.process.poll() is None


def commissioning_parameters(pose, state_file: str) -> dict:
    """The parameters that commission a safety monitor that knows nothing of the robot yet
    (msg_docs/safety_monitor.md, commissioning): the pose X (7,) the machine is known to be in
    as `initial_pose` (used while `state_file` holds no last approved pose and no measured
    state arrives), and the state file it keeps from then on."""
    return {'initial_pose': '[' + ', '.join(repr(float(v)) for v in pose) + ']',
            'state_file': state_file}


def node_command(node: str, params_file=None,
                 extra_parameters: dict | None = None) -> list[str]:
    """The command line that runs one of the package's nodes with the venv's python;
    params_file: one path, or a list of them (twin_container takes both nodes' files)."""
    cmd = [sys.executable, '-m', f'cdpm_twin.nodes.{node}', '--ros-args']
    for path in ([params_file] if isinstance(params_file, str) else params_file or []):
        cmd += ['--params-file', path]
    for key, value in (extra_parameters or {}).items():
        cmd += ['-p', f'{key}:={value}']
    return cmd


def start_node(node: str, params_file=None, extra_parameters: dict | None = None,
               log_path: str | None = None, env: dict | None = None) -> NodeProcess:
    """Start one node (or the twin_container) as a subprocess (stdout/stderr to log_path,
    or inherited)."""
    environment = dict(os.environ if env is None else env)
    environment.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    repo_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    # `python -m cdpm_twin...` must import this very package, installed or from the source tree
    environment['PYTHONPATH'] = os.pathsep.join(
        p for p in (repo_root, environment.get('PYTHONPATH', '')) if p)
    stream = open(log_path, 'ab') if log_path else None
    process = subprocess.Popen(node_command(node, params_file, extra_parameters), env=environment,
                               stdout=stream, stderr=subprocess.STDOUT if stream else None)
    if stream:
        stream.close()
    return NodeProcess(node, process)


def stop_nodes(nodes: list[NodeProcess], timeout_s: float = 10.0) -> dict[str, int]:
    """SIGINT each node (in the given order), wait, SIGKILL what does not stop; exit codes."""
    codes = {}
    for node in nodes:
        if node.alive:
            node.process.send_signal(signal.SIGINT)
            try:
                node.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                node.process.kill()
                node.process.wait()
        codes[node.name] = node.process.returncode
    return codes


@dataclasses.dataclass
class Suite:
    """The running twin: its node processes, in start order."""

    nodes: list[NodeProcess]

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        # reverse start order: commands stop first, the recorder closes its bag last
        return stop_nodes(list(reversed(self.nodes)), timeout_s)

    def dead(self) -> list[str]:
        return [n.name for n in self.nodes if not n.alive]


def start_suite(params_dir: str | None = None, bag_dir: str | None = None,
                record: bool = True, log_dir: str | None = None,
                node_parameters: dict | None = None, composed: bool = False) -> Suite:
    """Start recorder (optional), safety monitor and kinematics node (composed: both in
    one twin_container process).

    params_dir holds <node>.yaml for each node (default: the package's params/);
    node_parameters maps a process's name to extra `-p key:=value` overrides (not for the
    container: a `-p` there would set the key in both nodes).
    """
    params_dir = params_dir or package_share_path('params')
    node_parameters = dict(node_parameters or {})
    if composed and 'twin_container' in node_parameters:
        raise ValueError('node_parameters: twin_container takes parameter files only')
    if record and bag_dir:
        node_parameters.setdefault('recorder', {})['output_dir'] = bag_dir
    nodes = []
    for node in COMPOSED_SUITE if composed else SUITE_NODES:
        if node == 'recorder' and not record:
            continue
        files = [os.path.join(params_dir, f'{name}.yaml')
                 for name in PARAMETER_FILES.get(node, (node,))]
        log = os.path.join(log_dir, f'{node}.log') if log_dir else None
        nodes.append(start_node(node, [f for f in files if os.path.exists(f)],
                                node_parameters.get(node), log))
    return Suite(nodes)


def main(argv=None) -> int:
    import rclpy.utilities
    argv = rclpy.utilities.remove_ros_args(sys.argv if argv is None else argv)[1:]
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.split('\n\n')[0])
    parser.add_argument('--params-dir', help='folder with <node>.yaml parameter files')
    parser.add_argument('--bag-dir', help='where the recorder writes its bag')
    parser.add_argument('--no-recorder', action='store_true')
    parser.add_argument('--composed', action='store_true',
                        help='kinematics node and safety monitor in one process')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    suite = start_suite(args.params_dir, args.bag_dir, record=not args.no_recorder,
                        composed=args.composed)
    stopping = []

    def on_signal(signum, _frame):
        stopping.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print('bringup: started ' + ', '.join(f'{n.name} (pid {n.process.pid})' for n in suite.nodes),
          flush=True)
    status = 0
    while not stopping:
        dead = suite.dead()
        if dead:
            print(f'bringup: {", ".join(dead)} exited; stopping the suite', file=sys.stderr,
                  flush=True)
            status = 1
            break
        time.sleep(0.1)
    codes = suite.stop()
    print('bringup: stopped ' + ', '.join(f'{k} ({v})' for k, v in codes.items()), flush=True)
    return status


if __name__ == '__main__':
    sys.exit(main())
