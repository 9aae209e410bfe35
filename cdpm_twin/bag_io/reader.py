"""Reading bags written by :mod:`cdpm_twin.bag_io.writer` (or rosbag2), complete or crashed.

* :func:`bag_files` — the .mcap files of a bag directory, in recording order.
* :func:`scan_mcap` — a tolerant, streaming record reader: yields every complete record of a
  file (chunks are checked against their CRC and opened), and stops cleanly at a truncated or
  damaged tail. It is what recovery and reading a crashed file use.
* :func:`read_bag_messages` — every message of a bag, for offline use.

No rclpy at import time; deserialising into rclpy message classes imports
``rclpy.serialization`` when first asked for (no ``rclpy.init`` needed).
"""
from __future__ import annotations

import glob
import importlib
import io
import os
import re
import struct
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, Iterator, List, NamedTuple, Optional, Union

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd,
                          Footer, Header, Message, MessageIndex, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)
from mcap.stream_reader import breakup_chunk

from .metadata import read_metadata
from .writer import fully_qualified

MAGIC = b'\x89MCAP0\r\n'

_READERS = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: Footer.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
    Opcode.DATA_END: DataEnd.read,
}


class BagMessage(NamedTuple):
    """One message of a bag: unpacks as ``(topic, typename, log_time_ns, message)``."""

    topic: str            #: fully qualified topic name
    typename: str         #: e.g. ``sensor_msgs/msg/JointState``
    log_time_ns: int      #: receive time [ns since the epoch]
    message: Any          #: rclpy message object, or the CDR bytes when ``decode=False``


@dataclass
class ScanState:
    """What :func:`scan_mcap` found, filled in while it runs."""

    path: str
    size: int = 0
    valid_bytes: int = 0          #: offset just past the last complete top-level record
    complete: bool = False        #: footer and closing magic were reached
    has_magic: bool = False
    error: Optional[str] = None   #: why scanning stopped early (truncation, damage)
    schemas: Dict[int, Schema] = field(default_factory=dict)
    channels: Dict[int, Channel] = field(default_factory=dict)


def scan_mcap(path: str, state: Optional[ScanState] = None) -> Iterator[Any]:
    """Yield the records of an MCAP file in file order, chunk contents inlined.

    Never raises on a truncated or damaged file: it stops at the first incomplete or invalid
    record (``state.error`` says why) and yields nothing of a chunk whose bytes are short or
    whose CRC does not match. Schemas and channels seen are kept in ``state``.
    """
    state = state if state is not None else ScanState(path)
    state.size = os.path.getsize(path)
    with open(path, 'rb') as f:
        if f.read(8) != MAGIC:
            state.error = 'no MCAP magic at the start'
            return
        state.has_magic = True
        state.valid_bytes = 8
        while True:
            head = f.read(9)
            if len(head) == 0:
                state.error = 'file ends without a footer'
                return
            if len(head) < 9:
                state.error = f'truncated record header at byte {state.valid_bytes}'
                return
            opcode, length = struct.unpack('<BQ', head)
            if length > state.size - state.valid_bytes - 9:
                state.error = (f'record at byte {state.valid_bytes} (opcode {opcode:#x}) '
                               f'is truncated: needs {length} bytes')
                return
            body = f.read(length)
            try:
                records = _parse(opcode, body)
            except Exception as exc:  # damaged bytes: stop here, keep what came before
                state.error = f'damaged record at byte {state.valid_bytes}: {exc}'
                return
            state.valid_bytes += 9 + length
            for rec in records:
                if isinstance(rec, Schema):
                    state.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    state.channels[rec.id] = rec
                yield rec
            if opcode == Opcode.FOOTER:
                if f.read(8) == MAGIC:
                    state.complete = True
                    state.valid_bytes += 8
                else:
                    state.error = 'no closing magic after the footer'
                return


def _parse(opcode: int, body: bytes) -> List[Any]:
    reader = _READERS.get(opcode)
    if reader is None:
        return []  # unknown record types are skipped, as the MCAP spec asks
    stream = ReadDataStream(io.BytesIO(body))
    rec = reader(stream, len(body)) if opcode == Opcode.MESSAGE else reader(stream)
    if stream.count > len(body):
        raise McapError('record longer than its length field')
    if isinstance(rec, Chunk):
        if len(rec.data) != _declared_chunk_data(body):
            raise McapError('chunk data shorter than declared')
        return breakup_chunk(rec, validate_crc=True)
    return [rec]


def _declared_chunk_data(body: bytes) -> int:
    # Chunk: start u64, end u64, uncompressed_size u64, crc u32, compression str, size u64.
    (clen,) = struct.unpack_from('<I', body, 28)
    (size,) = struct.unpack_from('<Q', body, 32 + clen)
    return size


def file_summary_ok(path: str) -> bool:
    """True if the file has a footer, closing magic and a readable summary with statistics."""
    try:
        with open(path, 'rb') as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 16:
                return False
            f.seek(-8, os.SEEK_END)
            if f.read(8) != MAGIC:
                return False
            f.seek(0)
            summary = make_reader(f).get_summary()
            return summary is not None and summary.statistics is not None
    except Exception:
        return False


def _index_of(name: str) -> int:
    m = re.search(r'_(\d+)\.mcap$', name)
    return int(m.group(1)) if m else -1


