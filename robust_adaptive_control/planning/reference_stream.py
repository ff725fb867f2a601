"""
Reference streams: sample a reference ahead of time, buffer the windows, interpolate between them.

A trajectory source publishes windows of samples ``(t_i, p_i, p_i', p_i'')`` (the ``reference``
topic); the controller merges them into a :class:`ReferenceBuffer` and evaluates the reference at
any time by quintic Hermite interpolation between the two bracketing samples. The quintic that
matches position, velocity and acceleration at both ends reproduces every polynomial of degree
<= 5 exactly; for a smooth reference its error is ``h^6 max|p^(6)| / 46080`` in position
(``h`` = spacing), i.e. round-off level for the circle and the sine at 10 ms spacing.

Everything here is plain Python floats: :meth:`ReferenceBuffer.evaluate` runs in the 1 kHz loop.
"""

from __future__ import annotations

from bisect import bisect_left
from bisect import bisect_right
from collections.abc import Callable
from collections.abc import Sequence
from enum import IntEnum
from math import isfinite
from typing import NamedTuple

from robust_adaptive_control.units import NS_PER_S

Point = tuple[float, ...]
Sample = tuple[Point, Point, Point]


# The reference topic's joint_names (team interface contract).
ARM_REFERENCE_NAMES = ('x', 'y')
"""``joint_names`` of the Cartesian tip reference (m, m/s, m/s^2 in the arm base frame)."""
JOINT_REFERENCE_NAMES = ('r',)
"""``joint_names`` of the MRAC reference input r(t) (rad, rad/s, rad/s^2)."""


class Window(NamedTuple):
    """
    Reference samples at increasing times; unpacks as ``(times, positions, velocities, accs)``.

    :param times: sample times t_i (s), strictly increasing.
    :param positions: one tuple of n floats per sample (rad or m).
    :param velocities: first derivatives, same layout (per s).
    :param accelerations: second derivatives, same layout (per s^2).
    """

    times: list[float]
    positions: list[Point]
    velocities: list[Point]
    accelerations: list[Point]


class Coverage(IntEnum):
    """Where a time lies relative to the buffered span ``[t_first, t_last]``."""

    BEFORE = -1
    INSIDE = 0
    AFTER = 1
    EMPTY = 2


def _as_point(value: float | Sequence[float]) -> Point:
    if isinstance(value, (int, float)):
        return (float(value),)
    return tuple(float(v) for v in value)


def sample_window(ref_fn: Callable[[float], tuple], t_start: float, horizon: float,
                  spacing: float) -> Window:
    """
    Sample a reference callable on ``t_start + k spacing`` for ``k = 0 .. round(horizon/spacing)``.

    ``t_start`` and ``spacing`` are rounded to whole nanoseconds first, so every sample time is a
    whole number of nanoseconds and survives a ROS ``Time``/``Duration`` round trip unchanged.
    Align ``t_start`` to a multiple of ``spacing`` so that samples fall on the instants where a
    piecewise reference switches (the circle's start and end), which keeps the interpolation exact.

    :param ref_fn: ``ref(t) -> (pos, vel, acc)``; each entry a float (joint reference r, rad)
        or a sequence of floats (tip position, m).
    :param t_start: time of the first sample (s).
    :param horizon: time span covered after ``t_start`` (s), >= 0.
    :param spacing: time between samples (s), > 0.
    :return: the :class:`Window` of ``round(horizon / spacing) + 1`` samples.
    """
    for name, value in (('t_start', t_start), ('horizon', horizon), ('spacing', spacing)):
        if not isfinite(value):
            raise ValueError(f'{name} must be a finite number of seconds (got {value})')
    if spacing <= 0.0:
        raise ValueError(f'spacing must be positive (got {spacing} s)')
    if horizon < 0.0:
        raise ValueError(f'horizon must be zero or positive (got {horizon} s)')
    start_ns = round(t_start * NS_PER_S)
    step_ns = max(1, round(spacing * NS_PER_S))
    count = round(horizon / spacing) + 1
    times = [(start_ns + k * step_ns) / NS_PER_S for k in range(count)]
    window = Window(times, [], [], [])
    for t in times:
        pos, vel, acc = ref_fn(t)
        window.positions.append(_as_point(pos))
        window.velocities.append(_as_point(vel))
        window.accelerations.append(_as_point(acc))
    return window


