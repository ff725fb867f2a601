"""
Tests of the viewer node over real DDS, watched by a Foxglove WebSocket client.

The node runs in the test process with its server on a free port; a probe publishes the
simulator's, the controller's and the trajectory node's topics, and the client of
``support/foxglove_client.py`` (written from the protocol, decoding with the advertised
schemas) checks what a Foxglove app would get.
"""

import math
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.nodes.qos import REFERENCE_QOS
from robust_adaptive_control.nodes.qos import STATE_PUBLISHER_QOS
from robust_adaptive_control.nodes.qos import STATUS_QOS
from robust_adaptive_control.nodes.trajectory_node import path_markers
from robust_adaptive_control.nodes.viewer_node import ViewerNode
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.viewing.foxglove_scene import SCENE_TOPIC
from robust_adaptive_control.viewing.foxglove_scene import SIGNALS_TOPIC
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from support.foxglove_client import FoxgloveClient
from support.foxglove_client import OLD_SUBPROTOCOL
from support.foxglove_client import SDK_SUBPROTOCOL
from visualization_msgs.msg import MarkerArray
from websockets.exceptions import InvalidStatus

pytestmark = pytest.mark.ros

ARM = default_arm()
NAMES = ['joint1', 'joint2', 'joint3']
CONTROLLER_NAMES = ['e_x', 'e_y', 'p_d_x', 'p_d_y', 'rho', 'theta_hat_0', 'theta_hat_1']
RATE = 30.0


def arm_q(k: int) -> list[float]:
    """Return a distinct configuration per step k."""
    return [0.3 + 0.01 * k, -1.1 + 0.007 * k, 1.5 - 0.013 * k]


def stamp_ns(k: int) -> int:
    return k * 1_000_000


def fk_points(q) -> np.ndarray:
    """Return base, joints and tip of the default arm (numpy cumsum): the oracle."""
    th = np.cumsum(q)
    steps = np.stack([np.cos(th), np.sin(th)], axis=1) * np.asarray(ARM.lengths)[:, None]
    return np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])


class Probe:
    """Publishers of the topics the viewer reads."""

    def __init__(self, make_node) -> None:
        self.node = make_node(Node, 'viewer_probe')
        self.states = self.node.create_publisher(JointState, 'joint_states', STATE_PUBLISHER_QOS)
        self.controller = self.node.create_publisher(JointState, 'controller/state',
                                                     STATE_PUBLISHER_QOS)
        self.status = self.node.create_publisher(DiagnosticStatus, 'simulator/status',
                                                 STATUS_QOS)
        self.path = self.node.create_publisher(MarkerArray, 'trajectory/path', REFERENCE_QOS)
        self.sent: dict[int, list[float]] = {}

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0
                   for p in (self.states, self.controller, self.status, self.path))

    def publish_state(self, k: int, q=None, names=NAMES, effort=(4.0, -3.0, 0.0),
                      stamp: Time | None = None) -> None:
        q = arm_q(k) if q is None else q
        ns = stamp_ns(k)
        if stamp is None:
            stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        self.states.publish(JointState(header=Header(stamp=stamp), name=names, position=q,
                                       velocity=[0.1, 0.2, 0.7][:len(q)],
                                       effort=list(effort)[:len(q)]))
        self.controller.publish(JointState(header=Header(stamp=stamp), name=CONTROLLER_NAMES,
                                           position=[0.003, -0.004, 0.3, 0.1, 2.0, 1.5, 0.25]))
        self.sent[ns] = list(q)

    def publish_status(self, failed: str = '', **values: str) -> None:
        kv = {'failed_joints': failed, 'loop_steps': '2000', 'loop_missed': '3',
              'loop_latency_p50_us': '150', 'loop_latency_p99_us': '620', **values}
        self.status.publish(DiagnosticStatus(
            name='simulator', values=[KeyValue(key=k, value=v) for k, v in kv.items()]))


