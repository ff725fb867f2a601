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
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes.conversions import failed_joints_value
from robust_adaptive_control.nodes.conversions import seconds_to_ns
from robust_adaptive_control.nodes.failure_status import parse_failed_joints
from robust_adaptive_control.nodes.params import ValidatedParameters
from robust_adaptive_control.nodes.qos import REFERENCE_QOS
from robust_adaptive_control.nodes.qos import STATUS_QOS
from robust_adaptive_control.nodes.reference_conversions import ARM_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import JOINT_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import window_to_trajectory
from robust_adaptive_control.nodes.trajectory_config import build_config
from robust_adaptive_control.nodes.trajectory_config import CIRCLE_NAMES
from robust_adaptive_control.nodes.trajectory_config import SINE_NAMES
from robust_adaptive_control.nodes.trajectory_config import SINE_RUN_TIME
from robust_adaptive_control.nodes.trajectory_config import TABLE
from robust_adaptive_control.nodes.trajectory_config import TrajectoryConfig
from robust_adaptive_control.planning.circle import circle_path_samples
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.failure_replan import Decision
from robust_adaptive_control.planning.failure_replan import failed_joints_phrase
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
from robust_adaptive_control.planning.singularity import check_circle
from robust_adaptive_control.planning.singularity import SingularityMap
from robust_adaptive_control.planning.singularity_cache import get_singularity_map
from robust_adaptive_control.units import NS_PER_S
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker
from visualization_msgs.msg import MarkerArray

NODE_NAME = 'trajectory'
DIAGNOSTICS_PERIOD = 1.0  # s, steady clock: the status is published even while sim time stops
MARKER_SAMPLES = 360  # points per marker circle (1 deg apart)
MARKER_WIDTH = 0.005  # m, LINE_STRIP line width
STATUS_NAME = f'{NODE_NAME}: reference'
PATH_QOS = REFERENCE_QOS
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
# Failure sources (relative names, remappable): DiagnosticStatus with the key failed_joints.
FAILURE_TOPICS = ('simulator/status', 'controller/failures')
THROTTLE = 10.0  # s between two log lines about the same malformed message of one source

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
