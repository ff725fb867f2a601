"""Tests of the replay node: a bag written with BagWriter is played to a subscriber over DDS."""

import os
from pathlib import Path
import subprocess
import sys
import threading

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from robust_adaptive_control.nodes.replay_config import TABLE
from robust_adaptive_control.nodes.replay_node import ReplayNode
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.errors import BagError
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.bags import clock
from support.bags import joint_state
from support.bags import REMOTE_QOS
from support.bags import state
from support.bags import T0

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
N = 40
STEP_NS = 2_000_000  # messages 2 ms apart in the bag


def write_bag(path: Path) -> Path:
    with BagWriter(path) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState', [REMOTE_QOS])
        writer.add_topic('/controller/state', 'std_msgs/msg/Float64MultiArray', [REMOTE_QOS])
        writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock', [REMOTE_QOS])
        for i in range(N):
            stamp = T0 + i * STEP_NS
            writer.write('/joint_states', serialize_message(joint_state(i)), stamp)
            writer.write('/controller/state', serialize_message(state(i)), stamp + 1000)
            writer.write('/clock', serialize_message(clock(i)), stamp + 2000)
    return path


class Listener:
    """
    Subscribes to the played topics and keeps what arrives, in order.

    The test executor takes about 2000 messages/s (measured here), so the bags are played
    slower than that: faster, a keep-last reader drops what it cannot take in time.
    """

    def __init__(self, make_node) -> None:
        self.node = make_node(Node, 'listener')
        self.received: dict[str, list] = {'/joint_states': [], '/controller/state': [],
                                          '/clock': []}
        for topic, msg_type in (('/joint_states', JointState),
                                ('/controller/state', Float64MultiArray), ('/clock', Clock)):
            self.node.create_subscription(msg_type, topic, self.received[topic].append, 1000)

    def counts(self) -> dict[str, int]:
        return {topic: len(items) for topic, items in self.received.items()}


def replay_params(bag: Path, **extra) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in {'bag': str(bag), **extra}.items()]


def play_in_thread(replay: ReplayNode, stop: threading.Event | None = None):
    result = {}
    thread = threading.Thread(target=lambda: result.update(count=replay.play(stop)))
    thread.start()
    return thread, result


def wait_for_subscribers(executor, spin, replay: ReplayNode) -> None:
    publishers = list(replay.topic_publishers.values())
    if replay.clock_publisher is not None:
        publishers.append(replay.clock_publisher)
    spin(executor, lambda: all(p.get_subscription_count() > 0 for p in publishers),
         message='replay publishers never matched')


def test_plays_every_message_with_equal_contents_and_a_monotonic_clock(
        make_node, executor, spin, tmp_path):
    listener = Listener(make_node)
    replay = make_node(ReplayNode, parameter_overrides=replay_params(
        write_bag(tmp_path / 'bag'), rate=1.0, publish_clock=True))
    # the bag's own /clock is replaced by the bag-time clock
    assert set(replay.topic_publishers) == {'/joint_states', '/controller/state'}
    wait_for_subscribers(executor, spin, replay)
    thread, result = play_in_thread(replay)
    spin(executor, lambda: listener.counts()['/controller/state'] == N and not thread.is_alive(),
         message=f'received {listener.counts()}')
    thread.join()
    spin(executor, lambda: len(listener.received['/joint_states']) == N)
    assert result['count'] == 2 * N
    joints = listener.received['/joint_states']
    assert [list(m.position) for m in joints] == [list(joint_state(i).position) for i in range(N)]
    assert [m.header.stamp.nanosec for m in joints] == [7 * i for i in range(N)]
    assert [list(m.data) for m in listener.received['/controller/state']] == [
        list(state(i).data) for i in range(N)]
    stamps = [m.clock.sec * 10**9 + m.clock.nanosec for m in listener.received['/clock']]
    assert stamps and stamps == sorted(stamps)
    assert T0 <= stamps[0] and stamps[-1] <= T0 + (N - 1) * STEP_NS + 1000


