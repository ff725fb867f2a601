"""
Inverse kinematics of the 3-link planar arm and forward kinematics.

Source: docs/theory.md section 1.6 (initial state: IK for a tip point with the passive angle
given) and 1.2 (tip position). The IK and :func:`joint_positions` (every joint and the tip, for
drawing the arm) work on plain floats; :func:`forward_kinematics_batch` is the numpy version
used on joint grids (singularity maps) and as a test oracle.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import acos
from math import atan2
from math import cos
from math import hypot
from math import pi
from math import remainder
from math import sin

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams

Joint3 = tuple[float, float, float]

# Rounding slack on the law-of-cosines argument, so points exactly on the reach limit solve.
_ACOS_SLACK = 1e-12
# Below this |l2 + l3 e^{i q3}| (m) links 2 and 3 fold onto joint 2 and q2 is undefined.
_MIN_FOLDED_LENGTH = 1e-12


def _wrap(angle: float) -> float:
    """Angle wrapped to [-pi, pi] (rad)."""
    return remainder(angle, 2.0 * pi)


def inverse_kinematics_3link(params: PlanarArmParams, p: Sequence[float], q3: float,
                             elbow: int = 1) -> Joint3:
    """
    Joint angles that put the tip of a 3-link planar arm at ``p`` with the third angle given.

    Links 2 and 3 with ``q3`` fixed act as one rigid link of length
    ``L = |l2 + l3 e^{i q3}|`` at angle ``beta`` to link 2; the two-link law of cosines then
    gives ``gam = q2 + beta`` (theory 1.6)::

        gam = elbow * acos((|p|^2 - l1^2 - L^2) / (2 l1 L))
        q1  = atan2(p_y, p_x) - atan2(L sin gam, l1 + L cos gam),   q2 = gam - beta

    :param params: arm data; must have exactly three links (lengths in m).
    :param p: tip position (x, y) (m).
    :param q3: third joint angle (rad), e.g. the passive joint's rest angle.
    :param elbow: +1 or -1, the sign of ``gam`` (which of the two mirror solutions).
    :return: ``(q1, q2, q3)`` (rad), q1 and q2 wrapped to [-pi, pi].
    :raises ValueError: if the arm is not 3-link, ``elbow`` is not +-1, a value is not finite,
        or ``p`` is out of reach for this ``q3``.
    """
    if params.n != 3:
        raise ValueError(f'the 3-link inverse kinematics needs a 3-link arm (got {params.n})')
    if elbow not in (1, -1):
        raise ValueError(f'elbow must be +1 or -1 (got {elbow!r})')
    px, py = (float(v) for v in p)
    q3 = float(q3)
    if not all(np.isfinite((px, py, q3))):
        raise ValueError(f'p = ({px}, {py}) m and q3 = {q3} rad must be finite numbers')
    l1, l2, l3 = params.lengths
    rx, ry = l2 + l3 * cos(q3), l3 * sin(q3)
    length = hypot(rx, ry)
    if length < _MIN_FOLDED_LENGTH:
        raise ValueError(
            f'with q3 = {q3:.4f} rad links 2 and 3 fold back onto joint 2 (l2 = l3), so the '
            'tip stays on the circle of radius l1 and q2 is undefined; choose another q3')
    radius = hypot(px, py)
    cos_gam = (radius * radius - l1 * l1 - length * length) / (2.0 * l1 * length)
    if abs(cos_gam) > 1.0 + _ACOS_SLACK:
        raise ValueError(
            f'the point ({px:.4f}, {py:.4f}) m (radius {radius:.4f} m) is out of reach with '
            f'q3 = {q3:.4f} rad: the tip can then only reach radii between '
            f'{abs(l1 - length):.4f} m and {l1 + length:.4f} m')
    gam = elbow * acos(min(1.0, max(-1.0, cos_gam)))
    beta = atan2(ry, rx)
    q1 = atan2(py, px) - atan2(length * sin(gam), l1 + length * cos(gam))
    return (_wrap(q1), _wrap(gam - beta), q3)


def initial_configuration(params: PlanarArmParams, p0: Sequence[float], q3: float = pi / 2,
                          elbow: int = 1) -> Joint3:
    """
    Solve theory 1.6 for the initial joint angles: IK of ``p0`` with passive angle ``q3 = pi/2``.

    The arm starts at rest there; with the default data and ``p0 = p_d(0) + (0.05, -0.05)``
    = (0.25, -0.05) m this gives ``q0 = (-2.58014, 2.10548, 1.57080)`` rad.

    :param params: arm data (3 links).
    :param p0: initial tip position (x, y) (m).
    :param q3: initial passive angle (rad).
    :param elbow: +1 or -1 (see :func:`inverse_kinematics_3link`).
    :return: ``(q1, q2, q3)`` (rad).
    :raises ValueError: as :func:`inverse_kinematics_3link`.
    """
    return inverse_kinematics_3link(params, p0, q3, elbow)


def joint_positions(lengths: Sequence[float],
                    q: Sequence[float]) -> tuple[tuple[float, float], ...]:
    """
    Positions of the base, of every joint and of the tip of a planar arm (theory 1.2).

    Point ``i + 1`` is ``sum_(a <= i) l_a e(th_a)`` with ``th_a = q_1 + ... + q_a``: the base is
    point 0 (the origin), joint ``i + 1`` is point ``i`` and the tip is the last point.

    :param lengths: link lengths l_i (m).
    :param q: joint angles (rad), one per link.
    :return: ``n + 1`` points (x, y) (m).
    :raises ValueError: ``q`` and ``lengths`` differ in length.
    """
    if len(q) != len(lengths):
        raise ValueError(f'{len(q)} joint angles for an arm of {len(lengths)} links')
    x = y = th = 0.0
    points = [(0.0, 0.0)]
    for length, angle in zip(lengths, q, strict=True):
        th += angle
        x += length * cos(th)
        y += length * sin(th)
        points.append((x, y))
    return tuple(points)


def forward_kinematics_batch(params: PlanarArmParams, q: ArrayLike) -> NDArray[np.float64]:
    """
    Tip positions ``p = sum_a l_a e(th_a)`` for many configurations at once (theory 1.2).

    :param params: arm data (n links, lengths in m).
    :param q: joint angles (rad), shape (..., n).
    :return: tip positions (m), shape (..., 2).
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (params.n,):
        raise ValueError(f'q must have shape (..., {params.n}) (got {q.shape})')
    th = np.cumsum(q, axis=-1)
    lengths = np.asarray(params.lengths)
    return np.stack([np.cos(th) @ lengths, np.sin(th) @ lengths], axis=-1)
