"""Our bags against rosbag2 Jazzy's MCAP storage plugin, record by record.

Issue 15: the ``rosbag2`` metadata record was written wrapped in
``rosbag2_bagfile_information:``, which rosbag2's reader cannot decode, and no test caught it
because both readers in the tests ignore that record. So this module checks every MCAP record
against two independent references:

* the bag that rosbags' own ``rosbags.rosbag2.Writer`` (MCAP storage, version 9) writes for the
  same topics, types, QoS and messages, read with the ``mcap`` library's raw record stream;
* rosbag2's C++ source, branch ``jazzy`` (0.26.x) of github.com/ros2/rosbag2, ported below
  where rosbag2 decides what a bag holds:
  - ``rosbag2_storage_mcap/src/mcap_storage.cpp``: ``create_topic`` (schema name/encoding/data,
    channel metadata ``offered_qos_profiles`` + ``topic_type_hash``), ``write_lock_free``
    (sequence 0), ``update_metadata`` (record ``rosbag2`` with the single key
    ``serialized_metadata`` = ``YAML::Dump`` of the bare BagMetadata), ``read_metadata`` (every
    ``rosbag2`` record found through the summary's metadata index is decoded);
  - ``rosbag2_storage/include/rosbag2_storage/yaml.hpp``: ``convert<BagMetadata>::decode``, the
    keys the reader requires (:func:`decode_bag_metadata`);
  - ``rosbag2_storage/src/rosbag2_storage/qos.cpp``: the v9 QoS form;
  - ``rosbag2_storage/src/rosbag2_storage/metadata_io.cpp``: metadata.yaml is the same mapping
    under ``rosbag2_bagfile_information``;
  - ``rosbag2_cpp/src/rosbag2_cpp/message_definitions/local_message_definition_source.cpp``:
    the schema text (:func:`rosbag2_full_text`).

Where rosbags and rosbag2 differ, rosbag2's source is the authority (it is what ``ros2 bag
play`` / ``ros2 bag info`` run): rosbags writes no ``topic_type_hash`` channel metadata, a
schema text without the .msg comments, ``ros_distro: rosbags`` and its own library string.
Those fields are checked against rosbag2's rule instead of rosbags' bag.
"""
import functools
import io
import os
import re
import struct
import sys
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from cdpm_twin.bag_io.cdr import serialize
from cdpm_twin.bag_io.qos import make_qos
from cdpm_twin.bag_io.reader import bag_files
from cdpm_twin.bag_io.recover import recover_bag
from cdpm_twin.bag_io.writer import BagWriter
from cdpm_twin.model.manipulator import package_share_path

T0 = 1_700_000_000_000_000_000   # ns since the epoch
INF_NS = 9223372036854775807     # RMW_DURATION_INFINITE in ns
SEPARATOR = '=' * 80

# What Fast DDS reports for a discovered publisher (history unknown, depth 0, infinite
# durations): the offered profiles the recorder really stores.
OFFERED = make_qos(history='unknown', depth=0, deadline_ns=INF_NS, lifespan_ns=INF_NS,
                   liveliness_lease_duration_ns=INF_NS)

# The recorder's topic set (cdpm_twin.nodes.recorder.DEFAULT_TOPICS, types from
# msg_docs/topics.md), plus a std_msgs/String topic without any offered profile.
TOPICS = {
    '/pose_command': ('sensor_msgs/msg/JointState', [OFFERED]),
    '/pose_command_6dof': ('geometry_msgs/msg/PoseStamped',
                           [dict(OFFERED, reliability='best_effort')]),
    '/candidate_setpoints': ('sensor_msgs/msg/JointState', [OFFERED]),
    '/pose_to_check': ('sensor_msgs/msg/JointState', [OFFERED]),
    '/approved_setpoints': ('sensor_msgs/msg/JointState', [OFFERED]),
    '/verdict': ('diagnostic_msgs/msg/DiagnosticStatus',
                 [dict(OFFERED, durability='transient_local')]),
    '/clearances': ('sensor_msgs/msg/JointState', [OFFERED]),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray',
                     [OFFERED, make_qos(depth=10, deadline_ns=2_500_000_000)]),
    '/markers': ('visualization_msgs/msg/MarkerArray', [OFFERED]),
    '/notes': ('std_msgs/msg/String', []),
}
PER_TOPIC = 6

