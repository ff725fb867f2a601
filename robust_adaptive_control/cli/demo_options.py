"""
The demo's command line: its options, their checks and the run set-up they describe.

:func:`parse_options` turns ``argv`` into :class:`DemoOptions` (scenario, mode, priorities,
the stall plan, the output folder); docs/demo.md describes every option.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from dataclasses import replace
import math
import os
from pathlib import Path
from typing import Any

from robust_adaptive_control.launch_common import CLOCK_PERIOD
from robust_adaptive_control.launch_common import DEMO_SCENARIOS
from robust_adaptive_control.launch_common import DemoScenario
from robust_adaptive_control.launch_common import node_parameters
from robust_adaptive_control.launch_common import REALTIME_PRIORITY
from robust_adaptive_control.launch_common import RealtimeSettings
from robust_adaptive_control.launch_common import SETTLE_TIME
from robust_adaptive_control.launch_common import VIEWER
from robust_adaptive_control.launch_common import viewer_parameters
from robust_adaptive_control.recording.names import stamped_path
from robust_adaptive_control.settings import read_yaml
from robust_adaptive_control.viewing.foxglove_scene import DEFAULT_PORT as DEFAULT_VIEW_PORT

PROG = 'demo'
# Realtime health of the loop, at the plant (the simulator's final counts); docs/demo.md says why.
MAX_MISSED_PCT = 0.5  # % of loop_steps whose command answered an older state, or none
MAX_LATENCY_P99_MS = 2.0  # ms from a state's publication to the command answering it, p99
MAX_OVERRUNS_PCT = 0.5  # % of steps: periods the simulator itself skipped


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


DEFAULT_THRESHOLDS = Thresholds()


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

    :param scenario: the scenario (:data:`..launch_common.DEMO_SCENARIOS`).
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
    :param view_port: serve the live view (the viewer node) on ``ws://127.0.0.1:<port>``
        (0: any free port); None: no viewer.
    :param controller_params: a parameter file for the controller on top of its config file
        (the gains ``tune`` writes), or None.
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
    view_port: int | None = None
    controller_params: Path | None = None

    @property
    def mode(self) -> str:
        """``lockstep`` or ``realtime``."""
        return 'lockstep' if self.lockstep else 'realtime'

    @property
    def run_time(self) -> float:
        """Simulation time until the trajectory node exits (s)."""
        return self.duration + SETTLE_TIME

    def params_files(self, node: str) -> tuple[Path, ...]:
        """Parameter files of ``node`` read after its config file."""
        if node == 'controller' and self.controller_params is not None:
            return (self.controller_params,)
        return ()

    def parameters(self) -> dict[str, dict[str, Any]]:
        """Per node, the parameters on top of its config file (recorder output included)."""
        out = node_parameters(self.scenario, self.mode, duration=self.duration,
                              realtime=self.realtime, clock_period=self.clock_period)
        out['recorder']['output'] = str(self.bag)
        if self.view_port is not None:
            out[VIEWER] = viewer_parameters(self.scenario, self.view_port, out['simulator'])
            # The viewer reads joint_states too: without one more, the simulator could start
            # once the viewer and the recorder listen, before the controller does.
            out['simulator']['wait_for_subscribers'] += 1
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
    parser.add_argument('--scenario', choices=sorted(DEMO_SCENARIOS), default='arm_cartesian',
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
    parser.add_argument('--view', action='store_true',
                        help='serve the run live to Foxglove (the viewer node) on '
                             'ws://127.0.0.1:PORT (docs/viewing.md)')
    parser.add_argument('--view-port', type=int, metavar='PORT', default=DEFAULT_VIEW_PORT,
                        help='port of the live view (default: %(default)s; 0: any free port, '
                             'logged in viewer.log)')
    parser.add_argument('--controller-params', type=Path, metavar='FILE',
                        help='a ROS parameter file for the controller, read after its config '
                        'file (e.g. the tuned gains that `tune` writes)')
    return parser


def check_params_file(path: Path) -> Path:
    """
    Check that ``path`` is a ROS 2 parameter file and return it, resolved.

    The file is a YAML mapping of node names to mappings with ``ros__parameters``.

    :raises ValueError: unreadable, not YAML, or not that shape, with the reason.
    """
    data = read_yaml(path, 'the parameter file')
    if not isinstance(data, dict) or not data or not all(
            isinstance(v, dict) and isinstance(v.get('ros__parameters'), dict)
            for v in data.values()):
        raise ValueError(f'{path} is not a ROS 2 parameter file: expected '
                         f'"<node>: {{ros__parameters: {{...}}}}"')
    return path.resolve()


def parse_options(argv: list[str] | None) -> DemoOptions:
    """Parse the command line into :class:`DemoOptions` (argparse exits 2 on bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    scenario = DEMO_SCENARIOS[args.scenario]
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
    view_port = None
    if args.view:
        if args.composed:
            parser.error('--view needs the nodes as separate processes (not --composed)')
        if not 0 <= args.view_port <= 65535:
            parser.error(f'--view-port must be in 0..65535 (got {args.view_port})')
        view_port = args.view_port
    controller_params = None
    if args.controller_params is not None:
        try:
            controller_params = check_params_file(args.controller_params)
        except ValueError as err:
            parser.error(f'--controller-params: {err}')
    output = args.output if args.output is not None else default_output()
    if output.exists():
        parser.error(f'the run folder {output} exists already: choose another --output')
    return DemoOptions(scenario=scenario, duration=duration,
                       lockstep=args.lockstep, composed=args.composed, output=output,
                       figures=not args.no_figures, realtime=realtime, domain_id=domain,
                       clock_period=args.clock_period, thresholds=thresholds, stall=stall,
                       idle_spin=not args.no_idle_spin, view_port=view_port,
                       controller_params=controller_params)
