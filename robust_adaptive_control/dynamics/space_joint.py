"""
Single space-manipulator joint with unknown friction (docs/theory.md section 2.1, [LLHM]).

Plant: ``th'' + alpha1 th' + alpha0 th = beta (u - f(th') + d)`` with the friction
``f(w) = f_v w + f_c sgn(w)``, ``sgn(0) = 0``. Friction is evaluated inside every RK4 stage from
that stage's velocity (theory 3); the input u and disturbance d are held over the step.
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import replace
import math

from robust_adaptive_control.dynamics.ranges import check_ranges
from robust_adaptive_control.dynamics.ranges import JOINT_RANGES


@dataclass(frozen=True)
class SpaceJointParams:
    """
    Physical data of the joint.

    :param alpha0: elastic coefficient per unit inertia (1/s^2), >= 0.
    :param alpha1: viscous coefficient per unit inertia (1/s), >= 0.
    :param beta: input gain, 1/inertia (1/(kg m^2)), > 0.
    :param f_v: viscous friction (N m s/rad), >= 0.
    :param f_c: Coulomb friction (N m), >= 0.
    """

    alpha0: float = 0.5
    alpha1: float = 0.7
    beta: float = 70.0
    f_v: float = 1.6
    f_c: float = 0.5

    def __post_init__(self) -> None:
        for name in ('alpha0', 'alpha1', 'beta', 'f_v', 'f_c'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'{name} must be a finite number (got {value!r})')
            object.__setattr__(self, name, float(value))
        if self.beta <= 0.0:
            raise ValueError(f'beta (1/inertia) must be positive (got {self.beta})')
        for name in ('alpha0', 'alpha1', 'f_v', 'f_c'):
            if getattr(self, name) < 0.0:
                raise ValueError(f'{name} must be non-negative (got {getattr(self, name)})')
        check_ranges({name: getattr(self, name) for name in JOINT_RANGES}, JOINT_RANGES, 'joint')

    def scaled(self, alpha_friction: float, beta: float) -> SpaceJointParams:
        """Copy with alpha0, alpha1, f_v, f_c scaled by one factor and beta by another."""
        return replace(self, alpha0=self.alpha0 * alpha_friction,
                       alpha1=self.alpha1 * alpha_friction, f_v=self.f_v * alpha_friction,
                       f_c=self.f_c * alpha_friction, beta=self.beta * beta)


def sgn(x: float) -> float:
    """Return the sign of x (0 at x = 0)."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def friction(params: SpaceJointParams, w: float) -> float:
    """f(w) = f_v w + f_c sgn(w) (N m)."""
    return params.f_v * w + params.f_c * sgn(w)


def acceleration(params: SpaceJointParams, th: float, w: float, u: float, d: float = 0.0) -> float:
    """Angular acceleration th'' (rad/s^2) at angle th, rate w, torque u and disturbance d."""
    return -params.alpha1 * w - params.alpha0 * th + params.beta * (u - friction(params, w) + d)


def rk4_step(params: SpaceJointParams, th: float, w: float, u: float, d: float,
             dt: float) -> tuple[float, float]:
    """One classic RK4 step with u and d held and friction re-evaluated per stage."""
    h = 0.5 * dt
    a1 = acceleration(params, th, w, u, d)
    v2 = w + h * a1
    a2 = acceleration(params, th + h * w, v2, u, d)
    v3 = w + h * a2
    a3 = acceleration(params, th + h * v2, v3, u, d)
    v4 = w + dt * a3
    a4 = acceleration(params, th + dt * v3, v4, u, d)
    s = dt / 6.0
    return th + s * (w + 2.0 * v2 + 2.0 * v3 + v4), w + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


def ideal_gains(params: SpaceJointParams, a0: float, a1: float, b: float) -> tuple[float, ...]:
    """k* = (b / beta, (alpha0 - a0) / beta, (alpha1 - a1) / beta) of theory 2.2."""
    beta = params.beta
    return (b / beta, (params.alpha0 - a0) / beta, (params.alpha1 - a1) / beta)
