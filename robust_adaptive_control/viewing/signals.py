"""
The time series of the live view: one flat record per displayed frame. No ROS, no Foxglove.

A record is a JSON object with a fixed shape per plant, so a plot panel can name its series by
path (``/view/signals.tip_error``, ``.torque.joint1``, ``.estimates.theta_hat_0``):

- ``t``: simulation time of the state drawn (s);
- arm: ``tip_error`` |e| (m), ``torque`` per actuated joint (N m, the applied effort),
  ``passive_angle`` and ``passive_rate`` per passive joint (rad, rad/s), ``estimates`` (the
  law's theta_hat and rho, or empty for a law without);
- joint: ``angle``, ``model_angle`` (the reference model), ``error`` (rad), ``torque`` (N m),
  ``estimates`` (k0, k1, k2);
- both: ``latency_p50_ms``, ``latency_p99_ms``, ``missed_steps`` and ``missed_pct``: the loop
  as the plant sees it (the simulator's status, once per second), ``null`` until known.

A value that is not known (not received yet, or NaN) is ``null``: JSON has no NaN.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
from math import hypot
from math import isfinite
from typing import Any

# Controller signals the view reads (control laws' ``signal_names``).
ARM_ESTIMATE_PREFIXES = ('theta_hat_', 'rho')
JOINT_ESTIMATES = ('k0', 'k1', 'k2')

SCHEMA: dict[str, Any] = {
    'type': 'object',
    'title': 'robust_adaptive_control view signals',
    'properties': {
        't': {'type': 'number', 'description': 'simulation time of the state (s)'},
        'tip_error': {'type': ['number', 'null'], 'description': 'arm: |p - p_d| (m)'},
        'angle': {'type': ['number', 'null'], 'description': 'joint: angle (rad)'},
        'model_angle': {'type': ['number', 'null'],
                        'description': 'joint: reference model angle (rad)'},
        'error': {'type': ['number', 'null'], 'description': 'joint: angle - model (rad)'},
        'torque': {'type': 'object', 'description': 'applied torque per actuated joint (N m)'},
        'passive_angle': {'type': 'object', 'description': 'arm: passive joint angles (rad)'},
        'passive_rate': {'type': 'object', 'description': 'arm: passive joint rates (rad/s)'},
        'estimates': {'type': 'object', 'description': "the law's adaptive estimates"},
        'latency_p50_ms': {'type': ['number', 'null'],
                           'description': 'state-to-command latency p50 (ms)'},
        'latency_p99_ms': {'type': ['number', 'null'],
                           'description': 'state-to-command latency p99 (ms)'},
        'missed_steps': {'type': ['number', 'null'],
                         'description': 'states that never got an answer'},
        'missed_pct': {'type': ['number', 'null'],
                       'description': 'missed steps per loop step (%)'},
    },
}


def _value(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if isfinite(v) else None


def loop_values(status: Mapping[str, str]) -> dict[str, float | None]:
    """
    Return the loop figures of the simulator's status values (strings, as in its message).

    :param status: key -> value of ``simulator/status``; keys absent or not numbers give None.
    """
    steps = _value(status.get('loop_steps'))
    missed = _value(status.get('loop_missed'))
    p50 = _value(status.get('loop_latency_p50_us'))
    p99 = _value(status.get('loop_latency_p99_us'))
    return {
        'latency_p50_ms': None if p50 is None else p50 / 1000.0,
        'latency_p99_ms': None if p99 is None else p99 / 1000.0,
        'missed_steps': missed,
        'missed_pct': (100.0 * missed / steps if missed is not None and steps else None),
    }


def arm_record(t: float, joint_names: Sequence[str], passive: Sequence[bool],
               q: Sequence[float], qd: Sequence[float], effort: Sequence[float],
               controller: Mapping[str, float], status: Mapping[str, str]) -> dict[str, Any]:
    """
    Return the record of an arm frame.

    :param t: simulation time of the state (s).
    :param joint_names: one per joint; ``passive`` the mask.
    :param q: angles (rad); ``qd`` rates (rad/s); ``effort`` applied torques (N m), per joint.
    :param controller: the newest ``controller/state`` signals by name (may be empty).
    :param status: the newest ``simulator/status`` values (may be empty).
    """
    ex, ey = _value(controller.get('e_x')), _value(controller.get('e_y'))
    record: dict[str, Any] = {
        't': float(t),
        'tip_error': None if ex is None or ey is None else hypot(ex, ey),
        'torque': {name: _value(effort[i]) if i < len(effort) else None
                   for i, name in enumerate(joint_names) if not passive[i]},
        'passive_angle': {name: _value(q[i]) for i, name in enumerate(joint_names)
                          if passive[i]},
        'passive_rate': {name: _value(qd[i]) if i < len(qd) else None
                         for i, name in enumerate(joint_names) if passive[i]},
        'estimates': {name: _value(v) for name, v in controller.items()
                      if name.startswith(ARM_ESTIMATE_PREFIXES)},
    }
    record.update(loop_values(status))
    return record


def joint_record(t: float, joint_name: str, angle: float, effort: float,
                 controller: Mapping[str, float], status: Mapping[str, str]) -> dict[str, Any]:
    """
    Return the record of a joint frame: the joint against its reference model.

    :param angle: the joint angle (rad); ``effort`` the applied torque (N m).
    :param controller: the newest ``controller/state`` signals (``thm`` the model angle, ``e``
        the error; the estimates ``k0..k2`` for the MRAC).
    """
    model = _value(controller.get('thm'))
    record: dict[str, Any] = {
        't': float(t),
        'angle': _value(angle),
        'model_angle': model,
        'error': _value(controller.get('e')),
        'torque': {joint_name: _value(effort)},
        'estimates': {name: _value(controller[name]) for name in JOINT_ESTIMATES
                      if name in controller},
    }
    record.update(loop_values(status))
    return record


def target_of(controller: Mapping[str, float]) -> tuple[float, float] | None:
    """Return the desired tip position (p_d_x, p_d_y) of the arm laws' signals, or None."""
    x, y = _value(controller.get('p_d_x')), _value(controller.get('p_d_y'))
    return None if x is None or y is None else (x, y)
