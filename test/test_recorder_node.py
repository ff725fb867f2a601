"""
Tests of the recorder node over real DDS.

In-process wiring first, then the node's main() in a subprocess stopped by SIGTERM (complete
bag) or SIGKILL (recovered bag).
"""

import contextlib
import fcntl
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from builtin_interfaces.msg import Time
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from rclpy.qos import QoSProfile
from robust_adaptive_control.nodes.recorder_config import DEFAULT_TOPICS
from robust_adaptive_control.nodes.recorder_config import TABLE
from robust_adaptive_control.nodes.recorder_node import drain
from robust_adaptive_control.nodes.recorder_node import message_class
from robust_adaptive_control.nodes.recorder_node import RecorderNode
from robust_adaptive_control.recording import bag_reader
from robust_adaptive_control.recording import schema
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.recover import recover_bag
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import Header
from support import processes

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
N = 150
DEPTH = 1000


def joint_state(i: int) -> JointState:
    return JointState(header=Header(stamp=Time(sec=i, nanosec=i)), name=['q1', 'q2'],
                      position=[float(i), -float(i)], velocity=[0.5, 0.5], effort=[1.0, 2.0])


def controller_state(i: int) -> Float64MultiArray:
    return Float64MultiArray(data=[float(i), 0.25])


def overrides(output: Path, **extra) -> list[Parameter]:
    values = {'output': str(output), 'topics': ['joint_states', 'controller/state'],
              'discovery_period': 0.05, 'flush_period': 0.05, **extra}
    return [Parameter(name, value=value) for name, value in values.items()]


class Probe:
    """Publishers of the simulator's and the controller's topics, in the test process."""

    def __init__(self, make_node=None, node: Node | None = None) -> None:
        self.node = node if node is not None else make_node(Node, 'probe')
        # Deeper than all a test publishes: on a loaded machine a reliable writer then still
        # holds every sample the recorder has not acknowledged yet.
        self.joints = self.node.create_publisher(JointState, 'joint_states', DEPTH)
        self.state = self.node.create_publisher(Float64MultiArray, 'controller/state', DEPTH)

    def matched(self) -> bool:
        return self.joints.get_subscription_count() > 0 and self.state.get_subscription_count() > 0

    def publish(self, i: int) -> None:
        self.joints.publish(joint_state(i))
        self.state.publish(controller_state(i))


