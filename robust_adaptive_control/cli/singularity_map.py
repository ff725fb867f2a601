"""
Draw the dynamic-singularity map of the task arm (the analogue of Shin & Lee's Fig. 1).

Writes ``singularity_map.png`` (left: log10 g over (q2, q3) with the eps_d contour; right: the
Cartesian regions with the desired circle) and ``singularity_map.json`` (region radii, arm data,
the circle check) into ``--output``. The map comes from the cache of
:func:`robust_adaptive_control.planning.singularity_cache.get_singularity_map`.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
from typing import Any

from matplotlib.figure import Figure
from matplotlib.patches import Circle
from matplotlib.patches import Wedge
import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import NOMINAL_PATTERNS
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.singularity import check_circle
from robust_adaptive_control.planning.singularity import DEFAULT_EPS_D
from robust_adaptive_control.planning.singularity import DEFAULT_RESOLUTION_DEG
from robust_adaptive_control.planning.singularity import NONSINGULAR
from robust_adaptive_control.planning.singularity import PathCheck
from robust_adaptive_control.planning.singularity import SEMI_SINGULAR
from robust_adaptive_control.planning.singularity import singular_band_half_width
from robust_adaptive_control.planning.singularity import SingularityMap
from robust_adaptive_control.planning.singularity_cache import get_singularity_map

Array = NDArray[np.float64]

PROG = 'singularity_map'
PNG_NAME = 'singularity_map.png'
JSON_NAME = 'singularity_map.json'
_REGION_STYLE = {NONSINGULAR: ('#7fc97f', 'nonsingular'), SEMI_SINGULAR: ('#fdc086',
                                                                          'semi-singular')}
_G_FLOOR_FACTOR = 1e-4  # colour-map floor relative to eps_d (g is 0 on the exact singularity)
_ZOOM = 0.05  # half-width (rad) of the zoomed strip about q2 = 0
_CONTOUR = '#e41a1c'


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser."""
    parser = argparse.ArgumentParser(
        prog=PROG, description='Compute the dynamic-singularity map of the 3-link arm with a '
                               'passive third joint, check a circle against it, and write a PNG '
                               'figure and a JSON summary.')
    parser.add_argument('--output', type=Path, default=Path('runs') / PROG,
                        help='output folder (created if missing; default: %(default)s)')
    parser.add_argument('--eps-d', type=float, default=DEFAULT_EPS_D,
                        help='singularity threshold on |det(D_a D_a^T)| (default: %(default)s)')
    data = parser.add_mutually_exclusive_group()
    data.add_argument('--nominal-pattern', default='default', choices=sorted(NOMINAL_PATTERNS),
                      help="nominal-model pattern of the planner's data (default: %(default)s)")
    data.add_argument('--real', action='store_true',
                      help='use the real arm data instead of a nominal pattern')
    parser.add_argument('--center', type=float, nargs=2, default=(0.0, 0.0),
                        metavar=('X', 'Y'), help='circle centre in m (default: 0 0)')
    parser.add_argument('--radius', type=float, default=0.2,
                        help='circle radius in m (default: %(default)s)')
    parser.add_argument('--resolution-deg', type=float, default=DEFAULT_RESOLUTION_DEG,
                        help='joint-grid step in degrees (default: %(default)s)')
    return parser


def _half_width_range(smap: SingularityMap, center: float) -> list[float] | None:
    widths = singular_band_half_width(smap, center)
    if np.all(np.isnan(widths)):
        return None
    return [float(np.nanmin(widths)), float(np.nanmax(widths))]


def summary(smap: SingularityMap, data_name: str, circle: CircleParams,
            check: PathCheck) -> dict[str, Any]:
    """Collect the JSON summary of a map and a circle check."""
    arm = smap.params
    return {
        'arm': {'data': data_name, 'lengths': arm.lengths, 'com': arm.com,
                'masses': arm.masses, 'inertias': arm.inertias, 'passive': arm.passive,
                'kappa': arm.kappa},
        'eps_d': smap.eps_d, 'resolution_deg': smap.resolution_deg,
        'grid_shape': list(smap.g.shape), 'bin_width': smap.bin_width,
        'nonsingular_radius': smap.nonsingular_radius,
        'semi_singular_range': smap.semi_singular_range, 'reach': smap.reach,
        'singular_band_half_width_rad': {'q2=0': _half_width_range(smap, 0.0),
                                         'q2=pi': _half_width_range(smap, math.pi)},
        'circle': {'center': circle.center, 'radius': circle.radius, 'period': circle.period,
                   'phase': circle.phase, 'laps': circle.laps},
        'circle_check': {'ok': check.ok, 'reason': check.reason, 'region': check.region,
                         'first_index': check.first_index, 'first_point': check.first_point,
                         'first_time': check.first_time},
        'cache_key': smap.key, 'figure': PNG_NAME,
    }


