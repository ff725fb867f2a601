"""
The main job in one command: run a scenario over DDS, record it, stop cleanly, analyse the bag.

``demo`` (``make demo``, ``python -m robust_adaptive_control.cli.demo``) starts the
``recorder``, ``trajectory``, ``controller`` and ``simulator`` nodes as separate processes (or,
with ``--composed``, all in this process on one executor), on a ROS domain of their own and on
localhost only. The recorder starts first and the simulator last; the simulator waits until the
controller and the recorder listen to ``joint_states`` (``wait_for_subscribers``), so no message
of the run is lost. A progress line follows the simulation time. When the trajectory node exits
(its reference has ended) the demo stops the simulator and the controller, then the recorder,
which finishes the bag; then it analyses the bag (:func:`..cli.analyze.analyze_log`), prints the
metrics with the set-up that ran and the published and recorded message counts, and writes
``metrics.json`` and the figures. A node that dies stops the run: the others are stopped, the
demo says which node died and why (exit status or signal, the end of its log), still finishes
(or recovers) the bag, and exits with status 1.

The last line printed is the verdict (:func:`judge`): ``demo: PASS  <scenario> <mode>: ...`` or
``demo: FAIL  ...``, from the acceptance bands of the scenario's headless twin (runs of the
scenario's own length) and, in realtime, the loop's health at the plant (the simulator's
``final counts``: missed steps, command latency p99, overruns) against the thresholds
(:data:`MAX_MISSED_PCT`, :data:`MAX_LATENCY_P99_MS`, :data:`MAX_OVERRUNS_PCT`; options
``--max-missed``, ``--max-latency-p99``, ``--max-overruns``).

With ``--stall-controller T:D`` (realtime, separate processes) the demo injects a fault: at
simulation time T it stops the controller process (SIGSTOP) and D seconds of wall time later
lets it go on (SIGCONT; always sent, also when the run ends early or is interrupted). Such a run
is judged on the stall aims (:data:`STALL_MAX_TORQUE`, :data:`STALL_MAX_RATE`,
:data:`STALL_BACK_WITHIN`, figures of :func:`..analysis.stall.stall_metrics`) instead of the
bands and the realtime health.

Exit status: 0 the run completed and the verdict is PASS; 1 a node died, the run stalled or the
bag could not be analysed; 2 bad options (argparse), or a run folder that cannot be created; 3
the run completed but a band or a realtime health check failed (or a health figure was not
measured); 130 interrupted (Ctrl-C, SIGTERM).

Priorities (realtime): the loop is simulator <-> controller. Where SCHED_FIFO is permitted the
simulator loop runs at :data:`..launch_common.REALTIME_PRIORITY` and the controller one below
(:attr:`..launch_common.RealtimeSettings.controller_priority`); without SCHED_FIFO the recorder
and the trajectory node are started under ``nice -n 10`` (:func:`..launch_common.niceness`) and,
once every node is started, this process (the monitor) lowers its own threads by 10, with or
without SCHED_FIFO. docs/demo.md describes the options and the output folder.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from collections.abc import Iterator
from collections.abc import Mapping
from contextlib import contextmanager
from contextlib import nullcontext
from dataclasses import dataclass
from dataclasses import field
from dataclasses import replace
import json
import math
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import time
import traceback
from typing import Any
from typing import IO

from diagnostic_msgs.msg import DiagnosticStatus
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import get_rmw_implementation_identifier
from robust_adaptive_control.analysis.bands import BandResult
from robust_adaptive_control.analysis.bands import evaluate_bands
from robust_adaptive_control.analysis.bands import format_value
from robust_adaptive_control.analysis.bands import supplementary_metrics
from robust_adaptive_control.analysis.bands import text_table
from robust_adaptive_control.analysis.plots import plot_bag
from robust_adaptive_control.analysis.stall import BACK_UNDER_THRESHOLD
from robust_adaptive_control.analysis.stall import KEYS as STALL_KEYS
from robust_adaptive_control.analysis.stall import MIN_STALL_STEPS
from robust_adaptive_control.analysis.stall import stall_metrics
from robust_adaptive_control.analysis.stall import UNITS as STALL_UNITS
from robust_adaptive_control.cli.analyze import analyze_log
from robust_adaptive_control.cli.analyze import format_table
from robust_adaptive_control.cli.idle_spin import IdleSpinners
from robust_adaptive_control.domain import domain_environment
from robust_adaptive_control.domain import reserve_domain_id
from robust_adaptive_control.launch_common import CLOCK_PERIOD
from robust_adaptive_control.launch_common import config_file
from robust_adaptive_control.launch_common import DemoScenario
from robust_adaptive_control.launch_common import LOW_PRIORITY_NICE
from robust_adaptive_control.launch_common import niceness
from robust_adaptive_control.launch_common import node_parameters
from robust_adaptive_control.launch_common import NODES
from robust_adaptive_control.launch_common import REALTIME_PRIORITY
from robust_adaptive_control.launch_common import RealtimeSettings
from robust_adaptive_control.launch_common import SCENARIOS
from robust_adaptive_control.launch_common import SETTLE_TIME
from robust_adaptive_control.nodes.controller_node import ControllerNode
from robust_adaptive_control.nodes.recorder_node import RecorderNode
from robust_adaptive_control.nodes.simulator_node import SimulatorNode
from robust_adaptive_control.nodes.simulator_node import STATUS_QOS
from robust_adaptive_control.nodes.trajectory_node import TrajectoryNode
from robust_adaptive_control.recording.bag_reader import message_counts
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.names import stamped_path
from robust_adaptive_control.recording.recover import recover_bag
from rosgraph_msgs.msg import Clock as ClockMsg
import yaml

PROG = 'demo'
SIGINT_WAIT = 5.0  # s a node gets to stop after SIGINT, before SIGTERM
SIGTERM_WAIT = 3.0  # s after SIGTERM, before SIGKILL
RECORDER_WAIT = 30.0  # s the recorder gets to finish the bag after SIGINT
START_TIMEOUT = 120.0  # s (wall) for a node to come up, or the simulator to start
STALL_TIMEOUT = 30.0  # s (wall) without simulation progress before the run is given up
POLL_PERIOD = 0.1  # s between two looks at the processes and the progress
# s between the simulator's end and the controller's stop, so that the last state gets its
# answer: realtime well below the controller's 0.5 s state timeout (it would then send zeros);
# lockstep longer, for a loaded machine: with 0.5 s, two test suites running at once lost the
# last dozen answers of a lockstep run (the recorder, starved, had not received them yet when
# the controller stopped). The recorder, stopped last, then takes whatever DDS still holds for
# it (recorder_node.drain).
DRAIN_TIME = {'realtime': 0.2, 'lockstep': 3.0}
PROGRESS_EVERY = 5.0  # s between two progress lines when the output is not a terminal
# s the nodes get to stop on a terminal's Ctrl-C (sent to the whole process group) before the
# demo signals them itself: a second SIGINT while a node shuts down would end it abruptly.
INTERRUPT_GRACE = 2.0
LOG_TAIL_LINES = 12
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_BAD_RUN, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
# Realtime health of the loop, at the plant (the simulator's final counts); docs/demo.md says why.
MAX_MISSED_PCT = 0.5  # % of loop_steps whose command answered an older state, or none
MAX_LATENCY_P99_MS = 2.0  # ms from a state's publication to the command answering it, p99
MAX_OVERRUNS_PCT = 0.5  # % of steps: periods the simulator itself skipped
VERDICT_BANDS_NAMED = 3  # failed bands named in the verdict line (the rest are counted)
RECORDED_BY_SIMULATOR = ('joint_states', '/clock', 'end_effector')
SUMMARY = re.compile(r'final counts: (?P<pairs>.*)$')
# The aims of a stall run (--stall-controller), judged instead of the bands and the realtime
# health; docs/demo.md ("Stall injection") says why these values.
STALL_MAX_TORQUE = 15.0  # N m, largest |torque| applied after the resume
STALL_MAX_RATE = 10.0  # rad/s, largest |joint rate| after the resume
STALL_BACK_WITHIN = 2.0  # s after the resume by which the tip error stays below 1 cm
STALL_ERROR_THRESHOLD = BACK_UNDER_THRESHOLD  # m, the 1 cm of STALL_BACK_WITHIN
# /clock for the monitor: newest only, best effort (compatible with the simulator's reliable
# writer, which then never waits for this reader's acknowledgements).
MONITOR_CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                               reliability=ReliabilityPolicy.BEST_EFFORT,
                               durability=DurabilityPolicy.VOLATILE)


# ---------------------------------------------------------------- options


@dataclass(frozen=True)
class Thresholds:
    """
    The realtime health thresholds of the verdict (checked in realtime runs only).

    :param missed_pct: largest share of the plant's realtime steps whose applied command did not
        answer the state the step started from (% of ``loop_steps``).
    :param latency_p99_ms: largest p99 of the simulator-side latency from publishing a state to
        receiving the command that answers it (ms).
    :param overruns_pct: largest share of skipped periods (% of ``steps``).
    """

    missed_pct: float = MAX_MISSED_PCT
    latency_p99_ms: float = MAX_LATENCY_P99_MS
    overruns_pct: float = MAX_OVERRUNS_PCT

    def to_dict(self) -> dict[str, float]:
        """JSON form, with the units in the names."""
        return {'max_missed_pct': self.missed_pct, 'max_latency_p99_ms': self.latency_p99_ms,
                'max_overruns_pct': self.overruns_pct}


@dataclass(frozen=True)
class StallPlan:
    """
    The fault of ``--stall-controller T:D``: the controller process stopped for a while.

    :param at: simulation time at which the controller is stopped (SIGSTOP) (s), >= 0.
    :param duration: wall time it stays stopped before SIGCONT (s), > 0.
    """

    at: float
    duration: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.at) and self.at >= 0.0):
            raise ValueError(f'T must be a finite number >= 0 (got {self.at})')
        if not (math.isfinite(self.duration) and self.duration > 0.0):
            raise ValueError(f'D must be a finite number > 0 (got {self.duration})')

    @classmethod
    def parse(cls, text: str) -> StallPlan:
        """
        Read ``T:D`` (``1.5:2.0``: stop at 1.5 s of simulation time for 2 s of wall time).

        :raises ValueError: not two numbers separated by ``:``, T < 0, D <= 0, or non-finite.
        """
        parts = text.split(':')
        if len(parts) != 2:
            raise ValueError(f'expected T:D, two numbers separated by a colon (got {text!r})')
        try:
            at, duration = (float(part) for part in parts)
        except ValueError:
            raise ValueError(f'expected T:D, two numbers separated by a colon (got {text!r})'
                             ) from None
        return cls(at, duration)


@dataclass(frozen=True)
class DemoOptions:
    """
    What to run.

    :param scenario: the scenario (:data:`..launch_common.SCENARIOS`).
    :param duration: length of the reference (s).
    :param lockstep: one simulation step per command instead of wall-clock deadlines.
    :param composed: all nodes in this process on one executor instead of four processes.
    :param output: the run folder (created; must not exist).
    :param figures: write the figures.
    :param realtime: realtime priority and busy wait of the simulator.
    :param domain_id: ROS domain of the run; None: reserve a free one when it starts.
    :param clock_period: simulation time between two ``/clock`` messages (s).
    :param thresholds: the realtime health thresholds of the verdict.
    :param stall: the controller stall to inject (``--stall-controller``), None for none.
    :param idle_spin: realtime: keep every CPU awake with a SCHED_IDLE spinner
        (:mod:`.idle_spin`) while the run lasts.
    """

    scenario: DemoScenario
    duration: float
    lockstep: bool
    composed: bool
    output: Path
    figures: bool
    realtime: RealtimeSettings
    domain_id: int | None
    clock_period: float = CLOCK_PERIOD
    thresholds: Thresholds = Thresholds()
    stall: StallPlan | None = None
    idle_spin: bool = True

    @property
    def mode(self) -> str:
        """``lockstep`` or ``realtime``."""
        return 'lockstep' if self.lockstep else 'realtime'

    @property
    def run_time(self) -> float:
        """Simulation time until the trajectory node exits (s)."""
        return self.duration + SETTLE_TIME

    def parameters(self) -> dict[str, dict[str, Any]]:
        """Per node, the parameters on top of its config file (recorder output included)."""
        out = node_parameters(self.scenario, self.mode, duration=self.duration,
                              realtime=self.realtime, clock_period=self.clock_period)
        out['recorder']['output'] = str(self.bag)
        if self.composed and 'realtime_priority' in out['controller']:
            # One process: the controller would put every thread of it (the executor that
            # also runs the simulator, and the analysis afterwards) under SCHED_FIFO.
            out['controller']['realtime_priority'] = 0
        return out

    @property
    def bag(self) -> Path:
        """The bag folder."""
        return self.output / 'bag'

    @property
    def logs(self) -> Path:
        """The folder of the node logs."""
        return self.output / 'logs'


def fifo_permitted(priority: int = REALTIME_PRIORITY) -> bool:
    """Whether this process may use SCHED_FIFO at ``priority`` (tried, then undone)."""
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        return False
    os.sched_setscheduler(0, *before)
    return True




def default_output(root: Path = Path('runs')) -> Path:
    """``runs/<YYYYmmdd-HHMMSS>``, with ``-2``, ``-3`` ... when that folder exists."""
    return stamped_path('', root, '%Y%m%d-%H%M%S')


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser of ``demo``."""
    parser = argparse.ArgumentParser(
        prog=PROG, description='Run a scenario with the simulator, controller, trajectory and '
                               'recorder nodes over DDS, stop them when the reference ends, '
                               'and analyse the recorded bag.')
    parser.add_argument('--scenario', choices=sorted(SCENARIOS), default='arm_cartesian',
                        help='model and law: arm_cartesian, arm_pd (3-link arm, circle), '
                             'joint_mrac, joint_pd (space joint, sine), arm_failure, '
                             'arm_failure_joint2 (fully actuated arm that loses the actuator '
                             'of joint 3 / joint 2 at 2.5 s) (default: %(default)s)')
    parser.add_argument('--duration', type=float, metavar='S',
                        help="seconds of reference (default: the scenario's, 5 s for the "
                             'circle, 150 s for the sine); the run lasts 0.5 s longer')
    parser.add_argument('--lockstep', action='store_true',
                        help='one simulation step per controller answer (deterministic, as '
                             'fast as the nodes go) instead of real time at 1 kHz')
    parser.add_argument('--composed', action='store_true',
                        help='all nodes in this process on one executor instead of four '
                             'processes')
    parser.add_argument('--output', type=Path, metavar='DIR',
                        help='run folder to create (default: runs/<YYYYmmdd-HHMMSS>)')
    parser.add_argument('--no-figures', action='store_true', help='do not draw the figures')
    parser.add_argument('--no-idle-spin', action='store_true',
                        help='realtime: let idle CPUs halt (by default a SCHED_IDLE spinner per '
                             'CPU keeps them awake: an idle virtual CPU wakes late)')
    parser.add_argument('--realtime-priority', type=int, metavar='N',
                        help=f'SCHED_FIFO priority of the realtime simulator loop, 0 for the '
                             f'normal scheduler (default: {REALTIME_PRIORITY} where this user '
                             f'may use SCHED_FIFO, else 0)')
    parser.add_argument('--busy-wait', type=float, metavar='S',
                        help='part of each 1 ms period the realtime simulator polls instead of '
                             'sleeping (default: 0.0003 with a priority, 0 without)')
    parser.add_argument('--clock-period', type=float, metavar='S', default=CLOCK_PERIOD,
                        help='simulation time between two /clock messages; 0 publishes one '
                             'with every state (default: %(default)s)')
    parser.add_argument('--domain-id', type=int, metavar='ID',
                        help='ROS domain (default: $ROS_DOMAIN_ID, else a free one reserved for '
                             'the run, as ROS 2 tests do)')
    parser.add_argument('--max-missed', type=float, metavar='PCT', default=MAX_MISSED_PCT,
                        help="realtime verdict: largest share of the plant's steps whose "
                             'command did not answer the state the step started from, in %% '
                             '(default: %(default)s)')
    parser.add_argument('--max-latency-p99', type=float, metavar='MS',
                        default=MAX_LATENCY_P99_MS,
                        help='realtime verdict: largest p99 of the state-to-command latency at '
                             'the simulator, in ms (default: %(default)s)')
    parser.add_argument('--max-overruns', type=float, metavar='PCT', default=MAX_OVERRUNS_PCT,
                        help='realtime verdict: largest share of skipped periods, in %% of the '
                             'steps (default: %(default)s)')
    parser.add_argument('--stall-controller', metavar='T:D',
                        help='fault injection (realtime, separate processes): stop the '
                             'controller process (SIGSTOP) when the simulation time reaches T s, '
                             'let it go on (SIGCONT) D s of wall time later; the run is judged '
                             'on the stall aims instead of the bands and the realtime health')
    return parser


