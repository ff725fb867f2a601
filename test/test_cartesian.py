"""Robust adaptive Cartesian law (docs/theory.md section 1.4; section 6 identities 6 and 8)."""

from dataclasses import replace
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.cartesian import CartesianLawNumpy
from robust_adaptive_control.control.cartesian import CartesianState
from robust_adaptive_control.control.cartesian import norm2x2
from robust_adaptive_control.dynamics import planar_arm as pa
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.scenarios import run_scenario

REAL = pa.default_arm()
NOMINAL = pa.nominal_arm('default')
Q0 = (-2.58014, 2.10548, 1.57080)


def fixed_reference(p=(0.2, 0.0), v=(0.0, 0.2), a=(-0.1, 0.05)):
    """Return a reference callable that returns the same (p_d, p_d', p_d'') at every t."""
    return lambda t: (p, v, a)


def random_reference(rng):
    p, v, a = rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.5, 0.5, 2), rng.uniform(-2, 2, 2)
    return fixed_reference(tuple(p), tuple(v), tuple(a))


SPLITS = [(False, False, True), (False, True, False), (False, False, False)]
GAINS = [CartesianGains(), CartesianGains(robust=False), CartesianGains(torque_limit=1.5),
         CartesianGains(theta_max=(0.05,) * 5, lam=(8.0, 12.0), k=(6.0, 14.0)),
         CartesianGains(null_space_gain=2.0, posture=(1.0, 2.0))]


@pytest.mark.parametrize('passive', SPLITS)
@pytest.mark.parametrize('gains', GAINS)
@pytest.mark.parametrize('with_real', [True, False])
def test_fast_law_equals_numpy_oracle(passive, gains, with_real):
    nominal = NOMINAL.with_passive(passive)
    real = REAL.with_passive(passive) if with_real else None
    estimates = CartesianState((0.1, 0.2, 0.05, 0.3, 0.4))
    fast = CartesianLaw(nominal, gains, real_params=real, estimates=estimates)
    slow = CartesianLawNumpy(nominal, gains, real_params=real, estimates=estimates)
    assert fast.signal_names == slow.signal_names
    rng = np.random.default_rng(7)
    for k in range(40):
        q = rng.uniform(-math.pi, math.pi, 3)
        if k % 10 == 0:
            q[1] = 1e-3 * k / 10.0  # at or next to the singular set q2 = 0
        qd = rng.uniform(-3.0, 3.0, 3)
        ref = random_reference(rng)
        a = fast.step(k * 1e-3, tuple(q), tuple(qd), ref)
        b = slow.step(k * 1e-3, q, qd, ref)
        assert a.saturated == b.saturated and a.singular == b.singular
        # Both solve the same linear system with different round-off, which grows with the
        # condition number: 1e-12 of the torque scale wherever cond(Dhat_a) <= 100 (the task
        # region: below 10), proportionally looser on random states close to a singularity.
        cond = 1.0 if a.singular else np.linalg.cond(pa.decoupling_matrix(nominal, q))
        r, rtol = len(a.command), 1e-12 * max(1.0, cond / 100.0)
        tol = rtol * (1.0 + np.max(np.abs(b.values[-r:])))
        assert_allclose(a.command, b.command, rtol=0.0, atol=tol)
        assert_allclose(a.values[-r:], b.values[-r:], rtol=0.0, atol=tol)
        assert_allclose(a.values[:-r], b.values[:-r], rtol=rtol, atol=1e-12)
        assert_allclose(fast.estimates.theta_hat, slow.estimates.theta_hat, rtol=1e-12,
                        atol=1e-15)


def test_condition_number_along_the_default_run_is_small():
    log = run_scenario('arm_default', duration=5.0)
    conds = [np.linalg.cond(pa.decoupling_matrix(NOMINAL, q)) for q in log.q[::50]]
    assert max(conds) < 10.0


