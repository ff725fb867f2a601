"""Derivation checks of the arm and joint dynamics (docs/theory.md section 6, identities 1-5)."""

import math

from hypothesis import given
from hypothesis import settings
from hypothesis import strategies as st
import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.dynamics import planar_arm as pa
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.dynamics.disturbance import PiecewiseConstantDisturbance
from robust_adaptive_control.dynamics.integrate import rk4_step
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.dynamics.space_joint import friction
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams

ANGLE = st.floats(-math.pi, math.pi, allow_nan=False)
RATE = st.floats(-3.0, 3.0, allow_nan=False)
TORQUE = st.floats(-5.0, 5.0, allow_nan=False)
Q3 = st.tuples(ANGLE, ANGLE, ANGLE)
W3 = st.tuples(RATE, RATE, RATE)


def four_link() -> pa.PlanarArmParams:
    """Return a 4-link arm with joints 2 and 4 passive (kappa of link 4 = 1.5)."""
    return pa.PlanarArmParams(lengths=(0.4, 0.3, 0.3, 0.2), com=(0.2, 0.15, 0.15, 0.1),
                              masses=(1.0, 0.8, 0.6, 0.3),
                              inertias=(0.02, 0.01, 0.008, 0.3 * 0.2 ** 2 / 12.0),
                              passive=(False, True, False, True))


ARMS = [pa.default_arm(), pa.nominal_arm('reverse'), four_link(),
        pa.default_arm().with_passive((False, True, False)),
        pa.default_arm().with_passive((False, False, False))]


