"""Tests of settings: parameter rows as plain data, and tables that load without ROS."""

import subprocess
import sys

import pytest
from robust_adaptive_control.settings import deprecated_alias
from robust_adaptive_control.settings import ParamSpec

CONFIG_MODULES = ('simulator_config', 'controller_config', 'trajectory_config',
                  'recorder_config', 'replay_config', 'viewer_config', 'param_docs')


def test_a_row_with_a_range_needs_a_numeric_default():
    assert ParamSpec('gain', 2.0, 'loop gain (1/s)', range=(0.0, 10.0)).range == (0.0, 10.0)
    for default in ('text', True, [1.0]):
        with pytest.raises(TypeError, match='parameter p: a range needs a numeric default'):
            ParamSpec('p', default, 'x', range=(0, 1))


def test_the_alias_of_a_renamed_row_keeps_its_type_range_and_rules():
    row = ParamSpec('failover.margin', 0.01, 'clearance (m)', range=(0.0, 1.0),
                    renamed_from='failure_margin')
    alias = deprecated_alias(row)
    assert (alias.name, alias.default, alias.range) == ('failure_margin', 0.01, (0.0, 1.0))
    assert alias.description.startswith('deprecated: use failover.margin')
    assert alias.renamed_from == ''


def test_every_parameter_table_loads_without_ros():
    # In a fresh interpreter: the tables and the docs generator import no rclpy and no
    # message package (the nodes bind the tables to rclpy; nothing else needs ROS).
    code = ('import sys\n'
            + ''.join(f'import robust_adaptive_control.nodes.{m}\n' for m in CONFIG_MODULES)
            + 'from robust_adaptive_control.nodes import param_docs\n'
            'tables = param_docs.node_tables()\n'
            "assert set(tables) == {'simulator', 'controller', 'trajectory', 'recorder', "
            "'replay', 'viewer'}, set(tables)\n"
            "ros = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rcl_interfaces')"
            " or m.split('.')[0].endswith('_msgs'))\n"
            'print(ros)\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == '[]'
