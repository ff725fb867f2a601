"""
Tests of planning.singularity: the dynamic-singularity map and path check of theory 1.5.

Its caches are tested in test_singularity_cache.py.

Analytic anchors (theory 1.3): with joint 3 passive,
det D_a = l1 l2 (1 - kappa) sin q2 / det Mbar_a, so the singular set is q2 in {0, pi} for every
q3 whatever the link data (kappa != 1). With all
joints active, D_a = J M^-1 loses rank only where J does: all links collinear.
"""

import itertools
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.dynamics.planar_arm import decoupling_matrix
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import det_decoupling_closed_form
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning import singularity as sg
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams

REAL = default_arm()
NOMINAL = nominal_arm('default')
# Other data, not uniform rods: kappa = 1.29 (a) and 0.73 (payload at the tip, b).
OTHER_A = PlanarArmParams(lengths=(0.6, 0.4, 0.3), com=(0.3, 0.15, 0.2), masses=(0.8, 0.5, 0.3),
                          inertias=(0.024, 0.007, 0.002), passive=(False, False, True))
OTHER_B = PlanarArmParams(lengths=(0.4, 0.5, 0.3), com=(0.2, 0.3, 0.3), masses=(0.6, 0.4, 0.3),
                          inertias=(0.008, 0.008, 0.01), passive=(False, False, True))
SPLITS = [(False, False, True), (False, True, False), (True, False, False),
          (False, False, False)]


@pytest.fixture(scope='module')
def default_maps():
    """Compute the two maps at the default 0.25 deg resolution (1441 x 1441) once."""
    return {'nominal': sg.compute_singularity_map(NOMINAL),
            'real': sg.compute_singularity_map(REAL)}


def _distance_to_lines(q2):
    """Distance (rad) of q2 to the nearest of 0 and +-pi."""
    return np.minimum(np.abs(q2), np.abs(np.abs(q2) - math.pi))


# ---------------------------------------------------------------- Step 1: batch D_a and g


@pytest.mark.parametrize('passive', SPLITS)
def test_batch_decoupling_matrix_matches_planar_arm(passive):
    params = REAL.with_passive(passive)
    q = np.random.default_rng(7).uniform(-math.pi, math.pi, size=(25, 3))
    batch = sg.decoupling_matrix_3link(params, q)
    assert batch.shape == (25, 2, params.r)
    for qi, d_a in zip(q, batch, strict=True):
        reference = decoupling_matrix(params, qi)
        assert_allclose(d_a, reference, rtol=0, atol=1e-12 * np.abs(reference).max())
    g = sg.gram_det_batch(params, q)
    assert_allclose(g, [sg.gram_det(params, qi) for qi in q], rtol=1e-9)


def test_gram_det_equals_squared_closed_form_determinant():
    q = np.random.default_rng(11).uniform(-math.pi, math.pi, size=(20, 3))
    for params in (REAL, NOMINAL, OTHER_A, OTHER_B):
        closed = [det_decoupling_closed_form(params, qi) ** 2 for qi in q]
        assert_allclose(sg.gram_det_batch(params, q), closed, rtol=1e-9)


@pytest.mark.parametrize('passive', SPLITS)
def test_map_grid_holds_g_at_its_configurations(passive):
    params = OTHER_A.with_passive(passive)
    smap = sg.compute_singularity_map(params, resolution_deg=2.0)
    q2, q3 = smap.axes
    assert smap.g.shape == (181, 181) and smap.g.dtype == np.float32
    rng = np.random.default_rng(5)
    for i2, i3 in rng.integers(0, 181, size=(30, 2)):
        expected = sg.gram_det(params, np.array([0.0, q2[i2], q3[i3]]))
        # abs_tol: on the exact singularity both are round-off (1e-29 vs 1e-13).
        assert math.isclose(smap.g[i2, i3], expected, rel_tol=1e-6, abs_tol=1e-10)
    # The mask was taken in float64; it can differ from the float32 copy only at the threshold.
    differs = smap.singular != (smap.g <= smap.eps_d)
    assert np.all(np.abs(smap.g[differs] - smap.eps_d) < 1e-8)


def test_grid_axis():
    axis = sg.grid_axis(0.25)
    assert axis.size == 1441 and axis[0] == -math.pi and axis[-1] == math.pi
    assert np.degrees(np.diff(axis)).max() <= 0.25 + 1e-12
    assert sg.grid_axis(0.7).size == 516  # ceil(360 / 0.7) + 1: the step stays below 0.7 deg
    for bad in (0.0, -1.0, 90.0, math.nan):
        with pytest.raises(ValueError, match='resolution'):
            sg.grid_axis(bad)


# ---------------------------------------------------------------- the singular set


@pytest.mark.parametrize('params', [NOMINAL, REAL, OTHER_A, OTHER_B],
                         ids=['nominal', 'real', 'other_a', 'other_b'])
