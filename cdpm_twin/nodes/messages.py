"""Commands in, setpoints out: parsing and validation of the twin's ROS messages.

Pure functions on message objects (no node, no I/O), shared by the kinematics node, the safety
monitor and the tests, so that every process validates a command in exactly the same way:
`parse_pose_joint_state` / `parse_pose_stamped` (7-DOF JointState x..s23 in m and rad; 6-DOF
PoseStamped, O2 in m and a unit quaternion, in the configured world frame) raise
`MalformedCommand` with a `reason`; `setpoint_message` builds the setpoints (winch_1..winch_m,
prismatic; m, m/s, N); `rejection_notice` / `parse_rejection_notice` carry a dropped command's
topic, stamp and reason to the monitor. The topic contract: msg_docs/topics.md.
"""
from __future__ import annotations

import dataclasses
import math
import re
import struct
from typing import Optional, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from ..model.pose import POSE_NAMES, POSE_SIZE, quaternion_to_euler_xyz

# | |q| - 1 | above this and a PoseStamped command is rejected (not silently normalised: a
# client that sends a non-unit quaternion has a bug the operator should hear about).
QUATERNION_UNIT_TOLERANCE = 1e-6
PRISMATIC_NAME = 'prismatic'
NANOSECONDS_PER_SECOND = 1_000_000_000


class MalformedCommand(ValueError):
    """A command that cannot be interpreted; `reason` says what is wrong (one line); `stamp`
    (sec, nanosec) is the command's stamp where the check that failed read it, else None."""

    def __init__(self, reason: str, stamp: Optional[tuple[int, int]] = None):
        self.reason = reason
        self.stamp = stamp
        super().__init__(reason)


@dataclasses.dataclass(frozen=True)
class PoseCommand:
    """A validated 7-DOF command.

    pose: (7,) X = [x, y, z, phi_x, phi_y, phi_z, s23] in `POSE_NAMES` order (m, rad, m),
        in the frame `frame_id`; finite.
    pose_rate: (7,) X dot (m/s, Euler-angle rates rad/s, m/s), finite, or None if not given.
    stamp: (sec, nanosec) of the command's header.
    """

    pose: np.ndarray
    pose_rate: Optional[np.ndarray]
    stamp: tuple[int, int]
    frame_id: str

    def stamp_msg(self) -> Time:
        return Time(sec=self.stamp[0], nanosec=self.stamp[1])

    @property
    def stamp_s(self) -> float:
        """The stamp in seconds (a float: differences of consecutive commands are exact to
        well below a microsecond)."""
        return self.stamp[0] + self.stamp[1] * 1e-9


def stamp_text(stamp) -> str:
    """'sec.nanosec' (nanosec zero-padded to 9 digits) of a Time message or (sec, nanosec)."""
    sec, nanosec = (stamp.sec, stamp.nanosec) if hasattr(stamp, 'sec') else stamp
    return f'{int(sec)}.{int(nanosec):09d}'


def actuator_names(cable_count: int) -> tuple[str, ...]:
    """winch_1 .. winch_m, prismatic: the joint names of every setpoint message."""
    return tuple(f'winch_{i}' for i in range(1, cable_count + 1)) + (PRISMATIC_NAME,)


def _check_text(text: str, field: str, max_chars: int) -> None:
    """A client string (name, frame id) must be one short printable line: a NUL would be cut
    by the C layers (`world\\0evil` read as `world`), other control characters forge logs."""
    if len(text) > max_chars:
        raise MalformedCommand(f'{field} has {len(text)} characters (at most {max_chars})')
    if not text.isprintable():
        bad = next(c for c in text if not c.isprintable())
        what = 'a NUL byte' if bad == '\0' else f'the control character {bad!r}'
        raise MalformedCommand(f'{field} {client_text(text)} contains {what} '
                               '(only printable characters are allowed)')


