"""
Gain bounds that keep the sampled (discrete-time) laws stable at their control period dt.

Both laws shape a second-order error: the Cartesian law asks for ``e'' = -(K + Lambda) e' - K
Lambda e`` per axis, the MRAC makes the joint follow ``thm'' + a1 thm' + a0 thm = b r``. In
continuous time any positive gains are stable; sampled at dt they are not. The check here is
the sampled loop of that error as the controller runs it: a double integrator ``e'' = u`` held
over each step (zero-order hold), with the feedback ``u = -(a e' + b e)`` computed from the
state one step before (the realtime loop answers a state up to a period late). It is stable
when every eigenvalue of

    [[1, dt, dt^2 / 2],
     [0, 1,  dt      ],
     [-b, -a, 0      ]]      (state: e, e', the held u)

is inside the unit circle. A gain that fails it is refused with the bound in the reason: at
the default dt = 1 ms the sum ``a`` may reach about 850 1/s with K = Lambda (0.85 / dt, tested),
far above the defaults (20 1/s for the Cartesian law, 30 1/s for the MRAC).

Adaptation gains: each estimate is a forward-Euler integrator; with a unit regressor one
channel is ``x+ = (1 - dt gamma) x``, which must not overshoot, so ``dt gamma < 1``.
"""

from __future__ import annotations

import math

import numpy as np

# The spectral radius must stay below this. Slow poles sit just inside the unit circle (a
# continuous pole at -1.8 1/s is exp(-1.8 dt) = 0.9982 at 1 kHz), so the margin only covers
# round-off.
MARGIN = 1.0 - 1e-12


def sampled_error_radius(a: float, b: float, dt: float) -> float:
    """
    Spectral radius of the sampled error loop ``e'' = -(a e' + b e)``, one step of delay.

    :param a: damping term (1/s): K + Lambda per axis, or a1.
    :param b: stiffness term (1/s^2): K Lambda per axis, or a0.
    :param dt: control period (s).
    """
    m = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [-b, -a, 0.0]])
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def largest_stable_damping(b_per_a2: float, dt: float) -> float:
    """
    Return the largest ``a`` (1/s) with ``b = b_per_a2 a^2`` whose sampled loop is stable.

    For the Cartesian law with K = Lambda = g per axis, ``a = 2 g`` and ``b = g^2 = a^2 / 4``.
    """
    low, high = 0.0, 10.0 / dt
    for _ in range(60):
        mid = 0.5 * (low + high)
        if sampled_error_radius(mid, b_per_a2 * mid * mid, dt) < MARGIN:
            low = mid
        else:
            high = mid
    return low


def check_error_gains(what: str, a: float, b: float, dt: float) -> None:
    """
    Refuse error-loop gains whose sampled loop at ``dt`` is not stable.

    :param what: names the gains in the reason, e.g. ``'cartesian.k[0] + cartesian.lambda[0]'``.
    :raises ValueError: with the spectral radius and the bound.
    """
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f'{what}: the gains must be finite (got a = {a}, b = {b})')
    radius = sampled_error_radius(a, b, dt)
    if radius >= MARGIN:
        limit = largest_stable_damping(b / (a * a) if a > 0.0 else 0.25, dt)
        raise ValueError(
            f'{what} = {a:g} 1/s is too high for the control period dt = {dt:g} s: the sampled '
            f'error loop (one step of delay) is unstable (spectral radius {radius:.3f} >= 1); '
            f'with the same ratio of the gains keep it below {limit:.4g} 1/s')


def check_adaptation_gains(name: str, gammas: tuple[float, ...], dt: float) -> None:
    """
    Refuse adaptation gains with ``dt * gamma_i >= 1`` (a forward-Euler step that overshoots).

    :raises ValueError: naming the first gain and the bound ``1 / dt``.
    """
    for i, g in enumerate(gammas):
        if not dt * g < 1.0:
            raise ValueError(f'{name}[{i}] = {g:g} is too high for dt = {dt:g} s: dt * gamma '
                             f'must be below 1, so gamma below {1.0 / dt:g}')
