"""
Compiled closed loop of the 3-link arm for a batch of runs: plant, Cartesian or PD law, metrics.

The same arithmetic as the single-run path, in the same order: :class:`.Arm3` (RK4 of the
closed-form dynamics), :class:`.CartesianLaw` / :class:`.PdArmLaw` (task terms, inversion with the
singularity guard and the null-space term, robust term, forward-Euler estimates, clip) and the
scenario loop of :func:`..scenarios.run_scenario` (sample, command, update, step). It is compiled
with numba and loops over the batch axis, one run after the other, every run with its own data
(real and nominal arm, initial state, gains, limits, split, disturbance draws); docs/studies.md
says why a compiled loop and not numpy over the batch axis (measured).

Per run, the kernel keeps running accumulators of the metrics of :func:`..analysis.metrics.
arm_metrics` (window sums and extremes, the last step outside the settle band, the last finite
estimates) instead of the whole log; :mod:`.batch_runs` turns them into the metric values.
Optionally it writes the whole state and command history (``trace``), for tests and plots.

Row layouts (column indices) of the per-run arrays are the constants below.
"""

from __future__ import annotations

import math

from numba import njit
import numpy as np

# Float parameters per run, shape (B, N_FLOAT): real arm, nominal arm (Arm3 constants and link
# lengths), initial state, gains and limits (an absent limit is +inf).
REAL, NOMINAL = 0, 12  # k11, k22, k33, A, B, Cc, f1, f2, f3, l1, l2, l3
X0 = 24  # q1, q2, q3, q1', q2', q3'
LAM, KL, LK = 30, 32, 34  # Lambda (x, y), K + Lambda, K Lambda
GAMMA, SIGMA, EPS = 36, 41, 42
THETA_MAX = 43  # 5 bounds
LIMIT, SINGULAR_LIMIT = 48, 51  # per command (active joint, in joint order)
EPS_D, MU, K_NS, POSTURE = 54, 55, 56, 57  # POSTURE: 2 rest angles (joints 2, 3)
N_FLOAT = 59
# Integer parameters per run, shape (B, N_INT).
N_ACTIVE, ACTIVE = 0, 1  # ACTIVE: 3 slots, joint indices of the commands
PASSIVE_JOINT, LAW, ROBUST = 4, 5, 6  # first passive joint (-1: none); 0 cartesian, 1 pd
N_INT = 7
LAW_CARTESIAN, LAW_PD = 0, 1
# Accumulators per run, shape (B, N_ACC).
SUM_SQ, COUNT, ERR_MAX, LAST_OUT = 0, 1, 2, 3
TORQUE_PEAK = 4  # 3 slots, per command
PASSIVE_MIN, PASSIVE_MAX, PASSIVE_RATE = 7, 8, 9
DET_MIN, DET_NOMINAL_MIN, MISMATCH_MAX = 10, 11, 12
THETA_FINAL = 13  # 5 slots
THETA_SEEN = 18  # 1: a finite row was seen
FINITE = 19  # 1: the final state is finite (the run did not diverge)
N_ACC = 20
N_THETA = 5
POSTURE_RATE = 2.0  # 1/s, as in control.cartesian
RMS_START, SETTLE_BAND = 2.0, 0.01  # s, m: the windows of analysis.metrics
TIME_SLACK = 1e-9
INTERVAL_SLACK = 1e-9  # as in dynamics.disturbance


@njit(cache=True, inline='always')
def _mass(p, o, q2, q3):
    bc2 = p[o + 4] * math.cos(q2)
    ac23 = p[o + 3] * math.cos(q2 + q3)
    cc3 = p[o + 5] * math.cos(q3)
    k22, k33 = p[o + 1], p[o + 2]
    return (p[o] + 2.0 * (bc2 + ac23 + cc3), k22 + bc2 + ac23 + 2.0 * cc3, k33 + ac23 + cc3,
            k22 + 2.0 * cc3, k33 + cc3, k33)


