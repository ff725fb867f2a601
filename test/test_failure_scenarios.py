"""
Lockstep failure runs at the core level (one command per state, plant efforts fed back).

Measured with the defaults (dt = 1 ms, torque limit 10 N m, detector 0.02 N m + 5 %, min effort
0.05 N m, 3 confirmations): joint 3 fails at t = 2.5 s mid-circle; it carried only 0.020 N m then,
below the detector's 0.05 N m, so the first conclusive sample comes 47 steps later and the switch
at t = 2.550 s (notified: 2.500 s). The tip error never leaves the 1 cm band (max 3.4 mm after
the failure, 0.9 mm at the switch), the torques stay below 1.6 N m, and the failed joint gets
exactly 0 N m. Joint 2 fails: the tip is already outside the 0.080 m nonsingular disc of that
split, the planner refuses every Cartesian task and the law brakes: the kinetic energy never
increases and falls from 0.053 J to about 10 % in 7.5 s.
"""

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from robust_adaptive_control.analysis.failure_metrics import failure_metrics
from robust_adaptive_control.control.failover import DetectorSettings
from robust_adaptive_control.dynamics.planar_arm import kinetic_energy
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.failure_replan import ACTIONS
from robust_adaptive_control.scenarios import FAILURE_TORQUE_LIMIT
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.scenarios import scenario_names

DT = 1e-3
K_FAIL = 2500  # t = 2.5 s
ERROR_BOUND = 5e-3  # m; measured 3.4 mm
RECOVERY_BOUND = 0.1  # s after the switch; measured 0 s (the error never leaves 1 cm)


@cache
def run(name):
    return run_scenario(name)


def error_norm(log):
    return np.hypot(log.signals['e_x'], log.signals['e_y'])


def switch_step(log):
    return round(log.events['switch_time'] / DT)


def test_failure_scenarios_exist_with_their_data():
    names = scenario_names()
    for name in ('arm_failure_joint3', 'arm_failure_joint3_notified', 'arm_failure_joint2'):
        assert name in names
        scenario = get_scenario(name)
        assert scenario.real.r == 3 and scenario.nominal.r == 3 and scenario.law == 'failover'
        assert scenario.failure.time == 2.5 and scenario.reference == CircleParams()
    assert get_scenario('arm_failure_joint3').failure.joint == 2
    assert get_scenario('arm_failure_joint3_notified').failure.notified
    assert get_scenario('arm_failure_joint2').failure.joint == 1
    assert get_scenario('arm_default').failure is None


@pytest.mark.parametrize('name', ['arm_failure_joint3', 'arm_failure_joint3_notified'])
def test_joint3_failure_mid_circle_keeps_the_tip_on_the_circle(name):
    log = run(name)
    m = failure_metrics(log, 2.5, 2)
    assert log.events['decision_action'] == 'continue' and log.events['decision_ok']
    assert m['error_max_after_failure'] < ERROR_BOUND
    assert m['recovery_time_1cm'] is not None and m['recovery_time_1cm'] <= RECOVERY_BOUND
    assert np.all(error_norm(log)[K_FAIL:] < 0.01)
    # The failed joint never gets torque after the failure, and its slot commands 0 after the
    # switch; every command after the switch stays inside the torque limit.
    assert np.all(log.applied[K_FAIL:, 2] == 0.0) and m['passive_torque_max'] == 0.0
    k = switch_step(log)
    assert np.all(log.command[k:, 2] == 0.0)
    assert np.all(np.abs(log.command[k:]) <= FAILURE_TORQUE_LIMIT)
    # Measured 1.52 N m; the bound leaves a 30 % margin (a change of gains or data shows).
    assert max(m['torque_peak_after_switch']) < 2.0
    assert np.abs(log.command[k] - log.command[k - 1]).max() < 0.5  # no spike at the switch


def test_theta_hat_is_carried_over_not_reset():
    log = run('arm_failure_joint3')
    k = switch_step(log)
    theta = np.column_stack([log.signals[f'theta_hat_{i}'] for i in range(5)])
    assert np.all(theta[k] > 0.0)  # adapted during the fully actuated half, never back to 0
    assert failure_metrics(log, 2.5, 2)['theta_hat_jump'] < 1e-3  # one Euler step, no reset
    assert np.all(theta >= 0.0)


