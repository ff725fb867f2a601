"""
Figures of recorded runs (PNG, matplotlib's object API with the Agg canvas, no pyplot).

Arm (after Shin & Lee, Figs. 2-3): tip path against the reference with the nonsingular disc of
the singularity map (theory 1.5), tip error (x, y, norm), active torques, adaptive bound
estimates, passive joint angle and rate. Joint (after Liu et al., Figs. 1-3): angle th against
the reference-model output thm, rate th' against thm', control input u, adaptive gains
k0..k2. Both: tracking error and the state-to-answer latency histogram. Several runs: overlaid
error norm and torques. A run with an actuator failure (``BagLog.events``) has the failure and
the switch times marked on its error and torque figures. Every function builds its own
:class:`~matplotlib.figure.Figure`, so no global figure state is created or left behind.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Mapping
from collections.abc import Sequence
import math
import os
from pathlib import Path
import re
from typing import Any

from matplotlib.figure import Figure
from matplotlib.patches import Circle
import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.analysis.bag_log import BagLog
from robust_adaptive_control.analysis.bag_log import GAIN_NAMES
from robust_adaptive_control.analysis.bag_log import THETA_NAMES
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.dynamics.space_joint import ideal_gains
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams
from robust_adaptive_control.planning.singularity_cache import get_singularity_map

Array = NDArray[np.float64]

DPI = 120
SIZE = (8.0, 4.5)
MM = 1e3
US = 1e6
_SAFE = re.compile(r'[^A-Za-z0-9._-]+')


def _figure(rows: int = 1, size: tuple[float, float] = SIZE, sharex: bool = True
            ) -> tuple[Figure, list]:
    fig = Figure(figsize=size, layout='constrained')
    axes = fig.subplots(rows, 1, sharex=sharex, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, list(axes)


def _title(fig: Figure, what: str, log: BagLog) -> None:
    fig.suptitle(f'{what} ({log.name})')


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _has(log: BagLog, names: Sequence[str]) -> bool:
    return all(name in log.signals and np.isfinite(log.signals[name]).any() for name in names)


def mark_failure(axes: Sequence[Any], events: Mapping[str, Any], failure_text: str,
                 switch_text: str) -> None:
    """
    Mark the failure and the switch times with vertical lines (docs/failover.md).

    :param axes: the panels; the first one's lines carry the labels (``<text>, t = ... s``).
    :param events: ``failure_time`` and ``switch_time`` (s, None or absent: not drawn), as
        ``RunLog.events`` or ``BagLog.events``.
    :param failure_text: label of the failure line (``'joint 3 fails'``).
    :param switch_text: label of the switch line.
    """
    for key, colour, style, text in (('failure_time', 'k', '--', failure_text),
                                     ('switch_time', 'r', ':', switch_text)):
        value = events.get(key)
        if value is None:
            continue
        for i, ax in enumerate(axes):
            label = {'label': f'{text}, t = {value:.3f} s'} if i == 0 else {}
            ax.axvline(value, color=colour, linestyle=style, linewidth=1.0, **label)


def _mark_bag_failure(axes: Sequence[Any], log: BagLog) -> None:
    events = log.events
    if not events:
        return
    joint = events.get('failed_joint')
    source = events.get('detection_source')
    mark_failure(axes, events, 'actuator failure' if joint is None else f'joint {joint + 1} fails',
                 f'switch ({source})' if source else 'switch')


# ---------------------------------------------------------------- arm


def nonsingular_radius(log: BagLog) -> float | None:
    """
    Radius of the nonsingular disc (m) from the planner's (nominal) data, theory 1.5.

    The map is computed in this process (about 0.2 s for three links), not read from the disk
    cache, so a cache written by another version of the planner cannot show a wrong disc.

    :return: the radius, or None for the joint model.
    """
    if log.nominal is None:
        return None
    return get_singularity_map(log.nominal, use_disk_cache=False).nonsingular_radius


def path_figure(log: BagLog, radius: float | None) -> Figure:
    """Tip path in the base frame against the reference, with the nonsingular disc."""
    fig, (ax,) = _figure(size=(6.5, 6.0), sharex=False)
    if radius is not None:
        ax.add_patch(Circle((0.0, 0.0), radius, facecolor='#7fc97f', alpha=0.25,
                            edgecolor='#1b7837', linestyle='--',
                            label=f'nonsingular disc, r = {radius:.3f} m'))
    ax.plot(log.p_d[:, 0], log.p_d[:, 1], color='0.3', linestyle='--', label='reference p_d')
    ax.plot(log.p[:, 0], log.p[:, 1], color='C0', label='tip p (from q)')
    ax.plot(log.p[0, 0], log.p[0, 1], 'o', color='C3', label='start')
    ax.plot(0.0, 0.0, '+', color='k', markersize=10, label='base')
    ax.set_aspect('equal')
    reach = max(radius or 0.0, float(np.nanmax(np.abs(log.p)))) * 1.1
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.legend(loc='upper right', fontsize='small')
    _title(fig, 'Tip path', log)
    return fig


def arm_error_figure(log: BagLog) -> Figure:
    """Tip error components (linear) and norm (log scale) against time, in mm."""
    fig, (top, bottom) = _figure(rows=2, size=(8.0, 6.0))
    err = log.error() * MM
    top.plot(log.t, err[:, 0], label='e_x')
    top.plot(log.t, err[:, 1], label='e_y')
    top.set_ylabel('tip error (mm)')
    top.legend(loc='upper right', fontsize='small')
    bottom.semilogy(log.t, np.linalg.norm(err, axis=1), color='k', linewidth=1.0, label='||e||')
    bottom.axhline(10.0, color='0.5', linestyle=':', label='1 cm')
    _mark_bag_failure((bottom, top), log)  # labelled in the norm panel's legend
    bottom.set_ylabel('||e|| (mm, log scale)')
    bottom.set_xlabel('time (s)')
    bottom.legend(loc='upper right', fontsize='small')
    _title(fig, 'Cartesian tracking error', log)
    return fig


def torque_figure(log: BagLog) -> Figure:
    """Commanded torque of each active joint against time."""
    fig, (ax,) = _figure()
    for col, joint in enumerate(log.active):
        ax.plot(log.t, log.command[:, col], label=f'tau_{joint + 1}')
    _mark_bag_failure((ax,), log)
    ax.set_xlabel('time (s)')
    ax.set_ylabel('torque (N m)')
    ax.legend(loc='upper right', fontsize='small')
    _title(fig, 'Active joint torques', log)
    return fig


def estimates_figure(log: BagLog) -> Figure | None:
    """Adaptive bound estimates theta_hat_i and the bound rho; None if not recorded."""
    if not _has(log, THETA_NAMES):
        return None
    fig, (top, bottom) = _figure(rows=2, size=(8.0, 6.0))
    for i, name in enumerate(THETA_NAMES):
        top.plot(log.t, log.signals[name], label=f'theta_hat_{i}')
    top.set_ylabel('estimate (-)')
    top.legend(loc='upper left', fontsize='small', ncol=5)
    if _has(log, ('rho',)):
        bottom.plot(log.t, log.signals['rho'], color='C5', label='rho = phi^T theta_hat')
        bottom.legend(loc='upper right', fontsize='small')
    bottom.set_ylabel('bound rho (m/s^2)')
    bottom.set_xlabel('time (s)')
    _title(fig, 'Adaptive bound estimates', log)
    return fig


def passive_figure(log: BagLog) -> Figure | None:
    """Angle and rate of each passive joint; None for a fully actuated arm."""
    if not log.passive:
        return None
    fig, (top, bottom) = _figure(rows=2, size=(8.0, 5.5))
    for j in log.passive:
        top.plot(log.t, log.q[:, j], label=f'q_{j + 1}')
        bottom.plot(log.t, log.qd[:, j], label=f"q_{j + 1}'")
    top.set_ylabel('angle (rad)')
    bottom.set_ylabel('rate (rad/s)')
    bottom.set_xlabel('time (s)')
    top.legend(loc='upper right', fontsize='small')
    bottom.legend(loc='upper right', fontsize='small')
    _title(fig, 'Passive joint', log)
    return fig


# ---------------------------------------------------------------- joint (MRAC)


def _joint_pair(log: BagLog, what: str, plant: Array, model_name: str, unit: str,
                plant_label: str, model_label: str) -> Figure:
    fig, (ax,) = _figure()
    ax.plot(log.t, plant, label=plant_label)
    if _has(log, (model_name,)):
        ax.plot(log.t, log.signals[model_name], linestyle='--', label=model_label)
    ax.set_xlabel('time (s)')
    ax.set_ylabel(unit)
    ax.legend(loc='upper right', fontsize='small')
    _title(fig, what, log)
    return fig


def angle_figure(log: BagLog) -> Figure:
    """Joint angle th against the reference-model output thm ([LLHM] Fig. 1)."""
    return _joint_pair(log, 'Angle tracking', log.q[:, 0], 'thm', 'angle (rad)', 'th',
                       'thm (reference model)')


def rate_figure(log: BagLog) -> Figure:
    """Joint rate th' against thm' ([LLHM] Fig. 2)."""
    return _joint_pair(log, 'Rate tracking', log.qd[:, 0], 'thm_d', 'rate (rad/s)', "th'",
                       "thm' (reference model)")


def input_figure(log: BagLog) -> Figure:
    """Control input u ([LLHM] Fig. 3)."""
    fig, (ax,) = _figure()
    ax.plot(log.t, log.command[:, 0], linewidth=0.8, label='u')
    ax.set_xlabel('time (s)')
    ax.set_ylabel('control input (N m)')
    ax.legend(loc='upper right', fontsize='small')
    _title(fig, 'Control input', log)
    return fig


def joint_error_figure(log: BagLog) -> Figure:
    """Tracking error e = th - thm against time."""
    fig, (ax,) = _figure()
    ax.plot(log.t, log.error(), linewidth=0.8, label='e = th - thm')
    ax.set_xlabel('time (s)')
    ax.set_ylabel('error (rad)')
    ax.legend(loc='upper right', fontsize='small')
    _title(fig, 'Tracking error', log)
    return fig


def gains_figure(log: BagLog) -> Figure | None:
    """Adaptive gains k0..k2 with the ideal gains of the theory 4.2 plant; None if absent."""
    if not _has(log, GAIN_NAMES):
        return None
    fig, (ax,) = _figure(size=(10.0, 4.5))
    model = MracGains()
    ideal = ideal_gains(SpaceJointParams(), model.a0, model.a1, model.b)
    for i, name in enumerate(GAIN_NAMES):
        line, = ax.plot(log.t, log.signals[name], label=name)
        ax.axhline(ideal[i], color=line.get_color(), linestyle=':', linewidth=1.0,
                   label=f'{name}* (theory 4.2 plant)')
    ax.set_xlabel('time (s)')
    ax.set_ylabel('gain (N m/rad, N m s/rad)')
    fig.legend(loc='outside right upper', fontsize='small')
    _title(fig, 'Adaptive gains', log)
    return fig


# ---------------------------------------------------------------- both models


def latency_figure(log: BagLog) -> Figure | None:
    """Histogram of the state-to-answer latencies (us) with p50 and p99; None if none."""
    lat = log.loop.latencies * US
    if lat.size == 0:
        return None
    fig, (ax,) = _figure(sharex=False)
    ax.hist(lat, bins=min(100, max(10, int(math.sqrt(lat.size)))), color='C0', alpha=0.8)
    for value, name, style in ((log.loop.latency_p50, 'p50', '--'),
                               (log.loop.latency_p99, 'p99', ':')):
        ax.axvline(value * US, color='k', linestyle=style, label=f'{name} = {value * US:.0f} us')
    ax.axvline(log.loop.latency_max * US, color='C3', linestyle='-', linewidth=0.8,
               label=f'max = {log.loop.latency_max * US:.0f} us')
    ax.set_yscale('log')
    ax.set_ylim(bottom=0.5)
    ax.set_xlabel('latency (us): answer log time - state log time, same stamp')
    ax.set_ylabel('answers (log scale)')
    ax.legend(loc='upper right', fontsize='small')
    _title(fig, f'State-to-answer latency, {lat.size} answers', log)
    return fig


def _figures(log: BagLog) -> dict[str, Callable[[], Figure | None]]:
    if log.model == 'arm':
        return {'path': lambda: path_figure(log, nonsingular_radius(log)),
                'error': lambda: arm_error_figure(log), 'torques': lambda: torque_figure(log),
                'estimates': lambda: estimates_figure(log),
                'passive': lambda: passive_figure(log), 'latency': lambda: latency_figure(log)}
    return {'angle': lambda: angle_figure(log), 'rate': lambda: rate_figure(log),
            'input': lambda: input_figure(log), 'gains': lambda: gains_figure(log),
            'error': lambda: joint_error_figure(log), 'latency': lambda: latency_figure(log)}


def safe_name(label: str) -> str:
    """Return a file-name-safe form of a label (letters, digits, ``._-``)."""
    return _SAFE.sub('_', label).strip('_') or 'bag'


def plot_bag(log: BagLog, folder: str | os.PathLike, label: str | None = None) -> list[Path]:
    """
    Write every figure of one run as ``<folder>/<label>_<figure>.png``.

    :param log: the run.
    :param folder: output folder (created if missing).
    :param label: file-name prefix; default the bag name.
    :return: the files written (figures without data, e.g. no estimates, are left out).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    prefix = safe_name(label or log.name)
    written = []
    for name, build in _figures(log).items():
        fig = build()
        if fig is not None:
            written.append(_save(fig, folder / f'{prefix}_{name}.png'))
    return written


