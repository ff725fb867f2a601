"""
Gain tuning against a study's uncertainty set: optuna's TPE sampler on top of :func:`.evaluate`.

Each trial takes gains from the study's ``tune.parameters`` ranges, runs every run of the study
with them (the same uncertainty set, the same chunks and executor as ``sweep``) and scores the
chosen statistic of the objective over the runs (``max``: the worst case). The torque limit is a
constraint, not a clip: a trial whose largest peak torque over the runs exceeds
``tune.torque_limit`` is infeasible (optuna's constrained TPE), so the tuned gains never lean on
saturation. A trial whose gains the law refuses, or with a diverged run, scores
:data:`PENALTY`. :func:`params_file` writes the best gains as a ROS 2 parameter file for the
controller node (with the torque limit as its saturation).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np
from robust_adaptive_control.studies.study import apply
from robust_adaptive_control.studies.study import gain_parameters
from robust_adaptive_control.studies.study import Study
from robust_adaptive_control.studies.summary import objective_values
from robust_adaptive_control.studies.summary import statistic
from robust_adaptive_control.studies.sweep import evaluate
from robust_adaptive_control.studies.sweep import Executor

PENALTY = 1e3  # score of a trial that is refused or diverges (the objective's units)


@dataclass
class TuneOutcome:
    """
    The result of :func:`tune`.

    :param gains: the best feasible trial's gain values (parameter names), or None if no trial
        was feasible.
    :param value: its score (the statistic of the objective).
    :param peak: its largest peak torque over the runs (N m).
    :param baseline: the score and peak of the study's own gains (trial 0), for comparison.
    :param trials: every trial: number, gains, score, peak, feasible.
    """

    gains: dict[str, float] | None
    value: float | None
    peak: float | None
    baseline: dict[str, float | None]
    trials: list[dict[str, Any]]


def _peak_column(study: Study) -> str:
    return 'torque_peak_max' if study.base.model == 'arm' else 'input_peak'


def score(study: Study, table: dict[str, np.ndarray]) -> tuple[float, float]:
    """(statistic of the objective, largest peak torque) of one evaluated set of runs."""
    values = objective_values(table, study.objective)
    if np.isnan(values).all() or np.isinf(values).any():
        return PENALTY, math.inf
    value = statistic(values, study.tune.statistic)
    peaks = np.asarray(table[_peak_column(study)], dtype=float)
    peaks = peaks[~np.isnan(values)]
    return (value if math.isfinite(value) else PENALTY), float(np.nanmax(peaks))


def _suggest(trial: Any, parameter: Any) -> float:
    if parameter.kind == 'values':
        return float(trial.suggest_categorical(parameter.name, list(parameter.values)))
    if parameter.kind == 'integers':
        return float(trial.suggest_int(parameter.name, int(parameter.low), int(parameter.high)))
    return float(trial.suggest_float(parameter.name, parameter.low, parameter.high))


def tune(study: Study, executor: Executor, *, trials: int | None = None,
         progress: bool = False) -> TuneOutcome:
    """
    Tune the study's ``tune.parameters``.

    :param trials: number of trials; None for ``tune.trials``.
    :raises ValueError: the study has no ``tune:`` section.
    """
    import optuna

    spec = study.tune
    if spec is None:
        raise ValueError(f'study {study.name!r} has no "tune:" section')
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    base_value, base_peak = score(study, evaluate(study, executor))
    sampler = optuna.samplers.TPESampler(seed=spec.seed)
    search = optuna.create_study(direction='minimize', sampler=sampler)
    records: list[dict[str, Any]] = []

    def objective(trial: Any) -> float:
        gains = {p.name: _suggest(trial, p) for p in spec.parameters}
        try:
            tuned_scenario(study, gains)  # the gains (with the torque limit) check their fields
            table = evaluate(study, executor, fixed=gains)
            value, peak = score(study, table)
            refused = bool(np.all([bool(r) for r in table['refused']]))
        except ValueError:
            value, peak, refused = PENALTY, math.inf, True
        excess = peak - spec.torque_limit if math.isfinite(peak) else 1e6
        trial.set_constraint('torque_excess', excess)  # feasible when <= 0
        records.append({'trial': trial.number, 'gains': gains, 'value': value,
                        'peak': peak if math.isfinite(peak) else None,
                        'feasible': excess <= 0.0 and value < PENALTY, 'refused': refused})
        if progress:
            print(f'tune: trial {trial.number}: {study.tune.statistic} {study.objective} = '
                  f'{value:.4g}, peak torque {peak:.4g} N m'
                  + ('' if excess <= 0.0 else ' (over the limit)'), flush=True)
        return value

    search.optimize(objective, n_trials=spec.trials if trials is None else trials)
    feasible = [r for r in records if r['feasible']]
    best = min(feasible, key=lambda r: r['value']) if feasible else None
    return TuneOutcome(
        gains=None if best is None else best['gains'],
        value=None if best is None else best['value'],
        peak=None if best is None else best['peak'],
        baseline={'value': base_value, 'peak': base_peak if math.isfinite(base_peak) else None},
        trials=records)


def tuned_scenario(study: Study, gains: dict[str, float]) -> Any:
    """
    Return the controller that was tuned, on the base scenario's plant.

    The base scenario with the study's fixed gains (its fixed plant and disturbance values are
    the uncertainty set's, not the controller's), the tuned gains and the torque limit as the
    saturation.
    """
    names = set(gain_parameters(study.base))
    fixed = {k: v for k, v in study.fixed.items() if k in names}
    return apply(study.base, {**fixed, **gains, 'torque_limit': study.tune.torque_limit})


def params_file(study: Study, gains: dict[str, float]) -> dict[str, Any]:
    """
    Return the controller parameters of the tuned gains (a ROS 2 parameter file's mapping).

    Every gain of the tuned controller (:func:`tuned_scenario`) is written, whole vectors and
    the law's switches (robust term, adaptation), under the controller's parameter names
    (config/controller.yaml), and its saturation is the tuning's torque limit.
    """
    scenario = tuned_scenario(study, gains)
    g = scenario.gains
    limit = float(study.tune.torque_limit)
    params: dict[str, Any]
    if scenario.model == 'arm':
        section = {'lambda': [float(v) for v in g.lam], 'k': [float(v) for v in g.k]}
        if scenario.law == 'cartesian':
            section.update(gamma=[float(v) for v in g.gamma], sigma=float(g.sigma),
                           eps=float(g.eps), robust=bool(g.robust))
        params = {'cartesian': section,
                  'arm': {'torque_limit': [limit] * len(scenario.real.active)}}
    else:
        section = {'a0': float(g.a0), 'a1': float(g.a1), 'b': float(g.b)}
        if scenario.law == 'mrac':
            q11, q12, q22 = g.q
            if q12 != 0.0:
                raise ValueError('the controller takes a diagonal Q (q11, q22); this law has '
                                 f'q12 = {q12}')
            section.update(gamma=[float(v) for v in g.gamma], f_max=float(g.f_max),
                           phi=float(g.phi), q=[float(q11), float(q22)],
                           robust=bool(g.robust), adaptation=bool(g.adaptation))
            params = {'mrac': section}
        else:
            params = {'mrac': section, 'pd': {'kp': float(g.kp), 'kd': float(g.kd)}}
        params['joint'] = {'torque_limit': [limit]}
    return {'/**': {'ros__parameters': params}}
