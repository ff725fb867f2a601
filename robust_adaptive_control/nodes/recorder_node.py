"""
Recorder node: raw subscriptions to the run's topics, written to a rosbag2-format MCAP bag.

A thin wrapper over :class:`robust_adaptive_control.recording.bag_writer.BagWriter`. Topics are
subscribed as soon as discovery shows a publisher, with a QoS adapted to the publishers (as
rosbag2 does), and the serialized bytes are queued for a writing thread
(:class:`~robust_adaptive_control.recording.bag_writer.BackgroundBagWriter`), so a slow disk
never stalls the subscriptions (docs/recording.md). Log and publish time are
``time.time_ns()`` in the callback: the EventsExecutor of this rclpy build cannot call a
callback that also takes the message info.
"""

from collections.abc import Callable
from collections.abc import Sequence
import gc
import importlib
import sys
import time
from typing import Any

from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.topic_endpoint_info import TopicEndpointInfo
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes.recorder_config import TABLE
from robust_adaptive_control.recording import schema
from robust_adaptive_control.recording.bag_writer import BackgroundBagWriter
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.recording.names import stamped_path

# Keep-last depth of each subscription: 4 s of a 1 kHz topic wait while the process is starved
# of CPU (measured: with 100, a loaded machine lost bursts that 1000 kept; with 1000, two test
# suites running at once lost 365 of 5962 joint_states of a lockstep run).
SUBSCRIPTION_DEPTH = 4000
SPIN_TIMEOUT = 0.05  # s; the EventsExecutor must never spin without a timeout
# On SIGINT/SIGTERM the recorder first takes what DDS still holds for it (a lagging recorder can
# be up to SUBSCRIPTION_DEPTH messages behind): it stops once no message came for DRAIN_IDLE,
# and after DRAIN_MAX in any case (publishers that never stop).
DRAIN_IDLE = 0.1  # s
DRAIN_MAX = 2.0  # s

def message_class(type_name: str) -> type:
    """
    Import the Python class of a message type.

    :param type_name: ``pkg/msg/Type`` (or ``pkg/Type``).
    :return: the generated message class, e.g. ``sensor_msgs.msg.JointState``.
    :raises BagError: the package or type is not installed.
    """
    package, namespace, name = schema.split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f'{package}.{namespace}'), name)
    except (ImportError, AttributeError) as err:
        raise BagError(f'message type {type_name} is not installed ({err})') from err


def offered_qos(info: TopicEndpointInfo) -> dict[str, Any]:
    """
    Describe one publisher's QoS as a plain dict for :func:`bag_writer.qos_to_v9`.

    :param info: an entry of ``Node.get_publishers_info_by_topic``.
    :return: policies as rmw enum members, durations in ns.
    """
    qos = info.qos_profile
    return {
        'history': qos.history, 'depth': qos.depth, 'reliability': qos.reliability,
        'durability': qos.durability, 'deadline': qos.deadline.nanoseconds,
        'lifespan': qos.lifespan.nanoseconds, 'liveliness': qos.liveliness,
        'liveliness_lease_duration': qos.liveliness_lease_duration.nanoseconds,
        'avoid_ros_namespace_conventions': qos.avoid_ros_namespace_conventions,
    }


def subscription_qos(publishers: Sequence[TopicEndpointInfo]) -> QoSProfile:
    """
    Choose a subscription QoS that matches every publisher (rosbag2 ``adapt_request_to_offers``).

    :param publishers: the topic's publishers.
    :return: reliable unless a publisher is best effort; transient local only if all are.
    """
    profiles = [p.qos_profile for p in publishers]
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in profiles)
    latched = bool(profiles) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=SUBSCRIPTION_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def common_type_hash(publishers: Sequence[TopicEndpointInfo]) -> str:
    """
    Return the type hash all publishers report, or ``''`` if they differ or report none.

    :param publishers: the topic's publishers.
    :return: ``RIHS01_...`` or ``''`` (never the literal ``INVALID``).
    """
    hashes = {str(p.topic_type_hash) for p in publishers}
    if len(hashes) != 1:
        return ''
    value = hashes.pop()
    return '' if value == 'INVALID' else value


def default_output() -> str:
    """Return ``runs/bag_<YYYY_MM_DD-HH_MM_SS>`` for the local time, ``-2`` ... if taken."""
    return str(stamped_path('bag_'))


