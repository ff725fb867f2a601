"""
The realtime simulator's pacer: wall-clock deadlines of a fixed-rate loop. No ROS.

Step k of the loop is due at ``t0 + (k + 1 - k0) dt`` on ``time.perf_counter``; :meth:`wait`
serves the executor (any callable that waits for work with a timeout) until the next step is
due, sleeping in it, or polling the last ``busy`` seconds of the period; :meth:`skip` moves the
schedule by whole periods after a late wake-up instead of bursting to catch up. The simulator
node (docs/simulator.md, "Real-time scheduling") owns one; the rules are tested on a fake clock
in ``test/test_realtime_pacer.py``.
"""

from __future__ import annotations

from collections.abc import Callable
import time

# No executor work is started closer than this to a deadline (s) when polling: a callback
# started later could delay the step (one command callback costs about 0.1-0.2 ms here).
CALLBACK_GUARD = 2.5e-4


class RealtimePacer:
    """
    Deadlines of a loop of period ``dt`` (s), anchored at a step.

    :param dt: the period (s), > 0.
    :param clock: the wall clock (s); ``time.perf_counter`` unless a test fakes it.
    """

    def __init__(self, dt: float, clock: Callable[[], float] = time.perf_counter) -> None:
        if not dt > 0.0:
            raise ValueError(f'the period must be > 0 s (got {dt})')
        self.dt = dt
        self.clock = clock
        self.t0 = clock()
        self.k0 = 0
        self.overruns = 0
        self.last_step_time: float | None = None

    def anchor(self, k: int) -> None:
        """Restart the schedule: the state of step ``k`` is due now (it is published now)."""
        self.t0 = self.clock()
        self.k0 = k
        self.last_step_time = None

    def deadline(self, k: int) -> float:
        """Return the wall time at which the step from state ``k`` is due."""
        return self.t0 + (k + 1 - self.k0) * self.dt

    def wait(self, step: Callable[[], int], serve: Callable[[float], None],
             busy: float = 0.0) -> float:
        """
        Serve the executor until the step from state ``step()`` is due; return its deadline.

        ``step`` is read again after each serve: a callback (a reset) may move the schedule.
        The executor is served at least once per step, even when late, or it would starve.

        :param serve: waits for work at most the given seconds and runs it
            (``executor.spin_once(timeout_sec=...)``).
        :param busy: the last part of the period polled instead of slept (s); 0 sleeps in the
            executor right up to the deadline (the answer to the current state is then served
            however late in the period it comes).
        """
        clock = self.clock
        served = False
        if busy <= 0.0:
            while True:
                remaining = self.deadline(step()) - clock()
                if remaining <= 0.0 and served:
                    break
                serve(max(0.0, remaining))
                served = True
            return self.deadline(step())
        guard = min(CALLBACK_GUARD, 0.25 * self.dt)
        while True:
            remaining = self.deadline(step()) - clock()
            if remaining <= guard and served:
                break
            serve(max(0.0, remaining - max(busy, guard)))
            served = True
        deadline = self.deadline(step())
        while clock() < deadline:
            pass
        return deadline

    def late_periods(self, now: float, deadline: float) -> int:
        """Whole periods by which ``now`` is past ``deadline`` (0 when less than one)."""
        late = now - deadline
        return int(late / self.dt) if late >= self.dt else 0

    def skip(self, periods: int) -> None:
        """Move the schedule by ``periods`` whole periods (counted in :attr:`overruns`)."""
        self.overruns += periods
        self.t0 += periods * self.dt

    def period_error(self, now: float) -> float | None:
        """``|now - previous step - dt|`` (s) of a step taken at ``now``; None for the first."""
        last, self.last_step_time = self.last_step_time, now
        return None if last is None else abs(now - last - self.dt)
