"""
A controller stall in a recorded run: when the loop lost its controller, and how it came back.

A stall run (``demo --stall-controller T:D``, docs/demo.md "Stall injection") stops the
controller process for D seconds: the simulator keeps stepping the arm (under its damping brake
once ``command_timeout`` has passed) but no step gets an answer, so the recorder logs
``joint_states`` without ``controller/state``. When the controller resumes it rejoins the
reference from the arm's present tip position (docs/controller.md, "Late states").
:func:`stall_metrics` finds that gap in a :class:`~.bag_log.BagLog` and measures the resume:
the tip error when the controller came back, the torques and joint rates after it, and how long
the tip took to get back onto the planned path.

Plain numpy, no ROS. The log needs ``t`` (s, shape (N,)), ``qd`` (rad/s, (N, n)), ``effort``
(N m, (N, n): the torque applied over the step that ended at each row), ``answered`` (bool,
(N,)), and for the tip error either ``p`` with ``reference`` or ``p_d`` (m, (N, 2)) or, without
``p``, ``error_norm()``.

**The tip error** is ``||p - r||`` with ``r`` the *planned* reference (``log.reference``, the
recorded ``reference`` topic interpolated at each step), not ``log.p_d``: where the controller
logged ``controller/state``, ``p_d`` is the reference the law tracked, and during a rejoin that
is the blend that starts at the tip itself, so its error is 0 at the resume by construction.
``p_d`` stands in where the planned reference is not known (NaN, or no ``reference`` array).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

MIN_STALL_STEPS = 50
"""Fewest consecutive unanswered steps that make a stall: 50 ms at 1 kHz, the controller's
``late.stall_gap`` (0.05 s), the gap after which it rejoins instead of answering normally."""
BACK_UNDER_THRESHOLD = 0.01
"""Default tip error (m) below which the tip counts as back on the path (1 cm)."""
KEYS = ('stall_start', 'resume', 'stall_steps', 'error_at_resume', 'error_max_during',
        'peak_torque_after', 'peak_rate_after', 'back_under')
"""The keys of :func:`stall_metrics`, in order."""
UNITS = {'stall_start': 's', 'resume': 's', 'stall_steps': 'steps', 'error_at_resume': 'm',
         'error_max_during': 'm', 'peak_torque_after': 'N m', 'peak_rate_after': 'rad/s',
         'back_under': 's'}
"""Unit of each key of :func:`stall_metrics`."""


def tip_error(log: Any) -> Array:
    """
    Distance of the tip from the planned reference per step (m), shape (N,).

    ``||p - r||`` with ``r`` = ``log.reference`` where it is finite, else ``log.p_d`` (see the
    module docstring); ``log.error_norm()`` for a log without ``p`` (the joint: rad).
    """
    p = getattr(log, 'p', None)
    if p is None:
        return np.asarray(log.error_norm(), dtype=float)
    p = np.asarray(p, dtype=float)
    target = np.full(p.shape, np.nan) if getattr(log, 'p_d', None) is None else \
        np.asarray(log.p_d, dtype=float)
    reference = getattr(log, 'reference', None)
    if reference is not None and np.shape(reference) == p.shape:
        reference = np.asarray(reference, dtype=float)
        target = np.where(np.isfinite(reference), reference, target)
    return np.linalg.norm(p - target, axis=1)


def longest_gap(answered: NDArray[np.bool_], min_steps: int = MIN_STALL_STEPS
                ) -> tuple[int, int] | None:
    """
    Find the longest run of consecutive unanswered steps.

    :param answered: per step, whether the controller answered it, shape (N,).
    :param min_steps: fewest steps that count (shorter gaps are ordinary late answers).
    :return: ``(first, end)``: row indices of the run's first step and of the step after its
        last (``end == N`` when the run reaches the end of the log); the earliest of equally
        long runs; None when no run has ``min_steps`` steps.
    """
    missing = ~np.asarray(answered, dtype=bool)
    if not missing.any():
        return None
    edges = np.diff(np.concatenate([[0], missing.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    lengths = ends - starts
    best = int(np.argmax(lengths))  # the first of the longest
    if lengths[best] < min_steps:
        return None
    return int(starts[best]), int(ends[best])


def _max(values: Array) -> float | None:
    """Largest finite value, None when there is none."""
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None


def back_under_time(t: Array, error: Array, start: int, threshold: float) -> float | None:
    """
    Time from ``t[start]`` until ``error`` stays below ``threshold`` to the end of the log (s).

    The result is ``t[j] - t[start]`` for the first row ``j >= start`` after which (``j``
    included) every finite error is below ``threshold``: 0 when the error is below it from
    ``start`` on. NaN rows (no reference) neither break nor confirm it. None when the last
    finite error is not below ``threshold`` (the tip never stays back), or none is finite.
    """
    err = np.asarray(error[start:], dtype=float)
    finite = np.isfinite(err)
    if not finite.any():
        return None
    above = np.flatnonzero(finite & (err >= threshold))
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    later = np.flatnonzero(finite[last + 1:])
    if later.size == 0:
        return None  # the last finite error is still above the threshold
    return float(t[start + last + 1 + int(later[0])] - t[start])


def stall_metrics(log: Any, threshold: float = BACK_UNDER_THRESHOLD,
                  min_steps: int = MIN_STALL_STEPS) -> dict[str, Any] | None:
    """
    Measure the controller stall of a run and the recovery after it.

    The stall is the longest run of at least ``min_steps`` consecutive steps that the
    controller did not answer (``log.answered`` False, :func:`longest_gap`); the resume is the
    first answered step after it. "After the resume" means the rows after the resume row: their
    ``effort`` is the torque of steps that started at or after the resume (the resume row's own
    effort is the brake's, applied before it) and their rates follow from those torques.

    :param log: a :class:`~.bag_log.BagLog` of the arm, or any object with its arrays (module
        docstring).
    :param threshold: tip error below which the tip is back (m; 1 cm).
    :param min_steps: fewest unanswered steps that make a stall.
    :return: None when there is no stall, else a dict (keys :data:`KEYS`, units :data:`UNITS`):

        - ``stall_start``: time of the first unanswered step (s);
        - ``resume``: time of the first answered step after it (s); None when the stall lasts
          to the end of the log, and then so are the figures after it;
        - ``stall_steps``: unanswered steps in the stall (-);
        - ``error_at_resume``: tip error at the resume (m);
        - ``error_max_during``: largest tip error over the stall's steps (m);
        - ``peak_torque_after``: largest ``|effort|`` of any joint after the resume (N m);
        - ``peak_rate_after``: largest ``|q'|`` of any joint after the resume (rad/s);
        - ``back_under``: time from the resume until the tip error stays below ``threshold``
          to the end of the log (s, :func:`back_under_time`); None if it never does.
    """
    gap = longest_gap(log.answered, min_steps)
    if gap is None:
        return None
    first, end = gap
    t = np.asarray(log.t, dtype=float)
    error = tip_error(log)
    out: dict[str, Any] = dict.fromkeys(KEYS)
    out.update(stall_start=float(t[first]), stall_steps=end - first,
               error_max_during=_max(error[first:end]))
    if end >= t.size:
        return out
    effort = np.abs(np.asarray(log.effort, dtype=float)[end + 1:])
    rates = np.abs(np.asarray(log.qd, dtype=float)[end + 1:])
    at_resume = float(error[end])
    out.update(resume=float(t[end]),
               error_at_resume=at_resume if np.isfinite(at_resume) else None,
               peak_torque_after=_max(effort.ravel()), peak_rate_after=_max(rates.ravel()),
               back_under=back_under_time(t, error, end, threshold))
    return out
