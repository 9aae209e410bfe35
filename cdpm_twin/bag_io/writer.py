"""rosbag2 bag writer (MCAP storage) that survives ``kill -9`` with at most ~1 s lost.

A bag is a directory ``NAME/`` holding ``metadata.yaml`` and ``NAME_0.mcap``, ``NAME_1.mcap``
... (one more per split), each an MCAP file in the ``ros2`` profile as rosbag2 Jazzy's MCAP
storage plugin writes it (test/test_bag_conformance.py). :class:`BagWriter` flushes the open
chunk at ``chunk_size_bytes`` or every ``flush_interval_s``, which bounds what a crash loses;
:func:`cdpm_twin.bag_io.recover.recover_bag` completes a crashed bag. No rclpy here: messages
come in as CDR bytes (serialise with :func:`cdpm_twin.bag_io.cdr.serialize`, not rclpy's
``serialize_message``). Record layout and crash behaviour: doc/design.md §14.4.
"""
from __future__ import annotations

import os
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable, Dict, Iterable, List, Mapping, Optional

from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from .metadata import (RECORD_KEY, RECORD_NAME, FileInfo, TopicInfo, build_metadata,
                       serialize_metadata, write_metadata)
from .msgdefs import MESSAGE_ENCODING, MessageDefinition, message_definition
from .qos import dump_qos_yaml

PROFILE = 'ros2'
#: Free-form writer name in the MCAP header; rosbag2 writes libmcap's ("libmcap 1.3.0" in
#: Jazzy's mcap_vendor) and reads none. We name ourselves, as rosbags does ("rosbags-0.11.9").
LIBRARY = 'cdpm_twin.bag_io'
DEFAULT_CHUNK_SIZE = 32 * 1024          # bytes
DEFAULT_FLUSH_INTERVAL_S = 0.25          # s

_COMPRESSION = {
    'none': CompressionType.NONE,
    '': CompressionType.NONE,
    'zstd': CompressionType.ZSTD,
    'lz4': CompressionType.LZ4,
}


class BagExistsError(FileExistsError):
    """The bag directory exists already: a writer never overwrites a bag."""


def fully_qualified(topic: str) -> str:
    """``pose_command`` -> ``/pose_command`` (bags store fully qualified names)."""
    return topic if topic.startswith('/') else '/' + topic


def cdr_header_stamp_ns(data: bytes) -> Optional[int]:
    """``header.stamp`` in ns of a CDR message whose first field is ``std_msgs/Header``.

    CDR starts with a 4-byte encapsulation header (byte 1: 1 = little endian), then
    ``int32 sec, uint32 nanosec``. Returns None if ``data`` is too short.
    """
    if len(data) < 12:
        return None
    fmt = '<iI' if data[1] & 1 else '>iI'
    sec, nsec = struct.unpack_from(fmt, data, 4)
    stamp = sec * 1_000_000_000 + nsec
    return stamp if stamp >= 0 else None


@dataclass
class _Topic:
    info: TopicInfo
    definition: MessageDefinition
    qos_yaml: str


