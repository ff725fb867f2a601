"""
Message <-> plain-value conversions for every node: the only code that touches message fields.

Values travel as tuples of floats (SI units, radians) and times as integer nanoseconds
(``*_ns``); ``numpy.asarray`` turns a tuple into an array where a caller needs
one. Hot paths (1 kHz) build one message at start-up with ``*_message()`` and then update it in
place with ``fill_*()`` before each ``publish``: no message is allocated per step.
"""

from __future__ import annotations

import array
from collections.abc import Sequence
import math
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from robust_adaptive_control.nodes.failure_status import FAILED_JOINTS_KEY
from robust_adaptive_control.recording.cdr import ANSWER_PREFIX
from robust_adaptive_control.units import NS_PER_S
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_msgs.msg import MultiArrayDimension


def ns_to_time(ns: int, out: Time | None = None) -> Time:
    """
    Write a time in integer nanoseconds into a builtin ``Time``.

    :param ns: time (ns), >= 0.
    :param out: message to update in place; a new one if None.
    :return: ``out`` (or the new message) with ``sec`` and ``nanosec`` set.
    """
    if ns < 0:
        raise ValueError(f'a ROS time cannot be negative (got {ns} ns)')
    stamp = Time() if out is None else out
    stamp.sec, stamp.nanosec = divmod(int(ns), NS_PER_S)
    return stamp


