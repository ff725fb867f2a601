"""
Controller stalls: analysis/stall.py, the demo's ``--stall-controller``, one realtime run.

The stall figures, the demo's option and its verdict, and one realtime demo run with the
controller stopped for 2 s.

The figures are checked on synthetic logs whose expected values follow from how they are built
(each test says how). The demo run (``@pytest.mark.ros``, ``slow``: about 20 s) checks only
what holds on any machine, loaded or not: no wall-clock figure is asserted.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import math
from pathlib import Path
import re
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
from robust_adaptive_control.analysis import stall
from robust_adaptive_control.analysis.stall import back_under_time
from robust_adaptive_control.analysis.stall import longest_gap
from robust_adaptive_control.analysis.stall import MIN_STALL_STEPS
from robust_adaptive_control.analysis.stall import stall_metrics
from robust_adaptive_control.cli.analyze import analyze_log
from robust_adaptive_control.cli.demo_options import DemoOptions
from robust_adaptive_control.cli.demo_options import parse_options
from robust_adaptive_control.cli.demo_options import StallPlan
from robust_adaptive_control.cli.demo_processes import ControllerStall
from robust_adaptive_control.cli.demo_processes import NodeProcess
from robust_adaptive_control.cli.demo_processes import parse_summary
from robust_adaptive_control.cli.demo_processes import StopFlag
from robust_adaptive_control.cli.demo_report import band_results
from robust_adaptive_control.cli.demo_report import EXIT_BAD_RUN
from robust_adaptive_control.cli.demo_report import EXIT_OK
from robust_adaptive_control.cli.demo_report import exit_status
from robust_adaptive_control.cli.demo_report import format_stall
from robust_adaptive_control.cli.demo_report import run_verdict
from robust_adaptive_control.cli.demo_runs import ProcessRun
from robust_adaptive_control.cli.demo_runs import Progress
from robust_adaptive_control.cli.demo_runs import RunResult
from robust_adaptive_control.cli.demo_verdict import judge_stall
from robust_adaptive_control.launch_common import config_file
from support import processes
from support.realtime import realtime_slot

DT = 1e-3


@dataclass
class SyntheticLog:
    """The BagLog arrays that :func:`stall_metrics` reads (arm: two task coordinates)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    command: np.ndarray
    answered: np.ndarray
    p: np.ndarray | None
    p_d: np.ndarray | None
    reference: np.ndarray | None = None

    def error_norm(self) -> np.ndarray:
        """``||p - p_d||``, as BagLog's (whose p_d is the law's reference where recorded)."""
        return np.linalg.norm(self.p - self.p_d, axis=1)


# The synthetic stall run: 4000 steps at 1 kHz, no answer for rows 1000 .. 2999 (2000 steps),
# the resume at row 3000 (t = 3.0 s).
N, STALL_FIRST, STALL_END = 4000, 1000, 3000
E_RESUME = 0.05  # m: tip error at the resume
TAU = 0.25  # s: time constant of the error's decay after the resume


def stall_log() -> SyntheticLog:
    """
    Build a stall run whose every figure is known in closed form.

    - The planned reference is the origin; the tip is at ``(e(t), 0)``: the tip error is e.
    - e = 1 mm before the stall, rises linearly during it to ``E_RESUME`` at the resume row,
      then decays as ``E_RESUME exp(-(t - t_r) / TAU)``.
    - ``p_d`` (the law's reference, as recorded) equals the tip after the resume: a blended
      reference starts at the tip, so its error is 0 there; the figures must not use it.
    - efforts: 2 N m everywhere; 30 N m at the resume row (the brake's last step, applied
      before the resume, so not "after"); 7.5 N m (joint 1) at row 3100.
    - rates: 0.5 rad/s everywhere; 20 rad/s (joint 3, the free link) at the resume row;
      -3 rad/s at row 3200.
    """
    k = np.arange(N)
    t = k * DT
    e = np.full(N, 0.001)
    e[STALL_FIRST:STALL_END + 1] = np.linspace(0.0, E_RESUME, STALL_END + 1 - STALL_FIRST)
    after = k >= STALL_END
    e[after] = E_RESUME * np.exp(-(t[after] - t[STALL_END]) / TAU)
    p = np.column_stack([e, np.zeros(N)])
    reference = np.zeros((N, 2))
    p_d = reference.copy()
    p_d[after] = p[after]
    effort = np.full((N, 3), 2.0)
    effort[:, 2] = 0.0  # the passive joint
    effort[STALL_END, 0] = 30.0
    effort[3100, 0] = 7.5
    qd = np.full((N, 3), 0.5)
    qd[STALL_END, 2] = 20.0
    qd[3200, 1] = -3.0
    answered = np.ones(N, dtype=bool)
    answered[STALL_FIRST:STALL_END] = False
    answered[500:530] = False  # a short gap of late answers: not a stall
    return SyntheticLog(t=t, q=np.zeros((N, 3)), qd=qd, effort=effort,
                        command=effort[:, :2].copy(), answered=answered, p=p, p_d=p_d,
                        reference=reference)


