"""
Tests of the simulator node on real rclpy nodes over DDS.

Covered: lockstep determinism, realtime rate, command validation and timeout, parameters,
reset, status, and the process entry point.

The node under test and a probe node (the controller's stand-in) share one executor. The probe
follows the lockstep contract of docs/simulator.md: one command per new state stamp.
"""

from math import acos
from math import atan2
from math import cos
from math import pi
from math import sin
from math import sqrt
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.dynamics.disturbance import PiecewiseConstantDisturbance
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import passive_mask
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams
from robust_adaptive_control.nodes import conversions
from robust_adaptive_control.nodes import simulator_node
from robust_adaptive_control.nodes.params import plain
from robust_adaptive_control.nodes.simulator_config import DEFAULT_ARM_Q0
from robust_adaptive_control.nodes.simulator_config import SimulatorConfig
from robust_adaptive_control.nodes.simulator_node import SimulatorNode
from robust_adaptive_control.nodes.simulator_node import STATUS_QOS
from robust_adaptive_control.planning.kinematics import initial_configuration
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger
from support import processes
from support.sim_probe import connected
from support.sim_probe import make_pair
from support.sim_probe import MS
from support.sim_probe import Probe
import yaml

BAD = ((1.0,), (float('nan'), 1.0), (float('inf'), 0.0))  # wrong length, NaN, Inf


def arm_command(k):
    """Deterministic, varying torques (N m) for step k of the arm."""
    return (0.8 * sin(0.05 * k), -0.5 + 0.01 * k)


def joint_command(k):
    """Deterministic torque (N m) for step k of the joint, through a velocity reversal."""
    return (0.6 * cos(0.1 * k),)


def headless(plant, command, steps):
    """Integrate the plant class directly: stamp -> (q, qd, applied) for k = 0 .. steps."""
    out = {0: (plant.positions, plant.velocities, plant.applied)}
    for k in range(steps):
        plant.step(command(k))
        out[(k + 1) * MS] = (plant.positions, plant.velocities, plant.applied)
    return out


def assert_same_run(got, expected, tol=1e-12):
    assert list(got) == list(expected)
    for stamp, (q, qd, tau) in expected.items():
        gq, gqd, gtau = got[stamp]
        assert gq == pytest.approx(q, abs=tol, rel=0.0), stamp
        assert gqd == pytest.approx(qd, abs=tol, rel=0.0), stamp
        assert gtau == pytest.approx(tau, abs=tol, rel=0.0), stamp


def run_lockstep(executor, spin, probe, steps):
    spin(executor, lambda: len(probe.distinct()) >= steps + 1, 30.0, f'{steps + 1} states')
    # Give a wrong implementation the chance to publish more than it should.
    end = time.monotonic() + 0.3
    spin(executor, lambda: time.monotonic() > end, 5.0)
    return probe.distinct()


def test_default_initial_state_is_spec_1_6():
    # Independent derivation of theory 1.6 for the default arm: p0 = (0.2, 0) + (0.05, -0.05).
    l1 = l2 = l3 = 0.5
    px, py, q3 = 0.25, -0.05, pi / 2
    big_l = sqrt((l2 + l3 * cos(q3)) ** 2 + (l3 * sin(q3)) ** 2)
    beta = atan2(l3 * sin(q3), l2 + l3 * cos(q3))
    gam = acos((px * px + py * py - l1 * l1 - big_l * big_l) / (2.0 * l1 * big_l))
    q1 = atan2(py, px) - atan2(big_l * sin(gam), l1 + big_l * cos(gam))
    assert DEFAULT_ARM_Q0 == pytest.approx((q1, gam - beta, q3), abs=1e-15)
    assert DEFAULT_ARM_Q0 == pytest.approx(
        initial_configuration(default_arm(), (px, py)), abs=1e-15)
    assert Arm3(default_arm()).tip(*DEFAULT_ARM_Q0) == pytest.approx((px, py), abs=1e-15)


@pytest.mark.ros
def test_lockstep_arm_matches_the_plant_class(make_node, executor, spin):
    steps = 40
    sim, probe = make_pair(make_node, executor, spin, {'mode': 'lockstep'}, arm_command, steps)
    got = run_lockstep(executor, spin, probe, steps)
    expected = headless(ArmPlant(default_arm(), DEFAULT_ARM_Q0), arm_command, steps)
    assert_same_run(got, expected)
    assert all(tau[2] == 0.0 for _, _, tau in got.values())  # passive joint 3
    assert sim.accepted == steps and sim.rejected == 0


@pytest.mark.ros
def test_lockstep_joint_matches_the_plant_class(make_node, executor, spin):
    steps = 30
    overrides = {'mode': 'lockstep', 'model': 'joint', 'joint.initial_velocity': 0.05}
    sim, probe = make_pair(make_node, executor, spin, overrides, joint_command, steps)
    got = run_lockstep(executor, spin, probe, steps)
    expected = headless(JointPlant(SpaceJointParams(), 0.0, 0.05), joint_command, steps)
    assert_same_run(got, expected)


