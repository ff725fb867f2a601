"""Tests of planning.sine: r = A sin(omega t) and its derivatives (theory 2.1, 4.2)."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import sine_samples
from robust_adaptive_control.planning.sine import SineParams


def test_default_is_the_paper_command():
    params = SineParams()
    assert params.amplitude == 1.0 and params.omega == 0.05 * math.pi
    # Period 2 pi / omega = 40 s: peak at 10 s, zero crossing at 20 s.
    assert_allclose(sine_reference(params, 10.0), (1.0, 0.0, -(0.05 * math.pi) ** 2),
                    atol=1e-15)
    r, rd, _ = sine_reference(params, 20.0)
    assert abs(r) < 1e-15 and math.isclose(rd, -0.05 * math.pi, rel_tol=1e-12)


def test_derivatives_match_central_differences():
    params = SineParams(amplitude=0.7, omega=1.3)
    h = 1e-5
    for t in np.linspace(0.0, 10.0, 23):
        r, rd, rdd = sine_reference(params, t)
        plus, minus = sine_reference(params, t + h), sine_reference(params, t - h)
        assert math.isclose(rd, (plus[0] - minus[0]) / (2 * h), abs_tol=1e-9)
        assert math.isclose(rdd, (plus[1] - minus[1]) / (2 * h), abs_tol=1e-9)
        assert all(type(v) is float for v in (r, rd, rdd))


def test_vectorised_samples_match():
    params = SineParams(amplitude=2.0, omega=0.3)
    times = np.linspace(-5.0, 50.0, 101)
    arrays = sine_samples(params, times)
    for k, t in enumerate(times):
        assert_allclose([a[k] for a in arrays], sine_reference(params, t), atol=1e-14)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'omega': 0.0}, 'omega must be positive'),
    ({'omega': -1.0}, 'omega must be positive'),
    ({'omega': math.inf}, 'omega must be a finite'),
    ({'amplitude': math.nan}, 'amplitude must be a finite'),
])
def test_invalid_sine_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SineParams(**kwargs)
