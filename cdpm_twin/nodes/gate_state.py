"""The `gate_state` contract: what the safety monitor tells drivers about the gate.

The monitor publishes a diagnostic_msgs/DiagnosticStatus on `gate_state` (latched:
TRANSIENT_LOCAL, depth 1) on every change of state and at least every GATE_STATE_PERIOD_S:

- name: the monitor's fully qualified node name; hardware_id: the manipulator's name;
- level: OK while `active`, WARN while `holding`, `stream_stale` or `inactive`, ERROR while
  `start_pose_unknown` or `not_ready`; message: the state and why;
- values: `state`, `sequence` (gate_state messages published), `approvals` (approved setpoints
  published, holds included), `last_approval_stamp` ('sec.nanosec' of the command, '' before
  the first), `hold` ('true' once the last message on approved_setpoints is a hold),
  `approved_publisher_gid` (hex of the monitor's approved_setpoints publisher's DDS GID),
  `period_s`.

A driver follows approved_setpoints only while a gate_state from the announced monitor is
younger than its timeout and says `active` or `holding`, and only from the publisher whose
GID gate_state announces (msg_docs/winch_driver.md: the pattern; `winch_driver` implements
it). No rclpy here beyond the message types: the parsing is unit-testable.
"""
from __future__ import annotations

import dataclasses

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

GATE_STATE_TOPIC = 'gate_state'
GATE_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
GATE_STATE_PERIOD_S = 0.05      # 20 Hz: a driver with a 0.25 s timeout misses four in a row

ACTIVE = 'active'                          # checking commands, approving the safe ones
HOLDING = 'holding'                        # the last command was vetoed: the hold stands
STREAM_STALE = 'stream_stale'              # no command for command_timeout_s: the hold stands
START_POSE_UNKNOWN = 'start_pose_unknown'  # nothing is approved until the gate knows the pose
INACTIVE = 'inactive'                      # not activated (lifecycle) or shutting down
NOT_READY = 'not_ready'                    # kernels compiling
STATES = (ACTIVE, HOLDING, STREAM_STALE, START_POSE_UNKNOWN, INACTIVE, NOT_READY)
# states in which the message on approved_setpoints that stands is to be followed
FOLLOW_STATES = (ACTIVE, HOLDING, STREAM_STALE)
LEVELS = {ACTIVE: DiagnosticStatus.OK, HOLDING: DiagnosticStatus.WARN,
          STREAM_STALE: DiagnosticStatus.WARN, INACTIVE: DiagnosticStatus.WARN,
          START_POSE_UNKNOWN: DiagnosticStatus.ERROR, NOT_READY: DiagnosticStatus.ERROR}


def gid_hex(gid) -> str:
    """A DDS GID (sequence of byte values) as lower-case hex."""
    return bytes(int(b) & 0xFF for b in gid).hex()


@dataclasses.dataclass(frozen=True)
class GateStateInfo:
    """A parsed gate_state message."""

    monitor: str
    state: str
    reason: str
    sequence: int
    approvals: int
    last_approval_stamp: str
    hold: bool
    approved_publisher_gid: str
    period_s: float


class GateStateError(ValueError):
    """A gate_state message that does not follow the contract (a driver treats it as none)."""


def gate_state_message(monitor: str, hardware_id: str, state: str, reason: str,
                       sequence: int, approvals: int, last_approval_stamp: str, hold: bool,
                       approved_publisher_gid: str,
                       period_s: float = GATE_STATE_PERIOD_S) -> DiagnosticStatus:
    """The gate_state message (module docstring)."""
    if state not in STATES:
        raise ValueError(f'gate state {state!r}: not one of {STATES}')
    values = {'state': state, 'sequence': str(sequence), 'approvals': str(approvals),
              'last_approval_stamp': last_approval_stamp, 'hold': 'true' if hold else 'false',
              'approved_publisher_gid': approved_publisher_gid, 'period_s': repr(period_s)}
    return DiagnosticStatus(level=LEVELS[state], name=monitor, hardware_id=hardware_id,
                            message=f'{state}: {reason}' if reason else state,
                            values=[KeyValue(key=k, value=v) for k, v in values.items()])


def parse_gate_state(msg: DiagnosticStatus) -> GateStateInfo:
    """GateStateInfo of a gate_state message; GateStateError if it breaks the contract."""
    values = {kv.key: kv.value for kv in msg.values}
    try:
        state = values['state']
        info = GateStateInfo(
            monitor=msg.name, state=state,
            reason=msg.message.split(': ', 1)[1] if ': ' in msg.message else '',
            sequence=int(values['sequence']), approvals=int(values['approvals']),
            last_approval_stamp=values['last_approval_stamp'],
            hold=values['hold'] == 'true',
            approved_publisher_gid=values['approved_publisher_gid'],
            period_s=float(values['period_s']))
    except (KeyError, ValueError) as error:
        raise GateStateError(f'gate_state: {type(error).__name__}: {error}') from None
    if state not in STATES:
        raise GateStateError(f'gate_state: unknown state {state!r}')
    if len(info.approved_publisher_gid) not in (32, 48) or \
            any(c not in '0123456789abcdef' for c in info.approved_publisher_gid):
        raise GateStateError('gate_state: approved_publisher_gid is not a hex GID')
    return info
