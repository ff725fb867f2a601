"""
Closed-form 3-link planar arm in plain Python floats: the 1 kHz hot path.

Source: docs/theory.md section 1.1 (closed form for n = 3) and 1.2-1.3. On 3x3 problems numpy's
per-call overhead dominates, so these functions work on floats and tuples; the vectorised
:mod:`.planar_arm` functions are their test oracle (``test/test_arm3.py``).
"""

from __future__ import annotations

from math import cos
from math import sin

from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams

Vec3 = tuple[float, float, float]
Sym3 = tuple[float, float, float, float, float, float]  # M11, M12, M13, M22, M23, M33


class Arm3:
    """
    Plain-float dynamics and kinematics of a 3-link planar arm (any active/passive split).

    :param params: link data; must have exactly three links.
    """

    __slots__ = ('params', 'l1', 'l2', 'l3', 'A', 'B', 'Cc', 'k11', 'k22', 'k33',
                 'f1', 'f2', 'f3')

    def __init__(self, params: PlanarArmParams) -> None:
        if params.n != 3:
            raise ValueError(f'Arm3 needs a 3-link arm (got {params.n} links)')
        self.params = params
        l1, l2, l3 = params.lengths
        _, lc2, lc3 = params.com
        m1, m2, m3 = params.masses
        i1, i2, i3 = params.inertias
        lc1 = params.com[0]
        self.l1, self.l2, self.l3 = l1, l2, l3
        self.A = m3 * l1 * lc3
        self.B = (m2 * lc2 + m3 * l2) * l1
        self.Cc = m3 * l2 * lc3
        self.k33 = i3 + m3 * lc3 * lc3
        self.k22 = i2 + m2 * lc2 * lc2 + m3 * l2 * l2 + self.k33
        self.k11 = i1 + m1 * lc1 * lc1 + (m2 + m3) * l1 * l1 + self.k22
        self.f1, self.f2, self.f3 = params.friction

    def mass_matrix(self, q2: float, q3: float) -> Sym3:
        """Upper triangle of M(q) (M does not depend on q1), kg m^2."""
        bc2 = self.B * cos(q2)
        ac23 = self.A * cos(q2 + q3)
        cc3 = self.Cc * cos(q3)
        return (self.k11 + 2.0 * (bc2 + ac23 + cc3), self.k22 + bc2 + ac23 + 2.0 * cc3,
                self.k33 + ac23 + cc3, self.k22 + 2.0 * cc3, self.k33 + cc3, self.k33)

    def bias(self, q2: float, q3: float, w1: float, w2: float, w3: float) -> Vec3:
        """h(q, q') plus viscous friction (N m); closed form of theory 1.1."""
        bs2 = self.B * sin(q2)
        as23 = self.A * sin(q2 + q3)
        cs3 = self.Cc * sin(q3)
        w23 = w2 + w3
        c3_term = cs3 * w3 * (2.0 * (w1 + w2) + w3)
        h1 = -bs2 * (2.0 * w1 * w2 + w2 * w2) - as23 * w23 * (2.0 * w1 + w23) - c3_term
        h2 = (bs2 + as23) * w1 * w1 - c3_term
        w12 = w1 + w2
        h3 = as23 * w1 * w1 + cs3 * w12 * w12
        return (h1 + self.f1 * w1, h2 + self.f2 * w2, h3 + self.f3 * w3)

    @staticmethod
    def inverse(m: Sym3) -> Sym3:
        """Upper triangle of M^{-1} for a symmetric positive definite 3x3 M."""
        m11, m12, m13, m22, m23, m33 = m
        c11 = m22 * m33 - m23 * m23
        c12 = m13 * m23 - m12 * m33
        c13 = m12 * m23 - m13 * m22
        c22 = m11 * m33 - m13 * m13
        c23 = m12 * m13 - m11 * m23
        c33 = m11 * m22 - m12 * m12
        inv_det = 1.0 / (m11 * c11 + m12 * c12 + m13 * c13)
        return (c11 * inv_det, c12 * inv_det, c13 * inv_det, c22 * inv_det, c23 * inv_det,
                c33 * inv_det)

    def accel(self, q2: float, q3: float, w1: float, w2: float, w3: float,
              t1: float, t2: float, t3: float) -> Vec3:
        """Joint accelerations for joint torques (t1, t2, t3) (N m, disturbance included)."""
        m11, m12, m13, m22, m23, m33 = self.mass_matrix(q2, q3)
        h1, h2, h3 = self.bias(q2, q3, w1, w2, w3)
        r1, r2, r3 = t1 - h1, t2 - h2, t3 - h3
        c11 = m22 * m33 - m23 * m23
        c12 = m13 * m23 - m12 * m33
        c13 = m12 * m23 - m13 * m22
        c22 = m11 * m33 - m13 * m13
        c23 = m12 * m13 - m11 * m23
        c33 = m11 * m22 - m12 * m12
        inv_det = 1.0 / (m11 * c11 + m12 * c12 + m13 * c13)
        return ((c11 * r1 + c12 * r2 + c13 * r3) * inv_det,
                (c12 * r1 + c22 * r2 + c23 * r3) * inv_det,
                (c13 * r1 + c23 * r2 + c33 * r3) * inv_det)

    def rk4_step(self, x: tuple[float, ...], t1: float, t2: float, t3: float,
                 dt: float) -> tuple[float, ...]:
        """
        One classic RK4 step of x = (q1, q2, q3, q1', q2', q3') with joint torques held.

        :param t1, t2, t3: joint torques over the step (N m): actuator plus disturbance; a
            passive joint's actuator share must already be zero.
        :param dt: step (s).
        """
        q1, q2, q3, w1, w2, w3 = x
        acc = self.accel
        a1, a2, a3 = acc(q2, q3, w1, w2, w3, t1, t2, t3)
        h = 0.5 * dt
        b1, b2, b3 = acc(q2 + h * w2, q3 + h * w3, w1 + h * a1, w2 + h * a2, w3 + h * a3,
                         t1, t2, t3)
        v1, v2, v3 = w1 + h * a1, w2 + h * a2, w3 + h * a3
        c1, c2, c3 = acc(q2 + h * v2, q3 + h * v3, w1 + h * b1, w2 + h * b2, w3 + h * b3,
                         t1, t2, t3)
        u1, u2, u3 = w1 + h * b1, w2 + h * b2, w3 + h * b3
        y1, y2, y3 = w1 + dt * c1, w2 + dt * c2, w3 + dt * c3
        d1, d2, d3 = acc(q2 + dt * u2, q3 + dt * u3, y1, y2, y3, t1, t2, t3)
        s = dt / 6.0
        return (q1 + s * (w1 + 2.0 * v1 + 2.0 * u1 + y1),
                q2 + s * (w2 + 2.0 * v2 + 2.0 * u2 + y2),
                q3 + s * (w3 + 2.0 * v3 + 2.0 * u3 + y3),
                w1 + s * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
                w2 + s * (a2 + 2.0 * b2 + 2.0 * c2 + d2),
                w3 + s * (a3 + 2.0 * b3 + 2.0 * c3 + d3))

    def tip(self, q1: float, q2: float, q3: float) -> tuple[float, float]:
        """Tip position p (m)."""
        th2 = q1 + q2
        th3 = th2 + q3
        return (self.l1 * cos(q1) + self.l2 * cos(th2) + self.l3 * cos(th3),
                self.l1 * sin(q1) + self.l2 * sin(th2) + self.l3 * sin(th3))

    def task_terms(self, q1: float, q2: float, q3: float, w1: float, w2: float,
                   w3: float) -> tuple[tuple[float, float], tuple[float, float],
                                       tuple[float, ...], tuple[float, float]]:
        """
        Everything the Cartesian law needs from the model at (q, q').

        :return: ``(p, p', D, b)``: tip position (m), tip velocity (m/s), D = J M^{-1} as a
            row-major 2x3 tuple (D_a is its active columns), and b = J'q' - J M^{-1} (h + F q')
            (m/s^2), all computed with this instance's (e.g. nominal) data.
        """
        th2 = q1 + q2
        th3 = th2 + q3
        c1, s1, c2, s2, c3, s3 = cos(q1), sin(q1), cos(th2), sin(th2), cos(th3), sin(th3)
        l1, l2, l3 = self.l1, self.l2, self.l3
        # J columns: J[:, k] = sum_{a >= k} l_a n(th_a), n = (-sin, cos).
        j13, j23 = -l3 * s3, l3 * c3
        j12, j22 = j13 - l2 * s2, j23 + l2 * c2
        j11, j21 = j12 - l1 * s1, j22 + l1 * c1
        p = (l1 * c1 + l2 * c2 + l3 * c3, l1 * s1 + l2 * s2 + l3 * s3)
        pd = (j11 * w1 + j12 * w2 + j13 * w3, j21 * w1 + j22 * w2 + j23 * w3)
        a1, a2, a3 = w1, w1 + w2, w1 + w2 + w3
        a1, a2, a3 = l1 * a1 * a1, l2 * a2 * a2, l3 * a3 * a3
        jdq = (-(a1 * c1 + a2 * c2 + a3 * c3), -(a1 * s1 + a2 * s2 + a3 * s3))
        i11, i12, i13, i22, i23, i33 = self.inverse(self.mass_matrix(q2, q3))
        d11 = j11 * i11 + j12 * i12 + j13 * i13
        d12 = j11 * i12 + j12 * i22 + j13 * i23
        d13 = j11 * i13 + j12 * i23 + j13 * i33
        d21 = j21 * i11 + j22 * i12 + j23 * i13
        d22 = j21 * i12 + j22 * i22 + j23 * i23
        d23 = j21 * i13 + j22 * i23 + j23 * i33
        h1, h2, h3 = self.bias(q2, q3, w1, w2, w3)
        b = (jdq[0] - (d11 * h1 + d12 * h2 + d13 * h3), jdq[1] - (d21 * h1 + d22 * h2 + d23 * h3))
        return p, pd, (d11, d12, d13, d21, d22, d23), b

    def kinetic_energy(self, x: tuple[float, ...]) -> float:
        """T = (1/2) q'^T M q' (J) for the state x = (q, q')."""
        _, q2, q3, w1, w2, w3 = x
        m11, m12, m13, m22, m23, m33 = self.mass_matrix(q2, q3)
        return 0.5 * (m11 * w1 * w1 + m22 * w2 * w2 + m33 * w3 * w3) + (
            m12 * w1 * w2 + m13 * w1 * w3 + m23 * w2 * w3)