def parse_options(argv: list[str] | None) -> DemoOptions:
    """Parse the command line into :class:`DemoOptions` (argparse exits 2 on bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    scenario = SCENARIOS[args.scenario]
    if args.duration is not None and not args.duration > 0.0:
        parser.error(f'--duration must be positive (got {args.duration})')
    priority = args.realtime_priority
    if priority is None:
        priority = REALTIME_PRIORITY if fifo_permitted() else 0
    if not 0 <= priority <= 99:
        parser.error(f'--realtime-priority must be in 0..99 (got {priority})')
    realtime = RealtimeSettings.for_priority(priority)
    if args.busy_wait is not None:
        if not 0.0 <= args.busy_wait <= 1.0:
            parser.error(f'--busy-wait must be in 0..1 s (got {args.busy_wait})')
        realtime = replace(realtime, busy_wait=args.busy_wait)
    domain = args.domain_id
    if domain is None:
        env = os.environ.get('ROS_DOMAIN_ID', '')
        domain = int(env) if env.isdigit() else None  # reserved when the run starts
    if domain is not None and not 0 <= domain <= 232:
        parser.error(f'the ROS domain id must be in 0..232 (got {domain})')
    if not 0.0 <= args.clock_period <= 1.0:
        parser.error(f'--clock-period must be in 0..1 s (got {args.clock_period})')
    for option, value in (('--max-missed', args.max_missed),
                          ('--max-latency-p99', args.max_latency_p99),
                          ('--max-overruns', args.max_overruns)):
        if not (math.isfinite(value) and value >= 0.0):
            parser.error(f'{option} must be a finite number >= 0 (got {value})')
    thresholds = Thresholds(missed_pct=args.max_missed, latency_p99_ms=args.max_latency_p99,
                            overruns_pct=args.max_overruns)
    duration = args.duration or scenario.duration
    stall = None
    if args.stall_controller is not None:
        try:
            stall = StallPlan.parse(args.stall_controller)
        except ValueError as err:
            parser.error(f'--stall-controller: {err}')
        if args.lockstep or args.composed:
            parser.error('--stall-controller needs a realtime run of separate processes (not '
                         '--lockstep, not --composed): it stops the controller process')
        if stall.at >= duration + SETTLE_TIME:
            parser.error(f'--stall-controller: T = {stall.at:g} s is not before the end of the '
                         f'run ({duration + SETTLE_TIME:g} s of simulation time)')
    output = args.output if args.output is not None else default_output()
    if output.exists():
        parser.error(f'the run folder {output} exists already: choose another --output')
    return DemoOptions(scenario=scenario, duration=duration,
                       lockstep=args.lockstep, composed=args.composed, output=output,
                       figures=not args.no_figures, realtime=realtime, domain_id=domain,
                       clock_period=args.clock_period, thresholds=thresholds, stall=stall,
                       idle_spin=not args.no_idle_spin)


# ---------------------------------------------------------------- parameters as arguments


def format_parameter(value: Any) -> str:
    """Write a value as ``--ros-args -p name:=value`` text (YAML; doubles keep a point)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(format_parameter(v) for v in value) + ']'
    if isinstance(value, str) and _yaml_retypes(value):
        return "'" + value.replace("'", "''") + "'"  # a string that YAML would read otherwise
    return str(value)


