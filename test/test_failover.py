"""Failure detector and fail-over law: detection rules, switch, layout, estimates, braking."""

import math
from types import SimpleNamespace

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.control.base import ControlLaw
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.cartesian import CartesianState
from robust_adaptive_control.control.failover import DetectorSettings
from robust_adaptive_control.control.failover import failover_signal_names
from robust_adaptive_control.control.failover import FailoverLaw
from robust_adaptive_control.control.failover import failure_metrics
from robust_adaptive_control.control.failover import FailureDetector
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.failure_replan import ACTIONS

FULL = (False, False, False)
ACTUATED = (0, 1, 2)
Q0 = (-2.58014, 2.10548, 1.57080)  # spec 1.6 initial configuration
QD0 = (0.3, -0.2, 0.5)
THETA = (0.1, 0.2, 0.3, 0.4, 0.5)


def reference(t):
    return circle_reference(CircleParams(), t)


@pytest.fixture(scope='module')
def design():
    return nominal_arm('default').with_passive(FULL)


def make(design, **kwargs):
    kwargs.setdefault('estimates', THETA)
    return FailoverLaw(design, **kwargs)


# ---------------------------------------------------------------- detector


def test_healthy_joints_are_never_declared():
    det = FailureDetector(ACTUATED)
    for k in range(20):
        assert det.update(k * 1e-3, (1.0, -2.0, 0.5), (1.0, -2.0, 0.5)) == ()
    assert det.failed == set() and det.mismatch == (0.0, 0.0, 0.0)


def test_failure_is_declared_after_confirm_steps_mismatches():
    det = FailureDetector(ACTUATED, {'confirm_steps': 4})
    found = [det.update(k * 1e-3, (1.0, -2.0, 0.5), (1.0, -2.0, 0.0)) for k in range(1, 6)]
    assert [len(f) for f in found] == [0, 0, 0, 1, 0]
    (detection,) = found[3]
    assert detection.joint == 2 and detection.source == 'effort'
    assert detection.latency_steps == 4 and detection.t == pytest.approx(4e-3)
    assert detection.first_evidence == pytest.approx(1e-3)
    assert det.failed == {2} and det.mismatch == (0.0, 0.0, 0.5)


def test_inconclusive_samples_neither_count_nor_reset():
    det = FailureDetector(ACTUATED)  # confirm 3, min_effort 0.05 N m
    commands = (0.5, 0.01, 0.5, 0.5)  # the second sample asks for almost nothing
    found = [det.update(k * 1e-3, (1.0, 1.0, c), (1.0, 1.0, 0.0))
             for k, c in enumerate(commands, start=1)]
    assert [len(f) for f in found] == [0, 0, 0, 1]
    assert found[3][0].latency_steps == 4  # 4 commands lost since the first evidence


def test_a_consistent_sample_resets_the_count():
    det = FailureDetector(ACTUATED)
    applied = ((1.0, 1.0, 0.0), (1.0, 1.0, 0.0), (1.0, 1.0, 0.5), (1.0, 1.0, 0.0),
               (1.0, 1.0, 0.0))
    found = [det.update(k * 1e-3, (1.0, 1.0, 0.5), a) for k, a in enumerate(applied)]
    assert all(f == () for f in found) and det.failed == set()


def test_threshold_has_an_absolute_and_a_relative_part():
    # c = 1.0 N m: the threshold is 0.02 + 0.05 * 1.0 = 0.07 N m.
    settings = {'confirm_steps': 1}
    assert FailureDetector(ACTUATED, settings).update(0.0, (1.0, 0, 0), (0.94, 0, 0)) == ()
    assert len(FailureDetector(ACTUATED, settings).update(0.0, (1.0, 0, 0), (0.92, 0, 0))) == 1


