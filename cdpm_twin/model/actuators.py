"""The actuators of the simulated robot: rate- and acceleration-limited followers (no ROS).

`ActuatorFollower` steps the positions q (m) and velocities q dot (m/s) of n independent
actuators (the 8 winches' cable lengths, then the prismatic stroke s23) toward a target
position, each with its own speed limit v_max (m/s) and acceleration limit a_max (m/s^2), in
fixed steps of dt (s), by a discrete-time bang-bang (time-optimal) law that never overshoots
a target approached from rest; `rest_to_rest_time` gives the continuous profile's time. The
law, its guarantees and why the setpoint velocity is not fed forward: doc/design.md §12.1.
"""
from __future__ import annotations

import math

import numpy as np

from .manipulator import Manipulator
from .tolerances import ACCEL_ROUNDING, SNAP_M


def rest_to_rest_time(distance_m, speed_limit_mps, accel_limit_mps2) -> np.ndarray:
    """Time (s) of the continuous time-optimal move over |distance| from rest to rest:
    trapezoidal, |d|/v + v/a when the speed limit is reached (|d| >= v^2/a), else triangular,
    2 sqrt(|d|/a)."""
    d = np.abs(np.asarray(distance_m, dtype=float))
    v = np.asarray(speed_limit_mps, dtype=float)
    a = np.asarray(accel_limit_mps2, dtype=float)
    return np.where(d >= v * v / a, d / v + v / a, 2.0 * np.sqrt(d / a))


class ActuatorFollower:
    """n actuators following a target position under speed and acceleration limits.

    positions (m) and velocities (m/s) are arrays (n,); `target` (m) is where they go;
    `step()` advances them by dt (s). The follower knows nothing of time: dt is fixed.
    """

    def __init__(self, positions_m, speed_limits_mps, accel_limits_mps2, dt_s: float):
        self.positions = np.array(positions_m, dtype=float).reshape(-1)
        n = self.positions.size
        self.speed_limits = _positive(speed_limits_mps, n, 'speed_limits_mps')
        self.accel_limits = _positive(accel_limits_mps2, n, 'accel_limits_mps2')
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f'dt_s: must be finite and > 0, got {dt_s}')
        if not np.all(np.isfinite(self.positions)):
            raise ValueError(f'positions_m: must be finite, got {self.positions.tolist()}')
        self.dt = float(dt_s)
        self.velocities = np.zeros(n)
        self.target = self.positions.copy()
        self._dv = self.accel_limits * self.dt            # speed change per step, m/s
        self._quantum = self._dv * self.dt                # a_max dt^2, m

    @property
    def size(self) -> int:
        return int(self.positions.size)

    def set_target(self, target_m) -> None:
        """Where to go (m, (n,)); it is held until the next target."""
        target = np.array(target_m, dtype=float).reshape(-1)
        if target.size != self.size or not np.all(np.isfinite(target)):
            raise ValueError(f'target_m: expected {self.size} finite numbers, got '
                             f'{target.tolist()}')
        self.target = target

    def safe_speed(self, distance_m) -> np.ndarray:
        """v_safe (m/s, >= 0) for distances |e| (m) to the target: the largest speed of the
        next step after which braking at the acceleration limit still stops on the target."""
        quanta = np.abs(np.asarray(distance_m, dtype=float)) / self._quantum
        n = np.floor((np.sqrt(8.0 * quanta + 1.0) - 1.0) / 2.0)
        return self._dv * (quanta / (n + 1.0) + n / 2.0)

    def step(self) -> None:
        """Advance positions and velocities by dt toward the target (see the module)."""
        error = self.target - self.positions
        wanted = np.sign(error) * np.minimum(self.speed_limits, self.safe_speed(error))
        v = self.velocities
        new_v = np.clip(wanted, v - self._dv, v + self._dv)
        new_v = np.where(np.abs(new_v - wanted) <= ACCEL_ROUNDING * self._dv, wanted, new_v)
        new_v = np.clip(new_v, -self.speed_limits, self.speed_limits)
        new_q = self.positions + new_v * self.dt
        # The last step of an arrival lands on the target exactly, not within rounding of
        # it (the velocities carry ~1e-15 m/s of rounding, which would otherwise cross the
        # target by ~1e-16 m and then chase it): so the follower then holds with v = 0.
        remaining = (self.target - new_q) * np.sign(error)
        new_q = np.where((error != 0) & (np.abs(remaining) <= SNAP_M), self.target, new_q)
        self.positions = new_q
        self.velocities = new_v

    def at_target(self) -> np.ndarray:
        """(n,) bool: on the target and at rest."""
        return (self.positions == self.target) & (self.velocities == 0.0)


def _positive(values, n: int, name: str) -> np.ndarray:
    array = np.broadcast_to(np.asarray(values, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(array) & (array > 0)):
        raise ValueError(f'{name}: must be finite and > 0, got {array.tolist()}')
    return array


def centre_pose(manipulator: Manipulator) -> np.ndarray:
    """A home pose X (7,) (m, rad) of the manipulator: no rotation, mid-stroke, and the
    platform's middle (halfway between O2 and O3) at the centroid of the frame points A_i,
    i.e. O2 = centroid - s23/2 * u23. For the thesis manipulator (5, 5, 4.5, 0, 0, 0, 3),
    the safe pose the nodes warm their checks up on."""
    stroke = 0.5 * (manipulator.stroke_min_m + manipulator.stroke_max_m)
    centroid = manipulator.frame_points_m.mean(axis=0)
    origin = centroid - 0.5 * stroke * manipulator.prismatic_axis
    return np.concatenate([origin, np.zeros(3), [stroke]])
