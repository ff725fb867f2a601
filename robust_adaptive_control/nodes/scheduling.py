"""
Real-time scheduling of a node's process: SCHED_FIFO and CPU placement for every thread.

A node's messages are received by the middleware's own threads (Fast DDS receive and event
threads) before the executor sees them. Raising only the thread that spins the executor leaves
those threads in the normal scheduler, where any busy process on the machine delays them by
milliseconds; so the priority and the CPU set are applied to every thread of the process
(``/proc/self/task``), after the node (and with it the middleware) has started. Threads started
later inherit them. docs/simulator.md ("Real-time scheduling") explains the choices.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import os


@dataclass
class Scheduling:
    """
    What :func:`apply_scheduling` did, to undo it and to report it.

    :param description: ``SCHED_FIFO 19, CPUs 1`` or ``normal``.
    :param previous: per thread id, its (policy, priority, CPU set) before the change.
    :param problem: why a request was refused (None when it was applied).
    """

    description: str
    previous: dict[int, tuple[int, int, set[int]]]
    problem: str | None = None


def _threads() -> list[int]:
    try:
        return sorted(int(tid) for tid in os.listdir('/proc/self/task'))
    except OSError:
        return [0]


def check_cpus(cpus: Sequence[int]) -> tuple[int, ...]:
    """
    Validate a CPU list against the CPUs this process may use.

    :raises ValueError: naming the CPUs that do not exist or are not allowed.
    """
    allowed = os.sched_getaffinity(0)
    wanted = tuple(int(c) for c in cpus)
    bad = sorted(set(wanted) - allowed)
    if bad:
        raise ValueError(f'cpu_affinity {list(wanted)}: CPU(s) {bad} are not available to this '
                         f'process (allowed: {sorted(allowed)})')
    return wanted


def apply_scheduling(priority: int, cpus: Sequence[int] = ()) -> Scheduling:
    """
    Put every thread of this process under SCHED_FIFO ``priority`` and on ``cpus``.

    :param priority: 1..99, or 0 to keep the normal scheduler.
    :param cpus: CPU numbers; empty keeps the CPU set.
    :return: what was done; ``problem`` says why SCHED_FIFO or the CPU set was refused (then
        the process keeps its normal scheduling, nothing half applied).
    """
    previous: dict[int, tuple[int, int, set[int]]] = {}
    tids = _threads()
    for tid in tids:
        try:
            previous[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority,
                             os.sched_getaffinity(tid))
        except OSError:
            continue  # a thread that ended meanwhile
    done = Scheduling('normal', previous)
    try:
        for tid in previous:
            if cpus:
                os.sched_setaffinity(tid, set(cpus))
            if priority > 0:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        restore_scheduling(done)
        done.problem = f'{err.strerror or err} (needs root or an rtprio limit)'
        return done
    parts = [f'SCHED_FIFO {priority}' if priority > 0 else 'normal']
    if cpus:
        parts.append(f'CPUs {",".join(str(c) for c in cpus)}')
    done.description = ', '.join(parts)
    return done


def restore_scheduling(done: Scheduling) -> None:
    """Put every thread that still exists back to its scheduling of before the change."""
    for tid, (policy, priority, cpus) in done.previous.items():
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
            os.sched_setaffinity(tid, cpus)
        except OSError:
            continue
    done.description = 'normal'


def parse_cpus(text: str) -> tuple[int, ...]:
    """
    Read ``cpu_affinity``: comma-separated CPU numbers ('' for none), checked against the CPUs.

    :raises ValueError: for a malformed list or a CPU this process may not use.
    """
    text = str(text).strip()
    if not text:
        return ()
    try:
        cpus = tuple(int(part) for part in text.split(','))
    except ValueError:
        raise ValueError(f"cpu_affinity must be comma-separated CPU numbers such as '1' or "
                         f"'0,1' (got {text!r})") from None
    return check_cpus(cpus)
