"""
The launch files: one per scenario, built from existing executables, files and parameters.

``launch`` and ``launch_ros`` have no wheel for this environment, so ``ros2 launch`` cannot run
here (it was run on a real ros2 CLI, see docs/demo.md). The launch descriptions are built
against small stand-ins of the few launch classes they use, which record what they are given;
then every node's executable must be a console script of the package, its parameter file an
existing ``config/<node>.yaml``, and every override a parameter the node declares, of the
declared type, accepted by the real node. A colcon build checks that the launch and config files
are installed where ``ros2 launch`` and :func:`launch_common.config_dir` look for them.
"""

import importlib.metadata
import importlib.util
import os
from pathlib import Path
import py_compile
import re
import subprocess
import sys
import types

import pytest
from rclpy.parameter import Parameter
from robust_adaptive_control import launch_common
from robust_adaptive_control.launch_common import DEMO_SCENARIOS
from robust_adaptive_control.launch_common import node_parameters
from robust_adaptive_control.launch_common import RealtimeSettings
from robust_adaptive_control.nodes import controller_config
from robust_adaptive_control.nodes import controller_node
from robust_adaptive_control.nodes import recorder_config
from robust_adaptive_control.nodes import recorder_node
from robust_adaptive_control.nodes import simulator_config
from robust_adaptive_control.nodes import simulator_node
from robust_adaptive_control.nodes import trajectory_config
from robust_adaptive_control.nodes import trajectory_node
from robust_adaptive_control.nodes import viewer_config
from robust_adaptive_control.nodes import viewer_node

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted((ROOT / 'launch').glob('*.launch.py'))
PACKAGE = 'robust_adaptive_control'
TABLES = {'simulator': simulator_config.parameter_table(), 'controller': controller_config.TABLE,
          'trajectory': trajectory_config.TABLE, 'recorder': recorder_config.TABLE,
          'viewer': viewer_config.TABLE}
NODE_CLASSES = {'simulator': simulator_node.SimulatorNode,
                'controller': controller_node.ControllerNode,
                'trajectory': trajectory_node.TrajectoryNode,
                'recorder': recorder_node.RecorderNode, 'viewer': viewer_node.ViewerNode}
ROS_OWN = {'use_sim_time': bool}  # declared by rclpy on every node


class Recorded:
    """Stand-in for a launch class: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration(Recorded):
    def perform(self, context):
        return context[self.args[0]]


def matches_action(action):
    return ('matches', action)


@pytest.fixture
def fake_launch(monkeypatch):
    """Install stand-ins for the launch modules that launch_common imports."""
    modules = {
        'launch': {'LaunchDescription': type('LaunchDescription', (Recorded,), {})},
        'launch.actions': {name: type(name, (Recorded,), {}) for name in (
            'DeclareLaunchArgument', 'OpaqueFunction', 'EmitEvent', 'RegisterEventHandler')},
        'launch.event_handlers': {'OnProcessExit': type('OnProcessExit', (Recorded,), {})},
        'launch.events': {'Shutdown': type('Shutdown', (Recorded,), {}),
                          'matches_action': matches_action},
        'launch.events.process': {'SignalProcess': type('SignalProcess', (Recorded,), {})},
        'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration},
        'launch_ros': {}, 'launch_ros.actions': {'Node': type('Node', (Recorded,), {})},
    }
    for name, members in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(members)
        monkeypatch.setitem(sys.modules, name, module)
    return modules


def load_launch_file(path):
    spec = importlib.util.spec_from_file_location(path.stem.replace('.', '_'), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def describe(path):
    """Build the launch file's description; return its arguments and its opaque function."""
    description = load_launch_file(path).generate_launch_description()
    (entities,) = description.args
    arguments = {e.args[0]: e.kwargs for e in entities
                 if type(e).__name__ == 'DeclareLaunchArgument'}
    (opaque,) = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    return arguments, opaque.kwargs['function']


def expand(path, **values):
    """Run the opaque function with the default launch arguments updated by ``values``."""
    arguments, function = describe(path)
    context = {name: spec['default_value'] for name, spec in arguments.items()}
    context.update(values)
    entities = function(context)
    nodes = {e.kwargs['name']: e for e in entities if type(e).__name__ == 'Node'}
    rules = [e for e in entities if type(e).__name__ == 'RegisterEventHandler']
    return nodes, rules


def console_scripts():
    scripts = importlib.metadata.entry_points(group='console_scripts')
    return {s.name for s in scripts if s.value.startswith(f'{PACKAGE}.')}


