"""
Trajectory node over real DDS: streamed windows, refusals with reasons, blending, latching, time.

Most tests run on sim time driven by a test /clock publisher, so every time in them is exact:
the node reads 0 on its clock until the first /clock message (rclpy's time source), which fixes
the start of ``start_time < 0`` runs at ``start_delay``. The map comes from a private cache
folder, so a stale user cache cannot change the results. Failure reports are DiagnosticStatus
messages published by the probe as the simulator and the controller would (docs/failover.md).
"""

from dataclasses import replace
import math
import os
from pathlib import Path
import signal
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import PointStamped
from numpy.testing import assert_allclose
import pytest
from rcl_interfaces.msg import Log
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.nodes import trajectory_config
from robust_adaptive_control.nodes import trajectory_node
from robust_adaptive_control.nodes.controller_node import ControllerNode
from robust_adaptive_control.nodes.conversions import failed_joints_value
from robust_adaptive_control.nodes.conversions import fill_clock
from robust_adaptive_control.nodes.conversions import seconds_to_ns
from robust_adaptive_control.nodes.failure_status import parse_failed_joints
from robust_adaptive_control.nodes.qos import STATUS_QOS
from robust_adaptive_control.nodes.reference_conversions import trajectory_to_window
from robust_adaptive_control.nodes.simulator_node import SimulatorNode
from robust_adaptive_control.nodes.trajectory_node import TrajectoryNode
from robust_adaptive_control.planning import singularity
from robust_adaptive_control.planning import singularity_cache
from robust_adaptive_control.planning.circle import blend
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.circle import hold
from robust_adaptive_control.planning.circle import make_circle_reference
from robust_adaptive_control.planning.failure_replan import replan_after_failure
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams
from rosgraph_msgs.msg import Clock
from support import processes
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker
from visualization_msgs.msg import MarkerArray
import yaml

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config' / 'trajectory.yaml'
LATCHED = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SIM = Parameter('use_sim_time', value=True)
BAD_CENTER = [0.3, 0.0]  # with R = 0.2 m the circle reaches |p| = 0.5 m > 0.49 m (theory 1.5)
START0 = Parameter('start_time', value=0.0)
# The arm fully actuated by design: a failure leaves another split.
FULL = (False, False, False)
JOINT3_FAILED = (False, False, True)
ACTUATED = Parameter('arm.passive_joints', value=list(FULL))
# The fully actuated arm follows the large circles below (0.82 m/s at the tip); the default
# circle.max_speed (0.8 m/s) is what the underactuated arm follows.
FAST = Parameter('circle.max_speed', value=2.0)
# docs/failover.md: radii 0.005 .. 0.495 m, safe for the fully actuated arm (nonsingular disc
# 0.500 m) but not once joint 3 fails (0.490 m): the end of the lap leaves the disc.
OFFSET = CircleParams(center=(0.15, 0.0), radius=0.345)


@pytest.fixture(scope='module', autouse=True)
def private_map_cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(singularity_cache.CACHE_ENV, str(tmp_path_factory.mktemp('map_cache')))
        singularity_cache.clear_memory_cache()
        yield
        singularity_cache.clear_memory_cache()


@pytest.fixture
def smap():
    return singularity_cache.get_singularity_map(nominal_arm('default'))