# Top-level keys of YAML::convert<BagMetadata>::encode (yaml.hpp, jazzy), in its order.
BAG_METADATA_KEYS = ['version', 'storage_identifier', 'duration', 'starting_time',
                     'message_count', 'topics_with_message_count', 'compression_format',
                     'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                     'ros_distro']
TOPIC_METADATA_KEYS = ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                       'type_description_hash']
# convert<rclcpp::QoS>::encode (qos.cpp, jazzy), v9: policies as lower-case names.
QOS_KEYS = ['history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
            'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions']
QOS_NAMES = {
    'history': {'system_default', 'keep_last', 'keep_all', 'unknown'},
    'reliability': {'system_default', 'reliable', 'best_effort', 'unknown', 'best_available'},
    'durability': {'system_default', 'transient_local', 'volatile', 'unknown',
                   'best_available'},
    'liveliness': {'system_default', 'automatic', 'manual_by_node', 'manual_by_topic',
                   'unknown', 'best_available'},
}


def make_message(topic, k):
    """Message k of ``topic`` (content identifies it)."""
    sec, nsec = divmod(T0 + k * 10_000_000, 1_000_000_000)
    typename = TOPICS[topic][0]
    if typename == 'sensor_msgs/msg/JointState':
        m = JointState(name=['x', 'y', 'z'], position=[k * 0.001, 0.1, 2.0])
    elif typename == 'geometry_msgs/msg/PoseStamped':
        m = PoseStamped()
        m.pose.position.x = k * 0.01
        m.pose.orientation.w = 1.0
    elif typename == 'diagnostic_msgs/msg/DiagnosticStatus':
        return DiagnosticStatus(level=bytes([k % 3]), name='safety', message=f'verdict {k}',
                                values=[KeyValue(key='k', value=str(k))])
    elif typename == 'diagnostic_msgs/msg/DiagnosticArray':
        m = DiagnosticArray(status=[DiagnosticStatus(name=f's{k}', message='ok')])
    elif typename == 'visualization_msgs/msg/MarkerArray':
        return MarkerArray(markers=[Marker(ns='cables', id=i) for i in range(k % 3 + 1)])
    else:
        return String(data=f'note {k}')
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
    m.header.frame_id = 'world'
    return m


@functools.lru_cache(maxsize=None)
def messages():
    """(topic, log time [ns], CDR bytes), interleaved over the topics. Made once: rclpy's
    serialiser leaves alignment padding uninitialised, so two runs differ in those bytes."""
    out = []
    for k in range(PER_TOPIC):
        for i, topic in enumerate(TOPICS):
            out.append((topic, T0 + k * 10_000_000 + i * 1000, serialize(make_message(topic, k))))
    return tuple(out)


def rosbags_qos(p):
    """A :func:`make_qos` dict as rosbags' Qos."""
    def t(d):
        return QosTime(d['sec'], d['nsec'])
    return Qos(QosHistory[p['history'].upper()], p['depth'],
               QosReliability[p['reliability'].upper()], QosDurability[p['durability'].upper()],
               t(p['deadline']), t(p['lifespan']), QosLiveliness[p['liveliness'].upper()],
               t(p['liveliness_lease_duration']), p['avoid_ros_namespace_conventions'])


def write_ours(path, **kwargs):
    with BagWriter(str(path), fsync=False, **kwargs) as w:
        for topic, (typename, qos) in TOPICS.items():
            w.add_topic(topic, typename, offered_qos_profiles=qos)
        for topic, t, data in messages():
            w.write(topic, data, t)
    return path


def write_rosbags(path):
    store = get_typestore(Stores.ROS2_JAZZY)
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {topic: w.add_connection(topic, typename, typestore=store,
                                     offered_qos_profiles=[rosbags_qos(p) for p in qos])
             for topic, (typename, qos) in TOPICS.items()}
    for topic, t, data in messages():
        w.write(conns[topic], t, data)
    w.close()
    return path


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('conformance')
    return write_ours(tmp / 'ours'), write_rosbags(tmp / 'rosbags')


