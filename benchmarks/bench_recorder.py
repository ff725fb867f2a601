"""
Benchmark of the recorder node at the 1 kHz demo load: messages kept and CPU per message.

Run: ``.venv/bin/python benchmarks/bench_recorder.py [--seconds 5] [--runs 3]
[--compression zstd]``. Not a test: it prints numbers and asserts nothing. DDS stays on
localhost, in ``ROS_DOMAIN_ID`` (one reserved for the run unless set).

Three processes: the recorder node as it is deployed (``python -m
robust_adaptive_control.nodes.recorder_node``: EventsExecutor, raw subscriptions), a paced
publisher (this script with ``--publish``) sending ``joint_states`` (JointState, 3 joints),
``effort_commands`` (Float64MultiArray, 3), ``controller/state`` (JointState, 3) and ``/clock``
at 1 kHz each on a sleep-until-deadline loop, with the nodes' keep-last depths (10; /clock 1),
and this process, which reads the recorder's CPU time (``/proc/<pid>/stat``) when publishing
starts and 0.5 s after it ends, then stops the recorder with SIGTERM and counts the bag.
Reported as medians over the runs: recorded / published per topic, recorder CPU seconds per
recorded message, recorder CPU share of one core.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

from robust_adaptive_control.domain import reserve_domain_id

TOPICS = ['joint_states', 'effort_commands', 'controller/state', '/clock']
RATE_HZ = 1000.0


def _cpu_seconds(pid: int) -> float:
    """User plus system CPU time of a process (s), from /proc/<pid>/stat."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def publish(seconds: float, depth: int, clock_depth: int) -> None:
    """Run the publisher process: wait for the recorder, then publish every topic at 1 kHz."""
    from builtin_interfaces.msg import Time
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = Node('bench_publisher')
    executor = EventsExecutor()
    executor.add_node(node)
    joints = JointState(name=['q1', 'q2', 'q3'], position=[0.0] * 3, velocity=[0.0] * 3,
                        effort=[0.0] * 3)
    effort = Float64MultiArray(data=[0.0] * 3)
    state = JointState(name=['q1', 'q2', 'q3'], position=[0.0] * 3, velocity=[0.0] * 3,
                       effort=[0.0] * 3)
    tick = Clock(clock=Time())
    pairs = [(node.create_publisher(JointState, 'joint_states', depth), joints),
             (node.create_publisher(Float64MultiArray, 'effort_commands', depth), effort),
             (node.create_publisher(JointState, 'controller/state', depth), state),
             (node.create_publisher(Clock, '/clock', clock_depth), tick)]
    while any(p.get_subscription_count() == 0 for p, _ in pairs):
        executor.spin_once(timeout_sec=0.05)
    time.sleep(1.0)  # the recorder is subscribed; let matching settle
    steps = int(seconds * RATE_HZ)
    print('START', flush=True)
    start = time.monotonic()
    for k in range(steps):
        deadline = start + k / RATE_HZ
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        joints.position[0] = float(k)
        state.position[0] = float(k)
        tick.clock.sec, tick.clock.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        for publisher, message in pairs:
            publisher.publish(message)
    print('END', json.dumps(dict.fromkeys(TOPICS, steps)), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def _recorder(output: Path, compression: str) -> subprocess.Popen:
    topics = '[' + ', '.join(TOPICS) + ']'
    return subprocess.Popen(
        [sys.executable, '-m', 'robust_adaptive_control.nodes.recorder_node', '--ros-args',
         '-p', f'output:={output}', '-p', f'topics:={topics}', '-p', 'discovery_period:=0.1',
         '-p', f'compression:={compression}'],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def run_once(seconds: float, compression: str, depths: tuple[int, int],
             folder: Path) -> dict[str, float]:
    """One run: returns recorded / published, CPU per message (s) and CPU share (1)."""
    from robust_adaptive_control.recording.bag_reader import message_counts

    output = folder / f'bag_{time.monotonic_ns()}'
    recorder = _recorder(output, compression)
    publisher = subprocess.Popen([sys.executable, __file__, '--publish', str(seconds),
                                  '--depth', str(depths[0]), '--clock-depth', str(depths[1])],
                                 stdout=subprocess.PIPE, text=True)
    try:
        assert publisher.stdout.readline().strip() == 'START'
        cpu0, t0 = _cpu_seconds(recorder.pid), time.monotonic()
        end = publisher.stdout.readline().split(' ', 1)
        published = json.loads(end[1])
        time.sleep(0.5)  # let the last messages arrive
        cpu1, t1 = _cpu_seconds(recorder.pid), time.monotonic()
        recorder.send_signal(signal.SIGTERM)
        recorder.wait(timeout=30)
        publisher.wait(timeout=30)
    finally:
        for process in (recorder, publisher):
            if process.poll() is None:
                process.kill()
                process.wait()
    counts = message_counts(output)
    recorded = sum(counts.get('/' + t.lstrip('/'), 0) for t in TOPICS)
    result = {
        'recorded_over_published': recorded / sum(published.values()),
        'cpu_s_per_message': (cpu1 - cpu0) / max(recorded, 1),
        'cpu_share': (cpu1 - cpu0) / (t1 - t0),
    }
    result.update({f'kept {t}': counts.get('/' + t.lstrip('/'), 0) / published[t]
                   for t in TOPICS})
    shutil.rmtree(output, ignore_errors=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=5.0, help='publishing time per run (s)')
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--compression', default='zstd', choices=('none', 'zstd', 'lz4'))
    parser.add_argument('--depth', type=int, default=10,
                        help='keep-last depth of the state publishers (the nodes use 10)')
    parser.add_argument('--clock-depth', type=int, default=1,
                        help='keep-last depth of the /clock publisher (the simulator uses 1)')
    parser.add_argument('--publish', type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if 'ROS_DOMAIN_ID' not in os.environ:
        os.environ['ROS_DOMAIN_ID'] = str(reserve_domain_id())
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if args.publish is not None:
        publish(args.publish, args.depth, args.clock_depth)
        return
    folder = Path(tempfile.mkdtemp(prefix='bench_recorder_'))
    try:
        results = [run_once(args.seconds, args.compression, (args.depth, args.clock_depth), folder)
                   for _ in range(args.runs)]
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    print(f'recorder at {len(TOPICS)} topics x {RATE_HZ:.0f} Hz for {args.seconds} s, '
          f'{args.compression}, publisher depths {args.depth} (/clock {args.clock_depth}), '
          f'{args.runs} runs '
          '(median [min, max])')
    for key in results[0]:
        values = [r[key] for r in results]
        scale, unit = (1e6, 'us') if key == 'cpu_s_per_message' else (1.0, '')
        print(f'  {key:28s} {statistics.median(values) * scale:10.4f} {unit:2s} '
              f'[{min(values) * scale:.4f}, {max(values) * scale:.4f}]')


if __name__ == '__main__':
    main()