def test_singular_set_is_q2_zero_or_pi_for_every_q3(params):
    smap = sg.compute_singularity_map(params, resolution_deg=0.5)
    q2 = smap.axes[0]
    rows = np.flatnonzero(smap.singular.any(axis=1))
    assert _distance_to_lines(q2[rows]).max() <= math.radians(2.0)
    near_zero = np.abs(q2) < math.radians(2.0)
    near_pi = np.abs(np.abs(q2) - math.pi) < math.radians(2.0)
    assert smap.singular[near_zero].any(axis=0).all()  # every q3 column
    assert smap.singular[near_pi].any(axis=0).all()


@pytest.mark.parametrize(('name', 'low', 'high'), [('nominal', 0.46, 1.13), ('real', 0.62, 1.27)])
def test_band_half_width_matches_spec(default_maps, name, low, high):
    smap = default_maps[name]
    for center in (0.0, math.pi):
        widths = np.degrees(sg.singular_band_half_width(smap, center))
        assert not np.isnan(widths).any()
        assert abs(widths.min() - low) < 0.02 and abs(widths.max() - high) < 0.02


def test_fully_actuated_arm_is_singular_only_when_stretched_or_folded():
    smap = sg.compute_singularity_map(REAL.with_passive((False, False, False)), 0.5)
    q2, q3 = smap.axes
    i2, i3 = np.nonzero(smap.singular)
    assert i2.size > 0
    assert _distance_to_lines(q2[i2]).max() < math.radians(2.0)
    assert _distance_to_lines(q3[i3]).max() < math.radians(2.0)
    # Collinear links with l = 0.5 m each give |p| = 1.5 m or 0.5 m only (bins just below).
    semi = np.flatnonzero(smap.bin_classes == sg.SEMI_SINGULAR) * smap.bin_width
    near = np.minimum(np.abs(semi - 0.5), np.abs(semi - 1.5))
    assert near.max() <= 0.005 + 1e-12
    assert semi.min() < 1.0 < semi.max()
    # The annulus between is nonsingular: a circle through radii 0.55 .. 1.45 m passes.
    assert sg.check_circle(smap, CircleParams(center=(1.0, 0.0), radius=0.45)).ok


def test_one_active_joint_is_refused():
    with pytest.raises(ValueError, match='1 active joint'):
        sg.compute_singularity_map(REAL.with_passive((False, True, True)))


# ---------------------------------------------------------------- Step 2: radius bins


@pytest.mark.parametrize(('name', 'radius'), [('nominal', 0.490), ('real', 0.485)])
def test_default_resolution_nonsingular_radius(default_maps, name, radius):
    smap = default_maps[name]
    assert smap.g.shape == (1441, 1441)
    assert math.isclose(smap.nonsingular_radius, radius, abs_tol=1e-12)
    lo, hi = smap.semi_singular_range
    assert math.isclose(lo, radius, abs_tol=1e-12) and math.isclose(hi, 1.5, abs_tol=1e-12)
    assert math.isclose(smap.reach, 1.5)
    first_semi = round(radius / smap.bin_width)
    assert np.all(smap.bin_classes[:first_semi] == sg.NONSINGULAR)
    assert np.all(smap.bin_classes[first_semi:301] == sg.SEMI_SINGULAR)
    assert np.all(smap.bin_classes[301:] == sg.UNREACHABLE)


def test_classify_by_radius(default_maps):
    smap = default_maps['nominal']
    codes = smap.classify([[0.0, 0.0], [0.3, -0.2], [0.0, 0.4899], [0.49, 0.0], [-1.0, 1.0],
                           [1.6, 0.0]])
    assert list(codes) == [sg.NONSINGULAR] * 3 + [sg.SEMI_SINGULAR] * 2 + [sg.UNREACHABLE]


def test_two_link_general_fallback():
    # Fully actuated 2-link arm: det J = l1 l2 sin q2, singular at q2 in {0, pi}, whose images
    # are |p| = l1 + l2 = 1 m and |l1 - l2| = 0 m.
    two = PlanarArmParams(lengths=(0.5, 0.5), com=(0.25, 0.25), masses=(1.0, 1.0),
                          inertias=(0.02, 0.02), passive=(False, False))
    smap = sg.compute_singularity_map(two, resolution_deg=0.5)
    assert smap.g.shape == (721,)
    assert _distance_to_lines(smap.axes[0][smap.singular]).max() < math.radians(3.0)
    assert smap.nonsingular_radius == 0.0
    assert smap.classify([[0.5, 0.0]])[0] == sg.NONSINGULAR
    assert smap.classify([[1.002, 0.0]])[0] == sg.SEMI_SINGULAR


