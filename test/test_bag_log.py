"""
Bag -> run-log arrays: bags written as the nodes would from a headless run give its metrics.

The bags are built without DDS: a headless :func:`run_scenario` log is serialized message by
message (``rclpy.serialization``, the nodes' conversion helpers) into a :class:`BagWriter`,
with synthetic log times (state k received at ``T0 + k * 1 ms``, its command ``latency(k)``
later, the controller state 10 us after the command).
"""

from collections.abc import Collection
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.serialization import serialize_message
from robust_adaptive_control.analysis import bag_log
from robust_adaptive_control.analysis import bag_metrics
from robust_adaptive_control.analysis import metrics
from robust_adaptive_control.analysis.failure_events import SECTION_KEYS
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.nodes.conversions import float64_array_message
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.units import NS_PER_S
from support.run_bags import failure_topics
from support.run_bags import jitter_latency
from support.run_bags import MS
from support.run_bags import simulator_status
from support.run_bags import status_message
from support.run_bags import STATUS_TYPE
from support.run_bags import T0
from support.run_bags import write_run_bag

MRAC_DURATION = 21.0  # s: long enough for the t >= 20 s error window


@pytest.fixture(scope='module')
def arm_run():
    return run_scenario('arm_default')


@pytest.fixture(scope='module')
def mrac_run():
    return run_scenario('mrac_default', duration=MRAC_DURATION)


@pytest.fixture(scope='module')
def arm_bag(arm_run, tmp_path_factory):
    return write_run_bag(tmp_path_factory.mktemp('bags') / 'arm_default', arm_run)


@pytest.fixture(scope='module')
def mrac_bag(mrac_run, tmp_path_factory):
    return write_run_bag(tmp_path_factory.mktemp('bags') / 'mrac_default', mrac_run)


@pytest.fixture(scope='module')
def arm_log(arm_bag):
    return bag_log.read_bag_log(arm_bag)


@pytest.fixture(scope='module')
def short_arm_run():
    return run_scenario('arm_default', duration=0.5)


def _assert_same_metrics(got: dict, expected: dict, rtol: float = 0.0, atol: float = 0.0,
                         loose: Collection[str] = ()) -> None:
    for key, value in expected.items():
        if value is None:
            assert got[key] is None, key
        elif key in loose:
            assert_allclose(got[key], value, rtol=1e-12, atol=1e-12, err_msg=key)
        else:
            assert_allclose(got[key], value, rtol=rtol, atol=atol, err_msg=key)


def test_arm_bag_gives_the_metrics_of_the_headless_run(arm_log, arm_run):
    log = arm_log
    assert log.model == 'arm'
    assert log.joint_names == ('joint1', 'joint2', 'joint3')
    assert log.active == (0, 1) and log.passive == (2,)
    assert_allclose(log.t, arm_run.t, rtol=0, atol=1e-12)
    assert_allclose(log.q, arm_run.q, rtol=0, atol=0)
    assert_allclose(log.command, arm_run.command, rtol=0, atol=0)
    # The simulator's effort at k is the torque applied over step k - 1.
    assert_allclose(log.effort[1:], arm_run.applied[:-1], rtol=0, atol=0)
    got = bag_metrics.bag_metrics(log)
    # det and mismatch are recomputed from q (closed form here, the law's own arithmetic
    # in the run): equal to round-off; everything else is the same arrays, so exactly equal.
    _assert_same_metrics(got, metrics.metrics(arm_run),
                         loose=('det_min', 'det_min_nominal', 'mismatch_max'))
    assert set(metrics.ARM_KEYS) <= set(got)


def test_arm_bag_loop_statistics(arm_log):
    got = bag_metrics.bag_metrics(arm_log)
    # Answer = controller state, 10 us after the command; the command follows its state by
    # jitter_latency(k) - the +1 ns offset of the state cancels.
    latencies = np.array([jitter_latency(k) + 10_000 for k in range(5000)]) / NS_PER_S
    assert got['latency_p50'] == pytest.approx(np.percentile(latencies, 50), abs=1e-12)
    assert got['latency_p99'] == pytest.approx(np.percentile(latencies, 99), abs=1e-12)
    assert got['latency_max'] == pytest.approx(latencies.max(), abs=1e-12)
    assert got['rate_achieved'] == pytest.approx(1000.0)
    assert got['missed_steps'] == 0
    assert got['dropped_messages'] == 0
    assert got['control_steps'] == 5000
    assert got['saturation_share'] == 0.0
    assert got['det_source'] == bag_log.REAL_SOURCE