class McapFile:
    """One .mcap storage file of a bag (built on ``mcap.writer.Writer``).

    Keeps its own schema/channel ids and statistics; :meth:`flush` closes the open chunk and
    writes it to the OS (and fsyncs), :meth:`finish` writes the summary and footer.
    """

    def __init__(self, path: str, *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: str = 'none') -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f'compression must be one of {sorted(_COMPRESSION)}')
        self.path = path
        self._stream = open(path, 'xb')  # 'x': never clobber an existing file
        self._writer = McapWriter(
            self._stream, chunk_size=chunk_size, compression=_COMPRESSION[compression],
            index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
            use_chunking=True, use_statistics=True, use_summary_offsets=True,
            enable_crcs=True)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self.message_count = 0
        self.counts: Dict[str, int] = {}
        self.start_ns: Optional[int] = None
        self.end_ns: Optional[int] = None
        self.closed = False
        self._os_lock = threading.Lock()  # fsync from another thread vs. close

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema once per name; returns its id in this file."""
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = schema_id
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str]) -> int:
        """Register a channel once per topic; returns its id in this file."""
        if topic in self._channels:
            return self._channels[topic]
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=message_encoding, schema_id=schema_id,
            metadata=dict(metadata))
        self._channels[topic] = channel_id
        self.counts[topic] = 0
        return channel_id

    def add_channel(self, topic: str, definition: MessageDefinition,
                    metadata: Mapping[str, str]) -> int:
        """Register the ``ros2msg`` schema of ``definition`` and a cdr channel for ``topic``."""
        schema_id = self.register_schema(definition.typename, definition.encoding,
                                         definition.text.encode('utf-8'))
        return self.register_channel(topic, MESSAGE_ENCODING, schema_id, metadata)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int,
              sequence: int = 0) -> None:
        """Append one message (times in ns). ``sequence`` is 0 as rosbag2 writes it
        (``write_lock_free``); recovery passes the one of the copied message."""
        channel_id = self._channels[topic]
        self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=data,
                                 publish_time=publish_time_ns, sequence=sequence & 0xFFFFFFFF)
        self.message_count += 1
        self.counts[topic] += 1
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        if self.end_ns is None or log_time_ns > self.end_ns:
            self.end_ns = log_time_ns

    def size(self) -> int:
        """Bytes handed to the stream so far (without the open chunk)."""
        return self._stream.tell()

    def flush(self, fsync: bool = True) -> None:
        """Close the open chunk, write it out and (optionally) fsync the file."""
        self._writer.flush()
        if fsync:
            self.fsync_now()

    def fsync_now(self) -> None:
        """fsync what was handed to the OS so far (safe from another thread)."""
        with self._os_lock:
            if not self.closed:
                os.fsync(self._stream.fileno())

    def add_rosbag2_metadata(self, serialized_metadata: str) -> None:
        """Write a ``rosbag2`` metadata record (indexed in the summary, where rosbag2's reader
        finds it); ``serialized_metadata`` from :func:`.metadata.serialize_metadata`."""
        self._writer.add_metadata(RECORD_NAME, {RECORD_KEY: serialized_metadata})

    def finish(self, serialized_metadata: Optional[str] = None, fsync: bool = True) -> None:
        """Write the remaining chunk, rosbag2's metadata record, summary and footer; close."""
        if self.closed:
            return
        self._writer.flush()
        if serialized_metadata is not None:
            # rosbag2 decodes every 'rosbag2' record of a file in order: this last one wins.
            self.add_rosbag2_metadata(serialized_metadata)
        self._writer.finish()
        self._stream.flush()
        with self._os_lock:
            if fsync:
                os.fsync(self._stream.fileno())
            self._stream.close()
            self.closed = True

    def file_info(self) -> FileInfo:
        """This file's entry for metadata.yaml (times in ns)."""
        start = self.start_ns or 0
        return FileInfo(path=os.path.basename(self.path), starting_time_ns=start,
                        duration_ns=(self.end_ns - start) if self.end_ns is not None else 0,
                        message_count=self.message_count)

    def abandon(self) -> None:
        """Close the OS file without a summary (what a crash leaves, for tests)."""
        with self._os_lock:
            self._stream.close()
            self.closed = True


class _Fsyncer(threading.Thread):
    """fsyncs the latest requested file in the background: an fsync can stall for tens or
    hundreds of ms on a busy disk, and the writer's caller (an executor thread receiving
    1 kHz topics) must not wait for it. kill -9 safety needs only the write() to the OS,
    which stays synchronous; fsync adds safety against an OS crash or power loss."""

    def __init__(self) -> None:
        super().__init__(name='bag-fsync', daemon=True)
        self._event = threading.Event()
        self._target: Optional[McapFile] = None
        self._stopping = False

    def request(self, f: McapFile) -> None:
        self._target = f
        self._event.set()

    def run(self) -> None:
        while True:
            self._event.wait()
            self._event.clear()
            if self._stopping:
                return
            f = self._target
            if f is not None:
                try:
                    f.fsync_now()
                except (OSError, ValueError):
                    pass  # the file was closed meanwhile: finish() fsynced it

    def stop(self) -> None:
        self._stopping = True
        self._event.set()
        self.join(timeout=5.0)