def test_four_link_general_fallback_agrees_with_model():
    four = PlanarArmParams(lengths=(0.5, 0.5, 0.3, 0.2), com=(0.25, 0.25, 0.15, 0.1),
                           masses=(1.0, 1.0, 0.5, 0.3), inertias=(0.02, 0.02, 0.004, 0.001),
                           passive=(False, False, True, True))
    smap = sg.compute_singularity_map(four, resolution_deg=30.0)
    assert smap.g.shape == (13, 13, 13) and len(smap.axes) == 3
    axis = smap.axes[0]
    for index in itertools.islice(np.ndindex(smap.g.shape), 0, None, 97):
        q = np.concatenate([[0.0], axis[list(index)]])
        assert math.isclose(smap.g[index], sg.gram_det(four, q), rel_tol=1e-6, abs_tol=1e-10)
    with pytest.raises(ValueError, match='coarser'):
        sg.compute_singularity_map(four, resolution_deg=1.0)


# ---------------------------------------------------------------- Step 3: path check


def test_default_circle_is_accepted(default_maps):
    for smap in default_maps.values():
        check = sg.check_circle(smap, CircleParams())
        assert check.ok and check.region == 'nonsingular'
        assert check.first_index is None and check.first_point is None
        assert 'largest radius 0.200 m' in check.reason


def test_offset_circle_is_rejected_at_its_first_semi_singular_point(default_maps):
    smap = default_maps['nominal']
    check = sg.check_circle(smap, CircleParams(center=(0.3, 0.0)))
    # It starts at (0.5, 0) m, radius 0.5 m > 0.49 m.
    assert not check.ok and check.region == 'semi-singular'
    assert check.first_index == 0 and check.first_time == 0.0
    assert_allclose(check.first_point, (0.5, 0.0), atol=1e-12)
    assert 'starts outside' in check.reason and '0.490 m' in check.reason


def test_first_offending_sample_is_reported_with_its_time(default_maps):
    # Start at phi = pi, point (0.1, 0). |p|^2 = 0.13 + 0.12 cos(phi), so the radius first
    # reaches the 0.49 m edge where cos(phi) = (0.49^2 - 0.13) / 0.12, after travelling
    # pi - acos(that) rad: the first of the 720 samples past that angle is the culprit.
    smap = default_maps['nominal']
    circle = CircleParams(center=(0.3, 0.0), phase=math.pi)
    check = sg.check_circle(smap, circle, samples=720)
    travel = math.pi - math.acos((0.49 ** 2 - 0.13) / 0.12)
    expected = math.ceil(travel / (2 * math.pi / 720))
    assert not check.ok and check.region == 'semi-singular'
    assert check.first_index == expected
    phi = math.pi + 2 * math.pi * expected / 720
    assert_allclose(check.first_point, (0.3 + 0.2 * math.cos(phi), 0.2 * math.sin(phi)),
                    atol=1e-12)
    assert_allclose(circle_reference(circle, check.first_time)[0], check.first_point, atol=1e-9)
    assert 0.0 < check.first_time < 5.0
    assert check.reason.startswith(f'the path leaves the nonsingular region at t = '
                                   f'{check.first_time:.2f} s, point (0.484, -0.078) m '
                                   '(radius 0.490 m), which is semi-singular')


def test_circle_outside_the_workspace_is_unreachable(default_maps):
    check = sg.check_circle(default_maps['nominal'], CircleParams(center=(2.0, 0.0)))
    assert not check.ok and check.region == 'unreachable'
    assert 'out of reach' in check.reason and '1.500 m' in check.reason


def test_check_path_without_times_and_bad_input(default_maps):
    smap = default_maps['real']
    points = np.array([[0.1, 0.0], [0.3, 0.0], [0.487, 0.0], [0.2, 0.0]])
    check = sg.check_path(smap, points)
    assert not check.ok and check.first_index == 2 and check.first_time is None
    assert 'at sample 2' in check.reason and '0.485 m' in check.reason
    assert sg.check_path(smap, points[:2], times=[0.0, 1.0]).ok
    with pytest.raises(ValueError, match='shape'):
        sg.check_path(smap, np.zeros((3, 3)))
    with pytest.raises(ValueError, match='finite'):
        sg.check_path(smap, [[math.nan, 0.0]])
    with pytest.raises(ValueError, match='times'):
        sg.check_path(smap, points, times=[0.0])


def test_occupancy_fallback_agrees_with_radius_map():
    omap = sg.occupancy_map(NOMINAL, resolution_deg=4.0, cell=0.05)
    assert sg.check_circle(omap, CircleParams()).ok
    rejected = sg.check_circle(omap, CircleParams(center=(0.3, 0.0), phase=math.pi))
    assert not rejected.ok and rejected.region == 'semi-singular'
    outside = sg.check_circle(omap, CircleParams(center=(2.0, 0.0)))
    assert not outside.ok and outside.region == 'unreachable'
    # Cells wholly inside 0.4 m are nonsingular, cells crossing 0.6 .. 1.4 m are semi-singular.
    ring = np.array([[r * math.cos(a), r * math.sin(a)]
                     for r in (0.1, 0.3, 0.7, 1.0, 1.3) for a in np.linspace(0, 6, 12)])
    codes = omap.classify(ring).reshape(5, 12)
    assert np.all(codes[:2] == sg.NONSINGULAR) and np.all(codes[2:] == sg.SEMI_SINGULAR)