def comparison_error_figure(logs: Sequence[BagLog], labels: Sequence[str]) -> Figure:
    """Overlaid error norms (arm: ||e|| in mm, log scale; joint: |e| in rad)."""
    fig, (ax,) = _figure()
    arm = all(log.model == 'arm' for log in logs)
    for log, label in zip(logs, labels, strict=True):
        ax.plot(log.t, log.error_norm() * (MM if arm else 1.0), linewidth=1.0, label=label)
    if arm:
        ax.set_yscale('log')
    ax.set_xlabel('time (s)')
    ax.set_ylabel('||e|| (mm)' if arm else '|e| (rad)')
    ax.legend(loc='upper right', fontsize='small')
    fig.suptitle('Tracking error: ' + ' vs '.join(labels))
    return fig


def comparison_torque_figure(logs: Sequence[BagLog], labels: Sequence[str]) -> Figure:
    """Overlaid commanded torques, one panel per command column."""
    columns = max(log.command.shape[1] for log in logs)
    fig, axes = _figure(rows=columns, size=(8.0, 2.6 * columns + 0.8))
    for col, ax in enumerate(axes):
        for log, label in zip(logs, labels, strict=True):
            if col < log.command.shape[1]:
                ax.plot(log.t, log.command[:, col], linewidth=0.9, label=label)
        joint = logs[0].active[col] + 1 if col < len(logs[0].active) else col + 1
        ax.set_ylabel(f'tau_{joint} (N m)')
        ax.legend(loc='upper right', fontsize='small')
    axes[-1].set_xlabel('time (s)')
    fig.suptitle('Commanded torques: ' + ' vs '.join(labels))
    return fig


def plot_comparison(logs: Sequence[BagLog], labels: Sequence[str],
                    folder: str | os.PathLike) -> list[Path]:
    """
    Write the overlaid comparison figures ``compare_error.png`` and ``compare_torques.png``.

    :param logs: the runs (two or more), in column order.
    :param labels: one label per run.
    :param folder: output folder (created if missing).
    :return: the files written.
    """
    if len(logs) != len(labels):
        raise ValueError(f'{len(logs)} runs but {len(labels)} labels')
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [_save(comparison_error_figure(logs, labels), folder / 'compare_error.png'),
            _save(comparison_torque_figure(logs, labels), folder / 'compare_torques.png')]