def _yaml_retypes(text: str) -> bool:
    """Return True when YAML would not read ``text`` back as that same string ('1', 'true')."""
    try:
        return yaml.safe_load(text) != text
    except yaml.YAMLError:
        return True


def ros_arguments(node: str, overrides: Mapping[str, Any]) -> list[str]:
    """``--ros-args --params-file config/<node>.yaml -p name:=value ...``."""
    args = ['--ros-args', '--params-file', str(config_file(node))]
    for name, value in overrides.items():
        args += ['-p', f'{name}:={format_parameter(value)}']
    return args


def parse_summary(text: str) -> dict[str, int]:
    """
    Read the simulator's ``final counts: key=value ...`` line (the last one in ``text``).

    :return: counter name -> value; empty when there is no such line. A pair whose value is
        not an integer (``scheduler=normal``, ``nan``) or that has no ``=`` is left out.
    """
    pairs: dict[str, int] = {}
    for line in text.splitlines():
        match = SUMMARY.search(line)
        if match:
            pairs = {}
            for item in match['pairs'].split():
                key, sep, value = item.partition('=')
                if sep and re.fullmatch(r'[+-]?\d+', value):
                    pairs[key] = int(value)
    return pairs


# ---------------------------------------------------------------- progress


class Progress:
    """
    The progress line: ``t = 2.31 / 5.50 s`` of simulation time.

    On a terminal the line is rewritten in place; otherwise a new line is written every
    :data:`PROGRESS_EVERY` s.

    :param total: the run's simulation time (s).
    :param stream: where to write (standard error).
    """

    def __init__(self, total: float, stream: IO[str]) -> None:
        self.total = total
        self.stream = stream
        self.tty = stream.isatty()
        self._last_print = float('-inf')
        self._last = (time.monotonic(), 0.0)
        self._speed = 0.0
        self._width = 0

    def update(self, sim_time: float, note: str = '') -> None:
        """Show ``sim_time`` (s) and the speed (simulated s per wall s) with ``note``."""
        now = time.monotonic()
        then, before = self._last
        if now - then >= 1.0:
            self._speed = (sim_time - before) / (now - then)
            self._last = (now, sim_time)
        line = (f't = {sim_time:6.2f} / {self.total:.2f} s  ({self._speed:4.2f} x real time)'
                f'{"  " + note if note else ""}')
        if self.tty:
            self.stream.write('\r' + line.ljust(self._width))
            self._width = len(line)
        elif now - self._last_print >= PROGRESS_EVERY:
            self.stream.write(line + '\n')
            self._last_print = now
        else:
            return
        self.stream.flush()

    def close(self) -> None:
        """End the line (terminal)."""
        if self.tty and self._width:
            self.stream.write('\n')
            self.stream.flush()
            self._width = 0


# ---------------------------------------------------------------- runs


@dataclass
class RunResult:
    """
    How a run went.

    :param ended: the reference ended (the trajectory node exited normally).
    :param failure: why the run failed (a dead node, a stall), None if it did not.
    :param interrupted: SIGINT or SIGTERM reached the demo.
    :param counts: the simulator's final counters (:func:`parse_summary`), if known.
    :param notes: things worth saying about the stop (a node that needed SIGKILL ...).
    :param recorder_ok: the recorder finished the bag itself.
    :param nice: niceness per node as measured while the run went (``demo``: this process's
        monitor); None for a node whose process was gone.
    :param stall: a stall run's injection as it went (:meth:`ControllerStall.to_dict`), None
        without ``--stall-controller``.
    :param controller_counts: a stall run's controller ``final counts`` (``stalls`` ...).
    """

    ended: bool = False
    failure: str | None = None
    interrupted: bool = False
    counts: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    recorder_ok: bool = True
    nice: dict[str, int | None] = field(default_factory=dict)
    stall: dict[str, Any] | None = None
    controller_counts: dict[str, int] = field(default_factory=dict)


class StopFlag:
    """Set by SIGINT or SIGTERM while installed (a context manager)."""

    def __init__(self) -> None:
        self.is_set = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._set)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _set(self, signum: int, frame: Any) -> None:
        self.is_set = True


def child_environment(domain_id: int) -> dict[str, str]:
    """Return the nodes' environment: this one, on the run's domain (domain_environment)."""
    env = domain_environment(domain_id)
    env.update(PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    return env


def describe_exit(code: int) -> str:
    """``exit status 1`` or ``killed by SIGKILL`` for a ``Popen.returncode``."""
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exit status {code}'


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    """Return the last ``lines`` lines of a log file, indented (empty if none)."""
    try:
        text = path.read_text(encoding='utf-8', errors='replace')
    except OSError:
        return ''
    return '\n'.join('    ' + line for line in text.splitlines()[-lines:])


class NodeProcess:
    """
    One node in its own process, its output in ``logs/<name>.log``.

    :param name: the node name (a key of :data:`..launch_common.NODES`).
    :param args: its ``--ros-args ...``.
    :param log: its log file.
    :param env: its environment.
    :param nice: niceness to add to the process (``nice -n``), 0 for none. ``nice`` executes
        the node in its place (the process is the node's); without a ``nice`` program the
        demo raises the niceness of the new process itself, right after starting it.
    """

    def __init__(self, name: str, args: list[str], log: Path, env: Mapping[str, str],
                 nice: int = 0) -> None:
        self.name = name
        self.log = log
        command = [sys.executable, '-m', f'robust_adaptive_control.nodes.{name}_node', *args]
        nice_program = shutil.which('nice', path=env.get('PATH')) if nice else None
        if nice_program is not None:
            command = [nice_program, '-n', str(nice), *command]
        with open(log, 'w', encoding='utf-8') as out:
            out.write('$ ' + ' '.join(command) + '\n')
            out.flush()
            self.popen = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, env=dict(env))
        if nice and nice_program is None:
            try:
                os.setpriority(os.PRIO_PROCESS, self.popen.pid,
                               os.getpriority(os.PRIO_PROCESS, self.popen.pid) + nice)
            except OSError:
                pass

    def niceness(self) -> int | None:
        """Return the process's niceness now (its main thread's), None once it is gone."""
        if self.poll() is not None:
            return None
        try:
            return os.getpriority(os.PRIO_PROCESS, self.popen.pid)
        except OSError:
            return None

    def poll(self) -> int | None:
        """Return the exit status, or None while it runs."""
        return self.popen.poll()

    def interrupt(self) -> None:
        """Send SIGINT (a node's Ctrl-C: it stops cleanly) if it still runs."""
        if self.poll() is None:
            self.popen.send_signal(signal.SIGINT)

    def finish(self, wait: float = SIGINT_WAIT) -> str | None:
        """
        Wait for the end after :meth:`interrupt`; SIGTERM, then SIGKILL, after timeouts.

        :param wait: seconds to wait after SIGINT.
        :return: None after a clean stop (exit status 0), else what happened.
        """
        escalation = ((None, wait), (signal.SIGTERM, SIGTERM_WAIT), (signal.SIGKILL, None))
        for sig, timeout in escalation:
            if sig is not None:
                self.popen.send_signal(sig)
            try:
                code = self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
            if sig is not None:
                return (f'{self.name} did not stop within {wait:g} s of SIGINT: sent '
                        f'{sig.name}, {describe_exit(code)}')
            return None if code == 0 else f'{self.name} stopped with {describe_exit(code)}'
        raise AssertionError('unreachable: SIGKILL ends every process')

    def death(self) -> str:
        """Say how it ended, with the end of its log."""
        return (f'the {self.name} node died ({describe_exit(self.popen.returncode)}); the end '
                f'of {self.log}:\n{log_tail(self.log)}')


