"""
Reader of rosbag2-format MCAP bags: metadata, raw or decoded messages, counts, ``ros2 bag info``.

It reads what :mod:`robust_adaptive_control.recording.bag_writer` and rosbag2 write (single-file
MCAP bags). Every function takes the bag folder or its ``.mcap`` file. A file without its MCAP
footer (a recorder that was killed) is refused with a pointer to ``recover_bag``.
"""

from collections.abc import Iterable
from collections.abc import Iterator
from dataclasses import dataclass
from dataclasses import field
import os
from pathlib import Path
import struct
import time
from typing import Any
from typing import IO
from typing import NamedTuple

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel
from mcap.records import Message
from mcap.records import Metadata
from mcap.records import Schema
from mcap.stream_reader import StreamReader
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.units import NS_PER_S
import yaml
import zstandard

METADATA_FILE = 'metadata.yaml'
METADATA_TOP_KEY = 'rosbag2_bagfile_information'
MCAP_MAGIC = b'\x89MCAP0\r\n'

# What the mcap library and its decompressors raise on damaged data (lz4 raises RuntimeError).
DATA_ERRORS: tuple[type[Exception], ...] = (
    McapError, struct.error, EOFError, ValueError, RuntimeError, zstandard.ZstdError)


class RawMessage(NamedTuple):
    """One message as stored: serialized CDR bytes and its two times (ns since the epoch)."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class DecodedMessage(NamedTuple):
    """One message decoded by ``mcap_ros2`` (attribute access like the ROS message)."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    message: Any


@dataclass
class BagIndex:
    """What a bag holds: schemas and channels by id, message counts and time range (ns)."""

    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0

    @property
    def message_count(self) -> int:
        """Messages in the bag, all topics."""
        return sum(self.counts.values())

    def type_of(self, channel: Channel) -> str:
        """Return the schema (type) name of a channel, ``''`` where it has none."""
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ''


def _recover_hint(path: Path) -> str:
    return f'run `recover_bag {path}` to copy its complete records into a new, readable bag'


def find_mcap(bag: str | os.PathLike) -> Path:
    """
    Return the MCAP file of a bag given as its folder or as the file itself.

    :param bag: bag folder (with ``metadata.yaml`` or a single ``.mcap``) or ``.mcap`` file.
    :return: path of the ``.mcap`` file.
    :raises BagError: the path does not exist or is not a single-file MCAP bag.
    """
    path = Path(bag)
    if path.is_file():
        return path
    if not path.is_dir():
        raise BagError(f'{path} does not exist')
    if (path / METADATA_FILE).is_file():
        info = _load_metadata_file(path / METADATA_FILE)
        if info.get('storage_identifier') != 'mcap':
            raise BagError(f'bag {path} uses storage {info.get("storage_identifier")!r}; only '
                           'mcap bags can be read')
        files = info.get('relative_file_paths') or []
        if len(files) != 1:
            raise BagError(f'bag {path} lists {len(files)} storage files; only single-file bags '
                           'can be read')
        # rosbag2 and rosbags resolve the name inside the folder whatever path it was given.
        mcap = path / Path(str(files[0])).name
        if not mcap.is_file():
            raise BagError(f'bag {path}: {METADATA_FILE} names the storage file {mcap.name}, '
                           'which is not there')
        return mcap
    candidates = sorted(path.glob('*.mcap'))
    if len(candidates) != 1:
        raise BagError(f'{path} is not a bag: no {METADATA_FILE} and {len(candidates)} .mcap '
                       'files')
    return candidates[0]


def _load_metadata_file(path: Path) -> dict[str, Any]:
    try:
        document = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as err:
        reason = ('it is not UTF-8 text' if isinstance(err, UnicodeDecodeError)
                  else ' '.join(str(err).split()))
        raise BagError(f'cannot read {path}: {reason}') from err
    if not isinstance(document, dict) or not isinstance(document.get(METADATA_TOP_KEY), dict):
        raise BagError(f'{path} is not rosbag2 metadata (no {METADATA_TOP_KEY} map)')
    return document[METADATA_TOP_KEY]


def _check_magic(stream: IO[bytes], path: Path) -> None:
    """Refuse files that are not MCAP, or whose end (footer and magic) is missing."""
    stream.seek(0)
    if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise BagError(f'{path} is not an MCAP file (it does not start with the MCAP magic): '
                       'not a bag')
    size = stream.seek(0, os.SEEK_END)
    stream.seek(size - len(MCAP_MAGIC))
    if size < 2 * len(MCAP_MAGIC) or stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise BagError(f'{path} is truncated (no MCAP footer): the recording was not finished, '
                       f'e.g. the recorder was killed; {_recover_hint(path)}')
    stream.seek(0)


def _index_from_summary(stream: IO[bytes], path: Path) -> BagIndex | None:
    summary = make_reader(stream).get_summary()
    if summary is None or summary.statistics is None:
        return None
    stats = summary.statistics
    counts = {cid: stats.channel_message_counts.get(cid, 0) for cid in summary.channels}
    return BagIndex(path, dict(summary.schemas), dict(summary.channels), counts,
                    stats.message_start_time, stats.message_end_time)


