"""
Recovery of a bag that was not closed (recorder killed, power cut, full disk) or is damaged.

A killed recorder leaves a ``.mcap`` file without summary, footer or ``metadata.yaml``; a disk
or copy fault can leave garbage in the middle of one. :func:`recover` reads the file record by
record (every record is ``opcode, uint64 length, content``) and copies every intact message into
a fresh, indexed bag:

- a chunk whose CRC does not match, or that does not decompress, is **lost as a whole** (its
  content cannot be trusted); a record header that makes no sense (unknown opcode, a length
  beyond the end of the file or above :data:`MAX_RECORD`) starts a **damaged region**;
- after either, reading **resynchronises** at the next offset where a well-formed chunk, message
  index or data-end record starts (their length fields must agree with their content);
- a chunk cut off by the end of the file gives back every complete message in it;
- what was lost is counted exactly where the file says it: the message index records that
  follow each chunk (one entry per message), else the summary's statistics; a region with
  neither is reported with its time range and an unknown count.

The :class:`RecoveryReport` says how many messages were copied, and each lost range.
"""

from dataclasses import dataclass
from dataclasses import field
from io import BytesIO
import mmap
import os
from pathlib import Path
import struct
from typing import Any

import lz4.frame
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel
from mcap.records import Chunk
from mcap.records import McapRecord
from mcap.records import Message
from mcap.records import MessageIndex
from mcap.records import Metadata
from mcap.records import Schema
from mcap.records import Statistics
from mcap.stream_reader import breakup_chunk
from robust_adaptive_control.recording.bag_reader import DATA_ERRORS
from robust_adaptive_control.recording.bag_reader import MCAP_MAGIC
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.units import NS_PER_S
import yaml
import zstandard

# No record of a bag is anywhere near this (the recorder's chunks are under 1 MiB): a length
# field above it is damage, refused without trying to read (or allocate) that much.
MAX_RECORD = 1 << 32
_HEADER = 9  # opcode (1 byte) + length (uint64)
_KNOWN = frozenset(int(op) for op in Opcode)
_COMPRESSIONS = ('', 'zstd', 'lz4')
_READERS = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
            Opcode.STATISTICS: Statistics.read, Opcode.METADATA: Metadata.read,
            Opcode.MESSAGE_INDEX: MessageIndex.read, Opcode.CHUNK: Chunk.read}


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


@dataclass
class LostRange:
    """
    One part of the file whose messages could not be copied.

    :param offset: first byte of the damaged or incomplete part.
    :param end: byte after it.
    :param why: what was wrong, in words.
    :param messages: how many messages it held, when the file says so (message indexes or
        statistics); None when that is not known.
    :param start_ns: log time of its first message (ns), when known.
    :param end_ns: log time of its last message (ns), when known.
    """

    offset: int
    end: int
    why: str
    messages: int | None = None
    start_ns: int | None = None
    end_ns: int | None = None

    def widen(self, start_ns: int, end_ns: int) -> None:
        """Extend the time range to cover ``[start_ns, end_ns]``."""
        self.start_ns = start_ns if self.start_ns is None else min(self.start_ns, start_ns)
        self.end_ns = end_ns if self.end_ns is None else max(self.end_ns, end_ns)

    def describe(self) -> str:
        """One line: bytes, count, time range and cause."""
        count = ('an unknown number of messages' if self.messages is None
                 else f'{self.messages} message(s)')
        times = ('' if self.start_ns is None else
                 f', log time {self.start_ns / NS_PER_S:.6f} .. {self.end_ns / NS_PER_S:.6f} s')
        where = f'bytes {self.offset}..{self.end}: ' if self.end > self.offset else ''
        return f'{where}{count}{times} ({self.why})'


