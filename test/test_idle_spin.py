"""Tests of cli/idle_spin.py: one SCHED_IDLE spin loop per CPU, gone after the context."""

import os
import subprocess
import sys
import time

import pytest
from robust_adaptive_control.cli import idle_spin
from robust_adaptive_control.cli.idle_spin import IdleSpinners


def wait_for(predicate, timeout=30.0):
    """Poll ``predicate`` until it holds or ``timeout`` s pass; return its last value."""
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.05)
    return predicate()


def test_one_spinner_per_cpu_under_sched_idle_and_none_after():
    cpus = sorted(os.sched_getaffinity(0))
    with IdleSpinners() as spinners:
        pids = [proc.pid for proc in spinners.procs]
        assert len(pids) == len(cpus)

        def settled():
            try:
                return all(os.sched_getscheduler(pid) == os.SCHED_IDLE for pid in pids)
            except ProcessLookupError:
                return False

        assert wait_for(settled), 'the spinners never reached SCHED_IDLE'
        assert [os.sched_getaffinity(pid) for pid in pids] == [{cpu} for cpu in cpus]
    for pid in pids:  # killed and reaped
        assert not os.path.exists(f'/proc/{pid}')


def test_a_cpu_that_does_not_exist_is_refused_with_a_reason(capsys):
    bad = max(os.sched_getaffinity(0)) + 1000
    with pytest.raises(SystemExit) as exit_:
        idle_spin.main(['--cpu', str(bad)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f'--cpu {bad}' in err and 'CPUs available' in err


def test_a_spinner_ends_when_its_parent_is_killed(tmp_path):
    # A parent that starts a spinner, writes its pid, then is killed with SIGKILL: the spinner
    # must not be left behind (it checks its parent every few ms).
    script = tmp_path / 'parent.py'
    script.write_text(
        'import subprocess, sys, time\n'
        'import os\n'
        'p = subprocess.Popen([sys.executable, "-m", "robust_adaptive_control.cli.idle_spin", '
        '"--cpu", "0", "--parent", str(os.getpid())])\n'
        f'open({str(tmp_path / "pid")!r}, "w").write(str(p.pid))\n'
        'time.sleep(600)\n')
    parent = subprocess.Popen([sys.executable, str(script)])
    pid_file = tmp_path / 'pid'
    assert wait_for(pid_file.exists), 'the parent never started its spinner'
    spinner = int(pid_file.read_text())
    parent.kill()
    parent.wait()
    assert wait_for(lambda: not os.path.exists(f'/proc/{spinner}') or
                    open(f'/proc/{spinner}/stat').read().split()[2] == 'Z'), \
        'the spinner outlived its parent'
