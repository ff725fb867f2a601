"""Small bags with known content (three topics, N messages each) for the recording tests."""

from pathlib import Path

from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.bag_writer import INFINITE_DURATION_NS
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import Header

T0 = 1_700_000_000_000_000_000  # ns since the epoch


N = 200


REMOTE_QOS = {'history': 'unknown', 'depth': 0, 'reliability': 'reliable',
              'durability': 'volatile', 'deadline': INFINITE_DURATION_NS,
              'lifespan': INFINITE_DURATION_NS, 'liveliness': 'automatic',
              'liveliness_lease_duration': INFINITE_DURATION_NS,
              'avoid_ros_namespace_conventions': False}


TOPICS = {'/joint_states': 'sensor_msgs/msg/JointState',
          '/controller/state': 'std_msgs/msg/Float64MultiArray',
          '/clock': 'rosgraph_msgs/msg/Clock'}


def joint_state(i: int) -> JointState:
    # velocity and effort filled: rosbags rejects Fast-CDR's padding after empty float64 arrays
    return JointState(
        header=Header(stamp=Time(sec=i, nanosec=7 * i), frame_id='base'),
        name=['q1', 'q2', 'q3'], position=[0.1 * i, -0.2 * i, 0.3], velocity=[1.0, 2.0, i],
        effort=[-1.0, 0.5 * i, 0.0])


def state(i: int) -> Float64MultiArray:
    return Float64MultiArray(data=[float(i), 2.0 * i, -3.5])


def clock(i: int) -> Clock:
    return Clock(clock=Time(sec=i // 1000, nanosec=(i % 1000) * 1_000_000))


def write_demo_bag(path: Path, compression: str = 'none', count: int = N,
                   chunk_size: int = 4096) -> None:
    """Three topics, ``count`` messages each, 1 ms apart, the clock topic offset by 10 us."""
    with BagWriter(path, compression=compression, chunk_size=chunk_size) as writer:
        writer.add_topic('/joint_states', TOPICS['/joint_states'], [REMOTE_QOS])
        writer.add_topic('/controller/state', 'std_msgs/Float64MultiArray', [REMOTE_QOS] * 2)
        writer.add_topic('/clock', TOPICS['/clock'], None)
        for i in range(count):
            stamp = T0 + i * 1_000_000
            writer.write('/joint_states', serialize_message(joint_state(i)), stamp, stamp - 5)
            writer.write('/controller/state', serialize_message(state(i)), stamp + 1)
            writer.write('/clock', serialize_message(clock(i)), stamp + 10_000)
