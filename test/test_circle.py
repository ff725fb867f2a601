"""Tests of planning.circle: quintic-timed circle (theory 1.6), path samples, smooth switching."""

import math

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.planning.circle import blend
from robust_adaptive_control.planning.circle import circle_duration
from robust_adaptive_control.planning.circle import circle_path_samples
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import circle_samples
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.circle import hold
from robust_adaptive_control.planning.circle import make_circle_reference
from robust_adaptive_control.planning.circle import quintic
from robust_adaptive_control.planning.circle import reference_samples

DEFAULT = CircleParams()
OFFSET = CircleParams(center=(0.1, -0.2), radius=0.15, period=3.0, phase=0.7, laps=2)


def _central_differences(ref, t, h=1e-5):
    """Velocity from positions and acceleration from velocities, by central differences."""
    (p_plus, v_plus, _), (p_minus, v_minus, _) = ref(t + h), ref(t - h)
    vel = (np.subtract(p_plus, p_minus)) / (2 * h)
    acc = (np.subtract(v_plus, v_minus)) / (2 * h)
    return vel, acc


def test_default_start_point_and_rest_at_both_ends():
    p, pd, pdd = circle_reference(DEFAULT, 0.0)
    assert_allclose(p, (0.2, 0.0), atol=1e-15)
    assert pd == (0.0, 0.0) and pdd == (0.0, 0.0)
    end = circle_duration(DEFAULT)
    assert end == 5.0
    for t in (end, end + 1.0, -1.0):
        p, pd, pdd = circle_reference(DEFAULT, t)
        assert_allclose(p, (0.2, 0.0), atol=1e-12)
        assert_allclose(pd + pdd, (0.0,) * 4, atol=1e-15)


def test_plain_float_output():
    p, pd, pdd = circle_reference(OFFSET, 1.3)
    assert all(type(v) is float for v in (*p, *pd, *pdd))


@pytest.mark.parametrize('params', [DEFAULT, OFFSET])
def test_derivatives_match_central_differences(params):
    ref = make_circle_reference(params)
    for t in np.linspace(0.05, circle_duration(params) - 0.05, 37):
        vel, acc = _central_differences(ref, t)
        _, pd, pdd = ref(t)
        assert_allclose(pd, vel, atol=1e-8)
        assert_allclose(pdd, acc, atol=1e-7)


@given(st.floats(-1.0, 7.0))
def test_radius_preserved(t):
    p, pd, _ = circle_reference(OFFSET, t)
    assert math.isclose(math.dist(p, OFFSET.center), OFFSET.radius, rel_tol=1e-12)
    # Velocity is tangent: orthogonal to the radius vector.
    radial = np.subtract(p, OFFSET.center)
    assert abs(float(np.dot(radial, pd))) < 1e-12


def test_midpoint_speed_and_phase():
    # sigma(1/2) = 1/2 and sigma'(1/2) = 15/8: at half time the tip is half-way round (laps=1)
    # and moves at R * 2 pi * (15/8) / T.
    p, pd, _ = circle_reference(DEFAULT, 2.5)
    assert_allclose(p, (-0.2, 0.0), atol=1e-15)
    assert math.isclose(math.hypot(*pd), 0.2 * 2 * math.pi * 1.875 / 5.0, rel_tol=1e-12)
    # Two laps: half time is one full lap, back at the start point.
    p, _, _ = circle_reference(OFFSET, 3.0)
    assert_allclose(p, circle_reference(OFFSET, 0.0)[0], atol=1e-14)


def test_vectorised_samples_match_plain_floats():
    times = np.linspace(-0.5, 6.5, 301)
    pos, vel, acc = circle_samples(OFFSET, times)
    assert pos.shape == vel.shape == acc.shape == (301, 2)
    for k, t in enumerate(times):
        p, pd, pdd = circle_reference(OFFSET, t)
        assert_allclose(pos[k], p, atol=1e-14)
        assert_allclose(vel[k], pd, atol=1e-13)
        assert_allclose(acc[k], pdd, atol=1e-12)
    ref_pos, ref_vel, ref_acc = reference_samples(make_circle_reference(OFFSET), times)
    assert_allclose(ref_pos, pos, atol=1e-14)
    assert_allclose(ref_acc, acc, atol=1e-12)


def test_quintic_boundary_values():
    assert quintic(0.0) == (0.0, 0.0, 0.0)
    assert quintic(1.0) == (1.0, 0.0, 0.0)
    assert quintic(-3.0) == (0.0, 0.0, 0.0)
    assert_allclose(quintic(0.5), (0.5, 1.875, 0.0), atol=1e-15)


