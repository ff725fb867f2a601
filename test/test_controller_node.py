"""Tests of the controller node over real DDS: one command per stamp, safety rules, parameters."""

import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from numpy.testing import assert_allclose
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.control.registry import make_law
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.nodes import conversions
from robust_adaptive_control.nodes.controller_config import build_setup
from robust_adaptive_control.nodes.controller_config import resolve_model
from robust_adaptive_control.nodes.controller_config import TABLE
from robust_adaptive_control.nodes.controller_node import ControllerNode
from robust_adaptive_control.nodes.controller_node import REFERENCE_QOS
from robust_adaptive_control.nodes.controller_node import STATUS_QOS
from robust_adaptive_control.nodes.qos import STATE_QOS
from robust_adaptive_control.nodes.reference_conversions import ARM_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import JOINT_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import window_to_trajectory
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.reference_stream import ReferenceBuffer
from robust_adaptive_control.planning.reference_stream import sample_window
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

ROOT = Path(__file__).resolve().parents[1]
ARM_NAMES = ['joint1', 'joint2', 'joint3']
Q0 = (-2.580140987918031, 2.105483561205754, 1.5707963267948966)
CIRCLE = CircleParams()
SINE = SineParams()
DEFAULTS = {spec.name: spec.default for spec in TABLE}


def circle_window(t_start=0.0, horizon=1.0):
    return sample_window(lambda t: circle_reference(CIRCLE, t), t_start, horizon, 0.01)


def sine_window(t_start=0.0, horizon=1.0):
    return sample_window(lambda t: sine_reference(SINE, t), t_start, horizon, 0.01)


def arm_state(k):
    """Return a state near the start configuration that changes with the step k."""
    return (tuple(q + 1e-3 * k for q in Q0), (0.1, -0.2 + 0.01 * k, 0.3))


def stamp_seconds(k):
    return (k * 1_000_000) * 1e-9  # what the node computes from sec = 0, nanosec = k ms


class Probe(Node):
    """Publishes states and references; records commands, controller states, diagnostics."""

    def __init__(self, **kwargs):
        super().__init__('probe', **kwargs)
        self.state_pub = self.create_publisher(JointState, 'joint_states', STATE_QOS)
        self.reference_pub = self.create_publisher(JointTrajectory, 'reference', REFERENCE_QOS)
        self.commands = []
        self.tags = []  # the stamp (ns) each command answers (conversions.command_answers)
        self.states = []
        self.diagnostics = []
        self.create_subscription(Float64MultiArray, 'effort_commands', self._on_command,
                                 STATE_QOS)
        self.create_subscription(JointState, 'controller/state', self.states.append, STATE_QOS)
        self.create_subscription(DiagnosticArray, 'diagnostics', self.diagnostics.append, 10)

    def _on_command(self, msg):
        self.commands.append(tuple(msg.data))
        self.tags.append(conversions.command_answers(msg))

    def state(self, k, q, qd, names=ARM_NAMES, effort=()):
        msg = JointState(name=list(names), position=list(q), velocity=list(qd),
                         effort=list(effort))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        self.state_pub.publish(msg)
        return msg

    def state_at(self, k):
        """Return the controller state message stamped with step k, or None."""
        for msg in reversed(self.states):
            if msg.header.stamp.nanosec == k * 1_000_000:
                return msg
        return None


