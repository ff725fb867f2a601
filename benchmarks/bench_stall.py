"""
Controller stalls in the realtime demo: how the loop comes back after its controller stopped.

Run: ``.venv/bin/python benchmarks/bench_stall.py [--repeats 5] [--stall 1.5:2.0]
[--duration 6] [--load 0]``. Not a test: it prints numbers and asserts nothing. Every DDS
process it starts stays on localhost, in a ROS domain of its own.

Each repeat is one ``demo --stall-controller T:D --duration S --no-figures`` (4 processes, the
default realtime set-up): the demo stops the controller process at simulation time T for D s
of wall time (docs/demo.md, "Stall injection"). Its ``metrics.json`` gives the stall figures
(``stall``: analysis/stall.py; times in s, tip errors in m, torque in N m, rates in rad/s),
the simulator's brake steps, the controller's stall count and the verdict on the three stall
aims (peak torque after the resume <= 15 N m, joint rates <= 10 rad/s, tip back under 1 cm
within 2 s). The table gives one row per repeat, then the median and spread (min..max) of each
figure and how many repeats met all three aims.

``--load K`` starts K CPU-burning processes (``while True: pass``) at normal priority for the
whole benchmark, as a user's busy machine would.

``--headless [--phases A:B:STEP]`` runs no demo: the same 2 s stall simulated headless
(``stall_runs.py``: the brake from the first silent step, the resume as the first state after
it) at every stall phase from A to B s (default 0.3:4.8:0.1), with the planned rejoin and with
the plain quintic blend, and counts the phases that meet the three aims (and how long the plans
took).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
from typing import Any

from common import burners
from robust_adaptive_control.domain import domain_environment
from robust_adaptive_control.domain import reserve_domain_id

HERE = Path(__file__).resolve().parent
SCENARIO = 'arm_cartesian'
FIGURES = (('stall_start', 's', 3), ('resume', 's', 3), ('stall_steps', '', 0),
           ('error_at_resume', 'm', 4), ('error_max_during', 'm', 4),
           ('peak_torque_after', 'N m', 2), ('peak_rate_after', 'rad/s', 2),
           ('back_under', 's', 3))
AIMS = ('peak_torque_after', 'peak_rate_after', 'back_under')


def environment(domain: int) -> dict[str, str]:
    """Child environment: localhost discovery, a domain of its own."""
    return domain_environment(domain)


def stall_run(stall: str, duration: float, domain: int) -> dict[str, Any]:
    """One demo stall run; returns its exit status, verdict line, stall figures and aims."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'run'
        proc = subprocess.run(
            [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--scenario', SCENARIO,
             '--duration', str(duration), '--stall-controller', stall, '--no-figures',
             '--output', str(out), '--domain-id', str(domain)], env=environment(domain),
            capture_output=True, text=True, timeout=duration + 180.0)
        verdict_line = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ''
        try:
            record = json.loads((out / 'metrics.json').read_text())[SCENARIO]
        except (OSError, ValueError, KeyError):
            return {'rc': proc.returncode, 'verdict': verdict_line, 'stall': {}, 'aims': {},
                    'injected': {}, 'brake_steps': None}
        verdict = record.get('verdict') or {}
        aims = {c['name']: c['passed'] for c in verdict.get('stall_aims', [])}
        return {'rc': proc.returncode, 'verdict': verdict_line, 'ok': verdict.get('ok'),
                'stall': record.get('stall') or {}, 'aims': aims,
                'injected': record.get('stall_controller') or {},
                'brake_steps': (record.get('simulator_counts') or {}).get('brake_steps')}


def _value(value: Any, digits: int) -> str:
    if value is None:
        return '-'
    return f'{value:.{digits}f}' if digits else str(value)


def row_text(index: int, run: dict[str, Any]) -> str:
    """One repeat: the stall figures, the aims met, the controller stalls, the verdict."""
    stall = run['stall']
    figures = ', '.join(f'{name} {_value(stall.get(name), digits)}{" " + unit if unit else ""}'
                        for name, unit, digits in FIGURES)
    met = ''.join('+' if run['aims'].get(name) else '-' for name in AIMS)
    return (f'repeat {index}: {figures}; aims {met} (torque, rate, back under); controller '
            f'stalls {stall.get("controller_stalls")}, brake steps {run["brake_steps"]}; rc '
            f'{run["rc"]}: {run["verdict"]}')