# ---------------------------------------------------------------- analysis/stall.py


def test_the_stall_and_the_recovery_of_a_synthetic_run():
    got = stall_metrics(stall_log())
    assert set(got) == set(stall.KEYS)
    assert got['stall_start'] == pytest.approx(STALL_FIRST * DT)
    assert got['resume'] == pytest.approx(STALL_END * DT)
    assert got['stall_steps'] == STALL_END - STALL_FIRST
    # The tip error against the planned reference (the origin), not against p_d (0 there).
    assert got['error_at_resume'] == pytest.approx(E_RESUME)
    # During the stall (rows 1000 .. 2999) the ramp's largest value is one step below the end.
    assert got['error_max_during'] == pytest.approx(E_RESUME * (1.0 - 1.0 / 2000.0))
    # The resume row's 30 N m and 20 rad/s are the stall's, not the recovery's.
    assert got['peak_torque_after'] == pytest.approx(7.5)
    assert got['peak_rate_after'] == pytest.approx(3.0)
    # E_RESUME exp(-k DT / TAU) < 0.01  <=>  k > TAU ln(5) / DT = 402.36: k = 403 steps.
    k_under = math.floor(TAU * math.log(E_RESUME / 0.01) / DT) + 1
    assert got['back_under'] == pytest.approx(k_under * DT)
    # A looser threshold, 2 cm: k > TAU ln(2.5) / DT = 229.07, k = 230.
    loose = stall_metrics(stall_log(), threshold=0.02)
    assert loose['back_under'] == pytest.approx(230 * DT)


def test_the_planned_reference_is_the_target_and_p_d_stands_in_where_it_is_unknown():
    log = stall_log()
    log.reference = None  # no planned reference: p_d (the law's) is all there is
    got = stall_metrics(log)
    assert got['error_at_resume'] == pytest.approx(0.0)  # p_d starts at the tip
    assert got['back_under'] == 0.0
    log = stall_log()
    log.reference[STALL_END:] = np.nan  # unknown after the resume: p_d there
    assert stall_metrics(log)['error_at_resume'] == pytest.approx(0.0)
    # A log without tip positions (the joint) uses error_norm().
    joint = stall_log()
    joint.p = None
    joint.error_norm = lambda: np.full(N, 0.002)
    got = stall_metrics(joint)
    assert got['error_at_resume'] == pytest.approx(0.002) and got['back_under'] == 0.0


def test_no_stall_without_min_steps_unanswered_in_a_row():
    log = stall_log()
    log.answered[:] = True
    assert stall_metrics(log) is None
    log.answered[100:100 + MIN_STALL_STEPS - 1] = False  # one short of a stall
    assert stall_metrics(log) is None
    log.answered[2000:2000 + MIN_STALL_STEPS] = False
    got = stall_metrics(log)
    assert (got['stall_start'], got['stall_steps']) == (pytest.approx(2.0), MIN_STALL_STEPS)


