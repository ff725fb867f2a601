"""
Figures that reproduce the papers' simulation figures from headless runs.

Besides the papers' figures it draws the overlays of the robustness runs and ablations
(docs/theory.md sections 4-5).

Shin & Lee (arm): Fig. 2 analogue :func:`snapshots_figure` (arm snapshots along the circle,
link 3 swinging passively, the limit of the nonsingular region drawn) and Fig. 3 analogue
:func:`tracking_error_figure` (x and y errors against time). The Fig. 1 analogue is the
singularity map of :mod:`robust_adaptive_control.cli.singularity_map`, drawn by the
``reproduce`` command. Liu et al. (joint): Figs. 1-3 analogues (angle and rate tracking,
control input) come from :mod:`.plots` with the papers' axis ranges.

Every figure is a :class:`~matplotlib.figure.Figure` of matplotlib's object API (no pyplot).
:data:`FIGURES` lists each file with the scenarios it needs; :func:`write_figures` writes those
whose scenarios are present. Runs are :class:`~robust_adaptive_control.scenarios.RunLog`
objects; :class:`RunView` gives them the few :class:`~.bag_log.BagLog` fields that the
:mod:`.plots` functions read.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Mapping
from collections.abc import Sequence
from dataclasses import dataclass
import math
import os
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.analysis import plots
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.scenarios import MISMATCH_PATTERNS

Array = NDArray[np.float64]

MM = 1e3
DPI = plots.DPI
SNAPSHOTS = 8  # arm drawings along the circle (equal steps of the desired phase)
SETTLE_TIME = 0.6  # s, theory 5: ||e|| < 1 cm from here on
ZOOM_START = 1.0  # s, start of the zoomed error inset
PASSIVE_BAND = (1.5, 2.6)  # rad, theory 5 range of q3 in the default run
PASSIVE_RATE_LIMIT = 1.5  # rad/s, theory 5
ENVELOPE_SAMPLES = 50  # steps per block of a chattering input's envelope (50 ms)
SGN_WINDOW = (30.0, 30.03)  # s: a few control periods to show the sgn chatter step by step
LLHM_LIMITS = {'angle': (-3.0, 4.0), 'rate': (-0.5, 0.5), 'input': (-1.5, 1.5)}
"""Axis ranges of Liu et al. Figs. 1-3 (rad, rad/s, N m)."""


@dataclass(frozen=True, eq=False)
class RunView:
    """
    A headless run seen through the :class:`~.bag_log.BagLog` fields :mod:`.plots` reads.

    :param log: the :class:`~robust_adaptive_control.scenarios.RunLog`.
    :param label: the name shown in titles and legends (the scenario name by default).
    """

    log: Any
    label: str | None = None

    @property
    def name(self) -> str:
        """Label of the run (scenario name unless given)."""
        return self.label or self.log.scenario.name

    @property
    def nominal(self) -> PlanarArmParams | None:
        """The law's nominal arm data (None for the joint)."""
        return self.log.scenario.nominal

    def __getattr__(self, item: str) -> Any:
        """Delegate the array fields (t, q, qd, command, signals, p, p_d, active, ...)."""
        if item == 'log':
            raise AttributeError(item)
        return getattr(self.log, item)

    def error(self) -> Array:
        """Tracking error: (N, 2) ``(e_x, e_y)`` (arm, m) or (N,) ``e`` (joint, rad)."""
        sig = self.log.signals
        if self.log.model == 'arm':
            return np.column_stack([sig['e_x'], sig['e_y']])
        return np.asarray(sig['e'])

    def error_norm(self) -> Array:
        """``||e||`` (arm, m) or ``|e|`` (joint, rad) per step."""
        err = self.error()
        return np.linalg.norm(err, axis=1) if err.ndim == 2 else np.abs(err)


# ---------------------------------------------------------------- arm (Shin & Lee)


def link_points(params: PlanarArmParams, q: Array) -> Array:
    """
    Return the base, joint and tip positions of a planar arm (theory 1.2).

    :param params: arm data (link lengths in m).
    :param q: relative joint angles (rad), shape (..., n).
    :return: points (m), shape (..., n + 1, 2): base (0, 0), joints 2..n, tip.
    """
    th = np.cumsum(np.asarray(q, dtype=float), axis=-1)
    lengths = np.asarray(params.lengths)
    steps = np.stack([lengths * np.cos(th), lengths * np.sin(th)], axis=-1)
    base = np.zeros(steps.shape[:-2] + (1, 2))
    return np.concatenate([base, np.cumsum(steps, axis=-2)], axis=-2)


