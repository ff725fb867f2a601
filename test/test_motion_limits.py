"""Tests of planning.limits: the peaks a reference asks for, and refusals with the bound."""

import numpy as np
import pytest
from robust_adaptive_control.planning.circle import circle_samples
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.limits import check_circle
from robust_adaptive_control.planning.limits import check_sine
from robust_adaptive_control.planning.limits import CIRCLE_LIMITS
from robust_adaptive_control.planning.limits import circle_peaks
from robust_adaptive_control.planning.limits import MotionLimits
from robust_adaptive_control.planning.limits import SINE_LIMITS
from robust_adaptive_control.planning.limits import sine_peaks
from robust_adaptive_control.planning.sine import SineParams


@pytest.mark.parametrize('circle', [CircleParams(radius=0.2, period=5.0),
                                    CircleParams(radius=0.1, period=2.0, laps=3)])
def test_circle_peaks_match_the_sampled_reference(circle):
    t = np.linspace(0.0, circle.period * circle.laps, 200001)
    _, velocity, acceleration = circle_samples(circle, t)
    speed, accel = circle_peaks(circle)
    assert speed == pytest.approx(np.linalg.norm(velocity, axis=1).max(), rel=1e-6)
    assert accel == pytest.approx(np.linalg.norm(acceleration, axis=1).max(), rel=1e-4)


def test_the_paper_circle_is_within_the_default_limits():
    speed, accel = circle_peaks(CircleParams(center=(0.2, 0.0), radius=0.2, period=5.0))
    assert speed == pytest.approx(0.2 * 2.0 * np.pi * 1.875 / 5.0)
    assert speed < CIRCLE_LIMITS.speed and accel < CIRCLE_LIMITS.acceleration
    check_circle(CircleParams(radius=0.2, period=5.0), CIRCLE_LIMITS)
    check_sine(SineParams(), SINE_LIMITS)


@pytest.mark.parametrize('period', [1e-9, 0.05, 1.0])
def test_a_too_fast_circle_is_refused_with_the_shortest_period(period):
    circle = CircleParams(radius=0.2, period=period)
    with pytest.raises(ValueError, match='faster than the arm can follow') as err:
        check_circle(circle, CIRCLE_LIMITS)
    shortest = float(str(err.value).split('a period of at least ')[1].split(' s')[0])
    check_circle(CircleParams(radius=0.2, period=shortest * 1.001), CIRCLE_LIMITS)
    with pytest.raises(ValueError):
        check_circle(CircleParams(radius=0.2, period=shortest * 0.99), CIRCLE_LIMITS)


def test_a_too_fast_sine_is_refused_with_the_largest_omega():
    assert sine_peaks(SineParams(amplitude=-2.0, omega=3.0)) == (6.0, 18.0)
    with pytest.raises(ValueError, match=r'peak rate 6 rad/s above the limit 4 rad/s; use '
                                         r'omega of at most 2 rad/s'):
        check_sine(SineParams(amplitude=-2.0, omega=3.0), SINE_LIMITS)
    with pytest.raises(ValueError, match='peak acceleration'):
        check_sine(SineParams(amplitude=0.01, omega=100.0), SINE_LIMITS)


def test_limits_must_be_positive():
    for bad in (0.0, -1.0, float('nan'), float('inf')):
        with pytest.raises(ValueError, match='must be a finite number > 0'):
            MotionLimits(bad, 1.0)
