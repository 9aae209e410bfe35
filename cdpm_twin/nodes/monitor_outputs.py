"""The safety monitor's outgoing messages, built from the gate's plain results
(`cdpm_twin.gate`): verdict values, /diagnostics statuses, the hold, the driver-facing
trajectory point. Message building only: no node, no publishing."""
from __future__ import annotations

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..gate.decision import GateDecision
from ..gate.status import ERROR, OK, WARN, Status

# the gate's status levels as DiagnosticStatus levels
LEVELS = {OK: DiagnosticStatus.OK, WARN: DiagnosticStatus.WARN, ERROR: DiagnosticStatus.ERROR}


def flatten_figures(prefix: str, figures: dict) -> dict[str, str]:
    """Nested figure dicts as flat 'prefix.key[.subkey]' -> text (floats with full precision)."""
    out = {}
    for key, value in figures.items():
        if isinstance(value, dict):
            out.update(flatten_figures(f'{prefix}.{key}', value))
        else:
            out[f'{prefix}.{key}'] = repr(value) if isinstance(value, float) else str(value)
    return out


def key_values(values: dict) -> list[KeyValue]:
    """KeyValues of `values` (floats with full precision)."""
    return [KeyValue(key=str(k), value=v if isinstance(v, str) else
                     (repr(v) if isinstance(v, float) else str(v))) for k, v in values.items()]


def diagnostic_status(status: Status, prefix: str, hardware_id: str) -> DiagnosticStatus:
    """A gate status as a DiagnosticStatus named prefix + status.name."""
    return DiagnosticStatus(level=LEVELS[status.level], name=prefix + status.name,
                            message=status.message, hardware_id=hardware_id,
                            values=key_values(status.values))


def verdict_values(decision: GateDecision, latency_ms: float) -> dict:
    """The values of a checked command's verdict: stamp, topic, latency, the end pose's key
    figures, the criteria and each reason's criterion, message and figures."""
    values = {'stamp': decision.stamp, 'topic': 'pose_to_check',
              'check_latency_ms': latency_ms,
              **(decision.end.key_figures() if decision.end is not None else {}),
              'criteria': ','.join(decision.criteria)}
    for k, reason in enumerate(decision.reasons, start=1):
        values[f'reason_{k}.criterion'] = reason['criterion']
        values[f'reason_{k}.message'] = reason['message']
        values.update(flatten_figures(f'reason_{k}', reason['figures']))
    return values


def hold_message(last: JointState, stamp) -> JointState:
    """The hold after `last` approved setpoints: the same positions (and efforts), zero
    velocity, stamped `stamp` (builtin_interfaces/Time)."""
    hold = JointState(name=list(last.name), position=list(last.position),
                      velocity=[0.0] * len(last.position), effort=list(last.effort))
    hold.header.stamp = stamp
    hold.header.frame_id = last.header.frame_id
    return hold


def trajectory_message(setpoints: JointState, time_from_start_s: float) -> JointTrajectory:
    """approved_trajectory: one point (positions, velocities, time_from_start)."""
    point = JointTrajectoryPoint(positions=list(setpoints.position),
                                 velocities=list(setpoints.velocity))
    point.time_from_start = Duration(sec=int(time_from_start_s),
                                     nanosec=int(round((time_from_start_s % 1.0) * 1e9)))
    trajectory = JointTrajectory(joint_names=list(setpoints.name), points=[point])
    # stamp zero: "start now" for joint_trajectory_controller (a command's stamp is in the
    # past by the time it arrives, and the controller would skip the point)
    trajectory.header.frame_id = setpoints.header.frame_id
    return trajectory