def _index_from_records(stream: IO[bytes], path: Path) -> BagIndex:
    """Build the index by reading every record: for files written without a summary."""
    index = BagIndex(path)
    times: list[int] = []
    stream.seek(0)
    for record in StreamReader(stream).records:
        if isinstance(record, Schema):
            index.schemas[record.id] = record
        elif isinstance(record, Channel):
            index.channels[record.id] = record
            index.counts.setdefault(record.id, 0)
        elif isinstance(record, Message):
            index.counts[record.channel_id] = index.counts.get(record.channel_id, 0) + 1
            times.append(record.log_time)
    if times:
        index.start_ns, index.end_ns = min(times), max(times)
    return index


def _read_index(stream: IO[bytes], path: Path) -> BagIndex:
    _check_magic(stream, path)
    try:
        index = _index_from_summary(stream, path)
        if index is None:
            index = _index_from_records(stream, path)
    except DATA_ERRORS as err:
        raise BagError(f'{path} is damaged ({type(err).__name__}: {err}); '
                       f'{_recover_hint(path)}') from err
    stream.seek(0)
    return index


def read_index(bag: str | os.PathLike) -> BagIndex:
    """
    Read a bag's schemas, channels, per-channel counts and time range without its messages.

    :param bag: bag folder or ``.mcap`` file.
    :return: the :class:`BagIndex`.
    :raises BagError: not a bag, not MCAP, truncated or damaged.
    """
    path = find_mcap(bag)
    with open(path, 'rb') as stream:
        return _read_index(stream, path)


def _last_rosbag2_record(path: Path) -> dict[str, Any]:
    with open(path, 'rb') as stream:
        _check_magic(stream, path)
        try:
            records = list(make_reader(stream).iter_metadata())
        except DATA_ERRORS as err:
            raise BagError(f'{path} is damaged ({err}); {_recover_hint(path)}') from err
    texts = [r.metadata.get('serialized_metadata', '') for r in records
             if isinstance(r, Metadata) and r.name == 'rosbag2']
    if not texts or not texts[-1]:
        raise BagError(f'{path} holds no rosbag2 metadata record')
    try:
        info = yaml.safe_load(texts[-1])
    except yaml.YAMLError as err:
        raise BagError(f'the rosbag2 metadata record in {path} is not YAML: {err}') from err
    if not isinstance(info, dict):
        raise BagError(f'the rosbag2 metadata record in {path} is not a map')
    return info


def read_metadata(bag: str | os.PathLike) -> dict[str, Any]:
    """
    Return the bag metadata (the map under ``rosbag2_bagfile_information``).

    :param bag: bag folder (its ``metadata.yaml``) or ``.mcap`` file (its last ``rosbag2``
        metadata record, which rosbag2 and our writer store at close).
    :return: version, storage_identifier, duration, starting_time, message_count,
        topics_with_message_count, ... as written.
    :raises BagError: neither source exists or can be parsed; a truncated file.
    """
    path = Path(bag)
    if path.is_dir() and (path / METADATA_FILE).is_file():
        return _load_metadata_file(path / METADATA_FILE)
    return _last_rosbag2_record(find_mcap(path))


def _select_channels(index: BagIndex, topics: Iterable[str] | str | None) -> list[str] | None:
    """Check the requested topics; a name without its leading '/' matches the absolute one."""
    if index.message_count == 0:
        raise BagError(f'bag {index.path} is empty: it holds no messages')
    if topics is None:
        return None
    requested = [topics] if isinstance(topics, str) else list(topics)
    available = {channel.topic for channel in index.channels.values()}
    selected, missing = [], []
    for name in requested:
        if name in available:
            selected.append(name)
        elif '/' + name in available:
            selected.append('/' + name)
        else:
            missing.append(name)
    if missing:
        raise BagError(f'topic(s) {", ".join(missing)} not in bag {index.path}; it has: '
                       f'{", ".join(sorted(available)) or "no topics"}')
    return selected


def _messages(path: Path, stream: IO[bytes], items: Iterator[tuple]) -> Iterator[tuple]:
    try:
        yield from items
    except DATA_ERRORS as err:
        raise BagError(f'reading {path} failed ({type(err).__name__}: {err}); if the file is '
                       f'damaged, {_recover_hint(path)}') from err
    finally:
        stream.close()


def _open(bag: str | os.PathLike, topics: Iterable[str] | str | None
          ) -> tuple[Path, IO[bytes], BagIndex, list[str] | None]:
    """Open a bag's MCAP file and check it: (path, open stream, index, selected topics)."""
    path = find_mcap(bag)
    stream = open(path, 'rb')
    try:
        index = _read_index(stream, path)
        selected = _select_channels(index, topics)
    except BaseException:
        stream.close()
        raise
    return path, stream, index, selected


