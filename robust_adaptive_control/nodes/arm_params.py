"""
The ``arm.*`` parameter group, once: its rows and its one reader, for every node that has it.

The simulator (the real arm), the controller (its nominal model) and the trajectory node (the
planner's nominal arm) declare the same rows with their own defaults and role words
(:func:`arm_rows`), and read them with :func:`arm_from_parameters` and
:func:`joint_names_from_parameters`: so ``arm.passive_joints`` takes a mask or 1-based joint
numbers on every node, and a value is checked in one place (the arm data by
:class:`..dynamics.planar_arm.PlanarArmParams`). No ROS.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
from typing import Any

from robust_adaptive_control.dynamics.planar_arm import passive_mask
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.settings import ParamSpec


def arm_rows(arm: PlanarArmParams, role: str, names_meaning: str, *,
             nominal: bool, friction: bool = False) -> list[ParamSpec]:
    """
    Return the rows of the ``arm.*`` group (all read-only), defaults from ``arm``.

    :param arm: the defaults (the real arm for the simulator, the nominal one otherwise).
    :param role: words that open each description, e.g. ``'arm: '`` or ``"planner's arm: "``.
    :param names_meaning: what ``arm.joint_names`` is for on this node.
    :param nominal: the masses and inertias are a model's estimates (mhat, Ihat).
    :param friction: include ``arm.friction`` (the simulated arm's viscous friction).
    """
    hat, which = ('hat', 'nominal ') if nominal else ('', '')
    rows = [
        ParamSpec('arm.link_lengths', list(arm.lengths),
                  f'{role}link lengths l_i (m), each in [0.001, 100]; their number is the '
                  'number of joints n', read_only=True),
        ParamSpec('arm.com', list(arm.com),
                  f'{role}distance from joint i to the centre of mass of link i, along the link '
                  '(m), in [0, l_i]', read_only=True),
        ParamSpec('arm.masses', list(arm.masses),
                  f'{role}{which}link masses m{hat}_i (kg), each in [0.001, 1e5]', read_only=True),
        ParamSpec('arm.inertias', list(arm.inertias),
                  f'{role}{which}link inertias about their centre of mass I{hat}_i (kg m^2), each '
                  'in [1e-10, 1e8]; the last passive link needs |1 - kappa| >= 0.05 '
                  '(docs/theory.md 1.3)', read_only=True),
        ParamSpec('arm.passive_joints', list(arm.passive),
                  f'{role}passive (free-swinging, unactuated) joints: a bool mask with one value '
                  'per joint, or a list of 1-based joint numbers; at least one joint stays '
                  'active', read_only=True, dynamic_typing=True),
    ]
    if friction:
        rows.append(ParamSpec(
            'arm.friction', [0.0] * arm.n,
            f'{role}viscous friction per joint (N m s/rad), each in [0, 1e4]; the fastest '
            'friction mode times the step must be at most 1 (docs/simulator.md)',
            read_only=True))
    rows.append(ParamSpec('arm.joint_names', [f'joint{i + 1}' for i in range(arm.n)],
                          f'{role}{names_meaning}; one unique, non-empty name per joint',
                          read_only=True))
    return rows


def _floats(values: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def arm_from_parameters(values: Mapping[str, Any], *, friction: bool = False) -> PlanarArmParams:
    """
    Build the arm of the ``arm.*`` values.

    :param friction: read ``arm.friction`` too (else the arm has none).
    :raises ValueError: with :class:`PlanarArmParams`' sentence, or for a bad passive split.
    """
    lengths = _floats(values['arm.link_lengths'])
    extra = {'friction': _floats(values['arm.friction'])} if friction else {}
    return PlanarArmParams(lengths=lengths, com=_floats(values['arm.com']),
                           masses=_floats(values['arm.masses']),
                           inertias=_floats(values['arm.inertias']),
                           passive=passive_mask(values['arm.passive_joints'], len(lengths)),
                           **extra)


def joint_names_from_parameters(values: Mapping[str, Any], n: int) -> tuple[str, ...]:
    """
    Return ``arm.joint_names``, checked: ``n`` names, none empty, all different.

    :raises ValueError: naming the parameter and what is wrong.
    """
    names = tuple(values['arm.joint_names'])
    if len(names) != n:
        raise ValueError(f'arm.joint_names has {len(names)} names but the arm has {n} joints')
    if any(not name for name in names) or len(set(names)) != n:
        raise ValueError(f'arm.joint_names must be non-empty and unique (got {list(names)})')
    return names
