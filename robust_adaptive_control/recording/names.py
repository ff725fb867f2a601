"""
Default output names that are unique per run: a local time stamp, then ``-2``, ``-3`` ...

Bags and run folders are never overwritten (the bag writer refuses an existing folder), so a
fixed default name would make the second run in a folder fail; rosbag2 avoids that the same
way (``rosbag2_<YYYY_MM_DD-HH_MM_SS>``).
"""

from __future__ import annotations

from pathlib import Path
import time


def unique_path(base: Path) -> Path:
    """Return ``base`` when nothing exists there, else the first free ``base-2``, ``base-3``."""
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f'{base.name}-{n}')
    return candidate


def stamped_path(prefix: str, root: Path = Path('runs'), fmt: str = '%Y_%m_%d-%H_%M_%S') -> Path:
    """Return ``root/<prefix><local time in fmt>``, made unique by :func:`unique_path`."""
    return unique_path(root / f'{prefix}{time.strftime(fmt)}')
