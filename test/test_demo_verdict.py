"""
The demo's verdict, exit status and process priorities: pure functions, no ROS graph, no DDS.

The verdict (cli/demo.py, docs/demo.md) is judged from the acceptance-band results and, in
realtime, from the simulator's ``final counts`` line: missed steps, latency p99 and overruns
against the thresholds. Here the summary text and the band results are synthetic.
"""

import subprocess
import sys

import pytest
from robust_adaptive_control.analysis.bands import Band
from robust_adaptive_control.analysis.bands import BandResult
from robust_adaptive_control.cli.demo_options import MAX_LATENCY_P99_MS
from robust_adaptive_control.cli.demo_options import MAX_MISSED_PCT
from robust_adaptive_control.cli.demo_options import MAX_OVERRUNS_PCT
from robust_adaptive_control.cli.demo_options import parse_options
from robust_adaptive_control.cli.demo_options import Thresholds
from robust_adaptive_control.cli.demo_processes import parse_summary
from robust_adaptive_control.cli.demo_report import describe_setup
from robust_adaptive_control.cli.demo_report import EXIT_BAD_RUN
from robust_adaptive_control.cli.demo_report import EXIT_FAILED
from robust_adaptive_control.cli.demo_report import EXIT_INTERRUPTED
from robust_adaptive_control.cli.demo_report import EXIT_OK
from robust_adaptive_control.cli.demo_report import exit_status
from robust_adaptive_control.cli.demo_report import run_verdict
from robust_adaptive_control.cli.demo_report import setup_description
from robust_adaptive_control.cli.demo_runs import RunResult
from robust_adaptive_control.cli.demo_verdict import describe_failed_band
from robust_adaptive_control.cli.demo_verdict import format_number
from robust_adaptive_control.cli.demo_verdict import health_checks
from robust_adaptive_control.cli.demo_verdict import judge
from robust_adaptive_control.launch_common import DEMO_SCENARIOS
from robust_adaptive_control.launch_common import LOW_PRIORITY_NICE
from robust_adaptive_control.launch_common import niceness
from robust_adaptive_control.launch_common import node_parameters
from robust_adaptive_control.launch_common import RealtimeSettings

# A realtime simulator's final counts line with the loop keys: 5750 steps, 1 missed (0.017 %),
# latency p99 410 us, no overruns.
GOOD_SUMMARY = (
    '[INFO] [1.3] [simulator.summary]: final counts: steps=5750 joint_states=5751 /clock=576 '
    'end_effector=5751 republished=0 commands_accepted=5749 commands_rejected=0 overruns=0 '
    'period_error_p50_us=1 period_error_p99_us=679 period_error_max_us=3403 loop_steps=5750 '
    'loop_on_time=5749 loop_late=1 loop_missed=1 loop_latency_p50_us=120 '
    'loop_latency_p99_us=410 loop_latency_max_us=2900 brake_steps=0\n')
# An older simulator: no loop keys.
OLD_SUMMARY = ('final counts: steps=5750 joint_states=5751 /clock=576 end_effector=5751 '
               'republished=0 commands_accepted=5749 commands_rejected=0 overruns=3 '
               'period_error_p50_us=1 period_error_p99_us=679 period_error_max_us=3403')


def band(metric, op, limits, value, passed=None):
    b = Band('arm_default', metric, op, limits, 'theory 5')
    if passed is None:
        passed = value is not None and (limits[0] <= value <= limits[1] if op == 'in' else
                                        {'<': value < limits, '<=': value <= limits,
                                         '>': value > limits, '>=': value >= limits}[op])
    return BandResult(b, value, passed)


def passing_bands(n=17):
    return [band(f'metric_{i}', '<', 1.0, 0.5) for i in range(n)]


def test_summary_keeps_integers_and_skips_the_rest():
    counts = parse_summary(GOOD_SUMMARY)
    assert counts['loop_steps'] == 5750 and counts['loop_latency_p99_us'] == 410
    assert counts['brake_steps'] == 0 and counts['/clock'] == 576
    odd = parse_summary('final counts: steps=10 scheduler=normal loop_latency_p99_us=nan '
                             'broken overruns=-1')
    assert odd == {'steps': 10, 'overruns': -1}