def _pi_ticks(axis: Any) -> None:
    ticks = np.linspace(-math.pi, math.pi, 5)
    labels = ['$-\\pi$', '$-\\pi/2$', '0', '$\\pi/2$', '$\\pi$']
    axis.set_ticks(ticks, labels)


def _log_g(smap: SingularityMap) -> Array:
    """log10 g transposed for imshow (rows q3, columns q2), floored below eps_d."""
    return np.log10(np.maximum(smap.g.T.astype(float), smap.eps_d * _G_FLOOR_FACTOR))


def _draw_joint_map(fig: Figure, ax: Any, smap: SingularityMap, log_g: Array) -> Any:
    q2, q3 = smap.axes
    image = ax.imshow(log_g, origin='lower', aspect='auto', cmap='viridis',
                      extent=(q2[0], q2[-1], q3[0], q3[-1]), interpolation='nearest')
    ax.contour(q2, q3, log_g, levels=[math.log10(smap.eps_d)], colors=_CONTOUR, linewidths=1.0,
               linestyles='solid')
    ax.plot([], [], color=_CONTOUR, label=f'$g = \\epsilon_d$ = {smap.eps_d:g}')
    ax.axvspan(-_ZOOM, _ZOOM, fill=False, edgecolor='w', linestyle=':', linewidth=0.8)
    _pi_ticks(ax.xaxis)
    _pi_ticks(ax.yaxis)
    ax.set_xlabel('$q_2$ (rad)')
    ax.set_ylabel('$q_3$ (rad, passive joint)')
    ax.set_title('joint space: $g = |\\det(D_a D_a^T)|$ at $q_1$ = 0')
    ax.legend(loc='upper right', fontsize=8, framealpha=0.9)
    return image


def _draw_zoom(ax: Any, smap: SingularityMap, log_g: Array, image: Any) -> None:
    """Stretched strip |q2| <= _ZOOM: the band width varies with q3."""
    q2, q3 = smap.axes
    cols = np.flatnonzero(np.abs(q2) <= _ZOOM)
    ax.imshow(log_g[:, cols], origin='lower', aspect='auto', cmap=image.cmap, norm=image.norm,
              extent=(q2[cols[0]], q2[cols[-1]], q3[0], q3[-1]), interpolation='nearest')
    ax.contour(q2[cols], q3, log_g[:, cols], levels=[math.log10(smap.eps_d)], colors=_CONTOUR,
               linewidths=1.0, linestyles='solid')
    ax.set_xticks([-_ZOOM, 0.0, _ZOOM], [f'{-_ZOOM:g}', '0', f'{_ZOOM:g}'])
    _pi_ticks(ax.yaxis)
    ax.set_xlabel('$q_2$ (rad)')
    ax.set_title('band about $q_2$ = 0')


def _region_runs(smap: SingularityMap) -> list[tuple[int, float, float]]:
    """Consecutive bins of one class as (class, inner radius, outer radius)."""
    runs, start = [], 0
    classes = smap.bin_classes
    for k in range(1, classes.size + 1):
        if k == classes.size or classes[k] != classes[start]:
            runs.append((int(classes[start]), start * smap.bin_width,
                         min(k * smap.bin_width, smap.reach)))
            start = k
    return runs


