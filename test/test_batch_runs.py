"""
The batched runs against the single-run path (``scenarios.run_scenario``), run by run.

The batch kernels repeat the single-run arithmetic in the same order; states, commands and every
metric must agree to 1e-9 relative (measured: the metrics to 4e-15, most states to the last
bit; a few ulps come from ``math.hypot``, which CPython and the C library compute differently).
"""

from dataclasses import replace
import math

import numpy as np
import pytest
from robust_adaptive_control.analysis.metrics import metrics
from robust_adaptive_control.batch import arm_kernel
from robust_adaptive_control.batch.batch_runs import disturbance_draws
from robust_adaptive_control.batch.batch_runs import run_batch
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.control.pd import PdJointGains
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.dynamics.disturbance import PiecewiseConstantDisturbance
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.scenarios import scenario_names

RTOL = 1e-9
ARM_SECONDS, JOINT_SECONDS = 2.6, 22.0  # past the metric windows (2 s, 20 s)
BATCHED = [n for n in scenario_names() if 'failure' not in n]


def _short(scenario):
    seconds = ARM_SECONDS if scenario.model == 'arm' else JOINT_SECONDS
    return replace(scenario, duration=min(scenario.duration, seconds))


def assert_metrics_equal(got, expected):
    assert got.keys() == expected.keys()
    for key, value in expected.items():
        if value is None:
            assert got[key] is None, key
            continue
        assert got[key] is not None, key
        np.testing.assert_allclose(np.asarray(got[key], dtype=float),
                                   np.asarray(value, dtype=float), rtol=RTOL, atol=1e-15,
                                   err_msg=key)


