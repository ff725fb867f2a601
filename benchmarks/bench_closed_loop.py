"""
Closed-loop speed of the controller node: per-step law cost, and the 1 kHz loop over DDS.

Run: ``.venv/bin/python benchmarks/bench_closed_loop.py [--seconds 10] [--laws cartesian mrac]``.
Not a test: it prints numbers and asserts nothing. DDS stays on localhost, in ``ROS_DOMAIN_ID``
(one reserved for the run unless set).

1. Per-step compute time of each law, pure core (``benchmarks/bench_control.py``'s table).
2. The node loop: the real-time simulator (1 kHz, its own process) against the controller node
   (``python -m robust_adaptive_control.nodes.controller_node``, its own process), with a
   reference streamer process publishing 1 s windows every 50 ms of simulation time, as the
   trajectory node does.
3. The floor: a bare rclpy ping-pong between two processes with the same message types, a
   pinger paced on the same 1 ms deadlines as the simulator (``JointState`` of 3 joints out) and
   a ponger answering each with a ``Float64MultiArray`` of 2 values, no computation. Also the
   simulator against the bare ponger, which isolates the controller node's own cost.

This process records every ``joint_states`` and ``effort_commands`` message with raw
subscriptions (receipt time = ``time.monotonic_ns()`` in the callback) and computes the loop
figures with :func:`robust_adaptive_control.analysis.loop_stats.loop_stats` over the measured
window (the first ``--warmup`` s after the first answer are left out): achieved command rate,
share of steps without an answer, state-to-command latency p50/p99 (state receipt to the
receipt of the command that answers it, both seen here, so this process's own delays cancel),
and the CPU share of the answering process (controller or bare ponger) over the window.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
from pathlib import Path
import signal
import struct
import subprocess
import sys
import time
from typing import Any

import numpy as np
from robust_adaptive_control.domain import reserve_domain_id

DT = 1e-3
STEP_NS = 1_000_000
HERE = Path(__file__).resolve().parent
ROLE_SPIN = 0.5  # s per spin_until_future_complete call in the helper processes
ECHO_SCALE = 1e-12  # N m per ns of echoed stamp (bare ponger)


def _ros() -> dict[str, Any]:
    """Import rclpy and the message types late, so ``--help`` and the law table need no DDS."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.task import Future
    from robust_adaptive_control.nodes.qos import REFERENCE_QOS
    from robust_adaptive_control.nodes.qos import STATE_QOS
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory
    return {'rclpy': rclpy, 'EventsExecutor': EventsExecutor, 'Node': Node, 'Future': Future,
            'JointState': JointState, 'Float64MultiArray': Float64MultiArray,
            'JointTrajectory': JointTrajectory, 'REFERENCE_QOS': REFERENCE_QOS,
            'STATE_QOS': STATE_QOS}


def _stamp_ns(raw: bytes) -> int:
    """Header stamp of a serialized message that starts with a std_msgs/Header (CDR)."""
    sec, nanosec = struct.unpack_from('<iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


def _spin_forever(r: dict[str, Any], node: Any, executor: Any) -> None:
    gc.collect()
    gc.freeze()
    never = r['Future']()
    while node.context.ok():
        executor.spin_until_future_complete(never, timeout_sec=ROLE_SPIN)


def role_ponger() -> None:
    """
    Bare answerer: one preallocated Float64MultiArray per received JointState.

    ``data[0]`` echoes the state's stamp as ``stamp_ns * ECHO_SCALE`` (a harmless torque of
    at most 0.1 N m for a 100 s run, read back exactly by the recorder).
    """
    r = _ros()
    r['rclpy'].init()
    node = r['Node']('bare_ponger')
    answer = r['Float64MultiArray']()
    answer.data = [0.0, 0.0]
    data = answer.data
    publisher = node.create_publisher(r['Float64MultiArray'], 'effort_commands', r['STATE_QOS'])

    def on_state(msg: Any) -> None:
        stamp = msg.header.stamp
        data[0] = (stamp.sec * 1_000_000_000 + stamp.nanosec) * ECHO_SCALE
        publisher.publish(answer)

    node.create_subscription(r['JointState'], 'joint_states', on_state, r['STATE_QOS'])
    executor = r['EventsExecutor']()
    executor.add_node(node)
    try:
        _spin_forever(r, node, executor)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        r['rclpy'].try_shutdown()


def role_pinger() -> None:
    """Bare pacer: a JointState of 3 joints on absolute 1 ms deadlines, polling in between."""
    r = _ros()
    r['rclpy'].init()
    node = r['Node']('bare_pinger')
    msg = r['JointState'](name=['joint1', 'joint2', 'joint3'], position=[0.1, 0.2, 0.3],
                          velocity=[0.0] * 3, effort=[0.0] * 3)
    publisher = node.create_publisher(r['JointState'], 'joint_states', r['STATE_QOS'])
    answers = [0]
    node.create_subscription(r['Float64MultiArray'], 'effort_commands',
                             lambda m: answers.__setitem__(0, answers[0] + 1), r['STATE_QOS'])
    executor = r['EventsExecutor']()
    executor.add_node(node)
    clock = time.perf_counter
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        t0 = clock()
        k = 0
        while node.context.ok():
            deadline = t0 + k * DT
            while clock() < deadline:
                executor.spin_once(timeout_sec=0.0)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * STEP_NS, 1_000_000_000)
            publisher.publish(msg)
            k += 1
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        r['rclpy'].try_shutdown()


