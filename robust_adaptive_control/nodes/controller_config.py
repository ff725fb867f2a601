"""
The controller node's parameters: the table as plain data and what its values build.

:data:`TABLE` (docs/controller.md has the rules), the gains of each law
(:func:`law_gains`), the law itself (:func:`build_law`), the late-state thresholds
(:func:`timing_settings`) and :func:`build_setup`, which checks every group at once. The node
binds the table to rclpy descriptors and hands accepted values to its law.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
from typing import Any
from typing import NamedTuple

from robust_adaptive_control.control.base import ControlLaw
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.failover import DetectorSettings
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.control.pd import PdJointGains
from robust_adaptive_control.control.registry import implied_model
from robust_adaptive_control.control.registry import LAWS
from robust_adaptive_control.control.registry import make_law
from robust_adaptive_control.control.timing import TimingSettings
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.nodes import scheduling
from robust_adaptive_control.nodes.arm_params import arm_from_parameters
from robust_adaptive_control.nodes.arm_params import arm_rows
from robust_adaptive_control.planning.reference_stream import ARM_REFERENCE_NAMES
from robust_adaptive_control.planning.reference_stream import JOINT_REFERENCE_NAMES
from robust_adaptive_control.settings import ParamSpec

NODE_NAME = 'controller'
CARTESIAN_LAWS = ('cartesian', 'failover')
"""The laws with the Cartesian gains (``failover`` also reads the applied efforts)."""
REFERENCE_NAMES = {'arm': ARM_REFERENCE_NAMES, 'joint': JOINT_REFERENCE_NAMES}
_NOMINAL = nominal_arm('default')


TABLE = [
    ParamSpec('law', 'cartesian', 'control law: cartesian | mrac | pd | failover (the Cartesian '
              'law that switches to the underactuated case when an actuator fails; arm, 3 '
              'links)', read_only=True, constraints=f'one of {", ".join(LAWS)}'),
    ParamSpec('model', '', 'plant model: arm | joint; empty: arm for cartesian, joint for mrac '
              '(pd needs it)', read_only=True, constraints="'', arm or joint"),
    ParamSpec('dt', 0.001, 'control period (s): Euler step of the estimates', read_only=True,
              range=(1e-6, 1.0)),
    ParamSpec('state_timeout', 0.5, 'wall time after the last joint_states message after which '
              'the state is stale and zero effort is published (s)', range=(0.001, 3600.0)),
    ParamSpec('reference_timeout', 1.0, 'wall time a state may wait for a covering reference '
              'before the nearest reference point is held (s)', range=(0.0, 3600.0)),
    ParamSpec('eps_d', 0.01, 'arm laws: singularity threshold on |det(Dhat_a Dhat_a^T)| (SI '
              'units of D_a D_a^T), > 0', range=(0.0, 1e6)),
    ParamSpec('singular_torque_limit', 10.0, 'arm laws: torque clip while the singularity '
              'guard is on (N m), > 0', range=(0.0, 1e6)),
    ParamSpec('arm.torque_limit', [50.0, 50.0], 'arm: saturation |tau| <= limit per actuated '
              'joint, in joint order (N m)', constraints='one value > 0 per actuated joint'),
    *arm_rows(_NOMINAL, 'arm: ', 'joint names expected in joint_states, in joint order (any '
              'order is accepted on the topic)', nominal=True),
    ParamSpec('joint.joint_name', 'joint1', 'joint: the joint name expected in joint_states',
              read_only=True),
    ParamSpec('joint.torque_limit', [10.0], 'joint: saturation |u| <= limit (N m)',
              constraints='one value > 0'),
    ParamSpec('cartesian.lambda', [10.0, 10.0], 'arm laws: Lambda = diag, filtered-error '
              'bandwidth per axis x, y (1/s)', constraints='2 values > 0'),
    ParamSpec('cartesian.k', [10.0, 10.0], 'arm laws: K = diag, error-dynamics gain per axis '
              'x, y (1/s)', constraints='2 values > 0'),
    ParamSpec('cartesian.gamma', [2.0] * 5, 'cartesian: Gamma = diag, adaptation gains of the 5 '
              'bound estimates (-)', constraints='5 values > 0 with dt * gamma * sigma < 1'),
    ParamSpec('cartesian.sigma', 0.05, 'cartesian: sigma-modification of the estimates (-), > 0',
              range=(0.0, 1e6)),
    ParamSpec('cartesian.eps', 0.05, 'cartesian: chattering constant of chatter(|a|) = |a| + '
              'eps (m/s^2), > 0', range=(0.0, 1e6)),
    ParamSpec('cartesian.robust', True, 'cartesian: false turns the robust term off (dv = 0, '
              'theta_hat frozen)'),
    ParamSpec('cartesian.theta_hat0', [0.0] * 5, 'cartesian: initial bound estimates '
              'theta_hat(0), restored by ~/reset_adaptation (units making phi_i theta_i an '
              'acceleration, m/s^2)', read_only=True, constraints='5 values >= 0'),
    ParamSpec('mrac.a0', 50.0, 'joint laws: reference-model stiffness a0 (1/s^2), > 0',
              range=(0.0, 1e6)),
    ParamSpec('mrac.a1', 30.0, 'joint laws: reference-model damping a1 (1/s), > 0',
              range=(0.0, 1e6)),
    ParamSpec('mrac.b', 150.0, 'joint laws: reference-model input gain b (1/s^2), > 0',
              range=(0.0, 1e6)),
    ParamSpec('mrac.q', [40.0, 40.0], 'mrac: diagonal (q11, q22) of the Lyapunov weight Q (-)',
              constraints='2 values > 0'),
    ParamSpec('mrac.gamma', [1.5, 1.5, 1.5], 'mrac: adaptation gains gamma0, gamma1, gamma2 (-)',
              constraints='3 values > 0'),
    ParamSpec('mrac.f_max', 3.0, 'mrac: robust-term amplitude F_max (N m), >= 0 and at '
              'most joint.torque_limit',
              range=(0.0, 1e6)),
    ParamSpec('mrac.phi', 0.3, 'mrac: boundary layer Phi of sat(ehat / Phi) (rad/s), >= 0; 0 '
              'means sgn', range=(0.0, 1e6)),
    ParamSpec('mrac.k0', [0.0, 0.0, 0.0], 'mrac: initial gains k(0) = (k0, k1, k2) (N m/rad, '
              'N m/rad, N m s/rad), restored by ~/reset_adaptation', read_only=True,
              constraints='3 finite values'),
    ParamSpec('mrac.adaptation', True, 'mrac: false holds the gains k at their values'),
    ParamSpec('mrac.robust', True, 'mrac: false turns the robust term off (v = 0)'),
    ParamSpec('failover.detect_from_effort', True, 'failover: declare an actuator failed from '
              'the mismatch between the command and the effort joint_states reports for that '
              'step; false: only from the simulator status', read_only=True),
    ParamSpec('failover.use_status', True, 'failover: take the failed_joints of the simulator '
              'status (topic simulator/status) as a notification, switch before the next '
              'command', read_only=True),
    ParamSpec('failover.detector.threshold', 0.02, 'failover: absolute part of the mismatch '
              'threshold |c - a| > threshold + relative |c| (N m), >= 0', read_only=True,
              range=(0.0, 1e6)),
    ParamSpec('failover.detector.relative', 0.05, 'failover: relative part of the mismatch '
              'threshold (-), in [0, 1)', read_only=True, range=(0.0, 1.0)),
    ParamSpec('failover.detector.min_effort', 0.05, 'failover: smallest |command| whose '
              'sample counts (N m), >= 0; a joint asked for less cannot show a failure',
              read_only=True, range=(0.0, 1e6)),
    ParamSpec('failover.detector.confirm_steps', 3, 'failover: consecutive mismatching steps '
              'that declare a failure (-)', read_only=True, range=(1, 1000)),
    ParamSpec('failover.detector.history', 50, 'failover: recent commands the applied effort '
              'is matched against (the other joints tell which one a late plant applied) (-)',
              read_only=True, range=(1, 1000)),
    ParamSpec('failover.policy', 'stop', "failover: 'stop' or 'shrink': brake (damp the joints "
              'to rest) when the reference point at the switch is outside the nonsingular '
              "region of the new split; 'continue': never brake", read_only=True,
              constraints='one of stop, shrink, continue'),
    ParamSpec('failover.brake_gain', 0.1, 'failover: joint damping while braking, tau = '
              "-brake_gain q' (N m s/rad), > 0", range=(0.0, 1e6)),
    ParamSpec('late.age', 0.003, 'realtime: a state older than this (beyond the fastest recent '
              'delivery) is late: answered with the adaptation frozen for that step (s)',
              range=(1e-6, 10.0)),
    ParamSpec('late.missed', 3, 'a state after this many missed steps is late (-)',
              range=(1, 1000000)),
    ParamSpec('late.stale_age', 0.02, 'realtime: a state read after missed steps and older than '
              'this is stale and never answered (s), >= late.age', range=(1e-6, 10.0)),
    ParamSpec('late.stall_gap', 0.05, 'a gap of this much simulation time since the last '
              'answered state is a stall: the answer rejoins the reference from the present '
              'state (s), > 2 dt', range=(1e-6, 3600.0)),
    ParamSpec('late.rejoin_time', 1.5, 'after a stall: blend from the present state back to '
              'the planned reference over this long, adaptation frozen and torque rate '
              'limited meanwhile (s)', range=(1e-3, 60.0)),
    ParamSpec('late.rejoin_plan', True, 'after a stall, shape the blend of the arm whose last '
              'joint is passive for its free link (a search of 4-15 ms once per stall, '
              'compiled or loaded from the cache when a realtime controller of such an arm '
              'starts); false: the plain quintic blend', read_only=True),
    ParamSpec('late.torque_rate', 200.0, 'torque rate limit while rejoining (N m/s), starting '
              'from zero torque at the resume', range=(1e-3, 1e9)),
    ParamSpec('late.wall_clock', True, 'judge state ages against the wall clock while the '
              'simulation clock runs at wall speed (realtime simulator); false for a lockstep '
              'simulator, whose states are never late (a loaded machine can slow lockstep to '
              'about wall speed, and an age rule would then make the run depend on the load)'),
    ParamSpec('realtime_priority', 0, 'SCHED_FIFO priority of every thread of the process, '
              '1 .. 99 (needs root or an rtprio limit; refused: a warning, normal priority); 0 '
              'keeps the normal scheduler. The demo uses one less than the simulator',
              read_only=True, range=(0, 99)),
    ParamSpec('cpu_affinity', '', "CPUs of every thread of the process, e.g. '1' or '0,1'; '' "
              'keeps the CPU set', read_only=True,
              constraints='comma-separated CPU numbers this process may use, or empty'),
    ParamSpec('pd.kp', 5.0, 'joint pd: proportional gain k_p (N m/rad), >= 0', range=(0.0, 1e6)),
    ParamSpec('pd.kd', 0.6, 'joint pd: derivative gain k_d (N m s/rad), >= 0', range=(0.0, 1e6)),
]


def _tuple(values: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def law_gains(law: str, model: str, p: Mapping[str, Any]) -> dict[str, Any]:
    """
    Gains mapping of the core law from parameter values (names as declared).

    :param law: ``cartesian``, ``mrac`` or ``pd``.
    :param model: ``arm`` or ``joint``.
    :param p: parameter values by name.
    :return: keyword fields of :class:`CartesianGains`, :class:`PdArmGains`,
        :class:`MracGains` or :class:`PdJointGains`.
    """
    if model == 'arm':
        gains = {'lam': _tuple(p['cartesian.lambda']), 'k': _tuple(p['cartesian.k']),
                 'torque_limit': _tuple(p['arm.torque_limit']), 'eps_d': p['eps_d'],
                 'singular_torque_limit': p['singular_torque_limit']}
        if law in CARTESIAN_LAWS:
            gains.update(gamma=_tuple(p['cartesian.gamma']), sigma=p['cartesian.sigma'],
                         eps=p['cartesian.eps'], robust=p['cartesian.robust'])
        return gains
    limit = _tuple(p['joint.torque_limit'])
    if len(limit) != 1:
        raise ValueError(f'joint.torque_limit needs one value, for the one joint (got '
                         f'{len(limit)})')
    common = {'a0': p['mrac.a0'], 'a1': p['mrac.a1'], 'b': p['mrac.b'], 'torque_limit': limit[0]}
    if law == 'pd':
        return {**common, 'kp': p['pd.kp'], 'kd': p['pd.kd']}
    q = _tuple(p['mrac.q'])
    if len(q) != 2:
        raise ValueError(f'mrac.q needs the two diagonal values (q11, q22) (got {len(q)})')
    return {**common, 'q': (q[0], 0.0, q[1]), 'gamma': _tuple(p['mrac.gamma']),
            'f_max': p['mrac.f_max'], 'phi': p['mrac.phi'], 'adaptation': p['mrac.adaptation'],
            'robust': p['mrac.robust']}


def check_all_gains(p: Mapping[str, Any]) -> None:
    """
    Validate every gain group, the inactive laws' too, with the core dataclasses.

    :raises ValueError: with the core's sentence for the first invalid value.
    """
    CartesianGains(**law_gains('cartesian', 'arm', p))
    MracGains(**law_gains('mrac', 'joint', p))
    PdJointGains(**law_gains('pd', 'joint', p))


def nominal_from(p: Mapping[str, Any]) -> PlanarArmParams:
    """Build the controller's nominal arm from the ``arm.*`` parameters (the core validates)."""
    return arm_from_parameters(p)


