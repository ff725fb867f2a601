"""
Trajectory node: streams the checked circle (or the MRAC sine) on ``reference`` ahead of time.

The reference logic is the core's (:mod:`robust_adaptive_control.planning.reference_source`):
the node converts parameters into a plan, samples windows of it with
:func:`..planning.reference_stream.sample_window` on its clock (sim time under
``use_sim_time``), and publishes them, the planned path with the nonsingular region boundary
(``~/path``, latched) and a ``diagnostics`` status that names the reason of every refusal.
A circle refused at start publishes no reference at all; the node stays alive so that a valid
``ros2 param set`` starts it. Actuator failures reported on ``simulator/status`` and
``controller/failures`` (key ``failed_joints``) re-plan the remaining circle for the new
active/passive split with :func:`..planning.failure_replan.replan_after_failure`. See
docs/trajectory.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
import math
from time import monotonic
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import Point
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.clock import JumpThreshold
from rclpy.clock import TimeJump
from rclpy.duration import Duration
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes.conversions import failed_joints_value
from robust_adaptive_control.nodes.conversions import parse_failed_joints
from robust_adaptive_control.nodes.conversions import seconds_to_ns
from robust_adaptive_control.nodes.params import ValidatedParameters
from robust_adaptive_control.nodes.qos import REFERENCE_QOS
from robust_adaptive_control.nodes.qos import STATUS_QOS
from robust_adaptive_control.nodes.reference_conversions import ARM_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import JOINT_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import window_to_trajectory
from robust_adaptive_control.planning import limits as motion_limits
from robust_adaptive_control.planning.circle import circle_path_samples
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.failure_replan import Decision
from robust_adaptive_control.planning.failure_replan import DEFAULT_BLEND_TIME
from robust_adaptive_control.planning.failure_replan import DEFAULT_MARGIN
from robust_adaptive_control.planning.failure_replan import failed_joints_phrase
from robust_adaptive_control.planning.failure_replan import POLICIES
from robust_adaptive_control.planning.failure_replan import prefetch_failure_maps
from robust_adaptive_control.planning.failure_replan import replan_after_failure
from robust_adaptive_control.planning.failure_replan import TASK_DIM
from robust_adaptive_control.planning.reference_source import change_plan
from robust_adaptive_control.planning.reference_source import describe
from robust_adaptive_control.planning.reference_source import Plan
from robust_adaptive_control.planning.reference_source import plan_circle
from robust_adaptive_control.planning.reference_source import plan_sine
from robust_adaptive_control.planning.reference_source import Verdict
from robust_adaptive_control.planning.reference_stream import sample_window
from robust_adaptive_control.planning.sine import SineParams
from robust_adaptive_control.planning.singularity import check_circle
from robust_adaptive_control.planning.singularity import SingularityMap
from robust_adaptive_control.planning.singularity_cache import get_singularity_map
from robust_adaptive_control.settings import ParamSpec
from robust_adaptive_control.units import NS_PER_S
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker
from visualization_msgs.msg import MarkerArray

NODE_NAME = 'trajectory'
MODES = ('circle', 'sine')
SINE_RUN_TIME = 150.0  # s, theory 4.2: the single-joint run, the sine's end for exit_when_done
DIAGNOSTICS_PERIOD = 1.0  # s, steady clock: the status is published even while sim time stops
MARKER_SAMPLES = 360  # points per marker circle (1 deg apart)
MARKER_WIDTH = 0.005  # m, LINE_STRIP line width
STATUS_NAME = f'{NODE_NAME}: reference'
PATH_QOS = REFERENCE_QOS
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
CIRCLE_NAMES = ('circle.center', 'circle.radius', 'circle.period', 'circle.phase',
                'circle.laps')
SINE_NAMES = ('sine.amplitude', 'sine.omega')
# Failure sources (relative names, remappable): DiagnosticStatus with the key failed_joints.
FAILURE_TOPICS = ('simulator/status', 'controller/failures')
THROTTLE = 10.0  # s between two log lines about the same malformed message of one source
_NOMINAL = nominal_arm('default')
_DEFAULT_CIRCLE = CircleParams()
_DEFAULT_SINE = SineParams()
_CIRCLE_LIMITS = motion_limits.CIRCLE_LIMITS
_SINE_LIMITS = motion_limits.SINE_LIMITS

TABLE = (
    ParamSpec('mode', 'circle', "reference kind: 'circle' (tip circle, joint_names x, y; m) or "
              "'sine' (MRAC input r, joint_names r; rad)", read_only=True,
              constraints='circle | sine'),
    ParamSpec('circle.center', list(_DEFAULT_CIRCLE.center), 'circle centre c (x, y) in the arm '
              'base frame (m), two finite values'),
    ParamSpec('circle.radius', _DEFAULT_CIRCLE.radius, 'circle radius R (m), > 0',
              range=(0.0, 10.0)),
    ParamSpec('circle.period', _DEFAULT_CIRCLE.period, 'time per lap T (s), > 0 (rest-to-rest '
              'quintic timing over laps * T)', range=(0.0, 3600.0)),
    ParamSpec('circle.phase', _DEFAULT_CIRCLE.phase, 'start angle phi_0 of the tip on the '
              'circle, measured at the centre (rad)', range=(-2.0 * math.pi, 2.0 * math.pi)),
    ParamSpec('circle.laps', _DEFAULT_CIRCLE.laps, 'number of laps (-), >= 1',
              range=(1, 1000)),
    ParamSpec('circle.max_speed', _CIRCLE_LIMITS.speed, 'largest peak tip speed a circle may '
              'ask for (m/s), > 0: a faster circle (short period, large radius) is refused '
              'with the shortest period that fits', range=(1e-6, 100.0)),
    ParamSpec('circle.max_acceleration', _CIRCLE_LIMITS.acceleration, 'largest peak tip '
              'acceleration a circle may ask for (m/s^2), > 0', range=(1e-6, 1e4)),
    ParamSpec('start_delay', 1.0, 'delay from the node start to the motion start when '
              'start_time is negative (s), >= 0', read_only=True, range=(0.0, 3600.0)),
    ParamSpec('start_time', -1.0, 'motion start on the node clock (s; sim time under '
              'use_sim_time); negative: node clock at start + start_delay', read_only=True),
    ParamSpec('sine.amplitude', _DEFAULT_SINE.amplitude, 'sine mode: amplitude A of '
              'r = A sin(omega t) (rad)', range=(-100.0, 100.0)),
    ParamSpec('sine.omega', _DEFAULT_SINE.omega, 'sine mode: angular frequency omega (rad/s), '
              '> 0', range=(0.0, 1000.0)),
    ParamSpec('sine.max_rate', _SINE_LIMITS.speed, 'sine mode: largest peak rate |A| omega of '
              'the command (rad/s), > 0', range=(1e-6, 1e4)),
    ParamSpec('sine.max_acceleration', _SINE_LIMITS.acceleration, 'sine mode: largest peak '
              'acceleration |A| omega^2 of the command (rad/s^2), > 0', range=(1e-6, 1e6)),
    ParamSpec('eps_d', 0.01, 'singularity threshold on |det(D_a D_a^T)| of the planner (SI '
              'units of D_a D_a^T), >= 0', read_only=True, range=(0.0, 1e6)),
    ParamSpec('arm.link_lengths', list(_NOMINAL.lengths), "planner's arm: link lengths l_i "
              '(m)', read_only=True),
    ParamSpec('arm.com', list(_NOMINAL.com), "planner's arm: joint-to-centre-of-mass "
              'distances lc_i (m)', read_only=True),
    ParamSpec('arm.masses', list(_NOMINAL.masses), "planner's arm: nominal link masses (kg)",
              read_only=True),
    ParamSpec('arm.inertias', list(_NOMINAL.inertias), "planner's arm: nominal link inertias "
              'about their centre of mass (kg m^2)', read_only=True),
    ParamSpec('arm.passive_joints', list(_NOMINAL.passive), "planner's arm: true for each "
              'joint without an actuator by design, in joint order', read_only=True),
    ParamSpec('arm.joint_names', [f'joint{i + 1}' for i in range(_NOMINAL.n)], "planner's arm: "
              'joint names as used in failed_joints of the failure reports, one unique name '
              'per link, in joint order', read_only=True),
    ParamSpec('failover.policy', 'stop', 'what to stream when the remaining circle is not '
              "nonsingular for the split left by an actuator failure: 'stop' (come to rest at "
              "the reference point of the failure), 'shrink' (largest safe concentric circle, "
              "else stop) or 'continue' (keep it); a point already unsafe always brakes",
              constraints='stop | shrink | continue', renamed_from='failure_policy'),
    ParamSpec('failover.blend_time', DEFAULT_BLEND_TIME, 'length of the stop or shrink '
              'transition after an actuator failure (s), > 0', range=(0.0, 60.0),
              renamed_from='failure_blend_time'),
    ParamSpec('failover.margin', DEFAULT_MARGIN, 'clearance of a shrunk circle from the '
              'semi-singular region of the new split (m), >= 0', range=(0.0, 1.0),
              renamed_from='failure_margin'),
    ParamSpec('prefetch_failure_maps', True, 'circle mode: load the singularity maps of the '
              'splits one actuator failure away at start, so that a re-plan never waits for a '
              'map', read_only=True),
    ParamSpec('sample_period', 0.01, 'time between reference samples (s), > 0',
              read_only=True, range=(1e-4, 1.0)),
    ParamSpec('horizon', 1.0, 'time covered by each window after its first sample (s), longer '
              'than one publish period', read_only=True, range=(0.0, 60.0)),
    ParamSpec('publish_rate', 20.0, 'windows per second on the node clock (Hz), > 0',
              read_only=True, range=(0.01, 1000.0)),
    ParamSpec('blend_time', 0.5, 'length of the smooth transition after an accepted run-time '
              'change (s), > 0', range=(0.0, 60.0)),
    ParamSpec('frame_id', 'base_link', 'frame of the reference and the ~/path markers (the '
              'arm base frame)', read_only=True),
    ParamSpec('exit_when_done', False, 'exit (status 0) settle_time after the end of the '
              'reference; a refused start never ends', read_only=True),
    ParamSpec('duration', 0.0, 'length of the reference from its start, for exit_when_done '
              f'(s); 0: laps * period for the circle, {SINE_RUN_TIME} s for the sine',
              read_only=True, range=(0.0, 1e6)),
    ParamSpec('settle_time', 0.5, 'time after the end of the reference before exit_when_done '
              'exits (s)', read_only=True, range=(0.0, 3600.0)),
)


@dataclass(frozen=True)
class TrajectoryConfig:
    """
    The node's settings, validated (each invalid value raises ``ValueError`` with a sentence).

    :param mode: 'circle' or 'sine'.
    :param circle: the circle geometry and timing.
    :param sine: the sine command.
    :param arm: the planner's (nominal) arm data.
    :param eps_d: singularity threshold.
    :param start_time: motion start (s), negative: now + ``start_delay``.
    :param start_delay: (s).
    :param sample_period: (s).
    :param horizon: (s).
    :param publish_period: 1 / publish_rate (s).
    :param blend_time: (s).
    :param frame_id: frame of the reference and markers.
    :param exit_when_done: exit after the reference ends.
    :param duration: reference length for exit_when_done (s), 0 = the mode's own.
    :param settle_time: (s).
    :param joint_names: joint names of the arm, one per link (failure reports name them).
    :param failure_policy: one of ``POLICIES``: what to do when the remaining circle is unsafe
        for the split left by a failure.
    :param failure_blend_time: stop or shrink transition after a failure (s).
    :param failure_margin: clearance of a shrunk circle from the semi-singular region (m).
    :param prefetch_failure_maps: load the maps of the splits one failure away at start.
    """

    mode: str
    circle: CircleParams
    sine: SineParams
    arm: PlanarArmParams
    eps_d: float
    start_time: float
    start_delay: float
    sample_period: float
    horizon: float
    publish_period: float
    blend_time: float
    frame_id: str
    exit_when_done: bool
    duration: float
    settle_time: float
    joint_names: tuple[str, ...]
    failure_policy: str
    failure_blend_time: float
    failure_margin: float
    prefetch_failure_maps: bool

    @property
    def geometry(self) -> CircleParams | SineParams:
        """The geometry of the active mode."""
        return self.circle if self.mode == 'circle' else self.sine


def build_config(p: Mapping[str, Any]) -> TrajectoryConfig:
    """
    Build the settings from parameter values (names as declared); the core validates.

    :param p: parameter values by name (plain Python, arrays as tuples).
    :return: the settings.
    :raises ValueError: with a sentence naming the invalid value.
    """
    if p['mode'] not in MODES:
        raise ValueError(f"mode must be 'circle' or 'sine' (got {p['mode']!r})")
    if p['blend_time'] <= 0.0:
        raise ValueError(f"blend_time must be positive (got {p['blend_time']} s)")
    publish_period = 1.0 / p['publish_rate']
    if p['horizon'] < publish_period + p['sample_period']:
        raise ValueError(
            f"horizon ({p['horizon']} s) must exceed one publish period ({publish_period} s) "
            f"plus one sample period ({p['sample_period']} s), or the stream has gaps")
    arm = PlanarArmParams(lengths=p['arm.link_lengths'], com=p['arm.com'],
                          masses=p['arm.masses'], inertias=p['arm.inertias'],
                          passive=p['arm.passive_joints'])
    names = tuple(p['arm.joint_names'])
    if len(names) != arm.n or any(not name for name in names) or len(set(names)) != arm.n:
        raise ValueError(f'arm.joint_names needs one unique, non-empty name per link ({arm.n}); '
                         f'got {list(names)}')
    if p['failover.policy'] not in POLICIES:
        raise ValueError(f"failover.policy must be one of {list(POLICIES)} (got "
                         f"{p['failover.policy']!r})")
    blend, margin = p['failover.blend_time'], p['failover.margin']
    if not blend > 0.0:
        raise ValueError(f'failover.blend_time must be positive (got {blend} s)')
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ValueError(f'failover.margin must be zero or positive (got {margin} m)')
    circle = CircleParams(center=p['circle.center'], radius=p['circle.radius'],
                          period=p['circle.period'], phase=p['circle.phase'],
                          laps=p['circle.laps'])
    sine = SineParams(amplitude=p['sine.amplitude'], omega=p['sine.omega'])
    if p['mode'] == 'circle':
        motion_limits.check_circle(circle, motion_limits.MotionLimits(
            p['circle.max_speed'], p['circle.max_acceleration']))
    else:
        motion_limits.check_sine(sine, motion_limits.MotionLimits(
            p['sine.max_rate'], p['sine.max_acceleration']))
    return TrajectoryConfig(
        mode=p['mode'], circle=circle, sine=sine, arm=arm,
        eps_d=p['eps_d'], start_time=p['start_time'], start_delay=p['start_delay'],
        sample_period=p['sample_period'], horizon=p['horizon'], publish_period=publish_period,
        blend_time=p['blend_time'], frame_id=p['frame_id'],
        exit_when_done=p['exit_when_done'], duration=p['duration'],
        settle_time=p['settle_time'], joint_names=names, failure_policy=p['failover.policy'],
        failure_blend_time=p['failover.blend_time'], failure_margin=p['failover.margin'],
        prefetch_failure_maps=p['prefetch_failure_maps'])


def _line_strip(marker_id: int, ns: str, frame_id: str, points: Any,
                rgba: tuple[float, float, float, float]) -> Marker:
    """Build a closed LINE_STRIP through ``points`` (m, shape (N, 2)) in the plane z = 0."""
    marker = Marker(ns=ns, id=marker_id, type=Marker.LINE_STRIP, action=Marker.ADD)
    marker.header.frame_id = frame_id
    marker.pose.orientation.w = 1.0
    marker.scale.x = MARKER_WIDTH
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = rgba
    marker.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in points]
    marker.points.append(marker.points[0])
    return marker


def path_markers(circle: CircleParams, accepted: bool, boundary_radius: float,
                 frame_id: str) -> MarkerArray:
    """
    Draw the planned circle (green; red if refused) and the nonsingular disc boundary.

    :param circle: the circle drawn on ``ns='path'``.
    :param accepted: colour of the path: green if accepted, red if refused.
    :param boundary_radius: radius of the nonsingular disc about the base (m).
    :param frame_id: frame of both markers (stamp zero: the latest transform).
    :return: two LINE_STRIP markers.
    """
    _, points = circle_path_samples(circle, MARKER_SAMPLES)
    angle = [2.0 * math.pi * k / MARKER_SAMPLES for k in range(MARKER_SAMPLES)]
    disc = [(boundary_radius * math.cos(a), boundary_radius * math.sin(a)) for a in angle]
    colour = (0.1, 0.8, 0.2, 1.0) if accepted else (0.9, 0.1, 0.1, 1.0)
    return MarkerArray(markers=[
        _line_strip(0, 'path', frame_id, points, colour),
        _line_strip(1, 'nonsingular_boundary', frame_id, disc, (1.0, 0.6, 0.0, 1.0))])


def _scalar(sample: tuple) -> tuple[float, float, float]:
    """Take the x components of a 2-D sample: the sine command (r, r', r'')."""
    return sample[0][0], sample[1][0], sample[2][0]


class TrajectoryNode(Node):
    """
    Streams ``reference`` windows of the current plan; checks and blends run-time changes.

    :param kwargs: passed to ``Node.__init__`` (``context``, ``parameter_overrides``,
        ``cli_args`` ...).
    :raises ValueError: when a parameter value is invalid (not for a refused circle: the node
        then runs without a reference and says why).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.params = ValidatedParameters(self, TABLE, build=build_config,
                                          on_change=self._on_change)
        config = self.params.config
        self.done = False
        self._plan: Plan | None = None
        self._pending: Verdict | None = None
        self._status = (DiagnosticStatus.OK, '')
        self._names = ARM_REFERENCE_NAMES if config.mode == 'circle' else JOINT_REFERENCE_NAMES
        self._smap: SingularityMap | None = None
        self._path_pub = None
        # Failures: the latest set of each source, their union (applied), the last decision.
        self._reported = {topic: frozenset() for topic in FAILURE_TOPICS}
        self._failed: frozenset[int] = frozenset()
        self._decision: Decision | None = None
        self._run_end = -math.inf  # s: a failure never shortens an exit_when_done run
        self._logged: dict[tuple[str, str], float] = {}
        self._sine_failure_logged = False
        if config.mode == 'circle':
            # From the planning cache (memory, then disk); computed once if absent.
            self._smap = get_singularity_map(config.arm, config.eps_d)
            if config.prefetch_failure_maps:
                self._prefetch(config)
            self._path_pub = self.create_publisher(MarkerArray, '~/path', PATH_QOS)
        self._ref_pub = self.create_publisher(JointTrajectory, 'reference', REFERENCE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, 'diagnostics', DIAGNOSTICS_QOS)
        self.add_on_set_parameters_callback(self._check_change)
        self._failure_subs = [
            self.create_subscription(DiagnosticStatus, topic, partial(self._on_report, topic),
                                     STATUS_QOS) for topic in FAILURE_TOPICS]
        self._start(config, self._first_start_time(config))
        self.create_timer(config.publish_period, self._publish_reference)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._jump = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=True),
            post_callback=self._on_time_jump)

    # ------------------------------------------------------------------ start and changes

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds / NS_PER_S

    def _first_start_time(self, config: TrajectoryConfig) -> float:
        if config.start_time >= 0.0:
            return config.start_time
        return self._now() + config.start_delay

    def _start(self, config: TrajectoryConfig, t_start: float) -> None:
        if config.mode == 'sine':
            verdict = plan_sine(config.sine, t_start)
        else:
            verdict = plan_circle(config.circle, t_start, self._smap)
        if verdict.ok:
            self._accept(verdict)
            return
        self.get_logger().error(f'no reference is published: {verdict.reason}; set a valid '
                                'circle (ros2 param set) to start it')
        self._status = (DiagnosticStatus.ERROR, f'no reference: {verdict.reason}')
        self._publish_path(config.circle, accepted=False)
        self._publish_diagnostics()

    def _accept(self, verdict: Verdict) -> None:
        self._plan = verdict.plan
        self.get_logger().info(verdict.reason)
        self._status = (DiagnosticStatus.OK, verdict.reason)
        if isinstance(verdict.plan.geometry, CircleParams):
            self._publish_path(verdict.plan.geometry, accepted=True)
        self._publish_reference()
        self._publish_diagnostics()

    def _check_change(self, parameters: list[Parameter]) -> SetParametersResult:
        """On-set callback: plan a geometry change and refuse it with the check's reason."""
        self._pending = None
        config = self.params.config
        names = CIRCLE_NAMES if config.mode == 'circle' else SINE_NAMES
        if not any(p.name in names for p in parameters):
            return SetParametersResult(successful=True)
        owned = {p.name: params.plain(p.value) for p in parameters if p.name in self.params.values}
        try:
            config = build_config({**self.params.values, **owned})
        except ValueError as err:
            return SetParametersResult(successful=False, reason=str(err))
        verdict = self._plan_change(config)
        if not verdict.ok:
            self._refused(verdict.reason)
            return SetParametersResult(successful=False, reason=verdict.reason)
        self._pending = verdict
        return SetParametersResult(successful=True)

    def _refused(self, reason: str) -> None:
        if self._plan is None:
            self.get_logger().error(f'change refused, still no reference: {reason}')
            self._status = (DiagnosticStatus.ERROR, f'no reference: {reason}')
        else:
            self.get_logger().warning(f'change refused, the reference continues: {reason}')
            self._status = (DiagnosticStatus.WARN,
                            f'streaming; the last change was refused: {reason}')
        self._publish_diagnostics()

    def _plan_change(self, config: TrajectoryConfig) -> Verdict:
        now = self._now()
        if self._smap is None:
            return Verdict(False, f'no circle can be tracked: {self._split_words()}, fewer than '
                                  f'{TASK_DIM} actuators remain')
        if self._plan is None:
            start = max(now + config.start_delay, config.start_time)
            return plan_circle(config.circle, start, self._smap)
        return change_plan(self._plan, config.geometry, now, config.blend_time, self._smap)

    def _on_change(self, config: TrajectoryConfig, changed: frozenset[str]) -> None:
        """Post-set callback: switch to the plan checked in :meth:`_check_change`."""
        pending, self._pending = self._pending, None
        if pending is not None:
            self._accept(pending)

    # ------------------------------------------------------------------ actuator failures

    def _prefetch(self, config: TrajectoryConfig) -> None:
        try:
            count = prefetch_failure_maps(config.arm, config.eps_d)
        except ValueError as err:  # a split the core refuses (e.g. a degenerate last link)
            self.get_logger().warning(f'could not load every map one failure away: {err}')
            return
        self.get_logger().debug(f'{count} singularity maps one actuator failure away loaded')

    def _on_report(self, topic: str, status: DiagnosticStatus) -> None:
        """Take the ``failed_joints`` of one source; apply the union of all sources."""
        text = failed_joints_value(status)
        if text is None:
            return
        config = self.params.config
        try:
            failed = parse_failed_joints(text, config.joint_names, config.arm.passive)
        except ValueError as err:
            self._log_malformed(topic, str(err))
            return
        self._reported[topic] = failed
        self._apply_failures(frozenset().union(*self._reported.values()))

    def _log_malformed(self, topic: str, problem: str) -> None:
        # Keyed by source and problem: rclpy's throttle keys on the call site, so one
        # repeating bad report would hide every other one.
        now, key = monotonic(), (topic, problem)
        if now - self._logged.get(key, -math.inf) < THROTTLE:
            return
        self._logged[key] = now
        name = self._failure_subs[FAILURE_TOPICS.index(topic)].topic_name
        self.get_logger().error(f'ignoring a malformed failure report on {name}: {problem}')

    def _apply_failures(self, failed: frozenset[int]) -> None:
        config = self.params.config
        gained, lost = failed - self._failed, self._failed - failed
        if not gained and not lost:
            return
        self._failed = failed
        if config.mode == 'sine':
            if not self._sine_failure_logged:
                self.get_logger().info('sine mode: actuator failures do not change the '
                                       'reference (the joint command needs no path check)')
                self._sine_failure_logged = True
            return
        try:
            self._smap = self._split_map()
            if gained:
                self._replan(gained)
            else:
                self._restored(lost)
        except ValueError as err:  # the core refuses the new split's data
            self.get_logger().error(f'cannot re-plan after {self._split_words()}: {err}; the '
                                    'reference is unchanged')
            self._status = (DiagnosticStatus.ERROR, f'cannot re-plan: {err}')
            self._publish_diagnostics()

    def _passive_mask(self) -> tuple[bool, ...]:
        passive = self.params.config.arm.passive
        return tuple(p or j in self._failed for j, p in enumerate(passive))

    def _split_words(self) -> str:
        return failed_joints_phrase(self.params.config.arm, self._passive_mask())

    def _split_map(self) -> SingularityMap | None:
        """Get the map of the current split (None when fewer than two actuators remain)."""
        config, mask = self.params.config, self._passive_mask()
        if sum(not p for p in mask) < TASK_DIM:
            return None
        return get_singularity_map(config.arm.with_passive(mask), config.eps_d)

    def _replan(self, gained: frozenset[int]) -> None:
        config = self.params.config
        if self._plan is None:
            words = (f'{self._names_of(gained)} failed before any reference was streamed; a '
                     'start is checked against the new split')
            self.get_logger().warning(words)
            self._status = (DiagnosticStatus.ERROR, f'no reference: {words}')
            self._publish_path(config.circle, accepted=False)
            self._publish_diagnostics()
            return
        self._run_end = max(self._run_end, self._plan.t_end)
        decision = replan_after_failure(
            config.arm, self._passive_mask(), self._plan, self._now(), config.failure_policy,
            config.eps_d, blend_time=config.failure_blend_time, margin=config.failure_margin)
        self._plan, self._decision = decision.plan, decision
        if decision.action == 'brake':
            self.get_logger().error(decision.reason)
            self._status = (DiagnosticStatus.ERROR, decision.reason)
        elif decision.ok:
            self.get_logger().info(decision.reason)
            self._status = (DiagnosticStatus.OK, decision.reason)
        else:
            self.get_logger().warning(decision.reason)
            self._status = (DiagnosticStatus.WARN, decision.reason)
        self._publish_path(decision.plan.geometry,
                           accepted=decision.ok or decision.action == 'shrink')
        self._publish_reference()
        self._publish_diagnostics()

    def _restored(self, lost: frozenset[int]) -> None:
        if not self._failed:
            self._decision = None
        kept = 'no reference yet' if self._plan is None else 'the current reference is kept'
        words = (f'{self._names_of(lost)} restored; {kept}, later changes are checked against '
                 f'the split with passive joints [{self._passive_names()}]')
        self.get_logger().info(words)
        if self._plan is None:
            geometry = self.params.config.circle
            self._status = (DiagnosticStatus.ERROR, f'no reference: {words}')
        else:
            geometry = self._plan.geometry
            self._status = (DiagnosticStatus.OK, words)
        accepted = self._plan is not None and self._smap is not None and check_circle(
            self._smap, geometry).ok
        self._publish_path(geometry, accepted)
        self._publish_diagnostics()

    def _names_of(self, joints: frozenset[int]) -> str:
        return ','.join(self.params.config.joint_names[j] for j in sorted(joints))

    def _passive_names(self) -> str:
        return self._names_of(frozenset(j for j, p in enumerate(self._passive_mask()) if p))

    def destroy_node(self) -> None:
        """Unregister the clock jump callback, then destroy the node."""
        self._jump.unregister()
        super().destroy_node()

    # ------------------------------------------------------------------ publishing

    def _end_time(self) -> float:
        config = self.params.config
        if config.duration > 0.0:
            return self._plan.t_start + config.duration
        if config.mode == 'sine':
            return self._plan.t_start + SINE_RUN_TIME
        return max(self._plan.t_end, self._run_end)

    def _publish_reference(self) -> None:
        if self._plan is None:
            return
        config = self.params.config
        now_ns = self.get_clock().now().nanoseconds
        # Samples on the grid t_start + k * sample_period, the first at or before now.
        origin_ns = seconds_to_ns(self._plan.t_start)
        step_ns = seconds_to_ns(config.sample_period)
        first_ns = max(0, origin_ns + (now_ns - origin_ns) // step_ns * step_ns)
        window = sample_window(self._sampled, first_ns / NS_PER_S, config.horizon,
                               config.sample_period)
        self._ref_pub.publish(window_to_trajectory(window, self._names, config.frame_id))
        if config.exit_when_done and now_ns / NS_PER_S >= self._end_time() + config.settle_time:
            if not self.done:
                self.get_logger().info('the reference has ended: exiting (exit_when_done)')
            self.done = True

    def _sampled(self, t: float) -> tuple:
        """Sample the plan at ``t`` (s): 2-tuples (x, y) for the circle, floats r for the sine."""
        sample = self._plan.reference(t)
        return sample if self._names is ARM_REFERENCE_NAMES else _scalar(sample)

    def _on_time_jump(self, jump: TimeJump) -> None:
        """Re-publish from the new now after a clock change or a backward jump (sim reset)."""
        self._publish_reference()

    def _publish_path(self, circle: CircleParams, accepted: bool) -> None:
        # No map (fewer than two actuators left): no nonsingular region, a zero-radius boundary.
        radius = 0.0 if self._smap is None else self._smap.nonsingular_radius
        self._path_pub.publish(path_markers(circle, accepted, radius,
                                            self.params.config.frame_id))

    def _publish_diagnostics(self) -> None:
        level, message = self._status
        values = [KeyValue(key='mode', value=self.params.config.mode),
                  KeyValue(key='streaming', value=str(self._plan is not None).lower())]
        if self._plan is not None:
            values += [KeyValue(key='reference', value=describe(self._plan.geometry)),
                       KeyValue(key='t_start', value=f'{self._plan.t_start:.9f}'),
                       KeyValue(key='t_end', value=f'{self._plan.t_end:.9f}')]
        values += [KeyValue(key='failed_joints', value=self._names_of(self._failed)),
                   KeyValue(key='passive_joints', value=self._passive_names()),
                   KeyValue(key='failure_action',
                            value='' if self._decision is None else self._decision.action)]
        status = DiagnosticStatus(level=level, name=STATUS_NAME, message=message,
                                  hardware_id=self.get_name(), values=values)
        diag = DiagnosticArray(status=[status])
        diag.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(diag)


def spin_until_done(node: TrajectoryNode, executor: Executor, period: float = 0.1) -> None:
    """
    Spin until shutdown, or until the reference has ended when ``exit_when_done`` is set.

    :param period: longest wait per ``spin_once`` (s).
    """
    while params.running(node) and not node.done:
        executor.spin_once(timeout_sec=period)


def main(args: list[str] | None = None) -> int:
    """Run the trajectory node until Ctrl-C (or the reference ends, with exit_when_done)."""
    return params.main(TrajectoryNode, args, spin=spin_until_done, restore_signals=False)


if __name__ == '__main__':
    raise SystemExit(main())
