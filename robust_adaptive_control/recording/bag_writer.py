"""
Writer of rosbag2-format bags (MCAP storage, metadata.yaml version 9) without rosbag2.

A bag is a folder ``<name>/`` with ``<name>_0.mcap`` (profile ``ros2``, ``ros2msg`` schemas,
``cdr`` channels carrying the ``offered_qos_profiles`` and ``topic_type_hash`` metadata) and,
written at close, ``metadata.yaml`` plus a ``rosbag2`` metadata record inside the MCAP file: what
ros2/rosbag2@jazzy ``rosbag2_storage_mcap/src/mcap_storage.cpp`` and
``rosbag2_storage/include/rosbag2_storage/yaml.hpp`` write (docs/recording.md).
Messages are serialized CDR bytes; the writer never deserializes them.
"""

from collections import deque
from collections.abc import Iterator
from collections.abc import Mapping
from collections.abc import Sequence
import itertools
import os
from pathlib import Path
import tempfile
import threading
import time
from types import TracebackType
from typing import Any
from typing import BinaryIO
from typing import NoReturn

from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import LIBRARY_IDENTIFIER
from mcap.writer import Writer
from robust_adaptive_control.recording import schema
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.units import NS_PER_S
import yaml

METADATA_VERSION = 9
METADATA_FILE = 'metadata.yaml'
METADATA_TOP_KEY = 'rosbag2_bagfile_information'
STORAGE_IDENTIFIER = 'mcap'
SERIALIZATION_FORMAT = 'cdr'
PROFILE = 'ros2'
DEFAULT_CHUNK_SIZE = 768 * 1024
INFINITE_DURATION_NS = 2**63 - 1
LIBRARY = f'robust_adaptive_control; {LIBRARY_IDENTIFIER}'

_COMPRESSION = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                'lz4': CompressionType.LZ4}
_MAX_U64 = 2**64 - 1

# rmw enum values in order, as rmw's *_to_str spells them ('unknown' where it has no string).
_POLICIES = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available'),
    'liveliness': ('system_default', 'automatic', 'unknown', 'manual_by_topic', 'unknown',
                   'best_available'),
}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
_QOS_DEFAULTS = {
    'history': 'keep_last', 'depth': 10, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': 0, 'lifespan': 0, 'liveliness': 'system_default',
    'liveliness_lease_duration': 0, 'avoid_ros_namespace_conventions': False,
}


def _policy(key: str, value: Any) -> str:
    names = _POLICIES[key]
    if isinstance(value, int) and not isinstance(value, bool):
        return names[value] if 0 <= value < len(names) else 'unknown'
    text = str(getattr(value, 'name', value)).lower()
    if text not in names:
        raise BagError(f'QoS {key} {value!r} is not one of {", ".join(sorted(set(names)))}')
    return text


def _duration(key: str, value: Any) -> dict[str, int]:
    if isinstance(value, Mapping):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        return {'sec': value // NS_PER_S, 'nsec': value % NS_PER_S}
    raise BagError(f'QoS {key} must be nanoseconds (int >= 0) or {{sec, nsec}}, got {value!r}')


def qos_to_v9(profile: Mapping[str, Any]) -> dict[str, Any]:
    """
    Turn one QoS profile into the metadata v9 form, keys in rosbag2's order.

    Policies may be given as rmw integers, names in any case (``'KEEP_LAST'``) or enum members
    (their ``name``); durations as integer nanoseconds or ``{'sec', 'nsec'}``. Keys left out take
    rmw's default profile values (keep_last 10, reliable, volatile, zero durations).

    :param profile: mapping with any of history, depth, reliability, durability, deadline,
        lifespan, liveliness, liveliness_lease_duration, avoid_ros_namespace_conventions.
    :return: ``{history, depth, reliability, durability, deadline{sec,nsec}, lifespan{sec,nsec},
        liveliness, liveliness_lease_duration{sec,nsec}, avoid_ros_namespace_conventions}``;
        infinite durations are ``{sec: 9223372036, nsec: 854775807}``.
    :raises BagError: an unknown key or a value of the wrong kind.
    """
    unknown = set(profile) - set(_QOS_DEFAULTS)
    if unknown:
        raise BagError(f'unknown QoS keys: {", ".join(sorted(unknown))}')
    merged = {**_QOS_DEFAULTS, **profile}
    out: dict[str, Any] = {}
    for key in _QOS_DEFAULTS:
        value = merged[key]
        if key in _POLICIES:
            out[key] = _policy(key, value)
        elif key in _DURATIONS:
            out[key] = _duration(key, value)
        elif key == 'depth':
            out[key] = int(value)
        else:
            out[key] = bool(value)
    return out


def dump_yaml(data: Any) -> str:
    """
    Dump data as block-style YAML without the trailing newline (yaml-cpp ``Dump`` bytes).

    :param data: plain lists, dicts, strings and numbers.
    :return: the YAML text.
    """
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False).rstrip('\n')