def test_one_launch_file_per_scenario_and_each_compiles():
    assert {path.name.removesuffix('.launch.py') for path in LAUNCH_FILES} == set(DEMO_SCENARIOS)
    for path in LAUNCH_FILES:
        py_compile.compile(str(path), doraise=True)
        name = path.name.removesuffix('.launch.py')
        assert f"scenario_launch_description('{name}')" in path.read_text(), path.name


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_arguments(fake_launch, path):
    arguments, _ = describe(path)
    assert set(arguments) == {'mode', 'record', 'bag', 'duration', 'realtime_priority', 'view',
                              'view_port'}
    assert arguments['view']['default_value'] == 'false'
    assert int(arguments['view_port']['default_value']) == 8765
    assert arguments['mode']['default_value'] == 'realtime'
    assert arguments['mode']['choices'] == ['realtime', 'lockstep']
    assert arguments['record']['default_value'] == 'true'
    assert float(arguments['duration']['default_value']) == 0.0
    assert int(arguments['realtime_priority']['default_value']) == 0


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
@pytest.mark.parametrize('mode', ['realtime', 'lockstep'])
def test_nodes_use_existing_executables_files_and_parameters(fake_launch, path, mode):
    scenario = DEMO_SCENARIOS[path.name.removesuffix('.launch.py')]
    nodes, _ = expand(path, mode=mode)
    assert list(nodes) == ['recorder', 'trajectory', 'controller', 'simulator']
    scripts = console_scripts()
    for name, node in nodes.items():
        kwargs = node.kwargs
        assert kwargs['package'] == PACKAGE and kwargs['executable'] == name
        assert name in scripts, f'{name} is not a console script of {PACKAGE}'
        config, overrides = kwargs['parameters']
        assert Path(config) == ROOT / 'config' / f'{name}.yaml' and Path(config).is_file()
        declared = {row.name: row for row in TABLES[name]}
        for key, value in overrides.items():
            if key in ROS_OWN:
                assert isinstance(value, ROS_OWN[key])
                continue
            assert key in declared, f'{name} declares no parameter {key!r}'
            row = declared[key]
            if not row.dynamic_typing:
                assert type(value) is type(row.default), (name, key, value)
    sim, ctl = nodes['simulator'].kwargs['parameters'][1], nodes['controller'].kwargs[
        'parameters'][1]
    assert (sim['model'], sim['mode'], ctl['law'], ctl['model']) == (
        scenario.model, mode, scenario.law, scenario.model)
    assert nodes['trajectory'].kwargs['parameters'][1]['mode'] == scenario.reference
    assert sim['wait_for_subscribers'] == 2
    assert sim['subscriber_settle_time'] == launch_common.LAUNCH_SETTLE_TIME
    # Time-stamped like rosbag2's default: a second launch in the same folder never finds its
    # bag name taken.
    output = nodes['recorder'].kwargs['parameters'][1]['output']
    assert re.fullmatch(rf'runs/{scenario.name}_\d{{4}}_\d\d_\d\d-\d\d_\d\d_\d\d(-\d+)?', output)


def test_launch_arguments_reach_the_nodes(fake_launch):
    path = ROOT / 'launch' / 'joint_mrac.launch.py'
    nodes, _ = expand(path, record='false', duration='30.0', realtime_priority='20')
    assert 'recorder' not in nodes
    sim = nodes['simulator'].kwargs['parameters'][1]
    assert sim['wait_for_subscribers'] == 1  # the controller only
    assert (sim['realtime_priority'], sim['busy_wait']) == (20, launch_common.BUSY_WAIT_FIFO)
    assert nodes['trajectory'].kwargs['parameters'][1]['duration'] == 30.0
    nodes, _ = expand(path, bag='/tmp/x_bag')
    assert nodes['recorder'].kwargs['parameters'][1]['output'] == '/tmp/x_bag'


def test_the_view_argument_adds_the_viewer_with_the_simulated_arm(fake_launch):
    nodes, rules = expand(ROOT / 'launch' / 'arm_failure.launch.py', view='true',
                          view_port='0')
    assert list(nodes) == ['viewer', 'recorder', 'trajectory', 'controller', 'simulator']
    config, overrides = nodes['viewer'].kwargs['parameters']
    assert Path(config) == ROOT / 'config' / 'viewer.yaml'
    assert overrides['model'] == 'arm' and overrides['port'] == 0
    sim = nodes['simulator'].kwargs['parameters'][1]
    assert {k: v for k, v in overrides.items() if k.startswith('arm.')} == {
        k: v for k, v in sim.items() if k in {r.name for r in viewer_config.TABLE}
        and k.startswith('arm.')}
    assert nodes['viewer'].kwargs['prefix'] == 'nice -n 10'
    assert sim['wait_for_subscribers'] == 3  # controller, recorder and the viewer
    assert len(rules) == len(nodes)  # its exit (a port in use) ends the launch too
    joint, _ = expand(ROOT / 'launch' / 'joint_mrac.launch.py', view='true')
    assert joint['viewer'].kwargs['parameters'][1] == {'model': 'joint', 'port': 8765}


def _handlers(path):
    nodes, rules = expand(path)
    handlers = {id(rule.args[0].kwargs['target_action']): rule.args[0].kwargs['on_exit']
                for rule in rules}
    assert set(handlers) == {id(node) for node in nodes.values()}
    return nodes, {name: handlers[id(node)] for name, node in nodes.items()}


def _exit(code):
    return types.SimpleNamespace(returncode=code)


def _reason(actions):
    (action,) = actions
    assert type(action.kwargs['event']).__name__ == 'Shutdown'
    return action.kwargs['event'].kwargs['reason']


