"""
Benchmark of the simulator: headless integration speed and the real-time node's period jitter.

Run: ``.venv/bin/python benchmarks/bench_simulator.py [--seconds 10] [--runs 5]``. Not a test:
it prints numbers and asserts nothing. DDS stays on localhost, in ``ROS_DOMAIN_ID`` (one
reserved for the run unless set).

1. Headless speed: simulated seconds per wall second at dt = 1 ms (median of ``--runs`` runs of
   one simulated second each) for :class:`.ArmPlant` (plain-float RK4), :class:`.JointPlant`,
   and the generic numpy path (``integrate.rk4_step`` with ``planar_arm`` / ``space_joint``
   right-hand sides), with a constant command.
2. Real-time jitter at 1 kHz, with the default scheduling and with ``realtime_priority`` 20
   plus ``busy_wait`` 0.3 ms: the node runs in its own process (``python -m
   robust_adaptive_control.nodes.simulator_node``, EventsExecutor, realtime), this process plays
   the controller (one command per received state) and records receive times; after the first
   state it calls ``~/reset`` so that the run and the node's statistics start connected.
   Period error is ``|period - 1 ms|``; reported (a) from the node's own loop timestamps (its
   ``~/status`` histogram, 1 us bins) and (b) from this subscriber's receive times in the other
   process.
   A bare Python loop pacing the same deadlines without ROS (and skipping missed periods like
   the node) gives the machine's floor.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import time

import numpy as np
from robust_adaptive_control.domain import reserve_domain_id
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics import space_joint
from robust_adaptive_control.dynamics.integrate import rk4_step
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.nodes.simulator_config import DEFAULT_ARM_Q0

DT = 1e-3
CONFIGURATIONS = [
    ('defaults (normal scheduler, busy_wait 1 ms)', []),
    ('realtime_priority 20, busy_wait 0.3 ms', ['-p', 'realtime_priority:=20',
                                                '-p', 'busy_wait:=0.0003']),
]


def _arm_rhs(t: float, x: np.ndarray, tau: np.ndarray,
             params: planar_arm.PlanarArmParams) -> np.ndarray:
    n = params.n
    q, qd = x[:n], x[n:]
    qdd = np.linalg.solve(planar_arm.mass_matrix(params, q),
                          tau - planar_arm.bias_forces(params, q, qd))
    return np.concatenate([qd, qdd])


def _joint_rhs(t: float, x: np.ndarray, u: float,
               params: space_joint.SpaceJointParams) -> np.ndarray:
    return np.array([x[1], space_joint.acceleration(params, x[0], x[1], u)])


def _speed(step, steps: int, runs: int) -> float:
    """Median simulated seconds per wall second over ``runs`` runs of ``steps`` steps."""
    ratios = []
    for _ in range(runs):
        start = time.perf_counter()
        for _ in range(steps):
            step()
        ratios.append(steps * DT / (time.perf_counter() - start))
    return statistics.median(ratios)


def headless(runs: int) -> dict[str, float]:
    """Return the headless speed of each integration path."""
    arm = planar_arm.default_arm()
    joint = space_joint.SpaceJointParams()
    arm_plant = ArmPlant(arm, DEFAULT_ARM_Q0, dt=DT)
    joint_plant = JointPlant(joint, dt=DT)
    state = {'arm': np.array(DEFAULT_ARM_Q0 + (0.0,) * 3), 'joint': np.zeros(2)}
    tau = np.array([0.5, -0.2, 0.0])

    def arm_numpy() -> None:
        state['arm'] = rk4_step(_arm_rhs, 0.0, state['arm'], tau, DT, arm)

    def joint_numpy() -> None:
        state['joint'] = rk4_step(_joint_rhs, 0.0, state['joint'], 0.3, DT, joint)

    steps = round(1.0 / DT)
    return {
        'ArmPlant (plain-float RK4)': _speed(lambda: arm_plant.step((0.5, -0.2)), steps, runs),
        'JointPlant (plain-float RK4)': _speed(lambda: joint_plant.step((0.3,)), steps, runs),
        'arm, numpy generic rk4_step': _speed(arm_numpy, steps, runs),
        'joint, numpy generic rk4_step': _speed(joint_numpy, steps, runs),
    }


def _stats_us(errors: np.ndarray) -> str:
    p50, p99 = np.percentile(errors, [50.0, 99.0]) * 1e6
    return f'p50 {p50:7.1f} us  p99 {p99:7.1f} us  max {errors.max() * 1e6:8.1f} us'


def machine_floor(seconds: float) -> np.ndarray:
    """Period errors (s) of a bare Python busy loop on absolute 1 ms deadlines (no ROS)."""
    clock = time.perf_counter
    steps = round(seconds / DT)
    stamps = np.zeros(steps)
    t0 = clock() + DT
    for k in range(steps):
        deadline = t0 + k * DT
        while clock() < deadline:
            pass
        stamps[k] = now = clock()
        if now - deadline >= DT:  # the node's rule: skip whole missed periods, no burst
            t0 += (now - deadline) // DT * DT
    return np.abs(np.diff(stamps) - DT)


def realtime(seconds: float, ros_args: list[str]) -> tuple[np.ndarray, dict[str, str], int]:
    """
    Run the realtime node in a child process against a controller stand-in in this one.

    :param seconds: measured run length (s).
    :param ros_args: extra ``-p name:=value`` arguments for the node.
    :return: receive-time period errors (s), the node's last status values, states received.
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from robust_adaptive_control.nodes import conversions
    from robust_adaptive_control.nodes.qos import COMMAND_QOS
    from robust_adaptive_control.nodes.qos import STATE_QOS
    from robust_adaptive_control.nodes.qos import STATUS_QOS
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    child = subprocess.Popen(
        [sys.executable, '-m', 'robust_adaptive_control.nodes.simulator_node', '--ros-args',
         '-p', 'mode:=realtime', '-p', 'rate:=1000.0', *ros_args, '--log-level', 'error'])
    rclpy.init()
    node = Node('bench_controller')
    command = conversions.float64_array_message(2)
    conversions.fill_float64_array(command, (0.05, -0.02))
    publisher = node.create_publisher(Float64MultiArray, 'effort_commands', COMMAND_QOS)
    capacity = round(seconds / DT) * 2 + 10000
    stamps = np.zeros(capacity, dtype=np.int64)
    received = np.zeros(capacity)
    count = [0]
    status: dict[str, str] = {}

    def on_state(msg: JointState) -> None:
        i = count[0]
        if i < capacity:
            received[i] = time.perf_counter()
            stamps[i] = conversions.time_to_ns(msg.header.stamp)
            count[0] = i + 1
        publisher.publish(command)

    def on_status(msg: DiagnosticStatus) -> None:
        status.clear()
        status.update({kv.key: kv.value for kv in msg.values})

    node.create_subscription(JointState, 'joint_states', on_state, STATE_QOS)
    node.create_subscription(DiagnosticStatus, 'simulator/status', on_status, STATUS_QOS)
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        reset = node.create_client(Trigger, 'simulator/reset')
        _spin_for(executor, lambda: count[0] > 0 and reset.service_is_ready(), 20.0)
        # Restart the run now that this subscriber is matched: the node's statistics and its
        # busy-polling decision (made while someone listens) start from here.
        future = reset.call_async(Trigger.Request())
        _spin_for(executor, future.done, 5.0)
        count[0] = 0
        start = time.monotonic()
        _spin_for(executor, lambda: time.monotonic() - start > seconds, seconds + 5.0)
        last = status.get('step')
        _spin_for(executor, lambda: status.get('step') != last, 3.0)
    finally:
        child.send_signal(signal.SIGINT)
        child.wait(timeout=10.0)
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    n = min(count[0], capacity)
    consecutive = np.diff(stamps[:n]) == round(DT * 1e9)
    errors = np.abs(np.diff(received[:n]) - DT)[consecutive]
    return errors, dict(status), n