class Rig:
    """A controller and a probe on one executor, matched both ways."""

    def __init__(self, make_node, executor, spin, rclpy_context, **params):
        # No stale-state zeros in the middle of a test unless the test asks for them.
        params.setdefault('state_timeout', 60.0)
        # The rig jumps between arbitrary steps: no late or stall handling unless asked for.
        params.setdefault('late__missed', 1000000)
        params.setdefault('late__stall_gap', 3600.0)
        overrides = [Parameter(k.replace('__', '.'), value=v) for k, v in params.items()]
        self.controller = make_node(ControllerNode, parameter_overrides=overrides)
        self.probe = make_node(Probe)
        self.executor = executor
        self.spin = spin
        c, p = self.controller, self.probe
        spin(executor, lambda: (c._command_pub.get_subscription_count() > 0
                                and p.state_pub.get_subscription_count() > 0
                                and p.reference_pub.get_subscription_count() > 0
                                and c._state_pub.get_subscription_count() > 0),
             message='controller and probe never matched')

    def reference(self, window, names=ARM_REFERENCE_NAMES):
        self.probe.reference_pub.publish(window_to_trajectory(window, names))
        buffer = self.controller._buffer
        end = window.times[-1]
        self.spin(self.executor, lambda: buffer.span is not None and buffer.span[1] == end,
                  message='the controller never buffered the reference')

    def answer(self, k, q, qd, names=ARM_NAMES, effort=()):
        """Publish the state of step k (resending like a lockstep simulator) until answered."""
        count = len(self.probe.commands)
        deadline = time.monotonic() + 10.0
        while len(self.probe.commands) == count:
            self.probe.state(k, q, qd, names, effort)
            resend = time.monotonic() + 0.2
            while len(self.probe.commands) == count and time.monotonic() < resend:
                self.executor.spin_once(timeout_sec=0.01)
            assert time.monotonic() < deadline, f'state {k} was never answered'
        return self.probe.commands[-1]

    def state_at(self, k):
        """Spin until the controller state of step k has arrived; return it."""
        self.spin(self.executor, lambda: self.probe.state_at(k) is not None,
                  message=f'no controller state for step {k}')
        return self.probe.state_at(k)

    def signals_at(self, k):
        msg = self.state_at(k)
        return dict(zip(msg.name, msg.position, strict=True))

    def call(self, client, request):
        future = client.call_async(request)
        self.spin(self.executor, future.done, message='service call timed out')
        return future.result()

    def set_parameters(self, **values):
        client = AsyncParameterClient(self.probe, 'controller')
        assert client.wait_for_services(timeout_sec=10.0)
        future = client.set_parameters(
            [Parameter(k.replace('__', '.'), value=v) for k, v in values.items()])
        self.spin(self.executor, future.done, message='set_parameters timed out')
        return future.result().results


@pytest.fixture
def rig(make_node, executor, spin, rclpy_context):
    return lambda **params: Rig(make_node, executor, spin, rclpy_context, **params)


def arm_mirror(**gains):
    """Build the core law that the default arm controller must reproduce step by step."""
    return make_law('cartesian', 'arm', nominal=nominal_arm('default'),
                    gains=CartesianGains(torque_limit=(50.0, 50.0), **gains), dt=1e-3)


def buffered(window, dimension):
    buffer = ReferenceBuffer(dimension)
    buffer.merge(window)
    return buffer


def test_one_command_per_stamp_computed_from_that_state(rig):
    r = rig()
    r.reference(circle_window())
    mirror = arm_mirror()
    reference = buffered(circle_window(), 2).evaluate
    for k in range(3):
        q, qd = arm_state(k)
        command = r.answer(k, q, qd)
        want = mirror.step(stamp_seconds(k), q, qd, reference)
        assert_allclose(command, want.command, rtol=0.0, atol=1e-12)
        msg = r.state_at(k)
        assert tuple(msg.name) == mirror.signal_names
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, k * 1_000_000)
        assert_allclose(msg.position, want.values, rtol=0.0, atol=1e-12)
    # Re-published stamps (a lockstep simulator waiting) get no second answer: the commands
    # seen before the answer to stamp 3 are exactly one per stamp.
    for _ in range(3):
        r.probe.state(2, *arm_state(2))
    r.answer(3, *arm_state(3))
    r.state_at(3)
    assert len(r.probe.commands) == 4
    assert len(r.probe.states) == 4