def resolve_model(law: str, model: str) -> str:
    """
    Return the model a law runs on: ``model`` when given, else the one the law implies.

    :raises ValueError: for ``pd`` without a model.
    """
    if law not in LAWS:
        raise ValueError(f'the controller node runs the laws {", ".join(LAWS)} (got {law!r})')
    if model:
        return model
    implied = implied_model(law)
    if implied is None:
        raise ValueError(f'the law {law!r} needs the model: set -p model:=arm or -p model:=joint')
    return implied


def build_law(p: Mapping[str, Any]) -> ControlLaw:
    """
    Build the core law of the parameter values (``law``, ``model``, ``dt``, gains, nominal arm).

    :raises ValueError: with the core's sentence when a value or a combination is invalid.
    """
    law = p['law']
    model = resolve_model(law, p['model'])
    config: dict[str, Any] = {'dt': p['dt'], 'gains': law_gains(law, model, p)}
    if model == 'arm':
        config['nominal'] = nominal_from(p)
        if len(p['arm.joint_names']) != config['nominal'].n:
            raise ValueError(f'arm.joint_names has {len(p["arm.joint_names"])} names for '
                             f'{config["nominal"].n} links')
    if law in CARTESIAN_LAWS:
        config['estimates'] = _tuple(p['cartesian.theta_hat0'])
    if law == 'failover':
        config.update(
            detector=DetectorSettings(
                threshold=p['failover.detector.threshold'],
                relative=p['failover.detector.relative'],
                min_effort=p['failover.detector.min_effort'],
                confirm_steps=p['failover.detector.confirm_steps'],
                history=p['failover.detector.history']),
            detect_from_effort=p['failover.detect_from_effort'], policy=p['failover.policy'],
            brake_gain=p['failover.brake_gain'])
    elif law == 'mrac':
        config['estimates'] = _tuple(p['mrac.k0'])
    return make_law(law, model, **config)


