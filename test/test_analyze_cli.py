"""
The ``analyze`` command line: JSON equal to the headless metrics, tables, figures, bad inputs.

``main(argv)`` runs in-process (return code, captured stdout/stderr); one run goes through a
subprocess to be sure a bad bag gives one line and no traceback.
"""

import json
import shutil
import subprocess
import sys

import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.serialization import serialize_message
from robust_adaptive_control.analysis import metrics
from robust_adaptive_control.analysis.bag_log import REAL_SOURCE
from robust_adaptive_control.analysis.loop_stats import STAT_KEYS
from robust_adaptive_control.cli import analyze
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.scenarios import run_scenario
from std_msgs.msg import Float64MultiArray
from support.run_bags import failure_topics
from support.run_bags import simulator_status
from support.run_bags import STATUS_TYPE
from support.run_bags import write_run_bag

LOOSE = ('det_min', 'det_min_nominal', 'mismatch_max')  # recomputed from q: round-off only


@pytest.fixture(scope='module')
def runs():
    return {'arm_default': run_scenario('arm_default'),
            'arm_short': run_scenario('arm_default', duration=1.0),
            'arm_pd': run_scenario('arm_pd', duration=1.0),
            'mrac': run_scenario('mrac_default', duration=3.0)}


@pytest.fixture(scope='module')
def bags(runs, tmp_path_factory):
    folder = tmp_path_factory.mktemp('cli_bags')
    return {name: write_run_bag(folder / name, run) for name, run in runs.items()}


def _run_json(capsys, *argv):
    assert analyze.main(['--json', *map(str, argv)]) == 0
    return json.loads(capsys.readouterr().out)


def _assert_same(got, expected):
    for key, value in expected.items():
        if value is None:
            assert got[key] is None, key
        else:
            tol = 1e-12 if key in LOOSE else 0.0
            assert_allclose(got[key], value, rtol=tol, atol=tol, err_msg=key)


def test_json_of_an_arm_bag_equals_the_headless_metrics(capsys, bags, runs):
    out = _run_json(capsys, bags['arm_default'])
    assert list(out) == ['arm_default']
    got = out['arm_default']
    _assert_same(got, metrics.metrics(runs['arm_default']))
    assert set(STAT_KEYS) <= set(got)
    assert got['model'] == 'arm' and got['det_source'] == REAL_SOURCE
    assert 'actuator_failure' not in got  # no failure recorded: no section, output as before
    assert got == analyze.analyze_bag(bags['arm_default'])


def test_json_of_a_joint_bag_equals_the_headless_metrics(capsys, bags, runs):
    run = runs['mrac']
    got = _run_json(capsys, bags['mrac'], '--after', '1.5')['mrac']
    _assert_same(got, metrics.metrics(run))
    e = np.abs(run.signals['e'])
    assert got['error_rms_after_1.5s'] == metrics.rms_after(run.t, e, 1.5)
    assert got['error_max_after_1.5s'] == metrics.max_after(run.t, e, 1.5)
    assert 'error_rms_after_20s' in got  # the theory 3.1 keys stay, None for a 3 s run
    assert 'det_min' not in got