def raw_records(path):
    """Every record of an MCAP file in file order, inside chunks too (mcap's stream reader)."""
    with open(path, 'rb') as f:
        return list(StreamReader(f, skip_magic=False, emit_chunks=False).records)


def of_type(records, cls):
    return [r for r in records if isinstance(r, cls)]


# -- rosbag2's rules, ported -----------------------------------------------------------------
def rosbag2_full_text(root):
    """The schema data rosbag2 Jazzy writes for ``root`` (``pkg/msg/Type``): a port of
    LocalMessageDefinitionSource::get_full_text for .msg files. The root file's text verbatim,
    then, depth first, every dependency not seen yet (in std::set order, named as written in
    the .msg) after ``\\n`` + 80 ``=`` + ``\\nMSG: <name>\\n``."""
    field_type = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
    primitives = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                  'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'}
    share = Path(sys.prefix) / 'share'
    seen = set()

    def text_of(name):
        pkg, typ = re.match(r'^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$', name).groups()
        return pkg, (share / pkg / 'msg' / f'{typ}.msg').read_text(encoding='utf-8')

    def append(name):
        pkg, text = text_of(name)
        deps = set()
        for m in field_type.finditer(text):
            t = m.group(1)
            if t not in primitives:
                deps.add(t if '/' in t else f'{pkg}/{t}')
        result = text
        for dep in sorted(deps):
            if dep not in seen:
                seen.add(dep)
                result += f'\n{SEPARATOR}\nMSG: {dep}\n' + append(dep)
        return result
    return append(root)


def _scalar(node, key, types=(str, int, float, bool)):
    """node[key].as<T>() of yaml-cpp: the key must exist and hold a scalar (not null)."""
    assert isinstance(node, dict) and key in node, f'rosbag2 requires key {key!r}'
    value = node[key]
    assert isinstance(value, types) and value is not None, f'{key}: {value!r}'
    return value


def _uint(node, key):
    value = _scalar(node, key, (int,))
    assert not isinstance(value, bool) and value >= 0, f'{key}: {value!r}'
    return value


def decode_qos(node, ordered=True):
    """convert<rclcpp::QoS>::decode (qos.cpp, jazzy) for the v9 form; ``ordered``: also in
    the key order of its encode (what rosbag2 writes; rosbags sorts the keys)."""
    assert isinstance(node, dict), node
    keys = list(node) if ordered else sorted(node)
    want = QOS_KEYS if ordered else sorted(QOS_KEYS)
    assert keys == want, f'QoS keys {list(node)} (rosbag2 encodes {QOS_KEYS})'
    for policy, names in QOS_NAMES.items():
        assert node[policy] in names, f'{policy}: {node[policy]!r}'
    _uint(node, 'depth')
    for d in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        assert (list(node[d]) if ordered else sorted(node[d])) == (
            ['sec', 'nsec'] if ordered else ['nsec', 'sec'])
        _uint(node[d], 'sec')
        _uint(node[d], 'nsec')
    assert isinstance(node['avoid_ros_namespace_conventions'], bool)
    return node


