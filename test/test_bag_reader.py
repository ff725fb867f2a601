"""Tests of recording.bag_reader: our bags and a bag written by rosbags, malformed inputs."""

from pathlib import Path
import tempfile

from builtin_interfaces.msg import Time
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from robust_adaptive_control.recording import bag_reader
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.errors import BagError
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import Header
from support.bags import N
from support.bags import T0
from support.bags import write_demo_bag
import yaml


@pytest.fixture
def demo_bag(tmp_path):
    bag = tmp_path / 'demo'
    write_demo_bag(bag, compression='zstd')
    return bag


def test_read_metadata_from_folder_and_from_the_mcap_record(demo_bag):
    from_yaml = bag_reader.read_metadata(demo_bag)
    from_record = bag_reader.read_metadata(demo_bag / 'demo_0.mcap')
    assert from_yaml == from_record
    assert from_yaml['message_count'] == 3 * N


def test_topic_types_and_counts(demo_bag):
    types = {'/joint_states': 'sensor_msgs/msg/JointState',
             '/controller/state': 'std_msgs/msg/Float64MultiArray',
             '/clock': 'rosgraph_msgs/msg/Clock'}
    for bag in (demo_bag, demo_bag / 'demo_0.mcap'):
        assert bag_reader.topic_types(bag) == types
        assert bag_reader.message_counts(bag) == dict.fromkeys(types, N)


def test_iter_raw_gives_log_time_order_and_the_bytes_written(tmp_path):
    bag = tmp_path / 'bag'
    written = []
    with BagWriter(bag, chunk_size=512) as writer:
        writer.add_topic('/a', 'std_msgs/msg/Float64MultiArray')
        writer.add_topic('/b', 'std_msgs/msg/Float64MultiArray')
        # written out of order across topics and chunks: the reader must sort by log time
        for i in range(60):
            stamp = T0 + (59 - i) * 1000 if i % 2 else T0 + i * 1000
            topic = '/a' if i % 3 else '/b'
            data = serialize_message(Float64MultiArray(data=[float(i)]))
            writer.write(topic, data, stamp, stamp + 7)
            written.append((stamp, topic, data))
    messages = list(bag_reader.iter_raw(bag))
    assert [m.log_time_ns for m in messages] == sorted(s for s, _, _ in written)
    assert sorted((m.log_time_ns, m.topic, m.data) for m in messages) == sorted(written)
    assert all(m.publish_time_ns == m.log_time_ns + 7 for m in messages)
    assert {m.type_name for m in messages} == {'std_msgs/msg/Float64MultiArray'}
    only_b = list(bag_reader.iter_raw(bag, topics=['b']))
    assert {m.topic for m in only_b} == {'/b'} and len(only_b) == 20


def test_iter_raw_bytes_deserialize_to_the_messages(demo_bag):
    raw = list(bag_reader.iter_raw(demo_bag, '/joint_states'))
    assert len(raw) == N
    first = deserialize_message(raw[3].data, JointState)
    assert list(first.position) == pytest.approx([0.3, -0.6, 0.3])
    assert raw[3].log_time_ns == T0 + 3_000_000 and raw[3].publish_time_ns == T0 + 2_999_995


def test_iter_decoded(demo_bag):
    decoded = list(bag_reader.iter_decoded(demo_bag, ['/controller/state', 'clock']))
    assert {d.topic for d in decoded} == {'/controller/state', '/clock'}
    states = [d.message.data for d in decoded if d.topic == '/controller/state']
    assert [list(s) for s in states] == [[float(i), 2.0 * i, -3.5] for i in range(N)]


def test_reads_a_bag_written_by_rosbags(tmp_path):
    """A bag we did not write (rosbags' MCAP writer, metadata v9) reads with the same values."""
    store = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / 'from_rosbags'
    msg_type = store.types['std_msgs/msg/Float64MultiArray']
    layout = store.types['std_msgs/msg/MultiArrayLayout']
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/values', msg_type.__msgtype__, typestore=store)
        for i in range(25):
            message = msg_type(layout=layout(dim=[], data_offset=0),
                               data=np.array([float(i), 1.0]))
            writer.write(connection, T0 + i, store.serialize_cdr(message, msg_type.__msgtype__))
    assert bag_reader.message_counts(path) == {'/values': 25}
    values = [list(d.message.data) for d in bag_reader.iter_decoded(path)]
    assert values == [[float(i), 1.0] for i in range(25)]
    raw = [deserialize_message(m.data, Float64MultiArray) for m in bag_reader.iter_raw(path)]
    assert [list(m.data) for m in raw] == values
    assert 'Messages:          25' in bag_reader.bag_info(path)


def test_bag_info_layout(demo_bag):
    text = bag_reader.bag_info(demo_bag)
    lines = text.split('\n')
    assert lines[0] == ''
    assert lines[1] == 'Files:             demo_0.mcap'
    assert lines[2].startswith('Bag size:          ') and lines[2].endswith('KiB')
    assert lines[3:5] == ['Storage id:        mcap', 'ROS Distro:        jazzy']
    # last message: clock of i = N - 1, 10 us after its 1 ms slot
    duration = (N - 1) * 1_000_000 + 10_000
    assert lines[5] == f'Duration:          0.{duration:09d}s'
    assert lines[6].startswith('Start:             ') and lines[6].endswith(
        f'({T0 // 10**9}.{T0 % 10**9:09d})')
    assert lines[8] == f'Messages:          {3 * N}'
    assert lines[9] == ('Topic information: Topic: /joint_states | Type: '
                        f'sensor_msgs/msg/JointState | Count: {N} | Serialization Format: cdr')
    assert lines[10].startswith(' ' * 19 + 'Topic: /controller/state | ')
    assert lines[-2:] == ['Service:           0', 'Service information: ']