def _check_header(header, frame_id: str) -> tuple[int, int]:
    if not header.frame_id:
        raise MalformedCommand(f'header.frame_id is empty (expected {frame_id!r})')
    _check_text(header.frame_id, 'header.frame_id', FRAME_ID_MAX_CHARS)
    if header.frame_id != frame_id:
        raise MalformedCommand(
            f'header.frame_id {client_text(header.frame_id)} is not the configured frame '
            f'{frame_id!r}')
    if header.stamp.nanosec >= NANOSECONDS_PER_SECOND:
        raise MalformedCommand(
            f'header.stamp.nanosec {header.stamp.nanosec} is not below 1e9')
    return int(header.stamp.sec), int(header.stamp.nanosec)


def _first_non_finite(values: np.ndarray, labels: Sequence[str], field: str) -> None:
    if np.isfinite(values).all():      # the common case, without building an index array
        return
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        k = int(bad[0])
        raise MalformedCommand(
            f'{field} of {client_text(labels[k])} is {float(values[k])!r} (must be finite)')


# A reason quotes what the client sent, and must stay one short line whatever that was: a
# newline in a frame id would forge a log line, a 3000-character name would flood the verdict.
CLIENT_TEXT_MAX_CHARS = 40   # one quoted client string, quotes and escapes included
CLIENT_NAMES_MAX = 4         # names listed in one reason; the rest are counted

# Size bounds, checked before any other work on a command (a client that sends 100,000 names
# must cost the node no more than one that sends 8). A 7-DOF command has 7 names and 7 (or 0)
# values per column; the bounds leave room for a slightly wrong command to be answered with
# its precise fault (an unknown 8th name, a duplicate) rather than only "too many".
COMMAND_MAX_ENTRIES = 32         # names, and values per position / velocity / effort
COMMAND_MAX_NAME_CHARS = 64      # one name ('phi_x' has 5)
FRAME_ID_MAX_CHARS = 256         # header.frame_id (a ROS frame name; 'world' has 5)
# The CDR size of the largest JointState those bounds admit (a frame id of 256 and 32 names of
# 64 characters, 3 full columns: 3,376 bytes), rounded up: a serialised command above it is
# rejected before it is deserialised (`screen_serialized_command`).
COMMAND_MAX_BYTES = 8192


def client_text(text: str, limit: int = CLIENT_TEXT_MAX_CHARS) -> str:
    """`text` quoted and escaped as by repr() (control and non-printable characters become
    escapes, so the result is one line), cut to at most `limit` characters: a longer text is
    cut at a character boundary and marked with '...' after the closing quote.

    repr() quotes with single quotes unless the text holds one, so a plain name reads 'x'.
    """
    quoted = repr(str(text))
    if len(quoted) <= limit:
        return quoted
    cut = str(text)[:limit]
    while cut and len(repr(cut)) > limit - 3:
        cut = cut[:-1]
    return repr(cut) + '...'


def _quoted(names) -> str:
    names = list(names)
    shown = ', '.join(client_text(n) for n in names[:CLIENT_NAMES_MAX])
    if len(names) > CLIENT_NAMES_MAX:
        shown += f' and {len(names) - CLIENT_NAMES_MAX} more'
    return shown


_POSE_NAME_LIST = list(POSE_NAMES)
_POSE_INDEX = {name: k for k, name in enumerate(POSE_NAMES)}


def _check_columns(msg: JointState, names: list, position: np.ndarray,
                   velocity: np.ndarray) -> None:
    """Position one per name, velocity empty or one per name, effort empty, all finite."""
    if position.size != len(names):
        raise MalformedCommand(
            f'position has {position.size} entries for {len(names)} names')
    if velocity.size not in (0, len(names)):
        raise MalformedCommand(
            f'velocity has {velocity.size} entries for {len(names)} names '
            '(must be empty or one per name)')
    if len(msg.effort):
        raise MalformedCommand(f'effort must be empty, has {len(msg.effort)} entries')
    _first_non_finite(position, names, 'position')
    _first_non_finite(velocity, names, 'velocity')