def test_a_good_realtime_run_passes_with_every_figure_in_the_line():
    counts = parse_summary(GOOD_SUMMARY)
    verdict = judge('arm_cartesian', 'realtime', passing_bands(), counts)
    assert verdict.ok
    assert verdict.line == ('demo: PASS  arm_cartesian realtime: 17/17 bands; missed 1 = '
                            '0.0174 % (<= 0.5 %), latency p99 0.41 ms (<= 2 ms), overruns 0 '
                            '(<= 0.5 %)')
    assert [c.name for c in verdict.health] == ['missed', 'latency_p99', 'overruns']
    assert verdict.failed_bands == [] and verdict.failed_health == []


def test_failed_bands_are_named_with_value_and_bound_the_rest_counted():
    bands = passing_bands(8) + [
        band('error_rms_after_2s', '<', 0.002, 0.012),
        band('torque_peak', '<=', 50.0, 61.25),
        band('theta_hat_min', '>=', 0.0, -0.5),
        band('k2_final', 'in', (2.0, 3.0), 3.5),
        band('error_max', '<', 0.01, None),
    ]
    counts = parse_summary(GOOD_SUMMARY)
    verdict = judge('arm_cartesian', 'realtime', bands, counts)
    assert not verdict.ok
    assert verdict.line.startswith(
        'demo: FAIL  arm_cartesian realtime: 5 of 13 bands failed (error_rms_after_2s 0.012 >= '
        '0.002, torque_peak 61.25 > 50, theta_hat_min -0.5 < 0, and 2 more); ')
    # Health fine: all three figures are still shown, with their bounds.
    assert verdict.line.endswith('latency p99 0.41 ms (<= 2 ms), overruns 0 (<= 0.5 %)')
    assert describe_failed_band(bands[-2]) == 'k2_final 3.5 not in [2, 3]'
    assert describe_failed_band(bands[-1]) == 'error_max not measured (needs < 0.01)'
    assert len(verdict.failed_bands) == 5


def test_every_failed_health_check_is_named():
    text = GOOD_SUMMARY.replace('loop_missed=1', 'loop_missed=100').replace(
        'loop_latency_p99_us=410', 'loop_latency_p99_us=11000').replace('overruns=0',
                                                                        'overruns=35')
    verdict = judge('arm_cartesian', 'realtime', passing_bands(),
                         parse_summary(text))
    assert not verdict.ok
    assert verdict.line == ('demo: FAIL  arm_cartesian realtime: 17/17 bands; missed 100 = '
                            '1.74 % > 0.5 %, latency p99 11 ms > 2 ms, overruns 35 = 0.609 % '
                            '> 0.5 %')
    assert [c.name for c in verdict.failed_health] == ['missed', 'latency_p99', 'overruns']


def test_only_the_failed_health_checks_are_named_when_some_pass():
    text = GOOD_SUMMARY.replace('loop_latency_p99_us=410', 'loop_latency_p99_us=2001')
    verdict = judge('arm_pd', 'realtime', passing_bands(1), parse_summary(text))
    assert verdict.line == 'demo: FAIL  arm_pd realtime: 1/1 bands; latency p99 2 ms > 2 ms'


def test_the_bound_itself_passes():
    text = GOOD_SUMMARY.replace('loop_latency_p99_us=410', 'loop_latency_p99_us=2000')
    assert judge('arm_pd', 'realtime', [], parse_summary(text)).ok


def test_an_older_simulator_is_not_measured_and_fails_in_realtime():
    counts = parse_summary(OLD_SUMMARY)
    verdict = judge('arm_cartesian', 'realtime', passing_bands(), counts)
    assert not verdict.ok
    assert verdict.line == ('demo: FAIL  arm_cartesian realtime: 17/17 bands; missed not '
                            'measured, latency p99 not measured')
    missed, latency, overruns = verdict.health
    assert (missed.measured, latency.measured, overruns.passed) == (False, False, True)
    # No summary at all (the simulator died before writing it): nothing measured, no crash.
    empty = judge('arm_cartesian', 'realtime', [], {})
    assert empty.line == ('demo: FAIL  arm_cartesian realtime: no bands for this duration; '
                          'missed not measured, latency p99 not measured, overruns not '
                          'measured')


