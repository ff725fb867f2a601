"""
Closed loop over DDS: lockstep simulator + controller + a windowed reference stream.

The nodes run on one EventsExecutor (about 2500 lockstep steps per second here), so the
default circle (5 s) takes about 2 s and the first reference period of the MRAC run (40 s)
about 16 s. The reference comes from a test streamer that publishes like the trajectory node,
and once from the trajectory node itself. The node-level run must meet the acceptance bands of
docs/theory.md section 5 and agree with the headless core run (``scenarios.run_scenario``) of
the same scenario to 1e-6 in every logged state: the reference crosses DDS as 10 ms samples and
is rebuilt by quintic Hermite interpolation, exact to round-off for these references.
"""

import time

import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from robust_adaptive_control.analysis.metrics import arm_metrics_from_arrays
from robust_adaptive_control.analysis.metrics import max_after
from robust_adaptive_control.analysis.metrics import mrac_metrics_from_arrays
from robust_adaptive_control.dynamics.planar_arm import decoupling_matrix
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.nodes.controller_node import ControllerNode
from robust_adaptive_control.nodes.controller_node import REFERENCE_QOS
from robust_adaptive_control.nodes.reference_conversions import ARM_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import JOINT_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import window_to_trajectory
from robust_adaptive_control.nodes.simulator_node import SimulatorNode
from robust_adaptive_control.nodes.trajectory_node import TrajectoryNode
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.reference_stream import sample_window
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams
from robust_adaptive_control.scenarios import run_scenario
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

DT = 1e-3
SPACING, HORIZON, PUBLISH_EVERY = 0.01, 1.0, 0.05  # s: the trajectory defaults of the contract
DEEP = 10_000  # reader-side history: the recorder must never drop a sample
NOT_LOGGED_BY_THE_NODE = ('det_dadat', 'mismatch')  # need the real arm, unknown to the node


