"""Tests of the paper-figure module: geometry helpers, the run view, and every figure file."""

from math import pi
from types import SimpleNamespace

from matplotlib.figure import Figure
import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.analysis import paper_figures as pf
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.planning.kinematics import forward_kinematics_batch
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.scenarios import scenario_names

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
MRAC_SHORT = 12.0  # s: past the first velocity reversal (t ~ 10.9 s), enough for every figure


@pytest.fixture(scope='module')
def logs() -> dict:
    """Every scenario the figures need; the 150 s joint runs shortened to MRAC_SHORT."""
    needed = sorted({name for spec in pf.FIGURES for name in spec.needs})
    return {name: run_scenario(name, duration=MRAC_SHORT if name.startswith('mrac') else None)
            for name in needed}


def test_link_points_of_hand_computed_poses():
    arm = default_arm()  # l = (0.5, 0.5, 0.5) m
    straight = pf.link_points(arm, np.zeros(3))
    assert_allclose(straight, [[0, 0], [0.5, 0], [1.0, 0], [1.5, 0]], atol=1e-15)
    # q = (pi/2, -pi/2, pi/2): up, right, up.
    bent = pf.link_points(arm, np.array([pi / 2, -pi / 2, pi / 2]))
    assert_allclose(bent, [[0, 0], [0, 0.5], [0.5, 0.5], [0.5, 1.0]], atol=1e-15)


def test_link_points_tip_matches_forward_kinematics():
    arm = default_arm()
    q = np.random.default_rng(3).uniform(-pi, pi, size=(50, 3))
    points = pf.link_points(arm, q)
    assert points.shape == (50, 4, 2)
    assert_allclose(points[:, -1], forward_kinematics_batch(arm, q), atol=1e-14)
    assert_allclose(np.linalg.norm(np.diff(points, axis=1), axis=2),
                    np.broadcast_to(arm.lengths, (50, 3)), rtol=1e-14)


def test_snapshot_indices_are_equal_steps_of_phase():
    t = np.linspace(0.0, 1.0, 1001)
    phase = 2 * pi * t ** 2  # non-uniform in time
    log = SimpleNamespace(scenario=SimpleNamespace(reference=SimpleNamespace(center=(0.3, 0.0))),
                          p_d=np.column_stack([0.3 + 0.2 * np.cos(phase), 0.2 * np.sin(phase)]))
    idx = pf.snapshot_indices(log, 5)
    assert idx[0] == 0
    assert idx[-1] == t.size - 1
    # Phase targets 0, pi/2, pi, 3 pi/2, 2 pi -> t = sqrt(k/4), the first sample at or after it.
    expected = np.ceil(np.sqrt(np.arange(5) / 4.0) * 1000 - 1e-9).astype(int)
    assert_allclose(idx, expected)


def test_envelope_of_an_alternating_signal():
    t = np.arange(10) * 0.001
    y = np.array([1.0, -1.0, 2.0, -2.0, 3.0, -3.0, 4.0, -4.0, 5.0, 0.5])
    starts, low, high = pf.envelope(t, y, 4)
    assert_allclose(starts, [0.0, 0.004, 0.008])
    assert_allclose(low, [-2.0, -4.0, 0.5])
    assert_allclose(high, [2.0, 4.0, 5.0])


@pytest.mark.slow
def test_run_view_gives_the_bag_log_fields(logs):
    arm = pf.RunView(logs['arm_default'])
    assert arm.name == 'arm_default'
    assert arm.nominal is logs['arm_default'].scenario.nominal
    assert arm.error().shape == (arm.t.size, 2)
    assert_allclose(arm.error_norm()[0], np.hypot(0.05, 0.05), rtol=1e-6)
    assert arm.command is logs['arm_default'].command
    joint = pf.RunView(logs['mrac_default'], label='joint')
    assert joint.name == 'joint'
    assert joint.nominal is None
    assert joint.error().shape == (joint.t.size,)
    assert_allclose(joint.error_norm(), np.abs(joint.signals['e']))


def test_figure_list_names_real_scenarios_and_unique_files():
    known = set(scenario_names())
    names = [spec.name for spec in pf.FIGURES]
    assert len(names) == len(set(names))
    for spec in pf.FIGURES:
        assert spec.name.endswith('.png')
        assert set(spec.needs) <= known, spec.name
        assert spec.caption


def test_available_figures_follow_the_scenarios():
    only_arm = {spec.name for spec in pf.available_figures(['arm_default'])}
    assert only_arm == {'sl_fig2_snapshots.png', 'sl_fig3_tracking_error.png',
                        'arm_torques.png', 'arm_estimates.png'}
    only_joint = {spec.name for spec in pf.available_figures({'mrac_default'})}
    assert {'llhm_fig1_angle.png', 'llhm_fig2_rate.png', 'llhm_fig3_input.png'} <= only_joint
    assert pf.available_figures(['mrac_slow_reference']) == []


