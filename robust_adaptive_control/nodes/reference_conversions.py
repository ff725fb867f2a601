"""
JointTrajectory <-> reference windows (``planning.reference_stream.Window``), and fast readers.

The readers of serialized (CDR) messages serve the controller's raw subscriptions: its
``reference`` windows and its 1 kHz ``joint_states`` (the byte-level parsing is
:mod:`robust_adaptive_control.recording.cdr`'s fast path; here the results become messages'
values and windows).

The ``reference`` topic (team interface contract): ``header.stamp`` is the time of the first
point, each point carries positions, velocities, accelerations (one value per name in
``joint_names``) and ``time_from_start`` relative to the stamp. Times are converted through whole
nanoseconds, so the sample times of ``planning.reference_stream.sample_window`` (which are whole
nanoseconds) come back bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

from builtin_interfaces.msg import Duration
from builtin_interfaces.msg import Time
from robust_adaptive_control.planning.reference_stream import ARM_REFERENCE_NAMES  # noqa: F401
from robust_adaptive_control.planning.reference_stream import JOINT_REFERENCE_NAMES  # noqa: F401
from robust_adaptive_control.planning.reference_stream import Window
from robust_adaptive_control.recording import cdr
from robust_adaptive_control.units import NS_PER_S
from trajectory_msgs.msg import JointTrajectory
from trajectory_msgs.msg import JointTrajectoryPoint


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
    sec, nanosec, names, positions, velocities, _ = cdr.read_joint_state(data, False)
    return sec, nanosec, names, positions, velocities


def serialized_joint_state_effort(data: bytes) -> tuple[int, int, tuple[str, ...],
                                                        tuple[float, ...], tuple[float, ...],
                                                        tuple[float, ...]]:
    """
    :func:`serialized_joint_state` plus the ``effort`` array (the fail-over law's input).

    :return: ``(sec, nanosec, names, positions, velocities, efforts)``.
    :raises ValueError: when the bytes are not a JointState.
    """
    return cdr.read_joint_state(data, True)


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
    names, parts = cdr.read_joint_trajectory(data)
    return names, Window(*parts)