def _spin_for(executor, done, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seconds', type=float, default=10.0, help='real-time run length (s)')
    parser.add_argument('--runs', type=int, default=5, help='headless runs per path')
    args = parser.parse_args()
    if 'ROS_DOMAIN_ID' not in os.environ:
        os.environ['ROS_DOMAIN_ID'] = str(reserve_domain_id())
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    print(f'Headless integration at dt = 1 ms (simulated s per wall s, median of {args.runs}):')
    for name, speed in headless(args.runs).items():
        print(f'  {name:32s} {speed:8.1f}x real time  ({DT / speed * 1e6:6.1f} us/step)')
    print(f'\nMachine floor, bare Python busy loop on 1 ms deadlines, {args.seconds:g} s '
          f'(load average {os.getloadavg()[0]:.1f}):')
    print(f'  {_stats_us(machine_floor(args.seconds))}')
    for label, ros_args in CONFIGURATIONS:
        errors, status, n = realtime(args.seconds, ros_args)
        print(f'\nRealtime node at 1 kHz, {label}, with a 1 kHz controller stand-in, '
              f'{args.seconds:g} s ({n} states received; load average '
              f'{os.getloadavg()[0]:.1f}):')
        print(f"  node loop timestamps (~/status):  p50 {status.get('period_error_p50_us')} us  "
              f"p99 {status.get('period_error_p99_us')} us  max "
              f"{status.get('period_error_max_us')} us; overruns {status.get('overruns')}; "
              f"commands accepted {status.get('commands_accepted')} of {status.get('step')} "
              f'steps')
        print(f'  subscriber receive times (other process): {_stats_us(errors)}')


if __name__ == '__main__':
    main()
