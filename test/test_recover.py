"""Tests of recording.recover and the recover_bag command line."""

import os
from pathlib import Path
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
from robust_adaptive_control.recording.recover import recover_bag
from rosbags.highlevel import AnyReader
from std_msgs.msg import Float64MultiArray
from test_bag_writer import N
from test_bag_writer import REMOTE_QOS
from test_bag_writer import T0
from test_bag_writer import write_demo_bag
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
    with pytest.raises(BagError, match='no complete message'):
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
