"""Turn a crashed bag into a complete one: ``recover_bag(path)``.

A recorder killed with ``kill -9`` (or a machine that lost power) leaves .mcap files without
summary and footer, a last chunk cut short, and a metadata.yaml with stale counts (or none).
Intact files are kept; the others keep every complete chunk and are rewritten with a summary
and footer, and metadata.yaml is rebuilt from what the files really hold. Recovering twice is
harmless. The steps and the edge cases: doc/design.md §14.4.

Command line: ``python -m cdpm_twin.bag_io.recover BAG_DIR [BAG_DIR ...]`` (exit 0 on
success, 1 if a bag could not be recovered, 2 on bad usage).
"""
from __future__ import annotations

import argparse
import glob
import os
import sys
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

from mcap.reader import make_reader
from mcap.records import Message

from .metadata import (METADATA_KEY, RECORD_KEY, RECORD_NAME, FileInfo, TopicInfo,
                       build_metadata, read_metadata, serialize_metadata, write_metadata)
from .msgdefs import message_definition
from .qos import load_yaml, parse_qos_yaml
from .reader import MAGIC, ScanState, bag_files, file_summary_ok, scan_mcap
from .writer import DEFAULT_CHUNK_SIZE, McapFile

TMP_SUFFIX = '.recover.tmp'


@dataclass
class FileReport:
    """What recovery did to one .mcap file."""

    path: str
    status: str                  #: 'intact', 'rebuilt' or 'skipped'
    messages: int = 0
    bytes_before: int = 0
    bytes_dropped: int = 0       #: bytes of the damaged tail that were not kept
    detail: str = ''             #: why the reader stopped, for rebuilt or skipped files


@dataclass
class RecoveryReport:
    """Result of :func:`recover_bag`."""

    bag: str
    files: List[FileReport] = field(default_factory=list)
    messages_per_topic: Dict[str, int] = field(default_factory=dict)
    had_metadata: bool = False

    @property
    def total_messages(self) -> int:
        return sum(self.messages_per_topic.values())

    @property
    def rebuilt(self) -> List[FileReport]:
        return [f for f in self.files if f.status == 'rebuilt']

    def format(self) -> str:
        """Human-readable summary, as the CLI prints it."""
        lines = [f'bag {self.bag}: {self.total_messages} messages in '
                 f'{len([f for f in self.files if f.status != "skipped"])} file(s)'
                 + ('' if self.had_metadata else ' (metadata.yaml was missing)')]
        for f in self.files:
            line = f'  {os.path.basename(f.path)}: {f.status}, {f.messages} messages'
            if f.status == 'rebuilt':
                line += f', {f.bytes_dropped} of {f.bytes_before} bytes dropped'
            if f.detail:
                line += f' ({f.detail})'
            lines.append(line)
        for topic, n in sorted(self.messages_per_topic.items()):
            lines.append(f'  {topic}: {n} messages recovered')
        return '\n'.join(lines)


class _Accumulator:
    """Topics and per-file statistics gathered over the files of a bag."""

    def __init__(self, old_meta: Optional[dict]) -> None:
        self.topics: Dict[str, TopicInfo] = {}
        self.files: List[FileInfo] = []
        self._old = {}
        for t in (old_meta or {}).get('topics_with_message_count') or []:
            md = t.get('topic_metadata') or {}
            if 'name' in md:
                self._old[md['name']] = md

    def topic(self, topic: str, typename: str, encoding: str, metadata: Dict[str, str]
              ) -> TopicInfo:
        info = self.topics.get(topic)
        if info is None:
            old = self._old.get(topic, {})
            try:
                qos = parse_qos_yaml(metadata.get('offered_qos_profiles', ''))
            except Exception:
                qos = []
            if not qos and isinstance(old.get('offered_qos_profiles'), list):
                qos = old['offered_qos_profiles']
            digest = metadata.get('topic_type_hash') or old.get('type_description_hash') or ''
            if not digest:
                try:
                    digest = message_definition(typename).rihs01
                except KeyError:
                    digest = ''
            info = TopicInfo(name=topic, type=typename or old.get('type', ''),
                             offered_qos_profiles=qos, type_description_hash=digest,
                             serialization_format=encoding or 'cdr')
            self.topics[topic] = info
        return info


def _count_intact(path: str, acc: _Accumulator) -> FileReport:
    """Statistics of a complete file from its summary (no message is read)."""
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    stats = summary.statistics
    for cid, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        info = acc.topic(channel.topic, schema.name if schema else '',
                         channel.message_encoding, channel.metadata)
        info.message_count += stats.channel_message_counts.get(cid, 0)
    n = stats.message_count
    start = stats.message_start_time if n else 0
    acc.files.append(FileInfo(os.path.basename(path), start,
                              (stats.message_end_time - start) if n else 0, n))
    return FileReport(path, 'intact', n, os.path.getsize(path))


def rosbag2_record_ok(path: str) -> bool:
    """True if ``path`` (a complete file) has ``rosbag2`` metadata records in its summary index
    and each holds ``serialized_metadata`` as the bare BagMetadata rosbag2 Jazzy decodes
    (top-level ``version``; MCAPStorage::read_metadata)."""
    try:
        with open(path, 'rb') as f:
            records = [m for m in make_reader(f).iter_metadata() if m.name == RECORD_NAME]
        if not records:
            return False
        for m in records:
            node = load_yaml(m.metadata.get(RECORD_KEY, ''))
            if not isinstance(node, dict) or 'version' not in node or METADATA_KEY in node:
                return False
        return True
    except Exception:  # unreadable summary or YAML: rewrite the file
        return False


