"""
``view_bag``: the live view of a recorded run, as a Foxglove MCAP file (and a figure).

Reads a bag without ROS and feeds its ``joint_states``, ``controller/state``,
``simulator/status`` and ``trajectory/path`` messages, in log order, to the same
:class:`..viewing.view_builder.ViewBuilder` the viewer node uses; a frame is taken every
``1/rate`` s of simulation time and logged on the same channels (``/view/scene``,
``/view/signals``) into an MCAP file through the Foxglove SDK. Opened in Foxglove with the
layout of ``share/robust_adaptive_control/layouts/view_layout.json``, it shows what the live
view showed (docs/viewing.md). ``--figure`` also draws three moments of the run (start, middle,
end; or ``--at`` times) as a PNG.

Exit status: 0 written; 1 the bag cannot be read or the output cannot be written (one line on
stderr); 2 bad arguments.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field
import math
import os
from pathlib import Path
import sys
from typing import Any

from robust_adaptive_control.analysis.bag_log import topic_map
from robust_adaptive_control.cli.analyze import load_arm_yaml
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.nodes.failure_status import FAILED_JOINTS_KEY
from robust_adaptive_control.nodes.failure_status import parse_failed_joints
from robust_adaptive_control.recording.bag_reader import iter_decoded
from robust_adaptive_control.recording.bag_reader import iter_raw
from robust_adaptive_control.recording.bag_reader import topic_types
from robust_adaptive_control.recording.cdr import JointStateParser
from robust_adaptive_control.recording.cdr import parse_diagnostic_status
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.units import NS_PER_S
from robust_adaptive_control.viewing.scene import DEFAULT_TRACE_TIME
from robust_adaptive_control.viewing.scene import marker_lines
from robust_adaptive_control.viewing.scene import SceneFrame
from robust_adaptive_control.viewing.view_builder import ViewBuilder
from robust_adaptive_control.viewing.view_builder import ViewSetup

PROG = 'view_bag'
DEFAULT_RATE = 30.0  # Hz of simulation time, as the live view
PATH_TOPIC = 'trajectory/path'
PATH_TYPE = 'visualization_msgs/msg/MarkerArray'


@dataclass
class BagView:
    """
    The frames of a bag.

    :param frames: (frame, record) at every ``1/rate`` s of simulation time.
    :param skipped: messages that could not be read (malformed), skipped.
    :param warnings: one sentence per kind of skipped message.
    """

    frames: list[tuple[SceneFrame, dict[str, Any]]] = field(default_factory=list)
    skipped: int = 0
    warnings: list[str] = field(default_factory=list)


def _setup(bag: str | os.PathLike, states: str, arm: PlanarArmParams,
           trace_time: float) -> ViewSetup:
    """Detect the plant from the first state (one joint: the joint) and fix what is drawn."""
    parse = JointStateParser()
    for msg in iter_raw(bag, states):
        try:
            _, names, *_ = parse(msg.data)
        except Exception:  # noqa: BLE001 - malformed bytes: the next state says the plant
            continue
        if len(names) == 1:
            return ViewSetup(model='joint', lengths=(), passive=(), joint_names=tuple(names),
                             trace_time=trace_time)
        if len(names) != arm.n:
            raise BagError(f'the bag has {len(names)} joints but the arm data has {arm.n} '
                           'links: give the arm data of the recorded arm (--arm-yaml)')
        return ViewSetup(model='arm', lengths=arm.lengths, passive=arm.passive,
                         joint_names=tuple(names), trace_time=trace_time)
    raise BagError(f'{bag}: no joint_states message')


def _paths(bag: str | os.PathLike, topic: str | None,
           problems: dict[str, str]) -> list[tuple[int, list]]:
    """Return the planner's paths of the bag, (log time, line strips), unreadable ones left out."""
    out: list[tuple[int, list]] = []
    if topic is None:
        return out
    try:
        for msg in iter_decoded(bag, topic):
            try:
                out.append((msg.log_time_ns, marker_lines(msg.message)))
            except (AttributeError, TypeError, ValueError) as err:
                problems.setdefault(topic, f'{topic}: not a MarkerArray path ({err})')
    except BagError as err:
        problems.setdefault(topic, f'{topic}: {err}')
    return out


