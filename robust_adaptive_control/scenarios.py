"""
Headless closed-loop scenarios of docs/theory.md section 3.1, as data, and their runner.

Each :class:`Scenario` fixes the model, the law, the real and nominal data, the gains, the
reference, the duration and the disturbance. :func:`run_scenario` closes the loop of
:mod:`.dynamics.plant` (RK4, held command and disturbance) around a law from
:func:`.control.registry.make_law` at the fixed step dt, in the order of theory 3 (sample the state
at t_k, compute the command, update the estimates, step the plant), into preallocated arrays.

A scenario with a :class:`JointFailure` runs the :class:`.FailoverLaw` on a fully
actuated arm: the plant's actuator fails at the given step, the law is notified at once or
detects it from the applied efforts, and the reference follows the planner's decision for the
remaining path from the switch on. Its log adds the failure and switch events.
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field
from dataclasses import replace
from math import pi
from typing import Any

import numpy as np
from numpy.typing import NDArray
from robust_adaptive_control.control.base import ControlLaw
from robust_adaptive_control.control.base import Reference
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.failover import FailoverLaw
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.control.registry import make_law
from robust_adaptive_control.dynamics.disturbance import PiecewiseConstantDisturbance
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams
from robust_adaptive_control.planning.circle import circle_reference
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.kinematics import forward_kinematics_batch
from robust_adaptive_control.planning.kinematics import initial_configuration
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams

Array = NDArray[np.float64]

ARM_DURATION = 5.0  # s, theory 4.1
JOINT_DURATION = 150.0  # s, theory 4.2
ARM_D_MAX = 0.1  # N m, theory 4.1 robustness runs
JOINT_D_MAX = 0.2  # N m, theory 4.2 robustness runs
INITIAL_OFFSET = (0.05, -0.05)  # m, initial tip error of theory 1.6
MISMATCH_PATTERNS = ('alt', 'reverse', 'all_up', 'all_down', 'passive')
FAILURE_TIME = 2.5  # s: mid-circle
FAILURE_TORQUE_LIMIT = 10.0  # N m per actuated joint in the failure scenarios
BRAKE_DURATION = 10.0  # s: the joint-2 failure run, long enough to watch the arm come to rest


@dataclass(frozen=True)
class JointFailure:
    """
    An actuator failure during a run.

    :param joint: the joint whose actuator (and brake) fails, 0-based.
    :param time: failure time (s); the plant applies no torque to the joint from the step at
        this time on.
    :param notified: True: the simulator tells the controller at once (switch at the same
        step); False: the law detects it from the applied efforts.
    :param policy: what the planner does if the remaining path is unsafe for the new split:
        ``'stop'``, ``'shrink'`` or ``'continue'``.
    :param notify_delay: with ``notified``: the notification reaches the law this many steps
        after the failure step (a status that arrives after the failure's state over DDS).
    """

    joint: int
    time: float
    notified: bool = False
    policy: str = 'stop'
    notify_delay: int = 0


@dataclass(frozen=True)
class Scenario:
    """
    One headless closed-loop run.

    :param name: stable scenario name (theory 3.1).
    :param model: ``'arm'`` or ``'joint'``.
    :param law: ``'cartesian'``, ``'mrac'`` or ``'pd'`` (see :func:`.make_law`).
    :param real: the plant's data (:class:`PlanarArmParams` or :class:`SpaceJointParams`).
    :param nominal: the arm law's nominal data (None for the joint).
    :param gains: the law's gains object, or None for its defaults.
    :param reference: :class:`CircleParams` (arm) or :class:`SineParams` (joint).
    :param duration: simulated time (s).
    :param d_max: disturbance bound per joint (N m); 0 for none.
    :param seed: disturbance seed.
    :param dt: control and integration step (s).
    :param q3_0: initial passive angle of the arm (rad), theory 1.6.
    :param initial_offset: initial tip offset from p_d(0) (m), theory 1.6.
    :param description: one line for listings.
    :param failure: an actuator failure (law ``'failover'``), or None.
    :param joint_initial: initial angle and rate of the joint (rad, rad/s); the reference
        model starts at rest at 0, so a non-zero value is an initial tracking error.
    """

    name: str
    model: str
    law: str
    real: PlanarArmParams | SpaceJointParams
    nominal: PlanarArmParams | None
    gains: Any
    reference: CircleParams | SineParams
    duration: float
    d_max: float = 0.0
    seed: int = 0
    dt: float = 1e-3
    q3_0: float = pi / 2.0
    initial_offset: tuple[float, float] = INITIAL_OFFSET
    description: str = ''
    failure: JointFailure | None = None
    joint_initial: tuple[float, float] = (0.0, 0.0)


@dataclass
class RunLog:
    """
    Arrays recorded by :func:`run_scenario`, one row per control step k (t_k = k dt).

    :param scenario: the scenario that was run (duration as run).
    :param t: sample times (s), shape (N,).
    :param q: joint angles (rad), shape (N, n).
    :param qd: joint rates (rad/s), shape (N, n).
    :param command: torques after saturation (N m), shape (N, n_commands).
    :param applied: efforts the plant applied per joint (N m, disturbance excluded), (N, n).
    :param signals: the law's signals by name, each shape (N,).
    :param p: real tip position (m), shape (N, 2) (arm), None for the joint.
    :param p_d: desired tip position (m), shape (N, 2) (arm), None for the joint.
    :param active: indices of the actuated joints (command columns).
    :param passive: indices of the passive joints.
    :param estimates: the law's estimates after the last update (a State object or None).
    :param events: failure scenarios: ``failure_time``, ``failed_joint``, ``switch_time``,
        ``detection_source``, ``detection_latency_steps``, ``decision_action``,
        ``decision_ok``, ``decision_reason`` (plain values; empty for the other runs).
    """

    scenario: Scenario
    t: Array
    q: Array
    qd: Array
    command: Array
    applied: Array
    signals: dict[str, Array]
    p: Array | None
    p_d: Array | None
    active: tuple[int, ...]
    passive: tuple[int, ...]
    estimates: Any = field(default=None)
    events: dict[str, Any] = field(default_factory=dict)

    @property
    def model(self) -> str:
        """``'arm'`` or ``'joint'``."""
        return self.scenario.model


def _arm(name: str, description: str, law: str = 'cartesian', pattern: str = 'default',
         gains: Any = None, d_max: float = 0.0, passive: tuple[bool, ...] | None = None
         ) -> Scenario:
    real = default_arm()
    nominal = nominal_arm(pattern, real)
    if passive is not None:
        real, nominal = real.with_passive(passive), nominal.with_passive(passive)
    return Scenario(name=name, model='arm', law=law, real=real, nominal=nominal, gains=gains,
                    reference=CircleParams(), duration=ARM_DURATION, d_max=d_max,
                    description=description)


def _joint(name: str, description: str, law: str = 'mrac', gains: Any = None,
           scale: tuple[float, float] = (1.0, 1.0), d_max: float = 0.0,
           reference: SineParams | None = None) -> Scenario:
    real = SpaceJointParams().scaled(*scale)
    return Scenario(name=name, model='joint', law=law, real=real, nominal=None, gains=gains,
                    reference=SineParams() if reference is None else reference,
                    duration=JOINT_DURATION, d_max=d_max, description=description)


def _arm_scenarios() -> list[Scenario]:
    out = [
        _arm('arm_default', 'Cartesian law, nominal data of theory 4.1, no disturbance'),
        _arm('arm_robust_off', 'ablation: robust term off (dv = 0, theta_hat frozen)',
             gains=CartesianGains(robust=False)),
        _arm('arm_disturbance', f'disturbance d_max = {ARM_D_MAX} N m on all joints',
             d_max=ARM_D_MAX),
    ]
    for pattern in MISMATCH_PATTERNS:
        out.append(_arm(f'arm_mismatch_{pattern}', f'nominal model pattern {pattern!r}',
                        pattern=pattern))
        out.append(_arm(f'arm_mismatch_{pattern}_dist',
                        f'nominal model pattern {pattern!r} and d_max = {ARM_D_MAX} N m',
                        pattern=pattern, d_max=ARM_D_MAX))
    out.append(_arm('arm_pd', 'baseline: Cartesian PD through the nominal D_a', law='pd'))
    out.append(_arm('arm_fully_actuated',
                    'all three joints active: pseudo-inverse plus null-space damping/posture',
                    passive=(False, False, False)))
    return out + _failure_scenarios()


def _failure(name: str, description: str, failure: JointFailure,
             duration: float = ARM_DURATION) -> Scenario:
    base = _arm(name, description, law='failover',
                gains=CartesianGains(torque_limit=FAILURE_TORQUE_LIMIT),
                passive=(False, False, False))
    return replace(base, failure=failure, duration=duration)


def _failure_scenarios() -> list[Scenario]:
    return [
        _failure('arm_failure_joint3', 'fully actuated; joint 3 fails at t = 2.5 s, detected '
                 'from the efforts; underactuated law from the switch on',
                 JointFailure(2, FAILURE_TIME)),
        _failure('arm_failure_joint3_notified', 'fully actuated; joint 3 fails at t = 2.5 s, '
                 'notified by the simulator: switch at the same step',
                 JointFailure(2, FAILURE_TIME, notified=True)),
        _failure('arm_failure_joint2', 'fully actuated; joint 2 fails at t = 2.5 s: the tip '
                 'is already outside the nonsingular disc of that split, the planner refuses '
                 'any Cartesian task and the law brakes the arm to rest',
                 JointFailure(1, FAILURE_TIME, policy='stop'), duration=BRAKE_DURATION),
    ]


def _joint_scenarios() -> list[Scenario]:
    up, down = (1.3, 0.7), (0.7, 1.3)
    return [
        _joint('mrac_default', 'robust MRAC, data of theory 4.2'),
        _joint('mrac_adaptation_off', 'ablation: gains held at k(0) = 0 (u = v)',
               gains=MracGains(adaptation=False)),
        _joint('mrac_robust_off', 'ablation: robust term off (v = 0)',
               gains=MracGains(robust=False)),
        _joint('mrac_sgn', 'ablation: sgn instead of sat (Phi = 0)', gains=MracGains(phi=0.0)),
        _joint('mrac_slow_reference', 'r = sin(0.05 t) instead of sin(0.05 pi t)',
               reference=SineParams(1.0, 0.05)),
        _joint('mrac_mismatch_up', 'plant alpha0, alpha1, f_v, f_c x1.3 and beta x0.7',
               scale=up),
        _joint('mrac_mismatch_down', 'plant alpha0, alpha1, f_v, f_c x0.7 and beta x1.3',
               scale=down),
        _joint('mrac_disturbance', f'input disturbance d_max = {JOINT_D_MAX} N m',
               d_max=JOINT_D_MAX),
        _joint('mrac_mismatch_up_dist', f'pattern "up" and d_max = {JOINT_D_MAX} N m',
               scale=up, d_max=JOINT_D_MAX),
        _joint('mrac_pd', 'baseline: PD on the error to the reference model', law='pd'),
    ]


SCENARIOS: dict[str, Scenario] = {s.name: s for s in _arm_scenarios() + _joint_scenarios()}


def scenario_names() -> tuple[str, ...]:
    """All scenario names, arm first, in a stable order."""
    return tuple(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """Return the scenario called ``name`` or raise ValueError listing the valid names."""
    if name not in SCENARIOS:
        raise ValueError(f'unknown scenario {name!r}; choose one of {list(SCENARIOS)}')
    return SCENARIOS[name]


def build_reference(scenario: Scenario) -> Reference:
    """Build the reference callable of the scenario: circle (arm) or sine command (joint)."""
    params = scenario.reference
    if isinstance(params, CircleParams):
        return lambda t: circle_reference(params, t)
    return lambda t: sine_reference(params, t)


def initial_state(scenario: Scenario) -> tuple[float, ...]:
    """Return the initial joint angles (rad): IK of theory 1.6 (arm), ``joint_initial`` (joint)."""
    if scenario.model == 'joint':
        return (float(scenario.joint_initial[0]),)
    (px, py), _, _ = circle_reference(scenario.reference, 0.0)
    dx, dy = scenario.initial_offset
    return initial_configuration(scenario.real, (px + dx, py + dy), q3=scenario.q3_0, elbow=1)


def build_law(scenario: Scenario) -> ControlLaw:
    """Build the scenario's control law through :func:`.make_law`."""
    config: dict[str, Any] = {'dt': scenario.dt}
    if scenario.gains is not None:
        config['gains'] = scenario.gains
    if scenario.model == 'arm':
        config.update(nominal=scenario.nominal, real_params=scenario.real)
    if scenario.failure is not None:
        return FailoverLaw(path=scenario.reference, policy=scenario.failure.policy, **config)
    return make_law(scenario.law, scenario.model, **config)


def build_plant(scenario: Scenario) -> ArmPlant | JointPlant:
    """Build the scenario's plant at its initial state (at rest), with its disturbance."""
    if scenario.model == 'arm':
        n = scenario.real.n
        dist = (PiecewiseConstantDisturbance(n, scenario.d_max, scenario.seed)
                if scenario.d_max > 0.0 else None)
        return ArmPlant(scenario.real, initial_state(scenario), dt=scenario.dt, disturbance=dist)
    dist = (PiecewiseConstantDisturbance(1, scenario.d_max, scenario.seed)
            if scenario.d_max > 0.0 else None)
    th0, w0 = scenario.joint_initial
    return JointPlant(scenario.real, th0, w0, dt=scenario.dt, disturbance=dist)


def run_scenario(scenario_or_name: Scenario | str, duration: float | None = None) -> RunLog:
    """
    Run one scenario headless and return its log.

    :param scenario_or_name: a :class:`Scenario` or a name from :func:`scenario_names`.
    :param duration: simulated time (s); the scenario's own duration if None.
    :return: the :class:`RunLog`, N = round(duration / dt) steps (t = 0 .. (N - 1) dt).
    """
    scenario = (get_scenario(scenario_or_name) if isinstance(scenario_or_name, str)
                else scenario_or_name)
    if duration is not None:
        if not duration > 0.0:
            raise ValueError(f'duration must be positive (got {duration} s)')
        scenario = replace(scenario, duration=float(duration))
    if scenario.failure is not None:
        return _run_failure(scenario)
    law, plant, reference = build_law(scenario), build_plant(scenario), build_reference(scenario)
    steps = max(1, round(scenario.duration / scenario.dt))
    n, names = plant.n, law.signal_names
    x = np.empty((steps, 2 * n))
    command = np.empty((steps, law.n_commands))
    applied = np.empty((steps, n))
    values = np.empty((steps, len(names)))
    law_step, plant_step = law.step, plant.step
    for k in range(steps):
        state = plant.x
        result = law_step(plant.t, state[:n], state[n:], reference)
        x[k] = state
        command[k] = result.command
        values[k] = result.values
        applied[k] = plant_step(result.command)
    signals = {name: values[:, i].copy() for i, name in enumerate(names)}
    return _log(scenario, law, plant, x, command, applied, signals)


def _run_failure(scenario: Scenario) -> RunLog:
    """Run the loop of :func:`run_scenario` with the failure, the efforts and the re-planning."""
    law, plant, reference = build_law(scenario), build_plant(scenario), build_reference(scenario)
    failure = scenario.failure
    steps = max(1, round(scenario.duration / scenario.dt))
    k_fail = round(failure.time / scenario.dt)
    n, names = plant.n, law.signal_names
    x = np.empty((steps, 2 * n))
    command = np.empty((steps, law.n_commands))
    applied = np.empty((steps, n))
    values = np.empty((steps, len(names)))
    switches = 0
    for k in range(steps):
        if k == k_fail:
            plant.fail_joint(failure.joint)
        if failure.notified and k == k_fail + failure.notify_delay:
            law.report_failure(failure.joint, plant.t)
        state = plant.x
        result = law.step(plant.t, state[:n], state[n:], reference, effort=plant.applied)
        if len(law.switches) != switches:
            switches = len(law.switches)
            reference = _replanned(law, reference)
        x[k] = state
        command[k] = result.command
        values[k] = result.values
        applied[k] = plant.step(result.command)
    signals = {name: values[:, i].copy() for i, name in enumerate(names)}
    log = _log(scenario, law, plant, x, command, applied, signals)
    log.events.update(_failure_events(law, failure))
    return log


def _replanned(law: FailoverLaw, reference: Reference) -> Reference:
    """Take the decision's reference from the switch on (it equals the old one up to there)."""
    decision = law.decision
    return reference if decision is None else decision.reference


def _failure_events(law: FailoverLaw, failure: JointFailure) -> dict[str, Any]:
    events: dict[str, Any] = {'failure_time': failure.time, 'failed_joint': failure.joint,
                              'switch_time': None, 'detection_source': None,
                              'detection_latency_steps': None, 'decision_action': None,
                              'decision_ok': None, 'decision_reason': None}
    if law.switches:
        first = law.switches[0]
        events.update(switch_time=first.t, detection_source=first.detection.source,
                      detection_latency_steps=first.detection.latency_steps)
        if first.decision is not None:
            events.update(decision_action=first.decision.action,
                          decision_ok=first.decision.ok, decision_reason=first.decision.reason)
    return events


def _log(scenario: Scenario, law: ControlLaw, plant: ArmPlant | JointPlant, x: Array,
         command: Array, applied: Array, signals: dict[str, Array]) -> RunLog:
    n = plant.n
    t = np.arange(x.shape[0]) * scenario.dt
    q = x[:, :n]
    if scenario.model == 'arm':
        p = forward_kinematics_batch(scenario.real, q)
        p_d = np.column_stack([signals['p_d_x'], signals['p_d_y']])
        active, passive = scenario.real.active, scenario.real.passive_indices
    else:
        p = p_d = None
        active, passive = (0,), ()
    return RunLog(scenario=scenario, t=t, q=q.copy(), qd=x[:, n:].copy(), command=command,
                  applied=applied, signals=signals, p=p, p_d=p_d, active=active,
                  passive=passive, estimates=getattr(law, 'estimates', None))