def _check_sizes(msg: JointState) -> None:
    """The size bounds, before anything else: len() of the message's lists only."""
    for field in ('name', 'position', 'velocity', 'effort'):
        count = len(getattr(msg, field))
        if count > COMMAND_MAX_ENTRIES:
            raise MalformedCommand(f'{field} has {count} entries (at most '
                                   f'{COMMAND_MAX_ENTRIES}; a 7-DOF command has 7)')


def parse_pose_joint_state(msg: JointState, frame_id: str) -> PoseCommand:
    """Validate a 7-DOF JointState command and return it in `POSE_NAMES` order.

    Checks, in this order (the first failure is the reason): at most `COMMAND_MAX_ENTRIES`
    names and values per column, header.frame_id == frame_id (empty, longer than
    `FRAME_ID_MAX_CHARS` or with control characters is rejected), stamp nanosec < 1e9, names
    (at most `COMMAND_MAX_NAME_CHARS` printable characters each, no unknown, no duplicate,
    none missing), position one per name, velocity empty or one per name, effort empty,
    position and velocity finite. The cost is linear in the message's size.
    """
    _check_sizes(msg)
    stamp = _check_header(msg.header, frame_id)
    names = list(msg.name)
    if names == _POSE_NAME_LIST:       # the usual order: nothing unknown, missing or repeated
        position = np.asarray(msg.position, dtype=float)
        velocity = np.asarray(msg.velocity, dtype=float)
        _check_columns(msg, names, position, velocity)
        return PoseCommand(pose=position, pose_rate=velocity if velocity.size else None,
                           stamp=stamp, frame_id=frame_id)
    for k, name in enumerate(names):
        _check_text(name, f'name {k + 1}', COMMAND_MAX_NAME_CHARS)
    unknown = [n for n in names if n not in _POSE_INDEX]
    if unknown:
        raise MalformedCommand(
            f'unknown name(s) {_quoted(unknown)} (expected {", ".join(POSE_NAMES)})')
    # one pass: where each pose name first occurs, and which occur again
    where: dict = {}
    repeated = set()
    for k, name in enumerate(names):
        if name in where:
            repeated.add(name)
        else:
            where[name] = k
    if repeated:
        raise MalformedCommand(
            f'duplicate name(s) {_quoted(sorted(repeated, key=_POSE_INDEX.__getitem__))}')
    missing = [n for n in POSE_NAMES if n not in where]
    if missing:
        raise MalformedCommand(f'missing name(s) {_quoted(missing)}')
    position = np.asarray(msg.position, dtype=float)
    velocity = np.asarray(msg.velocity, dtype=float)
    _check_columns(msg, names, position, velocity)
    order = [where[n] for n in POSE_NAMES]
    return PoseCommand(pose=position[order], pose_rate=velocity[order] if velocity.size else None,
                       stamp=stamp, frame_id=frame_id)


# -- serialised commands: what deserialisation would hide -------------------------------------
_U32_LE, _U32_BE = struct.Struct('<I'), struct.Struct('>I')
_I32_LE, _I32_BE = struct.Struct('<i'), struct.Struct('>i')


