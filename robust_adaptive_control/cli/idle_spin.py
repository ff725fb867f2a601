"""
Keep one CPU awake at the lowest priority there is: a spin loop under SCHED_IDLE.

``python -m robust_adaptive_control.cli.idle_spin --cpu 1`` (``demo`` starts one per CPU in
realtime runs; docs/simulator.md, "Real-time scheduling", has the measurements).

On this kind of virtual machine (no cpuidle driver) an idle CPU halts, and waking it costs a
round trip through the hypervisor: the 1 kHz loop's state-to-answer latency p99 was 1.3 ms with
the machine idle against 0.7 ms with a CPU-burning process running. A SCHED_IDLE task runs only
when the CPU would otherwise be idle and is preempted at once by any other task, so the CPU
never halts and nothing else loses its time (CFS gives SCHED_IDLE a weight of 3 against 1024
for a normal task). The price is a CPU that shows 100 % busy and draws power.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys

SPINS_PER_CHECK = 200_000  # loop turns between two checks that the parent still lives (~5 ms)


def main(argv: list[str] | None = None) -> int:
    """Pin this process to ``--cpu``, put it under SCHED_IDLE and spin until a signal."""
    parser = argparse.ArgumentParser(prog='idle_spin', description=__doc__.splitlines()[1])
    parser.add_argument('--cpu', type=int, required=True, help='CPU to keep awake')
    parser.add_argument('--parent', type=int, default=None,
                        help='end when this process is no longer the parent (default: the '
                             'parent at start)')
    args = parser.parse_args(argv)
    try:
        os.sched_setaffinity(0, {args.cpu})
    except OSError as err:
        parser.error(f'--cpu {args.cpu}: {err.strerror} (CPUs available: '
                     f'{sorted(os.sched_getaffinity(0))})')
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    parent = os.getppid() if args.parent is None else args.parent
    try:
        # Ends by itself when its parent is gone (a demo killed with SIGKILL cannot kill it).
        while os.getppid() == parent:
            for _ in range(SPINS_PER_CHECK):
                pass
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == '__main__':
    sys.exit(main())


class IdleSpinners:
    """
    One :func:`main` process per CPU while the context lasts; all are killed on exit.

    :param cpus: the CPUs to keep awake; default: every CPU this process may use.
    """

    def __init__(self, cpus: list[int] | None = None) -> None:
        self.cpus = sorted(os.sched_getaffinity(0)) if cpus is None else list(cpus)
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> IdleSpinners:
        for cpu in self.cpus:
            self.procs.append(subprocess.Popen(
                [sys.executable, '-m', 'robust_adaptive_control.cli.idle_spin', '--cpu',
                 str(cpu), '--parent', str(os.getpid())], stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        return self

    def __exit__(self, *exc: object) -> None:
        for proc in self.procs:
            proc.kill()
        for proc in self.procs:
            proc.wait()
        self.procs.clear()