def test_law_matches_hand_computation():
    # Theory 1.4 term by term with the numpy model functions.
    rng = np.random.default_rng(8)
    q, qd = rng.uniform(-1, 1, 3) + np.array([0, 1.5, 0]), rng.uniform(-1, 1, 3)
    theta = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    law = CartesianLaw(NOMINAL, estimates=theta)
    p_d, v_d, a_d = np.array([0.2, 0.1]), np.array([0.1, -0.2]), np.array([0.3, 0.4])
    res = law.step(0.0, tuple(q), tuple(qd), fixed_reference(tuple(p_d), tuple(v_d), tuple(a_d)))
    e = pa.forward_kinematics(NOMINAL, q) - p_d
    ed = pa.jacobian(NOMINAL, q) @ qd - v_d
    s = ed + 10.0 * e
    phi = np.array([1.0, qd @ qd, np.linalg.norm(a_d), np.linalg.norm(ed), np.linalg.norm(e)])
    rho = phi @ theta
    a = rho * s
    dv = -rho * a / (np.linalg.norm(a) + 0.05)
    u = a_d - 20.0 * ed - 100.0 * e + dv
    tau = np.linalg.solve(pa.decoupling_matrix(NOMINAL, q), u - pa.drift(NOMINAL, q, qd))
    assert_allclose(res.command, tau, rtol=1e-11)
    sig = res.signals
    assert_allclose([sig['dv_x'], sig['dv_y']], dv, rtol=1e-12)
    assert sig['rho'] == pytest.approx(rho, rel=1e-13)
    assert math.isnan(sig['mismatch']) and math.isnan(sig['det_dadat'])
    # Forward Euler after the command: theta_1 = theta_0 + dt Gamma (||s|| phi - sigma theta_0).
    expected = theta + 1e-3 * 2.0 * (np.linalg.norm(s) * phi - 0.05 * theta)
    assert_allclose(law.estimates.theta_hat, expected, rtol=1e-13)


def test_identity_6_exact_model_gives_exponential_filtered_error():
    # Theory 6.6: Mhat = M, d = 0, robust term off => s' = -K s, per axis s(t) = s(0) exp(-k t).
    for k in ((10.0, 10.0), (5.0, 20.0)):
        scenario = replace(get_scenario('arm_default'), nominal=REAL,
                           gains=CartesianGains(robust=False, k=k))
        log = run_scenario(scenario)
        s = np.column_stack([log.signals['s_x'], log.signals['s_y']])
        predicted = s[0] * np.exp(-np.outer(log.t, k))
        assert np.abs(s - predicted).max() <= 0.01 * np.linalg.norm(s[0])
        assert log.signals['mismatch'].max() < 1e-12


@pytest.mark.parametrize('name', ['arm_default', 'arm_mismatch_reverse_dist',
                                  'arm_mismatch_all_down_dist'])
def test_identity_8_estimates_non_negative_and_robust_term_bounded(name):
    log = run_scenario(name)
    theta = np.column_stack([log.signals[f'theta_hat_{i}'] for i in range(5)])
    assert np.all(theta >= 0.0)
    dv = np.hypot(log.signals['dv_x'], log.signals['dv_y'])
    assert np.all(dv <= log.signals['rho'] * (1.0 + 1e-12))
    assert np.all(log.signals['rho'] >= 0.0)


def test_robust_off_means_no_robust_term_and_no_adaptation():
    law = CartesianLaw(NOMINAL, {'robust': False}, estimates=(0.5,) * 5)
    for k in range(5):
        res = law.step(k * 1e-3, Q0, (0.5, -0.5, 1.0), fixed_reference())
        assert res.signals['dv_x'] == 0.0 and res.signals['dv_y'] == 0.0
    assert law.estimates.theta_hat == (0.5,) * 5


def test_zero_estimates_give_zero_robust_term():
    res = CartesianLaw(NOMINAL).step(0.0, Q0, (0.0, 0.0, 0.0), fixed_reference())
    assert res.signals['rho'] == 0.0 and res.signals['dv_x'] == 0.0


def test_saturation_is_reported():
    law = CartesianLaw(NOMINAL, {'torque_limit': (1.0, 0.5)})
    res = law.step(0.0, Q0, (0.0, 0.0, 0.0), fixed_reference((0.3, -0.2)))
    raw = (res.signals['tau_raw_0'], res.signals['tau_raw_1'])
    assert res.saturated and res.signals['saturated'] == 1.0
    assert abs(raw[0]) > 1.0
    assert res.command == (math.copysign(1.0, raw[0]), max(-0.5, min(0.5, raw[1])))
    free = CartesianLaw(NOMINAL).step(0.0, Q0, (0.0, 0.0, 0.0), fixed_reference((0.3, -0.2)))
    assert not free.saturated and free.command == raw


@pytest.mark.parametrize('passive', SPLITS)
def test_singularity_guard_damps_and_saturates(passive):
    law = CartesianLaw(NOMINAL.with_passive(passive))
    # Stretched arm: J has rank 1, so D_a is singular whichever joints are active.
    res = law.step(0.0, (0.3, 0.0, 0.0), (0.0, 0.0, 0.0), fixed_reference((0.0, 0.5)))
    assert res.singular and res.signals['singular'] == 1.0
    assert res.signals['det_dadat_nominal'] < law.gains.eps_d
    assert all(math.isfinite(v) and abs(v) <= 10.0 for v in res.command)
    regular = law.step(0.0, Q0, (0.0, 0.0, 0.0), fixed_reference())
    assert not regular.singular


