"""
What a realtime simulator counts of its own loop: period errors and the loop at the plant.

Pure Python (O(1) per step, no rclpy): :class:`PeriodErrors` is a histogram with percentiles on
demand, :class:`LoopCounts` the answers as the plant saw them (docs/simulator.md, "The
loop as the plant sees it").
"""

from __future__ import annotations

from bisect import bisect_left
from itertools import accumulate
import math


class PeriodErrors:
    """
    Histogram of realtime period errors ``|period - dt|``: O(1) per step, percentiles on demand.

    Bins are 1 us wide below 1 ms and 100 us wide from 1 ms to 100 ms; larger errors share the
    last bin; the maximum is kept exactly. A percentile is reported as its bin's upper edge.
    """

    _FINE = 1000
    _BINS = 2000

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        """Forget every sample."""
        self.counts = [0] * self._BINS
        self.count = 0
        self.max = 0.0

    def add(self, error: float) -> None:
        """Count one period error (s, >= 0)."""
        us = error * 1e6
        i = int(us) if us < self._FINE else min(self._FINE + int((us - self._FINE) / 100.0),
                                                 self._BINS - 1)
        self.counts[i] += 1
        self.count += 1
        if error > self.max:
            self.max = error

    def percentile(self, p: float) -> float:
        """Return the ``p``-th percentile (0 < p <= 100) of the errors (s); 0 without samples."""
        if self.count == 0:
            return 0.0
        i = bisect_left(list(accumulate(self.counts)), math.ceil(p / 100.0 * self.count))
        edge_us = i + 1 if i < self._FINE else self._FINE + (i - self._FINE + 1) * 100
        return min(edge_us * 1e-6, self.max)


class LoopCounts:
    """
    The closed loop as the plant sees it (realtime), from the first accepted command on.

    ``steps``: steps taken; ``on_time``: steps that applied the answer to the state they start
    from; ``late``: steps that applied the answer to an older state (it came after the step's
    deadline, or the state was never answered; held within ``command_timeout``);
    ``brake_steps``: steps under ``timeout_policy``; ``missed``: states that never got an answer
    (between two answered states); ``latency``: time from publishing a state to receiving the
    command that answers it (s, a :class:`PeriodErrors` histogram).
    """

    def __init__(self) -> None:
        self.steps = 0
        self.on_time = 0
        self.late = 0
        self.brake_steps = 0
        self.missed = 0
        self.last_answered: int | None = None
        self.latency = PeriodErrors()

    def answered(self, step: int) -> None:
        """Count the first answer to the state of ``step`` (and the states skipped before it)."""
        last = self.last_answered
        if last is not None and step > last + 1:
            self.missed += step - last - 1
        self.last_answered = step

    def figures(self) -> dict[str, int]:
        """Return the counts and latency percentiles (us) as the summary and status report them."""
        latency = self.latency
        return {'loop_steps': self.steps, 'loop_on_time': self.on_time, 'loop_late': self.late,
                'loop_missed': self.missed,
                'loop_latency_p50_us': round(latency.percentile(50.0) * 1e6),
                'loop_latency_p99_us': round(latency.percentile(99.0) * 1e6),
                'loop_latency_max_us': round(latency.max * 1e6),
                'brake_steps': self.brake_steps}
