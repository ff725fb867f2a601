"""
Controller node: one control law of the core behind the team's topics, parameters and services.

Per received ``joint_states`` stamp it publishes exactly one ``effort_commands`` message, computed
from that state and the buffered ``reference`` evaluated at the state's stamp (see
docs/controller.md). The law itself lives in :mod:`robust_adaptive_control.control`; this file
only converts messages, parameters and services, and applies the safety rules:

- no ``joint_states`` for ``state_timeout`` s (wall clock) after at least one was received: a
  watchdog timer publishes zero effort while the condition lasts;
- a state with a non-finite value, a wrong length or unknown/missing joint names: answered with
  zero effort, and the field is named in a throttled error;
- a state the reference does not cover yet waits (lockstep simulators wait with it); after
  ``reference_timeout`` s (wall clock) without coverage the law runs on the nearest buffered
  reference point with zero velocity and acceleration (zero effort if no reference ever came);
- a step that the law flags singular (|det(Dhat_a Dhat_a^T)| < eps_d) is saturated by the law
  and warned about here.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable
from collections.abc import Sequence
import gc
from math import isfinite
import sys
from time import monotonic
from typing import Any
from typing import NamedTuple

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.executors import Executor
from rclpy.experimental import EventsExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.task import Future
from robust_adaptive_control.control import timing
from robust_adaptive_control.control.failover import FailoverLaw
from robust_adaptive_control.control.timing import LatePolicy
from robust_adaptive_control.control.timing import PlannedRejoin
from robust_adaptive_control.control.timing import StateTiming
from robust_adaptive_control.nodes import scheduling
from robust_adaptive_control.nodes.controller_config import build_setup
from robust_adaptive_control.nodes.controller_config import ControllerSetup
from robust_adaptive_control.nodes.controller_config import NODE_NAME
from robust_adaptive_control.nodes.controller_config import REFERENCE_NAMES
from robust_adaptive_control.nodes.controller_config import TABLE
from robust_adaptive_control.nodes.conversions import fill_float64_array
from robust_adaptive_control.nodes.conversions import float64_array_message
from robust_adaptive_control.nodes.conversions import status_values
from robust_adaptive_control.nodes.conversions import tag_command
from robust_adaptive_control.nodes.failure_status import FAILED_JOINTS_KEY
from robust_adaptive_control.nodes.failure_status import failures_report
from robust_adaptive_control.nodes.failure_status import parse_failed_joints
from robust_adaptive_control.nodes.failure_status import status_change
from robust_adaptive_control.nodes.failure_status import switch_sentence
from robust_adaptive_control.nodes.params import main as run_node
from robust_adaptive_control.nodes.params import running
from robust_adaptive_control.nodes.params import ValidatedParameters
from robust_adaptive_control.nodes.qos import NEWEST_STATE_QOS
from robust_adaptive_control.nodes.qos import REFERENCE_QOS
from robust_adaptive_control.nodes.qos import STATE_PUBLISHER_QOS
from robust_adaptive_control.nodes.qos import STATUS_QOS
from robust_adaptive_control.nodes.reference_conversions import serialized_joint_state
from robust_adaptive_control.nodes.reference_conversions import serialized_joint_state_effort
from robust_adaptive_control.nodes.reference_conversions import serialized_trajectory_to_window
from robust_adaptive_control.planning.reference_stream import Coverage
from robust_adaptive_control.planning.reference_stream import ReferenceBuffer
from robust_adaptive_control.units import NS_PER_S
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

SPIN_PERIOD = 0.5  # s, longest time in C++ between two context checks
WATCHDOG_PERIOD = 0.02  # s, steady clock: staleness and reference-timeout checks
DIAGNOSTICS_PERIOD = 1.0  # s, steady clock
THROTTLE = 1.0  # s between two log lines on one topic
LATE_LOG_PERIOD = 10.0  # s between two log lines on late or stale states (diagnostics count all)
FRESH_VERDICT = timing.TimingVerdict(timing.FRESH, 0.0, 0)
TOTAL_KEYS = ('steps', 'late', 'stale', 'old', 'stalls', 'missed', 'rejected')
PRUNE_MARGIN = 1.0  # s of reference kept behind the newest answered stamp


_LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
           'error': DiagnosticStatus.ERROR}


class _Pending(NamedTuple):
    key: tuple[int, int]  # (sec, nanosec) of the stamp
    t: float
    q: tuple[float, ...]
    qd: tuple[float, ...]
    effort: tuple[float, ...] | None = None  # failover only: applied efforts, joint order
    timing: timing.TimingVerdict | None = None  # the state's class (control/timing.py)


class _Counters:
    """Event counts over one diagnostics period."""

    def __init__(self) -> None:
        self.steps = 0
        self.saturated = 0
        self.singular = 0
        self.rejected = 0
        self.held = 0
        self.warnings = 0
        self.late = 0
        self.stale = 0
        self.old = 0
        self.stalls = 0
        self.missed = 0


class ControllerNode(Node):
    """
    The ``controller`` node (topics, parameters and services in docs/controller.md).

    :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``cli_args``,
        ``parameter_overrides``, ...).
    :raises ValueError: when the parameters do not make a valid law (the core's sentence).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.params = ValidatedParameters(self, TABLE, build=build_setup,
                                          on_change=self._reconfigure)
        self._values = self.params.values
        self.law = self.params.config.law
        self.model = self.params.config.model
        self._failover = isinstance(self.law, FailoverLaw)
        self._setup_state_reading()
        self._setup_reference()
        self._counters = _Counters()
        self._total_steps = 0
        self._totals = dict.fromkeys(TOTAL_KEYS, 0)
        self._timing = StateTiming(self.params.config.timing)
        self._late = LatePolicy(self.law, self.params.config.timing)
        if self._late.plan_error:
            self.get_logger().warning(f'{self._late.plan_error}: after a stall the blend back to '
                                      f'the reference is the plain one')
        self._last_t = float('-inf')
        self._answered: tuple[int, int] | None = None
        self._pending: _Pending | None = None
        self._waiting_since: float | None = None
        self._holding = False
        self._received_at: float | None = None
        self._stale = False
        self._logged: dict[str, float] = {}
        self._last_diag = monotonic()
        self._apply_timeouts()
        self._make_interfaces()
        if self._failover:
            self._make_failover_interfaces()

    def _reconfigure(self, setup: ControllerSetup, changed: frozenset[str]) -> None:
        """Hand accepted gains to the running law (next step on; estimates stay)."""
        self.law.set_gains(setup.gains)
        self._timing.settings = setup.timing
        self._late.settings = setup.timing
        if self._failover:
            self.law.brake_gain = self._values['failover.brake_gain']
        self._apply_timeouts()
        self.get_logger().info(f'parameters changed: {sorted(changed)}')

    def _apply_timeouts(self) -> None:
        self._state_timeout = self._values['state_timeout']
        self._reference_timeout = self._values['reference_timeout']

    # ---- set-up -----------------------------------------------------------------------------

    def _setup_state_reading(self) -> None:
        self._joint_names = (tuple(self._values['arm.joint_names']) if self.model == 'arm'
                             else (self._values['joint.joint_name'],))
        self._n = len(self._joint_names)
        self._order_cache: dict[tuple[str, ...], tuple[int, ...]] = {}
        self._dt = self._values['dt']
        # Safety zeros answer no state (tag 'none'): a lockstep simulator never steps on them,
        # a realtime one applies its own timeout policy instead (docs/simulator.md).
        self._zero = float64_array_message(self.law.n_commands, tagged=True)
        self._command = float64_array_message(self.law.n_commands, tagged=True)
        self._state_msg = JointState(name=list(self.law.signal_names))

    def _setup_reference(self) -> None:
        self._reference_names = REFERENCE_NAMES[self.model]
        self._buffer = ReferenceBuffer(len(self._reference_names))
        self._scalar = self.model == 'joint'
        self._reference_fn: Callable = (self._buffer.evaluate_scalar if self._scalar
                                        else self._buffer.evaluate)

    def _make_interfaces(self) -> None:
        self._command_pub = self.create_publisher(Float64MultiArray, 'effort_commands',
                                                  STATE_PUBLISHER_QOS)
        self._state_pub = self.create_publisher(JointState, '~/state', STATE_PUBLISHER_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        # Raw: reading the CDR bytes costs about 3 us, rclpy's deserialization about 25 us.
        self.create_subscription(JointState, 'joint_states', self._on_state, NEWEST_STATE_QOS,
                                 raw=True)
        # Raw: a 101-point window costs about 2 ms to deserialize into Python objects and
        # about 0.2 ms to read straight from CDR (nodes/reference_conversions.py).
        self.create_subscription(JointTrajectory, 'reference', self._on_reference,
                                 REFERENCE_QOS, raw=True)
        self.create_service(Trigger, '~/reset_adaptation', self._on_reset)
        self.create_service(SetBool, '~/freeze_adaptation', self._on_freeze)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(WATCHDOG_PERIOD, self._on_watchdog, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD, self._on_diagnostics, clock=steady)

    # ---- hot path ---------------------------------------------------------------------------

    def _on_state(self, data: bytes) -> None:
        now = monotonic()
        self._received_at = now
        if self._stale:
            self._stale = False
            self.get_logger().info('joint_states resumed')
        try:
            if self._failover:
                sec, nanosec, names, q, qd, effort = serialized_joint_state_effort(data)
            else:
                sec, nanosec, names, q, qd = serialized_joint_state(data)
        except ValueError as err:
            self._log('unreadable', f'joint_states ignored: {err}', error=True)
            return
        key = (sec, nanosec)
        if key == self._answered:
            return
        order = None if names == self._joint_names else self._order(names)
        n = self._n
        if order is False or len(q) != n or len(qd) != n:
            self._reject(self._shape_problem(names, q, qd))
            return
        if order is not None:
            q, qd = tuple(q[i] for i in order), tuple(qd[i] for i in order)
        if not isfinite(sum(q) + sum(qd)):
            self._reject(self._value_problem(q, qd))
            return
        t = sec + nanosec * 1e-9
        shifts = self._timing.clock_shifts
        verdict = self._timing.observe(t, now)
        kind = verdict.kind
        if self._timing.clock_shifts != shifts:
            self._log('clock shift', f'the simulation clock is '
                      f'{self._timing.clock_shift_total * 1e3:.1f} ms behind wall time in all '
                      f'(the simulator skipped periods; {self._timing.clock_shifts} shift(s)): '
                      'state ages are measured from the new offset', period=LATE_LOG_PERIOD)
        if kind is not timing.FRESH and not self._untimely(key, t, verdict):
            return
        if self._pending is not None:  # replaced before it was answered: keep its resume
            verdict = timing.carry_resume(self._pending.timing, verdict)
        if self._failover:
            self._pending = _Pending(key, t, q, qd, self._efforts(effort, order), verdict)
        else:
            self._pending = _Pending(key, t, q, qd, None, verdict)
        self._try_answer(now)

    def _untimely(self, key: tuple[int, int], t: float, verdict: timing.TimingVerdict) -> bool:
        """Count and log a state that is not fresh; return whether it is still answered."""
        counters, kind = self._counters, verdict.kind
        counters.missed += verdict.missed
        if kind is timing.OLD:
            counters.old += 1
            self._log('old', f'joint_states stamped t = {t:.6f} s ignored: not after the '
                      f'newest state read (t = {self._timing.last_t:.6f} s); '
                      f'{self._totals["old"] + counters.old} so far', period=THROTTLE)
            return False
        if kind is timing.STALE:
            counters.stale += 1
            self._log('stale state', f'state at t = {t:.6f} s not answered: '
                      f'{verdict.age * 1e3:.1f} ms old after {verdict.missed} missed step(s) '
                      f'(late.stale_age {self._timing.settings.stale_age * 1e3:g} ms); a newer '
                      'one is on its way',
                      period=LATE_LOG_PERIOD)
            return False
        if kind is timing.RESUME:
            counters.stalls += 1
            return True
        counters.late += 1
        self._log('late', f'late state at t = {t:.6f} s ({verdict.age * 1e3:.2f} ms old, '
                  f'{verdict.missed} missed step(s)): answered with the adaptation frozen; late '
                  f'states are counted in diagnostics', period=LATE_LOG_PERIOD)
        return True

    def _try_answer(self, now: float) -> None:
        if not self._command_pub.get_subscription_count():
            # Nobody would receive the command (the first samples after matching can be lost):
            # keep the state; a lockstep simulator re-publishes it, the watchdog retries.
            return
        pending = self._pending
        t = pending.t
        if self._buffer.covers(t, t + self._dt):
            if self._holding:
                self._holding = False
                self.get_logger().info('the reference covers the states again')
            self._waiting_since = None
            self._answer(pending, self._reference_fn)
            return
        if self._waiting_since is None:
            self._waiting_since = now
        if now - self._waiting_since < self._reference_timeout:
            return
        self._answer_held(pending)

    def _answer(self, pending: _Pending, reference: Callable) -> None:
        verdict = pending.timing or FRESH_VERDICT
        if verdict.kind is timing.RESUME:
            self._log_resume(pending)
        if self._failover:
            def run(ref: Callable) -> Any:
                return self._failover_step(pending, ref)
        else:
            def run(ref: Callable) -> Any:
                try:
                    return self.law.step(pending.t, pending.q, pending.qd, ref)
                except ValueError:  # a catch-up after missed steps reached before the span
                    return self.law.step(pending.t, pending.q, pending.qd, self._clamped)
        try:
            result, command = self._late.answer(verdict, pending.t, pending.q, pending.qd,
                                                reference, run)
        except ValueError:  # a rejoin starting where the reference does not cover t
            result, command = self._late.answer(verdict, pending.t, pending.q, pending.qd,
                                                self._clamped, run)
        if self._failover and command is not result.command:
            self.law.note_sent(command)  # the detector compares efforts with what was sent
        tag_command(self._command, pending.key[0] * NS_PER_S + pending.key[1])
        self._command_pub.publish(fill_float64_array(self._command, command))
        state = self._state_msg
        state.header.stamp.sec, state.header.stamp.nanosec = pending.key
        state.position = array('d', result.values)
        self._state_pub.publish(state)
        self._answered = pending.key
        self._pending = None
        if verdict.kind is timing.RESUME:
            self._log_plan(self._late.rejoin)  # after the answer: it is late enough already
        counters = self._counters
        counters.steps += 1
        if result.saturated:
            counters.saturated += 1
        if result.singular:
            counters.singular += 1
            self._log('singular', f'singular configuration at t = {pending.t:.3f} s: '
                      f'|det(Dhat_a Dhat_a^T)| < eps_d = {self._values["eps_d"]}; torques '
                      f'clipped')
        if not self._last_t <= pending.t <= self._last_t + PRUNE_MARGIN:
            self._last_t = pending.t
            self._buffer.prune(pending.t - PRUNE_MARGIN)

    # ---- actuator failures (law failover) ---------------------------------------------------

    def _make_failover_interfaces(self) -> None:
        self._switches = 0
        self._status_failed: set[int] = set()
        self._status_step = -1
        self._failures_msg = DiagnosticStatus(name=f'{self.get_name()}: actuators',
                                              hardware_id=f'{self.law.name}/{self.model}')
        self._failures_pub = self.create_publisher(DiagnosticStatus, '~/failures', STATUS_QOS)
        if self._values['failover.use_status']:
            self.create_subscription(DiagnosticStatus, 'simulator/status',
                                     self._on_simulator_status, STATUS_QOS)
        self._publish_failures()

    def _efforts(self, effort: Sequence[float], order: tuple[int, ...] | None
                 ) -> tuple[float, ...] | None:
        """Return the applied efforts in joint order, or None (no detection) if unusable."""
        if len(effort) != self._n:
            if self._values['failover.detect_from_effort']:
                self._log('effort', f'joint_states has {len(effort)} effort values for '
                          f'{self._n} joints: no failure detection from effort for this state')
            return None
        if order is not None:
            effort = tuple(effort[i] for i in order)
        if not isfinite(sum(effort)):
            self._log('effort', f'joint_states effort {list(effort)} is not finite: no failure '
                      'detection from effort for this state')
            return None
        return effort

    def _failover_step(self, pending: _Pending, reference: Callable) -> Any:
        law = self.law
        try:
            result = law.step(pending.t, pending.q, pending.qd, reference, effort=pending.effort)
        except ValueError:  # a catch-up after missed steps reached before the buffered span
            result = law.step(pending.t, pending.q, pending.qd, self._clamped,
                              effort=pending.effort)
        if len(law.switches) != self._switches:
            self._on_switches(law.switches[self._switches:])
            self._switches = len(law.switches)
        return result

    def _log_resume(self, pending: _Pending) -> None:
        settings = self._late.settings
        gap = (pending.timing.missed + 1) * settings.dt
        self.get_logger().warning(
            f'resumed after a gap of {gap:.3f} s (late.stall_gap {settings.stall_gap:g} s) at t '
            f'= {pending.t:.3f} s: rejoining the reference from the present state over '
            f'{settings.rejoin_time:g} s, adaptation frozen and torque rate limited to '
            f'{settings.torque_rate:g} N m/s meanwhile')

    def _log_plan(self, rejoin: Any) -> None:
        if isinstance(rejoin, PlannedRejoin):
            plan = rejoin.plan
            self.get_logger().info(
                f'rejoin planned for the free link in {1e3 * plan.seconds:.1f} ms ({plan.evals} '
                f'evaluations): cost {plan.plain_cost:.3g} for the plain blend, {plan.cost:.3g} '
                f'planned')
        elif rejoin is not None and rejoin.plan_error:
            self.get_logger().warning(f'rejoin with the plain blend: {rejoin.plan_error}')

    def _on_switches(self, switches: Sequence[Any]) -> None:
        for switch in switches:
            self.get_logger().warning(switch_sentence(switch, self._joint_names))
        self._publish_failures()

    def _publish_failures(self) -> None:
        """Publish ``~/failures``: which actuators the law takes as failed, and the switch."""
        law = self.law
        level, message, values = failures_report(
            self._joint_names, law.detector.failed, law.passive, law.braking,
            law.switches[-1] if law.switches else None)
        msg = self._failures_msg
        msg.level, msg.message = _LEVELS[level], message
        msg.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        self._failures_pub.publish(msg)

    def _on_simulator_status(self, msg: DiagnosticStatus) -> None:
        """Notification: joints the simulator lists as failed; a restore or reset undoes it."""
        values = status_values(msg)
        text = values.get(FAILED_JOINTS_KEY)
        if text is None:
            return
        passive = tuple(j not in self.law.actuated for j in range(self._n))
        try:
            failed = set(parse_failed_joints(text, self._joint_names, passive))
        except ValueError as err:
            self._log('status', f'simulator status ignored: {err}', error=True)
            return
        step = _number(values.get('step'))
        t = _number(values.get('sim_time'))
        change = status_change(frozenset(self._status_failed), frozenset(failed), step,
                               self._status_step,
                               bool(self.law.detector.failed or self._status_failed))
        if change.reset:
            self.get_logger().info('the simulator was reset: every actuator taken as working')
            self.law.clear_failures()
            self._switches = 0
        self._status_step = change.step
        for joint in change.restored:
            self.law.restore_joint(joint)
            self.get_logger().info(f'{self._joint_names[joint]}: actuator restored (simulator '
                                   'status); back to the law of the new split')
        for joint in change.failed:
            self.law.report_failure(joint, float('nan') if t is None else t)
        self._status_failed = failed
        if change.reset or change.restored:
            self._publish_failures()

    # ---- off the hot path -------------------------------------------------------------------

    def _answer_held(self, pending: _Pending) -> None:
        self._holding = True
        self._counters.held += 1
        if not len(self._buffer):
            self._log('no reference', f'no reference received for {self._reference_timeout} '
                      f's: zero effort')
            self._publish_zero()
            self._answered, self._pending = pending.key, None
            return
        pos, _, _ = self._buffer.nearest(pending.t)
        self._log('hold', f'the reference does not cover t = {pending.t:.3f} s (buffered span '
                  f'{self._buffer.span}); holding the reference point {pos}')
        self._answer(pending, self._hold(pos))

    def _clamped(self, t: float) -> tuple:
        """Evaluate the buffered reference at t, or hold the nearest sample (zero rates)."""
        if self._buffer.coverage(t) is Coverage.INSIDE:
            return self._reference_fn(t)
        return self._hold(self._buffer.nearest(t)[0])(t)

    def _hold(self, pos: tuple[float, ...]) -> Callable:
        if self._scalar:
            held = (pos[0], 0.0, 0.0)
        else:
            zero = (0.0,) * len(pos)
            held = (pos, zero, zero)

        def reference(t: float) -> tuple:
            return held

        return reference

    def _order(self, names: Sequence[str]) -> tuple[int, ...] | bool:
        """Index of each expected joint in ``names``; False when names are unknown or missing."""
        key = tuple(names)
        order = self._order_cache.get(key)
        if order is None:
            if sorted(key) != sorted(self._joint_names):
                return False
            order = tuple(key.index(name) for name in self._joint_names)
            self._order_cache[key] = order
        return order

    def _shape_problem(self, names: Sequence[str], q: Sequence[float],
                       qd: Sequence[float]) -> str:
        names = list(names)
        unknown = sorted(set(names) - set(self._joint_names))
        missing = [j for j in self._joint_names if j not in names]
        if unknown or missing or len(names) != len(set(names)):
            return (f'name {names}: unknown {unknown}, missing {missing}; expected '
                    f'{list(self._joint_names)}')
        for field, values in (('position', q), ('velocity', qd)):
            got = len(values)
            if got != self._n:
                return (f'{field} has {got} values; expected {self._n} '
                        f'({list(self._joint_names)})')
        return 'inconsistent message'

    def _value_problem(self, q: Sequence[float], qd: Sequence[float]) -> str:
        for field, values in (('position', q), ('velocity', qd)):
            for i, value in enumerate(values):
                if not isfinite(value):
                    return f'{field}[{i}] ({self._joint_names[i]}) is {value}'
        return 'a value is not finite'

    def _reject(self, problem: str) -> None:
        self._counters.rejected += 1
        self._log('rejected', f'joint_states rejected, zero effort: {problem}', error=True)
        self._publish_zero()
        # The stamp is not taken as answered: a foreign publisher's malformed state may carry
        # the stamp of the simulator's waiting state, whose own (valid) re-publication must
        # still be answered. The zero answers no state (a lockstep simulator ignores it).
        self._pending = None

    def _publish_zero(self) -> None:
        self._command_pub.publish(self._zero)

    def _log(self, topic: str, text: str, error: bool = False, period: float = THROTTLE) -> None:
        """
        Log a warning (or an error) at most once per ``period`` s per ``topic``; count it.

        rclpy's own throttle keys on the call site, which would let one topic hide another.
        """
        now = monotonic()
        if now - self._logged.get(topic, float('-inf')) < period:
            return
        self._logged[topic] = now
        self._counters.warnings += 1
        # One call site per severity: rclpy binds a call site to the severity of its first call
        # and raises ValueError if another severity comes through the same line.
        if error:
            self.get_logger().error(text)
        else:
            self.get_logger().warning(text)

    def _on_reference(self, data: bytes) -> None:
        try:
            names, window = serialized_trajectory_to_window(data)
            if names != self._reference_names:
                raise ValueError(f'joint_names is {list(names)}; the {self.model} '
                                 f'reference needs {list(self._reference_names)}')
            self._buffer.merge(window)
        except ValueError as err:
            self._log('reference', f'reference rejected: {err}', error=True)
            return
        if self._pending is not None:
            self._try_answer(monotonic())

    def _on_watchdog(self) -> None:
        now = monotonic()
        if self._received_at is None:
            return
        if now - self._received_at > self._state_timeout:
            self._stale = True
            self._pending = None
            self._log('stale', f'no joint_states for {now - self._received_at:.2f} s '
                      f'(state_timeout {self._state_timeout} s): zero effort')
            self._publish_zero()
        elif self._pending is not None:
            self._try_answer(now)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self.law.reset()
        response.success = True
        response.message = f'{self.law.name}: estimates back to their initial values'
        self.get_logger().info(response.message)
        return response

    def _on_freeze(self, request: SetBool.Request, response: SetBool.Response
                   ) -> SetBool.Response:
        self.law.frozen = bool(request.data)
        response.success = True
        response.message = (f'{self.law.name}: adaptation '
                            f'{"frozen" if request.data else "running"}')
        self.get_logger().info(response.message)
        return response

    def _on_diagnostics(self) -> None:
        now = monotonic()
        elapsed = max(now - self._last_diag, 1e-9)
        self._last_diag = now
        counters, self._counters = self._counters, _Counters()
        self._total_steps += counters.steps
        totals = self._totals
        for key in TOTAL_KEYS:
            totals[key] += getattr(counters, key, 0)
        level, message = self._status(counters)
        steps = counters.steps
        status = DiagnosticStatus(level=level, name=f'{self.get_name()}: control loop',
                                  message=message,
                                  hardware_id=f'{self.law.name}/{self.model}')
        values = {
            'state': message, 'rate_achieved': f'{steps / elapsed:.1f}',
            'steps': str(self._total_steps),
            'saturation_share': f'{counters.saturated / steps if steps else 0.0:.4f}',
            'singular_share': f'{counters.singular / steps if steps else 0.0:.4f}',
            'rejected_states': str(counters.rejected), 'held_reference_steps': str(counters.held),
            'warnings': str(counters.warnings), 'frozen': str(self.law.frozen).lower(),
            'reference_span': str(self._buffer.span),
            'late_states': str(totals['late']), 'stale_states': str(totals['stale']),
            'old_states': str(totals['old']), 'stalls': str(totals['stalls']),
            'missed_steps': str(totals['missed']),
            'rate_limited_steps': str(self._late.rate_limited),
            'state_age_max_ms': f'{self._timing.max_age * 1e3:.3f}',
            'clock_shifts': str(self._timing.clock_shifts),
            'clock_shift_ms': f'{self._timing.clock_shift_total * 1e3:.3f}',
            'realtime_clock': str(self._timing.realtime_clock).lower(),
            'rejoining': str(self._late.rejoining(self._latest_t())).lower(),
        }
        if self._failover:
            law = self.law
            values.update(
                failed_joints=','.join(self._joint_names[j] for j in sorted(law.detector.failed)),
                braking=str(law.braking).lower(),
                switch_time=f'{law.switches[-1].t:.9f}' if law.switches else '')
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        diag = DiagnosticArray(status=[status])
        diag.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(diag)

    def _latest_t(self) -> float:
        last = self._timing.last_t
        return float('-inf') if last is None else last

    def totals(self) -> dict[str, int]:
        """Return the counts since the start: steps, late/stale/old states, stalls, missed."""
        counters = self._counters
        out = {key: self._totals[key] + getattr(counters, key) for key in TOTAL_KEYS}
        out['rate_limited'] = self._late.rate_limited
        out['state_age_max_us'] = round(self._timing.max_age * 1e6)
        out['clock_shifts'] = self._timing.clock_shifts
        return out

    def summary(self) -> str:
        """Return :meth:`totals` as ``key=value`` pairs (logged when the node stops)."""
        return ' '.join(f'{key}={value}' for key, value in self.totals().items())

    def apply_scheduling(self) -> None:
        """Apply ``realtime_priority`` and ``cpu_affinity`` to every thread of the process."""
        priority = self._values['realtime_priority']
        cpus = self.params.config.cpus
        if priority == 0 and not cpus:
            return
        applied = scheduling.apply_scheduling(priority, cpus)
        if applied.problem is not None:
            self.get_logger().warning(
                f'realtime_priority {priority}, cpu_affinity {list(cpus)}: refused '
                f'({applied.problem}); the controller runs with normal scheduling')
            return
        self.get_logger().info(f'controller: {applied.description} (every thread)')

    def _status(self, counters: _Counters) -> tuple[bytes, str]:
        if counters.rejected:
            return DiagnosticStatus.ERROR, 'rejected: malformed joint_states, zero effort'
        if self._received_at is None:
            return DiagnosticStatus.WARN, 'stale: no joint_states yet'
        if self._stale:
            return DiagnosticStatus.WARN, 'stale: zero effort'
        if self._holding:
            return DiagnosticStatus.WARN, 'holding the nearest reference point'
        if self._pending is not None and not counters.steps:
            return DiagnosticStatus.WARN, 'waiting for the reference'
        if self._failover and self.law.detector.failed:
            failed = ', '.join(self._joint_names[j] for j in sorted(self.law.detector.failed))
            if self.law.braking:
                return DiagnosticStatus.ERROR, f'actuator failed ({failed}): braking'
            return DiagnosticStatus.WARN, f'actuator failed ({failed}): underactuated law'
        if counters.singular:
            return DiagnosticStatus.WARN, 'ok, singular configurations saturated'
        return DiagnosticStatus.OK, 'ok'


def _number(text: str | None) -> float | None:
    """Read a status value as a number; None when absent or unreadable."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if isfinite(value) else None


def spin_frozen(node: Node, executor: Executor) -> None:
    """
    Freeze the set-up objects out of the garbage collector, then spin until a stop request.

    ``gc.freeze()`` moves everything allocated so far to a permanent generation, so the
    collections that still run (of the few short-lived cycles) never walk the set-up objects;
    the long full-collection pauses (about 12 ms) go away. ``spin_until_future_complete`` on a
    future that never completes keeps the event loop in C++ for ``SPIN_PERIOD`` at a time;
    SIGINT/SIGTERM set the stop flag of :mod:`.params`, seen within that period.
    """
    if isinstance(node, ControllerNode):
        node.apply_scheduling()
    gc.collect()
    gc.freeze()
    never = Future()
    try:
        while running(node):
            executor.spin_until_future_complete(never, timeout_sec=SPIN_PERIOD)
    finally:
        if isinstance(node, ControllerNode):
            get_logger(f'{node.get_name()}.summary').info(f'final counts: {node.summary()}')


def main(args: list[str] | None = None) -> int:
    """
    Run the controller with the EventsExecutor until SIGINT/SIGTERM or shutdown.

    :param args: command line (``--ros-args -p law:=mrac ...``); default ``sys.argv``.
    :return: 0 on a clean stop, 1 when the parameters are invalid.
    """
    return run_node(ControllerNode, args, executor_factory=EventsExecutor, spin=spin_frozen,
                    restore_signals=False)


if __name__ == '__main__':
    sys.exit(main())
