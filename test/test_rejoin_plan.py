"""Tests of control/rejoin_plan.py: the planned rejoin for the free link, its cost and search."""

from dataclasses import replace
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.control import rejoin_plan as rp
from robust_adaptive_control.control import timing
from robust_adaptive_control.control.failover import FailoverLaw
from robust_adaptive_control.control.timing import _quintic_decay
from robust_adaptive_control.control.timing import LatePolicy
from robust_adaptive_control.control.timing import PlannedRejoin
from robust_adaptive_control.control.timing import planning_arm
from robust_adaptive_control.control.timing import Rejoin
from robust_adaptive_control.control.timing import start_rejoin
from robust_adaptive_control.control.timing import TimingSettings
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.scenarios import build_law
from robust_adaptive_control.scenarios import build_reference
from robust_adaptive_control.scenarios import get_scenario

# A resume state like the 1.5 s stall's (headless): the actuated joints braked, the free link
# turning at -0.72 rad/s, the tip 0.72 m from the reference.
T0, Q, QD = 3.5, (-2.2, 1.9, 0.2), (0.01, 0.0, -0.72)


def _inputs(duration=1.5, reference=None):
    scenario = get_scenario('arm_default')
    arm = scenario.nominal
    q, qd = np.asarray(Q), np.asarray(QD)
    tip = tuple(float(x) for x in planar_arm.forward_kinematics(arm, q))
    rate = tuple(float(x) for x in planar_arm.jacobian(arm, q) @ qd)
    return rp.plan_inputs(arm, T0, duration, Q, QD, tip, rate,
                          reference or build_reference(scenario), _quintic_decay)


def test_the_shaping_terms_vanish_with_two_derivatives_at_both_ends():
    for s in (0.0, 1.0):
        for w, wd, wdd in rp.shaping(s):
            assert (w, wd, wdd) == (0.0, 0.0, 0.0)
    # the derivatives are those of the polynomial 64 s^3 (1 - s)^3 s^k (central differences)
    h = 1e-6
    for k, (w, wd, wdd) in enumerate(rp.shaping(0.3)):
        f = [64.0 * x ** 3 * (1.0 - x) ** 3 * x ** k for x in (0.3 - h, 0.3, 0.3 + h)]
        assert w == pytest.approx(f[1], rel=1e-12)
        assert wd == pytest.approx((f[2] - f[0]) / (2 * h), rel=1e-6)
        assert wdd == pytest.approx((f[2] - 2 * f[1] + f[0]) / h ** 2, rel=1e-3)
    assert max(w for w, _, _ in rp.shaping(0.5)) == 1.0  # k = 0 peaks at 1 in the middle


def test_the_compiled_cost_is_the_numpy_one():
    rng = np.random.default_rng(3)
    for inputs in (_inputs(), replace(_inputs(), elbow=-1.0)):  # both elbows
        for a in [np.zeros(rp.N_COEF), *rng.normal(0.0, 0.3, (5, rp.N_COEF))]:
            assert rp.plan_cost(a, *inputs.args()) == pytest.approx(
                rp.plan_cost_reference(a, inputs), rel=1e-12)
    # a tip path out of reach is penalised by how far: the cost grows without a bound
    far = [rp.plan_cost(np.full(rp.N_COEF, x), *_inputs().args()) for x in (2.0, 4.0)]
    assert far[1] > far[0] > 10.0


def test_the_free_link_follows_the_tip_acceleration_as_the_arm_dynamics_say():
    # psi'' = gain (e(psi) x p'') for any state and torques of the arm whose last joint is
    # passive (no friction): checked against the full forward dynamics.
    arm = get_scenario('arm_default').nominal
    rng = np.random.default_rng(5)
    for _ in range(5):
        q, qd, tau = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3), rng.uniform(-5, 5, 2)
        qdd = planar_arm.forward_dynamics(arm, q, qd, tau)
        acc = planar_arm.jacobian(arm, q) @ qdd + planar_arm.jdot_qdot(arm, q, qd)
        psi = q.sum()
        cross = math.cos(psi) * acc[1] - math.sin(psi) * acc[0]
        assert qdd.sum() == pytest.approx(rp.link_gain(arm) * cross, rel=1e-9, abs=1e-9)


