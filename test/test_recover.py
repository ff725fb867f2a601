"""Tests of recording.recover and the recover_bag command line."""

from io import BytesIO
import os
from pathlib import Path
import random
import subprocess
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
from rclpy.serialization import serialize_message
from robust_adaptive_control.cli import recover_bag as cli
from robust_adaptive_control.recording import bag_reader
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.recover import default_output
from robust_adaptive_control.recording.recover import recover
from robust_adaptive_control.recording.recover import recover_bag
from rosbags.highlevel import AnyReader
from std_msgs.msg import Float64MultiArray
from support.bags import N
from support.bags import REMOTE_QOS
from support.bags import T0
from support.bags import write_demo_bag
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _killed_recording(path: Path, flush_every: int, total: int) -> list[tuple[int, int]]:
    """
    Write ``total`` messages, flushing every ``flush_every``, and never close (a killed recorder).

    :return: (messages written, file size) right after each flush: a cut at that size must give
        back exactly that many messages, since the next chunk is not on disk yet.
    """
    writer = BagWriter(path, compression='zstd')
    writer.add_topic('/s', 'std_msgs/msg/Float64MultiArray', [REMOTE_QOS])
    marks = []
    for i in range(total):
        writer.write('/s', serialize_message(Float64MultiArray(data=[float(i)])), T0 + i * 1000)
        if (i + 1) % flush_every == 0:
            writer.flush()
            marks.append((i + 1, writer.mcap_path.stat().st_size))
    return marks


def _values(bag: Path) -> list[float]:
    return [d.message.data[0] for d in bag_reader.iter_decoded(bag)]


def test_recovers_exactly_the_flushed_messages(tmp_path):
    marks = _killed_recording(tmp_path / 'killed', flush_every=50, total=420)
    data = (tmp_path / 'killed' / 'killed_0.mcap').read_bytes()
    assert len(data) == marks[-1][1]  # the unflushed last 20 messages never reached the file
    for k, (count, size) in enumerate(marks):
        for extra in (0, 7):  # a cut exactly after a chunk, and one inside the next chunk
            folder = tmp_path / f'cut_{k}_{extra}'
            folder.mkdir()
            (folder / f'cut_{k}_{extra}_0.mcap').write_bytes(data[:size + extra])
            recovered = recover_bag(folder)
            assert _values(recovered) == [float(i) for i in range(count)]


