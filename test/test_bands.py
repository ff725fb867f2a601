"""Tests of the acceptance bands (theory 5) on synthetic metrics, and of their table."""

import copy
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from robust_adaptive_control.analysis import bands
from robust_adaptive_control.analysis.bands import Band
from robust_adaptive_control.analysis.bands import check
from robust_adaptive_control.analysis.bands import evaluate_bands
from robust_adaptive_control.analysis.bands import failures
from robust_adaptive_control.analysis.bands import metric_value
from robust_adaptive_control.analysis.metrics import ARM_KEYS
from robust_adaptive_control.analysis.metrics import MRAC_KEYS
from robust_adaptive_control.scenarios import scenario_names

# Synthetic metrics close to a good run (numbers of the spec, not of a simulation); the two RMS
# values that relative bands divide by are powers of two, so the ratios are exact.
ARM_GOOD = {
    'error_rms_after_2s': 2.0 ** -11, 'error_max_after_2s': 0.001, 'settle_time_1cm': 0.35,
    'torque_peak': [6.3, 4.5], 'passive_angle_range': [1.571, 2.53], 'passive_rate_max': 1.2,
    'det_min': 4.3, 'det_min_nominal': 7.1, 'mismatch_max': 0.3,
    'theta_hat_final': [0.13, 0.21, 0.02, 0.016, 0.005],
    'initial_error': [0.05, -0.05], 'torque_peak_time': 0.0, 'theta_hat_min': 0.0,
    'theta_hat_max': 0.24, 'rho_speed_peak_lag': 0.02,
}
MRAC_GOOD = {
    'error_rms_after_20s': 0.0625, 'error_max_after_100s': 0.11, 'input_peak': 1.23,
    'gains_final': [0.69, -0.08, 2.2], 'error_max_overall': 0.29, 'error_peak_time': 24.1,
    'model_amplitude': 2.99, 'model_rate_amplitude': 0.47, 'gains_abs_max': 2.2,
}


def good_metrics() -> dict:
    """Four runs whose synthetic metrics satisfy every band that concerns them."""
    robust_off = dict(ARM_GOOD, error_rms_after_2s=0.0027, error_max_after_2s=0.0045)
    adaptation_off = dict(MRAC_GOOD, error_rms_after_20s=0.16)
    return {'arm_default': dict(ARM_GOOD), 'arm_robust_off': robust_off,
            'mrac_default': dict(MRAC_GOOD), 'mrac_adaptation_off': adaptation_off}


def by_quantity(results: list, scenario: str, quantity: str) -> list:
    return [r for r in results if r.band.scenario == scenario and r.band.quantity == quantity]


# ---------------------------------------------------------------- metric expressions


def test_metric_value_reads_plain_indexed_and_reduced_entries():
    m = {'a': 2.5, 'v': [1.0, -3.0, 2.0], 'i': 4}
    assert metric_value(m, 'a') == 2.5
    assert metric_value(m, 'i') == 4.0
    assert metric_value(m, 'v[1]') == -3.0
    assert metric_value(m, 'max(v)') == 2.0
    assert metric_value(m, 'min(v)') == -3.0
    assert metric_value(m, 'max(a)') == 2.5  # a scalar reduces to itself


@pytest.mark.parametrize('metrics, expr', [
    ({}, 'a'), ({'a': None}, 'a'), ({'a': math.nan}, 'a'), ({'a': math.inf}, 'a'),
    ({'v': [1.0]}, 'v[3]'), ({'v': [1.0, 2.0]}, 'v'), ({'v': []}, 'max(v)'),
    ({'v': [None, None]}, 'min(v)'),
])
def test_metric_value_is_none_when_not_available(metrics, expr):
    assert metric_value(metrics, expr) is None


@pytest.mark.parametrize('expr', ['a b', 'mean(v)', 'v[-1]', 'max(v[0])', ''])
def test_metric_value_rejects_bad_expressions(expr):
    with pytest.raises(ValueError, match='bad metric expression'):
        metric_value({'v': [1.0]}, expr)


# ---------------------------------------------------------------- comparisons


@pytest.mark.parametrize('value, op, limits, expected', [
    (1.0, '<', 2.0, True), (2.0, '<', 2.0, False), (2.0, '<=', 2.0, True),
    (2.1, '<=', 2.0, False), (3.0, '>', 2.0, True), (2.0, '>', 2.0, False),
    (2.0, '>=', 2.0, True), (1.9, '>=', 2.0, False), (2.0, 'in', (2.0, 3.0), True),
    (3.0, 'in', (2.0, 3.0), True), (3.01, 'in', (2.0, 3.0), False),
    (1.99, 'in', (2.0, 3.0), False), (None, '<', 2.0, False), (None, 'in', (0.0, 1.0), False),
])
def test_check_is_strict_or_closed_as_written(value, op, limits, expected):
    assert check(value, op, limits) is expected


