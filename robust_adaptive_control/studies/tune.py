"""
Gain tuning against a study's uncertainty set: optuna's TPE sampler on top of :func:`.evaluate`.

Each trial takes gains from the study's ``tune.parameters`` ranges, runs every run of the study
with them (the same uncertainty set, the same chunks and executor as ``sweep``) and scores the
chosen statistic of the objective over the runs (``max``: the worst case). The torque limit is a
constraint, not a clip: a trial whose largest peak torque over the runs exceeds
``tune.torque_limit`` is infeasible (optuna's constrained TPE), so the tuned gains never lean on
saturation. A trial whose gains the law refuses scores :data:`PENALTY`; one with diverged runs
(or runs that never meet the objective) scores :data:`PENALTY` plus their number and is
infeasible by :data:`DIVERGED_EXCESS` per run (more than any peak, capped at :data:`PEAK_CAP`),
so the search still learns which gains diverge less. :func:`params_file` writes the best gains
as a ROS 2 parameter file for the controller node (with the torque limit as its saturation).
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
PEAK_CAP = 1e5  # N m: a peak counts at most this much in the constraint
DIVERGED_EXCESS = 1e6  # constraint violation per unbounded run: more than any capped peak


@dataclass
class TuneOutcome:
    """
    The result of :func:`tune`.

    :param gains: the best feasible trial's gain values (parameter names), or None if no trial
        was feasible.
    :param value: its score (the statistic of the objective).
    :param peak: its largest peak torque over the runs (N m).
    :param baseline: the score and peak of the study's own gains (run before the trials, not a
        trial), for comparison.
    :param trials: every trial: number, gains, score, peak, feasible.
    """

    gains: dict[str, float] | None
    value: float | None
    peak: float | None
    baseline: dict[str, float | None]
    trials: list[dict[str, Any]]


def _peak_column(study: Study) -> str:
    return 'torque_peak_max' if study.base.model == 'arm' else 'input_peak'


def score(study: Study, table: dict[str, np.ndarray]) -> tuple[float, float, int]:
    """
    Return (statistic of the objective, largest peak torque, unbounded runs) of a set of runs.

    The peak is over the runs that did not diverge (+inf when none). An unbounded run is one
    that diverged or never met the objective (never settled, say); with any, the statistic is
    :data:`PENALTY` plus their number, so that the search still sees which gains do better.
    """
    values = objective_values(table, study.objective)
    kept = ~np.isnan(values)  # not refused
    bounded = kept & np.isfinite(values)
    unbounded = int((kept & ~bounded).sum())
    # the peak of every run that stayed in the floats (one that never met the objective too)
    alive = kept & ~np.asarray(table['diverged'], dtype=bool)
    peaks = np.asarray(table[_peak_column(study)], dtype=float)[alive]
    peaks = peaks[np.isfinite(peaks)]
    peak = float(peaks.max()) if peaks.size else math.inf
    if not kept.any():
        return PENALTY, math.inf, 0
    if unbounded:
        return PENALTY + unbounded, peak, unbounded
    value = statistic(values, study.tune.statistic)
    return (value if math.isfinite(value) else PENALTY), peak, 0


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
    base_value, base_peak, base_unbounded = score(study, evaluate(study, executor))
    sampler = optuna.samplers.TPESampler(seed=spec.seed)
    search = optuna.create_study(direction='minimize', sampler=sampler)
    records: list[dict[str, Any]] = []

    def objective(trial: Any) -> float:
        gains = {p.name: _suggest(trial, p) for p in spec.parameters}
        try:
            tuned_scenario(study, gains)  # the gains (with the torque limit) check their fields
        except ValueError:
            value, peak, unbounded, refused = PENALTY, math.inf, 0, True
        else:  # the executor's own errors end the tuning (ExecutorError)
            table = evaluate(study, executor, fixed=gains)
            value, peak, unbounded = score(study, table)
            refused = bool(np.all([bool(r) for r in table['refused']]))
        # Feasible when <= 0: every run bounded and every peak within the limit. Graded, so that
        # the sampler learns from infeasible trials too; an unbounded run outweighs any peak.
        over = (min(peak, PEAK_CAP) if math.isfinite(peak) else PEAK_CAP) - spec.torque_limit
        excess = over + DIVERGED_EXCESS * unbounded if unbounded or refused else over
        if refused:
            excess = max(excess, DIVERGED_EXCESS)
        trial.set_constraint('torque_excess', excess)
        feasible = excess <= 0.0 and not refused and unbounded == 0
        records.append({'trial': trial.number, 'gains': gains, 'value': value,
                        'peak': peak if math.isfinite(peak) else None, 'unbounded': unbounded,
                        'feasible': feasible, 'refused': refused})
        if progress:
            state = (f'{unbounded} run(s) diverged or never met the objective' if unbounded else
                     f'{study.tune.statistic} {study.objective} = {value:.4g}')
            print(f'tune: trial {trial.number}: {state}, peak torque {peak:.4g} N m'
                  + ('' if excess <= 0.0 else ' (infeasible)'), flush=True)
        return value

    search.optimize(objective, n_trials=spec.trials if trials is None else trials)
    feasible = [r for r in records if r['feasible']]
    best = min(feasible, key=lambda r: r['value']) if feasible else None
    return TuneOutcome(
        gains=None if best is None else best['gains'],
        value=None if best is None else best['value'],
        peak=None if best is None else best['peak'],
        baseline={'value': base_value, 'peak': base_peak if math.isfinite(base_peak) else None,
                  'unbounded': base_unbounded},
        trials=records)


def baseline_better(outcome: TuneOutcome, torque_limit: float) -> bool:
    """Return True when the study's own gains are feasible and score below the best trial."""
    base = outcome.baseline
    return (outcome.value is not None and not base['unbounded'] and base['peak'] is not None
            and base['value'] is not None and base['peak'] <= torque_limit
            and base['value'] < outcome.value)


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
