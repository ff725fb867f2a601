"""
The simulator node's parameters: the table as plain data and the one reader of its values.

:func:`parameter_table` and :class:`SimulatorConfig` (docs/simulator.md has the table and the
rules).

The node binds the table to rclpy descriptors (:mod:`.params`); the configuration, the plant it
builds and every check of a value live here, so a value is validated in one place.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Mapping
from collections.abc import Sequence
from dataclasses import dataclass
import math
from typing import Any

import numpy as np
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.dynamics.disturbance import PiecewiseConstantDisturbance
from robust_adaptive_control.dynamics.guard import PlantLimits
from robust_adaptive_control.dynamics.planar_arm import default_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.dynamics.plant import ArmPlant
from robust_adaptive_control.dynamics.plant import JointPlant
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams
from robust_adaptive_control.nodes import scheduling
from robust_adaptive_control.nodes.arm_params import arm_from_parameters
from robust_adaptive_control.nodes.arm_params import arm_rows
from robust_adaptive_control.nodes.arm_params import joint_names_from_parameters
from robust_adaptive_control.settings import ParamSpec

MODELS = ('arm', 'joint')
MODES = ('realtime', 'lockstep')
TIMEOUT_POLICIES = ('brake', 'zero')

# Theory 1.6 initial configuration of the default run, at full precision: IK of the tip point
# p0 = p_d(0) + (0.05, -0.05) = (0.25, -0.05) m with q3 = pi/2 and elbow +1 for the default arm
# (L = |l2 + l3 e^{i q3}| = 0.5 sqrt 2, beta = pi/4, gam = acos((|p0|^2 - l1^2 - L^2) / (2 l1 L)),
# q1 = atan2(p0_y, p0_x) - atan2(L sin gam, l1 + L cos gam), q2 = gam - beta). Equal to
# planning.kinematics.initial_configuration(default_arm(), (0.25, -0.05)); tested.
DEFAULT_ARM_Q0 = (-2.580140987918031, 2.105483561205754, 1.5707963267948966)

# Physical limits of the simulated actuators and joints (parameters arm.effort_limits, ...):
# the controller's default torque limits (config/controller.yaml), so that nothing it sends
# by default is clamped; a joint faster than the rate limit is a runaway (the circle needs
# under 2 rad/s).
DEFAULT_EFFORT_LIMIT = {'arm': 50.0, 'joint': 10.0}
DEFAULT_VELOCITY_LIMIT = 50.0

def parameter_table() -> list[ParamSpec]:
    """Return the simulator's parameter table (defaults: docs/reproduction.md)."""
    arm = default_arm()
    n = arm.n
    return [
        ParamSpec('model', 'arm',
                  'plant model: arm (planar arm with passive joints, Shin & Lee) or '
                  'joint (single space-manipulator joint with friction, '
                  'Liu et al.)', read_only=True, constraints='one of: arm, joint'),
        *arm_rows(arm, '', 'JointState names, in joint order', nominal=False, friction=True),
        ParamSpec('arm.effort_limits', [DEFAULT_EFFORT_LIMIT['arm']] * n,
                  'actuator effort limit per joint (N m), each > 0: commands are clamped to '
                  "+-limit (saturation, counted as commands_clamped); a passive joint's value "
                  'is not used', read_only=True),
        ParamSpec('arm.velocity_limits', [DEFAULT_VELOCITY_LIMIT] * n,
                  'joint-rate limit per joint (rad/s), each > 0: a faster joint is a runaway, '
                  'which stops the plant (fault, until ~/reset); initial rates must be within',
                  read_only=True),
        ParamSpec('arm.initial_positions', list(DEFAULT_ARM_Q0),
                  'initial joint angles q(0) (rad), one per joint, each within +-2 pi; '
                  'default: the start of the paper run, docs/reproduction.md (applied at start '
                  'and at each ~/reset)'),
        ParamSpec('arm.initial_velocities', [0.0] * n,
                  "initial joint rates q'(0) (rad/s), one per joint, within arm.velocity_limits "
                  '(applied at start and at each ~/reset)'),
        ParamSpec('joint.alpha0', 0.5, 'elastic coefficient per unit inertia (1/s^2), in [0, 1e6]',
                  read_only=True),
        ParamSpec('joint.alpha1', 0.7, 'viscous coefficient per unit inertia (1/s), in [0, 1e4]',
                  read_only=True),
        ParamSpec('joint.beta', 70.0, 'input gain, 1/inertia (1/(kg m^2)), in [1e-6, 1e6]; the '
                  'fastest mode (alpha1 + beta f_v) times the step at most 1',
                  read_only=True),
        ParamSpec('joint.f_v', 1.6, 'viscous friction f_v (N m s/rad), in [0, 1e4]',
                  read_only=True),
        ParamSpec('joint.f_c', 0.5, 'Coulomb friction f_c (N m), in [0, 1e4]', read_only=True),
        ParamSpec('joint.joint_name', 'joint1', 'JointState name of the joint',
                  read_only=True),
        ParamSpec('joint.effort_limit', DEFAULT_EFFORT_LIMIT['joint'],
                  'actuator effort limit (N m), > 0: commands are clamped to +-limit',
                  read_only=True, range=(1e-6, 1e6)),
        ParamSpec('joint.velocity_limit', DEFAULT_VELOCITY_LIMIT,
                  'joint-rate limit (rad/s), > 0: beyond it the state is a runaway (fault)',
                  read_only=True, range=(1e-6, 1e6)),
        ParamSpec('joint.initial_position', 0.0,
                  'initial joint angle (rad), within +-2 pi (applied at start and at each '
                  '~/reset)'),
        ParamSpec('joint.initial_velocity', 0.0,
                  'initial joint rate (rad/s), within joint.velocity_limit (applied at start '
                  'and at each ~/reset)'),
        ParamSpec('rate', 1000.0, 'simulation rate (Hz); the step is dt = 1 / rate',
                  read_only=True, range=(1.0, 10000.0)),
        ParamSpec('mode', 'realtime',
                  'realtime: step at wall-clock deadlines with the latest command; lockstep: '
                  'one step per received command (deterministic)', read_only=True,
                  constraints='one of: realtime, lockstep'),
        ParamSpec('disturbance.enabled', False,
                  'add the piecewise-constant random joint disturbance of the paper runs '
                  '(applied at start and at each ~/reset)'),
        ParamSpec('disturbance.d_max', 0.1,
                  'disturbance bound per joint (N m); the paper runs use 0.1 for the arm, 0.2 '
                  'the joint (applied at start and at each ~/reset)', range=(0.0, 1000.0)),
        ParamSpec('disturbance.seed', 0,
                  'seed of numpy.random.default_rng for the disturbance (applied at start and '
                  'at each ~/reset)', range=(0, 2 ** 31 - 1)),
        ParamSpec('command_timeout', 0.02,
                  'realtime: a command is applied for at most round(command_timeout * rate) '
                  'steps after the state it answers, then timeout_policy acts until the next '
                  'valid one (s)', range=(0.001, 3600.0)),
        ParamSpec('timeout_policy', 'brake',
                  'realtime, after command_timeout without a valid command: brake (a damping '
                  "torque -timeout_brake_gain q' on every working actuated joint, which holds "
                  'the arm near where it is) or zero (no torque: the arm coasts)',
                  constraints='one of: brake, zero'),
        ParamSpec('timeout_brake_gain', 2.0,
                  'damping of the timeout brake (N m s/rad), > 0', range=(1e-6, 1000.0)),
        ParamSpec('busy_wait', 0.001,
                  'realtime: the last part of each period (s) is spent polling instead of '
                  'sleeping while joint_states has a subscriber; sleeping wakes up to 1-2 ms '
                  'late on a virtual machine, so the default polls the whole 1 ms period (one '
                  'busy core); 0 always sleeps', range=(0.0, 1.0)),
        ParamSpec('realtime_priority', 0,
                  'realtime: SCHED_FIFO priority of every thread of the process (the '
                  'middleware threads too), 1 .. 99 (needs root or an rtprio limit; refused: a '
                  'warning and normal priority); 0 keeps the normal scheduler. Use with '
                  'busy_wait 0: the loop then sleeps until each deadline and wakes within some '
                  '0.1 ms, while the kernel throttles a real-time task that keeps a CPU busy',
                  read_only=True, range=(0, 99)),
        ParamSpec('cpu_affinity', '',
                  "realtime: CPUs for every thread of the process, e.g. '1' or '0,1'; '' keeps "
                  'the CPU set', read_only=True,
                  constraints='comma-separated CPU numbers this process may use, or empty'),
        ParamSpec('lockstep.republish_period', 0.1,
                  'lockstep: re-publish the current state after this long without a step (s, '
                  'wall time)', read_only=True, range=(0.01, 10.0)),
        ParamSpec('publish_clock', True, 'publish the simulation time on /clock',
                  read_only=True),
        ParamSpec('clock_period', 0.0,
                  'simulation time between two /clock messages (s): /clock goes out with the '
                  'states whose step is a multiple of round(clock_period * rate); 0 (or less '
                  'than a step) publishes it with every state', read_only=True,
                  range=(0.0, 3600.0)),
        ParamSpec('wait_for_subscribers', 0,
                  'start (publish state 0, start the realtime schedule) only once joint_states '
                  'has at least this many matched subscriptions, then after '
                  'subscriber_settle_time, so that no listener misses the first states; 0 '
                  'starts at once', read_only=True, range=(0, 1000)),
        ParamSpec('subscriber_settle_time', 1.0,
                  'wall time between the wait_for_subscribers condition being met and the '
                  'start (s): lets every listener finish matching its other topics (the first '
                  'messages after a match can be lost)', read_only=True, range=(0.0, 60.0)),
        ParamSpec('failure.joint', '',
                  'arm: name of the joint whose actuator (and brake) fails at failure.time; '
                  'from that step on it gets no torque whatever is commanded and swings freely; '
                  "'' schedules no failure; re-armed at each ~/reset (which restores every "
                  'actuator)', constraints="'' or a joint of arm.joint_names that has an "
                  'actuator'),
        ParamSpec('failure.time', 0.0,
                  'simulation time of the scheduled failure (s): the actuator fails before the '
                  'step from state round(failure.time * rate); a time already passed when set '
                  'fails it at once (before the step from the current state)', range=(0.0, 1e6)),
        ParamSpec('stop_time', 0.0,
                  'simulation time at which the run ends (s): the state of step '
                  'round(stop_time * rate) is the last one, the simulator then only serves '
                  'its services and status (ended: true) and re-sends the final /clock every '
                  '0.1 s until it is stopped; 0 runs until stopped',
                  read_only=True, range=(0.0, 1e6)),
        ParamSpec('publish_end_effector', True,
                  'publish the tip position on end_effector (arm only)', read_only=True),
        ParamSpec('frame_id', 'base_link', 'frame of the end_effector point (the arm base)',
                  read_only=True),
    ]