def test_recovered_bag_reads_in_both_readers_with_metadata(tmp_path):
    bag = tmp_path / 'demo'
    write_demo_bag(bag, compression='zstd', chunk_size=2048)
    mcap = bag / 'demo_0.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) * 3 // 5])
    (bag / 'metadata.yaml').unlink()
    recovered = recover_bag(mcap)
    assert recovered == tmp_path / 'demo_recovered'
    counts = bag_reader.message_counts(recovered)
    assert set(counts) == {'/joint_states', '/controller/state', '/clock'}
    assert 0 < min(counts.values()) and max(counts.values()) < N
    info = bag_reader.read_metadata(recovered)
    assert info['message_count'] == sum(counts.values())
    qos = info['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles']
    assert qos[0]['history'] == 'unknown' and qos[0]['reliability'] == 'reliable'
    with open(recovered / 'demo_recovered_0.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
    assert len(decoded) == sum(counts.values())
    with AnyReader([recovered]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == counts
        states = [list(reader.deserialize(raw, c.msgtype).data)
                  for c, _, raw in reader.messages() if c.topic == '/controller/state']
    assert states == [[float(i), 2.0 * i, -3.5] for i in range(len(states))]


def test_intact_bag_is_copied_whole(tmp_path):
    bag = tmp_path / 'whole'
    write_demo_bag(bag)
    out = recover_bag(bag, tmp_path / 'copy')
    assert bag_reader.message_counts(out) == bag_reader.message_counts(bag)
    assert [m.data for m in bag_reader.iter_raw(out)] == [m.data for m in bag_reader.iter_raw(bag)]
    with open(bag / 'whole_0.mcap', 'rb') as a, open(out / 'copy_0.mcap', 'rb') as b:
        original = make_reader(a).get_summary()
        copied = make_reader(b).get_summary()
    assert [s.data for s in original.schemas.values()] == [s.data for s in copied.schemas.values()]
    assert ([c.metadata for c in original.channels.values()]
            == [c.metadata for c in copied.channels.values()])


def test_nothing_to_recover(tmp_path):
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    with pytest.raises(BagError, match='not an MCAP file'):
        recover_bag(empty)
    header_only = tmp_path / 'header'
    BagWriter(header_only)  # never closed, no message: header and metadata record only
    with pytest.raises(BagError, match='no intact message'):
        recover_bag(header_only)
    assert not (tmp_path / 'header_recovered').exists()
    text = tmp_path / 'text.mcap'
    text.write_text('not mcap data at all')
    with pytest.raises(BagError, match='not an MCAP file'):
        recover_bag(text)
    with pytest.raises(BagError, match='does not exist'):
        recover_bag(tmp_path / 'missing')


def test_output_must_be_new(tmp_path):
    bag = tmp_path / 'b'
    write_demo_bag(bag, count=3)
    (tmp_path / 'b_recovered').mkdir()
    with pytest.raises(BagError, match='exists already'):
        recover_bag(bag)


def test_default_output_names(tmp_path):
    assert default_output(tmp_path / 'runs' / 'bag_x' / 'bag_x_0.mcap') == (
        tmp_path / 'runs' / 'bag_x_recovered')
    assert default_output(tmp_path / 'loose.mcap') == tmp_path / 'loose_recovered'
    (tmp_path / 'folder').mkdir()
    assert default_output(tmp_path / 'folder') == tmp_path / 'folder_recovered'


def test_cli_success_prints_counts(tmp_path, capsys):
    _killed_recording(tmp_path / 'killed', flush_every=10, total=35)
    assert cli.main([str(tmp_path / 'killed'), '-o', str(tmp_path / 'out')]) == 0
    out = capsys.readouterr().out
    assert f'recovered 30 messages into {tmp_path / "out"}' in out
    assert '/s: 30' in out
    info = yaml.safe_load((tmp_path / 'out' / 'metadata.yaml').read_text())
    assert info['rosbag2_bagfile_information']['message_count'] == 30


def test_cli_errors_exit_non_zero_without_traceback(tmp_path):
    bad = tmp_path / 'bad.mcap'
    bad.write_text('garbage')
    result = subprocess.run(
        [sys.executable, '-m', 'robust_adaptive_control.cli.recover_bag', str(bad)],
        capture_output=True, text=True, cwd=ROOT, timeout=60, env=dict(os.environ))
    assert result.returncode == 1
    assert result.stderr.startswith('recover_bag: error:') and 'not an MCAP file' in result.stderr
    assert 'Traceback' not in result.stderr
    result = subprocess.run(
        [sys.executable, '-m', 'robust_adaptive_control.cli.recover_bag'],
        capture_output=True, text=True, cwd=ROOT, timeout=60, env=dict(os.environ))
    assert result.returncode == 2 and 'usage: recover_bag' in result.stderr


def _chunks(mcap: Path):
    """Return the chunk indexes of an intact file, in file order."""
    with open(mcap, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def _message_keys(bag: Path) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time_ns, bytes(m.data)) for m in bag_reader.iter_raw(bag)]


def _index_entries(mcap: Path, chunk) -> int:
    """Count the messages of one chunk from its message index records (read directly)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import MessageIndex
    data = mcap.read_bytes()
    count = 0
    for offset in chunk.message_index_offsets.values():
        length = int.from_bytes(data[offset + 1:offset + 9], 'little')
        record = MessageIndex.read(ReadDataStream(BytesIO(data[offset + 9:offset + 9 + length])))
        count += len(record.records)
    return count


def test_a_damaged_chunk_is_lost_whole_counted_exactly_and_reading_resumes(tmp_path):
    bag = tmp_path / 'demo'
    write_demo_bag(bag, compression='zstd', chunk_size=2048)
    mcap = bag / 'demo_0.mcap'
    original = _message_keys(bag)
    chunks = _chunks(mcap)
    victim = chunks[len(chunks) // 2]
    data = bytearray(mcap.read_bytes())
    # Garbage inside the chunk's compressed records; its header and message indexes intact.
    middle = victim.chunk_start_offset + victim.chunk_length // 2
    data[middle:middle + 64] = random.Random(3).randbytes(64)
    mcap.write_bytes(bytes(data))
    report = recover(bag, tmp_path / 'out')
    assert report.expected == 3 * N
    assert len(report.lost) == 1
    lost = report.lost[0]
    assert (lost.offset, lost.end) == (victim.chunk_start_offset,
                                       victim.chunk_start_offset + victim.chunk_length)
    assert lost.messages == _index_entries(mcap, victim) > 0
    assert (lost.start_ns, lost.end_ns) == (victim.message_start_time, victim.message_end_time)
    assert report.total == 3 * N - lost.messages == 3 * N - report.lost_messages
    assert not report.complete
    kept = [m for m in original if not victim.message_start_time <= m[1]
            <= victim.message_end_time]
    assert _message_keys(tmp_path / 'out') == kept  # everything else, byte for byte


def test_random_bytes_at_half_the_file_lose_only_what_they_hit(tmp_path, capsys):
    bag = tmp_path / 'demo'
    write_demo_bag(bag, compression='zstd', chunk_size=2048)
    mcap = bag / 'demo_0.mcap'
    original = _message_keys(bag)
    chunks = _chunks(mcap)
    data = bytearray(mcap.read_bytes())
    half = len(data) // 2
    data[half:half + 4096] = random.Random(7).randbytes(4096)
    mcap.write_bytes(bytes(data))
    damaged = [c for c in chunks
               if c.chunk_start_offset < half + 4096
               and half < c.chunk_start_offset + c.chunk_length]
    assert cli.main([str(bag), '-o', str(tmp_path / 'out')]) == cli.EXIT_LOST
    err = capsys.readouterr().err
    report = recover(bag, tmp_path / 'again')
    assert report.lost_messages == 3 * N - report.total > 0
    assert f'LOST: {report.lost_messages} message(s) (the file counted {3 * N})' in err
    assert len(err.splitlines()) == 1 + len(report.lost)
    # The messages before the first damaged chunk and after the last one are all there.
    first = min(c.message_start_time for c in damaged)
    last = max(c.message_end_time for c in damaged)
    recovered = set(_message_keys(tmp_path / 'out'))
    assert all(m in recovered for m in original if m[1] < first or m[1] > last)


def test_an_absurd_record_size_is_refused_and_reading_resumes(tmp_path):
    bag = tmp_path / 'demo'
    write_demo_bag(bag, compression='zstd', chunk_size=2048)
    mcap = bag / 'demo_0.mcap'
    victim = _chunks(mcap)[3]
    data = bytearray(mcap.read_bytes())
    at = victim.chunk_start_offset
    data[at + 1:at + 9] = (1 << 40).to_bytes(8, 'little')  # a chunk claiming 1 TiB
    mcap.write_bytes(bytes(data))
    result = subprocess.run(
        [sys.executable, '-m', 'robust_adaptive_control.cli.recover_bag', str(bag)],
        capture_output=True, text=True, cwd=ROOT, timeout=60, env=dict(os.environ))
    assert result.returncode == cli.EXIT_LOST, result.stderr
    assert 'Traceback' not in result.stderr and 'MemoryError' not in result.stderr
    assert f'a record claims {1 << 40} bytes' in result.stderr
    report = recover(bag, tmp_path / 'again')
    assert report.lost_messages == 3 * N - report.total
    assert report.lost_messages == _index_entries(mcap, victim)  # only that chunk


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_a_cut_inside_a_chunk_gives_back_its_complete_messages(tmp_path, compression):
    writer = BagWriter(tmp_path / 'killed', compression=compression)
    writer.add_topic('/s', 'std_msgs/msg/Float64MultiArray', [REMOTE_QOS])
    count = 0
    for i in range(300):
        writer.write('/s', serialize_message(Float64MultiArray(data=[float(i)] * 50)),
                     T0 + i * 1000)
        if i + 1 in (100, 300):
            writer.flush()
            if i + 1 == 100:
                start = writer.mcap_path.stat().st_size
                count = 100
    data = (tmp_path / 'killed' / 'killed_0.mcap').read_bytes()
    # The second chunk starts at `start`: cut it in the middle of its records.
    length = int.from_bytes(data[start + 1:start + 9], 'little')
    folder = tmp_path / 'cut'
    folder.mkdir()
    (folder / 'cut_0.mcap').write_bytes(data[:start + 9 + length // 2])
    report = recover(folder)
    values = _values(report.output)
    if compression == 'none':
        assert count < len(values) < 300  # part of the cut chunk came back
    else:  # a zstd block decodes only whole: maybe nothing of the cut chunk
        assert count <= len(values) < 300
    assert values == [float(i) for i in range(len(values))]
    assert 'the file ends inside a chunk' in report.lost[-1].why
    assert report.lost_messages is None  # the rest of that chunk was never counted anywhere


def test_an_intact_bag_reports_nothing_lost(tmp_path):
    bag = tmp_path / 'whole'
    write_demo_bag(bag, compression='lz4', chunk_size=2048)
    report = recover(bag, tmp_path / 'copy')
    assert report.complete and report.lost == [] and report.total == report.expected == 3 * N
    assert cli.main([str(bag), '-o', str(tmp_path / 'cli')]) == 0
