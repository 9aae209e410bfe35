"""The gate's state file: the last approved pose, kept across restarts of the monitor.

One JSON record, `{"format": STATE_FORMAT, "manipulator": <name>, "frame_id": ...,
"stamp": "<sec.nanosec of the approval>", "pose": [7 numbers, m and rad]}`, replaced in place
before each approval is published (msg_docs/safety_monitor.md, commissioning). `StateFile.read`
gives the pose or a StateFileError that says what is wrong ('missing', 'unreadable: ...',
'invalid: ...'); `StateFile.write` replaces the record or raises StateWriteError (the
approval is then not made).
"""
from __future__ import annotations

import errno
import json
import math
import os
import time

import numpy as np

STATE_FORMAT = 'cdpm_twin/safety_monitor state 1'


def default_state_file(node_name: str) -> str:
    """The per-user state file of the monitor named `node_name` (fully qualified):
    ($XDG_STATE_HOME or ~/.local/state)/cdpm_twin/<name, '/' as '__'>.json."""
    base = (os.environ.get('XDG_STATE_HOME')
            or os.path.join(os.path.expanduser('~'), '.local', 'state'))
    return os.path.join(base, 'cdpm_twin', node_name.strip('/').replace('/', '__') + '.json')


class StateFileError(Exception):
    """A state file that is missing or does not hold a valid last approved pose."""


class StateWriteError(Exception):
    """The state file could not be replaced: the command is not approved."""


def read_state_file(path: str, manipulator_name: str) -> tuple[np.ndarray, str]:
    """(X (7,), stamp text) of the last approval kept in `path`; StateFileError (its message
    says what is wrong: 'missing', 'unreadable: ...', 'invalid: ...') otherwise."""
    try:
        with open(path, encoding='utf-8') as handle:
            text = handle.read()
    except FileNotFoundError:
        raise StateFileError('missing') from None
    except OSError as error:
        raise StateFileError(f'unreadable: {error.strerror or error}') from None
    try:
        state = json.loads(text)
    except ValueError as error:
        raise StateFileError(f'invalid: not JSON ({error})') from None
    if not isinstance(state, dict):
        raise StateFileError('invalid: not a JSON object')
    if state.get('manipulator') != manipulator_name:
        raise StateFileError(f"invalid: for the manipulator {state.get('manipulator')!r}, "
                             f'not {manipulator_name!r}')
    pose = state.get('pose')
    if (not isinstance(pose, list) or len(pose) != 7
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pose)
            or not all(math.isfinite(v) for v in pose)):
        raise StateFileError('invalid: pose is not 7 finite numbers')
    return np.array(pose, dtype=float), str(state.get('stamp', ''))


class StateRecordWriter:
    """Keeps one small record (the last approved pose) in a file, replaced in place with one
    write per approval: a reader (or a restarted monitor) finds the old or the new record,
    never a mix, whenever the writer is killed.

    The file stays open, and each record is written whole with one pwrite at offset 0,
    padded to RECORD_BYTES (one page): a SIGKILL takes effect only when the write has
    returned, so the page holds the old or the new record. ~4 us, against ~70 us for a
    temporary file renamed over the old one. No fsync: a power loss may leave an old or a torn
    record; a torn one is invalid JSON, and the monitor then does not know the start pose
    (fail safe: every command vetoed until the measured state or commissioning gives it).
    """

    RECORD_BYTES = 4096

    def __init__(self, path: str):
        self.path = path
        self._fd = None
        self._trimmed = False

    def write(self, data: bytes) -> None:
        """Replace the record with `data` (shorter than RECORD_BYTES); OSError if not."""
        if len(data) >= self.RECORD_BYTES:
            raise OSError(errno.EFBIG, f'state record of {len(data)} bytes', self.path)
        if self._fd is None:
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        record = data + b' ' * (self.RECORD_BYTES - 1 - len(data)) + b'\n'
        if os.pwrite(self._fd, record, 0) != len(record):
            raise OSError(errno.EIO, 'short write of the state record', self.path)
        if not self._trimmed:      # a longer file of another format: its tail goes, once
            os.ftruncate(self._fd, self.RECORD_BYTES)
            self._trimmed = True

    def close(self) -> None:
        """Close the file (a later write opens it again)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class StateFile:
    """The state file of one gate: its path, the manipulator and frame it is for, and the
    cost of its writes (count, mean and max in us)."""

    def __init__(self, path: str, manipulator_name: str, frame_id: str):
        self.path = path
        self.manipulator_name = manipulator_name
        self._writer = StateRecordWriter(path)
        # the constant part, JSON-escaped once
        self._prefix = json.dumps({'format': STATE_FORMAT, 'manipulator': manipulator_name,
                                   'frame_id': frame_id})[:-1] + ', "stamp": "'
        self.writes = 0
        self.write_sum_us = 0.0
        self.write_max_us = 0.0

    def make_folder(self) -> str | None:
        """Make the file's folder if need be (the default place may not exist yet); None, or
        why it cannot be made (every approval will then be vetoed)."""
        try:
            os.makedirs(os.path.dirname(os.path.abspath(self.path)), mode=0o700, exist_ok=True)
        except OSError as error:
            return f'its folder cannot be made ({error.strerror})'
        return None

    def read(self) -> tuple[np.ndarray, str]:
        """(X (7,), stamp text) of the last approval kept; StateFileError otherwise."""
        return read_state_file(self.path, self.manipulator_name)

    def write(self, pose: np.ndarray, stamp: str) -> None:
        """Keep pose X (7,) approved at `stamp` ('sec.nanosec'); StateWriteError if not."""
        start = time.perf_counter()
        # repr of a finite float is valid JSON and round-trips exactly (approvals are finite)
        record = (f'{self._prefix}{stamp}", "pose": ['
                  + ', '.join(map(repr, pose.tolist())) + ']}')
        try:
            self._writer.write(record.encode())
        except OSError as error:
            raise StateWriteError(f'state file {self.path} not written '
                                  f'({error.strerror or error}): not approved') from None
        elapsed_us = (time.perf_counter() - start) * 1e6
        self.writes += 1
        self.write_sum_us += elapsed_us
        self.write_max_us = max(self.write_max_us, elapsed_us)

    def close(self) -> None:
        """Close the file."""
        self._writer.close()
