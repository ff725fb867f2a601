"""Tests of the view's signal records (viewing/signals.py)."""

import json
import math

import pytest
from robust_adaptive_control.viewing import signals

NAMES = ('joint1', 'joint2', 'joint3')
PASSIVE = (False, False, True)


def test_arm_record_from_state_signals_and_status():
    record = signals.arm_record(
        1.5, NAMES, PASSIVE, (0.1, 0.2, 0.3), (1.0, 2.0, 3.0), (4.0, 5.0, 0.0),
        {'e_x': 0.3, 'e_y': -0.4, 'theta_hat_0': 1.0, 'rho': 2.0, 'u_x': 9.0},
        {'loop_steps': '4000', 'loop_missed': '2', 'loop_latency_p50_us': '100',
         'loop_latency_p99_us': '700'})
    assert record == {
        't': 1.5, 'tip_error': pytest.approx(0.5), 'torque': {'joint1': 4.0, 'joint2': 5.0},
        'passive_angle': {'joint3': 0.3}, 'passive_rate': {'joint3': 3.0},
        'estimates': {'theta_hat_0': 1.0, 'rho': 2.0}, 'latency_p50_ms': 0.1,
        'latency_p99_ms': 0.7, 'missed_steps': 2.0, 'missed_pct': 0.05}
    json.dumps(record, allow_nan=False)


def test_unknown_values_are_null_never_nan():
    record = signals.arm_record(0.0, NAMES, PASSIVE, (0.1, 0.2, 0.3), (), (),
                                {'e_x': math.nan, 'e_y': 0.0, 'theta_hat_0': math.inf},
                                {'loop_steps': '0', 'loop_missed': 'x'})
    assert record['tip_error'] is None
    assert record['torque'] == {'joint1': None, 'joint2': None}
    assert record['passive_rate'] == {'joint3': None}
    assert record['estimates'] == {'theta_hat_0': None}
    assert record['missed_steps'] is None and record['missed_pct'] is None
    assert record['latency_p99_ms'] is None
    json.dumps(record, allow_nan=False)


def test_joint_record_compares_the_joint_with_its_model():
    record = signals.joint_record(2.0, 'joint1', 0.4, 1.25,
                                  {'e': 0.05, 'thm': 0.35, 'k0': 1.0, 'k2': 3.0}, {})
    assert record == {'t': 2.0, 'angle': 0.4, 'model_angle': 0.35, 'error': 0.05,
                      'torque': {'joint1': 1.25}, 'estimates': {'k0': 1.0, 'k2': 3.0},
                      'latency_p50_ms': None, 'latency_p99_ms': None, 'missed_steps': None,
                      'missed_pct': None}


def test_target_of_the_arm_laws_signals():
    assert signals.target_of({'p_d_x': 0.2, 'p_d_y': -0.1}) == (0.2, -0.1)
    assert signals.target_of({'p_d_x': 0.2}) is None
    assert signals.target_of({'p_d_x': math.nan, 'p_d_y': 0.0}) is None


def test_every_record_key_is_in_the_schema():
    arm = signals.arm_record(0.0, NAMES, PASSIVE, (0, 0, 0), (0, 0, 0), (0, 0, 0), {}, {})
    joint = signals.joint_record(0.0, 'j', 0.0, 0.0, {}, {})
    assert set(arm) | set(joint) == set(signals.SCHEMA['properties'])
