"""Tests of nodes/conversions.py: exact time conversions and in-place message updates."""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from hypothesis import given
from hypothesis import strategies as st
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from robust_adaptive_control.nodes import conversions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

MAX_NS = (2 ** 31 - 1) * conversions.NS_PER_S + conversions.NS_PER_S - 1  # int32 seconds


@given(st.integers(min_value=0, max_value=MAX_NS))
def test_ns_round_trip_is_exact(ns):
    stamp = conversions.ns_to_time(ns)
    assert conversions.time_to_ns(stamp) == ns
    assert 0 <= stamp.nanosec < conversions.NS_PER_S


def test_ns_to_time_splits_and_updates_in_place():
    stamp = Time()
    out = conversions.ns_to_time(5_000_000_123, stamp)
    assert out is stamp
    assert (stamp.sec, stamp.nanosec) == (5, 123)
    with pytest.raises(ValueError, match='negative'):
        conversions.ns_to_time(-1)


def test_seconds_conversions():
    # 1 ms steps: k dt in ns is exactly k * 10^6 for every k a run reaches.
    assert conversions.seconds_to_ns(1e-3) == 1_000_000
    assert conversions.seconds_to_ns(4321 * 1e-3) == 4_321_000_000
    assert conversions.seconds_to_ns(1.5e-9) == 2  # nearest, ties to even
    stamp = conversions.seconds_to_time(2.25)
    assert (stamp.sec, stamp.nanosec) == (2, 250_000_000)
    assert conversions.time_to_seconds(stamp) == 2.25
    with pytest.raises(ValueError, match='finite'):
        conversions.seconds_to_ns(math.nan)


def test_joint_state_is_filled_in_place():
    msg = conversions.joint_state_message(['a', 'b', 'c'])
    buffers = (msg.position, msg.velocity, msg.effort, msg.header.stamp)
    out = conversions.fill_joint_state(msg, 1_002_000_000, (0.1, -0.2, 0.3), (1.0, 2.0, 3.0),
                                       (4.0, 5.0, 0.0))
    assert out is msg
    assert all(a is b for a, b in zip(buffers, (msg.position, msg.velocity, msg.effort,
                                                msg.header.stamp), strict=True))
    stamp, q, qd, tau = conversions.joint_state_values(msg)
    assert stamp == 1_002_000_000
    assert (q, qd, tau) == ((0.1, -0.2, 0.3), (1.0, 2.0, 3.0), (4.0, 5.0, 0.0))
    assert msg.name == ['a', 'b', 'c']
    with pytest.raises(ValueError, match='velocity needs 3 values'):
        conversions.fill_joint_state(msg, 0, (0.0,) * 3, (0.0,) * 2, (0.0,) * 3)


def test_joint_state_survives_serialization():
    msg = conversions.fill_joint_state(conversions.joint_state_message(['j']), 7, (1.5,),
                                       (-2.5,), (0.25,))
    back = deserialize_message(serialize_message(msg), JointState)
    assert conversions.joint_state_values(back) == (7, (1.5,), (-2.5,), (0.25,))
    assert back.name == ['j']


def test_empty_fields_read_as_empty_tuples():
    assert conversions.joint_state_values(JointState()) == (0, (), (), ())


def test_float64_array():
    msg = conversions.float64_array_message(2)
    data = msg.data
    conversions.fill_float64_array(msg, (1.25, -3.5))
    assert msg.data is data
    assert conversions.float64_array_values(msg) == (1.25, -3.5)
    back = deserialize_message(serialize_message(msg), Float64MultiArray)
    assert conversions.float64_array_values(back) == (1.25, -3.5)
    with pytest.raises(ValueError, match='data needs 2 values'):
        conversions.fill_float64_array(msg, (1.0,))


def test_clock():
    msg = conversions.clock_message()
    inner = msg.clock
    conversions.fill_clock(msg, 3_000_000_001)
    assert msg.clock is inner
    back = deserialize_message(serialize_message(msg), Clock)
    assert conversions.time_to_ns(back.clock) == 3_000_000_001


def test_point_stamped():
    msg = conversions.point_stamped_message('base_link')
    conversions.fill_point_stamped(msg, 12, 0.25, -0.05)
    back = deserialize_message(serialize_message(msg), PointStamped)
    assert back.header.frame_id == 'base_link'
    assert conversions.point_stamped_values(back) == (12, 0.25, -0.05, 0.0)
    conversions.fill_point_stamped(msg, 13, 1, 2, 3)  # integers are accepted as floats
    assert conversions.point_stamped_values(msg) == (13, 1.0, 2.0, 3.0)