def _choice(values: Mapping[str, Any], name: str, choices: Sequence[str]) -> str:
    value = values[name]
    if value not in choices:
        raise ValueError(f'{name} must be one of {", ".join(choices)} (got {value!r})')
    return value


def _names(names: Sequence[str], n: int, what: str) -> tuple[str, ...]:
    out = tuple(names)
    if len(out) != n:
        raise ValueError(f'{what} has {len(out)} names but the model has {n} joints')
    if any(not name for name in out) or len(set(out)) != n:
        raise ValueError(f'{what} must be non-empty and unique (got {list(out)})')
    return out


@dataclass(frozen=True)
class SimulatorConfig:
    """
    Validated simulator configuration (built from the parameters; see :func:`parameter_table`).

    :param model: ``'arm'`` or ``'joint'``.
    :param physics: real plant data.
    :param joint_names: JointState names, one per joint.
    :param rate: steps per second (Hz).
    :param mode: ``'realtime'`` or ``'lockstep'``.
    :param initial_positions: q(0) (rad), one per joint.
    :param initial_velocities: q'(0) (rad/s), one per joint.
    :param d_max: disturbance bound (N m) when enabled, else None.
    :param seed: disturbance seed.
    :param command_timeout: realtime hold limit of a command (s).
    :param busy_wait: polled part of each realtime period (s).
    :param realtime_priority: SCHED_FIFO priority of the realtime loop, 0 for none.
    :param republish_period: lockstep re-publish period (s).
    :param publish_clock: publish /clock.
    :param publish_end_effector: publish end_effector (arm only).
    :param frame_id: frame of the end_effector point.
    """

    model: str
    physics: PlanarArmParams | SpaceJointParams
    joint_names: tuple[str, ...]
    rate: float
    mode: str
    initial_positions: tuple[float, ...]
    initial_velocities: tuple[float, ...]
    d_max: float | None
    seed: int
    command_timeout: float
    busy_wait: float
    realtime_priority: int
    republish_period: float
    publish_clock: bool
    publish_end_effector: bool
    frame_id: str
    clock_period: float = 0.0
    wait_for_subscribers: int = 0
    settle_time: float = 1.0
    failure_joint: int | None = None
    failure_time: float = 0.0
    timeout_policy: str = 'brake'
    stop_time: float = 0.0
    brake_gain: float = 2.0
    cpus: tuple[int, ...] = ()
    limits: PlantLimits | None = None

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> SimulatorConfig:
        """
        Build and check the configuration, plant included, from parameter values.

        :param values: name -> value for every row of :func:`parameter_table`.
        :raises ValueError: with the sentence of the first problem found.
        """
        model = _choice(values, 'model', MODELS)
        rate = float(values['rate'])
        if not math.isfinite(rate) or rate <= 0.0:
            raise ValueError(f'rate must be a positive number of steps per second (got {rate})')
        _check_finite_initial(values)
        if model == 'arm':
            physics, names, q0, qd0 = _arm_parts(values)
            limits = PlantLimits.of(physics.n, values['arm.effort_limits'],
                                    values['arm.velocity_limits'], 'arm.')
        else:
            physics, names, q0, qd0 = _joint_parts(values)
            limits = PlantLimits.of(1, values['joint.effort_limit'],
                                    values['joint.velocity_limit'], 'joint.')
        config = cls(
            model=model, physics=physics, joint_names=names, rate=rate,
            mode=_choice(values, 'mode', MODES), initial_positions=q0, initial_velocities=qd0,
            d_max=float(values['disturbance.d_max']) if values['disturbance.enabled'] else None,
            seed=int(values['disturbance.seed']),
            command_timeout=float(values['command_timeout']),
            busy_wait=float(values['busy_wait']),
            realtime_priority=int(values['realtime_priority']),
            republish_period=float(values['lockstep.republish_period']),
            publish_clock=bool(values['publish_clock']),
            publish_end_effector=bool(values['publish_end_effector']) and model == 'arm',
            frame_id=str(values['frame_id']),
            clock_period=float(values['clock_period']),
            wait_for_subscribers=int(values['wait_for_subscribers']),
            settle_time=float(values['subscriber_settle_time']),
            failure_joint=_failure_joint(values, physics, names),
            failure_time=float(values['failure.time']),
            timeout_policy=_choice(values, 'timeout_policy', TIMEOUT_POLICIES),
            stop_time=float(values['stop_time']),
            brake_gain=float(values['timeout_brake_gain']),
            cpus=scheduling.parse_cpus(values['cpu_affinity']), limits=limits)
        config.make_plant()  # checks the shapes first
        limits.check_initial(q0, qd0, names)
        return config

    @property
    def dt(self) -> float:
        """Step (s)."""
        return 1.0 / self.rate

    @property
    def clock_steps(self) -> int:
        """Steps between two /clock messages (at least 1)."""
        return max(1, round(self.clock_period * self.rate))

    @property
    def failure_step(self) -> int | None:
        """Step k before whose step the scheduled failure happens (None: none scheduled)."""
        return None if self.failure_joint is None else round(self.failure_time * self.rate)

    @property
    def stop_step(self) -> int | None:
        """The last step of the run (``stop_time``), None to run until stopped."""
        return round(self.stop_time * self.rate) if self.stop_time > 0.0 else None

    @property
    def hold_steps(self) -> int:
        """Steps a realtime command is applied for before it times out (at least 1)."""
        return max(1, round(self.command_timeout * self.rate))

    def make_plant(self) -> ArmPlant | JointPlant:
        """Build the plant at its initial state; raises ``ValueError`` like the plant does."""
        n = len(self.joint_names)
        disturbance = (None if self.d_max is None
                       else PiecewiseConstantDisturbance(n, self.d_max, self.seed))
        if isinstance(self.physics, PlanarArmParams):
            return ArmPlant(self.physics, self.initial_positions, self.initial_velocities,
                            dt=self.dt, disturbance=disturbance)
        return JointPlant(self.physics, self.initial_positions[0], self.initial_velocities[0],
                          dt=self.dt, disturbance=disturbance)


