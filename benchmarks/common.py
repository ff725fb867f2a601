"""Helpers the benchmark scripts share (not a benchmark: ``run_all`` runs ``bench_*.py``)."""

from __future__ import annotations

import math
import statistics
import subprocess
import sys


def burners(count: int) -> list[subprocess.Popen]:
    """Start ``count`` CPU-burning processes (``while True: pass``) at normal priority."""
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(count)]


def spread(values: list[float | None], digits: int = 3) -> str:
    """``median M (min A, max B)`` of the known (not None, finite) values."""
    known = [v for v in values if v is not None and math.isfinite(v)]
    if not known:
        return 'not measured'
    return (f'median {statistics.median(known):.{digits}f} (min {min(known):.{digits}f}, max '
            f'{max(known):.{digits}f})')