def viewer_raw_publisher(probe):
    """Return a second joint_states writer: it sends serialized bytes as they are."""
    return probe.node.create_publisher(JointState, 'joint_states', STATE_PUBLISHER_QOS)


@pytest.fixture
def viewer(make_node):
    return make_node(ViewerNode, parameter_overrides=[
        Parameter('port', value=0), Parameter('rate', value=RATE)])


@pytest.fixture
def probe(make_node, executor, viewer, spin):
    probe = Probe(make_node)
    spin(executor, probe.matched, message='the viewer subscribes to the four topics')
    return probe


def stream(executor, probe, seconds: float, first: int = 0, period: float = 0.002) -> int:
    """Publish states every ``period`` s of wall time while spinning; return the next k."""
    k = first
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        probe.publish_state(k)
        k += 1
        executor.spin_once(timeout_sec=period)
    return k


def entity(update, entity_id):
    return next((e for e in update.entities if e.id == entity_id), None)


def entity_stamp(e) -> int:
    return e.timestamp.seconds * 1_000_000_000 + e.timestamp.nanos


def test_scene_links_equal_the_forward_kinematics_of_the_states_sent(viewer, probe, executor):
    probe.publish_status(failed='joint2')
    probe.path.publish(path_markers(CircleParams(), True, 0.42, 'base_link'))
    with FoxgloveClient(viewer.url) as client:
        client.subscribe(SCENE_TOPIC)
        k = 0
        deadline = time.monotonic() + 20.0
        while len(client.messages(SCENE_TOPIC)) < 10 and time.monotonic() < deadline:
            k = stream(executor, probe, 0.2, k)
        scenes = client.messages(SCENE_TOPIC)
    assert len(scenes) >= 10, 'the viewer sent fewer than 10 scenes in 20 s'
    checked = 0
    for log_time, update, _ in scenes:
        arm = entity(update, 'arm')
        assert arm is not None and arm.frame_id == 'base_link'
        stamp = entity_stamp(arm)
        assert log_time == stamp
        expected = fk_points(probe.sent[stamp])
        line = np.array([(p.x, p.y, p.z) for p in arm.lines[0].points])
        np.testing.assert_allclose(line[:, :2], expected, rtol=0, atol=1e-9)
        assert np.all(line[:, 2] == 0.0)
        spheres = np.array([(s.pose.position.x, s.pose.position.y) for s in arm.spheres])
        np.testing.assert_allclose(spheres, expected, rtol=0, atol=1e-9)
        checked += 1
    assert checked == len(scenes) >= 10
    last = scenes[-1][1]
    arm = entity(last, 'arm')
    # joint2 failed (red), joint3 passive by design (orange), each labelled.
    colours = [(round(s.color.r, 2), round(s.color.g, 2), round(s.color.b, 2))
               for s in arm.spheres]
    assert colours[1] == (0.9, 0.1, 0.1) and colours[2] == (1.0, 0.6, 0.0)
    assert colours[0] == (0.2, 0.35, 0.8)
    assert sorted(t.text for t in arm.texts) == ['joint2 (failed)', 'joint3 (passive)']
    disc = entity(last, 'nonsingular_disc')
    radii = [math.hypot(p.x, p.y) for p in disc.lines[0].points]
    assert radii == pytest.approx([0.42] * len(radii), abs=1e-12)
    path = entity(last, 'path')
    centre = CircleParams().center
    assert [math.hypot(p.x - centre[0], p.y - centre[1]) for p in path.lines[0].points] == \
        pytest.approx([CircleParams().radius] * len(path.lines[0].points), abs=1e-9)
    target = entity(last, 'target').spheres[0].pose.position
    assert (target.x, target.y) == (0.3, 0.1)
    trace = entity(last, 'trace').lines[0].points
    tips = {tuple(np.round(fk_points(q)[-1], 12)) for q in probe.sent.values()}
    assert len(trace) >= 2
    assert all((round(p.x, 12), round(p.y, 12)) in tips for p in trace)


