"""
Table-driven ROS parameters and the Jazzy ``main()`` shared by every node of the package.

A node lists its parameters once, as a table of :class:`..settings.ParamSpec` rows (name,
default, description with unit, read-only flag, inclusive range): plain data, without ROS
(:mod:`robust_adaptive_control.settings`), the hand-written equivalent of a
generate_parameter_library YAML. :func:`descriptor` binds a row to rclpy.
:class:`ValidatedParameters` declares the table with full descriptors, builds the node's
configuration object from the values (the builder raises ``ValueError`` with a sentence),
refuses any later set that would not build, with that sentence as the reason, and hands
accepted changes to the node after they are stored.

Typical use inside a node's ``__init__``::

    self.params = ValidatedParameters(self, TABLE, build=MyConfig.from_parameters,
                                      on_change=self._reconfigure)
    config = self.params.config          # built from the declared values (fail fast)

A node without rules across parameters can simply call ``values = declare(self, TABLE)``. At
the bottom of the node module::

    def main(args=None):
        return params.main(MyNode, args)
"""

from __future__ import annotations

import array
from collections.abc import Callable
from collections.abc import Mapping
from collections.abc import Sequence
import faulthandler
import signal
import threading
import time
from typing import Any
from typing import Generic
from typing import TypeVar

from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from robust_adaptive_control.settings import deprecated_alias
from robust_adaptive_control.settings import ParamSpec

# A node process dumps the stacks of all its threads into its standard error (its log under the
# demo or ros2 launch) on this signal, and goes on running: `kill -USR1 <pid>` shows where a node
# that does not stop is stuck. The demo sends it before it SIGKILLs a node.
STACKS_SIGNAL = signal.SIGUSR1
# s, at most, a node waits at its stop for its reliable subscribers to acknowledge what it
# published (deliver_published): well below the demo's 5 s between SIGINT and SIGTERM
DELIVERY_WAIT = 2.0

ConfigT = TypeVar('ConfigT')
NodeT = TypeVar('NodeT', bound=Node)


def descriptor(row: ParamSpec) -> ParameterDescriptor:
    """Return the rclpy ``ParameterDescriptor`` of a table row (range, read-only, rules)."""
    desc = ParameterDescriptor(
        description=row.description, read_only=row.read_only,
        additional_constraints=row.constraints, dynamic_typing=row.dynamic_typing)
    if row.range is not None:  # a numeric default (checked by the row itself)
        low, high = row.range
        if isinstance(row.default, int):
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
        else:
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high))]
    return desc


def plain(value: Any) -> Any:
    """Return a parameter value as plain Python: arrays (``array.array``, list) become tuples."""
    if isinstance(value, (array.array, list, tuple)):
        return tuple(value)
    return value


def _carry_renamed_overrides(node: Node, table: Sequence[ParamSpec]) -> None:
    """Give a renamed row the value its former name was given (params file, ``-p``); warn."""
    overrides = getattr(node, '_parameter_overrides', None)
    if overrides is None:
        return
    for row in table:
        old = overrides.get(row.renamed_from) if row.renamed_from else None
        if old is None:
            continue
        if row.name in overrides:
            node.get_logger().warning(
                f"parameter '{row.renamed_from}' is deprecated and ignored: '{row.name}' is "
                'given too')
            continue
        overrides[row.name] = Parameter(row.name, old.type_, old.value)
        node.get_logger().warning(
            f"parameter '{row.renamed_from}' is deprecated: use '{row.name}' (the value is "
            'taken; the old name goes in the next release)')


def declare(node: Node, table: Sequence[ParamSpec]) -> dict[str, Any]:
    """
    Declare every row of ``table`` on ``node``; overrides (YAML, CLI, tests) take precedence.

    A renamed row (``renamed_from``) takes the override of its former name, which is declared
    too (:func:`deprecated_alias`), so that old params files and ``ros2 param set`` keep working.

    :return: name -> current value (plain Python, see :func:`plain`).
    """
    _carry_renamed_overrides(node, table)
    rows = [*table, *(deprecated_alias(row) for row in table if row.renamed_from)]
    node.declare_parameters('', [(row.name, row.default, descriptor(row)) for row in rows])
    return read(node, [row.name for row in table])


def read(node: Node, names: Sequence[str]) -> dict[str, Any]:
    """Return the current values of the named (declared) parameters, as plain Python."""
    return {name: plain(node.get_parameter(name).value) for name in names}