def iter_raw(bag: str | os.PathLike,
             topics: Iterable[str] | str | None = None) -> Iterator[RawMessage]:
    """
    Iterate over a bag's messages in log-time order, serialized.

    The bag is checked when this is called (not at the first ``next``).

    :param bag: bag folder or ``.mcap`` file.
    :param topics: topic names to read (``joint_states`` matches ``/joint_states``); None: all.
    :return: an iterator of :class:`RawMessage` (topic, type_name, log_time_ns,
        publish_time_ns, data).
    :raises BagError: not a bag, not MCAP, truncated, damaged, empty, or a topic is missing.
    """
    path, stream, index, selected = _open(bag, topics)
    messages = make_reader(stream, validate_crcs=True).iter_messages(
        topics=selected, log_time_order=True)
    return _messages(path, stream, (
        RawMessage(channel.topic, index.type_of(channel), message.log_time,
                   message.publish_time, message.data)
        for _, channel, message in messages))


def iter_decoded(bag: str | os.PathLike,
                 topics: Iterable[str] | str | None = None) -> Iterator[DecodedMessage]:
    """
    Iterate over a bag's messages in log-time order, decoded by ``mcap_ros2`` from the schemas.

    :param bag: bag folder or ``.mcap`` file.
    :param topics: topic names to read (``joint_states`` matches ``/joint_states``); None: all.
    :return: an iterator of :class:`DecodedMessage`; ``.message`` has the ROS field names.
    :raises BagError: as :func:`iter_raw`, and where ``mcap-ros2-support`` is not installed.
    """
    try:
        from mcap_ros2.decoder import DecoderFactory
    except ImportError as err:
        raise BagError('decoding needs the mcap-ros2-support package (pip install '
                       'mcap-ros2-support)') from err
    path, stream, index, selected = _open(bag, topics)
    reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
    decoded = reader.iter_decoded_messages(topics=selected, log_time_order=True)
    return _messages(path, stream, (
        DecodedMessage(item.channel.topic, index.type_of(item.channel), item.message.log_time,
                       item.message.publish_time, item.decoded_message)
        for item in decoded))


def topic_types(bag: str | os.PathLike) -> dict[str, str]:
    """
    Return each topic's message type.

    :param bag: bag folder or ``.mcap`` file.
    :return: ``{topic: 'pkg/msg/Type'}`` in channel order.
    :raises BagError: not a bag, not MCAP, truncated or damaged.
    """
    index = read_index(bag)
    return {channel.topic: index.type_of(channel) for channel in index.channels.values()}


def message_counts(bag: str | os.PathLike) -> dict[str, int]:
    """
    Return the number of messages per topic, from the MCAP statistics.

    :param bag: bag folder or ``.mcap`` file.
    :return: ``{topic: count}`` in channel order (topics without messages give 0).
    :raises BagError: not a bag, not MCAP, truncated or damaged.
    """
    index = read_index(bag)
    return {channel.topic: index.counts.get(cid, 0) for cid, channel in index.channels.items()}


def _format_time(ns: int) -> str:
    seconds, fraction = divmod(ns, NS_PER_S)
    local = time.localtime(seconds)
    return (f'{time.strftime("%b %e %Y", local)} {time.strftime("%H:%M:%S", local)}'
            f'.{fraction:09d} ({seconds}.{fraction:09d})')


def _format_size(size: int) -> str:
    units = ('B', 'KiB', 'MiB', 'GiB', 'TiB')
    value, unit = float(size), 0
    while value >= 1024 and unit < len(units) - 1:
        value /= 1024
        unit += 1
    return f'{value:.0f} {units[unit]}' if unit == 0 else f'{value:.1f} {units[unit]}'


def bag_info(bag: str | os.PathLike) -> str:
    """
    Describe a bag in the layout of ``ros2 bag info`` (rosbag2_py ``format_bag_metadata.cpp``).

    :param bag: bag folder or ``.mcap`` file.
    :return: the text, starting with an empty line, as ``ros2 bag info`` prints it.
    :raises BagError: not a bag, not MCAP, truncated or damaged.
    """
    path = find_mcap(bag)
    index = read_index(path)
    try:
        distro = str(read_metadata(bag).get('ros_distro') or 'unknown')
    except BagError:
        distro = 'unknown'
    indent = ' ' * 19
    duration = index.end_ns - index.start_ns
    topic_lines = [
        f'Topic: {channel.topic} | Type: {index.type_of(channel)} | '
        f'Count: {index.counts.get(cid, 0)} | Serialization Format: {channel.message_encoding}'
        for cid, channel in index.channels.items()]
    lines = [
        '',
        f'Files:             {path.name}',
        f'Bag size:          {_format_size(path.stat().st_size)}',
        'Storage id:        mcap',
        f'ROS Distro:        {distro}',
        f'Duration:          {duration // NS_PER_S}.{duration % NS_PER_S:09d}s',
        f'Start:             {_format_time(index.start_ns)}',
        f'End:               {_format_time(index.end_ns)}',
        f'Messages:          {index.message_count}',
        'Topic information: ' + f'\n{indent}'.join(topic_lines),
        'Service:           0',
        'Service information: ',
    ]
    return '\n'.join(lines)