def bag_files(bag_path: str) -> List[str]:
    """Absolute paths of a bag's .mcap files in order.

    ``bag_path`` is a bag directory or a single .mcap file. Files listed in metadata.yaml
    come first, in its order; any other ``*.mcap`` in the directory follows, by split index.
    """
    if os.path.isfile(bag_path):
        return [os.path.abspath(bag_path)]
    if not os.path.isdir(bag_path):
        raise FileNotFoundError(f'no bag at {bag_path}')
    meta = read_metadata(bag_path) or {}
    listed = [os.path.join(bag_path, os.path.basename(p))
              for p in meta.get('relative_file_paths') or []]
    listed = [p for p in listed if os.path.isfile(p)]
    others = sorted((p for p in glob.glob(os.path.join(bag_path, '*.mcap'))
                     if p not in listed), key=lambda p: (_index_of(p), p))
    return [os.path.abspath(p) for p in listed + others]


_class_cache: Dict[str, Any] = {}


def message_class(typename: str):
    """The rclpy message class of ``pkg/msg/Type`` (imports the generated Python package)."""
    cls = _class_cache.get(typename)
    if cls is None:
        pkg, kind, name = typename.split('/')
        cls = getattr(importlib.import_module(f'{pkg}.{kind}'), name)
        _class_cache[typename] = cls
    return cls


def _messages_of_file(path: str) -> Iterator[tuple]:
    """(topic, schema name, Message record) of one file, in log-time order if indexed."""
    if file_summary_ok(path):
        with open(path, 'rb') as f:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                yield channel.topic, schema.name if schema else '', message
        return
    state = ScanState(path)
    for rec in scan_mcap(path, state):
        if isinstance(rec, Message):
            channel = state.channels.get(rec.channel_id)
            if channel is None:
                continue
            schema = state.schemas.get(channel.schema_id)
            yield channel.topic, schema.name if schema else '', rec


def read_bag_messages(bag_path: str, topics: Optional[Union[str, Iterable[str]]] = None, *,
                      decode: bool = True) -> Iterator[BagMessage]:
    """Yield every message of a bag as :class:`BagMessage` (topic, typename, log_time_ns,
    message), file by file, in log-time order within each file.

    :param bag_path: bag directory (or one .mcap file); a crashed, unrecovered bag is read
        up to its last complete chunk.
    :param topics: only these topics (with or without leading '/'); None = all.
    :param decode: True gives rclpy message objects, False the CDR bytes.
    """
    if isinstance(topics, str):
        topics = [topics]
    wanted = None if topics is None else {fully_qualified(t) for t in topics}
    deserialize = None
    if decode:
        from rclpy.serialization import deserialize_message  # lazy: keep import light
        deserialize = deserialize_message
    for path in bag_files(bag_path):
        for topic, typename, rec in _messages_of_file(path):
            if wanted is not None and topic not in wanted:
                continue
            msg = deserialize(rec.data, message_class(typename)) if deserialize else rec.data
            yield BagMessage(topic, typename, rec.log_time, msg)


def read_bag_records(bag_path: str, topics: Optional[Iterable[str]] = None
                     ) -> Iterator[tuple]:
    """Like :func:`read_bag_messages` with the raw MCAP record: yields
    ``(topic, typename, mcap Message)`` — log/publish time, sequence and CDR bytes."""
    wanted = None if topics is None else {fully_qualified(t) for t in topics}
    for path in bag_files(bag_path):
        for topic, typename, rec in _messages_of_file(path):
            if wanted is None or topic in wanted:
                yield topic, typename, rec


@dataclass
class BagTopic:
    """A topic of a bag: type and the offered QoS profiles recorded with it."""

    name: str
    typename: str
    offered_qos_profiles: List[Dict[str, Any]]
    message_count: Optional[int] = None   #: from metadata.yaml (None if not known)


def bag_topics(bag_path: str) -> Dict[str, BagTopic]:
    """Fully qualified topic -> :class:`BagTopic`, from metadata.yaml, completed by the
    channels of the .mcap files (so a bag without metadata.yaml works too)."""
    from .qos import parse_qos_yaml
    out: Dict[str, BagTopic] = {}
    if os.path.isdir(bag_path):
        for t in (read_metadata(bag_path) or {}).get('topics_with_message_count') or []:
            md = t.get('topic_metadata') or {}
            qos = md.get('offered_qos_profiles') or []
            if isinstance(qos, str):
                qos = parse_qos_yaml(qos)
            out[md['name']] = BagTopic(md['name'], md.get('type', ''), list(qos),
                                       t.get('message_count'))
    for path in bag_files(bag_path):
        state = ScanState(path)
        if file_summary_ok(path):
            with open(path, 'rb') as f:
                summary = make_reader(f).get_summary()
            schemas, channels = summary.schemas, summary.channels
        else:
            for _rec in scan_mcap(path, state):
                pass  # a topic may first appear late in a crashed file: read it all
            schemas, channels = state.schemas, state.channels
        for ch in channels.values():
            if ch.topic in out:
                continue
            schema = schemas.get(ch.schema_id)
            try:
                qos = parse_qos_yaml(ch.metadata.get('offered_qos_profiles', ''))
            except Exception:
                qos = []
            out[ch.topic] = BagTopic(ch.topic, schema.name if schema else '', qos)
    return out