class ControllerSetup(NamedTuple):
    """
    What the parameter values build: a fresh law and the mapping its gains come from.

    :param law: a new law built from the values (the node keeps its first one and only
        hands later gains to it, so the estimates never jump).
    :param model: ``arm`` or ``joint`` (resolved, see :func:`resolve_model`).
    :param gains: gains mapping for ``law.set_gains``.
    """

    law: ControlLaw
    model: str
    gains: dict[str, Any]
    timing: TimingSettings
    cpus: tuple[int, ...] = ()


def build_setup(p: Mapping[str, Any]) -> ControllerSetup:
    """
    Validate every gain group (inactive laws' too) and build the law of the values.

    :raises ValueError: with the core's sentence for the first invalid value.
    """
    check_all_gains(p)
    model = resolve_model(p['law'], p['model'])
    return ControllerSetup(build_law(p), model, law_gains(p['law'], model, p),
                           timing_settings(p), scheduling.parse_cpus(p['cpu_affinity']))


def timing_settings(p: Mapping[str, Any]) -> TimingSettings:
    """Build the late-state thresholds of the ``late.*`` parameters (the core validates)."""
    return TimingSettings(dt=p['dt'], late_age=p['late.age'], late_missed=p['late.missed'],
                          stale_age=p['late.stale_age'], stall_gap=p['late.stall_gap'],
                          rejoin_time=p['late.rejoin_time'],
                          rejoin_plan=bool(p['late.rejoin_plan']),
                          torque_rate=p['late.torque_rate'], wall_clock=bool(p['late.wall_clock']))