@pytest.mark.slow
def test_table_compares_bags_side_by_side_and_plots(capsys, bags, tmp_path):
    code = analyze.main([str(bags['arm_short']), str(bags['arm_pd']), '--labels', 'adaptive',
                         'pd', '--plot', str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 0
    lines = captured.out.splitlines()
    assert lines[0].split() == ['metric', 'unit', 'adaptive', 'pd']
    rows = {line.split()[0]: line for line in lines[2:] if line.strip()}
    for key in ('error_rms_after_2s', 'settle_time_1cm', 'torque_peak', 'saturation_share',
                'theta_hat_final', 'passive_angle_range', 'det_min', *STAT_KEYS):
        assert key in rows, key
    assert rows['latency_p50'].split()[1] == 'ms'
    assert 'det_min from the recorded q with the default real data' in captured.out
    assert 'latency = log time' in captured.out
    names = sorted(p.name for p in tmp_path.iterdir())
    assert 'compare_error.png' in names and 'compare_torques.png' in names
    assert 'adaptive_path.png' in names and 'pd_torques.png' in names
    assert 'pd_estimates.png' not in names  # the PD law has no estimates
    assert 'wrote 13 figures' in captured.err  # 6 + 5 + 2 comparisons


def test_json_keys_follow_the_labels(capsys, bags):
    out = _run_json(capsys, bags['arm_pd'], bags['mrac'], '--labels', 'pd', 'joint')
    assert list(out) == ['pd', 'joint']
    assert out['pd']['model'] == 'arm' and out['joint']['model'] == 'joint'


def test_arm_yaml_and_nominal_pattern(capsys, bags, tmp_path):
    base = _run_json(capsys, bags['arm_pd'])['arm_pd']
    heavy = tmp_path / 'arm.yaml'
    heavy.write_text('/**:\n  ros__parameters:\n    arm.masses: [2.0, 1.6, 1.0]\n'
                     '    arm.passive_joints: [3]\n')
    got = _run_json(capsys, bags['arm_pd'], '--arm-yaml', heavy, '--nominal-pattern', 'exact')
    got = got['arm_pd']
    assert got['det_source'] == f'arm data of {heavy}'
    assert got['det_nominal_source'] == "nominal pattern 'exact'"
    # Doubling every mass (inertias kept) changes D_a, so det_min moves; nominal = real data.
    assert got['det_min'] != pytest.approx(base['det_min'])
    assert got['mismatch_max'] == pytest.approx(0.0, abs=1e-12)
    arm = analyze.load_arm_yaml(heavy)
    assert arm.masses == (2.0, 1.6, 1.0) and arm.passive == (False, False, True)


def test_simulator_config_gives_the_default_arm():
    from pathlib import Path

    from robust_adaptive_control.dynamics.planar_arm import default_arm

    config = Path(__file__).resolve().parents[1] / 'config' / 'simulator.yaml'
    assert analyze.load_arm_yaml(config) == default_arm()


def _bad_bags(tmp_path, good):
    missing = tmp_path / 'no_such_bag'
    not_mcap = tmp_path / 'notes.mcap'
    not_mcap.write_bytes(b'these are not the bytes of an MCAP file\n' * 10)
    truncated = tmp_path / 'truncated.mcap'
    data = (good / f'{good.name}_0.mcap').read_bytes()
    truncated.write_bytes(data[:len(data) // 2])
    with BagWriter(tmp_path / 'no_states') as writer:
        writer.add_topic('/effort_commands', 'std_msgs/msg/Float64MultiArray')
        writer.write('/effort_commands', serialize_message(Float64MultiArray(data=[0.0])), 1)
    with BagWriter(tmp_path / 'empty') as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    return {'does not exist': missing, 'not an MCAP file': not_mcap,
            'recover_bag': truncated, 'no joint_states topic': tmp_path / 'no_states',
            'empty': tmp_path / 'empty'}


def test_bad_inputs_give_one_clear_line_and_exit_1(capsys, bags, tmp_path):
    for expected, bag in _bad_bags(tmp_path, bags['arm_pd']).items():
        assert analyze.main([str(bag)]) == 1, bag
        captured = capsys.readouterr()
        assert captured.out == ''
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('analyze: error: '), captured.err
        assert expected in lines[0]


def test_bad_options_are_refused(capsys, bags):
    assert analyze.main([str(bags['arm_pd']), '--model', 'joint']) == 1
    assert 'the joint model needs one joint' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        analyze.main([str(bags['arm_pd']), '--labels', 'a', 'b'])
    assert exit_info.value.code == 2
    assert '--labels needs one label per bag' in capsys.readouterr().err
    assert analyze.main([str(bags['arm_pd']), '--arm-yaml', '/nonexistent/arm.yaml']) == 1
    assert 'cannot read the arm YAML' in capsys.readouterr().err


def test_subprocess_prints_no_traceback(bags, tmp_path):
    truncated = _bad_bags(tmp_path, bags['arm_pd'])['recover_bag']
    result = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.analyze',
                             str(truncated)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert 'Traceback' not in result.stderr
    assert result.stderr.count('\n') == 1 and 'recover_bag' in result.stderr
    # A good bag through the real entry point: JSON on stdout, and no ROS module loaded.
    copy = tmp_path / 'copy'
    shutil.copytree(bags['arm_pd'], copy)
    script = (
        'import sys\n'
        'from robust_adaptive_control.cli.analyze import main\n'
        f'code = main(["--json", {str(copy)!r}])\n'
        'ros = [m for m in sys.modules if m.split(".")[0] in ("rclpy", "sensor_msgs", '
        '"std_msgs", "trajectory_msgs", "geometry_msgs", "builtin_interfaces")]\n'
        'assert not ros, ros\n'
        'sys.exit(code)\n')
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)['copy']['model'] == 'arm'


# ---------------------------------------------------------------- actuator failure


@pytest.fixture(scope='module')
def failure_run():
    return run_scenario('arm_failure_joint3')


@pytest.fixture(scope='module')
def failure_bags(failure_run, tmp_path_factory):
    folder = tmp_path_factory.mktemp('failure_bags')
    odd = failure_topics(failure_run, failure_times='joint3=abc')
    return {'failure': write_run_bag(folder / 'failure', failure_run,
                                     extra=failure_topics(failure_run)),
            'odd_status': write_run_bag(folder / 'odd_status', failure_run, extra=odd)}


def test_failure_section_in_json_and_table(capsys, failure_bags, bags):
    from robust_adaptive_control.analysis.failure_events import SECTION_KEYS

    got = _run_json(capsys, failure_bags['failure'])['failure']
    section = got['actuator_failure']
    assert list(section) == list(SECTION_KEYS)
    assert section['failure_time'] == 2.5 and section['failed_joint'] == 2
    assert section['switch_time'] == pytest.approx(2.55, abs=1e-12)
    assert section['detection_delay'] == pytest.approx(0.05, abs=1e-12)
    assert section['detection_source'] == 'effort' and section['braking'] is False
    assert section['passive_torque_max'] == 0.0
    assert section['error_rms_before_failure'] < section['error_rms_after_switch'] < 2e-3
    assert analyze.main([str(failure_bags['failure']), str(bags['arm_short'])]) == 0
    captured = capsys.readouterr()
    assert captured.err == ''
    rows = {line.split()[0]: line.split() for line in captured.out.splitlines()[2:]
            if line.strip()}
    assert rows['actuator_failure.switch_time'][1:3] == ['s', '2.55']
    assert rows['actuator_failure.failure_time'][1:3] == ['s', '2.5']
    assert rows['actuator_failure.error_max_after_failure'][1] == 'm'
    assert rows['actuator_failure.passive_torque_max'][1:4] == ['N', 'm', '0']
    assert rows['actuator_failure.detection_source'][1:] == ['effort']  # blank for the run without
    assert 'actuator_failure' not in rows


def test_malformed_failure_status_warns_and_still_analyses(failure_bags, tmp_path, capsys):
    result = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.analyze',
                             '--json', str(failure_bags['odd_status'])],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'Traceback' not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert lines and all(line.startswith('analyze: warning: ') for line in lines)
    assert any("failure_times entry 'joint3=abc'" in line for line in lines)
    section = json.loads(result.stdout)['odd_status']['actuator_failure']
    assert section['failure_time'] == 2.5  # the message's sim_time
    # A status message whose bytes end early: one error line, exit 1.
    bag = write_run_bag(tmp_path / 'cut_status', run_scenario('arm_default', duration=0.1),
                        extra={'simulator/status': (
                            STATUS_TYPE,
                            [(5, serialize_message(simulator_status(5, 1e-3))[:30])])})
    assert analyze.main([str(bag)]) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('analyze: error: ')
    assert '/simulator/status message is malformed' in lines[0]
