"""ActuatorFollower (cdpm_twin/model/actuators.py): the simulated robot's winches and prismatic
joint. Every step of every move is checked against the limits; arrival times against the
closed-form rest-to-rest bang-bang time; no overshoot from rest; holding without a target."""
import numpy as np
import pytest

from cdpm_twin.model.actuators import (ACCEL_ROUNDING, ActuatorFollower, centre_pose,
                                       rest_to_rest_time)
from cdpm_twin.model.kinematics import inverse_kinematics
from cdpm_twin.model.manipulator import load_manipulator, thesis_manipulator
from cdpm_twin.model.safety import check_poses, load_thresholds
from live_helpers import params_path

MAX_STEPS = 200_000


def run(follower, steps=None):
    """Step until every actuator is on its target at rest (or `steps` steps); the positions
    and velocities of every step, (k+1, n) each, the initial state first."""
    q, v = [follower.positions.copy()], [follower.velocities.copy()]
    k = 0
    while (k < steps) if steps is not None else not follower.at_target().all():
        follower.step()
        q.append(follower.positions.copy())
        v.append(follower.velocities.copy())
        k += 1
        assert k < MAX_STEPS, 'the follower never settled'
    return np.array(q), np.array(v)


def assert_within_limits(follower, q, v):
    dt = follower.dt
    assert np.all(np.abs(v) <= follower.speed_limits), np.abs(v).max(axis=0)
    dv = np.abs(np.diff(v, axis=0))
    assert np.all(dv <= follower.accel_limits * dt * (1 + ACCEL_ROUNDING)), \
        (dv / (follower.accel_limits * dt)).max(axis=0)
    # the velocity is the finite difference of the positions (what an encoder would show)
    np.testing.assert_allclose(np.diff(q, axis=0) / dt, v[1:], rtol=0, atol=1e-6)


def random_moves(count, seed):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(0.5, 15.0), rng.uniform(-8.0, 8.0), rng.uniform(0.05, 2.0),
               rng.uniform(0.1, 5.0), float(rng.choice([0.001, 0.01, 0.02])))


# Distances across both regimes (triangular below v^2/a, trapezoidal above), tiny ones,
# exactly v^2/a, and both directions.
CASES = [(6.0, d, 0.5, 2.0, 0.01)
         for d in (1e-9, 1e-6, 1e-3, 0.05, 0.125, 0.3, 1.0, 3.7, -2.2, -0.01)]
CASES += list(random_moves(60, seed=7))


@pytest.mark.parametrize('start,distance,speed,accel,dt', CASES)
def test_rest_to_rest_move_within_limits_on_time_without_overshoot(start, distance, speed,
                                                                   accel, dt):
    follower = ActuatorFollower([start], speed, accel, dt)
    target = start + distance
    follower.set_target([target])
    q, v = run(follower)
    assert_within_limits(follower, q, v)
    # lands on the target exactly, never past it, and stops one step later
    beyond = (q[:, 0] - target) * np.sign(distance)
    assert beyond.max() == 0.0
    arrival = int(np.flatnonzero(q[:, 0] == target)[0])
    assert len(q) - 1 == arrival + 1 and v[-1, 0] == 0.0
    # ... in the time the limits allow (continuous bang-bang), to within one step
    assert abs(arrival * dt - rest_to_rest_time(distance, speed, accel)) <= dt * (1 + 1e-9)
    # and monotonically: a rest-to-rest move never backs up
    assert np.all(np.diff(q[:, 0]) * np.sign(distance) >= 0)


def test_peak_speed_of_long_and_short_moves():
    """A long move cruises at the speed limit; a short one peaks at sqrt(a d) (triangular)."""
    long_move = ActuatorFollower([0.0], 0.5, 2.0, 0.01)
    long_move.set_target([3.0])
    _, v = run(long_move)
    assert v.max() == 0.5
    short = ActuatorFollower([0.0], 0.5, 2.0, 0.01)
    short.set_target([0.02])
    _, v = run(short)
    assert np.sqrt(2.0 * 0.02) - 2.0 * 0.01 <= v.max() < 0.5


def test_nine_actuators_each_under_its_own_limits():
    """8 winches and the prismatic joint at once, each arriving in its own bang-bang time."""
    dt = 0.01
    speeds = np.append(np.full(8, 0.5), 0.2)
    accels = np.append(np.full(8, 2.0), 1.0)
    start = np.array([6.4, 6.3, 6.3, 6.4, 7.2, 7.8, 7.8, 7.2, 3.0])
    target = start + np.array([0.3, -1.2, 0.0, 2.5, -0.05, 0.7, -3.1, 1e-4, -0.9])
    follower = ActuatorFollower(start, speeds, accels, dt)
    follower.set_target(target)
    q, v = run(follower)
    assert_within_limits(follower, q, v)
    assert np.array_equal(q[-1], target) and np.all(v[-1] == 0)
    for i in range(9):
        arrival = int(np.flatnonzero(q[:, i] == target[i])[0])
        expected = rest_to_rest_time(target[i] - start[i], speeds[i], accels[i])
        assert abs(arrival * dt - expected) <= dt * (1 + 1e-9), i
        assert np.all(q[arrival:, i] == target[i])          # then holds


