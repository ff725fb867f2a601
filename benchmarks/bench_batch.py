"""
Batched headless runs: simulated seconds per wall second, against looping the single-run path.

Measured in one run, on this machine: the arm with the Cartesian law (5 s runs) and the joint
with the MRAC (150 s runs) through the compiled batch kernels in this process (one core), the
same runs looped through ``scenarios.run_scenario`` (a sample, scaled), the runs of a 1000-run
arm study on a local Dask cluster of 1 and of 2 warm workers (the cluster's start reported
apart), the whole study end to end in a fresh cluster (start, runs, files, figures), and the
numpy-over-the-batch-axis plant step that the compiled loop replaced.
Median of ``--repeats``; the spread is min..max. Aims: arm >= 1000 x real time aggregate, joint
>= 10000 x. Not a test.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
import statistics
import tempfile
import time

from numba import njit
import numpy as np
from robust_adaptive_control.batch.arm_kernel import N_FLOAT
from robust_adaptive_control.batch.arm_kernel import rk4
from robust_adaptive_control.batch.batch_runs import run_batch
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.studies.study import parse_study
from robust_adaptive_control.studies.sweep import evaluate
from robust_adaptive_control.studies.sweep import Executor
from robust_adaptive_control.studies.sweep import sweep


def _runs(name: str, count: int) -> list:
    base = get_scenario(name)
    rng = np.random.default_rng(0)
    return [replace(base, real=base.real.scaled(*rng.uniform(0.7, 1.3, (2, 3)))
                    if base.model == 'arm' else base.real.scaled(*rng.uniform(0.7, 1.3, 2)),
                    d_max=0.1 if base.model == 'arm' else 0.2, seed=i) for i in range(count)]


def _timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _spread(values: list[float]) -> str:
    return f'{statistics.median(values):.3g} ({min(values):.3g}-{max(values):.3g})'


STUDY = {'name': 'bench', 'scenario': 'arm_default', 'runs': 1000, 'seed': 1, 'chunk_size': 50,
         'parameters': {f'{w}_{i}': {'range': [0.7, 1.3]} for w in ('mass', 'com', 'inertia')
                        for i in (1, 2, 3)} | {'seed': {'integers': [0, 99999]}},
         'fixed': {'d_max': 0.1}}


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    for name, count, single in (('arm_default', 200, 4), ('mrac_default', 100, 1)):
        runs = _runs(name, count)
        run_batch(runs[:1])  # compile (or load the cache) first
        seconds = count * runs[0].duration
        batch = _timed(lambda r=runs: run_batch(r), args.repeats)
        loop = _timed(lambda r=runs[:single]: [run_scenario(s) for s in r], 1)[0] / single
        rate = [seconds / b for b in batch]
        print(f'{name}: {count} runs batched in one process: {_spread(batch)} s, '
              f'{_spread(rate)} x real time; single-run loop {loop * 1e3:.0f} ms per run '
              f'({runs[0].duration / loop:.0f} x); speed-up '
              f'{loop * count / statistics.median(batch):.0f} x')
    study = parse_study(STUDY)
    for workers in (1, 2):
        with tempfile.TemporaryDirectory():
            t0 = time.perf_counter()
            with Executor(workers=workers) as executor:
                start = time.perf_counter() - t0
                evaluate(study, executor, progress=False)  # warm the workers (compile/cache)
                walls = _timed(lambda e=executor: evaluate(study, e), args.repeats)
        rate = [study.runs * 5.0 / w for w in walls]
        print(f'sweep of {study.runs} arm runs of 5 s, local Dask cluster of {workers} '
              f'worker(s): {_spread(walls)} s, {_spread(rate)} x real time aggregate '
              f'(cluster start {start:.1f} s, not included)')
    # End to end, as `sweep` runs it (imports aside): a new cluster whose workers load the
    # cached kernels, the runs, the chunk files, results, summary and figures.
    ends = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as folder:
            t0 = time.perf_counter()
            with Executor(workers=2) as executor:
                sweep(study, Path(folder) / 'study', executor, progress=False)
            ends.append(time.perf_counter() - t0)
    print(f'whole study of {study.runs} arm runs of 5 s, new local cluster of 2 workers, files '
          f'and figures: {_spread(ends)} s, {_spread([study.runs * 5.0 / e for e in ends])} x '
          f'real time aggregate')
    # The alternative measured first: numpy over the batch axis (the plant step alone).
    arm = get_scenario('arm_default')
    fp = np.zeros(N_FLOAT)
    from robust_adaptive_control.dynamics.arm3 import Arm3
    a = Arm3(arm.real)
    fp[:12] = (a.k11, a.k22, a.k33, a.A, a.B, a.Cc, a.f1, a.f2, a.f3, a.l1, a.l2, a.l3)
    batch = 2000
    xs2 = np.tile([0.1, 1.2, 1.5, 0.3, -0.2, 0.5], (batch, 1))
    _compiled_steps(fp, xs2, 1)  # compile
    t0 = time.perf_counter()
    _compiled_steps(fp, xs2, 50)
    compiled = (time.perf_counter() - t0) / 50 / batch
    xs = [np.full(batch, v) for v in (0.1, 1.2, 1.5, 0.3, -0.2, 0.5)]
    t0 = time.perf_counter()
    for _ in range(50):
        xs = _numpy_rk4(a, xs, 1e-3)
    vectorised = (time.perf_counter() - t0) / 50 / batch
    print(f'plant RK4 step per run, batch of {batch}: compiled loop {compiled * 1e9:.0f} ns, '
          f'numpy over the batch axis {vectorised * 1e9:.0f} ns')


@njit
def _compiled_steps(fp, xs, steps):
    for _ in range(steps):
        for b in range(xs.shape[0]):
            rk4(fp, xs[b], 0.1, 0.2, 0.0, 1e-3)


def _numpy_rk4(a, xs, dt):
    def accel(q2, q3, w1, w2, w3):
        bc2, ac23, cc3 = a.B * np.cos(q2), a.A * np.cos(q2 + q3), a.Cc * np.cos(q3)
        m11 = a.k11 + 2.0 * (bc2 + ac23 + cc3)
        m12, m13 = a.k22 + bc2 + ac23 + 2.0 * cc3, a.k33 + ac23 + cc3
        m22, m23, m33 = a.k22 + 2.0 * cc3, a.k33 + cc3, a.k33
        bs2, as23, cs3 = a.B * np.sin(q2), a.A * np.sin(q2 + q3), a.Cc * np.sin(q3)
        w23 = w2 + w3
        c3t = cs3 * w3 * (2.0 * (w1 + w2) + w3)
        # the same torques (0.1, 0.2, 0) and viscous friction as the compiled step
        r1 = 0.1 - (-bs2 * (2.0 * w1 * w2 + w2 * w2) - as23 * w23 * (2.0 * w1 + w23) - c3t
                    + a.f1 * w1)
        r2 = 0.2 - ((bs2 + as23) * w1 * w1 - c3t + a.f2 * w2)
        r3 = -(as23 * w1 * w1 + cs3 * (w1 + w2) ** 2 + a.f3 * w3)
        c11, c12 = m22 * m33 - m23 * m23, m13 * m23 - m12 * m33
        c13, c22 = m12 * m23 - m13 * m22, m11 * m33 - m13 * m13
        c23, c33 = m12 * m13 - m11 * m23, m11 * m22 - m12 * m12
        inv = 1.0 / (m11 * c11 + m12 * c12 + m13 * c13)
        return ((c11 * r1 + c12 * r2 + c13 * r3) * inv, (c12 * r1 + c22 * r2 + c23 * r3) * inv,
                (c13 * r1 + c23 * r2 + c33 * r3) * inv)

    q1, q2, q3, w1, w2, w3 = xs
    h = 0.5 * dt
    k1 = accel(q2, q3, w1, w2, w3)
    k2 = accel(q2 + h * w2, q3 + h * w3, w1 + h * k1[0], w2 + h * k1[1], w3 + h * k1[2])
    k3 = accel(q2 + h * (w2 + h * k1[1]), q3 + h * (w3 + h * k1[2]), w1 + h * k2[0],
               w2 + h * k2[1], w3 + h * k2[2])
    k4 = accel(q2 + dt * (w2 + h * k2[1]), q3 + dt * (w3 + h * k2[2]), w1 + dt * k3[0],
               w2 + dt * k3[1], w3 + dt * k3[2])
    s = dt / 6.0
    w = (w1, w2, w3)
    q = (q1, q2, q3)
    # positions: the RK4 sum of the stages' rates (w, w + h k1, w + h k2, w + dt k3)
    return (*(q[i] + s * (6.0 * w[i] + dt * (k1[i] + k2[i] + k3[i])) for i in range(3)),
            *(w[i] + s * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(3)))


if __name__ == '__main__':
    main()
