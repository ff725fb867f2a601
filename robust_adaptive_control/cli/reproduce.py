"""
Command line: reproduce both papers' simulations headless, with figures and acceptance bands.

``reproduce`` runs every scenario of docs/theory.md section 3.1 (the papers' default runs, the
robustness runs and the ablations of sections 4-5) through
:func:`robust_adaptive_control.scenarios.run_scenario`, in parallel over ``--jobs`` processes,
computes the theory 3.1 metrics (plus the supplementary ones the bands need), checks them against
the bands of section 5 (:mod:`robust_adaptive_control.analysis.bands`) and writes into
``--output``:

- ``metrics.json``: ``{"<scenario>": {"<metric>": value}}`` (also printed by ``--json``);
- ``bands.md`` and ``bands.json``: one row per band, PASS/FAIL;
- ``summary.json``: scenarios, figures, run times, the singularity-map summary;
- ``figures/*.png``: the papers' figures (Shin & Lee Figs. 1-3, Liu et al. Figs. 1-3) and the
  robustness overlays (:mod:`robust_adaptive_control.analysis.paper_figures`).

Exit status: 0 every evaluated band passed, 1 some band failed, 2 bad arguments, 3 the output
could not be written. Nothing here imports rclpy.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from collections.abc import Sequence
from dataclasses import dataclass
import fnmatch
import json
import multiprocessing
from pathlib import Path
import resource
import sys
import time
from typing import Any

from robust_adaptive_control.analysis import paper_figures
from robust_adaptive_control.analysis.bands import BandResult
from robust_adaptive_control.analysis.bands import evaluate_bands
from robust_adaptive_control.analysis.bands import failures
from robust_adaptive_control.analysis.bands import markdown_table
from robust_adaptive_control.analysis.bands import supplementary_metrics
from robust_adaptive_control.analysis.bands import text_table
from robust_adaptive_control.analysis.metrics import metrics
from robust_adaptive_control.cli import singularity_map
from robust_adaptive_control.planning.singularity import check_circle
from robust_adaptive_control.planning.singularity import SingularityMap
from robust_adaptive_control.planning.singularity_cache import get_singularity_map
from robust_adaptive_control.recording.names import stamped_path
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.scenarios import MISMATCH_PATTERNS
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.scenarios import RunLog
from robust_adaptive_control.scenarios import scenario_names

PROG = 'reproduce'
EXIT_OK, EXIT_BANDS_FAILED, EXIT_USAGE, EXIT_OUTPUT = 0, 1, 2, 3
FIGURE_FOLDER = 'figures'
MAP_FIGURE = 'sl_fig1_singularity_map.png'
MAP_SCENARIO = 'arm_default'  # the map is drawn from this run's nominal (planner's) data
SPEC_SCENARIOS = (
    ('arm_default', 'arm_robust_off', 'arm_disturbance')
    + tuple(f'arm_mismatch_{p}{d}' for p in MISMATCH_PATTERNS for d in ('', '_dist'))
    + ('arm_pd', 'mrac_default', 'mrac_adaptation_off', 'mrac_robust_off', 'mrac_sgn',
       'mrac_slow_reference', 'mrac_mismatch_up', 'mrac_mismatch_down', 'mrac_disturbance',
       'mrac_mismatch_up_dist', 'mrac_pd'))
"""The scenario names of docs/theory.md section 3.1."""
PAPER_SCENARIOS = SPEC_SCENARIOS + ('arm_fully_actuated', 'arm_failure_joint3',
                                    'arm_failure_joint3_notified', 'arm_failure_joint2')
"""The default selection: theory 3.1 and the fully actuated arm (where the catalogue has it)."""


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Run the papers' simulations headless (every scenario of docs/theory.md "
                    '3.1), write the figures, and check the metrics against the acceptance '
                    'bands of section 5. Exit status 1 if any band fails.')
    parser.add_argument('--output', type=Path, default=None,
                        help='output folder (created if missing; default: '
                             'runs/reproduce_<timestamp>)')
    parser.add_argument('--scenarios', nargs='+', metavar='NAME', default=None,
                        help='scenario names or shell patterns of the catalogue (e.g. "arm_*", '
                             '"*" for every one); default: the paper scenarios (theory 3.1 and '
                             'arm_fully_actuated)')
    parser.add_argument('--no-figures', action='store_true', help='skip the figures')
    parser.add_argument('--jobs', type=int, default=2,
                        help='worker processes for the runs and figures (default: %(default)s)')
    parser.add_argument('--json', action='store_true',
                        help='print the metrics as JSON {"<scenario>": {...}} on stdout (the '
                             'report then goes to stderr)')
    return parser


def select_scenarios(patterns: Sequence[str] | None) -> list[str]:
    """
    Resolve names and shell patterns to scenario names, in the stable order of the catalogue.

    :param patterns: names or ``fnmatch`` patterns; None for :data:`PAPER_SCENARIOS`.
    :return: the selected names.
    :raises ValueError: for a pattern that matches nothing.
    """
    names = scenario_names()
    if patterns is None:
        return [name for name in names if name in PAPER_SCENARIOS]
    chosen: set[str] = set()
    for pattern in patterns:
        matched = fnmatch.filter(names, pattern)
        if not matched:
            raise ValueError(f'no scenario matches {pattern!r}; choose from {list(names)}')
        chosen.update(matched)
    return [name for name in names if name in chosen]


# ---------------------------------------------------------------- runs


@dataclass
class Run:
    """One finished scenario: its log, metrics, wall time and CPU time of its process (s)."""

    name: str
    log: RunLog
    metrics: dict[str, Any]
    seconds: float
    cpu: float


def run_one(name: str) -> Run:
    """Run one scenario and compute its metrics (theory 3.1 keys plus the supplementary ones)."""
    start, cpu = time.perf_counter(), time.process_time()
    log = run_scenario(name)
    values = metrics(log)
    values.update(supplementary_metrics(log))
    return Run(name, log, values, time.perf_counter() - start, time.process_time() - cpu)


def _cost(name: str) -> float:
    """Return the expected work of a scenario (simulated steps), to start long runs first."""
    scenario = get_scenario(name)
    return scenario.duration / scenario.dt


def run_all(names: Sequence[str], jobs: int) -> dict[str, Run]:
    """
    Run the scenarios, ``jobs`` at a time (in this process for one job).

    :return: runs by name, in the order of ``names``.
    """
    order = sorted(names, key=_cost, reverse=True)
    if jobs <= 1 or len(order) <= 1:
        done = [run_one(name) for name in order]
    else:
        with multiprocessing.get_context().Pool(min(jobs, len(order))) as pool:
            done = list(pool.imap_unordered(run_one, order, chunksize=1))
    by_name = {run.name: run for run in done}
    return {name: by_name[name] for name in names}


# ---------------------------------------------------------------- figures


@dataclass(frozen=True)
class FigureJob:
    """What a figure worker needs (inherited by forked workers, never pickled)."""

    logs: dict[str, RunLog]
    folder: Path
    smap: SingularityMap | None


_JOB: FigureJob | None = None


def draw_map(smap: SingularityMap, scenario_name: str, folder: Path) -> Path:
    """Shin & Lee Fig. 1 analogue: :func:`.cli.singularity_map.draw` for the run's circle."""
    circle = get_scenario(scenario_name).reference
    path = folder / MAP_FIGURE
    singularity_map.draw(smap, 'nominal (default)', circle, check_circle(smap, circle), path)
    return path