def hermite_coefficients(h: float, p0: Point, v0: Point, a0: Point, p1: Point, v1: Point,
                         a1: Point) -> tuple[Point, ...]:
    """
    Power-basis coefficients of the quintic Hermite polynomial on one interval.

    With ``s = (t - t0) / h`` in [0, 1] and ``dp = p1 - p0``:
    ``p(s) = c0 + c1 s + c2 s^2 + c3 s^3 + c4 s^4 + c5 s^5``,
    ``c0 = p0, c1 = h v0, c2 = h^2 a0 / 2``,
    ``c3 = 10 dp - 6 h v0 - 4 h v1 - 1.5 h^2 a0 + 0.5 h^2 a1``,
    ``c4 = -15 dp + 8 h v0 + 7 h v1 + 1.5 h^2 a0 - h^2 a1``,
    ``c5 = 6 dp - 3 h v0 - 3 h v1 - 0.5 h^2 a0 + 0.5 h^2 a1``
    (the standard quintic Hermite basis expanded in powers of s).

    :param h: interval length t1 - t0 (s), > 0.
    :return: ``(c0, c1, c2, c3, c4, c5)``, each a tuple with one value per component.
    """
    hh = h * h
    c3, c4, c5 = [], [], []
    for x0, dx0, ddx0, x1, dx1, ddx1 in zip(p0, v0, a0, p1, v1, a1, strict=True):
        dp = x1 - x0
        hv0, hv1, ha0, ha1 = h * dx0, h * dx1, hh * ddx0, hh * ddx1
        c3.append(10.0 * dp - 6.0 * hv0 - 4.0 * hv1 - 1.5 * ha0 + 0.5 * ha1)
        c4.append(-15.0 * dp + 8.0 * hv0 + 7.0 * hv1 + 1.5 * ha0 - ha1)
        c5.append(6.0 * dp - 3.0 * hv0 - 3.0 * hv1 - 0.5 * ha0 + 0.5 * ha1)
    return (p0, tuple(h * x for x in v0), tuple(0.5 * hh * x for x in a0), tuple(c3),
            tuple(c4), tuple(c5))