def spread(values: list[float], digits: int) -> str:
    """Median and min..max of the known values."""
    if not values:
        return 'not measured'
    return (f'median {_value(statistics.median(values), digits or 1)} (min '
            f'{_value(min(values), digits)}, max {_value(max(values), digits)}), '
            f'{len(values)} values')


def headless(phases: str, stall: float) -> int:
    """Simulate the stall at every phase, planned and plain; print a row per phase."""
    from robust_adaptive_control.control import timing
    from robust_adaptive_control.control.timing import TimingSettings
    from robust_adaptive_control.stall_runs import DT
    from robust_adaptive_control.stall_runs import recovery
    from robust_adaptive_control.stall_runs import stall_run as simulated
    low, high, step = (float(x) for x in phases.split(':'))
    starts = [round(low + i * step, 6) for i in range(int(round((high - low) / step)) + 1)]
    seconds = []
    original = timing.start_rejoin

    def timed(*args, **kwargs):
        rejoin = original(*args, **kwargs)
        if isinstance(rejoin, timing.PlannedRejoin):
            seconds.append(rejoin.plan.seconds)
        return rejoin

    timing.start_rejoin = timed
    met = {True: 0, False: 0}
    try:
        for start in starts:
            cells = []
            for plan in (True, False):
                settings = TimingSettings(dt=DT, rejoin_plan=plan)
                run, resume = simulated(start, stall, settings=settings)
                torque, rate, back = recovery(run, resume)
                ok = torque <= 15.0 and rate <= 10.0 and back <= 2.0
                met[plan] += ok
                cells.append(f'{torque:6.2f} N m {rate:6.2f} rad/s {back:5.2f} s '
                             f'{"met" if ok else "MISSED"}')
            print(f'{start:4.1f} s  planned: {cells[0]}   plain: {cells[1]}', flush=True)
    finally:
        timing.start_rejoin = original
    print(f'\n{stall:g} s stalls at {len(starts)} phases {low:g}-{high:g} s, headless: all three '
          f'aims met planned {met[True]} of {len(starts)}, plain {met[False]} of {len(starts)}',
          end='')
    if seconds:
        print(f'; plans took {1e3 * min(seconds):.1f}-{1e3 * max(seconds):.1f} ms, median '
              f'{1e3 * statistics.median(seconds):.1f} ms', end='')
    print()
    return 0


def main() -> int:
    """Run the stall repeats; print one row per repeat, then medians and spreads."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=5, metavar='N')
    parser.add_argument('--stall', default='1.5:2.0', metavar='T:D',
                        help="the demo's --stall-controller (default: %(default)s)")
    parser.add_argument('--duration', type=float, default=6.0, metavar='S',
                        help='seconds of reference (default: %(default)s)')
    parser.add_argument('--load', type=int, default=0, metavar='K',
                        help='CPU burners at normal priority')
    parser.add_argument('--headless', action='store_true',
                        help='simulate the stall headless at many phases instead (no demo)')
    parser.add_argument('--phases', default='0.3:4.8:0.1', metavar='A:B:STEP',
                        help='stall phases of --headless (s, default: %(default)s)')
    args = parser.parse_args()
    if args.headless:
        return headless(args.phases, float(args.stall.split(':')[1]))
    base = reserve_domain_id()  # one id, held for the whole study (runs are sequential)
    load = burners(args.load)
    runs = []
    try:
        for r in range(args.repeats):
            run = stall_run(args.stall, args.duration, base)
            runs.append(run)
            print(row_text(r + 1, run), flush=True)
    finally:
        for proc in load:
            proc.kill()
        for proc in load:
            proc.wait()
    print(f'\n{args.repeats} repeats, --stall-controller {args.stall}, {args.duration:g} s of '
          f'reference, load {args.load}:')
    for name, unit, digits in FIGURES:
        values = [run['stall'][name] for run in runs if run['stall'].get(name) is not None]
        print(f'{name + (f" ({unit})" if unit else ""):<26} {spread(values, digits)}')
    all_met = sum(bool(run['aims']) and all(run['aims'].get(a) for a in AIMS) for run in runs)
    for name in AIMS:
        print(f'aim {name:<22} met in {sum(bool(run["aims"].get(name)) for run in runs)} of '
              f'{len(runs)}')
    print(f'all three aims met         {all_met} of {len(runs)}')
    print(f'demo verdicts PASS         {sum(run["rc"] == 0 for run in runs)} of {len(runs)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
