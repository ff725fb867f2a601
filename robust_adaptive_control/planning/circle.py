"""
Circular task-space reference with rest-to-rest quintic timing, and smooth reference switching.

Source: docs/theory.md section 1.6 (after Shin & Lee: circle of radius R about c, "once"; the
quintic timing is our [choice]). A reference is any callable ``ref(t) -> (p, pd, pdd)`` that
returns three 2-tuples of plain floats (m, m/s, m/s^2); :func:`circle_reference` and the
callables built here are cheap enough for a 1 kHz loop, and :func:`circle_samples` is the
vectorised numpy oracle.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence
from dataclasses import dataclass
from math import cos
from math import isfinite
from math import pi
from math import sin
from numbers import Real

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

Vec2 = tuple[float, float]
RefSample = tuple[Vec2, Vec2, Vec2]
Reference = Callable[[float], RefSample]
Array = NDArray[np.float64]

_TWO_PI = 2.0 * pi
_INVERSE_ITERATIONS = 60  # bisection halvings: 2^-60 of the unit interval, below round-off


def _finite(value: float, name: str, unit: str) -> float:
    value = float(value)
    if not isfinite(value):
        raise ValueError(f'{name} must be a finite number (got {value} {unit})')
    return value


@dataclass(frozen=True)
class CircleParams:
    """
    Desired circle of theory 1.6, traversed ``laps`` times, rest to rest.

    :param center: circle centre c (x, y) (m).
    :param radius: circle radius R (m), > 0.
    :param period: time per lap T (s), > 0; the whole motion lasts ``laps * period``.
    :param phase: start angle phi_0 (rad) of the tip on the circle, measured at c.
    :param laps: number of laps, an integer >= 1.
    """

    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.2
    period: float = 5.0
    phase: float = 0.0
    laps: int = 1

    def __post_init__(self) -> None:
        center = tuple(self.center)
        if len(center) != 2:
            raise ValueError(f'center must have two coordinates (x, y) (got {len(center)})')
        object.__setattr__(self, 'center', (_finite(center[0], 'center x', 'm'),
                                            _finite(center[1], 'center y', 'm')))
        for name, unit in (('radius', 'm'), ('period', 's')):
            value = _finite(getattr(self, name), name, unit)
            if value <= 0.0:
                raise ValueError(f'the circle {name} must be positive (got {value} {unit})')
            object.__setattr__(self, name, value)
        object.__setattr__(self, 'phase', _finite(self.phase, 'phase', 'rad'))
        object.__setattr__(self, 'laps', _laps(self.laps))


def _laps(laps: object) -> int:
    if isinstance(laps, bool) or not isinstance(laps, Real) or not isfinite(laps) \
            or laps != int(laps):
        raise ValueError(f'laps must be a whole number of laps (got {laps!r})')
    if laps < 1:
        raise ValueError(f'laps must be at least 1 (got {int(laps)})')
    return int(laps)


def circle_duration(params: CircleParams) -> float:
    """Duration of the whole motion, ``laps * period`` (s)."""
    return params.laps * params.period


def quintic(tau: float) -> tuple[float, float, float]:
    """
    Rest-to-rest quintic ``sigma = 10 tau^3 - 15 tau^4 + 6 tau^5`` and its tau-derivatives.

    :param tau: normalised time; clipped to [0, 1], so the derivatives vanish outside.
    :return: ``(sigma, dsigma/dtau, d2sigma/dtau2)``.
    """
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    u = 1.0 - tau
    return (tau * tau * tau * (10.0 + tau * (6.0 * tau - 15.0)), 30.0 * tau * tau * u * u,
            60.0 * tau * u * (u - tau))


def circle_reference(params: CircleParams, t: float) -> RefSample:
    """
    Desired tip position, velocity and acceleration on the circle at time ``t`` (theory 1.6).

    ``phi = phi_0 + 2 pi laps sigma(t / (laps T))``, ``p = c + R e(phi)``,
    ``p' = R phi' n(phi)``, ``p'' = R phi'' n(phi) - R phi'^2 e(phi)``. Before 0 and after the
    end the tip rests at the start point (zero velocity and acceleration).

    :param params: circle geometry and timing.
    :param t: time since the start of the motion (s).
    :return: ``(p, pd, pdd)``: 2-tuples of floats (m, m/s, m/s^2).
    """
    duration = params.period * params.laps
    sig, dsig, ddsig = quintic(t / duration)
    turn = _TWO_PI * params.laps
    phi = params.phase + turn * sig
    w = turn * dsig / duration
    a = turn * ddsig / (duration * duration)
    r = params.radius
    ce, se = cos(phi), sin(phi)
    cx, cy = params.center
    rw2 = r * w * w
    return ((cx + r * ce, cy + r * se), (-r * w * se, r * w * ce),
            (-r * a * se - rw2 * ce, r * a * ce - rw2 * se))


def circle_samples(params: CircleParams, times: ArrayLike) -> tuple[Array, Array, Array]:
    """
    Vectorised :func:`circle_reference` (numpy test oracle and plotting helper).

    :param params: circle geometry and timing.
    :param times: sample times (s), shape (N,).
    :return: ``(P, Pd, Pdd)``, each shape (N, 2) (m, m/s, m/s^2).
    """
    duration = circle_duration(params)
    tau = np.clip(np.asarray(times, dtype=float) / duration, 0.0, 1.0)
    turn = _TWO_PI * params.laps
    phi = params.phase + turn * (10.0 * tau**3 - 15.0 * tau**4 + 6.0 * tau**5)
    w = turn * (30.0 * tau**2 - 60.0 * tau**3 + 30.0 * tau**4) / duration
    a = turn * (60.0 * tau - 180.0 * tau**2 + 120.0 * tau**3) / duration**2
    e = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    n = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    r = params.radius
    pos = np.asarray(params.center) + r * e
    vel = (r * w)[:, None] * n
    acc = (r * a)[:, None] * n - (r * w * w)[:, None] * e
    return pos, vel, acc


def _quintic_inverse(s: Array) -> Array:
    """Invert sigma: tau in [0, 1] with sigma(tau) = s (vectorised bisection; sigma rises)."""
    lo, hi = np.zeros_like(s), np.ones_like(s)
    for _ in range(_INVERSE_ITERATIONS):
        mid = 0.5 * (lo + hi)
        below = 10.0 * mid**3 - 15.0 * mid**4 + 6.0 * mid**5 < s
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def circle_path_samples(params: CircleParams, samples: int = 720) -> tuple[Array, Array]:
    """
    Points evenly spaced in angle around one lap, with the time the reference passes each.

    Later laps retrace the same points, so the first lap is the whole geometry, and the first
    sample (in time order) that fails a check is among these.

    :param params: circle geometry and timing.
    :param samples: number of points on the lap, >= 3.
    :return: ``(times, points)``: shapes (samples,) (s) and (samples, 2) (m), in time order.
    """
    if samples < 3:
        raise ValueError(f'a circle needs at least 3 samples (got {samples})')
    k = np.arange(samples, dtype=float)
    phi = params.phase + _TWO_PI * k / samples
    times = circle_duration(params) * _quintic_inverse(k / (samples * params.laps))
    times[0] = 0.0  # exact start (bisection would leave 2^-60)
    points = np.asarray(params.center) + params.radius * np.stack([np.cos(phi), np.sin(phi)], 1)
    return times, points


def make_circle_reference(params: CircleParams, t_start: float = 0.0) -> Reference:
    """
    Make the circle a reference callable whose motion starts at ``t_start`` (s).

    :param params: circle geometry and timing.
    :param t_start: time at which the motion starts (s); before it the tip rests at p_d(0).
    :return: ``ref(t) -> (p, pd, pdd)``.
    """
    t_start = _finite(t_start, 't_start', 's')

    def ref(t: float) -> RefSample:
        return circle_reference(params, t - t_start)

    return ref


def hold(point: Sequence[float]) -> Reference:
    """
    Make a reference that rests at ``point`` (m) for all time (zero velocity, acceleration).

    :param point: (x, y) (m).
    :return: ``ref(t) -> (p, (0, 0), (0, 0))``.
    """
    p = (_finite(point[0], 'point x', 'm'), _finite(point[1], 'point y', 'm'))
    zero = (0.0, 0.0)

    def ref(t: float) -> RefSample:
        return p, zero, zero

    return ref


def blend(old: Reference, new: Reference, t_switch: float, t_blend: float) -> Reference:
    """
    Switch from one reference to another over ``t_blend`` seconds without a jump.

    With the quintic weight ``w = sigma((t - t_switch) / t_blend)`` the result is
    ``p = (1 - w) p_old + w p_new``; its derivatives follow the product rule
    (``p' = (1 - w) p_old' + w p_new' + w' (p_new - p_old)`` and likewise for ``p''``). Since
    ``w, w', w''`` are 0 at the switch and ``w = 1, w' = w'' = 0`` at its end, position,
    velocity and acceleration are continuous: it is ``old`` before ``t_switch`` and ``new``
    after ``t_switch + t_blend``.

    :param old: reference in use until ``t_switch``.
    :param new: reference in use from ``t_switch + t_blend`` (evaluated at absolute time, so
        build it with its own start time, e.g. ``make_circle_reference(params, t_switch)``).
    :param t_switch: start of the transition (s).
    :param t_blend: length of the transition (s), > 0.
    :return: ``ref(t) -> (p, pd, pdd)``.
    """
    t_switch = _finite(t_switch, 't_switch', 's')
    t_blend = _finite(t_blend, 't_blend', 's')
    if t_blend <= 0.0:
        raise ValueError(f't_blend must be positive (got {t_blend} s)')
    t_end = t_switch + t_blend

    def ref(t: float) -> RefSample:
        if t <= t_switch:
            return old(t)
        if t >= t_end:
            return new(t)
        w, dw, ddw = quintic((t - t_switch) / t_blend)
        dw /= t_blend
        ddw /= t_blend * t_blend
        (p0x, p0y), (v0x, v0y), (a0x, a0y) = old(t)
        (p1x, p1y), (v1x, v1y), (a1x, a1y) = new(t)
        dpx, dpy, dvx, dvy = p1x - p0x, p1y - p0y, v1x - v0x, v1y - v0y
        return ((p0x + w * dpx, p0y + w * dpy),
                (v0x + w * dvx + dw * dpx, v0y + w * dvy + dw * dpy),
                (a0x + w * (a1x - a0x) + 2.0 * dw * dvx + ddw * dpx,
                 a0y + w * (a1y - a0y) + 2.0 * dw * dvy + ddw * dpy))

    return ref


def reference_samples(ref: Reference, times: ArrayLike) -> tuple[Array, Array, Array]:
    """
    Evaluate any reference callable at many times (for plots and path checks of a blend).

    :param ref: ``ref(t) -> (p, pd, pdd)``.
    :param times: sample times (s), shape (N,).
    :return: ``(P, Pd, Pdd)``, each shape (N, 2).
    """
    values = np.array([ref(float(t)) for t in np.asarray(times, dtype=float)], dtype=float)
    values = values.reshape(-1, 3, 2)
    return values[:, 0], values[:, 1], values[:, 2]