def test_the_longest_gap_is_the_stall():
    answered = np.ones(1000, dtype=bool)
    answered[100:200] = False  # 100 steps
    answered[300:450] = False  # 150 steps: the longest
    answered[600:750] = False  # 150 steps too, later
    assert longest_gap(answered) == (300, 450)
    assert longest_gap(answered, min_steps=151) is None
    assert longest_gap(np.ones(10, dtype=bool)) is None
    answered[900:] = False
    answered[300:450] = True
    answered[600:750] = True
    assert longest_gap(answered) == (100, 200)  # 100 steps before the 100 at the end: first


def test_a_stall_to_the_end_of_the_log_has_no_resume():
    log = stall_log()
    log.answered[STALL_FIRST:] = False
    got = stall_metrics(log)
    assert got['stall_steps'] == N - STALL_FIRST
    assert got['resume'] is None and got['back_under'] is None
    assert got['peak_torque_after'] is None and got['error_at_resume'] is None
    # The largest tip error is the ramp's end, at the old resume row (now in the stall).
    assert got['error_max_during'] == pytest.approx(E_RESUME)


def test_back_under_time():
    t = np.arange(10) * 0.1
    # Rows 0..9, start at row 2; the last error >= 0.01 is row 5: back from row 6, 0.4 s.
    err = np.array([0.5, 0.5, 0.02, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0])
    assert back_under_time(t, err, 2, 0.01) == pytest.approx(0.4)
    # Under the threshold from the start row on: 0.
    assert back_under_time(t, err, 6, 0.01) == 0.0
    # NaN rows neither break nor confirm it: a NaN after row 5 moves nothing ...
    with_nan = err.copy()
    with_nan[6] = np.nan
    assert back_under_time(t, with_nan, 2, 0.01) == pytest.approx(0.5)  # first finite: row 7
    # ... and a log that ends above the threshold never stays back.
    ends_above = err.copy()
    ends_above[-1] = 0.03
    assert back_under_time(t, ends_above, 2, 0.01) is None
    assert back_under_time(t, np.full(10, np.nan), 0, 0.01) is None
    ends_nan = err.copy()
    ends_nan[6:] = np.nan  # nothing finite after the last excursion
    assert back_under_time(t, ends_nan, 2, 0.01) is None


# ---------------------------------------------------------------- the demo's option


def parse(tmp_path: Path, *args: str) -> DemoOptions:
    return parse_options(['--output', str(tmp_path / 'run'), '--realtime-priority', '0',
                               *args])


def test_stall_option_is_parsed(tmp_path):
    options = parse(tmp_path, '--stall-controller', '1.5:2.0', '--duration', '6')
    assert options.stall == StallPlan(1.5, 2.0)
    assert parse(tmp_path, '--stall-controller', '0:0.5').stall == StallPlan(0.0, 0.5)
    assert parse(tmp_path).stall is None


@pytest.mark.parametrize('args', [
    ['--stall-controller', '1.5'], ['--stall-controller', '1.5:2:3'],
    ['--stall-controller', 'a:2'], ['--stall-controller', ':2'],
    ['--stall-controller', '-0.1:2'], ['--stall-controller', '1:0'],
    ['--stall-controller', '1:-2'], ['--stall-controller', 'nan:2'],
    ['--stall-controller', '1:inf'], ['--stall-controller', 'inf:1'],
    ['--stall-controller', '1:2', '--lockstep'], ['--stall-controller', '1:2', '--composed'],
    ['--stall-controller', '5.5:1'],  # the 5 s circle's run ends at 5.5 s
])
def test_bad_stall_options_are_refused(tmp_path, args, capsys):
    with pytest.raises(SystemExit) as exit_info:
        parse(tmp_path, *args)
    assert exit_info.value.code == 2
    assert '--stall-controller' in capsys.readouterr().err


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_the_stall_stops_at_the_simulation_time_and_resumes_after_the_wall_time():
    sent, clock = [], FakeClock()
    injection = ControllerStall(StallPlan(1.5, 2.0), sent.append, clock)
    injection.update(None)  # no /clock yet
    injection.update(1.49)
    assert sent == [] and injection.wait_time() is None
    injection.update(1.5)
    assert sent == [signal.SIGSTOP] and injection.stopped and injection.stopped_at_sim == 1.5
    clock.now += 1.5
    injection.update(1.51)  # the simulation time hardly moves: the simulator brakes, it runs
    assert sent == [signal.SIGSTOP]
    assert injection.wait_time() == pytest.approx(0.5)
    clock.now += 0.5
    injection.update(3.52)
    assert sent == [signal.SIGSTOP, signal.SIGCONT] and not injection.stopped
    injection.update(4.0)
    assert not injection.resume(4.0, early=True)  # once only
    assert sent == [signal.SIGSTOP, signal.SIGCONT]
    assert injection.to_dict() == {'at': 1.5, 'for': 2.0, 'stopped_at_sim': 1.5,
                                   'resumed_at_sim': 3.52, 'stopped_for_wall': 2.0,
                                   'resumed_early': False}