@pytest.mark.parametrize('op, limits, match', [
    ('==', 1.0, 'op must be one of'), ('in', 1.0, 'takes'), ('<', (0.0, 1.0), 'takes'),
])
def test_band_rejects_bad_op_or_limits(op, limits, match):
    with pytest.raises(ValueError, match=match):
        Band('arm_default', 'det_min', op, limits, 'test')


def test_band_rejects_a_bad_metric_expression():
    with pytest.raises(ValueError, match='is not name'):
        Band('arm_default', 'det_min + 1', '<', 1.0, 'test')


def test_band_text_forms():
    absolute = Band('arm_default', 'max(torque_peak)', '<', 10.0, 'theory 5')
    ratio = Band('mrac_sgn', 'error_rms_after_20s', 'in', (0.5, 1.5), 'ours', 'mrac_default',
                 'error_rms_after_20s')
    assert absolute.condition == '< 10'
    assert absolute.quantity == 'max(torque_peak)'
    assert absolute.scenarios == ('arm_default',)
    assert ratio.condition == 'in [0.5, 1.5]'
    assert ratio.quantity == 'error_rms_after_20s / mrac_default.error_rms_after_20s'
    assert ratio.scenarios == ('mrac_sgn', 'mrac_default')


# ---------------------------------------------------------------- the band tables


def test_every_band_names_a_known_scenario_and_metric():
    known_scenarios = set(scenario_names())
    arm_keys = set(ARM_KEYS) | set(bands.SUPPLEMENTARY_ARM_KEYS) | set(bands.FAILURE_KEYS)
    mrac_keys = set(MRAC_KEYS) | set(bands.SUPPLEMENTARY_MRAC_KEYS)
    for band in bands.all_bands():
        for scenario, expr in ((band.scenario, band.metric),
                               (band.reference, band.reference_metric)):
            if scenario is None:
                continue
            assert scenario in known_scenarios, scenario
            key = bands._EXPR.match(expr)
            name = key['inner'] or key['name']
            assert name in (arm_keys if scenario.startswith('arm_') else mrac_keys), expr


def test_spec_5_numbers_are_in_the_tables():
    table = {(b.scenario, b.quantity): (b.op, b.limits) for b in bands.all_bands()}
    assert table[('arm_default', 'error_rms_after_2s')] == ('<', 0.002)
    assert table[('arm_default', 'error_max_after_2s')] == ('<', 0.003)
    assert table[('arm_default', 'settle_time_1cm')] == ('<=', 0.6)
    assert table[('arm_default', 'max(torque_peak)')] == ('<', 10.0)
    assert table[('mrac_default', 'error_rms_after_20s')] == ('in', (0.05, 0.15))
    assert table[('mrac_default', 'error_max_after_100s')] == ('<', 0.15)
    assert table[('mrac_default', 'input_peak')] == ('in', (1.0, 1.5))
    assert table[('mrac_robust_off', 'input_peak')] == ('>', 3.0)
    assert table[('mrac_adaptation_off',
                  'error_rms_after_20s / mrac_default.error_rms_after_20s')] == ('in', (2.0, 3.0))
    assert table[('mrac_robust_off',
                  'error_max_overall / mrac_default.error_max_overall')] == ('>=', 3.0)
    assert table[('arm_robust_off',
                  'error_rms_after_2s / arm_default.error_rms_after_2s')] == ('>=', 3.0)
    for pattern in ('alt', 'reverse', 'all_up', 'all_down', 'passive'):
        for suffix in ('', '_dist'):
            name = f'arm_mismatch_{pattern}{suffix}'
            assert table[(name, 'error_rms_after_2s')] == ('<', 0.003)
    for name in ('mrac_mismatch_up', 'mrac_mismatch_down', 'mrac_disturbance',
                 'mrac_mismatch_up_dist'):
        assert table[(name, 'error_rms_after_20s')] == ('<', 0.2)
        assert table[(name, 'input_peak')] == ('<', 2.0)


# ---------------------------------------------------------------- evaluation