def test_mrac_bag_gives_the_metrics_of_the_headless_run(mrac_bag, mrac_run):
    log = bag_log.read_bag_log(mrac_bag)
    assert log.model == 'joint' and log.passive == () and log.active == (0,)
    got = bag_metrics.bag_metrics(log)
    _assert_same_metrics(got, metrics.metrics(mrac_run))
    # The two default windows each add the other statistic.
    e = np.abs(mrac_run.signals['e'])
    assert got['error_max_after_20s'] == pytest.approx(e[mrac_run.t >= 20.0 - 1e-9].max())
    assert got['error_rms_after_100s'] is None
    assert got['input_rms'][0] == pytest.approx(np.sqrt(np.mean(mrac_run.command[:, 0] ** 2)))


def test_without_controller_state_the_error_comes_from_the_reference(short_arm_run, tmp_path):
    run = short_arm_run
    bag = write_run_bag(tmp_path / 'arm', run, controller_state=False, latency=lambda k: 300_000)
    log = bag_log.read_bag_log(bag)
    # p - p_d with p from q and p_d interpolated from the 10 ms reference windows: the quintic
    # Hermite interpolation is exact to round-off for the quintic-timed circle.
    expected = np.column_stack([run.signals['e_x'], run.signals['e_y']])
    assert_allclose(log.error(), expected, rtol=0, atol=1e-12)
    got = bag_metrics.bag_metrics(log, after=(0.25,))
    assert got['error_rms_after_0.25s'] == pytest.approx(
        metrics.rms_after(run.t, np.linalg.norm(expected, axis=1), 0.25), rel=1e-9)
    assert got['torque_peak'] == metrics.metrics(run)['torque_peak']
    assert got['theta_hat_final'] is None and got['saturation_share'] is None
    # Latency then pairs each command with the state before it.
    assert got['latency_p50'] == pytest.approx(300e-6, abs=1e-12)
    assert got['latency_max'] == pytest.approx(300e-6, abs=1e-12)
    assert got['missed_steps'] == 0


def test_joint_without_controller_state_runs_the_reference_model(tmp_path):
    run = run_scenario('mrac_default', duration=2.0)
    log = bag_log.read_bag_log(write_run_bag(tmp_path / 'joint', run, controller_state=False))
    # thm from the theory 2.1 model driven by the recorded r(t): the law's own model output.
    assert_allclose(log.signals['thm'], run.signals['thm'], rtol=0, atol=1e-9)
    assert_allclose(log.signals['e'], run.signals['e'], rtol=0, atol=1e-9)
    assert bag_metrics.bag_metrics(log)['gains_final'] is None


def test_lost_and_republished_messages(short_arm_run, tmp_path):
    run = short_arm_run
    bag = write_run_bag(tmp_path / 'lossy', run, drop_states=(100,), drop_commands=(200,),
                        drop_controller_states=(300,), republish=(400, 401))
    log = bag_log.read_bag_log(bag)
    got = bag_metrics.bag_metrics(log)
    # One state gap, one command and one controller state missing on one side only.
    assert got['dropped_messages'] == 3
    assert got['missed_steps'] == 0
    assert got['control_steps'] == 499
    assert log.t.size == 499 and not np.any(np.isclose(log.t, 0.1))
    # The re-sent states are not new steps; their answers count from the first receipt.
    assert got['latency_max'] == pytest.approx(
        (100_000 + max(jitter_latency(400), jitter_latency(401)) + 10_000) / NS_PER_S, abs=1e-12)
    # The lost command of step 200 is held from step 199 (what the simulator applies).
    row = int(np.flatnonzero(np.isclose(log.t, 0.2))[0])
    assert not log.command_known[row]
    assert_allclose(log.command[row], run.command[199])
    # Both answers of step 250 lost: a missed step.
    bag = write_run_bag(tmp_path / 'missed', run, drop_commands=(250,),
                        drop_controller_states=(250,))
    assert bag_metrics.bag_metrics(bag_log.read_bag_log(bag))['missed_steps'] == 1