@njit(cache=True, inline='always')
def _bias(p, o, q2, q3, w1, w2, w3):
    bs2 = p[o + 4] * math.sin(q2)
    as23 = p[o + 3] * math.sin(q2 + q3)
    cs3 = p[o + 5] * math.sin(q3)
    w23 = w2 + w3
    c3_term = cs3 * w3 * (2.0 * (w1 + w2) + w3)
    h1 = -bs2 * (2.0 * w1 * w2 + w2 * w2) - as23 * w23 * (2.0 * w1 + w23) - c3_term
    h2 = (bs2 + as23) * w1 * w1 - c3_term
    w12 = w1 + w2
    h3 = as23 * w1 * w1 + cs3 * w12 * w12
    return h1 + p[o + 6] * w1, h2 + p[o + 7] * w2, h3 + p[o + 8] * w3


@njit(cache=True, inline='always')
def _cofactors(m11, m12, m13, m22, m23, m33):
    """Cofactors of the symmetric M and 1/det(M) (Arm3.inverse, Arm3.accel)."""
    c11 = m22 * m33 - m23 * m23
    c12 = m13 * m23 - m12 * m33
    c13 = m12 * m23 - m13 * m22
    c22 = m11 * m33 - m13 * m13
    c23 = m12 * m13 - m11 * m23
    c33 = m11 * m22 - m12 * m12
    return c11, c12, c13, c22, c23, c33, 1.0 / (m11 * c11 + m12 * c12 + m13 * c13)


@njit(cache=True, inline='always')
def _accel(p, o, q2, q3, w1, w2, w3, t1, t2, t3):
    m11, m12, m13, m22, m23, m33 = _mass(p, o, q2, q3)
    h1, h2, h3 = _bias(p, o, q2, q3, w1, w2, w3)
    r1, r2, r3 = t1 - h1, t2 - h2, t3 - h3
    c11, c12, c13, c22, c23, c33, inv_det = _cofactors(m11, m12, m13, m22, m23, m33)
    return ((c11 * r1 + c12 * r2 + c13 * r3) * inv_det,
            (c12 * r1 + c22 * r2 + c23 * r3) * inv_det,
            (c13 * r1 + c23 * r2 + c33 * r3) * inv_det)


@njit(cache=True)
def rk4(p, x, t1, t2, t3, dt):
    """One RK4 step of the real arm (columns REAL of ``p``), state x (6,) updated in place."""
    q1, q2, q3, w1, w2, w3 = x[0], x[1], x[2], x[3], x[4], x[5]
    o = REAL
    a1, a2, a3 = _accel(p, o, q2, q3, w1, w2, w3, t1, t2, t3)
    h = 0.5 * dt
    b1, b2, b3 = _accel(p, o, q2 + h * w2, q3 + h * w3, w1 + h * a1, w2 + h * a2, w3 + h * a3,
                        t1, t2, t3)
    v1, v2, v3 = w1 + h * a1, w2 + h * a2, w3 + h * a3
    c1, c2, c3 = _accel(p, o, q2 + h * v2, q3 + h * v3, w1 + h * b1, w2 + h * b2, w3 + h * b3,
                        t1, t2, t3)
    u1, u2, u3 = w1 + h * b1, w2 + h * b2, w3 + h * b3
    y1, y2, y3 = w1 + dt * c1, w2 + dt * c2, w3 + dt * c3
    d1, d2, d3 = _accel(p, o, q2 + dt * u2, q3 + dt * u3, y1, y2, y3, t1, t2, t3)
    s = dt / 6.0
    x[0] = q1 + s * (w1 + 2.0 * v1 + 2.0 * u1 + y1)
    x[1] = q2 + s * (w2 + 2.0 * v2 + 2.0 * u2 + y2)
    x[2] = q3 + s * (w3 + 2.0 * v3 + 2.0 * u3 + y3)
    x[3] = w1 + s * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
    x[4] = w2 + s * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
    x[5] = w3 + s * (a3 + 2.0 * b3 + 2.0 * c3 + d3)


