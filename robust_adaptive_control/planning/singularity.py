"""
Dynamic-singularity map of an underactuated planar arm and the singularity-free path check.

Source: docs/theory.md section 1.5 (Steps 1-3, after Shin & Lee: "dynamically singular" where
``g(q) = |det(D_a D_a^T)|`` falls below ``eps_d``) and 1.3 (``D_a = J M^{-1} S^T``).

Step 1 evaluates g on a joint grid: a vectorised closed form for 3-link arms (any active/passive
split), a per-configuration loop over :mod:`..dynamics.planar_arm` for other link counts.
Step 2 classifies 5 mm radius bins of the tip images as reachable, semi-singular or
nonsingular (planar shortcut: g and |p| do not depend on q1). Step 3 accepts a path only if
every sample lies in a nonsingular bin. :func:`occupancy_map` is the general fallback of
Step 2 (full joint grid rasterised into Cartesian cells). The caches (in memory and on disk)
are :mod:`.singularity_cache`.
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
import itertools
import json
import math
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.dynamics.planar_arm import decoupling_matrix
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.circle import circle_path_samples
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.kinematics import forward_kinematics_batch

Array = NDArray[np.float64]

DEFAULT_EPS_D = 1e-2
DEFAULT_RESOLUTION_DEG = 0.25
DEFAULT_BIN_WIDTH = 0.005

UNREACHABLE = 0
SEMI_SINGULAR = 1
NONSINGULAR = 2
REGION_NAMES = ('unreachable', 'semi-singular', 'nonsingular')

TASK_DIM = 2
# The per-configuration loop (n != 3) costs about 0.1 ms per point: cap it at about 20 s.
MAX_LOOP_POINTS = 200_000
# Rows of the (q2, q3) grid per vectorised chunk: 24 x 1441 temporaries (280 kB) stay in cache;
# measured 0.11 s per default map against 0.28 s unchunked (benchmarks/bench_singularity.py).
_CHUNK_ROWS = 24
_CACHE_FORMAT = 2  # part of the map key: bump it when the stored arrays change



# ---------------------------------------------------------------- Step 1: g(q) on arrays


def _check_task_rank(params: PlanarArmParams) -> None:
    if params.r < TASK_DIM:
        raise ValueError(
            f'the arm has {params.r} active joint(s) but the task has {TASK_DIM} coordinates: '
            'D_a D_a^T is then singular everywhere and the Cartesian controller cannot work')


def _j_adjugate(arm: Arm3, c2: Array, s2: Array, c3: Array,
                s3: Array) -> tuple[list[Array], list[Array], Array]:
    """
    Rows of ``J adj(M)`` and ``det M`` at q1 = 0 from cosines and sines of q2, q3 (broadcast).

    ``D = J M^{-1} = J adj(M) / det M``; M is the closed form of theory 1.1, adj(M) its cofactor
    matrix (M symmetric), J the tip Jacobian of theory 1.2 with th1 = 0.
    """
    c23, s23 = c2 * c3 - s2 * s3, s2 * c3 + c2 * s3
    bc2, ac23, cc3 = arm.B * c2, arm.A * c23, arm.Cc * c3
    m11 = arm.k11 + 2.0 * (bc2 + ac23 + cc3)
    m12 = arm.k22 + bc2 + ac23 + 2.0 * cc3
    m13 = arm.k33 + ac23 + cc3
    m22 = arm.k22 + 2.0 * cc3
    m23 = arm.k33 + cc3
    m33 = arm.k33
    a11, a12, a13 = m22 * m33 - m23 * m23, m13 * m23 - m12 * m33, m12 * m23 - m13 * m22
    a22, a23, a33 = m11 * m33 - m13 * m13, m12 * m13 - m11 * m23, m11 * m22 - m12 * m12
    adj = ((a11, a12, a13), (a12, a22, a23), (a13, a23, a33))
    det_m = m11 * a11 + m12 * a12 + m13 * a13
    j13, j23 = -arm.l3 * s23, arm.l3 * c23
    j12, j22 = j13 - arm.l2 * s2, j23 + arm.l2 * c2
    jac = ((j12, j12, j13), (j22 + arm.l1, j22, j23))  # th1 = 0: n(th1) = (0, 1)
    rows = [[row[0] * adj[0][k] + row[1] * adj[1][k] + row[2] * adj[2][k] for k in range(3)]
            for row in jac]
    return rows[0], rows[1], det_m


def _gram_det_cs(arm: Arm3, active: tuple[int, ...], c2: Array, s2: Array, c3: Array,
                 s3: Array) -> Array:
    """
    ``det(D_a D_a^T)`` by Cauchy-Binet: the sum of the squared 2x2 minors of D_a.

    For r = 2 this is ``det(D_a)^2``; every term is a square, so g >= 0 without round-off sign
    trouble.
    """
    top, bottom, det_m = _j_adjugate(arm, c2, s2, c3, s3)
    total = 0.0
    for j, k in itertools.combinations(active, 2):
        minor = top[j] * bottom[k] - top[k] * bottom[j]
        total = total + minor * minor
    det2 = det_m * det_m
    return total / (det2 * det2)


def decoupling_matrix_3link(params: PlanarArmParams, q: ArrayLike) -> Array:
    """
    Vectorised ``D_a = J M^{-1} S^T`` of a 3-link arm (theory 1.3) for any active/passive split.

    :param params: 3-link arm data.
    :param q: joint angles (rad), shape (..., 3).
    :return: D_a (m/(N m s^2) = 1/(kg m)), shape (..., 2, r), columns in active-joint order.
    """
    if params.n != 3:
        raise ValueError(f'the closed form needs a 3-link arm (got {params.n} links)')
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (3,):
        raise ValueError(f'q must have shape (..., 3) (got {q.shape})')
    top, bottom, det_m = _j_adjugate(Arm3(params), np.cos(q[..., 1]), np.sin(q[..., 1]),
                                     np.cos(q[..., 2]), np.sin(q[..., 2]))
    d0 = np.stack([top[k] / det_m for k in params.active], axis=-1)
    d1 = np.stack([bottom[k] / det_m for k in params.active], axis=-1)
    # The map was built at th1 = 0; a base rotation q1 rotates the tip acceleration.
    c1, s1 = np.cos(q[..., 0])[..., None], np.sin(q[..., 0])[..., None]
    return np.stack([c1 * d0 - s1 * d1, s1 * d0 + c1 * d1], axis=-2)


def gram_det(params: PlanarArmParams, q: ArrayLike) -> float:
    """
    ``g(q) = |det(D_a D_a^T)|`` at one configuration, from the general n-link model (theory 1.5).

    :param params: arm data (any n).
    :param q: joint angles (rad), shape (n,).
    :return: g (units of D_a squared, SI).
    """
    d_a = decoupling_matrix(params, np.asarray(q, dtype=float))
    return abs(float(np.linalg.det(d_a @ d_a.T)))


def gram_det_batch(params: PlanarArmParams, q: ArrayLike) -> Array:
    """
    ``g(q) = |det(D_a D_a^T)|`` for many configurations (closed form for 3 links, else a loop).

    :param params: arm data.
    :param q: joint angles (rad), shape (..., n).
    :return: g, shape (...).
    """
    _check_task_rank(params)
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (params.n,):
        raise ValueError(f'q must have shape (..., {params.n}) (got {q.shape})')
    if params.n == 3:
        return _gram_det_cs(Arm3(params), params.active, np.cos(q[..., 1]), np.sin(q[..., 1]),
                            np.cos(q[..., 2]), np.sin(q[..., 2]))
    flat = q.reshape(-1, params.n)
    if flat.shape[0] > MAX_LOOP_POINTS:
        raise ValueError(
            f'{flat.shape[0]} configurations are too many for the general {params.n}-link loop '
            f'(at most {MAX_LOOP_POINTS}); use a coarser grid')
    return np.array([gram_det(params, qi) for qi in flat]).reshape(q.shape[:-1])


# ---------------------------------------------------------------- the map (Steps 1 and 2)


def grid_axis(resolution_deg: float) -> Array:
    """
    Joint-grid axis over [-pi, pi] with a step of at most ``resolution_deg``.

    :param resolution_deg: largest grid step (deg; a grid-density setting, not a physical
        angle), in (0, 45].
    :return: angles (rad), ``ceil(360 / resolution_deg) + 1`` points, both ends included.
    """
    resolution_deg = float(resolution_deg)
    if not math.isfinite(resolution_deg) or not 0.0 < resolution_deg <= 45.0:
        raise ValueError(
            f'the grid resolution must be in (0, 45] deg (got {resolution_deg} deg)')
    return np.linspace(-math.pi, math.pi, math.ceil(360.0 / resolution_deg - 1e-9) + 1)


@dataclass(frozen=True, eq=False)
class SingularityMap:
    """
    Joint-space singular set and Cartesian radius regions of a planar arm (theory 1.5).

    :param params: arm data the map was computed with (the planner's nominal data).
    :param key: cache key (hash of the data below that the map depends on).
    :param eps_d: singularity threshold on g (SI units of D_a D_a^T).
    :param resolution_deg: largest grid step (deg).
    :param bin_width: radius bin width (m).
    :param axes: grid axes of q2 .. qn (rad), q1 = 0; ``axes[0]`` is q2.
    :param g: ``|det(D_a D_a^T)|`` on the grid, float32, shape ``(len(axes[0]), ...)``
        (``indexing='ij'``: ``g[i2, i3]`` for a 3-link arm).
    :param singular: ``g <= eps_d`` (computed in float64), same shape.
    :param bin_classes: per radius bin k (radii ``[k, k + 1) * bin_width``): UNREACHABLE,
        SEMI_SINGULAR or NONSINGULAR (int8).
    :param nonsingular_radius: lower edge of the first semi-singular bin (m), the radius of
        the nonsingular disc about the base.
    """

    params: PlanarArmParams
    key: str
    eps_d: float
    resolution_deg: float
    bin_width: float
    axes: tuple[Array, ...]
    g: NDArray[np.float32]
    singular: NDArray[np.bool_]
    bin_classes: NDArray[np.int8]
    nonsingular_radius: float

    @property
    def reach(self) -> float:
        """Outer radius of the reachable bins (m), at most the stretched-arm reach sum(l)."""
        last = np.flatnonzero(self.bin_classes != UNREACHABLE)[-1]
        return min(float(last + 1) * self.bin_width, sum(self.params.lengths))

    @property
    def semi_singular_range(self) -> tuple[float, float] | None:
        """Inner and outer radius of the semi-singular bins (m), or None if there are none."""
        semi = np.flatnonzero(self.bin_classes == SEMI_SINGULAR)
        if semi.size == 0:
            return None
        upper = min(float(semi[-1] + 1) * self.bin_width, sum(self.params.lengths))
        return float(semi[0]) * self.bin_width, upper

    def classify(self, points: ArrayLike) -> NDArray[np.int8]:
        """
        Region code of each point: the class of its radius bin, UNREACHABLE beyond the bins.

        :param points: tip positions (m), shape (N, 2).
        :return: codes, shape (N,).
        """
        radius = np.hypot(*np.asarray(points, dtype=float).T)
        index = np.floor(radius / self.bin_width).astype(np.intp)
        inside = index < self.bin_classes.size
        codes = np.full(index.shape, UNREACHABLE, dtype=np.int8)
        codes[inside] = self.bin_classes[index[inside]]
        return codes

    def describe_region(self, code: int) -> str:
        """Words for a region code, as used in the path-check sentence."""
        if code == UNREACHABLE:
            return f'out of reach (the arm reaches {self.reach:.3f} m)'
        return REGION_NAMES[code]

    def limit_sentence(self) -> str:
        """Give the clause that ends a path-check reason."""
        return f'the nonsingular disc has radius {self.nonsingular_radius:.3f} m'


def singularity_map_key(params: PlanarArmParams, eps_d: float = DEFAULT_EPS_D,
                        resolution_deg: float = DEFAULT_RESOLUTION_DEG,
                        bin_width: float = DEFAULT_BIN_WIDTH) -> str:
    """
    Cache key of a map: a hash of what g and the bins depend on (friction does not enter M).

    :return: 24 hexadecimal digits.
    """
    data = {'format': _CACHE_FORMAT, 'lengths': params.lengths, 'com': params.com,
            'masses': params.masses, 'inertias': params.inertias, 'passive': params.passive,
            'eps_d': float(eps_d), 'resolution_deg': float(resolution_deg),
            'bin_width': float(bin_width)}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:24]


def validate_map_settings(params: PlanarArmParams, eps_d: float, bin_width: float) -> None:
    _check_task_rank(params)
    if not math.isfinite(eps_d) or eps_d < 0.0:
        raise ValueError(f'eps_d must be a finite non-negative threshold (got {eps_d})')
    if not math.isfinite(bin_width) or bin_width <= 0.0:
        raise ValueError(f'the radius bin width must be positive (got {bin_width} m)')


def bin_count(params: PlanarArmParams, bin_width: float) -> int:
    return int(math.floor(sum(params.lengths) / bin_width)) + 2


def _grid_3link(params: PlanarArmParams, axis: Array, eps_d: float, bin_width: float,
                n_bins: int) -> tuple[NDArray[np.float32], NDArray[np.bool_], Array, Array]:
    """g, singular mask and per-bin (reached, singular-reached) flags on the (q2, q3) grid."""
    arm = Arm3(params)
    size = axis.size
    g = np.empty((size, size), dtype=np.float32)
    singular = np.empty((size, size), dtype=bool)
    reached = np.zeros(n_bins, dtype=bool)
    semi = np.zeros(n_bins, dtype=bool)
    c3, s3 = np.cos(axis)[None, :], np.sin(axis)[None, :]
    l1, l2, l3 = params.lengths
    for start in range(0, size, _CHUNK_ROWS):
        q2 = axis[start:start + _CHUNK_ROWS, None]
        c2, s2 = np.cos(q2), np.sin(q2)
        chunk = _gram_det_cs(arm, params.active, c2, s2, c3, s3)
        # |p|^2 at q1 = 0 from the law of cosines over the three links.
        c23 = c2 * c3 - s2 * s3
        r2 = l1 * l1 + l2 * l2 + l3 * l3 + 2.0 * (l1 * l2 * c2 + l1 * l3 * c23 + l2 * l3 * c3)
        index = (np.sqrt(np.maximum(r2, 0.0)) / bin_width).astype(np.intp)
        sing = chunk <= eps_d
        reached |= np.bincount(index.ravel(), minlength=n_bins) > 0
        semi |= np.bincount(index[sing], minlength=n_bins) > 0
        g[start:start + _CHUNK_ROWS] = chunk
        singular[start:start + _CHUNK_ROWS] = sing
    return g, singular, reached, semi


def _grid_general(params: PlanarArmParams, axis: Array, eps_d: float, bin_width: float,
                  n_bins: int) -> tuple[NDArray[np.float32], NDArray[np.bool_], Array, Array]:
    """Do what :func:`_grid_3link` does for any n, over (q2 .. qn), with the general model."""
    grids = np.meshgrid(*([axis] * (params.n - 1)), indexing='ij')
    q = np.stack([np.zeros_like(grids[0]), *grids], axis=-1)
    g = gram_det_batch(params, q)
    radius = np.hypot(*np.moveaxis(forward_kinematics_batch(params, q), -1, 0))
    index = (radius / bin_width).astype(np.intp)
    singular = g <= eps_d
    reached = np.bincount(index.ravel(), minlength=n_bins) > 0
    semi = np.bincount(index[singular], minlength=n_bins) > 0
    return g.astype(np.float32), singular, reached, semi


def _classes(reached: Array, semi: Array) -> NDArray[np.int8]:
    classes = np.full(reached.shape, UNREACHABLE, dtype=np.int8)
    classes[reached] = NONSINGULAR
    classes[semi] = SEMI_SINGULAR
    return classes


def _nonsingular_radius(classes: NDArray[np.int8], bin_width: float) -> float:
    semi = np.flatnonzero(classes == SEMI_SINGULAR)
    if semi.size:
        return float(semi[0]) * bin_width
    return float(np.flatnonzero(classes != UNREACHABLE)[-1] + 1) * bin_width


def compute_singularity_map(params: PlanarArmParams, eps_d: float = DEFAULT_EPS_D,
                            resolution_deg: float = DEFAULT_RESOLUTION_DEG,
                            bin_width: float = DEFAULT_BIN_WIDTH) -> SingularityMap:
    """
    Compute Steps 1 and 2 of theory 1.5 (uncached).

    :param params: arm data, normally the planner's nominal data; r >= 2 active joints.
    :param eps_d: threshold: q is dynamically singular if g(q) <= eps_d.
    :param resolution_deg: largest grid step (deg); 0.25 gives the 1441 x 1441 (q2, q3) grid.
    :param bin_width: radius bin (m).
    :return: the map.
    :raises ValueError: for r < 2, a bad threshold, bin or resolution, or too large a grid for
        the general (n != 3) loop.
    """
    eps_d, bin_width = float(eps_d), float(bin_width)
    validate_map_settings(params, eps_d, bin_width)
    axis = grid_axis(resolution_deg)
    if params.n != 3 and axis.size ** (params.n - 1) > MAX_LOOP_POINTS:
        raise ValueError(
            f'a {params.n}-link map at {resolution_deg} deg has {axis.size ** (params.n - 1)} '
            f'grid points; the general loop allows {MAX_LOOP_POINTS}: use a coarser resolution')
    n_bins = bin_count(params, bin_width)
    grid = _grid_3link if params.n == 3 else _grid_general
    g, singular, reached, semi = grid(params, axis, eps_d, bin_width, n_bins)
    classes = _classes(reached, semi)
    return frozen_map(params, eps_d, float(resolution_deg), bin_width,
                       (axis,) * (params.n - 1), g, singular, classes)


def frozen_map(params: PlanarArmParams, eps_d: float, resolution_deg: float, bin_width: float,
                axes: tuple[Array, ...], g: NDArray[np.float32], singular: NDArray[np.bool_],
                classes: NDArray[np.int8]) -> SingularityMap:
    """Build the map with read-only arrays (cached maps are shared between callers)."""
    for array in (*axes, g, singular, classes):
        array.setflags(write=False)
    return SingularityMap(
        params=params, key=singularity_map_key(params, eps_d, resolution_deg, bin_width),
        eps_d=eps_d, resolution_deg=resolution_deg, bin_width=bin_width, axes=axes, g=g,
        singular=singular, bin_classes=classes,
        nonsingular_radius=_nonsingular_radius(classes, bin_width))


def singular_band_half_width(smap: SingularityMap, center: float = 0.0) -> Array:
    """
    Half-width of the singular band about ``q2 = center`` for each q3 column of a 3-link map.

    The band edge is located between the outermost singular grid point and its nonsingular
    neighbour by linear interpolation of sqrt(g) (g grows like the squared distance from the
    exact singularity), on both sides; the larger distance is reported.

    :param smap: a map of a 3-link arm.
    :param center: centre of the band (rad), e.g. 0 or pi.
    :return: half-widths (rad), shape ``(len(axes[1]),)``; NaN where a column has no singular
        point within pi/2 of ``center``.
    """
    if len(smap.axes) != 2:
        raise ValueError('the band half-width is defined for 3-link maps (a (q2, q3) grid)')
    q2 = smap.axes[0]
    dist = np.remainder(q2 - center + math.pi, 2.0 * math.pi) - math.pi
    near = np.abs(dist) < math.pi / 2.0
    root_eps = math.sqrt(smap.eps_d)
    out = np.full(smap.axes[1].size, np.nan)
    for j in range(out.size):
        cand = np.flatnonzero(near & smap.singular[:, j])
        if cand.size == 0:
            continue
        root_g = np.sqrt(smap.g[:, j].astype(float))
        edges = []
        for idx, step in ((cand[np.argmax(dist[cand])], 1), (cand[np.argmin(dist[cand])], -1)):
            nb = idx + step
            if 0 <= nb < q2.size and root_g[nb] > root_g[idx]:
                frac = (root_eps - root_g[idx]) / (root_g[nb] - root_g[idx])
                edges.append(abs(dist[idx] + frac * (dist[nb] - dist[idx])))
            else:
                edges.append(abs(dist[idx]))
        out[j] = max(edges)
    return out


# ---------------------------------------------------------------- general fallback of Step 2


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """
    Cartesian occupancy grid of theory 1.5's general fallback (full joint grid, q1 included).

    :param params: arm data.
    :param eps_d: singularity threshold on g.
    :param resolution_deg: joint-grid step (deg) of every joint, q1 included.
    :param cell: square cell size (m).
    :param origin: (x, y) of the lower-left grid corner (m).
    :param classes: region code per cell, shape (nx, ny) (``classes[i, j]`` covers
        ``x in origin_x + [i, i + 1) cell``, likewise y).
    """

    params: PlanarArmParams
    eps_d: float
    resolution_deg: float
    cell: float
    origin: tuple[float, float]
    classes: NDArray[np.int8]

    def classify(self, points: ArrayLike) -> NDArray[np.int8]:
        """Region code of each point (m, shape (N, 2)); UNREACHABLE outside the grid."""
        pts = np.asarray(points, dtype=float)
        index = np.floor((pts - np.asarray(self.origin)) / self.cell).astype(np.intp)
        shape = np.asarray(self.classes.shape)
        inside = np.all((index >= 0) & (index < shape), axis=1)
        codes = np.full(pts.shape[0], UNREACHABLE, dtype=np.int8)
        codes[inside] = self.classes[index[inside, 0], index[inside, 1]]
        return codes

    def describe_region(self, code: int) -> str:
        """Words for a region code, as used in the path-check sentence."""
        if code == UNREACHABLE:
            return 'a cell no grid configuration reaches'
        return REGION_NAMES[code]

    def limit_sentence(self) -> str:
        """Give the clause that ends a path-check reason."""
        return f'the occupancy grid has {self.cell:.3f} m cells'


def occupancy_map(params: PlanarArmParams, eps_d: float = DEFAULT_EPS_D,
                  resolution_deg: float = 4.0, cell: float = 0.05) -> OccupancyMap:
    """
    General Step 2: rasterise the tip images of a full joint grid into Cartesian cells.

    A cell is reachable if a grid configuration's tip falls in it, semi-singular if a singular
    one does, nonsingular if reachable and not semi-singular. It does not use the planar
    rotation shortcut, so it is coarse (default 4 deg: 91^3 configurations for 3 links) and a
    cell can be missed where the grid is sparse (near the reach limit): use the radius map for
    planar arms.

    :param params: arm data.
    :param eps_d: threshold on g.
    :param resolution_deg: joint-grid step for every joint (deg).
    :param cell: cell size (m).
    :return: the occupancy map.
    """
    eps_d, cell = float(eps_d), float(cell)
    validate_map_settings(params, eps_d, cell)
    axis = grid_axis(resolution_deg)
    n_cells = int(math.ceil(2.0 * sum(params.lengths) / cell)) + 2
    origin = -0.5 * n_cells * cell
    reached = np.zeros(n_cells * n_cells, dtype=bool)
    semi = np.zeros(n_cells * n_cells, dtype=bool)
    rest = np.stack(np.meshgrid(*([axis] * (params.n - 1)), indexing='ij'), -1)
    rest = rest.reshape(-1, params.n - 1)
    for q1 in axis:
        q = np.concatenate([np.full((rest.shape[0], 1), q1), rest], axis=1)
        index = np.floor((forward_kinematics_batch(params, q) - origin) / cell).astype(np.intp)
        flat = index[:, 0] * n_cells + index[:, 1]
        singular = gram_det_batch(params, q) <= eps_d
        reached |= np.bincount(flat, minlength=reached.size) > 0
        semi |= np.bincount(flat[singular], minlength=semi.size) > 0
    classes = _classes(reached, semi).reshape(n_cells, n_cells)
    classes.setflags(write=False)
    return OccupancyMap(params=params, eps_d=eps_d, resolution_deg=float(resolution_deg),
                        cell=cell, origin=(origin, origin), classes=classes)


# ---------------------------------------------------------------- Step 3: path check


class RegionMap(Protocol):
    """What :func:`check_path` needs from a map (SingularityMap or OccupancyMap)."""

    def classify(self, points: ArrayLike) -> NDArray[np.int8]: ...

    def describe_region(self, code: int) -> str: ...

    def limit_sentence(self) -> str: ...


@dataclass(frozen=True)
class PathCheck:
    """
    Verdict of Step 3 of theory 1.5.

    :param ok: True if every sample lies in a nonsingular bin (cell).
    :param reason: one human sentence: why the path is accepted or where it fails.
    :param first_index: index of the first sample outside the nonsingular region, or None.
    :param first_point: that sample (x, y) (m), or None.
    :param first_time: its time (s), or None (no times given, or ok).
    :param region: 'nonsingular' if ok, else the region of the first failing sample:
        'semi-singular' or 'unreachable'.
    """

    ok: bool
    reason: str
    first_index: int | None = None
    first_point: tuple[float, float] | None = None
    first_time: float | None = None
    region: str = 'nonsingular'


def _as_path(points: ArrayLike, times: ArrayLike | None) -> tuple[Array, Array | None]:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
        raise ValueError(f'points must have shape (N, 2) with N >= 1 (got {pts.shape})')
    if not np.all(np.isfinite(pts)):
        raise ValueError('every path point must be finite')
    if times is None:
        return pts, None
    tms = np.asarray(times, dtype=float)
    if tms.shape != (pts.shape[0],):
        raise ValueError(f'times must have shape ({pts.shape[0]},) (got {tms.shape})')
    return pts, tms


def check_path(smap: RegionMap, points: ArrayLike, times: ArrayLike | None = None) -> PathCheck:
    """
    Step 3 of theory 1.5: accept the path only if every sample is in a nonsingular bin.

    :param smap: a :class:`SingularityMap` (or :class:`OccupancyMap`).
    :param points: path samples in time order (m), shape (N, 2); sample densely (the bins are
        5 mm wide).
    :param times: their times (s), shape (N,), or None (the reason then names the index).
    :return: the verdict with the first failing sample.
    """
    pts, tms = _as_path(points, times)
    codes = smap.classify(pts)
    radius = np.hypot(pts[:, 0], pts[:, 1])
    bad = np.flatnonzero(codes != NONSINGULAR)
    if bad.size == 0:
        return PathCheck(
            ok=True, reason=f'the path stays in the nonsingular region (largest radius '
                            f'{radius.max():.3f} m); {smap.limit_sentence()}')
    i = int(bad[0])
    point = (float(pts[i, 0]), float(pts[i, 1]))
    when = f'at sample {i}' if tms is None else f'at t = {tms[i]:.2f} s'
    verb = 'starts outside' if i == 0 else 'leaves'
    reason = (f'the path {verb} the nonsingular region {when}, point ({point[0]:.3f}, '
              f'{point[1]:.3f}) m (radius {radius[i]:.3f} m), which is '
              f'{smap.describe_region(int(codes[i]))}; {smap.limit_sentence()}')
    return PathCheck(ok=False, reason=reason, first_index=i, first_point=point,
                     first_time=None if tms is None else float(tms[i]),
                     region=REGION_NAMES[int(codes[i])])


def check_circle(smap: RegionMap, circle: CircleParams, samples: int = 720) -> PathCheck:
    """
    Step 3 for a circle: ``samples`` points evenly spaced in angle, with their times.

    :param smap: the map.
    :param circle: circle geometry and timing.
    :param samples: points around the lap (720: 0.5 deg apart).
    :return: the verdict (first failing sample in time order).
    """
    times, points = circle_path_samples(circle, samples)
    return check_path(smap, points, times)
