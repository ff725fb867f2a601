"""
JointTrajectory <-> reference windows (``planning.reference_stream.Window``), and fast readers.

The readers of serialized (CDR) messages serve the controller's raw subscriptions: its
``reference`` windows and its 1 kHz ``joint_states``.

The ``reference`` topic (team interface contract): ``header.stamp`` is the time of the first
point, each point carries positions, velocities, accelerations (one value per name in
``joint_names``) and ``time_from_start`` relative to the stamp. Times are converted through whole
nanoseconds, so the sample times of ``planning.reference_stream.sample_window`` (which are whole
nanoseconds) come back bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
import struct

from builtin_interfaces.msg import Duration
from builtin_interfaces.msg import Time
from robust_adaptive_control.planning.reference_stream import Window
from robust_adaptive_control.units import NS_PER_S
from trajectory_msgs.msg import JointTrajectory
from trajectory_msgs.msg import JointTrajectoryPoint

_U32 = struct.Struct('<I')
_TIME = struct.Struct('<iI')
_CDR_LE = b'\x00\x01'  # encapsulation: plain CDR, little endian

ARM_REFERENCE_NAMES = ('x', 'y')
"""``joint_names`` of the Cartesian tip reference (m, m/s, m/s^2 in the arm base frame)."""
JOINT_REFERENCE_NAMES = ('r',)
"""``joint_names`` of the MRAC reference input r(t) (rad, rad/s, rad/s^2)."""


def _split_ns(ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(ns, NS_PER_S)
    return sec, nanosec


def window_to_trajectory(window: Window | tuple, joint_names: Sequence[str],
                         frame_id: str = '') -> JointTrajectory:
    """
    Build the ``reference`` message of one window.

    :param window: ``(times, positions, velocities, accelerations)``; times in s (whole
        nanoseconds are kept exactly), one tuple of ``len(joint_names)`` floats per sample.
    :param joint_names: component names, e.g. :data:`ARM_REFERENCE_NAMES`.
    :param frame_id: ``header.frame_id`` (the arm base frame for the tip reference).
    :return: a JointTrajectory with ``header.stamp`` = first time and one point per sample.
    :raises ValueError: when the window is empty or a sample has the wrong number of values.
    """
    times, positions, velocities, accelerations = window
    if not len(times):
        raise ValueError('a reference window needs at least one sample')
    names = list(joint_names)
    msg = JointTrajectory(joint_names=names)
    msg.header.frame_id = frame_id
    start_ns = round(times[0] * NS_PER_S)
    sec, nanosec = _split_ns(start_ns)
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    points = []
    for i, t in enumerate(times):
        values = (positions[i], velocities[i], accelerations[i])
        for field, value in zip(('positions', 'velocities', 'accelerations'), values,
                                strict=True):
            if len(value) != len(names):
                raise ValueError(f'{field}[{i}] has {len(value)} values for {len(names)} names')
        sec, nanosec = _split_ns(round(t * NS_PER_S) - start_ns)
        points.append(JointTrajectoryPoint(
            positions=list(values[0]), velocities=list(values[1]),
            accelerations=list(values[2]),
            time_from_start=Duration(sec=sec, nanosec=nanosec)))
    msg.points = points
    return msg


def trajectory_to_window(msg: JointTrajectory) -> tuple[tuple[str, ...], Window]:
    """
    Read a ``reference`` message back into names and a window.

    Only the structure is checked here (every point has positions, velocities and
    accelerations, one value per name); finiteness and increasing times are checked when the
    window is merged into a ``planning.reference_stream.ReferenceBuffer``.

    :param msg: the JointTrajectory.
    :return: ``(joint_names, window)`` with times in s (stamp + time_from_start).
    :raises ValueError: with a sentence naming the defective field.
    """
    names = tuple(msg.joint_names)
    if not names:
        raise ValueError('joint_names is empty; the reference needs its component names')
    n = len(names)
    stamp_ns = msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec
    window = Window([], [], [], [])
    for i, point in enumerate(msg.points):
        values = (point.positions, point.velocities, point.accelerations)
        for field, value in zip(('positions', 'velocities', 'accelerations'), values,
                                strict=True):
            if len(value) != n:
                raise ValueError(
                    f'points[{i}].{field} has {len(value)} values; joint_names has {n}')
        offset = point.time_from_start
        window.times.append((stamp_ns + offset.sec * NS_PER_S + offset.nanosec) / NS_PER_S)
        window.positions.append(tuple(values[0]))
        window.velocities.append(tuple(values[1]))
        window.accelerations.append(tuple(values[2]))
    return names, window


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


def serialized_joint_state(data: bytes) -> tuple[int, int, tuple[str, ...], tuple[float, ...],
                                                 tuple[float, ...]]:
    """
    Read stamp, names, positions and velocities of a serialized ``sensor_msgs/JointState``.

    The controller's 1 kHz input: about 3 us against about 25 us for rclpy's deserialization
    into a message object (measured). ``effort`` is not read (see
    :func:`serialized_joint_state_effort`).

    :param data: the serialized message (little-endian CDR, as a raw subscription gives it).
    :return: ``(sec, nanosec, names, positions, velocities)``; the arrays as the sender made
        them (their lengths are for the caller to check).
    :raises ValueError: when the bytes are not a JointState.
    """
    sec, nanosec, names, positions, velocities, _ = _joint_state(data, False)
    return sec, nanosec, names, positions, velocities


def serialized_joint_state_effort(data: bytes) -> tuple[int, int, tuple[str, ...],
                                                        tuple[float, ...], tuple[float, ...],
                                                        tuple[float, ...]]:
    """
    :func:`serialized_joint_state` plus the ``effort`` array (the fail-over law's input).

    :return: ``(sec, nanosec, names, positions, velocities, efforts)``.
    :raises ValueError: when the bytes are not a JointState.
    """
    return _joint_state(data, True)


def _joint_state(data: bytes, with_effort: bool) -> tuple[int, int, tuple[str, ...],
                                                          tuple[float, ...], tuple[float, ...],
                                                          tuple[float, ...]]:
    if data[:2] != _CDR_LE:
        raise ValueError(f'unsupported encapsulation {bytes(data[:2]).hex()} (expected 0001)')
    try:
        sec, nanosec = _TIME.unpack_from(data, 4)
        _, offset = _string(data, 12)  # header.frame_id
        offset = (offset + 3) & ~3
        (count,) = _U32.unpack_from(data, offset)
        offset += 4
        names = []
        for _ in range(count):
            name, offset = _string(data, offset)
            names.append(name)
        positions, offset = _doubles(data, offset)
        velocities, offset = _doubles(data, offset)
        efforts = _doubles(data, offset)[0] if with_effort else ()
    except (struct.error, UnicodeDecodeError, ValueError) as err:
        raise ValueError(f'malformed JointState message: {err}') from None
    return sec, nanosec, tuple(names), positions, velocities, efforts


def serialized_trajectory_to_window(data: bytes) -> tuple[tuple[str, ...], Window]:
    """
    :func:`trajectory_to_window` straight from the serialized (CDR) message.

    For a raw subscription: it skips building one Python message object per point, which
    costs about 2 ms for a 101-point window against about 0.2 ms here (measured). Same result
    and the same checks as :func:`trajectory_to_window`.

    :param data: the serialized JointTrajectory (little-endian CDR, as DDS delivers it here).
    :return: ``(joint_names, window)`` with times in s (stamp + time_from_start).
    :raises ValueError: with a sentence naming the defect.
    """
    if data[:2] != _CDR_LE:
        raise ValueError(f'unsupported encapsulation {bytes(data[:2]).hex()} (expected 0001)')
    try:
        return _parse_trajectory(data)
    except (struct.error, UnicodeDecodeError) as err:
        raise ValueError(f'malformed JointTrajectory message: {err}') from None


def _parse_trajectory(data: bytes) -> tuple[tuple[str, ...], Window]:
    sec, nanosec = _TIME.unpack_from(data, 4)
    stamp_ns = sec * NS_PER_S + nanosec
    _, offset = _string(data, 12)  # header.frame_id
    offset = _align(offset, 4)
    (count,) = _U32.unpack_from(data, offset)
    offset += 4
    names = []
    for _ in range(count):
        name, offset = _string(data, offset)
        names.append(name)
    if not names:
        raise ValueError('joint_names is empty; the reference needs its component names')
    n = len(names)
    offset = _align(offset, 4)
    (points,) = _U32.unpack_from(data, offset)
    offset += 4
    return tuple(names), _parse_points(data, offset, points, n, stamp_ns)


def _parse_points(data: bytes, offset: int, points: int, n: int, stamp_ns: int) -> Window:
    """Read the points of a JointTrajectory, inlined for speed (one struct call per array)."""
    u32 = _U32.unpack_from
    time_of = _TIME.unpack_from
    vector = struct.Struct(f'<{n}d').unpack_from
    size = 8 * n
    window = Window([], [], [], [])
    times, columns = window.times, window[1:]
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
