"""Tests of control/timing.py: state ages and verdicts, the rejoin blend, stall runs headless."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.control import timing
from robust_adaptive_control.control.mrac import MracLaw
from robust_adaptive_control.control.timing import _quintic_decay
from robust_adaptive_control.control.timing import LatePolicy
from robust_adaptive_control.control.timing import Rejoin
from robust_adaptive_control.control.timing import start_rejoin
from robust_adaptive_control.control.timing import StateTiming
from robust_adaptive_control.control.timing import TimingSettings
from robust_adaptive_control.control.timing import TimingVerdict
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.scenarios import build_law
from robust_adaptive_control.scenarios import build_reference
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.stall_runs import recovery
from robust_adaptive_control.stall_runs import stall_run

DT = 1e-3


def test_quintic_decay_meets_its_six_boundary_conditions():
    T, d0, v0 = 0.5, 0.3, -1.2
    assert _quintic_decay(0.0, T, d0, v0) == pytest.approx((d0, v0, 0.0), abs=1e-12)
    assert _quintic_decay(T, T, d0, v0) == (0.0, 0.0, 0.0)
    assert _quintic_decay(T * (1 - 1e-9), T, d0, v0) == pytest.approx((0.0, 0.0, 0.0),
                                                                        abs=1e-6)
    # Rate and acceleration are the derivatives of the value (central differences).
    h = 1e-6
    for tau in (0.05, 0.2, 0.41):
        d, dd, ddd = _quintic_decay(tau, T, d0, v0)
        lo, hi = _quintic_decay(tau - h, T, d0, v0), _quintic_decay(tau + h, T, d0, v0)
        assert dd == pytest.approx((hi[0] - lo[0]) / (2 * h), rel=1e-6)
        assert ddd == pytest.approx((hi[1] - lo[1]) / (2 * h), rel=1e-6)


def test_rejoin_starts_at_the_present_state_and_ends_on_the_plan():
    def plan(t):
        return (0.2 * math.cos(t), 0.2 * math.sin(t)), (-0.2 * math.sin(t), 0.2 * math.cos(t)), \
            (-0.2 * math.cos(t), -0.2 * math.sin(t))

    rejoin = Rejoin(1.0, 0.5, (0.1, -0.3), (0.0, 0.0), plan)
    blended = rejoin.wrap(plan)
    p, v, a = blended(1.0)
    assert_allclose(p, (0.1, -0.3), atol=1e-15)
    assert_allclose(v, (0.0, 0.0), atol=1e-15)
    assert_allclose(a, plan(1.0)[2], atol=1e-15)  # d''(0) = 0: the plan's acceleration
    assert blended(1.5) == plan(1.5) and blended(2.0) == plan(2.0)
    assert rejoin.active(1.49) and not rejoin.active(1.5)


def test_rejoin_of_a_scalar_reference():
    rejoin = Rejoin(0.0, 1.0, (0.4,), (0.1,), lambda t: (t, 1.0, 0.0))
    p, v, a = rejoin.wrap(lambda t: (t, 1.0, 0.0))(0.0)
    assert (p, v, a) == pytest.approx((0.4, 0.1, 0.0))


def feed(timing_, k0, k1, lag=0.0, t_wall0=100.0):
    """States k0..k1-1 read in real time with a constant transport lag; the last verdict."""
    verdict = None
    for k in range(k0, k1):
        verdict = timing_.observe(k * DT, t_wall0 + k * DT + lag)
    return verdict


def test_fresh_late_stale_resume_and_old_states():
    s = TimingSettings(dt=DT)
    st = StateTiming(s)
    assert feed(st, 0, 600, lag=2e-4).kind == timing.FRESH
    assert st.realtime_clock
    # 5 ms more transport delay than the fastest recent delivery: late (> 3 ms), answered.
    v = st.observe(600 * DT, 100.0 + 600 * DT + 2e-4 + 5e-3)
    assert (v.kind, v.missed) == (timing.LATE, 0) and v.age == pytest.approx(5e-3, abs=1e-9)
    # Three missed steps (late_missed): late even when delivered at once.
    v = st.observe(604 * DT, 100.0 + 604 * DT + 2e-4)
    assert (v.kind, v.missed) == (timing.LATE, 3)
    # After missed steps and 30 ms old (> stale_age 20 ms): never answered; the gap stays open.
    v = st.observe(610 * DT, 100.0 + 610 * DT + 2e-4 + 0.03)
    assert v.kind == timing.STALE and st.last_t == pytest.approx(604 * DT)
    # A duplicate or an older stamp: old.
    assert st.observe(604 * DT, 100.7).kind == timing.OLD
    assert st.observe(500 * DT, 100.7).kind == timing.OLD
    # 2 s of nothing, then the newest state, fresh in age: a stall, rejoin.
    v = st.observe(2.604, 100.0 + 2.604 + 2e-4)
    assert (v.kind, v.missed) == (timing.RESUME, 1999)


def test_a_stall_of_the_whole_machine_costs_a_few_states_not_a_window():
    # Measured on a loaded 2-CPU VM: both processes stopped for 332 ms. The controller had
    # missed 0.649 and 0.650; it read 0.651 332 ms late; the simulator had skipped the periods
    # (its clock now lags wall time by 332 ms), so every later state comes live at a new offset.
    st = StateTiming(TimingSettings(dt=DT))
    assert feed(st, 0, 649, lag=2e-4).kind == timing.FRESH
    kinds = [st.observe(k * DT, 100.0 + k * DT + 2e-4 + 0.332).kind for k in range(651, 654)]
    assert kinds == [timing.STALE] * 3  # one of them could be a backlog: not answered
    v = st.observe(654 * DT, 100.0 + 654 * DT + 2e-4 + 0.332)
    assert (v.kind, v.missed) == (timing.LATE, 5) and v.age < 1e-9  # a live stream: answered
    assert st.clock_shifts == 1 and st.clock_shift_total == pytest.approx(0.332, abs=1e-9)
    # From then on fresh, and the clock still counts as realtime (the shift is not a rate).
    assert {st.observe(k * DT, 100.0 + k * DT + 2e-4 + 0.332).kind
            for k in range(655, 1655)} == {timing.FRESH}
    assert st.realtime_clock
    # Without the rule the 332 ms offset made these states stale until the window forgot the
    # old minimum: 100 to 250 states (the rule off: SHIFT_RUN beyond any run).
    old = StateTiming(TimingSettings(dt=DT))
    feed(old, 0, 649, lag=2e-4)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(timing, 'SHIFT_RUN', 10**9)
        stale = sum(old.observe(k * DT, 100.0 + k * DT + 2e-4 + 0.332).kind == timing.STALE
                    for k in range(651, 1651))
    assert stale >= 100


def test_skipped_periods_of_a_loaded_simulator_freeze_no_adaptation_for_long():
    # Ten skips of 4 ms (the simulator woke up late and dropped the periods): each moves its
    # clock 4 ms behind wall time. Late (adaptation frozen) for a few states after each, then
    # fresh again.
    st = StateTiming(TimingSettings(dt=DT))
    feed(st, 0, 600, lag=2e-4)
    kinds = []
    for k in range(600, 3600):
        shift = 4e-3 * min(10, max(0, (k - 600) // 300 + 1))
        kinds.append(st.observe(k * DT, 100.0 + k * DT + 2e-4 + shift).kind)
    assert set(kinds) <= {timing.FRESH, timing.LATE}
    assert kinds.count(timing.LATE) <= 10 * (timing.SHIFT_RUN - 1)
    assert st.clock_shifts == 10 and st.clock_shift_total == pytest.approx(0.04, abs=1e-9)
    assert st.realtime_clock


def test_a_backlog_read_in_a_burst_is_no_clock_shift():
    # Ten states read at one instant 30 ms after the last of them was published (a reader that
    # stalled with a deep queue): their offsets are a period apart, not a live stream. They
    # are late; the stream after them is fresh against the old minimum.
    st = StateTiming(TimingSettings(dt=DT))
    feed(st, 0, 600, lag=2e-4)
    burst = 100.0 + 609 * DT + 2e-4 + 0.03
    verdicts = [st.observe(k * DT, burst) for k in range(600, 610)]
    assert {v.kind for v in verdicts} == {timing.LATE}
    assert min(v.age for v in verdicts) == pytest.approx(0.03, abs=1e-9)
    assert st.clock_shifts == 0
    assert feed(st, 610, 700, lag=2e-4).kind == timing.FRESH


def test_a_lockstep_controller_follows_no_clock_shift():
    # late.wall_clock false (lockstep): ages are never judged, so nothing is followed.
    st = StateTiming(TimingSettings(dt=DT, wall_clock=False))
    feed(st, 0, 600, lag=2e-4)
    assert feed(st, 600, 700, lag=0.1).kind == timing.FRESH
    assert st.clock_shifts == 0


def test_an_unanswered_resume_passes_to_the_state_that_replaces_it():
    resume = TimingVerdict(timing.RESUME, 0.0, 1999)
    fresh = TimingVerdict(timing.FRESH, 0.001, 0)
    assert timing.carry_resume(resume, fresh) == TimingVerdict(timing.RESUME, 0.001, 2000)
    late = TimingVerdict(timing.LATE, 0.004, 2)
    assert timing.carry_resume(resume, late) == TimingVerdict(timing.RESUME, 0.004, 2002)
    # Nothing to carry: no previous state, or it was not a resume; a new resume, a stale or an
    # old state keep their own verdicts.
    assert timing.carry_resume(None, fresh) is fresh
    assert timing.carry_resume(fresh, late) is late
    for own in (TimingVerdict(timing.RESUME, 0.0, 80), TimingVerdict(timing.STALE, 0.03, 5),
                TimingVerdict(timing.OLD, 0.0, 0)):
        assert timing.carry_resume(resume, own) is own


def test_a_lockstep_clock_has_no_age():
    # Simulation time 3x faster than wall time (lockstep): only stamps count, age is 0.
    st = StateTiming(TimingSettings(dt=DT))
    for k in range(1000):
        v = st.observe(k * DT, 50.0 + k * DT / 3.0 + (0.05 if k == 900 else 0.0))
        assert v.kind == timing.FRESH and v.age == 0.0
    assert not st.realtime_clock


@pytest.mark.parametrize(('field', 'value', 'words'), [
    ('late_age', 0.0, 'late_age must be a finite number > 0'),
    ('stale_age', math.nan, 'stale_age must be a finite number > 0'),
    ('late_missed', 0, 'late_missed must be a whole number >= 1'),
    ('stall_gap', 0.0015, 'stall_gap must be more than two control periods'),
    ('stale_age', 0.001, 'must not be below late_age'),
])
def test_invalid_timing_settings_say_why(field, value, words):
    with pytest.raises(ValueError, match=words):
        TimingSettings(**{field: value})


def test_rate_limited_moves_each_torque_by_at_most_the_step():
    out, limited = timing.rate_limited((5.0, -5.0, 0.1), (0.0, 0.0, 0.0), 0.2)
    assert out == (0.2, -0.2, 0.1) and limited
    assert timing.rate_limited((0.1,), (0.0,), 0.2) == ((0.1,), False)


def test_start_rejoin_reseats_a_reference_model_and_blends_an_arm_reference():
    mrac = MracLaw()
    assert start_rejoin(mrac, 2.0, (0.7,), (-0.2,), lambda t: (1.0, 0.0, 0.0), 0.5) is None
    assert (mrac.model.thm, mrac.model.thmd, mrac.model.clock) == (0.7, -0.2, 2.0)
    scenario = get_scenario('arm_default')
    law = build_law(scenario)
    q, qd = np.array([-2.5, 2.0, 1.5]), np.array([0.3, -0.1, 0.2])
    rejoin = start_rejoin(law, 1.0, tuple(q), tuple(qd), build_reference(scenario), 0.5)
    p, v, _ = rejoin.wrap(build_reference(scenario))(1.0)
    assert_allclose(p, planar_arm.forward_kinematics(scenario.nominal, q), atol=1e-15)
    assert_allclose(v, planar_arm.jacobian(scenario.nominal, q) @ qd, atol=1e-15)


def plain(**kwargs):
    """Late-state settings with the plain quintic blend (no plan for the free link)."""
    return TimingSettings(dt=DT, rejoin_plan=False, **kwargs)


def test_after_a_2_s_stall_the_arm_rejoins_without_a_torque_burst():
    # The aims for a 2 s controller stall: peak torque <= 15 N m, joint rates <= 10 rad/s, back
    # under 1 cm within 2 s of the resume. The stall from t = 1.5 s is the demo's; there the
    # free link turns at -0.7 rad/s at the resume and the tip is 0.8 m from the reference.
    run, resume = stall_run(1.5)
    peak_tau, peak_qd, back = recovery(run, resume)
    assert peak_tau <= 15.0 and peak_qd <= 10.0 and back <= 2.0, (peak_tau, peak_qd, back)
    # Adaptation frozen during the rejoin (1.5 s): theta_hat unchanged over it.
    rejoin = (run['t'] >= resume) & (run['t'] < resume + 1.5)
    assert rejoin.sum() == 1500 and (run['theta'][rejoin] == run['theta'][rejoin][0]).all()
    # The plain quintic blend of the same length: the blend's tip acceleration across the free
    # link spins it up, and the law needs the 50 N m limit (what the plan prevents; this also
    # shows that the first assertion can fail).
    peak_tau, _, _ = recovery(*stall_run(1.5, settings=plain()))
    assert peak_tau == 50.0
    # The same stall answered as an ordinary state: the law sees the whole error at once.
    peak_tau, _, _ = recovery(*stall_run(1.5, policy=False))
    assert peak_tau == 50.0


@pytest.mark.slow
def test_a_stall_at_any_phase_of_the_circle_is_recovered_within_the_aims():
    # Ten stall phases 0.5 .. 4.1 s: with the planned blend every one meets the three aims
    # (measured over 46 phases 0.3-4.8 s, benchmarks/bench_stall.py --headless: peak torque at
    # most 4.6 N m, rates at most 7.1 rad/s, back under 1 cm 1.32-1.41 s; the limits are the
    # aims themselves, with that margin).
    for start in 0.5 + 0.4 * np.arange(10):
        run, resume = stall_run(float(start))
        peak_tau, peak_qd, back = recovery(run, resume)
        assert np.isfinite(run['qd']).all()
        assert peak_tau <= 15.0 and peak_qd <= 10.0 and back <= 2.0, (start, peak_tau, peak_qd,
                                                                      back)
    # The plain blend misses the torque or rate aims at some of these phases (measured: 4 of
    # the 10 with 1.5 s, at 2.1, 2.5, 2.9 and 3.3 s): the plan is what meets them.
    missed = 0
    for start in (2.1, 2.5, 3.3):
        peak_tau, peak_qd, _ = recovery(*stall_run(start, settings=plain()))
        missed += peak_tau > 15.0 or peak_qd > 10.0
    assert missed == 3


def test_late_policy_freezes_on_late_states_and_limits_the_first_commands_of_a_rejoin():
    scenario = get_scenario('arm_default')
    law, reference = build_law(scenario), build_reference(scenario)
    settings = TimingSettings(dt=DT, torque_rate=200.0)
    late = LatePolicy(law, settings)
    q, qd = (-2.3, 2.0, 1.6), (0.0, 0.0, 0.0)

    def run(ref, t=1.0):
        return law.step(t, q, qd, ref)

    before = law.estimates.theta_hat
    result, command = late.answer(TimingVerdict(timing.LATE, 0.01, 0), 1.0, q, qd, reference,
                                  run)
    assert law.estimates.theta_hat == before and command == result.command  # frozen, unlimited
    assert law.frozen is False  # the freeze was for that step only
    law.frozen = True  # a user's freeze survives the policy's own
    late.answer(TimingVerdict(timing.FRESH, 0.0, 0), 1.001, q, qd, reference, run)
    assert law.frozen is True
    law.frozen = False
    # A resume: the first command may differ from zero torque by torque_rate * dt = 0.2 N m,
    # the next ones by 0.2 N m more per step, and the missed steps of a late state count.
    _, first = late.answer(TimingVerdict(timing.RESUME, 0.0, 1999), 3.0, q, qd, reference, run)
    assert max(abs(c) for c in first) <= 0.2 + 1e-12
    _, second = late.answer(TimingVerdict(timing.FRESH, 0.0, 0), 3.001, q, qd, reference, run)
    assert max(abs(a - b) for a, b in zip(second, first, strict=True)) <= 0.2 + 1e-12
    _, third = late.answer(TimingVerdict(timing.LATE, 0.0, 4), 3.006, q, qd, reference, run)
    assert max(abs(a - b) for a, b in zip(third, second, strict=True)) <= 1.0 + 1e-12
    assert late.rejoining(3.0 + 1.5 - 1e-9) and not late.rejoining(3.0 + 1.5)
    assert law.estimates.theta_hat == before  # frozen through the rejoin


def test_without_the_wall_clock_a_lockstep_run_at_wall_speed_is_never_late():
    # States at exactly wall speed (the clock looks realtime), one of them read 10 ms late:
    # late with the age rule, fresh without it (late.wall_clock false: a lockstep simulator).
    for wall_clock, expected in ((True, timing.LATE), (False, timing.FRESH)):
        observer = timing.StateTiming(timing.TimingSettings(wall_clock=wall_clock))
        kinds = [observer.observe(k * 1e-3, 100.0 + k * 1e-3).kind for k in range(600)]
        assert set(kinds) == {timing.FRESH}
        assert observer.realtime_clock
        assert observer.observe(0.6, 100.6 + 0.01).kind == expected
