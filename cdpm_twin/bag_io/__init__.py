"""Bag I/O: rosbag2 bags (MCAP storage) that survive a killed recorder.

One concept per module, none imports rclpy at import time except :mod:`.replay`:

* :mod:`.qos` — offered-QoS profiles as rosbag2 stores them.
* :mod:`.msgdefs` — ``ros2msg`` message definitions and type hashes.
* :mod:`.metadata` — BagMetadata (version 9): ``metadata.yaml`` (atomic) and the ``rosbag2``
  MCAP record.
* :mod:`.writer` — :class:`~.writer.BagWriter`: small chunks, periodic flush + fsync, splits.
* :mod:`.reader` — tolerant MCAP scanning and :func:`~.reader.read_bag_messages`.
* :mod:`.recover` — :func:`~.recover.recover_bag` and the ``main_recover`` CLI.
* :mod:`.replay` — :func:`~.replay.replay_bag` (publishes through an rclpy node).
"""
from .reader import BagMessage, bag_files, bag_topics, read_bag_messages, read_bag_records
from .recover import RecoveryReport, main_recover, recover_bag
from .writer import BagExistsError, BagWriter

__all__ = ['BagExistsError', 'BagMessage', 'BagWriter', 'RecoveryReport', 'bag_files',
           'bag_topics', 'main_recover', 'read_bag_messages', 'read_bag_records',
           'recover_bag']
