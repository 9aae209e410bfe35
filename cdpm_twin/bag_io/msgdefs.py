"""ROS 2 message definitions and type hashes for MCAP schemas, without rclpy.

rosbag2 stores, per message type, an MCAP schema named like ``sensor_msgs/msg/JointState``
with encoding ``ros2msg`` whose data is the type's .msg text followed by every dependency,
each after a separator line of 80 ``=`` and a line ``MSG: pkg/Type``.

The schema text is built as rosbag2 Jazzy builds it (port of
``LocalMessageDefinitionSource::get_full_text``,
rosbag2_cpp/src/rosbag2_cpp/message_definitions/local_message_definition_source.cpp, branch
``jazzy``): the installed .msg files verbatim, comments included, dependencies depth first in
sorted order, named as the .msg writes them. Where a file is not installed the text comes from
rosbags' Jazzy typestore (equivalent definitions without comments). Field definitions and type
hashes come from that typestore; a type it does not know is loaded from the installed
``share/<pkg>/msg/<Type>.msg`` files (AMENT_PREFIX_PATH and sys.prefix).
"""
from __future__ import annotations

import functools
import os
import re
import sys
import threading
from dataclasses import dataclass
from typing import List, Optional

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
HEADER_TYPE = 'std_msgs/msg/Header'
SEPARATOR = '=' * 80

# The regular expressions and primitive names of local_message_definition_source.cpp.
_PACKAGE_TYPENAME = re.compile(r'^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$')
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset(('bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'))

_lock = threading.Lock()
_store = None


@dataclass(frozen=True)
class MessageDefinition:
    """What a bag needs to know about one message type."""

    typename: str          #: e.g. ``sensor_msgs/msg/JointState``
    text: str              #: concatenated .msg definitions (schema data)
    rihs01: str            #: type description hash, ``RIHS01_<64 hex>``
    leading_header: bool   #: first field is ``std_msgs/Header`` (stamp readable from CDR)
    encoding: str = SCHEMA_ENCODING


def typestore():
    """The process-wide rosbags typestore (Jazzy), extended on demand with installed types."""
    global _store
    with _lock:
        if _store is None:
            _store = get_typestore(Stores.ROS2_JAZZY)
        return _store


def _share_dirs() -> List[str]:
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [os.path.join(p, 'share') for p in prefixes]


def _find_msg_file(typename: str) -> Optional[str]:
    pkg, _kind, name = typename.split('/')
    for share in _share_dirs():
        path = os.path.join(share, pkg, 'msg', name + '.msg')
        if os.path.isfile(path):
            return path
    return None


def _register_from_share(typename: str, seen: Optional[set] = None) -> None:
    """Register ``typename`` and its dependencies from installed .msg files."""
    store = typestore()
    seen = set() if seen is None else seen
    if typename in store.fielddefs or typename in seen:
        return
    seen.add(typename)
    path = _find_msg_file(typename)
    if path is None:
        raise KeyError(f'message type {typename!r} is neither in the Jazzy typestore nor '
                       f'installed under {_share_dirs()}')
    with open(path, encoding='utf-8') as f:
        types = get_types_from_msg(f.read(), typename)
    # Dependencies first, so that the store can resolve every field.
    for _consts, fields in types.values():
        for _fname, (_nodetype, detail) in fields:
            for dep in _names_in(detail):
                _register_from_share(dep, seen)
    with _lock:
        store.register(types)


def _names_in(detail) -> List[str]:
    """Message type names referenced by a rosbags field description."""
    out = []
    if isinstance(detail, str) and detail.count('/') == 2:
        out.append(detail)
    elif isinstance(detail, tuple):
        for item in detail:
            out.extend(_names_in(item))
    return out


def _msg_dependencies(text: str, package: str) -> List[str]:
    """Non-primitive field types of a .msg text, sorted (rosbag2 keeps them in a std::set)."""
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name not in _PRIMITIVES:
            deps.add(name if '/' in name else f'{package}/{name}')
    return sorted(deps)


def rosbag2_full_text(typename: str) -> Optional[str]:
    """The ``ros2msg`` schema text rosbag2 Jazzy writes for ``typename``, from the installed
    .msg files; None if one of them is not installed."""
    seen: set = set()

    def append(name: str) -> Optional[str]:
        match = _PACKAGE_TYPENAME.match(name)
        if match is None:
            return None
        path = _find_msg_file(f'{match.group(1)}/msg/{match.group(2)}')
        if path is None:
            return None
        with open(path, encoding='utf-8', newline='') as f:
            result = f.read()
        for dep in _msg_dependencies(result, match.group(1)):
            if dep not in seen:
                seen.add(dep)
                text = append(dep)
                if text is None:
                    return None
                result += f'\n{SEPARATOR}\nMSG: {dep}\n' + text
        return result
    return append(typename)


@functools.lru_cache(maxsize=None)
def message_definition(typename: str) -> MessageDefinition:
    """The :class:`MessageDefinition` of ``typename`` (``pkg/msg/Type``).

    Raises KeyError when the type is unknown and not installed.
    """
    if typename.count('/') != 2:
        raise KeyError(f'expected a type name like pkg/msg/Type, got {typename!r}')
    store = typestore()
    if typename not in store.fielddefs:
        _register_from_share(typename)
    text = rosbag2_full_text(typename)
    if text is None:
        text, _fmt = store.generate_msgdef(typename, ros_version=2)
    rihs01 = store.hash_rihs01(typename)
    fields = store.fielddefs[typename][1]
    leading = bool(fields) and fields[0][1][1] == HEADER_TYPE
    return MessageDefinition(typename, text, rihs01, leading)
