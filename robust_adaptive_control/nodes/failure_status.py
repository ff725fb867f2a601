"""
What a new simulator status says about the actuators, against what was known: a pure diff.

The simulator's ``~/status`` lists its failed joints (``failed_joints``) and its step. Against
the joints the last status listed, a new one can mean: the simulator was reset (its step went
back while failures were known: every actuator works again), joints restored, joints newly
failed. :func:`status_change` says which; the controller node applies it to its law.
"""

from __future__ import annotations

from collections.abc import Sequence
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
