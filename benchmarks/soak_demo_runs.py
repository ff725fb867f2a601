"""
Consecutive realtime ``demo`` runs: how many pass every band, and the loop figures of each.

Run: ``make soak`` or ``.venv/bin/python benchmarks/soak_demo_runs.py [--runs 20]
[--scenarios arm_cartesian joint_mrac] [--load 1]``. Not a test and not part of ``make bench``
(20 default runs of both scenarios take about an hour: the joint_mrac reference is 150 s).

Each run is the default realtime demo of the scenario at its own length (so its acceptance
bands apply), in a ROS domain of its own, one after the other. ``--load N`` keeps N CPU-burning
processes (``while True: pass``) at normal priority running for the whole study. One line per
run (exit status, bands passed, the loop at the plant: unanswered states, late steps, latency
p50/p99, overruns, and the verdict), then per scenario: runs that passed every band, runs whose
verdict was PASS, and medians with min..max of the loop figures.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
from typing import Any

from common import burners
from common import spread
from robust_adaptive_control.domain import reserve_domain_id


def run_demo(scenario: str, domain: int, root: Path, index: int) -> dict[str, Any]:
    """One default realtime demo run; its exit status, bands, loop figures and verdict line."""
    out = root / f'{scenario}_{index}'
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    proc = subprocess.run(
        [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--scenario', scenario,
         '--no-figures', '--output', str(out), '--domain-id', str(domain)], env=env,
        capture_output=True, text=True, timeout=900, check=False)
    lines = proc.stdout.strip().splitlines()
    try:
        record = json.loads((out / 'metrics.json').read_text())[scenario]
    except (OSError, ValueError, KeyError):
        record = {}
    bands = record.get('bands') or []
    return {'rc': proc.returncode, 'verdict': lines[-1] if lines else '',
            'bands_passed': sum(bool(b.get('passed')) for b in bands), 'bands': len(bands),
            'counts': record.get('simulator_counts') or {}}


def share(counts: dict[str, Any], key: str) -> float:
    """``counts[key]`` as a percentage of the loop's steps (NaN when not measured)."""
    steps = counts.get('loop_steps') or 0
    return 100.0 * counts.get(key, 0) / steps if steps else float('nan')


def main() -> int:
    """Run the study and print one row per run and a summary per scenario."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--runs', type=int, default=20)
    parser.add_argument('--scenarios', nargs='+', default=['arm_cartesian', 'joint_mrac'])
    parser.add_argument('--load', type=int, default=0, help='CPU burners at normal priority')
    parser.add_argument('--keep-failed', type=Path, default=Path('runs/soak_failed'),
                        help='folder the run folders of runs that did not pass are copied to')
    args = parser.parse_args()
    load = burners(args.load)
    base = reserve_domain_id()  # one id, held for the whole study (runs are sequential)
    results: dict[str, list[dict[str, Any]]] = {s: [] for s in args.scenarios}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for scenario in args.scenarios:
                for i in range(args.runs):
                    r = run_demo(scenario, base, Path(tmp), i)
                    results[scenario].append(r)
                    if r['rc'] != 0 and (Path(tmp) / f'{scenario}_{i}').is_dir():
                        kept = args.keep_failed / f'load{args.load}_{scenario}_{i}_{os.getpid()}'
                        shutil.copytree(Path(tmp) / f'{scenario}_{i}', kept, dirs_exist_ok=True)
                        r['verdict'] += f' (kept in {kept})'
                    c = r['counts']
                    print(f'{scenario} {i + 1:2d}: rc {r["rc"]}, bands {r["bands_passed"]}/'
                          f'{r["bands"]}, unanswered {share(c, "loop_missed"):.2f} %, late '
                          f'{share(c, "loop_late"):.2f} %, p50/p99 '
                          f'{c.get("loop_latency_p50_us")}/{c.get("loop_latency_p99_us")} us, '
                          f'overruns {c.get("overruns")} | {r["verdict"]}', flush=True)
    finally:
        for proc in load:
            proc.kill()
    print(f'\n{args.runs} runs per scenario, load {args.load}:')
    for scenario, rows in results.items():
        every_band = sum(r['bands'] > 0 and r['bands_passed'] == r['bands'] for r in rows)
        verdicts = sum(r['rc'] == 0 for r in rows)
        unanswered = spread([share(r['counts'], 'loop_missed') for r in rows])
        print(f'{scenario}: every band {every_band}/{len(rows)}, verdict PASS {verdicts}/'
              f'{len(rows)}; unanswered % {unanswered}, late % '
              f'{spread([share(r["counts"], "loop_late") for r in rows])}, p99 us '
              f'{spread([r["counts"].get("loop_latency_p99_us", float("nan")) for r in rows])}, '
              f'overruns {spread([r["counts"].get("overruns", float("nan")) for r in rows])}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
