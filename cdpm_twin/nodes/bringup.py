"""Bring-up: start the whole twin (kinematics node, safety monitor, recorder) as separate
processes, supervise them, and stop them cleanly.

  ros2 run cdpm_twin bringup [--params-dir DIR] [--bag-dir DIR] [--no-recorder] [--composed]
      [--initial-pose X Y Z PHI_X PHI_Y PHI_Z S23] [--max-restarts N]
      [--ros-args ...]

Each node runs in its own process (`--composed`: the two gate nodes in one twin_container),
so a crash of one cannot take another down and the safety monitor stays the only gate.
Supervision, restarts and `--ros-args`: msg_docs/launch.md; stopping order and process
groups: doc/design.md §14.2.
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
from . import processes
from .processes import node_command

SUITE_NODES = ('recorder', 'safety_monitor', 'kinematics_node')   # start order
COMPOSED_SUITE = ('recorder', 'twin_container')
# the parameter files of a process: its own, or for the container both nodes' (in its order)
PARAMETER_FILES = {'twin_container': ('safety_monitor', 'kinematics_node')}
# the processes the gate consists of: their exit stops the suite (module docstring)
GATE_PROCESSES = ('safety_monitor', 'kinematics_node', 'twin_container')
MAX_RESTARTS = 5
RESTART_BACKOFF_S = (1.0, 30.0)    # the first delay, doubled per restart up to the second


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


def ros_arguments(argv) -> list[str]:
    """The ROS arguments of a command line: what stands in its `--ros-args ... [--]` blocks."""
    out, inside = [], False
    for token in argv:
        if token == '--ros-args':
            inside = True
        elif inside and token == '--':
            inside = False
        elif inside:
            out.append(token)
    return out


def start_node(node: str, params_file=None, extra_parameters: dict | None = None,
               log_path: str | None = None, env: dict | None = None, ros_args=(),
               args=()) -> NodeProcess:
    """Start one node (or the twin_container) as a subprocess (stdout/stderr to log_path,
    or inherited), in its own process group (nodes/processes.py)."""
    process = processes.start(node_command(node, params_file, extra_parameters, ros_args, args),
                              log_path, env=processes.node_environment(env))
    return NodeProcess(node, process)


def stop_nodes(nodes: list[NodeProcess], timeout_s: float = 10.0) -> dict[str, int]:
    """SIGINT each node (in the given order), wait, SIGKILL what does not stop; exit codes."""
    return {node.name: processes.stop(node.process, timeout_s) for node in nodes}


@dataclasses.dataclass
class Suite:
    """The running twin: its node processes, in start order, and how to start each again."""

    nodes: list[NodeProcess]
    starters: dict = dataclasses.field(default_factory=dict)   # name -> f(restart) -> process

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        # reverse start order: commands stop first, the recorder closes its bag last
        return stop_nodes(list(reversed(self.nodes)), timeout_s)

    def dead(self) -> list[str]:
        return [n.name for n in self.nodes if not n.alive]

    def restart(self, name: str, restart: int) -> NodeProcess:
        """Start `name` again (its `restart`-th restart) in the place of the old process."""
        index = next(i for i, n in enumerate(self.nodes) if n.name == name)
        self.nodes[index] = self.starters[name](restart)
        return self.nodes[index]


def plan_suite(params_dir: str | None = None, record: bool = True,
               composed: bool = False) -> list[tuple[str, list[str]]]:
    """The processes of the suite in start order, each with its parameter files (those of
    params_dir that exist; default: the package's params/)."""
    params_dir = params_dir or package_share_path('params')
    plan = []
    for node in COMPOSED_SUITE if composed else SUITE_NODES:
        if node == 'recorder' and not record:
            continue
        files = [os.path.join(params_dir, f'{name}.yaml')
                 for name in PARAMETER_FILES.get(node, (node,))]
        plan.append((node, [f for f in files if os.path.exists(f)]))
    return plan


def restart_bag_dir(bag_dir: str, restart: int) -> str:
    """The bag folder of a restarted recorder: `<bag_dir>_<restart>`, or the next free one
    (a bag directory is never overwritten)."""
    n = restart
    while os.path.exists(f'{bag_dir}_{n}'):
        n += 1
    return f'{bag_dir}_{n}'


def recorder_bag_dir(params_dir: str | None = None, bag_dir: str | None = None) -> str:
    """Where the recorder writes: bag_dir, else the recorder file's output_dir, else the
    recorder's own default; fixed here so that a restart knows the folder it continues."""
    if bag_dir:
        return os.path.abspath(bag_dir)
    from .recorder import default_output_dir, load_defaults
    path = os.path.join(params_dir or package_share_path('params'), 'recorder.yaml')
    configured = load_defaults(path)['output_dir'] if os.path.exists(path) else ''
    return os.path.abspath(configured or default_output_dir())


def start_suite(params_dir: str | None = None, bag_dir: str | None = None,
                record: bool = True, log_dir: str | None = None,
                node_parameters: dict | None = None, composed: bool = False,
                ros_args=(), initial_pose=None) -> Suite:
    """Start recorder (optional), safety monitor and kinematics node (composed: both in
    one twin_container process).

    params_dir holds <node>.yaml for each node (default: the package's params/);
    node_parameters maps a node's name to extra `-p key:=value` overrides (composed: the
    container passes those of safety_monitor and kinematics_node to that node only);
    ros_args go to every process (after its files); initial_pose (7 numbers) commissions
    the monitor (msg_docs/safety_monitor.md).
    """
    node_parameters = {k: dict(v) for k, v in (node_parameters or {}).items()}
    if composed and 'twin_container' in node_parameters:
        raise ValueError('node_parameters: name the node (safety_monitor, kinematics_node), '
                         'not twin_container')
    if initial_pose is not None:
        node_parameters.setdefault('safety_monitor', {})['initial_pose'] = \
            commissioning_parameters(initial_pose, '')['initial_pose']
    if record:
        bag_dir = recorder_bag_dir(params_dir, bag_dir)
    suite = Suite([])
    for node, files in plan_suite(params_dir, record, composed):
        log = os.path.join(log_dir, f'{node}.log') if log_dir else None
        extra, args = node_parameters.get(node), ()
        if node == 'twin_container':
            extra = None
            args = [word for name in PARAMETER_FILES[node]
                    for key, value in node_parameters.get(name, {}).items()
                    for word in ('--node-param', f'{name}:{key}:={value}')]

        def starter(restart, node=node, files=files, extra=extra, args=args, log=log):
            if node == 'recorder':
                extra = dict(extra or {}, output_dir=bag_dir if not restart
                             else restart_bag_dir(bag_dir, restart))
            return start_node(node, files, extra, log, ros_args=ros_args, args=args)
        suite.starters[node] = starter
        suite.nodes.append(starter(0))
    return suite


def _describe(code: int) -> str:
    if code is not None and code < 0:
        try:
            return f'{code} ({signal.Signals(-code).name})'
        except ValueError:
            pass
    return str(code)


def supervise(suite: Suite, stopping: list, max_restarts: int = MAX_RESTARTS,
              backoff_s=RESTART_BACKOFF_S, period_s: float = 0.1, out=None) -> int:
    """Watch the suite until `stopping` holds something (a signal) or a gate process
    exits; restart the others (module docstring). Returns the exit status: 0, or 1 when
    the gate broke."""
    out = out or sys.stdout
    restarts: dict[str, int] = {}
    due: dict[str, float] = {}          # name -> when its restart is due (monotonic)
    given_up: set[str] = set()
    while not stopping:
        for node in list(suite.nodes):
            if node.alive or node.name in due or node.name in given_up:
                continue
            code = _describe(node.process.returncode)
            if node.name in GATE_PROCESSES:
                print(f'bringup: {node.name} (pid {node.process.pid}) exited with code '
                      f'{code}: the gate is broken; stopping the suite', file=sys.stderr,
                      flush=True)
                return 1
            done = restarts.get(node.name, 0)
            if done >= max_restarts:
                given_up.add(node.name)
                print(f'bringup: {node.name} (pid {node.process.pid}) exited with code {code}; '
                      f'{done} restarts used, not restarted again; the gate keeps running',
                      file=out, flush=True)
                continue
            delay = min(backoff_s[0] * 2 ** done, backoff_s[1])
            due[node.name] = time.monotonic() + delay
            print(f'bringup: {node.name} (pid {node.process.pid}) exited with code {code}; '
                  f'restart {done + 1} of {max_restarts} in {delay:g} s', file=out, flush=True)
        for name, when in list(due.items()):
            if time.monotonic() >= when:
                del due[name]
                restarts[name] = restarts.get(name, 0) + 1
                node = suite.restart(name, restarts[name])
                print(f'bringup: restarted {name} (pid {node.process.pid})', file=out,
                      flush=True)
        time.sleep(period_s)
    return 0


def main(argv=None) -> int:
    import rclpy.utilities
    argv = sys.argv if argv is None else argv
    ros_args = ros_arguments(argv[1:])
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.split('\n\n')[0])
    parser.add_argument('--params-dir', help='folder with <node>.yaml parameter files')
    parser.add_argument('--bag-dir', help='where the recorder writes its bag (restarts: '
                        '<bag-dir>_1, _2, ...)')
    parser.add_argument('--no-recorder', action='store_true')
    parser.add_argument('--composed', action='store_true',
                        help='kinematics node and safety monitor in one process')
    parser.add_argument('--initial-pose', nargs=7, type=float, metavar='X',
                        help="commission the monitor: the pose it starts from when it "
                             "knows no other (its parameter initial_pose)")
    parser.add_argument('--max-restarts', type=int, default=MAX_RESTARTS,
                        help='restarts of the recorder at most (default %(default)s)')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    stopping = []

    def on_signal(signum, _frame):
        stopping.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    suite = start_suite(args.params_dir, args.bag_dir, record=not args.no_recorder,
                        composed=args.composed, ros_args=ros_args,
                        initial_pose=args.initial_pose)
    print('bringup: started ' + ', '.join(f'{n.name} (pid {n.process.pid})' for n in suite.nodes)
          + (f' with ROS arguments {" ".join(ros_args)}' if ros_args else ''), flush=True)
    status = supervise(suite, stopping, max(0, args.max_restarts))
    codes = suite.stop()
    print('bringup: stopped ' + ', '.join(f'{k} ({v})' for k, v in codes.items()), flush=True)
    return status


if __name__ == '__main__':
    sys.exit(main())
