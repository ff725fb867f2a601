"""
Many headless runs at once, stepped together by compiled kernels.

:func:`run_batch` steps a list of scenarios through :mod:`.arm_kernel` and :mod:`.joint_kernel`
and returns the metrics of each run.

Each run is the one :func:`..scenarios.run_scenario` would give: the same laws (cartesian, mrac
and pd, built and validated by :func:`..scenarios.build_law`), plant, reference, disturbance
and step order, so the metrics equal :func:`..analysis.metrics.metrics` of the single run
(``test/test_batch_runs.py`` holds them to 1e-9 relative; most agree to the last bit). Runs may
differ in everything the kernels take per run: real and nominal data, initial state, gains,
limits, the active/passive split, the disturbance bound and seed. Runs with another model, step,
duration or reference are stepped as a separate group. Actuator-failure scenarios (the failover
law) are not batched: use :func:`..scenarios.run_scenario`.

A run that diverges (the state leaves the floats) is not an error: its error metrics come back
None, like the single run's metrics of a non-finite log, and :attr:`BatchResult.diverged` says
so.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field
from functools import lru_cache
import math
from math import pi
from math import sqrt
from typing import Any

import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.analysis.metrics import ARM_KEYS
from robust_adaptive_control.analysis.metrics import MRAC_KEYS
from robust_adaptive_control.batch import arm_kernel as ak
from robust_adaptive_control.batch import joint_kernel as jk
from robust_adaptive_control.control.cartesian import CartesianLaw
from robust_adaptive_control.control.mrac import MracLaw
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.sine import SineParams
from robust_adaptive_control.scenarios import build_law
from robust_adaptive_control.scenarios import build_plant
from robust_adaptive_control.scenarios import initial_state
from robust_adaptive_control.scenarios import Scenario

Array = NDArray[np.float64]
HOLD = 0.01  # s: the disturbance hold interval of dynamics.disturbance (its default)
BATCHED_LAWS = ('cartesian', 'mrac', 'pd')


@dataclass
class BatchResult:
    """
    What :func:`run_batch` returns, in the order of the scenarios given.

    :param metrics: per run, ``{key: value}`` for the keys of :data:`.ARM_KEYS` (arm) or
        :data:`.MRAC_KEYS` (joint).
    :param states: with ``trace``: per run the states (N, 2n) at t_k = k dt, else None.
    :param commands: with ``trace``: per run the commands after saturation (N, r), else None.
    :param diverged: per run, whether its final state is not finite.
    :param refused: per run, the reason it was not run (with ``keep_refused``), else ``''``.
    """

    metrics: list[dict[str, Any]]
    diverged: list[bool]
    states: list[Array] | None = None
    commands: list[Array] | None = None
    refused: list[str] = field(default_factory=list)


def steps_of(scenario: Scenario) -> int:
    """Control steps of a run: round(duration / dt), at least 1 (as run_scenario)."""
    return max(1, round(scenario.duration / scenario.dt))


def _interval(t: float) -> int:
    return max(0, int(math.floor(t / HOLD + 1e-9)))


def disturbance_draws(scenario: Scenario, channels: int) -> Array:
    """
    Return the run's piecewise-constant disturbance, one row per hold interval (N m).

    One ``uniform(-d_max, d_max, (intervals, channels))`` call on ``default_rng(seed)``: the
    same numbers as :class:`.PiecewiseConstantDisturbance` draws one interval at a time.
    """
    count = _interval((steps_of(scenario) - 1) * scenario.dt) + 1
    if scenario.d_max <= 0.0:
        return np.zeros((count, channels))
    rng = np.random.default_rng(int(scenario.seed))
    return rng.uniform(-scenario.d_max, scenario.d_max, (count, channels))


def _group_key(scenario: Scenario) -> tuple[Any, ...]:
    return (scenario.model, scenario.dt, steps_of(scenario), scenario.reference)


def _check(scenario: Scenario) -> None:
    if scenario.failure is not None or scenario.law not in BATCHED_LAWS:
        raise ValueError(f'scenario {scenario.name!r}: batch runs cover the laws '
                         f'{", ".join(BATCHED_LAWS)} without actuator failures (law '
                         f'{scenario.law!r}); use scenarios.run_scenario for it')
    if scenario.model == 'arm' and scenario.real.n != 3:
        raise ValueError(f'scenario {scenario.name!r}: the batch arm kernel is for 3 links '
                         f'(got {scenario.real.n})')


def _row(scenario: Scenario) -> tuple[list[float], list[int]]:
    """Return the kernel's rows of one run, validated as run_scenario validates it."""
    _check(scenario)
    return (_arm_row if scenario.model == 'arm' else _joint_row)(scenario)


