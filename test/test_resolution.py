"""Tests of dynamics.resolution: the plant's fastest own mode against the integration step."""

from dataclasses import replace
import math

import numpy as np
import pytest
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics import space_joint
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.dynamics.resolution import check_resolution
from robust_adaptive_control.dynamics.resolution import fastest_arm_rate
from robust_adaptive_control.dynamics.resolution import fastest_joint_rate
from robust_adaptive_control.dynamics.resolution import MAX_RATE_STEP
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams
from robust_adaptive_control.scenarios import get_scenario

ARM = get_scenario('arm_default').real


def test_a_single_link_rate_is_friction_over_its_inertia_about_the_joint():
    link = planar_arm.PlanarArmParams(lengths=(0.5,), com=(0.25,), masses=(1.0,),
                                      inertias=(0.02,), passive=(False,), friction=(3.0,))
    assert fastest_arm_rate(link) == pytest.approx(3.0 / (0.02 + 1.0 * 0.25 ** 2))
    assert fastest_arm_rate(ARM) == 0.0


def test_the_arm_rate_is_the_fastest_mode_over_the_configurations():
    arm = replace(ARM, friction=(0.5, 0.5, 0.5))
    rate = fastest_arm_rate(arm)
    # Oracle: generalised eigenvalues of (F, M(q)) by scipy at random configurations never
    # exceed the grid maximum by more than the grid's resolution, and reach close to it.
    from scipy.linalg import eigh
    rng = np.random.default_rng(3)
    found = max(eigh(np.diag(arm.friction), planar_arm.mass_matrix(
        arm, np.concatenate([[0.0], rng.uniform(-math.pi, math.pi, 2)])),
        eigvals_only=True)[-1] for _ in range(400))
    assert 0.9 * rate <= found <= 1.02 * rate


def test_the_joint_rate_is_the_largest_root_of_its_own_dynamics():
    joint = SpaceJointParams()
    damping = joint.alpha1 + joint.beta * joint.f_v
    roots = np.roots([1.0, damping, joint.alpha0])
    assert fastest_joint_rate(joint) == pytest.approx(max(abs(roots)))
    assert fastest_joint_rate(joint) == pytest.approx(112.7, abs=0.01)


def test_a_rate_beyond_the_bound_is_refused_with_what_to_change():
    check_resolution(1000.0, 1e-3, 'x')  # exactly at the bound
    with pytest.raises(ValueError, match=r'dt \* rate = 1.5 > 1.*at most 1000 1/s.*at least '
                                         r'1500 Hz'):
        check_resolution(1500.0, 1e-3, 'x')


def test_plants_refuse_what_they_cannot_integrate_and_accept_it_at_a_finer_step():
    stiff = replace(SpaceJointParams(), f_v=20.0)   # 1401 1/s
    with pytest.raises(ValueError, match='the joint with this damping'):
        JointPlant(stiff, dt=1e-3)
    JointPlant(stiff, dt=5e-4)
    sticky = replace(ARM, friction=(0.0, 0.0, 30.0))
    with pytest.raises(ValueError, match='the arm with this friction'):
        ArmPlant(sticky, (0.0, 1.0, 1.0), dt=1e-3)
    ArmPlant(sticky, (0.0, 1.0, 1.0), dt=1e-3 * MAX_RATE_STEP / (fastest_arm_rate(sticky) * 1e-3))


def test_the_refused_plant_would_indeed_be_integrated_wrongly():
    # What the bound protects: at dt * rate = 3 the RK4 step of the free joint diverges (its
    # exact solution decays), at 0.5 it follows the exact decay closely.
    for f_v, bad in ((42.0, True), (7.0, False)):
        joint = SpaceJointParams(alpha0=0.0, alpha1=0.0, beta=70.0, f_v=f_v, f_c=0.0)
        rate = fastest_joint_rate(joint)
        th, w = 0.0, 1.0
        for _ in range(50):
            th, w = space_joint.rk4_step(joint, th, w, 0.0, 0.0, 1e-3)
        exact = math.exp(-rate * 0.05)
        assert (abs(w) > 1.0) == bad and (bad or abs(w - exact) < 0.01)
