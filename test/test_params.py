"""Tests of nodes/params.py on real rclpy nodes: descriptors, validation, post-set, main()."""

import array
from dataclasses import dataclass

import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.exceptions import InvalidParameterValueException
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from robust_adaptive_control.nodes import params
from robust_adaptive_control.nodes.params import ValidatedParameters
from robust_adaptive_control.settings import ParamSpec

TABLE = [
    ParamSpec('gain', 2.0, 'loop gain (1/s), 0.0 .. 10.0', range=(0.0, 10.0)),
    ParamSpec('low', 1.0, 'lower limit (m); must stay below high'),
    ParamSpec('high', 3.0, 'upper limit (m)'),
    ParamSpec('count', 5, 'samples (count), 1 .. 9', range=(1, 9)),
    ParamSpec('law', 'pd', 'law name', read_only=True, constraints='one of: pd, mrac'),
    ParamSpec('weights', [1.0, 2.0], 'weights (1)'),
]


@dataclass(frozen=True)
class Limits:
    gain: float
    low: float
    high: float

    @classmethod
    def from_parameters(cls, values):
        if values['low'] >= values['high']:
            raise ValueError(f"low ({values['low']} m) must be below high ({values['high']} m)")
        return cls(values['gain'], values['low'], values['high'])


class Probe(Node):
    """A node owning TABLE through ValidatedParameters; records post-set notifications."""

    def __init__(self, **kwargs):
        super().__init__('params_probe', **kwargs)
        self.changes = []
        self.params = ValidatedParameters(
            self, TABLE, Limits.from_parameters,
            lambda config, names: self.changes.append((config, names)))


def test_descriptor_of_a_float_row():
    desc = params.descriptor(TABLE[0])
    assert desc.description == 'loop gain (1/s), 0.0 .. 10.0'
    assert not desc.read_only
    (rng,) = desc.floating_point_range
    assert (rng.from_value, rng.to_value, rng.step) == (0.0, 10.0, 0.0)
    assert not desc.integer_range


def test_descriptor_of_an_integer_and_a_read_only_row():
    (rng,) = params.descriptor(TABLE[3]).integer_range
    assert (rng.from_value, rng.to_value) == (1, 9)
    desc = params.descriptor(TABLE[4])
    assert desc.read_only
    assert desc.additional_constraints == 'one of: pd, mrac'
    assert params.descriptor(ParamSpec('x', [1], 'either', dynamic_typing=True)).dynamic_typing


def test_a_range_needs_a_number():
    with pytest.raises(TypeError, match='numeric default'):
        ParamSpec('name', 'text', 'a string', range=(0, 1))
    with pytest.raises(TypeError, match='numeric default'):
        ParamSpec('flag', True, 'a bool', range=(0, 1))


def test_plain_turns_arrays_into_tuples():
    assert params.plain(array.array('d', [1.0, 2.0])) == (1.0, 2.0)
    assert params.plain([True, False]) == (True, False)
    assert params.plain(3.5) == 3.5
    assert params.plain('arm') == 'arm'


def test_declare_reads_overrides_and_sets_descriptors(make_node):
    node = make_node(Node, 'declare_probe', parameter_overrides=[
        Parameter('gain', value=4.0), Parameter('weights', value=[0.5, 0.25])])
    values = params.declare(node, TABLE)
    assert values == {'gain': 4.0, 'low': 1.0, 'high': 3.0, 'count': 5, 'law': 'pd',
                      'weights': (0.5, 0.25)}
    (desc,) = node.describe_parameters(['count'])
    assert desc.type == ParameterType.PARAMETER_INTEGER
    assert desc.integer_range[0].to_value == 9
    assert params.read(node, ['law']) == {'law': 'pd'}


def test_declare_refuses_an_out_of_range_override(make_node):
    node = make_node(Node, 'range_probe', parameter_overrides=[Parameter('gain', value=11.0)])
    with pytest.raises(InvalidParameterValueException):
        params.declare(node, TABLE)


def test_invalid_values_fail_at_start_up(make_node):
    with pytest.raises(ValueError, match=r'low \(5.0 m\) must be below high \(3.0 m\)'):
        make_node(Probe, parameter_overrides=[Parameter('low', value=5.0)])


def test_a_set_that_does_not_build_is_refused_with_the_reason(make_node):
    node = make_node(Probe)
    (result,) = node.set_parameters([Parameter('high', value=0.5)])
    assert not result.successful
    assert result.reason == 'low (1.0 m) must be below high (0.5 m)'
    assert node.get_parameter('high').value == 3.0
    assert node.params.config == Limits(2.0, 1.0, 3.0)
    assert node.changes == []


