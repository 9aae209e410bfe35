"""The kinematics node and the safety monitor composed in one process (one DDS participant,
one EventsExecutor thread).

  ros2 run cdpm_twin twin_container --ros-args \\
      --params-file params/kinematics_node.yaml --params-file params/safety_monitor.yaml

The same two nodes, with the same names, topics, QoS and parameters (each file is keyed by
its node's name) as when each runs as its own process (`bringup`, the default). What changes
is the hop between them: `pose_to_check` goes from the kinematics node's writer to the
monitor's reader inside the process (Fast DDS's intra-process delivery: no shared-memory
transport, no wake-up of another process), which saves one process's take-and-publish cost
and one scheduling hop per command (figures: README, Benchmarks row 4). The monitor stays
the only publisher of `approved_setpoints`, and other nodes' `pose_to_check` and
`rejected_commands` still reach it over DDS.

What is given up: fault isolation between the two. A crash of either ends both, which leaves
the actuators without approved setpoints (fail-silent, not unsafe); a kinematics callback
that runs long delays the monitor's checks of other sources. So separate processes stay the
default; compose where latency and CPU per command matter more.
"""
from __future__ import annotations

import sys

from .kinematics_node import KinematicsNode
from .node_runner import spin_nodes
from .safety_monitor import SafetyMonitor

CONTAINER_NAME = 'twin_container'
# the monitor first: its pose_to_check reader exists before the kinematics node's writer
COMPOSED_NODES = (SafetyMonitor, KinematicsNode)


def main(args=None) -> int:
    """Both nodes in this process; exit code 0 on a normal shutdown, 2 when start-up of
    either fails (one line on stderr naming the key)."""
    return spin_nodes(COMPOSED_NODES, CONTAINER_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
