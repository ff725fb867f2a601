"""
Bag to run-log arrays: one recorded run as the arrays of a headless run, without ROS.

A bag recorded from the nodes (topics of the team interface contract) is read through
:mod:`robust_adaptive_control.recording.bag_reader` and turned into one row per control step
(distinct ``joint_states`` stamp, first message with that stamp), with the fields that
:func:`robust_adaptive_control.analysis.metrics.metrics` reads from a
:class:`~robust_adaptive_control.scenarios.RunLog` (``model``, ``t``, ``q``, ``qd``, ``command``,
``signals``, ``active``, ``passive``), so a bag and a headless run go through the same metric
code. :func:`.bag_metrics.bag_metrics` adds what only a bag has: the loop statistics of
:mod:`.loop_stats`.

Alignment rules (per step k, stamp t_k):

- ``command``: the ``effort_commands`` message answering the step: the step its answer tag
  names (``answers_ns:<stamp>``, what this package's controller writes); for an untagged
  command, where its values equal the unclipped command that ``controller/state`` logged for
  exactly one unsaturated step, that step (:func:`exact_command_stamps`); else by log-time
  order (the newest state received before it: a recorder that lags can misplace those). A
  step without one holds the previous command, as the simulator does (zeros before the first).
- ``signals``: the ``controller/state`` values (``name`` = signal, ``position`` = value) of the
  message stamped t_k; NaN where none was recorded.
- reference: the ``reference`` windows merged in log order into a
  :class:`~robust_adaptive_control.planning.reference_stream.ReferenceBuffer` and interpolated
  at t_k (NaN outside its span).
- tracking error: the recorded ``e_x, e_y`` (arm) or ``e`` (joint) where present, else
  computed: ``p - p_d`` with the forward kinematics of the arm data and the reference; for the
  joint ``th - thm`` with the reference model of theory 2.1 driven by the recorded r(t).
- ``det_dadat``, ``det_dadat_nominal``, ``mismatch``: computed from the recorded q with the
  given arm data (real, default theory 4.1) and nominal data (default pattern of theory 4.1).

Messages come raw from :func:`~robust_adaptive_control.recording.bag_reader.iter_raw` and are
parsed by :mod:`robust_adaptive_control.recording.cdr` (fixed layouts of the run's topic types;
several times faster than schema-driven decoding at one message per control step). The alignment
helpers are :mod:`.bag_alignment`, the metrics of a bag :mod:`.bag_metrics`.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Iterable
from collections.abc import Mapping
from dataclasses import dataclass
from dataclasses import field
import math
import os
from pathlib import Path
import struct
from typing import Any
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.analysis.bag_alignment import consistent_states
from robust_adaptive_control.analysis.bag_alignment import first_per_stamp
from robust_adaptive_control.analysis.bag_alignment import hold_last
from robust_adaptive_control.analysis.bag_alignment import mismatch_batch
from robust_adaptive_control.analysis.bag_alignment import reference_at
from robust_adaptive_control.analysis.bag_alignment import reference_model_output
from robust_adaptive_control.analysis.failure_events import failure_events
from robust_adaptive_control.analysis.failure_events import PLANNER_STATUS
from robust_adaptive_control.analysis.loop_stats import command_steps
from robust_adaptive_control.analysis.loop_stats import loop_stats
from robust_adaptive_control.analysis.loop_stats import LoopStats
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.kinematics import forward_kinematics_batch
from robust_adaptive_control.planning.reference_stream import ReferenceBuffer
from robust_adaptive_control.planning.reference_stream import Window
from robust_adaptive_control.planning.singularity import gram_det_batch
from robust_adaptive_control.recording.bag_reader import iter_raw
from robust_adaptive_control.recording.bag_reader import read_index
from robust_adaptive_control.recording.cdr import answered_stamp
from robust_adaptive_control.recording.cdr import JointStateParser
from robust_adaptive_control.recording.cdr import parse_diagnostic_array
from robust_adaptive_control.recording.cdr import parse_diagnostic_status
from robust_adaptive_control.recording.cdr import parse_float64_array
from robust_adaptive_control.recording.cdr import parse_joint_trajectory
from robust_adaptive_control.recording.cdr import parse_labelled_float64_array
from robust_adaptive_control.recording.cdr import parse_point_stamped
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.units import NS_PER_S

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

ROLES = {
    'joint_states': ('joint_states', 'sensor_msgs/msg/JointState'),
    'effort_commands': ('effort_commands', 'std_msgs/msg/Float64MultiArray'),
    'controller_state': ('controller/state', 'sensor_msgs/msg/JointState'),
    'reference': ('reference', 'trajectory_msgs/msg/JointTrajectory'),
    'end_effector': ('end_effector', 'geometry_msgs/msg/PointStamped'),
    'simulator_status': ('simulator/status', 'diagnostic_msgs/msg/DiagnosticStatus'),
    'controller_failures': ('controller/failures', 'diagnostic_msgs/msg/DiagnosticStatus'),
    'diagnostics': ('diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
}
"""Topic role -> (name relative to the run's namespace, expected message type)."""
MODELS = ('arm', 'joint')
DEFAULT_AFTER = {'arm': (2.0,), 'joint': (20.0, 100.0)}
"""Default start times (s) of the tracking-error windows (theory 3 / 3.1)."""
REAL_SOURCE = 'default real data (theory 4.1)'
THETA_NAMES = tuple(f'theta_hat_{i}' for i in range(5))
GAIN_NAMES = ('k0', 'k1', 'k2')


# ---------------------------------------------------------------- topics


def topic_map(topics: Iterable[str], namespace: str | None = None) -> dict[str, str | None]:
    """
    Find the run's topics: ``<namespace>/joint_states`` and its siblings.

    :param topics: the bag's topic names (fully qualified).
    :param namespace: the nodes' namespace (``''`` or ``/`` for none); None detects it from the
        one topic ending in ``joint_states``.
    :return: role (a key of :data:`ROLES`) -> topic name, None where the bag lacks it.
    :raises BagError: no (or no unique) ``joint_states`` topic.
    """
    available = sorted(set(topics))
    if namespace is None:
        found = [t for t in available if t == '/joint_states' or t.endswith('/joint_states')]
        if len(found) != 1:
            listing = ', '.join(available) or 'none'
            if not found:
                raise BagError(f'no joint_states topic in the bag (topics: {listing})')
            raise BagError(f'several joint_states topics ({", ".join(found)}): choose one '
                           'with --namespace')
        prefix = found[0][:-len('/joint_states')]
    else:
        prefix = '/' + namespace.strip('/') if namespace.strip('/') else ''
    out = {role: f'{prefix}/{rel}' for role, (rel, _) in ROLES.items()}
    out = {role: name if name in available else None for role, name in out.items()}
    if out['joint_states'] is None:
        raise BagError(f'no {prefix}/joint_states topic in the bag (topics: '
                       f'{", ".join(available) or "none"})')
    return out


def _check_types(roles: Mapping[str, str | None], types: Mapping[str, str]) -> None:
    for role, topic in roles.items():
        expected = ROLES[role][1]
        if topic is not None and types[topic] != expected:
            raise BagError(f'topic {topic} has type {types[topic]}; expected {expected}')


# ---------------------------------------------------------------- collecting messages


@dataclass
class _Stream:
    """Messages of one topic as plain lists, in log-time order."""

    log_ns: list[int] = field(default_factory=list)
    stamp_ns: list[int] = field(default_factory=list)
    rows: list[Any] = field(default_factory=list)


@dataclass
class _Collected:
    states: _Stream = field(default_factory=_Stream)
    names: tuple[str, ...] | None = None
    commands: _Stream = field(default_factory=_Stream)
    signals: dict[tuple[str, ...], _Stream] = field(default_factory=dict)
    buffer: ReferenceBuffer | None = None
    reference_names: tuple[str, ...] = ()
    end_effector: _Stream = field(default_factory=_Stream)
    status: _Stream = field(default_factory=_Stream)
    failures: _Stream = field(default_factory=_Stream)
    planner: _Stream = field(default_factory=_Stream)
    command_stamps: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    parse_states: JointStateParser = field(default_factory=JointStateParser)
    parse_signals: JointStateParser = field(default_factory=JointStateParser)


def _on_state(out: _Collected, log_ns: int, data: bytes) -> None:
    stamp, names, position, velocity, effort = out.parse_states(data)
    if out.names is None:
        out.names = names
    elif names != out.names:
        raise BagError(f'joint_states names change from {list(out.names)} to {list(names)}')
    row = (position, velocity, effort)
    if any(len(values) != len(names) for values in row):
        raise BagError(f'a joint_states message has {[len(v) for v in row]} position, velocity '
                       f'and effort values for {len(names)} joints')
    out.states.log_ns.append(log_ns)
    out.states.stamp_ns.append(stamp)
    out.states.rows.append(row)


def _on_command(out: _Collected, log_ns: int, data: bytes) -> None:
    labels, values = parse_labelled_float64_array(data)
    out.commands.log_ns.append(log_ns)
    out.commands.stamp_ns.append(answered_stamp(labels))
    out.commands.rows.append(values)


def _on_signals(out: _Collected, log_ns: int, data: bytes) -> None:
    stamp, names, values, _, _ = out.parse_signals(data)
    if len(values) != len(names):
        raise BagError(f'a controller/state message has {len(values)} values for '
                       f'{len(names)} names')
    stream = out.signals.setdefault(names, _Stream())
    stream.log_ns.append(log_ns)
    stream.stamp_ns.append(stamp)
    stream.rows.append(values)


def _on_reference(out: _Collected, log_ns: int, data: bytes) -> None:
    names, parts = parse_joint_trajectory(data)
    window = Window(*parts)
    if out.buffer is None:
        if not names:
            raise BagError('a reference message has no joint_names')
        out.buffer, out.reference_names = ReferenceBuffer(len(names)), names
    elif names != out.reference_names:
        raise BagError(f'reference joint_names change from {list(out.reference_names)} to '
                       f'{list(names)}')
    try:
        out.buffer.merge(window)
    except ValueError as err:
        raise BagError(f'a reference message is malformed: {err}') from err


def _on_end_effector(out: _Collected, log_ns: int, data: bytes) -> None:
    stamp, x, y = parse_point_stamped(data)
    out.end_effector.log_ns.append(log_ns)
    out.end_effector.stamp_ns.append(stamp)
    out.end_effector.rows.append((x, y))


def _on_status(out: _Collected, log_ns: int, data: bytes) -> None:
    out.status.log_ns.append(log_ns)
    out.status.rows.append(parse_diagnostic_status(data).values)


def _on_failures(out: _Collected, log_ns: int, data: bytes) -> None:
    out.failures.log_ns.append(log_ns)
    out.failures.rows.append(parse_diagnostic_status(data).values)


def _on_diagnostics(out: _Collected, log_ns: int, data: bytes) -> None:
    # Only the trajectory node's verdicts after a failure: its status names the planner's action.
    for status in parse_diagnostic_array(data):
        if status.name == PLANNER_STATUS and status.values.get('failure_action'):
            out.planner.log_ns.append(log_ns)
            out.planner.rows.append({**status.values, 'message': status.message})


_HANDLERS = {'joint_states': _on_state, 'effort_commands': _on_command,
             'controller_state': _on_signals, 'reference': _on_reference,
             'end_effector': _on_end_effector, 'simulator_status': _on_status,
             'controller_failures': _on_failures, 'diagnostics': _on_diagnostics}


def _collect(bag: str | os.PathLike, roles: Mapping[str, str | None]) -> _Collected:
    """Read and parse the messages of the run's topics, in log-time order."""
    out = _Collected()
    by_topic = {topic: _HANDLERS[role] for role, topic in roles.items() if topic is not None}
    topic = ''
    try:
        for item in iter_raw(bag, list(by_topic)):
            topic = item.topic
            by_topic[topic](out, item.log_time_ns, item.data)
    except (struct.error, UnicodeDecodeError, IndexError) as err:
        raise BagError(f'a {topic} message is malformed ({err})') from err
    # The tag names the answered state; without one (another controller), the values do.
    tagged = np.asarray(out.commands.stamp_ns, dtype=np.int64)
    out.command_stamps = np.where(tagged >= 0, tagged, exact_command_stamps(out))
    return out


# ---------------------------------------------------------------- the log


@dataclass(frozen=True, eq=False)
class MetricLog:
    """The :class:`~robust_adaptive_control.scenarios.RunLog` fields that the metrics read."""

    model: str
    t: Array
    q: Array
    qd: Array
    command: Array
    signals: dict[str, Array]
    active: tuple[int, ...]
    passive: tuple[int, ...]
    applied: Array | None = None


@dataclass(frozen=True, eq=False)
class BagLog:
    """
    One recorded run, one row per control step (see the module docstring for the rules).

    :param path: the bag (folder or file) as given.
    :param name: the bag's name (folder name, or file name without ``.mcap``).
    :param model: ``'arm'`` or ``'joint'``.
    :param joint_names: the ``joint_states`` names.
    :param topics: role -> topic (None where absent), see :data:`ROLES`.
    :param counts: messages recorded per topic (all topics of the bag).
    :param t: step times t_k (s), shape (N,).
    :param stamp_ns: step stamps (ns), shape (N,).
    :param q: joint angles (rad), shape (N, n).
    :param qd: joint rates (rad/s), shape (N, n).
    :param effort: torques applied over the step that ended at t_k (N m), shape (N, n).
    :param command: commanded torques of each step (N m), shape (N, r), held where missing;
        NaN throughout when ``effort_commands`` was not recorded.
    :param command_known: whether a command was recorded for the step, shape (N,).
    :param signals: controller signals by name, shape (N,) each (NaN where not recorded),
        plus the computed error and model signals.
    :param answered: whether the step was answered: a ``controller/state`` message was
        recorded for it or a tagged ``effort_commands`` message names it, (N,).
    :param reference_names: ``joint_names`` of the reference (``('x', 'y')`` or ``('r',)``).
    :param reference: reference positions at t_k, shape (N, d) (NaN outside its span).
    :param reference_rate: reference velocities at t_k, shape (N, d).
    :param p: tip position from q with the arm data (m), shape (N, 2); None for the joint.
    :param p_d: desired tip position (m), shape (N, 2); None for the joint.
    :param end_effector_t: ``end_effector`` stamps (s), shape (E,).
    :param end_effector: ``end_effector`` (x, y) (m), shape (E, 2).
    :param active: actuated joints (command columns).
    :param passive: passive joints.
    :param loop: loop statistics.
    :param arm: arm data used for the kinematics and ``det_min`` (None for the joint).
    :param nominal: nominal data used for ``det_min_nominal`` and ``mismatch_max``.
    :param arm_source: words saying where ``arm`` came from.
    :param nominal_source: words saying where ``nominal`` came from.
    :param events: the actuator failure, as ``RunLog.events``
        (:data:`~.failure_events.EVENT_KEYS`: ``failure_time``, ``failed_joint`` (0-based),
        ``switch_time``, ``detection_source``, ...), empty when the bag shows none.
    :param warnings: sentences about recorded values that could not be read (ignored).
    :param states_dropped: joint_states messages left out: ``non_finite``, ``inconsistent``
        (out of order, or stamped apart from the run's stream).
    """

    path: Path
    name: str
    model: str
    joint_names: tuple[str, ...]
    topics: dict[str, str | None]
    counts: dict[str, int]
    t: Array
    stamp_ns: IntArray
    q: Array
    qd: Array
    effort: Array
    command: Array
    command_known: NDArray[np.bool_]
    signals: dict[str, Array]
    answered: NDArray[np.bool_]
    reference_names: tuple[str, ...]
    reference: Array
    reference_rate: Array
    p: Array | None
    p_d: Array | None
    end_effector_t: Array
    end_effector: Array
    active: tuple[int, ...]
    passive: tuple[int, ...]
    loop: LoopStats
    arm: PlanarArmParams | None
    nominal: PlanarArmParams | None
    arm_source: str
    nominal_source: str
    events: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    states_dropped: dict[str, int] = field(default_factory=dict)

    def error(self) -> Array:
        """Tracking error per step: (N, 2) ``(e_x, e_y)`` (arm, m) or (N,) ``e`` (joint, rad)."""
        if self.model == 'arm':
            return np.column_stack([self.signals['e_x'], self.signals['e_y']])
        return self.signals['e']

    def error_norm(self) -> Array:
        """``||e||`` (arm, m) or ``|e|`` (joint, rad) per step, shape (N,)."""
        err = self.error()
        return np.linalg.norm(err, axis=1) if err.ndim == 2 else np.abs(err)

    def metric_log(self) -> MetricLog:
        """
        Select the rows that have a tracking error, as a RunLog-like view for the metrics.

        All rows where no step has one (no reference and no controller state recorded).
        """
        keep = np.isfinite(self.error_norm())
        if not keep.any():
            keep = np.ones(self.t.size, dtype=bool)
        return MetricLog(
            model=self.model, t=self.t[keep], q=self.q[keep], qd=self.qd[keep],
            command=self.command[keep],
            signals={name: values[keep] for name, values in self.signals.items()},
            active=self.active, passive=self.passive, applied=self.applied()[keep])

    def applied(self) -> Array:
        """
        Torque applied over the step that starts at each row (N m), shape (N, n).

        ``RunLog.applied``: the effort of the next row (the effort of a state is the torque of
        the step that ended there); the last row repeats its own effort (the bag ends before
        the next state), so a maximum over rows is one over recorded efforts.
        """
        if self.effort.shape[0] == 0:
            return self.effort.copy()
        return np.vstack([self.effort[1:], self.effort[-1:]])


def _states(raw: _Collected, path: Path) -> tuple[IntArray, IntArray, IntArray, Array,
                                                  dict[str, int], list[str]]:
    """
    Return the valid states: stamps, log times, step rows, values, and what was left out.

    Left out: non-finite states, and states outside the consistent stream
    (:func:`consistent_states`); as counts and sentences. Rows are the first message per stamp.
    """
    stamps = np.asarray(raw.states.stamp_ns, dtype=np.int64)
    logs = np.asarray(raw.states.log_ns, dtype=np.int64)
    if stamps.size == 0:
        raise BagError(f'bag {path} has no joint_states messages')
    every = np.asarray(raw.states.rows, dtype=float)
    finite = np.isfinite(every).all(axis=tuple(range(1, every.ndim)))
    valid = finite.copy()
    if finite.any():
        valid[np.flatnonzero(finite)] = consistent_states(stamps[finite], logs[finite])
    dropped = {'non_finite': int((~finite).sum()), 'inconsistent': int((finite & ~valid).sum())}
    notes = []
    if dropped['non_finite']:
        notes.append(f'{dropped["non_finite"]} joint_states message(s) with non-finite values '
                     'left out of the metrics')
    if dropped['inconsistent']:
        notes.append(f'{dropped["inconsistent"]} joint_states message(s) out of order or '
                     'stamped apart from the run (another publisher?) left out; the duration '
                     'and metrics come from the consistent part')
    if not valid.any():
        raise BagError(f'bag {path} has no joint_states message with finite values')
    stamps, logs, every = stamps[valid], logs[valid], every[valid]
    order = np.lexsort((logs, stamps))
    _, first = np.unique(stamps[order], return_index=True)
    rows = order[first]
    return stamps, logs, rows, every[rows], dropped, notes


def _signals(raw: _Collected, row_stamps: IntArray) -> tuple[dict[str, Array], Array]:
    """Signals by name aligned to the steps, and a 0/1 flag of a recorded controller state."""
    signals: dict[str, Array] = {}
    answered = np.zeros(row_stamps.size)
    for names, stream in raw.signals.items():
        stamps = np.asarray(stream.stamp_ns, dtype=np.int64)
        values = first_per_stamp(row_stamps, stamps, np.asarray(stream.rows, dtype=float))
        answered = np.maximum(answered, np.isfinite(values).any(axis=1))
        for j, name in enumerate(names):
            old = signals.get(name)
            signals[name] = values[:, j] if old is None else np.where(
                np.isfinite(old), old, values[:, j])
    return signals, answered


RAW_COMMAND_PREFIXES = ('tau_raw_', 'u_raw')
"""Signals holding a law's command before saturation (every law of the registry logs them)."""


def exact_command_stamps(raw: _Collected) -> IntArray:
    """
    Find the stamp each ``effort_commands`` message answers, where its values tell it exactly.

    A law's command equals its unclipped command (``tau_raw_<j>`` / ``u_raw`` of
    ``controller/state``) bit for bit in every step it did not saturate, so a command whose
    values are those of exactly one unsaturated step answers that step. Saturated steps, values
    shared by several steps (an arm at rest), zero-effort commands of the safety rules and runs
    without ``controller/state`` give -1 (the caller pairs those by log-time order).

    :param raw: the collected messages.
    :return: shape (C,), in the order of the recorded commands.
    """
    known: dict[tuple[float, ...], int] = {}
    for names, stream in raw.signals.items():
        columns = [i for i, name in enumerate(names) if name.startswith(RAW_COMMAND_PREFIXES)]
        if not columns or 'saturated' not in names:
            continue
        saturated = names.index('saturated')
        for stamp, row in zip(stream.stamp_ns, stream.rows, strict=True):
            if row[saturated] != 0.0:
                continue
            key = tuple(row[i] for i in columns)
            known[key] = stamp if known.get(key, stamp) == stamp else -1
    return np.array([known.get(tuple(row), -1) for row in raw.commands.rows], dtype=np.int64)


def _commands(raw: _Collected, stamps: IntArray, logs: IntArray, row_stamps: IntArray,
              width: int) -> tuple[Array, NDArray[np.bool_]]:
    if not raw.commands.rows:
        return np.full((row_stamps.size, width), math.nan), np.zeros(row_stamps.size, bool)
    widths = {len(row) for row in raw.commands.rows}
    if len(widths) != 1:
        raise BagError(f'effort_commands messages have {sorted(widths)} values; the run needs '
                       'one fixed length')
    values = np.asarray(raw.commands.rows, dtype=float)
    answered, paired = command_steps(stamps, logs, raw.commands.log_ns)
    exact = raw.command_stamps >= 0
    answered, paired = np.where(exact, raw.command_stamps, answered), paired | exact
    command = first_per_stamp(row_stamps, answered[paired], values[paired])
    known = np.all(np.isfinite(command), axis=1)
    return hold_last(command), known


def _merge(recorded: Array | None, computed: Array) -> Array:
    if recorded is None:
        return computed
    return np.where(np.isfinite(recorded), recorded, computed)


def _arm_data(n: int, width: int | None, real: PlanarArmParams | None,
              nominal_pattern: str) -> tuple[PlanarArmParams, PlanarArmParams]:
    real = default_arm() if real is None else real
    if real.n != n:
        raise BagError(f'the bag has {n} joints but the arm data has {real.n} links: give the '
                       'arm data of the recorded arm (--arm-yaml)')
    nominal = nominal_arm(nominal_pattern, real)
    if width is not None and width != real.r:
        if width != n:
            raise BagError(f'effort_commands carry {width} values but the arm data has '
                           f'{real.r} active joints of {n}')
        # One command per joint: the run had every joint actuated.
        real, nominal = real.with_passive((False,) * n), nominal.with_passive((False,) * n)
    return real, nominal


def _arm_signals(signals: dict[str, Array], q: Array, reference: Array, real: PlanarArmParams,
                 nominal: PlanarArmParams) -> tuple[Array, Array]:
    p = forward_kinematics_batch(real, q)
    p_d = np.column_stack([_merge(signals.get(f'p_d_{c}'), reference[:, i])
                           for i, c in enumerate('xy')])
    for i, c in enumerate('xy'):
        signals[f'e_{c}'] = _merge(signals.get(f'e_{c}'), p[:, i] - p_d[:, i])
    signals['det_dadat'] = gram_det_batch(real, q)
    signals['det_dadat_nominal'] = gram_det_batch(nominal, q)
    signals['mismatch'] = mismatch_batch(real, nominal, q)
    return p, p_d


def _joint_signals(signals: dict[str, Array], q: Array, buffer: ReferenceBuffer | None,
                   t: Array, dt: float, gains: MracGains) -> None:
    if np.isfinite(signals.get('e', np.full(t.size, math.nan))).all():
        return
    thm, thmd = reference_model_output(buffer, t, dt, gains)
    signals['thm'] = _merge(signals.get('thm'), thm)
    signals['thm_d'] = _merge(signals.get('thm_d'), thmd)
    signals['e'] = _merge(signals.get('e'), q[:, 0] - signals['thm'])


def bag_name(bag: str | os.PathLike) -> str:
    """Name a bag: its folder name, or its file name without ``.mcap``."""
    path = Path(bag)
    return path.stem if path.suffix == '.mcap' else (path.name or str(path))


class _Layout(NamedTuple):
    """What the model makes of the bag's joints: arm data, command columns, reference size."""

    model: str
    names: tuple[str, ...]
    real: PlanarArmParams | None
    nominal: PlanarArmParams | None
    active: tuple[int, ...]
    passive: tuple[int, ...]
    dimension: int


def _first(path: Path, topic: str | None, parse: Callable[[bytes], Any]) -> Any:
    """Parse the first message of a topic; None where the topic has none."""
    if topic is None:
        return None
    items = iter_raw(path, [topic])
    try:
        item = next(items, None)
        return None if item is None else parse(item.data)
    except (struct.error, UnicodeDecodeError) as err:
        raise BagError(f'a {topic} message is malformed ({err})') from err
    finally:
        items.close()


def _layout(path: Path, roles: Mapping[str, str | None], counts: Mapping[str, int],
            model: str | None, arm: PlanarArmParams | None, nominal_pattern: str) -> _Layout:
    """Check the first messages against the model before reading the whole bag."""
    if counts[roles['joint_states']] == 0:
        raise BagError(f'bag {path} has no joint_states messages')
    names = _first(path, roles['joint_states'], JointStateParser())[1]
    n = len(names)
    model = model or ('joint' if n == 1 else 'arm')
    if model == 'joint':
        if n != 1:
            raise BagError(f'the joint model needs one joint; joint_states has {n} '
                           f'({list(names)})')
        return _Layout(model, names, None, None, (0,), (), 1)
    command = _first(path, roles['effort_commands'], parse_float64_array)
    real, nominal = _arm_data(n, None if command is None else len(command), arm,
                              nominal_pattern)
    return _Layout(model, names, real, nominal, real.active, real.passive_indices, 2)


def read_bag_log(bag: str | os.PathLike, *, model: str | None = None,
                 namespace: str | None = None, arm: PlanarArmParams | None = None,
                 arm_source: str | None = None, nominal_pattern: str = 'default',
                 mrac_gains: MracGains | None = None) -> BagLog:
    """
    Read one bag into per-step arrays.

    :param bag: bag folder or ``.mcap`` file.
    :param model: ``'arm'`` or ``'joint'``; None detects it from the joint count (1: joint).
    :param namespace: the nodes' namespace; None detects it (see :func:`topic_map`).
    :param arm: the real arm data; default :func:`default_arm` (theory 4.1).
    :param arm_source: words naming where ``arm`` came from (for the report).
    :param nominal_pattern: nominal model pattern of theory 4.1 (``NOMINAL_PATTERNS``).
    :param mrac_gains: the reference model (a0, a1, b) used when a joint bag has no recorded
        error; default theory 4.2.
    :return: the :class:`BagLog`.
    :raises BagError: the bag cannot be read, is empty, lacks ``joint_states``, or its data do
        not fit the model (the message says which).
    """
    if model is not None and model not in MODELS:
        raise BagError(f'model must be one of {", ".join(MODELS)} (got {model!r})')
    if nominal_pattern not in planar_arm.NOMINAL_PATTERNS:
        raise BagError(f'unknown nominal pattern {nominal_pattern!r}; choose one of '
                       f'{", ".join(sorted(planar_arm.NOMINAL_PATTERNS))}')
    path = Path(bag)
    index = read_index(path)
    if index.message_count == 0:
        raise BagError(f'bag {path} is empty: it holds no messages')
    types = {ch.topic: index.type_of(ch) for ch in index.channels.values()}
    counts = {ch.topic: index.counts.get(cid, 0) for cid, ch in index.channels.items()}
    roles = topic_map(types, namespace)
    _check_types(roles, types)
    layout = _layout(path, roles, counts, model, arm, nominal_pattern)
    raw = _collect(path, roles)
    if raw.buffer is not None and len(raw.reference_names) != layout.dimension:
        raise BagError(f'the {layout.model} needs a reference of {layout.dimension} '
                       f'components; the bag has one with {list(raw.reference_names)}')
    return _build(path, raw, layout, roles, counts, index.end_ns, arm_source, nominal_pattern,
                  mrac_gains or MracGains())


def _build(path: Path, raw: _Collected, layout: _Layout, roles: Mapping[str, str | None],
           counts: Mapping[str, int], end_ns: int, arm_source: str | None,
           nominal_pattern: str, mrac_gains: MracGains) -> BagLog:
    stamps, logs, rows, values, dropped, notes = _states(raw, path)
    row_stamps = stamps[rows]
    t = row_stamps / NS_PER_S
    q, qd, effort = values[:, 0], values[:, 1], values[:, 2]
    command, known = _commands(raw, stamps, logs, row_stamps, len(layout.active))
    signals, answered = _signals(raw, row_stamps)
    # Answered: a controller state was recorded for the step, or a tagged command names it (a
    # recorder that lagged can lose one of the two; the tag alone proves the answer).
    tagged = np.asarray(raw.commands.stamp_ns, dtype=np.int64)
    answered = (answered > 0) | np.isin(row_stamps, tagged[tagged >= 0])
    ref_pos, ref_vel, _ = reference_at(raw.buffer, t, layout.dimension)
    loop = _loop(raw, stamps, logs, roles, end_ns)
    real, nominal = layout.real, layout.nominal
    if real is not None:
        p, p_d = _arm_signals(signals, q, ref_pos, real, nominal)
    else:
        p = p_d = None
        _joint_signals(signals, q, raw.buffer, t, loop.dt, mrac_gains)
    ee = raw.end_effector
    events, warnings = failure_events(raw.status.rows, raw.failures.rows, t, signals,
                                      layout.names, raw.planner.rows)
    return BagLog(
        path=path, name=bag_name(path), model=layout.model, joint_names=layout.names,
        topics=dict(roles), counts=dict(counts), t=t, stamp_ns=row_stamps, q=q, qd=qd,
        effort=effort, command=command, command_known=known, signals=signals,
        answered=answered, reference_names=raw.reference_names, reference=ref_pos,
        reference_rate=ref_vel, p=p, p_d=p_d,
        end_effector_t=np.asarray(ee.stamp_ns, dtype=np.int64) / NS_PER_S,
        end_effector=np.asarray(ee.rows, dtype=float).reshape(-1, 2), active=layout.active,
        passive=layout.passive, loop=loop, arm=real, nominal=nominal,
        arm_source='' if real is None else (arm_source or REAL_SOURCE),
        nominal_source='' if real is None else f'nominal pattern {nominal_pattern!r}',
        events=events, warnings=(*notes, *warnings), states_dropped=dropped)


def _loop(raw: _Collected, stamps: IntArray, logs: IntArray, roles: Mapping[str, str | None],
          end_ns: int) -> LoopStats:
    state_streams = list(raw.signals.values())
    answer_stamps = answer_logs = None
    if roles['controller_state'] is not None:
        answer_stamps = np.concatenate([np.asarray(s.stamp_ns, dtype=np.int64)
                                        for s in state_streams] or [np.zeros(0, np.int64)])
        answer_logs = np.concatenate([np.asarray(s.log_ns, dtype=np.int64)
                                      for s in state_streams] or [np.zeros(0, np.int64)])
    commands = None if roles['effort_commands'] is None else raw.commands.log_ns
    try:
        return loop_stats(stamps, logs, command_log_ns=commands, answer_stamp_ns=answer_stamps,
                          answer_log_ns=answer_logs, bag_end_ns=end_ns,
                          command_stamp_ns=raw.command_stamps if commands is not None else None)
    except ValueError as err:
        raise BagError(f'no loop statistics: {err}') from err
