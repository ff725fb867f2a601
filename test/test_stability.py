"""Tests of control.stability: the sampled-loop gain bounds, and the laws that refuse past them."""

import math

import pytest
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.mrac import MracLaw
from robust_adaptive_control.control.pd import PdJointLaw
from robust_adaptive_control.control.stability import check_adaptation_gains
from robust_adaptive_control.control.stability import check_error_gains
from robust_adaptive_control.control.stability import largest_stable_damping
from robust_adaptive_control.control.stability import sampled_error_radius
from robust_adaptive_control.dynamics.planar_arm import nominal_arm

DT = 1e-3


def simulate_delayed_loop(a, b, dt, steps=20000):
    """
    Step the sampled error loop directly (the oracle) and return how much it grew.

    A double integrator under a zero-order hold, driven by u = -(a e' + b e) of the state one
    step before; the result is max |e| of the last tenth over that of the first tenth.
    """
    e, ed, u = 1.0, 0.0, 0.0
    trace = []
    for _ in range(steps):
        new_u = -(a * ed + b * e)
        e, ed = e + dt * ed + 0.5 * dt * dt * u, ed + dt * u
        u = new_u
        trace.append(abs(e))
        if not math.isfinite(e) or abs(e) > 1e12:
            return math.inf
    tenth = steps // 10
    return max(trace[-tenth:]) / max(trace[:tenth])


def test_defaults_are_stable_and_slow_poles_are_not_refused():
    assert sampled_error_radius(20.0, 100.0, DT) < 1.0  # K = Lambda = 10 1/s
    check_error_gains('K + Lambda', 20.0, 100.0, DT)
    check_error_gains('a1', 30.0, 50.0, DT)  # the MRAC reference model: a pole at -1.8 1/s
    check_error_gains('slow', 1e-3, 1e-6, DT)


def test_the_bound_matches_a_direct_simulation_of_the_loop():
    limit = largest_stable_damping(0.25, DT)  # K = Lambda = a / 2
    assert 800.0 < limit < 900.0  # the figure in the module's docstring
    for a, stable in ((0.95 * limit, True), (1.05 * limit, False)):
        growth = simulate_delayed_loop(a, a * a / 4.0, DT)
        assert (growth < 1.0) == stable, (a, growth)
        assert (sampled_error_radius(a, a * a / 4.0, DT) < 1.0) == stable


def test_a_gain_past_the_bound_is_refused_with_the_bound():
    with pytest.raises(ValueError, match=r'too high for the control period dt = 0.001 s.*'
                                         r'keep it below 85\d(\.\d+)? 1/s'):
        check_error_gains('K + Lambda on axis x', 2000.0, 1e6, DT)
    with pytest.raises(ValueError, match='must be finite'):
        check_error_gains('K + Lambda on axis x', math.inf, 1.0, DT)
    check_adaptation_gains('Gamma', (2.0,) * 5, DT)
    with pytest.raises(ValueError, match=r'Gamma\[1\] = 1000 is too high .* below 1000'):
        check_adaptation_gains('Gamma', (2.0, 1000.0), DT)


@pytest.mark.parametrize('gains', [{'lam': (1e300, 1e300)}, {'k': (10.0, 5000.0)},
                                   {'gamma': (2.0, 2.0, 2.0, 2.0, 1e4)}])
def test_the_cartesian_law_refuses_unstable_gains_and_keeps_its_own(gains):
    law = CartesianLaw(nominal_arm(), dt=DT)
    before = law.gains
    with pytest.raises(ValueError, match='too high'):
        law.set_gains(gains)
    assert law.gains == before
    with pytest.raises(ValueError, match='too high'):
        CartesianLaw(nominal_arm(), gains, dt=DT)


def test_a_longer_period_lowers_the_bound():
    CartesianLaw(nominal_arm(), {'lam': (100.0, 100.0), 'k': (100.0, 100.0)}, dt=DT)
    with pytest.raises(ValueError, match='dt = 0.01 s'):
        CartesianLaw(nominal_arm(), {'lam': (100.0, 100.0), 'k': (100.0, 100.0)}, dt=0.01)


def test_the_joint_laws_check_their_reference_model():
    MracLaw(dt=DT)
    with pytest.raises(ValueError, match=r'a1 \(with a0\) = 1e\+300'):
        MracLaw({'a1': 1e300}, dt=DT)
    with pytest.raises(ValueError, match='gamma'):
        MracLaw({'gamma': (1.5, 1.5, 5000.0)}, dt=DT)
    law = PdJointLaw(dt=DT)
    with pytest.raises(ValueError, match='too high'):
        law.set_gains({'a1': 5000.0})
