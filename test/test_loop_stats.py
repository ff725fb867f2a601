"""Loop statistics on synthetic log times with known rate, latencies, drops and missed steps."""

import math

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.analysis import loop_stats as ls
from robust_adaptive_control.units import NS_PER_S

MS = 1_000_000
T0 = 1_700_000_000 * NS_PER_S  # an epoch-like log time origin (ns)


def _synthetic(steps: int = 3000, wall_ms: int = 2, latency_ns=None):
    """
    Lockstep-like run: state k has stamp k ms and is received at T0 + k * wall_ms ms.

    The answer to state k arrives ``latency_ns[k]`` after it (default 100 us + k ns), so the
    wall rate is 1000 / wall_ms Hz whatever the simulation step.
    """
    k = np.arange(steps, dtype=np.int64)
    stamp = k * MS
    state_log = T0 + k * wall_ms * MS
    if latency_ns is None:
        latency_ns = 100_000 + k
    answer_log = state_log + latency_ns
    return stamp, state_log, stamp.copy(), answer_log


def test_clean_run_rate_and_latency_percentiles():
    stamp, state_log, a_stamp, a_log = _synthetic()
    stats = ls.loop_stats(stamp, state_log, answer_stamp_ns=a_stamp, answer_log_ns=a_log,
                          bag_end_ns=int(a_log[-1]))
    # 1 s windows of log time each see 500 states of 1 ms stamp spacing: 500 steps/s.
    assert stats.rate_achieved == pytest.approx(500.0)
    latencies = (100_000 + np.arange(3000)) / NS_PER_S
    assert_allclose(stats.latencies, latencies, rtol=0, atol=1e-15)
    # Latencies 100 us + k ns for k = 0..2999: median at k = 1499.5, p99 (linear) at 2969.01.
    assert stats.latency_p50 == pytest.approx((100_000 + 1499.5) / NS_PER_S, abs=1e-15)
    assert stats.latency_p99 == pytest.approx((100_000 + 0.99 * 2999) / NS_PER_S, abs=1e-15)
    assert stats.latency_max == pytest.approx((100_000 + 2999) / NS_PER_S, abs=1e-15)
    assert stats.missed_steps == 0
    assert stats.dropped_messages == 0
    assert stats.dt == pytest.approx(1e-3)
    assert stats.control_steps == 3000
    assert set(stats.as_dict()) == set(ls.STAT_KEYS)


def test_dropped_state_message_counts_once_and_does_not_miss_a_step():
    stamp, state_log, a_stamp, a_log = _synthetic()
    keep = np.arange(3000) != 50
    # The recorder lost state 50; the controller still answered it (its answer is recorded).
    stats = ls.loop_stats(stamp[keep], state_log[keep], answer_stamp_ns=a_stamp,
                          answer_log_ns=a_log, step_ns=MS)
    assert stats.dropped_messages == 1
    assert stats.missed_steps == 0
    assert stats.latencies.size == 2999  # the answer to the unrecorded state has no receipt
    assert stats.rate_achieved == pytest.approx(500.0)


def test_missed_step_is_a_state_without_an_answer():
    stamp, state_log, a_stamp, a_log = _synthetic()
    keep = ~np.isin(np.arange(3000), (30, 31, 900))
    stats = ls.loop_stats(stamp, state_log, answer_stamp_ns=a_stamp[keep],
                          answer_log_ns=a_log[keep])
    assert stats.missed_steps == 3
    assert stats.dropped_messages == 0


def test_republished_state_uses_the_first_receipt():
    stamp, state_log, a_stamp, a_log = _synthetic(steps=100)
    # The lockstep simulator re-sent state 10 after 150 ms without an answer; the answer came
    # 200 us after the re-send, so its latency from the first receipt is 150.2 ms.
    a_log = a_log.copy()
    a_log[10] = state_log[10] + 150 * MS + 200_000
    stamp = np.append(stamp, stamp[10])
    state_log = np.append(state_log, state_log[10] + 150 * MS)
    stats = ls.loop_stats(stamp, state_log, answer_stamp_ns=a_stamp, answer_log_ns=a_log)
    assert stats.latency_max == pytest.approx(0.1502, abs=1e-12)
    assert stats.control_steps == 100
    assert stats.dropped_messages == 0


def test_newest_step_is_pending_only_when_the_bag_ends_soon_after_it():
    stamp, state_log, a_stamp, a_log = _synthetic(steps=100)
    end = int(state_log[-1])
    pending = ls.loop_stats(stamp, state_log, answer_stamp_ns=a_stamp[:-1],
                            answer_log_ns=a_log[:-1], bag_end_ns=end + 10 * MS)
    assert pending.missed_steps == 0
    stalled = ls.loop_stats(stamp, state_log, answer_stamp_ns=a_stamp[:-1],
                            answer_log_ns=a_log[:-1], bag_end_ns=end + 2 * NS_PER_S)
    assert stalled.missed_steps == 1