def draw_one(name: str, job: FigureJob) -> tuple[str, str | None, float, float]:
    """
    Draw one figure by file name.

    :return: (file name, path written or None, wall seconds, CPU seconds).
    """
    start, cpu = time.perf_counter(), time.process_time()
    if name == MAP_FIGURE:
        path = draw_map(job.smap, MAP_SCENARIO, job.folder)
    else:
        spec = next(s for s in paper_figures.FIGURES if s.name == name)
        radius = None if job.smap is None else job.smap.nonsingular_radius
        path = paper_figures.write_figure(spec, job.logs, radius, job.folder)
    return (name, None if path is None else str(path), time.perf_counter() - start,
            time.process_time() - cpu)


def _draw_inherited(name: str) -> tuple[str, str | None, float, float]:
    """Worker entry: the job comes from the parent's memory (fork start method)."""
    return draw_one(name, _JOB)


def figure_names(logs: dict[str, RunLog], smap: SingularityMap | None) -> list[str]:
    """File names of the figures the runs allow, the singularity map first."""
    names = [MAP_FIGURE] if smap is not None else []
    return names + [spec.name for spec in paper_figures.available_figures(logs)]


def draw_all(job: FigureJob, jobs: int) -> dict[str, tuple[str | None, float, float]]:
    """
    Draw every figure the runs allow, in ``jobs`` forked processes where the platform forks.

    :return: ``{file name: (path or None, wall seconds, CPU seconds)}``.
    """
    global _JOB
    job.folder.mkdir(parents=True, exist_ok=True)
    names = figure_names(job.logs, job.smap)
    forks = 'fork' in multiprocessing.get_all_start_methods()
    if jobs <= 1 or len(names) <= 1 or not forks:
        done = [draw_one(name, job) for name in names]
    else:
        _JOB = job
        try:
            with multiprocessing.get_context('fork').Pool(min(jobs, len(names))) as pool:
                done = list(pool.imap_unordered(_draw_inherited, names, chunksize=1))
        finally:
            _JOB = None
    by_name = {name: (path, seconds, cpu) for name, path, seconds, cpu in done}
    return {name: by_name[name] for name in names}


