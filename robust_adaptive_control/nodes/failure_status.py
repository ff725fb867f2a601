"""
What a new simulator status says about the actuators, against what was known: a pure diff.

The simulator's ``~/status`` lists its failed joints (``failed_joints``) and its step. Against
the joints the last status listed, a new one can mean: the simulator was reset (its step went
back while failures were known: every actuator works again), joints restored, joints newly
failed. :func:`status_change` says which; the controller node applies it to its law.
"""

from __future__ import annotations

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
