"""
A minimal reader of plain CDR for the run's message types, without ROS.

:class:`CdrReader` reads the primitives; the parsers read the fixed layouts of the types a run
records (``JointState``, ``Float64MultiArray``, ``JointTrajectory``, ``PointStamped``,
``DiagnosticStatus`` and ``DiagnosticArray``). Several times faster than schema-driven decoding
at one message per control step; the bag analysis reads every message through them. The fast
little-endian readers at the end (:func:`read_joint_state`, :func:`read_joint_trajectory`) are
the controller's: a few microseconds per state, with every length checked.
"""

from __future__ import annotations

import struct
from typing import Any
from typing import NamedTuple

from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.units import NS_PER_S


class CdrReader:
    """
    Minimal reader of plain CDR (XCDR1, either byte order) for the run's five message types.

    ``mcap_ros2`` decodes any type from its schema but costs tens of microseconds per message
    (milliseconds per reference window); ``joint_states``, ``controller/state`` and
    ``effort_commands`` carry one message per control step (150 000 each in a 150 s joint run),
    so the fixed layouts of the types in :data:`ROLES` are read here with
    :func:`struct.unpack_from` (the topic types are checked first). Alignment follows
    ``mcap_ros2``: each primitive is aligned to its size relative to the end of the 4-byte
    encapsulation header; an empty sequence has no padding.

    :param data: the serialized message, encapsulation header included.
    :raises BagError: not plain CDR.
    """

    __slots__ = ('data', 'offset', 'order')

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] not in _CDR_ORDER:
            raise BagError(f'a message is not plain CDR (encapsulation {bytes(data[:4])!r})')
        self.data = data
        self.order = _CDR_ORDER[data[1]]
        self.offset = 4

    def _align(self, size: int) -> None:
        self.offset += -(self.offset - 4) % size

    def uint8(self) -> int:
        """Read an unsigned 8-bit integer (``byte``, ``uint8``)."""
        value = self.data[self.offset]
        self.offset += 1
        return value

    def _scalar(self, code: str, size: int) -> Any:
        """Read one aligned primitive of ``struct`` format ``code`` and ``size`` bytes."""
        self._align(size)
        value = struct.unpack_from(self.order + code, self.data, self.offset)[0]
        self.offset += size
        return value

    def uint32(self) -> int:
        """Read an unsigned 32-bit integer."""
        return self._scalar('I', 4)

    def int32(self) -> int:
        """Read a signed 32-bit integer."""
        return self._scalar('i', 4)

    def string(self) -> str:
        """Read a string (uint32 length including the terminating NUL, then the bytes)."""
        length = self.uint32()
        end = self.offset + length
        if end > len(self.data):
            raise struct.error('string runs past the end of the message')
        text = bytes(self.data[self.offset:max(self.offset, end - 1)]).decode('utf-8')
        self.offset = end
        return text

    def strings(self) -> tuple[str, ...]:
        """Read a sequence of strings."""
        return tuple(self.string() for _ in range(self.uint32()))

    def float64s(self) -> tuple[float, ...]:
        """Read a sequence of float64."""
        count = self.uint32()
        if count == 0:
            return ()
        self._align(8)
        values = struct.unpack_from(f'{self.order}{count}d', self.data, self.offset)
        self.offset += 8 * count
        return values

    def float64(self) -> float:
        """Read a float64."""
        return self._scalar('d', 8)

    def stamp_ns(self) -> int:
        """Read a ``builtin_interfaces/Time`` (or ``Duration``) as integer nanoseconds."""
        sec = self.int32()
        return sec * NS_PER_S + self.uint32()


_CDR_ORDER = {0x00: '>', 0x01: '<'}  # CDR_BE, CDR_LE