def test_a_plant_that_applied_nothing_is_not_a_failure():
    det = FailureDetector(ACTUATED, {'confirm_steps': 1})
    assert det.update(0.0, (1.0, -2.0, 0.5), (0.0, 0.0, 0.0)) == ()
    det.report(0)
    det.report(1)  # one working joint left: an all-zero sample is evidence again
    assert len(det.update(1e-3, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0))) == 1


def test_report_restore_and_reset():
    det = FailureDetector(ACTUATED)
    detection = det.report(1, 2.0)
    assert detection.latency_steps == 0 and detection.source == 'notified'
    assert detection.t == 2.0 and det.failed == {1}
    assert det.report(1, 2.1) is None
    with pytest.raises(ValueError, match='joint 4 has no actuator'):
        det.report(3)
    det.restore(1)
    assert det.failed == set() and len(det.detections) == 1
    det.reset()
    assert det.detections == [] and det.mismatch == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(('field', 'value', 'match'), [
    ('relative', 1.0, 'relative must be below 1'),
    ('threshold', -0.1, 'threshold must be zero or positive'),
    ('confirm_steps', 0, 'confirm_steps must be a whole number'),
    ('confirm_steps', 1.5, 'confirm_steps must be a whole number'),
    ('confirm_steps', True, 'confirm_steps must be a whole number'),
    ('history', 0, 'history must be a whole number >= 1'),
])
def test_bad_detector_settings_are_refused(field, value, match):
    with pytest.raises(ValueError, match=match):
        DetectorSettings(**{field: value})


def test_a_late_command_is_matched_not_taken_for_a_failure():
    # A realtime plant applied the command of two steps before (the newest came late): the
    # other joints' efforts say which command it was, so nothing is wrong with joint 3.
    det = FailureDetector(ACTUATED)
    sent = [(1.0 + 0.3 * k, -2.0 + 0.2 * k, 0.5 - 0.2 * k) for k in range(6)]
    for k in range(2, 6):
        applied = sent[k - 2]
        assert det.update(k * 1e-3, sent[k], applied, sent[k - 1::-1]) == ()
    assert det.failed == set()
    # Judged against the newest command only (no history), the same samples are a failure.
    det = FailureDetector(ACTUATED)
    found = [det.update(k * 1e-3, sent[k], sent[k - 2]) for k in range(2, 6)]
    assert sum(len(f) for f in found) > 0


def test_a_failure_behind_a_late_command_is_still_found():
    det = FailureDetector(ACTUATED)
    sent = [(1.0 + 0.3 * k, -2.0 + 0.2 * k, 0.5 + 0.1 * k) for k in range(8)]
    found = []
    for k in range(3, 8):
        old = sent[k - 3]
        found += det.update(k * 1e-3, sent[k], (old[0], old[1], 0.0), sent[k - 1::-1])
    assert [d.joint for d in found] == [2] and found[0].latency_steps == 3


def test_no_matching_command_is_inconclusive():
    # Efforts that match none of the recent commands (an older one, or a foreign plant): the
    # detector cannot tell what was applied, so it neither counts nor resets.
    det = FailureDetector(ACTUATED, {'confirm_steps': 2, 'history': 3})
    sent = [(1.0, -2.0, 0.5), (1.1, -2.1, 0.6), (1.2, -2.2, 0.7)]
    assert det.update(1e-3, sent[0], (1.0, -2.0, 0.0)) == ()  # one mismatch counted
    assert det.update(2e-3, sent[2], (5.0, 5.0, 0.0), sent[1::-1]) == ()  # inconclusive
    (detection,) = det.update(3e-3, sent[2], (1.2, -2.2, 0.0), sent[1::-1])
    assert detection.joint == 2 and detection.latency_steps == 3


