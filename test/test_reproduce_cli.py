"""Tests of the ``reproduce`` command: selection, outputs, exit status, and the full run."""

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest
from robust_adaptive_control.analysis import bands
from robust_adaptive_control.analysis import paper_figures
from robust_adaptive_control.analysis.metrics import ARM_KEYS
from robust_adaptive_control.analysis.metrics import MRAC_KEYS
from robust_adaptive_control.cli import reproduce
from robust_adaptive_control.scenarios import scenario_names

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
SUBSET = ['arm_default', 'mrac_slow_reference']
SUBSET_FIGURES = {reproduce.MAP_FIGURE, 'sl_fig2_snapshots.png', 'sl_fig3_tracking_error.png',
                  'arm_torques.png', 'arm_estimates.png'}
REPORTS = ('metrics.json', 'bands.json', 'bands.md', 'summary.json')


def png_ok(path: Path) -> bool:
    data = path.read_bytes()
    return data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_default_selection_is_every_spec_scenario_plus_the_fully_actuated_arm():
    assert set(reproduce.SPEC_SCENARIOS) <= set(scenario_names())
    assert len(reproduce.SPEC_SCENARIOS) == 24  # 3 + 10 mismatch + PD (arm), 10 joint
    default = reproduce.select_scenarios(None)
    assert set(default) == set(reproduce.PAPER_SCENARIOS)
    assert default == [name for name in scenario_names() if name in default]


def test_select_scenarios_names_patterns_and_order():
    assert reproduce.select_scenarios(['*']) == list(scenario_names())
    assert reproduce.select_scenarios(['mrac_sgn', 'arm_default']) == ['arm_default', 'mrac_sgn']
    arm_mismatch = reproduce.select_scenarios(['arm_mismatch_*_dist'])
    assert arm_mismatch == [n for n in scenario_names()
                            if n.startswith('arm_mismatch_') and n.endswith('_dist')]
    assert len(arm_mismatch) == 5
    assert reproduce.select_scenarios(['arm_default', 'arm_def*']) == ['arm_default']


def test_select_scenarios_rejects_unknown_names():
    with pytest.raises(ValueError, match="no scenario matches 'arm_nothing'"):
        reproduce.select_scenarios(['arm_default', 'arm_nothing'])


@pytest.mark.parametrize('argv, message', [
    (['--scenarios', 'no_such_run'], 'no scenario matches'),
    (['--jobs', '0'], '--jobs must be at least 1'),
])
def test_bad_arguments_exit_2(tmp_path, capsys, argv, message):
    assert reproduce.main(argv + ['--output', str(tmp_path / 'out')]) == reproduce.EXIT_USAGE
    assert message in capsys.readouterr().err
    assert not (tmp_path / 'out').exists()


@pytest.mark.slow
def test_subset_writes_figures_reports_and_json(tmp_path, capsys):
    out = tmp_path / 'rep'
    status = reproduce.main(['--output', str(out), '--scenarios', *SUBSET, '--json'])
    captured = capsys.readouterr()
    assert status == reproduce.EXIT_OK, captured.err
    printed = json.loads(captured.out)  # --json: stdout is exactly the metrics
    assert list(printed) == SUBSET
    assert set(ARM_KEYS) <= set(printed['arm_default'])
    assert set(MRAC_KEYS) <= set(printed['mrac_slow_reference'])
    assert set(bands.SUPPLEMENTARY_ARM_KEYS) <= set(printed['arm_default'])
    assert printed['arm_default']['initial_error'] == pytest.approx([0.05, -0.05])
    assert 'PASS: all' in captured.err
    for name in REPORTS:
        assert (out / name).is_file(), name
    assert json.loads((out / 'metrics.json').read_text()) == printed
    figures = {p.name for p in (out / reproduce.FIGURE_FOLDER).iterdir()}
    assert figures == SUBSET_FIGURES
    assert all(png_ok(out / reproduce.FIGURE_FOLDER / name) for name in figures)
    report = json.loads((out / 'bands.json').read_text())
    assert report['passed'] is True
    assert report['evaluated'] == len(bands.BANDS['arm_default']) + 1
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['scenarios'] == SUBSET
    assert summary['singularity_map']['nonsingular_radius'] == pytest.approx(0.49)
    assert summary['singularity_map']['circle_check']['ok'] is True
    assert set(summary['timing_s']) >= {'scenarios', 'figures', 'total', 'cpu', 'per_scenario'}
    assert '| arm_default | `settle_time_1cm` | <= 0.6 |' in (out / 'bands.md').read_text()