def _arm_parts(values: Mapping[str, Any]) -> tuple[PlanarArmParams, tuple[str, ...],
                                                   tuple[float, ...], tuple[float, ...]]:
    physics = arm_from_parameters(values, friction=True)
    return (physics, joint_names_from_parameters(values, physics.n),
            tuple(values['arm.initial_positions']), tuple(values['arm.initial_velocities']))


def _check_finite_initial(values: Mapping[str, Any]) -> None:
    """Refuse a non-finite initial value of either model (the other model's rows too)."""
    for name in ('arm.initial_positions', 'arm.initial_velocities', 'joint.initial_position',
                 'joint.initial_velocity'):
        items = values[name]
        for i, v in enumerate(items if isinstance(items, (list, tuple)) else (items,)):
            if not math.isfinite(float(v)):
                where = f'{name}[{i}]' if isinstance(items, (list, tuple)) else name
                raise ValueError(f'{where} must be a finite number (got {v})')


def _failure_joint(values: Mapping[str, Any], physics: PlanarArmParams | SpaceJointParams,
                   names: Sequence[str]) -> int | None:
    """Read ``failure.joint``: None for '', else the 0-based index of an actuated arm joint."""
    name = values['failure.joint']
    if not name:
        return None
    if not isinstance(physics, PlanarArmParams):
        raise ValueError(f'failure.joint is {name!r}, but actuator failures exist only for the '
                         "arm model; leave it ''")
    if name not in names:
        raise ValueError(f'failure.joint {name!r} is not a joint of arm.joint_names '
                         f'({", ".join(names)})')
    joint = list(names).index(name)
    if joint not in physics.active:
        raise ValueError(f'failure.joint {name!r} is passive (arm.passive_joints): it has no '
                         'actuator that could fail')
    return joint


