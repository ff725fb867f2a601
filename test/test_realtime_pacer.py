"""Tests of the realtime pacer (nodes/realtime_pacer.py) on a fake clock."""

import pytest
from robust_adaptive_control.nodes.realtime_pacer import CALLBACK_GUARD
from robust_adaptive_control.nodes.realtime_pacer import RealtimePacer

DT = 1e-3


TICK = 1e-6  # s each reading of the fake clock takes (a real poll loop advances too)


class FakeClock:
    """A clock that moves by TICK per reading and by whatever the fake executor sleeps."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.waits: list[float] = []

    def __call__(self) -> float:
        self.t += TICK
        return self.t

    def serve(self, timeout: float) -> None:
        """Sleep the whole timeout: an executor with no work."""
        self.waits.append(timeout)
        self.t += timeout


def test_deadlines_follow_the_anchor():
    clock = FakeClock()
    pacer = RealtimePacer(DT, clock)
    pacer.anchor(7)
    assert pacer.deadline(7) == pacer.t0 + DT
    assert pacer.deadline(9) == pytest.approx(pacer.t0 + 3 * DT, abs=1e-12)


def test_sleeping_wait_serves_until_the_deadline():
    clock = FakeClock()
    pacer = RealtimePacer(DT, clock)
    pacer.anchor(0)
    start = pacer.t0
    deadline = pacer.wait(lambda: 0, clock.serve)
    assert deadline == start + DT and clock.t >= deadline
    assert clock.waits[0] == pytest.approx(DT, abs=1e-5) and sum(clock.waits) < DT


def test_a_late_caller_is_still_served_once():
    clock = FakeClock()
    pacer = RealtimePacer(DT, clock)
    pacer.anchor(0)
    clock.t += 5 * DT  # woke up 5 periods late
    pacer.wait(lambda: 0, clock.serve)
    assert clock.waits == [0.0]  # served once without waiting, then on


def test_polling_leaves_the_guard_and_busy_part_to_the_spin():
    clock = FakeClock()
    pacer = RealtimePacer(DT, clock)
    pacer.anchor(0)
    busy = 3e-4
    start = pacer.t0
    deadline = pacer.wait(lambda: 0, clock.serve, busy)
    # served (slept) up to the busy part before the deadline, then polled up to it
    assert clock.waits[0] == pytest.approx(DT - max(busy, CALLBACK_GUARD), abs=1e-5)
    assert all(w == 0.0 for w in clock.waits[1:])
    assert sum(clock.waits) < DT - busy + 1e-5
    assert deadline == start + DT and clock.t >= deadline


def test_a_reset_inside_a_callback_moves_the_schedule():
    clock = FakeClock()
    pacer = RealtimePacer(DT, clock)
    pacer.anchor(50)
    state = {'k': 50}

    def serve(timeout):
        clock.serve(timeout / 2)
        if state['k']:  # the reset service, once: back to step 0, anchored now
            state['k'] = 0
            pacer.anchor(0)

    deadline = pacer.wait(lambda: state['k'], serve)
    assert pacer.k0 == 0 and deadline == pacer.deadline(0) and clock.t >= deadline


def test_late_periods_skip_and_period_errors():
    pacer = RealtimePacer(DT, FakeClock())
    pacer.anchor(0)
    assert pacer.late_periods(10.0, 10.0 + 0.5 * DT) == 0
    assert pacer.late_periods(10.0 + 0.9 * DT, 10.0) == 0
    assert pacer.late_periods(10.0 + 3.5 * DT, 10.0) == 3
    t0 = pacer.t0
    pacer.skip(3)
    assert pacer.overruns == 3 and pacer.t0 == pytest.approx(t0 + 3 * DT)
    assert pacer.period_error(1.0) is None
    assert pacer.period_error(1.0 + 1.2 * DT) == pytest.approx(0.2 * DT)
    pacer.anchor(0)
    assert pacer.period_error(2.0) is None  # a new schedule has no previous step


def test_the_period_must_be_positive():
    with pytest.raises(ValueError, match='> 0'):
        RealtimePacer(0.0)