def test_a_lagging_plant_does_not_trip_the_law(design):
    # The fully actuated law on a plant that applies every command 5 steps late (realtime
    # start-up on a loaded machine): the commands change fast at the start, yet no switch.
    from robust_adaptive_control.dynamics.plant import ArmPlant

    plant = ArmPlant(nominal_arm('default').with_passive(FULL), Q0)
    law = make(design, estimates=None, prefetch=False)
    sent = [(0.0, 0.0, 0.0)] * 5
    for _ in range(300):
        state = plant.x
        result = law.step(plant.t, state[:3], state[3:], reference, effort=plant.applied)
        sent.append(result.command)
        plant.step(sent[-6])
    assert law.switches == [] and law.detector.failed == set()
    plant.fail_joint(1)
    for _ in range(100):
        state = plant.x
        result = law.step(plant.t, state[:3], state[3:], reference, effort=plant.applied)
        sent.append(result.command)
        plant.step(sent[-6])
    assert [sw.detection.joint for sw in law.switches] == [1]


# ---------------------------------------------------------------- the law


def test_layout_is_fixed_and_the_law_fits_the_protocol(design):
    law = make(design, prefetch=False)
    assert isinstance(law, ControlLaw) and law.n_commands == 3
    names = failover_signal_names(ACTUATED)
    assert law.signal_names == names and len(set(names)) == len(names)
    for name in ('tau_raw_2', 'failed_joint_2', 'effort_mismatch_0', 'switch_time',
                 'detection_latency_steps', 'path_ok', 'replan_action', 'braking'):
        assert name in names
    before = law.step(0.0, Q0, QD0, reference)
    law.report_failure(2, 0.0)
    after = law.step(1e-3, Q0, QD0, reference)
    assert before.names == after.names == names
    assert len(before.values) == len(after.values) == len(names)
    assert math.isnan(before.signals['switch_time']) and after.signals['switch_time'] == 1e-3


def test_before_a_failure_it_is_the_fully_actuated_cartesian_law(design):
    law = make(design, prefetch=False)
    plain = CartesianLaw(design, estimates=THETA)
    for k in range(5):
        t = k * 1e-3
        mine, ref = law.step(t, Q0, QD0, reference), plain.step(t, Q0, QD0, reference)
        assert mine.command == ref.command
        assert mine.values[:len(ref.values)] == ref.values
    assert law.estimates == plain.estimates


def test_switch_rebuilds_the_law_for_the_new_split_and_keeps_theta_hat(design):
    law = make(design, prefetch=False)
    for k in range(3):
        law.step(k * 1e-3, Q0, QD0, reference)
    theta = law.estimates
    assert theta != CartesianState(THETA)  # it has adapted
    assert law.report_failure(2, 3e-3) and not law.report_failure(2, 3e-3)
    result = law.step(3e-3, Q0, QD0, reference)
    # Independent: a fresh underactuated law (joint 3 passive) started from the same estimates.
    fresh = CartesianLaw(design.with_passive((False, False, True)), estimates=theta)
    expected = fresh.step(3e-3, Q0, QD0, reference)
    assert result.command == (*expected.command, 0.0)
    assert result.signals['theta_hat_0'] == theta.theta_hat[0]
    assert result.signals['tau_raw_2'] == 0.0 and result.signals['failed_joint_2'] == 1.0
    assert result.signals['detection_latency_steps'] == 0.0
    assert law.passive == (False, False, True) and law.estimates == fresh.estimates
    (switch,) = law.switches
    assert switch.theta_hat == theta.theta_hat and switch.decision is None
    assert not switch.braking and switch.t == 3e-3


def test_torque_limits_follow_the_slots(design):
    law = make(design, gains={'torque_limit': (0.1, 0.2, 0.3)}, prefetch=False)
    assert max(abs(c) for c in law.step(0.0, Q0, QD0, reference).command) <= 0.3
    law.report_failure(0)
    for k in range(1, 20):
        command = law.step(k * 1e-3, Q0, QD0, reference).command
        assert command[0] == 0.0 and abs(command[1]) <= 0.2 and abs(command[2]) <= 0.3
    law.set_gains({'torque_limit': (1.0, 0.05, 0.06)})
    command = law.step(0.02, Q0, QD0, reference).command
    assert abs(command[1]) <= 0.05 and abs(command[2]) <= 0.06


