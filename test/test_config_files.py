"""
Every YAML in config/ loads into its node , found by file name.

``config/<node>.yaml`` belongs to ``robust_adaptive_control.nodes.<node>_node.<Node>Node``
(``foo_bar`` -> ``FooBarNode``); a file without such a node fails. Each file is loaded with
``cli_args=['--ros-args', '--params-file', path]`` into a real node, in a temporary working
folder (a node may create files there, e.g. the recorder's bag). Checked: the ``/**:`` /
``ros__parameters:`` layout, every key is a declared parameter holding the file's value, and
every parameter the node declares appears in the file.
"""

import importlib
from pathlib import Path

import pytest
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from robust_adaptive_control.nodes.params import plain
from robust_adaptive_control.recording.bag_writer import BagWriter
from sensor_msgs.msg import JointState
import yaml

CONFIG = Path(__file__).resolve().parents[1] / 'config'
FILES = sorted(CONFIG.glob('*.yaml'))


def _replay_needs_a_bag(tmp_path):
    # replay.yaml leaves the required bag empty: give it a one-message bag to open.
    bag = tmp_path / 'config_test_bag'
    with BagWriter(bag) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        writer.write('/joint_states', serialize_message(JointState()), 1)
    return [Parameter('bag', value=str(bag))]


def _viewer_on_a_free_port(tmp_path):
    # The file serves on 8765: a free port instead, so the test never meets a running viewer.
    return [Parameter('port', value=0)]


# Nodes whose file deliberately leaves a required value empty (or names a fixed port):
# overrides that make it load.
REQUIRED = {'replay': _replay_needs_a_bag, 'viewer': _viewer_on_a_free_port}


def node_class(stem):
    """Return the node class that owns config/<stem>.yaml (fails the test if there is none)."""
    module_name = f'robust_adaptive_control.nodes.{stem}_node'
    class_name = ''.join(part.capitalize() for part in stem.split('_')) + 'Node'
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        pytest.fail(f'config/{stem}.yaml has no node: {module_name} not found ({err})')
    if not hasattr(module, class_name):
        pytest.fail(f'config/{stem}.yaml has no node: {module_name} defines no {class_name}')
    return getattr(module, class_name)


def flatten(tree, prefix=''):
    """Nested YAML maps -> dotted parameter names, as rcl reads them."""
    out = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(flatten(value, f'{name}.'))
        else:
            out[name] = value
    return out


def file_parameters(path):
    data = yaml.safe_load(path.read_text())
    assert isinstance(data, dict) and list(data) == ['/**'], (
        f'{path.name}: every key must sit under /**:')
    assert list(data['/**']) == ['ros__parameters'], f'{path.name}: /**: needs ros__parameters:'
    return flatten(data['/**']['ros__parameters'])


def current(node, name):
    """Value of a declared parameter; an empty YAML list leaves a typed array unset: ()."""
    try:
        return plain(node.get_parameter(name).value)
    except ParameterUninitializedException:
        return ()


def declared(node):
    """Names of every parameter declared on ``node``."""
    return node.list_parameters([], 0).names  # depth 0: recursive


def test_there_are_config_files():
    assert FILES, f'no YAML files in {CONFIG}'


@pytest.mark.ros
@pytest.mark.parametrize('path', FILES, ids=[p.stem for p in FILES])
def test_config_file_loads_into_its_node(path, make_node, tmp_path, monkeypatch):
    cls = node_class(path.stem)
    expected = file_parameters(path)
    monkeypatch.chdir(tmp_path)
    extra = REQUIRED[path.stem](tmp_path) if path.stem in REQUIRED else []
    node = make_node(cls, cli_args=['--ros-args', '--params-file', str(path)],
                     parameter_overrides=extra)
    overridden = {p.name for p in extra}
    for name, value in expected.items():
        assert node.has_parameter(name), f'{path.name}: {name} is not a parameter of {cls}'
        if name not in overridden:
            got = current(node, name)
            assert got == plain(value), f'{path.name}: {name} is {got!r}, the file says {value!r}'
    built_in = set(declared(make_node(Node, 'bare_node')))
    # A renamed parameter's former name is declared too, for one release: not in the files.
    names = sorted(set(declared(node)) - built_in)
    deprecated = {name for name, desc in zip(names, node.describe_parameters(names), strict=True)
                  if desc.description.startswith('deprecated: use ')}
    missing = sorted(set(names) - deprecated - set(expected))
    assert not missing, f'{path.name} lacks declared parameters {missing}'
    assert all(name not in expected for name in deprecated), f'{path.name} uses former names'