def test_namespaced_topics_are_found_or_chosen(tmp_path):
    bag = write_run_bag(tmp_path / 'ns', run_scenario('arm_default', duration=0.2),
                        namespace='/demo')
    log = bag_log.read_bag_log(bag)
    assert log.topics['joint_states'] == '/demo/joint_states'
    assert log.topics['controller_state'] == '/demo/controller/state'
    assert bag_log.read_bag_log(bag, namespace='demo').t.size == 200
    with pytest.raises(BagError, match='no /other/joint_states topic'):
        bag_log.read_bag_log(bag, namespace='/other')
    topics = bag_log.topic_map(['/a/joint_states', '/b/joint_states'], 'b')
    assert topics['joint_states'] == '/b/joint_states' and topics['reference'] is None
    with pytest.raises(BagError, match='several joint_states topics'):
        bag_log.topic_map(['/a/joint_states', '/b/joint_states'])
    with pytest.raises(BagError, match='no joint_states topic'):
        bag_log.topic_map(['/clock'])


def test_fully_actuated_arm_has_no_passive_joint(tmp_path):
    run = run_scenario('arm_fully_actuated', duration=0.3)
    log = bag_log.read_bag_log(write_run_bag(tmp_path / 'full', run))
    assert log.passive == () and log.active == (0, 1, 2)
    got = bag_metrics.bag_metrics(log)
    assert got['passive_angle_range'] is None and len(got['torque_peak']) == 3
    assert got['torque_peak'] == metrics.metrics(run)['torque_peak']


def test_model_and_arm_data_must_fit_the_bag(short_arm_run, tmp_path):
    arm_bag = write_run_bag(tmp_path / 'fit', short_arm_run)
    with pytest.raises(BagError, match='one joint'):
        bag_log.read_bag_log(arm_bag, model='joint')
    two_links = planar_arm.PlanarArmParams(
        lengths=(0.5, 0.5), com=(0.25, 0.25), masses=(1.0, 1.0), inertias=(0.02, 0.02),
        passive=(False, False))
    with pytest.raises(BagError, match='3 joints but the arm data has 2 links'):
        bag_log.read_bag_log(arm_bag, arm=two_links)
    with pytest.raises(BagError, match='unknown nominal pattern'):
        bag_log.read_bag_log(arm_bag, nominal_pattern='nope')
    log = bag_log.read_bag_log(arm_bag, nominal_pattern='exact')
    # Nominal = real: the decoupling matrices agree, so the mismatch vanishes.
    assert bag_metrics.bag_metrics(log)['mismatch_max'] == pytest.approx(0.0, abs=1e-12)


def test_wrong_topic_type_and_empty_bags_are_refused(tmp_path):
    with BagWriter(tmp_path / 'typed') as writer:
        writer.add_topic('/joint_states', 'std_msgs/msg/Float64MultiArray')
        writer.write('/joint_states', serialize_message(float64_array_message(3)), T0)
    with pytest.raises(BagError, match='has type std_msgs/msg/Float64MultiArray'):
        bag_log.read_bag_log(tmp_path / 'typed')
    with BagWriter(tmp_path / 'empty') as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    with pytest.raises(BagError, match='empty'):
        bag_log.read_bag_log(tmp_path / 'empty')
    with BagWriter(tmp_path / 'quiet') as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        writer.add_topic('/effort_commands', 'std_msgs/msg/Float64MultiArray')
        writer.write('/effort_commands', serialize_message(float64_array_message(2)), T0)
    with pytest.raises(BagError, match='no joint_states messages'):
        bag_log.read_bag_log(tmp_path / 'quiet')


# ---------------------------------------------------------------- actuator failure

FAILURE_TIME = 2.5  # s, the arm_failure_* scenarios


@pytest.fixture(scope='module')
def failure_run():
    return run_scenario('arm_failure_joint3')


@pytest.fixture(scope='module')
def failure_log(failure_run, tmp_path_factory):
    bag = write_run_bag(tmp_path_factory.mktemp('bags') / 'arm_failure_joint3', failure_run,
                        extra=failure_topics(failure_run))
    return bag_log.read_bag_log(bag)


