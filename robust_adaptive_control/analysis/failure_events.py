"""
Actuator failures in a recorded run: the failure, the switch, and the metrics around them.

A failure run (docs/failover.md) leaves three traces in a bag, all optional:

- ``simulator/status`` (``diagnostic_msgs/DiagnosticStatus``): ``failed_joints`` (joint names,
  comma-separated, ``''`` when none), ``failure_times`` (``name=seconds``, comma-separated),
  ``sim_time`` (s). The first message naming a failed joint gives the failed joint and its
  failure time (its ``failure_times`` entry, else the message's ``sim_time``).
- ``controller/failures`` (same type, published at each switch): ``failed_joints``,
  ``switch_time`` (s), ``source`` (``effort`` | ``status``), ``detection_latency_steps``,
  ``braking`` (``true`` | ``false``).
- ``controller/state`` signals of the fail-over law (:func:`.failover_signal_names`):
  ``failed_joint_<j>``, ``switch_time``, ``detection_latency_steps``, ``replan_action``
  (index in :data:`ACTIONS`), ``braking``.

:func:`failure_events` turns them into a dict like ``RunLog.events`` of
:mod:`robust_adaptive_control.scenarios`; :func:`failure_section` computes the metrics with
:func:`.failure_metrics.failure_metrics`, the code the headless runs
use. Values that cannot be read (``failure_times`` entry ``joint3=abc``, an unknown joint name)
are skipped with a warning sentence, never an exception.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
import math
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.analysis import metrics
from robust_adaptive_control.analysis.failure_metrics import failure_metrics
from robust_adaptive_control.planning.failure_replan import ACTIONS

Array = NDArray[np.float64]

STATUS_TOPIC = 'simulator/status'
FAILURES_TOPIC = 'controller/failures'
PLANNER_STATUS = 'trajectory: reference'
"""Name of the trajectory node's status in ``diagnostics`` (its ``failure_action`` value)."""
EVENT_KEYS = ('failure_time', 'failed_joint', 'failed_joint_name', 'failed_joints',
              'switch_time', 'detection_source', 'detection_latency_steps', 'braking',
              'decision_action', 'decision_reason')
"""Keys of :func:`failure_events` (all present, None where unknown, for a failure run)."""
SECTION_KEYS = (
    'failure_time', 'failed_joint', 'failed_joint_name', 'switch_time', 'detection_source',
    'detection_latency_steps', 'detection_delay', 'braking', 'decision_action',
    'decision_reason',
    'error_rms_before_failure', 'error_max_after_failure', 'error_at_switch',
    'error_rms_after_switch', 'recovery_time_1cm', 'passive_torque_max',
    'torque_peak_after_switch', 'theta_hat_jump')
"""Keys of :func:`failure_section`, in output order."""
_FROM_FAILURE = ('failure_time', 'detection_delay', 'error_max_after_failure',
                 'error_rms_before_failure', 'passive_torque_max')
STAMP_ROUND_OFF = 1e-9  # s: below one stamp nanosecond, a time difference is round-off
_THETA = tuple(f'theta_hat_{i}' for i in range(5))


class _Warnings(list):
    """Warning sentences, each kept once (a status repeats every second)."""

    def add(self, text: str) -> None:
        if text not in self:
            self.append(text)


def _names(value: str) -> list[str]:
    return [name.strip() for name in value.split(',') if name.strip()]


def _number(text: str | None) -> float | None:
    """Read a number from a status value: None when blank, NaN when it is not a number."""
    if text is None or not text.strip():
        return None
    try:
        return float(text)
    except ValueError:
        return math.nan


def _seconds(text: str | None, what: str, warnings: _Warnings) -> float | None:
    """Read a time (s) from its text; None (with a warning) when it is not a finite number."""
    value = _number(text)
    if value is None:
        return None
    if not math.isfinite(value):
        warnings.add(f'{what} {text!r} is not a time in seconds; ignored')
        return None
    return value


def _index(name: str, joint_names: Sequence[str], topic: str,
           warnings: _Warnings) -> int | None:
    if name in joint_names:
        return list(joint_names).index(name)
    warnings.add(f'{topic} names failed joint {name!r}, which is not a joint_states joint '
                 f'({", ".join(joint_names)}); ignored')
    return None