class Probe:
    """Test node: /clock driver, reference/diagnostics recorder, parameter client."""

    def __init__(self, context, executor, spin):
        self.node = Node('probe', context=context)
        executor.add_node(self.node)
        self.executor, self.spin = executor, spin
        self.clock_pub = self.node.create_publisher(Clock, '/clock', 10)
        self.clock_msg = Clock()
        self.windows, self.diagnostics, self.logs = [], [], []
        self.reference_sub = self.node.create_subscription(
            JointTrajectory, 'reference', self.windows.append, LATCHED)
        self.node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag, 10)
        self.node.create_subscription(Log, '/rosout', self.logs.append, LATCHED)
        self.client = AsyncParameterClient(self.node, 'trajectory')
        self.status_pubs = {}
        self.paths = []

    def report(self, topic, failed):
        """Publish a failure report with ``failed_joints = failed`` on ``topic`` (latched)."""
        if topic not in self.status_pubs:
            self.status_pubs[topic] = self.node.create_publisher(DiagnosticStatus, topic,
                                                                 STATUS_QOS)
        self.status_pubs[topic].publish(DiagnosticStatus(
            name=topic, values=[KeyValue(key='sim_time', value='1.0'),
                                KeyValue(key='failed_joints', value=failed)]))

    def wait_status(self, **expected):
        """Spin until a diagnostics status has these values (key=value); return it."""

        def matches(status):
            values = {kv.key: kv.value for kv in status.values}
            return all(values.get(key) == value for key, value in expected.items())

        self.spin(self.executor, lambda: any(matches(s) for s in self.diagnostics), 10.0,
                  f'no diagnostics with {expected}')
        return next(s for s in reversed(self.diagnostics) if matches(s))

    def wait_log(self, level, *words):
        """Spin until a /rosout line of ``level`` contains every one of ``words``; return it."""

        def found():
            return next((log for log in self.logs if log.level == level
                         and all(w in log.msg for w in words)), None)

        self.spin(self.executor, found, 10.0, f'no log line with {words}')
        return found()

    def wait_path(self, boundary_radius):
        """Spin until the latched ~/path has this boundary radius (m); return the markers."""
        if not self.paths:
            self.node.create_subscription(MarkerArray, 'trajectory/path', self.paths.append,
                                          LATCHED)

        def found():
            return self.paths and math.isclose(_radius(self.paths[-1].markers[1]),
                                               boundary_radius, rel_tol=1e-9, abs_tol=1e-12)

        self.spin(self.executor, found, 10.0, f'no path with boundary {boundary_radius} m')
        return self.paths[-1].markers

    def _on_diag(self, msg):
        self.diagnostics.extend(s for s in msg.status if s.name == 'trajectory: reference')

    def advance(self, t, first=None):
        """
        Publish /clock = t until a new window whose first sample is at ``first`` (default t).

        The clock goes out again at each spin: the first messages of a match can be lost.
        """
        fill_clock(self.clock_msg, seconds_to_ns(t))
        stamp = fill_clock(Clock(), seconds_to_ns(t if first is None else first)).clock
        known = len(self.windows)

        def arrived():
            self.clock_pub.publish(self.clock_msg)
            return any(w.header.stamp == stamp for w in self.windows[known:])

        self.spin(self.executor, arrived, 10.0, f'no new window stamped {stamp} at t = {t} s')
        return next(w for w in reversed(self.windows) if w.header.stamp == stamp)

    def set(self, *parameters):
        future = self.client.set_parameters(list(parameters))
        self.spin(self.executor, future.done, 10.0, 'no answer from the parameter service')
        return future.result().results[0]


@pytest.fixture
def probe(rclpy_context, executor, spin):
    return Probe(rclpy_context, executor, spin)


def _radius(marker, center=(0.0, 0.0)):
    """Return the mean distance of a marker's points from ``center`` (m)."""
    return sum(math.hypot(p.x - center[0], p.y - center[1]) for p in marker.points) / len(
        marker.points)


def _samples(msg):
    names, window = trajectory_to_window(msg)
    return names, list(zip(*window, strict=True))


def _assert_circle(msg, params, t_start, atol=1e-9):
    names, samples = _samples(msg)
    assert names == ('x', 'y')
    for t, p, v, a in samples:
        expected = circle_reference(params, t - t_start)
        assert_allclose((p, v, a), expected, rtol=0, atol=atol, err_msg=f't = {t} s')


def _merged(windows):
    """Merge windows as a controller does: each window replaces samples from its first time on."""
    timeline = {}
    for msg in windows:
        _, samples = _samples(msg)
        first = samples[0][0]
        timeline = {t: s for t, s in timeline.items() if t < first}
        timeline.update({s[0]: s for s in samples})
    return [timeline[t] for t in sorted(timeline)]


def test_streams_the_default_circle_on_sim_time(make_node, probe):
    node = make_node(TrajectoryNode, parameter_overrides=[SIM])
    # start_time < 0: node clock at start (0 before any /clock) + start_delay (1 s).
    t_start = node.get_parameter('start_delay').value
    assert t_start == 1.0
    for now in (0.5, 2.0, 3.25):
        msg = probe.advance(now)
        names, samples = _samples(msg)
        # The first sample is the grid point at or before now (here now itself), the window
        # covers the horizon ahead of it, 0.01 s apart.
        assert samples[0][0] == now
        assert len(samples) == 101
        assert_allclose([s[0] for s in samples], [now + 0.01 * k for k in range(101)],
                        rtol=0, atol=1e-12)
        assert msg.header.frame_id == 'base_link'
        _assert_circle(msg, CircleParams(), t_start)
    assert probe.reference_sub.get_publisher_count() == 1