def test_singular_guard_torques_stay_moderate_near_the_singularity():
    law = CartesianLaw(NOMINAL, {'singular_torque_limit': 1e9})
    for q2 in (1e-2, 1e-4, 1e-8, 0.0):
        res = law.step(0.0, (0.3, q2, 0.5), (0.0, 0.0, 0.0), fixed_reference((0.9, 0.6)))
        assert res.singular
        assert max(abs(v) for v in res.command) < 50.0


def test_null_space_torque_does_not_move_the_tip():
    # Fully actuated: the difference made by tau_0 lies in the null space of Dhat_a.
    nominal = NOMINAL.with_passive((False, False, False))
    rng = np.random.default_rng(9)
    for _ in range(20):
        q = tuple(rng.uniform(-math.pi, math.pi, 3))
        qd = tuple(rng.uniform(-2.0, 2.0, 3))
        ref = random_reference(rng)
        with_ns = CartesianLaw(nominal, {'null_space_gain': 3.0}).step(0.0, q, qd, ref)
        without = CartesianLaw(nominal, {'null_space_gain': 0.0}).step(0.0, q, qd, ref)
        if with_ns.singular:
            continue
        diff = np.subtract(with_ns.command, without.command)
        assert np.linalg.norm(diff) > 1e-6
        d_a = pa.decoupling_matrix(nominal, np.array(q))
        assert_allclose(d_a @ diff, 0.0, atol=1e-12)


def test_fully_actuated_law_tracks_exactly_with_exact_model():
    # r = 3 > m = 2 with Mhat = M: the tip still obeys s' = -K s; the posture only moves joints.
    real = REAL.with_passive((False, False, False))
    law = CartesianLaw(real, {'robust': False})
    plant = ArmPlant(real, Q0)
    ref = fixed_reference((0.25, -0.05), (0.0, 0.0), (0.0, 0.0))
    s0 = None
    for _ in range(500):
        res = law.step(plant.t, plant.positions, plant.velocities, ref)
        s = np.array([res.signals['s_x'], res.signals['s_y']])
        s0 = s if s0 is None else s0
        assert np.linalg.norm(s - s0 * math.exp(-10.0 * plant.t)) < 0.01 * max(
            np.linalg.norm(s0), 1e-3)
        plant.step(res.command)


def test_freeze_keeps_estimates_and_reset_restores_them():
    law = CartesianLaw(NOMINAL, estimates=(0.1,) * 5)
    ref = fixed_reference((0.3, 0.1))
    law.step(0.0, Q0, (0.2, 0.1, 0.0), ref)
    moved = law.estimates
    assert moved.theta_hat != (0.1,) * 5
    law.frozen = True
    for k in range(10):
        law.step(k * 1e-3, Q0, (0.2, 0.1, 0.0), ref)
    assert law.estimates == moved
    law.frozen = False
    law.reset()
    assert law.estimates.theta_hat == (0.1,) * 5


def test_set_gains_changes_next_command_not_estimates():
    law = CartesianLaw(NOMINAL)
    ref = fixed_reference((0.3, 0.1))
    law.step(0.0, Q0, (0.0, 0.0, 0.0), ref)
    before = law.estimates
    twin = CartesianLaw(NOMINAL, estimates=before)
    law.set_gains({'k': (20.0, 20.0)})
    assert law.estimates == before
    assert law.gains.k == (20.0, 20.0) and law.gains.lam == (10.0, 10.0)
    changed = law.step(1e-3, Q0, (0.0, 0.0, 0.0), ref)
    same = twin.step(1e-3, Q0, (0.0, 0.0, 0.0), ref)
    assert changed.command != same.command
    law.set_gains(CartesianGains())
    assert law.gains == CartesianGains()


def test_estimates_carry_over_to_another_split():
    law = CartesianLaw(NOMINAL.with_passive((False, False, False)))
    ref = fixed_reference((0.3, 0.1))
    for k in range(20):
        law.step(k * 1e-3, Q0, (0.3, 0.1, 0.2), ref)
    # Joint 3 fails: a law for joints 1, 2 continues from the same bounds.
    failed = CartesianLaw(NOMINAL, estimates=law.estimates)
    assert failed.estimates == law.estimates and failed.n_commands == 2
    other = CartesianLaw(NOMINAL.with_passive((False, True, False)))
    other.load_estimates(law.estimates)
    assert other.estimates == law.estimates
    assert other.signal_names[-2:] == ('tau_raw_0', 'tau_raw_2')


