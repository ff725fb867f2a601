"""Headless scenarios: data, log layout and every acceptance band of docs/theory.md section 5."""

from dataclasses import replace
from functools import cache
from functools import lru_cache
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.analysis.metrics import metrics
from robust_adaptive_control.dynamics import planar_arm as pa
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams
from robust_adaptive_control.scenarios import build_law
from robust_adaptive_control.scenarios import build_reference
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.scenarios import scenario_names

PATTERNS = ('alt', 'reverse', 'all_up', 'all_down', 'passive')
SPEC_NAMES = (['arm_default', 'arm_robust_off', 'arm_disturbance', 'arm_pd']
              + [f'arm_mismatch_{p}' for p in PATTERNS]
              + [f'arm_mismatch_{p}_dist' for p in PATTERNS]
              + ['mrac_default', 'mrac_adaptation_off', 'mrac_robust_off', 'mrac_sgn',
                 'mrac_slow_reference', 'mrac_mismatch_up', 'mrac_mismatch_down',
                 'mrac_disturbance', 'mrac_mismatch_up_dist', 'mrac_pd'])
ARM_ROBUSTNESS = (['arm_disturbance'] + [f'arm_mismatch_{p}' for p in PATTERNS]
                  + [f'arm_mismatch_{p}_dist' for p in PATTERNS])
MRAC_ROBUSTNESS = ('mrac_mismatch_up', 'mrac_mismatch_down', 'mrac_disturbance',
                   'mrac_mismatch_up_dist')


def error_norm(log):
    """Return ||e(t)|| (arm, m) or |e(t)| (joint, rad)."""
    if log.model == 'arm':
        return np.hypot(log.signals['e_x'], log.signals['e_y'])
    return np.abs(log.signals['e'])


@cache
def summary(name):
    """Run a scenario once per test session; keep its metrics and overall error peak."""
    log = run_scenario(name)
    out = metrics(log)
    err = error_norm(log)
    out['error_peak'] = float(err.max())
    out['bounded'] = bool(np.all(np.isfinite(log.q)) and np.all(np.isfinite(log.command)))
    return out


@lru_cache(maxsize=2)
def full_log(name):
    """Run a scenario and keep the whole log (only a few are needed at once)."""
    return run_scenario(name)


def test_every_spec_scenario_exists():
    names = scenario_names()
    assert set(SPEC_NAMES) <= set(names)
    assert 'arm_fully_actuated' in names
    assert len(set(names)) == len(names)


def test_scenario_data():
    assert get_scenario('arm_mismatch_reverse').nominal == pa.nominal_arm('reverse')
    assert get_scenario('arm_default').nominal == pa.nominal_arm('default')
    assert get_scenario('arm_mismatch_passive_dist').d_max == 0.1
    assert get_scenario('arm_robust_off').gains.robust is False
    assert get_scenario('arm_pd').law == 'pd'
    assert get_scenario('arm_fully_actuated').real.r == 3
    assert get_scenario('mrac_mismatch_up').real == SpaceJointParams().scaled(1.3, 0.7)
    assert get_scenario('mrac_mismatch_down').real == SpaceJointParams().scaled(0.7, 1.3)
    assert get_scenario('mrac_disturbance').d_max == 0.2
    assert get_scenario('mrac_sgn').gains.phi == 0.0
    assert get_scenario('mrac_slow_reference').reference.omega == 0.05
    assert get_scenario('mrac_default').reference.omega == pytest.approx(0.05 * math.pi)
    assert get_scenario('mrac_default').duration == 150.0
    assert get_scenario('arm_default').duration == 5.0
    with pytest.raises(ValueError, match="unknown scenario 'arm_nope'"):
        get_scenario('arm_nope')
    with pytest.raises(ValueError, match='duration must be positive'):
        run_scenario('arm_default', duration=0.0)