@pytest.mark.ros
def test_lockstep_disturbance_matches_the_plant_class(make_node, executor, spin):
    steps = 25
    overrides = {'mode': 'lockstep', 'disturbance.enabled': True, 'disturbance.d_max': 0.3,
                 'disturbance.seed': 7}
    _, probe = make_pair(make_node, executor, spin, overrides, arm_command, steps)
    got = run_lockstep(executor, spin, probe, steps)
    plant = ArmPlant(default_arm(), DEFAULT_ARM_Q0,
                     disturbance=PiecewiseConstantDisturbance(3, 0.3, 7))
    assert_same_run(got, headless(plant, arm_command, steps))
    undisturbed = headless(ArmPlant(default_arm(), DEFAULT_ARM_Q0), arm_command, steps)
    assert got[steps * MS][0] != pytest.approx(undisturbed[steps * MS][0], abs=1e-9)


@pytest.mark.ros
def test_lockstep_republishes_the_waiting_state(make_node, executor, spin):
    _, probe = make_pair(make_node, executor, spin,
                         {'mode': 'lockstep', 'lockstep.republish_period': 0.02})
    spin(executor, lambda: len(probe.states) >= 4, 10.0, 'the state re-published')
    assert {stamp for stamp, *_ in probe.states} == {0}
    assert len(set(probe.states)) == 1


@pytest.mark.ros
def test_lockstep_ignores_malformed_commands(make_node, executor, spin):
    sim, probe = make_pair(make_node, executor, spin,
                           {'mode': 'lockstep', 'lockstep.republish_period': 0.02})
    spin(executor, lambda: len(probe.states) >= 1, 10.0, 'state 0')
    probe.send((1.0, -0.5))
    spin(executor, lambda: 1 * MS in probe.distinct(), 10.0, 'state 1')
    # One at a time: the command queue keeps only the newest message (depth 1).
    for i, bad in enumerate(((1.0, 2.0, 3.0), (float('nan'), 0.0), (0.0, float('inf')), ())):
        probe.send(bad)
        spin(executor, lambda i=i: sim.rejected == i + 1, 10.0, f'rejection {i + 1}')
    count = len(probe.states)
    spin(executor, lambda: len(probe.states) >= count + 3, 10.0, 'still publishing')
    assert set(probe.distinct()) == {0, MS}  # nothing malformed advanced the simulation
    assert probe.states[-1][3] == (1.0, -0.5, 0.0)  # effort: the last valid command
    probe.send((0.25, 0.0))
    spin(executor, lambda: 2 * MS in probe.distinct(), 10.0, 'state 2')
    assert probe.distinct()[2 * MS][2] == (0.25, 0.0, 0.0)


@pytest.mark.ros
def test_lockstep_start_waits_for_the_subscribers(make_node, executor, spin):
    # The simulator alone: with nobody on joint_states it publishes nothing, not even state 0.
    sim = make_node(SimulatorNode, parameter_overrides=[
        Parameter('mode', value='lockstep'), Parameter('wait_for_subscribers', value=1),
        Parameter('subscriber_settle_time', value=0.3)])
    end = time.monotonic() + 0.5
    spin(executor, lambda: time.monotonic() > end, 5.0)
    assert not sim.ready
    assert sim.published == {'joint_states': 0, '/clock': 0, 'end_effector': 0}
    probe = make_node(Probe, limit=3)
    spin(executor, lambda: connected(sim, probe), 10.0, 'probe and simulator connected')
    probe.policy = arm_command
    spin(executor, lambda: len(probe.distinct()) >= 4 and len(probe.clocks) >= 4
         and len(probe.tips) >= 4, 20.0, 'states 0 .. 3 with their clock and tip')
    assert sim.ready
    assert list(probe.distinct()) == [0, MS, 2 * MS, 3 * MS]
    # /clock and end_effector went out once per state, the first ones included.
    assert [conversions.time_to_ns(msg.clock) for msg in probe.clocks] == [0, MS, 2 * MS, 3 * MS]
    assert len(probe.tips) == 4


@pytest.mark.ros
def test_realtime_start_waits_for_the_subscribers(make_node, executor, spin):
    sim = make_node(SimulatorNode, parameter_overrides=[
        Parameter('mode', value='realtime'), Parameter('wait_for_subscribers', value=1),
        Parameter('subscriber_settle_time', value=0.3), Parameter('busy_wait', value=0.0)])
    probe = make_node(Probe)
    sim.run(executor, until=lambda: len(probe.states) >= 100)
    # Every state from state 0 on reached the probe: the schedule started after the match.
    assert [stamp for stamp, *_ in probe.states][:100] == [k * MS for k in range(100)]


@pytest.mark.ros
def test_run_returns_while_still_waiting(make_node, executor):
    sim = make_node(SimulatorNode, parameter_overrides=[
        Parameter('mode', value='realtime'), Parameter('wait_for_subscribers', value=5)])
    end = time.monotonic() + 0.3
    sim.run(executor, until=lambda: time.monotonic() > end)
    assert not sim.ready and sim.step == 0 and sim.published['joint_states'] == 0