def decode_bag_metadata(node, ordered=True):
    """A strict port of YAML::convert<rosbag2_storage::BagMetadata>::decode (yaml.hpp, jazzy):
    every key the reader reads for version 9 must be there, with the type it converts to.
    Returns ``node`` (a bare BagMetadata mapping)."""
    assert isinstance(node, dict), f'BagMetadata must be a mapping, got {type(node)}'
    version = _scalar(node, 'version', (int,))
    assert version == 9, f'version {version} (rosbag2 Jazzy writes 9, bag_metadata.hpp)'
    _scalar(node, 'storage_identifier', (str,))
    _uint(node['duration'], 'nanoseconds')
    _uint(node['starting_time'], 'nanoseconds_since_epoch')
    _uint(node, 'message_count')
    topics = node.get('topics_with_message_count')
    assert isinstance(topics, list), 'topics_with_message_count must be a sequence'
    for t in topics:
        md = t['topic_metadata']
        for key in ('name', 'type', 'serialization_format', 'type_description_hash'):
            _scalar(md, key, (str,))
        assert isinstance(md['offered_qos_profiles'], list), \
            'v9 offered_qos_profiles must be a YAML sequence, not a string'
        for q in md['offered_qos_profiles']:
            decode_qos(q, ordered)
        _uint(t, 'message_count')
    paths = node.get('relative_file_paths')
    assert isinstance(paths, list) and all(isinstance(p, str) for p in paths)
    _scalar(node, 'compression_format', (str,))
    _scalar(node, 'compression_mode', (str,))
    files = node.get('files')
    assert isinstance(files, list)
    for f in files:
        _scalar(f, 'path', (str,))
        _uint(f['starting_time'], 'nanoseconds_since_epoch')
        _uint(f['duration'], 'nanoseconds')
        _uint(f, 'message_count')
    assert 'custom_data' in node, 'rosbag2 requires key custom_data (version >= 6)'
    custom = node['custom_data']
    assert custom is None or (isinstance(custom, dict) and all(
        isinstance(k, str) and isinstance(v, str) for k, v in custom.items()))
    _scalar(node, 'ros_distro', (str,))
    return node


def rosbag2_records(path):
    """The ``rosbag2`` metadata records that rosbag2's reader decodes: those the summary's
    metadata index points at (McapReader::metadataIndexes), in index order."""
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        out = []
        for index in summary.metadata_indexes:
            if index.name != 'rosbag2':
                continue
            f.seek(index.offset)
            opcode, length = struct.unpack('<BQ', f.read(9))
            assert opcode == Opcode.METADATA and index.length == 9 + length
            record = Metadata.read(ReadDataStream(io.BytesIO(f.read(length))))
            assert record.name == 'rosbag2'
            out.append(record)
    return out


def check_rosbag2_file(path, bag_dir):
    """What rosbag2 Jazzy reads from one .mcap file must decode. Returns the last (winning)
    BagMetadata of the file."""
    records = raw_records(path)
    header = records[0]
    assert isinstance(header, Header) and header.profile == 'ros2'
    assert header.library  # free-form; rosbag2 neither checks nor reads it
    indexed = rosbag2_records(path)
    assert indexed, f'{path}: no rosbag2 metadata record in the summary index'
    assert len(indexed) == len([m for m in of_type(records, Metadata) if m.name == 'rosbag2'])
    decoded = []
    for m in indexed:
        # update_metadata writes exactly this one key (ROS_DISTRO was Iron's key; Jazzy only
        # reads it as a fallback)
        assert list(m.metadata) == ['serialized_metadata'], list(m.metadata)
        node = yaml.safe_load(m.metadata['serialized_metadata'])
        assert isinstance(node, dict) and 'rosbag2_bagfile_information' not in node, \
            'serialized_metadata must be the bare BagMetadata (MetadataIo::serialize_metadata)'
        assert list(node) == BAG_METADATA_KEYS
        decoded.append(decode_bag_metadata(node))
    for s in {s.id: s for s in of_type(records, Schema)}.values():
        assert s.encoding == 'ros2msg' and s.name.count('/msg/') == 1
        assert s.data.decode('utf-8') == rosbag2_full_text(s.name)
    schemas = {s.id: s for s in of_type(records, Schema)}
    # chunks repeat the channel records: check each distinct one once
    for c in {(c.id, tuple(sorted(c.metadata.items()))): c
              for c in of_type(records, Channel)}.values():
        assert c.message_encoding == 'cdr'
        assert sorted(c.metadata) == ['offered_qos_profiles', 'topic_type_hash']
        qos = yaml.safe_load(c.metadata['offered_qos_profiles'])
        assert isinstance(qos, list), 'serialize_rclcpp_qos_vector dumps a YAML sequence'
        for q in qos:
            decode_qos(q)
        assert re.fullmatch(r'RIHS01_[0-9a-f]{64}', c.metadata['topic_type_hash'])
        assert c.metadata['topic_type_hash'] == rosidl_hash(schemas[c.schema_id].name)
    for m in of_type(records, Message):
        assert m.sequence == 0   # write_lock_free: mcap_msg.sequence = 0
    return decoded[-1]