def _failure_times(text: str, warnings: _Warnings) -> dict[str, float | None]:
    """``failure_times`` (``name=seconds,...``) as ``{name: seconds}``; None: unreadable."""
    out: dict[str, float | None] = {}
    for entry in _names(text):
        name, sep, value = (part.strip() for part in entry.partition('='))
        if not sep or not name:
            warnings.add(f'{STATUS_TOPIC} failure_times entry {entry!r} is not name=seconds; '
                         'ignored')
            continue
        out[name] = _seconds(value, f'{STATUS_TOPIC} failure_times entry {entry!r}: the time',
                             warnings)
    return out


def status_events(rows: Sequence[Mapping[str, str]], joint_names: Sequence[str],
                  warnings: _Warnings) -> dict[str, Any]:
    """
    Find the first failure that ``simulator/status`` reports, and every joint it names.

    :param rows: the messages' ``values`` as ``{key: value}``, in log order.
    :param joint_names: ``joint_states`` names (index = joint).
    :param warnings: collects the sentences about values that could not be read.
    :return: ``failure_time`` (s), ``failed_joint`` (0-based), ``failed_joint_name`` and
        ``failed_joints`` (indices, in order of first report); empty if no failure.
    """
    out: dict[str, Any] = {}
    joints: list[int] = []
    for values in rows:
        failed = [(name, j) for name in _names(values.get('failed_joints', ''))
                  if (j := _index(name, joint_names, STATUS_TOPIC, warnings)) is not None]
        joints += [j for _, j in failed if j not in joints]
        if not failed or out:
            continue
        times = _failure_times(values.get('failure_times', ''), warnings)
        sim_time = _seconds(values.get('sim_time'), f'{STATUS_TOPIC} sim_time', warnings)
        known = {name: time if time is not None else sim_time
                 for name, time in ((name, times.get(name)) for name, _ in failed)}
        name, joint = min(failed, key=lambda item: (known[item[0]] is None,
                                                    known[item[0]] or 0.0))
        failure_time = known[name]
        if name in times and times[name] is None and sim_time is not None:
            warnings.add(f'{STATUS_TOPIC}: using the sim_time {sim_time:.9f} s of the message '
                         f'as the failure time of {name}')
        if failure_time is None:
            warnings.add(f'{STATUS_TOPIC}: no readable failure time of {name} (neither '
                         'failure_times nor sim_time)')
        out = {'failure_time': failure_time, 'failed_joint': joint, 'failed_joint_name': name}
    if out:
        out['failed_joints'] = joints
    return out


def _steps(text: str | None, warnings: _Warnings) -> int | None:
    value = _number(text)
    if value is None:
        return None
    if not (math.isfinite(value) and value >= 0 and value == int(value)):
        warnings.add(f'{FAILURES_TOPIC} detection_latency_steps {text!r} is not a step '
                     'count; ignored')
        return None
    return int(value)


def _flag(text: str | None, warnings: _Warnings) -> bool | None:
    if text is None or not text.strip():
        return None
    if text.strip().lower() in ('true', 'false'):
        return text.strip().lower() == 'true'
    warnings.add(f'{FAILURES_TOPIC} braking {text!r} is neither true nor false; ignored')
    return None


def controller_events(rows: Sequence[Mapping[str, str]], joint_names: Sequence[str],
                      warnings: _Warnings) -> dict[str, Any]:
    """
    Find the first switch that ``controller/failures`` reports.

    :param rows: the messages' ``values``, in log order.
    :param joint_names: ``joint_states`` names.
    :param warnings: collects the sentences about values that could not be read.
    :return: ``failed_joint``, ``failed_joints``, ``switch_time`` (s), ``detection_source``,
        ``detection_latency_steps``, ``braking`` (None where absent); empty if no switch.
    """
    for values in rows:
        failed = [j for name in _names(values.get('failed_joints', ''))
                  if (j := _index(name, joint_names, FAILURES_TOPIC, warnings)) is not None]
        if not failed:
            continue
        return {'failed_joint': failed[0], 'failed_joints': failed,
                'switch_time': _seconds(values.get('switch_time'),
                                        f'{FAILURES_TOPIC} switch_time', warnings),
                'detection_source': values.get('source') or None,
                'detection_latency_steps': _steps(values.get('detection_latency_steps'),
                                                  warnings),
                'braking': _flag(values.get('braking'), warnings)}
    return {}


def _first_finite(values: Array | None) -> int | None:
    if values is None:
        return None
    hits = np.flatnonzero(np.isfinite(values))
    return int(hits[0]) if hits.size else None


