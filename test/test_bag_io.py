"""Bag writer, reader and recovery, checked against two independent readers:
``rosbags.highlevel.AnyReader`` and ``mcap`` + ``mcap_ros2``.

No ROS graph here: messages are rclpy message objects serialised with
``rclpy.serialization`` (which needs no ``rclpy.init``)."""
import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

from cdpm_twin.bag_io.cdr import serialize as serialize_message  # exact CDR, see cdr.py
from cdpm_twin.bag_io.metadata import read_metadata
from cdpm_twin.bag_io.qos import make_qos, parse_qos_yaml
from cdpm_twin.bag_io.reader import bag_files, read_bag_messages, read_bag_records
from cdpm_twin.bag_io.recover import main_recover, recover_bag
from cdpm_twin.bag_io.writer import BagExistsError, BagWriter

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
T0 = 1_700_000_000_000_000_000  # ns since the epoch

QOS = {
    '/pose_command': [make_qos(history='unknown', depth=0)],
    '/pose_command_6dof': [make_qos(history='unknown', depth=0, reliability='best_effort')],
    '/verdict': [make_qos(history='unknown', depth=0, durability='transient_local')],
    '/diagnostics': [make_qos(depth=10), make_qos(depth=5, reliability='best_effort')],
    '/markers': [make_qos(depth=1, deadline_ns=2_500_000_000,
                          lifespan_ns=9223372036854775807)],
}
TYPES = {
    '/pose_command': 'sensor_msgs/msg/JointState',
    '/pose_command_6dof': 'geometry_msgs/msg/PoseStamped',
    '/verdict': 'diagnostic_msgs/msg/DiagnosticStatus',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/markers': 'visualization_msgs/msg/MarkerArray',
}


def stamp_of(k):
    """A distinct header stamp [ns] for message k (not the log time, on purpose)."""
    return T0 - 3_600_000_000_000 + k * 1_234_567


def make_message(topic, k):
    """Message k of a topic, with content that identifies it."""
    s = stamp_of(k)
    sec, nsec = divmod(s, 1_000_000_000)
    if topic == '/pose_command':
        m = JointState(name=['x', 'y', 'z', 'phi_x', 'phi_y', 'phi_z', 's23'],
                       position=[k * 0.001, 0.1, 2.0, 0.0, -0.1, 0.2, 0.5], velocity=[0.0] * 7)
    elif topic == '/pose_command_6dof':
        m = PoseStamped()
        m.pose.position.x = k * 0.01
        m.pose.orientation.w = 1.0
    elif topic == '/verdict':
        return DiagnosticStatus(level=bytes([k % 3]), name='safety', message=f'verdict {k}',
                                hardware_id='cdpm', values=[KeyValue(key='k', value=str(k))])
    elif topic == '/diagnostics':
        m = DiagnosticArray(status=[DiagnosticStatus(name=f's{k}', message='ok')])
    else:
        m = MarkerArray(markers=[Marker(ns='cables', id=i, type=Marker.LINE_STRIP)
                                 for i in range(k % 4 + 1)])
        for mk in m.markers:
            mk.header.stamp.sec, mk.header.stamp.nanosec = sec, nsec
        return m
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
    m.header.frame_id = 'world'
    return m


def has_header(topic):
    return topic in ('/pose_command', '/pose_command_6dof', '/diagnostics')


def write_bag(path, n_per_topic=40, topics=tuple(TYPES), **kw):
    """Write a bag; returns the expected list of (topic, log_time_ns, message) in log order.
    Without fsync: these tests check the format, not durability (fsync is slow on a busy
    disk); the recorder test checks a real kill -9 with fsync."""
    expected = []
    kw.setdefault('fsync', False)
    with BagWriter(str(path), **kw) as w:
        for t in topics:
            w.add_topic(t.lstrip('/') if t == '/pose_command' else t, TYPES[t],
                        offered_qos_profiles=QOS[t])
        k = 0
        for i in range(n_per_topic):
            for t in topics:
                k += 1
                log = T0 + k * 1_000_000  # 1 ms apart
                msg = make_message(t, k)
                w.write(t, serialize_message(msg), log)
                expected.append((t, log, msg, k))
    return expected


def rosbags_read(path):
    """(topic, msgtype, log_time, decoded, connection) via rosbags' AnyReader."""
    out = []
    with AnyReader([Path(path)]) as reader:
        for conn, log_time, raw in reader.messages():
            out.append((conn.topic, conn.msgtype, log_time, reader.deserialize(raw, conn.msgtype),
                        conn))
        conns = {c.topic: c for c in reader.connections}
    return out, conns