def test_mismatch_logged_against_real_model():
    law = CartesianLaw(NOMINAL, real_params=REAL)
    res = law.step(0.0, Q0, (0.0, 0.0, 0.0), fixed_reference())
    q = np.array(Q0)
    d_real, d_nom = pa.decoupling_matrix(REAL, q), pa.decoupling_matrix(NOMINAL, q)
    expected = np.linalg.norm(d_real @ np.linalg.inv(d_nom) - np.eye(2), 2)
    assert res.signals['mismatch'] == pytest.approx(expected, rel=1e-12)
    assert res.signals['det_dadat'] == pytest.approx(np.linalg.det(d_real) ** 2, rel=1e-12)
    assert res.signals['det_dadat_nominal'] == pytest.approx(np.linalg.det(d_nom) ** 2,
                                                            rel=1e-12)


def test_norm2x2_equals_numpy():
    rng = np.random.default_rng(10)
    for _ in range(50):
        m = rng.normal(size=(2, 2))
        assert norm2x2(*m.ravel()) == pytest.approx(np.linalg.norm(m, 2), rel=1e-12)


def test_numpy_law_on_a_four_link_arm_with_two_passive_joints():
    params = pa.PlanarArmParams(lengths=(0.4, 0.3, 0.3, 0.2), com=(0.2, 0.15, 0.15, 0.1),
                                masses=(1.0, 0.8, 0.6, 0.3),
                                inertias=(0.02, 0.01, 0.008, 0.001),
                                passive=(False, True, False, True))
    q0 = (0.3, 0.8, 0.6, 0.9)
    plant = ArmPlant(params, q0)
    goal = tuple(pa.forward_kinematics(params, np.array(q0)) + np.array([0.03, -0.02]))
    law = CartesianLawNumpy(params, real_params=params)
    ref = fixed_reference(goal, (0.0, 0.0), (0.0, 0.0))
    for _ in range(600):
        res = law.step(plant.t, plant.positions, plant.velocities, ref)
        plant.step(res.command)
    final = pa.forward_kinematics(params, np.array(plant.positions))
    assert np.linalg.norm(final - goal) < 2e-3
    assert res.signals['mismatch'] < 1e-12


@pytest.mark.parametrize(('changes', 'message'), [
    ({'lam': (-1.0, 10.0)}, r'Lambda\[0\] must be positive \(got -1.0 1/s\)'),
    ({'k': (10.0, 0.0)}, r'K\[1\] must be positive'),
    ({'k': (10.0,)}, 'K needs 2 values'),
    ({'gamma': (2.0, 2.0, -2.0, 2.0, 2.0)}, r'Gamma\[2\] must be positive'),
    ({'sigma': 0.0}, 'sigma must be positive'),
    ({'eps': 0.0}, r'eps must be positive \(got 0.0 m/s\^2\)'),
    ({'eps_d': -1.0}, 'eps_d must be positive'),
    ({'torque_limit': -3.0}, 'torque_limit must be positive'),
    ({'theta_max': (1.0, 1.0, 1.0)}, 'theta_max needs 5 values'),
    ({'null_space_gain': -1.0}, 'null_space_gain must be zero or positive'),
    ({'lam': (float('nan'), 1.0)}, 'finite'),
])
def test_gains_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        CartesianGains(**changes)


def test_law_level_validation():
    with pytest.raises(ValueError, match='theta_hat'):
        CartesianState((0.0, -1.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match='torque_limit needs one value per active joint'):
        CartesianLaw(NOMINAL, {'torque_limit': (1.0, 1.0, 1.0)})
    with pytest.raises(ValueError, match='posture needs 2 relative angles'):
        CartesianLaw(NOMINAL, {'posture': (1.0,)})
    with pytest.raises(ValueError, match='forward-Euler'):
        CartesianLaw(NOMINAL, {'gamma': (500.0,) * 5, 'sigma': 3.0})
    with pytest.raises(ValueError, match=r'dt \* gamma must be below 1'):
        CartesianLaw(NOMINAL, {'gamma': (2.0e4,) * 5})
    with pytest.raises(ValueError, match='3-link fast path'):
        CartesianLaw(pa.PlanarArmParams((0.5, 0.5), (0.25, 0.25), (1.0, 1.0), (0.02, 0.02),
                                        (False, False)))
    with pytest.raises(ValueError, match='at least 2 active joints'):
        CartesianLaw(NOMINAL.with_passive((False, True, True)))
    with pytest.raises(ValueError, match='unknown gain names'):
        CartesianLaw(NOMINAL, {'kp': 1.0})
    law = CartesianLaw(NOMINAL)
    with pytest.raises(ValueError, match='Lambda'):
        law.set_gains({'lam': (0.0, 1.0)})
    assert law.gains == CartesianGains()