def christoffel_h(params: pa.PlanarArmParams, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """h_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) qd_j qd_k, dM/dq by central differences."""
    n, step = params.n, 1e-5
    dm = np.empty((n, n, n))  # dm[k] = dM/dq_k
    for k in range(n):
        dq = np.zeros(n)
        dq[k] = step
        dm[k] = (pa.mass_matrix(params, q + dq) - pa.mass_matrix(params, q - dq)) / (2 * step)
    mdot = np.einsum('kij,k->ij', dm, qd)
    grad = np.einsum('ijk,j,k->i', dm, qd, qd)
    return mdot @ qd - 0.5 * grad


def closed_form_h(params: pa.PlanarArmParams, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Evaluate the n = 3 closed form of theory 1.1, written out again from docs/theory.md."""
    (l1, l2, _), (_, lc2, lc3), (_, m2, m3) = params.lengths, params.com, params.masses
    a, b, cc = m3 * l1 * lc3, (m2 * lc2 + m3 * l2) * l1, m3 * l2 * lc3
    s2, s3, s23 = math.sin(q[1]), math.sin(q[2]), math.sin(q[1] + q[2])
    w1, w2, w3 = qd
    h1 = (-b * s2 * (2 * w1 * w2 + w2 ** 2) - a * s23 * (w2 + w3) * (2 * w1 + w2 + w3)
          - cc * s3 * w3 * (2 * w1 + 2 * w2 + w3))
    h2 = (b * s2 + a * s23) * w1 ** 2 - cc * s3 * w3 * (2 * w1 + 2 * w2 + w3)
    h3 = a * s23 * w1 ** 2 + cc * s3 * (w1 + w2) ** 2
    return np.array([h1, h2, h3])


@pytest.mark.parametrize('params', ARMS[:3])
def test_h_equals_christoffel_form(params):
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, params.n)
        qd = rng.uniform(-3.0, 3.0, params.n)
        h = pa.coriolis_vector(params, q, qd)
        ref = christoffel_h(params, q, qd)
        assert_allclose(h, ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())


@given(q=Q3, qd=W3)
def test_h_equals_three_link_closed_form(q, qd):
    params = pa.default_arm()
    q, qd = np.array(q), np.array(qd)
    assert_allclose(pa.coriolis_vector(params, q, qd), closed_form_h(params, q, qd),
                    rtol=1e-12, atol=1e-12)
    fast = Arm3(params).bias(q[1], q[2], *qd)
    assert_allclose(fast, closed_form_h(params, q, qd), rtol=1e-12, atol=1e-12)


@given(q=Q3)
def test_mass_matrix_symmetric_positive_definite(q):
    for params in (pa.default_arm(), pa.nominal_arm('all_down')):
        m = pa.mass_matrix(params, np.array(q))
        assert_allclose(m, m.T, atol=1e-15)
        np.linalg.cholesky(m)
        assert np.linalg.eigvalsh(m).min() > 0.0


def test_mass_matrix_stretched_arm_by_hand():
    # q = 0: all links along x. Links are rods about their centre: M11 = sum I_i + m_i x_ci^2
    # with x_c = (0.25, 0.75, 1.25) m; M33 = I3 + m3 lc3^2.
    params = pa.default_arm()
    m = pa.mass_matrix(params, np.zeros(3))
    xc = np.array([0.25, 0.75, 1.25])
    assert m[0, 0] == pytest.approx(sum(params.inertias) + params.masses @ xc ** 2)
    assert m[2, 2] == pytest.approx(params.inertias[2] + params.masses[2] * 0.25 ** 2)


def _energy_drift(params: pa.PlanarArmParams, q0, qd0) -> float:
    """Relative change of T = (1/2) q'^T M q' over 2 s of free motion, RK4 at 1 kHz."""
    plant = ArmPlant(params, q0, qd0, dt=1e-3)
    e0 = pa.kinetic_energy(params, np.array(q0), np.array(qd0))
    for _ in range(2000):
        plant.step((0.0,) * len(plant.actuated))
    e1 = pa.kinetic_energy(params, np.array(plant.positions), np.array(plant.velocities))
    return abs(e1 - e0) / e0


@settings(max_examples=10)
@given(q=Q3, qd=st.tuples(*(st.floats(0.2, 2.0) for _ in range(3))),
       signs=st.tuples(*(st.sampled_from((-1.0, 1.0)) for _ in range(3))))
def test_free_motion_conserves_kinetic_energy(q, qd, signs):
    qd0 = tuple(w * s for w, s in zip(qd, signs, strict=True))
    assert _energy_drift(pa.default_arm(), q, qd0) < 1e-8


def test_free_motion_conserves_kinetic_energy_four_links():
    rng = np.random.default_rng(2)
    q0, qd0 = rng.uniform(-math.pi, math.pi, 4), rng.uniform(-2.0, 2.0, 4)
    assert _energy_drift(four_link(), tuple(q0), tuple(qd0)) < 1e-8


@given(q=Q3, qd=W3)
def test_jdot_qdot_equals_finite_difference(q, qd):
    params = pa.default_arm()
    q, qd, step = np.array(q), np.array(qd), 1e-6
    fd = (pa.jacobian(params, q + step * qd) - pa.jacobian(params, q - step * qd)) / (2 * step)
    assert_allclose(pa.jdot_qdot(params, q, qd), fd @ qd, atol=1e-7)


@pytest.mark.parametrize('params', ARMS)
def test_decoupling_matrix_both_forms(params):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, params.n)
        assert_allclose(pa.decoupling_matrix_schur(params, q), pa.decoupling_matrix(params, q),
                        rtol=1e-10, atol=1e-12)


@given(q=Q3)
def test_det_decoupling_closed_form(q):
    for params in (pa.default_arm(), pa.nominal_arm('passive')):
        q_arr = np.array(q)
        det = np.linalg.det(pa.decoupling_matrix(params, q_arr))
        assert det == pytest.approx(pa.det_decoupling_closed_form(params, q_arr), rel=1e-9,
                                    abs=1e-12)


def test_decoupling_singular_exactly_on_q2_zero_or_pi():
    params = pa.default_arm()
    for q2 in (0.0, math.pi):
        for q3 in (-2.0, 0.3, 1.5):
            d_a = pa.decoupling_matrix(params, np.array([0.4, q2, q3]))
            assert abs(np.linalg.det(d_a)) < 1e-12
    assert abs(np.linalg.det(pa.decoupling_matrix(params, np.array([0.4, 1.0, 0.3])))) > 0.1


@pytest.mark.parametrize('params', ARMS)
def test_task_acceleration_identity(params):
    # Theory 6.5: with zero passive torque, J q'' + J' q' = D_a tau_a + b.
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, params.n)
        qd = rng.uniform(-3.0, 3.0, params.n)
        tau_a = rng.uniform(-5.0, 5.0, params.r)
        qdd = pa.forward_dynamics(params, q, qd, tau_a)
        lhs = pa.jacobian(params, q) @ qdd + pa.jdot_qdot(params, q, qd)
        rhs = pa.decoupling_matrix(params, q) @ tau_a + pa.drift(params, q, qd)
        assert_allclose(lhs, rhs, rtol=1e-10, atol=1e-10)


def test_disturbance_enters_through_d():
    params = pa.default_arm()
    rng = np.random.default_rng(5)
    q, qd = rng.uniform(-3.0, 3.0, 3), rng.uniform(-2.0, 2.0, 3)
    tau_a, d = rng.uniform(-2.0, 2.0, 2), rng.uniform(-0.1, 0.1, 3)
    qdd = pa.forward_dynamics(params, q, qd, tau_a, d)
    lhs = pa.jacobian(params, q) @ qdd + pa.jdot_qdot(params, q, qd)
    rhs = (pa.decoupling_matrix(params, q) @ tau_a + pa.drift(params, q, qd)
           + pa.disturbance_gain(params, q) @ d)
    assert_allclose(lhs, rhs, rtol=1e-10, atol=1e-12)


@given(q=Q3, qd=W3, tau=st.tuples(TORQUE, TORQUE, TORQUE))
def test_arm3_equals_numpy_model(q, qd, tau):
    params = pa.default_arm()
    fast = Arm3(params)
    q_arr, qd_arr, tau_arr = np.array(q), np.array(qd), np.array(tau)
    m = pa.mass_matrix(params, q_arr)
    m11, m12, m13, m22, m23, m33 = fast.mass_matrix(q[1], q[2])
    assert_allclose([[m11, m12, m13], [m12, m22, m23], [m13, m23, m33]], m, atol=1e-14)
    assert_allclose(fast.bias(q[1], q[2], *qd), pa.bias_forces(params, q_arr, qd_arr),
                    atol=1e-12)
    acc = np.linalg.solve(m, tau_arr - pa.bias_forces(params, q_arr, qd_arr))
    assert_allclose(fast.accel(q[1], q[2], *qd, *tau), acc, rtol=1e-10, atol=1e-10)
    assert_allclose(fast.tip(*q), pa.forward_kinematics(params, q_arr), atol=1e-14)
    p, pv, dm, b = fast.task_terms(*q, *qd)
    assert_allclose(p, pa.forward_kinematics(params, q_arr), atol=1e-14)
    assert_allclose(pv, pa.jacobian(params, q_arr) @ qd_arr, atol=1e-13)
    assert_allclose(np.reshape(dm, (2, 3)), pa.disturbance_gain(params, q_arr),
                    rtol=1e-10, atol=1e-12)
    assert_allclose(b, pa.drift(params, q_arr, qd_arr), rtol=1e-10, atol=1e-10)
    assert fast.kinetic_energy(q + qd) == pytest.approx(
        pa.kinetic_energy(params, q_arr, qd_arr), rel=1e-12, abs=1e-14)


def test_arm3_rk4_equals_generic_rk4():
    params = pa.default_arm().with_passive((False, False, False))
    rng = np.random.default_rng(6)
    x = rng.uniform(-1.0, 1.0, 6)
    tau = rng.uniform(-2.0, 2.0, 3)

    def rhs(t, state, u, p):
        return np.concatenate([state[3:], pa.forward_dynamics(p, state[:3], state[3:], u)])

    ref = rk4_step(rhs, 0.0, x, tau, 1e-3, params)
    assert_allclose(Arm3(params).rk4_step(tuple(x), *tau, 1e-3), ref, rtol=1e-12, atol=1e-14)


@given(command=st.tuples(TORQUE, TORQUE), q=Q3, qd=W3)
def test_passive_joint_gets_no_torque(command, q, qd):
    plant = ArmPlant(pa.default_arm(), q, qd)
    assert plant.joint_torques(command) == (*command, 0.0)
    assert plant.step(command) == (*command, 0.0)
    four = ArmPlant(four_link(), (0.1, 0.2, 0.3, 0.4))
    assert four.joint_torques(command) == (command[0], 0.0, command[1], 0.0)


def test_command_length_checked():
    with pytest.raises(ValueError, match='2 actuated joints'):
        ArmPlant(pa.default_arm(), (0.1, 0.5, 1.0)).step((1.0, 2.0, 3.0))


def test_passive_joint_moves_only_through_coupling():
    # Theory 1.3: from rest, the passive joint is driven only through M_pa q_a''; with a torque
    # on joint 1 only, q3'' = -(M_31 q1'' + M_32 q2'') / M_33 at t = 0.
    params = pa.default_arm()
    q = np.array([0.2, 1.0, 0.5])
    qdd = pa.forward_dynamics(params, q, np.zeros(3), np.array([1.0, 0.0]))
    m = pa.mass_matrix(params, q)
    assert qdd[2] == pytest.approx(-(m[2, 0] * qdd[0] + m[2, 1] * qdd[1]) / m[2, 2])


def test_failed_actuator_swings_free():
    params = pa.default_arm().with_passive((False, False, False))
    plant = ArmPlant(params, (0.1, 0.5, 1.0))
    plant.fail_joint(2)
    assert plant.step((1.0, 1.0, 5.0)) == (1.0, 1.0, 0.0)
    assert plant.working == (True, True, False)
    plant.restore_joint(2)
    assert plant.joint_torques((1.0, 1.0, 5.0)) == (1.0, 1.0, 5.0)


def test_four_link_general_code_closes_through_plant():
    params = four_link()
    assert params.active == (0, 2) and params.passive_indices == (1, 3)
    plant = ArmPlant(params, (0.1, 0.5, -0.3, 1.0), dt=1e-3)
    x0 = np.array(plant.x)
    tau = (0.3, -0.2)
    plant.step(tau)

    def rhs(t, x, u, p):
        return np.concatenate([x[4:], pa.forward_dynamics(p, x[:4], x[4:], u)])

    assert_allclose(plant.x, rk4_step(rhs, 0.0, x0, np.array(tau), 1e-3, params), atol=1e-15)
    assert plant.applied == (0.3, 0.0, -0.2, 0.0)


@pytest.mark.parametrize(('changes', 'message'), [
    ({'masses': (-1.0, 0.8, 0.5)}, 'link 1 mass must be positive'),
    ({'inertias': (0.02, 0.0, 0.01)}, 'link 2 inertia must be positive'),
    ({'lengths': (0.5, 0.5, 0.0)}, 'link 3 length must be positive'),
    ({'com': (0.25, 0.6, 0.25)}, 'centre of mass must lie on the link'),
    ({'friction': (0.0, -0.1, 0.0)}, 'viscous friction must be non-negative'),
    ({'masses': (1.0, 0.8)}, 'masses has 2 values but the arm has 3 links'),
    ({'passive': (True, True, True)}, 'at least one joint must be active'),
    ({'masses': (1.0, 0.8, float('nan'))}, 'must be a finite number'),
])
def test_arm_params_validation(changes, message):
    base = pa.default_arm()
    fields = {f: getattr(base, f) for f in ('lengths', 'com', 'masses', 'inertias', 'passive')}
    fields.update(changes)
    with pytest.raises(ValueError, match=message):
        pa.PlanarArmParams(**fields)


def test_centre_of_percussion_rejected():
    # kappa = m lc l / (I + m lc^2) = 1 with I = m lc (l - lc): m = 1, lc = 0.25, l = 0.5.
    base = pa.default_arm()
    with pytest.raises(ValueError, match='centre of percussion'):
        pa.PlanarArmParams(lengths=base.lengths, com=base.com, masses=(1.0, 0.8, 1.0),
                           inertias=(0.02, 0.02, 1.0 * 0.25 * 0.25), passive=base.passive)
    assert base.kappa == pytest.approx(1.5)
    assert pa.nominal_arm('default').kappa != pytest.approx(1.0)


@pytest.mark.parametrize(('changes', 'message'), [
    ({'beta': 0.0}, 'beta'), ({'beta': -70.0}, 'beta'), ({'alpha0': -0.5}, 'alpha0'),
    ({'f_c': -0.1}, 'f_c'), ({'f_v': float('inf')}, 'finite'),
])
def test_space_joint_params_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        SpaceJointParams(**changes)


def test_space_joint_friction_sign_convention():
    params = SpaceJointParams()
    assert friction(params, 0.0) == 0.0
    assert friction(params, 0.1) == pytest.approx(1.6 * 0.1 + 0.5)
    assert friction(params, -0.1) == pytest.approx(-1.6 * 0.1 - 0.5)


def test_joint_plant_constant_torque_closed_form():
    # Friction-free, spring-free joint: th'' = -alpha1 th' + beta u from rest gives
    # th'(t) = (beta u / alpha1)(1 - exp(-alpha1 t)).
    params = SpaceJointParams(alpha0=0.0, alpha1=0.7, beta=70.0, f_v=0.0, f_c=0.0)
    plant = JointPlant(params, dt=1e-3)
    for _ in range(1000):
        plant.step((0.01,))
    expected = 70.0 * 0.01 / 0.7 * (1.0 - math.exp(-0.7))
    assert plant.velocities[0] == pytest.approx(expected, rel=1e-10)


def test_disturbance_seeded_piecewise_constant_bounded():
    d = PiecewiseConstantDisturbance(3, 0.1, seed=0)
    values = np.array([d.at(k * 1e-3) for k in range(1000)])
    assert np.all(np.abs(values) <= 0.1)
    # Constant within each 10 ms hold, a new sample at every hold boundary.
    held = values.reshape(100, 10, 3)
    assert np.all(held == held[:, :1, :])
    assert np.all(np.diff(held[:, 0, :], axis=0) != 0.0)
    # Same seed, same sequence, whatever the query order; the rng draws one vector per hold.
    other = PiecewiseConstantDisturbance(3, 0.1, seed=0)
    assert other.at(0.995) == tuple(values[995])
    rng = np.random.default_rng(0)
    first = rng.uniform(-0.1, 0.1, 3)
    assert_allclose(values[0], first)
    assert PiecewiseConstantDisturbance(3, 0.1, seed=1).at(0.0) != tuple(values[0])
    d.reset()
    assert d.at(0.0) == tuple(values[0])
    assert PiecewiseConstantDisturbance(1, 0.0).at(3.0) == (0.0,)


@pytest.mark.parametrize(('args', 'message'), [
    ((0, 0.1), 'at least one channel'), ((1, -0.1), 'non-negative'),
    ((1, 0.1, 0, 0.0), 'hold interval must be positive'),
])
def test_disturbance_validation(args, message):
    with pytest.raises(ValueError, match=message):
        PiecewiseConstantDisturbance(*args)