def signal_events(t: Array, signals: Mapping[str, Array],
                  joint_names: Sequence[str]) -> dict[str, Any]:
    """
    Find the first switch in the fail-over law's ``controller/state`` signals.

    :param t: step times (s), shape (N,).
    :param signals: signals by name, shape (N,) each, NaN where not recorded.
    :param joint_names: ``joint_states`` names.
    :return: ``failed_joint`` (the first ``failed_joint_<j>`` to reach 1), ``switch_time``
        (first finite ``switch_time``), and at the switch step ``detection_latency_steps``,
        ``braking``, ``decision_action`` (name in :data:`ACTIONS`); empty without a failure.
    """
    out: dict[str, Any] = {}
    flags = sorted((int(name.rsplit('_', 1)[1]), values) for name, values in signals.items()
                   if name.startswith('failed_joint_') and name.rsplit('_', 1)[1].isdigit()
                   and int(name.rsplit('_', 1)[1]) < len(joint_names))
    firsts = [(int(np.argmax(values > 0.5)), j) for j, values in flags if (values > 0.5).any()]
    if firsts:
        out['failed_joint'] = min(firsts)[1]
    k = _first_finite(signals.get('switch_time'))
    if k is None:
        return out
    out['switch_time'] = float(signals['switch_time'][k])
    k = int(np.searchsorted(t, out['switch_time'] - 1e-9))
    if k >= t.size:
        return out
    steps = signals.get('detection_latency_steps')
    if steps is not None and np.isfinite(steps[k]):
        out['detection_latency_steps'] = int(round(float(steps[k])))
    braking = signals.get('braking')
    if braking is not None and np.isfinite(braking[k]):
        out['braking'] = bool(braking[k] > 0.5)
    action = signals.get('replan_action')
    if action is not None and np.isfinite(action[k]) and 0 <= int(action[k]) < len(ACTIONS):
        out['decision_action'] = ACTIONS[int(action[k])]
    return out


def failure_events(status: Sequence[Mapping[str, str]], failures: Sequence[Mapping[str, str]],
                   t: Array, signals: Mapping[str, Array], joint_names: Sequence[str],
                   planner: Sequence[Mapping[str, str]] = ()
                   ) -> tuple[dict[str, Any], tuple[str, ...]]:
    """
    Merge the three sources into one events dict (keys :data:`EVENT_KEYS`).

    Failure time and failed joint from ``simulator/status``, else the failed joint from
    ``controller/failures``, else from the signals; the switch time from the signals, else
    ``controller/failures``; source, latency and braking from ``controller/failures``, else the
    signals; the planner's action from the signals (a law that re-plans itself), else from the
    trajectory node's first status in ``diagnostics`` that names one (``failure_action``, its
    message as ``decision_reason``).

    :param status: ``simulator/status`` values per message, log order.
    :param failures: ``controller/failures`` values per message, log order.
    :param t: step times (s), shape (N,).
    :param signals: ``controller/state`` signals aligned to the steps.
    :param joint_names: ``joint_states`` names.
    :param planner: the trajectory node's statuses with a ``failure_action`` (``values`` plus
        ``message``), log order.
    :return: ``(events, warnings)``; events is empty when no source shows a failure.
    """
    warnings = _Warnings()
    sim = status_events(status, joint_names, warnings)
    ctl = controller_events(failures, joint_names, warnings)
    sig = signal_events(t, signals, joint_names)
    if not (sim or ctl or sig):
        return {}, tuple(warnings)

    def pick(key: str, *sources: Mapping[str, Any]) -> Any:
        return next((s[key] for s in sources if s.get(key) is not None), None)

    events = dict.fromkeys(EVENT_KEYS)
    events.update(
        failure_time=sim.get('failure_time'),
        failed_joint=pick('failed_joint', sim, ctl, sig),
        switch_time=pick('switch_time', sig, ctl),
        detection_source=ctl.get('detection_source'),
        detection_latency_steps=pick('detection_latency_steps', ctl, sig),
        braking=pick('braking', ctl, sig),
        decision_action=sig.get('decision_action') or (planner[0]['failure_action']
                                                        if planner else None),
        decision_reason=planner[0].get('message') or None if planner else None)
    joint = events['failed_joint']
    events['failed_joint_name'] = None if joint is None else joint_names[joint]
    joints = list(sim.get('failed_joints', []))
    joints += [j for j in ctl.get('failed_joints', []) if j not in joints]
    events['failed_joints'] = joints or ([] if joint is None else [joint])
    if sim and ctl and sim['failed_joint'] != ctl['failed_joint']:
        warnings.add(f'{STATUS_TOPIC} reports {joint_names[sim["failed_joint"]]} failed first, '
                     f'{FAILURES_TOPIC} {joint_names[ctl["failed_joint"]]}; the metrics use '
                     f'{joint_names[sim["failed_joint"]]}')
    return events, tuple(warnings)


