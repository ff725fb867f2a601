"""
Acceptance bands of docs/theory.md section 5 as data, and their evaluation.

:data:`BANDS` holds the absolute checks, per scenario, as ``(metric, op, limits, source)``;
:data:`RELATIVE_BANDS` the ablation and baseline checks, as a ratio of one run's metric to
another's (or of two metrics of one run). ``metric`` is a key of theory 3.1 (or of
:data:`SUPPLEMENTARY_ARM_KEYS` / :data:`SUPPLEMENTARY_MRAC_KEYS`), optionally reduced:
``name[i]`` (element i of a list), ``max(name)`` or ``min(name)`` (of a list). ``op`` is one of
``<``, ``<=``, ``>``, ``>=`` (``limits`` a number) or ``in`` (``limits`` a closed interval
``(low, high)``). ``source`` says where the band comes from: ``theory 5`` (or another section) for
the theory's own numbers, ``ours`` where it says "bounded", "about" or "similar"
and we had to choose a number.

:func:`supplementary_metrics` computes the few quantities the bands need that theory 3.1 has no
key for (initial error, whole-run extremes of the estimates, the overall MRAC error peak and
its time, the reference-model amplitudes). :func:`evaluate_bands` turns a
``{scenario: {metric: value}}`` mapping into one :class:`BandResult` per band whose scenarios
are present.
"""

from __future__ import annotations

from collections.abc import Iterable
from collections.abc import Mapping
from collections.abc import Sequence
from dataclasses import dataclass
import math
import re
from typing import Any

import numpy as np
from robust_adaptive_control.analysis.failure_metrics import failure_metrics

Limits = float | tuple[float, float]

SUPPLEMENTARY_ARM_KEYS = ('initial_error', 'torque_peak_time', 'theta_hat_min',
                          'theta_hat_max', 'rho_speed_peak_lag')
"""Arm: e(0) (m, list of 2); time of the largest |tau_a| (s); min and max of every theta_hat_i
over the run (-); |t(max rho) - t(max ||q'||)| (s)."""

SUPPLEMENTARY_MRAC_KEYS = ('error_max_overall', 'error_peak_time', 'model_amplitude',
                           'model_rate_amplitude', 'gains_abs_max')
"""MRAC: max |e| over the whole run (rad) and its time (s); max |thm| (rad) and |thm'|
(rad/s); max |k_i| over the run (-)."""

FAILURE_KEYS = ('detection_delay', 'error_max_after_failure', 'recovery_time_1cm',
                'passive_torque_max', 'torque_peak_after_switch', 'theta_hat_jump')
"""Actuator-failure runs: the keys of :func:`.failure_metrics.failure_metrics` the bands
check (for a bag: its ``actuator_failure`` section, same keys)."""

_S5 = 'theory 5'
_ARM_ROBUST = [
    ('error_rms_after_2s', '<', 0.003, _S5),
    ('error_max_after_2s', '<', 0.01, 'ours (theory 5 "no divergence")'),
]
_ARM_PASSIVE_MISMATCH = [
    ('mismatch_max', '>', 1.0, _S5),
    ('max(torque_peak)', 'in', (15.0, 22.0), 'ours (theory 5 "about 18-20 N m")'),
]
_MRAC_ROBUST = [
    ('error_rms_after_20s', '<', 0.2, _S5),
    ('input_peak', '<', 2.0, _S5),
    ('gains_abs_max', '<', 10.0, 'ours (theory 5 "bounded")'),
]

_FO = 'failover.md'
_FAILURE_TRACKING = [
    ('error_max_after_failure', '<', 0.005, f'ours ({_FO}: the tip error stays bounded)'),
    ('recovery_time_1cm', '<=', 0.1, f'ours ({_FO}: back below the 1 cm band of theory 5)'),
    ('passive_torque_max', '<=', 0.0, f'{_FO} (the failed joint gets no torque at all)'),
    ('max(torque_peak_after_switch)', '<', 10.0, f'{_FO} (no spike beyond the 10 N m limits)'),
    ('theta_hat_jump', '<', 1e-3, f'ours ({_FO}: the estimates are kept across the switch)'),
]