@dataclass
class RecoveryReport:
    """
    What :func:`recover` did.

    :param source: the ``.mcap`` file read.
    :param output: the new bag folder.
    :param copied: messages copied, per topic.
    :param lost: the parts that could not be copied, in file order.
    :param expected: the file's own message count (its statistics record), when readable.
    """

    source: Path
    output: Path
    copied: dict[str, int] = field(default_factory=dict)
    lost: list[LostRange] = field(default_factory=list)
    expected: int | None = None

    @property
    def total(self) -> int:
        """Messages copied."""
        return sum(self.copied.values())

    @property
    def lost_messages(self) -> int | None:
        """Messages lost: exact from the statistics or the indexes, None when not known."""
        if self.expected is not None:
            return max(0, self.expected - self.total)
        if any(r.messages is None for r in self.lost):
            return None
        return sum(r.messages for r in self.lost)

    @property
    def complete(self) -> bool:
        """True when nothing was lost."""
        return not self.lost and self.lost_messages in (0, None)


class _Unit:
    """A readable part of the file: a chunk (its inner records) or a top-level message."""

    def __init__(self, records: list[McapRecord]) -> None:
        self.records = records


def _u64(data: Any, at: int) -> int:
    return struct.unpack_from('<Q', data, at)[0]


def _u32(data: Any, at: int) -> int:
    return struct.unpack_from('<I', data, at)[0]


def _plausible(data: Any, at: int, size: int) -> bool:
    """Return True when a chunk, message index or data-end record starts at ``at``."""
    if at + _HEADER > size:
        return False
    opcode, length = data[at], _u64(data, at + 1)
    if length > size - at - _HEADER:
        return False
    body = at + _HEADER
    if opcode == Opcode.DATA_END:
        return length == 4
    if opcode == Opcode.MESSAGE_INDEX:
        return length >= 6 and (length - 6) % 16 == 0 and _u32(data, body + 2) == length - 6
    if opcode == Opcode.CHUNK:
        if length < 40:
            return False
        start, end = _u64(data, body), _u64(data, body + 8)
        clen = _u32(data, body + 28)
        if clen > 8 or start > end or body + 32 + clen + 8 > size:
            return False
        if bytes(data[body + 32:body + 32 + clen]).decode('ascii', 'replace') not in _COMPRESSIONS:
            return False
        return 40 + clen + _u64(data, body + 32 + clen) == length
    return False


def _resync(data: Any, start: int, size: int) -> int:
    """Return the first offset from ``start`` where a plausible record starts (or ``size``)."""
    at = start
    while at < size:
        found = [i for i in (data.find(bytes([op]), at) for op in
                             (Opcode.CHUNK, Opcode.MESSAGE_INDEX, Opcode.DATA_END)) if i >= 0]
        if not found:
            return size
        at = min(found)
        if _plausible(data, at, size):
            return at
        at += 1
    return size


def _salvage(data: Any, body: int, size: int) -> list[McapRecord]:
    """Return the complete inner records of a chunk cut off by the end of the file."""
    try:
        chunk_head = ReadDataStream(BytesIO(bytes(data[body:min(size, body + 64)])))
        chunk_head.read(28)
        compression = chunk_head.read(chunk_head.read4()).decode('ascii')
        start = body + 28 + 4 + len(compression) + 8
        raw = bytes(data[start:size])
        if compression == 'zstd':
            raw = zstandard.ZstdDecompressor().decompressobj().decompress(raw)
        elif compression == 'lz4':
            raw = lz4.frame.LZ4FrameDecompressor().decompress(raw)
    except (*DATA_ERRORS, UnicodeDecodeError):
        return []
    out: list[McapRecord] = []
    at = 0
    while at + _HEADER <= len(raw):
        opcode, length = raw[at], _u64(raw, at + 1)
        if at + _HEADER + length > len(raw):
            break
        reader = _READERS.get(opcode)
        content = ReadDataStream(BytesIO(raw[at + _HEADER:at + _HEADER + length]))
        try:
            if opcode == Opcode.MESSAGE:
                out.append(Message.read(content, length))
            elif reader is not None and opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                out.append(reader(content))
        except DATA_ERRORS:
            break
        at += _HEADER + length
    return out


