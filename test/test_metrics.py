"""Metrics of docs/theory.md section 3.1 on arrays with hand-computed values."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from robust_adaptive_control.analysis.metrics import ARM_KEYS
from robust_adaptive_control.analysis.metrics import arm_metrics
from robust_adaptive_control.analysis.metrics import arm_metrics_from_arrays
from robust_adaptive_control.analysis.metrics import max_after
from robust_adaptive_control.analysis.metrics import metrics
from robust_adaptive_control.analysis.metrics import MRAC_KEYS
from robust_adaptive_control.analysis.metrics import mrac_metrics
from robust_adaptive_control.analysis.metrics import mrac_metrics_from_arrays
from robust_adaptive_control.analysis.metrics import rms_after
from robust_adaptive_control.analysis.metrics import settle_time

T = np.arange(5000) * 1e-3


def test_rms_and_max_windows():
    # ||e|| = 0.03 before 2 s, then alternating 0.003 / 0.004: RMS = sqrt((9 + 16) / 2) mm.
    err = np.where(T < 2.0, 0.03, np.where(np.arange(T.size) % 2 == 0, 0.003, 0.004))
    assert rms_after(T, err, 2.0) == pytest.approx(math.sqrt(12.5) * 1e-3)
    assert max_after(T, err, 2.0) == pytest.approx(0.004)
    assert max_after(T, -err, 2.0) == pytest.approx(0.004)
    assert rms_after(T, err, 10.0) is None
    # t = 2000 * 1e-3 must be inside the window despite round-off.
    assert max_after(np.arange(3) * 1.0, [5.0, 1.0, 2.0], 1.0) == 2.0


def test_settle_time():
    err = np.exp(-T / 0.1) * 0.07  # 0.07 e^{-t/0.1} < 0.01 from t = 0.1 ln 7
    assert settle_time(T, err, 0.01) == pytest.approx(0.1 * math.log(7.0), abs=1e-3)
    assert settle_time(T, np.full(T.size, 0.001), 0.01) == 0.0
    bumped = err.copy()
    bumped[3000] = 0.02
    assert settle_time(T, bumped, 0.01) == pytest.approx(3.001)
    bumped[-1] = 0.02
    assert settle_time(T, bumped, 0.01) is None


def test_arm_metrics_from_arrays():
    e = np.column_stack([np.full(T.size, 3e-3), np.full(T.size, 4e-3)])  # ||e|| = 5 mm
    tau = np.column_stack([np.sin(T), -3.0 * np.cos(T)])
    q3 = 1.5 + 0.5 * np.sin(T)
    out = arm_metrics_from_arrays(T, e, tau, passive_q=q3, passive_qd=0.5 * np.cos(T),
                                  det=np.full(T.size, 4.0) + T, det_nominal=7.0 + T,
                                  mismatch=np.where(T < 1.0, np.nan, 0.3),
                                  theta_hat=np.outer(T, np.ones(5)))
    assert tuple(out) == ARM_KEYS
    assert out['error_rms_after_2s'] == pytest.approx(5e-3)
    assert out['error_max_after_2s'] == pytest.approx(5e-3)
    assert out['settle_time_1cm'] == 0.0
    assert out['torque_peak'] == pytest.approx([np.abs(np.sin(T)).max(), 3.0])
    assert out['passive_angle_range'] == pytest.approx([q3.min(), q3.max()])
    assert out['passive_rate_max'] == pytest.approx(0.5)
    assert out['det_min'] == 4.0 and out['det_min_nominal'] == 7.0
    assert out['mismatch_max'] == pytest.approx(0.3)
    assert out['theta_hat_final'] == pytest.approx([T[-1]] * 5)
    json.dumps(out, allow_nan=False)


def test_arm_metrics_unknowns_are_none():
    out = arm_metrics_from_arrays(T, np.zeros(T.size), np.zeros((T.size, 2)),
                                  mismatch=np.full(T.size, np.nan))
    for key in ('passive_angle_range', 'passive_rate_max', 'det_min', 'det_min_nominal',
                'mismatch_max', 'theta_hat_final'):
        assert out[key] is None
    json.dumps(out, allow_nan=False)


def test_mrac_metrics_from_arrays():
    t = np.arange(150000) * 1e-3
    e = np.where(t < 20.0, 1.0, 0.1 * np.sign(np.sin(t)))
    e[t >= 100.0] *= 0.5
    u = 1.2 * np.sin(t)
    out = mrac_metrics_from_arrays(t, e, u[:, None], gains=np.column_stack([t, -t, 2 * t]))
    assert tuple(out) == MRAC_KEYS
    # RMS over t >= 20 s: 0.1 on [20, 100) and 0.05 on [100, 150) (|sign| = 1 almost surely).
    expected = math.sqrt((80.0 * 0.01 + 50.0 * 0.0025) / 130.0)
    assert out['error_rms_after_20s'] == pytest.approx(expected, rel=1e-3)
    assert out['error_max_after_100s'] == pytest.approx(0.05)
    assert out['input_peak'] == pytest.approx(1.2, rel=1e-6)
    assert out['gains_final'] == pytest.approx([t[-1], -t[-1], 2 * t[-1]])
    assert mrac_metrics_from_arrays(t, e, u)['gains_final'] is None


def test_metrics_from_log_layout():
    signals = {'e_x': np.full(T.size, 1e-3), 'e_y': np.zeros(T.size),
               'det_dadat': np.full(T.size, 2.0), 'det_dadat_nominal': np.full(T.size, 3.0),
               'mismatch': np.full(T.size, 0.2)}
    signals.update({f'theta_hat_{i}': np.full(T.size, float(i)) for i in range(5)})
    q = np.zeros((T.size, 3))
    q[:, 2] = np.linspace(1.5, 2.5, T.size)
    log = SimpleNamespace(model='arm', t=T, q=q, qd=np.ones((T.size, 3)),
                          command=np.ones((T.size, 2)), signals=signals, passive=(2,))
    out = arm_metrics(log)
    assert out == metrics(log)
    assert out['passive_angle_range'] == [1.5, 2.5] and out['theta_hat_final'] == [0, 1, 2, 3, 4]
    joint = SimpleNamespace(model='joint', t=T, command=np.ones((T.size, 1)),
                            signals={'e': np.zeros(T.size)})
    assert mrac_metrics(joint)['gains_final'] is None and metrics(joint)['input_peak'] == 1.0
