"""Offered-QoS profiles as rosbag2 stores them: plain dicts, no rclpy.

rosbag2 (bag format version 9) keeps, per topic, the list of QoS profiles that the
publishers offered when the recorder subscribed. In metadata.yaml it is a YAML list of
mappings; in each MCAP channel's metadata it is the same list dumped to a YAML string under
the key ``offered_qos_profiles``. Policy values are lower-case names (``keep_last``,
``reliable``, ``transient_local`` ...); durations are ``{sec, nsec}`` with
``{9223372036, 854775807}`` meaning infinite (RMW_DURATION_INFINITE).
"""
from __future__ import annotations

from typing import Any, Dict, Iterable, List, Mapping

import yaml

QosDict = Dict[str, Any]

#: rmw's "infinite" duration, as rosbag2 writes it.
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}
_INFINITE_NS = 9223372036854775807

_HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
_RELIABILITY = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
_DURABILITY = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
_LIVELINESS = ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
               'best_available')


def duration_dict(nanoseconds: int) -> Dict[str, int]:
    """``{sec, nsec}`` of a duration given in ns (>= INT64_MAX means infinite)."""
    if nanoseconds >= _INFINITE_NS:
        return dict(INFINITE_DURATION)
    return {'sec': int(nanoseconds // 1_000_000_000), 'nsec': int(nanoseconds % 1_000_000_000)}


def make_qos(
    *,
    history: str = 'keep_last',
    depth: int = 10,
    reliability: str = 'reliable',
    durability: str = 'volatile',
    deadline_ns: int = 0,
    lifespan_ns: int = 0,
    liveliness: str = 'automatic',
    liveliness_lease_duration_ns: int = 0,
    avoid_ros_namespace_conventions: bool = False,
) -> QosDict:
    """One offered-QoS profile in rosbag2's v9 form. Durations in ns (0 = default)."""
    for value, allowed in ((history, _HISTORY), (reliability, _RELIABILITY),
                           (durability, _DURABILITY), (liveliness, _LIVELINESS)):
        if value not in allowed:
            raise ValueError(f'QoS policy value {value!r} is not one of {allowed}')
    return {
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': duration_dict(deadline_ns),
        'lifespan': duration_dict(lifespan_ns),
        'liveliness': liveliness,
        'liveliness_lease_duration': duration_dict(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


def normalise_qos_list(profiles: Iterable[Mapping[str, Any]]) -> List[QosDict]:
    """Plain-dict copies (YAML-safe) of ``profiles``."""
    out = []
    for p in profiles:
        d = dict(p)
        for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            if key in d:
                d[key] = {'sec': int(d[key]['sec']), 'nsec': int(d[key]['nsec'])}
        out.append(d)
    return out


def dump_qos_yaml(profiles: Iterable[Mapping[str, Any]]) -> str:
    """The YAML string rosbag2 puts in an MCAP channel's ``offered_qos_profiles`` metadata:
    ``serialize_rclcpp_qos_vector`` (rosbag2_storage/src/rosbag2_storage/qos.cpp, jazzy) dumps
    a YAML sequence, so no profile is ``[]``, not an empty string."""
    profiles = normalise_qos_list(profiles)
    if not profiles:
        return '[]'
    return yaml.safe_dump(profiles, default_flow_style=False, sort_keys=False).strip()


# libyaml's safe loader where PyYAML has it (its wheels do): the same documents as
# yaml.SafeLoader about 10x faster; reading a bag parses each channel's QoS text and the
# metadata, which dominated reading a small bag
_YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def load_yaml(document):
    """`yaml.safe_load` of a str or a text stream, with libyaml when available."""
    return yaml.load(document, Loader=_YAML_LOADER)


def parse_qos_yaml(text: str) -> List[QosDict]:
    """Inverse of :func:`dump_qos_yaml`; '' gives []."""
    if not text or not text.strip():
        return []
    data = load_yaml(text)
    if isinstance(data, str):  # rosbag2 <= v8 stored a YAML string inside YAML
        data = load_yaml(data)
    return normalise_qos_list(data or [])