def role_streamer(model: str) -> None:
    """Publish reference windows (10 ms spacing, 1 s horizon) every 50 ms of simulation time."""
    from robust_adaptive_control.nodes.reference_conversions import ARM_REFERENCE_NAMES
    from robust_adaptive_control.nodes.reference_conversions import JOINT_REFERENCE_NAMES
    from robust_adaptive_control.nodes.reference_conversions import window_to_trajectory
    from robust_adaptive_control.planning.circle import circle_reference
    from robust_adaptive_control.planning.circle import CircleParams
    from robust_adaptive_control.planning.reference_stream import sample_window
    from robust_adaptive_control.planning.sine import sine_reference
    from robust_adaptive_control.planning.sine import SineParams

    r = _ros()
    if model == 'arm':
        circle, names = CircleParams(laps=1000), ARM_REFERENCE_NAMES

        def reference(t: float) -> tuple:
            return circle_reference(circle, t)
    else:
        sine, names = SineParams(), JOINT_REFERENCE_NAMES

        def reference(t: float) -> tuple:
            return sine_reference(sine, t)
    r['rclpy'].init()
    node = r['Node']('bench_streamer')
    publisher = node.create_publisher(r['JointTrajectory'], 'reference', r['REFERENCE_QOS'])
    next_ns = [0]

    def on_state(raw: bytes) -> None:
        stamp = _stamp_ns(raw)
        if stamp >= next_ns[0]:
            first = stamp // 10_000_000 * 10_000_000
            publisher.publish(window_to_trajectory(
                sample_window(reference, first * 1e-9, 1.0, 0.01), names))
            next_ns[0] = stamp + 50_000_000

    node.create_subscription(r['JointState'], 'joint_states', on_state, r['STATE_QOS'], raw=True)
    publisher.publish(window_to_trajectory(sample_window(reference, 0.0, 1.0, 0.01), names))
    executor = r['EventsExecutor']()
    executor.add_node(node)
    try:
        _spin_forever(r, node, executor)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        r['rclpy'].try_shutdown()