class ControllerStall:
    """
    The ``--stall-controller`` fault: SIGSTOP to the controller, SIGCONT a wall time later.

    SIGSTOP once the simulation time reaches ``plan.at``, SIGCONT ``plan.duration`` s of wall
    time after it. Plain Python: the run feeds it the simulation time and sends the signals.

    :param plan: when and for how long.
    :param send: sends a signal to the controller process (``send(signal.SIGSTOP)``).
    :param clock: wall clock (s), monotonic.
    """

    def __init__(self, plan: StallPlan, send: Callable[[int], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.plan = plan
        self._send = send
        self._clock = clock
        self.stopped_at_sim: float | None = None
        self.resumed_at_sim: float | None = None
        self.stopped_wall: float | None = None
        self.stopped_for: float | None = None
        self.resumed_early = False

    @property
    def stopped(self) -> bool:
        """The controller is stopped now (SIGSTOP sent, SIGCONT not yet)."""
        return self.stopped_wall is not None and self.stopped_for is None

    def update(self, sim_time: float | None) -> None:
        """
        Act on the simulation time seen now (s; None before the first ``/clock``).

        Sends SIGSTOP once ``sim_time >= plan.at``, SIGCONT once ``plan.duration`` of wall time
        has passed since; at most one of each.
        """
        if self.stopped_wall is None:
            if sim_time is not None and sim_time >= self.plan.at:
                self._send(signal.SIGSTOP)
                self.stopped_wall = self._clock()
                self.stopped_at_sim = sim_time
        elif self.stopped and self._clock() - self.stopped_wall >= self.plan.duration:
            self.resume(sim_time)

    def wait_time(self) -> float | None:
        """Wall time until the SIGCONT is due (s, >= 0), None while none is pending."""
        if not self.stopped:
            return None
        return max(0.0, self.stopped_wall + self.plan.duration - self._clock())

    def resume(self, sim_time: float | None, early: bool = False) -> bool:
        """
        Send SIGCONT if the controller is stopped (always safe to call; sends it only once).

        :param sim_time: the simulation time seen now (s), recorded as ``resumed_at_sim``.
        :param early: the run ends (or failed) before ``plan.duration`` was over.
        :return: whether SIGCONT was sent now.
        """
        if not self.stopped:
            return False
        try:
            self._send(signal.SIGCONT)
        finally:
            self.stopped_for = self._clock() - self.stopped_wall
            self.resumed_at_sim = sim_time
            self.resumed_early = early and self.stopped_for < self.plan.duration
        return True

    def to_dict(self) -> dict[str, Any]:
        """Return the set-up record: ``at``, ``for`` (s), the simulation times seen."""
        return {'at': self.plan.at, 'for': self.plan.duration,
                'stopped_at_sim': self.stopped_at_sim, 'resumed_at_sim': self.resumed_at_sim,
                'stopped_for_wall': self.stopped_for, 'resumed_early': self.resumed_early}


class MonitorNode(Node):
    """
    The demo's own node: follows ``simulator/status`` and looks at the ROS graph.

    :param follow_clock: also follow the simulation time on ``/clock`` (:attr:`sim_time`;
        the trigger of ``--stall-controller``). Off otherwise: no extra reader for the run.
    :param kwargs: passed to ``Node.__init__`` (``context``).
    """

    def __init__(self, follow_clock: bool = False, **kwargs: Any) -> None:
        super().__init__('demo_monitor', **kwargs)
        self.status: dict[str, str] = {}
        self.sim_time: float | None = None
        self.create_subscription(DiagnosticStatus, 'simulator/status', self._on_status,
                                 STATUS_QOS)
        if follow_clock:
            self.create_subscription(ClockMsg, '/clock', self._on_clock, MONITOR_CLOCK_QOS)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)

    def _on_status(self, msg: DiagnosticStatus) -> None:
        self.status = {item.key: item.value for item in msg.values}

    def _on_clock(self, msg: ClockMsg) -> None:
        t = msg.clock.sec + msg.clock.nanosec * 1e-9
        if self.sim_time is None or t > self.sim_time:
            self.sim_time = t

    @property
    def started(self) -> bool:
        """The simulator has published a status after its start condition held."""
        return bool(self.status) and self.status.get('command') != 'waiting_for_subscribers'

    def spin(self, timeout: float) -> None:
        """Serve the subscription for at most ``timeout`` s."""
        self._executor.spin_once(timeout_sec=timeout)

    def has_node(self, name: str) -> bool:
        """Whether a node of that name is in the graph."""
        return name in self.get_node_names()

    def has_publisher(self, topic: str, node: str) -> bool:
        """Whether ``node`` publishes ``topic`` (relative names resolve here)."""
        infos = self.get_publishers_info_by_topic(self.resolve_topic_name(topic))
        return any(info.node_name == node for info in infos)

    def has_subscriber(self, topic: str, node: str) -> bool:
        """Whether ``node`` subscribes to ``topic``."""
        infos = self.get_subscriptions_info_by_topic(self.resolve_topic_name(topic))
        return any(info.node_name == node for info in infos)

    def note(self) -> str:
        """Describe the run for the progress line: step and, in realtime, the overruns."""
        status = self.status
        if not status:
            return ''
        text = f'step {status.get("step", "?")}'
        if status.get('mode') == 'realtime':
            text += f', overruns {status.get("overruns", "?")}'
        return text

    def destroy_node(self) -> None:
        """Remove the node from its executor, then destroy it."""
        self._executor.remove_node(self)
        self._executor.shutdown(timeout_sec=1.0)
        super().destroy_node()


def lower_own_priority(increment: int) -> int:
    """
    Add ``increment`` to the niceness of every thread of this process (the DDS threads too).

    On Linux niceness is per thread (``setpriority(PRIO_PROCESS, 0)`` changes the calling
    thread only), so each thread in ``/proc/self/task`` is set; threads started later inherit
    their creator's. It cannot be undone without privileges: call it after the last child that
    must keep the normal niceness has been started.

    :return: the calling thread's niceness afterwards.
    """
    task = Path('/proc/self/task')
    threads = [int(t) for t in os.listdir(task)] if task.is_dir() else [0]
    for tid in threads:
        try:
            os.setpriority(os.PRIO_PROCESS, tid,
                           min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment))
        except OSError:  # a thread that has ended, or no permission
            pass
    return os.getpriority(os.PRIO_PROCESS, 0)


def init_context(domain_id: int) -> Context:
    """Initialise a private rclpy context on the run's domain, without signal handlers."""
    context = Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    return context


