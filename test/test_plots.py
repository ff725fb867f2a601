"""Figures of recorded runs: files written, PNGs with content, no pyplot state."""

import subprocess
import sys

import pytest
from robust_adaptive_control.analysis import plots
from robust_adaptive_control.analysis.bag_log import read_bag_log
from robust_adaptive_control.scenarios import run_scenario
from support.run_bags import failure_topics
from support.run_bags import write_run_bag

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
ARM_FIGURES = ('path', 'error', 'torques', 'estimates', 'passive', 'latency')
JOINT_FIGURES = ('angle', 'rate', 'input', 'gains', 'error', 'latency')


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    folder = tmp_path_factory.mktemp('plot_bags')
    failure = run_scenario('arm_failure_joint3')
    return {
        'arm': write_run_bag(folder / 'arm', run_scenario('arm_default', duration=1.0)),
        'pd': write_run_bag(folder / 'pd', run_scenario('arm_pd', duration=1.0)),
        'joint': write_run_bag(folder / 'joint', run_scenario('mrac_default', duration=2.0)),
        'bare': write_run_bag(folder / 'bare', run_scenario('arm_default', duration=0.3),
                              controller_state=False),
        'failure': write_run_bag(folder / 'failure', failure, extra=failure_topics(failure)),
    }


def _assert_png(path):
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC), path
    assert len(data) > 10_000, f'{path} is suspiciously small ({len(data)} B)'


def test_arm_figures(bags, tmp_path):
    written = plots.plot_bag(read_bag_log(bags['arm']), tmp_path, label='adaptive run')
    assert [p.name for p in written] == [f'adaptive_run_{n}.png' for n in ARM_FIGURES]
    for path in written:
        _assert_png(path)


def test_joint_figures(bags, tmp_path):
    written = plots.plot_bag(read_bag_log(bags['joint']), tmp_path)
    assert [p.name for p in written] == [f'joint_{n}.png' for n in JOINT_FIGURES]
    for path in written:
        _assert_png(path)


def test_figures_without_data_are_left_out(bags, tmp_path):
    # No controller/state: no estimates; the latency histogram comes from the commands.
    written = plots.plot_bag(read_bag_log(bags['bare']), tmp_path / 'new' / 'folder')
    names = [p.name for p in written]
    assert 'bare_estimates.png' not in names
    assert 'bare_latency.png' in names and 'bare_path.png' in names


def test_comparison_figures(bags, tmp_path):
    logs = [read_bag_log(bags['arm']), read_bag_log(bags['pd'])]
    written = plots.plot_comparison(logs, ['adaptive', 'pd'], tmp_path)
    assert [p.name for p in written] == ['compare_error.png', 'compare_torques.png']
    for path in written:
        _assert_png(path)
    with pytest.raises(ValueError, match='2 runs but 1 labels'):
        plots.plot_comparison(logs, ['adaptive'], tmp_path)


def test_nonsingular_radius_comes_from_the_nominal_map(bags):
    # Theory 1.5: 0.490 m from the nominal data of the default pattern.
    assert plots.nonsingular_radius(read_bag_log(bags['arm'])) == pytest.approx(0.49)
    assert plots.nonsingular_radius(read_bag_log(bags['joint'])) is None


def test_safe_name():
    assert plots.safe_name('adaptive / run 1') == 'adaptive_run_1'
    assert plots.safe_name('///') == 'bag'


def test_plotting_leaves_no_pyplot_state(bags, tmp_path):
    script = (
        'import sys\n'
        'from robust_adaptive_control.analysis.bag_log import read_bag_log\n'
        'from robust_adaptive_control.analysis.plots import plot_bag\n'
        f'plot_bag(read_bag_log({str(bags["bare"])!r}), {str(tmp_path)!r})\n'
        'assert "matplotlib.pyplot" not in sys.modules, "pyplot was imported"\n')
    result = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr


def _labels(ax):
    return [line.get_label() for line in ax.get_lines() if not line.get_label().startswith('_')]


def test_failure_bag_figures_mark_the_failure_and_the_switch(bags, tmp_path):
    log = read_bag_log(bags['failure'])
    fig = plots.arm_error_figure(log)
    norm_panel = fig.axes[1]
    labels = _labels(norm_panel)
    assert 'joint 3 fails, t = 2.500 s' in labels
    assert 'switch (effort), t = 2.550 s' in labels
    legend = [text.get_text() for text in norm_panel.get_legend().get_texts()]
    assert 'joint 3 fails, t = 2.500 s' in legend
    # Both panels get the lines, the components' panel unlabelled.
    assert [line.get_xdata()[0] for line in fig.axes[0].get_lines()][-2:] == pytest.approx(
        [2.5, 2.55])
    assert 'switch (effort), t = 2.550 s' in _labels(plots.torque_figure(log).axes[0])
    written = plots.plot_bag(log, tmp_path)
    assert [p.name for p in written] == [f'failure_{n}.png' for n in ARM_FIGURES
                                         if n != 'passive']  # fully actuated by design
    # A run without a failure has no such lines.
    assert not any('fails' in label for label in _labels(
        plots.arm_error_figure(read_bag_log(bags['arm'])).axes[1]))
