"""Tests of dynamics.guard: effort clamping, the state self-check and its latched fault."""

import math

import pytest
from robust_adaptive_control.dynamics.guard import MAX_INITIAL_ANGLE
from robust_adaptive_control.dynamics.guard import PlantGuard
from robust_adaptive_control.dynamics.guard import PlantLimits
from robust_adaptive_control.dynamics.guard import state_problem
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams

NAMES = ('joint1', 'joint2', 'joint3')
Q0 = (-2.580140987918031, 2.105483561205754, 1.5707963267948966)


def arm_guard(effort=50.0, velocity=50.0):
    plant = ArmPlant(default_arm(), Q0)
    return plant, PlantGuard(PlantLimits.of(3, effort, velocity), plant.actuated, NAMES)


def test_limits_are_checked_per_joint():
    limits = PlantLimits.of(3, [50.0, 40.0, 1.0], 20.0)
    assert limits.effort == (50.0, 40.0, 1.0) and limits.velocity == (20.0,) * 3
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=r'arm.effort limit\[1\] must be a finite number > 0'):
            PlantLimits.of(3, [50.0, bad, 1.0], 20.0, 'arm.')
    with pytest.raises(ValueError, match='needs 3 values, one per joint'):
        PlantLimits.of(3, [1.0, 1.0], 20.0)


def test_initial_states_outside_the_limits_are_refused_with_the_bound():
    limits = PlantLimits.of(3, 50.0, 20.0)
    limits.check_initial(Q0, (0.0, 19.9, -20.0), NAMES)
    with pytest.raises(ValueError, match=r'initial rate of joint1 must be within its velocity '
                                         r'limit \+-20 rad/s \(got 1e\+300 rad/s\)'):
        limits.check_initial(Q0, (1e300, 0.0, 0.0), NAMES)
    with pytest.raises(ValueError, match='initial angle of joint3 must be finite and within'):
        limits.check_initial((0.0, 0.0, math.nan), (0.0,) * 3, NAMES)
    with pytest.raises(ValueError, match=r'\+-6.2832 rad \(got 7.0 rad\)'):
        limits.check_initial((7.0, 0.0, 0.0), (0.0,) * 3, NAMES)
    assert MAX_INITIAL_ANGLE == pytest.approx(2.0 * math.pi)


def test_commands_beyond_the_effort_limit_are_clamped_and_counted():
    plant, guard = arm_guard(effort=[50.0, 30.0, 50.0])
    assert guard.clamp((10.0, -5.0)) == (10.0, -5.0) and guard.clamped == 0
    assert guard.clamp((1e300, -1e6)) == (50.0, -30.0)
    assert guard.clamped == 1
    assert guard.step(plant, (1e300, 1e300)) is None  # clamped: the state stays finite
    assert plant.applied == (50.0, 30.0, 0.0)
    assert all(math.isfinite(v) for v in plant.x) and guard.fault is None


def test_a_runaway_raises_one_latched_fault():
    plant, guard = arm_guard(velocity=2.0)
    reasons = [guard.step(plant, (50.0, 50.0)) for _ in range(200)]
    raised = [r for r in reasons if r is not None]
    assert len(raised) == 1 and 'runs away at' in raised[0]
    assert 'beyond its velocity limit 2 rad/s' in raised[0]
    assert guard.fault == raised[0] and guard.fault_step == reasons.index(raised[0]) + 1
    guard.clear()
    assert guard.fault is None and guard.clamped == 0


def test_a_non_finite_state_is_never_kept():
    plant = JointPlant(SpaceJointParams(), 0.3, 0.0)
    guard = PlantGuard(PlantLimits.of(1, 10.0, 50.0), plant.actuated, ('joint1',))
    plant.x = (0.3, math.inf)  # as if an integration had blown up
    reason = guard.step(plant, (0.0,))
    assert reason is not None and 'joint1' in reason
    assert plant.x == (0.3, 0.0)  # held at the last finite angle, at rest
    assert state_problem(plant.x, 1, (50.0,), ('joint1',)) is None


def test_state_problem_names_the_joint():
    x = (0.0, math.nan, 0.0, 0.0, 0.0, 0.0)
    assert state_problem(x, 3, (50.0,) * 3, NAMES) == 'the angle of joint2 is nan'
    x = (0.0, 0.0, 0.0, 0.0, 0.0, -60.0)
    assert 'joint3 runs away at -60 rad/s' in state_problem(x, 3, (50.0,) * 3, NAMES)