def screen_serialized_command(data: bytes, has_names: bool) -> None:
    """Check a serialised command (CDR bytes of a JointState if `has_names`, else of a
    PoseStamped) for what no check of the deserialised message can see, before it is
    deserialised; raises MalformedCommand with the command's stamp.

    - more than `COMMAND_MAX_BYTES` bytes (nothing is read but the stamp);
    - a NUL byte inside header.frame_id or a name: rclpy's C layer ends the string there, so
      `world\\0evil` on the wire would reach the parser as `world` and pass;
    - more than `COMMAND_MAX_ENTRIES` names (read before any name is).
    Cost: O(1) for an oversize message, else linear in its (bounded) size. Everything else
    (control characters, lengths, names, values) is `parse_pose_joint_state`'s job.
    """
    data = bytes(data)
    size = len(data)
    if size < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise MalformedCommand(f'not a CDR-encoded message ({size} bytes)')
    little = data[1] == 1
    u32 = _U32_LE if little else _U32_BE
    stamp = ((_I32_LE if little else _I32_BE).unpack_from(data, 4)[0],
             u32.unpack_from(data, 8)[0])
    if size > COMMAND_MAX_BYTES:
        raise MalformedCommand(f'message of {size} bytes (at most {COMMAND_MAX_BYTES}; '
                               'a 7-DOF command needs about 300)', stamp)

    def length(at: int) -> tuple[int, int]:
        at += -(at - 4) % 4                          # CDR alignment, from after the header
        if at + 4 > size:
            raise MalformedCommand('message ends inside a length field', stamp)
        return u32.unpack_from(data, at)[0], at + 4

    def string(at: int, field: str) -> int:
        count, at = length(at)                       # bytes, the terminating NUL included
        end = at + count
        if count < 1 or end > size or data[end - 1] != 0:
            raise MalformedCommand(f'{field} is not a terminated string', stamp)
        if data.find(b'\0', at, end - 1) >= 0:
            shown = client_text(data[at:end - 1].decode('utf-8', errors='replace'))
            raise MalformedCommand(f'{field} {shown} contains a NUL byte (only printable '
                                   'characters are allowed)', stamp)
        return end

    pos = string(12, 'header.frame_id')
    if has_names:
        count, pos = length(pos)
        if count > COMMAND_MAX_ENTRIES:
            raise MalformedCommand(f'name has {count} entries (at most {COMMAND_MAX_ENTRIES}; '
                                   'a 7-DOF command has 7)', stamp)
        for k in range(count):
            pos = string(pos, f'name {k + 1}')


def serialized_stamp(data: bytes) -> Optional[tuple[int, int]]:
    """The header stamp (sec, nanosec) of a CDR-encoded message with a std_msgs/Header first
    (as JointState and PoseStamped have), or None if the bytes are too short for one."""
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        return None
    little = data[1] == 1
    return ((_I32_LE if little else _I32_BE).unpack_from(data, 4)[0],
            (_U32_LE if little else _U32_BE).unpack_from(data, 8)[0])


def screen_joint_state(data: bytes) -> None:
    """`screen_serialized_command` of a JointState (DrainingSubscription's `screen`)."""
    screen_serialized_command(data, True)


def screen_pose_stamped(data: bytes) -> None:
    """`screen_serialized_command` of a PoseStamped."""
    screen_serialized_command(data, False)


def error_stamp(error: MalformedCommand) -> Time:
    """The stamp of a screened-out command as a Time message (0.0 where it had none)."""
    sec, nanosec = error.stamp or (0, 0)
    return Time(sec=sec, nanosec=nanosec % NANOSECONDS_PER_SECOND)


def parse_pose_stamped(msg: PoseStamped, frame_id: str, stroke_m: float = 0.0) -> PoseCommand:
    """Validate a 6-DOF PoseStamped command; the pose gets the stroke `stroke_m` (m).

    The orientation becomes (phi_x, phi_y, phi_z) with R = Rx Ry Rz, phi_y in [-pi/2, pi/2].
    Checks: header as for JointState, position and orientation finite, |q| within
    `QUATERNION_UNIT_TOLERANCE` of 1.
    """
    stamp = _check_header(msg.header, frame_id)
    p, q = msg.pose.position, msg.pose.orientation
    position = np.array([p.x, p.y, p.z], dtype=float)
    quaternion = np.array([q.x, q.y, q.z, q.w], dtype=float)
    _first_non_finite(position, ('position.x', 'position.y', 'position.z'), 'pose')
    _first_non_finite(quaternion, ('orientation.x', 'orientation.y', 'orientation.z',
                                   'orientation.w'), 'pose')
    norm = float(np.linalg.norm(quaternion))
    if not abs(norm - 1.0) <= QUATERNION_UNIT_TOLERANCE:
        raise MalformedCommand(
            f'orientation is not a unit quaternion: |q| = {norm:.9g} '
            f'(tolerance {QUATERNION_UNIT_TOLERANCE:g})')
    if not math.isfinite(stroke_m):
        raise MalformedCommand(f'stroke s23 {stroke_m!r} is not finite')
    pose = np.concatenate([position, quaternion_to_euler_xyz(quaternion), [float(stroke_m)]])
    return PoseCommand(pose=pose, pose_rate=None, stamp=stamp, frame_id=frame_id)


