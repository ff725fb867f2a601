"""Tests of the view builder (viewing/view_builder.py): the newest messages -> a frame."""

import math

import pytest
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.planning.kinematics import joint_positions
from robust_adaptive_control.viewing.view_builder import ViewBuilder
from robust_adaptive_control.viewing.view_builder import ViewSetup

ARM = default_arm()
NAMES = ('joint1', 'joint2', 'joint3')


def arm_builder(trace_time=1.0):
    return ViewBuilder(ViewSetup(model='arm', lengths=ARM.lengths, passive=ARM.passive,
                                 joint_names=NAMES, trace_time=trace_time))


def test_no_frame_before_a_state():
    assert arm_builder().frame() is None


def test_a_frame_of_the_newest_state_with_trace_target_and_failures():
    b = arm_builder()
    for k in range(3):
        b.on_state(k * 1_000_000, NAMES, (0.1 * k, 0.2, 0.3), (0, 0, 0.5), (1.0, 2.0, 0.0))
        frame, record = b.frame()
    b.on_signals(('p_d_x', 'p_d_y', 'e_x', 'e_y'), (0.2, 0.0, 0.0, 0.01))
    b.on_status({'loop_steps': '10', 'loop_missed': '1'}, failed=(1,))
    frame, record = b.frame()
    assert frame.points == joint_positions(ARM.lengths, (0.2, 0.2, 0.3))
    assert frame.failed == (1,) and frame.target == (0.2, 0.0)
    assert len(frame.trace) == 3  # one stamp, added once
    assert record['tip_error'] == 0.01 and record['missed_pct'] == 10.0
    b.on_status({'loop_steps': '20'})  # no failed_joints news: the failures stay
    assert b.frame()[0].failed == (1,)


def test_states_in_another_order_are_reordered_and_bad_ones_refused():
    b = arm_builder()
    b.on_state(0, ('joint3', 'joint1', 'joint2'), (0.3, 0.1, 0.2), (3.0, 1.0, 2.0),
               (0.0, 4.0, 5.0))
    assert b.state == (0, (0.1, 0.2, 0.3), (1.0, 2.0, 3.0), (4.0, 5.0, 0.0))
    with pytest.raises(ValueError, match='do not hold the joints drawn'):
        b.on_state(1, ('a', 'b', 'c'), (0, 0, 0), (), ())
    with pytest.raises(ValueError, match='do not hold the joints drawn'):
        b.on_state(1, ('joint3', 'joint1', 'joint2'), (0.1,), (), ())
    with pytest.raises(ValueError, match='2 positions'):
        b.on_state(1, NAMES, (0.0, 0.0), (), ())
    assert b.state[0] == 0  # the last good state is kept
    b.on_state(2, NAMES, (0.0, math.nan, 0.0), (), ())
    with pytest.raises(ValueError, match='finite'):
        b.frame()


def test_the_joint_model():
    b = ViewBuilder(ViewSetup(model='joint', lengths=(), passive=(), joint_names=('j',),
                              trace_time=1.0))
    b.on_state(5, ('j',), (0.4,), (0.0,), (1.5,))
    b.on_signals(('thm', 'e'), (0.3, 0.1))
    frame, record = b.frame()
    assert frame.model == 'joint' and frame.model_points
    assert record['torque'] == {'j': 1.5} and record['model_angle'] == 0.3


def test_set_up_is_checked():
    with pytest.raises(ValueError, match='model must be one of'):
        ViewSetup(model='crane', lengths=(), passive=(), joint_names=(), trace_time=1.0)
    with pytest.raises(ValueError, match='3 joint names'):
        ViewSetup(model='arm', lengths=ARM.lengths, passive=ARM.passive,
                  joint_names=('a',), trace_time=1.0)


def test_the_trace_time_can_change():
    b = arm_builder()
    b.on_state(0, NAMES, (0, 0, 0), (), ())
    b.frame()
    b.set_trace_time(0.5)
    assert b.setup.trace_time == 0.5 and b.trace.points() == ()