def check_message(topic: str, data: Any, log_time_ns: Any, publish_time_ns: Any) -> None:
    """
    Refuse a message the MCAP writer could only half write.

    :param topic: topic name, for the message.
    :param data: must be bytes-like.
    :param log_time_ns: must be an int in [0, 2^64) (ns).
    :param publish_time_ns: must be an int in [0, 2^64) (ns).
    :raises BagError: a value of the wrong type or range.
    """
    if (type(log_time_ns) is not int or type(publish_time_ns) is not int
            or not 0 <= log_time_ns <= _MAX_U64 or not 0 <= publish_time_ns <= _MAX_U64
            or not isinstance(data, bytes | bytearray | memoryview)):
        raise BagError(f'invalid message for {topic}: times must be int ns in [0, 2^64), '
                       f'data bytes; got {log_time_ns!r}, {publish_time_ns!r}, '
                       f'{type(data).__name__}')


class _Topic:
    """One recorded topic: its MCAP channel and running count."""

    __slots__ = ('name', 'type_name', 'qos', 'type_hash', 'channel_id', 'count')

    def __init__(self, name: str, type_name: str, qos: list[dict[str, Any]], type_hash: str,
                 channel_id: int) -> None:
        self.name = name
        self.type_name = type_name
        self.qos = qos
        self.type_hash = type_hash
        self.channel_id = channel_id
        self.count = 0


class SpilledChunkIndices:
    """
    The MCAP writer's list of chunk indexes, kept in an unlinked temporary file, not in memory.

    ``mcap.writer.Writer`` keeps one ``ChunkIndex`` per chunk until :meth:`Writer.finish` writes
    them into the summary: about 1.3 KB of Python objects each (11 channels, measured with
    tracemalloc). A recorder that closes a chunk every 0.1 s to bound what a kill loses would
    grow by some 10 KB/s, 35 MB per hour. This stand-in serialises each index as it comes
    (about 200 B on disk) and reads them back one at a time while the summary is written, so the
    recorder's memory stays flat however long it records. Only ``append``, ``len`` and one
    iteration are used by the writer (mcap 1.6.0, pinned).

    :param directory: folder of the temporary file (the bag's, so it uses the bag's disk).
    """

    def __init__(self, directory: str | os.PathLike) -> None:
        self._file = tempfile.TemporaryFile(dir=directory)
        self._count = 0

    def append(self, index: ChunkIndex) -> None:
        """Serialise one chunk index to the end of the file."""
        builder = RecordBuilder()
        index.write(builder)
        self._file.write(builder.end())
        self._count += 1

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[ChunkIndex]:
        self._file.flush()
        self._file.seek(0)
        try:
            yield from itertools.islice(StreamReader(self._file, skip_magic=True).records,
                                        self._count)
        finally:
            self._file.seek(0, os.SEEK_END)

    def close(self) -> None:
        """Delete the file (it has no name: it goes with the process in any case)."""
        self._file.close()


def _spill_chunk_indices(writer: Writer, directory: Path) -> SpilledChunkIndices:
    """Swap ``writer``'s in-memory chunk index list for a :class:`SpilledChunkIndices`."""
    attribute = '_Writer__chunk_indices'
    if not isinstance(getattr(writer, attribute, None), list):
        raise BagError(f'mcap {LIBRARY_IDENTIFIER} has no chunk index list to spill; '
                       'install the pinned mcap version (requirements.txt)')
    try:
        spilled = SpilledChunkIndices(directory)
    except OSError as err:
        raise BagError(f'cannot create a temporary file in {directory}: {err.strerror or err}') \
            from err
    setattr(writer, attribute, spilled)
    return spilled


