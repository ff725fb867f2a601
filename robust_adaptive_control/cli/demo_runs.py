"""
The demo's run engines and the progress line.

The nodes run as processes (:class:`ProcessRun`) or composed in this process
(:class:`ComposedRun`).

A run starts the nodes in order, watches them until the reference ends (or a node dies, the run
stalls, the user interrupts), stops them and returns a :class:`RunResult`; docs/demo.md has the
sequence and the priorities. The node processes are in :mod:`.demo_processes`, the monitor
node in :mod:`.demo_monitor`.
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
import sys
import time
import traceback
from typing import Any
from typing import IO

import rclpy
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from robust_adaptive_control.cli.demo_monitor import init_context
from robust_adaptive_control.cli.demo_monitor import MonitorNode
from robust_adaptive_control.cli.demo_options import DemoOptions
from robust_adaptive_control.cli.demo_options import PROG
from robust_adaptive_control.cli.demo_processes import child_environment
from robust_adaptive_control.cli.demo_processes import ControllerStall
from robust_adaptive_control.cli.demo_processes import log_tail
from robust_adaptive_control.cli.demo_processes import lower_own_priority
from robust_adaptive_control.cli.demo_processes import NodeProcess
from robust_adaptive_control.cli.demo_processes import parse_summary
from robust_adaptive_control.cli.demo_processes import ros_arguments
from robust_adaptive_control.cli.demo_processes import SIGINT_WAIT
from robust_adaptive_control.cli.demo_processes import StopFlag
from robust_adaptive_control.launch_common import config_file
from robust_adaptive_control.launch_common import LOW_PRIORITY_NICE
from robust_adaptive_control.launch_common import niceness
from robust_adaptive_control.launch_common import NODES
from robust_adaptive_control.launch_common import VIEWER
from robust_adaptive_control.nodes.controller_node import ControllerNode
from robust_adaptive_control.nodes.recorder_node import drain as recorder_drain
from robust_adaptive_control.nodes.recorder_node import RecorderNode
from robust_adaptive_control.nodes.simulator_node import SimulatorNode
from robust_adaptive_control.nodes.trajectory_node import TrajectoryNode

RECORDER_WAIT = 30.0  # s the recorder gets to finish the bag after SIGINT
START_TIMEOUT = 120.0  # s (wall) for a node to come up, or the simulator to start
STALL_TIMEOUT = 30.0  # s (wall) without simulation progress before the run is given up
# s (wall) the trajectory node gets to exit once the simulator says it ended (status 'ended'):
# its exit_when_done follows the last /clock within a few ms
END_GRACE = 10.0
POLL_PERIOD = 0.1  # s between two looks at the processes and the progress
# s between the simulator's end and the controller's stop, so that the controller answers the
# last state: well below the controller's 0.5 s state timeout (in realtime it would then send
# zeros). An answer that comes later than that is not waited for (the tests allow the last state
# unanswered). A recorder that lags loses nothing of what was answered: every node, when it
# stops, first waits until its reliable subscribers have acknowledged what it published
# (params.deliver_published; before, with a 0.5 s drain and no such wait, two test suites
# running at once lost the last dozen answers of a lockstep run, and the drain was 3 s). The
# recorder, stopped last, then takes whatever DDS still holds for it (recorder_node.drain).
DRAIN_TIME = {'realtime': 0.2, 'lockstep': 0.2}
PROGRESS_EVERY = 5.0  # s between two progress lines when the output is not a terminal
# s the nodes get to stop on a terminal's Ctrl-C (sent to the whole process group) before the
# demo signals them itself: a second SIGINT while a node shuts down would end it abruptly.
INTERRUPT_GRACE = 2.0
VIEW_URL = re.compile(r'ws://[^\s]+:\d+')  # the address the viewer logs when it serves
VIEW_URL_WAIT = 5.0  # s for the viewer's first log line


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
        args = ros_arguments(name, self.parameters[name], self.options.params_files(name))
        self.procs[name] = NodeProcess(name, args,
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
        # The three together (their start-up is mostly imports and discovery, which overlap):
        # nothing on the run's topics moves before the simulator starts (the first
        # diagnostics, on wall-clock timers, may come before the recorder listens), and the
        # simulator starts only once all three are in the graph and the recorder listens.
        for name in ('recorder', 'trajectory', 'controller'):
            self._launch(name)
        listened = ('reference', 'effort_commands', 'controller/state')

        def ready() -> bool:
            return (monitor.has_publisher('reference', 'trajectory')
                    and monitor.has_publisher('effort_commands', 'controller')
                    and all(monitor.has_subscriber(t, 'recorder') for t in listened))

        if not self._wait_until(ready, 'the recorder, trajectory and controller nodes'):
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

        In realtime the simulator ends the run at ``stop_time`` (its status says ``ended``); a
        trajectory node that has not exited :data:`END_GRACE` s later is not waited for.

        A stall run's stopped controller is neither dead (``poll`` does not report a stopped
        child) nor a stalled run: the realtime simulator keeps stepping without it (under its
        timeout brake), so its steps still advance.
        """
        last_step, last_change = None, time.monotonic()
        ended_at = None  # wall time the simulator said it reached stop_time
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
            if status.get('ended') == 'true':
                if ended_at is None:
                    ended_at = time.monotonic()
                if time.monotonic() - ended_at > END_GRACE:
                    self._end_without_trajectory()
                    return
            step = status.get('step')
            if step != last_step:
                last_step, last_change = step, time.monotonic()
            elif time.monotonic() - last_change > STALL_TIMEOUT:
                self.result.failure = (
                    f'no simulation progress for {STALL_TIMEOUT:g} s at step {step} (simulator '
                    f'status: command {status.get("command")}); logs in {self.options.logs}')
                return

    def _end_without_trajectory(self) -> None:
        """
        End the run: the simulator reached the end, the trajectory node did not exit.

        The run is complete (the simulator steps no more); the trajectory node is stopped with
        the others, and what it was doing is in its log (see :meth:`NodeProcess.finish`).
        """
        self.result.ended = True
        self.result.notes.append(
            f'the trajectory node had not exited {END_GRACE:g} s after the simulator reached the '
            f'end of the run (exit_when_done); the run ended without it. The end of '
            f'{self.procs["trajectory"].log}:\n{log_tail(self.procs["trajectory"].log)}')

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
                   cli_args=['--ros-args', '--params-file', str(config_file(name)),
                             *(arg for path in self.options.params_files(name)
                               for arg in ('--params-file', str(path)))],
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
        # One process: no node stops (and delivers) before the bag is closed; take what DDS
        # still holds for the recorder, as the recorder process does at its stop.
        recorder_drain(executor, nodes['recorder'])
