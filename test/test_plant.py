"""Plant steppers: fast path against the numpy oracle, passive joints, failures, hand results."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics.disturbance import PiecewiseConstantDisturbance
from robust_adaptive_control.dynamics.integrate import rk4_step
from robust_adaptive_control.dynamics.plant import _arm_rhs
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams

Q0 = (-2.58014, 2.10548, 1.57080)


def test_fast_arm_step_matches_numpy_rk4():
    params = planar_arm.default_arm()
    plant = ArmPlant(params, Q0, (0.4, -0.3, 0.8))
    x = np.array(plant.x)
    rng = np.random.default_rng(1)
    for _ in range(200):
        cmd = rng.uniform(-2.0, 2.0, 2)
        plant.step(cmd)
        x = rk4_step(_arm_rhs, 0.0, x, np.array([cmd[0], cmd[1], 0.0]), 1e-3, params)
    assert_allclose(plant.x, x, rtol=0, atol=1e-12)


def test_general_n_link_path_is_used_for_four_links():
    params = planar_arm.PlanarArmParams(
        lengths=(0.4, 0.3, 0.3, 0.2), com=(0.2, 0.15, 0.15, 0.1), masses=(1.0, 0.8, 0.6, 0.3),
        inertias=(0.02, 0.01, 0.01, 0.005), passive=(False, True, False, True))
    plant = ArmPlant(params, (0.1, 0.2, 0.3, 0.4))
    applied = plant.step((1.0, -1.0))
    assert applied == (1.0, 0.0, -1.0, 0.0)
    qdd = planar_arm.forward_dynamics(params, np.array([0.1, 0.2, 0.3, 0.4]), np.zeros(4),
                                      np.array([1.0, -1.0]))
    # Over one 1 ms step from rest, q' ~ qdd dt.
    assert_allclose(plant.velocities, qdd * 1e-3, rtol=1e-3)


def test_passive_joint_never_gets_torque():
    plant = ArmPlant(planar_arm.default_arm(), Q0)
    for _ in range(10):
        applied = plant.step((5.0, -3.0))
        assert applied == (5.0, -3.0, 0.0)


def test_failed_actuator_applies_nothing_until_restored():
    params = planar_arm.default_arm().with_passive((False, False, False))
    plant = ArmPlant(params, Q0)
    plant.step((1.0, 2.0, 3.0))
    assert plant.applied == (1.0, 2.0, 3.0)
    plant.fail_joint(2)
    assert plant.working == (True, True, False)
    assert plant.step((1.0, 2.0, 3.0)) == (1.0, 2.0, 0.0)
    plant.restore_joint(2)
    assert plant.step((1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match='no actuator'):
        ArmPlant(planar_arm.default_arm(), Q0).fail_joint(2)


def test_command_length_and_finite_checks():
    plant = ArmPlant(planar_arm.default_arm(), Q0)
    with pytest.raises(ValueError, match='2 actuated joints'):
        plant.step((1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match='finite'):
        ArmPlant(planar_arm.default_arm(), (0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match='positive'):
        ArmPlant(planar_arm.default_arm(), Q0, dt=0.0)


def test_time_is_step_count_times_dt_and_reset_restores():
    plant = ArmPlant(planar_arm.default_arm(), Q0, dt=1e-3)
    for _ in range(1000):
        plant.step((0.1, 0.1))
    assert plant.k == 1000 and plant.t == 1.0
    plant.reset()
    assert plant.k == 0 and plant.x == Q0 + (0.0, 0.0, 0.0) and plant.applied == (0.0,) * 3


def test_joint_under_constant_torque_matches_closed_form():
    # Without stiffness, damping or friction th'' = beta u, so th = beta u t^2 / 2; RK4 is exact
    # for this quadratic, so the match is to round-off.
    params = SpaceJointParams(alpha0=0.0, alpha1=0.0, beta=70.0, f_v=0.0, f_c=0.0)
    plant = JointPlant(params)
    for _ in range(500):
        plant.step((0.2,))
    t = plant.t
    assert_allclose(plant.x, (0.5 * 70.0 * 0.2 * t * t, 70.0 * 0.2 * t), rtol=1e-12)


def test_joint_friction_opposes_motion():
    # Coasting from 1 rad/s with u = 0: viscous plus Coulomb friction brake the joint harder
    # than the plant's own damping alone (f = f_v w + f_c sgn(w) acts against w).
    free = JointPlant(SpaceJointParams(f_v=0.0, f_c=0.0), w0=1.0)
    rough = JointPlant(SpaceJointParams(), w0=1.0)
    for _ in range(20):
        free.step((0.0,))
        rough.step((0.0,))
    assert 0.0 < rough.x[1] < free.x[1] < 1.0


def test_disturbance_enters_every_joint_and_is_reproducible():
    def run():
        dist = PiecewiseConstantDisturbance(3, 0.1, seed=3)
        plant = ArmPlant(planar_arm.default_arm(), Q0, disturbance=dist)
        for _ in range(300):
            plant.step((0.0, 0.0))
        return plant.x

    first, second = run(), run()
    assert first == second
    assert max(abs(v) for v in first[3:]) > 0.0
