"""Tests of nodes.arm_params: the arm.* rows and their one reader, shared by three nodes."""

import pytest
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.nodes import controller_config
from robust_adaptive_control.nodes import simulator_config
from robust_adaptive_control.nodes import trajectory_config
from robust_adaptive_control.nodes.arm_params import arm_from_parameters
from robust_adaptive_control.nodes.arm_params import arm_rows
from robust_adaptive_control.nodes.arm_params import joint_names_from_parameters

GROUP = ('arm.link_lengths', 'arm.com', 'arm.masses', 'arm.inertias', 'arm.passive_joints',
         'arm.joint_names')


def defaults(table):
    return {row.name: row.default for row in table}


def test_the_three_nodes_declare_the_same_group_with_their_own_defaults():
    tables = {'simulator': simulator_config.parameter_table(),
              'controller': controller_config.TABLE, 'trajectory': trajectory_config.TABLE}
    for name, table in tables.items():
        rows = {row.name: row for row in table if row.name in GROUP}
        assert set(rows) == set(GROUP), name
        assert rows['arm.passive_joints'].dynamic_typing, name  # a mask or joint numbers
        assert all(row.read_only for row in rows.values()), name
    # The simulator's default is the real arm, the others' the nominal model.
    assert arm_from_parameters(defaults(tables['simulator']), friction=True) == default_arm()
    for name in ('controller', 'trajectory'):
        assert arm_from_parameters(defaults(tables[name])) == nominal_arm('default'), name


def test_passive_joints_take_a_mask_or_joint_numbers():
    values = defaults(arm_rows(nominal_arm('default'), '', 'names', nominal=True))
    as_mask = arm_from_parameters({**values, 'arm.passive_joints': [False, True, False]})
    as_numbers = arm_from_parameters({**values, 'arm.passive_joints': [2]})
    assert as_mask == as_numbers and as_mask.passive == (False, True, False)
    with pytest.raises(ValueError):
        arm_from_parameters({**values, 'arm.passive_joints': [1, 2, 3]})  # nothing active


def test_joint_names_are_checked_once_for_every_node():
    values = {'arm.joint_names': ['a', 'b', 'c']}
    assert joint_names_from_parameters(values, 3) == ('a', 'b', 'c')
    with pytest.raises(ValueError, match='arm.joint_names has 2 names but the arm has 3 joints'):
        joint_names_from_parameters({'arm.joint_names': ['a', 'b']}, 3)
    with pytest.raises(ValueError, match=r"must be non-empty and unique \(got \['a', 'a', ''\]\)"):
        joint_names_from_parameters({'arm.joint_names': ['a', 'a', '']}, 3)


def test_friction_is_a_row_of_the_simulated_arm_only():
    rows = arm_rows(default_arm(), '', 'names', nominal=False, friction=True)
    assert 'arm.friction' in {row.name for row in rows}
    assert 'arm.friction' not in {row.name for row in controller_config.TABLE}
    values = {**defaults(rows), 'arm.friction': [0.1, 0.0, 0.0]}
    assert arm_from_parameters(values, friction=True).friction == (0.1, 0.0, 0.0)
