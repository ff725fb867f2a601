"""Model-agnostic fixed-step integrators with the input held over the step (theory 3)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
RHS = Callable[[float, Array, Any, Any], Array]


def rk4_step(f: RHS, t: float, x: Array, u: Any, dt: float, params: Any = None) -> Array:
    """
    One classic Runge-Kutta 4 step of x' = f(t, x, u, params) with u held (zero-order hold).

    :param f: right-hand side in the ``f(t, x, u, params)`` order of python-control's nlsys.
    :param t: time at the start of the step (s).
    :param x: state at t, shape (k,).
    :param u: input held constant over [t, t + dt).
    :param dt: step (s), > 0.
    :return: state at t + dt, shape (k,).
    """
    x = np.asarray(x, dtype=float)
    k1 = f(t, x, u, params)
    k2 = f(t + 0.5 * dt, x + 0.5 * dt * k1, u, params)
    k3 = f(t + 0.5 * dt, x + 0.5 * dt * k2, u, params)
    k4 = f(t + dt, x + dt * k3, u, params)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def euler_step(x: Array, xdot: Array, dt: float) -> Array:
    """Forward Euler update x + dt x' (used for the adaptive estimates, theory 3)."""
    return np.asarray(x, dtype=float) + dt * np.asarray(xdot, dtype=float)