def test_a_run_that_ends_early_still_resumes_the_controller():
    sent, clock = [], FakeClock()
    injection = ControllerStall(StallPlan(0.0, 10.0), sent.append, clock)
    injection.update(0.0)
    clock.now += 0.25
    assert injection.resume(0.26, early=True)
    assert sent == [signal.SIGSTOP, signal.SIGCONT]
    assert injection.resumed_early and injection.stopped_for == pytest.approx(0.25)
    never = ControllerStall(StallPlan(3.0, 1.0), sent.append, clock)
    assert not never.resume(2.0, early=True) and never.to_dict()['stopped_at_sim'] is None


def _state(pid: int) -> str:
    """Return the process state letter of /proc/<pid>/stat (``T``: stopped)."""
    return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]


def test_a_stopped_controller_is_not_a_dead_one_and_gets_sigcont_at_the_end(tmp_path):
    options = parse(tmp_path, '--stall-controller', '0.5:60')
    run = ProcessRun(options, StopFlag(), Progress(1.0, sys.stderr))
    run.monitor = SimpleNamespace(sim_time=None, started=True)
    proc = subprocess.Popen(['sleep', '60'])
    try:
        node = object.__new__(NodeProcess)
        node.name, node.log, node.popen = 'controller', tmp_path / 'controller.log', proc
        run.procs['controller'] = node
        run.monitor.sim_time = 0.6
        run.stall.update(run.monitor.sim_time)
        deadline = time.monotonic() + 5.0
        while _state(proc.pid) != 'T' and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _state(proc.pid) == 'T'
        assert run._healthy(), run.result.failure  # stopped, not dead
        run._end_stall()  # what run() does first when the run ends, whatever ended it
        deadline = time.monotonic() + 5.0
        while _state(proc.pid) == 'T' and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _state(proc.pid) != 'T'
        assert run.result.stall['resumed_early'] is True
        assert any('SIGCONT sent after' in note for note in run.result.notes)
    finally:
        proc.kill()
        proc.wait()


# ---------------------------------------------------------------- the stall verdict

GOOD = {'stall_start': 1.5, 'resume': 3.6, 'stall_steps': 2100, 'error_at_resume': 0.05,
        'error_max_during': 0.05, 'peak_torque_after': 9.0, 'peak_rate_after': 4.0,
        'back_under': 1.4, 'found': True, 'controller_stalls': 1, 'brake_steps': 2080}
# A stall run's loop health is broken by design: 2100 of 6500 steps unanswered.
STALL_SUMMARY = ('final counts: steps=6500 overruns=40 loop_steps=6500 loop_on_time=4300 '
                 'loop_late=2200 loop_missed=2100 loop_latency_p99_us=5200 brake_steps=2080')
PLAN = StallPlan(1.5, 2.0)


def test_a_recovered_stall_passes_whatever_its_loop_health():
    counts = parse_summary(STALL_SUMMARY)
    verdict = judge_stall('arm_cartesian', 'realtime', GOOD, PLAN, counts)
    assert verdict.ok
    assert verdict.line == (
        'demo: PASS  arm_cartesian realtime: stall at 1.5 s for 2 s; peak torque after the '
        'resume 9 N m (<= 15 N m), peak joint rate after the resume 4 rad/s (<= 10 rad/s), '
        'back under 1 cm 1.4 s after the resume (<= 2 s); health not judged: missed 2100 = '
        '32.3 %, latency p99 5.2 ms, overruns 40 = 0.615 %')
    record = verdict.to_dict()
    assert [c['name'] for c in record['stall_aims']] == ['peak_torque_after',
                                                         'peak_rate_after', 'back_under']
    assert record['failed_stall_aims'] == [] and record['health'] == []
    assert exit_status(RunResult(ended=True), verdict) == EXIT_OK


