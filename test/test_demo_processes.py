"""
The demo's node processes (:mod:`robust_adaptive_control.cli.demo_processes`): the stop.

A node that stops on SIGINT is stopped cleanly; one stuck where its stop flag is never looked
at (its main thread inside the middleware, here a long sleep) gets SIGTERM, then writes the
stacks of its threads into its log (``STACKS_SIGNAL``, registered by every node process), then
SIGKILL: the note says so and carries the stacks.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from robust_adaptive_control.cli.demo_processes import NodeProcess

# A node process (params.main, as every node's entry point) whose spin never returns and never
# looks at the stop flag (argument stuck), or one that spins until stopped (stops).
NODE = """
import sys, time
from rclpy.node import Node
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes.params import spin_forever

def stuck(node, executor):
    print('spinning', flush=True)
    while True:
        time.sleep(600)  # signal handlers run, sleep goes on: the stop flag is never read

def stops(node, executor):
    print('spinning', flush=True)
    return spin_forever(node, executor)

spin = stuck if sys.argv[1] == 'stuck' else stops
raise SystemExit(params.main(lambda: Node('probe_node'), [], spin=spin, restore_signals=False))
"""


def _node(tmp_path, kind: str) -> NodeProcess:
    log = tmp_path / f'{kind}.log'
    node = object.__new__(NodeProcess)
    node.name, node.log = kind, log
    with open(log, 'w') as out:
        node.popen = subprocess.Popen([sys.executable, '-c', NODE, kind], stdout=out,
                                      stderr=subprocess.STDOUT, env=dict(os.environ))
    deadline = time.monotonic() + 60.0
    while 'spinning' not in log.read_text() and time.monotonic() < deadline:
        assert node.poll() is None, log.read_text()
        time.sleep(0.05)
    assert 'spinning' in log.read_text(), 'the node did not start within 60 s'
    return node


@pytest.mark.ros
def test_a_node_that_stops_on_sigint_needs_no_note(tmp_path):
    node = _node(tmp_path, 'stops')
    node.interrupt()
    assert node.finish(30.0) is None
    assert node.popen.returncode == 0
    assert 'Current thread' not in node.log.read_text()


@pytest.mark.ros
def test_a_stuck_node_writes_its_stacks_before_sigkill(tmp_path):
    node = _node(tmp_path, 'stuck')
    node.interrupt()
    note = node.finish(0.5)
    assert node.popen.returncode == -9
    assert note.startswith('stuck did not stop within 0.5 s of SIGINT: sent SIGKILL, killed by '
                           'SIGKILL (the stacks of its threads then, from the end of ')
    log = node.log.read_text()
    # faulthandler's dump: the main thread, in the spin function, in the sleep
    assert 'most recent call first' in log and 'in stuck' in log, log
    assert 'in stuck' in note


def test_the_run_ends_when_the_simulator_ended_and_the_trajectory_node_does_not_exit(
        tmp_path, monkeypatch):
    # The simulator says 'ended'; the trajectory node (a process that never exits by itself)
    # is not waited for past END_GRACE: the run has ended, with a note and the node's log.
    from types import SimpleNamespace

    from robust_adaptive_control.cli import demo_runs
    from robust_adaptive_control.cli.demo_options import parse_options
    from robust_adaptive_control.cli.demo_processes import StopFlag

    monkeypatch.setattr(demo_runs, 'END_GRACE', 0.3)
    options = parse_options(['--output', str(tmp_path / 'run'), '--realtime-priority', '0'])
    run = demo_runs.ProcessRun(options, StopFlag(), demo_runs.Progress(1.0, sys.stderr))
    status = {'step': '5500', 'sim_time': '5.5', 'ended': 'false'}
    run.monitor = SimpleNamespace(status=status, started=True, sim_time=5.5,
                                  spin=time.sleep, note=lambda: '')
    proc = subprocess.Popen(['sleep', '60'])
    try:
        node = object.__new__(NodeProcess)
        log = tmp_path / 'trajectory.log'
        log.write_text('[INFO] [trajectory]: streaming the circle\n')
        node.name, node.log, node.popen = 'trajectory', log, proc
        run.procs['trajectory'] = node
        started = time.monotonic()
        status['ended'] = 'true'
        run._watch()
        assert time.monotonic() - started >= 0.3  # END_GRACE, not at once
        assert run.result.ended and run.result.failure is None
        (note,) = run.result.notes
        assert note.startswith('the trajectory node had not exited 0.3 s after the simulator '
                               'reached the end of the run')
        assert 'streaming the circle' in note
    finally:
        proc.kill()
        proc.wait()
