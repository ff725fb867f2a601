"""Re-planning after an actuator failure: continue, stop, shrink and brake, with their reasons."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.planning import failure_replan
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.circle import make_circle_reference
from robust_adaptive_control.planning.failure_replan import ACTIONS
from robust_adaptive_control.planning.failure_replan import circle_plan
from robust_adaptive_control.planning.failure_replan import failed_joints_phrase
from robust_adaptive_control.planning.failure_replan import prefetch_failure_maps
from robust_adaptive_control.planning.failure_replan import replan_after_failure
from robust_adaptive_control.planning.reference_source import plan_circle
from robust_adaptive_control.planning.reference_source import plan_sine
from robust_adaptive_control.planning.sine import SineParams
from robust_adaptive_control.planning.singularity import check_path
from robust_adaptive_control.planning.singularity import NONSINGULAR
from robust_adaptive_control.planning.singularity_cache import get_singularity_map

FULL = (False, False, False)
JOINT3_FAILED = (False, False, True)
JOINT2_FAILED = (False, True, False)
T_FAIL = 2.5
# Centre (0.15, 0) m, R = 0.345 m: radii 0.005 .. 0.495 m. Safe for the fully actuated arm
# (its only semi-singular bin near there is [0.500, 0.505) m), but it crosses 0.49 m, the edge
# of the nonsingular disc with joint 3 passive, near phi = 0, i.e. at the end of the lap.
OFFSET = CircleParams(center=(0.15, 0.0), radius=0.345)


@pytest.fixture(scope='module')
def nominal():
    """Give the planner's data with all three joints actuated (the failure runs' design)."""
    return nominal_arm('default').with_passive(FULL)


def radius(point):
    return math.hypot(point[0], point[1])


def max_jumps(ref, t0, t1, dt):
    """Largest change of p, p', p'' between samples dt apart."""
    values = np.array([ref(t) for t in np.arange(t0, t1, dt)]).reshape(-1, 3, 2)
    return np.abs(np.diff(values, axis=0)).max(axis=(0, 2))


def assert_continuous(ref, t0, t1):
    """p, p', p'' continuous: ten times finer sampling gives (about) ten times smaller steps."""
    coarse, fine = max_jumps(ref, t0, t1, 1e-3), max_jumps(ref, t0, t1, 1e-4)
    assert np.all(fine < 0.2 * coarse), (coarse, fine)


def test_default_circle_after_joint3_failure_continues(nominal):
    decision = replan_after_failure(nominal, JOINT3_FAILED, CircleParams(), T_FAIL)
    assert decision.ok and decision.action == 'continue'
    assert decision.reason.startswith('after joint 3 failed, the remaining path (t = 2.500 .. '
                                      '5.000 s) stays nonsingular')
    assert decision.nonsingular_radius == pytest.approx(0.49)
    assert decision.hold_point is None and decision.circle is None
    for t in (0.0, 2.5, 4.0, 6.0):
        assert decision.reference(t) == circle_reference(CircleParams(), t)


def test_default_circle_after_joint2_failure_brakes(nominal):
    decision = replan_after_failure(nominal, JOINT2_FAILED, CircleParams(), T_FAIL, 'shrink')
    smap = get_singularity_map(nominal.with_passive(JOINT2_FAILED))
    point = circle_reference(CircleParams(), T_FAIL)[0]
    # Independent of the decision: the reference point itself (radius 0.2 m) is not in the
    # nonsingular disc of this split, so neither a rest point nor a blend can be safe.
    assert smap.classify([point])[0] != NONSINGULAR and smap.nonsingular_radius < 0.2
    assert not decision.ok and decision.action == 'brake'
    assert decision.check.first_index == 0 and decision.check.first_time == T_FAIL
    assert 'after joint 2 failed, the circle is already outside the nonsingular region of ' \
           'the new split at t = 2.50 s' in decision.reason
    assert 'braking' in decision.reason
    assert_allclose(decision.hold_point, point, atol=1e-12)
    assert decision.nonsingular_radius == pytest.approx(smap.nonsingular_radius)


