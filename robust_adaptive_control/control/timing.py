"""
Timing of the states a realtime controller answers: age, missed steps, and the safe actions.

A controller over a network answers states that may come late, out of a backlog, or after a
stall of its own process. :class:`StateTiming` classifies every state from its stamp (simulation
time) and the wall time it was read at, and :class:`Rejoin` takes the reference from wherever the
plant is after a stall back to the planned one without a jump. docs/controller.md ("Late
states") states the rules and their thresholds; the node applies them.

Classes of a state (:class:`TimingVerdict`):

- ``fresh``: answered normally;
- ``late``: its age is above ``late_age`` or it follows ``late_missed`` or more missed steps:
  answered, but the adaptation is frozen for that step (delay must not drive the estimates);
- ``stale``: read after missed steps and older than ``stale_age``: not answered at all (a newer
  state is on its way; the plant never applies an answer to an old state);
- ``resume``: the first state after a gap of ``stall_gap`` or more: answered through a
  :class:`Rejoin` (reference blended from the present state), adaptation frozen and torque
  rate limited until the blend ends;
- ``old``: a stamp at or before the last one answered (a re-publication or a foreign
  publisher): ignored.

The age is the wall-clock delay of a state beyond the fastest delivery seen recently: ``now -
t`` minus its minimum over the last two windows of ``WINDOW`` states. It is only defined while
simulation time runs at wall-clock speed (within ``RATE_TOLERANCE``), i.e. against a realtime
simulator; a lockstep run has no age (0) and only its stamps count.

The simulator's clock can move against the wall clock: a realtime simulator that wakes up late
skips the periods it missed, so its simulation time then lags wall time by that much for the
rest of the run (a 332 ms stall of the whole machine, or a few 3 ms skips under load). Every
later state would look that much older than the fastest delivery, be judged late or, after
missed steps, stale, and the controller would stop answering a live stream until the window
forgot the old minimum (up to 500 states; measured: 100 to 250 ms of unanswered states, the
plant braking, then a rejoin). So a **clock shift** is recognised: ``SHIFT_RUN`` consecutive
stamps (one step apart) whose ``now - t`` agree within one period are a live stream, not a
backlog (a burst read at once has offsets a period apart per state); when even the fastest of
them is more than ``late_age`` above the minimum, the minimum moves up to it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import math
from typing import Any
from typing import NamedTuple

import numpy as np
from robust_adaptive_control.control.base import Reference
from robust_adaptive_control.control.reference_model import ReferenceModel
from robust_adaptive_control.dynamics import planar_arm

WINDOW = 250  # states per window of the minimum delivery offset (0.25 s at 1 kHz)
SHIFT_RUN = 4  # consecutive states at one offset that show the simulator's clock has moved
RATE_TOLERANCE = 0.05  # |d(sim time)/d(wall time) - 1| below which the clock is realtime
FRESH, LATE, STALE, RESUME, OLD = 'fresh', 'late', 'stale', 'resume', 'old'


@dataclass(frozen=True)
class TimingSettings:
    """
    Thresholds of :class:`StateTiming` (defaults: docs/controller.md, "Late states").

    :param dt: control period (s), > 0.
    :param late_age: age above which a state is late (s), > 0.
    :param late_missed: missed steps before a state that make it late (-), >= 1.
    :param stale_age: age above which a state read after missed steps is not answered (s).
    :param stall_gap: gap between two answered stamps that starts a rejoin (s), > dt.
    :param rejoin_time: duration of the blend back to the planned reference (s), > 0.
    :param rejoin_plan: plan the blend of the arm whose last joint is passive for its free link
        (:mod:`.rejoin_plan`); False: the plain quintic blend.
    :param torque_rate: torque rate limit during the rejoin (N m/s), > 0.
    :param wall_clock: judge ages against the wall clock when the simulation clock runs at
        wall speed (realtime); False for lockstep, whose states are never late: its speed can
        come close to wall speed on a loaded machine, and an age rule there would make the
        deterministic run depend on the load.
    """

    dt: float = 1e-3
    late_age: float = 0.003
    late_missed: int = 3
    stale_age: float = 0.02
    stall_gap: float = 0.05
    rejoin_time: float = 1.5
    rejoin_plan: bool = True
    torque_rate: float = 200.0
    wall_clock: bool = True

    def __post_init__(self) -> None:
        for name in ('dt', 'late_age', 'stale_age', 'rejoin_time', 'torque_rate'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a finite number > 0 (got {value})')
        if isinstance(self.late_missed, bool) or not isinstance(self.late_missed, int) \
                or self.late_missed < 1:
            raise ValueError(f'late_missed must be a whole number >= 1 (got {self.late_missed!r})')
        if not (math.isfinite(self.stall_gap) and self.stall_gap > 2.0 * self.dt):
            raise ValueError(f'stall_gap must be more than two control periods, '
                             f'{2.0 * self.dt:g} s (got {self.stall_gap})')
        if not isinstance(self.rejoin_plan, bool):
            raise ValueError(f'rejoin_plan must be true or false (got {self.rejoin_plan!r})')
        if self.stale_age < self.late_age:
            raise ValueError(f'stale_age ({self.stale_age} s) must not be below late_age '
                             f'({self.late_age} s)')


class TimingVerdict(NamedTuple):
    """
    What :meth:`StateTiming.observe` says of one state.

    :param kind: ``fresh``, ``late``, ``stale``, ``resume`` or ``old``.
    :param age: wall-clock age beyond the fastest recent delivery (s); 0 when not realtime.
    :param missed: steps missed since the previous state read (-).
    """

    kind: str
    age: float
    missed: int


def carry_resume(unanswered: TimingVerdict | None, verdict: TimingVerdict) -> TimingVerdict:
    """
    Return the verdict of a state that replaces an unanswered one.

    A ``resume`` state may wait (for a reference that covers it, for a subscriber) and be
    replaced by a newer state before it is answered; the newer one is classified against it
    (a step later: fresh), but the stall is still not rejoined. It takes the resume over, with
    the missed steps counted from the last answered state, so the first state answered after a
    stall always starts the rejoin.

    :param unanswered: the verdict of the state being replaced, or None.
    :param verdict: the new state's own verdict.
    """
    if unanswered is None or unanswered.kind is not RESUME or verdict.kind in (RESUME, STALE, OLD):
        return verdict
    return TimingVerdict(RESUME, verdict.age, unanswered.missed + 1 + verdict.missed)


class StateTiming:
    """
    Classify each state read by its stamp and wall-clock read time (plain floats, O(1)).

    :param settings: thresholds.
    """

    def __init__(self, settings: TimingSettings | None = None) -> None:
        self.settings = settings or TimingSettings()
        self.reset()

    def reset(self) -> None:
        """Forget every state (a new run)."""
        self.last_t: float | None = None
        self._min_prev = math.inf
        self._min_cur = math.inf
        self._count = 0
        self._block_start: tuple[float, float] | None = None
        self._window_shift = 0.0  # clock shifts recognised in the current window (s)
        self._seen_t: float | None = None  # stamp of the newest state read (answered or not)
        self._run_len = 0  # consecutive stamps read at about one offset
        self._run_first = 0.0
        self._run_min = 0.0
        self.realtime_clock = False
        self.max_age = 0.0
        self.clock_shifts = 0  # clock shifts recognised (count)
        self.clock_shift_total = 0.0  # their sum (s): how far simulation time fell behind

    def observe(self, t: float, now: float) -> TimingVerdict:
        """
        Classify the state stamped ``t`` (s, simulation time) read at ``now`` (s, wall time).

        The state counts as the newest one read unless it is ``old``.
        """
        s = self.settings
        last = self.last_t
        if last is not None and t <= last:
            return TimingVerdict(OLD, 0.0, 0)
        missed = 0 if last is None else max(0, round((t - last) / s.dt) - 1)
        offset = now - t
        self._follow_shift(t, offset)
        self._window(t, now, offset)
        age = (max(0.0, offset - min(self._min_prev, self._min_cur))
               if self.realtime_clock and s.wall_clock else 0.0)
        if age > self.max_age:
            self.max_age = age
        if missed and age > s.stale_age:
            # A stalled reader's backlog: a newer state exists; never answer this one. It does
            # not move last_t, so the next state still sees the whole gap.
            return TimingVerdict(STALE, age, missed)
        self.last_t = t
        if last is not None and t - last >= s.stall_gap:
            return TimingVerdict(RESUME, age, missed)
        if age > s.late_age or missed >= s.late_missed:
            return TimingVerdict(LATE, age, missed)
        return TimingVerdict(FRESH, age, missed)

    def _follow_shift(self, t: float, offset: float) -> None:
        """Move the minimum offset up when a live stream shows the clock has shifted."""
        s = self.settings
        if not s.wall_clock:
            return  # ages are never judged: nothing to follow
        seen, self._seen_t = self._seen_t, t
        if seen is not None and round((t - seen) / s.dt) == 1 \
                and abs(offset - self._run_first) <= s.dt:
            self._run_len += 1
            if offset < self._run_min:
                self._run_min = offset
        else:
            self._run_len, self._run_first, self._run_min = 1, offset, offset
        if self._run_len < SHIFT_RUN:
            return
        shift = self._run_min - min(self._min_prev, self._min_cur)
        if math.isfinite(shift) and shift > s.late_age:
            self._min_prev = self._min_cur = self._run_min
            self._window_shift += shift
            self.clock_shifts += 1
            self.clock_shift_total += shift

    def _window(self, t: float, now: float, offset: float) -> None:
        if offset < self._min_cur:
            self._min_cur = offset
        self._count += 1
        if self._block_start is None:
            self._block_start = (t, now)
            return
        if self._count < WINDOW:
            return
        t0, now0 = self._block_start
        # The clock runs at wall speed apart from the shifts recognised in the window.
        wall = now - now0 - self._window_shift
        self.realtime_clock = wall > 0.0 and abs((t - t0) / wall - 1.0) < RATE_TOLERANCE
        self._min_prev, self._min_cur = self._min_cur, math.inf
        self._count = 0
        self._window_shift = 0.0
        self._block_start = (t, now)


def _quintic_decay(tau: float, duration: float, d0: float, v0: float
                   ) -> tuple[float, float, float]:
    """
    Offset d(tau) with d(0) = d0, d'(0) = v0, d''(0) = 0 and d = d' = d'' = 0 at ``duration``.

    d(tau) = d0 (1 - 10 s^3 + 15 s^4 - 6 s^5) + v0 T (s - 6 s^3 + 8 s^4 - 3 s^5), s = tau / T:
    the two quintic Hermite basis functions of the start value and slope.

    :return: (d, d', d'') at tau.
    """
    if tau >= duration:
        return 0.0, 0.0, 0.0
    T = duration
    s = max(0.0, tau) / T
    s2 = s * s
    s3 = s2 * s
    h0 = 1.0 - 10.0 * s3 + 15.0 * s3 * s - 6.0 * s3 * s2
    h0d = (-30.0 * s2 + 60.0 * s3 - 30.0 * s3 * s) / T
    h0dd = (-60.0 * s + 180.0 * s2 - 120.0 * s3) / (T * T)
    h1 = T * (s - 6.0 * s3 + 8.0 * s3 * s - 3.0 * s3 * s2)
    h1d = 1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s3 * s
    h1dd = (-36.0 * s + 96.0 * s2 - 60.0 * s3) / T
    return (d0 * h0 + v0 * h1, d0 * h0d + v0 * h1d, d0 * h0dd + v0 * h1dd)


class Rejoin:
    """
    Reference blended from the present state back to the planned one over ``duration``.

    ``reference'(t) = reference(t) + d(t - t0)`` per coordinate, with ``d`` the quintic of
    :func:`_quintic_decay` that starts at the present error (position and rate) and ends at zero
    with zero rate and acceleration: the tracking error is zero at the resume and the planned
    reference is back, without a step, at ``t0 + duration``.

    :param t0: resume time (s).
    :param duration: blend duration (s), > 0.
    :param position: the present task position, one value per coordinate.
    :param rate: the present task rate, one value per coordinate.
    :param reference: the planned reference, ``reference(t) -> (p, p', p'')``.
    """

    def __init__(self, t0: float, duration: float, position: tuple[float, ...],
                 rate: tuple[float, ...], reference: Reference) -> None:
        p, v, _ = reference(t0)
        self.scalar = not isinstance(p, tuple)
        p, v = ((p,), (v,)) if self.scalar else (p, v)
        self.t0, self.duration = float(t0), float(duration)
        self.plan_error: str | None = None  # why a plan was wanted and not made (start_rejoin)
        self.d0 = tuple(a - b for a, b in zip(position, p, strict=True))
        self.v0 = tuple(a - b for a, b in zip(rate, v, strict=True))
        self.end = self.t0 + self.duration

    def active(self, t: float) -> bool:
        """Return True while the blend is not over at ``t``."""
        return t < self.end

    def wrap(self, reference: Reference) -> Reference:
        """Return the blended reference (the planned one from ``t0 + duration`` on)."""
        t0, T, d0, v0, scalar = self.t0, self.duration, self.d0, self.v0, self.scalar

        def blended(t: float) -> tuple:
            p, v, a = reference(t)
            if t >= t0 + T:
                return p, v, a
            parts = [_quintic_decay(t - t0, T, d, w) for d, w in zip(d0, v0, strict=True)]
            if scalar:
                d, dv, da = parts[0]
                return p + d, v + dv, a + da
            return (tuple(x + part[0] for x, part in zip(p, parts, strict=True)),
                    tuple(x + part[1] for x, part in zip(v, parts, strict=True)),
                    tuple(x + part[2] for x, part in zip(a, parts, strict=True)))

        return blended


class PlannedRejoin(Rejoin):
    """
    A :class:`Rejoin` with the shaping terms of a :class:`.rejoin_plan.RejoinPlan` added.

    Per coordinate the offset is the quintic plus ``w(s) = sum_k a_k phi_k(s)``, ``s = (t - t0)
    / duration``, which is zero with its first two derivatives at both ends: the blend still
    starts at the present state and ends on the planned reference.
    """

    def __init__(self, t0: float, duration: float, position: tuple[float, ...],
                 rate: tuple[float, ...], reference: Reference, plan: Any) -> None:
        from robust_adaptive_control.control.rejoin_plan import combined_polynomials
        super().__init__(t0, duration, position, rate, reference)
        self.plan = plan
        # one polynomial per coordinate and derivative, coefficients highest power first
        self._poly = combined_polynomials(plan.coefficients)

    def wrap(self, reference: Reference) -> Reference:
        """Return the planned blend (the planned reference from ``t0 + duration`` on)."""
        plain = super().wrap(reference)
        t0, T, poly = self.t0, self.duration, self._poly
        inv_t, inv_t2 = 1.0 / T, 1.0 / (T * T)

        def blended(t: float) -> tuple:
            p, v, a = plain(t)
            if t >= t0 + T:
                return p, v, a
            s = max(0.0, t - t0) * inv_t
            out_p, out_v, out_a = [], [], []
            for c, (cw, cd, cdd) in enumerate(poly):
                w = wd = wdd = 0.0
                for coef in cw:
                    w = w * s + coef
                for coef in cd:
                    wd = wd * s + coef
                for coef in cdd:
                    wdd = wdd * s + coef
                out_p.append(p[c] + w)
                out_v.append(v[c] + wd * inv_t)
                out_a.append(a[c] + wdd * inv_t2)
            return tuple(out_p), tuple(out_v), tuple(out_a)

        return blended


def rate_limited(command: tuple[float, ...], previous: tuple[float, ...],
                 max_step: float) -> tuple[tuple[float, ...], bool]:
    """
    Limit each torque's change from ``previous`` to ``max_step`` (N m).

    :return: the limited command and whether any value was limited.
    """
    out = []
    limited = False
    for c, p in zip(command, previous, strict=True):
        if c > p + max_step:
            c, limited = p + max_step, True
        elif c < p - max_step:
            c, limited = p - max_step, True
        out.append(c)
    return tuple(out), limited


def start_rejoin(law: object, t: float, q: tuple[float, ...], qd: tuple[float, ...],
                 reference: Reference, duration: float, plan: bool = False) -> Rejoin | None:
    """
    Make the present state the start of the tracking again, for any law of this package.

    Joint laws with a reference model (``law.model``, mrac and joint pd) re-seat the model at
    the measured angle and rate: their error is zero now and the model itself converges back to
    the reference command, so no blend is needed (None is returned). Arm laws get a
    :class:`Rejoin` from the tip position and velocity of the nominal arm (link lengths are
    exact, theory 1.4) to the planned reference; with ``plan``, the arm whose last joint alone
    is passive (:func:`planning_arm`) gets a :class:`PlannedRejoin` (:mod:`.rejoin_plan`),
    shaped for its free link. A plan that cannot be made (it raises, or its cost is not
    finite) leaves the plain blend, with the reason in its ``plan_error``.

    :param law: the law in use (``nominal``/``design`` arm, or ``model``).
    :param t: resume time (s).
    :param q: joint angles (rad).
    :param qd: joint rates (rad/s).
    :param reference: the planned reference.
    :param duration: blend duration (s).
    :param plan: plan the blend for the free link where the arm allows it.
    :raises ValueError: the reference does not cover ``t`` (the caller retries with a held
        reference).
    """
    model = getattr(law, 'model', None)
    if isinstance(model, ReferenceModel):
        model.thm, model.thmd, model.clock = float(q[0]), float(qd[0]), float(t)
        return None
    arm = getattr(law, 'design', None) or law.nominal
    qa = np.asarray(q, dtype=float)
    p = planar_arm.forward_kinematics(arm, qa)
    v = planar_arm.jacobian(arm, qa) @ np.asarray(qd, dtype=float)
    position, rate = (float(p[0]), float(p[1])), (float(v[0]), float(v[1]))
    error = None
    if plan and planning_arm(law) is not None:
        reference(t)  # not covered: ValueError, for the caller (not a failed plan)
        from robust_adaptive_control.control import rejoin_plan
        if duration > rejoin_plan.MAX_DURATION:
            error = (f'a blend of {duration:g} s is longer than the plan covers '
                     f'({rejoin_plan.MAX_DURATION:g} s)')
        else:
            try:
                inputs = rejoin_plan.plan_inputs(arm, t, duration, q, qd, position, rate,
                                                 reference, _quintic_decay)
                planned = rejoin_plan.plan_rejoin(inputs)
            except Exception as exc:  # noqa: BLE001 - any failure leaves the plain blend
                error = f'the plan failed ({type(exc).__name__}: {exc})'
            else:
                if math.isfinite(planned.cost):
                    return PlannedRejoin(t, duration, position, rate, reference, planned)
                error = f'the plan has no finite cost ({planned.cost})'
    rejoin = Rejoin(t, duration, position, rate, reference)
    rejoin.plan_error = error
    return rejoin


def planning_arm(law: object) -> Any:
    """
    Return the arm a rejoin of ``law`` is planned for, or None when it is not planned.

    Planned: an arm law whose present split is the 3-link arm with the last joint alone passive.
    Not planned: joint laws (their reference model is re-seated), a fail-over law after a
    failure (another split) or while it brakes.
    """
    if isinstance(getattr(law, 'model', None), ReferenceModel) or getattr(law, 'braking', False):
        return None
    arm = getattr(law, 'design', None) or getattr(law, 'nominal', None)
    if arm is None:
        return None
    passive = getattr(law, 'passive', None)  # the fail-over law's present split
    if passive is not None and tuple(passive) != tuple(arm.passive):
        return None
    from robust_adaptive_control.control.rejoin_plan import plannable
    return arm if plannable(arm) else None


class LatePolicy:
    """
    The safe actions of a state's :class:`TimingVerdict` around one step of a law.

    - ``late`` and ``resume`` states, and every state while a rejoin lasts, are answered with
      the adaptation frozen (``law.frozen`` for that step only; a user's freeze is kept);
    - ``resume`` starts a rejoin (:func:`start_rejoin`): the reference is blended from the
      present state for ``rejoin_time``, and meanwhile each torque may change by at most
      ``torque_rate`` dt per step elapsed, starting from zero at the resume.

    :param law: the law (any of this package's).
    :param settings: thresholds and rejoin settings.
    """

    def __init__(self, law: object, settings: TimingSettings) -> None:
        self.law = law
        self.plan_ready = False
        self.plan_error: str | None = None
        self.settings = settings
        self.rejoin: Rejoin | None = None
        self.rejoin_until = -math.inf
        self.sent: tuple[float, ...] | None = None
        self.rate_limited = 0

    @property
    def settings(self) -> TimingSettings:
        """The thresholds and rejoin settings (new ones may warm up the plan)."""
        return self._settings

    @settings.setter
    def settings(self, settings: TimingSettings) -> None:
        self._settings = settings
        # A realtime arm controller that plans: compile the plan's kernels (or load them from
        # numba's cache) now, so that a stall does not wait for them. A lockstep run never
        # stalls; a failure here leaves the plain blend (plan_error says why).
        if (settings.rejoin_plan and settings.wall_clock and not self.plan_ready
                and self.plan_error is None and planning_arm(self.law) is not None):
            try:
                from robust_adaptive_control.control.rejoin_plan import warm_up
                warm_up()
            except Exception as exc:  # noqa: BLE001 - numba missing or failing: plain blends
                self.plan_error = f'the rejoin plan is off ({type(exc).__name__}: {exc})'
            else:
                self.plan_ready = True

    def rejoining(self, t: float) -> bool:
        """Return True while the rejoin started at the last stall lasts at ``t``."""
        return t < self.rejoin_until

    def answer(self, verdict: TimingVerdict, t: float, q: tuple[float, ...],
               qd: tuple[float, ...], reference: Reference,
               run: Callable[[Reference], Any]) -> tuple[Any, tuple[float, ...]]:
        """
        Run ``run(reference)`` (one law step) under the actions of ``verdict``.

        :return: the law's StepResult and the command to send (rate limited while rejoining).
        """
        kind = verdict.kind
        s = self.settings
        if kind is RESUME:
            self.rejoin = start_rejoin(self.law, t, q, qd, reference, s.rejoin_time,
                                       plan=s.rejoin_plan and self.plan_ready)
            self.rejoin_until = t + s.rejoin_time
            self.sent = None
        rejoining = t < self.rejoin_until
        if rejoining and self.rejoin is not None:
            reference = self.rejoin.wrap(reference)
        law = self.law
        freeze = kind is not FRESH or rejoining
        if freeze:
            frozen = law.frozen
            law.frozen = True
        try:
            result = run(reference)
        finally:
            if freeze:
                law.frozen = frozen
        command = result.command
        if rejoining:
            previous = self.sent if self.sent is not None else (0.0,) * len(command)
            # Steps elapsed since the last command sent; the first one after a stall starts
            # from zero torque one step before it.
            elapsed = 1 if kind is RESUME else min(1 + verdict.missed, 1000)
            step = s.torque_rate * s.dt * elapsed
            command, limited = rate_limited(command, previous, step)
            self.rate_limited += limited
        self.sent = command
        return result, command
