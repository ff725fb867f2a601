"""
The live view's Foxglove side: scene messages, the view's channels, the WebSocket server.

:func:`scene_update` turns a :class:`.scene.SceneFrame` into a ``foxglove.SceneUpdate`` (the
3D panel's message); :class:`ViewChannels` logs frames and signal records on two channels of a
Foxglove :class:`foxglove.Context`, whose sinks are a WebSocket server (:func:`start_server`,
the live view) or an MCAP file (:func:`open_mcap`, the view of a recorded bag): the same
channels, topics and schemas either way, so one layout shows both. Uses the Foxglove SDK
(``foxglove-sdk``); no ROS.

Channels (docs/viewing.md):

- ``/view/scene``: ``foxglove.SceneUpdate`` (protobuf), entities ``arm`` (links, joints: the
  passive ones orange, failed actuators red, with a label), ``path`` (the planned circle: green,
  red when refused), ``nonsingular_disc`` (the disc's rim, orange), ``trace`` (the recent tip
  path, blue), ``target`` (the desired tip point); the joint plant: ``joint`` and ``model`` (its
  reference model, translucent);
- ``/view/signals``: JSON records of :mod:`.signals`.
"""

from __future__ import annotations

from typing import Any

import foxglove
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import Color
from foxglove.messages import LinePrimitive
from foxglove.messages import LinePrimitiveLineType
from foxglove.messages import Point3
from foxglove.messages import Pose
from foxglove.messages import Quaternion
from foxglove.messages import SceneEntity
from foxglove.messages import SceneUpdate
from foxglove.messages import SpherePrimitive
from foxglove.messages import TextPrimitive
from foxglove.messages import Timestamp
from foxglove.messages import Vector3
from robust_adaptive_control.viewing import signals
from robust_adaptive_control.viewing.scene import circle_points
from robust_adaptive_control.viewing.scene import COLOURS
from robust_adaptive_control.viewing.scene import Point
from robust_adaptive_control.viewing.scene import SceneFrame

SCENE_TOPIC = '/view/scene'
SIGNALS_TOPIC = '/view/signals'
FRAME_ID = 'base_link'
DEFAULT_HOST = '127.0.0.1'
DEFAULT_PORT = 8765
SERVER_NAME = 'robust_adaptive_control'

LINK_WIDTH = 0.02  # m
JOINT_SIZE = 0.05  # m, sphere diameter
TIP_SIZE = 0.03
PATH_WIDTH = 0.006
TRACE_WIDTH = 0.008
LABEL_SIZE = 0.04  # m
DISC_SAMPLES = 120



def colour(role: str) -> Color:
    """Return the colour of a role of :data:`.scene.COLOURS` (``'passive'``, ``'failed'``, ...)."""
    r, g, b, a = COLOURS[role]
    return Color(r=r, g=g, b=b, a=a)


def _timestamp(stamp_ns: int) -> Timestamp:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _points(points: tuple[Point, ...] | list[Point]) -> list[Point3]:
    return [Point3(x=x, y=y, z=0.0) for x, y in points]


def _line(points: Any, width: float, role: str) -> LinePrimitive:
    return LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=width,
                         points=_points(points), color=colour(role))


def _pose(point: Point, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=point[0], y=point[1], z=z),
                orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _sphere(point: Point, size: float, role: str) -> SpherePrimitive:
    return SpherePrimitive(pose=_pose(point), size=Vector3(x=size, y=size, z=size),
                           color=colour(role))


def _label(point: Point, text: str, role: str) -> TextPrimitive:
    return TextPrimitive(pose=_pose(point, JOINT_SIZE), billboard=True, font_size=LABEL_SIZE,
                         color=colour(role), text=text)


def joint_role(frame: SceneFrame, index: int) -> str:
    """``'failed'``, ``'passive'`` or ``'actuated'``: how joint ``index`` is drawn."""
    if index in frame.failed:
        return 'failed'
    return 'passive' if index in frame.passive else 'actuated'