class JointStateParser:
    """
    Read serialized ``sensor_msgs/msg/JointState`` messages of one topic.

    The names of consecutive messages rarely change, so the bytes of the last name block are
    kept: when the next message repeats them, the names are not decoded again.
    """

    def __init__(self) -> None:
        self._block = b''
        self._names: tuple[str, ...] = ()

    def __call__(self, data: bytes) -> tuple[int, tuple[str, ...], tuple[float, ...],
                                             tuple[float, ...], tuple[float, ...]]:
        """
        Read one message.

        :param data: CDR bytes.
        :return: ``(stamp_ns, name, position, velocity, effort)``.
        :raises struct.error: the data end early.
        """
        cdr = CdrReader(data)
        stamp = cdr.stamp_ns()
        cdr.string()  # header.frame_id
        start = cdr.offset
        block = self._block
        if block and data[start:start + len(block)] == block:
            cdr.offset = start + len(block)
        else:
            self._names = cdr.strings()
            self._block = bytes(data[start:cdr.offset])
        return stamp, self._names, cdr.float64s(), cdr.float64s(), cdr.float64s()


ANSWER_PREFIX = 'answers_ns:'
"""Label prefix of the one layout dimension of a tagged ``effort_commands`` message: the stamp
(ns) of the state it answers, or ``none`` (docs/simulator.md, "Effort commands: the answer
tag"). The controller writes it (:mod:`..nodes.conversions`), the bag analysis reads it."""


def parse_float64_array(data: bytes) -> tuple[float, ...]:
    """
    Read the ``data`` of a serialized ``std_msgs/msg/Float64MultiArray`` (layout skipped).

    :param data: CDR bytes.
    :return: the values.
    :raises struct.error: the data end early.
    """
    return parse_labelled_float64_array(data)[1]


def parse_labelled_float64_array(data: bytes) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """
    Read a serialized ``std_msgs/msg/Float64MultiArray``: its dimension labels and its data.

    :param data: CDR bytes.
    :return: ``(labels of layout.dim, values)``.
    :raises struct.error: the data end early.
    """
    cdr = CdrReader(data)
    labels = []
    for _ in range(cdr.uint32()):  # layout.dim[]: label, size, stride
        labels.append(cdr.string())
        cdr.uint32()
        cdr.uint32()
    cdr.uint32()  # layout.data_offset
    return tuple(labels), cdr.float64s()


def answered_stamp(labels: tuple[str, ...]) -> int:
    """
    Return the stamp (ns) a command's tag names, or -1 (untagged, ``none`` or malformed).

    :param labels: the layout labels of the command (:func:`parse_labelled_float64_array`).
    """
    if not labels or not labels[0].startswith(ANSWER_PREFIX):
        return -1
    text = labels[0][len(ANSWER_PREFIX):]
    return int(text) if text.isdigit() else -1


def parse_joint_trajectory(data: bytes) -> tuple[tuple[str, ...], tuple[list, list, list, list]]:
    """
    Read a serialized ``trajectory_msgs/msg/JointTrajectory`` (a ``reference`` window).

    :param data: CDR bytes.
    :return: ``(joint_names, (times, positions, velocities, accelerations))``: times in s
        (header stamp + time_from_start, summed in whole nanoseconds), one tuple of floats per
        point in each of the other lists; the points' effort is skipped.
    :raises struct.error: the data end early.
    """
    cdr = CdrReader(data)
    start = cdr.stamp_ns()
    cdr.string()  # header.frame_id
    names = cdr.strings()
    times: list[float] = []
    positions: list[tuple[float, ...]] = []
    velocities: list[tuple[float, ...]] = []
    accelerations: list[tuple[float, ...]] = []
    for _ in range(cdr.uint32()):
        positions.append(cdr.float64s())
        velocities.append(cdr.float64s())
        accelerations.append(cdr.float64s())
        cdr.float64s()  # effort
        times.append((start + cdr.stamp_ns()) / NS_PER_S)
    return names, (times, positions, velocities, accelerations)


