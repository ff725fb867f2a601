"""A controller stand-in for the simulator tests, and the helper that connects it."""

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from robust_adaptive_control.nodes import conversions
from robust_adaptive_control.nodes.simulator_node import COMMAND_QOS
from robust_adaptive_control.nodes.simulator_node import SimulatorNode
from robust_adaptive_control.nodes.simulator_node import STATUS_QOS
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

MS = 1_000_000  # ns per step at the default 1 kHz


PROBE_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)


class Probe(Node):
    """
    Controller stand-in: records every message and answers each new state stamp once.

    :param policy: step k -> command values, or None to send nothing.
    :param limit: number of commands to send at most.
    """

    def __init__(self, policy=None, limit=0, **kwargs):
        super().__init__('probe', **kwargs)
        self.policy, self.limit = policy, limit
        self.states, self.clocks, self.tips, self.status = [], [], [], None
        self.sent = 0
        self._last_answered = None
        self.publisher = self.create_publisher(Float64MultiArray, 'effort_commands', COMMAND_QOS)
        self.create_subscription(JointState, 'joint_states', self._on_state, PROBE_QOS)
        self.create_subscription(Clock, '/clock', self.clocks.append, PROBE_QOS)
        self.create_subscription(PointStamped, 'end_effector', self.tips.append, PROBE_QOS)
        self.create_subscription(DiagnosticStatus, 'simulator/status', self._on_status,
                                 STATUS_QOS)

    def _on_state(self, msg):
        stamp, q, qd, tau = conversions.joint_state_values(msg)
        self.states.append((stamp, q, qd, tau))
        if self.policy is not None and stamp != self._last_answered and self.sent < self.limit:
            self._last_answered = stamp
            self.send(self.policy(stamp // MS))

    def _on_status(self, msg):
        self.status = {kv.key: kv.value for kv in msg.values}
        self.status['level'] = msg.level

    def send(self, values, answers=None):
        """Publish a command; ``answers``: the stamp (ns) it answers (tagged as the controller)."""
        if answers is None:
            msg = Float64MultiArray()
            msg.data = [float(v) for v in values]
        else:
            msg = conversions.float64_array_message(len(values), tagged=True)
            conversions.fill_float64_array(msg, [float(v) for v in values])
            conversions.tag_command(msg, None if answers == 'none' else answers)
        self.publisher.publish(msg)
        self.sent += 1

    def answer_by_hand(self, k, values, limit):
        """
        Answer state k with ``values`` now, and answer every new state after it up to ``limit``.

        State k counts as answered: a re-publication of it still queued for this node (the
        lockstep simulator re-publishes a state every 0.1 s while it waits) is not answered a
        second time, which would spend one answer of the limit on a command the simulator
        ignores and stop the run one state early.
        """
        self.limit, self._last_answered = limit, k * MS
        self.send(values)

    def distinct(self):
        """First message of each stamp, in stamp order: stamp -> (q, qd, tau)."""
        out = {}
        for stamp, q, qd, tau in self.states:
            out.setdefault(stamp, (q, qd, tau))
        return dict(sorted(out.items()))


def connected(sim, probe):
    """Both directions matched (commands and states), so no first message is lost."""
    return (probe.publisher.get_subscription_count() > 0
            and sim.count_publishers('effort_commands') > 0
            and probe.count_publishers('joint_states') > 0)


def make_pair(make_node, executor, spin, overrides, policy=None, limit=0):
    """Start the probe first, then the simulator, and wait until they are connected."""
    probe = make_node(Probe, policy=None, limit=limit)
    sim = make_node(SimulatorNode, parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides.items()])
    spin(executor, lambda: connected(sim, probe), 10.0, 'probe and simulator connected')
    probe.policy = policy
    return sim, probe
