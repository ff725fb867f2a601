"""
The viewer node's parameters: the table as plain data and the one reader of its values.

:data:`TABLE` (docs/viewing.md has the rules) and :func:`build_config`. No ROS here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.nodes.arm_params import arm_from_parameters
from robust_adaptive_control.nodes.arm_params import arm_rows
from robust_adaptive_control.nodes.arm_params import joint_names_from_parameters
from robust_adaptive_control.settings import ParamSpec
from robust_adaptive_control.viewing.foxglove_scene import DEFAULT_HOST
from robust_adaptive_control.viewing.foxglove_scene import DEFAULT_PORT
from robust_adaptive_control.viewing.scene import DEFAULT_TRACE_TIME
from robust_adaptive_control.viewing.scene import MODELS

DEFAULT_RATE = 30.0  # Hz: a display rate, decoupled from the 1 kHz loop

TABLE = (
    ParamSpec('model', 'arm', "the plant drawn: 'arm' (the planar arm of the arm.* data) or "
              "'joint' (the single joint and its reference model)", read_only=True,
              constraints='one of: arm, joint'),
    ParamSpec('host', DEFAULT_HOST, 'address the Foxglove WebSocket server binds to; the '
              'default serves this machine only (0.0.0.0 serves every interface: anyone who '
              'can reach the port sees the run)', read_only=True),
    ParamSpec('port', DEFAULT_PORT, 'TCP port of the Foxglove WebSocket server; 0 picks a free '
              'one (logged)', read_only=True, range=(0, 65535)),
    ParamSpec('rate', DEFAULT_RATE, 'frames per second sent to the viewer (Hz): the newest '
              'state is sampled at this rate, never every state', range=(1.0, 120.0)),
    ParamSpec('trace_time', DEFAULT_TRACE_TIME, 'simulation time of tip trace drawn behind the '
              'tip (s)', range=(0.1, 600.0)),
    *arm_rows(default_arm(), 'arm drawn: ', 'joint names of joint_states, in joint order',
              nominal=False),
    ParamSpec('joint.joint_name', 'joint1', 'joint drawn: its name in joint_states',
              read_only=True),
)


@dataclass(frozen=True)
class ViewerConfig:
    """
    What the viewer draws and where it serves it.

    :param model: ``'arm'`` or ``'joint'``.
    :param lengths: link lengths (m) of the arm (the joint's own link for the joint).
    :param passive: passive mask of the arm.
    :param joint_names: names of the joints, in joint order.
    """

    model: str
    host: str
    port: int
    rate: float
    trace_time: float
    lengths: tuple[float, ...]
    passive: tuple[bool, ...]
    joint_names: tuple[str, ...]


def build_config(values: Mapping[str, Any]) -> ViewerConfig:
    """
    Check the values and build the viewer's configuration.

    :raises ValueError: naming the parameter and what is wrong.
    """
    model = values['model']
    if model not in MODELS:
        raise ValueError(f"model must be one of {', '.join(MODELS)} (got {model!r})")
    host = str(values['host']).strip()
    if not host:
        raise ValueError('host must name an address to bind to (e.g. 127.0.0.1)')
    arm = arm_from_parameters(values)
    if model == 'arm':
        names = joint_names_from_parameters(values, arm.n)
    else:
        name = str(values['joint.joint_name'])
        if not name:
            raise ValueError('joint.joint_name must not be empty')
        names = (name,)
    return ViewerConfig(model=model, host=host, port=int(values['port']),
                        rate=float(values['rate']), trace_time=float(values['trace_time']),
                        lengths=arm.lengths, passive=arm.passive, joint_names=names)
