"""
One realtime closed loop at a time on this machine, across every test run on it.

A realtime demo needs the machine's CPUs on time (two SCHED_FIFO loops at 1 kHz). Two suites
started at the same moment in two clones would otherwise run their realtime demos together, and
two such loops plus their recorders on two cores miss their deadlines: not a loaded machine but
an overloaded one, where the loop's bands cannot hold. :func:`realtime_slot` takes an exclusive
``flock`` on a lock file in the temporary folder for the length of one realtime run; the other
suite's realtime run waits for it, its other tests go on (and load the machine, which the
realtime tests are built to stand).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
import fcntl
from pathlib import Path
import tempfile
import time

LOCK = Path(tempfile.gettempdir()) / 'robust_adaptive_control_realtime.lock'
WAIT = 1800.0  # s: another suite's realtime runs take a few minutes in all
POLL = 0.2  # s


@contextmanager
def realtime_slot(lock: Path = LOCK, wait: float = WAIT) -> Iterator[None]:
    """Hold the machine's realtime slot while the block runs (waiting up to ``wait`` s)."""
    with open(lock, 'a') as handle:
        deadline = time.monotonic() + wait
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise AssertionError(f'the realtime slot {lock} stayed taken for {wait:g} s '
                                         '(another test run holds it)') from None
                time.sleep(POLL)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