@pytest.mark.parametrize(('key', 'value', 'text'), [
    ('peak_torque_after', 22.0, 'peak torque after the resume 22 N m > 15 N m'),
    ('peak_rate_after', 12.5, 'peak joint rate after the resume 12.5 rad/s > 10 rad/s'),
    ('back_under', 2.3, 'back under 1 cm 2.3 s after the resume > 2 s'),
    ('back_under', None, 'never back under 1 cm after the resume'),
])
def test_each_missed_aim_fails_the_stall_run(key, value, text):
    figures = {**GOOD, key: value}
    verdict = judge_stall('arm_cartesian', 'realtime', figures, PLAN, {})
    assert not verdict.ok
    assert verdict.line.startswith(f'demo: FAIL  arm_cartesian realtime: stall at 1.5 s for '
                                   f'2 s; {text}; health not judged: missed not measured')
    assert [c['name'] for c in verdict.to_dict()['failed_stall_aims']] == [key]
    assert exit_status(RunResult(ended=True), verdict) == EXIT_BAD_RUN


def test_a_stall_run_without_a_stall_in_its_bag_fails(tmp_path):
    options = parse(tmp_path, '--stall-controller', '1.5:2', '--duration', '6')
    result = RunResult(ended=True)
    none = {**dict.fromkeys(stall.KEYS), 'found': False, 'controller_stalls': 0,
            'brake_steps': 0}
    verdict = run_verdict(options, result, [], none)
    assert not verdict.ok and 'no controller stall in the bag' in verdict.line
    assert all(not c['measured'] for c in verdict.to_dict()['stall_aims'])
    assert run_verdict(options, result, [], GOOD).ok
    # An incomplete stall run is not judged, as any other.
    dead = RunResult(failure='the simulator node died (exit status 1); the end of x')
    assert run_verdict(options, dead, [], GOOD).line.endswith('not judged')
    # The report's stall section names each figure and the aims beside theirs.
    section = format_stall(GOOD, run_verdict(options, result, [], GOOD))
    assert 'peak_torque_after' in section and 'aim <= 15 N m: met' in section
    assert 'controller stalls 1' in section and 'brake steps 2080' in section


def test_a_stall_run_has_no_bands_even_at_the_scenario_length(tmp_path):
    options = parse(tmp_path, '--stall-controller', '1.5:2')
    assert options.duration == options.scenario.duration
    assert band_results(options, None, {}) == []


# ---------------------------------------------------------------- one demo run over DDS

DEMO_TIMEOUT = 180.0  # s; the run takes about 20 s on the idle 2-core machine
STALL_ARGS = ('--duration', '6', '--stall-controller', '1.5:2.0', '--no-figures')
STALL_AT, STALL_FOR = 1.5, 2.0
MAX_TORQUE = 50.0  # N m: the controller's arm.torque_limit (config/controller.yaml)
RUNAWAY_RATE = 50.0  # rad/s: far above the circle's rates (up to 2 rad/s): a runaway
# The stall aims (docs/demo.md): met by the planned rejoin at every phase of a 2 s stall
# headless (benchmarks/bench_stall.py --headless) and in every DDS run measured, loaded too.
BACK_WITHIN = 2.0  # s after the resume
STALL_MAX_TORQUE, STALL_MAX_RATE = 15.0, 10.0  # N m, rad/s


@dataclass
class StallRun:
    code: int
    stdout: str
    stderr: str
    output: Path

    @property
    def record(self) -> dict:
        return json.loads((self.output / 'metrics.json').read_text())['arm_cartesian']

    def log(self):
        return analyze_log(Path(self.record['bag']), model='arm',
                           arm_yaml=config_file('simulator'))[0]


