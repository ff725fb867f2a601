"""
A study's figures: the objective against each varied parameter, a heat map of two, a histogram.

Drawn with matplotlib's Agg backend into ``<output>/figures``: ``objective_vs_parameters.png``
(one panel per varied parameter, the worst run marked), ``heatmap.png`` (the worst objective
per cell over the study's two heat-map parameters: a grid's own values, or 12 x 12 bins of a
Monte-Carlo study) and ``histogram.png`` (histograms of the objective and of the peak torque
over the runs). Diverged runs are drawn at the top of each scatter panel in red and counted in
the histograms' titles; refused runs are left out.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from robust_adaptive_control.studies import results as res  # noqa: E402
from robust_adaptive_control.studies.summary import objective_values  # noqa: E402

BINS = 12


def draw_figures(study: Any, table: res.Table, folder: Path) -> list[Path]:
    """Draw the three figures; return their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    values = objective_values(table, study.objective)
    keep = ~np.isnan(values)
    if not keep.any():  # every run refused: nothing to draw
        return []
    finite = np.isfinite(values)
    top = float(values[finite].max()) if finite.any() else 1.0
    scatter = folder / 'objective_vs_parameters.png'
    paths = [_scatter(study, table, values, keep, finite, top, scatter),
             _histogram(study, table, values, finite, folder / 'histogram.png')]
    if len(study.names) >= 2:
        paths.append(_heatmap(study, table, values, keep, folder / 'heatmap.png'))
    return paths


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _scatter(study: Any, table: res.Table, values: np.ndarray, keep: np.ndarray,
             finite: np.ndarray, top: float, path: Path) -> Path:
    names = study.names
    cols = min(3, len(names))
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    worst = int(np.nanargmax(np.where(keep, values, -math.inf))) if keep.any() else None
    for ax, name in zip(axes.flat, names, strict=False):
        x = np.asarray(table[name], dtype=float)
        ax.scatter(x[finite], values[finite], s=6, alpha=0.5, color='tab:blue', lw=0)
        bad = keep & ~finite
        if bad.any():
            ax.scatter(x[bad], np.full(bad.sum(), top), s=14, color='tab:red', marker='x',
                       label='diverged')
            ax.legend(loc='best', fontsize=7)
        if worst is not None and finite[worst]:
            ax.scatter([x[worst]], [values[worst]], s=40, facecolors='none',
                       edgecolors='tab:red', lw=1.2)
        ax.set_xlabel(name)
        ax.set_ylabel(study.objective)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle(f'{study.name}: {study.objective} per run ({len(values)} runs)', fontsize=10)
    return _save(fig, path)


def _histogram(study: Any, table: res.Table, values: np.ndarray, finite: np.ndarray,
               path: Path) -> Path:
    """Histograms of the objective and the peak torque (arm: the largest joint's; joint: u)."""
    peak = 'torque_peak_max' if 'torque_peak_max' in table else 'input_peak'
    panels = [(study.objective, values)]
    if peak in table and peak != study.objective:
        panels.append((f'{peak} (N m)', np.asarray(table[peak], dtype=float)))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.0 * len(panels), 3.4), squeeze=False)
    for ax, (label, data) in zip(axes.flat, panels, strict=True):
        shown = data[finite & np.isfinite(data)]
        ax.hist(shown, bins=40, color='tab:blue', alpha=0.8)
        ax.set_xlabel(label)
        ax.set_ylabel('runs')
        ax.grid(alpha=0.3)
    diverged = int((~finite & ~np.isnan(values)).sum())
    fig.suptitle(f'{study.name}: {int(finite.sum())} runs'
                 + (f', {diverged} diverged (not shown)' if diverged else ''), fontsize=10)
    return _save(fig, path)


def _edges(study: Any, name: str, x: np.ndarray) -> np.ndarray:
    if study.sampling == 'grid':
        centres = np.unique(x)
        if centres.size == 1:
            return np.array([centres[0] - 0.5, centres[0] + 0.5])
        mid = 0.5 * (centres[1:] + centres[:-1])
        return np.concatenate([[2 * centres[0] - mid[0]], mid, [2 * centres[-1] - mid[-1]]])
    low, high = float(np.min(x)), float(np.max(x))
    return np.linspace(low, high if high > low else low + 1.0, BINS + 1)


def _heatmap(study: Any, table: res.Table, values: np.ndarray, keep: np.ndarray,
             path: Path) -> Path:
    a, b = study.heatmap or study.names[:2]
    all_x, all_y = np.asarray(table[a], dtype=float), np.asarray(table[b], dtype=float)
    ex, ey = _edges(study, a, all_x), _edges(study, b, all_y)  # the cells of every run
    x, y, v = all_x[keep], all_y[keep], values[keep]
    ix = np.clip(np.searchsorted(ex, x, side='right') - 1, 0, len(ex) - 2)
    iy = np.clip(np.searchsorted(ey, y, side='right') - 1, 0, len(ey) - 2)
    grid = np.full((len(ey) - 1, len(ex) - 1), np.nan)
    for i, j, value in zip(iy, ix, v, strict=True):
        grid[i, j] = value if np.isnan(grid[i, j]) else max(grid[i, j], value)
    shown = np.where(np.isinf(grid), np.nan, grid)
    fig, ax = plt.subplots(figsize=(5.8, 4.4))
    mesh = ax.pcolormesh(ex, ey, np.ma.masked_invalid(shown), cmap='viridis', shading='flat')
    fig.colorbar(mesh, ax=ax, label=f'worst {study.objective} in the cell')
    for i, j in zip(*np.nonzero(np.isinf(grid)), strict=True):
        ax.text(0.5 * (ex[j] + ex[j + 1]), 0.5 * (ey[i] + ey[i + 1]), 'x', color='red',
                ha='center', va='center')
    ax.set_xlabel(a)
    ax.set_ylabel(b)
    ax.set_title(f'{study.name}: worst {study.objective} by {a} and {b}', fontsize=10)
    return _save(fig, path)
