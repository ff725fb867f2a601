"""
The rejoin after a stall of the arm whose last joint is passive: a blend planned for the free link.

After a stall the tip is far from the reference (up to about 1 m) and the free link turns at
its own rate (the actuated joints were braked; it was not). :class:`..timing.Rejoin` blends the
reference back from the present tip position and velocity with a quintic; the Cartesian law then
moves the tip, and the free link follows its internal dynamics. With the tip on a prescribed
path ``p(t)`` and no torque at the passive joint, the free link's absolute angle ``psi`` (the sum
of the joint angles) obeys

    (I3 - m3 c3 (l3 - c3)) psi'' = -m3 c3 (e(psi) x p'') + tau_f3,    e(psi) = (cos psi, sin psi)

(Newton-Euler of link 3 alone, whose only load is the joint force; ``c3`` the distance from
joint 3 to its centre of mass, ``x`` the planar cross product; the joint's viscous friction
``tau_f3`` is left out of the plan). The tip's acceleration across the link turns it: about 6
rad/s^2 per m/s^2 for the default arm, so a quintic that brings the tip back 0.8 m in 1.25 s
spins the free link up to 10 rad/s and more, and the joints with it (the stall phases where the
plain blend needed the 50 N m limit). The link's rate persists: the internal dynamics are
neutral (psi'' = 0 when the tip does not accelerate).

:func:`plan_rejoin` adds to the quintic offset ``d(t)`` a shaping term per tip coordinate,
``w(s) = sum_k a_k 64 s^3 (1 - s)^3 s^k`` (k = 0, 1, 2; s = (t - t0) / T), which is zero with
its first two derivatives at both ends of the blend: the blend still starts at the present state
and ends on the plan. The six coefficients minimise the joint rates that the planned tip path
and the free link's predicted motion need (inverse kinematics of the point ``p - l3 e(psi)`` for
the actuated joints, the elbow kept), over the blend and ``TAIL`` s after it:

    cost = mean(|q'|^8)^(1/8) + 0.1 mean(|q_a''|^4)^(1/4) + 0.001 |a|^2
           + 10 max(0, max |cos q2| - 0.95)

(a smooth maximum of the joint rates, of the actuated joints' accelerations, a small
regularisation, a penalty near the elbow's stretched and folded singularities and beyond them,
where the point is out of reach and ``cos q2`` of the law of cosines leaves [-1, 1]), by
Nelder-Mead from ``a = 0`` (the plain blend) with about ``EVALS`` evaluations (the last step of
the search may add up to 2 * NB + 1); the plan is never worse than the plain blend by its own
measure. Blends longer than ``MAX_DURATION`` are not planned (the search's time grows with the
grid). The plan uses the controller's nominal arm and the buffered
reference, continued at constant velocity past the buffered span.

The cost and the search are compiled with numba (a few milliseconds per plan, once per stall);
:func:`plan_cost_reference` is the same cost in numpy, the tests' oracle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import math
import time
from typing import Any

from numba import njit
import numpy as np

NB = 3  # shaping terms per tip coordinate
N_COEF = 2 * NB
STEP = 0.02  # s: time step of the plan's prediction
TAIL = 0.5  # s planned after the blend
EVALS = 1500  # cost evaluations per plan (most plans converge in 500-1100)
MAX_DURATION = 3.0  # s: longer blends are left plain (the grid, and the search's time, grow)
SIMPLEX = 0.05  # m: initial simplex step of the search (the shaping terms peak at 1 per unit)
TOLERANCE = 1e-4  # the search stops when the simplex's costs agree this well (and its size)
W_ACC, W_REG, W_SING, SING_COS = 0.1, 1e-3, 10.0, 0.95
# 64 s^3 (1 - s)^3 s^k = 64 (s^3 - 3 s^4 + 3 s^5 - s^6) s^k: coefficients of s^0..s^(6 + NB)
_BASIS = np.zeros((NB, 7 + NB))
for _k in range(NB):
    _BASIS[_k, 3 + _k:7 + _k] = 64.0 * np.array([1.0, -3.0, 3.0, -1.0])
_BASIS_D = np.array([np.polynomial.polynomial.polyder(c) for c in _BASIS])
_BASIS_DD = np.array([np.polynomial.polynomial.polyder(c, 2) for c in _BASIS])
_BASIS_LISTS = tuple((tuple(c), tuple(d), tuple(dd))
                     for c, d, dd in zip(_BASIS, _BASIS_D, _BASIS_DD, strict=True))


def shaping(s: float) -> tuple[tuple[float, float, float], ...]:
    """
    Evaluate the shaping functions at ``s`` in [0, 1]: per term ``(w, dw/ds, d2w/ds2)``.

    Each is zero with its first two derivatives at s = 0 and s = 1.
    """
    out = []
    for c, d, dd in _BASIS_LISTS:
        w = wd = wdd = 0.0
        for coef in reversed(c):
            w = w * s + coef
        for coef in reversed(d):
            wd = wd * s + coef
        for coef in reversed(dd):
            wdd = wdd * s + coef
        out.append((w, wd, wdd))
    return tuple(out)


def combined_polynomials(coefficients: tuple[tuple[float, ...], ...]
                         ) -> tuple[tuple[tuple[float, ...], ...], ...]:
    """
    Per coordinate, ``sum_k a_k phi_k`` and its first two s-derivatives as polynomials.

    :return: per coordinate ``(w, dw/ds, d2w/ds2)``, each a tuple of coefficients from the
        highest power down (for Horner's rule).
    """
    out = []
    for a in coefficients:
        a = np.asarray(a, dtype=float)
        out.append(tuple(tuple(float(x) for x in (a @ basis)[::-1])
                         for basis in (_BASIS, _BASIS_D, _BASIS_DD)))
    return tuple(out)


@dataclass(frozen=True)
class PlanInputs:
    """
    What a plan is computed from (numpy arrays over the plan's time grid).

    :param tip_ref: planned reference positions, (n, 2).
    :param acc_ref: planned reference accelerations, (n, 2).
    :param offset: the plain blend's offset, (n, 2).
    :param offset_acc: its acceleration, (n, 2).
    :param basis: shaping functions, (NB, n), zero after the blend.
    :param basis_acc: their second time derivatives, (NB, n).
    :param psi0: the free link's absolute angle at the resume (rad).
    :param rate0: its rate (rad/s).
    :param gain: ``-m3 c3 / (I3 - m3 c3 (l3 - c3))`` (1/m): psi'' per unit of e x p''.
    :param lengths: the three link lengths (m).
    :param elbow: +1 or -1, the sign of sin q2 kept by the inverse kinematics.
    """

    tip_ref: np.ndarray
    acc_ref: np.ndarray
    offset: np.ndarray
    offset_acc: np.ndarray
    basis: np.ndarray
    basis_acc: np.ndarray
    psi0: float
    rate0: float
    gain: float
    lengths: tuple[float, float, float]
    elbow: float

    def args(self) -> tuple[Any, ...]:
        """Return the kernel's arguments after the coefficients."""
        l1, l2, l3 = self.lengths
        return (self.tip_ref, self.acc_ref, self.offset, self.offset_acc, self.basis,
                self.basis_acc, self.psi0, self.rate0, STEP, self.gain, l1, l2, l3, self.elbow)


@njit(cache=True, inline='always')
def _wrap(x):
    return x - 2.0 * math.pi * math.floor((x + math.pi) / (2.0 * math.pi))


@njit(cache=True, inline='always')
def _pow4(x):
    x2 = x * x
    return x2 * x2


@njit(cache=True, inline='always')
def _pow8(x):
    x4 = _pow4(x)
    return x4 * x4


@njit(cache=True)
def plan_cost(a, tip_ref, acc_ref, offset, offset_acc, basis, basis_acc, psi0, rate0, h, gain,
              l1, l2, l3, elbow):
    """Return the plan's cost for the coefficients ``a`` (2 * NB: x terms, then y terms)."""
    n = tip_ref.shape[0]
    nb = basis.shape[0]
    psi, w = psi0, rate0
    sum_rate = 0.0
    sum_acc = 0.0
    cos_max = 0.0
    q_prev = np.zeros(3)
    qd_prev = np.zeros(2)
    for i in range(n):
        px = tip_ref[i, 0] + offset[i, 0]
        py = tip_ref[i, 1] + offset[i, 1]
        ax = acc_ref[i, 0] + offset_acc[i, 0]
        ay = acc_ref[i, 1] + offset_acc[i, 1]
        for k in range(nb):
            px += a[k] * basis[k, i]
            py += a[nb + k] * basis[k, i]
            ax += a[k] * basis_acc[k, i]
            ay += a[nb + k] * basis_acc[k, i]
        cp, sp = math.cos(psi), math.sin(psi)
        jx = px - l3 * cp
        jy = py - l3 * sp
        c2 = (jx * jx + jy * jy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        cos_max = max(cos_max, abs(c2))  # above 1: out of reach, penalised by how far
        c2 = min(1.0, max(-1.0, c2))
        q2 = elbow * math.acos(c2)
        s2 = elbow * math.sqrt(1.0 - c2 * c2)  # sin q2
        q1 = math.atan2(jy, jx) - math.atan2(l2 * s2, l1 + l2 * c2)
        q3 = psi - q1 - q2
        if i > 0:
            r1 = _wrap(q1 - q_prev[0]) / h
            r2 = (q2 - q_prev[1]) / h
            r3 = _wrap(q3 - q_prev[2]) / h
            sum_rate += _pow8(r1) + _pow8(r2) + _pow8(r3)
            if i > 1:
                sum_acc += _pow4((r1 - qd_prev[0]) / h) + _pow4((r2 - qd_prev[1]) / h)
            qd_prev[0], qd_prev[1] = r1, r2
        q_prev[0], q_prev[1], q_prev[2] = q1, q2, q3
        # the free link, semi-implicit Euler on psi'' = gain (e(psi) x p'')
        w += h * gain * (cp * ay - sp * ax)
        psi += h * w
    reg = 0.0
    for k in range(a.shape[0]):
        reg += a[k] * a[k]
    cost = (sum_rate / (3.0 * (n - 1))) ** 0.125 + W_ACC * (sum_acc / (2.0 * (n - 2))) ** 0.25
    return cost + W_REG * reg + W_SING * max(0.0, cos_max - SING_COS)


@njit(cache=True)
def _search(tip_ref, acc_ref, offset, offset_acc, basis, basis_acc, psi0, rate0, h, gain, l1,
            l2, l3, elbow, x0, evals, step, tol):
    """Nelder-Mead from ``x0``; return the best coefficients, their cost and the evaluations."""
    m = 2 * basis.shape[0]
    simplex = np.zeros((m + 1, m))
    for j in range(m + 1):
        simplex[j] = x0
    for j in range(m):
        simplex[j + 1, j] += step
    f = np.empty(m + 1)
    for j in range(m + 1):
        f[j] = plan_cost(simplex[j], tip_ref, acc_ref, offset, offset_acc, basis, basis_acc,
                         psi0, rate0, h, gain, l1, l2, l3, elbow)
    count = m + 1
    while count < evals:
        order = np.argsort(f)
        simplex, f = simplex[order], f[order]
        size = 0.0
        for j in range(1, m + 1):
            for i in range(m):
                size = max(size, abs(simplex[j, i] - simplex[0, i]))
        if f[m] - f[0] <= tol and size <= tol:
            break
        centroid = np.zeros(m)
        for j in range(m):
            centroid += simplex[j]
        centroid /= m
        worst = simplex[m]
        xr = centroid + (centroid - worst)
        fr = plan_cost(xr, tip_ref, acc_ref, offset, offset_acc, basis, basis_acc, psi0, rate0,
                       h, gain, l1, l2, l3, elbow)
        count += 1
        if fr < f[0]:
            xe = centroid + 2.0 * (centroid - worst)
            fe = plan_cost(xe, tip_ref, acc_ref, offset, offset_acc, basis, basis_acc, psi0,
                           rate0, h, gain, l1, l2, l3, elbow)
            count += 1
            if fe < fr:
                simplex[m], f[m] = xe, fe
            else:
                simplex[m], f[m] = xr, fr
        elif fr < f[m - 1]:
            simplex[m], f[m] = xr, fr
        else:
            if fr < f[m]:  # outside contraction
                xc = centroid + 0.5 * (xr - centroid)
            else:  # inside contraction
                xc = centroid + 0.5 * (worst - centroid)
            fc = plan_cost(xc, tip_ref, acc_ref, offset, offset_acc, basis, basis_acc, psi0,
                           rate0, h, gain, l1, l2, l3, elbow)
            count += 1
            if fc < min(fr, f[m]):
                simplex[m], f[m] = xc, fc
            else:  # shrink towards the best
                for j in range(1, m + 1):
                    simplex[j] = simplex[0] + 0.5 * (simplex[j] - simplex[0])
                    f[j] = plan_cost(simplex[j], tip_ref, acc_ref, offset, offset_acc, basis,
                                     basis_acc, psi0, rate0, h, gain, l1, l2, l3, elbow)
                count += m
    best = np.argmin(f)
    return simplex[best].copy(), f[best], count


def plan_cost_reference(a: np.ndarray, inputs: PlanInputs) -> float:
    """:func:`plan_cost` in numpy over the whole grid (the tests' oracle)."""
    a = np.asarray(a, dtype=float).reshape(2, NB)
    l1, l2, l3 = inputs.lengths
    tip = inputs.tip_ref + inputs.offset + (a @ inputs.basis).T
    acc = inputs.acc_ref + inputs.offset_acc + (a @ inputs.basis_acc).T
    n = tip.shape[0]
    psi = np.empty(n)
    angle, rate = inputs.psi0, inputs.rate0
    for i in range(n):
        psi[i] = angle
        rate += STEP * inputs.gain * (np.cos(angle) * acc[i, 1] - np.sin(angle) * acc[i, 0])
        angle += STEP * rate
    j = tip - l3 * np.stack([np.cos(psi), np.sin(psi)], axis=1)
    raw = ((j ** 2).sum(axis=1) - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    c2 = np.clip(raw, -1.0, 1.0)
    q2 = inputs.elbow * np.arccos(c2)
    q1 = np.arctan2(j[:, 1], j[:, 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    q = np.stack([q1, q2, psi - q1 - q2], axis=1)
    diff = np.diff(q, axis=0)
    diff = diff - 2.0 * np.pi * np.floor((diff + np.pi) / (2.0 * np.pi))
    rates = diff / STEP
    accs = np.diff(rates[:, :2], axis=0) / STEP
    return float(np.mean(rates ** 8) ** 0.125 + W_ACC * np.mean(accs ** 4) ** 0.25
                 + W_REG * np.sum(a ** 2) + W_SING * max(0.0, np.abs(raw).max() - SING_COS))


@dataclass(frozen=True)
class RejoinPlan:
    """
    A planned rejoin: the shaping coefficients and what the search found.

    :param coefficients: ``((x terms), (y terms))``, NB each (m).
    :param cost: the plan's cost; ``plain_cost``: the plain blend's (a = 0).
    :param evals: cost evaluations the search used.
    :param seconds: how long the plan took (wall clock, for the log).
    """

    coefficients: tuple[tuple[float, ...], tuple[float, ...]]
    cost: float
    plain_cost: float
    evals: int
    seconds: float = 0.0


def link_gain(arm: Any) -> float:
    """``psi''`` per unit of ``e(psi) x p''`` for the arm's last link (1/m)."""
    l3, m3, c3, i3 = arm.lengths[2], arm.masses[2], arm.com[2], arm.inertias[2]
    return -m3 * c3 / (i3 - m3 * c3 * (l3 - c3))


def plannable(arm: Any) -> bool:
    """Return True for a 3-link arm whose last joint alone is passive (what the plan assumes)."""
    return len(arm.lengths) == 3 and tuple(arm.passive) == (False, False, True)


def plan_inputs(arm: Any, t0: float, duration: float, q: tuple[float, ...],
                qd: tuple[float, ...], tip: tuple[float, float], tip_rate: tuple[float, float],
                reference: Callable[[float], Any],
                quintic: Callable[[float, float, float, float], tuple[float, float, float]]
                ) -> PlanInputs:
    """
    Sample what a plan needs from the resume state and the reference.

    :param tip: the present tip position; ``tip_rate`` its velocity (nominal arm).
    :param reference: ``reference(t) -> (p, p', p'')``; where it raises ``ValueError`` (past
        the buffered span), the last sample it gave is continued at constant velocity.
    :param quintic: the plain blend's offset, ``quintic(tau, T, d0, v0) -> (d, d', d'')``.
    """
    n = int(round((duration + TAIL) / STEP)) + 1
    tip_ref, acc_ref = np.empty((n, 2)), np.empty((n, 2))
    last = None
    for i in range(n):
        t = t0 + i * STEP
        try:
            p, v, acc = reference(t)
            last = (t, p, v)
        except ValueError:
            if last is None:
                raise
            tl, p, v = last
            p, acc = (p[0] + v[0] * (t - tl), p[1] + v[1] * (t - tl)), (0.0, 0.0)
        tip_ref[i], acc_ref[i] = p, acc
    p0, v0, _ = reference(t0)
    d0 = (tip[0] - p0[0], tip[1] - p0[1])
    dv0 = (tip_rate[0] - v0[0], tip_rate[1] - v0[1])
    offset, offset_acc = np.zeros((n, 2)), np.zeros((n, 2))
    basis, basis_acc = np.zeros((NB, n)), np.zeros((NB, n))
    for i in range(n):
        tau = i * STEP
        for c in range(2):
            d, _, dd = quintic(tau, duration, d0[c], dv0[c])
            offset[i, c], offset_acc[i, c] = d, dd
        if tau < duration:
            for k, (w, _, wdd) in enumerate(shaping(tau / duration)):
                basis[k, i], basis_acc[k, i] = w, wdd / (duration * duration)
    return PlanInputs(tip_ref, acc_ref, offset, offset_acc, basis, basis_acc,
                      psi0=float(sum(q)), rate0=float(sum(qd)), gain=link_gain(arm),
                      lengths=tuple(float(x) for x in arm.lengths),
                      elbow=1.0 if math.sin(q[1]) >= 0.0 else -1.0)


def plan_rejoin(inputs: PlanInputs, evals: int = EVALS) -> RejoinPlan:
    """Search the shaping coefficients (:func:`plan_cost`, Nelder-Mead from the plain blend)."""
    start = time.perf_counter()
    args = inputs.args()
    plain = float(plan_cost(np.zeros(N_COEF), *args))
    a, cost, count = _search(*args, np.zeros(N_COEF), evals, SIMPLEX, TOLERANCE)
    if not math.isfinite(cost) or cost >= plain:
        a, cost = np.zeros(N_COEF), plain
    return RejoinPlan((tuple(float(x) for x in a[:NB]), tuple(float(x) for x in a[NB:])),
                      float(cost), plain, int(count), time.perf_counter() - start)


def warm_up() -> None:
    """Compile the kernels, or load them from numba's cache, before a stall needs them."""
    n = int(round((1.0 + TAIL) / STEP)) + 1
    grid = np.zeros((n, 2))
    basis = np.zeros((NB, n))
    args = (grid, grid, grid, grid, basis, basis, 1.0, 0.0, STEP, -6.0, 0.5, 0.5, 0.5, 1.0)
    plan_cost(np.zeros(N_COEF), *args)  # both entry points: plan_rejoin calls each
    _search(*args, np.zeros(N_COEF), 20, SIMPLEX, TOLERANCE)
