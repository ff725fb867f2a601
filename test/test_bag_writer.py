"""
Tests of recording.bag_writer: bags with real CDR bytes, read back by readers we did not write.

Oracles: ``mcap`` + ``mcap_ros2.decoder.DecoderFactory`` and ``rosbags.highlevel.AnyReader``
and the rosbag2 metadata layout (docs/recording.md).
"""

import os
import subprocess
import sys
import textwrap
import threading

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
from rclpy.serialization import serialize_message
from robust_adaptive_control.recording import schema
from robust_adaptive_control.recording.bag_reader import message_counts
from robust_adaptive_control.recording.bag_writer import BackgroundBagWriter
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.bag_writer import dump_yaml
from robust_adaptive_control.recording.bag_writer import INFINITE_DURATION_NS
from robust_adaptive_control.recording.bag_writer import qos_to_v9
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.errors import MessageDefinitionError
from robust_adaptive_control.recording.recover import recover_bag
from rosbags.highlevel import AnyReader
from std_msgs.msg import Float64MultiArray
from support.bags import joint_state
from support.bags import N
from support.bags import REMOTE_QOS
from support.bags import state
from support.bags import T0
from support.bags import TOPICS
from support.bags import write_demo_bag
import yaml

INF = {'sec': 9223372036, 'nsec': 854775807}


def _by_topic(items):
    out = {}
    for topic, value in items:
        out.setdefault(topic, []).append(value)
    return out


def _check_values(by_topic):
    assert [m.position[0] for m in by_topic['/joint_states']] == pytest.approx(
        [0.1 * i for i in range(N)])
    assert [list(m.velocity) for m in by_topic['/joint_states']][7] == [1.0, 2.0, 7.0]
    assert by_topic['/joint_states'][5].header.stamp.nanosec == 35
    assert by_topic['/joint_states'][5].header.frame_id == 'base'
    assert [list(m.data) for m in by_topic['/controller/state']] == [
        [float(i), 2.0 * i, -3.5] for i in range(N)]
    assert [m.clock.nanosec for m in by_topic['/clock']][:3] == [0, 1_000_000, 2_000_000]


@pytest.mark.parametrize('compression', ['none', 'zstd', 'lz4'])
def test_mcap_ros2_reads_every_message(tmp_path, compression):
    bag = tmp_path / 'bag'
    write_demo_bag(bag, compression)
    with open(bag / 'bag_0.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        items = [(d.channel.topic, d.decoded_message) for d in reader.iter_decoded_messages()]
        times = [d.message.log_time for d in reader.iter_decoded_messages()]
    by_topic = _by_topic(items)
    assert {t: len(v) for t, v in by_topic.items()} == dict.fromkeys(TOPICS, N)
    assert times == sorted(times)
    _check_values(by_topic)


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_rosbags_reads_every_message_types_and_qos(tmp_path, compression):
    bag = tmp_path / 'bag'
    write_demo_bag(bag, compression)
    with AnyReader([bag]) as reader:
        connections = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in connections.items()} == TOPICS
        assert {t: c.msgcount for t, c in connections.items()} == dict.fromkeys(TOPICS, N)
        assert connections['/joint_states'].digest == schema.type_hash(TOPICS['/joint_states'])
        assert len(connections['/controller/state'].ext.offered_qos_profiles) == 2
        assert connections['/clock'].ext.offered_qos_profiles == []
        items = [(c.topic, reader.deserialize(raw, c.msgtype))
                 for c, _, raw in reader.messages()]
    by_topic = _by_topic(items)
    assert {t: len(v) for t, v in by_topic.items()} == dict.fromkeys(TOPICS, N)
    _check_values(by_topic)


