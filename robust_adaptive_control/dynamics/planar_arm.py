"""
Planar n-link serial arm with passive (free-swinging) joints: the vectorised reference model.

Source: docs/theory.md section 1.1-1.3 (after Shin & Lee, Electronics Letters). The arm moves in
a horizontal plane (G = 0), joint angles are relative, the task vector is the tip position
``p = (x, y)``. These numpy functions are the test oracle; :mod:`.arm3` holds the fast plain-float
closed forms used on the 1 kHz hot paths.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field
from dataclasses import replace
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.dynamics.ranges import ARM_RANGES
from robust_adaptive_control.dynamics.ranges import check_ranges

Array = NDArray[np.float64]

KAPPA_MARGIN = 0.05


def _tuple(values: Sequence[float], name: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    for i, v in enumerate(out):
        if not math.isfinite(v):
            raise ValueError(f'{name}[{i}] is {v}; every value must be a finite number')
    return out


@dataclass(frozen=True)
class PlanarArmParams:
    """
    Physical data of a planar serial arm (SI units).

    :param lengths: link lengths l_i (m), one per joint.
    :param com: distance from joint i to the centre of mass of link i, along the link (m).
    :param masses: link masses m_i (kg).
    :param inertias: link inertias about their centre of mass I_i (kg m^2).
    :param passive: True for a passive joint (no actuator, no brake).
    :param friction: viscous friction per joint (N m s/rad); zeros by default.
    """

    lengths: tuple[float, ...]
    com: tuple[float, ...]
    masses: tuple[float, ...]
    inertias: tuple[float, ...]
    passive: tuple[bool, ...]
    friction: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        n = len(self.lengths)
        object.__setattr__(self, 'lengths', _tuple(self.lengths, 'lengths'))
        object.__setattr__(self, 'com', _tuple(self.com, 'com'))
        object.__setattr__(self, 'masses', _tuple(self.masses, 'masses'))
        object.__setattr__(self, 'inertias', _tuple(self.inertias, 'inertias'))
        object.__setattr__(self, 'passive', tuple(bool(p) for p in self.passive))
        friction = self.friction if len(self.friction) else (0.0,) * n
        object.__setattr__(self, 'friction', _tuple(friction, 'friction'))
        if n < 1:
            raise ValueError('an arm needs at least one link')
        for name in ('com', 'masses', 'inertias', 'passive', 'friction'):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f'{name} has {len(getattr(self, name))} values but the arm has {n} links')
        for i in range(n):
            if self.lengths[i] <= 0.0:
                raise ValueError(f'link {i + 1} length must be positive (got {self.lengths[i]} m)')
            if not 0.0 <= self.com[i] <= self.lengths[i]:
                raise ValueError(
                    f'link {i + 1} centre of mass must lie on the link, between 0 and '
                    f'{self.lengths[i]} m (got {self.com[i]} m)')
            if self.masses[i] <= 0.0:
                raise ValueError(f'link {i + 1} mass must be positive (got {self.masses[i]} kg)')
            if self.inertias[i] <= 0.0:
                raise ValueError(
                    f'link {i + 1} inertia must be positive (got {self.inertias[i]} kg m^2)')
            if self.friction[i] < 0.0:
                raise ValueError(
                    f'joint {i + 1} viscous friction must be non-negative '
                    f'(got {self.friction[i]} N m s/rad)')
        check_ranges({name: getattr(self, name) for name in ARM_RANGES}, ARM_RANGES, 'link')
        if all(self.passive):
            raise ValueError('at least one joint must be active (all joints are marked passive)')
        if self.passive[-1] and n >= 2:
            kappa = self.kappa
            if abs(1.0 - kappa) < KAPPA_MARGIN:
                raise ValueError(
                    f'the tip sits at (or near) the centre of percussion of the passive last link '
                    f'(kappa = m lc l / (I + m lc^2) = {kappa:.4f}); the decoupling matrix D_a is '
                    f'then singular everywhere. Change the last link data so that '
                    f'|1 - kappa| >= {KAPPA_MARGIN}')

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.lengths)

    @property
    def active(self) -> tuple[int, ...]:
        """Indices of the active (actuated) joints, in joint order."""
        return tuple(i for i, p in enumerate(self.passive) if not p)

    @property
    def passive_indices(self) -> tuple[int, ...]:
        """Indices of the passive joints, in joint order."""
        return tuple(i for i, p in enumerate(self.passive) if p)

    @property
    def r(self) -> int:
        """Number of active joints."""
        return len(self.active)

    @property
    def kappa(self) -> float:
        """Percussion ratio of the last link, m lc l / (I + m lc^2) (theory 1.3)."""
        m, lc, length, inertia = self.masses[-1], self.com[-1], self.lengths[-1], self.inertias[-1]
        return m * lc * length / (inertia + m * lc * lc)

    def scaled(self, mass_factors: Sequence[float],
               inertia_factors: Sequence[float]) -> PlanarArmParams:
        """Return a copy with masses and inertias multiplied element-wise (nominal models)."""
        return replace(
            self,
            masses=tuple(m * f for m, f in zip(self.masses, mass_factors, strict=True)),
            inertias=tuple(i * f for i, f in zip(self.inertias, inertia_factors, strict=True)))

    def with_passive(self, passive: Sequence[bool]) -> PlanarArmParams:
        """Return a copy with another active/passive split (validated again)."""
        return replace(self, passive=tuple(bool(p) for p in passive))


def passive_mask(value: Sequence[Any], n: int) -> tuple[bool, ...]:
    """
    Read ``arm.passive_joints``: a bool mask of n values, or 1-based numbers of passive joints.

    :param value: the parameter value (an empty list: no passive joint).
    :param n: number of joints.
    :return: one bool per joint, True where the joint is passive.
    :raises ValueError: neither form, a mask of the wrong length, or a joint number out of range.
    """
    items = tuple(value)
    if not items:  # no passive joint numbers: fully actuated
        return (False,) * n
    if all(isinstance(v, bool) for v in items):
        if len(items) != n:
            raise ValueError(
                f'arm.passive_joints has {len(items)} flags; give one per joint ({n}) or a list '
                f'of passive joint numbers')
        return items
    if all(isinstance(v, int) and not isinstance(v, bool) for v in items):
        for v in items:
            if not 1 <= v <= n:
                raise ValueError(f'arm.passive_joints names joint {v}; joints are 1..{n}')
        return tuple(i + 1 in items for i in range(n))
    raise ValueError(
        f'arm.passive_joints must be a bool mask or a list of joint numbers (got {items!r})')


def default_arm() -> PlanarArmParams:
    """Real data of the task arm (theory 4.1): three uniform 0.5 m rods, joint 3 passive."""
    lengths = (0.5, 0.5, 0.5)
    masses = (1.0, 0.8, 0.5)
    return PlanarArmParams(
        lengths=lengths, com=(0.25, 0.25, 0.25), masses=masses,
        inertias=tuple(m * length ** 2 / 12.0 for m, length in zip(masses, lengths, strict=True)),
        passive=(False, False, True))


# Nominal-model patterns of theory 4.1 / 3.1: (mass factors, inertia factors) on the real data.
NOMINAL_PATTERNS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    'default': ((1.2, 0.8, 1.2), (0.8, 1.2, 0.8)),
    'exact': ((1.0, 1.0, 1.0), (1.0, 1.0, 1.0)),
    'alt': ((1.3, 0.7, 1.3), (0.7, 1.3, 0.7)),
    'reverse': ((0.7, 1.3, 0.7), (1.3, 0.7, 1.3)),
    'all_up': ((1.3, 1.3, 1.3), (1.3, 1.3, 1.3)),
    'all_down': ((0.7, 0.7, 0.7), (0.7, 0.7, 0.7)),
    'passive': ((1.0, 1.0, 0.7), (1.0, 1.0, 1.3)),
}


def nominal_arm(pattern: str = 'default', real: PlanarArmParams | None = None) -> PlanarArmParams:
    """Nominal (controller-side) data: the real data scaled by a named pattern of theory 4.1."""
    if pattern not in NOMINAL_PATTERNS:
        raise ValueError(
            f'unknown nominal pattern {pattern!r}; choose one of {sorted(NOMINAL_PATTERNS)}')
    real = default_arm() if real is None else real
    mass_f, inertia_f = NOMINAL_PATTERNS[pattern]
    return real.scaled(mass_f, inertia_f)


def _e(th: Array) -> Array:
    return np.array([np.cos(th), np.sin(th)])


def _n(th: Array) -> Array:
    return np.array([-np.sin(th), np.cos(th)])


def absolute_angles(q: Array) -> Array:
    """Absolute link angles th_a = q_1 + ... + q_a (rad), shape (n,)."""
    return np.cumsum(np.asarray(q, dtype=float))


def forward_kinematics(params: PlanarArmParams, q: Array) -> Array:
    """Tip position p = sum_a l_a e(th_a) (m), shape (2,) (theory 1.2)."""
    th = absolute_angles(q)
    return _e(th) @ np.asarray(params.lengths)


def jacobian(params: PlanarArmParams, q: Array) -> Array:
    """Tip Jacobian J, J[:, k] = sum_{a>=k} l_a n(th_a) (m/rad), shape (2, n) (theory 1.2)."""
    th = absolute_angles(q)
    cols = _n(th) * np.asarray(params.lengths)
    return np.cumsum(cols[:, ::-1], axis=1)[:, ::-1]


def jdot_qdot(params: PlanarArmParams, q: Array, qd: Array) -> Array:
    """Velocity-product tip acceleration J' q' = -sum_a l_a w_a^2 e(th_a) (m/s^2), shape (2,)."""
    th = absolute_angles(q)
    w = absolute_angles(qd)
    return -(_e(th) * (np.asarray(params.lengths) * w * w)).sum(axis=1)


def _com_lever(params: PlanarArmParams, i: int) -> Array:
    """L_a^(i) for a = 0..i: l_a below link i, lc_i for link i itself."""
    lever = np.array(params.lengths[: i + 1], dtype=float)
    lever[i] = params.com[i]
    return lever


def com_jacobian(params: PlanarArmParams, q: Array, i: int) -> Array:
    """Linear Jacobian of the centre of mass of link i, shape (2, n) (theory 1.1)."""
    th = absolute_angles(q)
    n = params.n
    cols = _n(th[: i + 1]) * _com_lever(params, i)
    jv = np.zeros((2, n))
    jv[:, : i + 1] = np.cumsum(cols[:, ::-1], axis=1)[:, ::-1]
    return jv


def mass_matrix(params: PlanarArmParams, q: Array) -> Array:
    """Joint-space inertia M(q) (kg m^2), shape (n, n) (theory 1.1)."""
    n = params.n
    m_mat = np.zeros((n, n))
    for i in range(n):
        jv = com_jacobian(params, q, i)
        jw = np.zeros(n)
        jw[: i + 1] = 1.0
        m_mat += params.masses[i] * jv.T @ jv + params.inertias[i] * np.outer(jw, jw)
    return m_mat


def coriolis_vector(params: PlanarArmParams, q: Array, qd: Array) -> Array:
    """Velocity-product torques h(q, q') = C(q, q') q' (N m), shape (n,) (theory 1.1)."""
    th = absolute_angles(q)
    w = absolute_angles(qd)
    h = np.zeros(params.n)
    for i in range(params.n):
        lever = _com_lever(params, i)
        c_i = -(_e(th[: i + 1]) * (lever * w[: i + 1] ** 2)).sum(axis=1)
        h += params.masses[i] * com_jacobian(params, q, i).T @ c_i
    return h