def test_good_synthetic_metrics_pass_every_band_that_applies():
    metrics = good_metrics()
    results = evaluate_bands(metrics)
    expected = [b for b in bands.all_bands() if set(b.scenarios) <= set(metrics)]
    assert [r.band for r in results] == expected
    assert len(results) == (len(bands.BANDS['arm_default']) + len(bands.BANDS['arm_robust_off'])
                            + len(bands.BANDS['mrac_default']) + 3)  # 3 relative bands
    assert failures(results) == []


def test_bands_of_absent_scenarios_are_not_evaluated():
    results = evaluate_bands({'arm_robust_off': good_metrics()['arm_robust_off']})
    assert {r.band.scenario for r in results} == {'arm_robust_off'}
    assert all(r.band.reference is None for r in results)


@pytest.mark.parametrize('scenario, key, value, quantity', [
    ('arm_default', 'error_rms_after_2s', 0.0021, 'error_rms_after_2s'),
    ('arm_default', 'settle_time_1cm', 0.61, 'settle_time_1cm'),
    ('arm_default', 'settle_time_1cm', None, 'settle_time_1cm'),
    ('arm_default', 'torque_peak', [10.5, 4.0], 'max(torque_peak)'),
    ('arm_default', 'passive_angle_range', [1.4, 2.5], 'min(passive_angle_range)'),
    ('arm_default', 'initial_error', [0.05, 0.05], 'initial_error[1]'),
    ('mrac_default', 'error_rms_after_20s', 0.16, 'error_rms_after_20s'),
    ('mrac_default', 'gains_final', [0.7, -0.1, 1.0], 'gains_final[2]'),
    ('mrac_default', 'input_peak', 1.6, 'input_peak'),
])
def test_one_bad_metric_fails_exactly_its_band(scenario, key, value, quantity):
    metrics = {scenario: good_metrics()[scenario]}  # no second run: no ratio bands
    metrics[scenario][key] = value
    failed = failures(evaluate_bands(metrics))
    assert [(r.band.scenario, r.band.quantity) for r in failed] == [(scenario, quantity)]


def test_relative_band_at_and_below_its_limit():
    metrics = good_metrics()
    default_rms = metrics['arm_default']['error_rms_after_2s']
    quantity = 'error_rms_after_2s / arm_default.error_rms_after_2s'
    metrics['arm_robust_off']['error_rms_after_2s'] = 3.0 * default_rms
    (at_limit,) = by_quantity(evaluate_bands(metrics), 'arm_robust_off', quantity)
    assert at_limit.passed
    assert at_limit.value == pytest.approx(3.0)
    metrics['arm_robust_off']['error_rms_after_2s'] = 2.9 * default_rms
    (below,) = by_quantity(evaluate_bands(metrics), 'arm_robust_off', quantity)
    assert not below.passed
    assert below.value == pytest.approx(2.9)


def test_adaptation_off_ratio_must_lie_between_2_and_3():
    quantity = 'error_rms_after_20s / mrac_default.error_rms_after_20s'
    for ratio, expected in ((1.9, False), (2.0, True), (2.6, True), (3.0, True), (3.1, False)):
        metrics = good_metrics()
        metrics['mrac_adaptation_off']['error_rms_after_20s'] = ratio * 0.0625  # exact
        (result,) = by_quantity(evaluate_bands(metrics), 'mrac_adaptation_off', quantity)
        assert result.passed is expected, ratio


def test_relative_band_with_a_zero_or_missing_denominator_fails():
    quantity = 'error_rms_after_2s / arm_default.error_rms_after_2s'
    for denominator in (0.0, None):
        metrics = good_metrics()
        metrics['arm_default']['error_rms_after_2s'] = denominator
        (result,) = by_quantity(evaluate_bands(metrics), 'arm_robust_off', quantity)
        assert result.value is None
        assert not result.passed


def test_results_serialise_to_json_and_tables():
    metrics = good_metrics()
    metrics['arm_default']['det_min'] = 0.5
    results = evaluate_bands(metrics)
    data = json.loads(json.dumps([r.to_dict() for r in results]))
    failed = [d for d in data if not d['passed']]
    assert {(d['quantity'], tuple(d['limits']) if isinstance(d['limits'], list) else d['limits'])
            for d in failed} == {('det_min', 1.0), ('det_min', (3.9, 4.7))}
    markdown = bands.markdown_table(results)
    assert markdown.startswith('| scenario | quantity | band | value | result | source |')
    assert markdown.count('**FAIL**') == 2
    assert markdown.count('PASS') == len(results) - 2
    text = bands.text_table(results)
    assert len(text.splitlines()) == len(results) + 1
    assert text.count('FAIL') == 2


