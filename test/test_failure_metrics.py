"""Tests of analysis.failure_metrics: the metrics of a run with an actuator failure, by hand."""

from types import SimpleNamespace

import numpy as np
from numpy.testing import assert_allclose
import pytest
from robust_adaptive_control.analysis.failure_metrics import failure_metrics


def test_failure_metrics_by_hand():
    t = np.arange(10) * 0.1
    e_x = np.array([0.0, 0.0, 0.0, 0.02, 0.03, 0.015, 0.005, 0.004, 0.003, 0.002])
    switch = np.where(t >= 0.3 - 1e-9, 0.3, np.nan)
    theta = {f'theta_hat_{i}': np.linspace(0.0, 0.9, 10) for i in range(5)}
    log = SimpleNamespace(
        t=t, command=np.column_stack([np.arange(10.0), -np.arange(10.0), np.zeros(10)]),
        applied=np.column_stack([np.ones(10), np.ones(10), np.r_[np.ones(2), np.zeros(8)]]),
        signals={'e_x': e_x, 'e_y': np.zeros(10), 'switch_time': switch,
                 'detection_latency_steps': np.where(np.isnan(switch), np.nan, 3.0), **theta})
    m = failure_metrics(log, 0.2, 2)
    assert m['switch_time'] == 0.3 and m['detection_delay'] == pytest.approx(0.1)
    assert m['detection_latency_steps'] == 3.0 and m['error_at_switch'] == 0.02
    assert m['error_max_after_failure'] == 0.03 and m['passive_torque_max'] == 0.0
    assert m['recovery_time_1cm'] == pytest.approx(0.3)  # below 1 cm from t = 0.6 s on
    assert m['torque_peak_after_switch'] == [9.0, 9.0, 0.0]
    assert m['theta_hat_jump'] == pytest.approx(0.1)
    log.signals['switch_time'] = np.full(10, np.nan)
    never = failure_metrics(log, 0.2, 2)
    assert never['switch_time'] is None and never['recovery_time_1cm'] is None
    assert_allclose(never['error_max_after_failure'], 0.03)