@njit(cache=True)
def _task_terms(p, o, q1, q2, q3, w1, w2, w3, dm):
    """Arm3.task_terms with the data at column ``o``: p, p', D (into dm, 2x3 row-major), b."""
    th2 = q1 + q2
    th3 = th2 + q3
    c1, s1, c2, s2 = math.cos(q1), math.sin(q1), math.cos(th2), math.sin(th2)
    c3, s3 = math.cos(th3), math.sin(th3)
    l1, l2, l3 = p[o + 9], p[o + 10], p[o + 11]
    j13, j23 = -l3 * s3, l3 * c3
    j12, j22 = j13 - l2 * s2, j23 + l2 * c2
    j11, j21 = j12 - l1 * s1, j22 + l1 * c1
    px, py = l1 * c1 + l2 * c2 + l3 * c3, l1 * s1 + l2 * s2 + l3 * s3
    vx, vy = j11 * w1 + j12 * w2 + j13 * w3, j21 * w1 + j22 * w2 + j23 * w3
    a1, a2, a3 = w1, w1 + w2, w1 + w2 + w3
    a1, a2, a3 = l1 * a1 * a1, l2 * a2 * a2, l3 * a3 * a3
    jdqx, jdqy = -(a1 * c1 + a2 * c2 + a3 * c3), -(a1 * s1 + a2 * s2 + a3 * s3)
    m11, m12, m13, m22, m23, m33 = _mass(p, o, q2, q3)
    c11, c12, c13, c22, c23, c33, inv_det = _cofactors(m11, m12, m13, m22, m23, m33)
    i11, i12, i13 = c11 * inv_det, c12 * inv_det, c13 * inv_det
    i22, i23, i33 = c22 * inv_det, c23 * inv_det, c33 * inv_det
    d11 = j11 * i11 + j12 * i12 + j13 * i13
    d12 = j11 * i12 + j12 * i22 + j13 * i23
    d13 = j11 * i13 + j12 * i23 + j13 * i33
    d21 = j21 * i11 + j22 * i12 + j23 * i13
    d22 = j21 * i12 + j22 * i22 + j23 * i23
    d23 = j21 * i13 + j22 * i23 + j23 * i33
    dm[0], dm[1], dm[2], dm[3], dm[4], dm[5] = d11, d12, d13, d21, d22, d23
    h1, h2, h3 = _bias(p, o, q2, q3, w1, w2, w3)
    bx = jdqx - (d11 * h1 + d12 * h2 + d13 * h3)
    by = jdqy - (d21 * h1 + d22 * h2 + d23 * h3)
    return px, py, vx, vy, bx, by