def run_batch(scenarios: Sequence[Scenario], *, trace: bool = False,
              keep_refused: bool = False) -> BatchResult:
    """
    Run every scenario headless, the batch through the compiled kernels.

    :param scenarios: the runs; an empty list gives an empty result.
    :param trace: also return each run's states and commands (memory: N x 9 floats per arm run).
    :param keep_refused: a run that is refused does not stop the batch: its reason goes into
        :attr:`BatchResult.refused` and its metrics are ``{}``.
    :return: the :class:`BatchResult`, in the order of ``scenarios``.
    :raises ValueError: (without ``keep_refused``) a failure scenario, a law that is not batched,
        an arm that does not have 3 links, or a run :func:`..scenarios.run_scenario` refuses:
        gains the law refuses, a plant too stiff for dt, a start the arm cannot reach (their own
        reasons).
    """
    count = len(scenarios)
    rows: list[Any] = [None] * count
    refused = [''] * count
    for i, scenario in enumerate(scenarios):
        try:
            rows[i] = _row(scenario)
        except ValueError as exc:
            if not keep_refused:
                raise
            refused[i] = str(exc)
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, scenario in enumerate(scenarios):
        if rows[i] is not None:
            groups.setdefault(_group_key(scenario), []).append(i)
    metrics: list[dict[str, Any]] = [{} for _ in scenarios]
    diverged = [False] * count
    states: list[Any] = [None] * count
    commands: list[Any] = [None] * count
    for indices in groups.values():
        group = [scenarios[i] for i in indices]
        run = _run_arm if group[0].model == 'arm' else _run_joint
        results = run(group, [rows[i] for i in indices], trace)
        for i, (m, bad, x, u) in zip(indices, results, strict=True):
            metrics[i], diverged[i], states[i], commands[i] = m, bad, x, u
    return BatchResult(metrics, diverged, states if trace else None,
                       commands if trace else None, refused)


def _arm_constants(arm: Arm3) -> list[float]:
    return [arm.k11, arm.k22, arm.k33, arm.A, arm.B, arm.Cc, arm.f1, arm.f2, arm.f3,
            arm.l1, arm.l2, arm.l3]


