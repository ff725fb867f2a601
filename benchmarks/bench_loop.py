"""
The realtime loop where the plant sees it: the demo's full configuration against a bare ping-pong.

Run: ``.venv/bin/python benchmarks/bench_loop.py [--repeats 3] [--seconds 10] [--load 0]``.
Not a test: it prints numbers and asserts nothing. Every DDS process it starts stays on
localhost, in a ROS domain of its own.

Each repeat, in this order, minutes apart at most:

1. **bare ping-pong**: two processes with the loop's message types and nothing else. The
   pinger publishes a ``JointState`` of 3 joints on absolute 1 ms deadlines, paced as the
   simulator paces its steps (sleep in the executor; ``--busy-wait`` polls the end of the
   period instead); the ponger answers each state with a ``Float64MultiArray`` of 2 values
   tagged with the state's stamp, as the controller does. Same scheduling as the demo: the
   pinger at the simulator's SCHED_FIFO priority, the ponger at the controller's (when
   permitted).
2. **the demo**: ``demo`` (4 processes: simulator, controller, trajectory, recorder, plus the
   demo's monitor) for ``--seconds`` of reference, its loop figures read from the simulator's
   ``final counts`` (metrics.json), i.e. measured at the plant.

Both report the same figures, defined in the simulator (docs/simulator.md): the share of
states that never got an answer (missed), the share of steps that applied an older state's
answer because their own came after the deadline (late), and the time from publishing a state
to receiving its answer (latency p50/p99). The table gives each
repeat, the medians and the spread (min..max), and the ratio of the demo's latency p99 to the
bare p99 of the same repeat.

``--load N`` starts N CPU-burning processes (``while True: pass``) at normal priority for the
whole benchmark, as a user's busy machine would. The demo keeps every CPU awake with a
SCHED_IDLE spinner (``cli/idle_spin.py``) in realtime, so the bare pair gets the same; with
``--no-idle-spin`` neither does.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

from common import burners
from common import spread
from robust_adaptive_control.cli.idle_spin import IdleSpinners
from robust_adaptive_control.domain import domain_environment
from robust_adaptive_control.domain import reserve_domain_id

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DT = 1e-3
STEP_NS = 1_000_000
PRIORITY = 20  # the demo's simulator priority; the ponger gets one less, as the controller


def _fifo_permitted() -> bool:
    from robust_adaptive_control.cli.demo_options import fifo_permitted
    return fifo_permitted()


def role_ponger(priority: int) -> None:
    """Answer each state with a tagged Float64MultiArray of 2 values, nothing else."""
    import struct

    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.task import Future
    from robust_adaptive_control.nodes import conversions
    from robust_adaptive_control.nodes import scheduling
    from robust_adaptive_control.nodes.qos import COMMAND_QOS
    from robust_adaptive_control.nodes.qos import NEWEST_STATE_QOS
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = Node('bare_ponger')
    answer = conversions.float64_array_message(2, tagged=True)
    publisher = node.create_publisher(Float64MultiArray, 'effort_commands', COMMAND_QOS)

    def on_state(raw: bytes) -> None:
        sec, nanosec = struct.unpack_from('<iI', raw, 4)
        conversions.tag_command(answer, sec * 1_000_000_000 + nanosec)
        publisher.publish(answer)

    node.create_subscription(JointState, 'joint_states', on_state, NEWEST_STATE_QOS, raw=True)
    executor = EventsExecutor()
    executor.add_node(node)
    if priority:
        scheduling.apply_scheduling(priority)
    gc.collect()
    gc.freeze()
    never = Future()
    try:
        while rclpy.ok():
            executor.spin_until_future_complete(never, timeout_sec=0.5)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


def role_pinger(priority: int, seconds: float, busy_wait: float, out: str) -> None:
    """Publish states on 1 ms deadlines; measure each answer's latency and the missed steps."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from robust_adaptive_control.nodes import conversions
    from robust_adaptive_control.nodes import scheduling
    from robust_adaptive_control.nodes.loop_counts import LoopCounts
    from robust_adaptive_control.nodes.qos import COMMAND_QOS
    from robust_adaptive_control.nodes.qos import STATE_PUBLISHER_QOS
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = Node('bare_pinger')
    msg = conversions.joint_state_message(('joint1', 'joint2', 'joint3'))
    publisher = node.create_publisher(JointState, 'joint_states', STATE_PUBLISHER_QOS)
    clock = time.perf_counter
    published = {}
    answered = [-1]
    loop = LoopCounts()

    def on_answer(command: Any) -> None:
        stamp = conversions.command_answers(command)
        k = stamp // STEP_NS
        if k in published and k > answered[0]:
            loop.latency.add(clock() - published[k])
            loop.answered(k)
            answered[0] = k

    node.create_subscription(Float64MultiArray, 'effort_commands', on_answer, COMMAND_QOS)
    executor = EventsExecutor()
    executor.add_node(node)
    deadline_wait = time.monotonic() + 20.0
    while publisher.get_subscription_count() < 1 and time.monotonic() < deadline_wait:
        executor.spin_once(timeout_sec=0.05)
    for _ in range(20):  # let the ponger finish matching the answer topic
        executor.spin_once(timeout_sec=0.05)
    if priority:
        scheduling.apply_scheduling(priority)
    gc.collect()
    gc.freeze()
    gc.disable()
    steps = round(seconds / DT)
    t0 = clock()
    for k in range(steps):
        deadline = t0 + k * DT
        if k:
            while True:
                remaining = deadline - clock()
                if remaining <= busy_wait:
                    break
                executor.spin_once(timeout_sec=remaining - busy_wait)
            while clock() < deadline:
                if answered[0] != k - 1:
                    executor.spin_once(timeout_sec=0.0)
            loop.steps += 1
            if answered[0] == k - 1:
                loop.on_time += 1
            else:
                loop.late += 1
        fill = conversions.fill_joint_state
        fill(msg, k * STEP_NS, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        published[k] = clock()
        publisher.publish(msg)
        published.pop(k - 1000, None)
    Path(out).write_text(json.dumps(loop.figures()))
    node.destroy_node()
    rclpy.try_shutdown()


def environment(domain: int) -> dict[str, str]:
    """Child environment: localhost discovery, a domain of its own."""
    env = domain_environment(domain)
    return env


def bare(seconds: float, busy_wait: float, priority: int, domain: int) -> dict[str, int]:
    """One bare ping-pong run; returns the pinger's loop figures."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'loop.json'
        env = environment(domain)
        ponger = subprocess.Popen([sys.executable, __file__, '--role', 'ponger',
                                   '--priority', str(max(0, priority - 1))], env=env)
        try:
            subprocess.run([sys.executable, __file__, '--role', 'pinger', '--priority',
                            str(priority), '--seconds', str(seconds), '--busy-wait',
                            str(busy_wait), '--out', str(out)], env=env, check=True,
                           timeout=seconds + 60.0)
        finally:
            ponger.send_signal(signal.SIGINT)
            try:
                ponger.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                ponger.kill()
        return json.loads(out.read_text())


def demo(seconds: float, domain: int, scenario: str, no_idle_spin: bool = False
         ) -> dict[str, Any]:
    """One demo run (full configuration); returns its simulator loop figures and verdict."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'run'
        proc = subprocess.run(
            [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--scenario', scenario,
             '--duration', str(seconds), '--no-figures', '--output', str(out),
             '--domain-id', str(domain), *(['--no-idle-spin'] if no_idle_spin else [])],
            env=environment(domain), capture_output=True,
            text=True, timeout=seconds + 120.0)
        metrics = json.loads((out / 'metrics.json').read_text())[scenario]
        verdict = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ''
        figures = dict(metrics.get('simulator_counts') or {})
        return {'figures': figures, 'rc': proc.returncode, 'verdict': verdict,
                'metrics': metrics}


def share(figures: dict[str, Any]) -> float:
    """Missed share (%) of loop figures."""
    steps = figures.get('loop_steps') or 0
    return 100.0 * figures.get('loop_missed', 0) / steps if steps else float('nan')


def late(figures: dict[str, Any]) -> float:
    """Late share (%) of loop figures."""
    steps = figures.get('loop_steps') or 0
    return 100.0 * figures.get('loop_late', 0) / steps if steps else float('nan')


def main() -> int:
    """Run the comparison; print one row per repeat, then medians and spreads."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--load', type=int, default=0, help='CPU burners at normal priority')
    parser.add_argument('--scenario', default='arm_cartesian')
    parser.add_argument('--busy-wait', type=float, default=0.0)
    parser.add_argument('--no-idle-spin', action='store_true',
                        help='no SCHED_IDLE spinners, for the bare pair and the demo')
    parser.add_argument('--role', choices=('ponger', 'pinger'), help=argparse.SUPPRESS)
    parser.add_argument('--priority', type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument('--out', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == 'ponger':
        role_ponger(args.priority)
        return 0
    if args.role == 'pinger':
        role_pinger(args.priority, args.seconds, args.busy_wait, args.out)
        return 0
    priority = PRIORITY if _fifo_permitted() else 0
    base = reserve_domain_id()  # one id, held for the whole study (runs are sequential)
    load = burners(args.load)
    rows = []
    try:
        for r in range(args.repeats):
            # The bare pair gets what the demo gives its loop: a SCHED_IDLE spinner per CPU.
            with IdleSpinners() if not args.no_idle_spin else contextlib.nullcontext():
                b = bare(args.seconds, args.busy_wait, priority, base)
            d = demo(args.seconds, base, args.scenario, args.no_idle_spin)
            rows.append((b, d))
            f = d['figures']
            print(f'repeat {r + 1}: bare missed {share(b):.3f} %, late {late(b):.2f} %, p50/p99 '
                  f'{b["loop_latency_p50_us"]}/{b["loop_latency_p99_us"]} us | demo missed '
                  f'{share(f):.3f} %, late {late(f):.2f} %, p50/p99 '
                  f'{f.get("loop_latency_p50_us")}/{f.get("loop_latency_p99_us")} us, '
                  f'overruns {f.get("overruns")}, ratio p99 '
                  f'{f.get("loop_latency_p99_us", 0) / max(1, b["loop_latency_p99_us"]):.2f}; '
                  f'rc {d["rc"]}: {d["verdict"]}', flush=True)
    finally:
        for proc in load:
            proc.kill()
    print(f'\n{args.repeats} repeats, {args.seconds:g} s each, load {args.load}, FIFO '
          f'{priority or "not permitted"}:')
    print(f'bare missed %        {spread([share(b) for b, _ in rows])}')
    print(f'bare late %          {spread([late(b) for b, _ in rows])}')
    print(f'bare p50 (us)        {spread([b["loop_latency_p50_us"] for b, _ in rows])}')
    print(f'bare p99 (us)        {spread([b["loop_latency_p99_us"] for b, _ in rows])}')
    print(f'demo missed %        {spread([share(d["figures"]) for _, d in rows])}')
    print(f'demo late %          {spread([late(d["figures"]) for _, d in rows])}')
    print(f'demo p50 (us)        {spread([d["figures"]["loop_latency_p50_us"] for _, d in rows])}')
    print(f'demo p99 (us)        {spread([d["figures"]["loop_latency_p99_us"] for _, d in rows])}')
    print('ratio demo/bare p99  ' + spread([d['figures']['loop_latency_p99_us']
                                            / max(1, b['loop_latency_p99_us']) for b, d in rows]))
    print(f'demo verdicts PASS   {sum(d["rc"] == 0 for _, d in rows)} of {len(rows)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
