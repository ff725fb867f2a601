"""
Robust model-reference adaptive control of a single space-manipulator joint.

Source: docs/theory.md sections 2.2-2.3 (after Liu, Li, Hu, Ma, "An exponentially convergent
adaptive robust based space manipulator noise control method"), error convention
``e = th - thm``:

    u    = k0 r + k1 th + k2 th' + v,        v = -F_max sat(ehat / Phi)  (Phi = 0: sgn)
    ehat = B^T P x = p12 e + p22 e',         A^T P + P A = -Q,  A = [[0, 1], [-a0, -a1]]
    k_i' = -gamma_i ehat omega_i,            omega = (r, th, th')

The reference model ``thm'' + a1 thm' + a0 thm = b r`` is integrated inside the law
(:class:`.ReferenceModel`). P is solved from the Lyapunov equation whenever the gains change.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from robust_adaptive_control.control.base import clip
from robust_adaptive_control.control.base import finite
from robust_adaptive_control.control.base import non_negative
from robust_adaptive_control.control.base import optional_vector
from robust_adaptive_control.control.base import positive
from robust_adaptive_control.control.base import Reference
from robust_adaptive_control.control.base import StepResult
from robust_adaptive_control.control.base import updated
from robust_adaptive_control.control.base import vector
from robust_adaptive_control.control.reference_model import ReferenceModel
from robust_adaptive_control.control.stability import check_adaptation_gains
from robust_adaptive_control.control.stability import check_error_gains
from scipy.linalg import solve_continuous_lyapunov

SIGNAL_NAMES = ('e', 'ed', 'ehat', 'thm', 'thm_d', 'r', 'v', 'k0', 'k1', 'k2', 'u_raw',
                'saturated')


@dataclass(frozen=True)
class MracGains:
    """
    Gains and options of the robust MRAC (theory 2.3, defaults of theory 4.2).

    :param a0: reference-model stiffness (1/s^2), > 0.
    :param a1: reference-model damping (1/s), > 0.
    :param b: reference-model input gain (1/s^2), > 0.
    :param q: Lyapunov weight Q = [[q11, q12], [q12, q22]] as (q11, q12, q22), positive definite.
    :param gamma: adaptation gains (gamma0, gamma1, gamma2), > 0.
    :param f_max: robust-term amplitude F_max (N m), >= 0, at most ``torque_limit``.
    :param phi: boundary layer Phi of sat(ehat / Phi) (units of ehat), >= 0; 0 means sgn.
    :param adaptation: False holds the gains k at their current (initial) values.
    :param robust: False turns the robust term off (v = 0).
    :param k_bound: optional bounds |k_i| <= k_bound_i (units of k_i), None for none.
    :param torque_limit: optional saturation |u| <= limit (N m), None for none.
    """

    a0: float = 50.0
    a1: float = 30.0
    b: float = 150.0
    q: tuple[float, float, float] = (40.0, 0.0, 40.0)
    gamma: tuple[float, ...] = (1.5, 1.5, 1.5)
    f_max: float = 3.0
    phi: float = 0.3
    adaptation: bool = True
    robust: bool = True
    k_bound: tuple[float, ...] | None = None
    torque_limit: float | None = None

    def __post_init__(self) -> None:
        fix = object.__setattr__
        fix(self, 'a0', positive('a0', self.a0, '1/s^2'))
        fix(self, 'a1', positive('a1', self.a1, '1/s'))
        fix(self, 'b', positive('b', self.b, '1/s^2'))
        q11, q12, q22 = vector('Q', self.q, 3, finite)
        if q11 <= 0.0 or q11 * q22 - q12 * q12 <= 0.0:
            raise ValueError(f'Q = [[q11, q12], [q12, q22]] must be positive definite '
                             f'(got q11 = {q11}, q12 = {q12}, q22 = {q22})')
        fix(self, 'q', (q11, q12, q22))
        fix(self, 'gamma', vector('gamma', self.gamma, 3, positive))
        fix(self, 'f_max', non_negative('F_max', self.f_max, 'N m'))
        fix(self, 'phi', non_negative('Phi', self.phi))
        fix(self, 'adaptation', bool(self.adaptation))
        fix(self, 'robust', bool(self.robust))
        fix(self, 'k_bound', optional_vector('k_bound', self.k_bound, 3))
        if self.torque_limit is not None:
            fix(self, 'torque_limit', positive('torque_limit', self.torque_limit, 'N m'))
            if self.f_max > self.torque_limit:
                raise ValueError(
                    f'F_max ({self.f_max:g} N m) exceeds the torque limit ({self.torque_limit:g} '
                    f'N m): the robust term alone would drive the actuator into saturation; use '
                    f'at most {self.torque_limit:g} N m')


@dataclass(frozen=True)
class MracState:
    """
    Adaptive gains of the MRAC.

    :param k: (k0, k1, k2): feedforward on r (N m/rad), feedback on th (N m/rad) and on th'
        (N m s/rad).
    """

    k: tuple[float, ...] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'k', vector('k', self.k, 3, finite))


def lyapunov_matrix(a0: float, a1: float, q: Sequence[float]) -> np.ndarray:
    """
    P solving A^T P + P A = -Q for A = [[0, 1], [-a0, -a1]] (theory 2.2).

    :param a0: reference-model stiffness (1/s^2).
    :param a1: reference-model damping (1/s).
    :param q: (q11, q12, q22) of the symmetric Q.
    :return: P, shape (2, 2), symmetric positive definite.
    """
    a = np.array([[0.0, 1.0], [-a0, -a1]])
    q_mat = np.array([[q[0], q[1]], [q[1], q[2]]])
    p = solve_continuous_lyapunov(a.T, -q_mat)
    return 0.5 * (p + p.T)


def sat(z: float) -> float:
    """min(1, max(-1, z))."""
    return 1.0 if z > 1.0 else (-1.0 if z < -1.0 else z)


class MracLaw:
    """
    Robust MRAC of theory 2.3 in plain floats.

    :param gains: :class:`MracGains` or a mapping of its fields; defaults of theory 4.2.
    :param dt: control period (s): Euler step of the gains and RK4 step of the reference model.
    :param estimates: initial gains k(0) (also restored by :meth:`reset`); zeros if None.
    :param thm0: initial reference-model output (rad).
    :param thmd0: initial reference-model rate (rad/s).
    """

    name = 'mrac'
    n_commands = 1
    signal_names = SIGNAL_NAMES

    def __init__(self, gains: MracGains | Mapping[str, Any] | None = None, *, dt: float = 1e-3,
                 estimates: MracState | Sequence[float] | None = None, thm0: float = 0.0,
                 thmd0: float = 0.0) -> None:
        self.dt = positive('dt', dt, 's')
        self.frozen = False
        self._gains = MracGains()
        self.model = ReferenceModel(50.0, 30.0, 150.0, self.dt, thm0, thmd0)
        self.set_gains(self._gains if gains is None else gains)
        self._initial = _as_state(estimates)
        self.reset()

    @property
    def gains(self) -> MracGains:
        """The gains in use."""
        return self._gains

    @property
    def p(self) -> np.ndarray:
        """The Lyapunov matrix P in use, shape (2, 2)."""
        return self._p.copy()

    @property
    def estimates(self) -> MracState:
        """The current adaptive gains k."""
        return MracState(tuple(self._k))

    def load_estimates(self, estimates: MracState | Sequence[float]) -> None:
        """Continue from these gains k."""
        self._k = list(_as_state(estimates).k)

    def reset(self) -> None:
        """Put the gains k back to k(0) and the reference model back to its initial state."""
        self._k = list(self._initial.k)
        self.model.reset()

    def set_gains(self, gains: MracGains | Mapping[str, Any]) -> None:
        """Use new gains from the next step on (P is solved again); k and the model state stay."""
        new = updated(self._gains, gains)
        # The joint is made to follow the reference model: its error loop is the model's.
        check_error_gains('a1 (with a0)', new.a1, new.a0, self.dt)
        check_adaptation_gains('gamma', new.gamma, self.dt)
        self._p = lyapunov_matrix(new.a0, new.a1, new.q)
        self._p12, self._p22 = float(self._p[0, 1]), float(self._p[1, 1])
        self.model.set_coefficients(new.a0, new.a1, new.b)
        self._limit = None if new.torque_limit is None else (new.torque_limit,)
        self._gains = new

    def step(self, t: float, q: Sequence[float], qd: Sequence[float],
             reference: Reference) -> StepResult:
        """
        Motor torque u (N m) for the joint state sampled at t.

        :param t: sample time (s).
        :param q: joint angle (rad), a 1-sequence.
        :param qd: joint rate (rad/s), a 1-sequence.
        :param reference: ``reference(t) -> (r, r', r'')``, the model command (rad).
        """
        th, w = q[0], qd[0]
        g = self._gains
        thm, thmd = self.model.sample(t, reference)
        r = reference(t)[0]
        e, ed = th - thm, w - thmd
        ehat = self._p12 * e + self._p22 * ed
        if not g.robust:
            v = 0.0
        elif g.phi > 0.0:
            v = -g.f_max * sat(ehat / g.phi)
        else:
            v = -g.f_max * (1.0 if ehat > 0.0 else (-1.0 if ehat < 0.0 else 0.0))
        k = self._k
        u_raw = k[0] * r + k[1] * th + k[2] * w + v
        u, saturated = clip((u_raw,), self._limit)
        values = (e, ed, ehat, thm, thmd, r, v, k[0], k[1], k[2], u_raw, float(saturated))
        if g.adaptation and not self.frozen:
            self._adapt(ehat, (r, th, w))
        self.model.advance(t, r, reference)
        return StepResult(u, values, SIGNAL_NAMES, saturated, False)

    def _adapt(self, ehat: float, omega: tuple[float, float, float]) -> None:
        """Forward-Euler step of k_i' = -gamma_i ehat omega_i, then the optional bounds."""
        g, k, dt = self._gains, self._k, self.dt
        for i in range(3):
            k[i] -= dt * g.gamma[i] * ehat * omega[i]
        if g.k_bound is not None:
            for i in range(3):
                k[i] = min(g.k_bound[i], max(-g.k_bound[i], k[i]))


def _as_state(estimates: MracState | Sequence[float] | None) -> MracState:
    if estimates is None:
        return MracState()
    return estimates if isinstance(estimates, MracState) else MracState(tuple(estimates))
