"""
Metrics of a run with an actuator failure (stable keys, SI units), from any run log.

The headless failure scenarios, the bags of failure runs (:mod:`.failure_events`) and the
failure bands (:mod:`.bands`) all measure a run with :func:`failure_metrics`; the fail-over law
itself is :mod:`..control.failover`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from robust_adaptive_control.analysis.metrics import settle_time

BAND_1CM = 0.01  # m: the error band of theory 5


def _first_after(t: np.ndarray, start: float) -> int:
    return int(np.searchsorted(t, start - 1e-9))


def failure_metrics(log: Any, failure_time: float, joint: int) -> dict[str, Any]:
    """
    Metrics of a run with an actuator failure (keys are stable, SI units).

    :param log: a run log (``t``, ``command``, ``applied``, ``signals`` with ``e_x``, ``e_y``,
        ``switch_time``, ``detection_latency_steps`` and ``theta_hat_0..4``).
    :param failure_time: when the actuator failed (s).
    :param joint: the failed joint (0-based).
    :return: ``failure_time``, ``switch_time`` (s, None if never), ``detection_delay`` (s),
        ``detection_latency_steps``, ``error_max_after_failure`` (m), ``error_at_switch`` (m),
        ``recovery_time_1cm`` (s after the switch until ||e|| < 1 cm holds to the end; 0 if it
        never left the band; None if it never returns), ``passive_torque_max`` (max |applied|
        of the failed joint from the failure on, N m), ``torque_peak_after_switch`` (per
        slot, N m), ``theta_hat_jump`` (largest change of theta_hat across the switch step).
    """
    t, sig = np.asarray(log.t, dtype=float), log.signals
    err = np.hypot(sig['e_x'], sig['e_y'])
    k_fail = _first_after(t, failure_time)
    switch = sig['switch_time'][np.isfinite(sig['switch_time'])]
    out: dict[str, Any] = {
        'failure_time': float(failure_time), 'switch_time': None, 'detection_delay': None,
        'detection_latency_steps': None,
        'error_max_after_failure': float(err[k_fail:].max()),
        'error_at_switch': None, 'recovery_time_1cm': None,
        'passive_torque_max': float(np.abs(np.asarray(log.applied)[k_fail:, joint]).max()),
        'torque_peak_after_switch': None, 'theta_hat_jump': None,
    }
    if switch.size == 0:
        return out
    t_switch = float(switch[0])
    k = _first_after(t, t_switch)
    theta = np.column_stack([sig[f'theta_hat_{i}'] for i in range(5)])
    settle = settle_time(t[k:], err[k:], BAND_1CM)
    out.update({
        'switch_time': t_switch, 'detection_delay': t_switch - float(failure_time),
        'detection_latency_steps': float(sig['detection_latency_steps'][k]),
        'error_at_switch': float(err[k]),
        'recovery_time_1cm': None if settle is None else settle - t_switch,
        'torque_peak_after_switch': [float(v) for v in
                                     np.abs(np.asarray(log.command)[k:]).max(axis=0)],
        'theta_hat_jump': float(np.abs(theta[k] - theta[k - 1]).max()) if k > 0 else 0.0,
    })
    return out