def test_arm_log_layout_and_initial_state():
    log = run_scenario('arm_default', duration=0.05)
    assert log.t.shape == (50,) and log.q.shape == (50, 3) and log.command.shape == (50, 2)
    assert_allclose(np.diff(log.t), 1e-3)
    assert_allclose(log.q[0], (-2.58014, 2.10548, 1.57080), atol=1e-5)
    assert_allclose(log.qd[0], 0.0)
    assert_allclose([log.signals['e_x'][0], log.signals['e_y'][0]], (0.05, -0.05), atol=1e-12)
    assert_allclose(log.p - log.p_d, np.column_stack([log.signals['e_x'], log.signals['e_y']]),
                    atol=1e-12)
    assert_allclose(log.applied[:, :2], log.command)
    assert np.all(log.applied[:, 2] == 0.0)
    assert log.active == (0, 1) and log.passive == (2,)
    assert log.estimates.theta_hat[0] > 0.0


def test_joint_log_layout():
    log = run_scenario('mrac_default', duration=0.1)
    assert log.t.shape == (100,) and log.q.shape == (100, 1) and log.command.shape == (100, 1)
    assert log.p is None and log.passive == ()
    assert_allclose(log.q[0], 0.0)


@pytest.mark.parametrize('name', ['arm_disturbance', 'mrac_mismatch_up_dist'])
def test_logged_state_and_command_are_the_ones_used(name):
    # Replaying the logged states through a fresh law gives the logged commands exactly: the
    # row k holds the state sampled at t_k and the command computed from it (theory 3).
    log = run_scenario(name, duration=0.3)
    scenario = get_scenario(name)
    law, ref = build_law(scenario), build_reference(scenario)
    for k in range(log.t.size):
        res = law.step(log.t[k], tuple(log.q[k]), tuple(log.qd[k]), ref)
        assert res.command == tuple(log.command[k])
        assert res.values == tuple(log.signals[n][k] for n in law.signal_names)


def test_arm_default_acceptance_bands():
    log = full_log('arm_default')
    m = summary('arm_default')
    err = error_norm(log)
    assert np.all(err[log.t >= 0.6] < 0.01)
    assert m['error_rms_after_2s'] < 2e-3 and m['error_max_after_2s'] < 3e-3
    tau = np.abs(log.command).max(axis=1)
    assert max(m['torque_peak']) < 10.0
    assert np.argmax(tau) == 0  # largest at t = 0, from the initial error
    hump = log.t[1000 + np.argmax(tau[1000:])]
    assert 1.5 < hump < 3.5  # second hump near mid-circle, where the joints are fastest
    low, high = m['passive_angle_range']
    assert 1.5 <= low and high <= 2.6
    assert m['passive_rate_max'] < 1.5
    assert m['det_min'] > 1.0 and m['det_min'] == pytest.approx(4.3, abs=0.1)
    assert m['det_min_nominal'] == pytest.approx(7.1, abs=0.1)
    assert 0.25 < m['mismatch_max'] < 0.35
    theta = np.column_stack([log.signals[f'theta_hat_{i}'] for i in range(5)])
    assert np.all(theta >= 0.0) and theta.max() < 1.0
    speed = np.sum(log.qd ** 2, axis=1)
    assert abs(log.t[np.argmax(log.signals['rho'])] - log.t[np.argmax(speed)]) < 0.2


def test_arm_robust_term_helps():
    on, off = summary('arm_default'), summary('arm_robust_off')
    assert off['bounded'] and off['error_max_after_2s'] < 0.01
    assert off['error_rms_after_2s'] > 3.0 * on['error_rms_after_2s']
    assert off['theta_hat_final'] == [0.0] * 5


@pytest.mark.parametrize('name', ARM_ROBUSTNESS)
def test_arm_robustness_bands(name):
    m = summary(name)
    assert m['bounded'] and m['error_max_after_2s'] < 0.01
    assert m['error_rms_after_2s'] < 3e-3
    assert m['det_min'] > 1.0


@pytest.mark.parametrize('pattern', PATTERNS)
def test_arm_mismatch_reported(pattern):
    # Nominal m3 down and I3 up (reverse, passive) break Assumption 1: mismatch above 1 and
    # initial torque spikes of about 18-20 N m; tracking still works (bands above).
    m = summary(f'arm_mismatch_{pattern}')
    if pattern in ('reverse', 'passive'):
        assert 1.0 < m['mismatch_max'] < 1.6
        assert 15.0 < max(m['torque_peak']) < 25.0
    else:
        assert m['mismatch_max'] < 1.0