class ProcessRun:
    """
    The four nodes as separate processes, started in order, watched, stopped in order.

    :param options: what to run.
    :param stop: the demo's SIGINT/SIGTERM flag.
    :param progress: the progress line.
    """

    def __init__(self, options: DemoOptions, stop: StopFlag, progress: Progress) -> None:
        self.options = options
        self.stop = stop
        self.progress = progress
        self.env = child_environment(options.domain_id)
        self.parameters = options.parameters()
        self.procs: dict[str, NodeProcess] = {}
        self.result = RunResult()
        self.dead: str | None = None
        self.stall = (None if options.stall is None
                      else ControllerStall(options.stall, self._signal_controller))

    def run(self) -> RunResult:
        """Start, watch and stop the nodes; the bag is finished (or left for recovery)."""
        context = init_context(self.options.domain_id)
        self.monitor = MonitorNode(follow_clock=self.stall is not None, context=context)
        try:
            started = self._start()
            self._record_nice()
            if started:
                self._watch()
        finally:
            self.progress.close()
            try:
                self._end_stall()  # first: a stopped controller would not stop on SIGINT
            finally:
                self._stop_all()
                self.monitor.destroy_node()
                rclpy.try_shutdown(context=context)
        return self.result

    def _signal_controller(self, sig: int) -> None:
        """Send ``sig`` to the controller process while it runs (SIGSTOP / SIGCONT)."""
        proc = self.procs.get('controller')
        if proc is None or proc.poll() is not None:
            return
        try:
            proc.popen.send_signal(sig)
        except ProcessLookupError:  # it ended in between
            pass

    def _end_stall(self) -> None:
        """At the end of the run (normal, failed or interrupted): SIGCONT if still stopped."""
        stall = self.stall
        if stall is None:
            return
        if stall.resume(self.monitor.sim_time, early=True) and stall.resumed_early:
            self.result.notes.append(
                f'the run ended while the controller was stopped: SIGCONT sent after '
                f'{stall.stopped_for:.2f} s instead of {stall.plan.duration:g} s')
        elif stall.stopped_wall is None:
            seen = self.monitor.sim_time
            self.result.notes.append(
                f'the controller was never stopped: the run ended before the stall time '
                f'{stall.plan.at:g} s (simulation time seen '
                f'{"none" if seen is None else f"{seen:.3f} s"})')
        self.result.stall = stall.to_dict()

    def _launch(self, name: str) -> None:
        self.procs[name] = NodeProcess(name, ros_arguments(name, self.parameters[name]),
                                       self.options.logs / f'{name}.log', self.env,
                                       nice=niceness(name, self.options.mode,
                                                     self.options.realtime.priority))

    def _lower_monitor(self) -> None:
        """
        In realtime, once every node is started, lower this process (the monitor) by 10.

        Not earlier: the simulator and the controller inherit the niceness of this process when
        they are started, and an unprivileged process cannot lower it again.
        """
        if self.options.mode == 'realtime':
            self.result.nice['demo'] = lower_own_priority(LOW_PRIORITY_NICE)

    def _record_nice(self) -> None:
        """Measure the niceness of each node's process (the set-up of the report)."""
        measured = {name: proc.niceness() for name, proc in self.procs.items()}
        demo = self.result.nice.get('demo', os.getpriority(os.PRIO_PROCESS, 0))
        self.result.nice = {**measured, 'demo': demo}

    def _start(self) -> bool:
        """Start the nodes in order, each group once the previous one is ready."""
        monitor = self.monitor
        self._launch('recorder')
        if not self._wait_until(lambda: monitor.has_node('recorder'), 'the recorder'):
            return False
        self._launch('trajectory')
        self._launch('controller')
        listened = ('reference', 'effort_commands', 'controller/state')

        def ready() -> bool:
            return (monitor.has_publisher('reference', 'trajectory')
                    and monitor.has_publisher('effort_commands', 'controller')
                    and all(monitor.has_subscriber(t, 'recorder') for t in listened))

        if not self._wait_until(ready, 'the trajectory and controller nodes'):
            return False
        self._launch('simulator')
        self._lower_monitor()
        return self._wait_until(lambda: monitor.started, "the simulator's start")

    def _wait_until(self, ready: Callable[[], bool], what: str) -> bool:
        deadline = time.monotonic() + START_TIMEOUT
        while not ready():
            if not self._healthy():
                return False
            if time.monotonic() > deadline:
                self.result.failure = f'{what} did not come up within {START_TIMEOUT:g} s'
                return False
            self.monitor.spin(POLL_PERIOD)
        return True

    def _healthy(self) -> bool:
        """Return False (the reason recorded) once a node ended or a stop was requested."""
        if self.stop.is_set:
            self.result.interrupted = True
            return False
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is None:
                continue
            if name == 'trajectory' and code == 0 and self.monitor.started:
                self.result.ended = True
            else:
                self.dead = name
                self.result.failure = proc.death()
            return False
        return True

    def _watch(self) -> None:
        """
        Follow the run until the trajectory node exits, a node dies, or a stop.

        A stall run's stopped controller is neither dead (``poll`` does not report a stopped
        child) nor a stalled run: the realtime simulator keeps stepping without it (under its
        timeout brake), so its steps still advance.
        """
        last_step, last_change = None, time.monotonic()
        stall = self.stall
        while self._healthy():
            wait = None if stall is None else stall.wait_time()
            self.monitor.spin(POLL_PERIOD if wait is None else min(POLL_PERIOD, wait))
            note = self.monitor.note()
            if stall is not None:
                stall.update(self.monitor.sim_time)
                if stall.stopped:
                    note += ', controller stopped (SIGSTOP)'
            status = self.monitor.status
            self.progress.update(float(status.get('sim_time', 0.0)), note)
            step = status.get('step')
            if step != last_step:
                last_step, last_change = step, time.monotonic()
            elif time.monotonic() - last_change > STALL_TIMEOUT:
                self.result.failure = (
                    f'no simulation progress for {STALL_TIMEOUT:g} s at step {step} (simulator '
                    f'status: command {status.get("command")}); logs in {self.options.logs}')
                return

    def _grace(self) -> None:
        """After a Ctrl-C: the nodes got the terminal's SIGINT too; let them stop on it."""
        deadline = time.monotonic() + INTERRUPT_GRACE
        while time.monotonic() < deadline and any(p.poll() is None for p in self.procs.values()):
            time.sleep(POLL_PERIOD / 10.0)

    def _stop_all(self) -> None:
        """
        Stop the simulator, then controller and trajectory, then the recorder.

        :data:`DRAIN_TIME` after the simulator's end the controller has answered the last
        state; the recorder, stopped last, has everything.
        """
        if self.result.interrupted:
            self._grace()
        for group in (('simulator',), ('controller', 'trajectory'), ('recorder',)):
            procs = [self.procs[name] for name in group if name in self.procs]
            for proc in procs:
                proc.interrupt()
            for proc in procs:
                note = proc.finish(RECORDER_WAIT if proc.name == 'recorder' else SIGINT_WAIT)
                if note is not None and proc.name != self.dead:
                    self.result.notes.append(note)
            if group == ('simulator',):
                time.sleep(DRAIN_TIME[self.options.mode])
        recorder = self.procs.get('recorder')
        self.result.recorder_ok = recorder is not None and recorder.popen.returncode == 0
        sim = self.procs.get('simulator')
        if sim is not None:
            self.result.counts = parse_summary(
                sim.log.read_text(encoding='utf-8', errors='replace'))
        controller = self.procs.get('controller')
        if controller is not None and self.stall is not None:
            self.result.controller_counts = parse_summary(
                controller.log.read_text(encoding='utf-8', errors='replace'))