@pytest.mark.ros
def test_clock_period_publishes_clock_with_every_nth_state(make_node, executor, spin):
    steps = 12
    sim, probe = make_pair(make_node, executor, spin, {
        'mode': 'lockstep', 'clock_period': 0.005, 'wait_for_subscribers': 1,
        'subscriber_settle_time': 0.3}, arm_command, steps)
    run_lockstep(executor, spin, probe, steps)
    # round(0.005 s * 1000 Hz) = 5: the states of steps 0, 5 and 10.
    assert [conversions.time_to_ns(msg.clock) for msg in probe.clocks] == [0, 5 * MS, 10 * MS]
    assert sim.parameters.config.clock_steps == 5


@pytest.mark.ros
def test_summary_counts_every_published_message(make_node, executor, spin):
    steps = 10
    # A long re-publish period: no re-publication lands between the count and the check.
    sim, probe = make_pair(make_node, executor, spin, {
        'mode': 'lockstep', 'wait_for_subscribers': 1, 'subscriber_settle_time': 0.3,
        'lockstep.republish_period': 5.0}, arm_command, steps)
    run_lockstep(executor, spin, probe, steps)
    counts = dict(item.split('=', 1) for item in sim.summary().split())
    spin(executor, lambda: len(probe.states) >= int(counts['joint_states']), 10.0, 'all states')
    assert counts['steps'] == str(steps) and sim.step == steps
    assert sim.sim_time == pytest.approx(steps * 1e-3, abs=1e-15)
    # Every published message reached the probe: states (re-publications included), clock, tip.
    assert int(counts['joint_states']) == steps + 1 + int(counts['republished'])
    assert int(counts['joint_states']) == len(probe.states)
    assert counts['/clock'] == counts['end_effector'] == str(steps + 1)
    assert len(probe.clocks) == len(probe.tips) == steps + 1
    assert counts['commands_accepted'] == str(steps) and counts['commands_rejected'] == '0'
    assert {'overruns', 'period_error_p50_us', 'period_error_p99_us',
            'period_error_max_us'} <= set(counts)


def test_command_problem_sentences():
    names = ('joint1', 'joint2')
    assert simulator_node.command_problem((1.0, 2.0), names) is None
    assert simulator_node.command_problem((1.0, 2.0, 3.0), names) == (
        'effort_commands has 3 values; expected 2 (one per active joint: joint1, joint2)')
    assert simulator_node.command_problem((0.0, float('nan')), names) == (
        'effort_commands[1] (joint2) is nan; every effort must be a finite torque in N m')
    assert 'is -inf' in simulator_node.command_problem((float('-inf'), 0.0), names)


@pytest.mark.ros
@pytest.mark.parametrize('busy_wait', [0.001, 0.0])  # polling the whole period, or sleeping
def test_realtime_publishes_every_step_at_its_stamp(make_node, executor, spin, busy_wait,
                                                    cpu_load):
    # On a loaded machine (one CPU burner per CPU): periods may be missed, stamps never.
    sim, probe = make_pair(make_node, executor, spin,
                           {'mode': 'realtime', 'busy_wait': busy_wait})
    cpu_load.start()
    sim.run(executor, until=lambda: len(probe.states) >= 300)
    # Each step publishes joint_states, then /clock and end_effector: on a loaded machine the
    # last ones may still be on their way when the 300th state is in; wait for them.
    spin(executor, lambda: len(probe.tips) >= 300 and len(probe.clocks) >= 300, 10.0,
         'every end_effector and /clock message of the 300 steps')
    stamps = [stamp for stamp, *_ in probe.states]
    assert stamps[0] == 0
    assert all(b - a == MS for a, b in zip(stamps, stamps[1:], strict=False))
    clock = [conversions.time_to_ns(msg.clock) for msg in probe.clocks]
    assert clock == stamps[:len(clock)]
    arm = Arm3(default_arm())
    for tip, (stamp, q, _, _) in zip(probe.tips, probe.states, strict=False):
        got = conversions.point_stamped_values(tip)
        assert got[0] == stamp
        assert got[1:3] == pytest.approx(arm.tip(*q), abs=1e-15)
    assert probe.tips[0].header.frame_id == 'base_link'


@pytest.mark.ros
def test_realtime_stop_time_ends_the_run_and_re_sends_the_final_clock(make_node, executor,
                                                                      spin):
    # A run of 30 steps. After its end the simulator publishes no state, says 'ended' in its
    # status, and sends the final /clock again (a best-effort /clock reader may have lost it).
    sim, probe = make_pair(make_node, executor, spin, {'mode': 'realtime', 'stop_time': 0.03})

    def final_clocks():
        return [m for m in probe.clocks if conversions.time_to_ns(m.clock) == 30 * MS]

    # Three final /clock messages come 2 * END_CLOCK_PERIOD after the end; 30 s is the bound.
    deadline = time.monotonic() + 30.0
    sim.run(executor, until=lambda: len(final_clocks()) >= 3 or time.monotonic() > deadline)
    assert len(final_clocks()) >= 3, f'{len(final_clocks())} /clock messages at the end time'
    assert sim.ended and sim.step == 30
    stamps = [stamp for stamp, *_ in probe.states]
    assert stamps[-1] == 30 * MS and all(s <= 30 * MS for s in stamps)
    assert [conversions.time_to_ns(m.clock) for m in probe.clocks] == sorted(
        conversions.time_to_ns(m.clock) for m in probe.clocks)  # never back, never past the end
    sim.publish_status()
    spin(executor, lambda: probe.status and probe.status['ended'] == 'true', 10.0,
         "status 'ended'")
    assert probe.status['step'] == '30'
    # Each re-sent /clock is counted with the others.
    spin(executor, lambda: len(probe.clocks) >= sim.published['/clock'], 10.0, 'every /clock')
    assert sim.published['/clock'] == len(probe.clocks)


