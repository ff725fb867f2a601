"""
PD baselines of docs/theory.md section 3.1 for both models.

Arm: ``tau_a = Dhat_a^+ (-(K + Lambda) e' - K Lambda e)``, the nominal decoupling with the gains
of theory 4.1 but no feedforward ``p_d''``, no ``bhat`` and no robust or adaptive term (same
singularity guard, null-space term and limits as :mod:`.cartesian`). Joint:
``u = -k_p e - k_d e'`` on the error to the reference-model trajectory (the model integrated as
in the MRAC), no feedforward and no adaptation.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from robust_adaptive_control.control.base import clip
from robust_adaptive_control.control.base import finite
from robust_adaptive_control.control.base import non_negative
from robust_adaptive_control.control.base import positive
from robust_adaptive_control.control.base import Reference
from robust_adaptive_control.control.base import StepResult
from robust_adaptive_control.control.base import updated
from robust_adaptive_control.control.cartesian import ArmLawBase
from robust_adaptive_control.control.cartesian import check_arm_fields
from robust_adaptive_control.control.cartesian import FastArmTerms
from robust_adaptive_control.control.reference_model import ReferenceModel
from robust_adaptive_control.control.stability import check_error_gains
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams

JOINT_SIGNAL_NAMES = ('e', 'ed', 'thm', 'thm_d', 'r', 'u_raw', 'saturated')


@dataclass(frozen=True)
class PdArmGains:
    """
    Gains of the arm PD baseline; same meaning and defaults as in :class:`.CartesianGains`.

    :param lam: Lambda per axis (1/s), > 0.
    :param k: K per axis (1/s), > 0.
    :param torque_limit: optional saturation per active joint (N m), or None.
    :param eps_d: singularity threshold on |det(Dhat_a Dhat_a^T)|, > 0.
    :param singular_torque_limit: torque clip while the singularity guard is on (N m).
    :param null_space_gain: null-space damping/posture gain (N m s/rad), >= 0 (r > 2 only).
    :param posture: rest relative angles of joints 2..n (rad), None for pi/2 each.
    """

    lam: tuple[float, ...] = (10.0, 10.0)
    k: tuple[float, ...] = (10.0, 10.0)
    torque_limit: tuple[float, ...] | float | None = None
    eps_d: float = 1e-2
    singular_torque_limit: float = 10.0
    null_space_gain: float = 0.5
    posture: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        check_arm_fields(self)


def arm_signal_names(active: Sequence[int]) -> tuple[str, ...]:
    """Ordered signal names of the arm PD baseline with the given active joints (0-based)."""
    return (('e_x', 'e_y', 'ed_x', 'ed_y', 's_x', 's_y', 'p_x', 'p_y', 'p_d_x', 'p_d_y',
             'u_x', 'u_y', 'det_dadat', 'det_dadat_nominal', 'mismatch', 'saturated',
             'singular') + tuple(f'tau_raw_{j}' for j in active))


class PdArmLaw(FastArmTerms, ArmLawBase):
    """
    Cartesian PD through the nominal decoupling matrix, 3-link arm, plain floats.

    :param nominal: the controller's (nominal) arm data; its ``passive`` flags fix the split.
    :param gains: :class:`PdArmGains` or a mapping of its fields.
    :param dt: control period (s) (unused by the law itself, kept for a uniform interface).
    :param real_params: the real arm, only to log the mismatch and the real det(D_a D_a^T).
    """

    name = 'pd'
    gains_type = PdArmGains

    def __init__(self, nominal: PlanarArmParams,
                 gains: PdArmGains | Mapping[str, Any] | None = None, *, dt: float = 1e-3,
                 real_params: PlanarArmParams | None = None) -> None:
        self._setup_fast(nominal, real_params)
        super().__init__(nominal, gains, dt=dt, real_params=real_params)
        self.signal_names = arm_signal_names(self.active)

    def reset(self) -> None:
        """Do nothing: the PD baseline has no estimates."""

    def step(self, t: float, q: Sequence[float], qd: Sequence[float],
             reference: Reference) -> StepResult:
        """
        Torques of the active joints for the state sampled at t (see :class:`.CartesianLaw`).

        :param t: sample time (s).
        :param q: joint angles (rad), 3 values.
        :param qd: joint rates (rad/s), 3 values.
        :param reference: ``reference(t) -> (p_d, p_d', p_d'')``; p_d'' is not used.
        """
        q1, q2, q3 = q
        w1, w2, w3 = qd
        (px, py), (vx, vy), dm, _ = self._arm.task_terms(q1, q2, q3, w1, w2, w3)
        (rx, ry), (rvx, rvy), _ = reference(t)
        lx, ly = self._gains.lam
        ex, ey = px - rx, py - ry
        edx, edy = vx - rvx, vy - rvy
        kl, lk = self._kl, self._lk
        ux = -kl[0] * edx - lk[0] * ex
        uy = -kl[1] * edy - lk[1] * ey
        raw, pinv, gdet, singular = self._invert(dm, ux, uy, q, qd)
        tau, saturated = clip(raw, self._singular_limits if singular else self._limits)
        det_real, mismatch = self._mismatch(q, pinv)
        values = (ex, ey, edx, edy, edx + lx * ex, edy + ly * ey, px, py, rx, ry, ux, uy,
                  det_real, gdet, mismatch, float(saturated), float(singular), *raw)
        return StepResult(tau, values, self.signal_names, saturated, singular)


@dataclass(frozen=True)
class PdJointGains:
    """
    Gains of the joint PD baseline (theory 3.1) and of its reference model (theory 4.2).

    :param kp: proportional gain k_p (N m/rad), >= 0.
    :param kd: derivative gain k_d (N m s/rad), >= 0.
    :param a0: reference-model stiffness (1/s^2), > 0.
    :param a1: reference-model damping (1/s), > 0.
    :param b: reference-model input gain (1/s^2), > 0.
    :param torque_limit: optional saturation |u| <= limit (N m), None for none.
    """

    kp: float = 5.0
    kd: float = 0.6
    a0: float = 50.0
    a1: float = 30.0
    b: float = 150.0
    torque_limit: float | None = None

    def __post_init__(self) -> None:
        fix = object.__setattr__
        fix(self, 'kp', non_negative('k_p', self.kp, 'N m/rad'))
        fix(self, 'kd', non_negative('k_d', self.kd, 'N m s/rad'))
        fix(self, 'a0', positive('a0', self.a0, '1/s^2'))
        fix(self, 'a1', positive('a1', self.a1, '1/s'))
        fix(self, 'b', positive('b', self.b, '1/s^2'))
        if self.torque_limit is not None:
            fix(self, 'torque_limit', positive('torque_limit', self.torque_limit, 'N m'))


class PdJointLaw:
    """
    Joint PD on the error to the reference-model trajectory, plain floats.

    :param gains: :class:`PdJointGains` or a mapping of its fields.
    :param dt: control period (s): RK4 step of the reference model.
    :param thm0: initial reference-model output (rad).
    :param thmd0: initial reference-model rate (rad/s).
    """

    name = 'pd'
    n_commands = 1
    signal_names = JOINT_SIGNAL_NAMES

    def __init__(self, gains: PdJointGains | Mapping[str, Any] | None = None, *,
                 dt: float = 1e-3, thm0: float = 0.0, thmd0: float = 0.0) -> None:
        self.dt = positive('dt', dt, 's')
        self.frozen = False
        self._gains = PdJointGains()
        self.model = ReferenceModel(50.0, 30.0, 150.0, self.dt, finite('thm0', thm0, 'rad'),
                                    finite('thmd0', thmd0, 'rad/s'))
        self.set_gains(self._gains if gains is None else gains)

    @property
    def gains(self) -> PdJointGains:
        """The gains in use."""
        return self._gains

    def reset(self) -> None:
        """Put the reference model back to its initial state (there are no estimates)."""
        self.model.reset()

    def set_gains(self, gains: PdJointGains | Mapping[str, Any]) -> None:
        """Use new gains from the next step on; the reference-model state is kept."""
        new = updated(self._gains, gains)
        check_error_gains('a1 (with a0)', new.a1, new.a0, self.dt)  # the reference model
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
        thm, thmd = self.model.sample(t, reference)
        r = reference(t)[0]
        e, ed = q[0] - thm, qd[0] - thmd
        g = self._gains
        u_raw = -g.kp * e - g.kd * ed
        u, saturated = clip((u_raw,), self._limit)
        self.model.advance(t, r, reference)
        return StepResult(u, (e, ed, thm, thmd, r, u_raw, float(saturated)), JOINT_SIGNAL_NAMES,
                          saturated, False)