def test_failure_bag_gives_the_events_of_the_headless_run(failure_log, failure_run):
    log, expected = failure_log, failure_run.events
    assert log.warnings == ()
    assert log.topics['simulator_status'] == '/simulator/status'
    assert log.topics['controller_failures'] == '/controller/failures'
    assert log.events == {
        'failure_time': FAILURE_TIME, 'failed_joint': 2, 'failed_joint_name': 'joint3',
        'failed_joints': [2], 'switch_time': expected['switch_time'],
        'detection_source': 'effort', 'detection_latency_steps': 3, 'braking': False,
        'decision_action': expected['decision_action'], 'decision_reason': None}
    # Contract: state k_fail + 1 is the first with effort 0 on the failed joint.
    after = log.t > FAILURE_TIME + 1e-9
    assert np.all(log.effort[after, 2] == 0.0)
    assert np.abs(log.effort[~after, 2]).max() > 0.0
    assert_allclose(log.applied()[:-1], failure_run.applied[:-1], rtol=0, atol=0)


def test_failure_bag_gives_the_failure_metrics_of_the_headless_run(failure_log, failure_run):
    from robust_adaptive_control.analysis.failure_metrics import failure_metrics

    got = bag_metrics.bag_metrics(failure_log)['actuator_failure']
    expected = failure_metrics(failure_run, FAILURE_TIME, 2)
    # Same arrays and the same function: equal, except the switch-relative recovery time
    # (0 here), whose step time is an integer-ns stamp in the bag.
    for key, value in expected.items():
        assert_allclose(got[key], value, rtol=0, atol=1e-12 if key == 'recovery_time_1cm'
                        else 0.0, err_msg=key)
    assert got['passive_torque_max'] == 0.0 and got['recovery_time_1cm'] == 0.0
    assert got['detection_latency_steps'] == 3 and got['detection_source'] == 'effort'
    assert got['failed_joint'] == 2 and got['failed_joint_name'] == 'joint3'
    run = failure_run
    err = np.hypot(run.signals['e_x'], run.signals['e_y'])
    settled = (run.t >= 2.0 - 1e-9) & (run.t < FAILURE_TIME - 1e-9)
    assert got['error_rms_before_failure'] == pytest.approx(np.sqrt(np.mean(err[settled] ** 2)),
                                                            rel=1e-12)
    assert got['error_rms_after_switch'] == metrics.rms_after(run.t, err, expected['switch_time'])
    # docs/failover.md: 1.5 mm RMS after the switch, max 3.37 mm after the failure.
    assert 1e-3 < got['error_rms_after_switch'] < 2e-3
    assert got['error_max_after_failure'] < 5e-3
    assert list(got) == list(SECTION_KEYS)


def test_bag_without_a_failure_has_no_failure_section(arm_log):
    assert arm_log.events == {} and arm_log.warnings == ()
    assert 'actuator_failure' not in bag_metrics.bag_metrics(arm_log)


def test_controller_state_alone_gives_the_switch(failure_run, tmp_path):
    # No simulator/status, no controller/failures: the fail-over law's signals only.
    log = bag_log.read_bag_log(write_run_bag(tmp_path / 'signals_only', failure_run))
    assert log.events['failure_time'] is None
    assert log.events['failed_joint'] == 2
    assert log.events['switch_time'] == failure_run.events['switch_time']
    assert log.events['detection_latency_steps'] == 3
    assert log.events['detection_source'] is None
    got = bag_metrics.bag_metrics(log)['actuator_failure']
    assert got['switch_time'] == failure_run.events['switch_time']
    for key in ('failure_time', 'detection_delay', 'error_max_after_failure',
                'error_rms_before_failure', 'passive_torque_max'):
        assert got[key] is None, key
    # The tracking error at the switch step, straight from the run (independent of the bag).
    k = round(failure_run.events['switch_time'] / failure_run.scenario.dt)
    expected = math.hypot(failure_run.signals['e_x'][k], failure_run.signals['e_y'][k])
    assert got['error_at_switch'] == pytest.approx(expected, rel=1e-12)


def test_status_alone_gives_the_failure_without_a_switch(tmp_path):
    # A law without fail-over (arm_fully_actuated: the r = 3 Cartesian law) and a simulator
    # status that reports joint 3 failed at 0.2 s: the bag knows the failure but no switch.
    run = run_scenario('arm_fully_actuated', duration=0.4)
    dt = run.scenario.dt
    status = [(0, simulator_status(0, dt)),
              (200, simulator_status(200, dt, 'joint3', 'joint3=0.200000000'))]
    log = bag_log.read_bag_log(write_run_bag(tmp_path / 'no_switch', run, extra={
        'simulator/status': (STATUS_TYPE, status)}))
    assert log.events['failure_time'] == 0.2 and log.events['switch_time'] is None
    got = bag_metrics.bag_metrics(log)['actuator_failure']
    assert got['failure_time'] == 0.2 and got['switch_time'] is None
    assert got['detection_delay'] is None and got['error_rms_after_switch'] is None
    # This run's plant never failed, so the joint's effort is not 0: reported as recorded.
    assert got['passive_torque_max'] == pytest.approx(
        np.abs(run.applied[run.t >= 0.2 - 1e-9, 2][:-1]).max())


