"""
``sweep STUDY.yaml``: run a robustness study of batched headless runs (docs/studies.md).

The study's runs go to a local Dask cluster (one worker process per core) unless
``--scheduler tcp://HOST:PORT`` names an existing one, or ``--workers 0`` runs them in this
process. The output folder (``--output``, default ``study_<name>``) gets ``results.parquet``
(``--csv`` adds ``results.csv``), ``summary.json``, ``summary.md`` and ``figures/``; an
interrupted study (Ctrl-C or SIGTERM: the finished chunks are kept, one line says how many)
started again with the same file and folder continues where it stopped.
Exit status: 0 done, 1 a study that cannot run (one ``sweep: error:`` line), 2 bad arguments,
130 interrupted.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
import signal
import sys

from robust_adaptive_control.studies.study import load_study
from robust_adaptive_control.studies.summary import worst_text
from robust_adaptive_control.studies.sweep import Executor
from robust_adaptive_control.studies.sweep import ExecutorError
from robust_adaptive_control.studies.sweep import kept_chunks
from robust_adaptive_control.studies.sweep import sweep

PROG = 'sweep'
# The shell's convention for a command ended by SIGINT (128 + 2).
EXIT_INTERRUPTED = 130


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """
    Within the block, SIGTERM raises ``KeyboardInterrupt`` as Ctrl-C does (``sweep`` and ``tune``).

    So a study ended by ``kill`` closes its cluster and reports what it kept instead of dying
    where it stands. SIGINT keeps Python's handler (or the ignore a background job inherits).
    """
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    """Add the options that say where the runs go (``sweep`` and ``tune``)."""
    parser.add_argument('--scheduler', metavar='tcp://HOST:PORT',
                        help='run on this Dask scheduler instead of a local cluster')
    parser.add_argument('--workers', type=int, metavar='N',
                        help='local worker processes (default: one per core; 0: this process)')
    parser.add_argument('--connect-timeout', type=float, default=20.0, metavar='S',
                        help='how long to try to reach --scheduler (s, default 20)')


def build_parser() -> argparse.ArgumentParser:
    """Return the command line of ``sweep``."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('study', type=Path, help='the study file (YAML, docs/studies.md)')
    parser.add_argument('-o', '--output', type=Path, metavar='DIR',
                        help='output folder (default: study_<name> in the current folder)')
    add_executor_options(parser)
    parser.add_argument('--csv', action='store_true', help='also write results.csv')
    parser.add_argument('--no-figures', action='store_true', help='do not draw the figures')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--restart', action='store_true',
                        help='forget what the output folder holds (its chunks, even of another '
                        'study) and start again')
    return parser


def report_lines(summary: dict) -> list[str]:
    """Return the few lines printed at the end of a sweep."""
    lines = [f"{summary['study']}: {summary['runs']} runs of {summary['scenario']} "
             f"({summary['diverged']} diverged, {summary['refused']} refused)"]
    worst = summary.get('worst')
    if worst:
        values = ', '.join(f'{k}={v:.4g}' for k, v in worst['values'].items())
        lines.append(f"worst {summary['objective']} = {worst_text(worst)} (run {worst['run']}: "
                     f'{values})')
    stats = summary['percentiles'].get(summary['objective'])
    if stats:
        lines.append(f"{summary['objective']}: p50 {stats['p50']:.4g}, p95 {stats['p95']:.4g}, "
                     f"max {stats['max']:.4g}")
    for band in summary['bands']:
        share = 'n/a' if band['share'] is None else f"{100.0 * band['share']:.1f} %"
        lines.append(f"band {band['quantity']} {band['condition']}: {share} of the runs")
    return lines


def main(argv: list[str] | None = None) -> int:
    """
    Run ``sweep``.

    :param argv: arguments without the program name; default ``sys.argv[1:]``.
    :return: 0 when the study ran, 1 when it cannot (one line on stderr).
    """
    args = build_parser().parse_args(argv)
    study = output = None
    try:
        with sigterm_interrupts():
            study = load_study(args.study)
            output = args.output or Path(f'study_{study.name}')
            with Executor(args.scheduler, args.workers, args.connect_timeout) as executor:
                print(f'{PROG}: {study.runs} runs of {study.scenario} in chunks of '
                      f'{study.chunk_size} on {executor.description} -> {output}',
                      file=sys.stderr)
                outcome = sweep(study, output, executor, csv=args.csv,
                                figures=not args.no_figures, progress=not args.no_progress,
                                restart=args.restart)
    except (ValueError, OSError, ExecutorError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if study is None:
            print(f'\n{PROG}: interrupted', file=sys.stderr)
        else:
            kept, total = kept_chunks(study, output)
            print(f'\n{PROG}: interrupted: {kept} of {total} chunks are kept in {output}; the '
                  f'same command continues the study', file=sys.stderr)
        return EXIT_INTERRUPTED
    if outcome.reused:
        print(f'{PROG}: resumed: {outcome.reused} chunks were already done, {outcome.computed} '
              f'computed now', file=sys.stderr)
    for line in report_lines(outcome.summary):
        print(line)
    print(f'{PROG}: wrote {outcome.output}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
