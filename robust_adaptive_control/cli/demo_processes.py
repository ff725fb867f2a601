"""
The demo's node processes: their command lines, their supervision and the controller stall.

:class:`NodeProcess` runs one node in its own process (its log in ``logs/<node>.log``, niced
where the priorities say so); :func:`ros_arguments` turns the run's parameters into its
``--ros-args``; :func:`parse_summary` reads a node's ``final counts:`` line;
:class:`ControllerStall` stops and resumes the controller process (``--stall-controller``).
Used by the run engines of :mod:`.demo_runs`; docs/demo.md has the sequence.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Mapping
from collections.abc import Sequence
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import time
from typing import Any

from robust_adaptive_control.cli.demo_options import StallPlan
from robust_adaptive_control.domain import domain_environment
from robust_adaptive_control.launch_common import config_file
from robust_adaptive_control.nodes.params import STACKS_SIGNAL
import yaml

SIGINT_WAIT = 5.0  # s a node gets to stop after SIGINT, before SIGTERM
SIGTERM_WAIT = 3.0  # s after SIGTERM, before the stacks signal
STACKS_WAIT = 1.0  # s for a node to write its threads' stacks into its log, before SIGKILL
STACKS_TAIL_LINES = 60  # lines of the log (the stacks) in the note on a node that needed SIGKILL
STACK_DUMP_MARK = 'most recent call first'  # in every thread's stack that faulthandler writes
LOG_TAIL_LINES = 12
SUMMARY = re.compile(r'final counts: (?P<pairs>.*)$')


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


def ros_arguments(node: str, overrides: Mapping[str, Any],
                  params_files: Sequence[Path] = ()) -> list[str]:
    """``--ros-args --params-file config/<node>.yaml [--params-file F ...] -p name:=value ...``."""
    args = ['--ros-args', '--params-file', str(config_file(node))]
    for path in params_files:
        args += ['--params-file', str(path)]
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

        Before SIGKILL the node is sent ``STACKS_SIGNAL``: a node stuck where no signal handler
        runs (inside the middleware) writes where its threads are into its log.

        :param wait: seconds to wait after SIGINT.
        :return: None after a clean stop (exit status 0), else what happened.
        """
        escalation = ((None, wait), (signal.SIGTERM, SIGTERM_WAIT),
                      (STACKS_SIGNAL, STACKS_WAIT), (signal.SIGKILL, None))
        for sig, timeout in escalation:
            if sig is not None:
                self.popen.send_signal(sig)
            try:
                code = self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
            if sig is not None:
                note = (f'{self.name} did not stop within {wait:g} s of SIGINT: sent '
                        f'{sig.name}, {describe_exit(code)}')
                # A process that had not registered its stack dump yet (still importing) is
                # ended by the signal itself, and its log has no stacks.
                tail = log_tail(self.log, STACKS_TAIL_LINES)
                if sig == signal.SIGKILL and STACK_DUMP_MARK in tail:
                    note += (f' (the stacks of its threads then, from the end of '
                             f'{self.log}):\n{tail}')
                return note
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


