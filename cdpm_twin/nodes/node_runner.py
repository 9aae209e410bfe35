"""Running the twin's nodes as a process: rclpy.init, build, spin, shut down.

Shared by every node process of the package so that all start, fail and stop alike: exit code
0 on a normal shutdown (SIGINT/SIGTERM, also while the nodes are still being built), 2 when
start-up fails, with one line on stderr that names the parameter and no traceback.
`spin_node`/`spin_nodes` spin the nodes until a stop signal; `run_node` runs a node's own work
in the main thread instead (replay plays a bag, then ends). rclpy's own signal handlers are
not installed (why: doc/design.md §14.2).
"""
from __future__ import annotations

import gc
import os
import signal
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions

from .parameters import StartupError, set_process_arguments

# One spin slice of the main loop [s]: bounds how long an idle process takes to stop
SPIN_SLICE_S = 0.1
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _Stopped(BaseException):
    """A stop signal that arrived while the nodes were being built."""


class _StopSignals:
    """SIGINT/SIGTERM handlers for the rest of the process's life (spin_nodes is its main):
    while `building`, a signal raises _Stopped (the constructor is abandoned); then it sets
    `requested`, which the spin loop reads between slices. (Nothing more: the handler runs
    at any bytecode of the main thread, e.g. inside rclpy.Future while it holds its lock.)"""

    def __init__(self):
        self.requested = False
        self.building = True
        # not restored: a second signal while it stops (Ctrl-C reaches the whole process
        # group, then bringup sends its own SIGINT) must not kill it
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                signal.signal(signum, self._on_signal)

    def _on_signal(self, _signum, _frame) -> None:
        self.requested = True
        self.ignore_further()
        if self.building:
            raise _Stopped()

    @staticmethod
    def ignore_further() -> None:
        """The process is stopping: ignore further stop signals. (Python's own handler
        would raise KeyboardInterrupt, and at interpreter exit Python resets ours to the
        default, which kills with -2: measured 1 of 10 double SIGINTs.)"""
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                signal.signal(signum, signal.SIG_IGN)


def _try_shutdown() -> None:
    """rclpy.try_shutdown, where rclpy's signal thread may be shutting the context down at
    the same moment: rcl then says 'already called', and nothing is left to do."""
    try:
        rclpy.try_shutdown()
    except _rclpy.RCLError:
        if rclpy.ok():
            raise


def spin_node(node_class, name: str, args=None, make_executor=None) -> int:
    """rclpy.init, build `node_class()`, spin it with the EventsExecutor (or
    `make_executor(nodes)`); the exit code."""
    return spin_nodes([node_class], name, args, make_executor)


def run_node(node_class, name: str, args, work) -> int:
    """rclpy.init, build `node_class()`, then `work(node, stop_requested)` in this thread
    instead of a spin loop (it polls `stop_requested()` and returns when done or asked to
    stop); signals, shutdown and exit codes as spin_node."""
    return _run([node_class], name, args, lambda nodes, stop: work(
        nodes[0], lambda: stop.requested or not rclpy.ok()))


PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def use_participant_profile(environ=os.environ) -> None:
    """Point Fast DDS at params/fastdds_profile.xml (a 1 s participant lease: peers notice a
    killed process within ~1 s, not 20 s) unless the environment names a profile already."""
    if not environ.get(PROFILE_ENV):
        from ..model.manipulator import package_share_path
        environ[PROFILE_ENV] = package_share_path('params', 'fastdds_profile.xml')


def spin_nodes(node_classes, name: str, args=None, make_executor=None) -> int:
    """rclpy.init, build each of `node_classes` (in order, in one context: one DDS
    participant), spin them all with one EventsExecutor (or `make_executor(nodes)`) in this
    thread; the exit code."""
    return _run(node_classes, name, args,
                lambda nodes, stop: _spin(nodes, stop, make_executor))


def _spin(nodes, stop, make_executor) -> None:
    """Spin `nodes` until a stop signal or an external shutdown; the executor stopped after."""
    if make_executor is None:
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        executor = make_executor(nodes)
    try:
        for node in nodes:
            executor.add_node(node)
        # The EventsExecutor of rclpy 7.1.6 never runs a callback in spin() or in a wait
        # without timeout (it busy-loops); waits with a timeout work, so spin in slices, and
        # a stop signal is seen between two of them.
        never = rclpy.Future()
        while not stop.requested and rclpy.ok():
            executor.spin_until_future_complete(never, timeout_sec=SPIN_SLICE_S)
    finally:
        # stopped first (no callback runs after this), then the nodes are destroyed
        executor.shutdown()


def _run(node_classes, name: str, args, body) -> int:
    """What every node process does around its `body(nodes, stop)`: the participant profile,
    rclpy.init, the stop signals, building the nodes (StartupError: exit 2), and after the
    body, destroying the nodes and shutting the context down (exit 0)."""
    use_participant_profile()
    set_process_arguments(args)    # whose --params-file sections are the nodes' own
    stop = _StopSignals()
    try:
        # no rclpy signal handlers: ours stop the executor in this thread, and the context
        # is shut down only after it has stopped (module docstring)
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _Stopped:
        _try_shutdown()
        print(f'[{name}] stopped during start-up', file=sys.stderr)
        return 0
    except Exception as error:  # noqa: BLE001 - e.g. an unreadable --params-file
        print(f'[{name}] cannot start: {error}', file=sys.stderr)
        return 2
    nodes = []
    try:
        for node_class in node_classes:
            nodes.append(node_class())
        stop.building = False     # from here on a signal only asks the spin loop to stop
    except StartupError as error:
        stop.building = False
        print(f'[{name}] start-up failed: {error}', file=sys.stderr)
        for node in nodes:
            node.destroy_node()
        _try_shutdown()
        return 2
    except BaseException as error:
        # SIGINT/SIGTERM while the nodes were being built: our handler raised _Stopped in
        # the constructor (C++ in between may have turned it into another error). A normal
        # stop, as it would be a moment later in spin; anything else is a bug and propagates.
        stop.building = False
        stopped = (stop.requested or not rclpy.ok()
                   or isinstance(error, (KeyboardInterrupt, ExternalShutdownException)))
        for node in nodes:
            node.destroy_node()
        _try_shutdown()
        if not stopped:
            raise
        print(f'[{name}] stopped during start-up', file=sys.stderr)
        return 0
    try:
        # Everything built so far (modules, numba dispatchers, the model) lives as long as the
        # process: out of the collector's way, so that a full collection scans only what the
        # callbacks allocate (a collection over all of it stalled a callback for ~5 ms).
        gc.collect()
        gc.freeze()
        body(nodes, stop)
    except ExternalShutdownException:
        pass
    finally:
        stop.building = False
        # The body has stopped its executor (no callback runs after this); then the nodes are
        # destroyed, then the context is shut down: a callback never meets a shut-down context.
        for node in reversed(nodes):
            node.destroy_node()
        _try_shutdown()
        stop.ignore_further()
    return 0