def test_streams_the_default_circle_on_the_system_clock(make_node, probe, spin, executor):
    now = probe.node.get_clock().now().nanoseconds
    start = float(now // 1_000_000_000 + 2)  # whole seconds: exact in float and in ns
    make_node(TrajectoryNode, parameter_overrides=[Parameter('start_time', value=start)])
    spin(executor, lambda: len(probe.windows) >= 3, 10.0, 'fewer than 3 windows')
    for msg in probe.windows:
        # At 1.8e9 s a float time resolves 0.24 us, i.e. 0.1 um along the 0.47 m/s circle.
        _assert_circle(msg, CircleParams(), start, atol=1e-6)
        # The first sample is on the grid start + k * 0.01 s (to the float resolution).
        first = trajectory_to_window(msg)[1].times[0] - start
        assert abs(first * 100.0 - round(first * 100.0)) < 1e-4
    stamps = [msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec for msg in probe.windows]
    assert stamps == sorted(stamps)


def test_sine_mode_streams_r(make_node, probe):
    params = SineParams(amplitude=0.8, omega=0.5)
    make_node(TrajectoryNode, parameter_overrides=[
        SIM, Parameter('mode', value='sine'), Parameter('start_time', value=0.0),
        Parameter('sine.amplitude', value=params.amplitude),
        Parameter('sine.omega', value=params.omega)])
    msg = probe.advance(4.2)
    names, samples = _samples(msg)
    assert names == ('r',)
    assert samples[0][0] == 4.2
    for t, p, v, a in samples:
        assert_allclose((p[0], v[0], a[0]), sine_reference(params, t), rtol=0, atol=1e-12)


def test_rejected_circle_at_start_says_why_and_publishes_no_reference(make_node, probe, spin,
                                                                      executor, smap):
    bad = CircleParams(center=tuple(BAD_CENTER), radius=0.2)
    reason = singularity.check_circle(smap, bad).reason
    node = make_node(TrajectoryNode, parameter_overrides=[
        Parameter('circle.center', value=BAD_CENTER), Parameter('circle.radius', value=0.2)])

    def said_why():
        return len(probe.diagnostics) >= 2 and probe.reference_sub.get_publisher_count() == 1

    spin(executor, said_why, 10.0, 'no ERROR diagnostics')
    for status in probe.diagnostics:
        assert status.level == DiagnosticStatus.ERROR
        assert reason in status.message
    spin(executor, lambda: any(reason in log.msg for log in probe.logs), 10.0, 'no log')
    log = next(log for log in probe.logs if reason in log.msg)
    assert log.level == Log.ERROR and log.name == 'trajectory'
    # A transient_local subscriber matched to the publisher: a window, if any, would be here.
    assert probe.windows == []
    assert not node.done
    # A valid change starts the stream: (0.3, 0) m with R = 0.1 m stays within 0.4 m.
    assert probe.set(Parameter('circle.radius', value=0.1)).successful
    spin(executor, lambda: probe.windows, 10.0, 'no window after the fix')
    _, samples = _samples(probe.windows[0])
    assert_allclose(samples[0][1], (0.4, 0.0), rtol=0, atol=1e-12)  # at rest at c + R e(0)


def test_rejected_change_keeps_the_old_reference(make_node, probe, smap):
    node = make_node(TrajectoryNode, parameter_overrides=[SIM, Parameter('start_time', value=0.0)])
    probe.advance(1.0)
    result = probe.set(Parameter('circle.center', value=BAD_CENTER))
    assert not result.successful
    bad = CircleParams(center=tuple(BAD_CENTER), radius=0.2)
    assert singularity.check_circle(smap, bad).reason in result.reason
    assert list(node.get_parameter('circle.center').value) == [0.0, 0.0]
    probe.spin(probe.executor, lambda: any(
        d.level == DiagnosticStatus.WARN and result.reason in d.message
        for d in probe.diagnostics), 10.0, 'no WARN diagnostic with the reason')
    for now in (1.05, 2.5):
        _assert_circle(probe.advance(now), CircleParams(), 0.0)


def test_invalid_change_is_refused_with_the_core_sentence(make_node, probe):
    node = make_node(TrajectoryNode, parameter_overrides=[SIM])
    result = probe.set(Parameter('circle.radius', value=0.0))
    assert not result.successful
    assert 'radius must be positive' in result.reason
    assert not probe.set(Parameter('horizon', value=2.0)).successful  # read-only
    # Faster than the arm can follow (planning.limits): refused with the shortest period.
    result = probe.set(Parameter('circle.period', value=0.05))
    assert not result.successful
    assert 'faster than the arm can follow' in result.reason
    assert 'use a period of at least 2.95 s' in result.reason
    assert node.get_parameter('circle.period').value == 5.0  # the node keeps its circle
    result = probe.set(Parameter('circle.max_speed', value=0.1))  # now the default is too fast
    assert not result.successful and 'peak tip speed 0.471 m/s' in result.reason


def test_a_too_fast_reference_fails_at_start_up(make_node):
    with pytest.raises(ValueError, match='faster than the arm can follow'):
        make_node(TrajectoryNode, parameter_overrides=[SIM, Parameter('circle.period',
                                                                      value=1e-9)])
    with pytest.raises(ValueError, match='faster than the joint can follow'):
        make_node(TrajectoryNode, parameter_overrides=[
            SIM, Parameter('mode', value='sine'), Parameter('sine.omega', value=100.0)])


def test_accepted_change_is_blended(make_node, probe, executor, spin):
    old, new = CircleParams(radius=0.2), CircleParams(radius=0.15)
    make_node(TrajectoryNode, parameter_overrides=[SIM, Parameter('start_time', value=0.0)])
    probe.advance(1.0)
    count = len(probe.windows)
    assert probe.set(Parameter('circle.radius', value=0.15)).successful
    spin(executor, lambda: len(probe.windows) > count, 10.0, 'no window after the change')
    for k in range(1, 21):
        probe.advance(1.0 + 0.05 * k)
    # The switch is at the node's now, 1.0 s, over blend_time = 0.5 s; the timing is kept.
    expected = blend(make_circle_reference(old, 0.0), make_circle_reference(new, 0.0), 1.0, 0.5)
    timeline = _merged(probe.windows[count:])
    for t, p, v, a in timeline:
        assert_allclose((p, v, a), expected(t), rtol=0, atol=1e-12, err_msg=f't = {t} s')
    for t, p, v, a in timeline:
        if t >= 1.5:
            assert_allclose((p, v, a), circle_reference(new, t), rtol=0, atol=1e-12)
    # No jump between consecutive samples h = 10 ms apart: they integrate by the trapezoid
    # rule (error h^3/12 times the third, resp. fourth, derivative: about 1e-6 m and 1e-4 m/s
    # here), while a switch without a blend would leave 0.05 m in p and 0.05 m/s in p'.
    for (t0, p0, v0, a0), (t1, p1, v1, a1) in zip(timeline, timeline[1:], strict=False):
        h = t1 - t0
        assert_allclose(p1, [p0[i] + 0.5 * h * (v0[i] + v1[i]) for i in (0, 1)], atol=1e-5)
        assert_allclose(v1, [v0[i] + 0.5 * h * (a0[i] + a1[i]) for i in (0, 1)], atol=1e-3)
    # The latched path was re-published with the new radius.
    got = []
    probe.node.create_subscription(MarkerArray, 'trajectory/path', got.append, LATCHED)
    spin(executor, lambda: got, 10.0, 'no latched path after the change')
    assert_allclose([math.hypot(p.x, p.y) for p in got[-1].markers[0].points], 0.15, rtol=1e-12)


def test_path_markers_are_latched(make_node, probe, executor, spin, smap):
    make_node(TrajectoryNode, parameter_overrides=[SIM])
    probe.advance(0.2)
    got = []
    probe.node.create_subscription(MarkerArray, 'trajectory/path', got.append, LATCHED)
    spin(executor, lambda: got, 10.0, 'a late transient_local subscriber got no path')
    path, boundary = got[-1].markers
    assert (path.ns, boundary.ns) == ('path', 'nonsingular_boundary')
    for marker in (path, boundary):
        assert marker.type == Marker.LINE_STRIP
        assert marker.header.frame_id == 'base_link'
    assert_allclose([math.hypot(p.x, p.y) for p in path.points], 0.2, rtol=1e-12)
    assert_allclose([math.hypot(p.x, p.y) for p in boundary.points], smap.nonsingular_radius,
                    rtol=1e-12)
    assert path.points[0] == path.points[-1]  # closed


def test_stream_follows_sim_time_and_its_resets(make_node, probe):
    make_node(TrajectoryNode, parameter_overrides=[SIM, Parameter('start_time', value=0.0)])
    for now in (0.5, 7.25, 0.0):  # the last one is a simulator reset (backward jump)
        msg = probe.advance(now)
        _assert_circle(msg, CircleParams(), 0.0)
        assert trajectory_to_window(msg)[1].times[0] == now


def test_start_time_off_the_grid_aligns_samples_to_the_motion_start(make_node, probe):
    make_node(TrajectoryNode, parameter_overrides=[SIM, Parameter('start_time', value=0.0025)])
    # Grid 0.0025 + k * 0.01 s: the point at or before 1.0 s is 0.9925 s.
    msg = probe.advance(1.0, first=0.9925)
    _assert_circle(msg, CircleParams(), 0.0025)


def test_exit_when_done_after_the_settle_time(make_node, probe):
    node = make_node(TrajectoryNode, parameter_overrides=[
        SIM, Parameter('start_time', value=0.0), Parameter('circle.period', value=1.0),
        Parameter('circle.radius', value=0.02), Parameter('settle_time', value=0.5),
        Parameter('exit_when_done', value=True)])
    probe.advance(1.45)
    assert not node.done
    probe.advance(1.5)
    assert node.done


def test_map_comes_from_the_disk_cache(make_node, monkeypatch):
    make_node(TrajectoryNode)
    folder = Path(os.environ[singularity_cache.CACHE_ENV])
    assert list(folder.glob('singularity_map_*.npz'))
    singularity_cache.clear_memory_cache()

    def no_recompute(*args, **kwargs):
        raise AssertionError('the map was recomputed although it is cached')

    monkeypatch.setattr(singularity, 'compute_singularity_map', no_recompute)
    node = make_node(TrajectoryNode, cli_args=['--ros-args', '-r', '__node:=trajectory_2'])
    assert node._smap.nonsingular_radius == pytest.approx(0.49)
    assert node._plan is not None  # the default circle is accepted with the loaded map


def test_yaml_lists_every_parameter_with_its_default(make_node):
    values = yaml.safe_load(CONFIG.read_text())['/**']['ros__parameters']
    flat = {}

    def walk(prefix, tree):
        for key, value in tree.items():
            if isinstance(value, dict):
                walk(f'{prefix}{key}.', value)
            else:
                flat[f'{prefix}{key}'] = value

    walk('', values)
    table = {row.name: row.default for row in trajectory_config.TABLE}
    assert sorted(flat) == sorted(table)
    node = make_node(TrajectoryNode, cli_args=['--ros-args', '--params-file', str(CONFIG)])
    for name, default in table.items():
        for value in (flat[name], node.get_parameter(name).value):
            if isinstance(default, list) and all(isinstance(v, str) for v in default):
                assert list(value) == default, name
            elif isinstance(default, list):
                assert list(value) == pytest.approx(default, rel=1e-12), name
            elif isinstance(default, float):
                assert isinstance(value, float) and value == pytest.approx(default, rel=1e-12)
            else:
                assert type(value) is type(default) and value == default, name


def test_bad_settings_fail_at_start(rclpy_context):
    with pytest.raises(ValueError, match='horizon'):
        TrajectoryNode(context=rclpy_context,
                       parameter_overrides=[Parameter('horizon', value=0.02)])
    with pytest.raises(ValueError, match="'circle' or 'sine'"):
        TrajectoryNode(context=rclpy_context, parameter_overrides=[
            Parameter('mode', value='square')])


def _run_main(*ros_args):
    command = [sys.executable, '-m', 'robust_adaptive_control.nodes.trajectory_node',
               '--ros-args', *ros_args]
    return subprocess.Popen(command, env=dict(os.environ), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_main_streams_and_shuts_down_cleanly_on_sigint(probe, spin, executor):
    process = _run_main('-p', 'start_delay:=0.0')
    try:
        spin(executor, lambda: probe.windows or process.poll() is not None, 30.0,
             'the trajectory process published no reference')
        assert process.poll() is None, process.stdout.read()
        _, samples = _samples(probe.windows[0])
        assert_allclose([math.hypot(*s[1]) for s in samples], 0.2, rtol=1e-9)  # on the circle
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=30.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, output
    assert 'Traceback' not in output


@pytest.mark.ros
def test_main_exits_zero_when_the_reference_has_ended():
    # start_time 0 on the system clock: the circle ended in 1970, so it exits at once.
    process = _run_main('-p', 'start_time:=0.0', '-p', 'exit_when_done:=true')
    output, _ = processes.finish(process, 60.0)
    assert process.returncode == 0, output
    assert 'the reference has ended' in output


@pytest.mark.ros
def test_main_exits_non_zero_on_invalid_parameters():
    process = _run_main('-p', 'mode:=square')
    output, _ = processes.finish(process, 60.0)
    assert process.returncode == 1
    assert "'circle' or 'sine'" in output



def test_controller_tracks_the_streamed_circle_in_lockstep(make_node, probe, spin, executor):
    make_node(TrajectoryNode, parameter_overrides=[SIM, Parameter('start_time', value=0.0)])
    make_node(ControllerNode, parameter_overrides=[SIM, Parameter('law', value='cartesian')])
    make_node(SimulatorNode, parameter_overrides=[Parameter('mode', value='lockstep')])
    tips = []
    probe.node.create_subscription(PointStamped, 'end_effector', tips.append, 1000)
    spin(executor, lambda: tips and tips[-1].header.stamp.sec >= 1, 120.0,
         'the closed loop did not reach 1 s of simulated time')
    errors = {}
    for msg in tips:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        p, _, _ = circle_reference(CircleParams(), t)
        errors[t] = math.hypot(msg.point.x - p[0], msg.point.y - p[1])
    # Theory 1.6: the arm starts 0.05 m off in x and -0.05 m in y, |e(0)| = 0.0707 m.
    first = min(errors)
    assert first < 0.01 and errors[first] == pytest.approx(0.05 * math.sqrt(2.0), abs=2e-3)
    late = [e for t, e in errors.items() if t >= 0.6]
    assert late and max(late) < 0.01


# ---------------------------------------------------------------- actuator failures


def _split_radius(passive):
    return singularity_cache.get_singularity_map(nominal_arm('default').with_passive(passive)) \
        .nonsingular_radius


def test_failed_joints_value_and_parsing():
    names, passive = ('joint1', 'joint2', 'joint3'), FULL
    assert failed_joints_value(DiagnosticStatus(values=[KeyValue(key='step', value='3')])) is None
    assert failed_joints_value(DiagnosticStatus(values=[
        KeyValue(key='failed_joints', value='joint2')])) == 'joint2'
    assert parse_failed_joints('', names, passive) == frozenset()
    assert parse_failed_joints(' joint3 , joint2', names, passive) == {1, 2}
    with pytest.raises(ValueError, match="unknown joint 'joint7'"):
        parse_failed_joints('joint1,joint7', names, passive)
    with pytest.raises(ValueError, match="unknown joint ''"):
        parse_failed_joints('joint1,', names, passive)
    with pytest.raises(ValueError, match='joint3, which has no actuator by design'):
        parse_failed_joints('joint3', names, (False, False, True))


def test_joint3_failure_on_the_default_circle_continues(make_node, probe):
    full, split = _split_radius(FULL), _split_radius(JOINT3_FAILED)
    assert (full, split) == pytest.approx((0.5, 0.49))  # docs/failover.md table
    make_node(TrajectoryNode, parameter_overrides=[SIM, START0, ACTUATED])
    probe.advance(1.0)
    probe.wait_path(full)
    probe.report('/simulator/status', 'joint3')
    status = probe.wait_status(failed_joints='joint3', failure_action='continue')
    assert status.level == DiagnosticStatus.OK
    assert status.message.startswith('after joint 3 failed, the remaining path')
    assert 'continuing' in status.message
    assert {kv.key: kv.value for kv in status.values}['passive_joints'] == 'joint3'
    probe.wait_log(Log.INFO, 'after joint 3 failed', 'continuing')
    path, _ = probe.wait_path(split)
    assert (path.color.r, path.color.g) == (pytest.approx(0.1), pytest.approx(0.8))  # green
    for now in (1.05, 2.5):  # the same circle keeps streaming
        _assert_circle(probe.advance(now), CircleParams(), 0.0)


def test_joint2_failure_brakes_and_the_reference_comes_to_rest(make_node, probe):
    make_node(TrajectoryNode, parameter_overrides=[SIM, START0, ACTUATED])
    probe.advance(1.0)
    probe.report('/simulator/status', 'joint2')
    status = probe.wait_status(failed_joints='joint2', failure_action='brake')
    assert status.level == DiagnosticStatus.ERROR
    assert 'after joint 2 failed' in status.message and 'braking' in status.message
    probe.wait_log(Log.ERROR, 'after joint 2 failed', 'braking')
    # The failure is at the node's now, 1.0 s: the reference blends to rest at the point of
    # 1.0 s over failover.blend_time = 0.5 s, and rests there from 1.5 s on.
    point = circle_reference(CircleParams(), 1.0)[0]
    expected = blend(make_circle_reference(CircleParams(), 0.0), hold(point), 1.0, 0.5)
    for now in (1.25, 1.5, 2.0):
        _, samples = _samples(probe.advance(now))
        for t, p, v, a in samples:
            assert_allclose((p, v, a), expected(t), rtol=0, atol=1e-12, err_msg=f't = {t} s')
            if t >= 1.5:
                assert_allclose((p, v, a), (point, (0.0, 0.0), (0.0, 0.0)), rtol=0, atol=1e-12)
    _, samples = _samples(probe.windows[-1])
    assert max(math.hypot(*v) for _, _, v, _ in samples) == 0.0


def test_unsafe_circle_after_joint3_failure_shrinks(make_node, probe):
    make_node(TrajectoryNode, parameter_overrides=[
        SIM, START0, ACTUATED, FAST, Parameter('circle.center', value=list(OFFSET.center)),
        Parameter('circle.radius', value=OFFSET.radius),
        Parameter('failover.policy', value='shrink')])
    probe.advance(2.5)
    probe.report('/simulator/status', 'joint3')
    status = probe.wait_status(failed_joints='joint3', failure_action='shrink')
    assert status.level == DiagnosticStatus.WARN
    assert 'shrinking to the concentric circle of radius 0.3275 m' in status.message
    # The core's decision for the same circle, split and time (test_failure_replan checks it).
    decision = replan_after_failure(nominal_arm('default').with_passive(FULL), JOINT3_FAILED,
                                    OFFSET, 2.5, 'shrink')
    assert decision.circle == replace(OFFSET, radius=decision.circle.radius)
    assert decision.circle.radius < OFFSET.radius
    for now in (2.75, 3.0, 4.5):
        _, samples = _samples(probe.advance(now))
        for t, p, v, a in samples:
            assert_allclose((p, v, a), decision.reference(t), rtol=0, atol=1e-12)
            if t >= 3.0:  # after the 0.5 s blend: on the smaller circle
                assert math.hypot(p[0] - 0.15, p[1]) == pytest.approx(decision.circle.radius)
    path, _ = probe.wait_path(_split_radius(JOINT3_FAILED))
    assert _radius(path, OFFSET.center) == pytest.approx(decision.circle.radius, rel=1e-9)


def test_malformed_failure_reports_are_logged_and_ignored(make_node, probe):
    # The default arm: joint 3 is passive by design, so it cannot fail.
    node = make_node(TrajectoryNode, parameter_overrides=[SIM, START0])
    probe.advance(1.0)
    probe.report('/simulator/status', 'joint7')
    probe.wait_log(Log.ERROR, '/simulator/status', "unknown joint 'joint7'")
    probe.report('/simulator/status', 'joint3')
    probe.wait_log(Log.ERROR, 'joint3, which has no actuator by design')
    assert node._failed == frozenset()
    assert probe.wait_status(failed_joints='', failure_action='').level == DiagnosticStatus.OK
    _assert_circle(probe.advance(1.5), CircleParams(), 0.0)


def test_invalid_failure_parameters_are_refused_with_a_reason(make_node, probe, rclpy_context):
    node = make_node(TrajectoryNode, parameter_overrides=[SIM])
    result = probe.set(Parameter('failover.policy', value='explode'))
    assert not result.successful
    assert "failover.policy must be one of ['stop', 'shrink', 'continue'] (got 'explode')" in \
        result.reason
    result = probe.set(Parameter('failover.blend_time', value=0.0))
    assert not result.successful and 'failover.blend_time must be positive' in result.reason
    assert not probe.set(Parameter('failover.margin', value=-0.01)).successful  # range
    assert not probe.set(Parameter('arm.joint_names', value=['a', 'b', 'c'])).successful  # ro
    # The former name still works for one release (deprecated): it sets failover.policy too.
    assert probe.set(Parameter('failure_policy', value='shrink')).successful
    assert node.params.config.failure_policy == 'shrink'
    assert node.get_parameter('failover.policy').value == 'shrink'
    with pytest.raises(ValueError, match='arm.joint_names must be non-empty and unique'):
        TrajectoryNode(context=rclpy_context, parameter_overrides=[
            Parameter('arm.joint_names', value=['joint1', 'joint1', 'joint3'])])


def test_controller_reports_join_the_simulator_reports(make_node, probe):
    make_node(TrajectoryNode, parameter_overrides=[SIM, START0, ACTUATED])
    probe.advance(1.0)
    probe.report('/controller/failures', 'joint3')
    probe.wait_status(failed_joints='joint3', failure_action='continue')
    probe.wait_path(_split_radius(JOINT3_FAILED))
    # The union of both sources: joints 2 and 3 failed, one actuator left: brake, no map.
    probe.report('/simulator/status', 'joint2')
    status = probe.wait_status(failed_joints='joint2,joint3', failure_action='brake')
    assert 'fewer than 2 actuators remain' in status.message
    probe.wait_path(0.0)
    result = probe.set(Parameter('circle.radius', value=0.1))
    assert not result.successful and 'fewer than 2 actuators remain' in result.reason
    # Restores: the reference is kept, the map follows the remaining failures.
    probe.report('/simulator/status', '')
    probe.wait_status(failed_joints='joint3', passive_joints='joint3')
    probe.wait_path(_split_radius(JOINT3_FAILED))
    probe.report('/controller/failures', '')
    probe.wait_status(failed_joints='', passive_joints='', failure_action='')
    probe.wait_path(_split_radius(FULL))
    probe.wait_log(Log.INFO, 'joint3 restored; the current reference is kept')
    point = circle_reference(CircleParams(), 1.0)[0]
    _, samples = _samples(probe.advance(2.0))  # still the stop of the brake
    assert_allclose(samples[0][1], point, rtol=0, atol=1e-12)


def test_failure_before_a_start_is_checked_at_the_start(make_node, probe):
    # R = 0.35 m reaches 0.50 m: refused even for the fully actuated arm.
    make_node(TrajectoryNode, parameter_overrides=[
        SIM, ACTUATED, FAST, Parameter('circle.center', value=list(OFFSET.center)),
        Parameter('circle.radius', value=0.35)])
    probe.wait_status(streaming='false')
    probe.report('/simulator/status', 'joint3')
    probe.wait_log(Log.WARN, 'joint3 failed before any reference was streamed')
    # Safe for the fully actuated arm, not for the split without joint 3 (0.490 m disc).
    result = probe.set(Parameter('circle.radius', value=OFFSET.radius))
    assert not result.successful and 'the nonsingular disc has radius 0.490 m' in result.reason
    assert probe.set(Parameter('circle.radius', value=0.3)).successful
    probe.wait_status(streaming='true', failed_joints='joint3')


def test_failure_maps_are_prefetched_in_circle_mode_only(make_node, monkeypatch):
    calls = []
    monkeypatch.setattr(trajectory_node, 'prefetch_failure_maps',
                        lambda arm, eps_d: calls.append((arm.passive, eps_d)) or 3)
    make_node(TrajectoryNode, parameter_overrides=[ACTUATED])
    assert calls == [(FULL, 0.01)]
    make_node(TrajectoryNode, parameter_overrides=[
        ACTUATED, Parameter('prefetch_failure_maps', value=False)],
        cli_args=['--ros-args', '-r', '__node:=trajectory_2'])
    make_node(TrajectoryNode, parameter_overrides=[ACTUATED, Parameter('mode', value='sine')],
              cli_args=['--ros-args', '-r', '__node:=trajectory_3'])
    assert calls == [(FULL, 0.01)]


def test_sine_mode_ignores_failures(make_node, probe):
    params = SineParams(amplitude=0.8, omega=0.5)
    make_node(TrajectoryNode, parameter_overrides=[
        SIM, START0, Parameter('mode', value='sine'),
        Parameter('sine.amplitude', value=params.amplitude),
        Parameter('sine.omega', value=params.omega)])
    probe.advance(1.0)
    probe.report('/simulator/status', 'joint1')
    probe.wait_log(Log.INFO, 'sine mode: actuator failures do not change the reference')
    _, samples = _samples(probe.advance(2.0))
    for t, p, v, a in samples:
        assert_allclose((p[0], v[0], a[0]), sine_reference(params, t), rtol=0, atol=1e-12)
