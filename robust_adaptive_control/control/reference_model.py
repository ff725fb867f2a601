"""
Second-order reference model of the single-joint MRAC, integrated at the control rate.

Source: docs/theory.md section 2.1 and 3: ``thm'' + a1 thm' + a0 thm = b r(t)``, integrated by
classic RK4 over ``[t, t + dt]`` driven by the continuous command r (evaluated at t, t + dt/2
and t + dt), not by a held sample.
"""

from __future__ import annotations

from collections.abc import Callable

from robust_adaptive_control.control.base import finite
from robust_adaptive_control.control.base import positive

Command = Callable[[float], tuple]
"""``command(t)`` returns (r, r', r''); only r (rad) drives the model."""


class ReferenceModel:
    """
    The model state (thm, thm') with its own clock, in plain floats.

    The first :meth:`sample` anchors the clock at that time. After :meth:`advance` the state
    belongs to ``t + dt``; a later sample time ahead of the clock by more than dt/2 (missed
    control steps) is caught up in whole RK4 steps of dt; a sample time behind the clock
    (a restarted time source) re-anchors the clock and keeps the state.

    :param a0: stiffness a0 (1/s^2), > 0.
    :param a1: damping a1 (1/s), > 0.
    :param b: input gain b (1/s^2), > 0.
    :param dt: step (s), > 0.
    :param thm0: initial output (rad).
    :param thmd0: initial rate (rad/s).
    """

    def __init__(self, a0: float, a1: float, b: float, dt: float, thm0: float = 0.0,
                 thmd0: float = 0.0) -> None:
        self.dt = positive('dt', dt, 's')
        self.set_coefficients(a0, a1, b)
        self._x0 = (finite('thm0', thm0, 'rad'), finite('thmd0', thmd0, 'rad/s'))
        self.reset()

    def set_coefficients(self, a0: float, a1: float, b: float) -> None:
        """Change (a0, a1, b) from the next step on; the state is kept."""
        self.a0 = positive('a0', a0, '1/s^2')
        self.a1 = positive('a1', a1, '1/s')
        self.b = positive('b', b, '1/s^2')

    def reset(self) -> None:
        """Go back to the initial state; the next sample anchors the clock again."""
        self.thm, self.thmd = self._x0
        self.clock: float | None = None

    def sample(self, t: float, command: Command) -> tuple[float, float]:
        """
        Model state (thm, thm') at time t (rad, rad/s), catching up missed steps first.

        :param t: sample time (s).
        :param command: ``command(t) -> (r, r', r'')``.
        """
        if self.clock is None or t < self.clock - 0.5 * self.dt:
            self.clock = t
        while t - self.clock > 0.5 * self.dt:
            self.advance(self.clock, command(self.clock)[0], command)
        return self.thm, self.thmd

    def advance(self, t: float, r0: float, command: Command) -> None:
        """
        One RK4 step of the model over [t, t + dt].

        :param t: start of the step (s).
        :param r0: r(t), already evaluated by the caller (rad).
        :param command: ``command(t) -> (r, r', r'')`` for r(t + dt/2) and r(t + dt).
        """
        dt, a0, a1, b = self.dt, self.a0, self.a1, self.b
        h = 0.5 * dt
        r1 = command(t + h)[0]
        r2 = command(t + dt)[0]
        x, v = self.thm, self.thmd
        k1 = b * r0 - a1 * v - a0 * x
        v2 = v + h * k1
        k2 = b * r1 - a1 * v2 - a0 * (x + h * v)
        v3 = v + h * k2
        k3 = b * r1 - a1 * v3 - a0 * (x + h * v2)
        v4 = v + dt * k3
        k4 = b * r2 - a1 * v4 - a0 * (x + dt * v3)
        s = dt / 6.0
        self.thm = x + s * (v + 2.0 * v2 + 2.0 * v3 + v4)
        self.thmd = v + s * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self.clock = t + dt
