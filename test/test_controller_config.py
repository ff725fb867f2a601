"""Tests of nodes.controller_config: the controller's parameter table and what it builds."""

import pytest
from robust_adaptive_control.control.timing import TimingSettings
from robust_adaptive_control.nodes.controller_config import build_setup
from robust_adaptive_control.nodes.controller_config import law_gains
from robust_adaptive_control.nodes.controller_config import TABLE
from robust_adaptive_control.nodes.controller_config import timing_settings


def test_parameter_mapping_to_the_core_gains():
    values = {spec.name: spec.default for spec in TABLE}
    assert law_gains('cartesian', 'arm', values) == {
        'lam': (10.0, 10.0), 'k': (10.0, 10.0), 'torque_limit': (50.0, 50.0), 'eps_d': 0.01,
        'singular_torque_limit': 10.0, 'gamma': (2.0,) * 5, 'sigma': 0.05, 'eps': 0.05,
        'robust': True}
    assert set(law_gains('pd', 'arm', values)) == {'lam', 'k', 'torque_limit', 'eps_d',
                                                   'singular_torque_limit'}
    assert law_gains('mrac', 'joint', values)['q'] == (40.0, 0.0, 40.0)
    assert law_gains('pd', 'joint', values) == {'a0': 50.0, 'a1': 30.0, 'b': 150.0,
                                                'torque_limit': 10.0, 'kp': 5.0, 'kd': 0.6}
    setup = build_setup({**values, 'law': 'pd', 'model': 'joint'})
    assert setup.model == 'joint' and setup.law.gains.kp == 5.0
    with pytest.raises(ValueError, match="the law 'pd' needs the model"):
        build_setup({**values, 'law': 'pd'})
    with pytest.raises(ValueError, match="needs the model 'joint'"):
        build_setup({**values, 'law': 'mrac', 'model': 'arm'})
    with pytest.raises(ValueError, match='arm.passive_joints names joint 4'):
        build_setup({**values, 'arm.passive_joints': [4]})


def test_late_parameters_build_the_timing_thresholds():
    values = {spec.name: spec.default for spec in TABLE}
    assert timing_settings(values) == TimingSettings()  # the defaults agree with the core's
    changed = timing_settings({**values, 'late.age': 0.005, 'late.wall_clock': False})
    assert (changed.late_age, changed.wall_clock) == (0.005, False)
    with pytest.raises(ValueError, match='must not be below late_age'):
        timing_settings({**values, 'late.stale_age': 0.001})
