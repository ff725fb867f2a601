"""
Long runs: memory (RSS) of every node over time, and the range of the adaptive estimates.

Run: ``make soak-rss`` or ``.venv/bin/python benchmarks/soak_rss.py [--lockstep-minutes 30]
[--realtime-minutes 10] [--scenario joint_mrac]``. Not a test and not part of ``make bench``.

Each phase is one ``demo`` run (recorded, analysed) whose reference lasts as long as the phase:
lockstep runs about 1.2 x real time here, so its reference is ``1.2 x minutes``; realtime runs
at wall speed. The default scenario is joint_mrac: its sine command keeps the joint moving and
the gains adapting for the whole run (the arm's circle ends after 5 s and the arm then rests).
Every ``--sample`` seconds the RSS (``VmRSS`` of ``/proc/<pid>/status``) of each node process is
read. Reported per node: RSS at the end of the warm-up (``--warmup`` s), at the end, the growth
between them and the largest value; and from the bag, the smallest and largest value of every
estimate over the run (the MRAC gains k0, k1, k2; for the arm the bounds theta_hat_0..4). The
aim is under 5 MB of growth after warm-up. ``--json PATH`` writes everything.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time
from typing import Any

from robust_adaptive_control.domain import reserve_domain_id

NODES = ('simulator', 'controller', 'trajectory', 'recorder')
LOCKSTEP_SPEED = 1.2  # simulated seconds per wall second in lockstep over DDS (docs/demo.md)
ESTIMATES = {'joint': ('k0', 'k1', 'k2'), 'arm': tuple(f'theta_hat_{i}' for i in range(5))}


def node_pids(parent: int) -> dict[str, int]:
    """Return the node processes started by the demo process ``parent``: name -> pid."""
    out = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        ppid = int(stat.rsplit(')', 1)[1].split()[1])
        found = re.search(r'robust_adaptive_control\.nodes\.(\w+)_node', cmdline)
        if ppid == parent and found and found.group(1) in NODES:
            out[found.group(1)] = int(entry.name)
    return out


def rss_kib(pid: int) -> int | None:
    """Return the resident set size of ``pid`` (KiB), None once it has exited."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def run_phase(scenario: str, mode: str, minutes: float, sample: float, root: Path,
              domain: int) -> dict[str, Any]:
    """Run one demo of ``minutes`` of wall time; return its RSS samples and its metrics."""
    duration = minutes * 60.0 * (LOCKSTEP_SPEED if mode == 'lockstep' else 1.0)
    out = root / f'{scenario}_{mode}'
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    args = [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--scenario', scenario,
            '--duration', f'{duration:g}', '--no-figures', '--output', str(out),
            '--domain-id', str(domain)] + (['--lockstep'] if mode == 'lockstep' else [])
    start = time.monotonic()
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    samples: list[dict[str, Any]] = []
    pids: dict[str, int] = {}
    while proc.poll() is None:
        if len(pids) < len(NODES):
            pids.update(node_pids(proc.pid))
        now = time.monotonic() - start
        samples.append({'t': now, **{name: rss_kib(pid) for name, pid in pids.items()}})
        time.sleep(sample)
    stdout = proc.stdout.read() if proc.stdout else ''
    try:
        record = json.loads((out / 'metrics.json').read_text())[scenario]
    except (OSError, ValueError, KeyError):
        record = {}
    return {'mode': mode, 'minutes': minutes, 'duration': duration, 'rc': proc.returncode,
            'verdict': (stdout.strip().splitlines() or [''])[-1], 'samples': samples,
            'bag': record.get('bag'), 'output': str(out)}


def memory(samples: list[dict[str, Any]], warmup: float) -> dict[str, dict[str, float]]:
    """Return per node: RSS after the warm-up, at the end, growth and peak (MB)."""
    out = {}
    for name in NODES:
        series = [(s['t'], s[name]) for s in samples if s.get(name) is not None]
        after = [v for t, v in series if t >= warmup]
        if not after:
            continue
        out[name] = {'after_warmup_mb': after[0] / 1024.0, 'end_mb': after[-1] / 1024.0,
                     'growth_mb': (after[-1] - after[0]) / 1024.0,
                     'peak_mb': max(v for _, v in series) / 1024.0}
    return out


def estimate_ranges(bag: str | None) -> dict[str, list[float | None]]:
    """Return the min and max of each estimate over the whole recorded run."""
    if not bag:
        return {}
    from robust_adaptive_control.analysis.bag_log import read_bag_log

    log = read_bag_log(bag)
    out: dict[str, list[float | None]] = {}
    for name in ESTIMATES[log.model]:
        values = log.signals.get(name)
        if values is None:
            continue
        finite = values[[math.isfinite(v) for v in values]]
        out[name] = ([float(finite.min()), float(finite.max())] if finite.size
                     else [None, None])
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the phases and print the memory and estimate tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', default='joint_mrac')
    parser.add_argument('--lockstep-minutes', type=float, default=30.0)
    parser.add_argument('--realtime-minutes', type=float, default=10.0)
    parser.add_argument('--sample', type=float, default=5.0, help='s between RSS samples')
    parser.add_argument('--warmup', type=float, default=120.0, help='s of warm-up')
    parser.add_argument('--json', type=Path, help='write the results here')
    parser.add_argument('--keep', action='store_true', help='keep the run folders')
    args = parser.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix='soak_rss_'))
    results = []
    for mode, minutes in (('lockstep', args.lockstep_minutes),
                          ('realtime', args.realtime_minutes)):
        if minutes <= 0.0:
            continue
        domain = reserve_domain_id()
        phase = run_phase(args.scenario, mode, minutes, args.sample, root, domain)
        phase['memory'] = memory(phase['samples'], args.warmup)
        phase['estimates'] = estimate_ranges(phase['bag'])
        results.append(phase)
        print(f'{args.scenario} {mode}, {minutes:g} min ({phase["duration"]:g} s of '
              f'reference): exit {phase["rc"]} | {phase["verdict"]}')
        for name, m in phase['memory'].items():
            print(f'  {name:10s} RSS {m["after_warmup_mb"]:7.1f} MB after {args.warmup:g} s, '
                  f'{m["end_mb"]:7.1f} MB at the end: growth {m["growth_mb"]:+.2f} MB '
                  f'(peak {m["peak_mb"]:.1f} MB)')
        for name, (low, high) in phase['estimates'].items():
            print(f'  {name:10s} from {low:.6g} to {high:.6g}')
        sys.stdout.flush()
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + '\n')
    if not args.keep:
        subprocess.run(['rm', '-rf', str(root)], check=False)
    return 0 if all(r['rc'] == 0 for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())