_Pending = Tuple[McapFile, str, str]   # (unfinished file, its tmp path, final path)


def _rebuild(path: str, acc: _Accumulator, chunk_size: int,
             pending: List[_Pending]) -> FileReport:
    """Copy the complete records of ``path`` into ``<path>.recover.tmp``, left unfinished in
    ``pending`` until the bag's metadata is known (:func:`_finish_pending`)."""
    tmp = path + TMP_SUFFIX
    if os.path.exists(tmp):
        os.remove(tmp)
    state = ScanState(path)
    out = McapFile(tmp, chunk_size=chunk_size, compression='none')
    schema_ids: Dict[int, int] = {}
    channels: Dict[int, tuple] = {}   # old channel id -> (new id, topic, TopicInfo)
    try:
        for rec in scan_mcap(path, state):
            if not isinstance(rec, Message):
                continue
            entry = channels.get(rec.channel_id)
            if entry is None:
                ch = state.channels.get(rec.channel_id)
                if ch is None:
                    continue  # a message whose channel record was lost cannot be decoded
                schema = state.schemas.get(ch.schema_id)
                if ch.schema_id not in schema_ids and schema is not None:
                    schema_ids[ch.schema_id] = out.register_schema(
                        schema.name, schema.encoding, schema.data)
                new_id = out.register_channel(ch.topic, ch.message_encoding,
                                              schema_ids.get(ch.schema_id, 0), ch.metadata)
                info = acc.topic(ch.topic, schema.name if schema else '',
                                 ch.message_encoding, ch.metadata)
                entry = channels[rec.channel_id] = (new_id, ch.topic, info)
            out.write(entry[1], rec.data, rec.log_time, rec.publish_time, rec.sequence)
            entry[2].message_count += 1
    except BaseException:
        out.abandon()
        os.remove(tmp)
        raise
    pending.append((out, tmp, path))
    info = out.file_info()
    info.path = os.path.basename(path)
    acc.files.append(info)
    dropped = max(0, state.size - state.valid_bytes) if not state.complete else 0
    return FileReport(path, 'rebuilt', out.message_count, state.size, dropped,
                      state.error or '')


def _finish_pending(pending: List[_Pending], metadata: dict, fsync: bool) -> None:
    """Give each rewritten file the bag's ``rosbag2`` record, summary and footer; rename it
    over the original."""
    text = serialize_metadata(metadata)
    for out, tmp, path in pending:
        out.finish(text, fsync=fsync)
        os.replace(tmp, path)
    pending.clear()


def recover_bag(path: str, *, force: bool = False,
                chunk_size_bytes: int = DEFAULT_CHUNK_SIZE, fsync: bool = True) -> RecoveryReport:
    """Make the bag directory ``path`` complete and readable; returns a :class:`RecoveryReport`.

    :param force: rewrite every file, even those whose summary is intact.
    :param chunk_size_bytes: chunk size of rewritten files [bytes].
    :param fsync: fsync rewritten files and metadata.yaml before renaming them into place
        (turn off only where durability does not matter, e.g. tests).
    Raises FileNotFoundError if ``path`` is not a directory holding at least one .mcap file.
    """
    if not os.path.isdir(path):
        raise FileNotFoundError(f'{path} is not a bag directory')
    for stale in glob.glob(os.path.join(path, '*' + TMP_SUFFIX)):
        os.remove(stale)  # left by a recovery that was itself interrupted
    files = bag_files(path)
    if not files:
        raise FileNotFoundError(f'{path} holds no .mcap file')
    old_meta = read_metadata(path)
    report = RecoveryReport(bag=os.path.abspath(path), had_metadata=old_meta is not None)
    acc = _Accumulator(old_meta)
    pending: List[_Pending] = []
    try:
        for f in files:
            size = os.path.getsize(f)
            if not force and file_summary_ok(f) and rosbag2_record_ok(f):
                report.files.append(_count_intact(f, acc))
                continue
            with open(f, 'rb') as fh:
                head = fh.read(len(MAGIC))
            if len(head) == len(MAGIC) and head != MAGIC:
                report.files.append(FileReport(f, 'skipped', 0, size, 0, 'not an MCAP file'))
                continue
            report.files.append(_rebuild(f, acc, chunk_size_bytes, pending))
        custom = (old_meta or {}).get('custom_data') or None
        meta = build_metadata(list(acc.topics.values()), acc.files, custom_data=custom)
        _finish_pending(pending, meta, fsync)
    finally:
        for out, tmp, _path in pending:   # left only if something failed
            out.abandon()
            if os.path.exists(tmp):
                os.remove(tmp)
    write_metadata(path, meta, fsync=fsync)
    report.messages_per_topic = {t.name: t.message_count for t in acc.topics.values()}
    return report


def main_recover(argv: Optional[Sequence[str]] = None) -> int:
    """CLI: ``recover BAG_DIR [BAG_DIR ...] [--force]``; prints a report per bag."""
    parser = argparse.ArgumentParser(
        prog='cdpm-twin bag recover',
        description='Rebuild summary, footer and metadata.yaml of crashed rosbag2/MCAP bags.')
    parser.add_argument('bags', nargs='+', metavar='BAG_DIR', help='bag directory')
    parser.add_argument('--force', action='store_true',
                        help='rewrite every file, even those that look complete')
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    status = 0
    for bag in args.bags:
        try:
            print(recover_bag(bag, force=args.force).format())
        except (OSError, ValueError) as exc:
            print(f'cannot recover {bag}: {exc}', file=sys.stderr)
            status = 1
    return status


__all__ = ['FileReport', 'RecoveryReport', 'recover_bag', 'main_recover']

if __name__ == '__main__':
    sys.exit(main_recover())