def test_signals_carry_the_loop_the_torques_and_the_passive_joint(viewer, probe, executor):
    probe.publish_status()
    with FoxgloveClient(viewer.url) as client:
        client.subscribe(SIGNALS_TOPIC)
        k = 0
        deadline = time.monotonic() + 20.0
        while not client.messages(SIGNALS_TOPIC) and time.monotonic() < deadline:
            k = stream(executor, probe, 0.2, k)
        log_time, record, _ = client.messages(SIGNALS_TOPIC)[-1]
    q = probe.sent[log_time]
    assert record['t'] == log_time / 1e9
    assert record['tip_error'] == pytest.approx(math.hypot(0.003, 0.004), rel=1e-12)
    assert record['torque'] == {'joint1': 4.0, 'joint2': -3.0}
    assert record['passive_angle'] == {'joint3': q[2]}
    assert record['passive_rate'] == {'joint3': 0.7}
    assert record['estimates'] == {'rho': 2.0, 'theta_hat_0': 1.5, 'theta_hat_1': 0.25}
    assert record['latency_p50_ms'] == 0.15 and record['latency_p99_ms'] == 0.62
    assert record['missed_steps'] == 3.0 and record['missed_pct'] == pytest.approx(0.15)


def test_frames_come_at_the_display_rate_not_once_per_state(viewer, probe, executor):
    """States at up to 500 Hz: the frames never exceed the display rate."""
    with FoxgloveClient(viewer.url) as client:
        client.subscribe(SCENE_TOPIC)
        stream(executor, probe, 0.5)
        start = len(client.messages(SCENE_TOPIC))
        t0 = time.monotonic()
        k = stream(executor, probe, 3.0, 10_000)
        elapsed = time.monotonic() - t0
        time.sleep(0.1)
        frames = len(client.messages(SCENE_TOPIC)) - start
    states = k - 10_000
    # A timer never fires more often than its period (+1 for the edges, +1 for one in flight).
    assert frames <= RATE * elapsed + 2
    assert frames >= 3, f'only {frames} frames in {elapsed:.1f} s'
    assert states > 2 * frames, 'the test published too few states to tell the rates apart'


def test_a_client_that_reconnects_gets_the_stream_again(viewer, probe, executor):
    # A client offering both subprotocols (as the Foxglove app does) gets the SDK's.
    offers = [(SDK_SUBPROTOCOL,), (OLD_SUBPROTOCOL, SDK_SUBPROTOCOL), (SDK_SUBPROTOCOL,)]
    for offered in offers:
        with FoxgloveClient(viewer.url, offered) as client:
            assert client.subprotocol == SDK_SUBPROTOCOL
            client.wait(lambda c: c.server_info is not None, what='serverInfo')
            topics = {ch['topic']: ch for ch in client.channels.values()}
            assert topics[SCENE_TOPIC]['schemaName'] == 'foxglove.SceneUpdate'
            assert topics[SCENE_TOPIC]['encoding'] == 'protobuf'
            assert topics[SIGNALS_TOPIC]['encoding'] == 'json'
            client.subscribe(SCENE_TOPIC, SIGNALS_TOPIC)
            deadline = time.monotonic() + 20.0
            k = 0
            while not (client.messages(SCENE_TOPIC) and client.messages(SIGNALS_TOPIC)) \
                    and time.monotonic() < deadline:
                k = stream(executor, probe, 0.1, k)
            assert client.messages(SCENE_TOPIC) and client.messages(SIGNALS_TOPIC)


def test_a_client_offering_only_the_old_subprotocol_is_told_so(viewer):
    """foxglove-sdk serves foxglove.sdk.v1 only: the handshake answers 400 (docs/viewing.md)."""
    with pytest.raises(InvalidStatus, match='400'):
        FoxgloveClient(viewer.url, (OLD_SUBPROTOCOL,))
    with FoxgloveClient(viewer.url) as client:  # and the server goes on
        client.wait(lambda c: c.server_info is not None, what='serverInfo')