@contextmanager
def stderr_into(path: Path) -> Iterator[IO[str]]:
    """
    Send this process's standard error (file descriptor 2, where rclpy logs) into ``path``.

    :return: a stream on the original standard error, for the progress line.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    console = os.fdopen(os.dup(saved), 'w', encoding='utf-8', errors='replace')
    with open(path, 'a', encoding='utf-8') as log:
        os.dup2(log.fileno(), 2)
        try:
            yield console
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            console.close()


class ComposedRun:
    """
    The four nodes in this process on one EventsExecutor; :meth:`SimulatorNode.run` drives it.

    :param options: what to run.
    :param stop: the demo's SIGINT/SIGTERM flag.
    """

    def __init__(self, options: DemoOptions, stop: StopFlag) -> None:
        self.options = options
        self.stop = stop
        self.result = RunResult()

    def _node(self, cls: type, name: str, context: Context, overrides: Mapping[str, Any]
              ) -> Node:
        return cls(context=context,
                   cli_args=['--ros-args', '--params-file', str(config_file(name))],
                   parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])

    def run(self) -> RunResult:
        """Build the nodes, run until the reference ends (or a stop), finish the bag."""
        log = self.options.logs / 'composed.log'
        with stderr_into(log) as console:
            progress = Progress(self.options.run_time, console)
            context = init_context(self.options.domain_id)
            try:
                self._run(context, progress)
            except Exception as err:  # noqa: BLE001 (any failure of any node ends the run)
                traceback.print_exc()
                self.result.failure = (f'the composed run failed: {type(err).__name__}: {err}; '
                                       f'the end of {log}:\n{log_tail(log)}')
            finally:
                progress.close()
                rclpy.try_shutdown(context=context)
        return self.result

    def _run(self, context: Context, progress: Progress) -> None:
        parameters = self.options.parameters()
        classes = {'recorder': RecorderNode, 'trajectory': TrajectoryNode,
                   'controller': ControllerNode, 'simulator': SimulatorNode}
        nodes: dict[str, Node] = {}
        executor = EventsExecutor(context=context)
        try:
            for name in NODES:
                nodes[name] = self._node(classes[name], name, context, parameters[name])
                executor.add_node(nodes[name])
            self._spin(nodes, executor, progress)
        finally:
            recorder = nodes.get('recorder')
            if recorder is not None:
                recorder.close()
                self.result.recorder_ok = recorder.error is None
            if 'simulator' in nodes:
                self.result.counts = parse_summary('final counts: '
                                                   + nodes['simulator'].summary())
            for node in nodes.values():
                if node in executor.get_nodes():
                    executor.remove_node(node)
                node.destroy_node()
            executor.shutdown(timeout_sec=1.0)

    def _spin(self, nodes: Mapping[str, Node], executor: EventsExecutor,
              progress: Progress) -> None:
        simulator, trajectory = nodes['simulator'], nodes['trajectory']
        next_update = [0.0]

        def until() -> bool:
            now = time.monotonic()
            if now >= next_update[0]:
                next_update[0] = now + POLL_PERIOD
                if simulator.ready:
                    progress.update(simulator.sim_time, f'step {simulator.step}')
            return trajectory.done or self.stop.is_set

        nice = os.getpriority(os.PRIO_PROCESS, 0)
        self.result.nice = {**dict.fromkeys(nodes, nice), 'demo': nice}
        simulator.run(executor, until=until)
        self.result.ended = trajectory.done
        self.result.interrupted = self.stop.is_set and not trajectory.done
        # The simulator is done: let the others take the last messages (the controller answers
        # the last state, the recorder records it) before the recorder closes the bag.
        executor.remove_node(simulator)
        end = time.monotonic() + DRAIN_TIME[self.options.mode]
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=POLL_PERIOD / 10.0)


# ---------------------------------------------------------------- the verdict


@dataclass(frozen=True)
class HealthCheck:
    """
    One realtime health check of the loop, from the simulator's final counts.

    :param name: ``missed``, ``latency_p99`` or ``overruns``.
    :param value: the measured figure in ``unit``; None when the simulator did not report it.
    :param limit: the threshold (same unit); the check passes when ``value <= limit``.
    :param unit: ``%`` or ``ms``.
    :param text: the check in words, for the verdict line (``latency p99 11 ms > 2 ms``).
    :param count: for ``missed`` and ``overruns``, the number of steps behind the share.
    """

    name: str
    value: float | None
    limit: float
    unit: str
    text: str
    count: int | None = None

    @property
    def measured(self) -> bool:
        """Whether the simulator reported the figure."""
        return self.value is not None

    @property
    def passed(self) -> bool:
        """Measured and within the threshold."""
        return self.value is not None and self.value <= self.limit

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {'name': self.name, 'value': self.value, 'count': self.count,
                'limit': self.limit, 'unit': self.unit, 'measured': self.measured,
                'passed': self.passed, 'text': self.text}


def _number(value: float) -> str:
    """Three significant digits, no exponent for the shares and latencies met here."""
    return f'{value:.3g}' if abs(value) >= 1e-4 or value == 0.0 else f'{value:.1e}'


def _shown(value: float, unit: str, count: int | None = None) -> str:
    """Show a figure with its unit; for a share, the count and the share unless it is 0."""
    shown = f'{_number(value)} {unit}'
    if count is not None:
        shown = f'{count}' if count == 0 else f'{count} = {shown}'
    return shown


def _check(name: str, label: str, value: float | None, limit: float, unit: str,
           count: int | None = None) -> HealthCheck:
    if value is None:
        return HealthCheck(name, None, limit, unit, f'{label} not measured', count)
    shown = _shown(value, unit, count)
    bound = f'{_number(limit)} {unit}'
    text = (f'{label} {shown} (<= {bound})' if value <= limit
            else f'{label} {shown} > {bound}')
    return HealthCheck(name, value, limit, unit, text, count)


def _share(part: int | None, whole: int | None) -> float | None:
    """``100 part / whole`` (%), None when either is unknown or ``whole`` is not positive."""
    if part is None or whole is None or whole <= 0:
        return None
    return 100.0 * part / whole


def health_checks(counts: Mapping[str, int], thresholds: Thresholds) -> list[HealthCheck]:
    """
    Check the realtime loop's health from the simulator's ``final counts`` (realtime only).

    - missed: ``loop_missed`` (else ``loop_steps - loop_on_time``) in % of ``loop_steps``;
    - latency p99: ``loop_latency_p99_us`` in ms;
    - overruns: ``overruns`` in % of ``steps``.

    A key the simulator did not report (an older simulator) gives a check that is not measured,
    and that fails: the plant could not be checked.

    :param counts: the simulator's final counters (:func:`parse_summary`).
    :param thresholds: the limits.
    :return: the three checks, in that order.
    """
    loop_steps = counts.get('loop_steps')
    missed = counts.get('loop_missed')
    if missed is None and loop_steps is not None and 'loop_on_time' in counts:
        missed = loop_steps - counts['loop_on_time']
    missed_share = _share(missed, loop_steps)
    p99 = counts.get('loop_latency_p99_us')
    overruns = counts.get('overruns')
    overrun_share = _share(overruns, counts.get('steps'))
    return [
        _check('missed', 'missed', missed_share, thresholds.missed_pct, '%',
               missed if missed_share is not None else None),
        _check('latency_p99', 'latency p99', None if p99 is None else p99 / 1000.0,
               thresholds.latency_p99_ms, 'ms'),
        _check('overruns', 'overruns', overrun_share, thresholds.overruns_pct, '%',
               overruns if overrun_share is not None else None),
    ]


_FAILED_OP = {'<': '>=', '<=': '>', '>': '<=', '>=': '<'}


def describe_failed_band(result: BandResult) -> str:
    """Describe a failed band in words: ``error_rms_after_2s 0.012 > 0.002``."""
    band = result.band
    if result.value is None:
        return f'{band.quantity} not measured (needs {band.condition})'
    value = format_value(result.value)
    if band.op == 'in':
        low, high = band.limits
        return f'{band.quantity} {value} not in [{low:g}, {high:g}]'
    return f'{band.quantity} {value} {_FAILED_OP[band.op]} {band.limits:g}'


@dataclass(frozen=True)
class Verdict:
    """
    The run's verdict: the acceptance bands and, in realtime, the loop's health.

    :param ok: every band passed and every health check passed (none is left unmeasured).
    :param line: the one line the demo prints last (``demo: PASS  ...`` / ``demo: FAIL  ...``).
    :param bands: the band results judged (empty: no bands for this duration).
    :param health: the health checks (empty in lockstep).
    :param thresholds: the health thresholds.
    :param reason: for a run that did not complete (a dead node, a stall, an unreadable bag,
        an interruption), why; None for a completed run.
    :param aims: a stall run's aims (:func:`judge_stall`; empty otherwise), judged instead of
        the bands and the health.
    """

    ok: bool
    line: str
    bands: tuple[BandResult, ...] = ()
    health: tuple[HealthCheck, ...] = ()
    thresholds: Thresholds = Thresholds()
    reason: str | None = None
    aims: tuple[HealthCheck, ...] = ()

    @property
    def failed_bands(self) -> list[BandResult]:
        """The bands that did not pass."""
        return [r for r in self.bands if not r.passed]

    @property
    def failed_health(self) -> list[HealthCheck]:
        """The health checks that failed or were not measured."""
        return [c for c in self.health if not c.passed]

    def to_dict(self) -> dict[str, Any]:
        """JSON form, for ``metrics.json`` (``stall_aims``, ``failed_stall_aims``: stall runs)."""
        out = {'ok': self.ok, 'line': self.line, 'reason': self.reason,
               'bands_passed': len(self.bands) - len(self.failed_bands),
               'bands_total': len(self.bands),
               'failed_bands': [r.to_dict() for r in self.failed_bands],
               'health': [c.to_dict() for c in self.health],
               'failed_health': [c.to_dict() for c in self.failed_health],
               'thresholds': self.thresholds.to_dict()}
        if self.aims:
            out['stall_aims'] = [c.to_dict() for c in self.aims]
            out['failed_stall_aims'] = [c.to_dict() for c in self.aims if not c.passed]
        return out


def judge(scenario: str, mode: str, bands: list[BandResult] | tuple[BandResult, ...],
          counts: Mapping[str, int], thresholds: Thresholds = Thresholds()) -> Verdict:
    """
    Judge a completed run: its acceptance bands and, in realtime, its loop health.

    The line names the first :data:`VERDICT_BANDS_NAMED` failed bands (value and bound) and
    every failed health check; a run without bands (a shortened reference) says so and is
    judged on its health alone; lockstep has no health checks (the loop waits for every
    answer).

    :param scenario: the scenario name, for the line.
    :param mode: ``realtime`` or ``lockstep``.
    :param bands: the band results (:func:`band_results`).
    :param counts: the simulator's final counters (:func:`parse_summary`); only realtime uses
        them.
    :param thresholds: the health thresholds.
    :return: the verdict; ``verdict.ok`` and ``verdict.line`` are the outcome and its line.
    """
    bands = tuple(bands)
    failed = [r for r in bands if not r.passed]
    if not bands:
        band_part = 'no bands for this duration'
    elif not failed:
        band_part = f'{len(bands)}/{len(bands)} bands'
    else:
        named = [describe_failed_band(r) for r in failed[:VERDICT_BANDS_NAMED]]
        if len(failed) > VERDICT_BANDS_NAMED:
            named.append(f'and {len(failed) - VERDICT_BANDS_NAMED} more')
        band_part = f'{len(failed)} of {len(bands)} bands failed ({", ".join(named)})'
    health = tuple(health_checks(counts, thresholds)) if mode == 'realtime' else ()
    unhealthy = [c for c in health if not c.passed]
    if mode != 'realtime':
        health_part = f'no realtime health checks in {mode}'
    else:
        health_part = ', '.join(c.text for c in (unhealthy or health))
    ok = not failed and not unhealthy
    line = f'{PROG}: {"PASS" if ok else "FAIL"}  {scenario} {mode}: {band_part}; {health_part}'
    return Verdict(ok, line, bands, health, thresholds)


def stall_aims(figures: Mapping[str, Any] | None) -> list[HealthCheck]:
    """
    Check a stall run's recovery against the aims (docs/demo.md, "Stall injection").

    - ``peak_torque_after`` <= :data:`STALL_MAX_TORQUE` (N m);
    - ``peak_rate_after`` <= :data:`STALL_MAX_RATE` (rad/s);
    - ``back_under`` (below :data:`STALL_ERROR_THRESHOLD`) <= :data:`STALL_BACK_WITHIN` (s).

    :param figures: :func:`..analysis.stall.stall_metrics` of the run, None when the bag shows
        no stall (every aim is then not measured, and fails).
    :return: the three checks, in that order.
    """
    figures = figures or {}
    cm = f'{STALL_ERROR_THRESHOLD * 100:g} cm'
    back = figures.get('back_under')
    checks = [
        _check('peak_torque_after', 'peak torque after the resume',
               figures.get('peak_torque_after'), STALL_MAX_TORQUE, 'N m'),
        _check('peak_rate_after', 'peak joint rate after the resume',
               figures.get('peak_rate_after'), STALL_MAX_RATE, 'rad/s'),
    ]
    if back is None:
        never = figures.get('resume') is not None
        checks.append(HealthCheck(
            'back_under', None, STALL_BACK_WITHIN, 's',
            f'never back under {cm} after the resume' if never else
            f'back under {cm} not measured'))
    else:
        text = (f'back under {cm} {_number(back)} s after the resume '
                + (f'(<= {_number(STALL_BACK_WITHIN)} s)' if back <= STALL_BACK_WITHIN
                   else f'> {_number(STALL_BACK_WITHIN)} s'))
        checks.append(HealthCheck('back_under', back, STALL_BACK_WITHIN, 's', text))
    return checks


def judge_stall(scenario: str, mode: str, figures: Mapping[str, Any] | None,
                plan: StallPlan, counts: Mapping[str, int],
                thresholds: Thresholds = Thresholds()) -> Verdict:
    """
    Judge a completed stall run on its aims (:func:`stall_aims`), not on bands or health.

    A stall run has no bands (its reference length and its course differ from the headless
    twin's) and its realtime health is broken by design (every step of the stall is missed);
    the line shows the health figures without judging them. A PASS line shows the three aims,
    a FAIL line the failed ones.

    :param figures: :func:`..analysis.stall.stall_metrics` of the run (None: no stall found).
    :param plan: the injected stall, for the line.
    :param counts: the simulator's final counters (health figures, shown only).
    """
    aims = tuple(stall_aims(figures))
    failed = [c for c in aims if not c.passed]
    where = f'{scenario} {mode}: stall at {plan.at:g} s for {plan.duration:g} s'
    if figures is None:
        aim_part = (f'no controller stall in the bag (no {MIN_STALL_STEPS} consecutive '
                    f'unanswered steps)')
    else:
        aim_part = ', '.join(c.text for c in (failed or aims))
    shown = []
    for check in health_checks(counts, thresholds):
        label = check.name.replace('_', ' ')  # missed, latency p99, overruns
        shown.append(f'{label} not measured' if check.value is None else
                     f'{label} {_shown(check.value, check.unit, check.count)}')
    ok = not failed
    line = (f'{PROG}: {"PASS" if ok else "FAIL"}  {where}; {aim_part}; health not judged: '
            f'{", ".join(shown)}')
    return Verdict(ok, line, thresholds=thresholds, aims=aims)


def incomplete_verdict(scenario: str, mode: str, reason: str, *, interrupted: bool = False,
                       thresholds: Thresholds = Thresholds()) -> Verdict:
    """
    Return the verdict of a run that did not complete: not judged on bands or health.

    :param reason: why, in a few words (the first clause of the failure).
    :param interrupted: the run was interrupted (``INTERRUPTED`` instead of ``FAIL``).
    """
    word = 'INTERRUPTED' if interrupted else 'FAIL'
    return Verdict(False, f'{PROG}: {word}  {scenario} {mode}: {reason}; not judged',
                   thresholds=thresholds, reason=reason)


def short_reason(failure: str) -> str:
    """Return the first clause of a failure (``the controller node died (killed by ...)``)."""
    return failure.splitlines()[0].split('; ')[0].rstrip(':') if failure else 'failed'


# ---------------------------------------------------------------- the report


def published_and_recorded(counts: Mapping[str, int], recorded: Mapping[str, int]
                           ) -> dict[str, dict[str, int | None]]:
    """
    Count the published and recorded messages per topic of the run.

    Published counts come from the simulator's own counters (``joint_states``, ``/clock``,
    ``end_effector``); for ``effort_commands`` the commands the simulator accepted stand in
    (in lockstep every accepted command is one published answer; the last answer may arrive
    after the simulator has stopped). Other topics show the recorded count only.

    :param counts: the simulator's final counters (:func:`parse_summary`).
    :param recorded: the bag's message counts per topic.
    :return: ``{topic: {'published': n or None, 'recorded': n}}``.
    """
    published = {f'/{name.lstrip("/")}': counts.get(name) for name in RECORDED_BY_SIMULATOR}
    published['/effort_commands'] = counts.get('commands_accepted')
    topics = [t for t in ('/joint_states', '/clock', '/end_effector', '/effort_commands',
                          '/controller/state') if t in recorded or published.get(t)]
    topics += sorted(t for t in recorded if t not in topics)
    return {t: {'published': published.get(t), 'recorded': recorded.get(t, 0)} for t in topics}


def unrecorded(table: Mapping[str, Mapping[str, int | None]]) -> int | None:
    """Sum published minus recorded over the simulator's topics (None if not known)."""
    topics = [f'/{name.lstrip("/")}' for name in RECORDED_BY_SIMULATOR]
    known = [table[t] for t in topics if t in table and table[t]['published'] is not None]
    if not known:
        return None
    return sum(max(0, row['published'] - row['recorded']) for row in known)


