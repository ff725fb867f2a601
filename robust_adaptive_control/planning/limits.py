"""
What a reference may ask of the plant: peak speed and acceleration, refused with the bound.

A circle traversed too fast (``circle.period`` 0.05 s: 47 m/s and 11 000 m/s^2 at the tip) is
one no controller follows within its torque limit; the trajectory node refuses it with the
smallest period that fits, instead of streaming it. The circle's timing is the rest-to-rest
quintic of :mod:`.circle`: ``phi' = 2 pi laps sigma'(tau) / D`` with ``D = laps T``, whose peak
``sigma' = 15/8`` at ``tau = 1/2`` gives the peak tip speed ``R 2 pi 15 / (8 T)``; the tip
acceleration ``R sqrt(phi''^2 + phi'^4)`` is maximised over tau by sampling. For the sine
command ``r = A sin(omega t)`` the peaks are ``|A| omega`` and ``|A| omega^2``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.sine import SineParams

_SAMPLES = 2001  # tau samples for the peak acceleration (the peak is smooth in tau)


@dataclass(frozen=True)
class MotionLimits:
    """
    Peak speed and acceleration a reference may ask for.

    :param speed: circle: tip speed (m/s); sine: command rate (rad/s); > 0.
    :param acceleration: circle: tip acceleration (m/s^2); sine: command acceleration
        (rad/s^2); > 0.
    """

    speed: float
    acceleration: float

    def __post_init__(self) -> None:
        for name in ('speed', 'acceleration'):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f'the {name} limit must be a finite number > 0 (got {value})')
            object.__setattr__(self, name, value)


# Defaults of the trajectory node (circle.max_speed, ...), measured with the headless default
# runs (the Cartesian law on the paper's arm and circle, R = 0.2 m, only the period shortened):
# T = 3.0 s (0.79 m/s, 3.1 m/s^2) is tracked to 1.1 mm with 24 N m at most, T = 2.75 s (0.86 m/s,
# 3.7 m/s^2) already needs 55 N m, beyond the 50 N m torque limit, and T = 2.36 s (1 m/s) makes
# the passive link run away. The MRAC follows r = sin(omega t) up to omega = 4 rad/s (4 rad/s,
# 16 rad/s^2) with 8.3 N m at most, inside its 10 N m limit. docs/trajectory.md has the table.
CIRCLE_LIMITS = MotionLimits(speed=0.8, acceleration=3.5)
SINE_LIMITS = MotionLimits(speed=4.0, acceleration=16.0)


def _quintic_rates(tau: float) -> tuple[float, float]:
    u = 1.0 - tau
    return 30.0 * tau * tau * u * u, 60.0 * tau * u * (u - tau)


def circle_peaks(params: CircleParams) -> tuple[float, float]:
    """Return the peak tip speed (m/s) and acceleration (m/s^2) of the circle's motion."""
    duration = params.period * params.laps
    turn = 2.0 * math.pi * params.laps
    r = params.radius
    speed = r * turn * 1.875 / duration
    acceleration = 0.0
    for i in range(_SAMPLES):
        ds, dds = _quintic_rates(i / (_SAMPLES - 1))
        w = turn * ds / duration
        a = turn * dds / (duration * duration)
        acceleration = max(acceleration, r * math.hypot(a, w * w))
    return speed, acceleration


def sine_peaks(params: SineParams) -> tuple[float, float]:
    """Return the peak rate (rad/s) and acceleration (rad/s^2) of the sine command."""
    a = abs(params.amplitude)
    return a * params.omega, a * params.omega * params.omega


def check_circle(params: CircleParams, limits: MotionLimits) -> None:
    """
    Refuse a circle whose peak tip speed or acceleration exceeds ``limits``.

    :raises ValueError: with the peak, the limit and the smallest period that fits.
    """
    speed, acceleration = circle_peaks(params)
    if speed <= limits.speed and acceleration <= limits.acceleration:
        return
    # Speed scales with 1/T and acceleration (for a fixed number of laps) with 1/T^2.
    shortest = params.period * max(speed / limits.speed,
                                   math.sqrt(acceleration / limits.acceleration))
    what = (f'peak tip speed {speed:.3g} m/s above the limit {limits.speed:g} m/s'
            if speed > limits.speed else
            f'peak tip acceleration {acceleration:.3g} m/s^2 above the limit '
            f'{limits.acceleration:g} m/s^2')
    raise ValueError(f'the circle (radius {params.radius:g} m, period {params.period:g} s) is '
                     f'faster than the arm can follow: {what}; use a period of at least '
                     f'{shortest:.3g} s (or a smaller radius)')


def check_sine(params: SineParams, limits: MotionLimits) -> None:
    """
    Refuse a sine command whose peak rate or acceleration exceeds ``limits``.

    :raises ValueError: with the peak, the limit and the largest omega that fits.
    """
    rate, acceleration = sine_peaks(params)
    if rate <= limits.speed and acceleration <= limits.acceleration:
        return
    a = abs(params.amplitude)
    fastest = min(limits.speed / a, math.sqrt(limits.acceleration / a))
    what = (f'peak rate {rate:.3g} rad/s above the limit {limits.speed:g} rad/s'
            if rate > limits.speed else
            f'peak acceleration {acceleration:.3g} rad/s^2 above the limit '
            f'{limits.acceleration:g} rad/s^2')
    raise ValueError(f'the sine (amplitude {params.amplitude:g} rad, omega {params.omega:g} '
                     f'rad/s) is faster than the joint can follow: {what}; use omega of at '
                     f'most {fastest:.3g} rad/s (or a smaller amplitude)')
