"""Tests of nodes.loop_counts: the realtime simulator's period-error histogram and loop counts."""

import pytest
from robust_adaptive_control.nodes.loop_counts import LoopCounts
from robust_adaptive_control.nodes.loop_counts import PeriodErrors


def test_period_errors_percentiles():
    errors = PeriodErrors()
    assert errors.percentile(99.0) == 0.0
    for us in range(1, 101):  # 1 .. 100 us, each once
        errors.add(us * 1e-6 - 1e-9)
    errors.add(0.0505)  # 50.5 ms: a coarse bin
    assert errors.percentile(50.0) == pytest.approx(51e-6)
    assert errors.percentile(99.0) == pytest.approx(100e-6)
    assert errors.percentile(100.0) == pytest.approx(0.0505)
    assert errors.max == 0.0505 and errors.count == 101
    errors.clear()
    assert errors.count == 0


def test_loop_counts_count_the_states_between_two_answers_as_missed():
    loop = LoopCounts()
    for step in (0, 1, 4, 5, 9):  # 2, 3 and 6, 7, 8 never answered
        loop.answered(step)
    assert loop.missed == 5 and loop.last_answered == 9
    loop.latency.add(350e-6)
    loop.latency.add(700e-6)
    figures = loop.figures()
    assert figures['loop_missed'] == 5
    assert figures['loop_latency_p50_us'] == 351 and figures['loop_latency_max_us'] == 700
    assert set(figures) == {'loop_steps', 'loop_on_time', 'loop_late', 'loop_missed',
                            'loop_latency_p50_us', 'loop_latency_p99_us', 'loop_latency_max_us',
                            'brake_steps'}