def setup_description(options: DemoOptions,
                      nice: Mapping[str, int | None] | None = None,
                      stall: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """
    Describe the set-up that ran, for the report and ``metrics.json``.

    :param nice: the niceness measured per node (:attr:`RunResult.nice`).
    :param stall: a stall run's injection as it went (:attr:`RunResult.stall`), recorded as
        ``stall_controller``; without it the plan alone when ``options.stall`` is set.
    """
    spec = options.scenario
    simulator = yaml.safe_load(config_file('simulator').read_text(encoding='utf-8'))
    rate = float(simulator['/**']['ros__parameters']['rate'])
    sim = options.parameters()['simulator']
    setup = {'scenario': spec.name, 'law': spec.law, 'model': spec.model,
             'headless_scenario': spec.headless, 'mode': options.mode,
             'processes': 'composed' if options.composed else 'separate',
             'executor': 'one EventsExecutor' if options.composed else 'one per process',
             'rate': rate, 'reference_duration': options.duration,
             'run_time': options.run_time, 'clock_period': sim['clock_period'],
             'ros_domain_id': options.domain_id, 'rmw': get_rmw_implementation_identifier(),
             'cpus': os.cpu_count()}
    if options.mode == 'realtime':
        controller = options.parameters()['controller']
        setup.update(idle_spin=options.idle_spin, realtime_priority=options.realtime.priority,
                     busy_wait=options.realtime.busy_wait,
                     controller_realtime_priority=controller.get('realtime_priority', 0),
                     controller_cpu_affinity=controller.get('cpu_affinity', ''))
    setup['nice'] = dict(nice or {})
    if options.stall is not None:
        setup['stall_controller'] = dict(stall) if stall is not None else {
            'at': options.stall.at, 'for': options.stall.duration, 'stopped_at_sim': None,
            'resumed_at_sim': None}
    return setup


def describe_setup(setup: Mapping[str, Any], counts: Mapping[str, int]) -> str:
    """Format the set-up block printed above the metrics."""
    where = ('all four nodes in one process on one EventsExecutor' if setup['processes'] ==
             'composed' else 'four processes')
    lines = [f'scenario  {setup["scenario"]}: {setup["law"]} law on the {setup["model"]} '
             f'(headless twin {setup["headless_scenario"]}), {setup["reference_duration"]:g} s '
             f'of reference',
             f'set-up    {setup["mode"]} at {setup["rate"]:g} Hz, {where}, DDS '
             f'{setup["rmw"]} on domain {setup["ros_domain_id"]} (localhost), /clock every '
             f'{setup["clock_period"] * 1e3:g} ms, {setup["cpus"]} CPUs']
    if setup['mode'] == 'realtime':
        priority = setup['realtime_priority']
        lines.append(
            f'simulator {_scheduler(priority)}, '
            f'busy wait {setup["busy_wait"] * 1e3:g} ms; overruns {counts.get("overruns", "?")}, '
            f'period error p50 / p99 / max {counts.get("period_error_p50_us", "?")} / '
            f'{counts.get("period_error_p99_us", "?")} / '
            f'{counts.get("period_error_max_us", "?")} us')
        if 'loop_steps' in counts:
            lines.append(
                f'loop      {counts["loop_steps"]} steps: {counts.get("loop_on_time", "?")} on '
                f'time, {counts.get("loop_late", "?")} late, {counts.get("loop_missed", "?")} '
                f'missed; latency p50 / p99 / max {counts.get("loop_latency_p50_us", "?")} / '
                f'{counts.get("loop_latency_p99_us", "?")} / '
                f'{counts.get("loop_latency_max_us", "?")} us; '
                f'{counts.get("brake_steps", "?")} under the command timeout')
        affinity = setup.get('controller_cpu_affinity') or ''
        lines.append(f'controller {_scheduler(setup.get("controller_realtime_priority", 0))}'
                     + (f', CPUs {affinity}' if affinity else ''))
    nice = setup.get('nice') or {}
    if nice:
        lines.append('nice      ' + ', '.join(
            f'{name} {"?" if value is None else value}' for name, value in nice.items()))
    stall = setup.get('stall_controller')
    if stall:
        def at(value: float | None) -> str:
            return 'never' if value is None else f'at t = {value:.3f} s'

        held = stall.get('stopped_for_wall')
        lines.append(f'stall     controller SIGSTOP at {stall["at"]:g} s for {stall["for"]:g} s '
                     f'of wall time: sent {at(stall["stopped_at_sim"])}, SIGCONT '
                     f'{at(stall["resumed_at_sim"])}'
                     + ('' if held is None else f' ({held:.2f} s later)'))
    return '\n'.join(lines)


def _scheduler(priority: int) -> str:
    return f'SCHED_FIFO {priority}' if priority else 'normal scheduler'


def format_counts(table: Mapping[str, Mapping[str, int | None]]) -> str:
    """Format the published / recorded table."""
    rows = [('topic', 'published', 'recorded')]
    for topic, row in table.items():
        published = '-' if row['published'] is None else str(row['published'])
        if topic == '/effort_commands' and row['published'] is not None:
            published += ' accepted'
        rows.append((topic, published, str(row['recorded'])))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return '\n'.join('  '.join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in rows)


def band_results(options: DemoOptions, log: Any, metrics: Mapping[str, Any]) -> list[Any]:
    """
    Check the headless twin's acceptance bands, for runs of the scenario's own length.

    None for a stall run: the twin has no stall.
    """
    if options.duration != options.scenario.duration or options.stall is not None:
        return []
    values = {**metrics, **supplementary_metrics(log), **(metrics.get('actuator_failure') or {})}
    return evaluate_bands({options.scenario.headless: values})


def analyse(options: DemoOptions, bag: Path) -> tuple[Any, dict[str, Any]]:
    """Read the bag: per-step log and metrics (the arm data of config/simulator.yaml)."""
    arm_yaml = config_file('simulator') if options.scenario.model == 'arm' else None
    return analyze_log(bag, model=options.scenario.model, arm_yaml=arm_yaml)


def finished_bag(options: DemoOptions, result: RunResult) -> Path:
    """Return the bag to analyse: the recorder's, or a recovered copy if it is unfinished."""
    bag = options.bag
    if (bag / 'metadata.yaml').is_file():
        return bag
    target = options.output / 'bag_recovered'
    recovered = recover_bag(bag, target)
    result.notes.append(f'the recorder did not finish the bag: recovered into {recovered}')
    return recovered


def exit_status(result: RunResult, verdict: Verdict | None = None) -> int:
    """
    Return the exit status of a run.

    0: the reference ended and the verdict (if given) is PASS; 3 (:data:`EXIT_BAD_RUN`): the
    reference ended but a band or a realtime health check failed; 130 after an interruption;
    1 after a failure (a dead node, a stall).
    """
    if result.failure is None and result.ended:
        return EXIT_OK if verdict is None or verdict.ok else EXIT_BAD_RUN
    return EXIT_INTERRUPTED if result.failure is None and result.interrupted else EXIT_FAILED


def stall_figures(options: DemoOptions, result: RunResult, log: Any) -> dict[str, Any] | None:
    """
    Return a stall run's figures (``stall`` in ``metrics.json``); None for other runs.

    The keys of :func:`..analysis.stall.stall_metrics` (None each when the bag shows no
    stall), ``found``, ``controller_stalls`` (the controller's ``final counts``) and
    ``brake_steps`` (the simulator's).
    """
    if options.stall is None:
        return None
    figures = stall_metrics(log, threshold=STALL_ERROR_THRESHOLD)
    out = dict.fromkeys(STALL_KEYS) if figures is None else dict(figures)
    out.update(found=figures is not None,
               controller_stalls=result.controller_counts.get('stalls'),
               brake_steps=result.counts.get('brake_steps'))
    return out


def format_stall(figures: Mapping[str, Any], verdict: Verdict) -> str:
    """Format the ``stall`` section of the report: the figures, the aims next to theirs."""
    if not figures.get('found'):
        lines = [f'stall: none found in the bag (no {MIN_STALL_STEPS} consecutive unanswered '
                 f'steps)']
    else:
        lines = ['stall (the controller stopped; tip error against the planned reference):']
        aims = {c.name: c for c in verdict.aims}
        for key in STALL_KEYS:
            value = figures.get(key)
            unit = STALL_UNITS[key]
            shown = ('-' if value is None else str(value) if isinstance(value, int)
                     else format_value(value))
            row = f'  {key:<18} {shown:>10} {unit:<6}'
            aim = aims.get(key)
            if aim is not None:
                row += (f'  aim <= {_number(aim.limit)} {aim.unit}: '
                        f'{"met" if aim.passed else "missed"}')
            lines.append(row.rstrip())
    lines.append(f'  controller stalls {figures.get("controller_stalls", "?")} (its final '
                 f'counts), simulator brake steps {figures.get("brake_steps", "?")}')
    return '\n'.join(lines)


def run_verdict(options: DemoOptions, result: RunResult, bands: list[BandResult],
                stall: Mapping[str, Any] | None = None) -> Verdict:
    """
    Return the verdict of a run: :func:`judge` when it completed, else why it did not.

    A completed stall run (``options.stall``) gets :func:`judge_stall` on ``stall``
    (:func:`stall_figures`) instead.
    """
    name, mode = options.scenario.name, options.mode
    if result.failure is not None:
        return incomplete_verdict(name, mode, short_reason(result.failure),
                                  thresholds=options.thresholds)
    if not result.ended:
        reason = ('interrupted before the reference ended' if result.interrupted
                  else 'the reference did not end')
        return incomplete_verdict(name, mode, reason, interrupted=result.interrupted,
                                  thresholds=options.thresholds)
    if options.stall is not None:
        found = stall is not None and stall.get('found')
        return judge_stall(name, mode, stall if found else None, options.stall, result.counts,
                           options.thresholds)
    return judge(name, mode, bands, result.counts, options.thresholds)


def print_verdict(verdict: Verdict) -> None:
    """Print the verdict line on standard output, after everything else."""
    sys.stderr.flush()
    print(verdict.line, flush=True)


def print_notes(result: RunResult) -> None:
    """Print the notes on the stop and the bag (a node that needed SIGKILL, a recovery)."""
    for note in result.notes:
        print(f'{PROG}: note: {note}', file=sys.stderr)


def print_report(options: DemoOptions, setup: Mapping[str, Any], result: RunResult,
                 metrics: Mapping[str, Any], table: Mapping[str, Any], bands: list[Any],
                 stall: Mapping[str, Any] | None = None, verdict: Verdict | None = None
                 ) -> None:
    """Print the set-up, the metrics table, the message counts, the bands or the stall."""
    print(describe_setup(setup, result.counts))
    print()
    print(format_table({options.scenario.name: metrics}))
    print()
    print(format_counts(table))
    if bands:
        print()
        failure = options.scenario.name.startswith('arm_failure')
        where = ('docs/failover.md, analysis/bands.py' if failure
                 else 'docs/theory.md section 5')
        print(f'acceptance bands of {options.scenario.headless} ({where}):')
        print(text_table(bands), end='')
    if stall is not None:
        print()
        print(format_stall(stall, verdict if verdict is not None else Verdict(False, '')))


def write_figures(options: DemoOptions, log: Any) -> list[Path]:
    """Draw the figures into ``figures/``, titled after the run (the bag folder is 'bag')."""
    if not options.figures:
        return []
    titled = replace(log, name=f'{options.scenario.name}, {options.mode}')
    return plot_bag(titled, options.output / 'figures', options.scenario.name)


def report(options: DemoOptions, result: RunResult) -> int:
    """
    Analyse the bag, print the report, write ``metrics.json`` and the figures.

    :return: the exit status (:func:`exit_status`: 0 PASS, 3 a band or a realtime health
        check failed, 1 a failure, and when the bag cannot be analysed, 130 interrupted).
    """
    if result.failure is not None:
        print(f'{PROG}: error: {result.failure}', file=sys.stderr)
    setup = setup_description(options, result.nice, result.stall)
    record: dict[str, Any] = {**setup, 'ended': result.ended, 'failure': result.failure,
                              'notes': result.notes, 'simulator_counts': result.counts}
    try:
        bag = finished_bag(options, result)
        log, metrics = analyse(options, bag)
        recorded = message_counts(bag)
    except (BagError, ValueError, OSError) as err:
        print_notes(result)
        print(f'{PROG}: error: the bag {options.bag} cannot be analysed: {err}', file=sys.stderr)
        verdict = (run_verdict(options, result, []) if result.failure is not None else
                   incomplete_verdict(options.scenario.name, options.mode,
                                      'the bag cannot be analysed',
                                      thresholds=options.thresholds))
        record['verdict'] = verdict.to_dict()
        write_json(options.output / 'metrics.json', {options.scenario.name: record})
        print_verdict(verdict)
        return EXIT_FAILED
    print_notes(result)
    for warning in log.warnings:
        print(f'{PROG}: warning: {bag}: {warning}', file=sys.stderr)
    table = published_and_recorded(result.counts, recorded)
    bands = band_results(options, log, metrics)
    stall = stall_figures(options, result, log)
    verdict = run_verdict(options, result, bands, stall)
    record.update(metrics)
    record.update(bag=str(bag), published_and_recorded=table,
                  unrecorded_messages=unrecorded(table), bands=[r.to_dict() for r in bands])
    if stall is not None:
        record['stall'] = stall
    record['verdict'] = verdict.to_dict()
    print_report(options, setup, result, metrics, table, bands, stall, verdict)
    figures = write_figures(options, log)
    write_json(options.output / 'metrics.json', {options.scenario.name: record})
    print(f'\n{PROG}: wrote {options.output}: bag {bag.name}/, metrics.json, '
          f'{len(figures)} figures in figures/, node logs in logs/')
    print_verdict(verdict)
    return exit_status(result, verdict)


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as indented JSON (plain JSON types, no NaN)."""
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + '\n', encoding='utf-8')


# ---------------------------------------------------------------- entry point


def run_demo(options: DemoOptions) -> int:
    """
    Run the scenario, then :func:`report` on its bag.

    :param options: what to run.
    :return: the exit status (see :func:`report`).
    """
    if options.domain_id is None:
        # A free id, held until this process exits: no other run (demo, tests, benchmarks, ROS 2's
        # own tests) can take it meanwhile (robust_adaptive_control.domain).
        options = replace(options, domain_id=reserve_domain_id())
    # This process (the monitor, or the composed nodes) and the nodes it starts alike.
    os.environ.update(domain_environment(options.domain_id))
    try:
        options.logs.mkdir(parents=True)
    except OSError as err:
        print(f'{PROG}: error: cannot create the run folder {options.output}: '
              f'{err.strerror or err}', file=sys.stderr)
        return EXIT_USAGE
    where = 'in this process' if options.composed else 'as separate processes'
    print(f'{PROG}: {options.scenario.name}, {options.mode}, nodes {where} on ROS domain '
          f'{options.domain_id}; writing {options.output}', file=sys.stderr)
    awake = (IdleSpinners() if options.idle_spin and options.mode == 'realtime'
             else nullcontext())
    with StopFlag() as stop, awake:
        if options.composed:
            result = ComposedRun(options, stop).run()
        else:
            result = ProcessRun(options, stop, Progress(options.run_time, sys.stderr)).run()
        if result.ended:
            print(f'{PROG}: the reference has ended; the nodes are stopped', file=sys.stderr)
        return report(options, result)


def main(argv: list[str] | None = None) -> int:
    """
    Run ``demo``.

    :param argv: arguments without the program name; default ``sys.argv[1:]``.
    :return: 0 on success (verdict PASS), 1 when a node died, the run stalled or the bag could
        not be analysed, 3 when the run completed but a band or a realtime health check failed,
        130 when interrupted; argparse exits with 2 on bad arguments.
    """
    return run_demo(parse_options(argv))


if __name__ == '__main__':
    sys.exit(main())
