"""Running the twin's nodes as a process: rclpy.init, build, spin, shut down.

Shared by kinematics_node, safety_monitor and twin_container (both nodes in one process) so
that all start, fail and stop alike: exit code 0 on a normal shutdown (SIGINT/SIGTERM, also
while the nodes are still being built), 2 when start-up fails, with one line on stderr that
names the parameter and no traceback.
"""
from __future__ import annotations

import gc
import os
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class StartupError(Exception):
    """A parameter that stops start-up; the message names the key."""


def _try_shutdown() -> None:
    """rclpy.try_shutdown, where rclpy's signal thread may be shutting the context down at
    the same moment: rcl then says 'already called', and nothing is left to do."""
    try:
        rclpy.try_shutdown()
    except _rclpy.RCLError:
        if rclpy.ok():
            raise


def spin_node(node_class, name: str, args=None) -> int:
    """rclpy.init, build `node_class()`, spin it with the EventsExecutor; the exit code."""
    return spin_nodes([node_class], name, args)


PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def use_participant_profile(environ=os.environ) -> None:
    """Point Fast DDS at params/fastdds_profile.xml (a 1 s participant lease: peers notice a
    killed process within ~1 s, not 20 s) unless the environment names a profile already."""
    if not environ.get(PROFILE_ENV):
        from ..model.manipulator import package_share_path
        environ[PROFILE_ENV] = package_share_path('params', 'fastdds_profile.xml')


def spin_nodes(node_classes, name: str, args=None) -> int:
    """rclpy.init, build each of `node_classes` (in order, in one context: one DDS
    participant), spin them all with one EventsExecutor in this thread; the exit code."""
    use_participant_profile()
    try:
        rclpy.init(args=args)
    except Exception as error:  # noqa: BLE001 - e.g. an unreadable --params-file
        print(f'[{name}] cannot start: {error}', file=sys.stderr)
        return 2
    nodes = []
    try:
        for node_class in node_classes:
            nodes.append(node_class())
    except StartupError as error:
        print(f'[{name}] start-up failed: {error}', file=sys.stderr)
        for node in nodes:
            node.destroy_node()
        _try_shutdown()
        return 2
    except BaseException as error:
        # SIGINT/SIGTERM while the nodes were being built: rclpy's signal handler shut the
        # context down under them (create_publisher: 'context is invalid'). A normal stop,
        # as it would be a moment later in spin; anything else is a bug and propagates.
        stopped = (isinstance(error, (KeyboardInterrupt, ExternalShutdownException))
                   or not rclpy.ok())
        for node in nodes:
            node.destroy_node()
        _try_shutdown()
        if not stopped:
            raise
        print(f'[{name}] stopped during start-up', file=sys.stderr)
        return 0
    from rclpy.experimental import EventsExecutor
    executor = None
    try:
        # Everything built so far (modules, numba dispatchers, the model) lives as long as the
        # process: out of the collector's way, so that a full collection scans only what the
        # callbacks allocate (a collection over all of it stalled a callback for ~5 ms).
        gc.collect()
        gc.freeze()
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        # The EventsExecutor of rclpy 7.1.6 never runs a callback in spin() or in a wait
        # without timeout (it busy-loops); waits with a timeout work, so spin in 1 s slices.
        never = rclpy.Future()
        while rclpy.ok():
            executor.spin_until_future_complete(never, timeout_sec=1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        _try_shutdown()
    return 0
