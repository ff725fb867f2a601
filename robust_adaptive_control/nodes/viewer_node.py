"""
Viewer node: the run live in Foxglove, over the Foxglove WebSocket protocol (docs/viewing.md).

At ``rate`` (30 Hz) on the steady clock it takes the newest ``joint_states`` and
``controller/state`` message, builds a scene frame and a signal record
(:mod:`robust_adaptive_control.viewing`) and logs them on the view's channels, which a Foxglove
WebSocket server serves at ``ws://host:port``. It never wakes up for a 1 kHz message: those two
topics are read by best-effort, depth-1 readers that belong to a second node of this process
which no executor spins (``<name>_sampler``), and are taken only when a frame is due; DDS keeps
just the newest sample meanwhile. What is drawn is built by
:class:`robust_adaptive_control.viewing.view_builder.ViewBuilder` (``view_bag`` uses the same
on a bag). ``simulator/status`` (1 Hz: failed actuators, loop figures)
and ``trajectory/path`` (the planned circle and the nonsingular disc, latched) arrive through
ordinary subscriptions. A malformed message is skipped with a throttled warning.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes.conversions import status_values
from robust_adaptive_control.nodes.failure_status import parse_failed_joints
from robust_adaptive_control.nodes.qos import REFERENCE_QOS
from robust_adaptive_control.nodes.qos import STATUS_QOS
from robust_adaptive_control.nodes.viewer_config import build_config
from robust_adaptive_control.nodes.viewer_config import TABLE
from robust_adaptive_control.nodes.viewer_config import ViewerConfig
from robust_adaptive_control.recording.cdr import read_joint_state
from robust_adaptive_control.units import NS_PER_S
from robust_adaptive_control.viewing.foxglove_scene import start_server
from robust_adaptive_control.viewing.foxglove_scene import ViewChannels
from robust_adaptive_control.viewing.scene import marker_lines
from robust_adaptive_control.viewing.view_builder import ViewBuilder
from robust_adaptive_control.viewing.view_builder import ViewSetup
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

NODE_NAME = 'viewer'
THROTTLE = 10.0  # s between two warnings about the same topic
# The sampled readers: best effort (a display needs no retransmission, and the loop's reliable
# writers then hold nothing back for the viewer), depth 1 (only the newest state matters).
SAMPLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)


def _unused(msg: Any) -> None:  # the sampled readers are taken from, never spun
    raise AssertionError('a sampled reader has no callback')


class NewestSample:
    """
    A reader of one topic that is read only when asked: :meth:`take` returns the newest message.

    :param node: a node that no executor spins (else the executor would take the messages).
    :param topic: the fully resolved topic name.
    """

    def __init__(self, node: Node, msg_type: type, topic: str) -> None:
        self.topic = topic
        self._sub = node.create_subscription(msg_type, topic, _unused, SAMPLE_QOS, raw=True)

    def take(self) -> bytes | None:
        """Return the newest serialized message that arrived since the last call, or None."""
        newest = None
        handle = self._sub.handle
        with handle:
            while True:
                got = handle.take_message(self._sub.msg_type, True)
                if got is None:
                    return newest
                newest = got[0]


class ViewerNode(Node):
    """
    The viewer: samples the run at the display rate and serves it to Foxglove.

    :param kwargs: passed to ``Node`` (tests inject ``context``, ``parameter_overrides``).
    :raises ValueError: the parameters do not build, or the server cannot bind its address.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.params = params.ValidatedParameters(self, TABLE, build=build_config,
                                                 on_change=self._reconfigure)
        config = self.params.config
        self._config = config
        self.frames = 0
        self.skipped = 0
        self._started = (time.monotonic(), time.process_time())
        self._warned: dict[str, float] = {}
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.builder = ViewBuilder(ViewSetup(
            model=config.model, lengths=config.lengths, passive=config.passive,
            joint_names=config.joint_names, trace_time=config.trace_time))
        self._sampler = Node(f'{self.get_name()}_sampler', namespace=self.get_namespace(),
                             context=self.context, use_global_arguments=False,
                             start_parameter_services=False, enable_rosout=False)
        self._states = NewestSample(self._sampler, JointState,
                                    self.resolve_topic_name('joint_states'))
        self._signals = NewestSample(self._sampler, JointState,
                                     self.resolve_topic_name('controller/state'))
        self.create_subscription(DiagnosticStatus, 'simulator/status', self._on_status,
                                 STATUS_QOS)
        self.create_subscription(MarkerArray, 'trajectory/path', self._on_path, REFERENCE_QOS)
        self.view = ViewChannels()
        try:
            self.server = start_server(self.view, config.host, config.port)
        except RuntimeError as err:
            self._sampler.destroy_node()
            raise ValueError(f'cannot serve the view on ws://{config.host}:{config.port}: '
                             f'{params.one_line(err)}') from None
        self._timer = self.create_timer(1.0 / config.rate, self.publish_frame,
                                        clock=self._steady)
        self.get_logger().info(
            f'Foxglove view of the {config.model} on ws://{config.host}:{self.server.port} '
            f'at {config.rate:g} Hz (open it in Foxglove: Open connection, Foxglove WebSocket)')

    @property
    def url(self) -> str:
        """The WebSocket address a client connects to."""
        return f'ws://{self._config.host}:{self.server.port}'

    def _reconfigure(self, config: ViewerConfig, changed: frozenset[str]) -> None:
        self._config = config
        if 'rate' in changed:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / config.rate, self.publish_frame,
                                            clock=self._steady)
        if 'trace_time' in changed:
            self.builder.set_trace_time(config.trace_time)

    def _warn(self, topic: str, text: str) -> None:
        now = self._steady.now().nanoseconds / NS_PER_S
        if now - self._warned.get(topic, -THROTTLE) >= THROTTLE:
            self._warned[topic] = now
            self.get_logger().warning(f'{topic}: {text} (skipped; repeats muted for '
                                      f'{THROTTLE:g} s)')

    def _on_status(self, msg: DiagnosticStatus) -> None:
        values = status_values(msg)
        failed = None
        text = values.get('failed_joints')
        if text is not None and self._config.model == 'arm':
            try:
                failed = parse_failed_joints(text, self._config.joint_names,
                                             self._config.passive)
            except ValueError as err:
                self._warn('simulator/status', str(err))
        self.builder.on_status(values, failed)

    def _on_path(self, msg: MarkerArray) -> None:
        try:
            self.builder.on_path(marker_lines(msg))
        except (TypeError, ValueError) as err:
            self._warn('trajectory/path', f'malformed path markers: {err}')

    def _take(self) -> None:
        """Give the builder the newest state and controller signals, if any came."""
        data = self._states.take()
        if data is not None:
            try:
                sec, nanosec, names, q, qd, effort = read_joint_state(data, with_effort=True)
                self.builder.on_state(sec * NS_PER_S + nanosec, names, q, qd, effort)
            except ValueError as err:
                self.skipped += 1
                self._warn('joint_states', str(err))
        data = self._signals.take()
        if data is not None:
            try:
                _, _, names, values, _, _ = read_joint_state(data, with_effort=False)
            except ValueError as err:
                self.skipped += 1
                self._warn('controller/state', str(err))
            else:
                self.builder.on_signals(names, values)

    def publish_frame(self) -> None:
        """Send one frame to every connected client (the timer's work)."""
        self._take()
        try:
            built = self.builder.frame()
        except ValueError as err:  # a non-finite angle: nothing to draw this time
            self.skipped += 1
            self._warn('joint_states', str(err))
            return
        if built is None:
            return
        try:
            self.view.log(*built)
        except (ValueError, OverflowError, TypeError) as err:  # never the end of the viewer
            self.skipped += 1
            self._warn('view', f'a frame could not be sent: {err}')
            return
        self.frames += 1

    def cpu_share(self) -> tuple[float, float]:
        """Return (wall s since start, CPU of this process in % of one core since start)."""
        wall = time.monotonic() - self._started[0]
        cpu = time.process_time() - self._started[1]
        return wall, 100.0 * cpu / wall if wall > 0.0 else 0.0

    def destroy_node(self) -> None:
        wall, cpu = self.cpu_share()
        self.get_logger().info(f'final counts: frames={self.frames} skipped={self.skipped} '
                               f'wall_s={wall:.1f} cpu_pct={cpu:.1f}')
        self.server.stop()
        self.view.close()
        self._sampler.destroy_node()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the viewer until Ctrl-C or SIGTERM."""
    return params.main(ViewerNode, args, executor_factory=EventsExecutor,
                       restore_signals=False)


if __name__ == '__main__':
    sys.exit(main())