def test_frozen_reset_and_load_survive_the_switch(design):
    law = make(design, prefetch=False)
    law.frozen = True
    law.report_failure(2)
    for k in range(5):
        law.step(k * 1e-3, Q0, QD0, reference)
    assert law.estimates == CartesianState(THETA) and law.frozen
    law.frozen = False
    law.step(5e-3, Q0, QD0, reference)
    assert law.estimates != CartesianState(THETA)
    law.reset()
    assert law.estimates == CartesianState(THETA) and law.passive == (False, False, True)
    law.load_estimates((1.0,) * 5)
    assert law.estimates == CartesianState((1.0,) * 5)


def test_effort_detection_in_a_short_loop(design):
    law = make(design, prefetch=False)
    first = law.step(0.0, Q0, QD0, reference)
    applied = (first.command[0], first.command[1], 0.0)  # joint 3 applied nothing
    for k in range(1, 4):
        result = law.step(k * 1e-3, Q0, QD0, reference, effort=applied)
        applied = (result.command[0], result.command[1], 0.0)
        assert result.signals['failed_joint_2'] == (1.0 if k == 3 else 0.0)
    assert result.command[2] == 0.0 and result.signals['detection_latency_steps'] == 3.0
    assert result.signals['effort_mismatch_2'] > 0.05


def test_effort_detection_can_be_turned_off(design):
    law = make(design, detect_from_effort=False, prefetch=False)
    result = law.step(0.0, Q0, QD0, reference)
    for k in range(1, 10):
        effort = (result.command[0], result.command[1], 0.0)
        result = law.step(k * 1e-3, Q0, QD0, reference, effort=effort)
    assert law.switches == [] and result.signals['effort_mismatch_2'] > 0.05


def test_a_repeated_or_older_stamp_is_not_compared(design):
    law = make(design, gains={'torque_limit': 5.0}, detector={'confirm_steps': 1},
               prefetch=False)
    law.step(1.0, Q0, QD0, reference)
    law.step(1.0, Q0, QD0, reference, effort=(0.0, 0.0, 9.0))  # same stamp: skipped
    law.step(0.5, Q0, QD0, reference, effort=(0.0, 0.0, 9.0))  # plant reset: skipped
    assert law.switches == []


def test_restore_and_clear_failures(design):
    law = make(design, prefetch=False)
    law.report_failure(1)
    law.step(0.0, Q0, QD0, reference)
    law.restore_joint(1)
    assert law.passive == FULL and law.step(1e-3, Q0, QD0, reference).command[1] != 0.0
    law.report_failure(2)
    law.step(2e-3, Q0, QD0, reference)
    law.clear_failures()
    result = law.step(3e-3, Q0, QD0, reference)
    assert law.switches == [] and law.passive == FULL
    assert math.isnan(result.signals['switch_time']) and result.signals['failed_joint_2'] == 0.0


def test_two_failures_leave_one_actuator_and_the_law_brakes(design):
    law = make(design, gains={'torque_limit': 0.1}, brake_gain=0.5, prefetch=False)
    law.report_failure(1)
    law.report_failure(2)
    qd = (0.4, -0.7, 0.9)
    result = law.step(0.0, Q0, qd, reference)
    assert law.braking and result.signals['braking'] == 1.0
    # tau_1 = -0.5 * 0.4 = -0.2 N m, clipped to the 0.1 N m limit; the failed slots get 0.
    assert result.command == (-0.1, 0.0, 0.0) and result.saturated
    assert result.signals['tau_raw_0'] == pytest.approx(-0.2)
    assert result.signals['theta_hat_4'] == THETA[4] and math.isnan(result.signals['rho'])
    p_d = reference(0.0)[0]
    assert result.signals['p_d_x'] == p_d[0] and math.isfinite(result.signals['e_x'])
    assert law.estimates == CartesianState(THETA)