def snapshot_indices(log: Any, count: int = SNAPSHOTS) -> NDArray[np.int64]:
    """
    Sample indices at equal steps of the desired phase along the circle (first and last too).

    :param log: an arm run (``p_d`` in m, ``scenario.reference.center``).
    :param count: number of snapshots (>= 2).
    :return: increasing indices into the log, at most ``count``.
    """
    center = np.asarray(log.scenario.reference.center, dtype=float)
    rel = np.asarray(log.p_d, dtype=float) - center
    phase = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    travelled = np.maximum.accumulate(np.abs(phase - phase[0]))  # monotone for the search
    targets = np.linspace(0.0, travelled[-1], count)
    idx = np.searchsorted(travelled, targets, side='left').clip(0, travelled.size - 1)
    idx[-1] = travelled.size - 1
    return np.unique(idx)


_ACTIVE = '#2166ac'
_PASSIVE = '#e6550d'
_TIP = '#d62728'
_LIMIT = '#1b7837'


def _draw_arm(ax: Any, points: Array, passive: Sequence[int], ghost: bool = False) -> None:
    """One arm drawing: active links blue, passive links orange; a ghost is thin and grey."""
    for link in range(points.shape[0] - 1):
        free = link in passive
        colour = '0.8' if ghost else (_PASSIVE if free else _ACTIVE)
        ax.plot(points[link:link + 2, 0], points[link:link + 2, 1], color=colour,
                linewidth=0.8 if ghost else 2.4, solid_capstyle='round', zorder=2 if ghost else 4)
        if not ghost:
            ax.plot(*points[link], marker='o', markersize=5, zorder=5, markeredgecolor='k',
                    markerfacecolor='white' if free else 'k')
    if not ghost:
        ax.plot(*points[-1], marker='o', color=_TIP, markersize=3.5, zorder=6)


def _snapshot_legend(fig: Figure, radius: float | None) -> None:
    handles = [Line2D([], [], color=_ACTIVE, linewidth=2.4, label='active links 1, 2'),
               Line2D([], [], color=_PASSIVE, linewidth=2.4, label='passive link 3'),
               Line2D([], [], marker='o', color='k', markerfacecolor='white', linestyle='none',
                      label='passive joint 3 (free-swinging)'),
               Line2D([], [], color='0.8', linewidth=0.8, label='earlier snapshots'),
               Line2D([], [], color='k', linestyle='--', linewidth=0.9,
                      label='desired circle $p_d$ (R = 0.2 m)'),
               Line2D([], [], color=_TIP, linewidth=1.3, label='tip path $p$ so far')]
    if radius is not None:
        handles.append(Line2D([], [], color=_LIMIT, linestyle='-.', linewidth=1.3,
                              label=f'limit of nonsingular region (r = {radius:.3f} m)'))
    fig.legend(handles=handles, loc='outside lower center', ncol=4, fontsize='small')


def _snapshot_panel(ax: Any, log: Any, points: Array, idx: NDArray[np.int64], k: int,
                    radius: float | None, limit: float) -> None:
    """Snapshot k of the run: arm at sample idx[k], earlier ones as ghosts, path so far."""
    now = int(idx[k])
    for previous in range(k):
        _draw_arm(ax, points[previous], log.passive, ghost=True)
    _draw_arm(ax, points[k], log.passive)
    ax.plot(log.p_d[:, 0], log.p_d[:, 1], 'k--', linewidth=0.9, zorder=3)
    ax.plot(log.p[:now + 1, 0], log.p[:now + 1, 1], color=_TIP, linewidth=1.3, zorder=6)
    if radius is not None:
        ax.add_patch(Circle((0.0, 0.0), radius, fill=False, edgecolor=_LIMIT, linestyle='-.',
                            linewidth=1.3, zorder=1))
    ax.plot(0.0, 0.0, marker='s', color='k', markersize=6, zorder=7)
    j = log.passive[0] if log.passive else None
    extra = '' if j is None else f', $q_{j + 1}$ = {log.q[now, j]:.2f} rad'
    ax.set_title(f't = {log.t[now]:.2f} s{extra}', fontsize='medium')
    ax.set_xlim(-limit, limit)
    ax.set_ylim(-limit, limit)
    ax.set_aspect('equal')
    ax.grid(True, alpha=0.3)