class ValidatedParameters(Generic[ConfigT]):
    """
    The parameters of one node, validated as a whole by a configuration builder.

    Rows already declared on the node (e.g. a read-only selector declared first because its
    value picks the defaults of other rows) are read, not declared again.

    :param node: the node that owns the parameters.
    :param table: its parameter table.
    :param build: values (name -> plain value) -> configuration; raises ``ValueError`` with a
        human sentence when the values are inconsistent (a ``TypeError`` from a later set is
        refused the same way).
    :param on_change: called after an accepted set with the new configuration and the names
        that changed (post-set callback: the new values are already stored).
    :raises ValueError: from ``build`` when the declared values do not build (fail fast).
    """

    def __init__(self, node: Node, table: Sequence[ParamSpec],
                 build: Callable[[Mapping[str, Any]], ConfigT],
                 on_change: Callable[[ConfigT, frozenset[str]], None] | None = None) -> None:
        self._node = node
        self._build = build
        self._on_change = on_change
        # Former name -> current name of the renamed rows (docs: ParamSpec.renamed_from).
        self._renamed = {row.renamed_from: row.name for row in table if row.renamed_from}
        declare(node, [row for row in table if not node.has_parameter(row.name)])
        self.values: dict[str, Any] = read(node, [row.name for row in table])
        self.config: ConfigT = build(self.values)
        self._validated: tuple[dict[str, Any], ConfigT] | None = None
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _owned(self, parameters: Sequence[Parameter]) -> dict[str, Any]:
        # Names this table does not own (use_sim_time, another helper's rows) pass through; a
        # former name stands for its row.
        return {self._renamed.get(p.name, p.name): plain(p.value) for p in parameters
                if p.name in self.values or p.name in self._renamed}

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        changed = self._owned(parameters)
        if changed:
            values = {**self.values, **changed}
            try:
                config = self._build(values)
            except (ValueError, TypeError) as err:
                # TypeError too: a value of a dynamically typed row must not crash the service.
                return SetParametersResult(successful=False, reason=str(err))
            # Kept for the post-set callback of this same set: the configuration (a control law
            # for the controller) is built once per accepted set, not twice.
            self._validated = (values, config)
        return SetParametersResult(successful=True)

    def _apply(self, parameters: list[Parameter]) -> None:
        changed = self._owned(parameters)
        if not changed:
            return
        if all(self.values[name] == value for name, value in changed.items()):
            return  # the mirror of a renamed row (see _mirror_renamed): nothing new
        self.values.update(changed)
        validated, self._validated = self._validated, None
        if validated is not None and validated[0] == self.values:
            self.config = validated[1]
        else:
            self.config = self._build(self.values)
        self._mirror_renamed(parameters)
        if self._on_change is not None:
            self._on_change(self.config, frozenset(changed))

    def _mirror_renamed(self, parameters: Sequence[Parameter]) -> None:
        """Keep a renamed row and its former name equal, whichever was set; warn on the old."""
        current = {new: old for old, new in self._renamed.items()}
        for parameter in parameters:
            old_name = parameter.name if parameter.name in self._renamed else None
            other = self._renamed.get(parameter.name) or current.get(parameter.name)
            if other is None:
                continue
            if old_name is not None:
                self._node.get_logger().warning(
                    f"parameter '{old_name}' is deprecated: use '{other}' (set as well)")
            if plain(self._node.get_parameter(other).value) != plain(parameter.value):
                self._node.set_parameters([Parameter(other, value=parameter.value)])


def spin_forever(node: Node, executor: Executor, period: float = 0.1) -> None:
    """
    Spin ``executor`` until ``node``'s context shuts down, always with a finite timeout.

    A finite ``timeout_sec`` keeps the EventsExecutor responsive to shutdown (measured with
    this rclpy build).

    :param period: longest wait per ``spin_once`` (s).
    """
    while running(node):
        executor.spin_once(timeout_sec=period)


_STOP = threading.Event()


def stop_requested() -> bool:
    """Return True once SIGINT or SIGTERM has reached a process started by :func:`main`."""
    return _STOP.is_set()


def stop_event() -> threading.Event:
    """Return the event SIGINT and SIGTERM set in a process started by :func:`main`."""
    return _STOP


def running(node: Node) -> bool:
    """Return True while ``node``'s context is up and no stop has been requested."""
    return node.context.ok() and not _STOP.is_set()


def _request_stop(signum: int, frame: Any) -> None:
    _STOP.set()


def deliver_published(node: Node, timeout: float = DELIVERY_WAIT) -> bool:
    """
    Wait until every reliable subscriber has acknowledged what ``node`` published.

    A node that is destroyed takes the samples its publishers still hold with it: a subscriber
    that lags (a recorder starved of CPU) would lose the last messages of a run. Called by
    :func:`main` before it destroys the node; best-effort publishers return at once.

    :param timeout: longest wait in all (s): a subscriber that died without leaving the graph
        never acknowledges.
    :return: True when every publisher's data was acknowledged in time.
    """
    deadline = time.monotonic() + timeout
    for publisher in list(node.publishers):
        left = deadline - time.monotonic()
        try:
            if left <= 0.0 or not publisher.wait_for_all_acked(Duration(seconds=left)):
                return False
        except Exception:  # noqa: BLE001 - a publisher already destroyed: nothing to deliver
            continue
    return True