def rosidl_hash(typename):
    """The type hash rosidl generated for ``typename`` (share/<pkg>/msg/<Type>.json), which
    rclcpp reports in TopicEndpointInfo and rosbag2 records."""
    pkg, _, typ = typename.split('/')
    data = yaml.safe_load((Path(sys.prefix) / 'share' / pkg / 'msg' / f'{typ}.json').read_text())
    return next(h['hash_string'] for h in data['type_hashes'] if h['type_name'] == typename)


def metadata_yaml(bag, ordered=True):
    with open(os.path.join(bag, 'metadata.yaml'), encoding='utf-8') as f:
        data = yaml.safe_load(f)
    assert list(data) == ['rosbag2_bagfile_information']   # MetadataIo::write_metadata
    return decode_bag_metadata(data['rosbag2_bagfile_information'], ordered)


# -- the tests -------------------------------------------------------------------------------
def test_reference_port_reproduces_the_installed_definitions():
    """The schema-text port reads the installed .msg files (with their comments)."""
    text = rosbag2_full_text('sensor_msgs/msg/JointState')
    assert text.startswith((Path(sys.prefix) / 'share/sensor_msgs/msg/JointState.msg')
                           .read_text())
    assert f'\n{SEPARATOR}\nMSG: std_msgs/Header\n' in text
    assert f'\n{SEPARATOR}\nMSG: builtin_interfaces/Time\n' in text


def test_header_schemas_channels_messages_match_rosbags_and_rosbag2(bags):
    ours, theirs = bags
    (our_file,), (their_file,) = bag_files(str(ours)), bag_files(str(theirs))
    mine, ref = raw_records(our_file), raw_records(their_file)

    h_mine, h_ref = mine[0], ref[0]
    assert isinstance(h_mine, Header) and isinstance(h_ref, Header)
    assert h_mine.profile == h_ref.profile == 'ros2'
    assert h_mine.library.startswith('cdpm_twin.bag_io')

    s_mine = {s.name: s for s in of_type(mine, Schema)}
    s_ref = {s.name: s for s in of_type(ref, Schema)}
    assert sorted(s_mine) == sorted(s_ref) == sorted({t for t, _ in TOPICS.values()})
    for name, s in s_mine.items():
        assert s.encoding == s_ref[name].encoding == 'ros2msg'
        # rosbags generates the text without the .msg comments; rosbag2 (the authority)
        # stores the installed files verbatim
        assert s.data.decode() == rosbag2_full_text(name)
        assert sections(s.data.decode(), name) == sections(s_ref[name].data.decode(), name)

    c_mine = {c.topic: c for c in of_type(mine, Channel)}
    c_ref = {c.topic: c for c in of_type(ref, Channel)}
    assert sorted(c_mine) == sorted(c_ref) == sorted(TOPICS)
    for topic, c in c_mine.items():
        r = c_ref[topic]
        assert c.message_encoding == r.message_encoding == 'cdr'
        assert s_mine_name(mine, c) == s_mine_name(ref, r) == TOPICS[topic][0]
        # rosbags writes offered_qos_profiles only; rosbag2's create_topic adds
        # topic_type_hash
        assert sorted(r.metadata) == ['offered_qos_profiles']
        assert sorted(c.metadata) == ['offered_qos_profiles', 'topic_type_hash']
        # same profiles; rosbags dumps the keys sorted, rosbag2 in encode's order
        assert (yaml.safe_load(c.metadata['offered_qos_profiles'])
                == yaml.safe_load(r.metadata['offered_qos_profiles']))
        assert yaml.safe_load(c.metadata['offered_qos_profiles']) == TOPICS[topic][1]
        assert c.metadata['topic_type_hash'] == rosidl_hash(TOPICS[topic][0])

    by_topic = {}
    for records in (mine, ref):
        topics = {c.id: c.topic for c in of_type(records, Channel)}
        by_topic[id(records)] = sorted((topics[m.channel_id], m.log_time, m.data, m.sequence)
                                       for m in of_type(records, Message))
    assert by_topic[id(mine)] == by_topic[id(ref)]
    assert len(by_topic[id(mine)]) == PER_TOPIC * len(TOPICS)

    st_mine, = of_type(mine, Statistics)
    st_ref, = of_type(ref, Statistics)
    for field in ('message_count', 'schema_count', 'channel_count', 'message_start_time',
                  'message_end_time'):
        assert getattr(st_mine, field) == getattr(st_ref, field), field
    assert (sorted(st_mine.channel_message_counts.values())
            == sorted(st_ref.channel_message_counts.values()))