def bias_forces(params: PlanarArmParams, q: Array, qd: Array) -> Array:
    """Bias torques h + G + viscous friction (N m), shape (n,); G = 0 in the horizontal plane."""
    return coriolis_vector(params, q, qd) + np.asarray(params.friction) * np.asarray(qd)


def selection_matrix(params: PlanarArmParams) -> Array:
    """S^T (n x r): maps active torques to joint torques; passive rows are zero."""
    s_t = np.zeros((params.n, params.r))
    for col, joint in enumerate(params.active):
        s_t[joint, col] = 1.0
    return s_t


def forward_dynamics(params: PlanarArmParams, q: Array, qd: Array, tau_a: Array,
                     d: Array | None = None) -> Array:
    """
    Joint accelerations of M q'' + h + F q' = S^T tau_a + d (rad/s^2), shape (n,).

    :param tau_a: active joint torques (N m), shape (r,); passive joints get none.
    :param d: joint disturbance torques (N m), shape (n,), on every joint; zero if None.
    """
    rhs = selection_matrix(params) @ np.asarray(tau_a, dtype=float) - bias_forces(params, q, qd)
    if d is not None:
        rhs = rhs + np.asarray(d, dtype=float)
    return np.linalg.solve(mass_matrix(params, q), rhs)


def disturbance_gain(params: PlanarArmParams, q: Array) -> Array:
    """D = J M^{-1} (m x n): tip acceleration per unit joint disturbance (theory 1.3)."""
    return np.linalg.solve(mass_matrix(params, q).T, jacobian(params, q).T).T