def test_malformed_status_values_are_ignored_with_a_warning(failure_run, tmp_path):
    topics = failure_topics(failure_run, failure_times='joint3=abc,bogus', switch_time='soon')
    status_type, status = topics['simulator/status']
    status.insert(1, (500, simulator_status(500, failure_run.scenario.dt, 'joint9')))
    log = bag_log.read_bag_log(write_run_bag(tmp_path / 'odd', failure_run, extra=topics))
    warnings = '\n'.join(log.warnings)
    assert "failure_times entry 'joint3=abc'" in warnings
    assert "'bogus' is not name=seconds" in warnings
    assert "failed joint 'joint9'" in warnings
    assert "switch_time 'soon'" in warnings
    assert 'using the sim_time 2.500000000 s' in warnings
    # Repeated status messages do not repeat a warning.
    assert len(log.warnings) == len(set(log.warnings)) == 5
    # The failure time falls back to the message's sim_time; the switch to the signals.
    assert log.events['failure_time'] == FAILURE_TIME
    assert log.events['switch_time'] == failure_run.events['switch_time']
    failure = bag_metrics.bag_metrics(log)['actuator_failure']
    assert failure['detection_delay'] == pytest.approx(0.05)


def test_truncated_status_message_is_a_bag_error(short_arm_run, tmp_path):
    data = serialize_message(simulator_status(0, 1e-3))[:30]
    bag = write_run_bag(tmp_path / 'cut', short_arm_run, extra={
        'simulator/status': (STATUS_TYPE, [(10, data)])})
    with pytest.raises(BagError, match='a /simulator/status message is malformed'):
        bag_log.read_bag_log(bag)


