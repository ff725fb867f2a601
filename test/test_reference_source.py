"""Reference source: checked start, refused and accepted changes, smooth switching rules."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.reference_source import change_plan
from robust_adaptive_control.planning.reference_source import make_sine_reference
from robust_adaptive_control.planning.reference_source import plan_circle
from robust_adaptive_control.planning.reference_source import plan_sine
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams
from robust_adaptive_control.planning.singularity import check_circle
from robust_adaptive_control.planning.singularity import NONSINGULAR
from robust_adaptive_control.planning.singularity import SEMI_SINGULAR
from robust_adaptive_control.planning.singularity_cache import get_singularity_map

BLEND = 0.5


@pytest.fixture(scope='module')
def smap():
    return get_singularity_map(nominal_arm('default'), use_disk_cache=False)


class AnnulusMap:
    """Region map whose nonsingular region is the annulus 0.1 m <= |p| < 0.49 m (not convex)."""

    def classify(self, points):
        radius = np.hypot(*np.asarray(points, dtype=float).T)
        inside = (radius >= 0.1) & (radius < 0.49)
        return np.where(inside, NONSINGULAR, SEMI_SINGULAR).astype(np.int8)

    def describe_region(self, code):
        return 'semi-singular'

    def limit_sentence(self):
        return 'the nonsingular region is the annulus 0.1 m .. 0.49 m'


def _started(smap, params, t_start=0.0):
    verdict = plan_circle(params, t_start, smap)
    assert verdict.ok, verdict.reason
    return verdict.plan


def _max_step(ref, t0, t1, dt=1e-3):
    """Largest change of p, p' and p'' between samples dt apart over [t0, t1]."""
    values = np.array([ref(t) for t in np.arange(t0, t1, dt)]).reshape(-1, 3, 2)
    return np.abs(np.diff(values, axis=0)).max(axis=(0, 2))


def test_default_circle_is_accepted_and_follows_circle_reference(smap):
    params = CircleParams()
    verdict = plan_circle(params, 1.5, smap)
    assert verdict.ok
    assert check_circle(smap, params).reason in verdict.reason
    plan = verdict.plan
    assert plan.t_start == 1.5
    assert plan.t_end == 1.5 + 5.0
    for t in (0.0, 1.5, 2.7, 4.0, 6.5, 9.0):
        assert plan.reference(t) == circle_reference(params, t - 1.5)


def test_circle_leaving_the_disc_is_refused_with_the_check_reason(smap):
    params = CircleParams(center=(0.3, 0.0), radius=0.2)
    verdict = plan_circle(params, 0.0, smap)
    assert not verdict.ok
    assert verdict.plan is None
    assert check_circle(smap, params).reason in verdict.reason
    assert 'semi-singular' in verdict.reason


def test_change_during_the_motion_keeps_the_timing_and_blends(smap):
    old = CircleParams(radius=0.2)
    new = CircleParams(radius=0.15)
    plan = _started(smap, old)
    verdict = change_plan(plan, new, 2.0, BLEND, smap)
    assert verdict.ok, verdict.reason
    changed = verdict.plan
    assert (changed.t_start, changed.t_end, changed.blend_end) == (0.0, 5.0, 2.0 + BLEND)
    for t in (0.0, 1.0, 2.0):
        assert changed.reference(t) == circle_reference(old, t)
    for t in (2.0 + BLEND, 3.3, 5.0, 7.0):
        assert changed.reference(t) == circle_reference(new, t)
    # Continuity across the switch: steps over 1 ms stay at the size the smooth motion gives
    # (|p'| <= 0.2 * 2 pi / 5 * 1.875 = 0.47 m/s, |p''| about 1 m/s^2, blend adds ~1 m/s^2),
    # while a jump would be 0.05 m in p and about 0.1 m/s in p'.
    dp, dv, _ = _max_step(changed.reference, 1.9, 2.0 + BLEND + 0.1)
    assert dp < 1e-3
    assert dv < 5e-3


def test_change_is_refused_when_the_new_circle_leaves_the_disc(smap):
    plan = _started(smap, CircleParams())
    bad = CircleParams(center=(0.3, 0.0), radius=0.2)
    verdict = change_plan(plan, bad, 1.0, BLEND, smap)
    assert not verdict.ok
    assert verdict.plan is None
    assert check_circle(smap, bad).reason in verdict.reason