def test_the_free_link_gain_is_newton_euler_of_the_last_link():
    # (I3 - m3 c3 (l3 - c3)) psi'' = -m3 c3 (e x p''): for the real default arm (uniform rods)
    # I3 = m3 l3^2 / 12, c3 = l3 / 2, so the gain is -m3 (l3/2) / (m3 l3^2 (1/12 - 1/4)) = 3 / l3,
    # 6 1/m for l3 = 0.5 m.
    arm = get_scenario('arm_default').real
    assert (arm.inertias[2], arm.com[2]) == pytest.approx(
        (arm.masses[2] * arm.lengths[2] ** 2 / 12.0, arm.lengths[2] / 2.0), rel=1e-12)
    assert rp.link_gain(arm) == pytest.approx(3.0 / arm.lengths[2], rel=1e-12)


def test_the_plan_lowers_the_cost_of_the_plain_blend():
    inputs = _inputs()
    plan = rp.plan_rejoin(inputs)
    assert plan.plain_cost == rp.plan_cost(np.zeros(rp.N_COEF), *inputs.args())
    assert plan.cost == pytest.approx(rp.plan_cost(np.array(plan.coefficients).ravel(),
                                                   *inputs.args()), rel=1e-12)
    # measured: 23 -> 3 (the plain blend needs joint rates far above 10 rad/s at this state)
    assert plan.cost < 0.5 * plan.plain_cost
    # the last step (a reflection, a contraction and a shrink) may pass the budget
    assert plan.evals <= rp.EVALS + rp.N_COEF + 1
    assert rp.plan_rejoin(inputs, evals=100).evals <= 100 + rp.N_COEF + 1


def test_past_the_buffered_span_the_reference_is_continued_at_constant_velocity():
    scenario = get_scenario('arm_default')
    full = build_reference(scenario)
    end = T0 + 0.95

    def buffered(t):
        if t > end + 1e-12:
            raise ValueError(f'the reference does not cover t = {t} s')
        return full(t)

    inputs = _inputs(reference=buffered)
    i = int(math.floor(0.95 / rp.STEP + 1e-9))  # the last grid time the buffer covers
    p, v, _ = full(T0 + i * rp.STEP)
    k = len(inputs.tip_ref) - 1
    assert_allclose(inputs.tip_ref[k], np.asarray(p) + np.asarray(v) * (k - i) * rp.STEP,
                    rtol=0, atol=1e-12)
    assert (inputs.acc_ref[i + 1:] == 0.0).all()
    with pytest.raises(ValueError, match='does not cover'):
        _inputs(reference=lambda t: buffered(t + 10.0))  # not even the resume is covered


def test_a_planned_rejoin_starts_at_the_present_state_and_ends_on_the_plan():
    scenario = get_scenario('arm_default')
    law, reference = build_law(scenario), build_reference(scenario)
    rejoin = start_rejoin(law, T0, Q, QD, reference, 1.5, plan=True)
    assert isinstance(rejoin, PlannedRejoin) and rejoin.plan.cost < rejoin.plan.plain_cost
    blended = rejoin.wrap(reference)
    q = np.asarray(Q)
    p, v, _ = blended(T0)
    assert_allclose(p, planar_arm.forward_kinematics(scenario.nominal, q), atol=1e-15)
    assert_allclose(v, planar_arm.jacobian(scenario.nominal, q) @ np.asarray(QD), atol=1e-15)
    assert blended(T0 + 1.5) == reference(T0 + 1.5)
    # continuous up to the acceleration at the end (the shaping terms vanish there)
    for a, b in zip(blended(T0 + 1.5 - 1e-9), reference(T0 + 1.5 - 1e-9), strict=True):
        assert_allclose(a, b, atol=1e-6)
    # the shaping terms are what differs from the plain blend, and they are not zero
    plain = Rejoin(T0, 1.5, tuple(p), tuple(v), reference).wrap(reference)
    mid = T0 + 0.75
    shaped = [sum(a * w for a, (w, _, _) in zip(coefs, rp.shaping(0.5), strict=True))
              for coefs in rejoin.plan.coefficients]
    assert_allclose(np.subtract(blended(mid)[0], plain(mid)[0]), shaped, atol=1e-12)
    assert max(map(abs, shaped)) > 1e-3
    # velocity and acceleration are the time derivatives of the blend (the 1/T, 1/T^2 scaling)
    h = 1e-5
    for t in (T0 + 0.3, mid, T0 + 1.2):
        (pm, vm, _), (_, v0, a0), (pp, vp, _) = (blended(t - h), blended(t), blended(t + h))
        assert_allclose(v0, (np.subtract(pp, pm)) / (2 * h), rtol=1e-6, atol=1e-8)
        assert_allclose(a0, (np.subtract(vp, vm)) / (2 * h), rtol=1e-5, atol=1e-6)
    # without the plan, the plain blend
    assert type(start_rejoin(law, T0, Q, QD, reference, 1.5)) is Rejoin


