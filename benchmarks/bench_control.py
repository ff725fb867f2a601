"""
Per-step compute time of the control laws and headless closed-loop speed of both models.

Run: ``.venv/bin/python benchmarks/bench_control.py [--steps N] [--repeats R]``. The laws are
fed the states of a recorded default run (realistic branches), one ``step`` call timed at a time
with ``time.perf_counter_ns``; garbage collection is disabled while timing, as in the nodes
(full collections pause about 12 ms on this kind of machine). Not collected by pytest.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time

import numpy as np
from robust_adaptive_control.control.base import ControlLaw
from robust_adaptive_control.control.base import Reference
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.cartesian import CartesianLawNumpy
from robust_adaptive_control.control.failover import FailoverLaw
from robust_adaptive_control.control.mrac import MracLaw
from robust_adaptive_control.control.pd import PdArmLaw
from robust_adaptive_control.control.pd import PdJointLaw
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.scenarios import build_reference
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.scenarios import run_scenario


def time_law(law: ControlLaw, states: list, times: list[float],
             reference: Reference) -> tuple[float, float]:
    """Median and p99 of one ``law.step`` (us) along the given states."""
    samples = np.empty(len(times))
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k, (t, (q, qd)) in enumerate(zip(times, states, strict=True)):
            start = clock()
            law.step(t, q, qd, reference)
            samples[k] = clock() - start
    finally:
        gc.enable()
    samples *= 1e-3
    return float(np.median(samples)), float(np.percentile(samples, 99))


def time_failover(steps: int) -> tuple[float, float]:
    """Median and p99 of one ``FailoverLaw.step`` with the effort check (us), no failure."""
    log = run_scenario('arm_fully_actuated', duration=steps * 1e-3)
    full = nominal_arm('default').with_passive((False, False, False))
    law = FailoverLaw(full, dt=1e-3, prefetch=False)
    reference = build_reference(get_scenario('arm_fully_actuated'))
    rows = [(float(t), tuple(map(float, q)), tuple(map(float, qd)), tuple(map(float, a)))
            for t, q, qd, a in zip(log.t, log.q, log.qd, np.vstack([np.zeros((1, 3)),
                                                                   log.applied[:-1]]),
                                   strict=True)]
    samples = np.empty(len(rows))
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k, (t, q, qd, effort) in enumerate(rows):
            start = clock()
            law.step(t, q, qd, reference, effort=effort)
            samples[k] = clock() - start
    finally:
        gc.enable()
    assert not law.switches, 'the healthy run switched'
    samples *= 1e-3
    return float(np.median(samples)), float(np.percentile(samples, 99))


def recorded_states(name: str, steps: int) -> tuple[list, list]:
    """States (q, q') and times of the first ``steps`` steps of a scenario, as float tuples."""
    log = run_scenario(name, duration=steps * 1e-3)
    states = [(tuple(map(float, q)), tuple(map(float, qd))) for q, qd in zip(log.q, log.qd,
                                                                             strict=True)]
    return states, [float(t) for t in log.t]


def law_table(steps: int) -> list[tuple[str, float, float]]:
    """Time every law: rows of (label, median us, p99 us)."""
    nominal, real = nominal_arm('default'), default_arm()
    arm_states, arm_t = recorded_states('arm_default', steps)
    joint_states, joint_t = recorded_states('mrac_default', steps)
    arm_ref = build_reference(get_scenario('arm_default'))
    joint_ref = build_reference(get_scenario('mrac_default'))
    full = nominal.with_passive((False, False, False))
    arm_laws = [
        ('cartesian fast (r = 2)', CartesianLaw(nominal)),
        ('cartesian fast + mismatch log', CartesianLaw(nominal, real_params=real)),
        ('cartesian fast (r = 3, null space)', CartesianLaw(full)),
        ('cartesian numpy oracle (r = 2)', CartesianLawNumpy(nominal)),
        ('cartesian numpy + mismatch log', CartesianLawNumpy(nominal, real_params=real)),
        ('pd arm', PdArmLaw(nominal)),
    ]
    rows = [(label, *time_law(law, arm_states, arm_t, arm_ref)) for label, law in arm_laws]
    rows.append(('failover (r = 3, effort check)', *time_failover(steps)))
    for label, law in (('mrac', MracLaw()), ('pd joint', PdJointLaw())):
        rows.append((label, *time_law(law, joint_states, joint_t, joint_ref)))
    return rows


def speed(name: str, duration: float, repeats: int) -> float:
    """Median simulated seconds per wall second of a headless run (1 kHz)."""
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        run_scenario(name, duration=duration)
        rates.append(duration / (time.perf_counter() - start))
    return statistics.median(rates)


def main() -> None:
    """Print the two tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--steps', type=int, default=5000, help='timed steps per law')
    parser.add_argument('--repeats', type=int, default=5, help='headless runs per model')
    args = parser.parse_args()
    print(f'{"law step":38s} {"median us":>10s} {"p99 us":>10s}')
    for label, median, p99 in law_table(args.steps):
        print(f'{label:38s} {median:10.1f} {p99:10.1f}')
    print()
    print(f'{"headless closed loop (1 kHz)":38s} {"sim s / wall s":>21s}')
    for name, duration in (('arm_default', 5.0), ('arm_fully_actuated', 5.0),
                           ('mrac_default', 30.0)):
        print(f'{name:38s} {speed(name, duration, args.repeats):21.1f}')


if __name__ == '__main__':
    main()
