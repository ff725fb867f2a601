"""Tests of the JointTrajectory <-> reference window conversions."""

import math

from builtin_interfaces.msg import Duration
import pytest
from rclpy.serialization import serialize_message
from robust_adaptive_control.nodes.reference_conversions import ARM_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import JOINT_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import serialized_joint_state
from robust_adaptive_control.nodes.reference_conversions import serialized_joint_state_effort
from robust_adaptive_control.nodes.reference_conversions import serialized_trajectory_to_window
from robust_adaptive_control.nodes.reference_conversions import trajectory_to_window
from robust_adaptive_control.nodes.reference_conversions import window_to_trajectory
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.reference_stream import sample_window
from robust_adaptive_control.planning.reference_stream import Window
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from trajectory_msgs.msg import JointTrajectoryPoint


def test_circle_window_round_trip_is_exact():
    params = CircleParams()
    window = sample_window(lambda t: circle_reference(params, t), 2.37, 1.0, 0.01)
    msg = window_to_trajectory(window, ARM_REFERENCE_NAMES, frame_id='base')
    assert msg.header.stamp.sec == 2 and msg.header.stamp.nanosec == 370_000_000
    assert msg.header.frame_id == 'base'
    assert list(msg.joint_names) == ['x', 'y']
    assert len(msg.points) == 101
    last = msg.points[-1].time_from_start
    assert (last.sec, last.nanosec) == (1, 0)
    names, back = trajectory_to_window(msg)
    assert names == ARM_REFERENCE_NAMES
    assert back == window


def test_sine_window_round_trip_at_large_times():
    params = SineParams()
    window = sample_window(lambda t: sine_reference(params, t), 149.99, 0.5, 0.01)
    names, back = trajectory_to_window(window_to_trajectory(window, JOINT_REFERENCE_NAMES))
    assert names == ('r',)
    assert back.times == window.times
    assert back.positions == window.positions
    assert back.accelerations[7] == (sine_reference(params, window.times[7])[2],)


def test_window_with_wrong_point_size_is_refused():
    window = Window([0.0], [(1.0,)], [(0.0,)], [(0.0,)])
    with pytest.raises(ValueError, match=r'positions\[0\] has 1 values for 2 names'):
        window_to_trajectory(window, ARM_REFERENCE_NAMES)
    with pytest.raises(ValueError, match='at least one sample'):
        window_to_trajectory(Window([], [], [], []), JOINT_REFERENCE_NAMES)


def test_messages_missing_fields_are_refused():
    msg = JointTrajectory(joint_names=['x', 'y'])
    msg.points = [JointTrajectoryPoint(positions=[0.0, 0.0], velocities=[0.0, 0.0],
                                       accelerations=[], time_from_start=Duration(sec=0))]
    with pytest.raises(ValueError, match=r'points\[0\].accelerations has 0 values'):
        trajectory_to_window(msg)
    with pytest.raises(ValueError, match='joint_names is empty'):
        trajectory_to_window(JointTrajectory())


@pytest.mark.parametrize('frame_id', ['', 'a', 'base_link', 'abcdefgh'])
@pytest.mark.parametrize('names', [ARM_REFERENCE_NAMES, JOINT_REFERENCE_NAMES, ('a', 'bb', 'ccc')])
def test_serialized_reader_matches_the_message_reader(frame_id, names):
    # Different string lengths move every later field across the 4- and 8-byte alignments.
    n = len(names)

    def ref(t):
        return tuple(t + i for i in range(n)), (1.0,) * n, tuple(-float(i) for i in range(n))

    msg = window_to_trajectory(sample_window(ref, 12.34, 0.2, 0.01), names, frame_id)
    msg.points[2].effort = [0.5] * 3  # a field the reader skips
    assert serialized_trajectory_to_window(serialize_message(msg)) == trajectory_to_window(msg)


def test_serialized_reader_refuses_defects():
    msg = window_to_trajectory(Window([0.0, 0.01], [(1.0, 2.0)] * 2, [(0.0, 0.0)] * 2,
                                      [(0.0, 0.0)] * 2), ARM_REFERENCE_NAMES)
    data = serialize_message(msg)
    with pytest.raises(ValueError, match='malformed JointTrajectory'):
        serialized_trajectory_to_window(data[:150])  # inside the second point
    with pytest.raises(ValueError, match='unsupported encapsulation'):
        serialized_trajectory_to_window(b'\x00\x00' + data[2:])
    msg.points[1].velocities = [0.0]
    with pytest.raises(ValueError, match=r'points\[1\].velocities has 1 values'):
        serialized_trajectory_to_window(serialize_message(msg))
    with pytest.raises(ValueError, match='joint_names is empty'):
        serialized_trajectory_to_window(serialize_message(JointTrajectory()))


@pytest.mark.parametrize('frame_id', ['', 'ab', 'base_link'])
def test_serialized_joint_state_reads_what_was_sent(frame_id):
    msg = JointState(name=['joint1', 'j2', 'third_joint'], position=[0.1, -2.5, math.pi],
                     velocity=[1.5, 0.0], effort=[0.3, 0.0, 0.0])
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345_000_000
    sec, nanosec, names, position, velocity = serialized_joint_state(serialize_message(msg))
    assert (sec, nanosec) == (12, 345_000_000)
    assert names == ('joint1', 'j2', 'third_joint')
    assert position == (0.1, -2.5, math.pi)
    assert velocity == (1.5, 0.0)
    assert serialized_joint_state(serialize_message(JointState())) == (0, 0, (), (), ())


@pytest.mark.parametrize('effort', [[0.3, -0.0, 1e-300], [], [2.0]])
def test_serialized_joint_state_effort_reads_the_efforts(effort):
    msg = JointState(name=['a', 'b', 'c'], position=[0.1, 0.2, 0.3], velocity=[1.0, 2.0, 3.0],
                     effort=effort)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 7
    got = serialized_joint_state_effort(serialize_message(msg))
    assert got == (3, 7, ('a', 'b', 'c'), (0.1, 0.2, 0.3), (1.0, 2.0, 3.0), tuple(effort))
    assert got[:5] == serialized_joint_state(serialize_message(msg))
    with pytest.raises(ValueError, match='malformed JointState'):
        serialized_joint_state_effort(serialize_message(msg)[:-4] if effort else b'\x00\x01\x00')


def test_serialized_joint_state_refuses_other_bytes():
    data = serialize_message(JointState(name=['joint1'], position=[1.0], velocity=[2.0]))
    with pytest.raises(ValueError, match='malformed JointState'):
        serialized_joint_state(data[:30])
    with pytest.raises(ValueError, match='unsupported encapsulation'):
        serialized_joint_state(b'\x00\x00' + data[2:])