def test_unsubscribe_stops_a_channel_and_resubscribe_restarts_it(viewer, probe, executor):
    with FoxgloveClient(viewer.url) as client:
        (sub,) = client.subscribe(SCENE_TOPIC)
        k = 0
        deadline = time.monotonic() + 20.0
        while not client.messages(SCENE_TOPIC) and time.monotonic() < deadline:
            k = stream(executor, probe, 0.1, k)
        assert client.messages(SCENE_TOPIC), f'no scene in 20 s ({client.closed_reason})'
        client.unsubscribe(sub)
        k = stream(executor, probe, 0.5, k)  # whatever was in flight arrives
        before = len(client.messages(SCENE_TOPIC))
        k = stream(executor, probe, 1.0, k)
        # At most one frame that was on its way; subscribed, a second brings about 30.
        assert len(client.messages(SCENE_TOPIC)) - before <= 1
        client.subscribe(SCENE_TOPIC)
        deadline = time.monotonic() + 20.0
        while len(client.messages(SCENE_TOPIC)) == before and time.monotonic() < deadline:
            k = stream(executor, probe, 0.1, k)
        assert len(client.messages(SCENE_TOPIC)) > before
        errors = [t for t in client.texts if t['op'] == 'status' and t.get('level', 0) >= 2]
        assert errors == []
    assert client.closed_reason is None


def test_malformed_states_are_skipped_and_the_view_goes_on(viewer, probe, executor):
    with FoxgloveClient(viewer.url) as client:
        client.subscribe(SCENE_TOPIC)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            probe.publish_state(1, names=['a', 'b', 'c'])
            executor.spin_once(timeout_sec=0.005)
        assert viewer.skipped >= 1
        assert client.messages(SCENE_TOPIC) == []
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            probe.publish_state(2, q=[0.1, float('nan'), 0.2])
            executor.spin_once(timeout_sec=0.005)
        assert client.messages(SCENE_TOPIC) == []
        skipped = viewer.skipped
        # Bytes that are no JointState, and a stamp before the epoch: skipped, counted.
        raw = viewer_raw_publisher(probe)
        deadline = time.monotonic() + 10.0
        while not raw.get_subscription_count() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        assert raw.get_subscription_count(), 'the viewer does not read the second writer'
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            raw.publish(b'\x00\x01\x00\x00garbage')
            probe.publish_state(1, stamp=Time(sec=-5, nanosec=0))
            executor.spin_once(timeout_sec=0.005)
        assert viewer.skipped > skipped
        assert client.messages(SCENE_TOPIC) == []
        k = 3
        deadline = time.monotonic() + 20.0
        while not client.messages(SCENE_TOPIC) and time.monotonic() < deadline:
            k = stream(executor, probe, 0.1, k)
        assert client.messages(SCENE_TOPIC)


def test_states_in_another_joint_order_are_reordered(viewer, probe, executor):
    q = [0.2, -0.9, 1.3]
    with FoxgloveClient(viewer.url) as client:
        client.subscribe(SCENE_TOPIC)
        deadline = time.monotonic() + 20.0
        while not client.messages(SCENE_TOPIC) and time.monotonic() < deadline:
            probe.publish_state(7, q=[q[2], q[0], q[1]], names=['joint3', 'joint1', 'joint2'])
            executor.spin_once(timeout_sec=0.01)
        _, update, _ = client.messages(SCENE_TOPIC)[-1]
    line = [(p.x, p.y) for p in entity(update, 'arm').lines[0].points]
    np.testing.assert_allclose(line, fk_points(q), rtol=0, atol=1e-12)


def test_rate_can_be_changed_live_and_bad_values_are_refused(viewer):
    result = viewer.set_parameters([Parameter('rate', value=10.0)])[0]
    assert result.successful
    assert viewer.params.config.rate == 10.0
    refused = viewer.set_parameters([Parameter('rate', value=1000.0)])[0]
    assert not refused.successful
    assert viewer.params.config.rate == 10.0