# ---------------------------------------------------------------- metrics


def _synthetic(t: Array, start: float | None, value: float | None) -> Array | None:
    """Build a signal: NaN before ``start``, ``value`` from it on (None if either is unknown)."""
    if start is None or value is None:
        return None
    return np.where(t >= start - 1e-9, float(value), math.nan)


def _signals(view: Any, events: Mapping[str, Any]) -> dict[str, Array]:
    """Copy the view's signals, filling in what :func:`.failure_metrics` reads where absent."""
    signals = dict(view.signals)
    nan = np.full(view.t.size, math.nan)
    switch = events['switch_time']
    if _first_finite(signals.get('switch_time')) is None:
        filled = _synthetic(view.t, switch, switch)
        signals['switch_time'] = nan if filled is None else filled
    if _first_finite(signals.get('detection_latency_steps')) is None:
        filled = _synthetic(view.t, switch, events['detection_latency_steps'])
        signals['detection_latency_steps'] = nan if filled is None else filled
    for name in _THETA:
        signals.setdefault(name, nan)
    return signals


def _rms(values: Array) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values ** 2))) if values.size else None


def failure_section(view: Any, events: Mapping[str, Any],
                    settled_from: float) -> dict[str, Any] | None:
    """
    Metrics of a failure run (keys :data:`SECTION_KEYS`, SI units), None without a failure.

    :param view: the run's rows with a tracking error: ``t`` (s), ``command`` (N m),
        ``applied`` (N m, torque applied over the step that starts at each row), ``signals``
        with ``e_x``, ``e_y`` (m) and, where recorded, the fail-over law's signals.
    :param events: from :func:`failure_events`.
    :param settled_from: start (s) of ``error_rms_before_failure`` (from the first row when
        the failure comes earlier).
    :return: the :func:`.failure_metrics` keys, plus ``error_rms_before_failure`` (RMS of
        ``||e||`` from ``settled_from`` to the failure), ``error_rms_after_switch`` (from the
        switch to the end) and the events. Without a failure time (no ``simulator/status``) the
        metrics start at the switch and the keys that need the failure are None.
    """
    if not events:
        return None
    t_fail, t_switch, joint = events['failure_time'], events['switch_time'], events['failed_joint']
    out: dict[str, Any] = dict.fromkeys(SECTION_KEYS)
    out.update({key: events[key] for key in SECTION_KEYS if key in events})
    start = t_fail if t_fail is not None else t_switch
    t = np.asarray(view.t, dtype=float)
    if start is None or t.size == 0 or start > t[-1] + 1e-9:
        return out
    log = SimpleNamespace(t=t, command=view.command, applied=view.applied,
                          signals=_signals(view, events))
    got = failure_metrics(log, start, 0 if joint is None else joint)
    if t_fail is None:
        got.update(dict.fromkeys(_FROM_FAILURE))
    if joint is None:
        got['passive_torque_max'] = None
    recovery = got['recovery_time_1cm']
    if recovery is not None and abs(recovery) < STAMP_ROUND_OFF:
        # Step times come from integer-ns stamps, the switch time from the law's float time.
        got['recovery_time_1cm'] = 0.0
    if events['detection_latency_steps'] is not None:
        got['detection_latency_steps'] = events['detection_latency_steps']
    err = np.hypot(view.signals['e_x'], view.signals['e_y'])
    if t_fail is not None:
        lower = settled_from if settled_from < t_fail else -math.inf
        got['error_rms_before_failure'] = _rms(err[(t >= lower - 1e-9) & (t < t_fail - 1e-9)])
    if got['switch_time'] is not None:
        got['error_rms_after_switch'] = metrics.rms_after(t, err, got['switch_time'])
    out.update({key: got[key] for key in SECTION_KEYS if key in got})
    return out