def _arm_row(scenario: Scenario) -> tuple[list[float], list[int]]:
    build_plant(scenario)  # refuses what run_scenario refuses: resolution, unreachable start
    law = build_law(scenario)  # validates the gains against dt and the split
    if scenario.real.active != law.active:
        raise ValueError(f'scenario {scenario.name!r}: the real arm and the nominal arm have '
                         f'different active joints')
    g = law.gains
    r = law.n_commands
    fp = [0.0] * ak.N_FLOAT
    fp[ak.REAL:ak.REAL + 12] = _arm_constants(Arm3(scenario.real))
    fp[ak.NOMINAL:ak.NOMINAL + 12] = _arm_constants(Arm3(scenario.nominal))
    fp[ak.X0:ak.X0 + 6] = [*initial_state(scenario), 0.0, 0.0, 0.0]
    fp[ak.LAM:ak.LAM + 2] = g.lam
    fp[ak.KL:ak.KL + 2] = [lm + k for lm, k in zip(g.lam, g.k, strict=True)]
    fp[ak.LK:ak.LK + 2] = [lm * k for lm, k in zip(g.lam, g.k, strict=True)]
    cartesian = isinstance(law, CartesianLaw)
    if cartesian:
        fp[ak.GAMMA:ak.GAMMA + 5] = g.gamma
        fp[ak.SIGMA], fp[ak.EPS] = g.sigma, g.eps
        fp[ak.THETA_MAX:ak.THETA_MAX + 5] = (g.theta_max if g.theta_max is not None
                                             else (math.inf,) * 5)
    limit = g.torque_limit
    limits = ((math.inf,) * r if limit is None else
              (limit,) * r if isinstance(limit, float) else tuple(limit))
    fp[ak.LIMIT:ak.LIMIT + r] = limits
    fp[ak.SINGULAR_LIMIT:ak.SINGULAR_LIMIT + r] = [min(g.singular_torque_limit, lim)
                                                   for lim in limits]
    fp[ak.EPS_D], fp[ak.MU], fp[ak.K_NS] = g.eps_d, sqrt(g.eps_d), g.null_space_gain
    fp[ak.POSTURE:ak.POSTURE + 2] = (pi / 2.0,) * 2 if g.posture is None else g.posture
    ip = [0] * ak.N_INT
    ip[ak.N_ACTIVE] = r
    ip[ak.ACTIVE:ak.ACTIVE + r] = law.active
    passive = scenario.real.passive_indices
    ip[ak.PASSIVE_JOINT] = passive[0] if passive else -1
    ip[ak.LAW] = ak.LAW_CARTESIAN if cartesian else ak.LAW_PD
    ip[ak.ROBUST] = int(bool(cartesian and g.robust))
    return fp, ip


@lru_cache(maxsize=8)
def _circle(params: CircleParams, dt: float, steps: int) -> Array:
    """Return the circle at t_k = k dt, (steps, 6); cached (the kernels only read it)."""
    ref = np.empty((steps, 6))
    for k in range(steps):
        (px, py), (vx, vy), (ax, ay) = circle_reference(params, k * dt)
        ref[k] = (px, py, vx, vy, ax, ay)
    return ref