def test_only_the_arm_whose_last_joint_alone_is_passive_is_planned():
    arm = get_scenario('arm_default').nominal
    assert rp.plannable(arm)
    assert not rp.plannable(arm.with_passive((False, True, True)))
    assert not rp.plannable(arm.with_passive((False, False, False)))
    mrac = build_law(get_scenario('mrac_default'))
    assert start_rejoin(mrac, 1.0, (0.1,), (0.0,), lambda t: (0.0, 0.0, 0.0), 1.5,
                        plan=True) is None


def test_rejoin_plan_must_be_a_boolean():
    with pytest.raises(ValueError, match='rejoin_plan must be true or false'):
        TimingSettings(rejoin_plan='yes')
    assert TimingSettings().rejoin_plan is True and TimingSettings().rejoin_time == 1.5
    assert math.isclose(timing.TimingSettings().rejoin_time, 1.5)


def test_a_plan_that_cannot_be_made_leaves_the_plain_blend_with_the_reason(monkeypatch):
    scenario = get_scenario('arm_default')
    law, reference = build_law(scenario), build_reference(scenario)

    def broken(inputs, evals=rp.EVALS):
        raise RuntimeError('no plan today')

    monkeypatch.setattr(rp, 'plan_rejoin', broken)
    rejoin = start_rejoin(law, T0, Q, QD, reference, 1.5, plan=True)
    assert type(rejoin) is Rejoin
    assert rejoin.plan_error == 'the plan failed (RuntimeError: no plan today)'
    monkeypatch.setattr(rp, 'plan_rejoin', lambda inputs, evals=rp.EVALS: rp.RejoinPlan(
        ((0.0,) * rp.NB,) * 2, math.nan, math.nan, 0))
    assert 'no finite cost' in start_rejoin(law, T0, Q, QD, reference, 1.5, plan=True).plan_error
    longer = start_rejoin(law, T0, Q, QD, reference, rp.MAX_DURATION + 1.0, plan=True)
    assert type(longer) is Rejoin and 'longer than the plan covers' in longer.plan_error
    with pytest.raises(ValueError, match='does not cover'):  # the caller's case, not a plan's
        start_rejoin(law, T0, Q, QD, lambda t: (_ for _ in ()).throw(
            ValueError(f'the reference does not cover t = {t} s')), 1.5, plan=True)


def test_the_policy_warms_the_plan_up_only_for_a_realtime_arm_that_plans(monkeypatch):
    calls = []
    monkeypatch.setattr(rp, 'warm_up', lambda: calls.append(1))
    arm_law = build_law(get_scenario('arm_default'))
    LatePolicy(build_law(get_scenario('mrac_default')), TimingSettings())
    LatePolicy(arm_law, TimingSettings(wall_clock=False))  # lockstep never stalls
    LatePolicy(arm_law, TimingSettings(rejoin_plan=False))
    assert calls == []
    policy = LatePolicy(arm_law, TimingSettings())
    assert calls == [1] and policy.plan_ready
    policy.settings = TimingSettings(late_age=0.004)  # new settings: no second warm-up
    assert calls == [1]
    lockstep = LatePolicy(arm_law, TimingSettings(wall_clock=False))
    lockstep.settings = TimingSettings()  # switched to realtime at run time: warmed then
    assert calls == [1, 1] and lockstep.plan_ready


def test_without_numba_the_policy_says_so_and_rejoins_with_the_plain_blend(monkeypatch):
    def missing():
        raise ImportError("No module named 'numba'")

    monkeypatch.setattr(rp, 'warm_up', missing)
    scenario = get_scenario('arm_default')
    law, reference = build_law(scenario), build_reference(scenario)
    policy = LatePolicy(law, TimingSettings())
    assert not policy.plan_ready
    assert policy.plan_error == "the rejoin plan is off (ImportError: No module named 'numba')"
    policy.answer(timing.TimingVerdict(timing.RESUME, 0.0, 2000), T0, Q, QD, reference,
                  lambda ref: law.step(T0, Q, QD, ref))
    assert type(policy.rejoin) is Rejoin


def test_a_failover_law_is_planned_only_while_its_split_is_the_design_one():
    arm = get_scenario('arm_default').nominal
    law = FailoverLaw(arm, prefetch=False)
    assert planning_arm(law) is arm
    law.report_failure(1)  # joint 2 failed: another split, another free-link model
    assert law.passive == (False, True, True) and planning_arm(law) is None
