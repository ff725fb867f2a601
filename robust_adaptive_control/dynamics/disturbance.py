"""Seeded, piecewise-constant, bounded disturbance (docs/theory.md section 3)."""

from __future__ import annotations

import math

import numpy as np


class PiecewiseConstantDisturbance:
    """
    A new i.i.d. uniform sample in [-d_max, d_max] per channel every ``hold`` seconds.

    Samples come from ``numpy.random.default_rng(seed)``, one vector of length ``n`` per hold
    interval, drawn in order, so a given seed always gives the same sequence whatever the
    query pattern.

    :param n: number of channels (3 for the arm, 1 for the joint).
    :param d_max: bound (N m), >= 0; 0 gives zeros.
    :param seed: generator seed.
    :param hold: hold interval (s), > 0.
    """

    def __init__(self, n: int, d_max: float, seed: int = 0, hold: float = 0.01) -> None:
        if n < 1:
            raise ValueError(f'a disturbance needs at least one channel (got {n})')
        if not math.isfinite(d_max) or d_max < 0.0:
            raise ValueError(f'd_max must be a finite, non-negative torque (got {d_max} N m)')
        if not math.isfinite(hold) or hold <= 0.0:
            raise ValueError(f'the hold interval must be positive (got {hold} s)')
        self.n, self.d_max, self.seed, self.hold = n, float(d_max), int(seed), float(hold)
        self.reset()

    def reset(self) -> None:
        """Start the sequence again from its seed."""
        self._rng = np.random.default_rng(self.seed)
        self._samples: list[tuple[float, ...]] = []

    def interval(self, t: float) -> int:
        """Index of the hold interval that contains time t (s), robust to round-off."""
        return max(0, int(math.floor(t / self.hold + 1e-9)))

    def at(self, t: float) -> tuple[float, ...]:
        """Disturbance vector held over the interval that contains t (N m)."""
        if self.d_max == 0.0:
            return (0.0,) * self.n
        k = self.interval(t)
        while len(self._samples) <= k:
            draw = self._rng.uniform(-self.d_max, self.d_max, self.n)
            self._samples.append(tuple(float(v) for v in draw))
        return self._samples[k]
