"""Replay node: publishes a bag's pose commands (or any topics) with their recorded timing.

``ros2 run cdpm_twin replay BAG [--rate R] [--loop] [--remap FROM:=TO ...] [--topics T ...]``
(or ``python -m cdpm_twin.nodes.replay ...``). Options: msg_docs/replay.md. Exits 0 when
the bag has been played (or on SIGINT/SIGTERM), 2 on bad arguments or a missing bag (or a
ROS parameter given to it: it has none, and refuses unknown keys as every node does). The
process runs on :mod:`cdpm_twin.nodes.node_runner` (`run_node`): the same signals, shutdown
and exit codes as the other nodes; the replay itself runs in the main thread.
"""
from __future__ import annotations

import argparse
import functools
import os
import sys
from typing import Dict, Optional, Sequence

from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from cdpm_twin.bag_io.replay import DEFAULT_TOPICS, replay_bag
from .node_runner import run_node
from .parameters import declare_table

NODE_NAME = 'replay'
# no ROS parameters: the replay is configured by its command line (build_parser)
PARAMETERS: dict = {}


class Replay(Node):
    """Node 'replay': the publishers of a replayed bag (bag_io.replay.replay_bag)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        declare_table(self, PARAMETERS)     # refuses a key meant for it (nodes/parameters.py)


def _remap_pair(text: str) -> tuple:
    if ':=' not in text:
        raise argparse.ArgumentTypeError(f'remap {text!r} is not FROM:=TO')
    src, dst = text.split(':=', 1)
    if not src or not dst:
        raise argparse.ArgumentTypeError(f'remap {text!r} is not FROM:=TO')
    return src, dst


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError('must be > 0')
    return value


def split_remaps(argv: Sequence[str]) -> tuple:
    """Take ``--remap FROM:=TO ...`` (and ``--remap=FROM:=TO``) out of ``argv``.

    rcl treats any bare ``FROM:=TO`` word as a ROS remapping argument and
    ``remove_ros_args`` drops it, so these values are collected before rclpy sees argv.
    Returns (argv without them, list of 'FROM:=TO' strings).
    """
    rest, remaps, i = [], [], 0
    argv = list(argv)
    while i < len(argv):
        word = argv[i]
        if word == '--ros-args':
            rest.extend(argv[i:])
            break
        if word.startswith('--remap='):
            remaps.append(word[len('--remap='):])
        elif word == '--remap':
            i += 1
            while i < len(argv) and not argv[i].startswith('-'):
                remaps.append(argv[i])
                i += 1
            continue
        else:
            rest.append(word)
        i += 1
    return rest, remaps


def build_parser() -> argparse.ArgumentParser:
    """The replay command line (without ROS arguments)."""
    p = argparse.ArgumentParser(prog='ros2 run cdpm_twin replay',
                                description='Replay a bag with its recorded timing.')
    p.add_argument('bag', help='bag directory (or one .mcap file)')
    p.add_argument('--rate', type=_positive, default=1.0,
                   help='rate factor: 2 plays twice as fast (default 1)')
    p.add_argument('--loop', action='store_true', help='play again and again until stopped')
    # Only for --help: split_remaps() takes the values out before parsing (see there).
    p.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                   help='publish bag topic FROM on topic TO')
    p.add_argument('--topics', nargs='+', default=list(DEFAULT_TOPICS), metavar='TOPIC',
                   help='bag topics to replay (default: %(default)s)')
    p.add_argument('--all-topics', action='store_true', help='replay every topic of the bag')
    p.add_argument('--wait-subscribers', type=int, default=1, metavar='N',
                   help='wait until each publisher has N subscribers before starting '
                        '(default 1; 0 = do not wait)')
    p.add_argument('--wait-timeout', type=float, default=2.0, metavar='S',
                   help='give up waiting for subscribers after S seconds (default 2)')
    p.add_argument('--delay', type=float, default=0.0, metavar='S',
                   help='extra delay before the first message [s]')
    p.add_argument('--qos-depth', type=int, default=100, metavar='N',
                   help='publisher history depth (default 100)')
    return p


def main(args: Optional[Sequence[str]] = None) -> int:
    """Entry point; ``args`` is a full argv (program name first), default sys.argv."""
    argv, remap_words = split_remaps(sys.argv if args is None else args)
    parser = build_parser()
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        opts.remap = [_remap_pair(w) for w in remap_words]
    except argparse.ArgumentTypeError as exc:
        parser.error(str(exc))
    if not os.path.exists(opts.bag):
        print(f'replay: no bag at {opts.bag}', file=sys.stderr)
        return 2
    return run_node(Replay, NODE_NAME, argv, functools.partial(_replay, opts))


def _replay(opts, node: Node, stop_requested) -> None:
    """Play the bag of `opts` through `node` until it ends (or a stop is requested)."""
    remap: Dict[str, str] = dict(opts.remap)
    result = replay_bag(
        node, opts.bag, None if opts.all_topics else opts.topics, rate_factor=opts.rate,
        loop=opts.loop, remap=remap, qos_depth=opts.qos_depth,
        wait_for_subscribers=opts.wait_subscribers, wait_timeout_s=opts.wait_timeout,
        start_delay_s=opts.delay, should_stop=stop_requested)
    counts = ', '.join(f'{t}: {n}' for t, n in result.counts.items()) or 'nothing'
    node.get_logger().info(f'replayed {counts} in {result.duration_s:.3f} s '
                           f'({result.loops} loop(s))'
                           + (', interrupted' if result.interrupted else ''))


if __name__ == '__main__':
    sys.exit(main())
