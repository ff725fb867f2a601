"""
Fault injection across the package, each fault answered by a refusal or a safe action.

Bad magnitudes, non-finite values, wrong shapes, foreign publishers, bad files and start-up
errors.
The cases that belong to one module live with its tests (docs/faults.md lists where each class
of fault is covered); this file holds the ones that cross nodes and command lines.
"""

import math
import os
from pathlib import Path
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes.recorder_node import default_output as recorder_output
from robust_adaptive_control.nodes.simulator_node import SimulatorNode
from robust_adaptive_control.recording.names import stamped_path
from robust_adaptive_control.recording.names import unique_path
from std_srvs.srv import Trigger
from support.bags import write_demo_bag
from support.sim_probe import make_pair
from support.sim_probe import MS

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, timeout=60.0, cwd=ROOT):
    return subprocess.run([sys.executable, '-m', *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout, env=dict(os.environ))


def _one_line_error(stderr: str, words: str) -> None:
    assert 'Traceback' not in stderr, stderr
    lines = [line for line in stderr.splitlines() if words in line]
    assert len(lines) == 1, stderr


# ---------------------------------------------------------------- simulator: bad magnitudes


@pytest.mark.ros
@pytest.mark.parametrize('value', [1e300, 1e6, -1e300])
def test_huge_efforts_are_clamped_and_every_state_stays_finite(make_node, executor, spin,
                                                               value):
    sim, probe = make_pair(make_node, executor, spin, {'mode': 'lockstep'})
    spin(executor, lambda: len(probe.states) >= 1, 10.0, 'state 0')
    for k in range(1, 6):
        probe.send((value, value))
        spin(executor, lambda k=k: k * MS in probe.distinct(), 10.0, f'state {k}')
    limit = math.copysign(50.0, value)
    for stamp, (q, qd, tau) in probe.distinct().items():
        assert all(math.isfinite(v) for v in (*q, *qd, *tau)), stamp
        if stamp > 0:
            assert tau == (limit, limit, 0.0)  # the applied effort is the clamped one
    assert sim.summary().count('commands_clamped=5') == 1
    assert sim.rejected == 0 and sim._guard.fault is None


@pytest.mark.ros
def test_a_runaway_stops_the_plant_until_reset(make_node, executor, spin):
    # A low rate limit stands for a runaway: the full torque drives joint 1 past 2 rad/s.
    sim, probe = make_pair(make_node, executor, spin, {
        'mode': 'lockstep', 'arm.velocity_limits': [2.0, 2.0, 2.0], 'timeout_brake_gain': 3.0})
    spin(executor, lambda: len(probe.states) >= 1, 10.0, 'state 0')
    k = 0
    while sim._guard.fault is None and k < 2000:
        k += 1
        probe.send((50.0, 50.0))
        spin(executor, lambda k=k: k * MS in probe.distinct(), 10.0, f'state {k}')
    assert sim._guard.fault is not None and 'runs away' in sim._guard.fault
    spin(executor, lambda: probe.status is not None and probe.status['fault'] != '', 10.0,
         'the fault in the status')
    assert probe.status['level'] == DiagnosticStatus.ERROR and probe.status['command'] == 'fault'
    # Faulted: commands still step the lockstep plant, but it gets the brake, not them.
    for j in range(k + 1, k + 4):
        probe.send((50.0, 50.0))
        spin(executor, lambda j=j: j * MS in probe.distinct(), 10.0, f'state {j}')
    states = probe.distinct()
    for j in range(k + 1, k + 4):
        qd_before = states[(j - 1) * MS][1]
        tau = states[j * MS][2]
        assert tau == pytest.approx((-3.0 * qd_before[0], -3.0 * qd_before[1], 0.0), abs=1e-12)
    client = make_node(Node, 'reset_client').create_client(Trigger, 'simulator/reset')
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    spin(executor, future.done, 10.0, 'reset')
    assert future.result().success and sim._guard.fault is None
    spin(executor, lambda: probe.status['fault'] == ''
         and probe.status['level'] == DiagnosticStatus.OK, 10.0,
         'the status back to OK')


@pytest.mark.parametrize(('overrides', 'match'), [
    ({'arm.initial_velocities': [1e300, 0.0, 0.0]},
     r'initial rate of joint1 must be within its velocity limit \+-50 rad/s'),
    ({'arm.initial_positions': [0.0, 100.0, 0.0]}, 'initial angle of joint2 must be finite'),
    ({'joint.initial_position': math.nan}, r'joint.initial_position must be a finite number'),
    ({'arm.initial_velocities': [0.0, math.inf, 0.0]},
     r'arm.initial_velocities\[1\] must be a finite number'),
    ({'arm.effort_limits': [50.0, 0.0, 50.0]}, r'arm.effort limit\[1\] must be a finite'),
    ({'model': 'joint', 'joint.initial_velocity': 60.0}, r'velocity limit \+-50 rad/s'),
    # physical data outside their ranges, or too fast for the step
    ({'arm.masses': [1e300, 0.8, 0.5]}, r'masses\[0\] \(link 1\) is 1e\+300 kg; it must be '
                                        r'within \[0.001, 100000\] kg'),
    ({'arm.link_lengths': [0.5, 1e6, 0.5]}, r'lengths\[1\] \(link 2\) is 1e\+06 m'),
    ({'arm.friction': [0.0, 0.0, 1e3]}, r'dt \* rate = .* > 1'),
    ({'model': 'joint', 'joint.beta': 1e300}, r'beta is 1e\+300 1/\(kg m\^2\); it must be within'),
    ({'model': 'joint', 'joint.f_v': 20.0}, r'decays at 1401 1/s, and dt \* rate = 1.4 > 1'),
])
def test_initial_states_and_limits_outside_their_bounds_fail_at_start_up(make_node, overrides,
                                                                         match):
    with pytest.raises(ValueError, match=match):
        make_node(SimulatorNode, parameter_overrides=[
            Parameter(name, value=value) for name, value in overrides.items()])


@pytest.mark.ros
def test_a_live_initial_state_beyond_the_bound_is_refused_and_the_old_one_kept(
        make_node, executor, spin):
    sim, _ = make_pair(make_node, executor, spin, {'mode': 'lockstep'})
    client = AsyncParameterClient(make_node(Node, 'param_client'), 'simulator')
    spin(executor, client.services_are_ready, 10.0, 'simulator parameter services')
    future = client.set_parameters([Parameter('arm.initial_velocities',
                                              value=[1e300, 0.0, 0.0])])
    spin(executor, future.done, 10.0, 'answer')
    result = future.result().results[0]
    assert not result.successful
    assert 'velocity limit +-50 rad/s (got 1e+300 rad/s)' in result.reason
    assert list(sim.get_parameter('arm.initial_velocities').value) == [0.0, 0.0, 0.0]


# ---------------------------------------------------------------- start-up and files


@pytest.mark.ros
def test_unknown_keys_of_a_params_file_are_named_in_a_warning(tmp_path):
    params_file = tmp_path / 'sim.yaml'
    params_file.write_text('simulator:\n  ros__parameters:\n    mode: lockstep\n'
                           '    cartesian.kk: 1.0\n    comand_timeout: 0.1\n')
    child = subprocess.Popen(
        [sys.executable, '-m', 'robust_adaptive_control.nodes.simulator_node', '--ros-args',
         '--params-file', str(params_file)], stderr=subprocess.PIPE, text=True,
        env=dict(os.environ))
    try:
        lines = []
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            line = child.stderr.readline()
            lines.append(line)
            if 'unknown parameter' in line or not line:
                break
    finally:
        child.terminate()
        rest = child.communicate(timeout=30.0)[1]
    text = ''.join(lines) + rest
    assert 'unknown parameter(s) ignored: cartesian.kk, comand_timeout' in text, text
    assert 'Traceback' not in text


def test_unknown_overrides_are_found(make_node):
    node = make_node(SimulatorNode, parameter_overrides=[Parameter('mode', value='lockstep')])
    assert params.unknown_overrides(node) == []
    node._parameter_overrides['typo.key'] = Parameter('typo.key', value=1.0)
    assert params.unknown_overrides(node) == ['typo.key']


@pytest.mark.parametrize('content', [None, 'simulator:\n  ros__parameters:\n    mode: [lockstep\n',
                                     '\x00\xff\xfe'])
@pytest.mark.ros
def test_a_missing_or_broken_params_file_is_one_line_and_exit_2(tmp_path, content):
    path = tmp_path / 'params.yaml'
    if content is not None:
        path.write_bytes(content.encode('latin-1'))
    result = _run('robust_adaptive_control.nodes.simulator_node', '--ros-args',
                  '--params-file', str(path))
    assert result.returncode == 2, result.stderr
    _one_line_error(result.stderr, 'could not start: the command line could not be read')


def test_params_one_line_drops_rcl_locations():
    err = RuntimeError('Failed to parse params, at ./src/rcl/arguments.c:404\nmore\nlines')
    assert params.one_line(err) == 'Failed to parse params'
    assert params.one_line(RuntimeError('')) == 'RuntimeError'


@pytest.mark.ros
def test_a_run_folder_that_cannot_be_created_is_one_line_and_exit_2():
    result = _run('robust_adaptive_control.cli.demo', '--output', '/proc/x/y', timeout=120.0)
    assert result.returncode == 2, result.stderr
    _one_line_error(result.stderr, 'cannot create the run folder /proc/x/y')


@pytest.mark.ros
@pytest.mark.parametrize('metadata', [os.urandom(256), None])
def test_replay_and_analyze_of_a_bag_with_bad_metadata_are_one_line(tmp_path, metadata):
    bag = tmp_path / 'bag'
    write_demo_bag(bag, count=5)
    if metadata is None:
        (bag / 'bag_0.mcap').rename(bag / 'elsewhere.mcap')  # metadata names a missing file
    else:
        (bag / 'metadata.yaml').write_bytes(b'\xff' + metadata)
    for args in (('robust_adaptive_control.nodes.replay_node', '--ros-args', '-p',
                  f'bag:={bag}'), ('robust_adaptive_control.cli.analyze', str(bag))):
        result = _run(*args)
        assert result.returncode == 1, result.stderr
        words = 'which is not there' if metadata is None else 'it is not UTF-8 text'
        _one_line_error(result.stderr, words)


# ---------------------------------------------------------------- default names


def test_default_output_names_are_unique_per_run(tmp_path):
    first = stamped_path('arm_cartesian_', tmp_path)
    first.mkdir()
    second = stamped_path('arm_cartesian_', tmp_path)
    assert second != first and second.name.startswith(first.name)
    second.mkdir()
    assert unique_path(first).name == f'{first.name}-3'
    assert Path(recorder_output()).name.startswith('bag_')
