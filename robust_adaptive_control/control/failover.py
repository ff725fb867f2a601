"""
Actuator-failure detection and fail-over of the Cartesian law.

Source: the fault-tolerance reading of Shin & Lee (an actuator that fails together with its brake
leaves a free-swinging passive joint, and the Cartesian law of docs/theory.md section 1.4 for
underactuated arms keeps the tip on its path) and theory 1.3-1.4 (D_a for any split; the estimates
theta_hat bound the lumped uncertainty and do not depend on the split).

:class:`FailureDetector` compares, per actuated joint, the command of step k-1 with the effort the
plant reports as applied over that step (the ``effort`` of the ``joint_states`` of step k) and
declares the joint failed after ``confirm_steps`` conclusive mismatches (a near-zero effort where
the applied command asked for torque) with no consistent sample between them; samples that do
not show which command was applied (late, dropped or held commands, the plant's timeout brake)
are no evidence either way. A failure can also be reported directly (the simulator's status).
:class:`FailoverLaw` wraps the Cartesian law of the current split (fully actuated at start:
pseudo-inverse of Dhat_a plus the null-space term of :mod:`.cartesian`), owns the detector and,
on a failure, rebuilds the law for the split with the failed joint passive, carrying theta_hat
over. Its command keeps one slot per joint that is actuated by design (the failed slot commands
0.0) and its signal names never change. Where no Cartesian task is safe for the new split (fewer
than two actuators left, or the reference point outside the split's nonsingular region, see
:mod:`..planning.failure_replan`) it brakes instead: joint damping ``tau = -brake_gain q'`` on
the working joints, which can only remove kinetic energy (no gravity, and the free joint gets no
torque). :mod:`..analysis.failure_metrics` measures a run with a failure.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import replace
from itertools import islice
import math
from typing import Any

import numpy as np
from robust_adaptive_control.control.base import clip
from robust_adaptive_control.control.base import non_negative
from robust_adaptive_control.control.base import positive
from robust_adaptive_control.control.base import Reference
from robust_adaptive_control.control.base import StepResult
from robust_adaptive_control.control.base import updated
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.cartesian import CartesianState
from robust_adaptive_control.control.cartesian import signal_names as cartesian_signal_names
from robust_adaptive_control.dynamics.planar_arm import forward_kinematics
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.failure_replan import ACTIONS
from robust_adaptive_control.planning.failure_replan import Decision
from robust_adaptive_control.planning.failure_replan import DEFAULT_BLEND_TIME
from robust_adaptive_control.planning.failure_replan import POLICIES
from robust_adaptive_control.planning.failure_replan import prefetch_failure_maps
from robust_adaptive_control.planning.failure_replan import replan_after_failure
from robust_adaptive_control.planning.reference_source import Plan
from robust_adaptive_control.planning.singularity import NONSINGULAR
from robust_adaptive_control.planning.singularity_cache import get_singularity_map

NAN = float('nan')
TASK_DIM = 2
DEFAULT_BRAKE_GAIN = 0.1  # N m s/rad: measured best energy decay for a free middle joint
_BASE_NAMES = cartesian_signal_names(())
_BASE_SIGNALS = len(_BASE_NAMES)


@dataclass(frozen=True)
class DetectorSettings:
    """
    Thresholds of the effort-mismatch detector (the rule: :class:`FailureDetector`).

    :param threshold: absolute part of the tolerance ``threshold + relative |c|`` within which
        an effort matches a command (N m), >= 0; also the bound up to which an applied effort
        counts as zero (a failed actuator applies 0.0 N m in the simulator; a measured one must
        stay below it).
    :param relative: relative part of the tolerance (-), in [0, 1).
    :param min_effort: smallest |command| that makes a sample conclusive (N m), >= 0.
    :param confirm_steps: mismatches that declare a failure (no consistent sample between
        them), >= 1.
    :param history: commands (the newest and older ones) that the plant may have applied,
        >= 1.
    """

    threshold: float = 0.02
    relative: float = 0.05
    min_effort: float = 0.05
    confirm_steps: int = 3
    history: int = 50

    def __post_init__(self) -> None:
        fix = object.__setattr__
        fix(self, 'threshold', non_negative('threshold', self.threshold, 'N m'))
        fix(self, 'min_effort', non_negative('min_effort', self.min_effort, 'N m'))
        relative = non_negative('relative', self.relative)
        if relative >= 1.0:
            raise ValueError(f'relative must be below 1 (got {relative}): a failed joint '
                             'applies 0, so |c - 0| would never exceed (1 + ...) |c|')
        fix(self, 'relative', relative)
        steps = self.confirm_steps
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f'confirm_steps must be a whole number >= 1 (got {steps!r})')
        history = self.history
        if isinstance(history, bool) or not isinstance(history, int) or history < 1:
            raise ValueError(f'history must be a whole number >= 1 (got {history!r})')


@dataclass(frozen=True)
class Detection:
    """
    A declared failure.

    :param joint: the joint (0-based).
    :param t: time of the state at which it was declared (s); the next command uses it.
    :param source: ``'effort'`` (mismatch) or ``'notified'`` (:meth:`FailureDetector.report`).
    :param latency_steps: control steps whose command for this joint was lost before the
        declaration, counted from the first mismatching sample (= ``confirm_steps`` when the
        samples are consecutive); 0 when notified.
    :param first_evidence: time of the first mismatching sample (s); ``t`` when notified.
    """

    joint: int
    t: float
    source: str
    latency_steps: int
    first_evidence: float


class FailureDetector:
    """
    Per-joint effort-mismatch detector (plain floats, one :meth:`update` per state).

    The only sign of a failed actuator is its applied effort ``a``: exactly 0.0 N m in the
    simulator (an actuator without power produces nothing; a measured one must stay within
    ``threshold`` of zero). State k reports the efforts applied over step k-1 -> k. Per working
    joint actuated by design, with ``c`` the command the plant applied over that step and
    ``tol(c) = threshold + relative |c|``, a sample is

    - **consistent** (resets the count): ``|a| > threshold`` (the actuator produced torque,
      whichever command or brake it came from), or ``|c - a| <= tol(c)`` with
      ``|c| > min_effort``;
    - a **mismatch** (counts): ``|a| <= threshold`` while the plant applied a command with
      ``|c| > min_effort`` and ``|c - a| > tol(c)``;
    - **inconclusive** (neither counts nor resets) otherwise, in particular whenever it cannot
      be told which command the plant applied.

    ``confirm_steps`` mismatches with no consistent sample between them declare the failure.

    Which command was applied. On a healthy step in time ``a`` matches the newest command on
    every joint: one comparison per joint, no candidate list. Otherwise a plant on its own
    clock (the realtime simulator) may have applied an older command (a late one, the one
    before a dropped one, held for several steps), one older than ``history``, or its
    command-timeout action: zero, or a damping brake ``-b q'`` (small near rest, equal to no
    command). For a joint with ``|a| <= threshold`` that does not match the newest command:

    - other joints work: the applied command is the one of the newest ``history`` commands
      that reproduces *exactly* the effort of every other working joint that reports a
      non-zero effort (the plant reports the torque it applied, float for float), provided no
      other candidate does and one of those efforts appears in no other candidate (a value
      clipped at the torque limit is shared by many commands, maybe by older ones too). None
      (a brake, zero on the other joints, a command older than the history or changed before
      it was sent), or several: inconclusive.
    - it is the only working joint: a mismatch only if every one of the newest ``history``
      commands would make one (nothing else tells which was applied); a brake near rest or
      zero after a command timeout looks the same there.

    :param actuated: the joints that have an actuator by design (0-based), in command order.
    :param settings: thresholds; the defaults of :class:`DetectorSettings` if None.
    """

    def __init__(self, actuated: Sequence[int],
                 settings: DetectorSettings | Mapping[str, Any] | None = None) -> None:
        self.actuated = tuple(int(j) for j in actuated)
        self.settings = updated(DetectorSettings(), settings or {})
        self.reset()

    def reset(self) -> None:
        """Forget counts, failures and detections (e.g. after the plant was reset)."""
        slots = len(self.actuated)
        self._count = [0] * slots
        self._first_k = [0] * slots
        self._first_t = [NAN] * slots
        self._k = 0
        self.failed: set[int] = set()
        self.detections: list[Detection] = []
        self.mismatch: tuple[float, ...] = (0.0,) * slots

    def report(self, joint: int, t: float = NAN) -> Detection | None:
        """
        Declare ``joint`` failed now (explicit notification); None if it was already failed.

        :param joint: 0-based joint index, actuated by design.
        :param t: time of the notification (s), NaN if unknown.
        """
        if joint not in self.actuated:
            raise ValueError(f'joint {joint + 1} has no actuator that could fail '
                             f'(actuated joints: {[j + 1 for j in self.actuated]})')
        if joint in self.failed:
            return None
        return self._declare(self.actuated.index(joint), t, 'notified', 0, t)

    def restore(self, joint: int) -> None:
        """Treat ``joint`` as working again (its actuator was repaired or the plant reset)."""
        self.failed.discard(joint)
        if joint in self.actuated:
            self._count[self.actuated.index(joint)] = 0

    def update(self, t: float, commanded: Sequence[float], applied: Sequence[float],
               earlier: Sequence[Sequence[float]] = ()) -> tuple[Detection, ...]:
        """
        Classify the efforts applied over the last step (the rule: :class:`FailureDetector`).

        :param t: time of the state that reports ``applied`` (s).
        :param commanded: the command of the previous step, one value per actuated joint (N m).
        :param applied: applied efforts of that step, one value per joint (N m).
        :param earlier: older commands, newest first (any sequence or deque; only the first
            ``history - 1`` are read, and only when an effort is near zero without matching
            ``commanded``); empty: ``commanded`` is the only candidate.
        :return: the failures declared by this sample.
        """
        self._k += 1
        s = self.settings
        threshold, relative, low = s.threshold, s.relative, s.min_effort
        failed, count = self.failed, self._count
        mismatch = []
        suspects = None
        for i, j in enumerate(self.actuated):
            c = commanded[i]
            a = applied[j]
            d = abs(c - a)
            mismatch.append(d)
            if j in failed:
                continue
            if a > threshold or a < -threshold:
                count[i] = 0  # it produced torque: its actuator works
            elif d <= threshold + relative * abs(c):
                if abs(c) > low:
                    count[i] = 0
            elif suspects is None:
                suspects = [i]
            else:
                suspects.append(i)
        self.mismatch = tuple(mismatch)
        if suspects is None:
            return ()
        return self._judge(t, commanded, applied, earlier, suspects)

    def _judge(self, t: float, commanded: Sequence[float], applied: Sequence[float],
               earlier: Sequence[Sequence[float]], suspects: Sequence[int]
               ) -> tuple[Detection, ...]:
        """Judge the joints whose near-zero effort does not match the newest command."""
        actuated, s = self.actuated, self.settings
        working = [i for i, j in enumerate(actuated) if j not in self.failed]
        candidates = (commanded, *islice(earlier, s.history - 1))
        out = []
        for i in suspects:
            a = applied[actuated[i]]
            if len(working) == 1:
                # Nothing else shows which command was applied: every one must betray it.
                if not all(abs(c[i]) > s.min_effort and _deviation(c[i], a, s) > 1.0
                           for c in candidates):
                    continue
            else:
                others = [(w, applied[actuated[w]]) for w in working
                          if w != i and applied[actuated[w]] != 0.0]
                command = _identify(candidates, others) if others else None
                if command is None or abs(command[i]) <= s.min_effort:
                    continue
                if _deviation(command[i], a, s) <= 1.0:
                    self._count[i] = 0
                    continue
            self._count[i] += 1
            if self._count[i] == 1:
                self._first_k[i], self._first_t[i] = self._k, t
            if self._count[i] >= s.confirm_steps:
                latency = self._k - self._first_k[i] + 1
                out.append(self._declare(i, t, 'effort', latency, self._first_t[i]))
        return tuple(out)

    def measure(self, commanded: Sequence[float],
                applied: Sequence[float]) -> tuple[float, ...]:
        """
        Store and return ``|commanded - applied|`` per actuated joint (N m), without counting.

        :param commanded: the previous command, one value per actuated joint (N m).
        :param applied: applied efforts, one value per joint (N m).
        """
        self.mismatch = tuple(abs(c - applied[j])
                              for c, j in zip(commanded, self.actuated, strict=True))
        return self.mismatch

    def _declare(self, slot: int, t: float, source: str, latency: int,
                 first: float) -> Detection:
        joint = self.actuated[slot]
        self.failed.add(joint)
        self._count[slot] = 0
        detection = Detection(joint, float(t), source, latency, float(first))
        self.detections.append(detection)
        return detection


def _deviation(command: float, applied: float, settings: DetectorSettings) -> float:
    """Return ``|command - applied|`` in units of the mismatch threshold (inf past a zero one)."""
    tolerance = settings.threshold + settings.relative * abs(command)
    difference = abs(command - applied)
    if tolerance > 0.0:
        return difference / tolerance
    return 0.0 if difference == 0.0 else math.inf


def _identify(candidates: Sequence[Sequence[float]],
              efforts: Sequence[tuple[int, float]]) -> Sequence[float] | None:
    """
    Return the one candidate that reproduces every ``(slot, effort)`` exactly, else None.

    None as well when that candidate's values are all shared with other candidates (e.g. the
    clip value of a saturated joint): a command older than the candidates may share them too.
    """
    found = None
    for command in candidates:
        if all(command[i] == e for i, e in efforts):
            if found is not None:
                return None
            found = command
    if found is None or not any(sum(command[i] == e for command in candidates) == 1
                                for i, e in efforts):
        return None
    return found


def failover_signal_names(actuated: Sequence[int]) -> tuple[str, ...]:
    """
    Give the fixed signal layout of :class:`FailoverLaw` for the joints actuated by design.

    The Cartesian law's names with ``tau_raw_<j>`` for every such joint (0.0 on a failed one;
    the unclipped brake torque while braking), then ``failed_joint_<j>`` (0/1) and
    ``effort_mismatch_<j>`` (N m) per joint, ``switch_time`` (s, NaN before the first switch),
    ``detection_latency_steps`` (NaN before, 0 when notified), ``path_ok`` (1/0; NaN without a
    path or before a failure), ``replan_action`` (index in :data:`ACTIONS`; NaN without a
    decision) and ``braking`` (1 while the joints are damped to rest instead of the tip task).
    While braking, the Cartesian-only signals (``s``, ``rho``, ``dv``, ``u``, the determinants,
    ``mismatch``) are NaN.
    """
    return (cartesian_signal_names(actuated)
            + tuple(f'failed_joint_{j}' for j in actuated)
            + tuple(f'effort_mismatch_{j}' for j in actuated)
            + ('switch_time', 'detection_latency_steps', 'path_ok', 'replan_action', 'braking'))


@dataclass(frozen=True)
class Switch:
    """
    One change of the law's split.

    :param t: time of the first command of the new law (s).
    :param detection: the failure that caused it.
    :param passive: the new passive mask (one flag per joint).
    :param theta_hat: the estimates carried over (5 values).
    :param decision: the planner's decision for the remaining path, or None (no path given).
    :param braking: True if the law brakes instead of tracking from this switch on.
    """

    t: float
    detection: Detection
    passive: tuple[bool, ...]
    theta_hat: tuple[float, ...]
    decision: Decision | None
    braking: bool


class FailoverLaw:
    """
    Cartesian law that survives actuator failures (see the module docstring).

    After a switch it tracks with the Cartesian law of the new split, unless no Cartesian task
    is safe there: fewer than two actuators remain, or (policy ``'stop'``/``'shrink'``) the
    reference point at the switch lies outside the nonsingular region of the new split's map
    (the planner's decision ``'brake'`` when a path is given). It then brakes: every working
    joint gets ``tau = -brake_gain q'`` (clipped), which damps the arm to rest.

    :param nominal: the controller's nominal 3-link arm as designed; its active joints are the
        command slots (all three for the fully actuated start).
    :param gains: :class:`.CartesianGains` (or a mapping of its fields) for the design split; a
        per-joint ``torque_limit`` has one value per design slot.
    :param dt: control period (s).
    :param real_params: the real arm, only for the logged mismatch.
    :param estimates: initial theta_hat (also restored by :meth:`reset`), zeros if None.
    :param detector: :class:`DetectorSettings` or a mapping of its fields.
    :param detect_from_effort: False to rely on :meth:`report_failure` only.
    :param path: the circle (started at 0) or :class:`.Plan` the tip follows; with it a switch
        also runs :func:`.replan_after_failure` (signals ``path_ok``, ``replan_action``).
    :param policy: ``'stop'``, ``'shrink'`` or ``'continue'`` (never brake on an unsafe point).
    :param blend_time: the planner's stop/shrink transition (s).
    :param brake_gain: joint damping while braking (N m s/rad), > 0.
    :param prefetch: load the singularity maps of the splits one failure away at construction,
        so that a switch does not wait for them.
    """

    name = 'failover'

    def __init__(self, nominal: PlanarArmParams, gains: CartesianGains | Mapping[str, Any] |
                 None = None, *, dt: float = 1e-3, real_params: PlanarArmParams | None = None,
                 estimates: CartesianState | Sequence[float] | None = None,
                 detector: DetectorSettings | Mapping[str, Any] | None = None,
                 detect_from_effort: bool = True, path: CircleParams | Plan | None = None,
                 policy: str = 'stop', blend_time: float = DEFAULT_BLEND_TIME,
                 brake_gain: float = DEFAULT_BRAKE_GAIN, prefetch: bool = True) -> None:
        if policy not in POLICIES:
            raise ValueError(f'unknown failure policy {policy!r}; choose one of {list(POLICIES)}')
        if nominal.n != 3:
            raise ValueError(f'the fail-over law needs a 3-link arm (got {nominal.n} links): the '
                             'singularity maps of other arms are too costly at the default grid')
        self.design = nominal
        self.actuated = nominal.active
        self.n_commands = len(self.actuated)
        self.signal_names = failover_signal_names(self.actuated)
        self._real, self._dt = real_params, dt
        self._initial = _as_state(estimates)
        self._theta = self._initial
        self._law = _cartesian(nominal, gains, dt, real_params, self._initial)
        self._gains = self._law.gains
        self.detector = FailureDetector(self.actuated, detector)
        self.detect_from_effort = bool(detect_from_effort)
        self.path, self.policy = path, policy
        self.blend_time = positive('blend_time', blend_time, 's')
        self.brake_gain = positive('brake_gain', brake_gain, 'N m s/rad')
        self._frozen = False
        self.switches: list[Switch] = []
        self._pending: list[Detection] = []
        self._last_command: tuple[float, ...] | None = None
        # The commands sent before the last one, newest first: the plant may have applied one
        # of them instead (handed to the detector as they are: no copy on a healthy step).
        self._sent: deque[tuple[float, ...]] = deque(
            maxlen=self.detector.settings.history - 1)
        self._last_t = -math.inf
        self._slots: tuple[int | None, ...] = tuple(range(self.n_commands))
        if prefetch:
            prefetch_failure_maps(nominal, self._gains.eps_d)

    # ---------------------------------------------------------------- protocol

    @property
    def frozen(self) -> bool:
        """True while adaptation is frozen (kept across switches)."""
        return self._frozen

    @frozen.setter
    def frozen(self, value: bool) -> None:
        self._frozen = bool(value)
        if self._law is not None:
            self._law.frozen = self._frozen

    @property
    def gains(self) -> CartesianGains:
        """The gains of the design split (torque limits per design slot)."""
        return self._gains

    def set_gains(self, gains: CartesianGains | Mapping[str, Any]) -> None:
        """Use new gains (design-split layout) from the next step, for every later split too."""
        new = updated(self._gains, gains)
        if self._law is not None:
            self._law.set_gains(self._split_gains(new, self._law.active))
        self._gains = new

    def reset(self) -> None:
        """Put theta_hat back to its initial values (the failed joints stay failed)."""
        self.load_estimates(self._initial)

    @property
    def estimates(self) -> CartesianState:
        """The current theta_hat (held while braking)."""
        return self._law.estimates if self._law is not None else self._theta

    def load_estimates(self, estimates: CartesianState | Sequence[float]) -> None:
        """Continue from these estimates."""
        self._theta = _as_state(estimates)
        if self._law is not None:
            self._law.load_estimates(self._theta)

    # ---------------------------------------------------------------- failures

    @property
    def passive(self) -> tuple[bool, ...]:
        """The current passive mask: passive by design or failed."""
        failed = self.detector.failed
        return tuple(p or j in failed for j, p in enumerate(self.design.passive))

    @property
    def braking(self) -> bool:
        """True while the joints are damped to rest instead of tracking the tip."""
        return self._law is None

    @property
    def decision(self) -> Decision | None:
        """The planner's decision at the last switch (None before, or without a path)."""
        return self.switches[-1].decision if self.switches else None

    def report_failure(self, joint: int, t: float = NAN) -> bool:
        """
        Explicit notification (the simulator's status): switch before the next command.

        :param joint: 0-based joint index, actuated by design.
        :param t: time of the notification (s), for the record.
        :return: True if this will switch the law, False if the joint was already known failed.
        """
        detection = self.detector.report(joint, t)
        if detection is None:
            return False
        self._pending.append(detection)
        return True

    def restore_joint(self, joint: int) -> None:
        """Take ``joint`` as working again: rebuild the law of the split, keep theta_hat."""
        self.detector.restore(joint)
        self._rebuild(self.estimates)
        self._last_command = None
        self._sent.clear()

    def clear_failures(self) -> None:
        """Forget every failure and switch (the plant was reset): back to the design split."""
        theta = self.estimates
        self.detector.reset()
        self.switches.clear()
        self._pending.clear()
        self._rebuild(theta)
        self._last_command = None
        self._sent.clear()

    def note_sent(self, command: Sequence[float]) -> None:
        """
        Tell the effort check what was sent for the last step where it is not what step gave.

        E.g. a command rate limited while rejoining after a stall: the next efforts are
        compared with it. Without this call such steps are inconclusive, never a failure
        (their efforts reproduce no command the law knows).

        :param command: one value per design slot (N m).
        """
        if len(command) != self.n_commands:
            raise ValueError(f'the command has {len(command)} values; the law sends '
                             f'{self.n_commands}')
        if self._last_command is not None:
            self._last_command = tuple(float(v) for v in command)

    def step(self, t: float, q: Sequence[float], qd: Sequence[float], reference: Reference,
             effort: Sequence[float] | None = None) -> StepResult:
        """
        Command for the state sampled at t; first checks ``effort`` against the last command.

        :param t: sample time (s).
        :param q: joint angles (rad), all joints.
        :param qd: joint rates (rad/s), all joints.
        :param reference: ``reference(t) -> (p_d, p_d', p_d'')`` (m, m/s, m/s^2).
        :param effort: efforts applied over the step that ended at this state, one per joint
            (N m), as in ``joint_states``; None skips the detection for this step.
        :return: the command (one value per design slot, 0.0 on failed slots) and signals.
        """
        self._observe(t, effort)
        if self._pending:
            self._switch(t, reference)
        law = self._law
        if law is None:
            return self._brake_step(t, q, qd, reference)
        inner = law.step(t, q, qd, reference)
        slots = self._slots
        command = tuple(inner.command[k] if k is not None else 0.0 for k in slots)
        raw = inner.values[_BASE_SIGNALS:]
        values = (inner.values[:_BASE_SIGNALS]
                  + tuple(raw[k] if k is not None else 0.0 for k in slots)
                  + self._failure_values())
        if self._last_command is not None:
            self._sent.appendleft(self._last_command)
        self._last_command, self._last_t = command, t
        return StepResult(command, values, self.signal_names, inner.saturated, inner.singular)

    # ---------------------------------------------------------------- internals

    def _observe(self, t: float, effort: Sequence[float] | None) -> None:
        """Run the detector on the effort of this state (only after a command at an earlier t)."""
        if effort is None or self._last_command is None or not t > self._last_t:
            return
        if self.detect_from_effort:
            found = self.detector.update(t, self._last_command, effort, self._sent)
            if found:
                self._pending.extend(found)
        else:
            self.detector.measure(self._last_command, effort)

    def _split_gains(self, gains: CartesianGains, active: Sequence[int]) -> CartesianGains:
        limit = gains.torque_limit
        if limit is None or isinstance(limit, float):
            return gains
        return replace(gains, torque_limit=tuple(limit[self.actuated.index(j)] for j in active))

    def _rebuild(self, theta: CartesianState) -> None:
        """Build the Cartesian law of the current split (None: fewer than 2 actuators)."""
        passive = self.passive
        active = tuple(j for j, p in enumerate(passive) if not p)
        self._theta = theta
        self._slots = tuple(active.index(j) if j in active else None for j in self.actuated)
        if len(active) < TASK_DIM:
            self._law = None
            return
        real = None if self._real is None else self._real.with_passive(passive)
        self._law = _cartesian(self.design.with_passive(passive),
                               self._split_gains(self._gains, active), self._dt, real, theta)
        self._law.frozen = self._frozen

    def _switch(self, t: float, reference: Reference) -> None:
        """Rebuild for the pending failures carrying theta_hat; ask the planner; maybe brake."""
        theta = self.estimates
        self._rebuild(theta)
        decision = None
        if self.path is not None:
            decision = replan_after_failure(self.design, self.passive, self.path, t,
                                            self.policy, self._gains.eps_d,
                                            blend_time=self.blend_time)
        if self._law is not None and self._must_brake(t, reference, decision):
            self._law = None
        for detection in self._pending:
            self.switches.append(Switch(float(t), detection, self.passive, theta.theta_hat,
                                        decision, self._law is None))
        self._pending = []

    def _must_brake(self, t: float, reference: Reference, decision: Decision | None) -> bool:
        """Brake if the planner says so, or (no path) if the reference point is not safe."""
        if self.policy == 'continue':
            return False
        if decision is not None:
            return decision.action == 'brake'
        point, _, _ = reference(t)
        smap = get_singularity_map(self._law.nominal, self._gains.eps_d)
        return int(smap.classify([point])[0]) != NONSINGULAR

    def _failure_values(self) -> tuple[float, ...]:
        failed = self.detector.failed
        last = self.switches[-1] if self.switches else None
        decision = None if last is None else last.decision
        return (tuple(1.0 if j in failed else 0.0 for j in self.actuated)
                + self.detector.mismatch
                + (NAN if last is None else last.t,
                   NAN if last is None else float(last.detection.latency_steps),
                   NAN if decision is None else float(decision.ok),
                   NAN if decision is None else float(ACTIONS.index(decision.action)),
                   1.0 if self._law is None else 0.0))

    def _brake_step(self, t: float, q: Sequence[float], qd: Sequence[float],
                    reference: Reference) -> StepResult:
        """Damp every working joint to rest; log the tip error and the held theta_hat."""
        raw = tuple(-self.brake_gain * qd[j] if k is not None else 0.0
                    for j, k in zip(self.actuated, self._slots, strict=True))
        command, saturated = clip(raw, self._brake_limits())
        px, py = (float(v) for v in forward_kinematics(self.design, np.asarray(q, dtype=float)))
        (rx, ry), _, _ = reference(t)
        known = {f'theta_hat_{i}': v for i, v in enumerate(self._theta.theta_hat)}
        known.update(e_x=px - rx, e_y=py - ry, p_x=px, p_y=py, p_d_x=rx, p_d_y=ry,
                     saturated=float(saturated), singular=0.0)
        values = (tuple(known.get(name, NAN) for name in _BASE_NAMES) + raw
                  + self._failure_values())
        if self._last_command is not None:
            self._sent.appendleft(self._last_command)
        self._last_command, self._last_t = command, t
        return StepResult(command, values, self.signal_names, saturated, False)

    def _brake_limits(self) -> tuple[float, ...] | None:
        limit = self._gains.torque_limit
        if limit is None:
            return None
        return (limit,) * self.n_commands if isinstance(limit, float) else tuple(limit)


def _cartesian(nominal: PlanarArmParams, gains: CartesianGains | Mapping[str, Any] | None,
               dt: float, real: PlanarArmParams | None, theta: CartesianState) -> CartesianLaw:
    """Build the plain-float Cartesian law of a split."""
    return CartesianLaw(nominal, gains, dt=dt, real_params=real, estimates=theta)


def _as_state(estimates: CartesianState | Sequence[float] | None) -> CartesianState:
    if estimates is None:
        return CartesianState()
    return estimates if isinstance(estimates, CartesianState) else CartesianState(estimates)
