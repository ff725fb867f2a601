"""
Replay node: publishes a recorded bag's topics again with their original timing.

The serialized bytes from the bag are published as they are (``Publisher.publish`` accepts
``bytes`` and sends them raw), with publishers of the types recorded in the bag. Pacing is a
sleep-until-deadline loop on the monotonic clock: message ``k`` goes out at
``t0 + (log_time_k - log_time_start) / rate``.
"""

from collections.abc import Sequence
import sys
import threading
import time
from typing import Any

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes.recorder_node import message_class
from robust_adaptive_control.nodes.replay_config import TABLE
from robust_adaptive_control.recording.bag_reader import iter_raw
from robust_adaptive_control.recording.bag_reader import read_index
from robust_adaptive_control.recording.errors import BagError
from robust_adaptive_control.units import NS_PER_S
from rosgraph_msgs.msg import Clock
import yaml

CLOCK_TOPIC = '/clock'
# /clock goes out before a message whose bag time is at least this far past the last one (ns).
CLOCK_MIN_STEP_NS = 1_000_000
PUBLISHER_DEPTH = 100
SPIN_TIMEOUT = 0.05  # s; the EventsExecutor must never spin without a timeout

# An empty list cannot carry its type, so 'topics' is declared as a typed, unset parameter.
TOPICS_DESCRIPTOR = ParameterDescriptor(
    description='topics to play (absolute, or relative to /); empty or unset: all',
    read_only=True)


def _qos_from_offers(profiles: Sequence[dict[str, Any]]) -> QoSProfile:
    """Offer what the recorded publishers offered: best effort or latched only if all were."""
    best_effort = bool(profiles) and all(
        p.get('reliability') == 'best_effort' for p in profiles)
    latched = bool(profiles) and all(p.get('durability') == 'transient_local' for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _offers(metadata: dict[str, str]) -> list[dict[str, Any]]:
    try:
        profiles = yaml.safe_load(metadata.get('offered_qos_profiles', '') or '[]')
    except yaml.YAMLError:
        return []
    return [p for p in profiles if isinstance(p, dict)] if isinstance(profiles, list) else []


class ReplayNode(Node):
    """
    Publish a bag's messages with their recorded timing; :meth:`play` does the work.

    :param kwargs: passed to ``Node.__init__`` (tests inject ``context``, overrides, cli_args).
    :raises BagError: no bag given, the bag is unreadable or empty, a topic is not in it, or a
        recorded type is not installed.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('replay', **kwargs)
        value = params.declare(self, TABLE)
        self.declare_parameter('topics', Parameter.Type.STRING_ARRAY, TOPICS_DESCRIPTOR)
        self._bag = value['bag']
        self._rate = value['rate']
        self._offset_ns = round(value['start_offset'] * NS_PER_S)
        self._loop = value['loop']
        if not self._bag:
            raise BagError('parameter bag is required: the bag folder or .mcap file to play')
        index = read_index(self._bag)
        if index.message_count == 0:
            raise BagError(f'bag {self._bag} is empty: it holds no messages')
        self._start_ns = index.start_ns + self._offset_ns
        channels = {c.topic: c for c in index.channels.values()}
        selected = self._selected_topics(list(channels))
        self._clock_pub = None
        if value['publish_clock']:
            selected = [t for t in selected if t != CLOCK_TOPIC]
            self._clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, PUBLISHER_DEPTH)
        self._publishers_by_topic: dict[str, Publisher] = {}
        for topic in selected:
            channel = channels[topic]
            self._publishers_by_topic[topic] = self.create_publisher(
                message_class(index.type_of(channel)), topic,
                _qos_from_offers(_offers(channel.metadata)))
        self._topics = selected

    def _selected_topics(self, available: list[str]) -> list[str]:
        requested = self.get_parameter_or(
            'topics', Parameter('topics', Parameter.Type.STRING_ARRAY, [])).value
        if not requested:
            return available
        names = [t if t.startswith('/') else '/' + t for t in requested]
        missing = [t for t in names if t not in available]
        if missing:
            raise BagError(f'topic(s) {", ".join(missing)} not in bag {self._bag}; it has: '
                           f'{", ".join(available)}')
        return names

    @property
    def topic_publishers(self) -> dict[str, Publisher]:
        """The publisher of each played topic (``/clock`` not included)."""
        return dict(self._publishers_by_topic)

    @property
    def clock_publisher(self) -> Publisher | None:
        """The ``/clock`` publisher if ``publish_clock`` is set."""
        return self._clock_pub

    def play(self, stop: threading.Event | None = None) -> int:
        """
        Publish the bag (again and again if ``loop``) until it ends or ``stop`` is set.

        :param stop: set it from another thread or a signal handler to end early.
        :return: the number of bag messages published.
        """
        stop = stop or threading.Event()
        published = self._play_once(stop)
        while self._loop and not stop.is_set():
            published += self._play_once(stop)
        return published

    def _play_once(self, stop: threading.Event) -> int:
        published = 0
        last_clock_ns = -CLOCK_MIN_STEP_NS
        t0 = time.monotonic()
        for message in iter_raw(self._bag, self._topics):
            if message.log_time_ns < self._start_ns:
                continue
            delay = (message.log_time_ns - self._start_ns) / NS_PER_S / self._rate
            remaining = t0 + delay - time.monotonic()
            if remaining > 0 and stop.wait(remaining):
                break
            if stop.is_set():
                break
            if self._clock_pub is not None and (
                    message.log_time_ns - last_clock_ns >= CLOCK_MIN_STEP_NS):
                self._publish_clock(message.log_time_ns)
                last_clock_ns = message.log_time_ns
            self._publishers_by_topic[message.topic].publish(message.data)
            published += 1
        return published

    def _publish_clock(self, stamp_ns: int) -> None:
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        self._clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))


def _spin(executor: Any, done: threading.Event) -> None:
    """Serve the node's services (parameters) while the main thread publishes."""
    try:
        while not done.is_set():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
    except ExternalShutdownException:
        done.set()


def _play(node: ReplayNode, executor: Any) -> int:
    """
    Play the bag in this thread while another one serves the node (its parameter services).

    :return: 0 when the bag was played or playing was stopped by SIGINT/SIGTERM, 1 when the bag
        could not be read on the way (one error line).
    """
    done = threading.Event()
    spinner = threading.Thread(target=_spin, args=(executor, done), daemon=True)
    spinner.start()
    try:
        count = node.play(params.stop_event())
    except BagError as err:
        node.get_logger().error(f'cannot play the bag: {params.one_line(err)}')
        return 1
    finally:
        done.set()
        spinner.join()
    node.get_logger().info(f'played {count} messages from {node.get_parameter("bag").value}')
    return 0


def main(args: list[str] | None = None) -> int:
    """
    Play the bag given by the ``bag`` parameter, then exit (unless ``loop``).

    :param args: command line arguments for rclpy (``--ros-args -p bag:=...``); default sys.argv.
    :return: 0 when the bag was played or playing was stopped by SIGINT/SIGTERM, 1 on a bad bag
        (one FATAL line ``could not start: <reason>``, or an error line while playing), 2 when
        the command line (``--params-file``, ``--ros-args``) could not be read
        (:func:`.params.main`, as every node).
    """
    return params.main(ReplayNode, args, executor_factory=EventsExecutor, spin=_play,
                       restore_signals=False)


if __name__ == '__main__':
    sys.exit(main())