def decoupling_matrix(params: PlanarArmParams, q: Array) -> Array:
    """D_a = J M^{-1} S^T (m x r), the decoupling matrix of theory 1.3."""
    return disturbance_gain(params, q)[:, list(params.active)]


def decoupling_matrix_schur(params: PlanarArmParams, q: Array) -> Array:
    """D_a = Jbar Mbar_a^{-1} through the Schur complement (theory 1.3); equals the other form."""
    act, pas = list(params.active), list(params.passive_indices)
    m_mat, jac = mass_matrix(params, q), jacobian(params, q)
    if not pas:
        return jac @ np.linalg.inv(m_mat)
    m_aa, m_ap = m_mat[np.ix_(act, act)], m_mat[np.ix_(act, pas)]
    m_pa, m_pp = m_mat[np.ix_(pas, act)], m_mat[np.ix_(pas, pas)]
    m_pp_inv_m_pa = np.linalg.solve(m_pp, m_pa)
    m_bar = m_aa - m_ap @ m_pp_inv_m_pa
    j_bar = jac[:, act] - jac[:, pas] @ m_pp_inv_m_pa
    return j_bar @ np.linalg.inv(m_bar)


def drift(params: PlanarArmParams, q: Array, qd: Array) -> Array:
    """Drift b = J' q' - J M^{-1} (h + G + F q') (m/s^2), shape (m,) (theory 1.3)."""
    acc = np.linalg.solve(mass_matrix(params, q), bias_forces(params, q, qd))
    return jdot_qdot(params, q, qd) - jacobian(params, q) @ acc


def kinetic_energy(params: PlanarArmParams, q: Array, qd: Array) -> float:
    """T = (1/2) q'^T M(q) q' (J)."""
    qd = np.asarray(qd, dtype=float)
    return 0.5 * float(qd @ mass_matrix(params, q) @ qd)


def det_decoupling_closed_form(params: PlanarArmParams, q: Array) -> float:
    """
    Closed-form det D_a of the 3-link arm, joint 3 passive: l1 l2 (1 - kappa) sin q2 / det Mbar_a.

    Theory 1.3 ("singular set of the task arm"); used to cross-check the general code.
    """
    if params.n != 3 or params.passive != (False, False, True):
        raise ValueError('the closed form holds for the 3-link arm with only joint 3 passive')
    m_mat = mass_matrix(params, q)
    m_bar = m_mat[:2, :2] - np.outer(m_mat[:2, 2], m_mat[2, :2]) / m_mat[2, 2]
    det_jbar = params.lengths[0] * params.lengths[1] * (1.0 - params.kappa) * math.sin(q[1])
    return det_jbar / float(np.linalg.det(m_bar))