def read_view(bag: str | os.PathLike, rate: float = DEFAULT_RATE, *,
              arm: PlanarArmParams | None = None, namespace: str | None = None,
              trace_time: float = DEFAULT_TRACE_TIME) -> BagView:
    """
    Build the view of a bag: a frame every ``1/rate`` s of simulation time.

    :param bag: bag folder or ``.mcap`` file.
    :param rate: frames per second of simulation time, > 0.
    :param arm: the recorded arm's data; default the real data of theory 4.1.
    :param namespace: the nodes' namespace; None detects it.
    :param trace_time: simulation time of tip trace (s).
    :raises BagError: the bag cannot be read or has no joint_states.
    """
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f'the rate must be > 0 Hz (got {rate})')
    roles = topic_map(topic_types(bag), namespace)
    states = roles['joint_states']
    prefix = states[:-len('/joint_states')]
    types = topic_types(bag)
    path_topic = f'{prefix}/{PATH_TOPIC}'
    if types.get(path_topic) != PATH_TYPE:
        path_topic = None
    setup = _setup(bag, states, arm or default_arm(), trace_time)
    builder = ViewBuilder(setup)
    view = BagView()
    problems: dict[str, str] = {}
    period = round(NS_PER_S / rate)
    due: int | None = None
    last_stamp = -1
    paths = _paths(bag, path_topic, problems)
    parse = JointStateParser()
    topics = [t for t in (states, roles['controller_state'], roles['simulator_status'])
              if t is not None]
    for msg in iter_raw(bag, topics):
        while paths and paths[0][0] <= msg.log_time_ns:
            builder.on_path(paths.pop(0)[1])
        try:
            if msg.topic == states:
                stamp, names, q, qd, effort = parse(msg.data)
                builder.on_state(stamp, names, q, qd, effort)
                if due is None or stamp < last_stamp:  # the first state, or after a reset
                    due = stamp
                last_stamp = stamp
                if stamp >= due:
                    built = builder.frame()
                    if built is not None:
                        view.frames.append(built)
                    due += period * ((stamp - due) // period + 1)
            elif msg.topic == roles['controller_state']:
                _, names, values, _, _ = parse(msg.data)
                builder.on_signals(names, values)
            else:
                values = parse_diagnostic_status(msg.data).values
                failed = None
                if setup.model == 'arm' and FAILED_JOINTS_KEY in values:
                    failed = parse_failed_joints(values[FAILED_JOINTS_KEY], setup.joint_names,
                                                 setup.passive)
                builder.on_status(values, failed)
        except (ValueError, IndexError) as err:
            view.skipped += 1
            problems.setdefault(msg.topic, f'{msg.topic}: {err}')
        except Exception as err:  # noqa: BLE001 - struct.error and the like: malformed bytes
            view.skipped += 1
            problems.setdefault(msg.topic, f'{msg.topic}: malformed message ({err})')
    view.warnings = list(problems.values())
    return view


def write_mcap(view: BagView, path: Path) -> Path:
    """
    Log the view's frames into a new MCAP file (the live view's channels and schemas).

    :raises FileExistsError: ``path`` exists.
    """
    from robust_adaptive_control.viewing.foxglove_scene import open_mcap
    from robust_adaptive_control.viewing.foxglove_scene import ViewChannels

    if path.exists():
        raise FileExistsError(f'{path} exists already: choose another --output')
    path.parent.mkdir(parents=True, exist_ok=True)
    channels = ViewChannels()
    writer = open_mcap(channels, str(path))
    try:
        for frame, record in view.frames:
            channels.log(frame, record)
    finally:
        writer.close()
        channels.close()
    return path


def pick_frames(view: BagView, times: Sequence[float] | None) -> list[SceneFrame]:
    """Return the frames nearest to ``times`` (s); None: the first, middle and last."""
    frames = [f for f, _ in view.frames]
    if not frames:
        return []
    if times is None:
        return [frames[0], frames[len(frames) // 2], frames[-1]]
    return [min(frames, key=lambda f: abs(f.stamp_ns / NS_PER_S - t)) for t in times]


def default_output(bag: Path) -> Path:
    """``<bag>_view.mcap`` beside the bag folder (or ``<name>_view.mcap`` for a file)."""
    bag = bag.resolve()
    stem = bag.stem if bag.suffix == '.mcap' else bag.name
    return bag.parent / f'{stem}_view.mcap'


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description='Write the live view of a recorded run as a Foxglove MCAP file '
                               '(open it in Foxglove with the shipped layout), optionally a '
                               'figure of it.')
    parser.add_argument('bag', type=Path, metavar='BAG', help='bag folder or .mcap file')
    parser.add_argument('-o', '--output', type=Path, metavar='FILE',
                        help='MCAP file to write (must not exist; default: <bag>_view.mcap '
                             'beside the bag)')
    parser.add_argument('--rate', type=float, default=DEFAULT_RATE, metavar='HZ',
                        help='frames per second of simulation time (default: %(default)s)')
    parser.add_argument('--trace-time', type=float, default=DEFAULT_TRACE_TIME, metavar='S',
                        help='simulation time of tip trace drawn (default: %(default)s)')
    parser.add_argument('--figure', type=Path, metavar='PNG',
                        help='also draw three frames of the run (start, middle, end) into PNG')
    parser.add_argument('--at', type=float, nargs='+', metavar='T',
                        help='with --figure: the simulation times (s) to draw instead')
    parser.add_argument('--namespace', help='namespace of the nodes (default: detected)')
    parser.add_argument('--arm-yaml', type=Path, metavar='FILE',
                        help='the recorded arm data: a simulator params file (default: the '
                             'real data of theory 4.1)')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``view_bag`` (see the module docstring for the exit status)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not (math.isfinite(args.rate) and args.rate > 0.0):
        parser.error(f'--rate must be > 0 (got {args.rate})')
    if not (math.isfinite(args.trace_time) and args.trace_time > 0.0):
        parser.error(f'--trace-time must be > 0 (got {args.trace_time})')
    if args.at is not None and args.figure is None:
        parser.error('--at needs --figure')
    output = args.output or default_output(args.bag)
    try:
        arm = None if args.arm_yaml is None else load_arm_yaml(args.arm_yaml)
        view = read_view(args.bag, args.rate, arm=arm, namespace=args.namespace,
                         trace_time=args.trace_time)
        if not view.frames:
            raise BagError(f'{args.bag}: no state could be drawn')
        write_mcap(view, output)
        if args.figure is not None:
            from robust_adaptive_control.viewing.figure import draw_frames

            name = args.bag.resolve().parent.name if args.bag.name == 'bag' else args.bag.name
            draw_frames(pick_frames(view, args.at), args.figure,
                        title=f'{name}: the live view, from above')
    except (BagError, ValueError, OverflowError, OSError) as err:
        print(f'{PROG}: error: {" ".join(str(err).split())}', file=sys.stderr)
        return 1
    for warning in view.warnings:
        print(f'{PROG}: warning: {warning} (skipped)', file=sys.stderr)
    print(f'{PROG}: wrote {len(view.frames)} frames to {output}'
          + (f' and the figure {args.figure}' if args.figure else ''), file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