class BagWriter:
    """
    Write one rosbag2 bag folder (MCAP storage); a context manager.

    :param path: the bag folder to create; it must not exist. Missing parents are created.
    :param compression: chunk compression, ``'none'``, ``'zstd'`` or ``'lz4'``.
    :param chunk_size: bytes of messages collected before a chunk is written (B).
    :param ros_distro: the ``ros_distro`` written into the metadata.
    :param share_dirs: ``<prefix>/share`` folders searched for message definitions; default
        :func:`robust_adaptive_control.recording.schema.default_share_dirs`.
    :raises BagError: the folder exists or cannot be created, or an argument is invalid.
    """

    def __init__(self, path: str | os.PathLike, compression: str = 'none',
                 chunk_size: int = DEFAULT_CHUNK_SIZE, ros_distro: str = 'jazzy',
                 share_dirs: Sequence[str | os.PathLike] | None = None) -> None:
        if compression not in _COMPRESSION:
            raise BagError(f'compression {compression!r} is not one of none, zstd, lz4')
        if not isinstance(chunk_size, int) or chunk_size <= 0:
            raise BagError(f'chunk_size must be a positive number of bytes, got {chunk_size!r}')
        self._path = Path(path)
        if not self._path.name:
            raise BagError(f'bag path {str(path)!r} has no folder name')
        self._mcap_path = self._path / f'{self._path.name}_0.mcap'
        self._compression = compression
        self._ros_distro = ros_distro
        self._share_dirs = share_dirs
        self._topics: dict[str, _Topic] = {}
        self._schema_ids: dict[str, int] = {}
        self._first_ns = _MAX_U64
        self._last_ns = 0
        self._closed_reason = ''
        self._file = self._create_file()
        self._writer: Writer | None = Writer(
            self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._chunk_indices = _spill_chunk_indices(self._writer, self._path)
        try:
            self._writer.start(profile=PROFILE, library=LIBRARY)
            self._writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(
                self._metadata())})
        except OSError as err:
            self._fail(err)

    def _create_file(self) -> BinaryIO:
        if self._path.exists():
            raise BagError(f'bag folder {self._path} exists already: choose a new output path')
        try:
            self._path.mkdir(parents=True)
            return open(self._mcap_path, 'xb')
        except OSError as err:
            reason = err.strerror or err
            raise BagError(f'cannot create bag folder {self._path}: {reason}') from err

    @property
    def path(self) -> Path:
        """The bag folder."""
        return self._path

    @property
    def mcap_path(self) -> Path:
        """The ``<name>_0.mcap`` storage file inside the bag folder."""
        return self._mcap_path

    @property
    def is_open(self) -> bool:
        """True until :meth:`close` or a write error."""
        return self._writer is not None

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic (topics without messages included)."""
        return {name: topic.count for name, topic in self._topics.items()}

    def add_topic(self, name: str, type_name: str,
                  offered_qos_profiles: Sequence[Mapping[str, Any]] | None = None,
                  type_hash: str | None = None, *,
                  definition: tuple[str, str | bytes] | None = None) -> None:
        """
        Register a topic: an MCAP channel (and its type's schema the first time it appears).

        :param name: the topic name as it is to be stored, normally fully qualified
            (``/joint_states``).
        :param type_name: ``pkg/msg/Type`` (``pkg/Type`` is accepted and expanded).
        :param offered_qos_profiles: one QoS profile per publisher (see :func:`qos_to_v9`);
            ``None`` for none known.
        :param type_hash: ``RIHS01_...`` or ``''``; ``None`` looks the hash up in the installed
            ``.json`` type description (:func:`schema.type_hash`).
        :param definition: ``(encoding, text)`` of the schema to store instead of the installed
            definition (used to copy bags recorded elsewhere).
        :raises BagError: the topic exists already, its type is unknown, or the bag is closed.
        """
        writer = self._open_writer()
        if not isinstance(name, str) or not name:
            raise BagError(f'topic name must be a non-empty string, got {name!r}')
        if name in self._topics:
            raise BagError(f'topic {name} is registered already')
        full_type = schema.normalize_type_name(type_name)
        qos = [qos_to_v9(profile) for profile in offered_qos_profiles or ()]
        if type_hash is None:
            type_hash = schema.type_hash(full_type, self._share_dirs)
        type_hash = '' if type_hash == 'INVALID' else type_hash
        try:
            schema_id = self._schema_id(writer, full_type, definition)
            channel_id = writer.register_channel(
                name, SERIALIZATION_FORMAT, schema_id,
                {'offered_qos_profiles': dump_yaml(qos), 'topic_type_hash': type_hash})
        except OSError as err:
            self._fail(err)
        self._topics[name] = _Topic(name, full_type, qos, type_hash, channel_id)

    def _schema_id(self, writer: Writer, full_type: str,
                   definition: tuple[str, str | bytes] | None) -> int:
        schema_id = self._schema_ids.get(full_type)
        if schema_id is None:
            encoding, text = definition or schema.schema_definition(full_type, self._share_dirs)
            data = text if isinstance(text, bytes) else text.encode('utf-8', 'surrogateescape')
            schema_id = writer.register_schema(full_type, encoding, data)
            self._schema_ids[full_type] = schema_id
        return schema_id

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """
        Append one serialized message (the 1 kHz path: a few microseconds of Python).

        :param topic: a topic registered with :meth:`add_topic`.
        :param data: the CDR-serialized message.
        :param log_time_ns: receive time, integer nanoseconds since the epoch (ns).
        :param publish_time_ns: send time (ns); default ``log_time_ns``.
        :raises BagError: unknown topic, invalid time or data, the bag is closed, or the
            operating system refused the write (disk full); in the last case everything
            complete so far is on disk and :func:`~robust_adaptive_control.recording.recover.
            recover_bag` makes a readable bag of it.
        """
        entry = self._topics.get(topic)
        writer = self._writer
        if entry is None or writer is None:
            raise self._write_refusal(topic)
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        # A bad value would leave half a record in the open chunk: check before the mcap call.
        check_message(topic, data, log_time_ns, publish_time_ns)
        try:
            writer.add_message(entry.channel_id, log_time_ns, data, publish_time_ns)
        except OSError as err:
            self._fail(err)
        entry.count += 1
        if log_time_ns < self._first_ns:
            self._first_ns = log_time_ns
        if log_time_ns > self._last_ns:
            self._last_ns = log_time_ns

    def _write_refusal(self, topic: str) -> BagError:
        if self._writer is None:
            return BagError(self._closed_reason or f'bag {self._path} is closed')
        return BagError(f'topic {topic!r} is not registered in bag {self._path} (add_topic first)')

    def _open_writer(self) -> Writer:
        if self._writer is None:
            raise BagError(self._closed_reason or f'bag {self._path} is closed')
        return self._writer

    def flush(self) -> None:
        """
        Close the open chunk and flush it to the operating system (not fsync).

        Call it every 0.1 to 0.25 s while recording: a process killed then loses at most that
        much (docs/recording.md).

        :raises BagError: the bag is closed, or the write failed (disk full).
        """
        writer = self._open_writer()
        try:
            writer.flush()
        except OSError as err:
            self._fail(err)

    def close(self) -> None:
        """
        Finish the bag: the ``rosbag2`` metadata record, MCAP summary and footer, metadata.yaml.

        Closing twice, or after a write error, does nothing more.

        :raises BagError: the write failed (disk full); the complete part stays recoverable.
        """
        writer = self._writer
        if writer is None:
            return
        metadata = self._metadata()
        try:
            writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(metadata)})
            writer.finish()
            self._file.close()
            self._chunk_indices.close()
            temporary = self._path / (METADATA_FILE + '.tmp')
            temporary.write_text(dump_yaml({METADATA_TOP_KEY: metadata}) + '\n',
                                 encoding='utf-8')
            os.replace(temporary, self._path / METADATA_FILE)
        except OSError as err:
            self._fail(err)
        self._writer = None
        self._closed_reason = f'bag {self._path} is closed'

    def _fail(self, err: OSError) -> NoReturn:
        """Keep what is on disk, refuse further writes, and raise a BagError that says why."""
        self._writer = None
        self._chunk_indices.close()
        try:
            self._file.close()
        except OSError:
            # The buffered tail could not be written either; the complete records before it are
            # on disk, and recover_bag stops at the first incomplete one.
            pass
        total = sum(topic.count for topic in self._topics.values())
        self._closed_reason = (
            f'writing bag {self._path} failed ({err.strerror or err}; disk full?) after '
            f'{total} messages; recording stopped. The complete chunks are in {self._mcap_path}: '
            f'run `recover_bag {self._mcap_path}` to make a readable bag of them')
        raise BagError(self._closed_reason) from err

    def _metadata(self) -> dict[str, Any]:
        """Build the bag metadata (version 9) with every key rosbag2's reader needs."""
        total = sum(topic.count for topic in self._topics.values())
        start = self._first_ns if total else 0
        duration = self._last_ns - self._first_ns if total else 0
        file_name = self._mcap_path.name
        return {
            'version': METADATA_VERSION,
            'storage_identifier': STORAGE_IDENTIFIER,
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': total,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': topic.name,
                    'type': topic.type_name,
                    'serialization_format': SERIALIZATION_FORMAT,
                    'offered_qos_profiles': topic.qos,
                    'type_description_hash': topic.type_hash},
                 'message_count': topic.count}
                for topic in self._topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [file_name],
            'files': [{'path': file_name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': total}],
            'custom_data': None,
            'ros_distro': self._ros_distro,
        }

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


class BackgroundBagWriter:
    """
    A :class:`BagWriter` fed through a queue and written by its own thread.

    :meth:`write` only checks and queues the message (about 1 us), so the thread that
    takes messages from DDS never waits for the disk: a ``write()`` system call can block for
    hundreds of milliseconds when the machine writes a lot (measured: 0.5 s), longer than DDS
    buffers a 1 kHz topic. The thread writes the queue every ``POLL_PERIOD`` and flushes every
    ``flush_period``. A write error (disk full) stops it; the next :meth:`write`,
    :meth:`check` or :meth:`close` raises it.

    :param writer: an open bag writer; this object owns it from now on.
    :param flush_period: period of :meth:`BagWriter.flush` (s).
    :param max_queue: messages allowed to wait; further ones are refused and counted in
        :attr:`dropped` (a disk far slower than the message rate).
    """

    POLL_PERIOD = 0.005  # s

    def __init__(self, writer: BagWriter, flush_period: float = 0.1,
                 max_queue: int = 1_000_000) -> None:
        self._writer = writer
        self._flush_period = flush_period
        self._max_queue = max_queue
        self._queue: deque[tuple[str, Any, int, int]] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._topics: set[str] = set()
        self._error: BagError | None = None
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name='bag_writer', daemon=True)
        self._thread.start()

    @property
    def path(self) -> Path:
        """The bag folder."""
        return self._writer.path

    @property
    def error(self) -> BagError | None:
        """The error that stopped the writing thread, or None."""
        return self._error

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written to the file so far, per topic (queued ones not yet counted)."""
        with self._lock:
            return self._writer.message_counts

    @property
    def queued(self) -> int:
        """Messages waiting for the writing thread."""
        return len(self._queue)

    def add_topic(self, name: str, type_name: str,
                  offered_qos_profiles: Sequence[Mapping[str, Any]] | None = None,
                  type_hash: str | None = None, *,
                  definition: tuple[str, str | bytes] | None = None) -> None:
        """
        Register a topic; the arguments of :meth:`BagWriter.add_topic`.

        :raises BagError: as :meth:`BagWriter.add_topic`, or the writing thread failed.
        """
        self.check()
        with self._lock:
            self._writer.add_topic(name, type_name, offered_qos_profiles, type_hash,
                                   definition=definition)
            self._topics.add(name)

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """
        Queue one serialized message; the arguments of :meth:`BagWriter.write`.

        :raises BagError: unknown topic, invalid message, the writer is closed or failed.
        """
        if topic not in self._topics or self._error is not None or self._stop.is_set():
            raise self._refusal(topic)
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        check_message(topic, data, log_time_ns, publish_time_ns)
        if len(self._queue) >= self._max_queue:
            self.dropped += 1
            return
        self._queue.append((topic, data, log_time_ns, publish_time_ns))

    def _refusal(self, topic: str) -> BagError:
        if self._error is not None:
            return self._error
        if self._stop.is_set():
            return BagError(f'bag {self.path} is closed')
        return BagError(f'topic {topic!r} is not registered in bag {self.path} (add_topic first)')

    def check(self) -> None:
        """
        Raise the writing thread's error, if it stopped on one.

        :raises BagError: the error (disk full), with the file to recover.
        """
        if self._error is not None:
            raise self._error

    def close(self) -> None:
        """
        Write what is queued, finish the bag and stop the thread (later calls only re-check).

        :raises BagError: the writing thread failed (then the bag needs recover_bag).
        """
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self.check()

    def _drain(self) -> None:
        queue, write = self._queue, self._writer.write
        with self._lock:
            while queue:
                write(*queue.popleft())

    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_period
        try:
            while not self._stop.wait(self.POLL_PERIOD):
                self._drain()
                if time.monotonic() >= next_flush:
                    with self._lock:
                        self._writer.flush()
                    next_flush = time.monotonic() + self._flush_period
            self._drain()
            with self._lock:
                self._writer.close()
        except BagError as err:
            self._error = err
        except Exception as err:  # a thread must hand every failure to its owner
            self._error = BagError(f'the bag writing thread failed: {err!r}')

    def __enter__(self) -> 'BackgroundBagWriter':
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()