def _passive_panels(left: Any, right: Any, log: Any, idx: NDArray[np.int64]) -> None:
    j = log.passive[0]
    left.axhspan(*PASSIVE_BAND, color='#fdae6b', alpha=0.25,
                 label=f'theory 5 range [{PASSIVE_BAND[0]:g}, {PASSIVE_BAND[1]:g}] rad')
    left.plot(log.t, log.q[:, j], color=_PASSIVE, label=f'$q_{j + 1}$')
    left.plot(log.t[idx], log.q[idx, j], 'o', color='k', markersize=3.5, label='snapshots')
    left.set_ylabel(f'passive angle $q_{j + 1}$ (rad)')
    left.legend(loc='lower right', fontsize='small')
    for sign in (1.0, -1.0):
        right.axhline(sign * PASSIVE_RATE_LIMIT, color='0.5', linestyle=':')
    right.plot(log.t, log.qd[:, j], color=_PASSIVE, label=f"$q_{j + 1}'$")
    right.plot([], [], color='0.5', linestyle=':',
               label=f'theory 5 limit $\\pm${PASSIVE_RATE_LIMIT:g} rad/s')
    right.set_ylabel(f"passive rate $q_{j + 1}'$ (rad/s)")
    right.legend(loc='lower right', fontsize='small')
    for ax in (left, right):
        ax.set_xlabel('time (s)')
        ax.grid(True, alpha=0.3)