def _entity(frame: SceneFrame, entity_id: str, **primitives: Any) -> SceneEntity:
    return SceneEntity(timestamp=_timestamp(frame.stamp_ns), frame_id=FRAME_ID, id=entity_id,
                       **primitives)


def _arm_entity(frame: SceneFrame, entity_id: str) -> SceneEntity:
    joints = frame.points[:-1]
    spheres = [_sphere(p, JOINT_SIZE, joint_role(frame, i)) for i, p in enumerate(joints)]
    spheres.append(_sphere(frame.tip, TIP_SIZE, 'tip'))
    texts = []
    for i, p in enumerate(joints):
        role = joint_role(frame, i)
        if role != 'actuated':
            word = 'failed' if role == 'failed' else 'passive'
            texts.append(_label(p, f'{frame.joint_names[i]} ({word})', role))
    return _entity(frame, entity_id, lines=[_line(frame.points, LINK_WIDTH, 'link')],
                   spheres=spheres, texts=texts)


def scene_update(frame: SceneFrame) -> SceneUpdate:
    """
    Return the ``SceneUpdate`` that draws ``frame``.

    Every entity is sent with every frame (a client that connects late gets the whole scene
    with the next frame); an entity with nothing to draw yet (no path received) is left out.
    """
    if frame.model == 'joint':
        entities = [_arm_entity(frame, 'joint')]
        if frame.model_points:
            entities.append(_entity(frame, 'model',
                                    lines=[_line(frame.model_points, LINK_WIDTH, 'model')]))
        return SceneUpdate(entities=entities)
    entities = [_arm_entity(frame, 'arm')]
    path = frame.path
    if path is not None and path.circle:
        entities.append(_entity(frame, 'path', lines=[
            _line(path.circle, PATH_WIDTH, 'accepted' if path.accepted else 'refused')]))
    if path is not None and path.disc_radius is not None:
        entities.append(_entity(frame, 'nonsingular_disc', lines=[
            _line(circle_points((0.0, 0.0), path.disc_radius, DISC_SAMPLES), PATH_WIDTH,
                  'disc')]))
    if len(frame.trace) >= 2:
        entities.append(_entity(frame, 'trace', lines=[_line(frame.trace, TRACE_WIDTH,
                                                             'trace')]))
    if frame.target is not None:
        entities.append(_entity(frame, 'target', spheres=[_sphere(frame.target, TIP_SIZE,
                                                                  'target')]))
    return SceneUpdate(entities=entities)


class ViewChannels:
    """
    The view's two channels on one Foxglove context.

    :param context: the context whose sinks (a server, an MCAP file) get the messages; a new
        one if None, so two views in one process never share a sink.
    """

    def __init__(self, context: foxglove.Context | None = None) -> None:
        self.context = foxglove.Context() if context is None else context
        self.scene = SceneUpdateChannel(SCENE_TOPIC, context=self.context)
        self.signals = foxglove.Channel(SIGNALS_TOPIC, schema=signals.SCHEMA,
                                        context=self.context)

    def log(self, frame: SceneFrame, record: dict[str, Any]) -> None:
        """Log one frame and its record, at the frame's stamp (simulation time)."""
        self.scene.log(scene_update(frame), log_time=frame.stamp_ns)
        self.signals.log(record, log_time=frame.stamp_ns)

    def close(self) -> None:
        self.scene.close()
        self.signals.close()


def start_server(channels: ViewChannels, host: str = DEFAULT_HOST,
                 port: int = DEFAULT_PORT) -> Any:
    """
    Serve ``channels`` on a Foxglove WebSocket at ``ws://host:port`` (port 0: any free one).

    :return: the server (``.port`` is the bound port; ``.stop()`` ends it).
    :raises RuntimeError: the address cannot be bound (the SDK's message, e.g. in use).
    """
    return foxglove.start_server(name=SERVER_NAME, host=host, port=port,
                                 context=channels.context)


def open_mcap(channels: ViewChannels, path: str) -> Any:
    """Write ``channels`` into a new MCAP file at ``path`` (it must not exist); ``.close()``."""
    return foxglove.open_mcap(path, context=channels.context)