def test_off_centre_circle_after_joint3_failure_stops(nominal):
    decision = replan_after_failure(nominal, JOINT3_FAILED, OFFSET, T_FAIL, 'stop',
                                    blend_time=0.5)
    assert not decision.ok and decision.action == 'stop'
    check = decision.check
    assert T_FAIL < check.first_time <= 5.0 and radius(check.first_point) >= 0.49
    before = circle_reference(OFFSET, check.first_time - 0.002)[0]
    assert radius(before) < 0.49  # the first failing sample, sampled every 2 ms
    assert ('after joint 3 failed, the circle leaves the nonsingular region of the new split '
            f'at t = {check.first_time:.2f} s') in decision.reason
    assert 'stopping: the reference comes to rest' in decision.reason
    hold = circle_reference(OFFSET, T_FAIL)[0]
    assert_allclose(decision.hold_point, hold, atol=1e-12)
    ref = decision.reference
    assert ref(T_FAIL - 0.1) == circle_reference(OFFSET, T_FAIL - 0.1)
    assert ref(T_FAIL) == circle_reference(OFFSET, T_FAIL)
    (p, v, a) = ref(T_FAIL + 0.5)
    assert_allclose(p, hold, atol=1e-12) and v == (0.0, 0.0) and a == (0.0, 0.0)
    assert_continuous(ref, T_FAIL - 0.05, T_FAIL + 0.6)
    assert decision.plan.t_end == pytest.approx(T_FAIL + 0.5)


def test_off_centre_circle_after_joint3_failure_shrinks_to_largest_safe_circle(nominal):
    decision = replan_after_failure(nominal, JOINT3_FAILED, OFFSET, T_FAIL, 'shrink',
                                    margin=0.01)
    assert not decision.ok and decision.action == 'shrink'
    # Expected radius by hand: the ring's outer edge 0.15 + r + 0.01 must stay below 0.49 m
    # (the first semi-singular bin) on the 2.5 mm search grid 0.345 - 0.0025 k: r = 0.3275 m.
    assert decision.circle.radius == pytest.approx(0.3275, abs=1e-9)
    assert decision.circle.center == OFFSET.center and decision.circle.period == OFFSET.period
    assert 'shrinking to the concentric circle of radius 0.3275 m' in decision.reason
    smap = get_singularity_map(nominal.with_passive(JOINT3_FAILED))
    assert check_path(smap, [circle_reference(decision.circle, t)[0]
                                            for t in np.linspace(0.0, 5.0, 501)]).ok
    ref = decision.reference
    new = make_circle_reference(decision.circle, 0.0)
    assert ref(T_FAIL) == circle_reference(OFFSET, T_FAIL)
    for t in (3.0, 4.0, 5.0, 6.0):  # same timing: the new circle continues the lap
        assert_allclose(ref(t), new(t), atol=1e-12)
    assert_continuous(ref, T_FAIL - 0.05, T_FAIL + 0.6)


def test_shrink_falls_back_to_stop_when_no_concentric_circle_is_safe(nominal):
    # Centre (0.47, 0) m: the lap reaches 0.5 m, and every concentric ring of radius >= 0.01 m
    # with a 0.02 m clearance reaches 0.5 m too; at mid-lap the point (0.44, 0) m is safe.
    circle = CircleParams(center=(0.47, 0.0), radius=0.03)
    decision = replan_after_failure(nominal, JOINT3_FAILED, circle, T_FAIL, 'shrink',
                                    margin=0.02)
    assert decision.action == 'stop'
    assert 'no concentric circle of radius >= 0.010 m is reachable safely' in decision.reason


def test_continue_policy_keeps_the_unsafe_circle_and_says_so(nominal):
    decision = replan_after_failure(nominal, JOINT2_FAILED, CircleParams(), T_FAIL, 'continue')
    assert not decision.ok and decision.action == 'continue'
    assert 'continuing as configured (policy continue)' in decision.reason
    assert decision.reference(3.0) == circle_reference(CircleParams(), 3.0)