def s_mine_name(records, channel):
    return next(s.name for s in of_type(records, Schema) if s.id == channel.schema_id)


def sections(text, root):
    """A ros2msg text as {pkg/msg/Type: (constants, fields)} as rosbags' .msg parser reads
    each section (rosbags generates the text without comments and default values, with fully
    qualified field types, in another dependency order: equal definitions all the same)."""
    out, name = {}, root
    for part in text.split(SEPARATOR + '\n'):
        if part.startswith('MSG: '):
            header, _, part = part.partition('\n')
            pkg, typ = header[5:].replace('/msg/', '/').split('/')
            name = f'{pkg}/msg/{typ}'
        out[name] = get_types_from_msg(part, name)[name]
    return out


def test_rosbag2_metadata_record_decodes_as_rosbag2_does(bags):
    ours, theirs = bags
    (our_file,), (their_file,) = bag_files(str(ours)), bag_files(str(theirs))
    mine = [m for m in of_type(raw_records(our_file), Metadata)]
    ref = [m for m in of_type(raw_records(their_file), Metadata)]
    assert {m.name for m in mine} == {m.name for m in ref} == {'rosbag2'}
    assert list(mine[-1].metadata) == list(ref[-1].metadata) == ['serialized_metadata']
    node_ref = yaml.safe_load(ref[-1].metadata['serialized_metadata'])
    node = yaml.safe_load(mine[-1].metadata['serialized_metadata'])
    # rosbags dumps the keys sorted; rosbag2 (and we) in convert<BagMetadata>::encode's order
    assert sorted(node_ref) == sorted(BAG_METADATA_KEYS)
    assert list(node) == BAG_METADATA_KEYS, f'top-level keys {list(node)}'
    decode_bag_metadata(node_ref, ordered=False)
    decode_bag_metadata(node)
    for key in ('version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
                'compression_format', 'compression_mode'):
        assert node[key] == node_ref[key], key
    # rosbags names the file <bag>.mcap, rosbag2 (and we) <bag>_0.mcap
    assert node['relative_file_paths'] == ['ours_0.mcap']
    assert node_ref['relative_file_paths'] == ['rosbags.mcap']
    assert ([dict(f, path=None) for f in node['files']]
            == [dict(f, path=None) for f in node_ref['files']])
    topics = {t['topic_metadata']['name']: t for t in node['topics_with_message_count']}
    topics_ref = {t['topic_metadata']['name']: t for t in node_ref['topics_with_message_count']}
    assert topics == topics_ref
    # rosbags writes ros_distro 'rosbags'; rosbag2 writes $ROS_DISTRO (init_metadata)
    assert node_ref['ros_distro'] == 'rosbags' and node['ros_distro'] == 'jazzy'
    assert check_rosbag2_file(our_file, str(ours)) == node
    assert node == metadata_yaml(str(ours))
    # rosbags' own metadata.yaml agrees with ours field by field
    their_yaml = metadata_yaml(str(theirs), ordered=False)
    for key in ('version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
                'topics_with_message_count', 'compression_format', 'compression_mode'):
        assert node[key] == their_yaml[key], key