def time_to_ns(stamp: Time) -> int:
    """Return the integer nanoseconds of a builtin ``Time`` (e.g. a header stamp)."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def seconds_to_ns(t: float) -> int:
    """Round a time in seconds to integer nanoseconds (nearest, ties to even)."""
    if not math.isfinite(t):
        raise ValueError(f'a time must be a finite number of seconds (got {t})')
    return round(t * NS_PER_S)


def seconds_to_time(t: float, out: Time | None = None) -> Time:
    """Return a builtin ``Time`` for ``t`` seconds (rounded to the nearest nanosecond), >= 0."""
    return ns_to_time(seconds_to_ns(t), out)


def time_to_seconds(stamp: Time) -> float:
    """Return the seconds (float) of a builtin ``Time``."""
    return stamp.sec + stamp.nanosec * 1e-9


def _copy_into(target: array.array, values: Sequence[float], what: str) -> None:
    if len(values) != len(target):
        raise ValueError(f'{what} needs {len(target)} values (got {len(values)})')
    for i, v in enumerate(values):
        target[i] = v


def joint_state_message(names: Sequence[str]) -> JointState:
    """
    Build a preallocated ``JointState`` for the named joints: zeros, stamp 0.

    :param names: joint names, in joint order.
    :return: a message with ``position``, ``velocity`` and ``effort`` of ``len(names)``.
    """
    msg = JointState()
    msg.name = list(names)
    zeros = [0.0] * len(names)
    msg.position = zeros
    msg.velocity = zeros
    msg.effort = zeros
    return msg


def fill_joint_state(msg: JointState, stamp_ns: int, positions: Sequence[float],
                     velocities: Sequence[float], efforts: Sequence[float]) -> JointState:
    """
    Update a message from :func:`joint_state_message` in place.

    :param msg: the preallocated message.
    :param stamp_ns: header stamp (ns).
    :param positions: joint angles (rad), one per name.
    :param velocities: joint rates (rad/s), one per name.
    :param efforts: joint torques (N m), one per name.
    :return: ``msg``.
    """
    ns_to_time(stamp_ns, msg.header.stamp)
    _copy_into(msg.position, positions, 'position')
    _copy_into(msg.velocity, velocities, 'velocity')
    _copy_into(msg.effort, efforts, 'effort')
    return msg


def joint_state_values(msg: JointState) -> tuple[int, tuple[float, ...], tuple[float, ...],
                                                  tuple[float, ...]]:
    """
    Read a ``JointState``.

    :return: ``(stamp_ns, positions, velocities, efforts)``; a field the sender left empty comes
        back as an empty tuple.
    """
    return (time_to_ns(msg.header.stamp), tuple(msg.position), tuple(msg.velocity),
            tuple(msg.effort))


NOT_AN_ANSWER = -1
"""What :func:`command_answers` returns for a command that answers no state (a safety zero)."""


def float64_array_message(size: int, tagged: bool = False) -> Float64MultiArray:
    """
    Build a ``Float64MultiArray`` of ``size`` zeros.

    :param tagged: give it the one layout dimension (label, ``size``, stride ``size``) that
        :func:`tag_command` writes the answered stamp into; False leaves the layout empty (a
        flat vector, the forward-command convention). Either way the data is a flat vector.
    """
    msg = Float64MultiArray()
    msg.data = [0.0] * size
    if tagged:
        msg.layout.dim = [MultiArrayDimension(label=f'{ANSWER_PREFIX}none', size=size,
                                              stride=size)]
    return msg


def tag_command(msg: Float64MultiArray, stamp_ns: int | None) -> Float64MultiArray:
    """
    Write into a tagged command which state it answers (its stamp, ns), or None for none.

    The simulator applies a command only to the state it answers (lockstep) or while that state
    is recent (realtime), and measures the loop latency from the tag.
    """
    msg.layout.dim[0].label = (f'{ANSWER_PREFIX}none' if stamp_ns is None
                               else f'{ANSWER_PREFIX}{stamp_ns}')
    return msg


def command_answers(msg: Float64MultiArray) -> int | None:
    """
    Return the stamp (ns) of the state a command answers.

    :return: the stamp; None for an untagged command (no layout, or another label: a command
        typed by hand or from another controller); :data:`NOT_AN_ANSWER` for a tagged command
        that answers no state.
    :raises ValueError: for a tag that is not a whole number of nanoseconds.
    """
    dims = msg.layout.dim
    if not dims:
        return None
    label = dims[0].label
    if not label.startswith(ANSWER_PREFIX):
        return None
    text = label[len(ANSWER_PREFIX):]
    if text == 'none':
        return NOT_AN_ANSWER
    if not text.isdigit():
        raise ValueError(f'effort_commands layout label {label!r}: the answered stamp must be '
                         f'a whole number of nanoseconds or "none"')
    return int(text)


def fill_float64_array(msg: Float64MultiArray, values: Sequence[float]) -> Float64MultiArray:
    """Copy ``values`` into a message from :func:`float64_array_message` of the same size."""
    _copy_into(msg.data, values, 'data')
    return msg


def float64_array_values(msg: Float64MultiArray) -> tuple[float, ...]:
    """Return the flat ``data`` of a ``Float64MultiArray`` (its layout is ignored)."""
    return tuple(msg.data)


def clock_message() -> Clock:
    """Build a ``rosgraph_msgs/Clock`` at time 0."""
    return Clock()


def fill_clock(msg: Clock, stamp_ns: int) -> Clock:
    """Set the clock of ``msg`` to ``stamp_ns`` (ns) in place."""
    ns_to_time(stamp_ns, msg.clock)
    return msg


def point_stamped_message(frame_id: str) -> PointStamped:
    """Build a ``PointStamped`` in ``frame_id`` at the origin, stamp 0."""
    msg = PointStamped()
    msg.header.frame_id = frame_id
    return msg


def fill_point_stamped(msg: PointStamped, stamp_ns: int, x: float, y: float,
                       z: float = 0.0) -> PointStamped:
    """Update a point message in place: stamp (ns) and position (m)."""
    ns_to_time(stamp_ns, msg.header.stamp)
    point = msg.point
    point.x, point.y, point.z = float(x), float(y), float(z)
    return msg


def point_stamped_values(msg: PointStamped) -> tuple[int, float, float, float]:
    """Read a ``PointStamped``: ``(stamp_ns, x, y, z)`` (ns, m)."""
    point = msg.point
    return time_to_ns(msg.header.stamp), point.x, point.y, point.z


# ---- actuator failure reports (simulator ~/status, controller ~/failures) -----------------

def failed_joints_value(status: DiagnosticStatus) -> str | None:
    """Return the ``failed_joints`` value of a failure report, or None if it has no such key."""
    return next((kv.value for kv in status.values if kv.key == FAILED_JOINTS_KEY), None)


def status_values(status: Any) -> dict[str, str]:
    """Return the key/value pairs of a ``diagnostic_msgs/DiagnosticStatus`` as a dict."""
    return {str(kv.key): str(kv.value) for kv in status.values}
