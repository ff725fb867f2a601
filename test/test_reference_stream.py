"""Tests of the reference window sampler and the quintic Hermite reference buffer."""

from math import pi

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.reference_stream import Coverage
from robust_adaptive_control.planning.reference_stream import hermite_coefficients
from robust_adaptive_control.planning.reference_stream import ReferenceBuffer
from robust_adaptive_control.planning.reference_stream import sample_window
from robust_adaptive_control.planning.reference_stream import Window
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams

CIRCLE = CircleParams()
SINE = SineParams()


def circle(t):
    return circle_reference(CIRCLE, t)


def sine(t):
    return sine_reference(SINE, t)


def max_errors(buffer, ref, times, scalar=False):
    """Largest |interpolated - analytic| of position, velocity, acceleration over ``times``."""
    worst = np.zeros(3)
    for t in times:
        got = buffer.evaluate_scalar(t) if scalar else buffer.evaluate(t)
        want = ref(t)
        worst = np.maximum(worst, np.abs(np.subtract(got, want)).reshape(3, -1).max(axis=1))
    return worst


def test_sample_window_grid_and_layout():
    window = sample_window(circle, 1.0, 1.0, 0.01)
    assert len(window.times) == 101
    assert window.times[0] == 1.0 and window.times[-1] == 2.0
    # Whole nanoseconds: k * 10 ms is exact in integer ns, then one rounding to float.
    assert window.times[37] == 1_370_000_000 / 1e9
    assert window.positions[37] == circle(window.times[37])[0]
    assert window.accelerations[0] == circle(1.0)[2]
    scalar = sample_window(sine, 0.0, 0.05, 0.01)
    assert scalar.positions[3] == (sine(0.03)[0],)
    assert len(scalar.times) == 6


@pytest.mark.parametrize(('args', 'reason'), [
    ((0.0, 1.0, 0.0), 'spacing must be positive'),
    ((0.0, -1.0, 0.01), 'horizon must be zero or positive'),
    ((float('nan'), 1.0, 0.01), 't_start must be a finite'),
])
def test_sample_window_rejects(args, reason):
    with pytest.raises(ValueError, match=reason):
        sample_window(circle, *args)


def test_hermite_reproduces_quintic_polynomials():
    # p(t) = sum c_k t^k of degree 5 is its own quintic Hermite interpolant on any interval.
    c = (0.3, -1.2, 0.7, 2.5, -1.1, 0.4)

    def poly(t):
        p = sum(ck * t**k for k, ck in enumerate(c))
        v = sum(k * ck * t ** (k - 1) for k, ck in enumerate(c) if k)
        a = sum(k * (k - 1) * ck * t ** (k - 2) for k, ck in enumerate(c) if k > 1)
        return p, v, a

    buffer = ReferenceBuffer(1)
    buffer.merge(sample_window(poly, -1.0, 2.0, 0.5))
    for t in np.linspace(-1.0, 1.0, 41):
        assert_allclose(buffer.evaluate_scalar(t), poly(t), rtol=0.0, atol=1e-12)


def test_hermite_coefficients_match_end_conditions():
    h = 0.3
    coeffs = hermite_coefficients(h, (1.0,), (2.0,), (3.0,), (-1.0,), (0.5,), (4.0,))
    c = [ck[0] for ck in coeffs]
    # At s = 1: p = sum c, p' = sum k c_k / h, p'' = sum k (k - 1) c_k / h^2.
    assert_allclose(sum(c), -1.0, atol=1e-14)
    assert_allclose(sum(k * ck for k, ck in enumerate(c)) / h, 0.5, atol=1e-13)
    assert_allclose(sum(k * (k - 1) * ck for k, ck in enumerate(c)) / h**2, 4.0, atol=1e-12)


def test_circle_interpolation_is_exact_to_round_off():
    # Position error bound h^6 max|p^(6)| / 46080 is far below 1e-15 here; what remains is the
    # round-off of the samples amplified by 1/h (velocity) and 1/h^2 (acceleration).
    buffer = ReferenceBuffer(2)
    buffer.merge(sample_window(circle, 0.0, 6.0, 0.01))
    pos, vel, acc = max_errors(buffer, circle, np.linspace(0.0, 6.0, 6007))
    assert pos < 1e-12
    assert vel < 1e-11
    assert acc < 1e-8


def test_sine_interpolation_is_exact_to_round_off():
    buffer = ReferenceBuffer(1)
    buffer.merge(sample_window(sine, 100.0, 40.0, 0.01))
    pos, vel, acc = max_errors(buffer, sine, np.linspace(100.0, 140.0, 4003), scalar=True)
    assert pos < 1e-12
    assert vel < 1e-11
    assert acc < 1e-8
    assert buffer.evaluate(120.0) == tuple((x,) for x in buffer.evaluate_scalar(120.0))


def test_samples_are_returned_exactly():
    buffer = ReferenceBuffer(2)
    window = sample_window(circle, 0.0, 1.0, 0.01)
    buffer.merge(window)
    for i in (0, 17, 100):
        assert_allclose(buffer.evaluate(window.times[i]),
                        (window.positions[i], window.velocities[i], window.accelerations[i]),
                        rtol=0.0, atol=1e-13)