BANDS: dict[str, list[tuple[str, str, Limits, str]]] = {
    'arm_default': [
        ('initial_error[0]', 'in', (0.0499, 0.0501), 'theory 1.6'),
        ('initial_error[1]', 'in', (-0.0501, -0.0499), 'theory 1.6'),
        ('settle_time_1cm', '<=', 0.6, _S5),
        ('error_rms_after_2s', '<', 0.002, _S5),
        ('error_max_after_2s', '<', 0.003, _S5),
        ('max(torque_peak)', '<', 10.0, _S5),
        ('torque_peak_time', '<', 0.05, 'ours (theory 5 "largest at t = 0")'),
        ('min(passive_angle_range)', '>=', 1.5, _S5),
        ('max(passive_angle_range)', '<=', 2.6, _S5),
        ('passive_rate_max', '<', 1.5, _S5),
        ('det_min', '>', 1.0, _S5),
        ('det_min', 'in', (3.9, 4.7), 'ours (theory 3.1 "about 4.3")'),
        ('det_min_nominal', 'in', (6.4, 7.8), 'ours (theory 3.1 "about 7.1")'),
        ('mismatch_max', 'in', (0.25, 0.35), 'ours (theory 5 "about 0.3")'),
        ('theta_hat_min', '>=', 0.0, _S5),
        ('theta_hat_max', '<', 10.0, 'ours (theory 5 "bounded")'),
        ('rho_speed_peak_lag', '<', 0.25,
         'ours (theory 5 "rho largest when the joints are fastest")'),
    ],
    'arm_robust_off': [('error_max_after_2s', '<', 0.01, 'ours (theory 5 "still bounded")')],
    'arm_disturbance': list(_ARM_ROBUST),
    'arm_mismatch_alt': list(_ARM_ROBUST),
    'arm_mismatch_alt_dist': list(_ARM_ROBUST),
    'arm_mismatch_reverse': _ARM_ROBUST + _ARM_PASSIVE_MISMATCH,
    'arm_mismatch_reverse_dist': _ARM_ROBUST + _ARM_PASSIVE_MISMATCH,
    'arm_mismatch_all_up': list(_ARM_ROBUST),
    'arm_mismatch_all_up_dist': list(_ARM_ROBUST),
    'arm_mismatch_all_down': list(_ARM_ROBUST),
    'arm_mismatch_all_down_dist': list(_ARM_ROBUST),
    'arm_mismatch_passive': _ARM_ROBUST + _ARM_PASSIVE_MISMATCH,
    'arm_mismatch_passive_dist': _ARM_ROBUST + _ARM_PASSIVE_MISMATCH,
    'arm_fully_actuated': [
        ('settle_time_1cm', '<=', 0.6, 'ours (the default-run bands)'),
        ('error_rms_after_2s', '<', 0.002, 'ours (the default-run bands)'),
        ('error_max_after_2s', '<', 0.003, 'ours (the default-run bands)'),
    ],
    'arm_failure_joint3': [
        ('detection_delay', '<=', 0.06, f'ours ({_FO}: from the effort, 50 ms measured while '
         'joint 3 carries 0.02 N m)'),
    ] + _FAILURE_TRACKING,
    'arm_failure_joint3_notified': [
        ('detection_delay', '<=', 0.005, f'ours ({_FO}: notified; 0 headless, a step or two '
         'over DDS)'),
    ] + _FAILURE_TRACKING,
    'arm_failure_joint2': [
        ('passive_torque_max', '<=', 0.0, f'{_FO} (the failed joint gets no torque at all)'),
        ('max(torque_peak_after_switch)', '<', 1.0, f"ours ({_FO}: braking, tau = -0.1 q')"),
    ],
    'mrac_default': [
        ('model_amplitude', 'in', (2.95, 3.03), _S5 + ' ("about 2.99 rad")'),
        ('model_rate_amplitude', 'in', (0.45, 0.49), _S5 + ' ("about 0.47 rad/s")'),
        ('input_peak', 'in', (1.0, 1.5), _S5),
        ('error_rms_after_20s', 'in', (0.05, 0.15), _S5),
        ('error_max_after_100s', '<', 0.15, _S5),
        ('error_max_overall', 'in', (0.25, 0.35), 'ours (theory 5 "about 0.3 rad")'),
        ('error_peak_time', 'in', (20.0, 28.0), 'ours (theory 5 "near t = 24 s")'),
        ('gains_final[2]', '>', 1.18, 'theory 2.3 (k2 past k2* + f_v)'),
        ('gains_abs_max', '<', 10.0, 'ours (theory 5 "bounded")'),
    ],
    'mrac_robust_off': [('input_peak', '>', 3.0, _S5)],
    'mrac_sgn': [('input_peak', '>', 3.0, 'ours (theory 5 "far above 1.5 N m")')],
    'mrac_slow_reference': [('input_peak', 'in', (0.7, 0.9), 'ours (theory 5 "near 0.8 N m")')],
    'mrac_mismatch_up': list(_MRAC_ROBUST),
    'mrac_mismatch_down': list(_MRAC_ROBUST),
    'mrac_disturbance': list(_MRAC_ROBUST),
    'mrac_mismatch_up_dist': list(_MRAC_ROBUST),
}
"""Absolute bands: scenario -> [(metric, op, limits, source)]."""