@njit(cache=True)
def _invert(p, ip, dm, wx, wy, x, raw, pinv):
    """FastArmTerms._invert: raw torques (r,) and the pseudo-inverse used (r x 2, row-major)."""
    if ip[N_ACTIVE] == 2:
        i, j = ip[ACTIVE], ip[ACTIVE + 1]
        a11, a12, a21, a22 = dm[i], dm[j], dm[3 + i], dm[3 + j]
        det = a11 * a22 - a12 * a21
        gdet = det * det
        if gdet >= p[EPS_D]:
            inv = 1.0 / det
            pinv[0], pinv[1], pinv[2], pinv[3] = a22 * inv, -a12 * inv, -a21 * inv, a11 * inv
            raw[0] = pinv[0] * wx + pinv[1] * wy
            raw[1] = pinv[2] * wx + pinv[3] * wy
            return gdet, False
        mu = p[MU]
        g11 = a11 * a11 + a12 * a12 + mu
        g12 = a11 * a21 + a12 * a22
        g22 = a21 * a21 + a22 * a22 + mu
        inv = 1.0 / (g11 * g22 - g12 * g12)
        h11, h12, h22 = g22 * inv, -g12 * inv, g11 * inv
        pinv[0], pinv[1] = a11 * h11 + a21 * h12, a11 * h12 + a21 * h22
        pinv[2], pinv[3] = a12 * h11 + a22 * h12, a12 * h12 + a22 * h22
        raw[0] = pinv[0] * wx + pinv[1] * wy
        raw[1] = pinv[2] * wx + pinv[3] * wy
        return gdet, True
    d11, d12, d13, d21, d22, d23 = dm[0], dm[1], dm[2], dm[3], dm[4], dm[5]
    g11 = d11 * d11 + d12 * d12 + d13 * d13
    g12 = d11 * d21 + d12 * d22 + d13 * d23
    g22 = d21 * d21 + d22 * d22 + d23 * d23
    gdet = abs(g11 * g22 - g12 * g12)
    singular = gdet < p[EPS_D]
    if singular:
        g11, g22 = g11 + p[MU], g22 + p[MU]
    inv = 1.0 / (g11 * g22 - g12 * g12)
    h11, h12, h22 = g22 * inv, -g12 * inv, g11 * inv
    pinv[0], pinv[1] = d11 * h11 + d21 * h12, d11 * h12 + d21 * h22
    pinv[2], pinv[3] = d12 * h11 + d22 * h12, d12 * h12 + d22 * h22
    pinv[4], pinv[5] = d13 * h11 + d23 * h12, d13 * h12 + d23 * h22
    k = p[K_NS]
    t1 = -k * x[3]
    t2 = k * (POSTURE_RATE * math.sin(p[POSTURE] - x[1]) - x[4])
    t3 = k * (POSTURE_RATE * math.sin(p[POSTURE + 1] - x[2]) - x[5])
    yx = wx - (d11 * t1 + d12 * t2 + d13 * t3)
    yy = wy - (d21 * t1 + d22 * t2 + d23 * t3)
    raw[0] = pinv[0] * yx + pinv[1] * yy + t1
    raw[1] = pinv[2] * yx + pinv[3] * yy + t2
    raw[2] = pinv[4] * yx + pinv[5] * yy + t3
    return gdet, singular


@njit(cache=True)
def _norm2x2(a, b, c, d):
    t = a * a + b * b + c * c + d * d
    det = a * d - b * c
    return math.sqrt(0.5 * (t + math.sqrt(max(t * t - 4.0 * det * det, 0.0))))


@njit(cache=True)
def _mismatch(p, ip, x, pinv, dm):
    """FastArmTerms._mismatch: the real |det(D_a D_a^T)| and ||D_a Dhat_a^+ - I||."""
    _task_terms(p, REAL, x[0], x[1], x[2], 0.0, 0.0, 0.0, dm)
    if ip[N_ACTIVE] == 2:
        i, j = ip[ACTIVE], ip[ACTIVE + 1]
        a11, a12, a21, a22 = dm[i], dm[j], dm[3 + i], dm[3 + j]
        det = a11 * a22 - a12 * a21
        p11, p12, p21, p22 = pinv[0], pinv[1], pinv[2], pinv[3]
        return det * det, _norm2x2(a11 * p11 + a12 * p21 - 1.0, a11 * p12 + a12 * p22,
                                   a21 * p11 + a22 * p21, a21 * p12 + a22 * p22 - 1.0)
    d11, d12, d13, d21, d22, d23 = dm[0], dm[1], dm[2], dm[3], dm[4], dm[5]
    g11 = d11 * d11 + d12 * d12 + d13 * d13
    g12 = d11 * d21 + d12 * d22 + d13 * d23
    g22 = d21 * d21 + d22 * d22 + d23 * d23
    p11, p12, p21, p22, p31, p32 = pinv[0], pinv[1], pinv[2], pinv[3], pinv[4], pinv[5]
    return abs(g11 * g22 - g12 * g12), _norm2x2(
        d11 * p11 + d12 * p21 + d13 * p31 - 1.0, d11 * p12 + d12 * p22 + d13 * p32,
        d21 * p11 + d22 * p21 + d23 * p31, d21 * p12 + d22 * p22 + d23 * p32 - 1.0)


