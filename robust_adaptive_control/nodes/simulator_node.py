"""
Simulator node: steps :class:`.ArmPlant` or :class:`.JointPlant` at a fixed rate over ROS topics.

Two schedules (docs/simulator.md has the topic table, the parameters and the handshake):

- ``realtime``: a paced loop in :meth:`SimulatorNode.run` steps the plant at absolute wall-clock
  deadlines ``t0 + k dt`` with the latest valid command, doing the executor's work in between.
- ``lockstep``: one step per received valid command; the current state is re-published while
  the simulator waits, so a state lost at discovery is sent again.

State ``k`` carries the stamp ``t_k = k dt`` (simulation time) and, as its effort, the torque
applied over the step that ended at it (passive and failed joints 0; the disturbance is not
included). The plant classes are the same code the headless runs (:mod:`.scenarios`) step.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence
import gc
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import PointStamped
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.executors import Executor
from rclpy.experimental import EventsExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from robust_adaptive_control.dynamics.guard import PlantGuard
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.nodes import conversions
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes import scheduling
from robust_adaptive_control.nodes.loop_counts import LoopCounts
from robust_adaptive_control.nodes.loop_counts import PeriodErrors
from robust_adaptive_control.nodes.params import ValidatedParameters
from robust_adaptive_control.nodes.qos import CLOCK_QOS
from robust_adaptive_control.nodes.qos import COMMAND_QOS
from robust_adaptive_control.nodes.qos import STATE_PUBLISHER_QOS
from robust_adaptive_control.nodes.qos import STATUS_QOS
from robust_adaptive_control.nodes.realtime_pacer import RealtimePacer
from robust_adaptive_control.nodes.simulator_config import command_problem
from robust_adaptive_control.nodes.simulator_config import parameter_table
from robust_adaptive_control.nodes.simulator_config import SimulatorConfig
from robust_adaptive_control.nodes.simulator_config import tip_function
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

ANSWER_RING = 1024  # published states whose publish time is kept for the latency of their answer

STATUS_PERIOD = 1.0  # s of wall time between ~/status messages
START_CHECK_PERIOD = 0.02  # s of wall time between two checks of wait_for_subscribers
WAIT_REPORT_PERIOD = 5.0  # s of wall time between two 'still waiting' lines
STALL_WARNING = 5.0  # s of lockstep waiting before the status turns WARN and a warning is logged
THROTTLE = 1.0  # s between repeats of the same error or warning
END_CLOCK_PERIOD = 0.1  # s of wall time between re-sent final /clock messages after stop_time

STATUS_KEYS = ('model', 'mode', 'rate', 'step', 'sim_time', 'active_joints', 'passive_joints',
               'failed_joints', 'failure_times', 'scheduled_failure', 'command',
               'commands_accepted', 'commands_rejected', 'overruns',
               'republished', 'period_error_p50_us', 'period_error_p99_us',
               'period_error_max_us', 'scheduler', 'loop_steps', 'loop_on_time', 'loop_late',
               'loop_missed', 'loop_latency_p50_us', 'loop_latency_p99_us',
               'loop_latency_max_us', 'brake_steps', 'commands_ignored', 'commands_clamped',
               'fault', 'ended')


class SimulatorNode(Node):
    """
    The ``simulator`` node (topics, parameters and the lockstep handshake: docs/simulator.md).

    Realtime stepping happens in :meth:`run`; a plain executor spin only serves callbacks
    (commands, ``~/reset``, parameters, status and, in lockstep, the whole simulation).

    :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``,
        ``cli_args``, ...).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('simulator', **kwargs)
        self.parameters = ValidatedParameters(
            self, parameter_table(), SimulatorConfig.from_parameters, self._on_parameters)
        config = self.parameters.config
        self._lockstep = config.mode == 'lockstep'
        self._dt = config.dt
        self._ns_per_step = conversions.NS_PER_S / config.rate
        self._plant = config.make_plant()
        self._guard = PlantGuard(config.limits, self._plant.actuated, config.joint_names)
        self._clamped_reported = 0
        self._tip = tip_function(config.physics) if config.publish_end_effector else None
        self._actuated_names = tuple(config.joint_names[i] for i in self._plant.actuated)
        self._zero_command = (0.0,) * len(self._actuated_names)
        self._hold_steps = config.hold_steps
        self._clock_steps = config.clock_steps
        self._init_counters()
        self._init_messages(config)
        self._policy = config.timeout_policy
        self._brake_gain = config.brake_gain
        self._stop_step = config.stop_step
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_subscription(Float64MultiArray, 'effort_commands', self._on_command,
                                 COMMAND_QOS)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._failure_step = config.failure_step
        self._failure_times: dict[int, float] = {}
        if isinstance(self._plant, ArmPlant):
            for joint in self._plant.actuated:
                name = config.joint_names[joint]
                self.create_service(Trigger, f'~/fail_joint/{name}',
                                    self._failure_service(joint, fail=True))
                self.create_service(Trigger, f'~/restore_joint/{name}',
                                    self._failure_service(joint, fail=False))
        self.create_timer(STATUS_PERIOD, self.publish_status, clock=steady)
        if self._lockstep:
            self.create_timer(config.republish_period, self._republish, clock=steady)
        self.get_logger().info(
            f'{config.model} model, {config.mode} at {config.rate:g} Hz; commands for '
            f'{", ".join(self._actuated_names)}')
        self._start_timer = None
        if config.wait_for_subscribers > 0:
            self._start_timer = self.create_timer(START_CHECK_PERIOD, self._check_start,
                                                  clock=steady)
            self.get_logger().info(
                f'waiting for {config.wait_for_subscribers} subscriber(s) of joint_states '
                f'before the start')
        else:
            self._set_ready()
        self.publish_status()

    @property
    def step(self) -> int:
        """The current step k (state k is the newest one published)."""
        return self._plant.k

    @property
    def sim_time(self) -> float:
        """The simulation time of the current state, t_k = k dt (s)."""
        return self._plant.t

    @property
    def ended(self) -> bool:
        """True once the state of step ``round(stop_time * rate)`` is published."""
        return self._stop_step is not None and self._plant.k >= self._stop_step

    @property
    def ready(self) -> bool:
        """True once the start condition holds (``wait_for_subscribers``, settle time)."""
        return self._ready

    def _check_start(self) -> None:
        """Start-check timer: wait_for_subscribers met, then the settle time passed."""
        config = self.parameters.config
        now = time.monotonic()
        count = self._state_pub.get_subscription_count()
        if count < config.wait_for_subscribers:
            self._matched_at = None
            if now - self._wait_reported >= WAIT_REPORT_PERIOD:
                self._wait_reported = now
                self.get_logger().info(
                    f'still waiting: joint_states has {count} of '
                    f'{config.wait_for_subscribers} subscriber(s)')
            return
        if self._matched_at is None:
            self._matched_at = now
            self.get_logger().info(
                f'joint_states has {count} subscriber(s); starting in {config.settle_time:g} s')
        if now - self._matched_at >= config.settle_time:
            self._set_ready()

    def _set_ready(self) -> None:
        """Start: lockstep publishes state 0 now; realtime's :meth:`run` anchors on it."""
        if self._start_timer is not None:
            self._start_timer.cancel()
        self._ready = True
        if self._lockstep:
            if self._failure_step is not None and self._plant.k >= self._failure_step:
                self._scheduled_failure()
            self._publish_state()

    def _init_counters(self) -> None:
        self._command: tuple[float, ...] | None = None
        self._command_step = 0  # the step of the state the held command answers
        self._timed_out = False
        self.ignored = 0
        self.stale_answers = 0
        self._published_k = [-1] * ANSWER_RING
        self._published_at = [0.0] * ANSWER_RING
        self.loop = LoopCounts()
        self.accepted = 0
        self.rejected = 0
        self._pacer = RealtimePacer(self._dt)
        self._overruns_reported = 0
        self.republished = 0
        self.period_errors = PeriodErrors()
        self._listened = False
        self._scheduler = 'normal'
        self._last_publish = time.monotonic()
        self._ready = False
        self._matched_at: float | None = None
        self._wait_reported = time.monotonic()
        self.published = {'joint_states': 0, '/clock': 0, 'end_effector': 0}
        self._clock_listeners = 0

    def _init_messages(self, config: SimulatorConfig) -> None:
        self._state_msg = conversions.joint_state_message(config.joint_names)
        self._state_pub = self.create_publisher(JointState, 'joint_states',
                                                STATE_PUBLISHER_QOS)
        self._clock_msg = conversions.clock_message()
        self._clock_pub = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                           if config.publish_clock else None)
        self._tip_msg = conversions.point_stamped_message(config.frame_id)
        self._tip_pub = (self.create_publisher(PointStamped, 'end_effector', STATE_PUBLISHER_QOS)
                         if self._tip is not None else None)
        self._status_msg = DiagnosticStatus(
            name=self.get_fully_qualified_name(), hardware_id=f'{config.model} simulator',
            values=[KeyValue(key=key) for key in STATUS_KEYS])
        self._status_pub = self.create_publisher(DiagnosticStatus, '~/status', STATUS_QOS)

    def _on_command(self, msg: Float64MultiArray) -> None:
        values = msg.data
        problem = command_problem(values, self._actuated_names)
        answers = None
        if problem is None:
            try:
                answers = conversions.command_answers(msg)
            except ValueError as err:
                problem = str(err)
        if problem is not None:
            self.rejected += 1
            self.get_logger().error(problem, throttle_duration_sec=THROTTLE)
            return
        k = self._plant.k
        # Untagged (typed by hand, another controller): taken as the answer to the newest state.
        step = k if answers is None else (None if answers == conversions.NOT_AN_ANSWER
                                          else round(answers / self._ns_per_step))
        if step is None or step > k or (self._lockstep and step != k) \
                or (not self._lockstep and self._command is not None
                    and step < self._command_step):
            self._ignore(step, k)
            return
        if self._lockstep and self.ended:
            self.ignored += 1  # the run is over: no step after stop_time
            return
        self.accepted += 1
        if self._lockstep:
            self._advance(tuple(values))
            return
        self.loop.answered(step)
        slot = step % ANSWER_RING
        if self._published_k[slot] == step:
            self.loop.latency.add(time.perf_counter() - self._published_at[slot])
        else:  # older than the ring: at least its age in steps
            self.loop.latency.add((k - step) * self._dt)
        self._command = tuple(values)
        self._command_step = step
        self._timed_out = False

    def _ignore(self, step: int | None, k: int) -> None:
        """Count a valid command that is not applied: it answers no state, or an old one."""
        self.ignored += 1
        if step is None:
            return  # a safety zero of the controller: the timeout policy covers it
        self.stale_answers += 1
        why = ('a state this simulator has not published' if step > k
               else 'an older state than the one it waits for' if self._lockstep
               else 'an older state than the held command')
        self.get_logger().warning(
            f'effort_commands answering the state of step {step} ignored: {why} (step {k}); '
            f'{self.stale_answers} such command(s) so far', throttle_duration_sec=THROTTLE)

    def _held_command(self) -> tuple[float, ...]:
        """
        Realtime: the command for the step from the current state, counted in :attr:`loop`.

        The latest valid command while the state it answers is less than ``command_timeout``
        old; after that ``timeout_policy``: the damping brake or zeros.
        """
        k = self._plant.k
        loop = self.loop
        if self._command is not None:
            loop.steps += 1
            if k - self._command_step < self._hold_steps:
                if self._command_step == k:
                    loop.on_time += 1
                else:
                    loop.late += 1
                return self._command
            loop.brake_steps += 1
            if not self._timed_out:
                self._timed_out = True
                self.get_logger().warning(
                    f'no effort_commands answering a state of the last '
                    f'{self.parameters.config.command_timeout:g} s; applying '
                    f'{"the damping brake" if self._policy == "brake" else "zero effort"} until '
                    f'the next one', throttle_duration_sec=THROTTLE)
        return self._safe_command()

    def _safe_command(self) -> tuple[float, ...]:
        """Return the ``timeout_policy`` action: the damping brake, or zeros."""
        if self._policy == 'brake':
            qd = self._plant.velocities
            gain = self._brake_gain
            return tuple(-gain * qd[j] for j in self._plant.actuated)
        return self._zero_command

    def _advance(self, command: Sequence[float]) -> None:
        guard = self._guard
        if guard.fault is not None:
            command = self._safe_command()  # faulted: no command reaches the plant
        problem = guard.step(self._plant, command)
        if problem is not None:
            self._on_fault(problem)
        elif guard.clamped != self._clamped_reported:
            self._clamped_reported = guard.clamped
            limits = [guard.limits.effort[j] for j in self._plant.actuated]
            self.get_logger().warning(
                f'effort_commands beyond the effort limits {limits} N m '
                f'({", ".join(self._actuated_names)}) were clamped to them; {guard.clamped} '
                f'such command(s) so far',
                throttle_duration_sec=THROTTLE)
        if self._failure_step is not None and self._plant.k >= self._failure_step:
            self._scheduled_failure()
        self._publish_state()

    def _on_fault(self, problem: str) -> None:
        what = 'the damping brake' if self._policy == 'brake' else 'zero effort'
        self.get_logger().error(
            f'plant fault at t = {self._plant.t:.3f} s (step {self._plant.k}): {problem}; the '
            f'plant is stopped: {what} on every working joint, commands ignored, until ~/reset')
        self.publish_status()

    # ---- actuator failures ------------------------------------------------------------------

    def _scheduled_failure(self) -> None:
        """Fail the scheduled joint now, before the step from the current state (once)."""
        self._failure_step = None
        joint = self.parameters.config.failure_joint
        if joint is not None and joint not in self._plant.failed:
            self._fail(joint, f'scheduled (failure.time = '
                       f'{self.parameters.config.failure_time:g} s)')

    def _fail(self, joint: int, cause: str) -> None:
        plant = self._plant
        plant.fail_joint(joint)
        self._failure_times[joint] = plant.t
        self.get_logger().warning(
            f'{self.parameters.config.joint_names[joint]}: actuator failed at t = '
            f'{plant.t:.3f} s ({cause}); it gets no torque from the step after state {plant.k} '
            f'on and swings freely')
        self.publish_status()

    def _restore(self, joint: int) -> None:
        plant = self._plant
        plant.restore_joint(joint)
        self._failure_times.pop(joint, None)
        self.get_logger().info(
            f'{self.parameters.config.joint_names[joint]}: actuator restored at t = '
            f'{plant.t:.3f} s; commands apply again from the step after state {plant.k}')
        self.publish_status()

    def _failure_service(self, joint: int, fail: bool) -> Callable[[Trigger.Request,
                                                                     Trigger.Response],
                                                                    Trigger.Response]:
        """Return the callback of ``~/fail_joint/<name>`` or ``~/restore_joint/<name>``."""
        name = self.parameters.config.joint_names[joint]

        def callback(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            failed = joint in self._plant.failed
            t = self._plant.t
            if fail and failed:
                response.success = False
                response.message = (f'{name} has already failed (at t = '
                                    f'{self._failure_times.get(joint, t):.3f} s)')
            elif not fail and not failed:
                response.success = False
                response.message = f'{name} works; there is nothing to restore'
            elif fail:
                self._fail(joint, 'service call')
                response.success = True
                response.message = (f'{name}: actuator failed at t = {t:.3f} s; it gets no '
                                    f'torque from the step after state {self._plant.k} on')
            else:
                self._restore(joint)
                response.success = True
                response.message = (f'{name}: actuator restored at t = {t:.3f} s')
            return response

        return callback

    def _publish_state(self) -> None:
        plant = self._plant
        stamp = round(plant.k * self._ns_per_step)
        positions = plant.positions
        conversions.fill_joint_state(self._state_msg, stamp, positions, plant.velocities,
                                     plant.applied)
        published = self.published
        slot = plant.k % ANSWER_RING
        self._published_k[slot] = plant.k
        self._published_at[slot] = time.perf_counter()
        self._state_pub.publish(self._state_msg)
        published['joint_states'] += 1
        if self._clock_pub is not None and plant.k % self._clock_steps == 0:
            self._publish_clock(stamp)
        if self._tip_pub is not None:
            x, y = self._tip(positions)
            self._tip_pub.publish(conversions.fill_point_stamped(self._tip_msg, stamp, x, y))
            published['end_effector'] += 1
        self._last_publish = time.monotonic()

    def _publish_clock(self, stamp: int) -> None:
        self._clock_pub.publish(conversions.fill_clock(self._clock_msg, stamp))
        self.published['/clock'] += 1
        self._clock_listeners = self._clock_pub.get_subscription_count()

    def _republish(self) -> None:
        if not self._ready:
            return
        waited = time.monotonic() - self._last_publish
        if waited < 0.5 * self.parameters.config.republish_period:
            return
        self._state_pub.publish(self._state_msg)
        self.published['joint_states'] += 1
        self.republished += 1
        # A /clock subscriber that matched after the last /clock (volatile) would stay at the
        # old time while the loop waits for it (the trajectory node on sim time, which the
        # controller waits for): tell the newcomers the current time.
        clock = self._clock_pub
        if clock is not None and clock.get_subscription_count() > self._clock_listeners:
            self._publish_clock(round(self._plant.k * self._ns_per_step))
        if self._stalled():
            self.get_logger().warning(
                f'lockstep: no effort_commands answer to the state at t = {self._plant.t:.6f} s '
                f'(step {self._plant.k}) yet; it is re-published every '
                f'{self.parameters.config.republish_period:g} s', throttle_duration_sec=10.0)

    def _stalled(self) -> bool:
        # _last_publish is only moved by _publish_state (a new state), not by re-publishing.
        return self._lockstep and time.monotonic() - self._last_publish > STALL_WARNING

    def run(self, executor: Executor, until: Callable[[], bool] | None = None) -> None:
        """
        Run the simulation with ``executor`` (which must hold this node) until shutdown.

        Realtime: the paced loop (state 0 at once, then one step per deadline), once the
        start condition holds (``wait_for_subscribers``). Lockstep: spin the executor; the
        callbacks do the stepping. When it returns, the counters (:meth:`summary`) are logged.

        :param executor: executor to serve the callbacks with (any kind).
        :param until: optional stop condition, checked once per step (realtime) or per
            executor wake-up (lockstep).
        """
        done = until if until is not None else (lambda: False)
        try:
            if self._lockstep:
                while params.running(self) and not done():
                    executor.spin_once(timeout_sec=0.1)
                return
            while not self._ready and params.running(self) and not done():
                executor.spin_once(timeout_sec=START_CHECK_PERIOD)
            if self._ready:
                self._run_realtime(executor, done)
            if self.ended:
                self.get_logger().info(
                    f'stop_time reached: the run ended at t = {self._plant.t:.3f} s (step '
                    f'{self._plant.k}); serving status and services until stopped')
                self.publish_status()
                self._serve_after_end(executor, done)
        finally:
            # After a SIGINT the context is gone and the node's logger could not publish to
            # /rosout any more: log under a name that is not a node's.
            get_logger(f'{self.get_name()}.summary').info(f'final counts: {self.summary()}')

    def _serve_after_end(self, executor: Executor, done: Callable[[], bool]) -> None:
        """
        After ``stop_time``: serve services and status, and re-publish the final ``/clock``.

        ``/clock`` readers (rclpy's time source) are best effort: the last sample of the run
        can be lost, and a node on simulation time waiting for the end (the trajectory node's
        ``exit_when_done``) would wait for ever. Re-sent every :data:`END_CLOCK_PERIOD` s, the
        final time reaches it; the same time again is no jump.
        """
        sent = time.monotonic()
        while params.running(self) and not done():
            executor.spin_once(timeout_sec=END_CLOCK_PERIOD)
            now = time.monotonic()
            # Only while ended: a ~/reset puts the plant back at step 0 (and then publishes
            # that state and its own /clock).
            if self._clock_pub is not None and self.ended and now - sent >= END_CLOCK_PERIOD:
                self._publish_clock(round(self._plant.k * self._ns_per_step))
                sent = now

    def summary(self) -> str:
        """
        Return the run's counters as ``key=value`` pairs (logged when :meth:`run` returns).

        Keys: ``steps`` (k), ``joint_states``, ``/clock`` and ``end_effector`` (messages
        published, re-publications included), ``republished``, ``commands_accepted``,
        ``commands_rejected``, ``overruns``, ``period_error_p50_us``, ``period_error_p99_us``,
        ``period_error_max_us``, ``commands_clamped`` (commands saturated at the effort limits),
        ``faults`` (1 while the plant is stopped by a fault), ``commands_ignored`` (valid
        commands not applied: answers to no
        state or to an old one), and the realtime loop at the plant (:class:`LoopCounts`):
        ``loop_steps``, ``loop_on_time``, ``loop_late``, ``loop_missed``,
        ``loop_latency_p50_us``, ``loop_latency_p99_us``, ``loop_latency_max_us``,
        ``brake_steps``.
        """
        errors = self.period_errors
        values = {'steps': self._plant.k, **self.published, 'republished': self.republished,
                  'commands_accepted': self.accepted, 'commands_rejected': self.rejected,
                  'overruns': self.overruns,
                  'period_error_p50_us': round(errors.percentile(50.0) * 1e6),
                  'period_error_p99_us': round(errors.percentile(99.0) * 1e6),
                  'period_error_max_us': round(errors.max * 1e6),
                  'commands_ignored': self.ignored, 'commands_clamped': self._guard.clamped,
                  'faults': int(self._guard.fault is not None), **self.loop.figures()}
        return ' '.join(f'{key}={value}' for key, value in values.items())

    def _run_realtime(self, executor: Executor, done: Callable[[], bool]) -> None:
        """Run the paced loop: state 0 at once, then one step per deadline until ``done``."""
        gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        applied = None
        try:
            applied = self._raise_priority()
            self._anchor()
            while params.running(self) and not done() and not self.ended:
                self._realtime_step(executor)
        finally:
            if applied is not None:
                scheduling.restore_scheduling(applied)
            self._scheduler = 'normal'
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()

    def _raise_priority(self) -> scheduling.Scheduling | None:
        config = self.parameters.config
        priority = config.realtime_priority
        if priority == 0 and not config.cpus:
            return None
        applied = scheduling.apply_scheduling(priority, config.cpus)
        if applied.problem is not None:
            self.get_logger().warning(
                f'realtime_priority {priority}, cpu_affinity {list(config.cpus)}: refused '
                f'({applied.problem}); the loop runs with normal scheduling')
            return None
        self._scheduler = applied.description
        self.get_logger().info(f'realtime loop: {applied.description} (every thread)')
        if priority == 0:
            return applied
        if self.parameters.config.busy_wait > 0.5 * self._dt:
            self.get_logger().warning(
                'busy_wait polls more than half of each period at real-time priority; the '
                'kernel throttles such a task (kernel.sched_rt_runtime_us) with stalls of '
                'tens of ms: set busy_wait to about 0.0003 s')
        return applied

    @property
    def overruns(self) -> int:
        """Periods the realtime loop skipped after waking up late (see :meth:`_skip`)."""
        return self._pacer.overruns

    def _anchor(self) -> None:
        """Restart the wall-clock schedule: the current state is due now and published."""
        self._pacer.anchor(self._plant.k)
        self._listened = self._state_pub.get_subscription_count() > 0
        if self._failure_step is not None and self._plant.k >= self._failure_step:
            self._scheduled_failure()
        self._publish_state()

    def _realtime_step(self, executor: Executor) -> None:
        # Sleep in the executor until the deadline, serving callbacks as they come (the answer
        # to the current state included, however late in the period): no CPU spent waiting,
        # which a real-time loop sharing its CPU with the controller needs. Under SCHED_FIFO
        # the wake-up is some 20-50 us late (docs/simulator.md). With busy_wait the end of the
        # period is polled instead.
        pacer = self._pacer
        deadline = pacer.wait(self._current_step, executor.spin_once, self._busy_wait())
        now = pacer.clock()
        late = pacer.late_periods(now, deadline)
        if late:
            self._skip(late, now - deadline)
        self._advance(self._held_command())
        error = pacer.period_error(now)
        if error is not None:
            self.period_errors.add(error)
        if self._plant.k % 1000 == 0:
            gc.collect(1)

    def _current_step(self) -> int:
        return self._plant.k

    def _busy_wait(self) -> float:
        # Jitter only matters to a listener: with no joint_states subscriber (checked with each
        # status), sleep instead of polling, so an unattended simulator leaves the CPU alone.
        return self.parameters.config.busy_wait if self._listened else 0.0

    def _skip(self, missed: int, late: float) -> None:
        """More than a period late: move the schedule by whole periods instead of bursting."""
        self._pacer.skip(missed)
        self.get_logger().warning(
            f'realtime loop {late * 1e3:.2f} ms late: skipped {missed} period(s) '
            f'({self.overruns} in all); simulation time now lags wall time',
            throttle_duration_sec=THROTTLE)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._start_timer is not None:
            self._start_timer.cancel()  # a reset before the start starts the run
        self._ready = True
        self._plant = self.parameters.config.make_plant()
        self._guard.clear()
        self._failure_times.clear()
        self._failure_step = self.parameters.config.failure_step
        self._command = None
        self._timed_out = False
        self.period_errors.clear()
        self.loop = LoopCounts()
        self._anchor()
        self.publish_status()
        response.success = True
        response.message = ('reset to the initial state at t = 0'
                            + ('; waiting for the command of step 0' if self._lockstep else ''))
        return response

    def _on_parameters(self, config: SimulatorConfig, changed: frozenset[str]) -> None:
        self._hold_steps = config.hold_steps
        if changed & {'failure.joint', 'failure.time'}:
            self._failure_step = config.failure_step
            if config.failure_joint is None:
                self.get_logger().info('no actuator failure scheduled')
            else:
                late = config.failure_step <= self._plant.k
                passed = ', already passed: now' if late else ''
                self.get_logger().info(
                    f'actuator failure of {config.joint_names[config.failure_joint]} scheduled '
                    f'at t = {config.failure_time:g} s (step {config.failure_step}{passed})')
                if late and self._ready:
                    self._scheduled_failure()
        later = sorted(name for name in changed if name.startswith(('arm.', 'joint.',
                                                                    'disturbance.')))
        if later:
            self.get_logger().info(f'{", ".join(later)} will apply at the next ~/reset')

    def _command_state(self) -> str:
        if self._guard.fault is not None:
            return 'fault'
        if not self._ready:
            return 'waiting_for_subscribers'
        if self._lockstep:
            return 'stalled' if self._stalled() else 'lockstep'
        if self._command is None:
            return 'none'
        return 'timed_out' if self._timed_out else 'fresh'

    def _schedule_text(self) -> str:
        config = self.parameters.config
        if self._failure_step is None or config.failure_joint is None:
            return ''
        return f'{config.joint_names[config.failure_joint]}={self._failure_step / config.rate:.9f}'

    def publish_status(self) -> None:
        """Publish ``~/status`` now (also done every STATUS_PERIOD s and at each reset)."""
        config, plant = self.parameters.config, self._plant
        names = config.joint_names
        working = plant.working
        state = self._command_state()
        failed = [names[i] for i in plant.actuated if not working[i]]
        warn = (state in ('stalled', 'timed_out') or self.overruns > self._overruns_reported
                or bool(failed))
        self._overruns_reported = self.overruns
        values = {
            'model': config.model, 'mode': config.mode, 'rate': f'{config.rate:g}',
            'step': str(plant.k), 'sim_time': f'{plant.t:.9f}',
            'active_joints': ','.join(n for n, w in zip(names, working, strict=True) if w),
            'passive_joints': ','.join(names[i] for i in range(len(names))
                                       if i not in plant.actuated),
            'failed_joints': ','.join(failed),
            'failure_times': ','.join(f'{names[j]}={t:.9f}'
                                      for j, t in sorted(self._failure_times.items())),
            'scheduled_failure': self._schedule_text(),
            'command': state, 'commands_accepted': str(self.accepted),
            'commands_rejected': str(self.rejected), 'overruns': str(self.overruns),
            'republished': str(self.republished),
            'period_error_p50_us': f'{self.period_errors.percentile(50.0) * 1e6:.0f}',
            'period_error_p99_us': f'{self.period_errors.percentile(99.0) * 1e6:.0f}',
            'period_error_max_us': f'{self.period_errors.max * 1e6:.0f}',
            'scheduler': self._scheduler, 'commands_ignored': str(self.ignored),
            'commands_clamped': str(self._guard.clamped), 'fault': self._guard.fault or '',
            'ended': str(self.ended).lower(),
            **{key: str(value) for key, value in self.loop.figures().items()},
        }
        self._listened = self._state_pub.get_subscription_count() > 0
        msg = self._status_msg
        fault = self._guard.fault
        msg.level = (DiagnosticStatus.ERROR if fault is not None
                     else DiagnosticStatus.WARN if warn else DiagnosticStatus.OK)
        msg.message = f'{config.mode} {config.model}, t = {plant.t:.3f} s, command {state}'
        if failed:
            msg.message += f'; failed actuators: {", ".join(failed)}'
        if fault is not None:
            msg.message += f'; fault: {fault} (stopped until ~/reset)'
        for item in msg.values:
            item.value = values[item.key]
        self._status_pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run robust_adaptive_control simulator``."""
    return params.main(SimulatorNode, args, executor_factory=EventsExecutor,
                       spin=SimulatorNode.run, restore_signals=False)


if __name__ == '__main__':
    sys.exit(main())
