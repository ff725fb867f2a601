"""
Closed-loop metrics with the stable keys of docs/theory.md section 3.1 (arrays in, JSON out).

The ``*_from_arrays`` functions take plain arrays (from a headless run or a bag); ``arm_metrics``
and ``mrac_metrics`` unpack a log with the layout of :class:`robust_adaptive_control.scenarios.
RunLog` (``t``, ``q``, ``qd``, ``command``, ``signals``, ``passive``). Values are plain JSON
types: floats, lists of floats, or None where a quantity is not available (no passive joint,
unknown real model, a law without estimates, an error that never settles).
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

ARM_KEYS = ('error_rms_after_2s', 'error_max_after_2s', 'settle_time_1cm', 'torque_peak',
            'passive_angle_range', 'passive_rate_max', 'det_min', 'det_min_nominal',
            'mismatch_max', 'theta_hat_final')
MRAC_KEYS = ('error_rms_after_20s', 'error_max_after_100s', 'input_peak', 'gains_final')
_TIME_SLACK = 1e-9  # s: t_k = k dt from round-off must still count as >= the window start


def _number(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _window(t: np.ndarray, values: np.ndarray, start: float) -> np.ndarray:
    return values[t >= start - _TIME_SLACK]


def rms_after(t: ArrayLike, err: ArrayLike, start: float) -> float | None:
    """RMS of ``err`` over ``t >= start`` (units of err); None if no sample lies there."""
    sel = _window(np.asarray(t, dtype=float), np.asarray(err, dtype=float), start)
    return _number(np.sqrt(np.mean(sel * sel))) if sel.size else None


def max_after(t: ArrayLike, err: ArrayLike, start: float) -> float | None:
    """Maximum of ``|err|`` over ``t >= start``; None if no sample lies there."""
    sel = _window(np.asarray(t, dtype=float), np.asarray(err, dtype=float), start)
    return _number(np.max(np.abs(sel))) if sel.size else None


def settle_time(t: ArrayLike, err: ArrayLike, band: float) -> float | None:
    """
    First time after which ``|err| < band`` holds to the end of the record.

    :param t: sample times (s), shape (N,).
    :param err: error magnitude, shape (N,).
    :param band: threshold (units of err).
    :return: the time (s); ``t[0]`` if it holds throughout; None if the last sample is outside.
    """
    t, err = np.asarray(t, dtype=float), np.abs(np.asarray(err, dtype=float))
    outside = np.nonzero(~(err < band))[0]
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    return None if last == t.size - 1 else float(t[last + 1])


def _min_or_none(values: ArrayLike | None) -> float | None:
    if values is None:
        return None
    values = np.abs(np.asarray(values, dtype=float))
    values = values[np.isfinite(values)]
    return float(values.min()) if values.size else None


def _max_or_none(values: ArrayLike | None) -> float | None:
    if values is None:
        return None
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.max()) if values.size else None


def _final(rows: ArrayLike | None) -> list[float] | None:
    """Return the last row whose values are all finite (a killed run's log ends without)."""
    if rows is None:
        return None
    values = np.asarray(rows, dtype=float)
    whole = np.flatnonzero(np.isfinite(values).all(axis=1)) if values.ndim == 2 else []
    row = values[whole[-1]] if len(whole) else values[-1]
    return [float(v) for v in row]


def arm_metrics_from_arrays(t: ArrayLike, error: ArrayLike, torque: ArrayLike,
                            passive_q: ArrayLike | None = None,
                            passive_qd: ArrayLike | None = None, det: ArrayLike | None = None,
                            det_nominal: ArrayLike | None = None,
                            mismatch: ArrayLike | None = None,
                            theta_hat: ArrayLike | None = None) -> dict[str, Any]:
    """
    Arm metrics of theory 3.1.

    :param t: sample times (s), shape (N,).
    :param error: tip error e = p - p_d (m), shape (N, 2), or its norm, shape (N,).
    :param torque: active torques tau_a (N m), shape (N, r).
    :param passive_q: angle of the (first) passive joint (rad), shape (N,), or None.
    :param passive_qd: its rate (rad/s), shape (N,), or None.
    :param det: |det(D_a D_a^T)| of the real model, shape (N,), or None.
    :param det_nominal: the same with the nominal model, shape (N,), or None.
    :param mismatch: ||D_a Dhat_a^+ - I||, shape (N,), or None (NaN entries are ignored).
    :param theta_hat: bound estimates, shape (N, 5), or None.
    :return: ``{key: value}`` for every key of :data:`ARM_KEYS`.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(error, dtype=float)
    err = np.linalg.norm(err, axis=1) if err.ndim == 2 else np.abs(err)
    torque = np.abs(np.asarray(torque, dtype=float)).reshape(t.size, -1)
    pq = None if passive_q is None else np.asarray(passive_q, dtype=float)
    return {
        'error_rms_after_2s': rms_after(t, err, 2.0),
        'error_max_after_2s': max_after(t, err, 2.0),
        'settle_time_1cm': settle_time(t, err, 0.01),
        'torque_peak': [float(v) for v in torque.max(axis=0)],
        'passive_angle_range': None if pq is None else [float(pq.min()), float(pq.max())],
        'passive_rate_max': None if passive_qd is None else float(np.max(np.abs(passive_qd))),
        'det_min': _min_or_none(det),
        'det_min_nominal': _min_or_none(det_nominal),
        'mismatch_max': _max_or_none(mismatch),
        'theta_hat_final': _final(theta_hat),
    }


def mrac_metrics_from_arrays(t: ArrayLike, error: ArrayLike, command: ArrayLike,
                             gains: ArrayLike | None = None) -> dict[str, Any]:
    """
    Single-joint metrics of theory 3.1.

    :param t: sample times (s), shape (N,).
    :param error: e = th - thm (rad), shape (N,).
    :param command: motor torque u (N m), shape (N,) or (N, 1).
    :param gains: adaptive gains (k0, k1, k2), shape (N, 3), or None (PD baseline).
    :return: ``{key: value}`` for every key of :data:`MRAC_KEYS`.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(error, dtype=float)
    return {
        'error_rms_after_20s': rms_after(t, err, 20.0),
        'error_max_after_100s': max_after(t, err, 100.0),
        'input_peak': float(np.max(np.abs(np.asarray(command, dtype=float)))),
        'gains_final': _final(gains),
    }


def _stack(signals: Mapping[str, np.ndarray], names: Sequence[str]) -> np.ndarray | None:
    if not all(n in signals for n in names):
        return None
    return np.column_stack([signals[n] for n in names])


def arm_metrics(log: Any) -> dict[str, Any]:
    """Arm metrics of a run log (see the module docstring for the layout)."""
    sig = log.signals
    passive = tuple(log.passive)
    j = passive[0] if passive else None
    return arm_metrics_from_arrays(
        log.t, _stack(sig, ('e_x', 'e_y')), log.command,
        passive_q=None if j is None else log.q[:, j],
        passive_qd=None if j is None else log.qd[:, j],
        det=sig.get('det_dadat'), det_nominal=sig.get('det_dadat_nominal'),
        mismatch=sig.get('mismatch'),
        theta_hat=_stack(sig, tuple(f'theta_hat_{i}' for i in range(5))))


def mrac_metrics(log: Any) -> dict[str, Any]:
    """Single-joint metrics of a run log (see the module docstring for the layout)."""
    sig = log.signals
    return mrac_metrics_from_arrays(log.t, sig['e'], log.command,
                                    gains=_stack(sig, ('k0', 'k1', 'k2')))


def metrics(log: Any) -> dict[str, Any]:
    """:func:`arm_metrics` or :func:`mrac_metrics`, by the log's model (``'arm'``/``'joint'``)."""
    return arm_metrics(log) if log.model == 'arm' else mrac_metrics(log)
