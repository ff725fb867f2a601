"""
Compiled closed loop of the single space-manipulator joint for a batch of runs: MRAC or PD.

The arithmetic and its order are those of :mod:`..dynamics.space_joint` (RK4 with the friction
re-evaluated per stage), :class:`.MracLaw` / :class:`.PdJointLaw` (reference model by RK4 on the
continuous command, robust term, forward-Euler gains, clip) and the scenario loop; see
:mod:`.arm_kernel` for the layout conventions. The command r(t) is shared by the batch and
comes in as three arrays: r(t_k), r(t_k + dt/2) and r(t_k + dt).
"""

from __future__ import annotations

import math

from numba import njit
import numpy as np
from robust_adaptive_control.batch.arm_kernel import nan_max

# Float parameters per run, shape (B, N_FLOAT).
ALPHA0, ALPHA1, BETA, F_V, F_C = 0, 1, 2, 3, 4  # the plant
X0 = 5  # th, th'
A0, A1, B = 7, 8, 9  # the reference model
P12, P22 = 10, 11  # row 2 of the Lyapunov matrix P (ehat = p12 e + p22 e')
F_MAX, PHI = 12, 13
GAMMA = 14  # 3
K_BOUND = 17  # 3, +inf for none
LIMIT = 20  # +inf for none
KP, KD = 21, 22  # the PD baseline
N_FLOAT = 23
# Integer parameters per run.
LAW, ROBUST, ADAPTATION = 0, 1, 2
N_INT = 3
LAW_MRAC, LAW_PD = 0, 1
# Accumulators per run.
SUM_SQ, COUNT, ERR_MAX, INPUT_PEAK = 0, 1, 2, 3
GAINS_FINAL = 4  # 3
GAINS_SEEN = 7
FINITE = 8  # 1: the final state is finite (the run did not diverge)
N_ACC = 9
RMS_START, MAX_START = 20.0, 100.0  # s: the windows of analysis.metrics.mrac_metrics
TIME_SLACK = 1e-9
INTERVAL_SLACK = 1e-9


@njit(cache=True)
def sine_samples(amplitude, omega, dt, steps):
    """Return r at t_k, t_k + dt/2 and t_k + dt (t_k = k dt), as planning.sine.sine_reference."""
    out = np.empty((3, steps))
    h = 0.5 * dt
    for k in range(steps):
        t = k * dt
        out[0, k] = amplitude * math.sin(omega * t)
        out[1, k] = amplitude * math.sin(omega * (t + h))
        out[2, k] = amplitude * math.sin(omega * (t + dt))
    return out


@njit(cache=True, inline='always')
def _accel(p, th, w, u, d):
    f = p[F_V] * w + p[F_C] * (1.0 if w > 0.0 else (-1.0 if w < 0.0 else 0.0))
    return -p[ALPHA1] * w - p[ALPHA0] * th + p[BETA] * (u - f + d)


@njit(cache=True)
def _rk4(p, th, w, u, d, dt):
    h = 0.5 * dt
    a1 = _accel(p, th, w, u, d)
    v2 = w + h * a1
    a2 = _accel(p, th + h * w, v2, u, d)
    v3 = w + h * a2
    a3 = _accel(p, th + h * v2, v3, u, d)
    v4 = w + dt * a3
    a4 = _accel(p, th + dt * v3, v4, u, d)
    s = dt / 6.0
    return th + s * (w + 2.0 * v2 + 2.0 * v3 + v4), w + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