def test_newer_window_supersedes_from_its_first_time():
    buffer = ReferenceBuffer(1)
    buffer.merge(sample_window(sine, 0.0, 1.0, 0.01))
    buffer.merge(sample_window(lambda t: (5.0, 0.0, 0.0), 0.5, 1.0, 0.01))
    assert buffer.span == (0.0, 1.5)
    assert len(buffer) == 50 + 101
    assert buffer.evaluate_scalar(0.25) == pytest.approx(sine(0.25), abs=1e-12)
    assert buffer.evaluate_scalar(0.5) == (5.0, 0.0, 0.0)
    assert buffer.evaluate_scalar(1.2) == (5.0, 0.0, 0.0)
    # An older-starting window replaces everything after its start.
    buffer.merge(sample_window(sine, 0.2, 0.1, 0.01))
    assert buffer.span == (0.0, 0.3)
    assert buffer.evaluate_scalar(0.29) == pytest.approx(sine(0.29), abs=1e-12)


def test_interpolation_cache_follows_new_windows():
    buffer = ReferenceBuffer(1)
    buffer.merge(sample_window(sine, 0.0, 1.0, 0.01))
    before = buffer.evaluate_scalar(0.605)
    buffer.merge(sample_window(lambda t: (-2.0, 0.0, 0.0), 0.6, 1.0, 0.01))
    assert before == pytest.approx(sine(0.605), abs=1e-12)
    assert buffer.evaluate_scalar(0.605) == (-2.0, 0.0, 0.0)


def test_coverage_and_covers():
    buffer = ReferenceBuffer(2)
    assert buffer.coverage(0.0) is Coverage.EMPTY
    assert not buffer.covers(0.0, 0.0)
    buffer.merge(sample_window(circle, 1.0, 1.0, 0.01))
    assert buffer.coverage(0.999) is Coverage.BEFORE
    assert buffer.coverage(1.0) is Coverage.INSIDE
    assert buffer.coverage(2.0) is Coverage.INSIDE
    assert buffer.coverage(2.0001) is Coverage.AFTER
    assert buffer.covers(1.5, 1.501)
    assert not buffer.covers(1.9995, 2.0005)
    with pytest.raises(ValueError, match='does not cover t = 2.5 s'):
        buffer.evaluate(2.5)


def test_prune_keeps_the_bracketing_sample():
    buffer = ReferenceBuffer(1)
    buffer.merge(sample_window(sine, 0.0, 1.0, 0.01))
    buffer.prune(0.4567)
    assert buffer.span == (0.45, 1.0)
    assert buffer.coverage(0.4567) is Coverage.INSIDE
    assert buffer.evaluate_scalar(0.4567) == pytest.approx(sine(0.4567), abs=1e-12)
    buffer.prune(0.0)
    assert buffer.span == (0.45, 1.0)
    buffer.prune(5.0)
    assert buffer.span == (1.0, 1.0)


def test_single_sample_and_nearest():
    buffer = ReferenceBuffer(2)
    buffer.merge(Window([3.0], [(1.0, 2.0)], [(0.1, 0.2)], [(0.3, 0.4)]))
    assert buffer.evaluate(3.0) == ((1.0, 2.0), (0.1, 0.2), (0.3, 0.4))
    buffer.merge(sample_window(lambda t: ((t, 0.0), (1.0, 0.0), (0.0, 0.0)), 3.0, 1.0, 0.5))
    assert buffer.nearest(-10.0)[0] == (3.0, 0.0)
    assert buffer.nearest(3.7)[0] == (3.5, 0.0)
    assert buffer.nearest(99.0)[0] == (4.0, 0.0)


@pytest.mark.parametrize(('window', 'reason'), [
    (Window([0.0, 0.0], [(0.0,)] * 2, [(0.0,)] * 2, [(0.0,)] * 2), 'increase strictly'),
    (Window([0.0, 1.0], [(0.0,)], [(0.0,)] * 2, [(0.0,)] * 2), '2 times but 1 positions'),
    (Window([0.0], [(0.0, 1.0)], [(0.0,)], [(0.0,)]), r'positions\[0\] has 2 components'),
    (Window([0.0], [(0.0,)], [(float('inf'),)], [(0.0,)]), r'velocities\[0\] is not finite'),
    (Window([float('nan')], [(0.0,)], [(0.0,)], [(0.0,)]), 'time 0 of the window'),
])
def test_bad_windows_are_refused_and_leave_the_buffer(window, reason):
    buffer = ReferenceBuffer(1)
    buffer.merge(sample_window(sine, 0.0, 1.0, 0.1))
    with pytest.raises(ValueError, match=reason):
        buffer.merge(window)
    assert buffer.span == (0.0, 1.0)


@given(t=st.floats(min_value=0.0, max_value=5.0), spacing=st.sampled_from([0.005, 0.01, 0.02]))
def test_circle_any_time_any_spacing(t, spacing):
    buffer = ReferenceBuffer(2)
    buffer.merge(sample_window(circle, 0.0, 5.0, spacing))
    got = buffer.evaluate(t)
    want = circle(t)
    assert_allclose(got[0], want[0], rtol=0.0, atol=1e-12)
    assert_allclose(got[1], want[1], rtol=0.0, atol=1e-10)
    assert_allclose(got[2], want[2], rtol=0.0, atol=1e-7)


def test_sine_period_from_samples():
    # Independent check: the interpolated r crosses zero half a period (pi / omega = 20 s) later.
    buffer = ReferenceBuffer(1)
    buffer.merge(sample_window(sine, 0.0, 45.0, 0.01))
    r_before, _, _ = buffer.evaluate_scalar(20.0 - 1e-6)
    r_after, _, _ = buffer.evaluate_scalar(20.0 + 1e-6)
    assert r_before > 0.0 > r_after
    assert buffer.evaluate_scalar(pi / SINE.omega / 2.0)[0] == pytest.approx(1.0, abs=1e-12)