class StreamAndRecord(Node):
    """
    The trajectory side of the loop and its recorder.

    Publishes a window (spacing 10 ms, horizon 1 s, first sample on the 10 ms grid at or
    before the newest state) every 50 ms of simulation time, as the trajectory node does under
    ``use_sim_time``; records the first receipt of each joint_states stamp and each controller
    state.
    """

    def __init__(self, reference, names, **kwargs):
        super().__init__('closed_loop_probe', **kwargs)
        self._reference, self._names = reference, names  # no reference: record only
        self._pub = self.create_publisher(JointTrajectory, 'reference', REFERENCE_QOS)
        self.joint_states = {}
        self.controller_states = {}
        self.windows = 0
        self._next = 0.0
        self.create_subscription(JointState, 'joint_states', self._on_state, DEEP)
        self.create_subscription(JointState, 'controller/state', self._on_controller, DEEP)
        if reference is not None:
            self.publish_window(0)

    def publish_window(self, k):
        t_first = (k // round(SPACING / DT)) * SPACING
        window = sample_window(self._reference, t_first, HORIZON, SPACING)
        self._pub.publish(window_to_trajectory(window, self._names))
        self.windows += 1

    def _on_state(self, msg):
        k = round(msg.header.stamp.nanosec * 1e-6) + 1000 * msg.header.stamp.sec
        if k in self.joint_states:
            return
        self.joint_states[k] = (tuple(msg.position), tuple(msg.velocity), tuple(msg.effort))
        if self._reference is not None and k * DT >= self._next - 1e-9:
            self.publish_window(k)
            self._next += PUBLISH_EVERY

    def _on_controller(self, msg):
        k = round(msg.header.stamp.nanosec * 1e-6) + 1000 * msg.header.stamp.sec
        self.controller_states[k] = tuple(msg.position)
        self.signal_names = tuple(msg.name)


def run_loop(rclpy_context, law, model, reference, names, steps, extra=(), clock=False):
    """
    Run simulator, controller and stream in lockstep until ``steps`` states are logged.

    :param reference: the reference callable to stream, or None when an ``extra`` node (the
        trajectory node) publishes it.
    :param extra: more nodes to spin with the loop.
    :param clock: let the simulator publish /clock (for nodes that use sim time).
    """
    executor = EventsExecutor(context=rclpy_context)
    probe = StreamAndRecord(reference, names, context=rclpy_context)
    controller = ControllerNode(context=rclpy_context, parameter_overrides=[
        Parameter('law', value=law), Parameter('model', value=model),
        # Generous wall-clock limits: a slow CI machine must never trigger the fallbacks.
        Parameter('reference_timeout', value=60.0), Parameter('state_timeout', value=60.0),
        Parameter('late.wall_clock', value=False)])  # lockstep: deterministic under any load
    simulator = SimulatorNode(context=rclpy_context, parameter_overrides=[
        Parameter('mode', value='lockstep'), Parameter('model', value=model),
        Parameter('publish_clock', value=clock), Parameter('publish_end_effector', value=False)])
    nodes = (probe, *extra, controller, simulator)
    for node in nodes:
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 300.0
        while len(probe.controller_states) < steps or len(probe.joint_states) < steps + 1:
            assert time.monotonic() < deadline, f'only {len(probe.joint_states)} steps done'
            executor.spin_once(timeout_sec=0.1)
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
    return probe


def arrays(probe, steps):
    """Stack the first ``steps`` records: t, q, qd, applied effort, controller signals."""
    q = np.array([probe.joint_states[k][0] for k in range(steps + 1)])
    qd = np.array([probe.joint_states[k][1] for k in range(steps + 1)])
    effort = np.array([probe.joint_states[k][2] for k in range(steps + 1)])
    values = np.array([probe.controller_states[k] for k in range(steps)])
    signals = {name: values[:, i] for i, name in enumerate(probe.signal_names)}
    return np.arange(steps) * DT, q[:steps], qd[:steps], effort[1:], signals


def assert_agrees_with_headless(scenario, steps, q, qd, effort, signals):
    log = run_scenario(scenario, duration=steps * DT)
    assert log.q.shape[0] == steps
    assert_allclose(q, log.q, rtol=0.0, atol=1e-6)
    assert_allclose(qd, log.qd, rtol=0.0, atol=1e-6)
    # effort of state k + 1 = torque applied over step k (passive joints 0).
    assert_allclose(effort, log.applied, rtol=0.0, atol=1e-6)
    for name, values in log.signals.items():
        if name not in NOT_LOGGED_BY_THE_NODE:
            assert_allclose(signals[name], values, rtol=0.0, atol=1e-6, err_msg=name)


def test_arm_default_circle_meets_the_bands_and_matches_the_core(rclpy_context):
    circle = CircleParams()
    steps = round(5.0 / DT)
    probe = run_loop(rclpy_context, 'cartesian', 'arm', lambda t: circle_reference(circle, t),
                     ARM_REFERENCE_NAMES, steps)
    assert probe.windows > 90  # the reference came as about 100 overlapping windows
    t, q, qd, effort, signals = arrays(probe, steps)
    assert_agrees_with_headless('arm_default', steps, q, qd, effort, signals)
    # Acceptance bands of docs/theory.md section 5 (arm, default run), from the node run.
    error = np.hypot(signals['e_x'], signals['e_y'])
    real = default_arm()
    det = np.array([abs(np.linalg.det(d @ d.T)) for d in
                    (decoupling_matrix(real, qk) for qk in q[::10])])
    theta = np.column_stack([signals[f'theta_hat_{i}'] for i in range(5)])
    m = arm_metrics_from_arrays(t, error, effort[:, :2], passive_q=q[:, 2],
                                passive_qd=qd[:, 2], det=det, theta_hat=theta)
    assert max_after(t, error, 0.6) < 0.01
    assert m['error_rms_after_2s'] < 2e-3
    assert m['error_max_after_2s'] < 3e-3
    assert max(m['torque_peak']) < 10.0
    low, high = m['passive_angle_range']
    assert 1.5 - 0.05 < low and high < 2.6 + 0.05
    assert m['passive_rate_max'] < 1.5
    assert m['det_min'] > 1.0
    assert np.all(theta >= 0.0) and np.all(np.isfinite(theta))


def test_circle_from_the_trajectory_node_matches_the_core(rclpy_context):
    # The real trajectory node on simulation time (/clock from the simulator): its windows are
    # sampled on the same 10 ms grid, so the run equals the headless one as well.
    trajectory = TrajectoryNode(context=rclpy_context, parameter_overrides=[
        Parameter('start_time', value=0.0), Parameter('use_sim_time', value=True)])
    steps = round(5.0 / DT)
    probe = run_loop(rclpy_context, 'cartesian', 'arm', None, ARM_REFERENCE_NAMES, steps,
                     extra=(trajectory,), clock=True)
    assert probe.windows == 0
    assert_agrees_with_headless('arm_default', steps, *arrays(probe, steps)[1:])


@pytest.mark.slow
def test_mrac_first_reference_period_meets_the_bands_and_matches_the_core(rclpy_context):
    # The first period of r = sin(0.05 pi t) (40 s): it holds the first half-cycle peak, the
    # largest error peak (after the second speed maximum, t ~ 24 s) and the input peak.
    sine = SineParams()
    steps = round(40.0 / DT)
    probe = run_loop(rclpy_context, 'mrac', 'joint', lambda t: sine_reference(sine, t),
                     JOINT_REFERENCE_NAMES, steps)
    t, q, qd, effort, signals = arrays(probe, steps)
    assert_agrees_with_headless('mrac_default', steps, q, qd, effort, signals)
    error = np.abs(signals['e'])
    gains = np.column_stack([signals['k0'], signals['k1'], signals['k2']])
    m = mrac_metrics_from_arrays(t, error, effort, gains=gains)
    # Bands of section 5 for this window: input peak 1.0 .. 1.5 N m; RMS |e| over t >= 20 s
    # 0.05 .. 0.15 rad (0.146 here; the full 150 s run gives 0.091 as the error shrinks);
    # first half-cycle peak near 0.20 rad, largest peak about 0.3 rad near t = 24 s.
    assert 1.0 < m['input_peak'] < 1.5
    assert 0.05 < m['error_rms_after_20s'] < 0.15
    first = error[t < 10.0]
    assert 0.15 < first.max() < 0.25
    assert 0.25 < error.max() < 0.35
    assert 20.0 < t[np.argmax(error)] < 30.0
    assert np.all(np.abs(gains) < 5.0)
    thm = signals['thm']
    assert np.max(np.abs(thm)) == pytest.approx(2.99, abs=0.02)
