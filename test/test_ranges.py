"""Tests of dynamics.ranges: the physical range of every datum of the arm and the joint."""

from dataclasses import replace
import re

import pytest
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.ranges import ARM_RANGES
from robust_adaptive_control.dynamics.ranges import check_ranges
from robust_adaptive_control.dynamics.ranges import JOINT_RANGES
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams


@pytest.mark.parametrize('name', list(ARM_RANGES))
def test_each_arm_datum_is_refused_just_outside_its_range_and_accepted_at_its_ends(name):
    low, high, unit = ARM_RANGES[name]
    arm = default_arm()
    values = list(getattr(arm, name))
    for edge in (low, high):
        accepted = values[:]
        accepted[1] = edge
        kw = {name: tuple(accepted)}
        if name == 'lengths':  # the centre of mass must stay on the link
            kw['com'] = tuple(min(c, edge) for c in arm.com)
        replace(arm, **kw)
    refused = values[:]
    refused[1] = high * 1.01
    reason = f'{name}[1] (link 2) is {high * 1.01:g} {unit}; it must be within [{low:g}, {high:g}]'
    with pytest.raises(ValueError, match=re.escape(reason)):
        replace(arm, **{name: tuple(refused)})


@pytest.mark.parametrize('name', list(JOINT_RANGES))
def test_each_joint_datum_is_refused_outside_its_range(name):
    low, high, _ = JOINT_RANGES[name]
    SpaceJointParams(**{name: high})
    with pytest.raises(ValueError, match='^' + re.escape(f'{name} is {high * 2.0:g}') + '.*'
                                         + re.escape(f'within [{low:g}, {high:g}]')):
        SpaceJointParams(**{name: high * 2.0})


def test_the_defaults_are_inside_and_the_message_names_scalar_or_entry():
    check_ranges({'x': 1.0}, {'x': (0.0, 2.0, 'm')}, 'joint')
    with pytest.raises(ValueError, match=r'^x is 3 m; it must be within \[0, 2\] m$'):
        check_ranges({'x': 3.0}, {'x': (0.0, 2.0, 'm')}, 'joint')
    with pytest.raises(ValueError, match=r'^x\[2\] \(joint 3\) is -1 m'):
        check_ranges({'x': (1.0, 1.0, -1.0)}, {'x': (0.0, 2.0, 'm')}, 'joint')