@pytest.mark.ros
def test_a_reset_after_the_end_stops_the_re_sent_final_clock(make_node, executor, spin):
    sim, probe = make_pair(make_node, executor, spin, {'mode': 'realtime', 'stop_time': 0.02})
    state = {'reset_at': None, 'clocks': None}
    deadline = time.monotonic() + 30.0

    def until():
        final = [m for m in probe.clocks if conversions.time_to_ns(m.clock) == 20 * MS]
        if state['reset_at'] is None and len(final) >= 2:
            sim._on_reset(Trigger.Request(), Trigger.Response())
            state['reset_at'], state['clocks'] = time.monotonic(), len(probe.clocks)
        late = state['reset_at'] is not None and time.monotonic() - state['reset_at'] > 0.5
        return late or time.monotonic() > deadline

    sim.run(executor, until=until)
    assert state['reset_at'] is not None, 'the run did not reach its end within 30 s'
    assert not sim.ended and sim.step == 0
    after = [conversions.time_to_ns(m.clock) for m in probe.clocks[state['clocks']:]]
    assert 20 * MS not in after, after  # five re-sends in 0.5 s had it gone on


@pytest.mark.ros
def test_status_says_not_ended_while_the_run_goes_on(make_node, executor, spin):
    sim, probe = make_pair(make_node, executor, spin, {'mode': 'lockstep'})
    sim.publish_status()
    spin(executor, lambda: probe.status is not None, 10.0, 'a status')
    assert probe.status['ended'] == 'false' and not sim.ended


def _fifo_permitted():
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, *before)
    return True


@pytest.mark.ros
def test_realtime_priority_is_applied_and_restored(make_node, executor, spin):
    sim, probe = make_pair(make_node, executor, spin, {
        'mode': 'realtime', 'realtime_priority': 10, 'busy_wait': 0.0003})
    policy = os.sched_getscheduler(0)
    seen = set()
    sim.run(executor, until=lambda: seen.add(os.sched_getscheduler(0)) or len(probe.states) > 50)
    # Without the privilege the node warns and keeps the normal scheduler: it still runs.
    assert seen == ({os.SCHED_FIFO} if _fifo_permitted() else {policy})
    assert os.sched_getscheduler(0) == policy
    stamps = [stamp for stamp, *_ in probe.states]
    assert stamps == list(range(0, stamps[-1] + 1, MS))


@pytest.mark.ros
def test_realtime_holds_the_last_valid_command_until_the_timeout(make_node, executor, spin):
    # Hold = round(command_timeout * rate) = 600 steps; the malformed commands arrive within
    # a few steps, far inside it, and must change nothing.
    sim, probe = make_pair(make_node, executor, spin,
                           {'mode': 'realtime', 'command_timeout': 0.6,
                            'timeout_policy': 'zero'})
    valid = (0.3, -0.2)
    hold = 600
    marks = {}

    def until():
        if not probe.sent and probe.states:
            probe.send(valid)
        if 'first' not in marks:
            applied = [s for s, _, _, tau in probe.states if tau == valid + (0.0,)]
            if applied:
                marks['first'] = applied[0]
        # One malformed command per rejection (the command queue keeps only the newest).
        if 'first' in marks and sim.rejected < 3 and probe.sent == sim.rejected + 1:
            probe.send(BAD[sim.rejected])
        if sim.rejected == 3 and 'rejected_at' not in marks:
            marks['rejected_at'] = probe.states[-1][0]
        return 'first' in marks and probe.states[-1][0] > marks['first'] + (hold + 50) * MS

    sim.run(executor, until=until)
    first = marks['first'] // MS
    assert marks['rejected_at'] // MS < first + hold
    for stamp, _, _, tau in probe.states:
        k = stamp // MS
        if k >= first:
            expected = valid + (0.0,) if k < first + hold else (0.0, 0.0, 0.0)
            assert tau == expected, k
    assert sim.accepted == 1 and sim.rejected == 3


