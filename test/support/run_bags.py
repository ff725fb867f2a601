"""Bags of headless runs written as the nodes publish them, for the analysis tests."""

from collections.abc import Callable
from collections.abc import Collection
from collections.abc import Mapping
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import PointStamped
import numpy as np
from rclpy.serialization import serialize_message
from robust_adaptive_control.nodes.conversions import fill_float64_array
from robust_adaptive_control.nodes.conversions import fill_joint_state
from robust_adaptive_control.nodes.conversions import float64_array_message
from robust_adaptive_control.nodes.conversions import joint_state_message
from robust_adaptive_control.nodes.conversions import tag_command
from robust_adaptive_control.nodes.reference_conversions import ARM_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import JOINT_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import window_to_trajectory
from robust_adaptive_control.planning.reference_stream import sample_window
from robust_adaptive_control.recording.bag_writer import BagWriter
from robust_adaptive_control.scenarios import build_reference
from robust_adaptive_control.scenarios import RunLog
from robust_adaptive_control.units import NS_PER_S
from sensor_msgs.msg import JointState

MS = 1_000_000
T0 = 1_700_000_000 * NS_PER_S


REFERENCE_EVERY = 50  # steps between reference windows: 20 Hz at 1 kHz, as the trajectory node


def jitter_latency(k: int) -> int:
    """Known, deterministic command latency of step k: 150 us + (37 k mod 100) us."""
    return 150_000 + (37 * k % 100) * 1_000


def write_run_bag(path, log: RunLog, *, namespace: str = '', controller_state: bool = True,
                  latency: Callable[[int], int] = jitter_latency,
                  drop_states: Collection[int] = (), drop_commands: Collection[int] = (),
                  drop_controller_states: Collection[int] = (),
                  republish: Collection[int] = (),
                  extra: Mapping[str, tuple[str, Sequence[tuple[int, Any]]]] | None = None,
                  foreign_states: Mapping[int, tuple[int, float]] | None = None,
                  tagged: bool = False):
    """
    Write a headless run as the simulator, controller and trajectory nodes would publish it.

    :param path: new bag folder.
    :param log: the run.
    :param namespace: topic prefix (``/demo``) or ''.
    :param controller_state: False leaves ``controller/state`` out of the bag.
    :param latency: log-time delay (ns) of step k's command after its state.
    :param drop_states: steps whose ``joint_states`` message the recorder lost.
    :param drop_commands: steps whose ``effort_commands`` message the recorder lost.
    :param drop_controller_states: steps whose ``controller/state`` the recorder lost.
    :param republish: steps whose state the lockstep simulator sent twice (0.1 ms apart).
    :param extra: more topics (name relative to ``namespace``) -> (type, [(step k, message or
        its bytes)]), each message logged just after the state of step k.
    :param foreign_states: step k -> (stamp ns, value): one more ``joint_states`` message,
        logged just after the state of step k, with every position, velocity and effort equal
        to value (another publisher on the topic).
    :param tagged: commands carry the answer tag of the state they answer (as this package's
        controller writes them); False: untagged (another controller).
    :return: the bag folder.
    """
    sc = log.scenario
    arm = sc.model == 'arm'
    dt_ns = round(sc.dt * NS_PER_S)
    names = [f'joint{i + 1}' for i in range(log.q.shape[1])] if arm else ['joint']
    state_msg = joint_state_message(names)
    command_msg = float64_array_message(log.command.shape[1], tagged=tagged)
    signal_names = list(log.signals)
    signal_values = np.column_stack([log.signals[name] for name in signal_names])
    ref_fn = build_reference(sc)
    topic = {name: f'{namespace}/{name}' for name in (
        'joint_states', 'effort_commands', 'controller/state', 'reference', 'end_effector')}
    with BagWriter(path) as writer:
        writer.add_topic(topic['joint_states'], 'sensor_msgs/msg/JointState')
        writer.add_topic(topic['effort_commands'], 'std_msgs/msg/Float64MultiArray')
        writer.add_topic(topic['reference'], 'trajectory_msgs/msg/JointTrajectory')
        if controller_state:
            writer.add_topic(topic['controller/state'], 'sensor_msgs/msg/JointState')
        if arm:
            writer.add_topic(topic['end_effector'], 'geometry_msgs/msg/PointStamped')
        by_step: dict[int, list[tuple[str, Any]]] = {}
        for name, (type_name, items) in (extra or {}).items():
            writer.add_topic(f'{namespace}/{name}', type_name)
            for k, msg in items:
                by_step.setdefault(k, []).append((f'{namespace}/{name}', msg))
        for k in range(log.t.size):
            now = T0 + k * MS
            for name, msg in by_step.get(k, ()):
                data = msg if isinstance(msg, bytes) else serialize_message(msg)
                writer.write(name, data, now + 3)
            if k % REFERENCE_EVERY == 0:
                window = sample_window(ref_fn, k * sc.dt, 1.0, 0.01)
                msg = window_to_trajectory(window, ARM_REFERENCE_NAMES if arm
                                           else JOINT_REFERENCE_NAMES)
                writer.write(topic['reference'], serialize_message(msg), now)
            effort = np.zeros(len(names)) if k == 0 else log.applied[k - 1]
            fill_joint_state(state_msg, k * dt_ns, log.q[k], log.qd[k], effort)
            if k not in drop_states:
                writer.write(topic['joint_states'], serialize_message(state_msg), now + 1)
            if foreign_states and k in foreign_states:
                stamp, value = foreign_states[k]
                foreign = joint_state_message(names)
                fill_joint_state(foreign, stamp, [value] * len(names), [value] * len(names),
                                 [value] * len(names))
                writer.write(topic['joint_states'], serialize_message(foreign), now + 4)
            if k in republish:
                writer.write(topic['joint_states'], serialize_message(state_msg),
                             now + 100_000)
            if arm:
                tip = PointStamped()
                tip.header.stamp = state_msg.header.stamp
                tip.point.x, tip.point.y = float(log.p[k, 0]), float(log.p[k, 1])
                writer.write(topic['end_effector'], serialize_message(tip), now + 2)
            answer = now + 1 + latency(k) + (100_000 if k in republish else 0)
            if k not in drop_commands:
                fill_float64_array(command_msg, log.command[k])
                if tagged:
                    tag_command(command_msg, k * dt_ns)
                writer.write(topic['effort_commands'], serialize_message(command_msg), answer)
            if controller_state and k not in drop_controller_states:
                state = JointState(name=signal_names)
                state.header.stamp = state_msg.header.stamp
                state.position = [float(v) for v in signal_values[k]]
                writer.write(topic['controller/state'], serialize_message(state),
                             answer + 10_000)
    return path