def test_metadata_yaml_has_every_v9_key(tmp_path):
    bag = tmp_path / 'run_1'
    write_demo_bag(bag)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    last = T0 + (N - 1) * 1_000_000 + 10_000
    assert info['starting_time'] == {'nanoseconds_since_epoch': T0}
    assert info['duration'] == {'nanoseconds': last - T0}
    assert info['message_count'] == 3 * N
    assert info['relative_file_paths'] == ['run_1_0.mcap']
    assert info['files'] == [{'path': 'run_1_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': T0},
                              'duration': {'nanoseconds': last - T0}, 'message_count': 3 * N}]
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['custom_data'] is None and info['ros_distro'] == 'jazzy'
    first = info['topics_with_message_count'][0]
    assert first['message_count'] == N
    assert first['topic_metadata'] == {
        'name': '/joint_states', 'type': 'sensor_msgs/msg/JointState',
        'serialization_format': 'cdr',
        'offered_qos_profiles': [{
            'history': 'unknown', 'depth': 0, 'reliability': 'reliable',
            'durability': 'volatile', 'deadline': INF, 'lifespan': INF,
            'liveliness': 'automatic', 'liveliness_lease_duration': INF,
            'avoid_ros_namespace_conventions': False}],
        'type_description_hash': schema.type_hash('sensor_msgs/msg/JointState')}