def _number(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _run_arm(group: list[Scenario], rows: list[tuple[list[float], list[int]]],
             trace: bool) -> list[tuple[dict[str, Any], bool, Any, Any]]:
    first = group[0]
    dt, steps = first.dt, steps_of(first)
    fp = np.array([row[0] for row in rows], dtype=np.float64)
    ip = np.array([row[1] for row in rows], dtype=np.int64)
    draws = np.stack([disturbance_draws(s, 3) for s in group])
    acc = np.empty((len(group), ak.N_ACC))
    shape = (len(group), steps) if trace else (1, 1)
    trace_x, trace_u = np.zeros((*shape, 6)), np.zeros((*shape, 3))
    ak.run_arm(fp, ip, _circle(first.reference, dt, steps), draws, HOLD, dt, steps, acc,
               trace_x, trace_u, trace)
    out = []
    for b, a in enumerate(acc):
        r, passive = int(ip[b, ak.N_ACTIVE]), int(ip[b, ak.PASSIVE_JOINT])
        out.append((_arm_metrics(a, r, passive, int(ip[b, ak.LAW]), dt, steps),
                    bool(a[ak.FINITE] == 0.0), trace_x[b] if trace else None,
                    trace_u[b, :, :r] if trace else None))
    return out


def _arm_metrics(a: Array, r: int, passive: int, law: int, dt: float,
                 steps: int) -> dict[str, Any]:
    count = a[ak.COUNT]
    last = int(a[ak.LAST_OUT])
    settle = 0.0 if last < 0 else (None if last == steps - 1 else (last + 1) * dt)
    return dict(zip(ARM_KEYS, (
        _number(sqrt(a[ak.SUM_SQ] / count)) if count else None,
        _number(a[ak.ERR_MAX]) if count else None,
        settle,
        [float(v) for v in a[ak.TORQUE_PEAK:ak.TORQUE_PEAK + r]],
        None if passive < 0 else [float(a[ak.PASSIVE_MIN]), float(a[ak.PASSIVE_MAX])],
        None if passive < 0 else float(a[ak.PASSIVE_RATE]),
        _number(a[ak.DET_MIN]),
        _number(a[ak.DET_NOMINAL_MIN]),
        _number(a[ak.MISMATCH_MAX]),
        [float(v) for v in a[ak.THETA_FINAL:ak.THETA_FINAL + 5]]
        if law == ak.LAW_CARTESIAN else None), strict=True))


def _joint_row(scenario: Scenario) -> tuple[list[float], list[int]]:
    if not isinstance(scenario.reference, SineParams):
        raise ValueError(f'scenario {scenario.name!r}: the joint takes a sine command')
    build_plant(scenario)  # the resolution check of the joint at dt
    law = build_law(scenario)
    g = law.gains
    real = scenario.real
    fp = [0.0] * jk.N_FLOAT
    fp[jk.ALPHA0:jk.F_C + 1] = (real.alpha0, real.alpha1, real.beta, real.f_v, real.f_c)
    fp[jk.X0:jk.X0 + 2] = [float(v) for v in scenario.joint_initial]
    fp[jk.A0], fp[jk.A1], fp[jk.B] = g.a0, g.a1, g.b
    fp[jk.LIMIT] = math.inf if g.torque_limit is None else g.torque_limit
    ip = [0] * jk.N_INT
    if isinstance(law, MracLaw):
        p = law.p
        fp[jk.P12], fp[jk.P22] = float(p[0, 1]), float(p[1, 1])
        fp[jk.F_MAX], fp[jk.PHI] = g.f_max, g.phi
        fp[jk.GAMMA:jk.GAMMA + 3] = g.gamma
        fp[jk.K_BOUND:jk.K_BOUND + 3] = (g.k_bound if g.k_bound is not None
                                         else (math.inf,) * 3)
        ip[jk.LAW], ip[jk.ROBUST], ip[jk.ADAPTATION] = jk.LAW_MRAC, int(g.robust), int(
            g.adaptation)
    else:
        fp[jk.KP], fp[jk.KD] = g.kp, g.kd
        ip[jk.LAW] = jk.LAW_PD
    return fp, ip


def _run_joint(group: list[Scenario], rows: list[tuple[list[float], list[int]]],
               trace: bool) -> list[tuple[dict[str, Any], bool, Any, Any]]:
    first = group[0]
    dt, steps = first.dt, steps_of(first)
    reference = first.reference
    fp = np.array([row[0] for row in rows], dtype=np.float64)
    ip = np.array([row[1] for row in rows], dtype=np.int64)
    draws = np.stack([disturbance_draws(s, 1)[:, 0] for s in group])
    acc = np.empty((len(group), jk.N_ACC))
    shape = (len(group), steps) if trace else (1, 1)
    trace_x, trace_u = np.zeros((*shape, 2)), np.zeros((*shape, 1))
    r = jk.sine_samples(reference.amplitude, reference.omega, dt, steps)
    jk.run_joint(fp, ip, r, draws, HOLD, dt, steps, acc, trace_x, trace_u, trace)
    out = []
    for b, a in enumerate(acc):
        count = a[jk.COUNT]
        values = (_number(sqrt(a[jk.SUM_SQ] / count)) if count else None,
                  _number(a[jk.ERR_MAX]) if a[jk.ERR_MAX] > -math.inf else None,
                  float(a[jk.INPUT_PEAK]),
                  [float(v) for v in a[jk.GAINS_FINAL:jk.GAINS_FINAL + 3]]
                  if ip[b, jk.LAW] == jk.LAW_MRAC else None)
        out.append((dict(zip(MRAC_KEYS, values, strict=True)), bool(a[jk.FINITE] == 0.0),
                    trace_x[b] if trace else None, trace_u[b] if trace else None))
    return out

