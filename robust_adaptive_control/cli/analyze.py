"""
Command line: metrics, loop statistics and figures of recorded runs, read without ROS.

``analyze BAG [BAG ...]`` prints one table with a column per bag (theory 3.1 metrics, the loop
statistics, saturation share, torque RMS); ``--json`` prints ``{"<bag>": {...}}`` with the same
keys (a bag with an actuator failure adds an ``actuator_failure`` object, rows
``actuator_failure.<key>`` in the table); ``--plot DIR`` writes PNG figures (and overlaid
comparisons for several bags). Bags are read with the mcap library
(:mod:`robust_adaptive_control.recording.bag_reader`); nothing here imports rclpy.
docs/analysis.md defines every number.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from collections.abc import Sequence
import json
import os
from pathlib import Path
import sys
import textwrap
from typing import Any

from robust_adaptive_control.analysis.bag_log import bag_name
from robust_adaptive_control.analysis.bag_log import BagLog
from robust_adaptive_control.analysis.bag_log import MODELS
from robust_adaptive_control.analysis.bag_log import read_bag_log
from robust_adaptive_control.analysis.bag_metrics import bag_metrics
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import NOMINAL_PATTERNS
from robust_adaptive_control.dynamics.planar_arm import passive_mask
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.recording.errors import BagError
import yaml

PROG = 'analyze'
LATENCY_KEYS = ('latency_p50', 'latency_p99', 'latency_max')
NOTE_KEYS = ('det_source', 'det_nominal_source')
UNITS = {
    'model': '', 'settle_time_1cm': 's', 'torque_peak': 'N m', 'torque_rms': 'N m',
    'passive_angle_range': 'rad', 'passive_rate_max': 'rad/s', 'det_min': '-',
    'det_min_nominal': '-', 'mismatch_max': '-', 'theta_hat_final': '-', 'input_peak': 'N m',
    'input_rms': 'N m', 'gains_final': '-', 'saturation_share': '-', 'rate_achieved': 'Hz',
    'latency_p50': 'ms', 'latency_p99': 'ms', 'latency_max': 'ms', 'missed_steps': 'count',
    'dropped_messages': 'count', 'control_steps': 'count', 'duration': 's',
}
FAILURE = 'actuator_failure'
FAILURE_UNITS = {
    'failure_time': 's', 'failed_joint': 'index', 'switch_time': 's',
    'detection_latency_steps': 'count', 'detection_delay': 's', 'recovery_time_1cm': 's',
    'passive_torque_max': 'N m', 'torque_peak_after_switch': 'N m', 'theta_hat_jump': '-',
}
"""Units of the ``actuator_failure`` section (its ``error_*`` keys are in m)."""
NOTE_WIDTH = 99
ERROR_UNITS = {'arm': 'm', 'joint': 'rad'}
# Simulator parameter (config/simulator.yaml) -> PlanarArmParams field.
ARM_KEYS = {'arm.link_lengths': 'lengths', 'arm.com': 'com', 'arm.masses': 'masses',
            'arm.inertias': 'inertias', 'arm.passive_joints': 'passive',
            'arm.friction': 'friction'}
LATENCY_NOTE = ('latency = log time of the controller/state message with the stamp of a '
                'joint_states message (effort_commands paired by log order where controller/state '
                'is absent) minus the log time of the first joint_states message with that '
                'stamp; both as received by the recorder')


# ---------------------------------------------------------------- arm data from YAML


def _flatten(data: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            out.update(_flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def _ros_parameters(data: Any) -> dict[str, Any]:
    """Return the flat parameter map of a ROS params file (first node), or of the file."""
    if not isinstance(data, Mapping):
        raise ValueError('the arm YAML must be a map of parameters')
    for section in data.values():
        if isinstance(section, Mapping) and isinstance(section.get('ros__parameters'), Mapping):
            return _flatten(section['ros__parameters'])
    return _flatten(data)


def load_arm_yaml(path: str | os.PathLike) -> PlanarArmParams:
    """
    Arm data from a YAML file: a simulator params file (``config/simulator.yaml`` layout).

    Keys (``arm.link_lengths``, ``arm.com``, ``arm.masses``, ``arm.inertias``,
    ``arm.passive_joints``, ``arm.friction``) may be dotted or nested, at the top level or under
    ``<node>: ros__parameters:``; keys left out keep the default real data of theory 4.1.

    :param path: the YAML file.
    :return: the arm data.
    :raises ValueError: unreadable file, no arm key, or invalid data (the message says which).
    """
    try:
        data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f'cannot read the arm YAML {path}: {err}') from err
    params = _ros_parameters(data)
    given = {field: params[key] for key, field in ARM_KEYS.items() if key in params}
    if not given:
        raise ValueError(f'{path} has none of the arm keys {", ".join(ARM_KEYS)}')
    base = default_arm()
    fields = {name: getattr(base, name) for name in ARM_KEYS.values()}
    fields.update(given)
    n = len(fields['lengths'])
    fields['passive'] = passive_mask(fields['passive'], n)
    if 'friction' not in given and len(fields['friction']) != n:
        fields['friction'] = (0.0,) * n
    return PlanarArmParams(**fields)


# ---------------------------------------------------------------- analysis


def analyze_log(bag: str | os.PathLike, *, model: str | None = None,
                after: Sequence[float] | None = None, namespace: str | None = None,
                arm_yaml: str | os.PathLike | None = None,
                nominal_pattern: str = 'default') -> tuple[BagLog, dict[str, Any]]:
    """
    Read one bag and compute its metrics.

    :param bag: bag folder or ``.mcap`` file.
    :param model: ``'arm'``, ``'joint'`` or None (from the joint count).
    :param after: error-window start times (s); None for the model's defaults.
    :param namespace: the nodes' namespace; None detects it.
    :param arm_yaml: arm data file (simulator params); None for the default real data.
    :param nominal_pattern: nominal model pattern for ``det_min_nominal`` and ``mismatch_max``.
    :return: the per-step log and the metrics (plain JSON types).
    :raises BagError: the bag cannot be analysed; ValueError: invalid arm data.
    """
    arm = None if arm_yaml is None else load_arm_yaml(arm_yaml)
    log = read_bag_log(bag, model=model, namespace=namespace, arm=arm,
                       arm_source=None if arm_yaml is None else f'arm data of {arm_yaml}',
                       nominal_pattern=nominal_pattern)
    return log, bag_metrics(log, after)


def analyze_bag(bag: str | os.PathLike, **options: Any) -> dict[str, Any]:
    """
    Metrics of one bag, the ``analyze --json`` object of that bag (keys of theory 3.1 and more).

    :param bag: bag folder or ``.mcap`` file.
    :param options: ``model``, ``after``, ``namespace``, ``arm_yaml``, ``nominal_pattern`` as
        for :func:`analyze_log`.
    :return: ``{metric: value}``, plain JSON types.
    """
    return analyze_log(bag, **options)[1]


# ---------------------------------------------------------------- output


def unique_labels(bags: Sequence[str], labels: Sequence[str] | None) -> list[str]:
    """Column labels: the given ones, else bag names (the paths where names repeat)."""
    if labels:
        return list(labels)
    names = [bag_name(b) for b in bags]
    return names if len(set(names)) == len(names) else [str(b) for b in bags]


def format_value(value: Any, scale: float = 1.0) -> str:
    """Readable text of a metric value: 4 significant digits, lists in brackets, None as -."""
    if value is None:
        return '-'
    if isinstance(value, bool) or isinstance(value, str):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f'{value * scale:.4g}'
    return '[' + ', '.join(format_value(v, scale) for v in value) + ']'


def _unit(key: str, models: set[str]) -> str:
    section, dot, name = key.partition('.')
    if dot and section == FAILURE:
        return 'm' if name.startswith('error_') else FAILURE_UNITS.get(name, '')
    if key.startswith('error_'):
        return ' / '.join(ERROR_UNITS[m] for m in MODELS if m in models)
    return UNITS.get(key, '')


def format_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    """
    Lay out the metrics of several bags as a text table, one column per bag.

    :param results: label -> metrics (as from :func:`analyze_bag`).
    :return: the table with a header, one row per key (first-seen order; the ``actuator_failure``
        section as ``actuator_failure.<key>`` rows), and notes.
    """
    results = {label: _flat(metrics) for label, metrics in results.items()}
    keys: list[str] = []
    for metrics in results.values():
        keys.extend(k for k in metrics if k not in keys and k not in NOTE_KEYS)
    models = {str(m.get('model')) for m in results.values()}
    rows = [['metric', 'unit', *results]]
    for key in keys:
        scale = 1e3 if key in LATENCY_KEYS else 1.0
        rows.append([key, _unit(key, models),
                     *(format_value(m.get(key), scale) if key in m else '' for m in
                       results.values())])
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ['  '.join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
             for row in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    return '\n'.join(lines + [''] + _notes(results))


def _flat(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """Return the metrics with the ``actuator_failure`` section as ``<section>.<key>`` rows."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        if key == FAILURE and isinstance(value, Mapping):
            out.update({f'{FAILURE}.{name}': item for name, item in value.items()})
        else:
            out[key] = value
    return out