@pytest.fixture(scope='module')
def stall_run(tmp_path_factory) -> StallRun:
    output = tmp_path_factory.mktemp('stall') / 'run'
    with realtime_slot():  # one realtime loop at a time on this machine (support/realtime.py)
        proc = subprocess.Popen(
            [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--output', str(output),
             *STALL_ARGS], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True)
        try:
            out, err = processes.finish(proc, DEMO_TIMEOUT)  # kills its session on a timeout
        except subprocess.TimeoutExpired as timeout:
            raise AssertionError(f'demo still running after {DEMO_TIMEOUT} s (killed)'
                                 ) from timeout
    return StallRun(proc.returncode, out, err, output)


@pytest.mark.ros
@pytest.mark.slow
def test_stall_run_completes_and_is_judged_on_its_aims(stall_run):
    run = stall_run
    # PASS: the three stall aims met (the planned rejoin; 3 would be a missed aim).
    assert run.code == 0, f'demo exited with {run.code}:\n{run.stdout}\n{run.stderr}'
    record = run.record
    assert record['ended'] is True and record['failure'] is None
    verdict = record['verdict']
    assert run.stdout.splitlines()[-1] == verdict['line']
    assert verdict['line'].startswith(f'demo: {"PASS" if verdict["ok"] else "FAIL"}  '
                                      'arm_cartesian realtime: stall at 1.5 s for 2 s; ')
    assert run.code == (0 if verdict['ok'] else 3)
    assert [c['name'] for c in verdict['stall_aims']] == ['peak_torque_after',
                                                          'peak_rate_after', 'back_under']
    assert record['bands'] == [] and verdict['health'] == []
    injected = record['stall_controller']
    assert (injected['at'], injected['for']) == (STALL_AT, STALL_FOR)
    assert injected['stopped_at_sim'] >= STALL_AT
    assert injected['resumed_at_sim'] >= injected['stopped_at_sim']
    assert '\nstall (the controller stopped' in run.stdout


@pytest.mark.ros
@pytest.mark.slow
def test_stall_run_stalls_once_brakes_and_recovers(stall_run):
    record = stall_run.record
    text = (stall_run.output / 'logs' / 'controller.log').read_text(errors='replace')
    controller = parse_summary(text)
    # One resume for the injected 2 s stop. A loaded machine may add short natural gaps of at
    # least late.stall_gap (50 ms): each is a resume of its own, logged and counted, and none
    # comes near the injected one.
    gaps = [float(g) for g in re.findall(r'resumed after a gap of ([0-9.]+) s', text)]
    assert controller['stalls'] == len(gaps) >= 1, (controller, gaps)
    assert len([g for g in gaps if g >= 1.5]) == 1, gaps
    assert all(g < 1.0 for g in gaps if g < 1.5), gaps
    assert record['simulator_counts']['brake_steps'] > 0  # it braked while the controller slept
    figures = record['stall']
    assert figures['found'] and figures['controller_stalls'] == len(gaps)
    # The controller was stopped for 2 s of wall time; the realtime simulator steps at most at
    # wall-clock speed, and at least 1.5 s of it in any case (it falls behind only by its
    # overruns).
    log = stall_run.log()
    again = stall_metrics(log)
    assert again['stall_steps'] == figures['stall_steps']
    assert figures['resume'] - figures['stall_start'] >= 1.5
    assert figures['stall_start'] >= STALL_AT - 0.1  # the last answers came before the SIGSTOP
    # No runaway after the resume; every command within the controller's limit.
    assert figures['peak_rate_after'] < RUNAWAY_RATE
    commands = log.command[np.isfinite(log.command).all(axis=1)]
    assert np.abs(commands).max() <= MAX_TORQUE + 1e-9
    assert figures['back_under'] is not None and figures['back_under'] <= BACK_WITHIN, figures
    assert figures['peak_torque_after'] <= STALL_MAX_TORQUE, figures
    assert figures['peak_rate_after'] <= STALL_MAX_RATE, figures
    # The controller planned the rejoin for the free link (docs/controller.md).
    assert 'rejoin planned for the free link in ' in text