def _joint_parts(values: Mapping[str, Any]) -> tuple[SpaceJointParams, tuple[str, ...],
                                                     tuple[float, ...], tuple[float, ...]]:
    physics = SpaceJointParams(
        alpha0=values['joint.alpha0'], alpha1=values['joint.alpha1'],
        beta=values['joint.beta'], f_v=values['joint.f_v'], f_c=values['joint.f_c'])
    return (physics, _names((values['joint.joint_name'],), 1, 'joint.joint_name'),
            (float(values['joint.initial_position']),),
            (float(values['joint.initial_velocity']),))


def tip_function(arm: PlanarArmParams) -> Callable[[Sequence[float]], tuple[float, float]]:
    """Return q (rad) -> tip position p (m): the plain-float closed form for 3 links."""
    if arm.n == 3:
        arm3 = Arm3(arm)
        return lambda q: arm3.tip(q[0], q[1], q[2])
    return lambda q: tuple(float(v) for v in planar_arm.forward_kinematics(arm, np.asarray(q)))


def command_problem(values: Sequence[float], names: Sequence[str]) -> str | None:
    """
    Check one ``effort_commands`` message against the active joints.

    :param values: the message data (N m).
    :param names: names of the joints that take a command, in order.
    :return: None when valid, else the sentence saying what is wrong.
    """
    if len(values) != len(names):
        return (f'effort_commands has {len(values)} values; expected {len(names)} (one per '
                f'active joint: {", ".join(names)})')
    for i, v in enumerate(values):
        if not math.isfinite(v):
            return (f'effort_commands[{i}] ({names[i]}) is {v}; every effort must be a finite '
                    f'torque in N m')
    return None