RELATIVE_BANDS: list[tuple[str, str, str, str, str, Limits, str]] = [
    ('arm_robust_off', 'error_rms_after_2s', 'arm_default', 'error_rms_after_2s', '>=', 3.0,
     'ours (theory 5 "several times larger")'),
    ('arm_pd', 'error_rms_after_2s', 'arm_default', 'error_rms_after_2s', '>=', 3.0,
     'ours (baseline: no feedforward, no bhat)'),
    ('mrac_default', 'error_max_after_100s', 'mrac_default', 'error_max_overall', '<', 0.75,
     'ours (theory 5 "envelope decreases after its largest peak")'),
    ('mrac_adaptation_off', 'error_rms_after_20s', 'mrac_default', 'error_rms_after_20s', 'in',
     (2.0, 3.0), _S5),
    ('mrac_robust_off', 'error_max_overall', 'mrac_default', 'error_max_overall', '>=', 3.0,
     _S5),
    ('mrac_sgn', 'error_rms_after_20s', 'mrac_default', 'error_rms_after_20s', 'in',
     (0.5, 1.5), 'ours (theory 5 "similar error")'),
    ('mrac_pd', 'error_rms_after_20s', 'mrac_default', 'error_rms_after_20s', '>=', 1.5,
     'ours (baseline: no feedforward, no adaptation)'),
]
"""Relative bands: (scenario, metric, reference scenario, reference metric, op, limits, source);
the checked value is metric / reference metric."""

OPS = ('<', '<=', '>', '>=', 'in')
_EXPR = re.compile(r'^(?:(?P<fn>max|min)\((?P<inner>\w+)\)|(?P<name>\w+)(?:\[(?P<i>\d+)\])?)$')


@dataclass(frozen=True)
class Band:
    """
    One acceptance check.

    :param scenario: the run whose metric is checked.
    :param metric: metric expression (see the module docstring).
    :param op: comparison, one of :data:`OPS`.
    :param limits: the bound (a number) or the closed interval ``(low, high)`` for ``in``.
    :param source: where the number comes from (``theory 5``, ``ours (...)``).
    :param reference: for a ratio, the run of the denominator; None for an absolute band.
    :param reference_metric: the metric expression of the denominator.
    """

    scenario: str
    metric: str
    op: str
    limits: Limits
    source: str
    reference: str | None = None
    reference_metric: str | None = None

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise ValueError(f'band op must be one of {OPS} (got {self.op!r})')
        if (self.op == 'in') != isinstance(self.limits, tuple):
            raise ValueError(f'band {self.metric!r}: "in" takes (low, high), the other ops a '
                             f'number (got {self.op!r} with {self.limits!r})')
        for expr in (self.metric, self.reference_metric):
            if expr is not None and not _EXPR.match(expr):
                raise ValueError(f'band metric {expr!r} is not name, name[i], max(name) or '
                                 'min(name)')

    @property
    def scenarios(self) -> tuple[str, ...]:
        """The runs the band needs."""
        return (self.scenario,) if self.reference is None else (self.scenario, self.reference)

    @property
    def quantity(self) -> str:
        """The checked quantity in words: ``metric`` or ``metric / reference.metric``."""
        if self.reference is None:
            return self.metric
        return f'{self.metric} / {self.reference}.{self.reference_metric}'

    @property
    def condition(self) -> str:
        """The condition as text, e.g. ``< 0.002`` or ``in [2, 3]``."""
        if self.op == 'in':
            low, high = self.limits
            return f'in [{low:g}, {high:g}]'
        return f'{self.op} {self.limits:g}'