def _labelled(fig: Figure) -> None:
    """
    Every data axis is labelled with units, directly or through an axis it shares.

    Each non-empty label carries a unit in parentheses; an unlabelled panel of a grid must share
    that axis with a labelled one (snapshot grids label only the outer panels).
    """
    for ax in fig.axes:
        if not ax.has_data():
            continue
        for axis, label in (('x', ax.get_xlabel), ('y', ax.get_ylabel)):
            group = getattr(ax, f'get_shared_{axis}_axes')().get_siblings(ax)
            labels = [getattr(a, f'get_{axis}label')() for a in group]
            if axis == 'x':  # a column of panels labels only its bottom one
                labels += [a.get_xlabel() for a in fig.axes]
            assert any(labels), (axis, ax.get_title())
            if label():
                assert '(' in label() and ')' in label(), label()


def test_snapshots_figure_draws_links_limit_and_passive_panels(logs):
    log = logs['arm_default']
    fig = pf.snapshots_figure(log, 0.49)
    panels = [ax for ax in fig.axes if ax.get_aspect() == 1.0]
    assert len(panels) == pf.SNAPSHOTS
    circles = [p for p in panels[0].patches if getattr(p, 'radius', None) == 0.49]
    assert len(circles) == 1
    assert panels[0].get_title().startswith('t = 0.00 s')
    assert len(fig.axes) == pf.SNAPSHOTS + 2  # plus the passive angle and rate panels
    _labelled(fig)


def test_snapshots_figure_of_a_fully_actuated_arm_has_no_passive_panels(logs):
    log = run_scenario('arm_fully_actuated', duration=0.5)
    fig = pf.snapshots_figure(log, None, count=4)
    assert len(fig.axes) == 4
    assert all(not ax.patches for ax in fig.axes)


def test_tracking_error_figure_dashes_y_and_marks_the_settle_time(logs):
    fig = pf.tracking_error_figure(logs['arm_default'])
    top = fig.axes[0]
    styles = {line.get_label(): line.get_linestyle() for line in top.get_lines()}
    assert styles['e_y'] == '--'
    assert styles['e_x'] == '-'
    assert any(line.get_xdata()[0] == pf.SETTLE_TIME for line in top.get_lines()
               if line.get_label().startswith('t = '))
    inset = top.child_axes[0]
    assert inset.get_xlim()[0] <= pf.ZOOM_START + 0.1
    _labelled(fig)


@pytest.mark.parametrize('build, key', [
    (pf.angle_tracking_figure, 'angle'), (pf.rate_tracking_figure, 'rate'),
    (pf.control_input_figure, 'input'),
])
def test_llhm_figures_use_the_papers_axis_ranges(logs, build, key):
    fig = build(logs['mrac_default'])
    low, high = fig.axes[0].get_ylim()
    paper_low, paper_high = pf.LLHM_LIMITS[key]
    assert low <= paper_low and high >= paper_high
    assert fig.axes[0].get_xlim() == (0.0, pytest.approx(MRAC_SHORT - 1e-3))
    assert 'Liu et al. Fig.' in fig.get_suptitle()
    _labelled(fig)


def test_estimates_figure_adds_the_joint_speed(logs):
    fig = pf.estimates_figure(logs['arm_default'])
    speed_axis = fig.axes[-1]
    (line,) = speed_axis.get_lines()
    assert_allclose(line.get_ydata(), np.linalg.norm(logs['arm_default'].qd, axis=1))
    assert pf.estimates_figure(logs['arm_pd']) is None


def test_input_ablation_figure_zooms_on_held_steps(logs):
    fig = pf.input_ablation_figure(logs['mrac_default'], logs['mrac_sgn'],
                                   logs['mrac_robust_off'])
    bottom = fig.axes[1]
    assert bottom.get_xlim() == pf.SGN_WINDOW
    assert all(line.get_drawstyle() == 'steps-post' for line in bottom.get_lines())
    _labelled(fig)


@pytest.mark.slow
def test_write_figures_writes_every_listed_png(logs, tmp_path):
    written = pf.write_figures(logs, tmp_path / 'out', radius=0.49)
    assert [p.name for p in written] == [spec.name for spec in pf.FIGURES]
    for path in written:
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC), path
        assert len(data) > 10_000, path


def test_failure_figure_marks_the_failure_and_the_switch(tmp_path):
    detected = run_scenario('arm_failure_joint3')
    notified = run_scenario('arm_failure_joint3_notified')
    fig = pf.failure_figure(detected, notified)
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert any('joint 3 fails' in label for label in labels)
    assert any('switch' in label for label in labels)
    path = tmp_path / 'failure.png'
    fig.savefig(path)
    assert path.stat().st_size > 10_000