def test_topic_selection_and_start_offset(make_node, executor, spin, tmp_path):
    listener = Listener(make_node)
    # skip the first 10 slots (10 * 2 ms); the bag's /clock is played as recorded
    replay = make_node(ReplayNode, parameter_overrides=replay_params(
        write_bag(tmp_path / 'bag'), rate=2.0, start_offset=10 * STEP_NS / 1e9,
        topics=['controller/state', '/clock']))
    assert set(replay.topic_publishers) == {'/controller/state', '/clock'}
    wait_for_subscribers(executor, spin, replay)
    thread, result = play_in_thread(replay)
    spin(executor, lambda: not thread.is_alive() and listener.counts() == {
        '/joint_states': 0, '/controller/state': N - 10, '/clock': N - 10},
        message=f'received {listener.counts()}')
    thread.join()
    assert result['count'] == 2 * (N - 10)
    assert [m.data[0] for m in listener.received['/controller/state']] == [
        float(i) for i in range(10, N)]


def test_loop_repeats_until_stopped(make_node, executor, spin, tmp_path):
    listener = Listener(make_node)
    replay = make_node(ReplayNode, parameter_overrides=replay_params(
        write_bag(tmp_path / 'bag'), rate=1.0, loop=True, topics=['/controller/state']))
    wait_for_subscribers(executor, spin, replay)
    stop = threading.Event()
    thread, result = play_in_thread(replay, stop)
    spin(executor, lambda: listener.counts()['/controller/state'] >= 2 * N + 5,
         message=f'received {listener.counts()}')
    stop.set()
    thread.join(timeout=10.0)
    assert not thread.is_alive()
    values = [m.data[0] for m in listener.received['/controller/state']]
    assert values[:2 * N] == [float(i) for i in range(N)] * 2
    assert result['count'] >= 2 * N + 5


def test_bad_bags_are_clear_errors(rclpy_context, tmp_path):
    with pytest.raises(BagError, match='parameter bag is required'):
        ReplayNode(context=rclpy_context)
    with pytest.raises(BagError, match='does not exist'):
        ReplayNode(context=rclpy_context, parameter_overrides=replay_params(tmp_path / 'none'))
    bag = write_bag(tmp_path / 'bag')
    with pytest.raises(BagError, match='/missing not in bag'):
        ReplayNode(context=rclpy_context, parameter_overrides=replay_params(
            bag, topics=['/missing']))
    mcap = bag / 'bag_0.mcap'
    mcap.write_bytes(mcap.read_bytes()[:-50])
    with pytest.raises(BagError, match='recover_bag'):
        ReplayNode(context=rclpy_context, parameter_overrides=replay_params(bag))
    with BagWriter(tmp_path / 'empty') as writer:
        writer.add_topic('/a', 'std_msgs/msg/Float64MultiArray')
    with pytest.raises(BagError, match='empty'):
        ReplayNode(context=rclpy_context, parameter_overrides=replay_params(tmp_path / 'empty'))


def test_parameters_and_yaml(make_node, tmp_path):
    bag = write_bag(tmp_path / 'bag')
    replay = make_node(
        ReplayNode, cli_args=['--ros-args', '--params-file', str(ROOT / 'config' /
                                                                   'replay.yaml')],
        parameter_overrides=replay_params(bag))
    for name in [row.name for row in TABLE] + ['topics']:
        (descriptor,) = replay.describe_parameters([name])
        assert descriptor.read_only and descriptor.description
    assert replay.get_parameter('rate').value == 1.0
    assert replay.get_parameter('publish_clock').value is False
    assert set(replay.topic_publishers) == {'/joint_states', '/controller/state', '/clock'}


def test_main_plays_and_exits(tmp_path):
    bag = write_bag(tmp_path / 'bag')
    command = [sys.executable, '-m', 'robust_adaptive_control.nodes.replay_node', '--ros-args',
               '-p', f'bag:={bag}', '-p', 'rate:=20.0']
    result = subprocess.run(command, capture_output=True, text=True, timeout=60,
                            env=dict(os.environ))
    assert result.returncode == 0, result.stderr
    assert f'played {3 * N} messages' in result.stderr + result.stdout
    command[-3] = f'bag:={tmp_path / "missing"}'
    result = subprocess.run(command, capture_output=True, text=True, timeout=60,
                            env=dict(os.environ))
    assert result.returncode == 1
    assert 'could not start:' in result.stderr and 'Traceback' not in result.stderr
