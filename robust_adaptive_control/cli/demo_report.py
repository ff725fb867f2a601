"""
The demo's report of a finished run, and its exit status.

The bag analysed, ``metrics.json`` written, the set-up, counts and verdict printed, the exit
status chosen (docs/demo.md, "The output folder").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
import json
import os
from pathlib import Path
import sys
from typing import Any

from rclpy.utilities import get_rmw_implementation_identifier
from robust_adaptive_control.analysis.bands import BandResult
from robust_adaptive_control.analysis.bands import evaluate_bands
from robust_adaptive_control.analysis.bands import format_value
from robust_adaptive_control.analysis.bands import supplementary_metrics
from robust_adaptive_control.analysis.bands import text_table
from robust_adaptive_control.analysis.stall import KEYS as STALL_KEYS
from robust_adaptive_control.analysis.stall import MIN_STALL_STEPS
from robust_adaptive_control.analysis.stall import stall_metrics
from robust_adaptive_control.analysis.stall import UNITS as STALL_UNITS
from robust_adaptive_control.cli.analyze import analyze_log
from robust_adaptive_control.cli.analyze import format_table
from robust_adaptive_control.cli.demo_options import DemoOptions
from robust_adaptive_control.cli.demo_options import PROG
from robust_adaptive_control.cli.demo_runs import RunResult
from robust_adaptive_control.cli.demo_verdict import format_number
from robust_adaptive_control.cli.demo_verdict import incomplete_verdict
from robust_adaptive_control.cli.demo_verdict import judge
from robust_adaptive_control.cli.demo_verdict import judge_stall
from robust_adaptive_control.cli.demo_verdict import short_reason
from robust_adaptive_control.cli.demo_verdict import STALL_ERROR_THRESHOLD
from robust_adaptive_control.cli.demo_verdict import Verdict
from robust_adaptive_control.launch_common import config_file
from robust_adaptive_control.recording.bag_reader import message_counts
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.recover import recover_bag
import yaml

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_BAD_RUN, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
RECORDED_BY_SIMULATOR = ('joint_states', '/clock', 'end_effector')


# ---------------------------------------------------------------- the report


def published_and_recorded(counts: Mapping[str, int], recorded: Mapping[str, int]
                           ) -> dict[str, dict[str, int | None]]:
    """
    Count the published and recorded messages per topic of the run.

    Published counts come from the simulator's own counters (``joint_states``, ``/clock``,
    ``end_effector``); for ``effort_commands`` the commands the simulator accepted stand in
    (in lockstep every accepted command is one published answer; the last answer may arrive
    after the simulator has stopped). Other topics show the recorded count only.

    :param counts: the simulator's final counters (:func:`parse_summary`).
    :param recorded: the bag's message counts per topic.
    :return: ``{topic: {'published': n or None, 'recorded': n}}``.
    """
    published = {f'/{name.lstrip("/")}': counts.get(name) for name in RECORDED_BY_SIMULATOR}
    published['/effort_commands'] = counts.get('commands_accepted')
    topics = [t for t in ('/joint_states', '/clock', '/end_effector', '/effort_commands',
                          '/controller/state') if t in recorded or published.get(t)]
    topics += sorted(t for t in recorded if t not in topics)
    return {t: {'published': published.get(t), 'recorded': recorded.get(t, 0)} for t in topics}


def unrecorded(table: Mapping[str, Mapping[str, int | None]]) -> int | None:
    """Sum published minus recorded over the simulator's topics (None if not known)."""
    topics = [f'/{name.lstrip("/")}' for name in RECORDED_BY_SIMULATOR]
    known = [table[t] for t in topics if t in table and table[t]['published'] is not None]
    if not known:
        return None
    return sum(max(0, row['published'] - row['recorded']) for row in known)


