"""
Every process the tests start, found again when a test ends: leaks are killed and reported.

:func:`install` makes ``subprocess.Popen`` remember every pid it starts. A process is the
suite's when it descends from the pytest process, or when its session or process group is one
of those pids: the node processes of a ``demo`` that a test killed live on in the demo's
session, reparented to init, and are found that way.

Fast DDS leaves the shared-memory segments of a participant that died without shutting down
(SIGKILL) in ``/dev/shm``; :func:`remove_dead_segments` removes those whose keep-alive lock
(``<segment>_el``) nobody holds any more, among the ones created since a given snapshot.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
import signal
import subprocess
import time

SHM = Path('/dev/shm')
_spawned: set[int] = set()
_original_init = subprocess.Popen.__init__


def _recording_init(self: subprocess.Popen, *args, **kwargs) -> None:
    _original_init(self, *args, **kwargs)
    _spawned.add(self.pid)


def install() -> None:
    """Record the pid of every process started through ``subprocess`` from now on."""
    subprocess.Popen.__init__ = _recording_init


def _stat(pid: int) -> tuple[str, int, int, int] | None:
    """Return (state, ppid, process group, session) of ``pid``, None when it is gone."""
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = text.rsplit(')', 1)[1].split()
    return fields[0], int(fields[1]), int(fields[2]), int(fields[3])


def _cmdline(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode().strip()
    except OSError:
        return '?'


def related(root: int) -> dict[int, str]:
    """Return the live (not zombie) processes that are the suite's: pid -> command line."""
    table = {}
    for entry in Path('/proc').iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat is not None:
                table[int(entry.name)] = stat
    out = {}
    for pid, (state, _ppid, group, session) in table.items():
        if pid == root or state in ('Z', 'X'):
            continue
        mine = group in _spawned or session in _spawned
        parent = pid
        while not mine and parent in table and parent > 1:
            parent = table[parent][1]
            mine = parent == root
        if mine:
            out[pid] = _cmdline(pid)
    return out


def wait_gone(pids: set[int], timeout: float) -> set[int]:
    """Wait up to ``timeout`` s for ``pids`` to end; return the ones still running."""
    deadline = time.monotonic() + timeout
    left = set(pids)
    while left and time.monotonic() < deadline:
        left = {pid for pid in left if (_stat(pid) or ('X',))[0] not in ('Z', 'X')}
        if left:
            time.sleep(0.05)
    return left


def kill(pids: set[int]) -> None:
    """SIGKILL each process and its process group."""
    for pid in pids:
        stat = _stat(pid)
        for target, send in ((pid, os.kill), (stat[2] if stat else None, os.killpg)):
            if target and target > 1 and target != os.getpgrp():
                try:
                    send(target, signal.SIGKILL)
                except OSError:
                    pass


def segments() -> set[str]:
    """Return the names of the Fast DDS entries in /dev/shm now."""
    try:
        return {p.name for p in SHM.iterdir() if 'fastrtps_' in p.name}
    except OSError:
        return set()


def remove_dead_segments(before: set[str], min_age: float = 0.0) -> int:
    """
    Remove the segments created since ``before`` whose owner is gone; return how many.

    Owner gone: the segment's ``_el`` lock file exists and can be locked (a live participant
    holds it). Entries without a lock file are left alone (they may be being created).

    :param min_age: leave lock files younger than this (s): a participant of another run on
        the machine may have created its lock file and not locked it yet.
    """
    removed = 0
    now = time.time()
    for name in sorted(segments() - before):
        if not name.endswith('_el'):
            continue
        lock = SHM / name
        try:
            if now - lock.stat().st_mtime < min_age:
                continue
        except OSError:
            continue
        try:
            fd = os.open(lock, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        base = name[:-len('_el')]
        for path in (SHM / base, SHM / f'sem.{base}_mutex', lock):
            try:
                path.unlink()
                removed += 1
            except OSError:
                pass
        os.close(fd)
    return removed


def finish(process: subprocess.Popen, timeout: float) -> tuple[str, str]:
    """``process.communicate(timeout)``; on a timeout kill it (and its group) first, then raise."""
    try:
        return process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill({process.pid})
        process.communicate()
        raise