# ---------------------------------------------------------------- reports


def bands_report(results: Sequence[BandResult]) -> dict[str, Any]:
    """Return the JSON form of the band results, with the pass/fail counts."""
    failed = failures(results)
    return {'passed': not failed, 'evaluated': len(results), 'failed': len(failed),
            'results': [r.to_dict() for r in results]}


def bands_markdown(results: Sequence[BandResult], selected: Sequence[str]) -> str:
    """``bands.md``: a heading, the counts and the table."""
    failed = failures(results)
    verdict = 'all passed' if not failed else f'{len(failed)} FAILED'
    return (f'# Acceptance bands (docs/theory.md section 5)\n\n'
            f'{len(selected)} scenarios, {len(results)} bands evaluated: {verdict}.\n\n'
            + markdown_table(results))


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2) + '\n')


def write_reports(folder: Path, runs: dict[str, Run], results: Sequence[BandResult],
                  summary: dict[str, Any]) -> list[Path]:
    """Write metrics.json, bands.json, bands.md and summary.json; return their paths."""
    files = {'metrics.json': {name: run.metrics for name, run in runs.items()},
             'bands.json': bands_report(results), 'summary.json': summary}
    written = []
    for name, data in files.items():
        _write_json(folder / name, data)
        written.append(folder / name)
    (folder / 'bands.md').write_text(bands_markdown(results, list(runs)))
    return written + [folder / 'bands.md']