def test_too_few_actuators_brake():
    design = nominal_arm('default')  # joint 3 passive by design
    decision = replan_after_failure(design, (False, True, True), CircleParams(), 1.0)
    assert decision.action == 'brake' and decision.check is None
    assert decision.reason.startswith('after joint 2 failed, fewer than 2 actuators remain')
    assert math.isnan(decision.nonsingular_radius)


def test_plan_input_equals_circle_input(nominal):
    verdict = plan_circle(OFFSET, 1.0, get_singularity_map(nominal))
    assert verdict.ok
    from_plan = replan_after_failure(nominal, JOINT3_FAILED, verdict.plan, 3.5, 'shrink')
    from_circle = replan_after_failure(nominal, JOINT3_FAILED, OFFSET, 3.5, 'shrink',
                                       t_start=1.0)
    assert from_plan.reason == from_circle.reason
    assert from_plan.circle == from_circle.circle
    assert circle_plan(OFFSET, 1.0).t_end == 6.0


def test_remaining_path_after_the_end_is_the_rest_point(nominal):
    decision = replan_after_failure(nominal, JOINT3_FAILED, OFFSET, 7.0, 'stop')
    # At rest at the start point (0.495, 0) m, which the new split classes semi-singular.
    assert decision.action == 'brake' and decision.check.first_time == 7.0
    assert_allclose(decision.hold_point, (0.495, 0.0), atol=1e-12)


def test_the_map_comes_from_the_cache_for_the_new_split(nominal, monkeypatch):
    calls = []

    def recording(params, eps_d=1e-2, *args, **kwargs):
        calls.append((params, eps_d))
        return get_singularity_map(params, eps_d, *args, **kwargs)

    monkeypatch.setattr(failure_replan, 'get_singularity_map', recording)
    replan_after_failure(nominal, JOINT2_FAILED, CircleParams(), T_FAIL, eps_d=2e-2)
    assert calls == [(nominal.with_passive(JOINT2_FAILED), 2e-2)]


def test_prefetch_loads_the_maps_one_failure_away(monkeypatch):
    calls = []
    monkeypatch.setattr(failure_replan, 'get_singularity_map',
                        lambda params, eps_d: calls.append(params.passive))
    assert prefetch_failure_maps(nominal_arm('default').with_passive(FULL)) == 3
    assert calls == [(True, False, False), JOINT2_FAILED, JOINT3_FAILED]
    calls.clear()
    assert prefetch_failure_maps(nominal_arm('default')) == 0 and calls == []


def test_failed_joints_phrase(nominal):
    assert failed_joints_phrase(nominal, JOINT2_FAILED) == 'joint 2 failed'
    assert failed_joints_phrase(nominal, (False, True, True)) == 'joints 2 and 3 failed'
    assert failed_joints_phrase(nominal, (True, True, True)) == 'joints 1, 2 and 3 failed'
    assert failed_joints_phrase(nominal, FULL) == 'the split changed'


def test_bad_input_is_refused(nominal):
    with pytest.raises(ValueError, match="unknown failure policy 'park'"):
        replan_after_failure(nominal, JOINT3_FAILED, CircleParams(), 1.0, 'park')
    with pytest.raises(ValueError, match='one flag per joint'):
        replan_after_failure(nominal, (False, True), CircleParams(), 1.0)
    with pytest.raises(ValueError, match='blend_time must be positive'):
        replan_after_failure(nominal, JOINT3_FAILED, CircleParams(), 1.0, blend_time=0.0)
    with pytest.raises(ValueError, match='margin must be zero or positive'):
        replan_after_failure(nominal, JOINT3_FAILED, CircleParams(), 1.0, margin=-0.01)
    with pytest.raises(ValueError, match='needs a circle plan'):
        replan_after_failure(nominal, JOINT3_FAILED, plan_sine(SineParams(), 0.0).plan, 1.0)


def test_actions_are_the_documented_codes():
    assert ACTIONS == ('continue', 'stop', 'shrink', 'brake')