def test_arm_pd_baseline_is_bounded_but_worse():
    pd, cart = summary('arm_pd'), summary('arm_default')
    assert pd['bounded'] and pd['error_peak'] < 0.2
    assert pd['error_rms_after_2s'] > 10.0 * cart['error_rms_after_2s']
    assert pd['theta_hat_final'] is None


def test_arm_fully_actuated_redundant_law():
    m = summary('arm_fully_actuated')
    assert m['error_rms_after_2s'] < 2e-3 and m['error_max_after_2s'] < 3e-3
    assert m['passive_angle_range'] is None and len(m['torque_peak']) == 3
    assert max(m['torque_peak']) < 10.0 and m['det_min'] > 1.0


@pytest.mark.slow
def test_mrac_default_acceptance_bands():
    log = full_log('mrac_default')
    m = summary('mrac_default')
    t, sig = log.t, log.signals
    late = t >= 40.0
    assert np.abs(sig['thm'][late]).max() == pytest.approx(2.99, abs=0.02)
    assert np.abs(sig['thm_d'][late]).max() == pytest.approx(0.47, abs=0.01)
    crossings = t[late][np.nonzero(np.diff(np.sign(sig['thm'][late])))[0]]
    assert_allclose(np.diff(crossings), 20.0, atol=0.01)  # period 40 s
    assert np.abs(log.q[:, 0] - sig['thm']).max() < 0.1 * np.abs(sig['thm']).max()
    assert 1.0 <= m['input_peak'] <= 1.5
    assert 0.05 <= m['error_rms_after_20s'] <= 0.15
    assert m['error_max_after_100s'] < 0.15
    err = np.abs(sig['e'])
    assert 20.0 < t[np.argmax(err)] < 30.0 and m['error_peak'] == pytest.approx(0.29, abs=0.03)
    windows = [err[(t >= 20.0 * k) & (t < 20.0 * (k + 1))].max() for k in range(1, 8)]
    assert np.all(np.diff(windows) < 0.0)  # the envelope decreases after the largest peak
    gains = np.column_stack([sig['k0'], sig['k1'], sig['k2']])
    assert np.abs(gains).max() < 5.0
    assert sig['k2'][-1] > sig['k2'][75000] > sig['k2'][20000]  # k2 drifts upward


@pytest.mark.slow
def test_mrac_ablations():
    base = summary('mrac_default')
    off = summary('mrac_adaptation_off')
    assert off['gains_final'] == [0.0, 0.0, 0.0]
    assert 2.0 <= off['error_rms_after_20s'] / base['error_rms_after_20s'] <= 3.0
    robust_off = summary('mrac_robust_off')
    assert robust_off['error_peak'] >= 3.0 * base['error_peak']
    assert robust_off['input_peak'] > 3.0
    sgn = summary('mrac_sgn')
    assert 0.7 < sgn['error_rms_after_20s'] / base['error_rms_after_20s'] < 1.5
    assert sgn['input_peak'] > 3.0
    slow = summary('mrac_slow_reference')
    assert slow['input_peak'] == pytest.approx(0.8, abs=0.05)


@pytest.mark.slow
def test_mrac_sgn_input_chatters():
    log = full_log('mrac_sgn')
    u = log.command[:, 0]
    jumps = np.abs(np.diff(u)) > 1.0
    assert np.count_nonzero(jumps) > 10000


@pytest.mark.slow
@pytest.mark.parametrize('name', MRAC_ROBUSTNESS)
def test_mrac_robustness_bands(name):
    m = summary(name)
    assert m['bounded'] and m['error_rms_after_20s'] < 0.2 and m['input_peak'] < 2.0


@pytest.mark.slow
def test_mrac_pd_baseline():
    pd, mrac = summary('mrac_pd'), summary('mrac_default')
    assert pd['bounded'] and pd['gains_final'] is None
    assert pd['error_rms_after_20s'] > 1.5 * mrac['error_rms_after_20s']


def test_shorter_duration_and_custom_scenario():
    custom = replace(get_scenario('arm_default'), name='arm_exact',
                     nominal=pa.default_arm())
    log = run_scenario(custom, duration=1.0)
    assert log.t.size == 1000 and log.scenario.name == 'arm_exact'
    assert np.nanmax(log.signals['mismatch']) < 1e-12
