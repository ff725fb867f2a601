"""Tests of planning.kinematics: the 3-link IK of theory 1.6 and the batch forward kinematics."""

import math

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import forward_kinematics
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.kinematics import forward_kinematics_batch
from robust_adaptive_control.planning.kinematics import initial_configuration
from robust_adaptive_control.planning.kinematics import inverse_kinematics_3link

ARM = default_arm()
UNEVEN = PlanarArmParams(lengths=(0.6, 0.4, 0.3), com=(0.3, 0.15, 0.2), masses=(0.8, 0.5, 0.3),
                         inertias=(0.024, 0.007, 0.002), passive=(False, False, True))
angles = st.floats(-math.pi, math.pi, allow_nan=False, allow_infinity=False)
# |q3| near pi folds links 2 and 3 of the equal-length arm onto joint 2 (L = 0): q2 undefined.
unfolded = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)


def test_initial_configuration_matches_spec():
    # p0 = p_d(0) + (0.05, -0.05) = (0.2, 0) + (0.05, -0.05) (theory 1.6).
    p0 = (0.25, -0.05)
    q0 = initial_configuration(ARM, p0)
    assert_allclose(q0, (-2.58014, 2.10548, 1.57080), atol=1e-5)
    assert q0[2] == math.pi / 2
    assert_allclose(forward_kinematics(ARM, np.array(q0)), p0, rtol=0, atol=1e-12)
    assert_allclose(Arm3(ARM).tip(*q0), p0, rtol=0, atol=1e-12)
    assert all(isinstance(v, float) for v in q0)


def test_elbows_are_mirror_solutions():
    p = (0.3, 0.4)
    up = inverse_kinematics_3link(ARM, p, 0.7, elbow=1)
    down = inverse_kinematics_3link(ARM, p, 0.7, elbow=-1)
    assert not np.allclose(up, down)
    for q in (up, down):
        assert_allclose(forward_kinematics(ARM, np.array(q)), p, atol=1e-12)


@given(angles, angles, unfolded)
def test_ik_inverts_fk(q1, q2, q3):
    for arm in (ARM, UNEVEN):
        p = forward_kinematics(arm, np.array([q1, q2, q3]))
        solutions = [inverse_kinematics_3link(arm, p, q3, elbow) for elbow in (1, -1)]
        for q in solutions:
            assert q[2] == q3
            assert_allclose(forward_kinematics(arm, np.array(q)), p, atol=1e-9)
        # One of the two solutions is the configuration we started from (mod 2 pi).
        wrapped = [np.remainder(np.subtract(q, (q1, q2, q3)) + math.pi, 2 * math.pi) - math.pi
                   for q in solutions]
        assert min(np.abs(w).max() for w in wrapped) < 1e-6


def test_unreachable_point_is_refused_with_reason():
    # With q3 = 0 the folded links make L = 1 m: radii 0.5 .. 1.5 m only.
    with pytest.raises(ValueError, match='out of reach'):
        inverse_kinematics_3link(ARM, (0.2, 0.0), 0.0)
    with pytest.raises(ValueError, match='between 0.5000 m and 1.5000 m'):
        inverse_kinematics_3link(ARM, (1.6, 0.0), 0.0)


def test_reach_limit_solves():
    q = inverse_kinematics_3link(ARM, (1.5, 0.0), 0.0)
    assert_allclose(q, (0.0, 0.0, 0.0), atol=1e-6)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match='fold back'):
        inverse_kinematics_3link(ARM, (0.5, 0.0), math.pi)
    with pytest.raises(ValueError, match='elbow'):
        inverse_kinematics_3link(ARM, (0.5, 0.0), 0.5, elbow=0)
    with pytest.raises(ValueError, match='finite'):
        inverse_kinematics_3link(ARM, (math.nan, 0.0), 0.5)
    two = PlanarArmParams(lengths=(1.0, 1.0), com=(0.5, 0.5), masses=(1.0, 1.0),
                          inertias=(0.1, 0.1), passive=(False, False))
    with pytest.raises(ValueError, match='3-link'):
        inverse_kinematics_3link(two, (0.5, 0.0), 0.5)


def test_forward_kinematics_batch_matches_planar_arm():
    rng = np.random.default_rng(3)
    q = rng.uniform(-math.pi, math.pi, size=(4, 5, 3))
    batch = forward_kinematics_batch(UNEVEN, q)
    assert batch.shape == (4, 5, 2)
    for index in np.ndindex(4, 5):
        assert_allclose(batch[index], forward_kinematics(UNEVEN, q[index]), atol=1e-14)
    with pytest.raises(ValueError, match='shape'):
        forward_kinematics_batch(UNEVEN, np.zeros((4, 2)))