def test_mcap_records_match_rosbag2(tmp_path):
    bag = tmp_path / 'bag'
    write_demo_bag(bag)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    with open(bag / 'bag_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
    assert sorted(summary.schemas) == [1, 2, 3] and sorted(summary.channels) == [1, 2, 3]
    joint = summary.channels[1]
    assert joint.message_encoding == 'cdr'
    assert set(joint.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
    qos_text = joint.metadata['offered_qos_profiles']
    assert qos_text.startswith('- history: unknown\n  depth: 0\n') and not qos_text.endswith('\n')
    assert yaml.safe_load(qos_text) == (
        info['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles'])
    assert summary.channels[3].metadata['offered_qos_profiles'] == '[]'
    assert summary.schemas[joint.schema_id].encoding == 'ros2msg'
    assert summary.schemas[joint.schema_id].data == (
        schema.message_definition('sensor_msgs/msg/JointState').encode())
    # rosbag2 writes the record at open and at close; readers take the last.
    assert len(records) == 2
    assert yaml.safe_load(records[-1].metadata['serialized_metadata']) == info
    assert summary.statistics.channel_message_counts == {1: N, 2: N, 3: N}


def test_qos_to_v9_forms():
    # rmw integers (history 1 keep_last, reliability 2 best_effort, durability 1 transient_local)
    out = qos_to_v9({'history': 1, 'depth': 5, 'reliability': 2, 'durability': 1,
                     'deadline': 1_500_000_000, 'liveliness': 3})
    assert out == {'history': 'keep_last', 'depth': 5, 'reliability': 'best_effort',
                   'durability': 'transient_local', 'deadline': {'sec': 1, 'nsec': 500_000_000},
                   'lifespan': {'sec': 0, 'nsec': 0}, 'liveliness': 'manual_by_topic',
                   'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
                   'avoid_ros_namespace_conventions': False}
    assert qos_to_v9({'history': 'KEEP_ALL', 'lifespan': {'sec': 2, 'nsec': 3}})['lifespan'] == {
        'sec': 2, 'nsec': 3}
    assert qos_to_v9({'deadline': INFINITE_DURATION_NS})['deadline'] == INF
    assert qos_to_v9({'reliability': 99})['reliability'] == 'unknown'


@pytest.mark.parametrize('profile', [{'history': 'sometimes'}, {'deadline': -1},
                                     {'deadline': 0.5}, {'colour': 'red'}])
def test_qos_to_v9_rejects(profile):
    with pytest.raises(BagError):
        qos_to_v9(profile)


def test_dump_yaml_is_block_style_without_trailing_newline():
    assert dump_yaml([{'a': 1, 'b': {'c': 'x'}}]) == '- a: 1\n  b:\n    c: x'
    assert dump_yaml([]) == '[]'


def test_existing_or_unwritable_path_fails_at_open(tmp_path):
    (tmp_path / 'taken').mkdir()
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'taken')
    (tmp_path / 'plain_file').write_text('x')
    with pytest.raises(BagError, match='cannot create bag folder'):
        BagWriter(tmp_path / 'plain_file' / 'bag')
    with pytest.raises(BagError, match='compression'):
        BagWriter(tmp_path / 'c', compression='gzip')
    with pytest.raises(BagError, match='chunk_size'):
        BagWriter(tmp_path / 'd', chunk_size=0)


def test_write_refusals_keep_the_bag_valid(tmp_path):
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.add_topic('/s', 'std_msgs/msg/Float64MultiArray')
        data = serialize_message(state(1))
        with pytest.raises(BagError, match='not registered'):
            writer.write('/unknown', data, T0)
        with pytest.raises(BagError, match='invalid message'):
            writer.write('/s', data, -1)
        with pytest.raises(BagError, match='invalid message'):
            writer.write('/s', data, 1.5)
        with pytest.raises(BagError, match='invalid message'):
            writer.write('/s', 'text', T0)
        with pytest.raises(BagError, match='registered already'):
            writer.add_topic('/s', 'std_msgs/msg/Float64MultiArray')
        with pytest.raises(MessageDefinitionError):
            writer.add_topic('/x', 'nope_msgs/msg/Nothing')
        writer.write('/s', data, T0)
        assert writer.message_counts == {'/s': 1}
    assert not writer.is_open
    with pytest.raises(BagError, match='closed'):
        writer.write('/s', data, T0)
    writer.close()
    with AnyReader([bag]) as reader:
        assert [c.msgcount for c in reader.connections] == [1]
        assert len(list(reader.messages())) == 1


def test_flush_puts_complete_chunks_on_disk(tmp_path):
    writer = BagWriter(tmp_path / 'bag', chunk_size=1 << 20)
    writer.add_topic('/s', 'std_msgs/msg/Float64MultiArray')
    for i in range(10):
        writer.write('/s', serialize_message(state(i)), T0 + i)
    before = writer.mcap_path.stat().st_size
    writer.flush()
    after = writer.mcap_path.stat().st_size
    writer.close()
    # a 1 MiB chunk stays in memory until flush() closes it
    assert after > before + 10 * 40


def _flushed_bag(path, chunks, per_chunk=30):
    writer = BagWriter(path, compression='zstd')
    for name in TOPICS_11:
        writer.add_topic(name, 'std_msgs/msg/Float64MultiArray')
    data = serialize_message(state(1))
    stamp = T0
    for _ in range(chunks):
        for name in TOPICS_11:
            for _ in range(per_chunk):
                stamp += 1000
                writer.write(name, data, stamp)
        writer.flush()
    return writer


TOPICS_11 = [f'/t{i}' for i in range(11)]


def test_chunk_indexes_stay_on_disk_and_the_summary_indexes_every_chunk(tmp_path):
    # The recorder closes a chunk every 0.1 s: the writer's memory must not grow per chunk
    # (mcap keeps about 1.3 KB of objects per chunk index for the summary, 13 KB/s here).
    import gc
    import tracemalloc
    writer = _flushed_bag(tmp_path / 'warm', 50)
    tracemalloc.start()
    try:
        gc.collect()
        before = tracemalloc.take_snapshot()
        for _ in range(1000):
            for name in TOPICS_11:
                writer.write(name, serialize_message(state(2)), T0 + 10**9)
            writer.flush()
        gc.collect()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    growth = sum(s.size_diff for s in after.compare_to(before, 'filename'))
    assert growth < 100 * 1000, f'{growth / 1000:.0f} B per chunk'
    writer.close()
    # The summary written from the file has every chunk's index, with valid offsets: an
    # indexed reader finds every message through them.
    bag = tmp_path / 'bag'
    _flushed_bag(bag, 40).close()
    with open(bag / 'bag_0.mcap', 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert len(summary.chunk_indexes) == 40 == summary.statistics.chunk_count
        assert sum(1 for _ in reader.iter_messages()) == 40 * 11 * 30
    assert message_counts(bag) == dict.fromkeys(TOPICS_11, 40 * 30)
    # and no temporary file is left in the bag folder
    assert sorted(p.name for p in bag.iterdir()) == ['bag_0.mcap', 'metadata.yaml']


DATA16 = serialize_message(Float64MultiArray(data=[1.0] * 16)).hex()
DISK_FULL_SCRIPT = textwrap.dedent("""
    import resource, signal, sys, time
    from robust_adaptive_control.recording.bag_writer import BagWriter
    from robust_adaptive_control.recording.errors import BagError
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    writer = BagWriter(sys.argv[1], chunk_size=8192)
    writer.add_topic('/s', 'std_msgs/msg/Float64MultiArray')
    # from here on, the file may not grow past 64 KiB: writes fail like on a full disk
    resource.setrlimit(resource.RLIMIT_FSIZE, (65536, 65536))
    data = bytes.fromhex(sys.argv[2])  # a serialized Float64MultiArray (no rclpy needed here)
    try:
        for i in range(100000):
            writer.write('/s', data, 1_000_000_000 + i)
    except BagError as err:
        print('written', writer.message_counts['/s'])
        print(err)
        sys.exit(0)
    sys.exit('no error raised')
""")


def test_disk_full_raises_a_clear_bag_error_and_keeps_what_was_written(tmp_path):
    bag = tmp_path / 'bag'
    result = subprocess.run([sys.executable, '-c', DISK_FULL_SCRIPT, str(bag), DATA16],
                            capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert result.returncode == 0, result.stderr
    written_line, message = result.stdout.splitlines()[:2]
    written = int(written_line.split()[1])
    assert 'failed' in message and 'recover_bag' in message and str(bag) in message
    assert written > 100
    counts = message_counts(recover_bag(bag))
    # Only the chunk open at the error (8 KiB, about 80 messages here) can be lost.
    assert written - 200 <= counts['/s'] <= written


def test_background_writer_writes_in_its_own_thread(tmp_path, monkeypatch):

    threads = set()
    original = BagWriter.write

    def spy(self, *args):
        threads.add(threading.current_thread().name)
        original(self, *args)

    monkeypatch.setattr(BagWriter, 'write', spy)
    bag = tmp_path / 'bag'
    with BackgroundBagWriter(BagWriter(bag), flush_period=0.01) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState', [REMOTE_QOS])
        for i in range(N):
            writer.write('/joint_states', serialize_message(joint_state(i)), T0 + i)
        with pytest.raises(BagError, match='not registered'):
            writer.write('/other', b'', T0)
        with pytest.raises(BagError, match='invalid message'):
            writer.write('/joint_states', b'', -5)
    assert threads == {'bag_writer'}
    assert writer.message_counts == {'/joint_states': N} and writer.dropped == 0
    with pytest.raises(BagError, match='closed'):
        writer.write('/joint_states', b'', T0)
    writer.close()
    with AnyReader([bag]) as reader:
        positions = [reader.deserialize(raw, c.msgtype).position[0]
                     for c, _, raw in reader.messages()]
    assert positions == pytest.approx([0.1 * i for i in range(N)])


def test_background_writer_counts_what_a_full_queue_refuses(tmp_path):
    writer = BackgroundBagWriter(BagWriter(tmp_path / 'bag'), max_queue=0)
    writer.add_topic('/s', 'std_msgs/msg/Float64MultiArray')
    for i in range(5):
        writer.write('/s', serialize_message(state(i)), T0 + i)
    writer.close()
    assert writer.dropped == 5 and writer.message_counts == {'/s': 0}


BACKGROUND_DISK_FULL_SCRIPT = DISK_FULL_SCRIPT.replace(
    'writer = BagWriter(sys.argv[1], chunk_size=8192)',
    'from robust_adaptive_control.recording.bag_writer import BackgroundBagWriter\n'
    'writer = BackgroundBagWriter(BagWriter(sys.argv[1], chunk_size=8192), flush_period=0.01)',
).replace("        writer.write('/s', data, 1_000_000_000 + i)",
          "        writer.write('/s', data, 1_000_000_000 + i)\n"
          "        if i % 100 == 0:\n"
          "            time.sleep(0.01)\n"
          # On a loaded machine the writing thread may not have reached the limit while the
          # loop ran: then close() (the caller too) hands the error over.
          "    writer.close()")
assert 'time.sleep(0.01)' in BACKGROUND_DISK_FULL_SCRIPT and 'writer.close()' in (
    BACKGROUND_DISK_FULL_SCRIPT), 'the script edit no longer matches DISK_FULL_SCRIPT'


def test_background_writer_hands_a_disk_full_error_to_the_caller(tmp_path):
    bag = tmp_path / 'bag'
    result = subprocess.run([sys.executable, '-c', BACKGROUND_DISK_FULL_SCRIPT, str(bag),
                             DATA16],
                            capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert result.returncode == 0, result.stderr
    written = int(result.stdout.splitlines()[0].split()[1])
    assert 'recover_bag' in result.stdout
    counts = message_counts(recover_bag(bag))
    assert 0 < counts['/s'] <= written