def parse_point_stamped(data: bytes) -> tuple[int, float, float]:
    """
    Read a serialized ``geometry_msgs/msg/PointStamped``.

    :param data: CDR bytes.
    :return: ``(stamp_ns, x, y)`` (ns, m, m).
    :raises struct.error: the data end early.
    """
    cdr = CdrReader(data)
    stamp = cdr.stamp_ns()
    cdr.string()  # header.frame_id
    return stamp, cdr.float64(), cdr.float64()


class DiagnosticStatus(NamedTuple):
    """A ``diagnostic_msgs/msg/DiagnosticStatus`` as read from the bag."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: dict[str, str]


def parse_diagnostic_status(data: bytes) -> DiagnosticStatus:
    """
    Read a serialized ``diagnostic_msgs/msg/DiagnosticStatus`` (``simulator/status``).

    :param data: CDR bytes.
    :return: level, name, message, hardware_id and the ``values`` as ``{key: value}`` (a
        repeated key keeps its last value).
    :raises struct.error: the data end early.
    """
    return _read_status(CdrReader(data))


def parse_diagnostic_array(data: bytes) -> tuple[DiagnosticStatus, ...]:
    """
    Read a serialized ``diagnostic_msgs/msg/DiagnosticArray`` (``diagnostics``): its statuses.

    :param data: CDR bytes.
    :raises struct.error: the data end early.
    """
    cdr = CdrReader(data)
    cdr.stamp_ns()
    cdr.string()  # header.frame_id
    return tuple(_read_status(cdr) for _ in range(cdr.uint32()))


def _read_status(cdr: CdrReader) -> DiagnosticStatus:
    if cdr.offset >= len(cdr.data):
        raise struct.error('the message ends before its level')
    level = cdr.uint8()
    name, message, hardware_id = cdr.string(), cdr.string(), cdr.string()
    values = {}
    for _ in range(cdr.uint32()):
        key = cdr.string()
        values[key] = cdr.string()
    return DiagnosticStatus(level, name, message, hardware_id, values)


# ---------------------------------------------------------------- fast little-endian readers
# The controller's raw subscriptions (1 kHz joint_states, 20 Hz reference windows): inlined
# struct calls, little-endian only (what DDS delivers here), every length checked. Measured: a
# JointState in about 3 us (rclpy's deserialization about 25 us), a 101-point window in about
# 0.2 ms (0.96 ms with :class:`CdrReader`, 2 ms as rclpy message objects).

_U32 = struct.Struct('<I')
_TIME = struct.Struct('<iI')
_CDR_LE = b'\x00\x01'  # encapsulation: plain CDR, little endian


def _align(offset: int, size: int) -> int:
    """Next offset aligned to ``size`` bytes, counted from the end of the 4-byte encapsulation."""
    return 4 + (offset - 4 + size - 1) // size * size


def _string(data: bytes, offset: int) -> tuple[str, int]:
    offset = _align(offset, 4)
    (length,) = _U32.unpack_from(data, offset)
    start = offset + 4
    if length == 0 or start + length > len(data):
        raise ValueError('malformed message: a string overruns the data')
    return data[start:start + length - 1].decode(), start + length


def _doubles(data: bytes, offset: int) -> tuple[tuple[float, ...], int]:
    offset = (offset + 3) & ~3
    (count,) = _U32.unpack_from(data, offset)
    offset += 4
    if not count:
        return (), offset
    offset = 4 + ((offset - 4 + 7) & ~7)
    return struct.unpack_from(f'<{count}d', data, offset), offset + 8 * count


def read_joint_state(data: bytes, with_effort: bool) -> tuple[int, int, tuple[str, ...],
                                                          tuple[float, ...], tuple[float, ...],
                                                          tuple[float, ...]]:
    """
    Read a serialized ``sensor_msgs/JointState`` (little-endian CDR): the 1 kHz fast path.

    :param with_effort: read the ``effort`` array too (else it comes back empty).
    :return: ``(sec, nanosec, names, positions, velocities, efforts)``.
    :raises ValueError: when the bytes are not a JointState.
    """
    if data[:2] != _CDR_LE:
        raise ValueError(f'unsupported encapsulation {bytes(data[:2]).hex()} (expected 0001)')
    try:
        sec, nanosec, names, offset = _header_and_names(data)
        positions, offset = _doubles(data, offset)
        velocities, offset = _doubles(data, offset)
        efforts = _doubles(data, offset)[0] if with_effort else ()
    except (struct.error, UnicodeDecodeError, ValueError) as err:
        raise ValueError(f'malformed JointState message: {err}') from None
    return sec, nanosec, names, positions, velocities, efforts


def read_joint_trajectory(data: bytes) -> tuple[tuple[str, ...], tuple[list, list, list, list]]:
    """
    Read a serialized ``trajectory_msgs/JointTrajectory`` (little-endian CDR): a reference window.

    :return: ``(joint_names, (times, positions, velocities, accelerations))``, times in s (stamp
        + time_from_start); every point has one value per name.
    :raises ValueError: with a sentence naming the defect.
    """
    if data[:2] != _CDR_LE:
        raise ValueError(f'unsupported encapsulation {bytes(data[:2]).hex()} (expected 0001)')
    try:
        return _parse_trajectory(data)
    except (struct.error, UnicodeDecodeError) as err:
        raise ValueError(f'malformed JointTrajectory message: {err}') from None


def _header_and_names(data: bytes) -> tuple[int, int, tuple[str, ...], int]:
    """Read header.stamp, skip header.frame_id, read a string sequence; the offset after it."""
    sec, nanosec = _TIME.unpack_from(data, 4)
    _, offset = _string(data, 12)  # header.frame_id
    offset = _align(offset, 4)
    (count,) = _U32.unpack_from(data, offset)
    offset += 4
    names = []
    for _ in range(count):
        name, offset = _string(data, offset)
        names.append(name)
    return sec, nanosec, tuple(names), offset


def _parse_trajectory(data: bytes) -> tuple[tuple[str, ...], tuple[list, list, list, list]]:
    sec, nanosec, names, offset = _header_and_names(data)
    stamp_ns = sec * NS_PER_S + nanosec
    if not names:
        raise ValueError('joint_names is empty; the reference needs its component names')
    n = len(names)
    offset = _align(offset, 4)
    (points,) = _U32.unpack_from(data, offset)
    offset += 4
    return names, _parse_points(data, offset, points, n, stamp_ns)


def _parse_points(data: bytes, offset: int, points: int, n: int,
                  stamp_ns: int) -> tuple[list, list, list, list]:
    """Read the points of a JointTrajectory, inlined for speed (one struct call per array)."""
    u32 = _U32.unpack_from
    time_of = _TIME.unpack_from
    vector = struct.Struct(f'<{n}d').unpack_from
    size = 8 * n
    window: tuple[list, list, list, list] = ([], [], [], [])
    times, columns = window[0], window[1:]
    for i in range(points):
        for field, column in zip(('positions', 'velocities', 'accelerations'), columns,
                                 strict=True):
            offset = (offset + 3) & ~3
            (count,) = u32(data, offset)
            if count != n:
                raise ValueError(
                    f'points[{i}].{field} has {count} values; joint_names has {n}')
            offset = 4 + ((offset + 7) & ~7)  # count, then doubles aligned to 8 past the header
            column.append(vector(data, offset))
            offset += size
        offset = (offset + 3) & ~3
        (effort,) = u32(data, offset)
        offset += 4
        if effort:
            offset = 4 + ((offset - 4 + 7) & ~7) + 8 * effort
        offset = (offset + 3) & ~3
        t_sec, t_nanosec = time_of(data, offset)
        offset += 8
        times.append((stamp_ns + t_sec * NS_PER_S + t_nanosec) / NS_PER_S)
    return window