def test_a_port_in_use_is_a_clear_error(viewer, rclpy_context):
    with pytest.raises(ValueError, match=r'cannot serve the view on ws://127\.0\.0\.1:\d+: .*'
                                         r'Address already in use'):
        ViewerNode(context=rclpy_context, parameter_overrides=[
            Parameter('port', value=viewer.server.port)])


def test_the_joint_model_draws_the_joint_and_its_reference_model(make_node, executor, spin):
    viewer = make_node(ViewerNode, parameter_overrides=[
        Parameter('port', value=0), Parameter('model', value='joint')])
    node = make_node(Node, 'joint_probe')
    states = node.create_publisher(JointState, 'joint_states', STATE_PUBLISHER_QOS)
    controller = node.create_publisher(JointState, 'controller/state', STATE_PUBLISHER_QOS)
    spin(executor, lambda: states.get_subscription_count() and
         controller.get_subscription_count(), message='the viewer subscribes')
    with FoxgloveClient(viewer.url) as client:
        client.subscribe(SCENE_TOPIC, SIGNALS_TOPIC)
        deadline = time.monotonic() + 20.0
        while not client.messages(SIGNALS_TOPIC) and time.monotonic() < deadline:
            stamp = Header(stamp=Time(sec=2, nanosec=5))
            states.publish(JointState(header=stamp, name=['joint1'], position=[0.4],
                                      velocity=[0.0], effort=[1.25]))
            controller.publish(JointState(header=stamp, name=['e', 'thm', 'k0', 'k1', 'k2'],
                                          position=[0.05, 0.35, 1.0, 2.0, 3.0]))
            executor.spin_once(timeout_sec=0.01)
        _, update, _ = client.messages(SCENE_TOPIC)[-1]
        _, record, _ = client.messages(SIGNALS_TOPIC)[-1]
    link = [(p.x, p.y) for p in entity(update, 'joint').lines[0].points]
    model = [(p.x, p.y) for p in entity(update, 'model').lines[0].points]
    assert link[1] == pytest.approx((0.5 * math.cos(0.4), 0.5 * math.sin(0.4)), abs=1e-15)
    assert model[1] == pytest.approx((0.5 * math.cos(0.35), 0.5 * math.sin(0.35)), abs=1e-15)
    assert record['angle'] == 0.4 and record['model_angle'] == 0.35
    assert record['error'] == 0.05 and record['torque'] == {'joint1': 1.25}
    assert record['estimates'] == {'k0': 1.0, 'k1': 2.0, 'k2': 3.0}
    assert record['latency_p99_ms'] is None


def test_a_replayed_bag_feeds_the_viewer(viewer, executor, rclpy_context, tmp_path, spin):
    import threading

    from robust_adaptive_control.nodes.replay_node import ReplayNode
    from robust_adaptive_control.scenarios import run_scenario
    from support.run_bags import write_run_bag

    run = run_scenario('arm_default', duration=1.0)
    bag = write_run_bag(tmp_path / 'bag', run)
    replay = ReplayNode(context=rclpy_context, parameter_overrides=[
        Parameter('bag', value=str(bag))])
    try:
        states = replay.topic_publishers['/joint_states']
        spin(executor, lambda: states.get_subscription_count() > 0,
             message='the viewer reads the replayed joint_states')
        with FoxgloveClient(viewer.url) as client:
            client.subscribe(SCENE_TOPIC)
            stop = threading.Event()
            player = threading.Thread(target=replay.play, args=(stop,), daemon=True)
            player.start()
            while player.is_alive():
                executor.spin_once(timeout_sec=0.01)
            scenes = client.messages(SCENE_TOPIC)
    finally:
        replay.destroy_node()
    assert len(scenes) >= 5, f'{len(scenes)} frames of a 1 s replay'
    for stamp, update, _ in scenes:
        k = stamp // 1_000_000
        assert stamp == k * 1_000_000
        line = [(p.x, p.y) for p in entity(update, 'arm').lines[0].points]
        np.testing.assert_allclose(line, fk_points(run.q[k]), rtol=0, atol=1e-9)