def test_state_waits_for_a_covering_reference(rig, spin):
    r = rig()
    r.reference(circle_window(0.0, 0.5))
    q, qd = arm_state(0)
    r.probe.state(700, q, qd)  # t = 0.7 s: beyond the buffered 0 .. 0.5 s
    spin(r.executor, lambda: r.controller._pending is not None, message='state not received')
    assert r.probe.commands == []
    r.probe.reference_pub.publish(window_to_trajectory(circle_window(0.5, 1.0),
                                                       ARM_REFERENCE_NAMES))
    spin(r.executor, lambda: len(r.probe.commands) == 1, message='pending state not answered')
    reference = buffered(circle_window(0.0, 1.5), 2).evaluate
    want = arm_mirror().step(stamp_seconds(700), q, qd, reference)
    assert_allclose(r.probe.commands[0], want.command, rtol=0.0, atol=1e-12)


def test_reference_timeout_holds_the_nearest_point(rig):
    r = rig(reference_timeout=0.0)
    q, qd = arm_state(0)
    assert r.answer(0, q, qd) == (0.0, 0.0)  # no reference at all: zero effort
    window = circle_window(0.0, 0.5)
    r.reference(window)
    command = r.answer(800, q, qd)
    held = (window.positions[-1], (0.0, 0.0), (0.0, 0.0))
    want = arm_mirror().step(stamp_seconds(800), q, qd, lambda t: held)
    assert_allclose(command, want.command, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize(('names', 'position', 'velocity'), [
    (ARM_NAMES, [math.nan, 2.1, 1.57], [0.0, 0.0, 0.0]),
    (ARM_NAMES, [-2.58, 2.1, 1.57], [0.0, math.inf, 0.0]),
    (ARM_NAMES, [-2.58, 2.1, 1.57], [0.0, 0.0]),
    (ARM_NAMES, [-2.58, 2.1], [0.0, 0.0, 0.0]),
    (['joint1', 'joint2', 'elbow'], [-2.58, 2.1, 1.57], [0.0, 0.0, 0.0]),
    (['joint1', 'joint2'], [-2.58, 2.1], [0.0, 0.0]),
])
def test_malformed_states_get_zero_effort_and_the_node_lives_on(rig, spin, names, position,
                                                                velocity):
    r = rig()
    r.reference(circle_window())
    assert r.answer(0, position, velocity, names) == (0.0, 0.0)
    spin(r.executor, lambda: any(d.status[0].message.startswith('rejected')
                                 for d in r.probe.diagnostics),
         message='diagnostics never reported the rejected state')
    command = r.answer(1, *arm_state(1))
    assert command != (0.0, 0.0)


def test_singular_configuration_is_clipped_and_reported(rig, spin):
    # q2 = 0 stretches links 1 and 2: det(Dhat_a Dhat_a^T) = 0 < eps_d, the guard clips the
    # torques to singular_torque_limit.
    r = rig(singular_torque_limit=4.0)
    r.reference(circle_window())
    command = r.answer(0, (0.3, 0.0, 1.0), (0.0, 0.0, 0.0))
    assert max(abs(x) for x in command) == pytest.approx(4.0)
    signals = r.signals_at(0)
    assert signals['singular'] == 1.0 and signals['saturated'] == 1.0
    spin(r.executor, lambda: any(d.status[0].message.startswith('ok, singular')
                                 for d in r.probe.diagnostics),
         message='diagnostics never reported the singular steps')
    status = next(d.status[0] for d in r.probe.diagnostics
                  if d.status[0].message.startswith('ok, singular'))
    values = {kv.key: kv.value for kv in status.values}
    assert float(values['singular_share']) == 1.0
    assert float(values['saturation_share']) == 1.0
    assert float(values['rate_achieved']) > 0.0
    assert status.hardware_id == 'cartesian/arm'


def test_joint_names_in_another_order_are_accepted(rig):
    r = rig()
    r.reference(circle_window())
    q, qd = arm_state(0)
    order = (2, 0, 1)
    command = r.answer(0, [q[i] for i in order], [qd[i] for i in order],
                       [ARM_NAMES[i] for i in order])
    want = arm_mirror().step(0.0, q, qd, buffered(circle_window(), 2).evaluate)
    assert_allclose(command, want.command, rtol=0.0, atol=1e-12)


def test_stale_states_stop_the_commands(rig, spin):
    r = rig(state_timeout=0.05)
    r.reference(circle_window())
    assert r.answer(0, *arm_state(0)) != (0.0, 0.0)
    spin(r.executor, lambda: len(r.probe.commands) >= 3, message='no zero effort while stale')
    assert set(r.probe.commands[1:]) == {(0.0, 0.0)}
    spin(r.executor, lambda: any(d.status[0].message.startswith('stale')
                                 for d in r.probe.diagnostics),
         message='diagnostics never reported the stale state')
    values = {kv.key: kv.value for kv in r.probe.diagnostics[-1].status[0].values}
    # The late-state counters; no clock shift from two states read by hand.
    assert (values['clock_shifts'], values['clock_shift_ms']) == ('0', '0.000')
    assert {'late_states', 'stale_states', 'stalls', 'state_age_max_ms'} <= set(values)
    assert r.controller.totals()['clock_shifts'] == 0
    # A fresh state is answered again (its command is computed by the law: see ~/state).
    r.probe.state(1, *arm_state(1))
    signals = r.signals_at(1)
    assert signals['tau_raw_0'] != 0.0


def test_bad_parameter_values_are_refused_with_their_reason(rig):
    r = rig()
    cases = [
        ({'cartesian__k': [0.0, 10.0]}, 'K[0] must be positive'),
        ({'cartesian__gamma': [2.0, 2.0, 2.0]}, 'Gamma needs 5 values'),
        ({'cartesian__sigma': -1.0}, 'out of range'),
        ({'cartesian__eps': 0.0}, 'eps must be positive'),
        ({'arm__torque_limit': [5.0]}, 'one value per active joint'),
        ({'mrac__q': [40.0, -1.0]}, 'positive definite'),
        ({'mrac__gamma': [1.5, 0.0, 1.5]}, 'gamma[1] must be positive'),
        ({'mrac__f_max': 20.0}, 'F_max (20 N m) exceeds the torque limit (10 N m)'),
        ({'law': 'mrac'}, 'read-only'),
        ({'cartesian__sigma': 1}, 'Wrong parameter type'),
        # Unstable at dt = 1 ms (control.stability): refused with the bound.
        ({'cartesian__lambda': [1e300, 1e300]}, 'too high for the control period dt = 0.001 s'),
        ({'cartesian__k': [10.0, 2000.0]}, 'K + Lambda on axis y'),
        ({'cartesian__gamma': [2.0, 2.0, 2.0, 2.0, 5000.0]}, 'Gamma[4] = 5000 is too high'),
    ]
    for values, reason in cases:
        (result,) = r.set_parameters(**values)
        assert not result.successful, values
        assert reason in result.reason, (values, result.reason)
    assert r.controller.law.gains.k == (10.0, 10.0)
    assert r.controller.law.gains.lam == (10.0, 10.0)
    assert list(r.controller.get_parameter('cartesian.k').value) == [10.0, 10.0]
    # A check that needs the law (dt) as well as the gains: dt * gamma * sigma = 4.
    (result,) = r.set_parameters(cartesian__sigma=2000.0)
    assert not result.successful
    assert 'dt * Gamma[0] * sigma must be below 1' in result.reason


def test_gain_change_acts_at_the_next_step_without_a_jump(rig):
    r = rig()
    r.reference(circle_window())
    reference = buffered(circle_window(), 2).evaluate
    mirror, unchanged = arm_mirror(), arm_mirror()
    for k in range(3):
        q, qd = arm_state(k)
        r.answer(k, q, qd)
        mirror.step(stamp_seconds(k), q, qd, reference)
        unchanged.step(stamp_seconds(k), q, qd, reference)
    (result,) = r.set_parameters(cartesian__k=[20.0, 15.0])
    assert result.successful, result.reason
    mirror.set_gains({'k': (20.0, 15.0)})
    q, qd = arm_state(3)
    command = r.answer(3, q, qd)
    want = mirror.step(stamp_seconds(3), q, qd, reference)
    old = unchanged.step(stamp_seconds(3), q, qd, reference)
    assert_allclose(command, want.command, rtol=0.0, atol=1e-12)
    assert abs(command[0] - old.command[0]) > 1e-3
    # The estimates carried on: theta_hat of step 3 is the one the unchanged law reaches too.
    signals = r.signals_at(3)
    for i in range(5):
        assert signals[f'theta_hat_{i}'] == pytest.approx(old.signals[f'theta_hat_{i}'],
                                                          abs=1e-12)
    assert list(r.controller.get_parameter('cartesian.k').value) == [20.0, 15.0]


def test_reset_and_freeze_services(rig, make_node):
    r = rig(law='mrac', joint__joint_name='joint1')
    r.reference(sine_window(0.0, 1.0), JOINT_REFERENCE_NAMES)
    reset = r.probe.create_client(Trigger, 'controller/reset_adaptation')
    freeze = r.probe.create_client(SetBool, 'controller/freeze_adaptation')
    assert reset.wait_for_service(timeout_sec=10.0) and freeze.wait_for_service(timeout_sec=10.0)

    def gains(k):
        r.answer(k, (0.1,), (-0.5,), ['joint1'])
        s = r.signals_at(k)
        return (s['k0'], s['k1'], s['k2'])

    # The gains logged at step k are those used for its command (before its update).
    assert gains(0) == (0.0, 0.0, 0.0)
    assert gains(1) != gains(2)  # adaptation runs: k changes every step
    response = r.call(freeze, SetBool.Request(data=True))
    assert response.success and 'frozen' in response.message
    frozen = gains(3)
    assert gains(4) == frozen and gains(5) == frozen
    r.call(freeze, SetBool.Request(data=False))
    assert gains(6) == frozen
    assert gains(7) != frozen
    response = r.call(reset, Trigger.Request())
    assert response.success
    assert gains(8) == (0.0, 0.0, 0.0)


def test_mrac_commands_match_the_core_law(rig):
    r = rig(law='mrac', mrac__f_max=2.0)
    r.reference(sine_window(0.0, 1.0), JOINT_REFERENCE_NAMES)
    mirror = make_law('mrac', 'joint', gains=MracGains(f_max=2.0, torque_limit=10.0), dt=1e-3)
    reference = buffered(sine_window(0.0, 1.0), 1).evaluate_scalar
    for k in range(4):
        q, qd = (0.01 * k,), (0.2 - 0.03 * k,)
        command = r.answer(k, q, qd, ['joint1'])
        want = mirror.step(stamp_seconds(k), q, qd, reference)
        assert_allclose(command, want.command, rtol=0.0, atol=1e-12)


def test_config_yaml_loads_for_every_law(make_node, rclpy_context):
    path = str(ROOT / 'config' / 'controller.yaml')
    for law, model in (('cartesian', ''), ('mrac', ''), ('pd', 'arm'), ('pd', 'joint')):
        node = make_node(ControllerNode, cli_args=['--ros-args', '--params-file', path],
                         parameter_overrides=[Parameter('law', value=law),
                                              Parameter('model', value=model)])
        for spec in TABLE:
            if spec.name in ('law', 'model'):
                continue
            value = node.get_parameter(spec.name).value
            value = list(value) if not isinstance(value, (str, bool, float, int)) else value
            assert value == pytest.approx(spec.default), spec.name
        assert node.law.name == law
        assert node.model == resolve_model(law, model)
        node.destroy_node()


def test_invalid_start_parameters_raise(rclpy_context):
    for law, reason in (('pd', "the law 'pd' needs the model"),
                        ('lqr', "runs the laws cartesian, mrac, pd, failover \\(got 'lqr'\\)")):
        with pytest.raises(ValueError, match=reason):
            ControllerNode(context=rclpy_context,
                           parameter_overrides=[Parameter('law', value=law)])


def _run_module(*ros_args):
    return subprocess.Popen(
        [sys.executable, '-m', 'robust_adaptive_control.nodes.controller_node', '--ros-args',
         *ros_args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ))


def _finish(process, timeout):
    """Wait for the process to exit; kill it if it does not (never leave it running)."""
    try:
        return process.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        process.kill()
        output = process.communicate()[0]
        raise AssertionError(f'the controller process did not exit:\n{output}') from None


@pytest.mark.slow
def test_module_entry_point_runs_and_stops_cleanly(make_node, executor, spin):
    probe = make_node(Probe)
    name = f'controller_entry_{os.getpid()}'
    process = _run_module('-p', 'law:=mrac', '-r', f'__node:={name}')
    try:
        spin(executor, lambda: any(d.status[0].name == f'{name}: control loop'
                                   and d.status[0].hardware_id == 'mrac/joint'
                                   for d in probe.diagnostics),
             timeout_sec=30.0, message='no diagnostics from the controller process')
    finally:
        process.send_signal(signal.SIGINT)
        output = _finish(process, 30.0)
    assert process.returncode == 0, output


@pytest.mark.ros
def test_module_entry_point_refuses_bad_parameters():
    process = _run_module('-p', 'law:=pd')
    output = _finish(process, 60.0)
    assert process.returncode == 1, output
    assert "the law 'pd' needs the model" in output
    assert 'could not start' in output


# ---- law failover: actuator failures -------------------------------------------------

FULL = {'law': 'failover', 'arm__passive_joints': [False, False, False],
        'arm__torque_limit': [10.0, 10.0, 10.0]}


class StatusProbe(Node):
    """Plays the simulator's ~/status and records the controller's ~/failures."""

    def __init__(self, **kwargs):
        super().__init__('status_probe', **kwargs)
        self.status_pub = self.create_publisher(DiagnosticStatus, 'simulator/status', STATUS_QOS)
        self.failures = []
        self.create_subscription(DiagnosticStatus, 'controller/failures', self._on_failures,
                                 STATUS_QOS)

    def _on_failures(self, msg):
        self.failures.append({**{kv.key: kv.value for kv in msg.values}, 'level': msg.level})

    def status(self, failed, step, **extra):
        values = {'failed_joints': failed, 'step': str(step), 'sim_time': f'{step * 1e-3:.9f}',
                  **extra}
        self.status_pub.publish(DiagnosticStatus(
            name='/simulator', values=[KeyValue(key=k, value=v) for k, v in values.items()]))


def failover_mirror():
    return make_law('failover', 'arm', nominal=nominal_arm('default').with_passive((False,) * 3),
                    gains=CartesianGains(torque_limit=(10.0,) * 3), dt=1e-3,
                    estimates=(0.0,) * 5)


def test_failover_detects_a_failure_from_the_applied_effort(rig, make_node):
    watcher = make_node(StatusProbe)
    r = rig(**FULL)
    r.spin(r.executor, lambda: watcher.failures, message='no initial ~/failures')
    assert watcher.failures[-1]['failed_joints'] == '' and watcher.failures[-1]['level'] == (
        DiagnosticStatus.OK)
    r.reference(circle_window())
    mirror = failover_mirror()
    reference = buffered(circle_window(), 2).evaluate
    last = (0.0, 0.0, 0.0)
    for k in range(9):
        q, qd = arm_state(k)
        # Joint 3's actuator fails over the step 3 -> 4: from state 4 on it reports 0 applied.
        effort = (last[0], last[1], last[2] if k < 4 else 0.0)
        command = r.answer(k, q, qd, effort=effort)
        want = mirror.step(stamp_seconds(k), q, qd, reference, effort=effort)
        assert_allclose(command, want.command, rtol=0.0, atol=1e-12)
        last = command
    assert r.controller.law.detector.failed == {2}
    assert [sw.t for sw in r.controller.law.switches] == [sw.t for sw in mirror.switches]
    signals = r.signals_at(8)
    assert signals['failed_joint_2'] == 1.0 and signals['detection_latency_steps'] == 3.0
    assert signals['switch_time'] == pytest.approx(0.006)
    assert last[2] == 0.0  # the failed slot gets exactly zero
    r.spin(r.executor, lambda: watcher.failures[-1]['failed_joints'] == 'joint3',
           message='no ~/failures naming joint3')
    failures = watcher.failures[-1]
    assert failures['source'] == 'effort' and failures['detection_latency_steps'] == '3'
    assert failures['passive_joints'] == 'joint3' and failures['braking'] == 'false'
    assert failures['level'] == DiagnosticStatus.WARN


def test_failover_follows_the_simulator_status(rig, make_node):
    watcher = make_node(StatusProbe)
    r = rig(**FULL)
    r.reference(circle_window())
    r.spin(r.executor, lambda: r.controller.count_publishers('simulator/status') > 0
           and watcher.status_pub.get_subscription_count() > 0, message='status not matched')
    q, qd = arm_state(0)
    r.answer(0, q, qd)
    watcher.status('joint2', 1, failure_times='joint2=0.001000000')
    r.spin(r.executor, lambda: r.controller.law._pending or r.controller.law.detector.failed,
           message='the status was not taken')
    command = r.answer(1, *arm_state(1))
    signals = r.signals_at(1)
    assert signals['failed_joint_1'] == 1.0 and signals['detection_latency_steps'] == 0.0
    # Joint 2 free: the default circle's point lies outside the nonsingular disc of that split
    # (0.08 m): the law brakes, tau = -brake_gain q' on the working joints, 0 on joint 2.
    assert signals['braking'] == 1.0
    assert command == pytest.approx((-0.1 * arm_state(1)[1][0], 0.0, -0.1 * arm_state(1)[1][2]))
    r.spin(r.executor, lambda: watcher.failures and watcher.failures[-1]['failed_joints']
           == 'joint2', message='no ~/failures naming joint2')
    assert watcher.failures[-1]['source'] == 'status'
    assert watcher.failures[-1]['braking'] == 'true'
    assert watcher.failures[-1]['level'] == DiagnosticStatus.ERROR
    # A status naming an unknown joint is refused with a reason; nothing changes.
    watcher.status('elbow', 2)
    r.answer(2, *arm_state(2))
    assert r.controller.law.detector.failed == {1}
    # The simulator restores the actuator: the law goes back to the full split.
    watcher.status('', 3)
    r.spin(r.executor, lambda: not r.controller.law.detector.failed,
           message='the restore was not taken')
    r.answer(3, *arm_state(3))
    signals = r.signals_at(3)
    assert signals['failed_joint_1'] == 0.0 and signals['braking'] == 0.0
    r.spin(r.executor, lambda: watcher.failures[-1]['failed_joints'] == '',
           message='no ~/failures after the restore')


def test_failover_parameters_are_validated(rclpy_context):
    values = {**DEFAULTS, 'law': 'failover', 'arm.passive_joints': [False, False, False],
              'arm.torque_limit': [10.0, 10.0, 10.0]}
    setup = build_setup(values)
    assert setup.law.name == 'failover' and setup.law.detector.settings.confirm_steps == 3
    assert setup.gains['gamma'] == (2.0,) * 5
    with pytest.raises(ValueError, match="unknown failure policy 'explode'"):
        build_setup({**values, 'failover.policy': 'explode'})
    with pytest.raises(ValueError, match='relative must be below 1'):
        build_setup({**values, 'failover.detector.relative': 1.0})
    with pytest.raises(ValueError, match='brake_gain must be positive'):
        build_setup({**values, 'failover.brake_gain': 0.0})
    with pytest.raises(ValueError, match='torque_limit'):
        build_setup({**values, 'arm.torque_limit': [10.0, 10.0]})


def test_warnings_and_errors_on_any_topics_never_raise(rig):
    # rclpy binds a logging call site to its first severity; a warning then an error through
    # one line raised ValueError inside a callback (a singular warning, then a malformed state).
    r = rig()
    r.controller._log('singular', 'a warning first')
    r.controller._log('rejected', 'then an error', error=True)
    r.controller._log('hold', 'and a warning again')
    assert r.controller._counters.warnings == 3


def test_commands_name_the_state_they_answer_and_safety_zeros_none(rig):
    r = rig(reference_timeout=0.0)
    q, qd = arm_state(0)
    r.answer(7, q, qd)  # no reference at all: a safety zero, which answers no state
    assert r.probe.tags[-1] == conversions.NOT_AN_ANSWER
    r.reference(circle_window(0.0, 0.5))
    r.answer(8, q, qd)
    assert r.probe.tags[-1] == 8 * 1_000_000


def test_a_state_older_than_the_newest_is_ignored_and_counted(rig):
    r = rig()
    r.reference(circle_window(0.0, 0.5))
    q, qd = arm_state(0)
    r.answer(20, q, qd)
    count = len(r.probe.commands)
    r.probe.state(10, q, qd)  # from the past (a foreign publisher, or a backlog)
    r.spin(r.executor, lambda: r.controller.totals()['old'] == 1,
           message='the old state was never counted')
    assert len(r.probe.commands) == count  # not answered
    r.answer(21, q, qd)  # the newest keeps being answered
    assert r.probe.tags[-1] == 21 * 1_000_000


def stalled(rig, horizon, **params):
    """
    Return a rig with the stall rule on, state 100 answered, and the arm state for 2 s later.

    :param horizon: the reference is buffered up to this time (s).
    """
    r = rig(late__missed=3, late__stall_gap=0.05, **params)
    r.reference(circle_window(0.0, horizon))
    q, qd = arm_state(0)
    r.answer(100, q, qd)
    return r, *arm_state(5)


def plain_command(k, q, qd):
    """Return the law's own command for state k, without the late-state rules (a mirror)."""
    reference = lambda t: circle_reference(CIRCLE, t)  # noqa: E731
    return arm_mirror().step(stamp_seconds(k), q, qd, reference).command


def test_a_stall_is_answered_by_a_rejoin_without_a_torque_step(rig):
    # Default late-state rules: a gap of 2 s since the last answered state is a stall. The
    # first answer after it rejoins the reference from the present state, and its torque
    # differs from zero by at most late.torque_rate * dt = 200 N m/s * 1 ms = 0.2 N m, where
    # the plain law asks for several N m at this state (checked against a mirror law).
    r, q2, qd2 = stalled(rig, 3.0)
    command = r.answer(2100, q2, qd2)
    plain = plain_command(2100, q2, qd2)
    assert max(abs(c) for c in plain) > 1.0
    assert max(abs(c) for c in command) <= 0.2 + 1e-12
    assert r.controller.totals()['stalls'] == 1


def test_a_stall_whose_first_state_waits_is_still_rejoined(rig):
    # After a stall the reference may not cover the first state yet (the controller's process
    # was stopped too, its reference backlog not read): that state waits and a newer one
    # replaces it, one step later, so by itself "fresh". It takes the resume over: the first
    # answer after the stall is still a rejoin (torque within the rate limit), counted once.
    r, q2, qd2 = stalled(rig, 2.0, reference_timeout=60.0)  # 2100 not covered yet
    count = len(r.probe.commands)
    r.probe.state(2100, q2, qd2)  # beyond the buffered reference: kept, not answered
    r.spin(r.executor, lambda: r.controller._pending is not None
           and r.controller._pending.key == (2, 100_000_000), message='state 2100 not read')
    assert len(r.probe.commands) == count
    r.probe.state(2101, q2, qd2)
    r.spin(r.executor, lambda: r.controller._pending is not None
           and r.controller._pending.key == (2, 101_000_000), message='state 2101 not read')
    assert r.controller._pending.timing.kind == 'resume'
    r.reference(circle_window(1.0, 3.0))
    command = r.answer(2101, q2, qd2)
    plain = plain_command(2101, q2, qd2)
    assert max(abs(c) for c in plain) > 1.0
    assert max(abs(c) for c in command) <= 0.2 + 1e-12
    assert r.controller.totals()['stalls'] == 1