def test_missed_steps_from_the_on_time_count_when_loop_missed_is_absent():
    counts = {'steps': 1000, 'overruns': 0, 'loop_steps': 1000, 'loop_on_time': 990,
              'loop_latency_p99_us': 500}
    missed = health_checks(counts, Thresholds())[0]
    assert (missed.count, missed.value, missed.passed) == (10, 1.0, False)
    zero = health_checks({**counts, 'loop_steps': 0, 'loop_on_time': 0},
                              Thresholds())[0]
    assert not zero.measured


def test_lockstep_is_judged_on_its_bands_only():
    verdict = judge('joint_mrac', 'lockstep', [], {})
    assert verdict.ok and verdict.health == ()
    assert verdict.line == ('demo: PASS  joint_mrac lockstep: no bands for this duration; no '
                            'realtime health checks in lockstep')
    failed = judge('arm_pd', 'lockstep', [band('ratio', '>=', 3.0, 2.0)], {})
    assert failed.line == ('demo: FAIL  arm_pd lockstep: 1 of 1 bands failed (ratio 2 < 3); no '
                           'realtime health checks in lockstep')


def test_a_shortened_realtime_run_gets_a_health_verdict():
    verdict = judge('arm_cartesian', 'realtime', [], parse_summary(GOOD_SUMMARY))
    assert verdict.ok
    assert verdict.line.startswith('demo: PASS  arm_cartesian realtime: no bands for this '
                                   'duration; missed 1 = ')


def test_thresholds_are_applied_and_recorded():
    counts = parse_summary(GOOD_SUMMARY)
    strict = Thresholds(missed_pct=0.01, latency_p99_ms=0.4, overruns_pct=0.0)
    verdict = judge('arm_cartesian', 'realtime', passing_bands(), counts, strict)
    assert verdict.line.endswith('17/17 bands; missed 1 = 0.0174 % > 0.01 %, latency p99 '
                                 '0.41 ms > 0.4 ms')
    record = verdict.to_dict()
    assert record['ok'] is False and record['line'] == verdict.line
    assert record['thresholds'] == {'max_missed_pct': 0.01, 'max_latency_p99_ms': 0.4,
                                    'max_overruns_pct': 0.0}
    assert [c['name'] for c in record['failed_health']] == ['missed', 'latency_p99']
    assert (record['bands_passed'], record['bands_total'], record['failed_bands']) == (17, 17,
                                                                                      [])
    assert record['health'][2]['text'] == 'overruns 0 (<= 0 %)'


def test_exit_status_of_completed_failed_and_interrupted_runs():
    ended = RunResult(ended=True)
    good = judge('arm_cartesian', 'lockstep', passing_bands(), {})
    bad = judge('arm_cartesian', 'realtime', passing_bands(), {})
    assert exit_status(ended, good) == EXIT_OK == 0
    assert exit_status(ended, bad) == EXIT_BAD_RUN == 3
    assert exit_status(ended) == 0
    dead = RunResult(ended=False, failure='the controller node died (killed by SIGKILL); '
                                               'the end of x.log:\n    last line')
    assert exit_status(dead, bad) == EXIT_FAILED == 1
    stopped = RunResult(interrupted=True)
    assert exit_status(stopped, bad) == EXIT_INTERRUPTED == 130


def test_runs_that_did_not_complete_are_not_judged(tmp_path):
    options = parse_options(['--output', str(tmp_path / 'run'), '--realtime-priority',
                                  '0'])
    dead = RunResult(failure='the controller node died (killed by SIGKILL); the end of '
                                  'x.log:\n    last line', counts={})
    verdict = run_verdict(options, dead, passing_bands())
    assert verdict.line == ('demo: FAIL  arm_cartesian realtime: the controller node died '
                            '(killed by SIGKILL); not judged')
    assert verdict.to_dict()['reason'] == 'the controller node died (killed by SIGKILL)'
    stopped = run_verdict(options, RunResult(interrupted=True), [])
    assert stopped.line == ('demo: INTERRUPTED  arm_cartesian realtime: interrupted before the '
                            'reference ended; not judged')
    ended = RunResult(ended=True, counts=parse_summary(GOOD_SUMMARY))
    assert run_verdict(options, ended, passing_bands()).ok