class RecorderNode(Node):
    """
    Record the configured topics into one bag; call :meth:`close` to finish it.

    :param kwargs: passed to ``Node.__init__`` (tests inject ``context``, overrides, cli_args).
    :raises BagError: the output folder exists or cannot be created; a bad compression.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder', **kwargs)
        value = params.declare(self, TABLE)
        self._wanted = {self.resolve_topic_name(t): t for t in value['topics']}
        output = value['output'] or default_output()
        self._writer = BackgroundBagWriter(
            BagWriter(output, compression=value['compression'], chunk_size=value['chunk_size']),
            flush_period=value['flush_period'])
        self._subscribed: dict[str, Any] = {}
        self._error: BagError | None = None
        self._closed = False
        self._dropped_reported = 0
        self.received = 0  # messages taken from DDS (written, or dropped on a full queue)
        self._check_timer = self.create_timer(value['flush_period'], self._check)
        self._discovery_timer = self.create_timer(value['discovery_period'], self.discover)
        self.get_logger().info(f'recording to {self._writer.path}')
        self.discover()

    @property
    def output(self) -> str:
        """The bag folder being written."""
        return str(self._writer.path)

    @property
    def error(self) -> BagError | None:
        """The write error that stopped the recording (disk full), or None."""
        return self._error

    @property
    def subscribed_topics(self) -> list[str]:
        """Fully qualified names of the topics subscribed so far."""
        return list(self._subscribed)

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages recorded so far, per subscribed topic."""
        return self._writer.message_counts

    def discover(self) -> None:
        """Subscribe to every wanted topic that has a publisher now; stop looking when done."""
        if self._closed:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self._wanted and name not in self._subscribed and types:
                self._subscribe(name, types)
        if len(self._subscribed) == len(self._wanted):
            self._discovery_timer.cancel()

    def _subscribe(self, name: str, types: list[str]) -> None:
        publishers = self.get_publishers_info_by_topic(name)
        if not publishers:
            return
        type_name = types[0]
        if len(types) > 1:
            self.get_logger().warning(f'{name} has several types {types}; recording {type_name}')
        try:
            msg_type = message_class(type_name)
            self._writer.add_topic(name, type_name, [offered_qos(p) for p in publishers],
                                   common_type_hash(publishers))
        except BagError as err:
            self.get_logger().error(f'cannot record {name}: {err}')
            self._wanted.pop(name)
            return
        self._subscribed[name] = self.create_subscription(
            msg_type, name, self._callback_for(name), subscription_qos(publishers), raw=True)
        self.get_logger().info(f'recording {name} ({type_name})')

    def _callback_for(self, topic: str) -> Callable[[bytes], None]:
        write = self._writer.write
        now_ns = time.time_ns

        def on_message(data: bytes) -> None:
            stamp = now_ns()
            self.received += 1
            try:
                write(topic, data, stamp, stamp)
            except BagError as err:
                self._fail(err)

        return on_message

    def _check(self) -> None:
        """Surface the writing thread's failure and any refused (queue full) messages."""
        try:
            self._writer.check()
        except BagError as err:
            self._fail(err)
        if self._writer.dropped > self._dropped_reported:
            self._dropped_reported = self._writer.dropped
            self.get_logger().warning(
                f'{self._dropped_reported} messages dropped so far: the disk is slower than '
                'the messages arrive')

    def _fail(self, err: BagError) -> None:
        if self._error is None:
            self._error = err
            self.get_logger().error(f'recording stopped: {err}')

    def close(self) -> dict[str, int]:
        """
        Stop recording and finish the bag (metadata, index, metadata.yaml); log the counts.

        :return: messages recorded per topic.
        """
        if self._closed:
            return self._writer.message_counts
        self._closed = True
        self._check_timer.cancel()
        self._discovery_timer.cancel()
        for subscription in self._subscribed.values():
            self.destroy_subscription(subscription)
        try:
            self._writer.close()
        except BagError as err:
            self._fail(err)
        counts = self._writer.message_counts
        dropped = f'; {self._writer.dropped} dropped (queue full)' if self._writer.dropped else ''
        summary = ', '.join(f'{topic} {count}' for topic, count in counts.items()) or 'nothing'
        self.get_logger().info(
            f'recorded {sum(counts.values())} messages to {self._writer.path}: {summary}'
            f'{dropped}')
        return counts


def drain(executor: Any, node: RecorderNode, idle: float = DRAIN_IDLE,
          longest: float = DRAIN_MAX) -> int:
    """
    Take the messages DDS still holds for ``node``, until none came for ``idle`` s.

    :param executor: the executor ``node`` spins on.
    :param longest: stop after this long in any case (s).
    :return: the messages taken.
    """
    start = time.monotonic()
    first = last = node.received
    quiet_since = start
    while True:
        executor.spin_once(timeout_sec=idle / 4.0)
        now = time.monotonic()
        if node.received != last:
            last, quiet_since = node.received, now
        if now - quiet_since >= idle or now - start >= longest or node.error is not None:
            return last - first


def _record(node: RecorderNode, executor: Any) -> int:
    """
    Spin until SIGINT/SIGTERM (or a write error), take what DDS still holds, finish the bag.

    :return: 0, or 1 when a write failed (the node logged why).
    """
    # Everything allocated so far lives for the whole run: keep it out of every collection.
    gc.freeze()
    try:
        while params.running(node) and node.error is None:
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
        if node.error is None:
            drain(executor, node)
    except ExternalShutdownException:
        pass
    finally:
        node.close()
    return 1 if node.error is not None else 0


def main(args: list[str] | None = None) -> int:
    """
    Run the recorder until SIGINT or SIGTERM, then finish the bag.

    :param args: command line arguments for rclpy (``--ros-args ...``); default sys.argv.
    :return: 0 on a clean stop, 1 if the bag could not be created (one FATAL line ``could not
        start: <reason>``) or a write failed, 2 when the command line (``--params-file``,
        ``--ros-args``) could not be read (:func:`.params.main`, as every node).
    """
    return params.main(RecorderNode, args, executor_factory=EventsExecutor, spin=_record,
                       restore_signals=False)


if __name__ == '__main__':
    sys.exit(main())
