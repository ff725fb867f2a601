"""
Aligning a bag's messages to the control steps, and the arm signals computed from the states.

Pure numpy: which state stream is the run (:func:`consistent_states`), the first value per
stamp, held commands, the reference and reference model at the step times, the decoupling
determinants and the model mismatch (docs/analysis.md has the rules).
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence
import math

import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.control.reference_model import ReferenceModel
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.reference_stream import ReferenceBuffer
from robust_adaptive_control.planning.singularity import decoupling_matrix_3link

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

# A stamp jump of more than this (ns of simulation time) that is also more than JUMP_SPEED
# times the log time it took is not the simulator stepping: the states after it belong to
# another stream (a foreign publisher, an injected or replayed state).
JUMP_NS = 1_000_000_000
JUMP_SPEED = 100.0


def longest_non_decreasing(values: Sequence[int]) -> list[int]:
    """Return the indices of a longest non-decreasing subsequence of ``values`` (in order)."""
    tails: list[int] = []  # tails[L] = index ending the best subsequence of length L + 1
    tail_values: list[int] = []
    before = [-1] * len(values)
    for i, v in enumerate(values):
        at = bisect_right(tail_values, v)
        before[i] = tails[at - 1] if at > 0 else -1
        if at == len(tails):
            tails.append(i)
            tail_values.append(v)
        else:
            tails[at] = i
            tail_values[at] = v
    out: list[int] = []
    i = tails[-1] if tails else -1
    while i >= 0:
        out.append(i)
        i = before[i]
    return out[::-1]


def consistent_states(stamps: IntArray, logs: IntArray) -> NDArray[np.bool_]:
    """
    Mask of the states that form the run: one stream whose stamps grow with log time.

    In log order, the longest non-decreasing run of stamps is kept (a state stamped in the
    past is out of order); it is cut where the stamp jumps by more than :data:`JUMP_NS` at
    more than :data:`JUMP_SPEED` times wall speed, and the longest piece is the run.
    """
    order = np.argsort(logs, kind='stable')
    kept = order[longest_non_decreasing(stamps[order].tolist())]
    if kept.size > 1:
        jump = np.diff(stamps[kept])
        took = np.diff(logs[kept])
        cuts = np.flatnonzero((jump > JUMP_NS) & (jump > JUMP_SPEED * np.maximum(took, 1)))
        if cuts.size:
            bounds = np.concatenate([[0], cuts + 1, [kept.size]])
            longest = int(np.argmax(np.diff(bounds)))
            kept = kept[bounds[longest]:bounds[longest + 1]]
    mask = np.zeros(stamps.size, dtype=bool)
    mask[kept] = True
    return mask



def first_per_stamp(row_stamps: IntArray, stamps: IntArray, values: Array) -> Array:
    """
    For each row stamp, the first value (in the given order) carrying that stamp.

    :param row_stamps: stamps of the rows (ns), sorted, shape (N,).
    :param stamps: stamp of each value (ns), shape (M,).
    :param values: the values in arrival order, shape (M, ...).
    :return: shape (N, ...); NaN where no value has the row's stamp.
    """
    values = np.asarray(values, dtype=float)
    out = np.full((row_stamps.size, *values.shape[1:]), math.nan)
    if stamps.size == 0 or row_stamps.size == 0:
        return out
    unique, first = np.unique(stamps, return_index=True)
    where = np.clip(np.searchsorted(unique, row_stamps), 0, unique.size - 1)
    hit = unique[where] == row_stamps
    out[hit] = values[first[where[hit]]]
    return out


def hold_last(values: Array) -> Array:
    """
    Fill rows with a NaN by the last complete row before them (zeros before the first).

    :param values: shape (N, r).
    :return: a new array, shape (N, r).
    """
    known = np.all(np.isfinite(values), axis=1)
    last = np.maximum.accumulate(np.where(known, np.arange(known.size), -1))
    return np.where((last >= 0)[:, None], values[np.maximum(last, 0)], 0.0)


def reference_at(buffer: ReferenceBuffer | None, t: Array, dimension: int) -> tuple[Array, ...]:
    """
    Evaluate the merged reference at each time: positions, velocities and accelerations.

    :param buffer: merged windows, or None when no reference was recorded.
    :param t: times (s), shape (N,).
    :param dimension: components of the reference (2 for the tip, 1 for r).
    :return: three arrays of shape (N, dimension); NaN outside the buffered span.
    """
    out = tuple(np.full((t.size, dimension), math.nan) for _ in range(3))
    if buffer is None:
        return out
    for i, ti in enumerate(t):
        if buffer.covers(ti, ti):
            out[0][i], out[1][i], out[2][i] = buffer.evaluate(float(ti))
    return out


def reference_model_output(buffer: ReferenceBuffer | None, t: Array, dt: float,
                           gains: MracGains) -> tuple[Array, Array]:
    """
    Output of the MRAC reference model (theory 2.1) driven by the recorded r(t), at the rows.

    :param buffer: merged ``reference`` windows of r (rad), or None.
    :param t: row times (s), shape (N,), increasing.
    :param dt: control period (s): the model's RK4 step.
    :param gains: the model's a0, a1, b.
    :return: ``(thm, thm')`` (rad, rad/s), shape (N,) each; NaN from the first row whose next
        step the reference does not cover.
    """
    thm, thmd = np.full(t.size, math.nan), np.full(t.size, math.nan)
    if buffer is None:
        return thm, thmd
    model = ReferenceModel(gains.a0, gains.a1, gains.b, dt)
    command = buffer.evaluate_scalar
    for i, ti in enumerate(t):
        ti = float(ti)
        if not buffer.covers(ti, ti + dt):
            break
        thm[i], thmd[i] = model.sample(ti, command)
        model.advance(ti, command(ti)[0], command)
    return thm, thmd


# ---------------------------------------------------------------- arm model signals


def decoupling_batch(params: PlanarArmParams, q: Array) -> Array:
    """
    ``D_a(q)`` for many configurations (closed form for 3 links, else the general model).

    :param params: arm data.
    :param q: joint angles (rad), shape (N, n).
    :return: shape (N, 2, r).
    """
    if params.n == 3:
        return decoupling_matrix_3link(params, q)
    return np.stack([planar_arm.decoupling_matrix(params, qi) for qi in q])


def mismatch_batch(real: PlanarArmParams, nominal: PlanarArmParams, q: Array) -> Array:
    """
    ``||D_a Dhat_a^+ - I||`` (induced 2-norm) along a run, theory 3.1 ``mismatch_max``.

    :param real: the plant's arm data.
    :param nominal: the controller's nominal data.
    :param q: joint angles (rad), shape (N, n).
    :return: shape (N,).
    """
    d_real = decoupling_batch(real, q)
    d_hat_pinv = np.linalg.pinv(decoupling_batch(nominal, q))
    return np.linalg.norm(d_real @ d_hat_pinv - np.eye(d_real.shape[1]), ord=2, axis=(1, 2))