class Recorder:
    """
    Raw subscriptions on joint_states, effort_commands and controller/state.

    Receipt times are taken in this process. The step a command answers is read from its echo
    (bare ponger) or, for the controller node, from the controller/state message it publishes
    right after each command (see :meth:`answered`).
    """

    def __init__(self, r: dict[str, Any], capacity: int) -> None:
        from rclpy.qos import QoSProfile
        from rclpy.qos import ReliabilityPolicy

        self.node = r['Node']('bench_recorder')
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.state_stamp = np.zeros(capacity, dtype=np.int64)
        self.state_log = np.zeros(capacity, dtype=np.int64)
        self.command_log = np.zeros(capacity, dtype=np.int64)
        self.command_echo = np.zeros(capacity, dtype=np.int64)
        self.answer_stamp = np.zeros(capacity, dtype=np.int64)
        self.answer_log = np.zeros(capacity, dtype=np.int64)
        self.states = 0
        self.commands = 0
        self.answers = 0
        self.node.create_subscription(r['JointState'], 'joint_states', self._on_state, deep,
                                      raw=True)
        self.node.create_subscription(r['Float64MultiArray'], 'effort_commands',
                                      self._on_command, deep, raw=True)
        self.node.create_subscription(r['JointState'], 'controller/state', self._on_answer,
                                      deep, raw=True)

    def _on_state(self, raw: bytes) -> None:
        i = self.states
        if i < self.state_log.size:
            self.state_log[i] = time.monotonic_ns()
            self.state_stamp[i] = _stamp_ns(raw)
            self.states = i + 1

    def _on_command(self, raw: bytes) -> None:
        i = self.commands
        if i < self.command_log.size:
            self.command_log[i] = time.monotonic_ns()
            self.command_echo[i] = round(struct.unpack_from('<d', raw, 20)[0] / ECHO_SCALE)
            self.commands = i + 1

    def _on_answer(self, raw: bytes) -> None:
        i = self.answers
        if i < self.answer_stamp.size:
            self.answer_log[i] = time.monotonic_ns()
            self.answer_stamp[i] = _stamp_ns(raw)
            self.answers = i + 1

    def answered(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Command receipt times and the stamps they answer.

        Controller: the command it answers with is published just before the controller/state
        message of the same step, so a command answers the stamp of the first state message
        received after it; of several commands before one state message (zero-effort ones
        have no state message) only the last is that step's answer.
        """
        logs = self.command_log[:self.commands]
        if not self.answers:
            return logs, self.command_echo[:self.commands]
        answer_logs = self.answer_log[:self.answers]
        after = np.searchsorted(answer_logs, logs, side='left')
        last = np.append(after[1:] != after[:-1], True) & (after < self.answers)
        return logs[last], self.answer_stamp[:self.answers][after[last]]


def _child(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def _node(module: str, *ros_args: str) -> subprocess.Popen:
    return _child('-m', f'robust_adaptive_control.nodes.{module}', '--ros-args', '--log-level',
                  'error', *ros_args)


def _role(role: str, *extra: str) -> subprocess.Popen:
    return _child(str(Path(__file__).resolve()), '--role', role, *extra)


def _spin_for(executor: Any, done: Any, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.05)
    return True


def _cpu_seconds(pid: int) -> float:
    """User plus system CPU time of a process so far (s), from /proc."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def measure(r: dict[str, Any], label: str, children: list[subprocess.Popen], answerer: int,
            seconds: float, warmup: float) -> dict[str, Any]:
    """
    Record one configuration for ``seconds`` after ``warmup`` s of answers.

    :param answerer: index in ``children`` of the process that answers the states (controller
        or bare ponger): its CPU share over the window is reported.
    """
    from robust_adaptive_control.analysis.loop_stats import loop_stats

    recorder = Recorder(r, round((seconds + warmup + 30.0) / DT) * 2)
    executor = r['EventsExecutor']()
    executor.add_node(recorder.node)
    gc.collect()
    gc.freeze()
    try:
        if not _spin_for(executor, lambda: recorder.commands > 0, 30.0):
            return {'label': label, 'error': 'no answer within 30 s'}
        start = time.monotonic_ns() + round(warmup * 1e9)
        end = start + round(seconds * 1e9)
        _spin_for(executor, lambda: time.monotonic_ns() > start, warmup + 5)
        cpu = _cpu_seconds(children[answerer].pid)
        _spin_for(executor, lambda: time.monotonic_ns() > end, seconds + 5)
        cpu = _cpu_seconds(children[answerer].pid) - cpu
        _spin_for(executor, lambda: time.monotonic_ns() > end + 50_000_000, 5)
    finally:
        for child in children:
            child.send_signal(signal.SIGINT)
        for child in children:
            try:
                child.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                child.kill()
        executor.remove_node(recorder.node)
        recorder.node.destroy_node()
        gc.unfreeze()
    s_log = recorder.state_log[:recorder.states]
    s_stamp = recorder.state_stamp[:recorder.states]
    c_log, c_stamp = recorder.answered()
    keep = (s_log >= start) & (s_log <= end)
    answers = np.isin(c_stamp, s_stamp[keep])
    stats = loop_stats(s_stamp[keep], s_log[keep], answer_stamp_ns=c_stamp[answers],
                       answer_log_ns=c_log[answers], step_ns=STEP_NS, bag_end_ns=end)
    in_window = (c_log >= start) & (c_log <= end)
    return {
        'label': label, 'seconds': seconds, 'steps': stats.control_steps,
        'state_rate_hz': stats.rate_achieved,
        'command_rate_hz': int(np.count_nonzero(in_window)) / seconds,
        'missed_share': stats.missed_steps / stats.control_steps,
        'skipped_periods': stats.dropped_messages,
        'latency_p50_us': stats.latency_p50 * 1e6, 'latency_p99_us': stats.latency_p99 * 1e6,
        'latency_max_us': stats.latency_max * 1e6,
        'answerer_cpu_share': cpu / seconds,
    }


SIMULATOR = ('simulator_node', '-p', 'mode:=realtime', '-p', 'publish_clock:=false',
             '-p', 'publish_end_effector:=false')


def configurations(laws: list[str]) -> list[tuple[str, Any, int]]:
    """(label, factory of the child processes, index of the answerer) of each configuration."""
    def node_loop(law: str) -> Any:
        model = 'joint' if law == 'mrac' else 'arm'
        return lambda: [_role('streamer', '--model', model),
                        _node('controller_node', '-p', f'law:={law}', '-p', f'model:={model}'),
                        _node(*SIMULATOR, '-p', f'model:={model}')]

    return [*((f'simulator + controller ({law})', node_loop(law), 1) for law in laws),
            ('simulator + bare ponger', lambda: [_role('ponger'), _node(*SIMULATOR)], 0),
            ('bare pinger + bare ponger', lambda: [_role('ponger'), _role('pinger')], 0)]


