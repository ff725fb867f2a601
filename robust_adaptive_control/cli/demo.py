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
(or recovers) the bag, and exits with status 1. docs/demo.md describes the options and the
output folder.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from collections.abc import Iterator
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from dataclasses import field
from dataclasses import replace
import json
import os
from pathlib import Path
import re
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
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import get_rmw_implementation_identifier
from robust_adaptive_control.analysis.bands import evaluate_bands
from robust_adaptive_control.analysis.bands import supplementary_metrics
from robust_adaptive_control.analysis.bands import text_table
from robust_adaptive_control.analysis.plots import plot_bag
from robust_adaptive_control.cli.analyze import analyze_log
from robust_adaptive_control.cli.analyze import format_table
from robust_adaptive_control.launch_common import CLOCK_PERIOD
from robust_adaptive_control.launch_common import config_file
from robust_adaptive_control.launch_common import DemoScenario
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
from robust_adaptive_control.recording.recover import recover_bag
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
# lockstep, where the demo sets that timeout to 30 s, longer, for a loaded machine.
DRAIN_TIME = {'realtime': 0.2, 'lockstep': 3.0}
PROGRESS_EVERY = 5.0  # s between two progress lines when the output is not a terminal
# s the nodes get to stop on a terminal's Ctrl-C (sent to the whole process group) before the
# demo signals them itself: a second SIGINT while a node shuts down would end it abruptly.
INTERRUPT_GRACE = 2.0
LOG_TAIL_LINES = 12
EXIT_FAILED, EXIT_INTERRUPTED = 1, 130
RECORDED_BY_SIMULATOR = ('joint_states', '/clock', 'end_effector')
SUMMARY = re.compile(r'final counts: (?P<pairs>.*)$')


# ---------------------------------------------------------------- options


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
    :param domain_id: ROS domain of the run.
    :param clock_period: simulation time between two ``/clock`` messages (s).
    """

    scenario: DemoScenario
    duration: float
    lockstep: bool
    composed: bool
    output: Path
    figures: bool
    realtime: RealtimeSettings
    domain_id: int
    clock_period: float = CLOCK_PERIOD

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


def unique_domain_id() -> int:
    """Pick a ROS domain id in 1..100 from the process id and the clock (one per run)."""
    return 1 + (os.getpid() * 7919 + time.time_ns() // 1_000_000) % 100


def default_output(root: Path = Path('runs')) -> Path:
    """``runs/<YYYYmmdd-HHMMSS>``, with ``-2``, ``-3`` ... when that folder exists."""
    base = root / time.strftime('%Y%m%d-%H%M%S')
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f'{base.name}-{n}')
    return candidate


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
                        help='ROS domain (default: $ROS_DOMAIN_ID, else one picked for the '
                             'run)')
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
        realtime = RealtimeSettings(priority, args.busy_wait)
    domain = args.domain_id
    if domain is None:
        env = os.environ.get('ROS_DOMAIN_ID', '')
        domain = int(env) if env.isdigit() else unique_domain_id()
    if not 0 <= domain <= 232:
        parser.error(f'the ROS domain id must be in 0..232 (got {domain})')
    if not 0.0 <= args.clock_period <= 1.0:
        parser.error(f'--clock-period must be in 0..1 s (got {args.clock_period})')
    output = args.output if args.output is not None else default_output()
    if output.exists():
        parser.error(f'the run folder {output} exists already: choose another --output')
    return DemoOptions(scenario=scenario, duration=args.duration or scenario.duration,
                       lockstep=args.lockstep, composed=args.composed, output=output,
                       figures=not args.no_figures, realtime=realtime, domain_id=domain,
                       clock_period=args.clock_period)


# ---------------------------------------------------------------- parameters as arguments


def format_parameter(value: Any) -> str:
    """Write a value as ``--ros-args -p name:=value`` text (YAML; doubles keep a point)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(format_parameter(v) for v in value) + ']'
    return str(value)


