"""rosbag2 bag metadata (bag format version 9): ``metadata.yaml`` and the MCAP record.

rosbag2 Jazzy keeps one BagMetadata in two places: ``metadata.yaml`` (the mapping under the
single key ``rosbag2_bagfile_information``) and, in each .mcap file, a ``rosbag2`` metadata
record whose ``serialized_metadata`` holds the *bare* mapping (:func:`serialize_metadata`).
The keys and their order are those of rosbag2's encoder; metadata.yaml is always replaced
atomically. Sources read and details: doc/design.md §14.4.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import yaml

from .qos import load_yaml, normalise_qos_list

METADATA_FILE = 'metadata.yaml'
METADATA_KEY = 'rosbag2_bagfile_information'   #: metadata.yaml's only top-level key
RECORD_NAME = 'rosbag2'                        #: name of the MCAP metadata record
RECORD_KEY = 'serialized_metadata'             #: its only key (Jazzy; Iron wrote ROS_DISTRO)
BAG_VERSION = 9                                #: BagMetadata::version in Jazzy
STORAGE_ID = 'mcap'
ROS_DISTRO = 'jazzy'


@dataclass
class TopicInfo:
    """One topic of a bag: the ``topic_metadata`` block plus its message count."""

    name: str                    #: fully qualified, e.g. ``/pose_command``
    type: str                    #: e.g. ``sensor_msgs/msg/JointState``
    offered_qos_profiles: List[Dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ''
    serialization_format: str = 'cdr'
    message_count: int = 0


@dataclass
class FileInfo:
    """One storage file: path relative to the bag directory, times in ns since the epoch."""

    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


def build_metadata(topics: List[TopicInfo], files: List[FileInfo], *,
                   compression_format: str = '', compression_mode: str = '',
                   custom_data: Optional[Dict[str, str]] = None) -> Dict[str, Any]:
    """The bare BagMetadata mapping (as in the MCAP record; metadata.yaml nests it under
    :data:`METADATA_KEY`). Bag start/duration [ns] are taken over the files with messages."""
    with_msgs = [f for f in files if f.message_count]
    start = min((f.starting_time_ns for f in with_msgs), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in with_msgs), default=0)
    info = {
        'version': BAG_VERSION,
        'storage_identifier': STORAGE_ID,
        'duration': {'nanoseconds': int(end - start)},
        'starting_time': {'nanoseconds_since_epoch': int(start)},
        'message_count': int(sum(t.message_count for t in topics)),
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': t.name,
                    'type': t.type,
                    'serialization_format': t.serialization_format,
                    'offered_qos_profiles': normalise_qos_list(t.offered_qos_profiles),
                    'type_description_hash': t.type_description_hash,
                },
                'message_count': int(t.message_count),
            }
            for t in topics
        ],
        'compression_format': compression_format,
        'compression_mode': compression_mode,
        'relative_file_paths': [f.path for f in files],
        'files': [
            {
                'path': f.path,
                'starting_time': {'nanoseconds_since_epoch': int(f.starting_time_ns)},
                'duration': {'nanoseconds': int(f.duration_ns)},
                'message_count': int(f.message_count),
            }
            for f in files
        ],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ROS_DISTRO,
    }
    return info


def dump_metadata(metadata: Dict[str, Any]) -> str:
    """YAML text of a mapping (key order kept, as rosbag2 writes it)."""
    return yaml.safe_dump(metadata, default_flow_style=False, sort_keys=False)


def serialize_metadata(metadata: Dict[str, Any]) -> str:
    """``serialized_metadata`` of the ``rosbag2`` MCAP record: the bare BagMetadata YAML
    (``MetadataIo::serialize_metadata`` / ``MCAPStorage::update_metadata``)."""
    if METADATA_KEY in metadata:
        raise ValueError(f'serialize the bare BagMetadata, not the {METADATA_KEY} wrapper')
    return dump_metadata(metadata)


def write_metadata(bag_dir: str, metadata: Dict[str, Any], *, fsync: bool = True) -> str:
    """Atomically replace ``bag_dir/metadata.yaml`` with the bare mapping ``metadata``
    (from :func:`build_metadata`) under :data:`METADATA_KEY`; returns the file's path."""
    path = os.path.join(bag_dir, METADATA_FILE)
    tmp = path + '.tmp'
    with open(tmp, 'w', encoding='utf-8') as f:
        f.write(dump_metadata({METADATA_KEY: metadata}))
        f.flush()
        if fsync:
            os.fsync(f.fileno())
    os.replace(tmp, path)
    if fsync:
        _fsync_dir(bag_dir)
    return path


def read_metadata(bag_dir: str) -> Optional[Dict[str, Any]]:
    """The bare mapping of ``bag_dir/metadata.yaml``, or None if missing or unreadable."""
    path = os.path.join(bag_dir, METADATA_FILE)
    try:
        with open(path, encoding='utf-8') as f:
            data = load_yaml(f)
        return data[METADATA_KEY]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return None


def _fsync_dir(path: str) -> None:
    """Make a rename in ``path`` durable (POSIX); ignored where directories cannot be opened."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