def mcap_read(path):
    """(topic, schema name, log, publish, decoded, channel metadata) via mcap + mcap_ros2."""
    out = []
    for f in bag_files(str(path)):
        with open(f, 'rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages(
                    log_time_order=True):
                out.append((channel.topic, schema.name, message.log_time, message.publish_time,
                            decoded, dict(channel.metadata), schema.encoding,
                            channel.message_encoding))
    return out


def check_same_content(topic, decoded, original):
    """Fields that identify a message, compared between a decoded and the original one."""
    if topic == '/pose_command':
        assert list(decoded.name) == list(original.name)
        assert list(decoded.position) == list(original.position)
    elif topic == '/pose_command_6dof':
        assert decoded.pose.position.x == original.pose.position.x
    elif topic == '/verdict':
        assert decoded.message == original.message
        assert decoded.values[0].value == original.values[0].value
    elif topic == '/diagnostics':
        assert decoded.status[0].name == original.status[0].name
    else:
        assert len(decoded.markers) == len(original.markers)
        assert [m.id for m in decoded.markers] == [m.id for m in original.markers]
    if has_header(topic):
        assert decoded.header.stamp.sec == original.header.stamp.sec
        assert decoded.header.stamp.nanosec == original.header.stamp.nanosec
        assert decoded.header.frame_id == 'world'


def check_bag(path, expected):
    """Both readers (and ours) give exactly ``expected``, with types, times and QoS."""
    rb, conns = rosbags_read(path)
    assert len(rb) == len(expected)
    for (topic, msgtype, log, decoded, _conn), (t, elog, orig, _k) in zip(rb, expected):
        assert (topic, msgtype, log) == (t, TYPES[t], elog)
        check_same_content(t, decoded, orig)
    for t in {e[0] for e in expected}:
        qos = conns[t].ext.offered_qos_profiles
        assert len(qos) == len(QOS[t])
        for got, want in zip(qos, QOS[t]):
            assert got.reliability.name.lower() == want['reliability']
            assert got.durability.name.lower() == want['durability']
            assert got.history.name.lower() == want['history']
            assert got.depth == want['depth']
            assert (got.deadline.sec, got.deadline.nsec) == (want['deadline']['sec'],
                                                             want['deadline']['nsec'])
            assert (got.lifespan.sec, got.lifespan.nsec) == (want['lifespan']['sec'],
                                                             want['lifespan']['nsec'])
        assert conns[t].digest.startswith('RIHS01_')

    mc = mcap_read(path)
    assert len(mc) == len(expected)
    qos_by_text = {}     # each channel's QoS text parsed once, not once per message
    for (topic, schema, log, pub, decoded, meta, senc, menc), (t, elog, orig, _k) in zip(
            mc, expected):
        assert (topic, schema, log, senc, menc) == (t, TYPES[t], elog, 'ros2msg', 'cdr')
        if has_header(t):
            assert pub == orig.header.stamp.sec * 1_000_000_000 + orig.header.stamp.nanosec
        else:
            assert pub == elog
        text = meta['offered_qos_profiles']
        if text not in qos_by_text:
            qos_by_text[text] = parse_qos_yaml(text)
        assert qos_by_text[text] == QOS[t]
        assert meta['topic_type_hash'].startswith('RIHS01_')
        check_same_content(t, decoded, orig)

    ours = list(read_bag_messages(str(path)))
    assert [(m.topic, m.typename, m.log_time_ns) for m in ours] == \
        [(t, TYPES[t], log) for t, log, _m, _k in expected]
    assert all(m.message == orig for m, (_t, _l, orig, _k) in zip(ours, expected))


def test_roundtrip_every_type_both_readers(tmp_path):
    bag = tmp_path / 'bag'
    expected = write_bag(bag, n_per_topic=40)
    check_bag(bag, expected)
    meta = read_metadata(str(bag))
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == len(expected)
    assert meta['relative_file_paths'] == ['bag_0.mcap']
    assert meta['starting_time']['nanoseconds_since_epoch'] == expected[0][1]
    assert meta['duration']['nanoseconds'] == expected[-1][1] - expected[0][1]
    by_topic = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert set(by_topic) == set(TYPES)
    for name, t in by_topic.items():
        assert t['message_count'] == 40
        assert t['topic_metadata']['type'] == TYPES[name]
        assert t['topic_metadata']['serialization_format'] == 'cdr'
        assert t['topic_metadata']['offered_qos_profiles'] == QOS[name]
        assert t['topic_metadata']['type_description_hash'].startswith('RIHS01_')


