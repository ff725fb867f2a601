"""
Robust adaptive Cartesian control of a planar arm with passive joints.

Source: docs/theory.md section 1.4, the reconstruction of Shin & Lee (Electronics Letters),
eqs. 3-7. The law holds only the nominal arm data (hats): ``tau_a = Dhat_a^+ (u - bhat)`` with
``u = v + dv``, ``v = p_d'' - (K + Lambda) e' - K Lambda e``, the robust term
``dv = -rho^2 s / (rho ||s|| + eps)`` and the adaptive bound ``rho = phi^T theta_hat``,
``theta_hat' = Gamma (||s|| phi - sigma theta_hat)``.

:class:`CartesianLaw` is the plain-float 1 kHz hot path for three links (any active/passive split
with at least two active joints); :class:`CartesianLawNumpy` is the vectorised version of the same
law for any number of links and is the test oracle of the fast one.

For more active joints than task coordinates (r > m = 2) the inverse is the pseudo-inverse
``Dhat_a^T (Dhat_a Dhat_a^T)^{-1}`` plus the null-space torque ``(I - Dhat_a^+ Dhat_a) tau_0``,
which changes no tip acceleration of the nominal model. ``tau_0`` is a joint damping and posture
term, ``tau_0,i = k_ns (POSTURE_RATE sin(q_rest,i - q_i) - q_i')`` (no posture pull on joint 1,
whose angle is a base rotation): it damps the self-motion that the tip task leaves free and pulls
the relative angles towards ``posture`` (default pi/2 each), away from the stretched/folded set
``q_i in {0, pi}`` where the Jacobian loses rank.

Singularity guard: when ``|det(Dhat_a Dhat_a^T)| < eps_d`` the inverse is damped,
``Dhat_a^T (Dhat_a Dhat_a^T + sqrt(eps_d) I)^{-1}``, the torques are clipped to
``singular_torque_limit`` and the step is flagged singular.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
from dataclasses import dataclass
import math
from math import hypot
from math import sin
from math import sqrt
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
from robust_adaptive_control.control.stability import check_adaptation_gains
from robust_adaptive_control.control.stability import check_error_gains
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams

N_THETA = 5
POSTURE_RATE = 2.0  # 1/s: posture stiffness of tau_0 relative to its damping k_ns.
NAN = float('nan')


def check_arm_fields(gains: Any) -> None:
    """
    Validate (and normalise) the fields the arm laws share, on a frozen gains dataclass.

    Fields: ``lam``, ``k``, ``torque_limit``, ``eps_d``, ``singular_torque_limit``,
    ``null_space_gain``, ``posture`` (see :class:`CartesianGains`).
    """
    fix = object.__setattr__
    fix(gains, 'lam', vector('Lambda', gains.lam, 2, positive, '1/s'))
    fix(gains, 'k', vector('K', gains.k, 2, positive, '1/s'))
    limit = gains.torque_limit
    if limit is not None:
        if isinstance(limit, (int, float)):
            fix(gains, 'torque_limit', positive('torque_limit', limit, 'N m'))
        else:
            fix(gains, 'torque_limit', vector('torque_limit', limit, len(limit), positive, 'N m'))
    fix(gains, 'eps_d', positive('eps_d', gains.eps_d))
    fix(gains, 'singular_torque_limit',
        positive('singular_torque_limit', gains.singular_torque_limit, 'N m'))
    fix(gains, 'null_space_gain',
        non_negative('null_space_gain', gains.null_space_gain, 'N m s/rad'))
    if gains.posture is not None:
        fix(gains, 'posture', vector('posture', gains.posture, len(gains.posture), finite, 'rad'))


@dataclass(frozen=True)
class CartesianGains:
    """
    Gains and options of the Cartesian law (theory 1.4, defaults of theory 4.1).

    :param lam: Lambda = diag(lam), filtered-error bandwidth per axis (1/s), > 0.
    :param k: K = diag(k), error-dynamics gain per axis (1/s), > 0.
    :param gamma: Gamma = diag(gamma), adaptation gains of the 5 bound estimates, > 0.
    :param sigma: sigma-modification (leakage) of the bound estimates (-), > 0.
    :param eps: chattering-alleviation constant of chatter(||a||) = ||a|| + eps (m/s^2), > 0.
    :param robust: False turns the robust term off: dv = 0 and theta_hat' = 0.
    :param theta_max: optional upper bounds of the 5 estimates (their units), clamped after each
        update in addition to the sigma-modification; None for no bound.
    :param torque_limit: optional saturation per active joint (N m), one number for all; None
        for no saturation.
    :param eps_d: singularity threshold on |det(Dhat_a Dhat_a^T)| (SI units of D_a D_a^T), > 0.
    :param singular_torque_limit: torque clip applied while the singularity guard is on (N m).
    :param null_space_gain: k_ns of the null-space damping/posture torque tau_0 (N m s/rad), >= 0;
        used only when there are more active joints than task coordinates.
    :param posture: rest values q_rest of the relative angles of joints 2..n (rad) for tau_0;
        None means pi/2 for each.
    """

    lam: tuple[float, ...] = (10.0, 10.0)
    k: tuple[float, ...] = (10.0, 10.0)
    gamma: tuple[float, ...] = (2.0,) * N_THETA
    sigma: float = 0.05
    eps: float = 0.05
    robust: bool = True
    theta_max: tuple[float, ...] | None = None
    torque_limit: tuple[float, ...] | float | None = None
    eps_d: float = 1e-2
    singular_torque_limit: float = 10.0
    null_space_gain: float = 0.5
    posture: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        check_arm_fields(self)
        fix = object.__setattr__
        fix(self, 'gamma', vector('Gamma', self.gamma, N_THETA, positive))
        fix(self, 'sigma', positive('sigma', self.sigma))
        fix(self, 'eps', positive('eps', self.eps, 'm/s^2'))
        fix(self, 'robust', bool(self.robust))
        fix(self, 'theta_max', optional_vector('theta_max', self.theta_max, N_THETA))


@dataclass(frozen=True)
class CartesianState:
    """
    Adaptive estimates of the Cartesian law.

    :param theta_hat: the 5 bound estimates of rho = phi^T theta_hat, each >= 0, in the units
        that make each phi_i theta_i an acceleration (m/s^2), phi = [1, ||q'||^2, ||p_d''||,
        ||e'||, ||e||].
    """

    theta_hat: tuple[float, ...] = (0.0,) * N_THETA

    def __post_init__(self) -> None:
        object.__setattr__(self, 'theta_hat',
                           vector('theta_hat', self.theta_hat, N_THETA, non_negative))


def signal_names(active: Sequence[int]) -> tuple[str, ...]:
    """Ordered signal names of the Cartesian law with the given active joints (0-based)."""
    return (('e_x', 'e_y', 'ed_x', 'ed_y', 's_x', 's_y', 'p_x', 'p_y', 'p_d_x', 'p_d_y', 'rho')
            + tuple(f'theta_hat_{i}' for i in range(N_THETA))
            + ('dv_x', 'dv_y', 'u_x', 'u_y', 'det_dadat', 'det_dadat_nominal', 'mismatch',
               'saturated', 'singular')
            + tuple(f'tau_raw_{j}' for j in active))


def norm2x2(a: float, b: float, c: float, d: float) -> float:
    """Induced 2-norm (largest singular value) of the matrix [[a, b], [c, d]]."""
    t = a * a + b * b + c * c + d * d
    det = a * d - b * c
    return sqrt(0.5 * (t + sqrt(max(t * t - 4.0 * det * det, 0.0))))


def _as_state(estimates: CartesianState | Sequence[float] | None) -> CartesianState:
    if estimates is None:
        return CartesianState()
    if isinstance(estimates, CartesianState):
        return estimates
    return CartesianState(tuple(estimates))


class ArmLawBase:
    """
    Nominal model, active/passive split, gains and limits shared by the arm laws.

    :param nominal: the controller's (nominal) arm data; its ``passive`` flags fix the split.
    :param gains: a gains object of ``gains_type`` or a mapping of its fields.
    :param dt: control period (s).
    :param real_params: the real arm, only for logging (never used for the command).
    """

    name = 'arm'
    gains_type: type = CartesianGains

    def __init__(self, nominal: PlanarArmParams, gains: Any = None, *, dt: float = 1e-3,
                 real_params: PlanarArmParams | None = None) -> None:
        self.nominal = nominal
        self.active = nominal.active
        if len(self.active) < 2:
            raise ValueError(
                f'the arm laws need at least 2 active joints for the 2 task coordinates '
                f'(this split has {len(self.active)})')
        if real_params is not None and real_params.n != nominal.n:
            raise ValueError(f'the real arm has {real_params.n} links; the nominal arm '
                             f'has {nominal.n}')
        self.real_params = real_params
        self.dt = positive('dt', dt, 's')
        self.n_commands = len(self.active)
        self.frozen = False
        self._gains = self.gains_type()
        self.set_gains(self._gains if gains is None else gains)

    @property
    def gains(self) -> Any:
        """The gains in use."""
        return self._gains

    def set_gains(self, gains: Any) -> None:
        """Use new gains (an object or a mapping of fields to change) from the next step on."""
        new = updated(self._gains, gains)
        self._check_gains(new)
        r = self.n_commands
        limit = new.torque_limit
        if limit is not None and not isinstance(limit, float) and len(limit) != r:
            raise ValueError(f'torque_limit needs one value per active joint ({r}), or one '
                             f'number for all (got {len(limit)})')
        posture = new.posture
        n_rel = self.nominal.n - 1
        if posture is not None and len(posture) != n_rel:
            raise ValueError(f'posture needs {n_rel} relative angles, joints 2..{n_rel + 1} '
                             f'(got {len(posture)})')
        self._gains = new
        self._limits = None if limit is None else (
            (limit,) * r if isinstance(limit, float) else tuple(limit))
        self._singular_limits = tuple(
            min(new.singular_torque_limit, lim) for lim in (self._limits or (math.inf,) * r))
        self._posture = (math.pi / 2.0,) * n_rel if posture is None else posture
        self._mu = sqrt(new.eps_d)
        self._lk = tuple(lm * k for lm, k in zip(new.lam, new.k, strict=True))
        self._kl = tuple(lm + k for lm, k in zip(new.lam, new.k, strict=True))

    def _check_gains(self, gains: Any) -> None:
        """
        Check what needs the law (dt, split) as well as the gains.

        Every arm law shapes e'' = -(K + Lambda) e' - K Lambda e per axis: the sampled loop at
        dt must be stable (:mod:`.stability`).
        """
        for i, (lam, k) in enumerate(zip(gains.lam, gains.k, strict=True)):
            axis = 'xyz'[i] if i < 3 else str(i)
            check_error_gains(f'K + Lambda on axis {axis}', lam + k, lam * k, self.dt)


class FastArmTerms:
    """
    Plain-float inversion, null-space term and mismatch log for 3-link arm laws.

    Needs ``self._arm`` (nominal :class:`Arm3`), ``self._real`` (real Arm3 or None),
    ``self._c`` (active joint indices) and the fields set by :class:`ArmLawBase`.
    """

    def _setup_fast(self, nominal: PlanarArmParams, real_params: PlanarArmParams | None) -> None:
        if nominal.n != 3:
            raise ValueError(f'{type(self).__name__} is a 3-link fast path (got {nominal.n} '
                             f'links); use CartesianLawNumpy for other arms')
        self._arm = Arm3(nominal)
        self._real = None if real_params is None else Arm3(real_params)
        self._c = nominal.active

    def _invert(self, dm: tuple[float, ...], wx: float, wy: float, q: Sequence[float],
                qd: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...], float, bool]:
        """
        Torques Dhat_a^+ w (+ null-space term when r = 3) for the task acceleration w.

        :param dm: D = J Mhat^{-1}, row-major 2x3 (from :meth:`Arm3.task_terms`).
        :return: raw torques, the pseudo-inverse used (r x 2, row-major), |det(Dhat_a
            Dhat_a^T)| and whether the singularity guard was on.
        """
        c = self._c
        if len(c) == 2:
            a11, a12, a21, a22 = dm[c[0]], dm[c[1]], dm[3 + c[0]], dm[3 + c[1]]
            det = a11 * a22 - a12 * a21
            gdet = det * det
            if gdet >= self._gains.eps_d:
                inv = 1.0 / det
                pinv = (a22 * inv, -a12 * inv, -a21 * inv, a11 * inv)
                raw = (pinv[0] * wx + pinv[1] * wy, pinv[2] * wx + pinv[3] * wy)
                return raw, pinv, gdet, False
            return self._damped(a11, a12, a21, a22, wx, wy, gdet)
        d11, d12, d13, d21, d22, d23 = dm
        g11 = d11 * d11 + d12 * d12 + d13 * d13
        g12 = d11 * d21 + d12 * d22 + d13 * d23
        g22 = d21 * d21 + d22 * d22 + d23 * d23
        gdet = abs(g11 * g22 - g12 * g12)
        singular = gdet < self._gains.eps_d
        if singular:
            g11, g22 = g11 + self._mu, g22 + self._mu
        inv = 1.0 / (g11 * g22 - g12 * g12)
        h11, h12, h22 = g22 * inv, -g12 * inv, g11 * inv
        pinv = (d11 * h11 + d21 * h12, d11 * h12 + d21 * h22, d12 * h11 + d22 * h12,
                d12 * h12 + d22 * h22, d13 * h11 + d23 * h12, d13 * h12 + d23 * h22)
        t1, t2, t3 = self._tau0(q, qd)
        yx = wx - (d11 * t1 + d12 * t2 + d13 * t3)
        yy = wy - (d21 * t1 + d22 * t2 + d23 * t3)
        raw = (pinv[0] * yx + pinv[1] * yy + t1, pinv[2] * yx + pinv[3] * yy + t2,
               pinv[4] * yx + pinv[5] * yy + t3)
        return raw, pinv, gdet, singular

    def _damped(self, a11: float, a12: float, a21: float, a22: float, wx: float, wy: float,
                gdet: float) -> tuple[tuple[float, ...], tuple[float, ...], float, bool]:
        """Damped pseudo-inverse D^T (D D^T + sqrt(eps_d) I)^{-1} w for two active joints."""
        g11 = a11 * a11 + a12 * a12 + self._mu
        g12 = a11 * a21 + a12 * a22
        g22 = a21 * a21 + a22 * a22 + self._mu
        inv = 1.0 / (g11 * g22 - g12 * g12)
        h11, h12, h22 = g22 * inv, -g12 * inv, g11 * inv
        pinv = (a11 * h11 + a21 * h12, a11 * h12 + a21 * h22,
                a12 * h11 + a22 * h12, a12 * h12 + a22 * h22)
        return (pinv[0] * wx + pinv[1] * wy, pinv[2] * wx + pinv[3] * wy), pinv, gdet, True

    def _tau0(self, q: Sequence[float], qd: Sequence[float]) -> tuple[float, float, float]:
        """Null-space damping/posture torque tau_0 (N m), see the module docstring."""
        k = self._gains.null_space_gain
        p2, p3 = self._posture
        return (-k * qd[0], k * (POSTURE_RATE * sin(p2 - q[1]) - qd[1]),
                k * (POSTURE_RATE * sin(p3 - q[2]) - qd[2]))

    def _mismatch(self, q: Sequence[float], pinv: tuple[float, ...]) -> tuple[float, float]:
        """Real |det(D_a D_a^T)| and ||D_a Dhat_a^+ - I|| (Dhat_a^+ as used); NaN if unknown."""
        real = self._real
        if real is None:
            return NAN, NAN
        q1, q2, q3 = q
        _, _, dm, _ = real.task_terms(q1, q2, q3, 0.0, 0.0, 0.0)
        c = self._c
        if len(c) == 2:
            i, j = c
            a11, a12, a21, a22 = dm[i], dm[j], dm[3 + i], dm[3 + j]
            det = a11 * a22 - a12 * a21
            p11, p12, p21, p22 = pinv
            return det * det, norm2x2(a11 * p11 + a12 * p21 - 1.0, a11 * p12 + a12 * p22,
                                      a21 * p11 + a22 * p21, a21 * p12 + a22 * p22 - 1.0)
        d11, d12, d13, d21, d22, d23 = dm
        g11 = d11 * d11 + d12 * d12 + d13 * d13
        g12 = d11 * d21 + d12 * d22 + d13 * d23
        g22 = d21 * d21 + d22 * d22 + d23 * d23
        p11, p12, p21, p22, p31, p32 = pinv
        return abs(g11 * g22 - g12 * g12), norm2x2(
            d11 * p11 + d12 * p21 + d13 * p31 - 1.0, d11 * p12 + d12 * p22 + d13 * p32,
            d21 * p11 + d22 * p21 + d23 * p31, d21 * p12 + d22 * p22 + d23 * p32 - 1.0)


class _CartesianBase(ArmLawBase):
    """Estimates and their update, shared by the fast law and its numpy oracle."""

    name = 'cartesian'
    gains_type = CartesianGains

    def __init__(self, nominal: PlanarArmParams,
                 gains: CartesianGains | Mapping[str, Any] | None = None, *, dt: float = 1e-3,
                 real_params: PlanarArmParams | None = None,
                 estimates: CartesianState | Sequence[float] | None = None) -> None:
        super().__init__(nominal, gains, dt=dt, real_params=real_params)
        self.signal_names = signal_names(self.active)
        self._initial = _as_state(estimates)
        self.reset()

    @property
    def estimates(self) -> CartesianState:
        """The current adaptive estimates (to carry over to another law instance)."""
        return CartesianState(tuple(self._theta))

    def load_estimates(self, estimates: CartesianState | Sequence[float]) -> None:
        """Continue from these estimates (e.g. from a law built for another split)."""
        self._theta = list(_as_state(estimates).theta_hat)

    def reset(self) -> None:
        """Put the estimates back to the values given at construction (zeros by default)."""
        self._theta = list(self._initial.theta_hat)

    def _check_gains(self, gains: CartesianGains) -> None:
        super()._check_gains(gains)
        check_adaptation_gains('Gamma', gains.gamma, self.dt)
        for i, g in enumerate(gains.gamma):
            if self.dt * g * gains.sigma >= 1.0:
                raise ValueError(
                    f'dt * Gamma[{i}] * sigma must be below 1 so that the forward-Euler update '
                    f'keeps theta_hat non-negative (got {self.dt * g * gains.sigma})')

    def _adapt(self, sn: float, phi: Sequence[float]) -> None:
        """Forward-Euler step of theta_hat' = Gamma (||s|| phi - sigma theta_hat), then clamp."""
        g = self._gains
        if self.frozen or not g.robust:
            return
        dt, sigma, th = self.dt, g.sigma, self._theta
        for i in range(N_THETA):
            th[i] += dt * g.gamma[i] * (sn * phi[i] - sigma * th[i])
        if g.theta_max is not None:
            for i in range(N_THETA):
                th[i] = min(th[i], g.theta_max[i])


class CartesianLaw(FastArmTerms, _CartesianBase):
    """
    Robust adaptive Cartesian law of theory 1.4 in plain floats, for a 3-link arm.

    :param nominal: the controller's (nominal) arm data; its ``passive`` flags fix the split.
    :param gains: :class:`CartesianGains` or a mapping of its fields; defaults of theory 4.1.
    :param dt: control period (s), used by the forward-Euler update of the estimates.
    :param real_params: the real arm, only to log ``mismatch = ||D_a Dhat_a^+ - I||`` and the
        real ``det(D_a D_a^T)`` (NaN when None); never used for the command.
    :param estimates: initial estimates (also restored by :meth:`reset`), e.g. the
        ``estimates`` of a previous law instance; zeros if None.
    """

    def __init__(self, nominal: PlanarArmParams,
                 gains: CartesianGains | Mapping[str, Any] | None = None, *, dt: float = 1e-3,
                 real_params: PlanarArmParams | None = None,
                 estimates: CartesianState | Sequence[float] | None = None) -> None:
        self._setup_fast(nominal, real_params)
        super().__init__(nominal, gains, dt=dt, real_params=real_params, estimates=estimates)

    def step(self, t: float, q: Sequence[float], qd: Sequence[float],
             reference: Reference) -> StepResult:
        """
        Torques of the active joints for the state sampled at t.

        :param t: sample time (s).
        :param q: joint angles (rad), 3 values, all joints (the passive one is measured).
        :param qd: joint rates (rad/s), 3 values.
        :param reference: ``reference(t) -> (p_d, p_d', p_d'')`` (m, m/s, m/s^2), 2-tuples.
        """
        q1, q2, q3 = q
        w1, w2, w3 = qd
        (px, py), (vx, vy), dm, (bx, by) = self._arm.task_terms(q1, q2, q3, w1, w2, w3)
        (rx, ry), (rvx, rvy), (rax, ray) = reference(t)
        g = self._gains
        lx, ly = g.lam
        ex, ey = px - rx, py - ry
        edx, edy = vx - rvx, vy - rvy
        sx, sy = edx + lx * ex, edy + ly * ey
        phi = (1.0, w1 * w1 + w2 * w2 + w3 * w3, hypot(rax, ray), hypot(edx, edy), hypot(ex, ey))
        th = self._theta
        rho = th[0] + th[1] * phi[1] + th[2] * phi[2] + th[3] * phi[3] + th[4] * phi[4]
        sn = hypot(sx, sy)
        if g.robust:
            c = rho * rho / (rho * sn + g.eps)
            dvx, dvy = -c * sx, -c * sy
        else:
            dvx = dvy = 0.0
        kl, lk = self._kl, self._lk
        ux = rax - kl[0] * edx - lk[0] * ex + dvx
        uy = ray - kl[1] * edy - lk[1] * ey + dvy
        raw, pinv, gdet, singular = self._invert(dm, ux - bx, uy - by, q, qd)
        tau, saturated = clip(raw, self._singular_limits if singular else self._limits)
        det_real, mismatch = self._mismatch(q, pinv)
        values = (ex, ey, edx, edy, sx, sy, px, py, rx, ry, rho, th[0], th[1], th[2], th[3],
                  th[4], dvx, dvy, ux, uy, det_real, gdet, mismatch, float(saturated),
                  float(singular), *raw)
        self._adapt(sn, phi)
        return StepResult(tau, values, self.signal_names, saturated, singular)


class CartesianLawNumpy(_CartesianBase):
    """
    The same law written with the vectorised :mod:`planar_arm` functions, for any n >= 2.

    Same parameters as :class:`CartesianLaw`. Slower (a few hundred us per step) but general;
    it is the oracle the fast law is tested against.
    """

    def step(self, t: float, q: Sequence[float], qd: Sequence[float],
             reference: Reference) -> StepResult:
        """Torques of the active joints for the state sampled at t (see :class:`CartesianLaw`)."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        nom, g = self.nominal, self._gains
        p = planar_arm.forward_kinematics(nom, q)
        pv = planar_arm.jacobian(nom, q) @ qd
        d_a = planar_arm.decoupling_matrix(nom, q)
        b = planar_arm.drift(nom, q, qd)
        p_d, v_d, a_d = (np.asarray(x, dtype=float) for x in reference(t))
        lam, k = np.asarray(g.lam), np.asarray(g.k)
        e, ed = p - p_d, pv - v_d
        s = ed + lam * e
        phi = np.array([1.0, qd @ qd, np.linalg.norm(a_d), np.linalg.norm(ed), np.linalg.norm(e)])
        theta = np.asarray(self._theta)
        rho = float(phi @ theta)
        sn = float(np.linalg.norm(s))
        dv = -rho * rho * s / (rho * sn + g.eps) if g.robust else np.zeros(2)
        u = a_d - (k + lam) * ed - k * lam * e + dv
        raw, pinv, gdet, singular = self._invert(d_a, u - b, q, qd)
        limits = self._singular_limits if singular else self._limits
        tau = raw if limits is None else np.clip(raw, -np.asarray(limits), np.asarray(limits))
        saturated = bool(np.any(tau != raw))
        det_real, mismatch = self._mismatch(q, pinv)
        values = (*e, *ed, *s, *p, *p_d, rho, *theta, *dv, *u, det_real, gdet, mismatch,
                  float(saturated), float(singular), *raw)
        self._adapt(sn, tuple(phi))
        return StepResult(tuple(float(x) for x in tau), tuple(float(x) for x in values),
                          self.signal_names, saturated, singular)

    def _invert(self, d_a: np.ndarray, w: np.ndarray, q: np.ndarray,
                qd: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """Dhat_a^+ w + (I - Dhat_a^+ Dhat_a) tau_0 (tau_0 only when r > 2), guard included."""
        gram = d_a @ d_a.T
        gdet = abs(float(np.linalg.det(gram)))
        singular = gdet < self._gains.eps_d
        if singular:
            gram = gram + self._mu * np.eye(2)
        pinv = d_a.T @ np.linalg.inv(gram)
        raw = pinv @ w
        if d_a.shape[1] > 2:
            raw = raw + (np.eye(d_a.shape[1]) - pinv @ d_a) @ self.tau0(q, qd)
        return raw, pinv, gdet, singular

    def tau0(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Joint-space damping/posture torque tau_0 of the active joints (N m), shape (r,)."""
        k = self._gains.null_space_gain
        pull = np.concatenate([[0.0], POSTURE_RATE * np.sin(np.asarray(self._posture) - q[1:])])
        return (k * (pull - qd))[list(self.active)]

    def _mismatch(self, q: np.ndarray, pinv: np.ndarray) -> tuple[float, float]:
        if self.real_params is None:
            return NAN, NAN
        d_a = planar_arm.disturbance_gain(self.real_params, q)[:, list(self.active)]
        gdet = abs(float(np.linalg.det(d_a @ d_a.T)))
        return gdet, float(np.linalg.norm(d_a @ pinv - np.eye(2), 2))
