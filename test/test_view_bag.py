"""Tests of view_bag: a recorded run's view as a Foxglove MCAP file and a figure."""

import numpy as np
import pytest
from robust_adaptive_control.cli import view_bag
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.nodes.trajectory_node import path_markers
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.viewing.foxglove_scene import SCENE_TOPIC
from robust_adaptive_control.viewing.foxglove_scene import SIGNALS_TOPIC
from support.foxglove_client import read_view_mcap
from support.run_bags import simulator_status
from support.run_bags import STATUS_TYPE
from support.run_bags import write_run_bag

ARM = default_arm()
MS = 1_000_000
FAIL_STEP = 300
PERIOD_NS = round(1e9 / view_bag.DEFAULT_RATE)


@pytest.fixture(scope='module')
def arm_run():
    return run_scenario('arm_default', duration=0.6)


@pytest.fixture(scope='module')
def arm_bag(arm_run, tmp_path_factory):
    dt = arm_run.scenario.dt
    status = [(0, simulator_status(0, dt)),
              (FAIL_STEP, simulator_status(FAIL_STEP, dt, 'joint2', 'joint2=0.3'))]
    path = [(0, path_markers(CircleParams(), True, 0.45, 'base_link'))]
    return write_run_bag(tmp_path_factory.mktemp('view') / 'arm', arm_run, extra={
        'simulator/status': (STATUS_TYPE, status),
        'trajectory/path': ('visualization_msgs/msg/MarkerArray', path)})


def fk(q):
    th = np.cumsum(q)
    steps = np.asarray(ARM.lengths)[:, None] * np.stack([np.cos(th), np.sin(th)], axis=1)
    return np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])


def test_the_view_of_a_bag_is_the_forward_kinematics_of_its_states(arm_bag, arm_run,
                                                                    tmp_path, capsys):
    out, png = tmp_path / 'arm_view.mcap', tmp_path / 'fig' / 'view.png'
    assert view_bag.main([str(arm_bag), '-o', str(out), '--figure', str(png)]) == 0
    assert 'wrote' in capsys.readouterr().err
    assert png.stat().st_size > 10_000
    got = read_view_mcap(out)
    scenes, records = got[SCENE_TOPIC], got[SIGNALS_TOPIC]
    stamps = [t for t, _ in scenes]
    # One frame per 1/30 s of simulation time: the first state at or after each due time.
    due, expected = 0, []
    for k in range(arm_run.t.size):
        if k * MS >= due:
            expected.append(k * MS)
            due += PERIOD_NS * ((k * MS - due) // PERIOD_NS + 1)
    assert stamps == expected and len(stamps) == (arm_run.t.size - 1) * MS // PERIOD_NS + 1
    for stamp, update in scenes:
        k = stamp // MS
        arm = next(e for e in update.entities if e.id == 'arm')
        np.testing.assert_allclose([(p.x, p.y) for p in arm.lines[0].points],
                                   fk(arm_run.q[k]), rtol=0, atol=1e-9)
        failed = [t.text for t in arm.texts if 'failed' in t.text]
        # the status of step FAIL_STEP is logged just after that step's state
        assert failed == (['joint2 (failed)'] if k > FAIL_STEP else [])
        if k > 0:  # the path is logged just after state 0
            assert {e.id for e in update.entities} >= {'arm', 'path', 'nonsingular_disc',
                                                       'target', 'trace'}
    assert [t for t, _ in records] == stamps
    last_k = stamps[-1] // MS
    record = records[-1][1]
    assert record['passive_angle'] == {'joint3': arm_run.q[last_k, 2]}
    assert record['torque'] == pytest.approx(
        {'joint1': arm_run.applied[last_k - 1, 0], 'joint2': arm_run.applied[last_k - 1, 1]},
        abs=1e-12)
    # The controller's answer to state k is logged after it: the frame of state k shows the
    # signals of step k - 1, as a live viewer sampling the newest of each would.
    e = np.hypot(arm_run.signals['e_x'][last_k - 1], arm_run.signals['e_y'][last_k - 1])
    assert record['tip_error'] == pytest.approx(e, rel=1e-12)


def test_the_joint_run_gives_the_joint_view(tmp_path):
    run = run_scenario('mrac_default', duration=0.2)
    bag = write_run_bag(tmp_path / 'joint', run)
    out = tmp_path / 'joint_view.mcap'
    assert view_bag.main([str(bag), '-o', str(out), '--rate', '10']) == 0
    scenes = read_view_mcap(out)[SCENE_TOPIC]
    assert [t for t, _ in scenes] == [0, 100 * MS]  # states 0 .. 0.199 s, a frame per 0.1 s
    # state 0 comes before any controller state: no reference model drawn yet
    assert [[e.id for e in update.entities] for _, update in scenes] == [
        ['joint'], ['joint', 'model']]


def test_bad_input_is_one_error_line(arm_bag, tmp_path, capsys):
    assert view_bag.main([str(tmp_path / 'none'), '-o', str(tmp_path / 'x.mcap')]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('view_bag: error:')
    out = tmp_path / 'exists.mcap'
    out.write_bytes(b'')
    assert view_bag.main([str(arm_bag), '-o', str(out)]) == 1
    assert 'exists already' in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        view_bag.main([str(arm_bag), '--rate', '0'])
    assert stop.value.code == 2


def test_a_malformed_status_is_skipped_with_a_warning(arm_run, tmp_path, capsys):
    from rclpy.serialization import serialize_message

    cut = serialize_message(simulator_status(0, 1e-3))[:30]
    bag = write_run_bag(tmp_path / 'cut', arm_run, extra={
        'simulator/status': (STATUS_TYPE, [(10, cut)])})
    assert view_bag.main([str(bag), '-o', str(tmp_path / 'cut.mcap')]) == 0
    err = capsys.readouterr().err
    assert 'view_bag: warning: /simulator/status:' in err


def test_the_default_output_sits_beside_the_bag(tmp_path):
    assert view_bag.default_output(tmp_path / 'run' / 'bag') == tmp_path / 'run' / \
        'bag_view.mcap'
    assert view_bag.default_output(tmp_path / 'x.mcap') == tmp_path / 'x_view.mcap'


def test_a_reset_in_the_bag_starts_the_frames_again(arm_run, tmp_path):
    """A state whose stamp goes back (a simulator reset) is drawn at once."""
    bag = write_run_bag(tmp_path / 'reset', arm_run, foreign_states={500: (0, 0.1)}, extra={
        'trajectory/path': ('std_msgs/msg/Float64MultiArray', [])})
    view = view_bag.read_view(bag)
    stamps = [f.stamp_ns for f, _ in view.frames]
    back = next(i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1])
    assert stamps[back] == 0 and stamps[back - 1] == 500 * MS
    assert view.frames[back][0].points[1] == pytest.approx(
        (ARM.lengths[0] * np.cos(0.1), ARM.lengths[0] * np.sin(0.1)), abs=1e-12)
    assert view.warnings == []  # a path topic of another type is left alone