def test_writer_refuses_an_existing_directory(tmp_path):
    with pytest.raises(BagExistsError):
        BagWriter(str(tmp_path)).open()


def test_early_metadata_makes_the_directory_a_bag(tmp_path):
    w = BagWriter(str(tmp_path / 'b')).open()
    w.add_topic('pose_command', TYPES['/pose_command'], offered_qos_profiles=QOS['/pose_command'])
    meta = read_metadata(str(tmp_path / 'b'))
    assert meta['relative_file_paths'] == ['b_0.mcap']
    assert meta['topics_with_message_count'][0]['topic_metadata']['name'] == '/pose_command'
    w.close()


def test_split_by_size_gives_several_files_read_in_order(tmp_path):
    bag = tmp_path / 'split'
    expected = write_bag(bag, n_per_topic=300, chunk_size_bytes=8 * 1024,
                         split_size_bytes=64 * 1024)
    files = bag_files(str(bag))
    assert len(files) >= 4
    meta = read_metadata(str(bag))
    assert meta['relative_file_paths'] == [os.path.basename(f) for f in files]
    assert [os.path.basename(f) for f in files] == [f'split_{i}.mcap' for i in range(len(files))]
    assert sum(f['message_count'] for f in meta['files']) == len(expected)
    for f in files[:-1]:  # a file may exceed the limit by about one chunk
        assert os.path.getsize(f) < 64 * 1024 + 2 * 8 * 1024 + 16 * 1024
    check_bag(bag, expected)


def test_split_by_duration(tmp_path):
    bag = tmp_path / 'dur'
    expected = write_bag(bag, n_per_topic=100, split_duration_s=0.1)  # 500 ms of log time
    meta = read_metadata(str(bag))
    assert len(meta['relative_file_paths']) == 5
    for f in meta['files']:
        assert f['duration']['nanoseconds'] < 100_000_000
    check_bag(bag, expected)


def test_flush_interval_bounds_what_a_crash_loses(tmp_path):
    """With a fake clock: after an abrupt end (no close), every message older than the
    flush interval is on disk."""
    now = [0.0]
    w = BagWriter(str(tmp_path / 'c'), chunk_size_bytes=1 << 20, flush_interval_s=0.25,
                  clock=lambda: now[0]).open()
    w.add_topic('pose_command', TYPES['/pose_command'])
    for k in range(1, 1001):  # 1 kHz for 1 s
        now[0] = k / 1000.0
        w.write('pose_command', serialize_message(make_message('/pose_command', k)),
                T0 + k * 1_000_000)
    w._file.abandon()  # what kill -9 leaves: no final chunk, no summary
    on_disk = list(read_bag_messages(str(tmp_path / 'c'), decode=False))
    assert len(on_disk) >= 1000 - 250
    assert len(on_disk) == 1000  # the last write at t=1.0 s flushed (1.0 - 0.75 >= 0.25)


