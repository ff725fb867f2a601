"""
The demo's run engines, their supervision, the monitor node and the progress line.

The nodes run as processes (:class:`ProcessRun`) or composed in this process
(:class:`ComposedRun`).

A run starts the nodes in order, watches them until the reference ends (or a node dies, the run
stalls, the user interrupts), stops them and returns a :class:`RunResult`; docs/demo.md has the
sequence and the priorities.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Iterator
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from dataclasses import field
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
from robust_adaptive_control.cli.demo_options import DemoOptions
from robust_adaptive_control.cli.demo_options import PROG
from robust_adaptive_control.cli.demo_options import StallPlan
from robust_adaptive_control.domain import domain_environment
from robust_adaptive_control.launch_common import config_file
from robust_adaptive_control.launch_common import LOW_PRIORITY_NICE
from robust_adaptive_control.launch_common import niceness
from robust_adaptive_control.launch_common import NODES
from robust_adaptive_control.launch_common import VIEWER
from robust_adaptive_control.nodes.controller_node import ControllerNode
from robust_adaptive_control.nodes.recorder_node import RecorderNode
from robust_adaptive_control.nodes.simulator_node import SimulatorNode
from robust_adaptive_control.nodes.simulator_node import STATUS_QOS
from robust_adaptive_control.nodes.trajectory_node import TrajectoryNode
from rosgraph_msgs.msg import Clock as ClockMsg
import yaml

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
SUMMARY = re.compile(r'final counts: (?P<pairs>.*)$')
VIEW_URL = re.compile(r'ws://[^\s]+:\d+')  # the address the viewer logs when it serves
VIEW_URL_WAIT = 5.0  # s for the viewer's first log line
# /clock for the monitor: newest only, best effort (compatible with the simulator's reliable
# writer, which then never waits for this reader's acknowledgements).
MONITOR_CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                               reliability=ReliabilityPolicy.BEST_EFFORT,
                               durability=DurabilityPolicy.VOLATILE)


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
        if VIEWER in self.parameters:
            self._launch(VIEWER)
            if not self._wait_until(lambda: monitor.has_node(VIEWER), 'the viewer'):
                return False
            print(f'{PROG}: live view on {self._view_url()} (Foxglove: Open connection, '
                  'Foxglove WebSocket; docs/viewing.md)', file=sys.stderr)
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

    def _view_url(self) -> str:
        """Return the viewer's address: the one it logged (port 0 picks one), else the asked."""
        port = self.parameters[VIEWER]['port']
        deadline = time.monotonic() + VIEW_URL_WAIT
        while time.monotonic() < deadline:
            found = VIEW_URL.search(self.procs[VIEWER].log.read_text(errors='replace'))
            if found:
                return found.group(0)
            time.sleep(POLL_PERIOD / 10.0)
        return f'ws://127.0.0.1:{port}'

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
        for group in (('simulator',), ('controller', 'trajectory'), ('recorder', VIEWER)):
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