def pose_message(command: PoseCommand) -> JointState:
    """The resolved 7-DOF pose as a JointState (topic pose_to_check): names `POSE_NAMES`,
    position X, velocity X dot or empty, effort empty; stamp and frame of the command."""
    msg = JointState()
    msg.header.stamp = command.stamp_msg()
    msg.header.frame_id = command.frame_id
    msg.name = list(POSE_NAMES)
    msg.position = command.pose.tolist()
    msg.velocity = [] if command.pose_rate is None else command.pose_rate.tolist()
    return msg


def setpoint_message(stamp: Time, frame_id: str, positions_m, rates_mps=None,
                     efforts_n=None) -> JointState:
    """Setpoints of the m + 1 actuators as a JointState.

    positions_m: (m+1,) cable lengths then the stroke s23, m.
    rates_mps: (m+1,) q dot, m/s, or None for an empty velocity (the command gave no X dot).
    efforts_n: (m+1,) cable tensions then zeta_9, N (NaN where infeasible), or None (empty).
    frame_id: the world frame the pose was commanded in (joint space has no frame of its own;
    it is carried so a consumer can tell which twin configuration produced the setpoints).
    """
    positions = np.asarray(positions_m, dtype=float).reshape(-1)
    msg = JointState()
    msg.header.stamp = Time(sec=stamp.sec, nanosec=stamp.nanosec)
    msg.header.frame_id = frame_id
    msg.name = list(actuator_names(positions.size - 1))
    msg.position = positions.tolist()
    if rates_mps is not None:
        rates = np.asarray(rates_mps, dtype=float).reshape(-1)
        if rates.size != positions.size:
            raise ValueError(f'rates_mps: expected {positions.size} values, got {rates.size}')
        msg.velocity = rates.tolist()
    if efforts_n is not None:
        efforts = np.asarray(efforts_n, dtype=float).reshape(-1)
        if efforts.size != positions.size:
            raise ValueError(f'efforts_n: expected {positions.size} values, got {efforts.size}')
        msg.effort = efforts.tolist()
    return msg


@dataclasses.dataclass(frozen=True)
class Setpoints:
    """A parsed setpoint message: arrays in actuator order (winch_1 .. winch_m, prismatic)."""

    stamp: tuple[int, int]
    positions_m: np.ndarray
    rates_mps: Optional[np.ndarray]
    efforts_n: Optional[np.ndarray]


def parse_setpoints(msg: JointState, cable_count: int) -> Setpoints:
    """Read a setpoint JointState (any name order); ValueError if names or lengths are off."""
    expected = actuator_names(cable_count)
    if len(msg.name) != len(expected):     # bounded before any other work
        raise ValueError(f'{len(msg.name)} names, expected {len(expected)} '
                         f'({", ".join(expected)})')
    names = list(msg.name)
    if sorted(names) != sorted(expected):
        raise ValueError(f'setpoint names {names} are not {list(expected)}')
    order = [names.index(n) for n in expected]

    def column(values, field, optional):
        array = np.asarray(values, dtype=float)
        if optional and array.size == 0:
            return None
        if array.size != len(names):
            raise ValueError(f'{field} has {array.size} entries for {len(names)} names')
        return array[order]

    return Setpoints(stamp=(int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)),
                     positions_m=column(msg.position, 'position', False),
                     rates_mps=column(msg.velocity, 'velocity', True),
                     efforts_n=column(msg.effort, 'effort', True))


