"""
The demo's monitor node: it follows the simulator's status and ``/clock`` and the graph.

:func:`init_context` starts rclpy on the run's domain for this process; the run engines
(:mod:`.demo_runs`) wait on the monitor for the nodes to come up and follow the run with it.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from robust_adaptive_control.nodes.simulator_node import STATUS_QOS
from rosgraph_msgs.msg import Clock as ClockMsg

# /clock for the monitor: newest only, best effort (compatible with the simulator's reliable
# writer, which then never waits for this reader's acknowledgements).
MONITOR_CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                               reliability=ReliabilityPolicy.BEST_EFFORT,
                               durability=DurabilityPolicy.VOLATILE)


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


def init_context(domain_id: int) -> Context:
    """Initialise a private rclpy context on the run's domain, without signal handlers."""
    context = Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    return context