def test_values_are_merged_with_the_current_ones(make_node):
    node = make_node(Probe)
    # Valid only together: atomically, the validator sees both new values at once.
    result = node.set_parameters_atomically([Parameter('low', value=4.0),
                                             Parameter('high', value=5.0)])
    assert result.successful, result.reason
    (config, names), = node.changes
    assert config == Limits(2.0, 4.0, 5.0)
    assert names == frozenset({'low', 'high'})
    assert node.params.values['low'] == 4.0


def test_accepted_values_reach_the_post_set_callback(make_node):
    node = make_node(Probe)
    (result,) = node.set_parameters([Parameter('gain', value=7.5)])
    assert result.successful
    assert node.params.config.gain == 7.5
    assert node.changes == [(Limits(7.5, 1.0, 3.0), frozenset({'gain'}))]


def test_names_the_table_does_not_own_pass_through(make_node):
    node = make_node(Probe)
    (result,) = node.set_parameters([Parameter('use_sim_time', value=True)])
    assert result.successful
    assert node.changes == []


def test_descriptor_checks_run_before_the_validator(make_node):
    node = make_node(Probe)
    (read_only,) = node.set_parameters([Parameter('law', value='mrac')])
    assert not read_only.successful
    assert 'read-only' in read_only.reason
    (out_of_range,) = node.set_parameters([Parameter('count', value=10)])
    assert not out_of_range.successful
    assert 'out of range' in out_of_range.reason


def test_rows_declared_beforehand_are_read_not_declared_again(make_node):
    node = make_node(Node, 'predeclared', parameter_overrides=[Parameter('law', value='mrac')])
    params.declare(node, [TABLE[4]])
    bound = ValidatedParameters(node, TABLE, Limits.from_parameters)
    assert bound.values['law'] == 'mrac'


def test_refusal_through_the_parameter_service(make_node, executor, spin):
    node = make_node(Probe)
    client_node = make_node(Node, 'param_client')
    client = AsyncParameterClient(client_node, 'params_probe')
    spin(executor, client.services_are_ready, 10.0, 'parameter services of params_probe')
    future = client.set_parameters([Parameter('low', value=9.0)])
    spin(executor, future.done, 10.0, 'set_parameters answer')
    (result,) = future.result().results
    assert not result.successful
    assert result.reason == 'low (9.0 m) must be below high (3.0 m)'
    assert node.get_parameter('low').value == 1.0


class _StopsItself(Node):
    """Shuts the default context down from a timer, as a SIGTERM would."""

    def __init__(self):
        super().__init__('stops_itself')
        self.create_timer(0.05, lambda: rclpy.shutdown())


@pytest.mark.ros
def test_main_spins_until_shutdown_and_cleans_up():
    nodes = []

    def factory():
        nodes.append(_StopsItself())
        return nodes[-1]

    assert params.main(factory, args=[]) == 0
    assert not rclpy.ok()
    with pytest.raises(rclpy_implementation.InvalidHandle):  # destroyed by main()
        nodes[0].get_name()


@pytest.mark.ros
def test_main_catches_keyboard_interrupt():
    def interrupted(node, executor):
        raise KeyboardInterrupt

    assert params.main(lambda: Node('interrupted'), args=[], spin=interrupted) == 0
    assert not rclpy.ok()


@pytest.mark.ros
def test_main_reports_a_refused_configuration():
    def refused():
        raise ValueError('rate must be positive')

    assert params.main(refused, args=[]) == 1
    assert not rclpy.ok()


@pytest.mark.ros
def test_main_keeps_or_restores_the_signal_handlers():
    import signal

    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    assert params.main(_StopsItself, args=[]) == 0
    assert {sig: signal.getsignal(sig) for sig in before} == before  # a caller that goes on
    try:
        # A process entry point: the stop flag stays in charge until the interpreter exits, so
        # a second SIGINT (a terminal's Ctrl-C under ros2 launch) raises nothing.
        assert params.main(_StopsItself, args=[], restore_signals=False) == 0
        assert signal.getsignal(signal.SIGINT) is params._request_stop
        signal.raise_signal(signal.SIGINT)  # would raise KeyboardInterrupt with the default
        assert params._STOP.is_set()
    finally:
        params._STOP.clear()  # the later tests' nodes run while running() is True
        for sig, handler in before.items():
            signal.signal(sig, handler)


RENAMED = [
    ParamSpec('margin', 0.01, 'clearance (m)', range=(0.0, 1.0), renamed_from='old_margin'),
    ParamSpec('gain', 2.0, 'loop gain (1/s)'),
]


