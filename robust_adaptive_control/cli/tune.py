"""
``tune STUDY.yaml``: tune the gains of a study's law against its uncertainty set (docs/studies.md).

The study's ``tune:`` section names the gains and their ranges, the statistic to minimise
(``max``: the worst case) and the torque limit. The runs go where ``sweep`` sends them (a local
Dask cluster, ``--scheduler``, or ``--workers 0``). Written into the output folder (default
``tune_<name>``): ``tuned_gains.yaml`` (a parameter file for the controller node), ``tune.json``
(every trial). ``--verify`` then runs a lockstep ``demo`` with that file and checks that the ROS
loop gives the headless metrics of the base scenario with the tuned gains (1e-5 relative).
Exit status: 0 done (and verified), 1 no feasible trial, a failed verification or a study that
cannot run, 2 bad arguments, 130 interrupted (Ctrl-C or SIGTERM; a tuning is not resumed).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import signal
import subprocess
import sys
from typing import Any

import numpy as np
from robust_adaptive_control.analysis.metrics import metrics
from robust_adaptive_control.cli.analyze import analyze_log
from robust_adaptive_control.cli.demo_report import EXIT_BAD_RUN
from robust_adaptive_control.cli.demo_report import EXIT_OK
from robust_adaptive_control.cli.sweep import add_executor_options
from robust_adaptive_control.cli.sweep import EXIT_INTERRUPTED
from robust_adaptive_control.cli.sweep import sigterm_interrupts
from robust_adaptive_control.launch_common import config_file
from robust_adaptive_control.launch_common import DEMO_SCENARIOS
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.studies.study import load_study
from robust_adaptive_control.studies.study import Study
from robust_adaptive_control.studies.sweep import Executor
from robust_adaptive_control.studies.sweep import ExecutorError
from robust_adaptive_control.studies.tune import baseline_better
from robust_adaptive_control.studies.tune import params_file
from robust_adaptive_control.studies.tune import tune
from robust_adaptive_control.studies.tune import tuned_scenario
import yaml

PROG = 'tune'
RTOL, ATOL = 1e-5, 1e-9  # bag metrics against the headless run, as the demo's own tests
# How long an interrupted --verify waits for its demo to stop its nodes after SIGINT (s).
DEMO_STOP_WAIT = 60.0


def build_parser() -> argparse.ArgumentParser:
    """Return the command line of ``tune``."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('study', type=Path, help='the study file, with a "tune:" section')
    parser.add_argument('-o', '--output', type=Path, metavar='DIR',
                        help='output folder (default: tune_<name> in the current folder)')
    parser.add_argument('--trials', type=int, metavar='N', help='trials (default: tune.trials)')
    add_executor_options(parser)
    parser.add_argument('--verify', action='store_true',
                        help='run a lockstep demo with the tuned gains and compare its metrics '
                        'with the headless run')
    return parser


class Interrupted(Exception):
    """Ctrl-C or SIGTERM after something was written (the message says what)."""


def demo_scenario(study: Study) -> str:
    """Return the demo scenario whose headless twin is the study's base scenario."""
    for name, spec in DEMO_SCENARIOS.items():
        if spec.headless == study.scenario:
            return name
    raise ValueError(f'no demo scenario runs {study.scenario!r} (the demo runs '
                     f'{", ".join(s.headless for s in DEMO_SCENARIOS.values())}); --verify '
                     f'needs one of those as the base scenario')


def verify(study: Study, gains: dict[str, float], params: Path, folder: Path) -> list[str]:
    """
    Run the lockstep demo with the tuned parameter file; return the metrics that disagree.

    :raises ValueError: the demo did not finish (its output is in ``folder``).
    """
    scenario = demo_scenario(study)
    duration = study.base.duration
    cmd = [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--scenario', scenario,
           '--lockstep', '--duration', repr(duration), '--controller-params', str(params),
           '--output', str(folder), '--no-figures']
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True) as proc:
        try:
            stdout, stderr = proc.communicate(timeout=1800)
        except BaseException:
            # Interrupted (or timed out): the demo stops its nodes on SIGINT; a kill would
            # leave them running.
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=DEMO_STOP_WAIT)
            except subprocess.TimeoutExpired:
                proc.kill()
            raise
    log = folder.parent / 'verify_demo.log'
    log.write_text(stdout + stderr, encoding='utf-8')
    # 3: the run ended but its verdict is FAIL: the paper's bands are the nominal gains'
    # (tuned gains may leave one, a torque peak above the nominal 10 N m, say); the run still
    # counts here, where the question is whether the loop reproduces the headless metrics.
    if proc.returncode not in (EXIT_OK, EXIT_BAD_RUN):
        raise ValueError(f'the lockstep demo failed (exit {proc.returncode}); see {log}')
    record = json.loads((folder / 'metrics.json').read_text(encoding='utf-8'))[scenario]
    if not record.get('ended'):
        raise ValueError(f'the lockstep demo did not reach the end of the reference; see {log}')
    verdict = [line for line in stdout.splitlines() if line.startswith('demo: ')]
    if verdict:
        print(f'{PROG}: the lockstep run: {verdict[-1][len("demo: "):]}', file=sys.stderr)
    model = DEMO_SCENARIOS[scenario].model
    log, _ = analyze_log(record['bag'], model=model,
                         arm_yaml=config_file('simulator') if model == 'arm' else None)
    steps = int(log.answered.sum())  # the steps answered from step 0 on: what the metrics use
    dt = study.base.dt
    expected = metrics(run_scenario(tuned_scenario(study, gains), duration=steps * dt))
    bad = []
    for key, value in expected.items():
        got = record.get(key)
        if value is None or got is None:
            if (value is None) != (got is None):
                bad.append(f'{key}: demo {got}, headless {value}')
            continue
        if not np.allclose(np.asarray(got, dtype=float), np.asarray(value, dtype=float),
                           rtol=RTOL, atol=ATOL):
            bad.append(f'{key}: demo {got}, headless {value}')
    return bad