def test_evaluate_bands_does_not_modify_its_input():
    metrics = good_metrics()
    before = copy.deepcopy(metrics)
    evaluate_bands(metrics)
    assert metrics == before


# ---------------------------------------------------------------- supplementary metrics


def arm_log() -> SimpleNamespace:
    """Synthetic arm log: e = (0.05, -0.05) cos(pi t); rho and ||q'|| peak at t = 0.3 and 0.4 s."""
    t = np.arange(0.0, 1.0, 0.001)
    bump = np.exp(-((t - 0.4) / 0.1) ** 2)
    signals = {'e_x': 0.05 * np.cos(np.pi * t), 'e_y': -0.05 * np.cos(np.pi * t),
               'rho': np.exp(-((t - 0.3) / 0.1) ** 2)}
    for i in range(5):
        signals[f'theta_hat_{i}'] = (i + 1) * t
    qd = np.column_stack([bump, 2.0 * bump, np.zeros_like(t)])
    command = np.column_stack([np.sin(2 * np.pi * t), 0.5 * np.ones_like(t)])
    return SimpleNamespace(model='arm', t=t, qd=qd, command=command, signals=signals)


def test_arm_supplementary_metrics_of_a_synthetic_log():
    out = bands.supplementary_metrics(arm_log())
    assert set(out) == set(bands.SUPPLEMENTARY_ARM_KEYS)
    assert out['initial_error'] == [0.05, -0.05]
    assert out['torque_peak_time'] == pytest.approx(0.25)  # sin(2 pi t) = 1 at t = 0.25 s
    assert out['theta_hat_min'] == 0.0
    assert out['theta_hat_max'] == pytest.approx(5 * 0.999)
    assert out['rho_speed_peak_lag'] == pytest.approx(0.1)


def test_arm_supplementary_metrics_without_adaptive_signals():
    log = arm_log()
    log.signals = {'e_x': log.signals['e_x'], 'e_y': log.signals['e_y']}
    out = bands.arm_supplementary(log)
    assert out['theta_hat_min'] is None
    assert out['theta_hat_max'] is None
    assert out['rho_speed_peak_lag'] is None


def test_mrac_supplementary_metrics_of_a_synthetic_log():
    t = np.arange(0.0, 40.0, 0.001)
    omega = 0.05 * np.pi
    signals = {'e': 0.3 * np.sin(omega * t) * np.exp(-t / 40.0), 'thm': 3.0 * np.sin(omega * t),
               'thm_d': 3.0 * omega * np.cos(omega * t), 'k0': 0.1 * t, 'k1': -0.2 * t,
               'k2': 0.05 * t}
    out = bands.supplementary_metrics(SimpleNamespace(model='joint', t=t, signals=signals))
    assert set(out) == set(bands.SUPPLEMENTARY_MRAC_KEYS)
    # |e| peaks where tan(omega t) = 40 omega (derivative of sin(omega t) exp(-t/40) is zero).
    peak = math.atan(40.0 * omega) / omega
    assert out['error_peak_time'] == pytest.approx(peak, abs=1e-3)
    assert out['error_max_overall'] == pytest.approx(
        0.3 * math.sin(omega * peak) * math.exp(-peak / 40.0), rel=1e-6)
    assert out['model_amplitude'] == pytest.approx(3.0, rel=1e-6)
    assert out['model_rate_amplitude'] == pytest.approx(3.0 * omega)
    assert out['gains_abs_max'] == pytest.approx(0.2 * 39.999)


def test_mrac_supplementary_without_gains_reports_none():
    t = np.linspace(0.0, 1.0, 11)
    signals = {'e': t, 'thm': t, 'thm_d': t}
    out = bands.mrac_supplementary(SimpleNamespace(model='joint', t=t, signals=signals))
    assert out['gains_abs_max'] is None
    assert out['error_peak_time'] == 1.0


def test_failure_keys_come_from_the_failure_runs_only():
    from robust_adaptive_control.scenarios import run_scenario

    log = run_scenario('arm_failure_joint3_notified', duration=3.0)
    values = bands.supplementary_metrics(log)
    assert set(bands.FAILURE_KEYS) <= set(values)
    assert values['detection_delay'] == 0.0 and values['passive_torque_max'] == 0.0
    healthy = bands.supplementary_metrics(run_scenario('arm_default', duration=0.5))
    assert not set(bands.FAILURE_KEYS) & set(healthy)
    results = bands.evaluate_bands({'arm_failure_joint3_notified': values})
    assert {r.band.quantity for r in results} >= {'detection_delay', 'passive_torque_max'}
    assert bands.failures(results) == []