@dataclass(frozen=True)
class Margin:
    margin: float

    @classmethod
    def from_parameters(cls, values):
        return cls(values['margin'])


class RenamedProbe(Node):
    """A node whose table renamed old_margin to margin."""

    def __init__(self, **kwargs):
        super().__init__('renamed_probe', **kwargs)
        self.changes = []
        self.params = ValidatedParameters(self, RENAMED, Margin.from_parameters,
                                          lambda config, names: self.changes.append(names))


def test_a_former_name_given_at_start_sets_the_renamed_row(make_node, capfd):
    node = make_node(RenamedProbe, parameter_overrides=[Parameter('old_margin', value=0.2)])
    assert node.params.config == Margin(0.2)
    assert node.get_parameter('margin').value == 0.2
    (desc,) = node.describe_parameters(['old_margin'])  # declared, described as deprecated
    assert desc.description.startswith('deprecated: use margin')
    assert "parameter 'old_margin' is deprecated: use 'margin'" in capfd.readouterr().err


def test_the_new_name_wins_over_the_former_one(make_node, capfd):
    node = make_node(RenamedProbe, parameter_overrides=[
        Parameter('old_margin', value=0.2), Parameter('margin', value=0.3)])
    assert node.params.config == Margin(0.3)
    assert "'old_margin' is deprecated and ignored" in capfd.readouterr().err


def test_setting_either_name_at_run_time_sets_both(make_node, capfd):
    node = make_node(RenamedProbe)
    (result,) = node.set_parameters([Parameter('old_margin', value=0.4)])
    assert result.successful, result.reason
    assert node.params.config == Margin(0.4)
    assert node.get_parameter('margin').value == 0.4
    assert node.changes == [frozenset({'margin'})]  # one change, not one per name
    assert "'old_margin' is deprecated: use 'margin' (set as well)" in capfd.readouterr().err
    (result,) = node.set_parameters([Parameter('margin', value=0.5)])
    assert result.successful
    assert node.get_parameter('old_margin').value == 0.5 and node.params.config == Margin(0.5)
    assert len(node.changes) == 2
    # The range holds under either name.
    (result,) = node.set_parameters([Parameter('old_margin', value=2.0)])
    assert not result.successful and node.params.config == Margin(0.5)


def test_an_accepted_set_builds_the_configuration_once(make_node):
    built = []

    class Counting(Node):
        def __init__(self, **kwargs):
            super().__init__('counting_probe', **kwargs)

            def build(values):
                built.append(dict(values))
                return Limits.from_parameters(values)

            self.params = ValidatedParameters(self, TABLE, build)

    node = make_node(Counting)
    assert len(built) == 1  # at start
    (result,) = node.set_parameters([Parameter('gain', value=3.0)])
    assert result.successful and node.params.config.gain == 3.0
    assert len(built) == 2  # validated once, and that configuration is the one applied
    (result,) = node.set_parameters([Parameter('high', value=0.5)])  # refused: built, not kept
    assert not result.successful and len(built) == 3 and node.params.config.high == 3.0


# A subscriber in a process of its own, acknowledging (reliable) until it is SIGSTOPped.
LISTENER = """
import os, rclpy, sys
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32
rclpy.init()
node = Node('listener')
node.create_subscription(Int32, 'delivered', lambda msg: None,
                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
print('listening', flush=True)
rclpy.spin(node)
"""


@pytest.mark.ros
def test_deliver_published_waits_for_a_lagging_subscriber(make_node, executor, spin):
    import os
    import select
    import signal
    import subprocess
    import sys

    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy
    from std_msgs.msg import Int32

    node = make_node(Node, 'talker')
    pub = node.create_publisher(Int32, 'delivered',
                                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    listener = subprocess.Popen([sys.executable, '-c', LISTENER], stdout=subprocess.PIPE,
                                text=True, env=dict(os.environ))
    try:
        ready, _, _ = select.select([listener.stdout], [], [], 60.0)
        assert ready and listener.stdout.readline().strip() == 'listening', 'no listener in 60 s'
        spin(executor, lambda: pub.get_subscription_count() == 1, 30.0, 'the listener')
        assert params.deliver_published(node, 10.0)  # nothing published: nothing to wait for
        os.kill(listener.pid, signal.SIGSTOP)  # a subscriber that lags: no acknowledgement
        for i in range(20):
            pub.publish(Int32(data=i))
        assert not params.deliver_published(node, 0.3)
        os.kill(listener.pid, signal.SIGCONT)
        assert params.deliver_published(node, 30.0)
    finally:
        os.kill(listener.pid, signal.SIGCONT)
        listener.terminate()
        listener.wait(30)
