"""
Actuator failure reports, as plain data: the simulator's news and the controller's report.

The simulator's ``~/status`` lists its failed joints (``failed_joints``) and its step. Against
the joints the last status listed, a new one can mean: the simulator was reset (its step went
back while failures were known: every actuator works again), joints restored, joints newly
failed. :func:`status_change` says which; the controller node applies it to its law.
:func:`parse_failed_joints` reads a ``failed_joints`` value. :func:`failures_report` is the
content of the controller's ``~/failures`` status, :func:`switch_sentence` the line it logs at a
switch of the fail-over law.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any
from typing import NamedTuple


class StatusChange(NamedTuple):
    """
    The actuator news of one simulator status.

    :param reset: the simulator went back to an earlier step while failures were known.
    :param restored: joints the previous status listed and this one does not (after a reset:
        none, the reset restores every one).
    :param failed: joints this status lists for the first time (after a reset: every listed one).
    :param step: the step to compare the next status with.
    """

    reset: bool
    restored: tuple[int, ...]
    failed: tuple[int, ...]
    step: float


def status_change(known: frozenset[int], reported: frozenset[int], step: float | None,
                  last_step: float, failures_known: bool) -> StatusChange:
    """
    Compare a status's failed joints with the previous status's.

    :param known: the joints the previous status listed as failed.
    :param reported: the joints this status lists.
    :param step: this status's step, None when it has none.
    :param last_step: the step of the previous status (-1 before the first).
    :param failures_known: any failure is known (from a status or the law's own detection).
    """
    reset = step is not None and step < last_step and failures_known
    base = frozenset() if reset else known
    return StatusChange(reset, tuple(sorted(base - reported)), tuple(sorted(reported - base)),
                        last_step if step is None else step)


FAILED_JOINTS_KEY = 'failed_joints'
"""KeyValue key of the failed joints (comma-separated names) in a DiagnosticStatus report."""


def parse_failed_joints(text: str, joint_names: Sequence[str],
                        passive: Sequence[bool]) -> frozenset[int]:
    """
    Parse a ``failed_joints`` value: comma-separated joint names, ``''`` for none.

    :param text: the value, e.g. ``'joint3'`` or ``'joint2,joint3'``.
    :param joint_names: the arm's joint names, in joint order.
    :param passive: the design split (True: no actuator by design).
    :return: the 0-based indices of the failed joints.
    :raises ValueError: naming an unknown joint, or one that has no actuator by design.
    """
    failed = set()
    for name in (part.strip() for part in text.split(',')) if text.strip() else ():
        if name not in joint_names:
            raise ValueError(f'failed_joints {text!r} names an unknown joint {name!r} '
                             f'(arm.joint_names: {list(joint_names)})')
        joint = joint_names.index(name)
        if passive[joint]:
            raise ValueError(f'failed_joints {text!r} names {name}, which has no actuator by '
                             'design (arm.passive_joints), so it cannot fail')
        failed.add(joint)
    return frozenset(failed)


def switch_sentence(switch: Any, names: Sequence[str]) -> str:
    """
    Return the warning logged when the fail-over law switches (a ``control.failover`` switch).

    :param switch: has ``t``, ``passive``, ``braking`` and ``detection`` (``joint``,
        ``source``, ``latency_steps``, ``first_evidence``).
    :param names: the joint names, in joint order.
    """
    detection = switch.detection
    how = ('notified by the simulator status' if detection.source == 'notified'
           else f'detected from the applied effort, {detection.latency_steps} step(s) '
           f'after the first mismatch at t = {detection.first_evidence:.3f} s')
    passive = [names[j] for j, p in enumerate(switch.passive) if p]
    then = ('braking: no Cartesian task is safe for this split, the working joints are '
            'damped to rest' if switch.braking else
            f'tracking with the underactuated law, passive {", ".join(passive)}')
    return (f'actuator of {names[detection.joint]} failed ({how}); switched at t = '
            f'{switch.t:.3f} s, estimates kept; {then}')


def failures_report(names: Sequence[str], failed: Sequence[int], passive: Sequence[bool],
                    braking: bool, last_switch: Any | None) -> tuple[str, str, dict[str, str]]:
    """
    Return the controller's ``~/failures`` status: the actuators the law takes as failed.

    :param failed: 0-based failed joints; ``passive`` the law's present split.
    :param braking: the law brakes (no safe Cartesian task is left).
    :param last_switch: the last switch record (see :func:`switch_sentence`), None if none.
    :return: ``(level, message, values)``: level ``'ok'``, ``'warn'`` or ``'error'``; values
        ``failed_joints``, ``passive_joints``, ``switch_time``, ``source``,
        ``detection_latency_steps``, ``braking``.
    """
    failed = sorted(failed)
    listed = ', '.join(names[j] for j in failed)
    if not failed:
        level, message = 'ok', 'all actuators working'
    elif braking:
        level, message = 'error', f'failed: {listed}; braking (no Cartesian task is safe)'
    else:
        level, message = 'warn', f'failed: {listed}; tracking with the underactuated law'
    last = last_switch
    values = {
        FAILED_JOINTS_KEY: ','.join(names[j] for j in failed),
        'passive_joints': ','.join(names[j] for j, p in enumerate(passive) if p),
        'switch_time': '' if last is None else f'{last.t:.9f}',
        'source': '' if last is None else ('status' if last.detection.source == 'notified'
                                           else 'effort'),
        'detection_latency_steps': '' if last is None else str(last.detection.latency_steps),
        'braking': str(braking).lower(),
    }
    return level, message, values
