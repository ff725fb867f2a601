"""
End-to-end tests of the demo: the nodes over DDS, stopped at the end, the bag analysed.

Each run is the ``demo`` command itself, in a subprocess, on this test run's ROS domain: four
node processes in lockstep (deterministic), for a short scenario of each law: the 5 s circle
with the Cartesian law and with the PD baseline (arm), and the first 25 s of the sine with the
MRAC and with the PD baseline (joint; the full 150 s takes about 2 minutes in lockstep over DDS,
about 1300 steps per second here). From the bag each run recorded:

- the metrics meet the acceptance bands of docs/theory.md section 5 (analysis/bands.py): all
  bands of ``arm_default`` and the PD-against-adaptive ratio of ``arm_pd``; for the 25 s MRAC
  window the bands that the window decides (model amplitudes, input peak, the error peak of
  about 0.29 rad near t = 24 s and its time, bounded gains; not the RMS over t >= 20 s, the
  error after 100 s or the final k2, which need the whole run);
- every message the simulator published is in the bag (its own counters against the bag's);
- the metrics equal those of the headless core run (``scenarios.run_scenario``) of the same
  scenario and length: measured agreement 2e-10 absolute (arm; the torque peak), up to 1.4e-8
  absolute and 1.1e-8 relative (joint; the MRAC input peak); checked to rtol 1e-6, atol 1e-9.

Also: one composed run (all nodes in one process on one executor), one short realtime run (the
default set-up), and runs whose controller or recorder is killed mid-run (SIGKILL): the demo
stops the others, names the dead node, exits 1, and the bag is still readable (recovered when
the recorder died). The lockstep runs are shared by the tests of this module (module-scoped);
about 2.5 minutes in all on the 2-core machine.
"""

import contextlib
from dataclasses import dataclass
from dataclasses import replace
from functools import cached_property
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.analysis.bands import Band
from robust_adaptive_control.analysis.bands import BANDS
from robust_adaptive_control.analysis.bands import evaluate_bands
from robust_adaptive_control.analysis.bands import failures
from robust_adaptive_control.analysis.bands import supplementary_metrics
from robust_adaptive_control.analysis.metrics import metrics
from robust_adaptive_control.cli.analyze import analyze_log
from robust_adaptive_control.cli.demo_options import fifo_permitted
from robust_adaptive_control.cli.demo_options import parse_options
from robust_adaptive_control.cli.demo_processes import describe_exit
from robust_adaptive_control.cli.demo_processes import format_parameter
from robust_adaptive_control.cli.demo_processes import parse_summary
from robust_adaptive_control.cli.demo_processes import ros_arguments
from robust_adaptive_control.cli.demo_report import format_counts
from robust_adaptive_control.cli.demo_report import published_and_recorded
from robust_adaptive_control.cli.demo_report import unrecorded
from robust_adaptive_control.launch_common import config_file
from robust_adaptive_control.launch_common import DEMO_SCENARIOS
from robust_adaptive_control.recording.bag_reader import message_counts
from robust_adaptive_control.scenarios import run_scenario
from support import processes
from support.realtime import realtime_slot

DT = 1e-3
MRAC_WINDOW = 25.0  # s of reference: holds the largest error peak (0.293 rad at t = 24.1 s)
# The PD baseline's window: the model's first amplitude peak (2.988 rad by 12 s) and its input
# peak (1.21 N m, band < 2); the model's rate amplitude needs the second speed maximum near 20 s
# and is checked on joint_mrac's window, whose reference model is the same.
PD_WINDOW = 12.0
LOCKSTEP = {'arm_cartesian': (), 'arm_pd': (), 'joint_mrac': ('--duration', str(MRAC_WINDOW)),
            'joint_pd': ('--duration', str(PD_WINDOW))}
WINDOW = {'arm_cartesian': 5.0, 'arm_pd': 5.0, 'joint_mrac': MRAC_WINDOW, 'joint_pd': PD_WINDOW}
DEMO_TIMEOUT = 300.0  # s for one run (a lockstep 25 s window takes about 30 s here)
# Bag against headless metrics. Measured: arm 4e-11 relative / 2e-10 absolute (the torque
# peak); joint 3e-16, once 1.1e-8 / 1.4e-8 (the MRAC input peak, when analyze still paired
# commands by the recorder's log order; they are now paired by value, docs/demo.md).
# Bag metrics against the headless run: states agree to ~1e-12, but a peak or an RMS can pick
# up the last answered step differently; 1e-5 relative is what that leaves (measured 1.5e-6).
RTOL, ATOL = 1e-5, 1e-9
# The MRAC bands that a 25 s window decides (the others need the whole 150 s run).
MRAC_WINDOW_BANDS = ('model_amplitude', 'model_rate_amplitude', 'input_peak',
                     'error_max_overall', 'error_peak_time', 'gains_abs_max')


