"""Tests of the view's scene frames (viewing/scene.py), against a numpy oracle."""

import math

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.planning.kinematics import forward_kinematics_batch
from robust_adaptive_control.planning.kinematics import joint_positions
from robust_adaptive_control.viewing.scene import arm_frame
from robust_adaptive_control.viewing.scene import circle_points
from robust_adaptive_control.viewing.scene import joint_frame
from robust_adaptive_control.viewing.scene import JOINT_LINK_LENGTH
from robust_adaptive_control.viewing.scene import path_from_lines
from robust_adaptive_control.viewing.scene import TipTrace

ARM = default_arm()
NAMES = ('joint1', 'joint2', 'joint3')
angles = st.floats(-10.0, 10.0, allow_nan=False)


def oracle(lengths, q):
    """Return base, joints and tip: cumulative sums of l_i e(q_1 + ... + q_i) (numpy)."""
    th = np.cumsum(q)
    steps = np.asarray(lengths)[:, None] * np.stack([np.cos(th), np.sin(th)], axis=1)
    return np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])


@given(st.lists(angles, min_size=3, max_size=3))
def test_joint_positions_equal_the_oracle_and_the_tip_the_batch_kinematics(q):
    points = np.array(joint_positions(ARM.lengths, q))
    np.testing.assert_allclose(points, oracle(ARM.lengths, q), rtol=0, atol=1e-12)
    np.testing.assert_allclose(points[-1], forward_kinematics_batch(ARM, q), rtol=0,
                               atol=1e-12)


def test_joint_positions_refuse_a_size_mismatch():
    with pytest.raises(ValueError, match='2 joint angles for an arm of 3 links'):
        joint_positions(ARM.lengths, (0.0, 1.0))


def test_arm_frame_marks_passive_and_failed_joints():
    frame = arm_frame(5, ARM.lengths, (0.1, 0.2, 0.3), NAMES, ARM.passive, failed=(1, 1))
    assert frame.passive == (2,) and frame.failed == (1,)
    assert frame.model == 'arm' and frame.stamp_ns == 5 and len(frame.points) == 4
    assert frame.tip == frame.points[-1]


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'q': (0.0, math.nan, 0.0)}, 'joint angles must be finite'),
    ({'failed': (3,)}, r'failed joint indices \[3\]'),
    ({'joint_names': ('a', 'b')}, 'needs 3 joint names'),
])
def test_arm_frame_refuses_bad_input(kwargs, match):
    args = {'q': (0.0, 0.0, 0.0), 'joint_names': NAMES, **kwargs}
    failed = args.pop('failed', ())
    with pytest.raises(ValueError, match=match):
        arm_frame(0, ARM.lengths, args['q'], args['joint_names'], ARM.passive, failed=failed)


def test_joint_frame_draws_the_joint_and_the_model():
    frame = joint_frame(0, 0.7, 'joint1', 0.5)
    assert frame.points[1] == pytest.approx(
        (JOINT_LINK_LENGTH * math.cos(0.7), JOINT_LINK_LENGTH * math.sin(0.7)), abs=1e-15)
    assert frame.model_points[1] == pytest.approx(
        (JOINT_LINK_LENGTH * math.cos(0.5), JOINT_LINK_LENGTH * math.sin(0.5)), abs=1e-15)
    assert joint_frame(0, 0.7, 'joint1', math.nan).model_points == ()
    assert joint_frame(0, 0.7, 'joint1').model_points == ()
    with pytest.raises(ValueError, match='finite'):
        joint_frame(0, math.inf, 'joint1')


def test_circle_points_close_the_line():
    points = circle_points((0.1, -0.2), 0.3, 12)
    assert len(points) == 13 and points[0] == points[-1]
    assert [math.hypot(x - 0.1, y + 0.2) for x, y in points] == pytest.approx([0.3] * 13)
    with pytest.raises(ValueError, match='at least 3'):
        circle_points((0, 0), 1.0, 2)


def test_path_from_lines_reads_the_trajectory_markers():
    rim = [(0.4 * math.cos(a), 0.4 * math.sin(a)) for a in np.linspace(0, 6, 30)]
    path = path_from_lines([('path', [(0.0, 0.2), (0.2, 0.0)], (0.1, 0.8, 0.2, 1.0)),
                            ('nonsingular_boundary', rim, (1.0, 0.6, 0.0, 1.0))])
    assert path.circle == ((0.0, 0.2), (0.2, 0.0)) and path.accepted
    assert path.disc_radius == pytest.approx(0.4, abs=1e-15)
    refused = path_from_lines([('path', [(0.0, 0.2)], (0.9, 0.1, 0.1, 1.0))])
    assert not refused.accepted and refused.disc_radius is None
    assert path_from_lines([]).circle == ()


def test_tip_trace_keeps_its_span_and_restarts_on_a_reset():
    trace = TipTrace(0.01)  # 10 ms
    for k in range(30):
        trace.add(k * 1_000_000, (k, 0.0))
    assert [p[0] for p in trace.points()] == list(range(19, 30))
    trace.add(29 * 1_000_000, (99, 0.0))  # the same stamp again: kept once
    assert len(trace.points()) == 11
    trace.add(0, (0.5, 0.5))  # time went back: the simulator was reset
    assert trace.points() == ((0.5, 0.5),)
    with pytest.raises(ValueError, match='> 0'):
        TipTrace(0.0)
