"""
Sinusoidal command r(t) = A sin(omega t) for the single-joint reference model.

Source: docs/theory.md section 2.1 and 4.2 (after Liu et al.: r = sin(0.05 pi t); omega is a
parameter, see theory 7.5). :func:`sine_reference` returns plain floats for the 1 kHz loop;
:func:`sine_samples` is the vectorised numpy version.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import cos
from math import isfinite
from math import pi
from math import sin

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SineParams:
    """
    Command r(t) = A sin(omega t).

    :param amplitude: A, in the unit of the command (rad for the joint reference), finite.
    :param omega: angular frequency omega (rad/s), finite and > 0.
    """

    amplitude: float = 1.0
    omega: float = 0.05 * pi

    def __post_init__(self) -> None:
        for name, unit in (('amplitude', 'rad'), ('omega', 'rad/s')):
            value = float(getattr(self, name))
            if not isfinite(value):
                raise ValueError(f'the sine {name} must be a finite number (got {value} {unit})')
            object.__setattr__(self, name, value)
        if self.omega <= 0.0:
            raise ValueError(f'the sine omega must be positive (got {self.omega} rad/s)')


def sine_reference(params: SineParams, t: float) -> tuple[float, float, float]:
    """
    Command and its first two time derivatives at time ``t``.

    :param params: amplitude and frequency.
    :param t: time (s).
    :return: ``(r, r', r'')`` with ``r = A sin(omega t)``, ``r' = A omega cos(omega t)``,
        ``r'' = -A omega^2 sin(omega t)``.
    """
    w = params.omega
    a = params.amplitude
    s, c = sin(w * t), cos(w * t)
    return a * s, a * w * c, -a * w * w * s


def sine_samples(params: SineParams, times: ArrayLike) -> tuple[Array, Array, Array]:
    """
    Vectorised :func:`sine_reference`.

    :param params: amplitude and frequency.
    :param times: sample times (s), shape (N,).
    :return: ``(R, Rd, Rdd)``, each shape (N,).
    """
    phase = params.omega * np.asarray(times, dtype=float)
    a, w = params.amplitude, params.omega
    return a * np.sin(phase), a * w * np.cos(phase), -a * w * w * np.sin(phase)
