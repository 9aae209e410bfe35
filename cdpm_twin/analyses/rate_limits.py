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

from ..model.manipulator import Manipulator

CRITERION = 'rate_limit'


@dataclasses.dataclass(frozen=True)
class ApprovedMotion:
    """What the rate check needs of the last approved command: q (9,) m, q dot (9,) m/s or
    None, stamp s, arrival (monotonic s)."""

    positions_m: np.ndarray
    rates_mps: np.ndarray | None
    stamp_s: float
    arrival_s: float = float('-inf')


class RateLimits:
    """The limits of one manipulator, per actuator (winch_1..winch_m, prismatic)."""

    def __init__(self, manipulator: Manipulator):
        m = manipulator.cable_count
        self.names = [f'winch_{i + 1}' for i in range(m)] + ['prismatic']
        self.speed_mps = np.append(np.full(m, manipulator.cable_speed_max_mps),
                                   manipulator.stroke_speed_max_mps)
        self.accel_mps2 = np.append(np.full(m, manipulator.cable_accel_max_mps2),
                                    manipulator.stroke_accel_max_mps2)
        self._inverse_speed = 1.0 / self.speed_mps
        self._inverse_accel = 1.0 / self.accel_mps2
        self._inverse_speed_list = self._inverse_speed.tolist()
        self._inverse_accel_list = self._inverse_accel.tolist()

    def violation(self, positions_m, rates_mps, stamp_s: float, last: ApprovedMotion | None,
                  stream_timeout_s: float, arrival_s: float = float('inf')) -> dict | None:
        """The veto reason (criterion 'rate_limit', message, figures) of a command with
        actuator positions (9,) m, rates (9,) m/s or None, stamp (s), arrival (monotonic s);
        None if within every limit."""
        names = self.names

        def reason(message, **figures):
            return {'criterion': CRITERION, 'message': message, 'figures': figures}

        if last is None or arrival_s - last.arrival_s > stream_timeout_s:
            last = None      # a new stream: only the commanded rates are judged
        else:
            # the common case, in plain floats (9 actuators: numpy's call overhead would
            # cost more than the arithmetic): within every limit, nothing else to do
            dt = stamp_s - last.stamp_s
            if 0.0 < dt <= stream_timeout_s and _within(
                    positions_m, rates_mps, last, dt, self._inverse_speed_list,
                    self._inverse_accel_list):
                return None
        if rates_mps is not None:
            ratio = np.abs(rates_mps) * self._inverse_speed
            k = int(np.argmax(ratio))
            if not ratio[k] <= 1.0:           # NaN and inf are not within the limit either
                if not np.all(np.isfinite(rates_mps)):
                    return reason('rate limit: commanded actuator rates are not finite')
                return reason(f'rate limit: {names[k]} commanded at {abs(rates_mps[k]):.6g} '
                              f'm/s > {self.speed_mps[k]:.6g} m/s', actuator=names[k],
                              speed_mps=float(rates_mps[k]),
                              limit_mps=float(self.speed_mps[k]), source='commanded rate')
        if last is None:
            return None
        dt = stamp_s - last.stamp_s
        if not dt > 0:
            return reason(f'rate limit: stamp {stamp_s:.9f} s is not after the last approved '
                          f'command ({last.stamp_s:.9f} s): a duplicate or reordered command',
                          dt_s=float(dt), source='stamp order')
        if dt > stream_timeout_s:
            return None
        step = np.abs(np.asarray(positions_m) - last.positions_m)
        ratio = step * (self._inverse_speed / dt)
        k = int(np.argmax(ratio))
        if ratio[k] > 1.0:
            return reason(f'rate limit: {names[k]} would move at {step[k] / dt:.6g} m/s > '
                          f'{self.speed_mps[k]:.6g} m/s ({step[k]:.6g} m in {dt:.6g} s since '
                          'the last approved command)', actuator=names[k],
                          speed_mps=float(step[k] / dt), limit_mps=float(self.speed_mps[k]),
                          dt_s=float(dt), source='implied speed')
        if rates_mps is not None and last.rates_mps is not None:
            change = np.abs(rates_mps - last.rates_mps)
            ratio = change * (self._inverse_accel / dt)
            k = int(np.argmax(ratio))
            if ratio[k] > 1.0:
                return reason(f'rate limit: {names[k]} would accelerate at '
                              f'{change[k] / dt:.6g} m/s^2 > {self.accel_mps2[k]:.6g} m/s^2',
                              actuator=names[k], acceleration_mps2=float(change[k] / dt),
                              limit_mps2=float(self.accel_mps2[k]), dt_s=float(dt),
                              source='implied acceleration')
        return None


def _within(positions_m, rates_mps, last: ApprovedMotion, dt: float, inverse_speed,
            inverse_accel) -> bool:
    """True if the commanded rates, the implied speeds and accelerations of a command dt > 0
    s after `last` are all within the limits (the exact test; False also for NaN)."""
    inverse_dt = 1.0 / dt
    rates = None if rates_mps is None else rates_mps.tolist()
    last_rates = None if last.rates_mps is None else last.rates_mps.tolist()
    for k, (q, q_last) in enumerate(zip(positions_m.tolist(), last.positions_m.tolist())):
        if not abs(q - q_last) * inverse_dt * inverse_speed[k] <= 1.0:
            return False
        if rates is not None:
            if not abs(rates[k]) * inverse_speed[k] <= 1.0:
                return False
            if last_rates is not None and \
                    not abs(rates[k] - last_rates[k]) * inverse_dt * inverse_accel[k] <= 1.0:
                return False
    return True