def snapshots_figure(log: Any, radius: float | None, count: int = SNAPSHOTS) -> Figure:
    """
    Shin & Lee Fig. 2 analogue: snapshots of the arm following the circle, one per panel.

    Top rows: the arm at ``count`` equal steps of the desired phase (earlier snapshots in
    grey, the tip path so far, the desired circle, the limit of the nonsingular region);
    bottom row (arm with a passive joint): passive angle and rate with the snapshot times.

    :param log: an arm run.
    :param radius: radius of the nonsingular disc (m) to draw, or None.
    :param count: number of snapshots (a multiple of 4 fills the rows).
    """
    idx = snapshot_indices(log, count)
    points = link_points(log.scenario.real, log.q[idx])
    limit = 1.06 * max(float(np.abs(points).max()), radius or 0.0)
    cols = 4
    rows = math.ceil(idx.size / cols)
    fig = Figure(figsize=(13.0, 3.3 * rows + (3.2 if log.passive else 0.0) + 0.8),
                 layout='constrained')
    grid = fig.add_gridspec(rows + (1 if log.passive else 0), cols)
    first = None
    for k in range(idx.size):
        ax = fig.add_subplot(grid[k // cols, k % cols], sharex=first, sharey=first)
        first = first or ax
        _snapshot_panel(ax, log, points, idx, k, radius, limit)
        if k % cols == 0:
            ax.set_ylabel('y (m)')
        if k // cols == rows - 1:
            ax.set_xlabel('x (m)')
    if log.passive:
        _passive_panels(fig.add_subplot(grid[rows, :cols // 2]),
                        fig.add_subplot(grid[rows, cols // 2:]), log, idx)
    _snapshot_legend(fig, radius)
    fig.suptitle(f'Snapshots of the arm motion for the circle tracking task '
                 f'({log.scenario.name}; cf. Shin & Lee Fig. 2)')
    return fig


def tracking_error_figure(log: Any) -> Figure:
    """
    Shin & Lee Fig. 3 analogue: x and y tip errors against time, with a zoom after 1 s.

    Built on :func:`.plots.arm_error_figure` (e_x, e_y and ||e|| in mm, the 1 cm line); adds
    the y error dashed as in the paper, the t = 0.6 s mark of theory 5 and an inset at the
    millimetre scale.
    """
    view = RunView(log)
    fig = plots.arm_error_figure(view)
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_label() == 'e_y':
                line.set_linestyle('--')
        ax.axvline(SETTLE_TIME, color='0.5', linestyle='-.', linewidth=1.0,
                   label=f't = {SETTLE_TIME:g} s: theory 5 bound 1 cm from here on')
        ax.legend(loc='upper right', fontsize='small')
    _zoom_inset(fig.axes[0], log.t, view.error() * MM)
    fig.suptitle(f'Position tracking error ({log.scenario.name}; cf. Shin & Lee Fig. 3)')
    return fig


def _zoom_inset(ax: Any, t: Array, err: Array) -> None:
    """Inset below the zero line of ``ax``: e_x, e_y (mm) for t >= ZOOM_START."""
    late = t >= ZOOM_START
    inset = ax.inset_axes((0.40, 0.11, 0.57, 0.28))
    inset.plot(t[late], err[late, 0], color='C0', linewidth=1.0)
    inset.plot(t[late], err[late, 1], color='C1', linewidth=1.0, linestyle='--')
    inset.axhline(0.0, color='0.6', linewidth=0.6)
    inset.set_title(f'zoom: e_x, e_y (mm) for t >= {ZOOM_START:g} s', fontsize='small')
    inset.tick_params(labelsize='small')
    inset.grid(True, alpha=0.3)


def estimates_figure(log: Any) -> Figure | None:
    """
    Adaptive bound estimates and rho (:func:`.plots.estimates_figure`) with ||q'|| overlaid.

    Theory 5 expects rho to be largest when the joints are fastest; the joint speed is drawn on
    a second axis of the rho panel. None for a law without estimates.
    """
    fig = plots.estimates_figure(RunView(log))
    if fig is None:
        return None
    bottom = fig.axes[1]
    speed = bottom.twinx()
    speed.plot(log.t, np.linalg.norm(log.qd, axis=1), color='0.4', linestyle='--',
               linewidth=1.0, label="||q'||")
    speed.set_ylabel("joint speed ||q'|| (rad/s)")
    speed.legend(loc='center right', fontsize='small')
    fig.suptitle(f'Adaptive bound estimates ({log.scenario.name})')
    return fig


# ---------------------------------------------------------------- joint (Liu et al.)


def _llhm(fig: Figure, what: str, log: Any, number: int) -> Figure:
    fig.axes[0].set_xlim(0.0, float(log.t[-1]))
    fig.suptitle(f'{what} ({log.scenario.name}; cf. Liu et al. Fig. {number})')
    return fig


def angle_tracking_figure(log: Any) -> Figure:
    """Liu et al. Fig. 1 analogue: th and thm (rad) on the paper's axis range."""
    fig = plots.angle_figure(RunView(log))
    fig.axes[0].set_ylim(*LLHM_LIMITS['angle'])
    return _llhm(fig, 'Angle tracking', log, 1)


def rate_tracking_figure(log: Any) -> Figure:
    """Liu et al. Fig. 2 analogue: th' and thm' (rad/s) on the paper's axis range."""
    fig = plots.rate_figure(RunView(log))
    fig.axes[0].set_ylim(*LLHM_LIMITS['rate'])
    return _llhm(fig, 'Rate tracking', log, 2)


def control_input_figure(log: Any) -> Figure:
    """Liu et al. Fig. 3 analogue: u (N m), axis at least the paper's +-1.5 N m."""
    fig = plots.input_figure(RunView(log))
    low, high = fig.axes[0].get_ylim()
    fig.axes[0].set_ylim(min(low, LLHM_LIMITS['input'][0]), max(high, LLHM_LIMITS['input'][1]))
    return _llhm(fig, 'Control input', log, 3)


# ---------------------------------------------------------------- overlays


def error_overlay_figure(logs: Sequence[Any], title: str) -> Figure:
    """Overlaid error norms of several runs (:func:`.plots.comparison_error_figure`)."""
    views = [RunView(log) for log in logs]
    fig = plots.comparison_error_figure(views, [v.name for v in views])
    fig.suptitle(title)
    return fig


def input_overlay_figure(logs: Sequence[Any], title: str) -> Figure:
    """Overlaid commands of several runs (:func:`.plots.comparison_torque_figure`)."""
    views = [RunView(log) for log in logs]
    fig = plots.comparison_torque_figure(views, [v.name for v in views])
    if logs[0].model == 'joint':
        fig.axes[0].set_ylabel('control input u (N m)')
    fig.suptitle(title)
    return fig


def failure_figure(detected: Any, notified: Any) -> Figure:
    """
    Actuator failure of joint 3 mid-circle: tip error and applied torques.

    Top: ||e|| (mm, log scale) of the run that detects the failure from the efforts and of the
    run the simulator notifies, with the failure and the switch times marked. Bottom: the
    torques actually applied in the detected run; the failed joint's is exactly 0 afterwards.
    """
    fig = Figure(figsize=(9.0, 6.5), layout='constrained')
    top, bottom = fig.subplots(2, 1, sharex=True)
    for log, label in ((detected, 'detected from efforts'), (notified, 'notified')):
        err = np.linalg.norm(log.p - log.p_d, axis=1) * 1e3
        top.semilogy(log.t, np.maximum(err, 1e-4), label=f'||e||, {label}')
    plots.mark_failure((top, bottom), detected.events, 'joint 3 fails', 'switch (detected)')
    top.axhline(10.0, color='0.5', linestyle=':', label='1 cm')
    top.set_ylabel('tip error (mm, log scale)')
    top.legend(loc='lower left', fontsize=8)
    top.set_title('Fully actuated arm, joint 3 actuator fails at t = 2.5 s')
    for j in range(detected.applied.shape[1]):
        bottom.plot(detected.t, detected.applied[:, j], label=f'joint {j + 1}')
    bottom.set_xlabel('time (s)')
    bottom.set_ylabel('applied torque (N m)')
    bottom.legend(loc='upper right', fontsize=8)
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    return fig


def envelope(t: Array, y: Array, samples: int) -> tuple[Array, Array, Array]:
    """
    Min-max envelope of a signal over consecutive blocks of ``samples`` points.

    :return: (block start times, block minima, block maxima); a shorter last block is kept.
    """
    starts = np.arange(0, t.size, samples)
    return t[starts], np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts)


def input_ablation_figure(default: Any, sgn: Any, robust_off: Any,
                          window: tuple[float, float] = SGN_WINDOW) -> Figure:
    """
    MRAC input of the default run (sat), the sgn ablation and the robust-term-off ablation.

    Top: the whole run; the chattering sgn input is drawn first, as its min-max envelope per
    :data:`ENVELOPE_SAMPLES` steps, so that the others stay visible. Bottom: a few control
    periods (``window``, s) as held (zero-order-hold) steps, where the sgn input switches sign
    every step.
    """
    fig = Figure(figsize=(9.0, 6.5), layout='constrained')
    top, bottom = fig.subplots(2, 1)
    t_env, low, high = envelope(sgn.t, sgn.command[:, 0], ENVELOPE_SAMPLES)
    top.fill_between(t_env, low, high, color='C1', alpha=0.7, linewidth=0.0,
                     label=f'{sgn.scenario.name} (min-max per {ENVELOPE_SAMPLES} steps)')
    top.plot(robust_off.t, robust_off.command[:, 0], color='C2', linewidth=0.8,
             label=robust_off.scenario.name)
    top.plot(default.t, default.command[:, 0], color='C0', linewidth=0.8,
             label=default.scenario.name)
    for log, colour in ((sgn, 'C1'), (robust_off, 'C2'), (default, 'C0')):
        shown = (log.t >= window[0]) & (log.t <= window[1])
        bottom.plot(log.t[shown], log.command[shown, 0], color=colour, drawstyle='steps-post',
                    marker='.', markersize=4, linewidth=1.0, label=log.scenario.name)
    top.axvspan(*window, color='0.5', alpha=0.3, label='zoom below')
    for bound in (1.5, -1.5):
        top.axhline(bound, color='k', linestyle=':', linewidth=0.8)
    top.plot([], [], color='k', linestyle=':', linewidth=0.8, label='paper axis $\\pm$1.5 N m')
    top.set_xlim(0.0, float(default.t[-1]))
    bottom.set_xlim(*window)
    top.set_ylabel('control input u (N m)')
    bottom.set_ylabel('control input u (N m)')
    top.set_xlabel('time (s)')
    bottom.set_xlabel('time (s)')
    top.legend(loc='upper right', fontsize='small', ncol=2)
    bottom.legend(loc='upper right', fontsize='small', ncol=3)
    bottom.set_title(f'zoom: {window[0]:g} s to {window[1]:g} s, held command per 1 ms step',
                     fontsize='medium')
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    fig.suptitle('Joint input: boundary layer (sat, default) against sgn and robust term off')
    return fig


# ---------------------------------------------------------------- the list of files


@dataclass(frozen=True)
class FigureSpec:
    """
    One output file.

    :param name: file name (PNG).
    :param needs: the scenarios it draws (all must be present).
    :param build: ``build(logs, radius)`` -> Figure (or None when there is nothing to draw),
        ``logs`` by scenario name, ``radius`` the nonsingular-disc radius (m) or None.
    :param caption: one line on what the figure shows.
    """

    name: str
    needs: tuple[str, ...]
    build: Callable[[Mapping[str, Any], float | None], Figure | None]
    caption: str


def _runs(logs: Mapping[str, Any], names: Sequence[str]) -> list[Any]:
    return [logs[name] for name in names]


_ARM_ABLATION = ('arm_default', 'arm_robust_off', 'arm_pd', 'arm_fully_actuated')
_ARM_MISMATCH = ('arm_default',) + tuple(f'arm_mismatch_{p}' for p in MISMATCH_PATTERNS)
_ARM_MISMATCH_DIST = ('arm_disturbance',) + tuple(
    f'arm_mismatch_{p}_dist' for p in MISMATCH_PATTERNS)
_ARM_SPIKES = ('arm_default', 'arm_mismatch_reverse', 'arm_mismatch_passive')
_MRAC_ABLATION = ('mrac_default', 'mrac_adaptation_off', 'mrac_robust_off', 'mrac_sgn',
                  'mrac_pd')
_MRAC_INPUTS = ('mrac_default', 'mrac_sgn', 'mrac_robust_off')
_MRAC_ROBUST = ('mrac_mismatch_up_dist', 'mrac_disturbance', 'mrac_mismatch_up',
                'mrac_mismatch_down', 'mrac_default')  # noisy runs first, clean ones on top
_MRAC_SLOW = ('mrac_default', 'mrac_slow_reference')
_FAILURE = ('arm_failure_joint3', 'arm_failure_joint3_notified')


def _figure_specs() -> list[FigureSpec]:
    d, m = 'arm_default', 'mrac_default'
    return [
        FigureSpec('sl_fig2_snapshots.png', (d,), lambda L, r: snapshots_figure(L[d], r),
                   'arm snapshots along the circle, passive link 3, nonsingular limit'),
        FigureSpec('sl_fig3_tracking_error.png', (d,),
                   lambda L, r: tracking_error_figure(L[d]), 'x and y tip errors against time'),
        FigureSpec('arm_torques.png', (d,), lambda L, r: plots.torque_figure(RunView(L[d])),
                   'active joint torques of the default run'),
        FigureSpec('arm_estimates.png', (d,),
                   lambda L, r: estimates_figure(L[d]),
                   "adaptive bound estimates theta_hat, rho and ||q'||"),
        FigureSpec('llhm_fig1_angle.png', (m,), lambda L, r: angle_tracking_figure(L[m]),
                   'joint angle th against the reference model thm'),
        FigureSpec('llhm_fig2_rate.png', (m,), lambda L, r: rate_tracking_figure(L[m]),
                   "joint rate th' against thm'"),
        FigureSpec('llhm_fig3_input.png', (m,), lambda L, r: control_input_figure(L[m]),
                   'control input u'),
        FigureSpec('mrac_error.png', (m,),
                   lambda L, r: plots.joint_error_figure(RunView(L[m])),
                   'tracking error e = th - thm'),
        FigureSpec('mrac_gains.png', (m,), lambda L, r: plots.gains_figure(RunView(L[m])),
                   'adaptive gains k0, k1, k2 and the ideal gains'),
        FigureSpec('robust_arm_ablation_error.png', _ARM_ABLATION,
                   lambda L, r: error_overlay_figure(
                       _runs(L, _ARM_ABLATION), 'Arm: robust term off, PD baseline, '
                       'fully actuated arm against the default run'),
                   'arm ||e||: default, robust term off, PD, fully actuated'),
        FigureSpec('robust_arm_mismatch_error.png', _ARM_MISMATCH,
                   lambda L, r: error_overlay_figure(
                       _runs(L, _ARM_MISMATCH), 'Arm: $\\pm$30 % nominal-model patterns, '
                       'no disturbance'), 'arm ||e|| for every mismatch pattern'),
        FigureSpec('robust_arm_mismatch_dist_error.png', _ARM_MISMATCH_DIST,
                   lambda L, r: error_overlay_figure(
                       _runs(L, _ARM_MISMATCH_DIST), 'Arm: mismatch patterns with '
                       'd_max = 0.1 N m'), 'arm ||e|| for every pattern with disturbance'),
        FigureSpec('robust_arm_mismatch_torques.png', _ARM_SPIKES,
                   lambda L, r: input_overlay_figure(
                       _runs(L, _ARM_SPIKES), 'Arm torques: patterns with m3 down and I3 up '
                       'give the largest initial spikes'),
                   'torques of the reverse and passive patterns against the default'),
        FigureSpec('robust_mrac_ablation_error.png', _MRAC_ABLATION,
                   lambda L, r: error_overlay_figure(
                       _runs(L, _MRAC_ABLATION), 'Joint: ablations and PD baseline'),
                   'MRAC |e|: default, adaptation off, robust term off, sgn, PD'),
        FigureSpec('robust_mrac_ablation_input.png', _MRAC_INPUTS,
                   lambda L, r: input_ablation_figure(*_runs(L, _MRAC_INPUTS)),
                   'MRAC u: sat (default), sgn, no robust term; zoom on the sgn chatter'),
        FigureSpec('robust_mrac_mismatch_error.png', _MRAC_ROBUST,
                   lambda L, r: error_overlay_figure(
                       _runs(L, _MRAC_ROBUST), 'Joint: $\\pm$30 % plant patterns and '
                       'd_max = 0.2 N m'), 'MRAC |e| for the plant patterns and disturbance'),
        FigureSpec('robust_mrac_mismatch_input.png', _MRAC_ROBUST,
                   lambda L, r: input_overlay_figure(
                       _runs(L, _MRAC_ROBUST), 'Joint input: plant patterns and disturbance'),
                   'MRAC u for the plant patterns and disturbance'),
        FigureSpec('arm_failure_error.png', _FAILURE,
                   lambda L, r: failure_figure(*_runs(L, _FAILURE)),
                   'Joint 3 fails mid-circle: tip error (failure and switch marked), torques'),
        FigureSpec('robust_mrac_slow_reference_input.png', _MRAC_SLOW,
                   lambda L, r: input_overlay_figure(
                       _runs(L, _MRAC_SLOW), 'Joint input: r = sin(0.05 pi t) (default) '
                       'against r = sin(0.05 t)'), 'MRAC u for the two reference frequencies'),
    ]


FIGURES: tuple[FigureSpec, ...] = tuple(_figure_specs())


def available_figures(names: Sequence[str] | set[str]) -> list[FigureSpec]:
    """Return the entries of :data:`FIGURES` whose scenarios are all in ``names``."""
    present = set(names)
    return [spec for spec in FIGURES if present.issuperset(spec.needs)]


def write_figure(spec: FigureSpec, logs: Mapping[str, Any], radius: float | None,
                 folder: str | os.PathLike) -> Path | None:
    """
    Build and save one figure.

    :param spec: the entry of :data:`FIGURES`.
    :param logs: runs by scenario name (those of ``spec.needs`` at least).
    :param radius: nonsingular-disc radius (m) for the snapshots, or None.
    :param folder: output folder (must exist).
    :return: the file written, or None when the figure had nothing to draw.
    """
    fig = spec.build(logs, radius)
    if fig is None:
        return None
    path = Path(folder) / spec.name
    fig.savefig(path, dpi=DPI)
    return path


def write_figures(logs: Mapping[str, Any], folder: str | os.PathLike,
                  radius: float | None = None) -> list[Path]:
    """
    Write every figure of :data:`FIGURES` whose scenarios are in ``logs``.

    :param logs: runs by scenario name.
    :param folder: output folder (created if missing).
    :param radius: nonsingular-disc radius (m) for the snapshots, or None for no circle.
    :return: the files written, in :data:`FIGURES` order.
    """
    Path(folder).mkdir(parents=True, exist_ok=True)
    written = (write_figure(spec, logs, radius, folder) for spec in available_figures(logs))
    return [path for path in written if path is not None]