class BagWriter:
    """Write a rosbag2 bag directory with MCAP storage.

    :param path: bag directory to create; must not exist (:class:`BagExistsError`).
    :param chunk_size_bytes: close a chunk when it holds more than this many bytes.
    :param flush_interval_s: close, write and fsync the open chunk at least this often [s]
        while messages arrive (and on :meth:`maybe_flush`); 0 flushes after every message.
    :param split_size_bytes: start a new .mcap file when the current one reaches this size
        [bytes]; 0 = never. A file may exceed it by up to one chunk.
    :param split_duration_s: start a new .mcap file when a message's log time is this much
        later than the first one of the current file [s]; 0 = never.
    :param compression: chunk compression, ``none`` (rosbag2's default), ``zstd`` or ``lz4``.
    :param fsync: fsync after every flush (off only for tests, benchmarks, tmpfs).
    :param background_fsync: do those fsyncs in a helper thread, so that a slow disk does not
        stall :meth:`write`; closing and splitting still fsync synchronously.
    :param custom_data: string pairs stored under ``custom_data`` in metadata.yaml.
    :param clock: monotonic clock [s] used for the flush interval (injectable for tests).

    Use as a context manager or call :meth:`open` / :meth:`close`. Thread-safe.
    """

    def __init__(self, path: str, *, chunk_size_bytes: int = DEFAULT_CHUNK_SIZE,
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
                 split_size_bytes: int = 0, split_duration_s: float = 0.0,
                 compression: str = 'none', fsync: bool = True,
                 background_fsync: bool = True,
                 custom_data: Optional[Mapping[str, str]] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if chunk_size_bytes <= 0:
            raise ValueError('chunk_size_bytes must be > 0')
        if flush_interval_s < 0 or split_size_bytes < 0 or split_duration_s < 0:
            raise ValueError('flush_interval_s, split_size_bytes, split_duration_s must be >= 0')
        if compression not in _COMPRESSION:
            raise ValueError(f'compression must be one of {sorted(_COMPRESSION)}')
        self.path = os.path.abspath(path)
        self.name = os.path.basename(self.path.rstrip(os.sep))
        self.chunk_size_bytes = int(chunk_size_bytes)
        self.flush_interval_s = float(flush_interval_s)
        self.split_size_bytes = int(split_size_bytes)
        self.split_duration_ns = int(round(split_duration_s * 1e9))
        self.compression = 'none' if compression == '' else compression
        self.fsync = fsync
        self._fsyncer: Optional[_Fsyncer] = _Fsyncer() if fsync and background_fsync else None
        self.custom_data = dict(custom_data or {})
        self._clock = clock
        self._lock = threading.RLock()
        self._topics: Dict[str, _Topic] = {}
        self._closed_files: List[FileInfo] = []
        self._file: Optional[McapFile] = None
        self._last_flush = 0.0
        self._opened = False
        self._closed = False

    # -- lifecycle -------------------------------------------------------------------------
    def open(self) -> 'BagWriter':
        """Create the directory, the first .mcap file and an early metadata.yaml."""
        with self._lock:
            if self._opened:
                return self
            try:
                os.makedirs(self.path, mode=0o755, exist_ok=False)
            except FileExistsError:
                raise BagExistsError(f'bag directory {self.path} exists already; '
                                     f'a bag is never overwritten') from None
            self._opened = True
            if self._fsyncer is not None:
                self._fsyncer.start()
            self._open_file()
            self._write_metadata()
            return self

    def close(self) -> None:
        """Finish the current file (summary, footer) and write the final metadata.yaml."""
        with self._lock:
            if not self._opened or self._closed:
                return
            self._closed = True
            if self._file is not None:
                self._file.finish(serialize_metadata(self._metadata()), fsync=self.fsync)
                self._closed_files.append(self._file.file_info())
                self._file = None
            self._write_metadata()
            if self._fsyncer is not None:
                self._fsyncer.stop()

    def __enter__(self) -> 'BagWriter':
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- topics and messages ---------------------------------------------------------------
    def add_topic(self, topic: str, typename: str, *,
                  offered_qos_profiles: Iterable[Mapping] = (),
                  type_description_hash: Optional[str] = None,
                  definition: Optional[MessageDefinition] = None) -> str:
        """Declare a topic; returns its fully qualified name (the key for :meth:`write`).

        ``offered_qos_profiles``: list of :func:`cdpm_twin.bag_io.qos.make_qos` dicts, stored in
        the channel metadata and metadata.yaml. Adding the same topic and type again is a
        no-op; another type on a known topic raises ValueError.
        """
        name = fully_qualified(topic)
        with self._lock:
            self._check_open()
            known = self._topics.get(name)
            if known is not None:
                if known.info.type != typename:
                    raise ValueError(f'topic {name} is recorded as {known.info.type}, '
                                     f'not {typename}')
                return name
            definition = definition or message_definition(typename)
            profiles = [dict(p) for p in offered_qos_profiles]
            info = TopicInfo(name=name, type=typename, offered_qos_profiles=profiles,
                             type_description_hash=type_description_hash or definition.rihs01)
            self._topics[name] = _Topic(info, definition, dump_qos_yaml(profiles))
            self._register(self._file, self._topics[name])
            self._write_metadata()
            return name

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Record one CDR-serialised message.

        :param topic: a name given to :meth:`add_topic` (with or without leading '/').
        :param data: CDR bytes, as received.
        :param log_time_ns: receive time [ns since the epoch].
        :param publish_time_ns: defaults to ``header.stamp`` for types that start with a
            ``std_msgs/Header``, else ``log_time_ns``.
        """
        with self._lock:
            t = self._topics.get(topic) or self._topics.get(fully_qualified(topic))
            if t is None:
                raise KeyError(f'topic {topic!r} was not added')
            self._check_open()
            if publish_time_ns is None:
                stamp = cdr_header_stamp_ns(data) if t.definition.leading_header else None
                publish_time_ns = log_time_ns if stamp is None else stamp
            f = self._file
            if self._should_split(f, log_time_ns):
                self._split()
                f = self._file
            f.write(t.info.name, data, log_time_ns, publish_time_ns)
            t.info.message_count += 1
            if self._clock() - self._last_flush >= self.flush_interval_s:
                self._flush()

    def write_batch(self, topic: str, messages) -> None:
        """Record messages of one topic taken in one wake-up: ``messages`` is a list of
        (CDR bytes, log time [ns since the epoch]), in order; each is written as
        :meth:`write` writes it (publish time from ``header.stamp`` where the type has one),
        with one lock, one topic look-up and one flush check for all of them (the recorder
        at 1 kHz: doc/benchmarks.md row 5)."""
        with self._lock:
            t = self._topics.get(topic) or self._topics.get(fully_qualified(topic))
            if t is None:
                raise KeyError(f'topic {topic!r} was not added')
            self._check_open()
            header = t.definition.leading_header
            name = t.info.name
            for data, log_time_ns in messages:
                stamp = cdr_header_stamp_ns(data) if header else None
                f = self._file
                if self._should_split(f, log_time_ns):
                    self._split()
                    f = self._file
                f.write(name, data, log_time_ns, log_time_ns if stamp is None else stamp)
            t.info.message_count += len(messages)
            if self._clock() - self._last_flush >= self.flush_interval_s:
                self._flush()

    def maybe_flush(self) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush; True if it did."""
        with self._lock:
            if self._file is None or self._clock() - self._last_flush < self.flush_interval_s:
                return False
            self._flush()
            return True

    def flush(self) -> None:
        """Close the open chunk, write it and fsync now."""
        with self._lock:
            if self._file is not None:
                self._flush()

    # -- state -----------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Messages written so far, all topics."""
        with self._lock:
            return sum(t.info.message_count for t in self._topics.values())

    @property
    def topics(self) -> Dict[str, TopicInfo]:
        """Fully qualified topic name -> :class:`TopicInfo` (live counts)."""
        return {k: v.info for k, v in self._topics.items()}

    @property
    def files(self) -> List[str]:
        """Paths of every .mcap file of the bag so far."""
        with self._lock:
            names = [f.path for f in self._closed_files]
            if self._file is not None:
                names.append(os.path.basename(self._file.path))
            return [os.path.join(self.path, n) for n in names]

    # -- internals -------------------------------------------------------------------------
    def _check_open(self) -> None:
        if not self._opened:
            raise RuntimeError('BagWriter.open() was not called')
        if self._closed:
            raise RuntimeError('bag is closed')

    def _open_file(self) -> None:
        index = len(self._closed_files)
        path = os.path.join(self.path, f'{self.name}_{index}.mcap')
        self._file = McapFile(path, chunk_size=self.chunk_size_bytes,
                              compression=self.compression)
        # As rosbag2 does on opening a file (before re-creating the topics after a split).
        self._file.add_rosbag2_metadata(serialize_metadata(self._metadata()))
        for t in self._topics.values():
            self._register(self._file, t)
        # The header goes to disk at once, so that the file is recognisably MCAP.
        self._flush()

    @staticmethod
    def _register(f: McapFile, t: _Topic) -> None:
        metadata = {'offered_qos_profiles': t.qos_yaml,
                    'topic_type_hash': t.info.type_description_hash}
        f.add_channel(t.info.name, t.definition, metadata)

    def _should_split(self, f: McapFile, log_time_ns: int) -> bool:
        if f.message_count == 0:
            return False
        if self.split_size_bytes and f.size() >= self.split_size_bytes:
            return True
        if self.split_duration_ns and log_time_ns - f.start_ns >= self.split_duration_ns:
            return True
        return False

    def _split(self) -> None:
        old = self._file
        old.finish(serialize_metadata(self._metadata()), fsync=self.fsync)
        self._closed_files.append(old.file_info())
        self._open_file()
        self._write_metadata()

    def _flush(self) -> None:
        self._file.flush(fsync=False)
        if self.fsync:
            if self._fsyncer is not None:
                self._fsyncer.request(self._file)
            else:
                self._file.fsync_now()
        self._last_flush = self._clock()

    def _metadata(self) -> dict:
        files = list(self._closed_files)
        if self._file is not None:
            files.append(self._file.file_info())
        # Chunk compression is internal to MCAP: rosbag2 then leaves both compression
        # fields empty (they are for its own file/message compression).
        return build_metadata([t.info for t in self._topics.values()], files,
                              custom_data=self.custom_data or None)

    def _write_metadata(self) -> None:
        write_metadata(self.path, self._metadata(), fsync=self.fsync)