def cpu_seconds() -> float:
    """CPU time (user + system, s) of this process and its finished workers so far."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _default_output() -> Path:
    return stamped_path('reproduce_', fmt='%Y%m%d_%H%M%S')


def _map_for(runs: dict[str, Run], no_figures: bool) -> SingularityMap | None:
    if no_figures or MAP_SCENARIO not in runs:
        return None
    return get_singularity_map(runs[MAP_SCENARIO].log.scenario.nominal, use_disk_cache=False)


def _summary(args: argparse.Namespace, runs: dict[str, Run], results: Sequence[BandResult],
             figures: dict[str, tuple[str | None, float, float]], smap: SingularityMap | None,
             times: dict[str, float]) -> dict[str, Any]:
    out: dict[str, Any] = {
        'scenarios': list(runs), 'jobs': args.jobs,
        'bands': {'evaluated': len(results), 'failed': len(failures(results))},
        'figures': {name: path for name, (path, _, _) in figures.items()},
        'timing_s': dict(times, per_scenario={n: r.seconds for n, r in runs.items()},
                         per_scenario_cpu={n: r.cpu for n, r in runs.items()},
                         per_figure={n: wall for n, (_, wall, _) in figures.items()},
                         per_figure_cpu={n: cpu for n, (_, _, cpu) in figures.items()}),
    }
    if smap is not None:
        circle = get_scenario(MAP_SCENARIO).reference
        out['singularity_map'] = dict(
            singularity_map.summary(smap, 'nominal (default)', circle, check_circle(smap, circle)),
            figure=f'{FIGURE_FOLDER}/{MAP_FIGURE}')
    return out


@dataclass
class Outcome:
    """Everything one invocation produced."""

    runs: dict[str, Run]
    results: list[BandResult]
    summary: dict[str, Any]

    @property
    def status(self) -> int:
        """Exit status of the bands: 0 all passed, 1 some failed."""
        return EXIT_BANDS_FAILED if failures(self.results) else EXIT_OK


def reproduce(args: argparse.Namespace, names: Sequence[str]) -> Outcome:
    """Run the scenarios, check the bands, draw the figures and write the reports."""
    start = time.perf_counter()
    runs = run_all(names, args.jobs)
    ran = time.perf_counter()
    results = evaluate_bands({name: run.metrics for name, run in runs.items()})
    args.output.mkdir(parents=True, exist_ok=True)
    smap = _map_for(runs, args.no_figures)
    figures = {} if args.no_figures else draw_all(
        FigureJob({n: r.log for n, r in runs.items()}, args.output / FIGURE_FOLDER, smap),
        args.jobs)
    drawn = time.perf_counter()
    times = {'scenarios': ran - start, 'figures': drawn - ran, 'total': drawn - start}
    summary = _summary(args, runs, results, figures, smap, times)
    summary['files'] = [str(p) for p in write_reports(args.output, runs, results, summary)]
    summary['timing_s']['total'] = time.perf_counter() - start
    summary['timing_s']['cpu'] = cpu_seconds()
    _write_json(args.output / 'summary.json', summary)
    return Outcome(runs, results, summary)


def _report(outcome: Outcome, out: Callable[[str], None], folder: Path) -> None:
    results, summary = outcome.results, outcome.summary
    timing = summary['timing_s']
    out(text_table(results).rstrip('\n'))
    out(f'{len(summary["scenarios"])} scenarios in {timing["scenarios"]:.1f} s, '
        f'{len(summary["figures"])} figures in {timing["figures"]:.1f} s, '
        f'total {timing["total"]:.1f} s ({summary["jobs"]} jobs, {timing["cpu"]:.1f} s CPU)')
    out(f'wrote {folder} (metrics.json, bands.md, bands.json, summary.json'
        + (f', {FIGURE_FOLDER}/)' if summary['figures'] else ')'))
    failed = failures(results)
    if failed:
        out(f'FAILED: {len(failed)} of {len(results)} bands failed:')
        for r in failed:
            out(f'  {r.band.scenario}: {r.band.quantity} = {r.value} (band {r.band.condition})')
    else:
        out(f'PASS: all {len(results)} bands passed')


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def _stdout(line: str) -> None:
    print(line)


def main(argv: list[str] | None = None) -> int:
    """
    Run the command line.

    :param argv: arguments without the program name (None: ``sys.argv[1:]``).
    :return: 0 all bands passed, 1 a band failed, 2 bad arguments, 3 output not writable.
    """
    args = build_parser().parse_args(argv)
    try:
        names = select_scenarios(args.scenarios)
        if args.jobs < 1:
            raise ValueError(f'--jobs must be at least 1 (got {args.jobs})')
    except ValueError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return EXIT_USAGE
    args.output = args.output or _default_output()
    try:
        outcome = reproduce(args, names)
    except OSError as err:
        print(f'{PROG}: error: cannot write to {args.output}: {err}', file=sys.stderr)
        return EXIT_OUTPUT
    if args.json:
        print(json.dumps({n: r.metrics for n, r in outcome.runs.items()}, indent=2))
    _report(outcome, _stderr if args.json else _stdout, args.output)
    return outcome.status


if __name__ == '__main__':
    sys.exit(main())