def ros_arguments(node: str, overrides: Mapping[str, Any]) -> list[str]:
    """``--ros-args --params-file config/<node>.yaml -p name:=value ...``."""
    args = ['--ros-args', '--params-file', str(config_file(node))]
    for name, value in overrides.items():
        args += ['-p', f'{name}:={format_parameter(value)}']
    return args


def parse_summary(text: str) -> dict[str, int]:
    """
    Read the simulator's ``final counts: key=value ...`` line (the last one in ``text``).

    :return: counter name -> value; empty when there is no such line.
    """
    pairs: dict[str, int] = {}
    for line in text.splitlines():
        match = SUMMARY.search(line)
        if match:
            pairs = {key: int(value) for key, value in
                     (item.split('=', 1) for item in match['pairs'].split())}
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
    """

    ended: bool = False
    failure: str | None = None
    interrupted: bool = False
    counts: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    recorder_ok: bool = True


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
    """Return the nodes' environment: this one, on the run's domain, localhost only."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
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
    """

    def __init__(self, name: str, args: list[str], log: Path, env: Mapping[str, str]) -> None:
        self.name = name
        self.log = log
        command = [sys.executable, '-m', f'robust_adaptive_control.nodes.{name}_node', *args]
        with open(log, 'w', encoding='utf-8') as out:
            out.write('$ ' + ' '.join(command) + '\n')
            out.flush()
            self.popen = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, env=dict(env))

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


class MonitorNode(Node):
    """
    The demo's own node: follows ``simulator/status`` and looks at the ROS graph.

    :param kwargs: passed to ``Node.__init__`` (``context``).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('demo_monitor', **kwargs)
        self.status: dict[str, str] = {}
        self.create_subscription(DiagnosticStatus, 'simulator/status', self._on_status,
                                 STATUS_QOS)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)

    def _on_status(self, msg: DiagnosticStatus) -> None:
        self.status = {item.key: item.value for item in msg.values}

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

    def run(self) -> RunResult:
        """Start, watch and stop the nodes; the bag is finished (or left for recovery)."""
        context = init_context(self.options.domain_id)
        self.monitor = MonitorNode(context=context)
        try:
            if self._start():
                self._watch()
        finally:
            self.progress.close()
            self._stop_all()
            self.monitor.destroy_node()
            rclpy.try_shutdown(context=context)
        return self.result

    def _launch(self, name: str) -> None:
        self.procs[name] = NodeProcess(name, ros_arguments(name, self.parameters[name]),
                                       self.options.logs / f'{name}.log', self.env)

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
        """Follow the run until the trajectory node exits, a node dies, or a stop."""
        last_step, last_change = None, time.monotonic()
        while self._healthy():
            self.monitor.spin(POLL_PERIOD)
            status = self.monitor.status
            self.progress.update(float(status.get('sim_time', 0.0)), self.monitor.note())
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

        simulator.run(executor, until=until)
        self.result.ended = trajectory.done
        self.result.interrupted = self.stop.is_set and not trajectory.done
        # The simulator is done: let the others take the last messages (the controller answers
        # the last state, the recorder records it) before the recorder closes the bag.
        executor.remove_node(simulator)
        end = time.monotonic() + DRAIN_TIME[self.options.mode]
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=POLL_PERIOD / 10.0)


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


def setup_description(options: DemoOptions) -> dict[str, Any]:
    """Describe the set-up that ran, for the report and ``metrics.json``."""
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
        setup.update(realtime_priority=options.realtime.priority,
                     busy_wait=options.realtime.busy_wait)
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
            f'simulator {"SCHED_FIFO " + str(priority) if priority else "normal scheduler"}, '
            f'busy wait {setup["busy_wait"] * 1e3:g} ms; overruns {counts.get("overruns", "?")}, '
            f'period error p50 / p99 / max {counts.get("period_error_p50_us", "?")} / '
            f'{counts.get("period_error_p99_us", "?")} / '
            f'{counts.get("period_error_max_us", "?")} us')
    return '\n'.join(lines)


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
    """Check the headless twin's acceptance bands, for runs of the scenario's own length."""
    if options.duration != options.scenario.duration:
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


