"""
A study's summary: the worst case and the values behind it, percentiles, the acceptance bands.

:func:`summarize` reads a results table (:mod:`.results`). The worst case is the run with the
largest objective; a run that diverged counts as worse than any finite value, a run the law
refused is left out (and counted). Percentiles are over the finite values of each metric, of
the runs that neither diverged nor were refused. The bands are the base scenario's absolute
bands of :mod:`..analysis.bands` whose metric the batched runs compute; each gets the share of
runs that pass it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from robust_adaptive_control.analysis.bands import all_bands
from robust_adaptive_control.analysis.bands import check
from robust_adaptive_control.analysis.bands import metric_value
from robust_adaptive_control.studies import results as res

PERCENTILES = (50, 90, 95, 99)


def objective_values(table: res.Table, objective: str) -> np.ndarray:
    """Return the objective per run: diverged runs +inf, refused runs NaN."""
    values = np.asarray(table[objective], dtype=float).copy()
    values[np.asarray(table[res.DIVERGED], dtype=bool)] = math.inf
    refused = np.asarray([bool(r) for r in table.get('refused', [''] * len(values))])
    values[refused] = math.nan
    # No value without a refusal: the run diverged or never met the metric (never settled).
    values[~refused & np.isnan(values)] = math.inf
    return values


def statistic(values: np.ndarray, which: str) -> float:
    """``max``, ``mean`` or ``pNN`` of the objective over the runs that were not refused."""
    values = values[~np.isnan(values)]
    if values.size == 0:
        return math.nan
    if which == 'max':
        return float(values.max())
    if which == 'mean':
        return float(values.mean())
    return float(np.percentile(values, float(which[1:]), method='linear'))


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def summarize(study: Any, table: res.Table) -> dict[str, Any]:
    """
    Summarise a study's results (plain JSON types).

    :param study: the :class:`.Study`.
    :param table: its results table.
    """
    model = study.base.model
    objective = objective_values(table, study.objective)
    runs = len(objective)
    valid = ~np.isnan(objective)
    out: dict[str, Any] = {
        'study': study.name, 'scenario': study.scenario, 'sampling': study.sampling,
        'runs': runs, 'refused': int((~valid).sum()),
        'diverged': int(np.asarray(table[res.DIVERGED], dtype=bool).sum()),
        'objective': study.objective, 'parameters': list(study.names),
    }
    if valid.any():
        worst = int(np.flatnonzero(valid)[np.argmax(objective[valid])])
        out['worst'] = {
            'run': int(table[res.RUN][worst]), 'value': _finite(objective[worst]),
            'diverged': bool(table[res.DIVERGED][worst]),
            'values': {name: float(table[name][worst]) for name in study.names},
            'metrics': {m: _finite(float(table[m][worst]))
                        for m in res.scalar_metric_names(model)}}
    stats = {}
    kept = valid & ~np.asarray(table[res.DIVERGED], dtype=bool)  # not refused, not diverged
    for metric in res.scalar_metric_names(model):
        values = np.asarray(table[metric], dtype=float)[kept]
        values = values[np.isfinite(values)]
        if values.size == 0:
            continue
        stats[metric] = {'min': float(values.min()), 'mean': float(values.mean()),
                         **{f'p{p}': float(np.percentile(values, p)) for p in PERCENTILES},
                         'max': float(values.max()), 'count': int(values.size)}
    out['percentiles'] = stats
    out['bands'] = _bands(study, table, valid, model)
    return out


def _bands(study: Any, table: res.Table, valid: np.ndarray, model: str) -> list[dict[str, Any]]:
    computed = set(res.unflatten(dict.fromkeys(res.scalar_metric_names(model), 0.0), model))
    rows = [res.unflatten({c: table[c][i] for c in res.scalar_metric_names(model)}, model)
            for i in np.flatnonzero(valid)]
    out = []
    for band in all_bands():
        if band.scenarios != (study.scenario,):
            continue
        key = band.metric.split('(')[-1].split('[')[0].rstrip(')')
        if key not in computed:
            continue
        values = [metric_value(m, band.metric) for m in rows]
        if all(v is None for v in values):  # e.g. a window beyond a shortened duration
            out.append({'quantity': band.quantity, 'condition': band.condition,
                        'source': band.source, 'passed': 0, 'runs': len(rows), 'share': None})
            continue
        passed = sum(check(v, band.op, band.limits) for v in values)
        out.append({'quantity': band.quantity, 'condition': band.condition,
                    'source': band.source, 'passed': int(passed), 'runs': len(rows),
                    'share': passed / len(rows)})
    return out


def worst_text(worst: dict[str, Any]) -> str:
    """Return the worst case's objective in words: its value, ``diverged`` or ``no value``."""
    if worst['diverged']:
        return 'diverged'
    if worst['value'] is None:
        return 'no value (the run never met it, e.g. never settled)'
    return f"{worst['value']:.4g}"


def _fmt(value: Any) -> str:
    if value is None:
        return 'n/a'
    if isinstance(value, float):
        return f'{value:.4g}'
    return str(value)


def summary_markdown(summary: dict[str, Any]) -> str:
    """Return the summary as a short Markdown report."""
    lines = [f"# Study {summary['study']}", '',
             f"Base scenario `{summary['scenario']}`, {summary['sampling']} sampling, "
             f"{summary['runs']} runs ({summary['diverged']} diverged, {summary['refused']} "
             f"refused by the law). Objective: `{summary['objective']}`.", '']
    worst = summary.get('worst')
    if worst:
        values = ', '.join(f'{k} = {_fmt(v)}' for k, v in worst['values'].items())
        state = worst_text(worst)
        lines += ['## Worst case', '', f"Run {worst['run']}: {summary['objective']} = {state}, "
                  f'at {values}.', '']
    if summary['percentiles']:
        lines += ['## Percentiles', '', '| metric | min | p50 | p90 | p95 | p99 | max |',
                  '| --- | --- | --- | --- | --- | --- | --- |']
        for metric, s in summary['percentiles'].items():
            lines.append(f'| {metric} | ' + ' | '.join(
                _fmt(s[k]) for k in ('min', 'p50', 'p90', 'p95', 'p99', 'max')) + ' |')
        lines.append('')
    if summary['bands']:
        lines += ['## Acceptance bands of the base scenario', '',
                  '| quantity | condition | runs within | share |', '| --- | --- | --- | --- |']
        for band in summary['bands']:
            share = 'n/a' if band['share'] is None else f"{100.0 * band['share']:.1f} %"
            lines.append(f"| {band['quantity']} | {band['condition']} | {band['passed']} of "
                         f"{band['runs']} | {share} |")
        lines.append('')
    return '\n'.join(lines)