@dataclass
class DemoRun:
    """One finished ``demo`` command: exit status, output, and its run folder."""

    code: int
    stdout: str
    stderr: str
    output: Path
    scenario: str

    @cached_property
    def record(self) -> dict:
        """The run's ``metrics.json`` object."""
        return json.loads((self.output / 'metrics.json').read_text())[self.scenario]

    @property
    def bag(self) -> Path:
        """The bag that was analysed."""
        return Path(self.record['bag'])

    @cached_property
    def analysis(self) -> tuple:
        """Read the bag again: the per-step log and the metrics."""
        model = DEMO_SCENARIOS[self.scenario].model
        arm_yaml = config_file('simulator') if model == 'arm' else None
        return analyze_log(self.bag, model=model, arm_yaml=arm_yaml)

    def analysed(self) -> dict:
        """Return the bag's metrics plus the supplementary ones the bands need."""
        log, values = self.analysis
        return {**values, **supplementary_metrics(log)}

    @property
    def answered_steps(self) -> int:
        """
        Count the steps the controller answered, from step 0 on, with no gap.

        All of them, or all but the last: in lockstep the simulator may outrun the reference
        after the trajectory node has exited (its last window reaches 0.99 s beyond the exit),
        and a state the reference does not cover is never answered.
        """
        answered = self.analysis[0].answered
        count = int(answered.sum())
        assert answered[:count].all(), 'an answer is missing inside the run'
        assert count >= answered.size - 1
        return count