def test_holds_without_a_target():
    follower = ActuatorFollower([6.0, 3.0], [0.5, 0.2], [2.0, 1.0], 0.01)
    q, v = run(follower, steps=500)
    assert np.all(q == [6.0, 3.0]) and np.all(v == 0)


def test_holds_after_arrival_until_a_new_target():
    follower = ActuatorFollower([6.0], 0.5, 2.0, 0.01)
    follower.set_target([6.7])
    run(follower)
    q, v = run(follower, steps=300)
    assert np.all(q == 6.7) and np.all(v == 0)
    follower.set_target([6.2])
    q, v = run(follower)
    assert q[-1, 0] == 6.2 and (q[:, 0] >= 6.2).all()


def test_a_target_reversed_mid_move_brakes_within_limits_and_settles():
    """The one case with overshoot: the target jumps back behind an actuator at speed. It
    brakes at the limit (overshooting by at most the braking distance v^2/(2a) plus one step)
    and comes back, within the limits throughout."""
    follower = ActuatorFollower([0.0], 0.5, 2.0, 0.01)
    follower.set_target([5.0])
    q1, v1 = run(follower, steps=150)                     # cruising at 0.5 m/s
    assert v1[-1, 0] == 0.5
    here = follower.positions[0]
    follower.set_target([here])                            # stop right here
    q2, v2 = run(follower)
    q, v = np.concatenate([q1, q2[1:]]), np.concatenate([v1, v2[1:]])
    assert_within_limits(follower, q, v)
    assert q[-1, 0] == here and v[-1, 0] == 0
    overshoot = q2[:, 0].max() - here
    assert 0 < overshoot <= 0.5 ** 2 / (2 * 2.0) + 0.5 * 0.01


def test_a_stream_of_targets_is_followed_within_limits():
    """Targets changing every step (a 100 Hz setpoint stream faster than the limits allow):
    the follower stays within its limits and ends on the last target."""
    rng = np.random.default_rng(3)
    follower = ActuatorFollower(np.full(9, 6.0), 0.5, 2.0, 0.01)
    qs, vs = [follower.positions.copy()], [follower.velocities.copy()]
    target = np.full(9, 6.0)
    for _ in range(400):
        target = target + rng.normal(0.0, 0.02, 9)
        follower.set_target(target)
        follower.step()
        qs.append(follower.positions.copy())
        vs.append(follower.velocities.copy())
    q, v = run(follower)
    q, v = np.concatenate([qs, q[1:]]), np.concatenate([vs, v[1:]])
    assert_within_limits(follower, q, v)
    assert np.array_equal(q[-1], target)


@pytest.mark.parametrize('bad', [
    dict(speed_limits_mps=0.0), dict(speed_limits_mps=-0.5), dict(accel_limits_mps2=np.nan),
    dict(dt_s=0.0), dict(positions_m=[np.inf, 0.0]), dict(speed_limits_mps=[1.0, 2.0, 3.0])])
def test_bad_construction_is_refused(bad):
    args = dict(positions_m=[1.0, 2.0], speed_limits_mps=0.5, accel_limits_mps2=2.0, dt_s=0.01)
    args.update(bad)
    with pytest.raises(ValueError):
        ActuatorFollower(**args)


def test_bad_target_is_refused_and_the_old_one_kept():
    follower = ActuatorFollower([1.0, 2.0], 0.5, 2.0, 0.01)
    follower.set_target([1.5, 2.5])
    for target in ([1.0], [1.0, np.nan]):
        with pytest.raises(ValueError):
            follower.set_target(target)
    assert follower.target.tolist() == [1.5, 2.5]


def test_rest_to_rest_time_closed_form():
    # trapezoid: 1 m at 0.5 m/s, 2 m/s^2: 0.25 s up, 0.25 s down (0.125 m each), 1.5 s cruise
    assert rest_to_rest_time(1.0, 0.5, 2.0) == pytest.approx(2.25)
    # triangle: 0.02 m at 2 m/s^2: 2 sqrt(0.01) = 0.2 s
    assert rest_to_rest_time(-0.02, 0.5, 2.0) == pytest.approx(0.2)
    # the two agree at the boundary d = v^2/a
    assert rest_to_rest_time(0.125, 0.5, 2.0) == pytest.approx(2 * np.sqrt(0.125 / 2.0))


@pytest.mark.parametrize('manipulator_file', ['thesis_manipulator.yaml',
                                              'rigid_8cable_robot.yaml'])
def test_centre_pose_is_safe_and_within_the_cable_lengths(manipulator_file):
    manip = load_manipulator(params_path(manipulator_file))
    pose = centre_pose(manip)
    report = check_poses(manip, pose, load_thresholds(params_path('safety_monitor.yaml')))
    assert bool(report.safe), [r['message'] for r in report.reasons()]
    lengths = inverse_kinematics(manip, pose).cable_lengths_m
    assert np.all((lengths >= manip.cable_length_min_m) & (lengths <= manip.cable_length_max_m))


def test_centre_pose_of_the_thesis_manipulator():
    assert centre_pose(thesis_manipulator()).tolist() == [5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 3.0]
