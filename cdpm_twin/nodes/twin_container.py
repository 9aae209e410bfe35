"""The kinematics node and the safety monitor composed in one process (one DDS participant,
one EventsExecutor thread).

  ros2 run cdpm_twin twin_container --ros-args \
      --params-file params/kinematics_node.yaml --params-file params/safety_monitor.yaml

The same two nodes, names, topics, QoS and parameters as when each runs as its own process
(`bringup`, the default); only the `pose_to_check` hop stays inside the process, for less CPU
per command at the cost of fault isolation between the two (msg_docs/twin_container.md).
`--node-param NODE:KEY:=VALUE` (before `--ros-args`) sets a parameter of one node only.
"""
from __future__ import annotations

import argparse
import functools
import sys

from .kinematics_node import KinematicsNode
from .node_runner import spin_nodes
from .safety_monitor import SafetyMonitor

CONTAINER_NAME = 'twin_container'
# the monitor first: its pose_to_check reader exists before the kinematics node's writer
COMPOSED_NODES = (SafetyMonitor, KinematicsNode)
NODE_NAMES = ('safety_monitor', 'kinematics_node')     # of COMPOSED_NODES, in order


def node_overrides(specs) -> dict[str, list]:
    """`--node-param NODE:KEY:=VALUE` -> {node: [rclpy Parameter]}: a parameter of one of the
    two nodes (a `-p` would set it in both, and each refuses keys it does not know). VALUE
    is YAML, as for `-p`; an empty VALUE sets nothing (a launch argument left empty)."""
    import yaml
    from rclpy.parameter import Parameter
    out = {name: [] for name in NODE_NAMES}
    for spec in specs:
        node, sep, rest = spec.partition(':')
        key, sep2, value = rest.partition(':=')
        if not (sep and sep2 and key) or node not in out:
            raise ValueError(f'--node-param {spec!r}: expected NODE:KEY:=VALUE with NODE one '
                             f'of {", ".join(NODE_NAMES)}')
        if not value.strip():
            continue
        out[node].append(Parameter(key, value=yaml.safe_load(value)))
    return out


def main(args=None) -> int:
    """Both nodes in this process; exit code 0 on a normal shutdown, 2 when start-up of
    either fails (one line on stderr naming the key)."""
    import rclpy.utilities
    argv = sys.argv if args is None else args
    parser = argparse.ArgumentParser(prog=CONTAINER_NAME)
    parser.add_argument('--node-param', action='append', default=[],
                        metavar='NODE:KEY:=VALUE', help='a parameter of one node only')
    options = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    try:
        overrides = node_overrides(options.node_param)
    except Exception as error:  # noqa: BLE001 - a bad value (YAML, type): one line
        print(f'[{CONTAINER_NAME}] cannot start: {error}', file=sys.stderr)
        return 2
    nodes = [functools.partial(cls, parameter_overrides=overrides[name])
             if overrides[name] else cls for cls, name in zip(COMPOSED_NODES, NODE_NAMES)]
    return spin_nodes(nodes, CONTAINER_NAME, argv)


if __name__ == '__main__':
    sys.exit(main())
