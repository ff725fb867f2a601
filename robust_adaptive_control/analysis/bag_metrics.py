"""
The metrics of a recorded run: those of a headless run, plus what only a bag has (the loop).

:func:`bag_metrics` reads a :class:`..bag_log.BagLog` and returns the JSON-ready metrics
(docs/analysis.md lists them).
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.analysis import metrics
from robust_adaptive_control.analysis.bag_log import BagLog
from robust_adaptive_control.analysis.bag_log import DEFAULT_AFTER
from robust_adaptive_control.analysis.bag_log import MetricLog
from robust_adaptive_control.analysis.failure_events import failure_section

Array = NDArray[np.float64]


def _json_value(value: Any) -> Any:
    """Plain JSON types: numpy scalars to Python numbers, NaN and inf to None, tuples to lists."""
    if isinstance(value, Mapping):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_json_value(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def window_key(kind: str, start: float) -> str:
    """Metric key of an error window: ``error_rms_after_2s``, ``error_max_after_2.5s``."""
    return f'error_{kind}_after_{start:g}s'


def _window_metrics(view: MetricLog, error: Array, after: Sequence[float],
                    have: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for start in after:
        for kind, fn in (('rms', metrics.rms_after), ('max', metrics.max_after)):
            key = window_key(kind, start)
            if key not in have:
                out[key] = fn(view.t, error, float(start))
    return out


def _torque_rms(view: MetricLog) -> list[float | None]:
    start = float(view.t[0]) if view.t.size else 0.0
    return [metrics.rms_after(view.t, view.command[:, j], start)
            for j in range(view.command.shape[1])]


def _share(values: Array | None) -> float | None:
    if values is None:
        return None
    values = values[np.isfinite(values)]
    return float(np.mean(values > 0.5)) if values.size else None


def bag_metrics(log: BagLog, after: Sequence[float] | None = None) -> dict[str, Any]:
    """
    Metrics of a bag: theory 3.1 keys through :mod:`.metrics`, then the bag's own keys.

    :param log: the bag's :class:`BagLog`.
    :param after: start times (s) of the error windows; default :data:`DEFAULT_AFTER` of the
        model. The keys of theory 3.1 are always there; other start times add
        ``error_rms_after_<T>s`` and ``error_max_after_<T>s``.
    :return: ``{key: value}`` in a stable order, plain JSON types (None where unknown); an arm
        bag with an actuator failure adds ``actuator_failure``
        (:func:`.failure_events.failure_section`: failure and switch times, errors before and
        after, torques), absent otherwise.
    """
    view = log.metric_log()
    after = DEFAULT_AFTER[log.model] if after is None else tuple(after)
    out: dict[str, Any] = {'model': log.model}
    out.update(metrics.metrics(view))
    error = np.linalg.norm(np.column_stack([view.signals['e_x'], view.signals['e_y']]), axis=1) \
        if log.model == 'arm' else np.abs(view.signals['e'])
    out.update(_window_metrics(view, error, after, out))
    out['torque_rms' if log.model == 'arm' else 'input_rms'] = _torque_rms(view)
    out['saturation_share'] = _share(view.signals.get('saturated'))
    if log.model == 'arm':
        out['det_source'] = log.arm_source
        out['det_nominal_source'] = log.nominal_source
    out.update(log.loop.as_dict())
    out['control_steps'] = log.loop.control_steps
    out['duration'] = float(log.t[-1] - log.t[0]) if log.t.size else 0.0
    out['states_dropped'] = dict(log.states_dropped)
    if log.events and log.model == 'arm':
        out['actuator_failure'] = failure_section(view, log.events, DEFAULT_AFTER['arm'][0])
    return _json_value(out)