def test_our_bag_reads_with_rosbags_and_mcap_ros2(bags):
    ours, _ = bags
    expected = sorted((topic, t) for topic, t, _ in messages())
    with AnyReader([Path(ours)]) as reader:
        got = []
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            assert msg is not None
            got.append((conn.topic, t))
        assert sorted(got) == expected
        assert {c.topic: c.msgtype for c in reader.connections} == {
            k: v[0] for k, v in TOPICS.items()}
    (path,) = bag_files(str(ours))
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got = []
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            got.append((channel.topic, message.log_time))
            if channel.topic == '/notes':
                assert decoded.data.startswith('note ')
        assert sorted(got) == expected


def test_split_bag_every_file_conforms(tmp_path):
    bag = write_ours(tmp_path / 'split', split_duration_s=0.015, chunk_size_bytes=1024)
    files = bag_files(str(bag))
    assert len(files) >= 3
    meta = metadata_yaml(str(bag))
    assert meta['relative_file_paths'] == [os.path.basename(f) for f in files]
    assert meta['message_count'] == PER_TOPIC * len(TOPICS)
    for i, f in enumerate(files):
        last = check_rosbag2_file(f, str(bag))
        # each file's last record describes the bag up to and including that file
        assert last['relative_file_paths'] == meta['relative_file_paths'][:i + 1]
    assert last == meta


def test_recovered_bag_conforms(tmp_path):
    bag = tmp_path / 'crashed'
    w = BagWriter(str(bag), fsync=False, split_duration_s=0.015, chunk_size_bytes=1024,
                  flush_interval_s=0.0)
    w.open()
    for topic, (typename, qos) in TOPICS.items():
        w.add_topic(topic, typename, offered_qos_profiles=qos)
    for topic, t, data in messages():
        w.write(topic, data, t)
    w._file.abandon()   # what kill -9 leaves: the last file without summary
    report = recover_bag(str(bag), fsync=False)
    assert report.rebuilt and report.total_messages == PER_TOPIC * len(TOPICS)
    meta = metadata_yaml(str(bag))
    files = bag_files(str(bag))
    for f in files:
        last = check_rosbag2_file(f, str(bag))
    assert last == meta
    assert meta['message_count'] == PER_TOPIC * len(TOPICS)


def test_recovery_rewrites_a_file_whose_rosbag2_record_is_wrapped(tmp_path):
    """Bags closed before the fix (the wrapped record) become readable by rosbag2 when
    recovered."""
    bag = write_ours(tmp_path / 'old')
    (path,) = bag_files(str(bag))
    wrap_rosbag2_record(path)
    with pytest.raises(AssertionError):
        check_rosbag2_file(path, str(bag))
    recover_bag(str(bag), fsync=False)
    assert check_rosbag2_file(path, str(bag)) == metadata_yaml(str(bag))


def wrap_rosbag2_record(path):
    """Rewrite ``path`` as the old writer did: serialized_metadata under
    ``rosbag2_bagfile_information:`` (same messages, a complete file)."""
    from mcap.writer import Writer as McapWriter
    with open(path, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = list(reader.iter_messages())
        meta = list(reader.iter_metadata())
    with open(path, 'wb') as f:
        w = McapWriter(f)
        w.start(profile='ros2', library='cdpm_twin.bag_io')
        for s in summary.schemas.values():
            w.register_schema(s.name, s.encoding, s.data)
        for c in summary.channels.values():
            w.register_channel(c.topic, c.message_encoding, c.schema_id, c.metadata)
        for _s, c, m in msgs:
            w.add_message(c.id, m.log_time, m.data, m.publish_time, m.sequence)
        node = yaml.safe_load(meta[-1].metadata['serialized_metadata'])
        w.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(
            {'rosbag2_bagfile_information': node}, sort_keys=False)})
        w.finish()


@pytest.mark.parametrize('name', ['a', 'b', 'c', 'd'])
def test_committed_bags_conform(name):
    bag = package_share_path('bags', f'thesis_{name}')
    meta = metadata_yaml(bag)
    files = bag_files(bag)
    assert meta['relative_file_paths'] == [os.path.basename(f) for f in files]
    for f in files:
        last = check_rosbag2_file(f, bag)
    assert last == meta