def test_the_end_of_the_reference_stops_the_nodes_in_order(fake_launch):
    nodes, on_exit = _handlers(ROOT / 'launch' / 'arm_cartesian.launch.py')
    # A normal exit: SIGINT to the simulator and the controller (the recorder stops last).
    signals = on_exit['trajectory'](_exit(0), None)
    targets = [e.kwargs['event'].kwargs['process_matcher'][1] for e in signals]
    assert targets == [nodes['simulator'], nodes['controller']]
    assert all(e.kwargs['event'].kwargs['signal_number'] == 2 for e in signals)  # SIGINT
    # The shutdown (which stops the recorder) waits for both, in either order.
    assert on_exit['controller'](_exit(0), None) == []
    assert _reason(on_exit['simulator'](_exit(0), None)) == 'the reference has ended'


@pytest.mark.parametrize('name', ['simulator', 'controller', 'recorder'])
def test_any_node_that_exits_during_the_run_ends_the_launch(fake_launch, name):
    _, on_exit = _handlers(ROOT / 'launch' / 'joint_pd.launch.py')
    assert f'the {name} node exited with status -9' in _reason(on_exit[name](_exit(-9), None))
    # The others then exit on the shutdown's SIGINT: no second shutdown (no second SIGINT).
    for other in ('simulator', 'controller', 'recorder', 'trajectory'):
        if other != name:
            assert on_exit[other](_exit(0), None) == []


def test_a_failed_trajectory_ends_the_launch(fake_launch):
    _, on_exit = _handlers(ROOT / 'launch' / 'arm_pd.launch.py')
    assert 'trajectory node exited with status 1' in _reason(on_exit['trajectory'](_exit(1),
                                                                                  None))


@pytest.mark.ros
@pytest.mark.parametrize('scenario', list(DEMO_SCENARIOS))
@pytest.mark.parametrize('mode', ['realtime', 'lockstep'])
def test_the_real_nodes_accept_the_parameters(rclpy_context, tmp_path, scenario, mode):
    overrides = node_parameters(DEMO_SCENARIOS[scenario], mode,
                                realtime=RealtimeSettings.for_priority(20), duration=12.0)
    overrides['recorder']['output'] = str(tmp_path / 'bag')
    overrides['viewer'] = launch_common.viewer_parameters(DEMO_SCENARIOS[scenario], 0,
                                                          overrides['simulator'])
    for name, cls in NODE_CLASSES.items():
        node = cls(context=rclpy_context,
                   cli_args=['--ros-args', '--params-file', str(ROOT / 'config' / f'{name}.yaml')],
                   parameter_overrides=[Parameter(k, value=v) for k, v in overrides[name].items()])
        try:
            for key, value in overrides[name].items():
                got = node.get_parameter(key).value
                assert (list(got) if isinstance(got, (list, tuple)) else got) == value, key
        finally:
            if name == 'recorder':
                node.close()
            node.destroy_node()


def test_node_parameters_refuse_bad_input():
    with pytest.raises(ValueError, match='mode must be one of realtime, lockstep'):
        node_parameters(DEMO_SCENARIOS['arm_pd'], 'fast')
    with pytest.raises(ValueError, match='duration must be positive'):
        node_parameters(DEMO_SCENARIOS['arm_pd'], 'lockstep', duration=0.0)
    assert RealtimeSettings.for_priority(0) == RealtimeSettings(0, launch_common.BUSY_WAIT_NORMAL)


def test_config_folder_of_the_source_tree(monkeypatch):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    assert launch_common.config_dir() == ROOT / 'config'
    assert launch_common.config_file('recorder') == ROOT / 'config' / 'recorder.yaml'


def test_colcon_installs_launch_and_config_where_ros2_launch_looks(colcon_install, tmp_path):
    prefix = colcon_install
    share = prefix / 'share' / PACKAGE
    # ros2 launch <package> <file> opens <share>/launch/<file> (any depth below share works,
    # launch/ is the convention); the launch files read <share>/config/<node>.yaml.
    for name in DEMO_SCENARIOS:
        assert (share / 'launch' / f'{name}.launch.py').is_file(), name
    for node in NODE_CLASSES:
        assert (share / 'config' / f'{node}.yaml').is_file(), node
    site = next((prefix / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ, PYTHONPATH=str(site),
               AMENT_PREFIX_PATH=os.pathsep.join(filter(None, [
                   str(prefix), os.environ.get('AMENT_PREFIX_PATH', '')])))
    code = ('import robust_adaptive_control.launch_common as c; print(c.__file__); '
            'print(c.config_dir())')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                         check=True, cwd=tmp_path).stdout.split()
    assert Path(out[0]).is_relative_to(site)  # the installed copy
    assert Path(out[1]) == share / 'config'


def test_every_demo_scenario_names_its_headless_twin():
    from robust_adaptive_control.scenarios import SCENARIOS

    for spec in DEMO_SCENARIOS.values():
        twin = spec.headless_scenario
        assert twin is SCENARIOS[spec.headless] and twin.name == spec.headless
        assert twin.model == spec.model, spec.name
