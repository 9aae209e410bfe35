"""Rate limits of the actuators: commanded and implied speeds, and accelerations.

A command (7-DOF pose X, its rate X dot if given, its stamp) maps to actuator positions q
(8 cable lengths, the stroke; m) and rates q dot = dq/dX X dot (m/s). It exceeds the limits of
the manipulator file (`rate_limits`, m/s and m/s^2) when
- a commanded rate |q dot_i| exceeds the actuator's speed limit;
- the implied speed |q_i - q_i,last| / (t - t_last) from the last approved command exceeds it
  (t the stamps; only within one stream: the command arrived within the stream's timeout of
  the last approved one and its stamp is at most that much later; a command after a pause
  starts a new stream, whose first motion the driver runs at its own speed);
- the implied acceleration |q dot_i - q dot_i,last| / (t - t_last) of two consecutive commands
  that both give rates exceeds the acceleration limit;
- within one stream, the stamp is not after the last approved command's (a duplicate or
  reordered command: its speed is unknown, so it is refused).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .manipulator import Manipulator

CRITERION = 'rate_limit'


@dataclasses.dataclass(frozen=True)
class ApprovedMotion:
    """What the rate check needs of the last approved command: q (9,) m, q dot (9,) m/s or
    None, stamp s."""

    positions_m: np.ndarray
    rates_mps: np.ndarray | None
    stamp_s: float
    arrival_s: float = float('-inf')     # monotonic time it arrived


def _limits(manipulator: Manipulator) -> tuple[np.ndarray, np.ndarray]:
    m = manipulator.cable_count
    speed = np.append(np.full(m, manipulator.cable_speed_max_mps),
                      manipulator.stroke_speed_max_mps)
    accel = np.append(np.full(m, manipulator.cable_accel_max_mps2),
                      manipulator.stroke_accel_max_mps2)
    return speed, accel


def _names(manipulator: Manipulator) -> list[str]:
    return [f'winch_{i + 1}' for i in range(manipulator.cable_count)] + ['prismatic']


def _worst(values: np.ndarray, limits: np.ndarray) -> int:
    return int(np.argmax(np.abs(values) / limits))


def rate_violation(manipulator: Manipulator, positions_m, rates_mps, stamp_s: float,
                   last: ApprovedMotion | None, stream_timeout_s: float,
                   arrival_s: float = float('inf')) -> dict | None:
    """The veto reason (criterion 'rate_limit', message, figures) of a command with actuator
    positions (9,) m, rates (9,) m/s or None, stamp (s), arrival (monotonic s); None if within
    every limit."""
    speed, accel = _limits(manipulator)
    names = _names(manipulator)

    def reason(message, **figures):
        return {'criterion': CRITERION, 'message': message, 'figures': figures}

    if rates_mps is not None:
        rates = np.asarray(rates_mps, dtype=float)
        if not np.all(np.isfinite(rates)):
            return reason('rate limit: commanded actuator rates are not finite')
        k = _worst(rates, speed)
        if abs(rates[k]) > speed[k]:
            return reason(f'rate limit: {names[k]} commanded at {abs(rates[k]):.6g} m/s > '
                          f'{speed[k]:.6g} m/s', actuator=names[k], speed_mps=float(rates[k]),
                          limit_mps=float(speed[k]), source='commanded rate')
    if last is None or arrival_s - last.arrival_s > stream_timeout_s:
        return None      # a new stream
    dt = stamp_s - last.stamp_s
    if not dt > 0:
        return reason(f'rate limit: stamp {stamp_s:.9f} s is not after the last approved '
                      f'command ({last.stamp_s:.9f} s): a duplicate or reordered command',
                      dt_s=float(dt), source='stamp order')
    if dt > stream_timeout_s:
        return None
    positions = np.asarray(positions_m, dtype=float)
    implied = (positions - last.positions_m) / dt
    k = _worst(implied, speed)
    if abs(implied[k]) > speed[k]:
        return reason(f'rate limit: {names[k]} would move at {abs(implied[k]):.6g} m/s > '
                      f'{speed[k]:.6g} m/s ({abs(positions[k] - last.positions_m[k]):.6g} m in '
                      f'{dt:.6g} s since the last approved command)', actuator=names[k],
                      speed_mps=float(implied[k]), limit_mps=float(speed[k]), dt_s=float(dt),
                      source='implied speed')
    if rates_mps is not None and last.rates_mps is not None:
        acceleration = (np.asarray(rates_mps, dtype=float) - last.rates_mps) / dt
        k = _worst(acceleration, accel)
        if abs(acceleration[k]) > accel[k]:
            return reason(f'rate limit: {names[k]} would accelerate at '
                          f'{abs(acceleration[k]):.6g} m/s^2 > {accel[k]:.6g} m/s^2',
                          actuator=names[k], acceleration_mps2=float(acceleration[k]),
                          limit_mps2=float(accel[k]), dt_s=float(dt),
                          source='implied acceleration')
    return None
