"""
What the live view draws, as plain data: the arm (or the joint), the path, the tip trace.

A :class:`SceneFrame` is one picture of a run at one state: the points of the links from the
forward kinematics of the state's joint angles, which joints are passive or have lost their
actuator, the planner's circle and nonsingular disc, the recent tip trace and the desired tip
point. Frames are built here on plain floats from values the nodes (or a bag) already have;
:mod:`.foxglove_scene` turns them into Foxglove messages and :mod:`.figure` into a picture.
No ROS, no Foxglove.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from math import cos
from math import isfinite
from math import sin
from typing import Any

from robust_adaptive_control.planning.kinematics import joint_positions

Point = tuple[float, float]
MODELS = ('arm', 'joint')
# The joint plant is drawn as one link of this length (m): its angle is what matters.
JOINT_LINK_LENGTH = 0.5
DEFAULT_TRACE_TIME = 3.0  # s of tip trace kept on screen
# RGBA of each role in the view (the Foxglove scene and the figure alike).
COLOURS = {
    'link': (0.55, 0.6, 0.7, 1.0),
    'actuated': (0.2, 0.35, 0.8, 1.0),
    'passive': (1.0, 0.6, 0.0, 1.0),
    'failed': (0.9, 0.1, 0.1, 1.0),
    'tip': (0.1, 0.1, 0.1, 1.0),
    'accepted': (0.1, 0.8, 0.2, 1.0),
    'refused': (0.9, 0.1, 0.1, 1.0),
    'disc': (1.0, 0.6, 0.0, 0.8),
    'trace': (0.15, 0.45, 1.0, 0.9),
    'target': (0.1, 0.8, 0.2, 1.0),
    'model': (0.1, 0.8, 0.2, 0.45),
}


@dataclass(frozen=True)
class PlannedPath:
    """
    The planner's path as the trajectory node publishes it (``trajectory/path``).

    :param circle: points of the streamed circle (m), in order around the lap.
    :param accepted: whether the planner accepted it (drawn green, else red).
    :param disc_radius: radius of the nonsingular disc around the base (m), None if unknown.
    """

    circle: tuple[Point, ...] = ()
    accepted: bool = True
    disc_radius: float | None = None


@dataclass(frozen=True)
class SceneFrame:
    """
    One picture of the run.

    :param stamp_ns: the stamp of the state drawn (simulation time, ns).
    :param model: ``'arm'`` or ``'joint'``.
    :param points: base, every joint and the tip / link end (m), ``n + 1`` points.
    :param joint_names: one name per joint.
    :param passive: 0-based indices of the passive joints (no actuator by design).
    :param failed: 0-based indices of the joints whose actuator has failed.
    :param trace: recent tip positions (m), oldest first (the arm only).
    :param target: the desired tip position now (m), None if unknown.
    :param model_points: the joint plant's reference model drawn as a second link (base, end);
        empty for the arm or when unknown.
    :param path: the planner's path, None if not received.
    """

    stamp_ns: int
    model: str
    points: tuple[Point, ...]
    joint_names: tuple[str, ...]
    passive: tuple[int, ...] = ()
    failed: tuple[int, ...] = ()
    trace: tuple[Point, ...] = ()
    target: Point | None = None
    model_points: tuple[Point, ...] = ()
    path: PlannedPath | None = None

    @property
    def tip(self) -> Point:
        """The tip (arm) or the link end (joint)."""
        return self.points[-1]


def _finite(values: Sequence[float], what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if not all(isfinite(v) for v in out):
        raise ValueError(f'{what} must be finite numbers (got {list(out)})')
    return out


def arm_frame(stamp_ns: int, lengths: Sequence[float], q: Sequence[float],
              joint_names: Sequence[str], passive: Sequence[bool], *,
              failed: Sequence[int] = (), trace: Sequence[Point] = (),
              target: Point | None = None, path: PlannedPath | None = None) -> SceneFrame:
    """
    Build the frame of a planar arm at joint angles ``q``.

    :param lengths: link lengths (m).
    :param q: joint angles (rad), one per link.
    :param joint_names: one name per joint.
    :param passive: passive mask, one per joint.
    :param failed: 0-based indices of joints with a failed actuator.
    :param trace: recent tip positions, oldest first.
    :param target: desired tip position now.
    :param path: the planner's path.
    :raises ValueError: sizes differ, or an angle is not finite.
    """
    n = len(lengths)
    if len(joint_names) != n or len(passive) != n:
        raise ValueError(f'an arm of {n} links needs {n} joint names and passive flags '
                         f'(got {len(joint_names)} and {len(passive)})')
    bad = [i for i in failed if not 0 <= i < n]
    if bad:
        raise ValueError(f'failed joint indices {bad} are not joints of an arm of {n} links')
    points = joint_positions(lengths, _finite(q, 'joint angles'))
    return SceneFrame(stamp_ns=int(stamp_ns), model='arm', points=points,
                      joint_names=tuple(joint_names),
                      passive=tuple(i for i, p in enumerate(passive) if p),
                      failed=tuple(sorted(set(failed))), trace=tuple(trace), target=target,
                      path=path)


def joint_frame(stamp_ns: int, angle: float, joint_name: str,
                model_angle: float | None = None) -> SceneFrame:
    """
    Build the frame of the single joint: its link at ``angle`` and, if known, the model's.

    :param angle: the joint angle (rad).
    :param model_angle: the reference model's angle (rad), or None.
    """
    (angle,) = _finite((angle,), 'the joint angle')
    points = joint_positions((JOINT_LINK_LENGTH,), (angle,))
    model = (joint_positions((JOINT_LINK_LENGTH,), (model_angle,))
             if model_angle is not None and isfinite(model_angle) else ())
    return SceneFrame(stamp_ns=int(stamp_ns), model='joint', points=points,
                      joint_names=(joint_name,), model_points=model)


def circle_points(center: Point, radius: float, samples: int = 120) -> tuple[Point, ...]:
    """Return ``samples`` points of a circle (m), the first repeated last to close it."""
    if samples < 3:
        raise ValueError(f'a circle needs at least 3 samples (got {samples})')
    cx, cy = center
    step = 6.283185307179586 / samples
    points = tuple((cx + radius * cos(k * step), cy + radius * sin(k * step))
                   for k in range(samples))
    return points + points[:1]


PATH_NS = 'path'
BOUNDARY_NS = 'nonsingular_boundary'


def path_from_lines(lines: Sequence[tuple[str, Sequence[Point], tuple[float, ...]]]
                    ) -> PlannedPath:
    """
    Read the planner's path from the trajectory node's ``~/path`` line strips.

    :param lines: ``(ns, points, rgba)`` per marker: ns ``'path'`` is the circle (green when
        accepted, red when refused), ns ``'nonsingular_boundary'`` the disc's rim.
    :return: the path; an empty circle or a None radius where that marker is missing.
    """
    circle: tuple[Point, ...] = ()
    accepted, radius = True, None
    for ns, points, rgba in lines:
        points = tuple((float(x), float(y)) for x, y in points)
        if ns == PATH_NS:
            circle = points
            accepted = not (len(rgba) >= 2 and rgba[0] > rgba[1])
        elif ns == BOUNDARY_NS and points:
            radius = max((x * x + y * y) ** 0.5 for x, y in points)
    return PlannedPath(circle=circle, accepted=accepted, disc_radius=radius)


def marker_lines(msg: Any) -> list[tuple[str, tuple[tuple[float, float], ...],
                                         tuple[float, float, float, float]]]:
    """
    Read the markers of a ``visualization_msgs/MarkerArray`` as plain line strips.

    Works on a message of the installed type or a decoded bag message (same fields).

    :return: ``(ns, points (x, y) in m, (r, g, b, a))`` per marker, in order.
    """
    return [(str(m.ns), tuple((float(p.x), float(p.y)) for p in m.points),
             (float(m.color.r), float(m.color.g), float(m.color.b), float(m.color.a)))
            for m in msg.markers]


class TipTrace:
    """
    The tip's recent positions, for the trace drawn behind it.

    Keeps the points of the last ``seconds`` of simulation time; a stamp that goes back (the
    simulator was reset) starts a new trace.

    :param seconds: how much simulation time the trace covers (s), > 0.
    """

    def __init__(self, seconds: float = DEFAULT_TRACE_TIME) -> None:
        if not (isfinite(seconds) and seconds > 0.0):
            raise ValueError(f'the trace time must be > 0 s (got {seconds})')
        self._span_ns = round(seconds * 1e9)
        self._points: deque[tuple[int, Point]] = deque()

    def add(self, stamp_ns: int, point: Point) -> None:
        """Append the tip at ``stamp_ns``; drop points older than the span."""
        points = self._points
        if points and stamp_ns < points[-1][0]:
            points.clear()
        if points and stamp_ns == points[-1][0]:
            return
        points.append((stamp_ns, point))
        oldest = stamp_ns - self._span_ns
        while points[0][0] < oldest:
            points.popleft()

    def points(self) -> tuple[Point, ...]:
        """Return the trace, oldest first."""
        return tuple(p for _, p in self._points)

    def clear(self) -> None:
        self._points.clear()