@njit(cache=True)
def run_joint(fp, ip, r, draws, hold, dt, steps, acc, trace_x, trace_u, trace):
    """
    Run every row of the batch for ``steps`` control steps.

    :param fp: float parameters (B, N_FLOAT).
    :param ip: integer parameters (B, N_INT).
    :param r: the command (3, steps): r(t_k), r(t_k + dt/2), r(t_k + dt).
    :param draws: disturbance per hold interval (B, intervals), zeros for none.
    :param hold: disturbance hold interval (s).
    :param dt: step (s).
    :param steps: control steps N.
    :param acc: accumulators out (B, N_ACC).
    :param trace_x: states out (B, N, 2) when ``trace``.
    :param trace_u: commands out (B, N, 1) when ``trace``.
    :param trace: write the traces.
    """
    for b in range(fp.shape[0]):
        p, q = fp[b], ip[b]
        th, w = p[X0], p[X0 + 1]
        thm, thmd = 0.0, 0.0
        k0 = k1 = k2 = 0.0
        mrac = q[LAW] == LAW_MRAC
        robust, adaptation = q[ROBUST] == 1, q[ADAPTATION] == 1
        a0, a1, bm = p[A0], p[A1], p[B]
        a = acc[b]
        a[SUM_SQ], a[COUNT], a[ERR_MAX], a[INPUT_PEAK] = 0.0, 0.0, -math.inf, -math.inf
        a[GAINS_SEEN] = 0.0
        h = 0.5 * dt
        s6 = dt / 6.0
        for k in range(steps):
            t = k * dt
            r0 = r[0, k]
            e, ed = th - thm, w - thmd
            if mrac:
                ehat = p[P12] * e + p[P22] * ed
                if not robust:
                    v = 0.0
                elif p[PHI] > 0.0:
                    z = ehat / p[PHI]
                    v = -p[F_MAX] * (1.0 if z > 1.0 else (-1.0 if z < -1.0 else z))
                else:
                    v = -p[F_MAX] * (1.0 if ehat > 0.0 else (-1.0 if ehat < 0.0 else 0.0))
                u_raw = k0 * r0 + k1 * th + k2 * w + v
            else:
                ehat = 0.0
                u_raw = -p[KP] * e - p[KD] * ed
            u = u_raw if p[LIMIT] == math.inf else min(p[LIMIT], max(-p[LIMIT], u_raw))
            if t >= RMS_START - TIME_SLACK:
                a[SUM_SQ] += e * e
                a[COUNT] += 1.0
            if t >= MAX_START - TIME_SLACK:
                a[ERR_MAX] = nan_max(a[ERR_MAX], abs(e))
            a[INPUT_PEAK] = nan_max(a[INPUT_PEAK], abs(u))
            if mrac:
                finite = math.isfinite(k0) and math.isfinite(k1) and math.isfinite(k2)
                if finite or k == steps - 1 and a[GAINS_SEEN] == 0.0:
                    a[GAINS_FINAL], a[GAINS_FINAL + 1], a[GAINS_FINAL + 2] = k0, k1, k2
                    a[GAINS_SEEN] = 1.0 if finite else 0.0
                if adaptation:
                    k0 -= dt * p[GAMMA] * ehat * r0
                    k1 -= dt * p[GAMMA + 1] * ehat * th
                    k2 -= dt * p[GAMMA + 2] * ehat * w
                    if p[K_BOUND] != math.inf:  # the bounds are given for all three or none
                        k0 = min(p[K_BOUND], max(-p[K_BOUND], k0))
                        k1 = min(p[K_BOUND + 1], max(-p[K_BOUND + 1], k1))
                        k2 = min(p[K_BOUND + 2], max(-p[K_BOUND + 2], k2))
            # the reference model over [t, t + dt] (ReferenceModel.advance)
            r1, r2 = r[1, k], r[2, k]
            c1 = bm * r0 - a1 * thmd - a0 * thm
            v2 = thmd + h * c1
            c2 = bm * r1 - a1 * v2 - a0 * (thm + h * thmd)
            v3 = thmd + h * c2
            c3 = bm * r1 - a1 * v3 - a0 * (thm + h * v2)
            v4 = thmd + dt * c3
            c4 = bm * r2 - a1 * v4 - a0 * (thm + dt * v3)
            thm, thmd = (thm + s6 * (thmd + 2.0 * v2 + 2.0 * v3 + v4),
                         thmd + s6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4))
            if trace:
                trace_x[b, k, 0], trace_x[b, k, 1] = th, w
                trace_u[b, k, 0] = u
            interval = max(0, int(math.floor(t / hold + INTERVAL_SLACK)))
            th, w = _rk4(p, th, w, u, draws[b, interval], dt)
        a[FINITE] = 1.0 if math.isfinite(th) and math.isfinite(w) else 0.0
