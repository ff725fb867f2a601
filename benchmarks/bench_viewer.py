"""
The live view's cost to the loop: the demo with and without the viewer, in the same run.

Run: ``.venv/bin/python benchmarks/bench_viewer.py [--repeats 3] [--seconds 10] [--load 0]``.
Not a test: it prints numbers and asserts nothing. Every DDS process it starts stays on
localhost, in a ROS domain of its own; the WebSocket stays on 127.0.0.1.

Each repeat runs, back to back and in alternating order, the default realtime demo without the
viewer and with ``--view`` while a Foxglove WebSocket client (in this process) is connected and
subscribed to every channel, counting the messages it receives. For each it reports the loop as
the plant sees it (the simulator's ``final counts``: missed %, latency p50/p99, overruns) and,
with the viewer, the viewer process's CPU (its ``final counts``: ``cpu_pct`` of one core over
its life) and the frames the client got per second. The summary gives medians and spreads
(min..max) and the with/without differences of the same repeat.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time

from common import burners
from common import spread
from robust_adaptive_control.domain import domain_environment
from robust_adaptive_control.domain import reserve_domain_id
from websockets.sync.client import connect

SUBPROTOCOL = 'foxglove.sdk.v1'
COUNTS = re.compile(r'final counts: (.*)$', re.M)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


class Client(threading.Thread):
    """Connect as soon as the server is up, subscribe to every channel, count messages."""

    def __init__(self, port: int, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.port, self.stop = port, stop
        self.messages = 0
        self.first = self.last = None

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                ws = connect(f'ws://127.0.0.1:{self.port}', subprotocols=[SUBPROTOCOL],
                             open_timeout=2)
            except OSError:
                time.sleep(0.1)
                continue
            break
        else:
            return
        with ws:
            channels = []
            while not self.stop.is_set():
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                except Exception:  # noqa: BLE001 - the server went away: the run ended
                    return
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg['op'] == 'advertise':
                        new = [ch['id'] for ch in msg['channels']]
                        channels += new
                        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                            {'id': cid, 'channelId': cid} for cid in new]}))
                else:
                    now = time.monotonic()
                    self.first = self.first or now
                    self.last = now
                    self.messages += 1


def counts(text: str) -> dict[str, float]:
    found = COUNTS.findall(text)
    if not found:
        return {}
    out = {}
    for item in found[-1].split():
        key, _, value = item.partition('=')
        try:
            out[key] = float(value)
        except ValueError:
            pass
    return out


def run(seconds: float, domain: int, view: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'run'
        port = free_port()
        stop = threading.Event()
        client = Client(port, stop) if view else None
        if client:
            client.start()
        cmd = [sys.executable, '-m', 'robust_adaptive_control.cli.demo', '--duration',
               str(seconds), '--no-figures', '--output', str(out), '--domain-id', str(domain)]
        if view:
            cmd += ['--view', '--view-port', str(port)]
        proc = subprocess.run(cmd, env=domain_environment(domain), capture_output=True,
                              text=True, timeout=seconds + 120.0)
        stop.set()
        if client:
            client.join(timeout=5.0)
        metrics = json.loads((out / 'metrics.json').read_text())
        record = next(iter(metrics.values()))
        figures = record.get('simulator_counts') or {}
        viewer = counts((out / 'logs' / 'viewer.log').read_text()) if view else {}
        rate = (client.messages / 2 / (client.last - client.first)
                if client and client.first and client.last > client.first else float('nan'))
        steps = figures.get('loop_steps') or 0
        return {'rc': proc.returncode, 'missed': 100.0 * figures.get('loop_missed', 0) / steps
                if steps else float('nan'), 'p50': figures.get('loop_latency_p50_us'),
                'p99': figures.get('loop_latency_p99_us'), 'overruns': figures.get('overruns'),
                'viewer_cpu': viewer.get('cpu_pct'), 'frames_per_s': rate,
                'verdict': proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else '',
                'why': '' if proc.returncode in (0, 3) else
                f'{record.get("failure")}; notes {record.get("notes")}; '
                f'{proc.stderr.strip()[-400:]}'}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--load', type=int, default=0, help='CPU burners at normal priority')
    args = parser.parse_args()
    domain = reserve_domain_id()
    load = burners(args.load)
    rows = []
    try:
        for r in range(args.repeats):
            order = (False, True) if r % 2 == 0 else (True, False)
            got = {view: run(args.seconds, domain, view) for view in order}
            rows.append(got)
            for view in order:
                d = got[view]
                extra = (f', viewer CPU {d["viewer_cpu"]} %, {d["frames_per_s"]:.1f} frames/s '
                         'at the client' if view else '')
                print(f'repeat {r + 1} {"with" if view else "without"} viewer: missed '
                      f'{d["missed"]:.3f} %, p50/p99 {d["p50"]}/{d["p99"]} us, overruns '
                      f'{d["overruns"]}{extra}; rc {d["rc"]}', flush=True)
                if d['why']:
                    print(f'  the demo failed: {d["why"]}', flush=True)
    finally:
        for proc in load:
            proc.kill()

    print(f'\n{args.repeats} repeats, {args.seconds:g} s each, load {args.load}:')
    for key, label in (('missed', 'missed %'), ('p99', 'latency p99 (us)'),
                       ('overruns', 'overruns')):
        print(f'{label:18} without {spread([row[False][key] for row in rows])}')
        print(f'{"":18} with    {spread([row[True][key] for row in rows])}')
        diff = [row[True][key] - row[False][key] for row in rows]
        print(f'{"":18} with - without {spread(diff)}')
    print(f'viewer CPU (% of a core) {spread([row[True]["viewer_cpu"] for row in rows])}')
    print(f'frames/s at the client   {spread([row[True]["frames_per_s"] for row in rows])}')
    print(f'verdicts PASS without {sum(row[False]["rc"] == 0 for row in rows)}, with '
          f'{sum(row[True]["rc"] == 0 for row in rows)} of {len(rows)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
