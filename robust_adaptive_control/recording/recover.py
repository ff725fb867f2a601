"""
Recovery of a bag whose recorder died before closing it (SIGKILL, power cut, full disk).

Such a ``.mcap`` file has no summary, footer or ``metadata.yaml``. Reading it sequentially
(``mcap.stream_reader.StreamReader``) yields every complete record until the cut; those
records are copied into a fresh, indexed bag (RECORDING_NOTES.md section 4). Only the chunk
that was open at the cut is lost: what the recorder had not flushed yet.
"""

from collections.abc import Iterator
import os
from pathlib import Path
from typing import Any
from typing import IO

from mcap.records import Channel
from mcap.records import McapRecord
from mcap.records import Message
from mcap.records import Metadata
from mcap.records import Schema
from mcap.stream_reader import StreamReader
from robust_adaptive_control.recording.bag_reader import DATA_ERRORS
from robust_adaptive_control.recording.bag_reader import MCAP_MAGIC
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.errors import BagError
import yaml


def _source_file(path: Path) -> Path:
    if path.is_file():
        return path
    if not path.is_dir():
        raise BagError(f'{path} does not exist')
    candidates = sorted(path.glob('*.mcap'))
    if len(candidates) != 1:
        raise BagError(f'{path} holds {len(candidates)} .mcap files; give the file to recover')
    return candidates[0]


def default_output(path: str | os.PathLike) -> Path:
    """
    Return where :func:`recover_bag` writes by default: ``<bag folder>_recovered``.

    :param path: the damaged bag folder or its ``.mcap`` file.
    :return: ``runs/bag_x_recovered`` for ``runs/bag_x`` or ``runs/bag_x/bag_x_0.mcap``, and
        ``dir/name_recovered`` for a loose ``dir/name.mcap``.
    """
    path = Path(path)
    if path.is_dir():
        base = path
    elif path.name == f'{path.parent.name}_0.mcap':
        base = path.parent
    else:
        base = path.with_suffix('')
    return base.with_name(base.name + '_recovered')


class _Tail:
    """Where reading stopped: the error the first incomplete record raised, if any."""

    def __init__(self) -> None:
        self.error: Exception | None = None


def _complete_records(stream: IO[bytes], tail: _Tail) -> Iterator[McapRecord]:
    records = StreamReader(stream).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except DATA_ERRORS as err:
            # Whatever the cut-off or damaged tail raises, every record before it is complete.
            tail.error = err
            return
        yield record


def _distro(record: Metadata) -> str | None:
    try:
        info = yaml.safe_load(record.metadata.get('serialized_metadata', '') or '{}')
    except yaml.YAMLError:
        return None
    return str(info['ros_distro']) if isinstance(info, dict) and info.get('ros_distro') else None


def _qos_list(channel: Channel) -> list[dict[str, Any]]:
    try:
        profiles = yaml.safe_load(channel.metadata.get('offered_qos_profiles', '') or '[]')
    except yaml.YAMLError:
        return []
    return profiles if isinstance(profiles, list) else []


class _Copier:
    """Copy records into a new bag, created at the first message so nothing is left empty."""

    def __init__(self, output: Path, compression: str) -> None:
        self.output = output
        self.compression = compression
        self.distro = 'jazzy'
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.topics: dict[int, str] = {}
        self.writer: BagWriter | None = None

    def take(self, record: McapRecord) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
            if self.writer is not None:
                self._register(record)
        elif isinstance(record, Metadata) and record.name == 'rosbag2':
            self.distro = _distro(record) or self.distro
        elif isinstance(record, Message):
            self._copy(record)

    def _register(self, channel: Channel) -> None:
        schema = self.schemas.get(channel.schema_id)
        if channel.id in self.topics or schema is None:
            return
        if channel.topic not in self.writer.message_counts:
            self.writer.add_topic(
                channel.topic, schema.name, _qos_list(channel),
                channel.metadata.get('topic_type_hash', ''),
                definition=(schema.encoding, schema.data))
        self.topics[channel.id] = channel.topic

    def _copy(self, message: Message) -> None:
        if self.writer is None:
            self.writer = BagWriter(self.output, compression=self.compression,
                                    ros_distro=self.distro)
            for channel in self.channels.values():
                self._register(channel)
        topic = self.topics.get(message.channel_id)
        if topic is not None:
            self.writer.write(topic, message.data, message.log_time, message.publish_time)


def recover_bag(path: str | os.PathLike, output: str | os.PathLike | None = None, *,
                compression: str = 'none') -> Path:
    """
    Copy every complete record of a truncated (or intact) MCAP bag into a new, indexed bag.

    :param path: the damaged bag folder or its ``.mcap`` file.
    :param output: the new bag folder (must not exist); default :func:`default_output`.
    :param compression: chunk compression of the new bag: ``'none'``, ``'zstd'`` or ``'lz4'``.
    :return: the new bag folder, with ``<name>_0.mcap`` and ``metadata.yaml``.
    :raises BagError: the input is missing or not MCAP, it holds no complete message, or the
        output exists or cannot be written.
    """
    source = _source_file(Path(path))
    target = Path(output) if output is not None else default_output(path)
    if target.exists():
        raise BagError(f'output {target} exists already: choose another output folder')
    copier = _Copier(target, compression)
    tail = _Tail()
    with open(source, 'rb') as stream:
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f'{source} is not an MCAP file (no MCAP magic at its start): '
                           'nothing to recover')
        stream.seek(0)
        for record in _complete_records(stream, tail):
            copier.take(record)
    if copier.writer is None:
        reason = f' (reading stopped at: {tail.error})' if tail.error else ''
        raise BagError(f'{source} holds no complete message: nothing to recover{reason}')
    copier.writer.close()
    return target