def assert_run_equal(scenario, result, index):
    log = run_scenario(scenario)
    assert_metrics_equal(result.metrics[index], metrics(log))
    states = np.hstack([log.q, log.qd])
    np.testing.assert_allclose(result.states[index], states, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(result.commands[index], log.command, rtol=RTOL, atol=1e-12)
    assert result.diverged[index] is False


def test_every_batched_scenario_equals_its_single_run():
    scenarios = [_short(get_scenario(name)) for name in BATCHED]
    assert len(scenarios) >= 20  # every arm and joint scenario but the failure runs
    result = run_batch(scenarios, trace=True)
    assert len(result.metrics) == len(scenarios)
    for i, scenario in enumerate(scenarios):
        assert_run_equal(scenario, result, i)


def test_runs_that_differ_in_data_gains_split_and_disturbance_in_one_batch():
    base = _short(get_scenario('arm_default'))
    real = base.real
    scenarios = [
        replace(base, real=real.scaled((1.3, 0.7, 1.2), (0.8, 1.25, 0.9)), d_max=0.1, seed=7),
        replace(base, gains=CartesianGains(lam=(6.0, 14.0), k=(12.0, 8.0), gamma=(1.0,) * 5,
                                           sigma=0.1, eps=0.02, torque_limit=12.0)),
        replace(base, initial_offset=(0.02, 0.03), q3_0=1.8),
        replace(base, gains=CartesianGains(theta_max=(0.5,) * 5, robust=True)),
        replace(_short(get_scenario('arm_fully_actuated')), d_max=0.05, seed=3),
        _short(get_scenario('arm_pd')),
    ]
    result = run_batch(scenarios, trace=True)
    for i, scenario in enumerate(scenarios):
        assert_run_equal(scenario, result, i)
    # the runs really differ: no two share an RMS error
    rms = [m['error_rms_after_2s'] for m in result.metrics]
    assert len(set(rms)) == len(rms)


def test_joint_runs_with_mismatch_gains_limits_and_initial_error():
    base = _short(get_scenario('mrac_default'))
    scenarios = [
        replace(base, real=base.real.scaled(1.2, 0.8), d_max=0.2, seed=11),
        replace(base, gains=MracGains(gamma=(3.0, 0.5, 1.0), f_max=1.0, phi=0.1,
                                      k_bound=(2.0, 2.0, 2.0), torque_limit=1.5)),
        replace(base, joint_initial=(0.3, -0.5)),
        replace(base, gains=MracGains(robust=False, adaptation=False)),
        replace(_short(get_scenario('mrac_pd')), gains=PdJointGains(kp=8.0, kd=1.0,
                                                                     torque_limit=1.0)),
    ]
    result = run_batch(scenarios, trace=True)
    for i, scenario in enumerate(scenarios):
        assert_run_equal(scenario, result, i)


def test_groups_of_different_models_and_durations_keep_the_input_order():
    arm = _short(get_scenario('arm_default'))
    joint = _short(get_scenario('mrac_default'))
    scenarios = [joint, arm, replace(arm, duration=2.2), joint]
    result = run_batch(scenarios)
    assert 'error_rms_after_20s' in result.metrics[0] and 'error_rms_after_2s' in result.metrics[1]
    assert result.metrics[0] == result.metrics[3]
    assert_metrics_equal(result.metrics[2], metrics(run_scenario(scenarios[2])))
    assert run_batch([]).metrics == []


def test_disturbance_draws_are_the_single_run_sequence():
    scenario = replace(get_scenario('arm_disturbance'), duration=0.5, seed=42)
    draws = disturbance_draws(scenario, 3)
    disturbance = PiecewiseConstantDisturbance(3, scenario.d_max, scenario.seed)
    steps = round(scenario.duration / scenario.dt)
    for k in range(steps):
        t = k * scenario.dt
        assert tuple(draws[disturbance.interval(t)]) == disturbance.at(t)
    assert draws.shape == (disturbance.interval((steps - 1) * scenario.dt) + 1, 3)
    assert not disturbance_draws(replace(scenario, d_max=0.0), 3).any()


def test_kernel_rk4_is_arm3_to_the_last_bit():
    real = get_scenario('arm_default').real
    arm = Arm3(real)
    p = np.zeros(arm_kernel.N_FLOAT)
    p[arm_kernel.REAL:arm_kernel.REAL + 12] = (arm.k11, arm.k22, arm.k33, arm.A, arm.B, arm.Cc,
                                               arm.f1, arm.f2, arm.f3, arm.l1, arm.l2, arm.l3)
    x0 = (0.3, 1.1, 1.7, 0.5, -0.4, 2.0)
    x = np.array(x0)
    arm_kernel.rk4(p, x, 1.5, -2.0, 0.0, 1e-3)
    assert tuple(x) == arm.rk4_step(x0, 1.5, -2.0, 0.0, 1e-3)


def test_a_diverging_run_is_flagged_not_raised():
    base = get_scenario('arm_default')
    # A run a +-30 % study of the inertial data found: -7 % .. -25 % on the masses, +6 .. +12 % on
    # two inertias, d_max = 0.1 N m, no torque limit: the torques grow without bound after
    # 4.5 s (the single run fails on its non-finite estimates at the end).
    real = base.real.scaled((0.9304092510947859, 0.7505137801518292, 0.8771506204316817),
                            (0.9831393089243404, 1.115439147274776, 1.0608418826611283))
    wild = replace(base, real=real, d_max=0.1, seed=72882)
    result = run_batch([_short(base), wild])
    assert result.diverged == [False, True]
    with pytest.raises(ValueError, match='finite'):
        run_scenario(wild)
    assert result.metrics[1]['error_rms_after_2s'] is None
    assert result.metrics[0]['error_rms_after_2s'] is not None


@pytest.mark.parametrize('name', ['arm_failure_joint3'])
def test_failure_scenarios_are_refused_with_the_reason(name):
    with pytest.raises(ValueError, match='without actuator failures.*run_scenario'):
        run_batch([get_scenario(name)])


def test_gains_the_law_refuses_are_refused_with_its_reason():
    base = get_scenario('arm_default')
    # K + Lambda far beyond what the sampled loop at dt = 1 ms holds
    unstable = replace(base, gains=CartesianGains(lam=(3000.0, 10.0), k=(3000.0, 10.0)))
    with pytest.raises(ValueError, match='K \\+ Lambda'):
        run_batch([unstable])
    assert math.isfinite(run_batch([replace(base, duration=0.1)]).metrics[0]['torque_peak'][0])


def test_a_diverging_pd_run_keeps_its_nan_torque_peaks_as_the_single_run():
    # The arm PD baseline with joint 2 passive leaves the floats within 5 s; without a torque
    # limit the single run's NaN torques stay NaN (no clip), and so must the batch's.
    arm = get_scenario('arm_default')
    split = (False, True, False)
    run = replace(arm, law='pd', gains=None, real=arm.real.with_passive(split),
                  nominal=arm.nominal.with_passive(split))
    expected = metrics(run_scenario(run))
    result = run_batch([run])
    assert result.diverged == [True]
    assert np.isnan(expected['torque_peak']).all()
    assert np.isnan(result.metrics[0]['torque_peak']).all()


def test_a_plant_too_stiff_for_dt_is_refused_as_by_the_single_run():
    base = _short(get_scenario('mrac_default'))
    stiff = replace(base, real=base.real.scaled(10.0, 1.0))  # f_v x10: 1121 1/s at dt = 1 ms
    with pytest.raises(ValueError, match='fastest mode') as single:
        run_scenario(stiff)
    with pytest.raises(ValueError, match='fastest mode') as batch:
        run_batch([stiff])
    assert str(batch.value) == str(single.value)


@pytest.mark.slow
def test_joint_runs_past_the_100_s_window_equal_their_single_runs():
    # error_max_after_100s has a value only past 100 s: the MRAC with a disturbance and the PD
    # baseline, 101 s each.
    runs = [replace(get_scenario(name), duration=101.0) for name in ('mrac_disturbance',
                                                                       'mrac_pd')]
    result = run_batch(runs, trace=True)
    for i, run in enumerate(runs):
        assert result.metrics[i]['error_max_after_100s'] is not None
        assert_run_equal(run, result, i)


def test_keep_refused_marks_a_refused_run_and_runs_the_others():
    base = _short(get_scenario('arm_default'))
    unreachable = replace(base, initial_offset=(3.0, 0.0))
    result = run_batch([base, unreachable, get_scenario('arm_failure_joint3')],
                       keep_refused=True)
    assert result.refused[0] == '' and 'out of reach' in result.refused[1]
    assert 'without actuator failures' in result.refused[2]
    assert result.metrics[1] == {} and result.metrics[2] == {}
    assert_metrics_equal(result.metrics[0], metrics(run_scenario(base)))
    with pytest.raises(ValueError, match='out of reach'):
        run_batch([base, unreachable])