@pytest.mark.ros
def test_invalid_settings_are_refused_through_the_parameter_service(make_node, executor,
                                                                    spin):
    sim, _ = make_pair(make_node, executor, spin, {'mode': 'lockstep'})
    client = AsyncParameterClient(make_node(Node, 'param_client'), 'simulator')
    spin(executor, client.services_are_ready, 10.0, 'simulator parameter services')

    def set_one(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        spin(executor, future.done, 10.0, f'answer to setting {name}')
        return future.result().results[0]

    assert 'read-only' in set_one('model', 'joint').reason
    assert 'read-only' in set_one('rate', 0.0).reason
    refused = set_one('arm.initial_positions', [0.0, 0.0])
    assert not refused.successful
    assert refused.reason == 'initial positions needs 3 values (got 2)'
    assert 'out of range' in set_one('command_timeout', 0.0).reason
    assert sim.get_parameter('command_timeout').value == 0.02
    assert set_one('command_timeout', 0.25).successful
    assert sim.parameters.config.hold_steps == 250


@pytest.mark.parametrize(('overrides', 'match'), [
    ({'model': 'crane'}, "model must be one of arm, joint (got 'crane')"),
    ({'mode': 'fast'}, "mode must be one of realtime, lockstep (got 'fast')"),
    # kappa = m3 lc3 l3 / (I3 + m3 lc3^2) = 1 for I3 = m3 lc3 (l3 - lc3) = 0.03125 kg m^2.
    ({'arm.inertias': [0.02, 0.02, 0.03125]}, 'centre of percussion'),
    ({'arm.passive_joints': [True, True, True]}, 'at least one joint must be active'),
    ({'arm.passive_joints': [4]}, 'arm.passive_joints names joint 4; joints are 1..3'),
    ({'arm.passive_joints': [True, False]}, 'arm.passive_joints has 2 flags'),
    ({'arm.joint_names': ['a', 'a', 'b']}, 'must be non-empty and unique'),
    ({'arm.masses': [1.0, -0.8, 0.5]}, 'link 2 mass must be positive'),
    ({'joint.initial_position': float('nan'), 'model': 'joint'}, 'must be a finite number'),
    ({'joint.beta': 0.0, 'model': 'joint'}, 'beta (1/inertia) must be positive'),
])
def test_invalid_configurations_fail_at_start_up(make_node, overrides, match):
    with pytest.raises(ValueError) as err:
        make_node(SimulatorNode, parameter_overrides=[
            Parameter(name, value=value) for name, value in overrides.items()])
    assert match in str(err.value)


def test_out_of_range_rate_fails_at_start_up(make_node):
    with pytest.raises(InvalidParameterValueException):
        make_node(SimulatorNode, parameter_overrides=[Parameter('rate', value=0.0)])


def test_configuration_helpers():
    assert passive_mask([3], 3) == (False, False, True)
    assert passive_mask((False, True, False), 3) == (False, True, False)
    with pytest.raises(ValueError, match='bool mask or a list of joint numbers'):
        passive_mask(['3'], 3)
    assert passive_mask([], 3) == (False, False, False)  # no passive joint numbers
    with pytest.raises(ValueError, match='names joint 4; joints are 1..3'):
        passive_mask([1, 4], 3)
    with pytest.raises(ValueError, match='has 2 flags'):
        passive_mask([True, False], 3)
    values = {row.name: row.default for row in simulator_node.parameter_table()}
    config = SimulatorConfig.from_parameters(values)
    assert config.dt == 1e-3 and config.hold_steps == 20 and config.d_max is None
    assert config.physics == default_arm()


@pytest.mark.ros
def test_passive_joints_given_by_number(make_node, executor, spin):
    sim, probe = make_pair(make_node, executor, spin,
                           {'mode': 'lockstep', 'arm.passive_joints': [2]})
    spin(executor, lambda: probe.status is not None and probe.states, 10.0, 'status')
    assert probe.status['active_joints'] == 'joint1,joint3'
    assert probe.status['passive_joints'] == 'joint2'
    probe.send((0.5, 0.7))
    spin(executor, lambda: MS in probe.distinct(), 10.0, 'state 1')
    assert probe.distinct()[MS][2] == (0.5, 0.0, 0.7)


@pytest.mark.ros
def test_reset_restores_the_initial_state(make_node, executor, spin):
    steps = 5
    sim, probe = make_pair(make_node, executor, spin, {'mode': 'lockstep'}, arm_command, 100)
    spin(executor, lambda: len(probe.distinct()) > steps, 10.0, f'{steps + 1} states')
    probe.limit = probe.sent  # stop answering while the reset is under way
    new_q0 = [0.1, 0.2, 0.3]
    (result,) = sim.set_parameters([Parameter('arm.initial_positions', value=new_q0)])
    assert result.successful
    client = make_node(Node, 'reset_client').create_client(Trigger, 'simulator/reset')
    spin(executor, client.service_is_ready, 10.0, 'reset service')
    future = client.call_async(Trigger.Request())
    spin(executor, future.done, 10.0, 'reset answer')
    assert future.result().success
    spin(executor, lambda: probe.states[-1][0] == 0, 10.0, 'state 0 again')
    assert probe.states[-1][1:] == (tuple(new_q0), (0.0,) * 3, (0.0,) * 3)
    start = len(probe.states)
    probe.limit = probe.sent + 1
    spin(executor, lambda: any(s == MS for s, *_ in probe.states[start:]), 10.0, 'state 1')
    plant = ArmPlant(default_arm(), new_q0)
    plant.step(arm_command(0))
    (q1,) = [q for s, q, _, _ in probe.states[start:] if s == MS][:1]
    assert q1 == pytest.approx(plant.positions, abs=1e-12)


@pytest.mark.ros
def test_status_reports_mode_counts_and_joints(make_node, executor, spin):
    sim, probe = make_pair(make_node, executor, spin, {'mode': 'lockstep'})
    probe.send((1.0,))
    spin(executor, lambda: sim.rejected == 1, 10.0, 'one rejection')
    sim.publish_status()
    spin(executor, lambda: probe.status and probe.status['commands_rejected'] == '1', 10.0,
         'status with the rejection')
    status = probe.status
    assert (status['model'], status['mode'], status['rate']) == ('arm', 'lockstep', '1000')
    assert (status['active_joints'], status['passive_joints']) == ('joint1,joint2', 'joint3')
    assert status['failed_joints'] == '' and status['step'] == '0'
    assert status['level'] == DiagnosticStatus.OK


def _start(*ros_args):
    return subprocess.Popen(
        [sys.executable, '-m', 'robust_adaptive_control.nodes.simulator_node', '--ros-args',
         *ros_args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ))


@pytest.mark.ros
@pytest.mark.parametrize(('mode', 'sig'), [('lockstep', signal.SIGTERM),
                                           ('realtime', signal.SIGINT)])
def test_process_runs_and_shuts_down_cleanly(make_node, executor, spin, mode, sig):
    probe = make_node(Probe)
    child = _start('-p', f'mode:={mode}')
    try:
        spin(executor, lambda: len(probe.states) >= 3, 30.0, f'states from the {mode} process')
        child.send_signal(sig)
        _, err = child.communicate(timeout=15.0)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    assert child.returncode == 0, err
    assert 'Traceback' not in err
    assert 'final counts: steps=' in err  # the counters, logged when the run ends


@pytest.mark.ros
def test_process_refuses_bad_parameters():
    child = _start('-p', 'model:=crane')
    _, err = processes.finish(child, 30.0)
    assert child.returncode == 1
    assert "model must be one of arm, joint (got 'crane')" in err


def test_config_file_lists_every_parameter_with_its_default():
    path = Path(__file__).resolve().parents[1] / 'config' / 'simulator.yaml'
    in_file = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    defaults = {row.name: row.default for row in simulator_node.parameter_table()}
    assert set(in_file) == set(defaults)
    for name, default in defaults.items():
        assert plain(in_file[name]) == plain(default), name


# ---- actuator failures -------------------------------------------------------------

FULLY_ACTUATED = {'mode': 'lockstep', 'arm.passive_joints': [False, False, False]}


def arm3_command(k):
    """Deterministic torques (N m) for the three joints of the fully actuated arm."""
    return (0.8 * sin(0.05 * k), -0.5 + 0.01 * k, 0.3 * cos(0.07 * k))


def call_trigger(make_node, executor, spin, service):
    client = make_node(Node, f'client_{service.replace("/", "_")}').create_client(Trigger,
                                                                                   service)
    spin(executor, client.service_is_ready, 10.0, f'{service} service')
    future = client.call_async(Trigger.Request())
    spin(executor, future.done, 10.0, f'{service} answer')
    return future.result()


@pytest.mark.ros
def test_scheduled_failure_matches_the_plant_class(make_node, executor, spin):
    steps, k_fail = 25, 10
    overrides = {**FULLY_ACTUATED, 'failure.joint': 'joint3', 'failure.time': 0.010}
    sim, probe = make_pair(make_node, executor, spin, overrides, arm3_command, steps)
    got = run_lockstep(executor, spin, probe, steps)
    plant = ArmPlant(default_arm().with_passive((False, False, False)), DEFAULT_ARM_Q0)
    expected = {0: (plant.positions, plant.velocities, plant.applied)}
    for k in range(steps):
        if k == k_fail:
            plant.fail_joint(2)
        plant.step(arm3_command(k))
        expected[(k + 1) * MS] = (plant.positions, plant.velocities, plant.applied)
    assert_same_run(got, expected)
    # Joint 3 got its command up to the step before the failure, nothing from then on.
    assert got[k_fail * MS][2][2] == arm3_command(k_fail - 1)[2] != 0.0
    assert all(tau[2] == 0.0 for stamp, (_, _, tau) in got.items() if stamp > k_fail * MS)
    assert all(tau[:2] == arm3_command(stamp // MS - 1)[:2]
               for stamp, (_, _, tau) in got.items() if stamp > 0)
    spin(executor, lambda: probe.status and probe.status['failed_joints'] == 'joint3', 10.0,
         'status naming the failed joint')
    status = probe.status
    assert status['active_joints'] == 'joint1,joint2' and status['passive_joints'] == ''
    assert status['failure_times'] == 'joint3=0.010000000'
    assert status['scheduled_failure'] == ''  # done
    assert status['level'] == DiagnosticStatus.WARN


@pytest.mark.ros
def test_failure_is_published_at_once_and_before_the_state(make_node, executor, spin):
    # The status goes out when the joint fails, not with the next 1 s status: a listener knows
    # of the failure before the state whose step first applies no torque.
    overrides = {**FULLY_ACTUATED, 'failure.joint': 'joint2', 'failure.time': 0.003}
    _, probe = make_pair(make_node, executor, spin, overrides, arm3_command, 6)
    seen = []
    original = probe._on_status

    def on_status(msg):
        original(msg)
        seen.append((probe.status['failed_joints'], len(probe.distinct())))

    probe._on_status = on_status
    probe.create_subscription(DiagnosticStatus, 'simulator/status', on_status, STATUS_QOS)
    run_lockstep(executor, spin, probe, 6)
    assert any(failed == 'joint2' and count <= 5 for failed, count in seen), seen


@pytest.mark.ros
def test_fail_and_restore_services(make_node, executor, spin):
    sim, probe = make_pair(make_node, executor, spin, FULLY_ACTUATED, arm3_command, 3)
    run_lockstep(executor, spin, probe, 3)
    answer = call_trigger(make_node, executor, spin, 'simulator/fail_joint/joint1')
    assert answer.success, answer.message
    assert answer.message.startswith('joint1: actuator failed at t = 0.003 s')
    again = call_trigger(make_node, executor, spin, 'simulator/fail_joint/joint1')
    assert not again.success and again.message == 'joint1 has already failed (at t = 0.003 s)'
    spin(executor, lambda: probe.status['failed_joints'] == 'joint1', 10.0, 'status')
    probe.answer_by_hand(3, arm3_command(3), limit=6)
    got = run_lockstep(executor, spin, probe, 6)
    assert [got[k * MS][2][0] for k in range(1, 7)] == [arm3_command(k)[0] for k in range(3)] + [
        0.0, 0.0, 0.0]
    restored = call_trigger(make_node, executor, spin, 'simulator/restore_joint/joint1')
    assert restored.success and restored.message == 'joint1: actuator restored at t = 0.006 s'
    nothing = call_trigger(make_node, executor, spin, 'simulator/restore_joint/joint1')
    assert not nothing.success and nothing.message == 'joint1 works; there is nothing to restore'
    spin(executor, lambda: probe.status['failed_joints'] == '', 10.0, 'status after restore')
    assert probe.status['level'] == DiagnosticStatus.OK
    probe.answer_by_hand(6, arm3_command(6), limit=7)
    got = run_lockstep(executor, spin, probe, 7)
    assert got[7 * MS][2] == arm3_command(6)
    # A passive joint has no failure services; the joint model has none at all.
    names = {name for name, _ in sim.get_service_names_and_types_by_node('simulator', '/')}
    assert {f'/simulator/{kind}_joint/joint{i}' for kind in ('fail', 'restore')
            for i in (1, 2, 3)} <= names


@pytest.mark.ros
def test_reset_restores_actuators_and_rearms_the_schedule(make_node, executor, spin):
    overrides = {**FULLY_ACTUATED, 'failure.joint': 'joint1', 'failure.time': 0.002}
    sim, probe = make_pair(make_node, executor, spin, overrides, arm3_command, 4)
    run_lockstep(executor, spin, probe, 4)
    assert sim._plant.failed == {0}
    assert call_trigger(make_node, executor, spin, 'simulator/reset').success
    assert sim._plant.failed == set()
    spin(executor, lambda: probe.status['failed_joints'] == '', 10.0, 'status after reset')
    start = len(probe.states)
    probe.sent = 0
    probe.answer_by_hand(0, arm3_command(0), limit=4)
    spin(executor, lambda: any(s == 4 * MS for s, *_ in probe.states[start:]), 10.0,
         'four states after the reset')
    after = {s: tau for s, _, _, tau in probe.states[start:]}
    assert after[2 * MS][0] != 0.0 and after[3 * MS][0] == 0.0  # failed again at step 2


@pytest.mark.ros
def test_failure_schedule_set_at_run_time(make_node, executor, spin):
    sim, probe = make_pair(make_node, executor, spin, FULLY_ACTUATED, arm3_command, 3)
    run_lockstep(executor, spin, probe, 3)
    client = AsyncParameterClient(make_node(Node, 'param_client'), 'simulator')
    spin(executor, client.services_are_ready, 10.0, 'simulator parameter services')

    def set_values(**values):
        future = client.set_parameters([Parameter(name.replace('_', '.', 1), value=value)
                                        for name, value in values.items()])
        spin(executor, future.done, 10.0, 'answer')
        return future.result().results

    (refused,) = set_values(failure_joint='elbow')
    assert not refused.successful
    assert refused.reason == ("failure.joint 'elbow' is not a joint of arm.joint_names "
                              '(joint1, joint2, joint3)')
    # A time already passed: the actuator fails at once, before the step from state 3.
    assert all(r.successful for r in set_values(failure_time=0.001, failure_joint='joint2'))
    assert sim._plant.failed == {1}
    probe.answer_by_hand(3, arm3_command(3), limit=5)
    got = run_lockstep(executor, spin, probe, 5)
    assert got[4 * MS][2][1] == 0.0 and got[3 * MS][2][1] == arm3_command(2)[1]


@pytest.mark.parametrize(('overrides', 'match'), [
    ({'failure.joint': 'joint3'}, "failure.joint 'joint3' is passive"),
    ({'failure.joint': 'joint9'}, "failure.joint 'joint9' is not a joint of arm.joint_names"),
    ({'failure.joint': 'joint1', 'model': 'joint'}, 'actuator failures exist only for the arm'),
])
def test_invalid_failure_settings_fail_at_start_up(make_node, overrides, match):
    with pytest.raises(ValueError) as err:
        make_node(SimulatorNode, parameter_overrides=[
            Parameter(name, value=value) for name, value in overrides.items()])
    assert match in str(err.value)


@pytest.mark.ros
def test_lockstep_tells_a_late_clock_subscriber_the_current_time(make_node, executor, spin):
    # The loop waits (nobody answers state 3); a node that subscribes to /clock only now (its
    # match came late) must still learn t = 3 ms, or a node on sim time waits forever with it.
    sim, probe = make_pair(make_node, executor, spin,
                           {'mode': 'lockstep', 'lockstep.republish_period': 0.02},
                           arm_command, 3)
    run_lockstep(executor, spin, probe, 3)
    published = sim.published['/clock']
    late = make_node(Node, 'late_clock')
    got = []
    late.create_subscription(Clock, '/clock', got.append, 10)
    spin(executor, lambda: got, 10.0, 'a /clock message for the late subscriber')
    assert conversions.time_to_ns(got[-1].clock) == 3 * MS
    assert sim.published['/clock'] == published + 1  # once, not with every re-published state
    end = time.monotonic() + 0.2
    spin(executor, lambda: time.monotonic() > end, 5.0)
    assert sim.published['/clock'] == published + 1


@pytest.mark.ros
def test_lockstep_steps_only_on_the_answer_to_its_own_state(make_node, executor, spin):
    # The tag (layout label answers_ns:<stamp>) names the state a command answers: answers to
    # another state, or safety zeros that answer none, must not advance the simulation.
    sim, probe = make_pair(make_node, executor, spin, {'mode': 'lockstep'})
    spin(executor, lambda: probe.states, 10.0, 'state 0')
    # One at a time: the command reader keeps only the newest.
    probe.send((1.0, 1.0), answers=5 * MS)  # a state not published yet
    spin(executor, lambda: sim.ignored == 1, 10.0, 'the answer to state 5 ignored')
    probe.send((1.0, 1.0), answers='none')  # a watchdog zero
    spin(executor, lambda: sim.ignored == 2, 10.0, 'the zero that answers no state ignored')
    assert set(probe.distinct()) == {0} and sim.stale_answers == 1
    probe.send((0.5, -0.5), answers=0)
    spin(executor, lambda: MS in probe.distinct(), 10.0, 'state 1')
    assert probe.distinct()[MS][2] == (0.5, -0.5, 0.0)
    probe.send((2.0, 2.0), answers=0)  # a late second answer to state 0
    spin(executor, lambda: sim.ignored == 3, 10.0, 'the second answer to state 0 ignored')
    probe.send((0.1, 0.2), answers=MS)
    spin(executor, lambda: 2 * MS in probe.distinct(), 10.0, 'state 2')
    assert probe.distinct()[2 * MS][2] == (0.1, 0.2, 0.0)
    assert sim.stale_answers == 2 and sim.accepted == 2 and sim.ignored == 3


@pytest.mark.ros
def test_realtime_brakes_after_the_timeout_and_measures_the_loop(make_node, executor, spin,
                                                                 cpu_load):
    # Answers tagged with their state: each one is on time when it answers the state its step
    # starts from. Then the probe goes quiet: after command_timeout (20 steps from the state
    # the last answer was for) the brake applies -timeout_brake_gain q' on joints 1 and 2.
    sim, probe = make_pair(make_node, executor, spin, {
        'mode': 'realtime', 'arm.initial_velocities': [1.0, -0.5, 0.0],
        'timeout_brake_gain': 3.0})
    cpu_load.start()  # a loaded machine: answers come late, the counts must still add up
    answered = set()

    def until():
        if probe.states:
            stamp = probe.states[-1][0]
            if stamp not in answered and len(answered) < 100:
                answered.add(stamp)
                probe.send((0.0, 0.0), answers=stamp)
        return len(answered) >= 100 and probe.states[-1][0] > max(answered) + 200 * MS

    sim.run(executor, until=until)
    last = max(answered) // MS
    states = {stamp // MS: (qd, tau) for stamp, _, qd, tau in probe.states}
    # Effort of state k is the torque applied over step k-1 -> k, from the rates of state k-1.
    brake = [k for k in states if k - 1 >= last + 20 and k - 1 in states]
    assert len(brake) > 100
    for k in brake:
        qd_prev = states[k - 1][0]
        assert states[k][1] == pytest.approx((-3.0 * qd_prev[0], -3.0 * qd_prev[1], 0.0),
                                             abs=1e-12)
    loop = sim.loop
    assert loop.steps >= 100 + 20 and loop.brake_steps > 100
    assert loop.on_time + loop.late + loop.brake_steps == loop.steps
    assert loop.latency.count == sim.accepted  # every answer was matched to its state
    assert loop.latency.percentile(50.0) > 0.0
    figures = dict(part.split('=') for part in sim.summary().split())
    assert int(figures['loop_steps']) == loop.steps
    assert int(figures['brake_steps']) == loop.brake_steps