def closed_loop(seconds: float, warmup: float, laws: list[str],
                repeats: int) -> list[dict[str, Any]]:
    """
    Measure every configuration ``repeats`` times, interleaved, and keep the median run.

    Interleaving spreads a passing load on a shared machine over all configurations; the run
    kept per configuration is the one with the median p99 latency.
    """
    r = _ros()
    r['rclpy'].init()
    runs: dict[str, list[dict[str, Any]]] = {}
    try:
        for _ in range(repeats):
            for label, children, answerer in configurations(laws):
                runs.setdefault(label, []).append(measure(r, label, children(), answerer,
                                                          seconds, warmup))
    finally:
        r['rclpy'].try_shutdown()
    rows = []
    for results in runs.values():
        good = sorted((row for row in results if 'error' not in row),
                      key=lambda row: row['latency_p99_us'])
        row = good[len(good) // 2] if good else results[0]
        row['p99_us_of_each_run'] = [round(x['latency_p99_us']) for x in good]
        rows.append(row)
    return rows


def law_costs(steps: int) -> list[tuple[str, float, float]]:
    """Per-step cost of each law from bench_control.py (median, p99 us)."""
    sys.path.insert(0, str(HERE))
    from bench_control import law_table

    return law_table(steps)


def main() -> None:
    """Print the law table and the loop table; optionally write them as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--seconds', type=float, default=10.0, help='measured time per loop (s)')
    parser.add_argument('--warmup', type=float, default=2.0, help='left out after the first '
                        'answer (s)')
    parser.add_argument('--laws', nargs='+', default=['cartesian', 'mrac'],
                        choices=['cartesian', 'mrac'], help='controller laws to run')
    parser.add_argument('--repeats', type=int, default=3, help='runs per configuration')
    parser.add_argument('--steps', type=int, default=5000, help='timed steps per law (table 1)')
    parser.add_argument('--json', type=Path, help='also write the figures to this file')
    parser.add_argument('--role', choices=['ponger', 'pinger', 'streamer'], help=argparse.SUPPRESS)
    parser.add_argument('--model', default='arm', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if 'ROS_DOMAIN_ID' not in os.environ:
        os.environ['ROS_DOMAIN_ID'] = str(reserve_domain_id())
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if args.role == 'ponger':
        return role_ponger()
    if args.role == 'pinger':
        return role_pinger()
    if args.role == 'streamer':
        return role_streamer(args.model)
    costs = law_costs(args.steps)
    print(f'{"law step (pure core)":38s} {"median us":>10s} {"p99 us":>10s}')
    for label, median, p99 in costs:
        print(f'{label:38s} {median:10.1f} {p99:10.1f}')
    load = os.getloadavg()[0]
    rows = closed_loop(args.seconds, args.warmup, args.laws, args.repeats)
    load = max(load, os.getloadavg()[0])
    print(f'\n1 kHz loop over DDS, {args.seconds:g} s per run, median of {args.repeats} runs, '
          f'{os.cpu_count()} CPUs, load average up to {load:.1f}')
    head = ('configuration', 'state Hz', 'cmd Hz', 'missed %', 'p50 us', 'p99 us', 'max us',
            'CPU %')
    print(f'{head[0]:34s}' + ''.join(f'{h:>10s}' for h in head[1:]) + '  p99 of each run')
    for row in rows:
        if 'error' in row:
            print(f'{row["label"]:34s} {row["error"]}')
            continue
        print(f'{row["label"]:34s}{row["state_rate_hz"]:10.1f}{row["command_rate_hz"]:10.1f}'
              f'{100 * row["missed_share"]:10.3f}{row["latency_p50_us"]:10.0f}'
              f'{row["latency_p99_us"]:10.0f}{row["latency_max_us"]:10.0f}'
              f'{100 * row["answerer_cpu_share"]:10.1f}  {row["p99_us_of_each_run"]}')
    bare = next((row for row in rows if row['label'].startswith('bare') and 'error' not in row),
                None)
    if bare is not None:
        for row in rows:
            if 'controller' in row['label'] and 'error' not in row:
                ratio = row['latency_p99_us'] / bare['latency_p99_us']
                row['p99_ratio_to_bare'] = ratio
                print(f'p99 ratio, {row["label"]} / bare ping-pong: {ratio:.2f}')
    if args.json is not None:
        args.json.write_text(json.dumps({'laws': costs, 'loops': rows, 'load_average': load},
                                        indent=2) + '\n')


if __name__ == '__main__':
    main()