def baseline_text(baseline: dict[str, Any]) -> str:
    """Say how the study's own gains did: their score, or how many runs diverged with them."""
    if baseline['unbounded']:
        return f'{baseline["unbounded"]} run(s) diverged'
    return f'{baseline["value"]:.4g}'


def _write(output: Path, study: Study, outcome: Any) -> Path:
    output.mkdir(parents=True, exist_ok=True)
    (output / 'tune.json').write_text(json.dumps({
        'study': study.name, 'statistic': study.tune.statistic, 'objective': study.objective,
        'torque_limit': study.tune.torque_limit, 'best': outcome.gains,
        'value': outcome.value, 'peak': outcome.peak, 'baseline': outcome.baseline,
        'trials': outcome.trials}, indent=2) + '\n', encoding='utf-8')
    path = output / 'tuned_gains.yaml'
    if outcome.gains is not None:
        header = (f'# Gains tuned by `tune` on study {study.name!r}: {study.tune.statistic} of '
                  f'{study.objective} = {outcome.value:.6g} over {study.runs} runs\n'
                  f"# (the study's own gains: {baseline_text(outcome.baseline)}); peak torque "
                  f'{outcome.peak:.4g} N m <= {study.tune.torque_limit:g} N m.\n'
                  f'# Use: ros2 run robust_adaptive_control controller --ros-args --params-file '
                  f'<config> --params-file {path.name}\n')
        path.write_text(header + yaml.safe_dump(params_file(study, outcome.gains),
                                                sort_keys=False), encoding='utf-8')
    return path


def main(argv: list[str] | None = None) -> int:
    """
    Run ``tune``.

    :param argv: arguments without the program name; default ``sys.argv[1:]``.
    :return: 0 when tuned (and verified), 1 otherwise (one ``tune: error:`` line).
    """
    args = build_parser().parse_args(argv)
    if args.trials is not None and args.trials < 1:
        print(f'{PROG}: error: --trials must be >= 1 (got {args.trials})', file=sys.stderr)
        return 1
    try:
        with sigterm_interrupts():
            return _run(args)
    except (ValueError, OSError, ExecutorError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 1
    except Interrupted as exc:
        print(f'\n{PROG}: interrupted: {exc}', file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print(f'\n{PROG}: interrupted: no trial is kept (a tuning is not resumed; start it '
              f'again)', file=sys.stderr)
        return EXIT_INTERRUPTED


def _run(args: argparse.Namespace) -> int:
    study = load_study(args.study)
    if study.tune is None:
        raise ValueError(f'study {study.name!r} has no "tune:" section')
    if args.verify:
        demo_scenario(study)
    output = args.output or Path(f'tune_{study.name}')
    with Executor(args.scheduler, args.workers, args.connect_timeout) as executor:
        print(f'{PROG}: {args.trials or study.tune.trials} trials of {study.runs} runs of '
              f'{study.scenario} on {executor.description}', file=sys.stderr)
        outcome = tune(study, executor, trials=args.trials, progress=True)
    path = _write(output, study, outcome)
    if outcome.gains is None:
        raise ValueError(f'no feasible trial: each one exceeded the torque limit '
                         f'{study.tune.torque_limit:g} N m, had a run that diverged or never '
                         f'met the objective, or had gains the law refuses; see '
                         f'{output / "tune.json"}')
    gains = ', '.join(f'{k} = {v:.4g}' for k, v in outcome.gains.items())
    print(f'best: {gains}: {study.tune.statistic} {study.objective} = {outcome.value:.4g} '
          f"(the study's gains: {baseline_text(outcome.baseline)}), peak torque "
          f'{outcome.peak:.4g} N m')
    if baseline_better(outcome, study.tune.torque_limit):
        base = outcome.baseline
        print(f"{PROG}: note: the study's own gains score better ({baseline_text(base)}, peak "
              f"torque {base['peak']:.4g} N m) than every feasible trial; more trials or other "
              f'ranges may find better gains', file=sys.stderr)
    print(f'{PROG}: wrote {path}', file=sys.stderr)
    if args.verify:
        try:
            bad = verify(study, outcome.gains, path, output / 'verify_demo')
        except KeyboardInterrupt:
            raise Interrupted(f'the tuned gains are in {path}, not verified') from None
        if bad:
            raise ValueError('the lockstep demo does not reproduce the headless metrics: '
                             + '; '.join(bad))
        print(f'verified: the lockstep demo with {path.name} gives the headless metrics '
              f'(rtol {RTOL:g})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
