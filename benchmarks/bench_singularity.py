"""
Time the singularity map of theory 1.5 (uncached, disk-cached, memory-cached) and the planners.

Run: ``.venv/bin/python benchmarks/bench_singularity.py [--repeats 5] [--json]``. The disk cache
goes to a temporary folder (``RAC_CACHE_DIR``), so the user's cache is neither used nor touched.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
import json
import os
from pathlib import Path
import statistics
import sys
import tempfile
import time

from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning import singularity as sg
from robust_adaptive_control.planning import singularity_cache as sc
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams


def _times(fn: Callable[[], object], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def _disk_hit(params: PlanarArmParams) -> None:
    sc.clear_memory_cache()
    sc.get_singularity_map(params)


def _per_call(fn: Callable[[], object], calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls


def _map_timings(repeats: int, folder: str) -> dict[str, float]:
    params = nominal_arm('default')
    sc.clear_memory_cache()
    uncached = _times(lambda: sg.compute_singularity_map(params), repeats)
    first = _times(lambda: _disk_hit(params), 1)  # computes and writes the file
    disk = _times(lambda: _disk_hit(params), repeats)
    memory = _times(lambda: sc.get_singularity_map(params), repeats)
    smap = sc.get_singularity_map(params)
    check = _times(lambda: sg.check_circle(smap, CircleParams()), repeats)
    sc.clear_memory_cache()
    return {
        'uncached_median_s': statistics.median(uncached), 'uncached_min_s': min(uncached),
        'first_get_with_write_s': first[0],
        'disk_cached_median_s': statistics.median(disk), 'disk_cached_min_s': min(disk),
        'memory_cached_median_s': statistics.median(memory),
        'check_circle_720_median_s': statistics.median(check),
        'cache_file_bytes': float(sum(p.stat().st_size for p in Path(folder).glob('*.npz'))),
    }


def run(repeats: int) -> dict[str, float]:
    """Return median (and min) wall times in seconds, with a private temporary disk cache."""
    saved = os.environ.get(sc.CACHE_ENV)
    try:
        with tempfile.TemporaryDirectory() as folder:
            os.environ[sc.CACHE_ENV] = folder
            result = _map_timings(repeats, folder)
    finally:
        if saved is None:
            os.environ.pop(sc.CACHE_ENV, None)
        else:
            os.environ[sc.CACHE_ENV] = saved
    circle = CircleParams()
    result['circle_reference_per_call_s'] = _per_call(lambda: circle_reference(circle, 1.7),
                                                      100_000)
    return result


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run, print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=5, help='runs per timing (median)')
    parser.add_argument('--json', action='store_true', help='print JSON instead of a table')
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error('--repeats must be at least 1')
    result = run(args.repeats)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f'{key:32s} {value:.6g}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