def test_pairing_commands_by_log_order_without_controller_state():
    stamp, state_log, _, a_log = _synthetic(steps=2000, latency_ns=np.full(2000, 250_000))
    # One command 250 us after each state, plus a stray command before the first state.
    commands = np.concatenate(([T0 - MS], a_log))
    answered, kept = ls.pair_by_order(stamp, state_log, commands)
    assert_allclose(answered, stamp)
    assert_allclose(kept, a_log)
    stats = ls.loop_stats(stamp, state_log, command_log_ns=commands)
    assert stats.latency_p50 == pytest.approx(250e-6, abs=1e-15)
    assert stats.latency_max == pytest.approx(250e-6, abs=1e-15)
    assert stats.missed_steps == 0
    # A lost command: the state before it stays unanswered.
    stats = ls.loop_stats(stamp, state_log, command_log_ns=np.delete(a_log, 700))
    assert stats.missed_steps == 1


def test_published_minus_recorded_adds_to_the_gaps():
    stamp, state_log, a_stamp, a_log = _synthetic(steps=100)
    stats = ls.loop_stats(stamp, state_log, answer_stamp_ns=a_stamp, answer_log_ns=a_log,
                          published={'/effort_commands': 103, '/joint_states': 100},
                          recorded={'/effort_commands': 100, '/joint_states': 100})
    assert stats.dropped_messages == 3
    assert ls.unrecorded({'/a': 5}, {}) == 5
    assert ls.unrecorded({'/a': 5}, {'/a': 9}) == 0


def test_rate_is_the_median_over_windows_so_a_stall_does_not_move_it():
    # 5 s at 1 kHz wall rate with a 0.7 s stall in the middle (no states received).
    k = np.arange(5000, dtype=np.int64)
    log = T0 + k * MS + np.where(k >= 2500, 700 * MS, 0)
    assert ls.control_rate(k, log) == pytest.approx(1000.0)
    # Shorter than one window: the mean rate over the log.
    assert ls.control_rate(k[:500], log[:500]) == pytest.approx(1000.0)
    assert math.isnan(ls.control_rate(k[:1], log[:1]))


def test_no_answers_give_nan_latency_and_every_step_but_the_newest_missed():
    stamp, state_log, _, _ = _synthetic(steps=10)
    stats = ls.loop_stats(stamp, state_log)
    assert math.isnan(stats.latency_p50) and math.isnan(stats.latency_max)
    assert stats.missed_steps == 9


def test_infer_step_needs_two_stamps():
    assert ls.infer_step_ns([0, 2 * MS, 4 * MS, 4 * MS, 8 * MS]) == 2 * MS
    with pytest.raises(ValueError, match='two distinct'):
        ls.infer_step_ns([5, 5])


@given(st.lists(st.integers(min_value=0, max_value=400), min_size=2, max_size=60, unique=True))
def test_sequence_gaps_equal_the_missing_indices(indices):
    present = np.array(sorted(indices))
    expected = (present[-1] - present[0] + 1) - present.size
    assert ls.sequence_gaps(np.concatenate((present, present[:3]))) == expected


def test_answer_recorded_on_one_topic_only_is_a_dropped_message_not_a_missed_step():
    stamp, state_log, a_stamp, a_log = _synthetic(steps=1000)
    commands = a_log + 10_000  # each command 10 us after the controller state
    keep_state = np.arange(1000) != 200
    keep_command = np.arange(1000) != 600
    stats = ls.loop_stats(stamp, state_log, command_log_ns=commands[keep_command],
                          answer_stamp_ns=a_stamp[keep_state], answer_log_ns=a_log[keep_state])
    assert stats.dropped_messages == 2
    assert stats.missed_steps == 0
    # Both answers of step 300 lost: a missed step, nothing one-sided.
    both = np.arange(1000) != 300
    stats = ls.loop_stats(stamp, state_log, command_log_ns=commands[both],
                          answer_stamp_ns=a_stamp[both], answer_log_ns=a_log[both])
    assert stats.dropped_messages == 0
    assert stats.missed_steps == 1
    # Latency comes from the controller state when it was recorded.
    assert stats.latency_max == pytest.approx((100_000 + 999) / NS_PER_S, abs=1e-15)


def test_known_command_stamps_override_the_log_order():
    states, logs = [0, MS, 2 * MS], [10, 1_010, 2_010]
    commands = [1_500, 2_500, 5]  # the first two logged after the next state; one before any
    stamps, command_logs = ls.pair_by_order(states, logs, commands)
    assert stamps.tolist() == [MS, 2 * MS] and command_logs.tolist() == [1_500, 2_500]
    stamps, command_logs = ls.pair_by_order(states, logs, commands, [0, MS, 2 * MS])
    assert stamps.tolist() == [2 * MS, 0, MS] and command_logs.tolist() == [5, 1_500, 2_500]
    # Only the second known (it answered step 1): the others by log order, the early one dropped.
    stamps, _ = ls.pair_by_order(states, logs, commands, [-1, MS, -1])
    assert stamps.tolist() == [MS, MS]