STATUS_TYPE = 'diagnostic_msgs/msg/DiagnosticStatus'


def status_message(values: Mapping[str, str], level: int = 0, name: str = 'simulator: status',
                   message: str = 'ok'):
    """Build a DiagnosticStatus as the simulator (or the controller) publishes it."""
    return DiagnosticStatus(level=bytes([level]), name=name, message=message,
                            hardware_id='arm',
                            values=[KeyValue(key=k, value=v) for k, v in values.items()])


def simulator_status(k: int, dt: float, failed: str = '', failure_times: str = ''):
    """``simulator/status`` at state k (contract keys; ``failed`` comma-separated names)."""
    return status_message({'model': 'arm', 'step': str(k), 'sim_time': f'{k * dt:.9f}',
                           'active_joints': 'joint1,joint2' if failed else
                           'joint1,joint2,joint3', 'passive_joints': '',
                           'failed_joints': failed, 'failure_times': failure_times},
                          level=1 if failed else 0)


def failure_topics(run: RunLog, *, failure_times: str | None = None,
                   switch_time: str | None = None) -> dict:
    """
    ``simulator/status`` every second and at the failure, ``controller/failures`` at the switch.

    :param failure_times: the failure message's ``failure_times`` (default: the true one).
    :param switch_time: the ``controller/failures`` ``switch_time`` text (default: the run's).
    """
    dt, events = run.scenario.dt, run.events
    name = f'joint{events["failed_joint"] + 1}'
    k_fail = round(events['failure_time'] / dt)
    times = (f'{name}={events["failure_time"]:.9f}' if failure_times is None
             else failure_times)
    status = [(k, simulator_status(k, dt)) for k in range(0, k_fail, 1000)]
    status.append((k_fail, simulator_status(k_fail, dt, name, times)))
    status += [(k, simulator_status(k, dt, name, times))
               for k in range(k_fail + 500, run.t.size, 1000)]
    k_switch = round(events['switch_time'] / dt)
    braking = events['decision_action'] == 'brake'
    failures = status_message(
        {'failed_joints': name, 'passive_joints': name,
         'switch_time': f'{events["switch_time"]:.9f}' if switch_time is None else switch_time,
         'source': events['detection_source'],
         'detection_latency_steps': str(events['detection_latency_steps']),
         'braking': str(braking).lower()},
        level=2 if braking else 1, name='controller: failures', message='switched')
    return {'simulator/status': (STATUS_TYPE, status),
            'controller/failures': (STATUS_TYPE, [(k_switch, failures)])}