class _Scan:
    """One pass over the file: readable units, schemas, channels, statistics, lost ranges."""

    def __init__(self, data: Any, size: int) -> None:
        self.data, self.size = data, size
        self.units: list[_Unit] = []
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.statistics: Statistics | None = None
        self.distro = 'jazzy'
        self.lost: list[LostRange] = []
        self._open: LostRange | None = None  # the lost range message indexes still count into

    def run(self) -> None:
        at, data, size = len(MCAP_MAGIC), self.data, self.size
        while at < size:
            if data[at] == Opcode.FOOTER and size - at >= _HEADER \
                    and at + _HEADER + _u64(data, at + 1) + len(MCAP_MAGIC) == size:
                return  # the footer and the closing magic: the file is complete
            if at + _HEADER > size:
                self._lose(at, size, 'the file ends inside a record header')
                return
            opcode, length = data[at], _u64(data, at + 1)
            end = at + _HEADER + length
            if opcode not in _KNOWN or length > MAX_RECORD or end > size:
                if opcode == Opcode.CHUNK and length <= MAX_RECORD and end > size \
                        and _plausible_head(data, at, size):
                    self._cut_chunk(at, length)
                    return
                why = (f'a record claims {length} bytes, beyond the end of the file'
                       if opcode in _KNOWN and end > size
                       else f'a record claims {length} bytes, above {MAX_RECORD}'
                       if opcode in _KNOWN else f'unknown record opcode 0x{opcode:02x}')
                resume = _resync(data, at + 1, size)
                self._lose(at, resume, f'damaged region: {why}')
                at = resume
                continue
            self._record(at, opcode, length)
            at = end

    def _lose(self, offset: int, end: int, why: str, start_ns: int | None = None,
              end_ns: int | None = None, counted: bool = False) -> LostRange:
        lost = LostRange(offset, end, why, 0 if counted else None, start_ns, end_ns)
        self.lost.append(lost)
        self._open = lost
        return lost

    def _record(self, at: int, opcode: int, length: int) -> None:
        reader = _READERS.get(opcode)
        if reader is None and opcode != Opcode.MESSAGE:
            return  # header, footer, indexes of the summary: rebuilt by the writer
        content = ReadDataStream(BytesIO(bytes(self.data[at + _HEADER:at + _HEADER + length])))
        try:
            record = (Message.read(content, length) if opcode == Opcode.MESSAGE
                      else reader(content))
        except DATA_ERRORS as err:
            self._lose(at, at + _HEADER + length, f'unreadable {Opcode(opcode).name.lower()} '
                       f'record: {err}')
            return
        if isinstance(record, Chunk):
            self._chunk(at, length, record)
        elif isinstance(record, MessageIndex):
            # The index records after a chunk list its messages: after a lost chunk, they
            # count what was lost (a damaged region of unknown content keeps its count unknown).
            lost = self._open
            if lost is not None and record.records:
                times = [t for t, _ in record.records]
                lost.widen(min(times), max(times))
                if lost.messages is not None:
                    lost.messages += len(record.records)
        else:
            self._open = None
            self._take(record)
            if isinstance(record, Message):
                self.units.append(_Unit([record]))

    def _take(self, record: McapRecord) -> None:
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif isinstance(record, Statistics):
            self.statistics = record
        elif isinstance(record, Metadata) and record.name == 'rosbag2':
            self.distro = _distro(record) or self.distro

    def _chunk(self, at: int, length: int, chunk: Chunk) -> None:
        try:
            records = breakup_chunk(chunk, validate_crc=True)
        except DATA_ERRORS as err:
            # The chunk's own header is intact (it parsed): its time range is known, and the
            # message index records after it count its messages.
            self._lose(at, at + _HEADER + length, f'chunk does not check out: {err}',
                       chunk.message_start_time, chunk.message_end_time, counted=True)
            return
        self._open = None
        for record in records:
            self._take(record)
        self.units.append(_Unit(records))

    def _cut_chunk(self, at: int, length: int) -> None:
        body = at + _HEADER
        records = _salvage(self.data, body, self.size)
        for record in records:
            self._take(record)
        messages = [r for r in records if isinstance(r, Message)]
        if messages:
            self.units.append(_Unit(records))
        start, end = _u64(self.data, body), _u64(self.data, body + 8)
        self._lose(at, self.size, f'the file ends inside a chunk ({self.size - body} of its '
                   f'{length} bytes are there; {len(messages)} complete message(s) in them were '
                   'copied)', start, end)