def test_the_planner_decision_comes_from_the_trajectory_diagnostics(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray

    run = run_scenario('arm_failure_joint3_notified', duration=3.0)
    k_fail = round(run.events['failure_time'] / run.scenario.dt)

    def planner(k, action):
        values = {'mode': 'circle', 'failed_joints': 'joint3' if action else '',
                  'failure_action': action}
        return (k, DiagnosticArray(status=[
            status_message({'state': 'ok'}, name='controller: control loop'),
            status_message(values, name='trajectory: reference',
                           message=f'after joint 3 failed: {action}' if action else 'ok')]))

    extra = failure_topics(run)
    extra['diagnostics'] = ('diagnostic_msgs/msg/DiagnosticArray',
                            [planner(0, ''), planner(k_fail + 2, 'continue'),
                             planner(k_fail + 900, 'shrink')])
    log = bag_log.read_bag_log(write_run_bag(tmp_path / 'planner', run, extra=extra))
    assert log.events['decision_action'] == 'continue'
    assert log.events['decision_reason'] == 'after joint 3 failed: continue'
    section = bag_metrics.bag_metrics(log)['actuator_failure']
    assert section['decision_action'] == 'continue'


def test_late_commands_pair_with_their_step_by_value(short_arm_run, tmp_path):
    # Every command logged 1.5 steps after its state (the recorder got the next state first, as
    # in a loaded realtime run): by log order each would answer the next step. The values equal
    # the unclipped command the controller logged for its own step, so the pairing is exact.
    run = short_arm_run
    late = write_run_bag(tmp_path / 'late', run, latency=lambda k: 1_500_000)
    log = bag_log.read_bag_log(late)
    assert_allclose(log.command, run.command, rtol=0, atol=0)
    got = bag_metrics.bag_metrics(log)
    assert got['dropped_messages'] == 0 and got['missed_steps'] == 0
    # Without controller/state nothing tells the step: log order, one step off.
    blind = bag_log.read_bag_log(write_run_bag(tmp_path / 'blind', run, controller_state=False,
                                               latency=lambda k: 1_500_000))
    assert_allclose(blind.command[2:], run.command[1:-1], rtol=0, atol=0)


def test_tagged_commands_pair_with_the_step_they_name(short_arm_run, tmp_path):
    # Commands logged 1.5 steps late, without controller/state: the values tell nothing, log
    # order is one step off, but the answer tag names the step (what our controller writes).
    run = short_arm_run
    tagged = bag_log.read_bag_log(write_run_bag(tmp_path / 'tagged', run, controller_state=False,
                                                latency=lambda k: 1_500_000, tagged=True))
    assert_allclose(tagged.command, run.command, rtol=0, atol=0)
    assert tagged.answered.all()
    # A controller state the recorder lost: the tagged command still shows the step answered
    # (measured: two test suites at once, one lost of 26015 in a lockstep run).
    lost = bag_log.read_bag_log(write_run_bag(tmp_path / 'lost', run, tagged=True,
                                              drop_controller_states=(40,)))
    assert lost.answered.all() and np.isnan(lost.signals['tau_raw_0'][40])
    untagged = bag_log.read_bag_log(write_run_bag(tmp_path / 'untagged', run,
                                                  drop_controller_states=(40,)))
    assert not untagged.answered[40] and untagged.answered.sum() == untagged.answered.size - 1


def test_exact_pairing_skips_saturated_and_ambiguous_values():
    raw = bag_log._Collected()
    names = ('saturated', 'tau_raw_0', 'tau_raw_1')
    raw.signals[names] = bag_log._Stream(log_ns=[1, 2, 3, 4], stamp_ns=[10, 20, 30, 40],
                                         rows=[(0.0, 1.0, 2.0), (1.0, 5.0, 5.0),
                                               (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)])
    raw.commands.rows = [(1.0, 2.0), (4.0, 4.0), (0.0, 0.0), (9.0, 9.0)]
    # (4, 4): the saturated step's clip of (5, 5) - unknown; (0, 0) at two stamps - ambiguous.
    assert bag_log.exact_command_stamps(raw).tolist() == [10, -1, -1, -1]


def test_foreign_and_non_finite_states_are_left_out_and_counted(short_arm_run, tmp_path):
    # A third publisher on joint_states mid-run: 200 NaN states between the simulator's, then
    # 20 finite ones stamped 1000 s (the simulator's run lasts 0.5 s).
    run = short_arm_run
    clean = bag_metrics.bag_metrics(bag_log.read_bag_log(write_run_bag(tmp_path / 'clean', run)))
    foreign = {k: (k * MS + MS // 2, math.nan) for k in range(100, 300)}
    foreign.update({k: (1000 * NS_PER_S + k * MS, 0.5) for k in range(300, 320)})
    log = bag_log.read_bag_log(write_run_bag(tmp_path / 'foreign', run, foreign_states=foreign))
    got = bag_metrics.bag_metrics(log)
    assert got['states_dropped'] == {'non_finite': 200, 'inconsistent': 20}
    assert clean['states_dropped'] == {'non_finite': 0, 'inconsistent': 0}
    assert got['duration'] == clean['duration'] == pytest.approx(0.499)
    assert any('200 joint_states message(s) with non-finite values' in w for w in log.warnings)
    assert any('20 joint_states message(s) out of order or stamped apart' in w
               for w in log.warnings)
    for key, value in clean.items():
        if key != 'states_dropped':
            assert got[key] == value, key


def test_an_injected_state_from_the_past_is_out_of_order(short_arm_run, tmp_path):
    foreign = dict.fromkeys(range(200, 203), (5 * MS, 0.1))  # stamped at step 5, logged later
    log = bag_log.read_bag_log(write_run_bag(tmp_path / 'past', short_arm_run,
                                             foreign_states=foreign))
    assert log.states_dropped == {'non_finite': 0, 'inconsistent': 3}
    assert log.q[5] == pytest.approx(short_arm_run.q[5])


def test_the_last_valid_estimate_is_reported_when_the_log_ends_without_one(short_arm_run,
                                                                          tmp_path):
    run = short_arm_run
    bag = write_run_bag(tmp_path / 'killed', run, drop_controller_states=range(400, 501))
    got = bag_metrics.bag_metrics(bag_log.read_bag_log(bag))
    names = [f'theta_hat_{i}' for i in range(5)]
    assert got['theta_hat_final'] == pytest.approx([run.signals[n][399] for n in names])


