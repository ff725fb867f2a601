"""
Run every benchmark in this folder, one after the other, each in its own process (``make bench``).

Benchmarks time things; they are not tests and pytest never collects them. Each script prints its
own table; this runner only sets up an isolated DDS domain and reports which scripts failed.
Pass script names to run a subset: ``make bench ARGS='bench_control bench_simulator'``.
"""

import os
from pathlib import Path
import subprocess
import sys
import time

from robust_adaptive_control.domain import reserve_domain_id

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    names = argv if argv is not None else sys.argv[1:]
    scripts = sorted(HERE.glob('bench_*.py'))
    if names:
        wanted = {n.removesuffix('.py') for n in names}
        unknown = wanted - {s.stem for s in scripts}
        if unknown:
            print(f'unknown benchmark(s): {", ".join(sorted(unknown))}; '
                  f'have {", ".join(s.stem for s in scripts)}', file=sys.stderr)
            return 2
        scripts = [s for s in scripts if s.stem in wanted]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    # One reserved id for every benchmark (they run one after the other), held until the end.
    env['ROS_DOMAIN_ID'] = str(reserve_domain_id())
    failed = []
    for script in scripts:
        print(f'\n=== {script.stem} ===', flush=True)
        start = time.monotonic()
        result = subprocess.run([sys.executable, str(script)], env=env, check=False)
        print(f'--- {script.stem}: exit {result.returncode}, {time.monotonic() - start:.0f} s',
              flush=True)
        if result.returncode != 0:
            failed.append(script.stem)
    if failed:
        print(f'\nfailed: {", ".join(failed)}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