@njit(cache=True)
def nan_max(current, value):
    """Return the running maximum with np.max's semantics: a NaN, once seen, stays."""
    if value != value or current != current:
        return math.nan
    return value if value > current else current


@njit(cache=True)
def _nan_min(current, value):
    if value != value or current != current:
        return math.nan
    return value if value < current else current


@njit(cache=True)
def run_arm(fp, ip, ref, draws, hold, dt, steps, acc, trace_x, trace_u, trace):
    """
    Run every row of the batch for ``steps`` control steps.

    :param fp: float parameters (B, N_FLOAT).
    :param ip: integer parameters (B, N_INT).
    :param ref: the reference at t_k = k dt, (steps, 6): p_d, p_d', p_d'' (shared by the batch).
    :param draws: disturbance per hold interval (B, intervals, 3), zeros for none.
    :param hold: disturbance hold interval (s).
    :param dt: step (s).
    :param steps: control steps N.
    :param acc: accumulators out (B, N_ACC).
    :param trace_x: states out (B, N, 6) when ``trace``.
    :param trace_u: commands out (B, N, 3) when ``trace``.
    :param trace: write the traces.
    """
    x = np.empty(6)
    dm = np.empty(6)
    dm_real = np.empty(6)
    raw = np.zeros(3)
    tau = np.zeros(3)
    pinv = np.empty(6)
    theta = np.empty(N_THETA)
    phi = np.empty(N_THETA)
    joint_tau = np.zeros(3)
    for b in range(fp.shape[0]):
        p, q = fp[b], ip[b]
        for i in range(6):
            x[i] = p[X0 + i]
        for i in range(N_THETA):
            theta[i] = 0.0
        r = q[N_ACTIVE]
        cartesian = q[LAW] == LAW_CARTESIAN
        robust = q[ROBUST] == 1
        jp = q[PASSIVE_JOINT]
        a = acc[b]
        a[SUM_SQ], a[COUNT], a[ERR_MAX], a[LAST_OUT] = 0.0, 0.0, -math.inf, -1.0
        for i in range(3):
            a[TORQUE_PEAK + i] = -math.inf
        a[PASSIVE_MIN], a[PASSIVE_MAX], a[PASSIVE_RATE] = math.inf, -math.inf, -math.inf
        a[DET_MIN], a[DET_NOMINAL_MIN], a[MISMATCH_MAX] = math.inf, math.inf, -math.inf
        a[THETA_SEEN] = 0.0
        lx, ly = p[LAM], p[LAM + 1]
        for k in range(steps):
            t = k * dt
            q1, q2, q3, w1, w2, w3 = x[0], x[1], x[2], x[3], x[4], x[5]
            px, py, vx, vy, bx, by = _task_terms(p, NOMINAL, q1, q2, q3, w1, w2, w3, dm)
            rx, ry, rvx, rvy, rax, ray = ref[k, 0], ref[k, 1], ref[k, 2], ref[k, 3], \
                ref[k, 4], ref[k, 5]
            ex, ey = px - rx, py - ry
            edx, edy = vx - rvx, vy - rvy
            sn = 0.0
            if cartesian:
                sx, sy = edx + lx * ex, edy + ly * ey
                phi[0] = 1.0
                phi[1] = w1 * w1 + w2 * w2 + w3 * w3
                phi[2] = math.hypot(rax, ray)
                phi[3] = math.hypot(edx, edy)
                phi[4] = math.hypot(ex, ey)
                rho = (theta[0] + theta[1] * phi[1] + theta[2] * phi[2] + theta[3] * phi[3]
                       + theta[4] * phi[4])
                sn = math.hypot(sx, sy)
                if robust:
                    c = rho * rho / (rho * sn + p[EPS])
                    dvx, dvy = -c * sx, -c * sy
                else:
                    dvx = dvy = 0.0
                ux = rax - p[KL] * edx - p[LK] * ex + dvx
                uy = ray - p[KL + 1] * edy - p[LK + 1] * ey + dvy
                gdet, singular = _invert(p, q, dm, ux - bx, uy - by, x, raw, pinv)
            else:
                ux = -p[KL] * edx - p[LK] * ex
                uy = -p[KL + 1] * edy - p[LK + 1] * ey
                gdet, singular = _invert(p, q, dm, ux, uy, x, raw, pinv)
            lim = SINGULAR_LIMIT if singular else LIMIT
            for i in range(r):  # clip (base.clip); no limit (+inf): untouched, NaN included
                bound = p[lim + i]
                tau[i] = raw[i] if bound == math.inf else min(bound, max(-bound, raw[i]))
            det_real, mismatch = _mismatch(p, q, x, pinv, dm_real)
            # metrics of the sampled step (analysis.metrics.arm_metrics)
            err = math.sqrt(ex * ex + ey * ey)
            if t >= RMS_START - TIME_SLACK:
                a[SUM_SQ] += err * err
                a[COUNT] += 1.0
                a[ERR_MAX] = nan_max(a[ERR_MAX], abs(err))
            if not err < SETTLE_BAND:
                a[LAST_OUT] = k
            for i in range(r):
                a[TORQUE_PEAK + i] = nan_max(a[TORQUE_PEAK + i], abs(tau[i]))
            if jp >= 0:
                a[PASSIVE_MIN] = _nan_min(a[PASSIVE_MIN], x[jp])
                a[PASSIVE_MAX] = nan_max(a[PASSIVE_MAX], x[jp])
                a[PASSIVE_RATE] = nan_max(a[PASSIVE_RATE], abs(x[3 + jp]))
            if math.isfinite(det_real):
                a[DET_MIN] = min(a[DET_MIN], abs(det_real))
            if math.isfinite(gdet):
                a[DET_NOMINAL_MIN] = min(a[DET_NOMINAL_MIN], abs(gdet))
            if math.isfinite(mismatch):
                a[MISMATCH_MAX] = max(a[MISMATCH_MAX], mismatch)
            if cartesian:
                finite = True
                for i in range(N_THETA):
                    finite = finite and math.isfinite(theta[i])
                if finite or k == steps - 1 and a[THETA_SEEN] == 0.0:
                    for i in range(N_THETA):
                        a[THETA_FINAL + i] = theta[i]
                    a[THETA_SEEN] = 1.0 if finite else 0.0
                if robust:  # _adapt: forward Euler, then the optional bounds
                    sigma = p[SIGMA]
                    for i in range(N_THETA):
                        theta[i] += dt * p[GAMMA + i] * (sn * phi[i] - sigma * theta[i])
                    for i in range(N_THETA):
                        if p[THETA_MAX + i] != math.inf:
                            theta[i] = min(theta[i], p[THETA_MAX + i])
            if trace:
                for i in range(6):
                    trace_x[b, k, i] = x[i]
                for i in range(r):
                    trace_u[b, k, i] = tau[i]
            # plant step: command to the actuated joints, plus the held disturbance
            joint_tau[0] = joint_tau[1] = joint_tau[2] = 0.0
            for i in range(r):
                joint_tau[q[ACTIVE + i]] = tau[i]
            interval = max(0, int(math.floor(t / hold + INTERVAL_SLACK)))
            d = draws[b, interval]
            rk4(p, x, joint_tau[0] + d[0], joint_tau[1] + d[1], joint_tau[2] + d[2], dt)
        finite = True
        for i in range(6):
            finite = finite and math.isfinite(x[i])
        a[FINITE] = 1.0 if finite else 0.0