def test_path_samples_are_even_in_angle_and_timed():
    times, points = circle_path_samples(OFFSET, 360)
    assert points.shape == (360, 2) and times.shape == (360,)
    assert times[0] == 0.0
    assert np.all(np.diff(times) > 0.0) and times[-1] < circle_duration(OFFSET) / OFFSET.laps
    radial = points - OFFSET.center
    assert_allclose(np.hypot(*radial.T), OFFSET.radius, rtol=1e-12)
    step = np.diff(np.unwrap(np.arctan2(radial[:, 1], radial[:, 0])))
    assert_allclose(step, 2 * math.pi / 360, rtol=1e-9)
    for t, point in zip(times, points, strict=True):
        assert_allclose(circle_reference(OFFSET, t)[0], point, atol=1e-10)
    with pytest.raises(ValueError, match='3 samples'):
        circle_path_samples(OFFSET, 2)


def test_start_time_shift_and_hold():
    ref = make_circle_reference(DEFAULT, t_start=2.0)
    assert ref(3.25) == circle_reference(DEFAULT, 1.25)
    assert ref(0.0) == circle_reference(DEFAULT, 0.0)
    still = hold((0.1, 0.2))
    assert still(-5.0) == still(9.0) == ((0.1, 0.2), (0.0, 0.0), (0.0, 0.0))


def test_blend_is_continuous_and_consistent():
    # Switch mid-motion from the default circle to a larger, shifted one started at t = 2 s.
    old = make_circle_reference(DEFAULT)
    new = make_circle_reference(CircleParams(center=(0.05, 0.0), radius=0.3, phase=1.0), 2.0)
    ref = blend(old, new, t_switch=2.0, t_blend=0.8)
    assert ref(1.5) == old(1.5) and ref(2.0) == old(2.0)
    assert ref(2.8) == new(2.8) and ref(4.0) == new(4.0)
    eps = 1e-9
    for t in (2.0, 2.8):
        before, after = ref(t - eps), ref(t + eps)
        for k in range(3):  # position, velocity and acceleration do not jump
            assert_allclose(before[k], after[k], atol=1e-6)
    for t in np.linspace(2.02, 2.78, 20):
        vel, acc = _central_differences(ref, t, h=1e-6)
        _, pd, pdd = ref(t)
        assert_allclose(pd, vel, atol=1e-7)
        assert_allclose(pdd, acc, atol=2e-5)


def test_blend_from_rest_to_rest():
    # From resting at a point to another point: a quintic straight line, p'' = 0 at both ends.
    ref = blend(hold((0.0, 0.0)), hold((0.3, 0.0)), 1.0, 2.0)
    p, pd, pdd = ref(2.0)
    assert_allclose(p, (0.15, 0.0), atol=1e-15)
    assert_allclose(pd, (0.3 * 1.875 / 2.0, 0.0), atol=1e-15)
    assert_allclose(pdd, (0.0, 0.0), atol=1e-15)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'radius': 0.0}, 'radius must be positive'),
    ({'radius': -0.1}, 'radius must be positive'),
    ({'period': 0.0}, 'period must be positive'),
    ({'radius': math.inf}, 'radius must be a finite'),
    ({'phase': math.nan}, 'phase must be a finite'),
    ({'center': (0.0, math.nan)}, 'center y'),
    ({'center': (0.0, 0.0, 0.0)}, 'two coordinates'),
    ({'laps': 0}, 'at least 1'),
    ({'laps': 1.5}, 'whole number'),
    ({'laps': True}, 'whole number'),
    ({'laps': '2'}, 'whole number'),
])
def test_invalid_circle_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CircleParams(**kwargs)


def test_validation_normalises_types():
    params = CircleParams(center=[1, 2], radius=1, laps=np.int64(3))
    assert params.center == (1.0, 2.0) and isinstance(params.center, tuple)
    assert type(params.radius) is float and type(params.laps) is int and params.laps == 3
    assert CircleParams(laps=2.0).laps == 2


def test_invalid_blend_is_refused():
    with pytest.raises(ValueError, match='t_blend must be positive'):
        blend(hold((0.0, 0.0)), hold((0.1, 0.0)), 0.0, 0.0)
    with pytest.raises(ValueError, match='t_switch'):
        blend(hold((0.0, 0.0)), hold((0.1, 0.0)), math.nan, 1.0)