def setup_description(options: DemoOptions,
                      nice: Mapping[str, int | None] | None = None,
                      stall: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """
    Describe the set-up that ran, for the report and ``metrics.json``.

    :param nice: the niceness measured per node (:attr:`RunResult.nice`).
    :param stall: a stall run's injection as it went (:attr:`RunResult.stall`), recorded as
        ``stall_controller``; without it the plan alone when ``options.stall`` is set.
    """
    spec = options.scenario
    simulator = yaml.safe_load(config_file('simulator').read_text(encoding='utf-8'))
    rate = float(simulator['/**']['ros__parameters']['rate'])
    sim = options.parameters()['simulator']
    setup = {'scenario': spec.name, 'law': spec.law, 'model': spec.model,
             'headless_scenario': spec.headless, 'mode': options.mode,
             'processes': 'composed' if options.composed else 'separate',
             'executor': 'one EventsExecutor' if options.composed else 'one per process',
             'rate': rate, 'reference_duration': options.duration,
             'run_time': options.run_time, 'clock_period': sim['clock_period'],
             'ros_domain_id': options.domain_id, 'rmw': get_rmw_implementation_identifier(),
             'cpus': os.cpu_count()}
    if options.mode == 'realtime':
        controller = options.parameters()['controller']
        setup.update(idle_spin=options.idle_spin, realtime_priority=options.realtime.priority,
                     busy_wait=options.realtime.busy_wait,
                     controller_realtime_priority=controller.get('realtime_priority', 0),
                     controller_cpu_affinity=controller.get('cpu_affinity', ''))
    setup['nice'] = dict(nice or {})
    if options.stall is not None:
        setup['stall_controller'] = dict(stall) if stall is not None else {
            'at': options.stall.at, 'for': options.stall.duration, 'stopped_at_sim': None,
            'resumed_at_sim': None}
    return setup


def describe_setup(setup: Mapping[str, Any], counts: Mapping[str, int]) -> str:
    """Format the set-up block printed above the metrics."""
    where = ('all four nodes in one process on one EventsExecutor' if setup['processes'] ==
             'composed' else 'four processes')
    lines = [f'scenario  {setup["scenario"]}: {setup["law"]} law on the {setup["model"]} '
             f'(headless twin {setup["headless_scenario"]}), {setup["reference_duration"]:g} s '
             f'of reference',
             f'set-up    {setup["mode"]} at {setup["rate"]:g} Hz, {where}, DDS '
             f'{setup["rmw"]} on domain {setup["ros_domain_id"]} (localhost), /clock every '
             f'{setup["clock_period"] * 1e3:g} ms, {setup["cpus"]} CPUs']
    if setup['mode'] == 'realtime':
        priority = setup['realtime_priority']
        lines.append(
            f'simulator {_scheduler(priority)}, '
            f'busy wait {setup["busy_wait"] * 1e3:g} ms; overruns {counts.get("overruns", "?")}, '
            f'period error p50 / p99 / max {counts.get("period_error_p50_us", "?")} / '
            f'{counts.get("period_error_p99_us", "?")} / '
            f'{counts.get("period_error_max_us", "?")} us')
        if 'loop_steps' in counts:
            lines.append(
                f'loop      {counts["loop_steps"]} steps: {counts.get("loop_on_time", "?")} on '
                f'time, {counts.get("loop_late", "?")} late, {counts.get("loop_missed", "?")} '
                f'missed; latency p50 / p99 / max {counts.get("loop_latency_p50_us", "?")} / '
                f'{counts.get("loop_latency_p99_us", "?")} / '
                f'{counts.get("loop_latency_max_us", "?")} us; '
                f'{counts.get("brake_steps", "?")} under the command timeout')
        affinity = setup.get('controller_cpu_affinity') or ''
        lines.append(f'controller {_scheduler(setup.get("controller_realtime_priority", 0))}'
                     + (f', CPUs {affinity}' if affinity else ''))
    nice = setup.get('nice') or {}
    if nice:
        lines.append('nice      ' + ', '.join(
            f'{name} {"?" if value is None else value}' for name, value in nice.items()))
    stall = setup.get('stall_controller')
    if stall:
        def at(value: float | None) -> str:
            return 'never' if value is None else f'at t = {value:.3f} s'

        held = stall.get('stopped_for_wall')
        lines.append(f'stall     controller SIGSTOP at {stall["at"]:g} s for {stall["for"]:g} s '
                     f'of wall time: sent {at(stall["stopped_at_sim"])}, SIGCONT '
                     f'{at(stall["resumed_at_sim"])}'
                     + ('' if held is None else f' ({held:.2f} s later)'))
    return '\n'.join(lines)


def _scheduler(priority: int) -> str:
    return f'SCHED_FIFO {priority}' if priority else 'normal scheduler'


def format_counts(table: Mapping[str, Mapping[str, int | None]]) -> str:
    """Format the published / recorded table."""
    rows = [('topic', 'published', 'recorded')]
    for topic, row in table.items():
        published = '-' if row['published'] is None else str(row['published'])
        if topic == '/effort_commands' and row['published'] is not None:
            published += ' accepted'
        rows.append((topic, published, str(row['recorded'])))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return '\n'.join('  '.join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in rows)


def band_results(options: DemoOptions, log: Any, metrics: Mapping[str, Any]) -> list[Any]:
    """
    Check the headless twin's acceptance bands, for runs of the scenario's own length.

    None for a stall run: the twin has no stall.
    """
    if options.duration != options.scenario.duration or options.stall is not None:
        return []
    values = {**metrics, **supplementary_metrics(log), **(metrics.get('actuator_failure') or {})}
    return evaluate_bands({options.scenario.headless: values})


def analyse(options: DemoOptions, bag: Path) -> tuple[Any, dict[str, Any]]:
    """Read the bag: per-step log and metrics (the arm data of config/simulator.yaml)."""
    arm_yaml = config_file('simulator') if options.scenario.model == 'arm' else None
    return analyze_log(bag, model=options.scenario.model, arm_yaml=arm_yaml)


def finished_bag(options: DemoOptions, result: RunResult) -> Path:
    """Return the bag to analyse: the recorder's, or a recovered copy if it is unfinished."""
    bag = options.bag
    if (bag / 'metadata.yaml').is_file():
        return bag
    target = options.output / 'bag_recovered'
    recovered = recover_bag(bag, target)
    result.notes.append(f'the recorder did not finish the bag: recovered into {recovered}')
    return recovered


def exit_status(result: RunResult, verdict: Verdict | None = None) -> int:
    """
    Return the exit status of a run.

    0: the reference ended and the verdict (if given) is PASS; 3 (:data:`EXIT_BAD_RUN`): the
    reference ended but a band or a realtime health check failed; 130 after an interruption;
    1 after a failure (a dead node, a stall).
    """
    if result.failure is None and result.ended:
        return EXIT_OK if verdict is None or verdict.ok else EXIT_BAD_RUN
    return EXIT_INTERRUPTED if result.failure is None and result.interrupted else EXIT_FAILED


def stall_figures(options: DemoOptions, result: RunResult, log: Any) -> dict[str, Any] | None:
    """
    Return a stall run's figures (``stall`` in ``metrics.json``); None for other runs.

    The keys of :func:`..analysis.stall.stall_metrics` (None each when the bag shows no
    stall), ``found``, ``controller_stalls`` (the controller's ``final counts``) and
    ``brake_steps`` (the simulator's).
    """
    if options.stall is None:
        return None
    figures = stall_metrics(log, threshold=STALL_ERROR_THRESHOLD)
    out = dict.fromkeys(STALL_KEYS) if figures is None else dict(figures)
    out.update(found=figures is not None,
               controller_stalls=result.controller_counts.get('stalls'),
               brake_steps=result.counts.get('brake_steps'))
    return out


def format_stall(figures: Mapping[str, Any], verdict: Verdict) -> str:
    """Format the ``stall`` section of the report: the figures, the aims next to theirs."""
    if not figures.get('found'):
        lines = [f'stall: none found in the bag (no {MIN_STALL_STEPS} consecutive unanswered '
                 f'steps)']
    else:
        lines = ['stall (the controller stopped; tip error against the planned reference):']
        aims = {c.name: c for c in verdict.aims}
        for key in STALL_KEYS:
            value = figures.get(key)
            unit = STALL_UNITS[key]
            shown = ('-' if value is None else str(value) if isinstance(value, int)
                     else format_value(value))
            row = f'  {key:<18} {shown:>10} {unit:<6}'
            aim = aims.get(key)
            if aim is not None:
                row += (f'  aim <= {format_number(aim.limit)} {aim.unit}: '
                        f'{"met" if aim.passed else "missed"}')
            lines.append(row.rstrip())
    lines.append(f'  controller stalls {figures.get("controller_stalls", "?")} (its final '
                 f'counts), simulator brake steps {figures.get("brake_steps", "?")}')
    return '\n'.join(lines)


def run_verdict(options: DemoOptions, result: RunResult, bands: list[BandResult],
                stall: Mapping[str, Any] | None = None) -> Verdict:
    """
    Return the verdict of a run: :func:`judge` when it completed, else why it did not.

    A completed stall run (``options.stall``) gets :func:`judge_stall` on ``stall``
    (:func:`stall_figures`) instead.
    """
    name, mode = options.scenario.name, options.mode
    if result.failure is not None:
        return incomplete_verdict(name, mode, short_reason(result.failure),
                                  thresholds=options.thresholds)
    if not result.ended:
        reason = ('interrupted before the reference ended' if result.interrupted
                  else 'the reference did not end')
        return incomplete_verdict(name, mode, reason, interrupted=result.interrupted,
                                  thresholds=options.thresholds)
    if options.stall is not None:
        found = stall is not None and stall.get('found')
        return judge_stall(name, mode, stall if found else None, options.stall, result.counts,
                           options.thresholds)
    return judge(name, mode, bands, result.counts, options.thresholds)


def print_verdict(verdict: Verdict) -> None:
    """Print the verdict line on standard output, after everything else."""
    sys.stderr.flush()
    print(verdict.line, flush=True)


def print_notes(result: RunResult) -> None:
    """Print the notes on the stop and the bag (a node that needed SIGKILL, a recovery)."""
    for note in result.notes:
        print(f'{PROG}: note: {note}', file=sys.stderr)


def print_report(options: DemoOptions, setup: Mapping[str, Any], result: RunResult,
                 metrics: Mapping[str, Any], table: Mapping[str, Any], bands: list[Any],
                 stall: Mapping[str, Any] | None = None, verdict: Verdict | None = None
                 ) -> None:
    """Print the set-up, the metrics table, the message counts, the bands or the stall."""
    print(describe_setup(setup, result.counts))
    print()
    print(format_table({options.scenario.name: metrics}))
    print()
    print(format_counts(table))
    if bands:
        print()
        failure = options.scenario.name.startswith('arm_failure')
        where = ('docs/failover.md, analysis/bands.py' if failure
                 else 'docs/theory.md section 5')
        print(f'acceptance bands of {options.scenario.headless} ({where}):')
        print(text_table(bands), end='')
    if stall is not None:
        print()
        print(format_stall(stall, verdict if verdict is not None else Verdict(False, '')))


def write_figures(options: DemoOptions, log: Any) -> list[Path]:
    """Draw the figures into ``figures/``, titled after the run (the bag folder is 'bag')."""
    if not options.figures:
        return []
    # Imported here: matplotlib takes 0.6 s to import, paid only by a run that draws.
    from robust_adaptive_control.analysis.plots import plot_bag

    titled = replace(log, name=f'{options.scenario.name}, {options.mode}')
    return plot_bag(titled, options.output / 'figures', options.scenario.name)


def report(options: DemoOptions, result: RunResult) -> int:
    """
    Analyse the bag, print the report, write ``metrics.json`` and the figures.

    :return: the exit status (:func:`exit_status`: 0 PASS, 3 a band or a realtime health
        check failed, 1 a failure, and when the bag cannot be analysed, 130 interrupted).
    """
    if result.failure is not None:
        print(f'{PROG}: error: {result.failure}', file=sys.stderr)
    setup = setup_description(options, result.nice, result.stall)
    record: dict[str, Any] = {**setup, 'ended': result.ended, 'failure': result.failure,
                              'notes': result.notes, 'simulator_counts': result.counts}
    try:
        bag = finished_bag(options, result)
        log, metrics = analyse(options, bag)
        recorded = message_counts(bag)
    except (BagError, ValueError, OSError) as err:
        print_notes(result)
        print(f'{PROG}: error: the bag {options.bag} cannot be analysed: {err}', file=sys.stderr)
        verdict = (run_verdict(options, result, []) if result.failure is not None else
                   incomplete_verdict(options.scenario.name, options.mode,
                                      'the bag cannot be analysed',
                                      thresholds=options.thresholds))
        record['verdict'] = verdict.to_dict()
        write_json(options.output / 'metrics.json', {options.scenario.name: record})
        print_verdict(verdict)
        return EXIT_FAILED
    print_notes(result)
    for warning in log.warnings:
        print(f'{PROG}: warning: {bag}: {warning}', file=sys.stderr)
    table = published_and_recorded(result.counts, recorded)
    bands = band_results(options, log, metrics)
    stall = stall_figures(options, result, log)
    verdict = run_verdict(options, result, bands, stall)
    record.update(metrics)
    record.update(bag=str(bag), published_and_recorded=table,
                  unrecorded_messages=unrecorded(table), bands=[r.to_dict() for r in bands])
    if stall is not None:
        record['stall'] = stall
    record['verdict'] = verdict.to_dict()
    print_report(options, setup, result, metrics, table, bands, stall, verdict)
    figures = write_figures(options, log)
    write_json(options.output / 'metrics.json', {options.scenario.name: record})
    print(f'\n{PROG}: wrote {options.output}: bag {bag.name}/, metrics.json, '
          f'{len(figures)} figures in figures/, node logs in logs/')
    print_verdict(verdict)
    return exit_status(result, verdict)


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as indented JSON (plain JSON types, no NaN)."""
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + '\n', encoding='utf-8')