def test_not_a_bag(tmp_path):
    with pytest.raises(BagError, match='does not exist'):
        bag_reader.iter_raw(tmp_path / 'missing')
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match='not a bag'):
        bag_reader.message_counts(tmp_path / 'empty_dir')
    text_file = tmp_path / 'notes.mcap'
    text_file.write_text('this is not an MCAP file at all, just some text')
    with pytest.raises(BagError, match='not an MCAP file'):
        bag_reader.iter_raw(text_file)
    with pytest.raises(BagError, match='not an MCAP file'):
        bag_reader.read_metadata(text_file)


def test_truncated_file_points_to_recover_bag(demo_bag):
    mcap = demo_bag / 'demo_0.mcap'
    mcap.write_bytes(mcap.read_bytes()[:-100])
    for call in (bag_reader.iter_raw, bag_reader.message_counts, bag_reader.bag_info,
                 bag_reader.topic_types):
        with pytest.raises(BagError, match='truncated.*recover_bag'):
            call(demo_bag)
    (demo_bag / 'metadata.yaml').unlink()
    with pytest.raises(BagError, match='truncated.*recover_bag'):
        bag_reader.read_metadata(demo_bag)


def test_damaged_chunk_is_a_bag_error(tmp_path):
    bag = tmp_path / 'bag'
    write_demo_bag(bag, compression='zstd')
    mcap = bag / 'bag_0.mcap'
    with open(mcap, 'rb') as stream:
        chunk = make_reader(stream).get_summary().chunk_indexes[3]
    data = bytearray(mcap.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle:middle + 16] = bytes(16)
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError, match='reading .* failed'):
        list(bag_reader.iter_raw(bag))


def test_empty_bag(tmp_path):
    bag = tmp_path / 'empty'
    with BagWriter(bag) as writer:
        writer.add_topic('/a', 'std_msgs/msg/Float64MultiArray')
    assert bag_reader.message_counts(bag) == {'/a': 0}
    assert 'Messages:          0' in bag_reader.bag_info(bag)
    with pytest.raises(BagError, match='empty'):
        bag_reader.iter_raw(bag)
    with pytest.raises(BagError, match='empty'):
        bag_reader.iter_decoded(bag)


def test_missing_topic_lists_what_the_bag_has(demo_bag):
    with pytest.raises(BagError, match=r'/nothing not in bag.*it has: /clock, /controller'):
        bag_reader.iter_raw(demo_bag, ['/joint_states', '/nothing'])


def test_bad_metadata_yaml(demo_bag):
    (demo_bag / 'metadata.yaml').write_text('just: a map\n')
    with pytest.raises(BagError, match='not rosbag2 metadata'):
        bag_reader.read_metadata(demo_bag)
    info = {'rosbag2_bagfile_information': {'storage_identifier': 'sqlite3',
                                            'relative_file_paths': ['x.db3']}}
    (demo_bag / 'metadata.yaml').write_text(yaml.safe_dump(info))
    with pytest.raises(BagError, match='only mcap'):
        bag_reader.iter_raw(demo_bag)


def test_header_values_survive(tmp_path):
    bag = tmp_path / 'bag'
    message = JointState(header=Header(stamp=Time(sec=12, nanosec=345), frame_id='arm'),
                         name=['q'], position=[1.5], velocity=[0.0], effort=[0.0])
    with BagWriter(bag) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        writer.write('/joint_states', serialize_message(message), T0)
    (decoded,) = bag_reader.iter_decoded(bag)
    assert decoded.message.header.stamp.sec == 12 and decoded.message.header.frame_id == 'arm'


MESSAGES = st.lists(st.tuples(st.sampled_from(['/a', '/b', '/c']),
                              st.integers(min_value=0, max_value=2**63),
                              st.binary(max_size=300)), min_size=1, max_size=80)


@given(messages=MESSAGES, compression=st.sampled_from(['none', 'zstd', 'lz4']),
       chunk_size=st.sampled_from([64, 1024, 1 << 20]))
def test_any_sequence_reads_back_sorted_and_complete(messages, compression, chunk_size):
    with tempfile.TemporaryDirectory() as folder:
        bag = Path(folder) / 'bag'
        with BagWriter(bag, compression=compression, chunk_size=chunk_size) as writer:
            for topic in ('/a', '/b', '/c'):
                writer.add_topic(topic, 'std_msgs/msg/Float64MultiArray')
            for topic, stamp, data in messages:
                writer.write(topic, data, stamp)
        read = [(m.topic, m.log_time_ns, m.data) for m in bag_reader.iter_raw(bag)]
        counts = bag_reader.message_counts(bag)
    assert [stamp for _, stamp, _ in read] == sorted(stamp for _, stamp, _ in messages)
    assert sorted(read) == sorted(messages)
    assert counts == {t: sum(1 for m in messages if m[0] == t) for t in ('/a', '/b', '/c')}