def _plausible_head(data: Any, at: int, size: int) -> bool:
    """Return True when the chunk header at ``at`` is whole and its compression is known."""
    body = at + _HEADER
    if body + 32 > size:
        return False
    clen = _u32(data, body + 28)
    if clen > 8 or body + 32 + clen > size:
        return False
    return bytes(data[body + 32:body + 32 + clen]).decode('ascii', 'replace') in _COMPRESSIONS


class _Copier:
    """Write the readable units into a new bag; messages of unknown channels are lost."""

    def __init__(self, scan: _Scan, output: Path, compression: str) -> None:
        self.scan = scan
        self.output = output
        self.compression = compression
        self.topics: dict[int, str] = {}
        self.writer: BagWriter | None = None
        self.copied: dict[str, int] = {}
        self.orphans: LostRange | None = None

    def run(self) -> None:
        for unit in self.scan.units:
            for record in unit.records:
                if isinstance(record, Message):
                    self._copy(record)

    def _register(self, channel: Channel) -> None:
        schema = self.scan.schemas.get(channel.schema_id)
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
                                    ros_distro=self.scan.distro)
            for channel in self.scan.channels.values():
                self._register(channel)
        topic = self.topics.get(message.channel_id)
        if topic is None:
            if self.orphans is None:
                self.orphans = LostRange(0, 0, 'messages of a channel whose definition was '
                                         'lost', 0)
            self.orphans.messages += 1
            self.orphans.widen(message.log_time, message.log_time)
            return
        self.writer.write(topic, message.data, message.log_time, message.publish_time)
        self.copied[topic] = self.copied.get(topic, 0) + 1


def recover(path: str | os.PathLike, output: str | os.PathLike | None = None, *,
            compression: str = 'none') -> RecoveryReport:
    """
    Copy every intact message of a truncated, damaged (or intact) MCAP bag into a new bag.

    :param path: the bag folder or its ``.mcap`` file.
    :param output: the new bag folder (must not exist); default :func:`default_output`.
    :param compression: chunk compression of the new bag: ``'none'``, ``'zstd'`` or ``'lz4'``.
    :return: what was copied and what was lost (:class:`RecoveryReport`).
    :raises BagError: the input is missing or not MCAP, it holds no intact message, or the
        output exists or cannot be written.
    """
    source = _source_file(Path(path))
    target = Path(output) if output is not None else default_output(path)
    if target.exists():
        raise BagError(f'output {target} exists already: choose another output folder')
    with open(source, 'rb') as stream:
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f'{source} is not an MCAP file (no MCAP magic at its start): '
                           'nothing to recover')
        size = os.fstat(stream.fileno()).st_size
        with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as data:
            scan = _Scan(data, size)
            scan.run()
    copier = _Copier(scan, target, compression)
    copier.run()
    lost = scan.lost + ([copier.orphans] if copier.orphans is not None else [])
    if copier.writer is None:
        reason = f' ({lost[0].describe()})' if lost else ''
        raise BagError(f'{source} holds no intact message: nothing to recover{reason}')
    copier.writer.close()
    expected = scan.statistics.message_count if scan.statistics is not None else None
    return RecoveryReport(source, target, dict(copier.copied), lost, expected)


def recover_bag(path: str | os.PathLike, output: str | os.PathLike | None = None, *,
                compression: str = 'none') -> Path:
    """Like :func:`recover`, returning only the new bag folder."""
    return recover(path, output, compression=compression).output
