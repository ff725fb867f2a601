"""Tests of support.realtime: the machine-wide slot that keeps realtime runs from overlapping."""

from pathlib import Path
import subprocess
import sys
import textwrap

import pytest
from support.realtime import realtime_slot

HOLDER = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, sys.argv[2])
    from pathlib import Path
    from support.realtime import realtime_slot
    with realtime_slot(Path(sys.argv[1])):
        print('held', flush=True)
        sys.stdin.readline()  # hold it until told
""")


def test_a_second_holder_waits_and_then_gets_the_slot(tmp_path):
    lock = tmp_path / 'slot.lock'
    support = str(Path(__file__).resolve().parent)
    holder = subprocess.Popen([sys.executable, '-c', HOLDER, str(lock), support],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'held'
        with pytest.raises(AssertionError, match='stayed taken'):
            with realtime_slot(lock, wait=0.3):
                pass
        holder.stdin.write('\n')
        holder.stdin.flush()
        assert holder.wait(timeout=30) == 0
        with realtime_slot(lock, wait=30.0):  # free again
            pass
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