class ReferenceBuffer:
    """
    Merged reference windows, evaluated at any time inside their span.

    A newer window supersedes the buffered samples from its first time on (earlier samples
    stay). Between two samples the reference is the quintic Hermite polynomial through both
    samples' position, velocity and acceleration; the coefficients of the last interval used are
    cached, so repeated evaluations inside one interval (1 kHz against 100 Hz samples) cost a few
    multiplications.

    :param dimension: number of components per sample (2 for the tip (x, y), 1 for r).
    """

    def __init__(self, dimension: int) -> None:
        if dimension < 1:
            raise ValueError(f'a reference needs at least one component (got {dimension})')
        self.dimension = dimension
        self._times: list[float] = []
        self._pos: list[Point] = []
        self._vel: list[Point] = []
        self._acc: list[Point] = []
        self._cached = (0.0, 0.0, 0.0, ())  # t0, t1, 1/h, coefficients
        self._range = range(dimension)

    def __len__(self) -> int:
        return len(self._times)

    @property
    def span(self) -> tuple[float, float] | None:
        """``(t_first, t_last)`` of the buffered samples (s), or None when empty."""
        return (self._times[0], self._times[-1]) if self._times else None

    def clear(self) -> None:
        """Drop every sample."""
        self._times, self._pos, self._vel, self._acc = [], [], [], []
        self._cached = (0.0, 0.0, 0.0, ())

    def merge(self, window: Window | tuple) -> None:
        """
        Add a window; it replaces the buffered samples at and after its first time.

        :param window: ``(times, positions, velocities, accelerations)`` as from
            :func:`sample_window`; times strictly increasing, every value finite, each point with
            ``dimension`` components.
        :raises ValueError: with a sentence naming the defect; the buffer is then unchanged.
        """
        times, pos, vel, acc = self._validated(window)
        if not times:
            return
        cut = bisect_left(self._times, times[0])
        del self._times[cut:], self._pos[cut:], self._vel[cut:], self._acc[cut:]
        self._times.extend(times)
        self._pos.extend(pos)
        self._vel.extend(vel)
        self._acc.extend(acc)
        self._cached = (0.0, 0.0, 0.0, ())

    def _validated(self, window: Window | tuple) -> Window:
        times, pos, vel, acc = window
        times = [float(t) for t in times]
        count = len(times)
        columns = []
        for name, values in zip(('positions', 'velocities', 'accelerations'), (pos, vel, acc),
                                strict=True):
            if len(values) != count:
                raise ValueError(f'the window has {count} times but {len(values)} {name}')
            points = [p if type(p) is tuple else _as_point(p) for p in values]
            if set(map(len, points)) - {self.dimension}:
                i = next(i for i, p in enumerate(points) if len(p) != self.dimension)
                raise ValueError(f'{name}[{i}] has {len(points[i])} components; the reference '
                                 f'has {self.dimension}')
            if not isfinite(sum(map(sum, points))):  # one NaN or inf spoils the sum
                i = next(i for i, p in enumerate(points) if not all(map(isfinite, p)))
                raise ValueError(f'{name}[{i}] is not finite: {points[i]}')
            columns.append(points)
        if not isfinite(sum(times)):
            i = next(i for i, t in enumerate(times) if not isfinite(t))
            raise ValueError(f'time {i} of the window is not finite ({times[i]} s)')
        for i in range(1, count):
            if times[i] <= times[i - 1]:
                raise ValueError(f'window times must increase strictly (time {i} is '
                                 f'{times[i]} s, after {times[i - 1]} s)')
        return Window(times, *columns)

    def prune(self, t_keep: float) -> None:
        """
        Drop samples that no evaluation at or after ``t_keep`` (s) can need.

        The last sample at or before ``t_keep`` stays, so ``t_keep`` remains covered.
        """
        cut = bisect_right(self._times, t_keep) - 1
        if cut > 0:
            del self._times[:cut], self._pos[:cut], self._vel[:cut], self._acc[:cut]

    def coverage(self, t: float) -> Coverage:
        """Whether ``t`` (s) lies before, inside (ends included) or after the buffered span."""
        times = self._times
        if not times:
            return Coverage.EMPTY
        if t < times[0]:
            return Coverage.BEFORE
        if t > times[-1]:
            return Coverage.AFTER
        return Coverage.INSIDE

    def covers(self, t_from: float, t_to: float) -> bool:
        """Tell whether the whole interval ``[t_from, t_to]`` (s) lies inside the buffered span."""
        times = self._times
        return bool(times) and times[0] <= t_from and t_to <= times[-1]

    def nearest(self, t: float) -> Sample:
        """
        Return the buffered sample nearest to ``t`` (s) in time, as ``(pos, vel, acc)`` tuples.

        :raises IndexError: when the buffer is empty.
        """
        times = self._times
        i = bisect_left(times, t)
        if i == len(times) or (i > 0 and t - times[i - 1] <= times[i] - t):
            i -= 1
        return self._pos[i], self._vel[i], self._acc[i]

    def _coefficients(self, t: float) -> tuple[float, float, tuple[Point, ...]]:
        t0, t1, inv_h, coeffs = self._cached
        if coeffs and t0 <= t <= t1:
            return t0, inv_h, coeffs
        times = self._times
        if not times or t < times[0] or t > times[-1]:
            raise ValueError(f'the reference does not cover t = {t} s (span {self.span})')
        i = min(bisect_right(times, t), len(times) - 1)
        if i == 0:  # a single sample, t equals its time: the sample itself
            zero = (0.0,) * self.dimension
            half_acc = tuple(0.5 * a for a in self._acc[0])
            return times[0], 1.0, (self._pos[0], self._vel[0], half_acc, zero, zero, zero)
        t0, t1 = times[i - 1], times[i]
        h = t1 - t0
        coeffs = hermite_coefficients(h, self._pos[i - 1], self._vel[i - 1], self._acc[i - 1],
                                      self._pos[i], self._vel[i], self._acc[i])
        self._cached = (t0, t1, 1.0 / h, coeffs)
        return t0, 1.0 / h, coeffs

    def evaluate(self, t: float) -> Sample:
        """
        Interpolate position, velocity and acceleration at ``t`` (s) (quintic Hermite).

        :param t: time inside the buffered span (s).
        :return: ``(pos, vel, acc)``, tuples of ``dimension`` floats.
        :raises ValueError: when ``t`` is outside the buffered span.
        """
        t0, inv_h, (c0, c1, c2, c3, c4, c5) = self._coefficients(t)
        s = (t - t0) * inv_h
        pos, vel, acc = [], [], []
        for j in self._range:
            b1, b2, b3, b4, b5 = c1[j], c2[j], c3[j], c4[j], c5[j]
            pos.append(c0[j] + s * (b1 + s * (b2 + s * (b3 + s * (b4 + s * b5)))))
            vel.append((b1 + s * (2.0 * b2 + s * (3.0 * b3 + s * (4.0 * b4 + s * 5.0 * b5))))
                       * inv_h)
            acc.append((2.0 * b2 + s * (6.0 * b3 + s * (12.0 * b4 + s * 20.0 * b5)))
                       * inv_h * inv_h)
        return tuple(pos), tuple(vel), tuple(acc)

    def evaluate_scalar(self, t: float) -> tuple[float, float, float]:
        """
        :meth:`evaluate` for a one-component reference, as plain floats ``(r, r', r'')``.

        This is the form the joint (MRAC) laws take.
        """
        t0, inv_h, (c0, c1, c2, c3, c4, c5) = self._coefficients(t)
        s = (t - t0) * inv_h
        b1, b2, b3, b4, b5 = c1[0], c2[0], c3[0], c4[0], c5[0]
        return (c0[0] + s * (b1 + s * (b2 + s * (b3 + s * (b4 + s * b5)))),
                (b1 + s * (2.0 * b2 + s * (3.0 * b3 + s * (4.0 * b4 + s * 5.0 * b5)))) * inv_h,
                (2.0 * b2 + s * (6.0 * b3 + s * (12.0 * b4 + s * 20.0 * b5))) * inv_h * inv_h)
