"""Robust MRAC of the single joint (docs/theory.md section 2.2-2.3; section 6 identity 7)."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.control.mrac import lyapunov_matrix
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.control.mrac import MracLaw
from robust_adaptive_control.control.mrac import MracState
from robust_adaptive_control.control.reference_model import ReferenceModel
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.dynamics.space_joint import acceleration
from robust_adaptive_control.dynamics.space_joint import friction
from robust_adaptive_control.dynamics.space_joint import ideal_gains
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams
from scipy.integrate import solve_ivp

SINE = SineParams()


def ref(t):
    """Return the default command r = sin(0.05 pi t) and its derivatives."""
    return sine_reference(SINE, t)


@pytest.mark.parametrize(('a0', 'a1', 'q'), [(50.0, 30.0, (40.0, 0.0, 40.0)),
                                             (4.0, 3.0, (2.0, 0.5, 1.0)),
                                             (100.0, 5.0, (1.0, 0.0, 3.0))])
def test_lyapunov_equation_holds(a0, a1, q):
    p = lyapunov_matrix(a0, a1, q)
    a = np.array([[0.0, 1.0], [-a0, -a1]])
    q_mat = np.array([[q[0], q[1]], [q[1], q[2]]])
    assert_allclose(a.T @ p + p @ a + q_mat, 0.0, atol=1e-12 * np.abs(p).max())
    np.linalg.cholesky(p)
    if q[1] == 0.0:
        # Closed form for diagonal Q (theory 2.2): p2 = q11/(2 a0), p3 = (q22 + 2 p2)/(2 a1).
        p2 = q[0] / (2.0 * a0)
        p3 = (q[2] + 2.0 * p2) / (2.0 * a1)
        assert_allclose(p, [[a0 * p3 + a1 * p2, p2], [p2, p3]], rtol=1e-12)


def test_default_p_and_ehat():
    law = MracLaw()
    assert_allclose(law.p, [[46.0, 0.4], [0.4, 0.68]], rtol=1e-12)
    res = law.step(0.0, (0.1,), (-0.2,), ref)
    assert res.signals['ehat'] == pytest.approx(0.4 * 0.1 + 0.68 * -0.2, rel=1e-12)


def test_ideal_gains_make_plant_equal_model_within_rk4_stages():
    # Theory 6.7: u = k* . omega + f(th') recomputed in every RK4 stage from the stage's state
    # and r(t_stage) turns the plant into the reference model, so one RK4 of the joined state
    # (th, th', thm, thm') keeps th = thm to round-off.
    plant = SpaceJointParams()
    k = ideal_gains(plant, 50.0, 30.0, 150.0)

    def rhs(t, x):
        th, w, thm, thmd = x
        r = ref(t)[0]
        u = k[0] * r + k[1] * th + k[2] * w + friction(plant, w)
        return np.array([w, acceleration(plant, th, w, u), thmd,
                         150.0 * r - 30.0 * thmd - 50.0 * thm])

    x, dt, worst, peak = np.zeros(4), 1e-3, 0.0, 0.0
    for i in range(20000):
        t = i * dt
        k1 = rhs(t, x)
        k2 = rhs(t + dt / 2, x + dt / 2 * k1)
        k3 = rhs(t + dt / 2, x + dt / 2 * k2)
        k4 = rhs(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        worst = max(worst, abs(x[0] - x[2]), abs(x[1] - x[3]))
        peak = max(peak, abs(x[2]))
    assert worst <= 1e-12
    assert peak > 2.5  # the model did move (amplitude about 3 rad)


def test_ideal_gains_held_on_friction_free_plant():
    # Theory 6.7, held-input protocol of theory 3: not exact, but within 1e-4 without friction.
    params = SpaceJointParams(f_v=0.0, f_c=0.0)
    k = ideal_gains(params, 50.0, 30.0, 150.0)
    model = ReferenceModel(50.0, 30.0, 150.0, 1e-3)
    plant = JointPlant(params)
    worst = 0.0
    for _ in range(150000):
        t = plant.t
        thm, _ = model.sample(t, ref)
        r = ref(t)[0]
        th, w = plant.x
        worst = max(worst, abs(th - thm))
        plant.step((k[0] * r + k[1] * th + k[2] * w,))
        model.advance(t, r, ref)
    assert worst <= 1e-4


def test_reference_model_matches_accurate_solution():
    model = ReferenceModel(50.0, 30.0, 150.0, 1e-3)

    def rhs(t, x):
        return [x[1], 150.0 * ref(t)[0] - 30.0 * x[1] - 50.0 * x[0]]

    times = np.arange(0, 40001) * 1e-3
    exact = solve_ivp(rhs, (0.0, 40.0), [0.0, 0.0], t_eval=times[::1000], rtol=1e-12,
                      atol=1e-12, method='DOP853').y
    got = []
    for i, t in enumerate(times):
        thm, thmd = model.sample(t, ref)
        if i % 1000 == 0:
            got.append((thm, thmd))
        model.advance(t, ref(t)[0], ref)
    assert_allclose(np.array(got).T, exact, atol=1e-9)
    # Amplitude of the steady response: |b / (a0 - w^2 + i a1 w)| = 2.99 rad (theory 5).
    w = SINE.omega
    assert abs(150.0 / complex(50.0 - w * w, 30.0 * w)) == pytest.approx(2.99, abs=0.01)


def test_reference_model_catches_up_missed_steps():
    a = ReferenceModel(50.0, 30.0, 150.0, 1e-3)
    b = ReferenceModel(50.0, 30.0, 150.0, 1e-3)
    for k in range(100):
        t = k * 1e-3
        a.sample(t, ref)
        a.advance(t, ref(t)[0], ref)
    b.sample(0.0, ref)
    b.advance(0.0, ref(0.0)[0], ref)
    assert_allclose(b.sample(0.1, ref), a.sample(0.1, ref), rtol=1e-12)


def test_control_law_terms_and_update_signs():
    law = MracLaw(estimates=(0.5, -0.2, 0.1))
    th, w, t = 0.3, -0.1, 2.0
    law.model.thm, law.model.thmd = 0.25, 0.05
    law.model.clock = t
    res = law.step(t, (th,), (w,), ref)
    r = ref(t)[0]
    e, ed = th - 0.25, w - 0.05
    ehat = 0.4 * e + 0.68 * ed
    v = -3.0 * max(-1.0, min(1.0, ehat / 0.3))
    assert res.command[0] == pytest.approx(0.5 * r - 0.2 * th + 0.1 * w + v, rel=1e-12)
    sig = res.signals
    assert (sig['e'], sig['ed'], sig['v'], sig['r']) == pytest.approx((e, ed, v, r), rel=1e-12)
    assert (sig['k0'], sig['k1'], sig['k2']) == (0.5, -0.2, 0.1)  # logged before the update
    omega = np.array([r, th, w])
    assert_allclose(law.estimates.k, np.array([0.5, -0.2, 0.1]) - 1e-3 * 1.5 * ehat * omega,
                    rtol=1e-12)


def test_robust_term_variants():
    def v_of(gains, ehat_state):
        law = MracLaw(gains)
        return law.step(0.0, (ehat_state,), (0.0,), lambda t: (0.0, 0.0, 0.0)).signals['v']

    # e = th (model at rest at 0), e' = 0: ehat = 0.4 th.
    assert v_of({}, 0.3) == pytest.approx(-3.0 * 0.4 * 0.3 / 0.3)
    assert v_of({}, 2.0) == pytest.approx(-3.0)
    assert v_of({'phi': 0.0}, 1e-6) == -3.0
    assert v_of({'phi': 0.0}, -1e-6) == 3.0
    assert v_of({'phi': 0.0}, 0.0) == 0.0
    assert v_of({'robust': False}, 2.0) == 0.0


def test_adaptation_off_and_freeze_keep_gains():
    for law in (MracLaw({'adaptation': False}, estimates=(0.1, 0.2, 0.3)),
                MracLaw(estimates=(0.1, 0.2, 0.3))):
        law.frozen = law.gains.adaptation
        for k in range(100):
            law.step(k * 1e-3, (0.5,), (0.1,), ref)
        assert law.estimates.k == (0.1, 0.2, 0.3)


def test_reset_restores_gains_and_model():
    law = MracLaw(estimates=(0.1, 0.2, 0.3))
    first = law.step(0.0, (0.0,), (0.0,), ref)
    for k in range(1, 200):
        law.step(k * 1e-3, (0.5,), (0.1,), ref)
    assert law.estimates.k != (0.1, 0.2, 0.3)
    law.reset()
    assert law.estimates.k == (0.1, 0.2, 0.3)
    assert law.step(0.0, (0.0,), (0.0,), ref) == first


def test_set_gains_changes_next_command_not_estimates():
    law, twin = MracLaw(), MracLaw()
    for k in range(50):
        law.step(k * 1e-3, (0.2,), (0.1,), ref)
        twin.step(k * 1e-3, (0.2,), (0.1,), ref)
    before = law.estimates
    law.set_gains({'f_max': 1.0, 'q': (20.0, 0.0, 40.0)})
    assert law.estimates == before
    assert law.p[0, 1] == pytest.approx(20.0 / 100.0)
    a = law.step(0.05, (0.2,), (0.1,), ref)
    b = twin.step(0.05, (0.2,), (0.1,), ref)
    assert a.command != b.command
    assert (a.signals['thm'], a.signals['thm_d']) == (b.signals['thm'], b.signals['thm_d'])


def test_gain_bounds_and_torque_limit():
    law = MracLaw({'k_bound': (0.01, 0.01, 0.01), 'torque_limit': 0.45, 'f_max': 0.45,
                   'phi': 0.0})
    res = None
    for k in range(2000):
        res = law.step(k * 1e-3, (2.0,), (0.0,), ref)
    assert all(abs(v) <= 0.01 for v in law.estimates.k)
    # e = 2 rad above the model: v = -F_max and the bounded gains push u below -0.45 N m.
    assert res.saturated and res.command == (-0.45,) and res.signals['u_raw'] < -0.45
    # A robust term larger than the actuator can give is refused with the bound.
    with pytest.raises(ValueError, match=r'F_max \(3 N m\) exceeds the torque limit \(0.5 N m\).*'
                                         r'use at most 0.5 N m'):
        MracLaw({'torque_limit': 0.5})


def test_signal_layout():
    law = MracLaw()
    res = law.step(0.0, (0.0,), (0.0,), ref)
    assert res.names == law.signal_names and len(res.values) == len(law.signal_names)
    assert set(res.signals) == set(law.signal_names)
    assert law.n_commands == 1 and law.name == 'mrac'


@pytest.mark.parametrize(('changes', 'message'), [
    ({'a0': 0.0}, r'a0 must be positive \(got 0.0 1/s\^2\)'),
    ({'a1': -30.0}, 'a1 must be positive'),
    ({'b': -1.0}, 'b must be positive'),
    ({'q': (40.0, 50.0, 40.0)}, 'positive definite'),
    ({'gamma': (1.5, 0.0, 1.5)}, r'gamma\[1\] must be positive'),
    ({'f_max': -3.0}, 'F_max must be zero or positive'),
    ({'phi': -0.3}, 'Phi must be zero or positive'),
    ({'torque_limit': 0.0}, 'torque_limit must be positive'),
])
def test_gains_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        MracGains(**changes)
    with pytest.raises(ValueError, match='k needs 3 values'):
        MracState((0.0, 0.0))
    with pytest.raises(ValueError, match='dt must be positive'):
        MracLaw(dt=0.0)


def test_ideal_gains_values():
    k = ideal_gains(SpaceJointParams(), 50.0, 30.0, 150.0)
    assert_allclose(k, (2.142857, -0.707143, -0.418571), atol=1e-6)
    assert math.isclose(k[0], 150.0 / 70.0)