def message_counts_per_chunk(mcap_path):
    """[(chunk end offset, cumulative messages up to it)] via mcap's StreamReader."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk
    with open(mcap_path, 'rb') as f:
        summary = make_reader(f).get_summary()
    ends = sorted(ci.chunk_start_offset + ci.chunk_length for ci in summary.chunk_indexes)
    with open(mcap_path, 'rb') as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) == len(ends)
    out, total = [], 0
    for end, chunk in zip(ends, chunks):
        total += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
        out.append((end, total))
    return out, summary.chunk_indexes


def test_recovery_at_random_truncation_offsets(tmp_path):
    src = tmp_path / 'src'
    expected = write_bag(src, n_per_topic=60, chunk_size_bytes=4 * 1024)
    mcap_file = bag_files(str(src))[0]
    per_chunk, _ = message_counts_per_chunk(mcap_file)
    assert len(per_chunk) >= 8
    data_end = per_chunk[-1][0]
    rng = random.Random(20260514)
    offsets = [0, 5, 8, 30, data_end] + sorted(rng.randrange(8, data_end + 200)
                                               for _ in range(17))
    for i, off in enumerate(offsets):
        bag = tmp_path / f'cut{i}'
        shutil.copytree(src, bag)
        f = bag_files(str(bag))[0]
        os.truncate(f, off)
        if i % 3 == 0:
            os.remove(bag / 'metadata.yaml')   # lost metadata
        # else: stale metadata.yaml that claims every message
        want = max([n for end, n in per_chunk if end <= off], default=0)
        report = recover_bag(str(bag), fsync=False)
        assert report.total_messages == want, (off, report.format())
        assert report.files[0].status == 'rebuilt'
        check_bag(bag, expected[:want]) if want else _check_empty(bag)
        meta = read_metadata(str(bag))
        assert meta['message_count'] == want
        # A second recovery finds nothing to do.
        again = recover_bag(str(bag), fsync=False)
        assert again.files[0].status == 'intact' and again.total_messages == want


def _check_empty(bag):
    rb, _conns = rosbags_read(bag)
    assert rb == []
    assert mcap_read(bag) == []


def test_recovery_of_a_crashed_split_bag_with_stale_metadata(tmp_path):
    bag = tmp_path / 'crash'
    w = BagWriter(str(bag), chunk_size_bytes=4096, split_size_bytes=32 * 1024,
                  fsync=False).open()
    for t in TYPES:
        w.add_topic(t, TYPES[t], offered_qos_profiles=QOS[t])
    expected = []
    for k in range(1, 1201):
        t = list(TYPES)[k % len(TYPES)]
        msg = make_message(t, k)
        w.write(t, serialize_message(msg), T0 + k * 1_000_000)
        expected.append((t, T0 + k * 1_000_000, msg, k))
    w._file.flush()      # the last flush before the crash
    w._file.abandon()    # then kill -9: no summary, stale metadata.yaml
    files = bag_files(str(bag))
    assert len(files) >= 3
    with pytest.raises(Exception):
        rosbags_read(bag)  # an unrecovered bag is not readable by rosbags
    out = subprocess.run([sys.executable, '-m', 'cdpm_twin.bag_io.recover', str(bag)],
                         capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert out.returncode == 0, out.stderr
    assert 'rebuilt' in out.stdout and 'intact' in out.stdout
    for t in TYPES:
        assert f'{t}: {sum(e[0] == t for e in expected)} messages recovered' in out.stdout
    check_bag(bag, expected)
    meta = read_metadata(str(bag))
    assert meta['relative_file_paths'] == [os.path.basename(f) for f in files]
    assert meta['message_count'] == len(expected)


def test_recover_cli_errors(tmp_path, capsys):
    assert main_recover([str(tmp_path / 'missing')]) == 1
    assert main_recover([str(tmp_path)]) == 1  # a directory without .mcap files
    assert 'cannot recover' in capsys.readouterr().err


def test_read_records_filter_and_metadata_yaml_is_plain(tmp_path):
    bag = tmp_path / 'f'
    expected = write_bag(bag, n_per_topic=5)
    recs = list(read_bag_records(str(bag), ['verdict']))
    assert [r[2].log_time for r in recs] == [e[1] for e in expected if e[0] == '/verdict']
    with open(bag / 'metadata.yaml') as f:
        assert list(yaml.safe_load(f)) == ['rosbag2_bagfile_information']


def test_exact_cdr_trims_what_rclpy_over_allocates():
    from rclpy.serialization import deserialize_message
    from rclpy.serialization import serialize_message as rclpy_serialize
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    for t in TYPES:
        msg = make_message(t, 7)
        data = serialize_message(msg)
        assert len(data) <= len(rclpy_serialize(msg))
        assert deserialize_message(data, type(msg)) == msg
        store.deserialize_cdr(data, TYPES[t])  # strict: no trailing garbage


def test_bag_io_core_imports_no_rclpy():
    """Only bag_io.replay (which publishes through a node) may need rclpy at import time."""
    code = ('import sys\n'
            'import cdpm_twin.bag_io, cdpm_twin.bag_io.cdr, cdpm_twin.bag_io.recover\n'
            "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy')))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True, cwd=REPO_ROOT)
    assert out.stdout.strip() == ''


def test_message_definitions_from_installed_msg_files(monkeypatch):
    """A type missing from rosbags' store is built from share/<pkg>/msg/*.msg, identically."""
    from rosbags.typesys import Stores, get_typestore

    import cdpm_twin.bag_io.msgdefs as md
    ref = md.message_definition('visualization_msgs/msg/MarkerArray')
    monkeypatch.setattr(md, '_store', get_typestore(Stores.EMPTY))
    md.message_definition.cache_clear()
    try:
        got = md.message_definition('visualization_msgs/msg/MarkerArray')
        assert (got.text, got.rihs01, got.leading_header) == (ref.text, ref.rihs01, False)
        with pytest.raises(KeyError):
            md.message_definition('no_such_pkg/msg/Nothing')
    finally:
        md.message_definition.cache_clear()