def test_an_unsafe_reference_point_makes_the_law_brake_without_a_path(design):
    # Joint 2 failed: the 0.2 m circle is outside the nonsingular disc (0.08 m) of that split.
    law = make(design)
    law.report_failure(1)
    result = law.step(2.5, Q0, QD0, reference)
    assert law.braking and result.command == (-0.1 * QD0[0], 0.0, -0.1 * QD0[2])
    assert math.isnan(result.signals['path_ok']) and law.decision is None
    keep = make(design, policy='continue')
    keep.report_failure(1)
    assert not keep.step(2.5, Q0, QD0, reference).signals['braking']


def test_with_a_path_the_planner_decides(design):
    law = make(design, path=CircleParams())
    law.report_failure(2)
    result = law.step(2.5, Q0, QD0, reference)
    assert law.decision.action == 'continue' and result.signals['path_ok'] == 1.0
    assert result.signals['replan_action'] == ACTIONS.index('continue') and not law.braking
    law = make(design, path=CircleParams())
    law.report_failure(1)
    result = law.step(2.5, Q0, QD0, reference)
    assert law.decision.action == 'brake' and law.braking
    assert result.signals['replan_action'] == ACTIONS.index('brake')
    assert result.signals['path_ok'] == 0.0


def test_bad_law_settings_are_refused(design):
    with pytest.raises(ValueError, match="unknown failure policy 'hover'"):
        make(design, policy='hover')
    with pytest.raises(ValueError, match='brake_gain must be positive'):
        make(design, brake_gain=0.0)
    with pytest.raises(ValueError, match='has no actuator'):
        make(design, prefetch=False).report_failure(5)
    with pytest.raises(ValueError, match='blend_time must be positive'):
        make(design, blend_time=0.0)
    four = PlanarArmParams(lengths=(0.4,) * 4, com=(0.2,) * 4, masses=(1.0,) * 4,
                           inertias=(0.01,) * 4, passive=(False,) * 4)
    with pytest.raises(ValueError, match='needs a 3-link arm'):
        FailoverLaw(four)


# ---------------------------------------------------------------- metrics


def test_failure_metrics_by_hand():
    t = np.arange(10) * 0.1
    e_x = np.array([0.0, 0.0, 0.0, 0.02, 0.03, 0.015, 0.005, 0.004, 0.003, 0.002])
    switch = np.where(t >= 0.3 - 1e-9, 0.3, np.nan)
    theta = {f'theta_hat_{i}': np.linspace(0.0, 0.9, 10) for i in range(5)}
    log = SimpleNamespace(
        t=t, command=np.column_stack([np.arange(10.0), -np.arange(10.0), np.zeros(10)]),
        applied=np.column_stack([np.ones(10), np.ones(10), np.r_[np.ones(2), np.zeros(8)]]),
        signals={'e_x': e_x, 'e_y': np.zeros(10), 'switch_time': switch,
                 'detection_latency_steps': np.where(np.isnan(switch), np.nan, 3.0), **theta})
    m = failure_metrics(log, 0.2, 2)
    assert m['switch_time'] == 0.3 and m['detection_delay'] == pytest.approx(0.1)
    assert m['detection_latency_steps'] == 3.0 and m['error_at_switch'] == 0.02
    assert m['error_max_after_failure'] == 0.03 and m['passive_torque_max'] == 0.0
    assert m['recovery_time_1cm'] == pytest.approx(0.3)  # below 1 cm from t = 0.6 s on
    assert m['torque_peak_after_switch'] == [9.0, 9.0, 0.0]
    assert m['theta_hat_jump'] == pytest.approx(0.1)
    log.signals['switch_time'] = np.full(10, np.nan)
    never = failure_metrics(log, 0.2, 2)
    assert never['switch_time'] is None and never['recovery_time_1cm'] is None
    assert_allclose(never['error_max_after_failure'], 0.03)