def _draw_regions(ax: Any, smap: SingularityMap, circle: CircleParams,
                  check: PathCheck) -> None:
    labelled = set()
    for code, inner, outer in _region_runs(smap):
        if code not in _REGION_STYLE or outer <= inner:
            continue
        colour, name = _REGION_STYLE[code]
        ax.add_patch(Wedge((0.0, 0.0), outer, 0.0, 360.0, width=outer - inner, color=colour,
                           label=None if name in labelled else name, linewidth=0))
        labelled.add(name)
    ax.add_patch(Circle((0.0, 0.0), smap.reach, fill=False, linestyle='--', color='0.3',
                        label=f'workspace limit {smap.reach:.3f} m'))
    ax.add_patch(Circle((0.0, 0.0), smap.nonsingular_radius, fill=False, color='#1b7837',
                        linewidth=1.2, label=f'nonsingular disc {smap.nonsingular_radius:.3f} m'))
    phi = np.linspace(0.0, 2.0 * math.pi, 361)
    ax.plot(circle.center[0] + circle.radius * np.cos(phi),
            circle.center[1] + circle.radius * np.sin(phi), color='#386cb0', linewidth=2.0,
            label=f'circle R = {circle.radius:g} m: ' + ('accepted' if check.ok else 'rejected'))
    if check.first_point is not None:
        ax.plot(*check.first_point, marker='X', color='#e41a1c', markersize=9, linestyle='none',
                label=f'first {check.region} point')
    ax.plot([0.0], [0.0], marker='+', color='k', markersize=8, linestyle='none')
    limit = 1.1 * max(smap.reach, math.hypot(*circle.center) + circle.radius)
    ax.set_xlim(-limit, limit)
    ax.set_ylim(-limit, limit)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_title('Cartesian regions')
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.legend(loc='upper left', fontsize=8, framealpha=0.9, bbox_to_anchor=(1.01, 1.0))


def draw(smap: SingularityMap, data_name: str, circle: CircleParams, check: PathCheck,
         path: Path) -> None:
    """Write the figure to ``path`` (PNG): joint map, zoom on the band, Cartesian regions."""
    fig = Figure(figsize=(15.0, 6.2), layout='constrained')
    left, middle, right = fig.subplots(1, 3, width_ratios=(1.0, 0.32, 1.0))
    log_g = _log_g(smap)
    image = _draw_joint_map(fig, left, smap, log_g)
    _draw_zoom(middle, smap, log_g, image)
    fig.colorbar(image, ax=[left, middle], shrink=0.8, pad=0.02,
                 label='$\\log_{10}\\,|\\det(D_a D_a^T)|$')
    _draw_regions(right, smap, circle, check)
    passive = ', '.join(f'joint {i + 1}' for i in smap.params.passive_indices) or 'no joint'
    fig.suptitle(f'Dynamic singularity map: {data_name} data, {passive} passive, '
                 f'$\\epsilon_d$ = {smap.eps_d:g}, grid step {smap.resolution_deg:g} deg')
    fig.savefig(path, dpi=100)


def _arm(args: argparse.Namespace) -> tuple[PlanarArmParams, str]:
    if args.real:
        return default_arm(), 'real'
    return nominal_arm(args.nominal_pattern), f'nominal ({args.nominal_pattern})'


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Compute, check, draw and write; return the JSON summary."""
    circle = CircleParams(center=tuple(args.center), radius=args.radius)
    params, data_name = _arm(args)
    smap = get_singularity_map(params, eps_d=args.eps_d, resolution_deg=args.resolution_deg)
    check = check_circle(smap, circle)
    args.output.mkdir(parents=True, exist_ok=True)
    result = summary(smap, data_name, circle, check)
    draw(smap, data_name, circle, check, args.output / PNG_NAME)
    (args.output / JSON_NAME).write_text(json.dumps(result, indent=2) + '\n')
    return result


def main(argv: list[str] | None = None) -> int:
    """
    Run the command line.

    :param argv: arguments without the program name (None: ``sys.argv[1:]``).
    :return: exit status: 0 done, 1 output could not be written, 2 bad input.
    """
    args = build_parser().parse_args(argv)
    try:
        result = run(args)
    except ValueError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 2
    except OSError as err:
        print(f'{PROG}: error: cannot write to {args.output}: {err}', file=sys.stderr)
        return 1
    print(f'nonsingular disc radius {result["nonsingular_radius"]:.3f} m; '
          f'{result["circle_check"]["reason"]}')
    print(f'wrote {args.output / PNG_NAME} and {args.output / JSON_NAME}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