def pose_joint_state(pose, stamp=(0, 0), frame_id: str = 'world', pose_rate=None,
                     names: Sequence[str] = POSE_NAMES) -> JointState:
    """A pose_command message for pose (7,) in `POSE_NAMES` order, written with the names
    `names` (any permutation). For clients and tests."""
    pose = np.asarray(pose, dtype=float).reshape(POSE_SIZE)
    order = [POSE_NAMES.index(n) for n in names]
    msg = JointState()
    msg.header.stamp = Time(sec=int(stamp[0]), nanosec=int(stamp[1]))
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = pose[order].tolist()
    if pose_rate is not None:
        msg.velocity = np.asarray(pose_rate, dtype=float).reshape(POSE_SIZE)[order].tolist()
    return msg


# -- rejection notices (kinematics node -> safety monitor) -------------------------------------
REJECTION_TOPIC = 'rejected_commands'
REJECTION_NAME = 'cdpm_twin/kinematics_node: rejected command'
# the command topics whose malformed commands the kinematics node reports
REJECTION_SOURCES = ('pose_command', 'pose_command_6dof')
REASON_MAX_CHARS = 400
# stamp_text of any int32 sec and uint32 nanosec (a malformed command's nanosec may be >= 1e9)
_STAMP_TEXT = re.compile(r'-?[0-9]{1,10}\.[0-9]{9,10}')


@dataclasses.dataclass(frozen=True)
class RejectionNotice:
    """A malformed command the kinematics node dropped: its topic, stamp ('sec.nanosec') and
    what is wrong with it (one line)."""

    topic: str
    stamp: str
    reason: str


def rejection_notice(topic: str, stamp, reason: str, hardware_id: str) -> DiagnosticStatus:
    """The notice of a dropped malformed command: level ERROR, name `REJECTION_NAME`,
    message = reason, values topic / stamp / reason. stamp: a Time message or (sec, nanosec)."""
    return DiagnosticStatus(level=DiagnosticStatus.ERROR, name=REJECTION_NAME, message=reason,
                            hardware_id=hardware_id,
                            values=[KeyValue(key='topic', value=topic),
                                    KeyValue(key='stamp', value=stamp_text(stamp)),
                                    KeyValue(key='reason', value=reason)])


def parse_rejection_notice(msg: DiagnosticStatus) -> RejectionNotice:
    """The notice in `msg`; raises MalformedCommand if it is not one (anyone can publish on
    the topic: a notice is trusted for nothing but the verdict text it asks for)."""
    values = {}
    for pair in msg.values:
        if pair.key in values:
            raise MalformedCommand(f'rejection notice: duplicate key {client_text(pair.key)}')
        values[pair.key] = pair.value
    missing = [k for k in ('topic', 'stamp', 'reason') if k not in values]
    if missing:
        raise MalformedCommand(f'rejection notice: missing key(s) {_quoted(missing)}')
    topic, stamp, reason = values['topic'], values['stamp'], values['reason']
    if topic not in REJECTION_SOURCES:
        raise MalformedCommand(f'rejection notice: topic {client_text(topic)} is not one of '
                               + ', '.join(REJECTION_SOURCES))
    if not _STAMP_TEXT.fullmatch(stamp):
        raise MalformedCommand(f"rejection notice: stamp {client_text(stamp)} is not "
                               "'sec.nanosec'")
    if not reason or len(reason) > REASON_MAX_CHARS or not reason.isprintable():
        raise MalformedCommand('rejection notice: reason must be one printable line of 1 to '
                               f'{REASON_MAX_CHARS} characters, got {client_text(reason)}')
    return RejectionNotice(topic, stamp, reason)


def notice_stamp(msg: DiagnosticStatus) -> str:
    """The 'sec.nanosec' stamp of a (possibly malformed) notice, or '' if it has none."""
    stamps = [pair.value for pair in msg.values if pair.key == 'stamp']
    return stamps[0] if len(stamps) == 1 and _STAMP_TEXT.fullmatch(stamps[0]) else ''