def test_threshold_options(tmp_path):
    options = parse_options(['--output', str(tmp_path / 'a'), '--max-missed', '1',
                                  '--max-latency-p99', '5.5', '--max-overruns', '0'])
    assert options.thresholds == Thresholds(1.0, 5.5, 0.0)
    default = parse_options(['--output', str(tmp_path / 'b')])
    assert default.thresholds == Thresholds(MAX_MISSED_PCT, MAX_LATENCY_P99_MS,
                                                 MAX_OVERRUNS_PCT)
    assert (MAX_MISSED_PCT, MAX_LATENCY_P99_MS, MAX_OVERRUNS_PCT) == (0.5, 2.0,
                                                                                    0.5)


@pytest.mark.parametrize('args', [['--max-missed', '-0.1'], ['--max-latency-p99', 'nan'],
                                  ['--max-overruns', 'inf'], ['--max-latency-p99', '-1'],
                                  ['--max-missed', 'x']])
def test_bad_thresholds_are_refused(args, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        parse_options(['--output', str(tmp_path / 'run'), *args])
    assert exc.value.code == 2
    assert 'demo: error:' in capsys.readouterr().err


def test_a_controller_params_file_goes_after_the_config_file(tmp_path):
    from robust_adaptive_control.cli.demo_processes import ros_arguments
    params = tmp_path / 'gains.yaml'
    params.write_text('/**:\n  ros__parameters:\n    cartesian:\n      lambda: [8.0, 8.0]\n')
    options = parse_options(['--output', str(tmp_path / 'run'), '--controller-params',
                             str(params)])
    assert options.params_files('controller') == (params.resolve(),)
    assert options.params_files('simulator') == ()
    args = ros_arguments('controller', {'law': 'cartesian'}, options.params_files('controller'))
    files = [args[i + 1] for i, a in enumerate(args) if a == '--params-file']
    assert files[0].endswith('config/controller.yaml') and files[1] == str(params.resolve())
    assert args.index('-p') > args.index(str(params.resolve()))


@pytest.mark.parametrize(('text', 'reason'), [
    (None, 'cannot read'), ('a: [unclosed\n', 'not valid YAML'),
    ('cartesian:\n  lambda: [8.0, 8.0]\n', 'not a ROS 2 parameter file')])
def test_a_bad_controller_params_file_is_refused_with_the_reason(text, reason, capsys,
                                                                 tmp_path):
    params = tmp_path / 'gains.yaml'
    if text is not None:
        params.write_text(text)
    with pytest.raises(SystemExit) as exc:
        parse_options(['--output', str(tmp_path / 'run'), '--controller-params', str(params)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert '--controller-params' in err and reason in err


# ---- priorities ----------------------------------------------------------------------------


def test_the_controller_runs_one_below_the_simulator_in_realtime():
    spec = DEMO_SCENARIOS['arm_cartesian']
    fifo = node_parameters(spec, 'realtime', realtime=RealtimeSettings.for_priority(20))
    assert fifo['simulator']['realtime_priority'] == 20
    assert fifo['controller']['realtime_priority'] == 19
    assert 'cpu_affinity' not in fifo['controller']  # empty: unchanged, not passed
    normal = node_parameters(spec, 'realtime', realtime=RealtimeSettings.for_priority(0))
    assert normal['controller']['realtime_priority'] == 0
    assert RealtimeSettings.for_priority(1).controller_priority == 0
    assert RealtimeSettings.for_priority(2).controller_priority == 1
    lockstep = node_parameters(spec, 'lockstep', realtime=RealtimeSettings.for_priority(20))
    assert 'realtime_priority' not in lockstep['controller']
    pinned = node_parameters(spec, 'realtime',
                             realtime=RealtimeSettings(20, 0.0003, cpu_affinity=(1,)))
    assert pinned['controller']['cpu_affinity'] == '1'
    both = RealtimeSettings(20, 0.0003, cpu_affinity=(0, 1))
    assert node_parameters(spec, 'realtime', realtime=both)['controller']['cpu_affinity'] == '0,1'


def test_the_demo_options_give_the_controller_its_priority(tmp_path):
    options = parse_options(['--output', str(tmp_path / 'a'), '--realtime-priority', '20'])
    assert options.parameters()['controller']['realtime_priority'] == 19
    # Composed: one process; a FIFO controller would put all of it (the analysis too) under
    # SCHED_FIFO.
    composed = parse_options(['--output', str(tmp_path / 'b'), '--realtime-priority', '20',
                                   '--composed'])
    assert composed.parameters()['controller']['realtime_priority'] == 0
    assert composed.parameters()['simulator']['realtime_priority'] == 20


def test_only_recorder_and_trajectory_are_niced_and_only_in_realtime_without_fifo():
    assert LOW_PRIORITY_NICE == 10
    nodes = ('recorder', 'trajectory', 'controller', 'simulator')
    assert {n: niceness(n, 'realtime') for n in nodes} == {
        'recorder': 10, 'trajectory': 10, 'controller': 0, 'simulator': 0}
    # Under SCHED_FIFO the loop comes first anyway: nobody is lowered (docs/demo.md).
    assert {n: niceness(n, 'realtime', 20) for n in nodes} == dict.fromkeys(nodes, 0)
    assert all(niceness(n, 'lockstep', p) == 0
               for n in ('recorder', 'trajectory') for p in (0, 20))


@pytest.mark.ros
def test_lowering_the_demo_lowers_every_thread_of_it():
    # In a child interpreter: niceness cannot be lowered back without privileges.
    script = (
        'import os, threading\n'
        'from robust_adaptive_control.cli.demo_processes import lower_own_priority\n'
        'ready, done = threading.Event(), threading.Event()\n'
        'seen = {}\n'
        'def worker():\n'
        '    ready.set(); done.wait()\n'
        '    seen["worker"] = os.getpriority(os.PRIO_PROCESS, 0)\n'
        't = threading.Thread(target=worker); t.start(); ready.wait()\n'
        'before = os.getpriority(os.PRIO_PROCESS, 0)\n'
        'after = lower_own_priority(10)\n'
        'done.set(); t.join()\n'
        'print(before, after, seen["worker"])\n')
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                         check=True, timeout=60)
    before, after, worker = map(int, out.stdout.split())
    assert after == worker == min(19, before + 10)


def test_the_set_up_lines_show_priorities_nice_and_the_loop(tmp_path):
    options = parse_options(['--output', str(tmp_path / 'a'), '--realtime-priority', '20'])
    nice = {'recorder': 10, 'trajectory': 10, 'controller': 0, 'simulator': 0, 'demo': 10}
    setup = setup_description(options, nice)
    assert setup['nice'] == nice
    assert (setup['realtime_priority'], setup['controller_realtime_priority']) == (20, 19)
    assert setup['controller_cpu_affinity'] == ''
    text = describe_setup(setup, parse_summary(GOOD_SUMMARY))
    lines = text.splitlines()
    assert lines[2].startswith('simulator SCHED_FIFO 20, busy wait 0 ms; overruns 0')
    assert lines[3] == ('loop      5750 steps: 5749 on time, 1 late, 1 missed; latency p50 / '
                        'p99 / max 120 / 410 / 2900 us; 0 under the command timeout')
    assert lines[4] == 'controller SCHED_FIFO 19'
    assert lines[5] == ('nice      recorder 10, trajectory 10, controller 0, simulator 0, '
                        'demo 10')
    # An older simulator: no loop line; lockstep: no priorities, the nice line still.
    assert 'loop ' not in describe_setup(setup, parse_summary(OLD_SUMMARY))
    lockstep = parse_options(['--output', str(tmp_path / 'b'), '--lockstep'])
    lines = describe_setup(setup_description(lockstep, dict.fromkeys(nice, 0)),
                                {}).splitlines()
    assert len(lines) == 3 and lines[2].startswith('nice      recorder 0,')


def test_numbers_in_the_line():
    assert format_number(0.0174) == '0.0174' and format_number(11.0) == '11'
    assert format_number(0.0) == '0' and format_number(2e-5) == '2.0e-05'