@dataclass(frozen=True)
class BandResult:
    """
    Outcome of one band.

    :param band: the band.
    :param value: the checked value (a ratio for relative bands), None if not available.
    :param passed: whether the condition holds (False when the value is not available).
    """

    band: Band
    value: float | None
    passed: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON form: scenario, quantity, op, limits, value, passed, source."""
        band = self.band
        return {'scenario': band.scenario, 'quantity': band.quantity, 'metric': band.metric,
                'reference': band.reference, 'reference_metric': band.reference_metric,
                'op': band.op,
                'limits': list(band.limits) if isinstance(band.limits, tuple) else band.limits,
                'value': self.value, 'passed': self.passed, 'source': band.source}


def all_bands() -> list[Band]:
    """Every band of :data:`BANDS` and :data:`RELATIVE_BANDS` as :class:`Band` objects."""
    out = [Band(scenario, metric, op, limits, source)
           for scenario, rows in BANDS.items() for metric, op, limits, source in rows]
    out += [Band(scenario, metric, op, limits, source, reference, ref_metric)
            for scenario, metric, reference, ref_metric, op, limits, source in RELATIVE_BANDS]
    return out


def metric_value(metrics: Mapping[str, Any], expr: str) -> float | None:
    """
    Evaluate a metric expression on one run's metrics.

    :param metrics: ``{key: value}`` of one run (numbers, lists of numbers or None).
    :param expr: ``name``, ``name[i]``, ``max(name)`` or ``min(name)``.
    :return: the number, or None if the key is missing, None, not finite or too short.
    """
    match = _EXPR.match(expr)
    if match is None:
        raise ValueError(f'bad metric expression {expr!r}')
    key = match['inner'] or match['name']
    value = metrics.get(key)
    if value is None:
        return None
    if match['fn'] is not None:
        items = [v for v in _as_list(value) if v is not None]
        value = (max if match['fn'] == 'max' else min)(items) if items else None
    elif match['i'] is not None:
        items = _as_list(value)
        index = int(match['i'])
        value = items[index] if index < len(items) else None
    if value is None or isinstance(value, (list, tuple)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _as_list(value: Any) -> list[Any]:
    return list(value) if isinstance(value, (list, tuple)) else [value]


def check(value: float | None, op: str, limits: Limits) -> bool:
    """Whether ``value op limits`` holds; False for a missing value."""
    if value is None:
        return False
    if op == 'in':
        low, high = limits
        return low <= value <= high
    return {'<': value < limits, '<=': value <= limits, '>': value > limits,
            '>=': value >= limits}[op]


def _band_value(band: Band, metrics_by_scenario: Mapping[str, Mapping[str, Any]]
                ) -> float | None:
    value = metric_value(metrics_by_scenario[band.scenario], band.metric)
    if band.reference is None or value is None:
        return value
    denominator = metric_value(metrics_by_scenario[band.reference], band.reference_metric)
    if denominator is None or denominator == 0.0:
        return None
    return value / denominator


def evaluate_bands(metrics_by_scenario: Mapping[str, Mapping[str, Any]],
                   bands: Iterable[Band] | None = None) -> list[BandResult]:
    """
    Check the bands against measured metrics.

    :param metrics_by_scenario: ``{scenario: {metric: value}}`` (theory 3.1 keys plus the
        supplementary ones).
    :param bands: the bands to check; :func:`all_bands` if None.
    :return: one result per band whose scenarios are all present, in band order. A band whose
        value is not available (missing key, None) fails.
    """
    out = []
    for band in all_bands() if bands is None else bands:
        if all(name in metrics_by_scenario for name in band.scenarios):
            value = _band_value(band, metrics_by_scenario)
            out.append(BandResult(band, value, check(value, band.op, band.limits)))
    return out


def failures(results: Iterable[BandResult]) -> list[BandResult]:
    """Return the results that did not pass."""
    return [r for r in results if not r.passed]


def format_value(value: float | None) -> str:
    """Four significant digits, or ``n/a``."""
    return 'n/a' if value is None else f'{value:.4g}'


def markdown_table(results: Sequence[BandResult]) -> str:
    """
    Format the band table as GitHub markdown.

    Columns: scenario, quantity, band, value, PASS/FAIL, source.

    :return: the table text, ending with a newline.
    """
    lines = ['| scenario | quantity | band | value | result | source |',
             '| --- | --- | --- | --- | --- | --- |']
    for r in results:
        band = r.band
        lines.append(f'| {band.scenario} | `{band.quantity}` | {band.condition} | '
                     f'{format_value(r.value)} | {"PASS" if r.passed else "**FAIL**"} | '
                     f'{band.source.replace("|", "&#124;")} |')
    return '\n'.join(lines) + '\n'


def text_table(results: Sequence[BandResult]) -> str:
    """Format the band table as aligned plain text (for a terminal), ending with a newline."""
    rows = [('scenario', 'quantity', 'band', 'value', 'result')]
    rows += [(r.band.scenario, r.band.quantity, r.band.condition, format_value(r.value),
              'PASS' if r.passed else 'FAIL') for r in results]
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    return ''.join('  '.join(cell.ljust(w) for cell, w in zip(row, widths, strict=True))
                   .rstrip() + '\n' for row in rows)


# ---------------------------------------------------------------- supplementary metrics


def _stack(signals: Mapping[str, np.ndarray], names: Sequence[str]) -> np.ndarray | None:
    if not names or not all(name in signals for name in names):
        return None
    return np.column_stack([np.asarray(signals[name], dtype=float) for name in names])


def _peak_time(t: np.ndarray, values: np.ndarray) -> float:
    return float(t[int(np.nanargmax(values))])


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def arm_supplementary(log: Any) -> dict[str, Any]:
    """
    Supplementary arm metrics (:data:`SUPPLEMENTARY_ARM_KEYS`) of a run log.

    :param log: a :class:`~robust_adaptive_control.scenarios.RunLog`-like object (``t``,
        ``qd``, ``command``, ``signals`` with ``e_x``, ``e_y`` and, for the adaptive law,
        ``rho`` and ``theta_hat_0..4``).
    :return: ``{key: value}``; None where the law has no such signal.
    """
    t, sig = np.asarray(log.t, dtype=float), log.signals
    theta = _stack(sig, tuple(f'theta_hat_{i}' for i in range(5)))
    torque = np.max(np.abs(np.asarray(log.command, dtype=float)).reshape(t.size, -1), axis=1)
    lag = None
    if 'rho' in sig and np.nanmax(sig['rho']) > 0.0:
        speed = np.linalg.norm(np.asarray(log.qd, dtype=float), axis=1)
        lag = abs(_peak_time(t, np.asarray(sig['rho'], dtype=float)) - _peak_time(t, speed))
    return {
        'initial_error': [float(sig['e_x'][0]), float(sig['e_y'][0])],
        'torque_peak_time': _peak_time(t, torque),
        'theta_hat_min': None if theta is None else _finite_or_none(np.nanmin(theta)),
        'theta_hat_max': None if theta is None else _finite_or_none(np.nanmax(theta)),
        'rho_speed_peak_lag': lag,
    }


def mrac_supplementary(log: Any) -> dict[str, Any]:
    """
    Supplementary single-joint metrics (:data:`SUPPLEMENTARY_MRAC_KEYS`) of a run log.

    :param log: a run log with ``t`` and ``signals`` ``e``, ``thm``, ``thm_d`` and, for the
        adaptive law, ``k0..k2``.
    :return: ``{key: value}``; ``gains_abs_max`` is None for a law without gains.
    """
    t, sig = np.asarray(log.t, dtype=float), log.signals
    err = np.abs(np.asarray(sig['e'], dtype=float))
    gains = _stack(sig, ('k0', 'k1', 'k2'))
    return {
        'error_max_overall': _finite_or_none(np.nanmax(err)),
        'error_peak_time': _peak_time(t, err),
        'model_amplitude': _finite_or_none(np.nanmax(np.abs(sig['thm']))),
        'model_rate_amplitude': _finite_or_none(np.nanmax(np.abs(sig['thm_d']))),
        'gains_abs_max': None if gains is None else _finite_or_none(np.nanmax(np.abs(gains))),
    }


def failure_supplementary(log: Any) -> dict[str, Any]:
    """
    Compute the :data:`FAILURE_KEYS` of a headless run with an actuator failure.

    :param log: a :class:`~robust_adaptive_control.scenarios.RunLog` whose ``events`` name the
        failure (``failure_time``, ``failed_joint``); a bag's log carries them in its metrics'
        ``actuator_failure`` section instead.
    :return: ``{key: value}``, empty without a failure or for a bag's log.
    """
    events = getattr(log, 'events', None) or {}
    applied = getattr(log, 'applied', None)
    if events.get('failure_time') is None or not isinstance(applied, np.ndarray):
        return {}
    values = failure_metrics(log, events['failure_time'], events['failed_joint'])
    return {key: values[key] for key in FAILURE_KEYS}


def supplementary_metrics(log: Any) -> dict[str, Any]:
    """Return :func:`arm_supplementary` and :func:`failure_supplementary`, or the MRAC's."""
    if log.model == 'arm':
        return {**arm_supplementary(log), **failure_supplementary(log)}
    return mrac_supplementary(log)