def settle(executor, seconds: float) -> None:
    """Spin for a while: the first messages right after matching can be lost (measured here)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


def check_bag(bag: Path, count: int) -> None:
    """Both foreign readers see ``count`` messages per topic with the published values."""
    mcap = next(bag.glob('*.mcap'))
    with open(mcap, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = [(d.channel.topic, d.decoded_message) for d in reader.iter_decoded_messages()]
    positions = [m.position[0] for t, m in decoded if t == '/joint_states']
    states = [m.data[0] for t, m in decoded if t == '/controller/state']
    assert positions == [float(i) for i in range(count)]
    assert states == [float(i) for i in range(count)]
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {
            '/joint_states': count, '/controller/state': count}
        values = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in
                  reader.messages()]
    assert [m.position[1] for t, m in values if t == '/joint_states'] == [
        -float(i) for i in range(count)]
    assert [list(m.data) for t, m in values if t == '/controller/state'] == [
        [float(i), 0.25] for i in range(count)]


def test_records_what_is_published(make_node, executor, spin, tmp_path):
    probe = Probe(make_node)
    latched = probe.node.create_publisher(
        Float64MultiArray, 'trajectory/path',
        QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(Float64MultiArray(data=[9.0]))  # before the recorder exists
    recorder = make_node(RecorderNode, parameter_overrides=overrides(
        tmp_path / 'bag', topics=['joint_states', 'controller/state', 'trajectory/path',
                                  'effort_commands']))
    spin(executor, lambda: len(recorder.subscribed_topics) == 3 and probe.matched(),
         message='recorder did not subscribe')
    settle(executor, 0.3)
    for i in range(N):
        probe.publish(i)
        executor.spin_once(timeout_sec=0.001)
    spin(executor, lambda: recorder.message_counts == {
        '/joint_states': N, '/controller/state': N, '/trajectory/path': 1},
        message=f'recorded {recorder.message_counts}')
    assert recorder.close() == {'/joint_states': N, '/controller/state': N,
                                '/trajectory/path': 1}
    assert recorder.close() == recorder.message_counts  # a second close changes nothing
    info = bag_reader.read_metadata(tmp_path / 'bag')
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in info['topics_with_message_count']}
    assert set(topics) == {'/joint_states', '/controller/state', '/trajectory/path'}
    assert topics['/joint_states']['type_description_hash'] == schema.type_hash(
        'sensor_msgs/msg/JointState')
    (offer,) = topics['/trajectory/path']['offered_qos_profiles']
    assert offer['durability'] == 'transient_local' and offer['reliability'] == 'reliable'
    (offer,) = topics['/joint_states']['offered_qos_profiles']
    assert offer['durability'] == 'volatile' and offer['deadline']['sec'] == 9223372036
    path = list(bag_reader.iter_decoded(tmp_path / 'bag', ['/trajectory/path']))
    assert [list(p.message.data) for p in path] == [[9.0]]


def test_bag_readable_by_foreign_readers(make_node, executor, spin, tmp_path):
    probe = Probe(make_node)
    recorder = make_node(RecorderNode, parameter_overrides=overrides(tmp_path / 'bag'))
    spin(executor, lambda: len(recorder.subscribed_topics) == 2 and probe.matched())
    settle(executor, 0.3)
    for i in range(N):
        probe.publish(i)
        executor.spin_once(timeout_sec=0.001)
    spin(executor, lambda: sum(recorder.message_counts.values()) == 2 * N,
         message=f'recorded {recorder.message_counts}')
    recorder.close()
    check_bag(tmp_path / 'bag', N)


def test_parameters_have_descriptors_and_defaults(make_node, tmp_path):
    recorder = make_node(RecorderNode, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag'))])
    for row in TABLE:
        (descriptor,) = recorder.describe_parameters([row.name])
        assert descriptor.read_only and descriptor.description
    assert list(recorder.get_parameter('topics').value) == DEFAULT_TOPICS
    (chunk,) = recorder.describe_parameters(['chunk_size'])
    assert chunk.integer_range[0].from_value == 4096
    assert '(s)' in recorder.describe_parameters(['flush_period'])[0].description
    recorder.close()


def test_yaml_config_loads(make_node, tmp_path):
    recorder = make_node(
        RecorderNode, cli_args=['--ros-args', '--params-file', str(ROOT / 'config' /
                                                                      'recorder.yaml')],
        parameter_overrides=[Parameter('output', value=str(tmp_path / 'bag'))])
    assert list(recorder.get_parameter('topics').value) == DEFAULT_TOPICS
    assert recorder.get_parameter('compression').value == 'zstd'
    assert recorder.get_parameter('chunk_size').value == 786432
    assert recorder.get_parameter('flush_period').value == 0.1
    assert recorder.output == str(tmp_path / 'bag')
    recorder.close()


def test_bad_output_fails_at_start(rclpy_context, tmp_path):
    (tmp_path / 'file').write_text('x')
    with pytest.raises(BagError, match='cannot create bag folder'):
        RecorderNode(context=rclpy_context, parameter_overrides=overrides(
            tmp_path / 'file' / 'bag'))
    (tmp_path / 'taken').mkdir()
    with pytest.raises(BagError, match='exists already'):
        RecorderNode(context=rclpy_context, parameter_overrides=overrides(tmp_path / 'taken'))
    with pytest.raises(BagError, match='compression'):
        RecorderNode(context=rclpy_context, parameter_overrides=overrides(
            tmp_path / 'c', compression='bzip2'))


def test_message_class():
    assert message_class('sensor_msgs/msg/JointState') is JointState
    assert message_class('std_msgs/Float64MultiArray') is Float64MultiArray
    with pytest.raises(BagError, match='not installed'):
        message_class('nope_msgs/msg/Nothing')


# --- the node's main() in a subprocess --------------------------------------------------------

# Sets a file size limit, then becomes the given command: past the limit, writes fail with
# EFBIG like on a full disk (SIGXFSZ ignored so the write returns the error).
LIMITED_EXEC = (
    'import os, resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); '
    'limit = int(sys.argv[1]); resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)); '
    'os.execv(sys.argv[2], sys.argv[2:])')


def start_recorder(output: Path, cwd: Path, flush_period: float = 0.1,
                   file_size_limit: int | None = None) -> subprocess.Popen:
    command = [sys.executable, '-m', 'robust_adaptive_control.nodes.recorder_node', '--ros-args',
               '-p', f'output:={output}', '-p', 'topics:=[joint_states, controller/state]',
               '-p', 'discovery_period:=0.05', '-p', f'flush_period:={flush_period}',
               '-p', 'chunk_size:=8192']
    if file_size_limit is not None:
        command = [sys.executable, '-c', LIMITED_EXEC, str(file_size_limit), *command]
    # the environment carries this run's ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE
    return subprocess.Popen(command, env=dict(os.environ), cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_matched(executor, probe: Probe, process: subprocess.Popen) -> None:
    deadline = time.monotonic() + 20.0
    while not probe.matched():
        assert process.poll() is None, process.communicate()[0]
        assert time.monotonic() < deadline, 'recorder subprocess never subscribed'
        executor.spin_once(timeout_sec=0.02)
    settle(executor, 0.5)


def publish_paced(probe: Probe, first: int, count: int, period: float = 0.002) -> None:
    for i in range(first, first + count):
        probe.publish(i)
        time.sleep(period)


def held_shm_locks(pid: int) -> set[Path]:
    """Fast DDS segment lock files (``/dev/shm/fastrtps_*_el``) the process holds open."""
    held = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('/dev/shm/fastrtps_') and target.endswith('_el'):
            held.add(Path(target))
    return held


def remove_dead_shm(locks: set[Path]) -> None:
    """
    Remove the segments of participants that are gone, given their lock files.

    A segment is removed only when nobody holds its lock any more (or the lock is gone): the
    owner is dead or shut down. Its peers' references keep Fast DDS from doing it itself.
    """
    for lock in locks:
        try:
            fd = os.open(lock, os.O_RDWR)
        except FileNotFoundError:
            fd = None
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
        base = lock.name[:-len('_el')]
        # the segment, its semaphore (port segments have one) and the lock itself
        for path in (lock.with_name(base), lock.with_name(f'sem.{base}_mutex'), lock):
            path.unlink(missing_ok=True)
        if fd is not None:
            os.close(fd)


@contextlib.contextmanager
def private_probe():
    """
    Yield a probe in its own context; remove its shared-memory segments after it shut down.

    A peer killed with SIGKILL never releases its references to this participant's segments,
    so Fast DDS leaves them behind; the locks this participant took identify them exactly.
    """
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    before = held_shm_locks(os.getpid())
    node = Node('probe', context=context)
    own = held_shm_locks(os.getpid()) - before
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield Probe(node=node), executor
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=context)
        remove_dead_shm(own)


def test_drain_takes_every_message_dds_still_holds(make_node, executor, spin, tmp_path):
    # What a stop does first: messages that arrived but were not taken yet (a recorder behind
    # on a busy machine) are written, not dropped with the DDS queue.
    recorder = make_node(RecorderNode, parameter_overrides=overrides(tmp_path / 'bag'))
    probe = Probe(make_node)
    spin(executor, lambda: len(recorder.subscribed_topics) == 2 and probe.matched(),
         message='recorder did not subscribe')
    settle(executor, 0.3)
    held = 300
    for i in range(held):  # nobody spins: they wait in the recorder's readers
        probe.publish(i)
    assert recorder.received == 0
    assert drain(executor, recorder) == 2 * held
    assert recorder.message_counts == {'/joint_states': held, '/controller/state': held}
    # With nothing left, the drain ends after its idle time.
    assert drain(executor, recorder, idle=0.05) == 0
    recorder.close()
    check_bag(tmp_path / 'bag', held)


def test_sigterm_finishes_a_complete_bag(make_node, executor, tmp_path):
    probe = Probe(make_node)
    process = start_recorder(tmp_path / 'bag', tmp_path)
    try:
        wait_matched(executor, probe, process)
        publish_paced(probe, 0, N)
        settle(executor, 0.5)
        process.send_signal(signal.SIGTERM)
        output, _ = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, output
    assert f'recorded {2 * N} messages' in output
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
    info = bag_reader.read_metadata(tmp_path / 'bag')
    assert {t['topic_metadata']['name']: t['message_count']
            for t in info['topics_with_message_count']} == {
        '/joint_states': N, '/controller/state': N}
    check_bag(tmp_path / 'bag', N)


def test_sigkill_then_recover_keeps_all_but_the_last_flush_period(tmp_path):
    with private_probe() as (probe, executor):
        process = start_recorder(tmp_path / 'bag', tmp_path, flush_period=0.1)
        try:
            wait_matched(executor, probe, process)
            publish_paced(probe, 0, N)
            settle(executor, 0.5)  # five flush periods: everything so far is on disk
            publish_paced(probe, N, 50)  # still publishing when the recorder dies
            locks = held_shm_locks(process.pid)
            process.send_signal(signal.SIGKILL)
            process.communicate(timeout=30)
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()
        remove_dead_shm(locks)
    assert process.returncode == -signal.SIGKILL
    assert not (tmp_path / 'bag' / 'metadata.yaml').exists()
    with pytest.raises(BagError, match='recover_bag'):
        bag_reader.iter_raw(tmp_path / 'bag')
    recovered = recover_bag(tmp_path / 'bag')
    counts = bag_reader.message_counts(recovered)
    assert set(counts) == {'/joint_states', '/controller/state'}
    for topic in counts:
        values = [d.message.position[0] if topic == '/joint_states' else d.message.data[0]
                  for d in bag_reader.iter_decoded(recovered, [topic])]
        # a gap-free prefix of what was published, holding at least everything published
        # more than a flush period before the kill
        assert values == [float(i) for i in range(len(values))]
        assert N <= len(values) <= N + 50


def test_unwritable_output_exits_non_zero_with_a_message(tmp_path):
    (tmp_path / 'file').write_text('x')
    process = start_recorder(tmp_path / 'file' / 'bag', tmp_path)
    output, _ = processes.finish(process, 60)
    assert process.returncode == 1
    assert 'could not start: cannot create bag folder' in output
    assert 'Traceback' not in output


@pytest.mark.slow
def test_disk_full_stops_cleanly_with_a_message(make_node, executor, tmp_path):
    probe = Probe(make_node)
    process = start_recorder(tmp_path / 'bag', tmp_path, file_size_limit=96 * 1024)
    try:
        wait_matched(executor, probe, process)
        published = 0
        while process.poll() is None and published < 5000:
            probe.publish(published)
            published += 1
            time.sleep(0.001)
        output, _ = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 1, output
    assert 'recording stopped: writing bag' in output and 'recover_bag' in output
    assert 'Traceback' not in output
    counts = bag_reader.message_counts(recover_bag(tmp_path / 'bag'))
    assert min(counts.values()) > 100