def test_detection_latency_is_what_the_detector_claims():
    log = run('arm_failure_joint3')
    settings = DetectorSettings()
    # Independent of the detector: the first step at or after the failure whose joint-3
    # command is conclusive (|c| > min_effort and |c - 0| above the threshold) is the first
    # lost command the next state can reveal; confirm_steps such states declare the failure,
    # and the new law commands from that last state on.
    c = np.abs(log.command[K_FAIL:, 2])
    visible = (c > settings.min_effort) & (c > settings.threshold + settings.relative * c)
    assert visible.any()
    k_evidence = K_FAIL + int(np.argmax(visible))
    # k_evidence comes from the run's own commands, not from the detector (47 steps after the
    # failure in this run: joint 3 carried only 0.020 N m then, and its command grows as the
    # free link drifts); the detector must declare exactly confirm_steps states later.
    assert k_evidence > K_FAIL
    assert switch_step(log) == k_evidence + settings.confirm_steps
    assert log.events['detection_latency_steps'] == settings.confirm_steps
    assert log.events['detection_source'] == 'effort'
    k = switch_step(log)
    assert np.all(log.signals['detection_latency_steps'][k:] == settings.confirm_steps)
    assert np.all(log.signals['failed_joint_2'][:k] == 0.0)
    assert np.all(log.signals['failed_joint_2'][k:] == 1.0)
    assert log.signals['effort_mismatch_2'][k] > settings.min_effort


def test_notified_failure_switches_at_the_failure_step():
    log = run('arm_failure_joint3_notified')
    assert switch_step(log) == K_FAIL and log.events['detection_latency_steps'] == 0
    assert log.events['detection_source'] == 'notified'
    assert np.all(log.command[K_FAIL:, 2] == 0.0)


def test_joint2_failure_is_refused_and_the_arm_brakes_to_rest():
    log = run('arm_failure_joint2')
    events = log.events
    assert events['decision_action'] == 'brake' and not events['decision_ok']
    assert events['decision_reason'].startswith(
        'after joint 2 failed, the circle is already outside the nonsingular region of the new '
        'split at t = 2.50 s')
    k = switch_step(log)
    assert k == K_FAIL + 3  # joint 2 carried 0.34 N m: three samples confirm it
    assert np.all(log.signals['braking'][k:] == 1.0) and np.all(log.signals['braking'][:k] == 0)
    assert np.all(log.signals['replan_action'][k:] == ACTIONS.index('brake'))
    assert np.all(log.applied[K_FAIL:, 1] == 0.0) and np.all(log.command[k:, 1] == 0.0)
    real = log.scenario.real
    energy = np.array([kinetic_energy(real, q, qd)
                       for q, qd in zip(log.q[k:], log.qd[k:], strict=True)])
    # Damping on the working joints only removes energy (no gravity, no torque on joint 2).
    assert np.all(np.diff(energy) <= 1e-12)
    assert energy[-1] < 0.15 * energy[0]  # measured 0.0052 J of 0.053 J after 7.5 s
    assert np.abs(log.command[k:]).max() < 0.1  # brake torques, far inside the 10 N m limit
    assert np.all(np.isfinite(log.q)) and np.all(np.abs(log.qd[-1]) < 0.3)


def test_joint2_failure_without_the_refusal_diverges():
    """Why the planner refuses: the same failure with the policy 'continue' loses the tip."""
    base = get_scenario('arm_failure_joint2')
    scenario = replace(base, failure=replace(base.failure, policy='continue'), duration=5.0)
    log = run_scenario(scenario)
    assert log.events['decision_action'] == 'continue' and not log.events['decision_ok']
    assert error_norm(log)[K_FAIL:].max() > 0.1  # measured 0.96 m
    assert np.mean(np.abs(log.command[K_FAIL:]) >= FAILURE_TORQUE_LIMIT) > 0.1  # saturated


def test_unsafe_remaining_circle_is_shrunk_and_tracked():
    # Centre (0.15, 0) m, R = 0.345 m: the lap ends at radius 0.495 m, outside the 0.49 m disc
    # of the joint-3-passive split; the planner shrinks it to R = 0.3275 m at the failure.
    base = get_scenario('arm_failure_joint3_notified')
    scenario = replace(base, reference=CircleParams(center=(0.15, 0.0), radius=0.345),
                       initial_offset=(-0.03, 0.0),
                       failure=replace(base.failure, policy='shrink'))
    log = run_scenario(scenario)
    assert log.events['decision_action'] == 'shrink'
    assert 'radius 0.3275 m' in log.events['decision_reason']
    err = error_norm(log)
    assert err[K_FAIL:].max() < ERROR_BOUND  # measured 2.2 mm
    radius = np.hypot(log.p[K_FAIL + 500:, 0], log.p[K_FAIL + 500:, 1])
    assert radius.max() < 0.49  # the tip stays inside the new nonsingular disc
    assert np.all(log.applied[K_FAIL:, 2] == 0.0)