def _notes(results: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Write the notes under the table: arm data behind det_min (grouped), latency definition."""
    groups: dict[tuple[str, str], list[str]] = {}
    for label, metrics in results.items():
        if metrics.get('det_source'):
            key = (metrics['det_source'], metrics['det_nominal_source'])
            groups.setdefault(key, []).append(label)
    notes = [f'{", ".join(labels)}: det_min from the recorded q with the {real}; '
             f'det_min_nominal and mismatch_max with the {nominal}'
             for (real, nominal), labels in groups.items()]
    notes.append(LATENCY_NOTE)
    return [line for note in notes for line in textwrap.wrap(note, NOTE_WIDTH)]


def _check_labels(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.labels is not None and len(args.labels) != len(args.bags):
        parser.error(f'--labels needs one label per bag ({len(args.bags)}), got '
                     f'{len(args.labels)}')
    if args.labels is not None and len(set(args.labels)) != len(args.labels):
        parser.error('--labels must be distinct')


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser of ``analyze``."""
    parser = argparse.ArgumentParser(
        prog=PROG, description='Print the metrics and loop statistics of recorded runs (rosbag2 '
                               'MCAP bags, read without ROS) and draw their figures.')
    parser.add_argument('bags', nargs='+', metavar='BAG', help='bag folder or .mcap file')
    parser.add_argument('--labels', nargs='+', metavar='LABEL',
                        help='column label per bag (default: the bag names)')
    parser.add_argument('--json', action='store_true',
                        help='print {"<bag>": {metric: value}} as JSON instead of the table')
    parser.add_argument('--plot', type=Path, metavar='DIR',
                        help='write PNG figures into DIR (comparisons too for several bags)')
    parser.add_argument('--model', choices=MODELS,
                        help='arm or joint (default: from the joint_states count, 1 = joint)')
    parser.add_argument('--after', type=float, nargs='+', metavar='T',
                        help='start times (s) of the error RMS/max windows (default: 2 for the '
                             'arm, 20 and 100 for the joint)')
    parser.add_argument('--namespace', help='namespace of the nodes (default: detected)')
    parser.add_argument('--arm-yaml', type=Path, metavar='FILE',
                        help='real arm data for det_min and the kinematics: a simulator params '
                             'file (default: the real data of theory 4.1)')
    parser.add_argument('--nominal-pattern', choices=sorted(NOMINAL_PATTERNS), default='default',
                        help='nominal model for det_min_nominal and mismatch_max '
                             '(default: %(default)s)')
    return parser


def _error_line(bag: str, err: Exception) -> str:
    text = ' '.join(str(err).split())
    return f'{PROG}: error: {text}' if bag in text else f'{PROG}: error: {bag}: {text}'


def _plots(logs: Sequence[BagLog], labels: Sequence[str], folder: Path) -> list[Path]:
    # Imported here: matplotlib takes 0.6 s to import, which a run without figures (and the
    # demo's start) should not pay.
    from robust_adaptive_control.analysis.plots import plot_bag
    from robust_adaptive_control.analysis.plots import plot_comparison

    written = [path for log, label in zip(logs, labels, strict=True)
               for path in plot_bag(log, folder, label)]
    if len(logs) > 1:
        written += plot_comparison(logs, labels, folder)
    return written


def main(argv: list[str] | None = None) -> int:
    """
    Run ``analyze``.

    :param argv: arguments without the program name; default ``sys.argv[1:]``.
    :return: 0 on success (recorded values that could not be read are ignored, one
        ``analyze: warning:`` line each on stderr), 1 when a bag cannot be analysed or the
        figures cannot be written (one line on stderr); argparse exits with 2 on bad arguments.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_labels(parser, args)
    labels = unique_labels(args.bags, args.labels)
    logs, results = [], {}
    for bag, label in zip(args.bags, labels, strict=True):
        try:
            log, metrics = analyze_log(bag, model=args.model, after=args.after,
                                       namespace=args.namespace, arm_yaml=args.arm_yaml,
                                       nominal_pattern=args.nominal_pattern)
        except (BagError, ValueError, OSError) as err:
            print(_error_line(bag, err), file=sys.stderr)
            return 1
        for warning in log.warnings:
            print(f'{PROG}: warning: {bag}: {warning}', file=sys.stderr)
        logs.append(log)
        results[label] = metrics
    if args.json:
        print(json.dumps(results, indent=2, allow_nan=False))
    else:
        print(format_table(results))
    if args.plot is not None:
        try:
            written = _plots(logs, labels, args.plot)
        except OSError as err:
            print(f'{PROG}: error: cannot write the figures into {args.plot}: {err}',
                  file=sys.stderr)
            return 1
        print(f'{PROG}: wrote {len(written)} figures into {args.plot}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