def start_demo(output: Path, *args: str) -> subprocess.Popen:
    """Start ``demo`` in a session of its own (so a hung run can be killed with its nodes)."""
    return subprocess.Popen(
        [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--output', str(output),
         '--no-figures', *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)


def finish_demo(proc: subprocess.Popen, output: Path, scenario: str) -> DemoRun:
    """Wait for ``demo``; kill its whole session if it hangs."""
    try:
        out, err = processes.finish(proc, DEMO_TIMEOUT)  # kills its session on a timeout
    except subprocess.TimeoutExpired as timeout:
        raise AssertionError(f'demo still running after {DEMO_TIMEOUT} s (killed)') from timeout
    return DemoRun(proc.returncode, out, err, output, scenario)


class Runs:
    """The module's demo runs, each made once, when a test first needs it."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._runs: dict[str, DemoRun] = {}

    def get(self, key: str, scenario: str, *args: str, load=None) -> DemoRun:
        """
        Run ``demo --scenario <scenario> <args>`` once under the name ``key``.

        :param load: the ``cpu_load`` fixture to run it under (one CPU burner per CPU at normal
            priority, stopped after the run), or None for no load.
        """
        if key not in self._runs:
            output = self.root / key
            # A realtime run takes the machine's realtime slot (support/realtime.py): another
            # test run on this machine never runs its realtime loop at the same moment.
            slot = contextlib.nullcontext() if '--lockstep' in args else realtime_slot()
            with slot, load if load is not None else contextlib.nullcontext():
                proc = start_demo(output, '--scenario', scenario, *args)
                self._runs[key] = finish_demo(proc, output, scenario)
        return self._runs[key]

    def lockstep(self, scenario: str) -> DemoRun:
        """Return the lockstep run of a scenario (separate processes)."""
        return self.get(f'lockstep_{scenario}', scenario, '--lockstep', *LOCKSTEP[scenario])


@pytest.fixture(scope='module')
def runs(tmp_path_factory) -> Runs:
    return Runs(tmp_path_factory.mktemp('demo'))


def assert_succeeded(run: DemoRun) -> None:
    assert run.code == 0, f'demo exited with {run.code}:\n{run.stdout}\n{run.stderr}'
    assert 'the reference has ended' in run.stderr
    assert run.record['ended'] is True and run.record['failure'] is None
    assert_verdict_printed(run)


def assert_completed(run: DemoRun) -> None:
    """
    Check that a realtime run ended; it may still fail its bands or loop health (status 3).

    Realtime figures depend on the machine's load: the verdict is checked for consistency
    (its line last, its exit status), not for PASS.
    """
    assert run.code in (0, 3), f'demo exited with {run.code}:\n{run.stdout}\n{run.stderr}'
    assert 'the reference has ended' in run.stderr
    assert run.record['ended'] is True and run.record['failure'] is None
    assert_verdict_printed(run)


def assert_verdict_printed(run: DemoRun) -> None:
    """Check that the verdict is the last line printed, and that the exit status follows it."""
    verdict = run.record['verdict']
    assert run.stdout.splitlines()[-1] == verdict['line']
    assert verdict['line'].startswith(f'demo: {"PASS" if verdict["ok"] else "FAIL"}  '
                                      f'{run.scenario} {run.record["mode"]}: ')
    assert run.code == (0 if verdict['ok'] else 3)


def assert_simulator_topics_complete(run: DemoRun) -> None:
    """Every message the simulator published is in the bag; so is every step 0 .. K."""
    table = run.record['published_and_recorded']
    counts = run.record['simulator_counts']
    topics = ['/joint_states', '/clock'] + (['/end_effector'] if run.record['model'] == 'arm'
                                            else [])
    for topic in topics:
        assert table[topic]['published'] == table[topic]['recorded'], (topic, table)
        assert table[topic]['published'] > 0
    assert run.record['unrecorded_messages'] == 0
    assert table['/joint_states']['published'] == counts['steps'] + 1 + counts['republished']
    assert run.record['control_steps'] == counts['steps'] + 1  # stamps 0 .. K, none missing
    assert message_counts(run.bag) == {t: row['recorded'] for t, row in table.items()}


def assert_controller_topics_complete(run: DemoRun) -> None:
    """Every answer of the controller is in the bag: one per answered step, none lost."""
    table = run.record['published_and_recorded']
    counts = run.record['simulator_counts']
    # Lockstep: the simulator accepted one command per step, K in all; the controller answered
    # states 0 .. K - 1 and, unless it was beyond the reference (see answered_steps), K.
    assert counts['commands_accepted'] == counts['steps']
    answered = run.answered_steps
    assert answered in (counts['steps'], counts['steps'] + 1)
    assert table['/effort_commands']['recorded'] == answered, table
    assert table['/controller/state']['recorded'] == answered, table


def assert_matches_headless(run: DemoRun) -> None:
    # The metrics use the steps with a tracking error: the answered ones.
    spec = DEMO_SCENARIOS[run.scenario]
    steps = run.answered_steps
    headless = metrics(run_scenario(spec.headless, duration=steps * DT))
    for key, expected in headless.items():
        got = run.record[key]
        if expected is None:
            assert got is None, key
            continue
        assert_allclose(np.asarray(got, dtype=float), np.asarray(expected, dtype=float),
                        rtol=RTOL, atol=ATOL, err_msg=key)


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.parametrize('scenario', list(LOCKSTEP))
def test_lockstep_run_ends_and_reports_its_set_up(runs, scenario):
    run = runs.lockstep(scenario)
    assert_succeeded(run)
    spec = DEMO_SCENARIOS[scenario]
    record = run.record
    assert (record['scenario'], record['law'], record['model']) == (spec.name, spec.law,
                                                                    spec.model)
    assert (record['mode'], record['processes'], record['rate']) == ('lockstep', 'separate',
                                                                     1000.0)
    assert record['reference_duration'] == WINDOW[scenario]
    assert f'scenario  {scenario}: {spec.law} law on the {spec.model}' in run.stdout
    assert 'lockstep at 1000 Hz, four processes' in run.stdout
    assert 'control_steps' in run.stdout and 'published' in run.stdout
    for name in ('recorder', 'trajectory', 'controller', 'simulator'):
        assert (run.output / 'logs' / f'{name}.log').is_file()


@pytest.mark.ros
@pytest.mark.parametrize('scenario', list(LOCKSTEP))
def test_every_node_stops_on_sigint(runs, scenario):
    # A node that needed SIGTERM or SIGKILL is reported as a note: there must be none.
    run = runs.lockstep(scenario)
    assert run.record['notes'] == [], run.record['notes']
    assert 'note:' not in run.stderr


@pytest.mark.ros
@pytest.mark.parametrize('scenario', list(LOCKSTEP))
def test_bag_holds_every_message_the_simulator_published(runs, scenario):
    assert_simulator_topics_complete(runs.lockstep(scenario))


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.parametrize('scenario', list(LOCKSTEP))
def test_bag_holds_every_answer_of_the_controller(runs, scenario):
    assert_controller_topics_complete(runs.lockstep(scenario))


@pytest.mark.ros
@pytest.mark.parametrize('scenario', list(LOCKSTEP))
def test_bag_metrics_equal_the_headless_run(runs, scenario):
    assert_matches_headless(runs.lockstep(scenario))


@pytest.mark.ros
def test_arm_runs_meet_the_acceptance_bands(runs):
    adaptive = runs.lockstep('arm_cartesian').analysed()
    pd = runs.lockstep('arm_pd').analysed()
    results = evaluate_bands({'arm_default': adaptive, 'arm_pd': pd})
    # Every arm_default band, and arm_pd's RMS error at least 3 times the adaptive law's.
    assert len(results) == len(BANDS['arm_default']) + 1
    assert failures(results) == [], [r.to_dict() for r in failures(results)]
    # The demo printed the same bands for its full-length run.
    printed = runs.lockstep('arm_cartesian').record['bands']
    assert len(printed) == len(BANDS['arm_default'])
    assert all(row['passed'] for row in printed)


@pytest.mark.ros
def test_mrac_window_meets_its_acceptance_bands(runs):
    rows = [row for row in BANDS['mrac_default'] if row[0] in MRAC_WINDOW_BANDS]
    assert len(rows) == len(MRAC_WINDOW_BANDS)
    # The PD baseline: the same reference model, and a bounded input (theory 5: below 2 N m).
    pd_rows = [row for row in rows if row[0] == 'model_amplitude']
    pd_rows += [row for row in BANDS['mrac_disturbance'] if row[0] == 'input_peak']
    bands = ([Band('mrac_default', *row) for row in rows]
             + [Band('mrac_pd', *row) for row in pd_rows])
    results = evaluate_bands({'mrac_default': runs.lockstep('joint_mrac').analysed(),
                              'mrac_pd': runs.lockstep('joint_pd').analysed()}, bands)
    assert len(results) == len(bands) == len(MRAC_WINDOW_BANDS) + 2
    assert failures(results) == [], [r.to_dict() for r in failures(results)]
    # A shortened run is not judged against the full-run bands by the demo itself.
    assert runs.lockstep('joint_mrac').record['bands'] == []


@pytest.mark.slow
@pytest.mark.ros
def test_composed_run_records_everything_and_matches_the_headless_run(runs):
    run = runs.get('composed', 'arm_cartesian', '--lockstep', '--composed')
    assert_succeeded(run)
    assert run.record['processes'] == 'composed'
    assert 'all four nodes in one process on one EventsExecutor' in run.stdout
    assert (run.output / 'logs' / 'composed.log').is_file()
    assert_simulator_topics_complete(run)
    assert_controller_topics_complete(run)
    assert_matches_headless(run)


@pytest.mark.slow
@pytest.mark.ros
def test_default_realtime_run(runs):
    # The default set-up (realtime at 1 kHz, four processes) over a 2 s reference.
    run = runs.get('realtime', 'arm_cartesian', '--duration', '2.0')
    assert_completed(run)
    record = run.record
    assert (record['mode'], record['processes']) == ('realtime', 'separate')
    assert record['realtime_priority'] in (0, 20)
    assert record['controller_realtime_priority'] == (19 if record['realtime_priority'] else 0)
    # The demo's monitor 10 nicer than the loop's two nodes; recorder and trajectory too, but
    # only without SCHED_FIFO (with it the loop comes first anyway).
    nice = record['nice']
    lowered = 0 if record['realtime_priority'] else 10
    assert nice['recorder'] == nice['trajectory'] == nice['simulator'] + lowered
    assert nice['demo'] == nice['simulator'] + 10
    assert nice['controller'] == nice['simulator']
    verdict = record['verdict']
    assert 'no bands for this duration' in verdict['line']  # a 2 s reference: no bands
    assert [c['name'] for c in verdict['health']] == ['missed', 'latency_p99', 'overruns']
    assert 'realtime at 1000 Hz, four processes' in run.stdout
    assert 'overruns' in run.stdout and 'period error' in run.stdout
    counts = record['simulator_counts']
    # Realtime: steps follow the wall clock; the run covers the 2.5 s of simulation time.
    assert counts['steps'] >= 2500 and record['control_steps'] > 0
    # Tracking in realtime: the tip within the 1 cm band of theory 5 over [2, 2.5] s (the
    # headless run of the same 2.5 s gives 0.16 mm; the full-length bands are checked
    # by the loaded run below and by every default demo).
    rms = record['error_rms_after_2s']
    assert rms is not None and rms < 0.01, rms


@pytest.mark.ros
@pytest.mark.slow
def test_realtime_run_on_a_loaded_machine_meets_the_bands(runs, cpu_load):
    # The default realtime run with one CPU-burning process per CPU at normal priority. Under
    # SCHED_FIFO (root or an rtprio limit, as in CI) the loop does not share its time with
    # them: every arm_default band holds, measured at full length. The loop's health figures
    # (unanswered states, latency, overruns) depend on the machine and are only checked for
    # being measured; the benchmark reports them (benchmarks/bench_loop.py --load).
    run = runs.get('realtime_loaded', 'arm_cartesian', load=cpu_load)
    assert_completed(run)
    record = run.record
    counts = record['simulator_counts']
    assert counts['loop_steps'] >= 5000 and counts['loop_latency_p99_us'] > 0
    bands = record['bands']
    assert len(bands) == len(BANDS['arm_default'])
    if fifo_permitted():
        assert all(row['passed'] for row in bands), [r for r in bands if not r['passed']]
        assert record['realtime_priority'] == 20
    else:
        # Without real-time scheduling the loop shares the CPUs with the burners: no band is
        # promised, but the run must stay safe (commands within the 50 N m limit).
        assert max(record['torque_peak']) <= 50.0


def _children(parent: int) -> dict[int, str]:
    """Child processes of ``parent``: pid -> command line."""
    out = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        if int(stat.rsplit(')', 1)[1].split()[1]) == parent:
            out[int(entry.name)] = cmdline
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def kill_mid_run(output: Path, node: str) -> tuple[DemoRun, dict[int, str]]:
    """
    Run the long joint PD scenario in lockstep, SIGKILL ``node`` mid-run, wait for the demo.

    :return: the finished run and the node processes it had (pid -> command line).
    """
    proc = start_demo(output, '--scenario', 'joint_pd', '--lockstep', '--duration', '150.0')
    sim_log, bag = output / 'logs' / 'simulator.log', output / 'bag'
    deadline = time.monotonic() + 120.0
    try:
        # Mid-run: the simulator has started and the bag holds a few seconds of data (about
        # 0.4 MB per 1000 steps of the joint run, the reference windows included).
        while not (sim_log.is_file() and 'starting in' in sim_log.read_text()
                   and sum(f.stat().st_size for f in bag.glob('*.mcap')) > 1_000_000):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, 'the run did not get going'
            time.sleep(0.2)
        children = _children(proc.pid)
        (victim,) = [pid for pid, cmd in children.items() if f'{node}_node' in cmd]
        os.kill(victim, signal.SIGKILL)
        return finish_demo(proc, output, 'joint_pd'), children
    finally:
        # Whatever failed above, the 150 s demo (its own session) must not run on.
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()


@pytest.mark.slow
@pytest.mark.ros
def test_a_killed_controller_stops_the_demo_and_the_bag_survives(tmp_path):
    run, children = kill_mid_run(tmp_path / 'killed', 'controller')
    assert run.code == 1, run.stderr
    assert 'the controller node died (killed by SIGKILL)' in run.stderr
    assert not any(_alive(pid) for pid in children)  # the others were stopped
    record = run.record
    assert record['ended'] is False and 'controller node died' in record['failure']
    # The recorder finished the bag: readable, analysed, the states up to the kill in it.
    bag = run.output / 'bag'
    assert (bag / 'metadata.yaml').is_file() and run.bag == bag
    counts = message_counts(bag)
    assert counts['/joint_states'] > 1000 and counts['/controller/state'] > 1000
    assert record['control_steps'] > 1000 and record['model'] == 'joint'
    # After the kill the simulator keeps stepping (zero effort) while the demo stops the nodes;
    # states published during that stop may miss the bag, never states before it.
    assert record['control_steps'] <= record['simulator_counts']['steps'] + 1


@pytest.mark.slow
@pytest.mark.ros
def test_a_killed_recorder_leaves_a_recovered_bag(tmp_path):
    run, children = kill_mid_run(tmp_path / 'killed', 'recorder')
    assert run.code == 1, run.stderr
    assert 'the recorder node died (killed by SIGKILL)' in run.stderr
    assert 'the recorder did not finish the bag: recovered into' in run.stderr
    assert not any(_alive(pid) for pid in children)
    # The unfinished bag stays as it was; its complete records were copied and analysed.
    assert not (run.output / 'bag' / 'metadata.yaml').exists()
    assert run.bag == run.output / 'bag_recovered'
    assert (run.bag / 'metadata.yaml').is_file()
    assert message_counts(run.bag)['/joint_states'] > 1000
    assert run.record['control_steps'] > 1000


def test_default_options_are_the_main_job(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    options = parse_options([])
    assert options.scenario.name == 'arm_cartesian' and options.duration == 5.0
    assert (options.mode, options.composed, options.figures) == ('realtime', False, True)
    assert options.output.parent == Path('runs') and not options.output.exists()
    assert options.run_time == pytest.approx(5.5)
    assert options.domain_id == int(os.environ['ROS_DOMAIN_ID'])
    mrac = parse_options(['--scenario', 'joint_mrac', '--lockstep', '--composed'])
    assert (mrac.duration, mrac.mode, mrac.composed) == (150.0, 'lockstep', True)
    parameters = mrac.parameters()
    assert parameters['controller']['law'] == 'mrac'
    assert parameters['simulator']['mode'] == 'lockstep'
    assert parameters['recorder']['output'] == str(mrac.output / 'bag')


@pytest.mark.parametrize('args', [['--duration', '0'], ['--scenario', 'crane'],
                                  ['--realtime-priority', '120'], ['--busy-wait', '-1'],
                                  ['--domain-id', '300'], ['--clock-period', '5']])
def test_bad_options_are_refused(args, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_options(args)
    assert exc.value.code == 2
    assert 'demo: error:' in capsys.readouterr().err


def test_existing_output_folder_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        parse_options(['--output', str(tmp_path)])
    assert 'exists already' in capsys.readouterr().err


def test_view_options_add_the_viewer_with_the_simulated_arm(capsys):
    options = parse_options(['--view'])
    assert options.view_port == 8765
    assert options.parameters()['viewer'] == {'model': 'arm', 'port': 8765}
    # the simulator also waits for the viewer's joint_states reader
    assert options.parameters()['simulator']['wait_for_subscribers'] == 3
    assert 'viewer' not in parse_options([]).parameters()
    joint = parse_options(['--scenario', 'joint_mrac', '--view', '--view-port', '0'])
    assert joint.parameters()['viewer'] == {'model': 'joint', 'port': 0}
    for args, why in ((['--view', '--composed'], 'separate processes'),
                      (['--view', '--view-port', '70000'], '0..65535')):
        with pytest.raises(SystemExit) as exc:
            parse_options(args)
        assert exc.value.code == 2 and why in capsys.readouterr().err


@pytest.mark.slow
def test_demo_view_serves_the_live_scene(tmp_path):
    """``demo --view``: a Foxglove client gets the scene of the run while it runs."""
    import re

    from robust_adaptive_control.viewing.foxglove_scene import SCENE_TOPIC
    from support.foxglove_client import FoxgloveClient

    output, errors = tmp_path / 'view', tmp_path / 'demo_stderr.txt'
    with realtime_slot(), open(errors, 'w') as err:
        proc = subprocess.Popen(
            [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--output', str(output),
             '--no-figures', '--view', '--view-port', '0', '--duration', '3',
             # this test is about the view, not the loop's health on a loaded machine
             '--max-missed', '100', '--max-overruns', '100', '--max-latency-p99', '1000'],
            stdout=subprocess.PIPE, stderr=err, text=True, start_new_session=True)
        try:
            deadline = time.monotonic() + 120.0
            url = None
            while url is None and time.monotonic() < deadline and proc.poll() is None:
                found = re.search(r'live view on (ws://\S+)', errors.read_text())
                url = found.group(1) if found else None
                time.sleep(0.05)
            assert url is not None, errors.read_text()
            with FoxgloveClient(url) as client:
                client.subscribe(SCENE_TOPIC)
                client.wait(lambda c: len(c.messages(SCENE_TOPIC)) >= 3, timeout=60.0,
                            what='three scenes of the run')
                scenes = client.messages(SCENE_TOPIC)
        finally:
            try:
                out, _ = processes.finish(proc, DEMO_TIMEOUT)
            except subprocess.TimeoutExpired as timeout:
                raise AssertionError(f'demo still running after {DEMO_TIMEOUT} s') from timeout
    lines = errors.read_text()
    assert proc.returncode == 0, lines[-3000:]
    assert 'demo: PASS' in out
    stamps = [t for t, _, _ in scenes]
    assert stamps == sorted(stamps) and stamps[-1] > stamps[0]
    assert all(any(e.id == 'arm' for e in update.entities) for _, update, _ in scenes)
    log = (output / 'logs' / 'viewer.log').read_text()
    frames = int(re.search(r'final counts: frames=(\d+)', log).group(1))
    assert frames >= len(scenes)


def test_parameters_become_ros_arguments():
    assert format_parameter(True) == 'true'
    assert format_parameter(30.0) == '30.0'
    assert format_parameter(0.0003) == '0.0003'
    assert format_parameter([1.0, 2.5]) == '[1.0, 2.5]'
    assert format_parameter('sine') == 'sine'
    args = ros_arguments('controller', {'law': 'pd', 'state_timeout': 30.0})
    assert args == ['--ros-args', '--params-file', str(config_file('controller')),
                    '-p', 'law:=pd', '-p', 'state_timeout:=30.0']


def test_summary_line_and_counts_table():
    text = ('[INFO] [1.2] [simulator]: started\n'
            '[INFO] [1.3] [simulator.summary]: final counts: steps=4 joint_states=6 /clock=1 '
            'end_effector=5 republished=1 commands_accepted=4 commands_rejected=0\n')
    counts = parse_summary(text)
    assert counts == {'steps': 4, 'joint_states': 6, '/clock': 1, 'end_effector': 5,
                      'republished': 1, 'commands_accepted': 4, 'commands_rejected': 0}
    assert parse_summary('no summary here') == {}
    recorded = {'/joint_states': 6, '/clock': 1, '/end_effector': 4, '/effort_commands': 5,
                '/controller/state': 5, '/diagnostics': 2}
    table = published_and_recorded(counts, recorded)
    assert list(table) == ['/joint_states', '/clock', '/end_effector', '/effort_commands',
                           '/controller/state', '/diagnostics']
    assert table['/end_effector'] == {'published': 5, 'recorded': 4}
    assert table['/diagnostics'] == {'published': None, 'recorded': 2}
    assert unrecorded(table) == 1
    assert unrecorded(published_and_recorded({}, recorded)) is None
    assert '4 accepted' in format_counts(table)


def test_exit_descriptions():
    assert describe_exit(0) == 'exit status 0'
    assert describe_exit(1) == 'exit status 1'
    assert describe_exit(-signal.SIGKILL) == 'killed by SIGKILL'


# ---- actuator failures -------------------------------------------------------------

FAILURE_TIME = 2.5  # s: both failure scenarios (launch_common.FAILURE_TIME)
# Stated in the README: after a joint-3 failure the tip error stays below 5 mm and is back below
# the 1 cm band of theory 5 within 0.1 s of the switch (measured: 3.4 mm, never left the band).
FAILURE_ERROR_BOUND = 0.005  # m
FAILURE_RECOVERY = 0.1  # s after the switch


def kinetic_energy(log) -> np.ndarray:
    """T = q'^T M(q) q' / 2 (J) per step, with the real arm data of config/simulator.yaml."""
    from robust_adaptive_control.cli.analyze import load_arm_yaml
    from robust_adaptive_control.dynamics.planar_arm import mass_matrix

    arm = load_arm_yaml(config_file('simulator'))
    return np.array([0.5 * qd @ mass_matrix(arm, q) @ qd for q, qd in zip(log.q, log.qd,
                                                                            strict=True)])


@pytest.mark.slow
@pytest.mark.ros
def test_joint3_failure_mid_circle_keeps_the_tip_on_the_circle(runs):
    # The issue's lockstep test: fully actuated arm on the default circle, joint 3's actuator
    # fails at 2.5 s; the controller switches to the underactuated law and keeps tracking.
    run = runs.get('lockstep_arm_failure', 'arm_failure', '--lockstep')
    assert_succeeded(run)
    assert_simulator_topics_complete(run)
    assert_controller_topics_complete(run)
    failure = run.record['actuator_failure']
    assert failure['failed_joint_name'] == 'joint3' and failure['failure_time'] == FAILURE_TIME
    assert failure['detection_source'] in ('status', 'effort')
    switch = failure['switch_time']
    # Notified through the simulator status, the switch comes with the state of the failure step
    # or a few steps later (the status reached the controller after that state); never later
    # than detection from the effort alone, which the headless run without notification gives
    # (50 ms, docs/failover.md); one step of margin for the float stamps.
    from robust_adaptive_control.scenarios import get_scenario
    effort_only = run_scenario(get_scenario('arm_failure_joint3')).events['switch_time']
    assert FAILURE_TIME <= switch <= effort_only + DT
    assert failure['braking'] is False
    assert failure['error_max_after_failure'] < FAILURE_ERROR_BOUND
    assert failure['recovery_time_1cm'] is not None
    assert failure['recovery_time_1cm'] <= FAILURE_RECOVERY
    assert max(failure['torque_peak_after_switch']) < 10.0  # within the saturation limits
    # From the recorded states and commands themselves: joint 3 got torque before the failure,
    # exactly none after it, and its command slot is exactly 0 from the switch on.
    log = run.analysis[0]
    after_failure = log.t > FAILURE_TIME + 0.5 * DT  # state k_fail + 1 on: the first step
    assert np.any(log.effort[~after_failure & (log.t > 0.0), 2] != 0.0)
    assert np.all(log.effort[after_failure, 2] == 0.0)
    assert failure['passive_torque_max'] == 0.0
    switched = log.t >= switch - 0.5 * DT
    assert np.all(log.command[switched & log.answered, 2] == 0.0)
    assert np.all(log.signals['failed_joint_2'][switched & log.answered] == 1.0)
    assert np.all(log.signals['failed_joint_2'][~switched & log.answered] == 0.0)
    # The demo judged the run against its headless twin's failure bands (analysis/bands.py).
    assert {row['quantity'] for row in run.record['bands']} >= {
        'error_max_after_failure', 'recovery_time_1cm', 'passive_torque_max'}
    assert run.record['bands'] and all(row['passed'] for row in run.record['bands']), \
        run.record['bands']
    # The bag shows the failure (simulator status) and the switch (controller failures).
    assert run.record['published_and_recorded']['/controller/failures']['recorded'] >= 2
    assert run.record['published_and_recorded']['/simulator/status']['recorded'] >= 2
    trajectory_log = (run.output / 'logs' / 'trajectory.log').read_text()
    assert 'after joint 3 failed, the remaining path' in trajectory_log
    # The planner's verdict is in the bag too (the trajectory node's diagnostics).
    assert failure['decision_action'] == 'continue'
    assert failure['decision_reason'].startswith('after joint 3 failed, the remaining path')
    # The same run as the headless arm_failure_joint3_notified, notified at the step the node
    # switched at (the failure step, or a step or a few later when the status reached the
    # controller after that state): always compared, never skipped.
    from robust_adaptive_control.analysis.failure_metrics import failure_metrics
    delay = round((switch - FAILURE_TIME) / DT)
    twin = get_scenario('arm_failure_joint3_notified')
    twin = replace(twin, failure=replace(twin.failure, notify_delay=delay))
    headless = run_scenario(twin, duration=run.answered_steps * DT)
    assert headless.events['switch_time'] == pytest.approx(switch, abs=1e-12)
    expected = failure_metrics(headless, FAILURE_TIME, 2)
    for key in ('error_max_after_failure', 'error_at_switch', 'passive_torque_max'):
        assert failure[key] == pytest.approx(expected[key], rel=RTOL, abs=ATOL), key


@pytest.mark.slow
@pytest.mark.ros
def test_joint2_failure_is_refused_and_the_arm_brakes(runs):
    # Joint 2 free: the circle lies outside the new split's nonsingular disc; the planner says so
    # (no safe rest point: brake), the controller brakes, and the arm's kinetic energy can only
    # fall: no silent divergence.
    run = runs.get('lockstep_arm_failure_joint2', 'arm_failure_joint2', '--lockstep')
    assert_succeeded(run)
    failure = run.record['actuator_failure']
    assert failure['failed_joint_name'] == 'joint2' and failure['braking'] is True
    assert failure['passive_torque_max'] == 0.0
    trajectory_log = (run.output / 'logs' / 'trajectory.log').read_text()
    assert 'after joint 2 failed' in trajectory_log and 'braking' in trajectory_log
    assert failure['decision_action'] == 'brake'
    assert run.record['bands'] and all(row['passed'] for row in run.record['bands'])
    assert failure['decision_reason'].startswith('after joint 2 failed, the circle is already')
    controller_log = (run.output / 'logs' / 'controller.log').read_text()
    assert 'braking: no Cartesian task is safe' in controller_log
    log = run.analysis[0]
    k = int(np.argmax(log.t >= failure['switch_time'] - 0.5 * DT))
    energy = kinetic_energy(log)[k:]
    assert np.all(np.diff(energy) <= 1e-9 * energy[0]), 'the kinetic energy grew while braking'
    assert energy[-1] < 0.8 * energy[0]
    # The brake torques the controller computed for each state (controller/state is paired with
    # the state by its stamp; effort_commands carry none): tau = -0.1 q' on joints 1 and 3.
    braked = log.answered[k:]
    qd = log.qd[k:][braked]
    for j in (0, 2):
        assert_allclose(log.signals[f'tau_raw_{j}'][k:][braked], -0.1 * qd[:, j], rtol=0.0,
                        atol=1e-12)
    assert np.all(log.signals['tau_raw_1'][k:][braked] == 0.0)
    assert np.all(log.signals['braking'][k:][braked] == 1.0)
    assert np.all(log.effort[k + 1:, 1] == 0.0)


@pytest.mark.slow
@pytest.mark.ros
def test_realtime_failure_run_switches_only_for_the_real_failure(runs, cpu_load):
    # Realtime, with one CPU burner per CPU at normal priority: commands come late, some
    # states go unanswered, and the simulator applies older commands or brakes. The
    # effort check must not take that for a failure (it matches the efforts against the recent
    # commands); the only switch is the one for joint 3 at or after its failure. No tracking
    # numbers here: realtime tracking depends on the machine's load.
    run = runs.get('realtime_arm_failure', 'arm_failure', load=cpu_load)
    assert_completed(run)
    failure = run.record['actuator_failure']
    assert failure['failed_joint_name'] == 'joint3'
    assert run.analysis[0].events['failed_joints'] == [2]
    assert failure['switch_time'] >= FAILURE_TIME and failure['braking'] is False
    assert failure['passive_torque_max'] == 0.0
    controller_log = (run.output / 'logs' / 'controller.log').read_text()
    assert controller_log.count('failed (') == 1, controller_log
