"""
The main job in one command: run a scenario over DDS, record it, stop cleanly, analyse the bag.

``demo`` (``make demo``, ``python -m robust_adaptive_control.cli.demo``) starts the
``recorder``, ``trajectory``, ``controller`` and ``simulator`` nodes as separate processes (or,
with ``--composed``, all in this process on one executor), on a ROS domain of their own and on
localhost only. The recorder starts first and the simulator last; the simulator waits until the
controller and the recorder listen to ``joint_states`` (``wait_for_subscribers``), so no message
of the run is lost. A progress line follows the simulation time. When the trajectory node exits
(its reference has ended) the demo stops the simulator and the controller, then the recorder,
which finishes the bag; then it analyses the bag (:func:`..cli.analyze.analyze_log`), prints the
metrics with the set-up that ran and the published and recorded message counts, and writes
``metrics.json`` and the figures. A node that dies stops the run: the others are stopped, the
demo says which node died and why (exit status or signal, the end of its log), still finishes
(or recovers) the bag, and exits with status 1.

The last line printed is the verdict (:func:`judge`): ``demo: PASS  <scenario> <mode>: ...`` or
``demo: FAIL  ...``, from the acceptance bands of the scenario's headless twin (runs of the
scenario's own length) and, in realtime, the loop's health at the plant (the simulator's
``final counts``: missed steps, command latency p99, overruns) against the thresholds
(:data:`MAX_MISSED_PCT`, :data:`MAX_LATENCY_P99_MS`, :data:`MAX_OVERRUNS_PCT`; options
``--max-missed``, ``--max-latency-p99``, ``--max-overruns``).

With ``--stall-controller T:D`` (realtime, separate processes) the demo injects a fault: at
simulation time T it stops the controller process (SIGSTOP) and D seconds of wall time later
lets it go on (SIGCONT; always sent, also when the run ends early or is interrupted). Such a run
is judged on the stall aims (:data:`STALL_MAX_TORQUE`, :data:`STALL_MAX_RATE`,
:data:`STALL_BACK_WITHIN`, figures of :func:`..analysis.stall.stall_metrics`) instead of the
bands and the realtime health.

Exit status: 0 the run completed and the verdict is PASS; 1 a node died, the run stalled or the
bag could not be analysed; 2 bad options (argparse), or a run folder that cannot be created; 3
the run completed but a band or a realtime health check failed (or a health figure was not
measured); 130 interrupted (Ctrl-C, SIGTERM).

Priorities (realtime): the loop is simulator <-> controller. Where SCHED_FIFO is permitted the
simulator loop runs at :data:`..launch_common.REALTIME_PRIORITY` and the controller one below
(:attr:`..launch_common.RealtimeSettings.controller_priority`); without SCHED_FIFO the recorder
and the trajectory node are started under ``nice -n 10`` (:func:`..launch_common.niceness`) and,
once every node is started, this process (the monitor) lowers its own threads by 10, with or
without SCHED_FIFO. docs/demo.md describes the options and the output folder.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import replace
import os
import sys

from robust_adaptive_control.cli.demo_options import DemoOptions
from robust_adaptive_control.cli.demo_options import parse_options
from robust_adaptive_control.cli.demo_options import PROG
from robust_adaptive_control.cli.demo_processes import StopFlag
from robust_adaptive_control.cli.demo_report import EXIT_USAGE
from robust_adaptive_control.cli.demo_report import report
from robust_adaptive_control.cli.demo_runs import ComposedRun
from robust_adaptive_control.cli.demo_runs import ProcessRun
from robust_adaptive_control.cli.demo_runs import Progress
from robust_adaptive_control.cli.idle_spin import IdleSpinners
from robust_adaptive_control.domain import domain_environment
from robust_adaptive_control.domain import reserve_domain_id

# ---------------------------------------------------------------- entry point


def run_demo(options: DemoOptions) -> int:
    """
    Run the scenario, then :func:`report` on its bag.

    :param options: what to run.
    :return: the exit status (see :func:`report`).
    """
    if options.domain_id is None:
        # A free id, held until this process exits: no other run (demo, tests, benchmarks, ROS 2's
        # own tests) can take it meanwhile (robust_adaptive_control.domain).
        options = replace(options, domain_id=reserve_domain_id())
    # This process (the monitor, or the composed nodes) and the nodes it starts alike.
    os.environ.update(domain_environment(options.domain_id))
    try:
        options.logs.mkdir(parents=True)
    except OSError as err:
        print(f'{PROG}: error: cannot create the run folder {options.output}: '
              f'{err.strerror or err}', file=sys.stderr)
        return EXIT_USAGE
    where = 'in this process' if options.composed else 'as separate processes'
    print(f'{PROG}: {options.scenario.name}, {options.mode}, nodes {where} on ROS domain '
          f'{options.domain_id}; writing {options.output}', file=sys.stderr)
    awake = (IdleSpinners() if options.idle_spin and options.mode == 'realtime'
             else nullcontext())
    with StopFlag() as stop, awake:
        if options.composed:
            result = ComposedRun(options, stop).run()
        else:
            result = ProcessRun(options, stop, Progress(options.run_time, sys.stderr)).run()
        if result.ended:
            print(f'{PROG}: the reference has ended; the nodes are stopped', file=sys.stderr)
        return report(options, result)


def main(argv: list[str] | None = None) -> int:
    """
    Run ``demo``.

    :param argv: arguments without the program name; default ``sys.argv[1:]``.
    :return: 0 on success (verdict PASS), 1 when a node died, the run stalled or the bag could
        not be analysed, 3 when the run completed but a band or a realtime health check failed,
        130 when interrupted; argparse exits with 2 on bad arguments.
    """
    return run_demo(parse_options(argv))


if __name__ == '__main__':
    sys.exit(main())
