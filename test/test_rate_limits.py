"""The rate limits (cdpm_twin.analyses.rate_limits) in-process, against figures worked out by
hand from the manipulator file's limits (thesis manipulator: 2.5 m/s and 20 m/s^2)."""
import math

import numpy as np
import pytest

from cdpm_twin.analyses.rate_limits import ApprovedMotion, RateLimits
from cdpm_twin.model.manipulator import thesis_manipulator

MANIP = thesis_manipulator()
LIMITS = RateLimits(MANIP)
Q = np.linspace(6.0, 8.0, 9)


def last(rates=None, stamp=10.0, arrival=100.0):
    return ApprovedMotion(Q.copy(), rates, stamp, arrival)


def test_limits_come_from_the_manipulator_file():
    assert MANIP.cable_speed_max_mps == 2.5 and MANIP.stroke_speed_max_mps == 2.5
    assert list(LIMITS.speed_mps) == [2.5] * 9 and list(LIMITS.accel_mps2) == [20.0] * 9


@pytest.mark.parametrize('speed', [2.5000001, 1e3, 1e308, math.inf, math.nan])
def test_commanded_rates_above_the_limit_are_refused(speed):
    rates = np.zeros(9)
    rates[3] = speed
    reason = LIMITS.violation(Q, rates, 10.01, None, 0.5)
    assert reason is not None and reason['criterion'] == 'rate_limit'
    if math.isfinite(speed):
        assert reason['figures']['actuator'] == 'winch_4'
        assert reason['figures']['speed_mps'] == speed
    else:
        assert 'not finite' in reason['message']


def test_a_rate_at_the_limit_passes():
    assert LIMITS.violation(Q, np.full(9, -2.5), 10.01, None, 0.5) is None


def test_implied_speed_from_the_stamps():
    moved = Q.copy()
    moved[8] += 0.026                    # 2.6 m/s of stroke over 10 ms
    reason = LIMITS.violation(moved, None, 10.01, last(), 0.5, 100.01)
    assert reason['figures']['actuator'] == 'prismatic'
    assert reason['figures']['speed_mps'] == pytest.approx(2.6)
    moved[8] = Q[8] + 0.024              # 2.4 m/s
    assert LIMITS.violation(moved, None, 10.01, last(), 0.5, 100.01) is None


def test_a_new_stream_has_no_implied_speed():
    far = Q + 1.0
    # arrived 0.6 s after the last approval (> the 0.5 s stream timeout): a new stream
    assert LIMITS.violation(far, None, 10.01, last(), 0.5, 100.6) is None
    # stamped 0.6 s later, in the same stream: the stamps say it was a pause
    assert LIMITS.violation(far, None, 10.6, last(), 0.5, 100.01) is None


@pytest.mark.parametrize('stamp', [10.0, 9.99])
def test_duplicate_or_reordered_stamps_are_refused(stamp):
    reason = LIMITS.violation(Q, None, stamp, last(), 0.5, 100.01)
    assert reason['figures']['source'] == 'stamp order'


def test_implied_acceleration_of_consecutive_rates():
    before = np.zeros(9)
    rates = np.zeros(9)
    rates[0] = 0.21                      # 21 m/s^2 over 10 ms
    reason = LIMITS.violation(Q, rates, 10.01, last(before), 0.5, 100.01)
    assert reason['figures']['source'] == 'implied acceleration'
    assert reason['figures']['acceleration_mps2'] == pytest.approx(21.0)
    rates[0] = 0.19
    assert LIMITS.violation(Q, rates, 10.01, last(before), 0.5, 100.01) is None
    # no rates on the last approval: no acceleration to judge
    rates[0] = 2.4
    assert LIMITS.violation(Q, rates, 10.01, last(None), 0.5, 100.01) is None