def one_line(err: BaseException) -> str:
    """Return the message of ``err`` on one line (rcl errors carry a multi-line backtrace)."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    text = lines[0] if lines else type(err).__name__
    # rcl appends ', at ./src/rcl/arguments.c:...' to its messages: not for users.
    return text.split(', at /')[0].split(', at ./')[0]


def init_from_command_line(args: list[str] | None, report: Callable[[str], None]) -> bool:
    """
    ``rclpy.init`` without signal handlers; a command line rcl cannot read is one line.

    :param report: gets ``the command line could not be read: <reason>`` on failure.
    :return: True when rclpy is initialised.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as err:  # noqa: BLE001 - rcl raises RCLError/RuntimeError for bad args
        report(f'the command line could not be read: {one_line(err)}')
        return False
    return True


def unknown_overrides(node: Node) -> list[str]:
    """
    Names given to ``node`` (params file, ``-p``) that it never declared: typos, mostly.

    rclpy keeps the overrides in ``Node._parameter_overrides`` (no public accessor in Jazzy);
    a name the node did not declare is otherwise silently ignored.
    """
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    return sorted(name for name in overrides
                  if not node.has_parameter(name) and not name.startswith('qos_overrides.'))


def warn_unknown_overrides(node: Node) -> None:
    """Log one warning naming every override ``node`` does not have (see above)."""
    unknown = unknown_overrides(node)
    if unknown:
        node.get_logger().warning(
            f'unknown parameter(s) ignored: {", ".join(unknown)} (not parameters of '
            f'{node.get_name()}; `ros2 param list` shows the ones it has)')


def main(node_factory: Callable[[], NodeT], args: list[str] | None = None, *,
         executor_factory: Callable[..., Executor] = SingleThreadedExecutor,
         spin: Callable[[NodeT, Executor], int | None] = spin_forever,
         restore_signals: bool = True) -> int:
    """
    Run a node: the usual Jazzy ``main()``, with a clean shutdown on Ctrl-C or SIGTERM.

    SIGINT and SIGTERM only set a stop flag (rclpy's own handlers are off): spin loops check
    :func:`running` and return, and only then is the node destroyed and the context shut down.
    rclpy's default handler would raise ``KeyboardInterrupt`` inside whatever callback runs, which
    aborts a process spinning the C++ EventsExecutor, and would shut the context down while
    callbacks still publish; a terminal Ctrl-C under ``ros2 launch`` sends the signal twice (to
    the process group and from launch), so the handler must be idempotent.

    :param node_factory: builds the node (usually the node class itself).
    :param args: command line (``None``: ``sys.argv``), ``--ros-args`` included.
    :param executor_factory: builds the executor, e.g. ``rclpy.experimental.EventsExecutor``
        (called with the node's ``context``).
    :param spin: runs ``(node, executor)`` until shutdown (default :func:`spin_forever`); it
        may return the exit status (None: 0), e.g. 1 when the node's work failed.
    :param restore_signals: put the previous SIGINT/SIGTERM handlers back before returning (for
        a caller that goes on); a process entry point passes False, so that a second signal
        while the interpreter exits (``ros2 launch`` forwards the terminal's Ctrl-C, which the
        process group already got) still only sets the flag instead of ending the process with
        a ``KeyboardInterrupt``.
    :return: exit status: 0 (or what ``spin`` returned), 1 when the node refused its
        parameters at start-up (a ``ValueError``, ``TypeError`` or ``ParameterException``: a
        bad value, a bag that cannot be created or read), 2 when the command line (a
        ``--params-file`` that is missing or not YAML, a malformed ``--ros-args``) could not be
        read. Either is one FATAL line with the reason, never a traceback.
    """
    _STOP.clear()
    if not init_from_command_line(
            args, lambda reason: get_logger('main').fatal(f'could not start: {reason}')):
        return 2
    previous = {sig: signal.signal(sig, _request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    if not restore_signals:  # a process of its own: see STACKS_SIGNAL
        faulthandler.register(STACKS_SIGNAL, all_threads=True)
    node = None
    code = 0
    try:
        try:
            node = node_factory()
        except (ValueError, TypeError, ParameterException) as err:
            get_logger('main').fatal(f'could not start: {one_line(err)}')
            return 1
        warn_unknown_overrides(node)
        executor = executor_factory(context=node.context)
        executor.add_node(node)
        code = spin(node, executor) or 0
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if node.context.ok() and not deliver_published(node):
                get_logger(f'{node.get_name()}.shutdown').warning(
                    f'a subscriber had not acknowledged every message within '
                    f'{DELIVERY_WAIT:g} s of the stop; the node stops anyway')
            node.destroy_node()
        rclpy.try_shutdown()
        if restore_signals:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return code