def exit_status(result: RunResult) -> int:
    """Return 0 when the reference ended, 130 after an interruption, 1 after a failure."""
    if result.failure is None and result.ended:
        return 0
    return EXIT_INTERRUPTED if result.failure is None and result.interrupted else EXIT_FAILED


def print_notes(result: RunResult) -> None:
    """Print the notes on the stop and the bag (a node that needed SIGKILL, a recovery)."""
    for note in result.notes:
        print(f'{PROG}: note: {note}', file=sys.stderr)


def print_report(options: DemoOptions, setup: Mapping[str, Any], result: RunResult,
                 metrics: Mapping[str, Any], table: Mapping[str, Any], bands: list[Any]) -> None:
    """Print the set-up, the metrics table, the message counts and the bands."""
    print(describe_setup(setup, result.counts))
    print()
    print(format_table({options.scenario.name: metrics}))
    print()
    print(format_counts(table))
    if bands:
        print()
        where = ('issue 7, analysis/bands.py' if options.scenario.name.startswith('arm_failure')
                 else 'CONTROL_SPEC.md section 5')
        print(f'acceptance bands of {options.scenario.headless} ({where}):')
        print(text_table(bands), end='')


def write_figures(options: DemoOptions, log: Any) -> list[Path]:
    """Draw the figures into ``figures/``, titled after the run (the bag folder is 'bag')."""
    if not options.figures:
        return []
    titled = replace(log, name=f'{options.scenario.name}, {options.mode}')
    return plot_bag(titled, options.output / 'figures', options.scenario.name)


def report(options: DemoOptions, result: RunResult) -> int:
    """
    Analyse the bag, print the report, write ``metrics.json`` and the figures.

    :return: the exit status (:func:`exit_status`; 1 too when the bag cannot be analysed).
    """
    if result.failure is not None:
        print(f'{PROG}: error: {result.failure}', file=sys.stderr)
    setup = setup_description(options)
    record: dict[str, Any] = {**setup, 'ended': result.ended, 'failure': result.failure,
                              'notes': result.notes, 'simulator_counts': result.counts}
    try:
        bag = finished_bag(options, result)
        log, metrics = analyse(options, bag)
        recorded = message_counts(bag)
    except (BagError, ValueError, OSError) as err:
        print_notes(result)
        print(f'{PROG}: error: the bag {options.bag} cannot be analysed: {err}', file=sys.stderr)
        write_json(options.output / 'metrics.json', {options.scenario.name: record})
        return EXIT_FAILED
    print_notes(result)
    for warning in log.warnings:
        print(f'{PROG}: warning: {bag}: {warning}', file=sys.stderr)
    table = published_and_recorded(result.counts, recorded)
    bands = band_results(options, log, metrics)
    record.update(metrics)
    record.update(bag=str(bag), published_and_recorded=table,
                  unrecorded_messages=unrecorded(table), bands=[r.to_dict() for r in bands])
    print_report(options, setup, result, metrics, table, bands)
    figures = write_figures(options, log)
    write_json(options.output / 'metrics.json', {options.scenario.name: record})
    print(f'\n{PROG}: wrote {options.output}: bag {bag.name}/, metrics.json, '
          f'{len(figures)} figures in figures/, node logs in logs/')
    return exit_status(result)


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
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(options.domain_id)
    options.logs.mkdir(parents=True)
    where = 'in this process' if options.composed else 'as separate processes'
    print(f'{PROG}: {options.scenario.name}, {options.mode}, nodes {where} on ROS domain '
          f'{options.domain_id}; writing {options.output}', file=sys.stderr)
    with StopFlag() as stop:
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
    :return: 0 on success, 1 when a node died or the run failed, 130 when interrupted;
        argparse exits with 2 on bad arguments.
    """
    return run_demo(parse_options(argv))


if __name__ == '__main__':
    sys.exit(main())
