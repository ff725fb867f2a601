"""
Control-loop statistics of a recorded run: achieved rate, latency, missed steps, dropped messages.

Source: docs/theory.md section 3.1 (keys ``rate_achieved``, ``latency_p50``, ``latency_p99``,
``latency_max``, ``missed_steps``, ``dropped_messages``) and the topic contract (one
``effort_commands`` message per ``joint_states`` stamp; stamps are simulation times ``k dt``).

Inputs are integer nanoseconds: a message's header stamp (``*_stamp_ns``) and the time the
recorder received it (``*_log_ns``, MCAP log_time). Both streams are seen by the same recorder,
so a latency here is "state received by the recorder" to "answer received by the recorder":
the transport delay of the state to the controller, the control step, and the transport of the
answer, minus the (equal) recorder-side delays. Definitions:

- control step: a distinct ``joint_states`` stamp; its receipt is the first message with that
  stamp (the lockstep simulator re-publishes an unanswered state, which is not a new step).
- ``rate_achieved``: steps per second of log time (wall clock). The log is cut into 1 s
  windows from the first step advance; a window's rate is the advance of the step index
  ``round(stamp / dt)`` across it; the value is the median over full windows (or the mean rate
  over the whole log when it is shorter than one window).
- answers: a ``controller/state`` message answers the step its stamp names; an
  ``effort_commands`` message (no stamp) answers the step the caller says it answers where that
  is known exactly (``command_stamp_ns``: the bag analysis matches the command's values with
  the unclipped command the controller logged for a step), else the step of the newest
  ``joint_states`` received before it (pairing by log-time order).
- latency: answer log time minus the receipt of the step it answers, from the
  ``controller/state`` answers, or from the commands when that topic was not recorded.
- ``missed_steps``: steps answered by neither topic, except the newest one when the bag ends
  less than 1 s after its receipt (the recording stopped while its answer was pending).
- ``dropped_messages``: gaps in the step sequence (``round(diff / dt) - 1`` summed), plus the
  steps answered by one of the two answer topics but not the other (the controller publishes
  both every step, so the recorder lost one), plus published minus recorded counts where a
  publisher's own count is known.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray
from robust_adaptive_control.units import NS_PER_S

IntArray = NDArray[np.int64]
Array = NDArray[np.float64]

WINDOW_NS = NS_PER_S
PENDING_NS = NS_PER_S
STAT_KEYS = ('rate_achieved', 'latency_p50', 'latency_p99', 'latency_max', 'missed_steps',
             'dropped_messages')


@dataclass(frozen=True, eq=False)
class LoopStats:
    """
    Loop statistics of one run (theory 3.1 keys as attributes).

    :param rate_achieved: median control rate (Hz, steps per wall second).
    :param latency_p50: median state-to-answer latency (s), NaN without answers.
    :param latency_p99: 99th percentile latency (s, linear interpolation), NaN without answers.
    :param latency_max: largest latency (s), NaN without answers.
    :param missed_steps: control steps without an answer (count).
    :param dropped_messages: step-sequence gaps plus published minus recorded (count).
    :param dt: control period used for the step index (s).
    :param control_steps: distinct ``joint_states`` stamps (count).
    :param latencies: every latency (s), in answer order, shape (A,).
    """

    rate_achieved: float
    latency_p50: float
    latency_p99: float
    latency_max: float
    missed_steps: int
    dropped_messages: int
    dt: float
    control_steps: int
    latencies: Array

    def as_dict(self) -> dict[str, float | int]:
        """Return the theory 3.1 keys with plain Python numbers (NaN stays NaN)."""
        return {key: getattr(self, key) for key in STAT_KEYS}


def _int_array(values: ArrayLike) -> IntArray:
    return np.asarray(values, dtype=np.int64).reshape(-1)


def infer_step_ns(stamp_ns: ArrayLike) -> int:
    """
    Control period from the stamps: the median of the positive differences of distinct stamps.

    :param stamp_ns: header stamps (ns), any order, repeats allowed.
    :return: period (ns).
    :raises ValueError: fewer than two distinct stamps.
    """
    unique = np.unique(_int_array(stamp_ns))
    if unique.size < 2:
        raise ValueError('the control period needs at least two distinct joint_states stamps')
    return int(np.median(np.diff(unique)))


def first_receipts(stamp_ns: ArrayLike, log_ns: ArrayLike) -> tuple[IntArray, IntArray]:
    """
    Distinct stamps and the log time of the first message carrying each.

    :param stamp_ns: header stamps (ns), shape (N,).
    :param log_ns: log times (ns) of the same messages, shape (N,).
    :return: sorted distinct stamps (ns) and their first log times (ns), shapes (S,).
    """
    stamp_ns = _int_array(stamp_ns)
    log_ns = _int_array(log_ns)
    if stamp_ns.shape != log_ns.shape:
        raise ValueError(f'{stamp_ns.size} stamps but {log_ns.size} log times')
    order = np.lexsort((log_ns, stamp_ns))
    stamps, first = np.unique(stamp_ns[order], return_index=True)
    return stamps, log_ns[order][first]


def step_index(stamp_ns: ArrayLike, step_ns: int) -> IntArray:
    """Step number ``round(stamp / dt)`` of each stamp (ns in, integers out)."""
    stamp_ns = _int_array(stamp_ns)
    return np.rint(stamp_ns / float(step_ns)).astype(np.int64)


def control_rate(step: ArrayLike, receipt_ns: ArrayLike, window_ns: int = WINDOW_NS) -> float:
    """
    Median steps per wall second over full log-time windows (see the module docstring).

    :param step: step index of each control step, shape (S,).
    :param receipt_ns: log time of each step's first receipt (ns), shape (S,).
    :param window_ns: window length (ns).
    :return: rate (Hz); NaN with fewer than two steps or no elapsed log time.
    """
    step = _int_array(step)
    receipt_ns = _int_array(receipt_ns)
    order = np.argsort(receipt_ns, kind='stable')
    step, receipt_ns = np.maximum.accumulate(step[order]), receipt_ns[order]
    if step.size < 2 or receipt_ns[-1] <= receipt_ns[1]:
        return _mean_rate(step, receipt_ns)
    start, end = receipt_ns[1], receipt_ns[-1]
    windows = int((end - start) // window_ns)
    if windows < 1:
        return _mean_rate(step, receipt_ns)
    edges = start + window_ns * np.arange(windows + 1, dtype=np.int64)
    # Step index reached by each edge: the newest step received at or before it.
    reached = step[np.searchsorted(receipt_ns, edges, side='right') - 1]
    return float(np.median(np.diff(reached)) * NS_PER_S / window_ns)


def _mean_rate(step: IntArray, receipt_ns: IntArray) -> float:
    if step.size < 2 or receipt_ns[-1] <= receipt_ns[0]:
        return math.nan
    return float((step[-1] - step[0]) * NS_PER_S / (receipt_ns[-1] - receipt_ns[0]))


def command_steps(state_stamp_ns: ArrayLike, state_log_ns: ArrayLike,
                  command_log_ns: ArrayLike) -> tuple[IntArray, NDArray[np.bool_]]:
    """
    Stamp answered by each command: that of the newest state received before the command.

    :param state_stamp_ns: ``joint_states`` stamps (ns), shape (N,).
    :param state_log_ns: their log times (ns), shape (N,).
    :param command_log_ns: ``effort_commands`` log times (ns), shape (C,), any order.
    :return: the answered stamp (ns) of each command in the given order, and whether a state
        was received before it (where not, the stamp is meaningless), shapes (C,).
    """
    state_stamp_ns = _int_array(state_stamp_ns)
    state_log_ns = _int_array(state_log_ns)
    order = np.argsort(state_log_ns, kind='stable')
    before = np.searchsorted(state_log_ns[order], _int_array(command_log_ns), side='right') - 1
    paired = before >= 0
    if state_stamp_ns.size == 0:
        return np.zeros(paired.size, dtype=np.int64), paired
    return state_stamp_ns[order][np.maximum(before, 0)], paired


def pair_by_order(state_stamp_ns: ArrayLike, state_log_ns: ArrayLike,
                  command_log_ns: ArrayLike,
                  known_stamp_ns: ArrayLike | None = None) -> tuple[IntArray, IntArray]:
    """
    Pair commands with the steps they answer (see :func:`command_steps`).

    :param state_stamp_ns: ``joint_states`` stamps (ns), shape (N,).
    :param state_log_ns: their log times (ns), shape (N,).
    :param command_log_ns: ``effort_commands`` log times (ns), shape (C,).
    :param known_stamp_ns: per command (same order), the stamp it answers where known exactly,
        negative where not (those are paired by log-time order); None: none known.
    :return: answered stamps (ns) and the commands' log times (ns), in log-time order, shapes
        (A,); commands received before any state, and not known, are left out (A <= C).
    """
    command_log_ns = _int_array(command_log_ns)
    order = np.argsort(command_log_ns, kind='stable')
    logs = command_log_ns[order]
    stamps, paired = command_steps(state_stamp_ns, state_log_ns, logs)
    if known_stamp_ns is not None:
        known = _int_array(known_stamp_ns)[order]
        exact = known >= 0
        stamps = np.where(exact, known, stamps)
        paired = paired | exact
    return stamps[paired], logs[paired]


def answer_latencies(stamps: IntArray, receipts: IntArray, answer_stamp_ns: ArrayLike,
                     answer_log_ns: ArrayLike) -> Array:
    """
    Latency of each answer: its log time minus the receipt of the step it names.

    :param stamps: sorted distinct state stamps (ns), shape (S,).
    :param receipts: first receipt of each (ns), shape (S,).
    :param answer_stamp_ns: the step each answer names (ns), shape (A,).
    :param answer_log_ns: answer log times (ns), shape (A,).
    :return: latencies (s) of the answers whose step was recorded, shape (<= A,).
    """
    answer_stamp_ns = _int_array(answer_stamp_ns)
    answer_log_ns = _int_array(answer_log_ns)
    if answer_stamp_ns.shape != answer_log_ns.shape:
        raise ValueError(f'{answer_stamp_ns.size} answer stamps but {answer_log_ns.size} times')
    if stamps.size == 0:
        return np.zeros(0)
    where = np.clip(np.searchsorted(stamps, answer_stamp_ns), 0, stamps.size - 1)
    known = stamps[where] == answer_stamp_ns
    return (answer_log_ns[known] - receipts[where[known]]) / NS_PER_S


def missed_steps(stamps: IntArray, receipts: IntArray, answered_stamp_ns: ArrayLike,
                 bag_end_ns: int, pending_ns: int = PENDING_NS) -> int:
    """
    Control steps without an answer; an unanswered newest step may still be pending.

    The newest step is pending, not missed, when the bag ends less than ``pending_ns`` after
    its receipt (the recording stopped while the answer was on its way). A controller that
    stopped answering leaves the lockstep simulator re-publishing that state, so the bag goes
    on and the step counts.

    :param stamps: sorted distinct state stamps (ns), shape (S,).
    :param receipts: first receipt of each (ns), shape (S,).
    :param answered_stamp_ns: stamps named by the answers (ns).
    :param bag_end_ns: log time of the last message of the bag (ns).
    :param pending_ns: how long an answer may take before the newest step counts (ns).
    :return: count.
    """
    if stamps.size == 0:
        return 0
    unanswered = ~np.isin(stamps, _int_array(answered_stamp_ns))
    newest = int(np.argmax(receipts))
    if unanswered[newest] and bag_end_ns - receipts[newest] < pending_ns:
        unanswered[newest] = False
    return int(np.count_nonzero(unanswered))


def sequence_gaps(step: ArrayLike) -> int:
    """
    Count the steps missing from the sequence: ``sum(round(diff) - 1)`` over distinct steps.

    :param step: step indices, any order, repeats allowed.
    :return: count.
    """
    unique = np.unique(_int_array(step))
    if unique.size < 2:
        return 0
    return int(np.sum(np.diff(unique) - 1))


def unrecorded(published: Mapping[str, int], recorded: Mapping[str, int]) -> int:
    """
    Sum published minus recorded over the topics whose published count is known.

    :param published: messages published per topic (from a publisher's own counter).
    :param recorded: messages in the bag per topic.
    :return: count (never negative per topic).
    """
    return int(sum(max(0, int(n) - int(recorded.get(topic, 0)))
                   for topic, n in published.items()))


def _percentiles(latencies: Array) -> tuple[float, float, float]:
    if latencies.size == 0:
        return math.nan, math.nan, math.nan
    p50, p99 = np.percentile(latencies, [50.0, 99.0])
    return float(p50), float(p99), float(latencies.max())


def one_sided_answers(stamps: IntArray, command_stamps: IntArray,
                      answer_stamps: IntArray) -> int:
    """
    Count the recorded steps answered by a command but no controller state, or the reverse.

    Only recorded steps count: the command answering a step whose state was lost pairs with
    the step before (already counted as a sequence gap).

    :param stamps: the recorded steps (ns).
    :param command_stamps: steps named by the paired commands (ns).
    :param answer_stamps: steps named by the ``controller/state`` messages (ns).
    :return: count.
    """
    return int(np.intersect1d(np.setxor1d(command_stamps, answer_stamps), stamps).size)


def loop_stats(state_stamp_ns: ArrayLike, state_log_ns: ArrayLike, *,
               command_log_ns: ArrayLike | None = None, answer_stamp_ns: ArrayLike | None = None,
               answer_log_ns: ArrayLike | None = None, step_ns: int | None = None,
               bag_end_ns: int | None = None, published: Mapping[str, int] | None = None,
               recorded: Mapping[str, int] | None = None,
               command_stamp_ns: ArrayLike | None = None) -> LoopStats:
    """
    All loop statistics of a run (definitions in the module docstring).

    :param state_stamp_ns: ``joint_states`` header stamps (ns), shape (N,), N >= 1.
    :param state_log_ns: their log times (ns), shape (N,).
    :param command_log_ns: ``effort_commands`` log times (ns), or None when the topic was not
        recorded.
    :param answer_stamp_ns: ``controller/state`` stamps (ns), or None when not recorded.
    :param answer_log_ns: their log times (ns), with ``answer_stamp_ns``.
    :param step_ns: control period (ns); inferred from the stamps when None.
    :param bag_end_ns: log time of the bag's last message (ns); default the newest log time seen.
    :param published: per-topic published counts where known (else no such term).
    :param recorded: per-topic recorded counts, with ``published``.
    :param command_stamp_ns: per command (the order of ``command_log_ns``), the stamp it
        answers where known exactly, negative where not (see :func:`pair_by_order`).
    :return: the statistics.
    """
    stamps, receipts = first_receipts(state_stamp_ns, state_log_ns)
    if stamps.size == 0:
        raise ValueError('loop statistics need at least one joint_states message')
    step_ns = infer_step_ns(stamps) if step_ns is None else int(step_ns)
    empty = np.zeros(0, dtype=np.int64)
    cmd_stamps, cmd_logs = (empty, empty) if command_log_ns is None else pair_by_order(
        state_stamp_ns, state_log_ns, command_log_ns, command_stamp_ns)
    if answer_stamp_ns is None:
        latencies = answer_latencies(stamps, receipts, cmd_stamps, cmd_logs)
        answered, one_sided, answer_logs = cmd_stamps, 0, cmd_logs
    else:
        answer_stamps = _int_array(answer_stamp_ns)
        answer_logs = _int_array(answer_log_ns)
        latencies = answer_latencies(stamps, receipts, answer_stamps, answer_logs)
        answered = np.union1d(answer_stamps, cmd_stamps)
        one_sided = 0 if command_log_ns is None else one_sided_answers(
            stamps, cmd_stamps, answer_stamps)
    end = _bag_end(bag_end_ns, state_log_ns, answer_logs, cmd_logs)
    dropped = (sequence_gaps(step_index(stamps, step_ns)) + one_sided
               + unrecorded(published or {}, recorded or {}))
    p50, p99, worst = _percentiles(latencies)
    return LoopStats(
        rate_achieved=control_rate(step_index(stamps, step_ns), receipts), latency_p50=p50,
        latency_p99=p99, latency_max=worst,
        missed_steps=missed_steps(stamps, receipts, answered, end), dropped_messages=dropped,
        dt=step_ns / NS_PER_S, control_steps=int(stamps.size), latencies=latencies)


def _bag_end(bag_end_ns: int | None, *log_arrays: ArrayLike) -> int:
    if bag_end_ns is not None:
        return int(bag_end_ns)
    return int(max(int(np.max(a)) for a in map(np.asarray, log_arrays) if a.size))