def test_transition_through_a_hole_of_the_region_is_refused():
    annulus = AnnulusMap()
    left = CircleParams(center=(-0.3, 0.0), radius=0.1)
    right = CircleParams(center=(0.3, 0.0), radius=0.1)
    plan = _started(annulus, left, t_start=10.0)
    # Before the start both circles rest at their start points (-0.2, 0) and (0.4, 0): the
    # straight blend between them crosses the hole |p| < 0.1 m about the base.
    verdict = change_plan(plan, right, 0.0, BLEND, annulus)
    assert not verdict.ok
    assert 'transition' in verdict.reason
    assert '(radius 0.0' in verdict.reason


def test_change_after_the_end_starts_the_new_circle_after_the_blend(smap):
    old = CircleParams(radius=0.2)
    new = CircleParams(center=(0.05, 0.0), radius=0.15, phase=math.pi / 2)
    plan = _started(smap, old)
    verdict = change_plan(plan, new, 8.0, BLEND, smap)
    assert verdict.ok, verdict.reason
    changed = verdict.plan
    assert changed.t_start == 8.0 + BLEND
    assert changed.t_end == 8.0 + BLEND + 5.0
    assert changed.reference(8.0) == circle_reference(old, 8.0)
    p, v, a = changed.reference(8.0 + BLEND)
    assert_allclose(p, (0.05, 0.15), atol=1e-15)
    assert v == (0.0, 0.0)
    assert changed.reference(11.0) == circle_reference(new, 11.0 - 8.0 - BLEND)


def test_a_second_change_during_a_transition_blends_from_the_transition(smap):
    plan = _started(smap, CircleParams(radius=0.2))
    first = change_plan(plan, CircleParams(radius=0.15), 2.0, BLEND, smap).plan
    second = change_plan(first, CircleParams(radius=0.1), 2.2, BLEND, smap)
    assert second.ok, second.reason
    ref = second.plan.reference
    assert ref(2.1) == first.reference(2.1)
    assert ref(2.2) == first.reference(2.2)
    assert ref(3.0) == circle_reference(CircleParams(radius=0.1), 3.0)
    dp, dv, _ = _max_step(ref, 2.1, 2.8)
    assert dp < 1e-3
    assert dv < 5e-3


def test_sine_plan_and_change(smap):
    params = SineParams(amplitude=1.0, omega=0.05 * math.pi)
    plan = plan_sine(params, 0.0).plan
    for t in (0.0, 3.0, 17.5):
        r, rd, rdd = sine_reference(params, t)
        assert plan.reference(t) == ((r, 0.0), (rd, 0.0), (rdd, 0.0))
    doubled = SineParams(amplitude=2.0, omega=0.05 * math.pi)
    verdict = change_plan(plan, doubled, 4.0, BLEND)
    assert verdict.ok
    assert verdict.plan.reference(4.0) == plan.reference(4.0)
    assert verdict.plan.reference(5.0) == make_sine_reference(doubled)(5.0)
    assert verdict.plan.t_end == math.inf


def test_make_sine_reference_shifts_the_phase():
    params = SineParams(amplitude=0.5, omega=2.0)
    (r, y), (rd, yd), _ = make_sine_reference(params, 1.0)(1.25)
    # r = 0.5 sin(2 * 0.25), r' = 0.5 * 2 cos(0.5)
    assert_allclose((r, rd), (0.5 * math.sin(0.5), math.cos(0.5)), rtol=0, atol=1e-15)
    assert (y, yd) == (0.0, 0.0)


def test_change_plan_rejects_wrong_use(smap):
    circle = _started(smap, CircleParams())
    with pytest.raises(ValueError, match='mode is fixed'):
        change_plan(circle, SineParams(), 1.0, BLEND, smap)
    with pytest.raises(ValueError, match='blend_time'):
        change_plan(circle, CircleParams(radius=0.1), 1.0, 0.0, smap)
    with pytest.raises(ValueError, match='singularity map'):
        change_plan(circle, CircleParams(radius=0.1), 1.0, BLEND)