def test_no_figures_and_plain_report(tmp_path, capsys):
    out = tmp_path / 'rep'
    assert reproduce.main(['--output', str(out), '--scenarios', 'arm_default',
                           '--no-figures', '--jobs', '1']) == reproduce.EXIT_OK
    text = capsys.readouterr().out
    assert text.splitlines()[0].split()[:5] == ['scenario', 'quantity', 'band', 'value',
                                                'result']
    assert 'PASS: all' in text
    assert not (out / reproduce.FIGURE_FOLDER).exists()
    assert 'singularity_map' not in json.loads((out / 'summary.json').read_text())


def test_a_failing_band_exits_1_and_says_so(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(bands.BANDS, 'arm_default',
                        [('error_rms_after_2s', '<', 1e-9, 'test: impossible')])
    status = reproduce.main(['--output', str(tmp_path / 'rep'), '--scenarios', 'arm_default',
                             '--no-figures', '--jobs', '1'])
    text = capsys.readouterr().out
    assert status == reproduce.EXIT_BANDS_FAILED
    assert 'FAILED: 1 of 1 bands failed' in text
    assert 'arm_default: error_rms_after_2s' in text
    report = json.loads((tmp_path / 'rep' / 'bands.json').read_text())
    assert report['passed'] is False
    assert '**FAIL**' in (tmp_path / 'rep' / 'bands.md').read_text()


def test_unwritable_output_exits_3(tmp_path, capsys):
    blocker = tmp_path / 'file'
    blocker.write_text('not a folder')
    status = reproduce.main(['--output', str(blocker / 'rep'), '--scenarios', 'arm_default',
                             '--no-figures', '--jobs', '1'])
    assert status == reproduce.EXIT_OUTPUT
    assert 'cannot write to' in capsys.readouterr().err


def test_metrics_do_not_depend_on_the_number_of_jobs(tmp_path):
    names = ['arm_default', 'arm_disturbance', 'arm_pd']
    serial = reproduce.run_all(names, jobs=1)
    parallel = reproduce.run_all(names, jobs=2)
    assert list(serial) == list(parallel) == names
    for name in names:
        assert serial[name].metrics == parallel[name].metrics


def test_module_entry_point_prints_help():
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    done = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.reproduce',
                           '--help'], capture_output=True, text=True, env=env, timeout=60,
                          check=False)
    assert done.returncode == 0, done.stderr
    for option in ('--output', '--scenarios', '--no-figures', '--jobs', '--json'):
        assert option in done.stdout


@pytest.mark.slow
def test_full_reproduction_passes_every_band(tmp_path, capsys):
    """The key acceptance test: every scenario, every figure, every band of theory 5."""
    out = tmp_path / 'full'
    status = reproduce.main(['--output', str(out), '--jobs', '2'])
    captured = capsys.readouterr()
    report = json.loads((out / 'bands.json').read_text())
    failed = [r for r in report['results'] if not r['passed']]
    assert failed == [], failed
    assert status == reproduce.EXIT_OK, captured.out
    assert report['evaluated'] == len(bands.all_bands())
    metrics = json.loads((out / 'metrics.json').read_text())
    assert list(metrics) == reproduce.select_scenarios(None)
    assert set(metrics) == set(reproduce.PAPER_SCENARIOS)
    for name, values in metrics.items():
        keys = ARM_KEYS if name.startswith('arm_') else MRAC_KEYS
        assert set(keys) <= set(values), name
    expected = {reproduce.MAP_FIGURE} | {spec.name for spec in paper_figures.FIGURES}
    folder = out / reproduce.FIGURE_FOLDER
    assert {p.name for p in folder.iterdir()} == expected
    assert all(png_ok(folder / name) for name in expected)
