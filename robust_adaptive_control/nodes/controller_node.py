"""
Controller node: one control law of the core behind the team's topics, parameters and services.

Per received ``joint_states`` stamp it publishes exactly one ``effort_commands`` message, computed
from that state and the buffered ``reference`` evaluated at the state's stamp (see
docs/controller.md). The law itself lives in :mod:`robust_adaptive_control.control`; this file
only converts messages, parameters and services, and applies the safety rules:

- no ``joint_states`` for ``state_timeout`` s (wall clock) after at least one was received: a
  watchdog timer publishes zero effort while the condition lasts;
- a state with a non-finite value, a wrong length or unknown/missing joint names: answered with
  zero effort, and the field is named in a throttled error;
- a state the reference does not cover yet waits (lockstep simulators wait with it); after
  ``reference_timeout`` s (wall clock) without coverage the law runs on the nearest buffered
  reference point with zero velocity and acceleration (zero effort if no reference ever came);
- a step that the law flags singular (|det(Dhat_a Dhat_a^T)| < eps_d) is saturated by the law
  and warned about here.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable
from collections.abc import Mapping
from collections.abc import Sequence
import gc
from math import isfinite
import sys
from time import monotonic
from typing import Any
from typing import NamedTuple

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.executors import Executor
from rclpy.experimental import EventsExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.task import Future
from robust_adaptive_control.control import timing
from robust_adaptive_control.control.base import ControlLaw
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.failover import DetectorSettings
from robust_adaptive_control.control.failover import FailoverLaw
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.control.pd import PdJointGains
from robust_adaptive_control.control.registry import make_law
from robust_adaptive_control.control.timing import LatePolicy
from robust_adaptive_control.control.timing import StateTiming
from robust_adaptive_control.control.timing import TimingSettings
from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import passive_mask
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.nodes import scheduling
from robust_adaptive_control.nodes.conversions import FAILED_JOINTS_KEY
from robust_adaptive_control.nodes.conversions import fill_float64_array
from robust_adaptive_control.nodes.conversions import float64_array_message
from robust_adaptive_control.nodes.conversions import parse_failed_joints
from robust_adaptive_control.nodes.conversions import tag_command
from robust_adaptive_control.nodes.params import main as run_node
from robust_adaptive_control.nodes.params import ParamSpec
from robust_adaptive_control.nodes.params import running
from robust_adaptive_control.nodes.params import ValidatedParameters
from robust_adaptive_control.nodes.qos import NEWEST_STATE_QOS
from robust_adaptive_control.nodes.qos import REFERENCE_QOS
from robust_adaptive_control.nodes.qos import STATE_PUBLISHER_QOS
from robust_adaptive_control.nodes.qos import STATUS_QOS
from robust_adaptive_control.nodes.reference_conversions import ARM_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import JOINT_REFERENCE_NAMES
from robust_adaptive_control.nodes.reference_conversions import serialized_joint_state
from robust_adaptive_control.nodes.reference_conversions import serialized_joint_state_effort
from robust_adaptive_control.nodes.reference_conversions import serialized_trajectory_to_window
from robust_adaptive_control.planning.reference_stream import Coverage
from robust_adaptive_control.planning.reference_stream import ReferenceBuffer
from robust_adaptive_control.units import NS_PER_S
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

NODE_NAME = 'controller'
NODE_LAWS = ('cartesian', 'mrac', 'pd', 'failover')
"""Laws this node runs (``failover`` also reads the applied efforts and the simulator status)."""
LAW_MODEL = {'cartesian': 'arm', 'mrac': 'joint', 'failover': 'arm'}
CARTESIAN_LAWS = ('cartesian', 'failover')
"""Model implied by a law; ``pd`` exists for both and needs ``model`` set."""
REFERENCE_NAMES = {'arm': ARM_REFERENCE_NAMES, 'joint': JOINT_REFERENCE_NAMES}
SPIN_PERIOD = 0.5  # s, longest time in C++ between two context checks
WATCHDOG_PERIOD = 0.02  # s, steady clock: staleness and reference-timeout checks
DIAGNOSTICS_PERIOD = 1.0  # s, steady clock
THROTTLE = 1.0  # s between two log lines on one topic
LATE_LOG_PERIOD = 10.0  # s between two log lines on late or stale states (diagnostics count all)
FRESH_VERDICT = timing.TimingVerdict(timing.FRESH, 0.0, 0)
TOTAL_KEYS = ('steps', 'late', 'stale', 'old', 'stalls', 'missed', 'rejected')
PRUNE_MARGIN = 1.0  # s of reference kept behind the newest answered stamp
_NOMINAL = nominal_arm('default')


TABLE = [
    ParamSpec('law', 'cartesian', 'control law: cartesian | mrac | pd | failover (the Cartesian '
              'law that switches to the underactuated case when an actuator fails; arm, 3 '
              'links)', read_only=True, constraints='one of cartesian, mrac, pd, failover'),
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
    ParamSpec('arm.joint_names', ['joint1', 'joint2', 'joint3'], 'arm: joint names expected '
              'in joint_states, in joint order (any order is accepted on the topic)',
              read_only=True),
    ParamSpec('arm.torque_limit', [50.0, 50.0], 'arm: saturation |tau| <= limit per actuated '
              'joint, in joint order (N m)', constraints='one value > 0 per actuated joint'),
    ParamSpec('arm.link_lengths', list(_NOMINAL.lengths),
              'arm: link lengths l_i (m), in [0.001, 100]',
              read_only=True),
    ParamSpec('arm.com', list(_NOMINAL.com), 'arm: distances joint i to centre of mass of link '
              'i, lc_i (m)', read_only=True),
    ParamSpec('arm.masses', list(_NOMINAL.masses),
              'arm: nominal link masses mhat_i (kg), in [0.001, 1e5]',
              read_only=True),
    ParamSpec('arm.inertias', list(_NOMINAL.inertias), 'arm: nominal link inertias about the '
              'centre of mass Ihat_i (kg m^2), in [1e-10, 1e8]', read_only=True),
    ParamSpec('arm.passive_joints', list(_NOMINAL.passive), 'arm: passive (free-swinging, '
              'unactuated) joints: a bool mask with one value per joint, or a list of 1-based '
              'joint numbers (as the simulator reads it)', read_only=True, dynamic_typing=True),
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
    ParamSpec('late.rejoin_time', 1.25, 'after a stall: blend from the present state back to '
              'the planned reference over this long, adaptation frozen and torque rate '
              'limited meanwhile (s)', range=(1e-3, 60.0)),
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
    return PlanarArmParams(lengths=_tuple(p['arm.link_lengths']), com=_tuple(p['arm.com']),
                           masses=_tuple(p['arm.masses']), inertias=_tuple(p['arm.inertias']),
                           passive=passive_mask(p['arm.passive_joints'],
                                                len(p['arm.link_lengths'])))


def resolve_model(law: str, model: str) -> str:
    """
    Return the model a law runs on: ``model`` when given, else the one the law implies.

    :raises ValueError: for ``pd`` without a model.
    """
    if law not in NODE_LAWS:
        raise ValueError(f'the controller node runs the laws {", ".join(NODE_LAWS)} (got '
                         f'{law!r})')
    if model:
        return model
    if law == 'pd':
        raise ValueError(f'the law {law!r} needs the model: set -p model:=arm or -p model:=joint')
    return LAW_MODEL[law]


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
                          rejoin_time=p['late.rejoin_time'], torque_rate=p['late.torque_rate'],
                          wall_clock=bool(p['late.wall_clock']))


class _Pending(NamedTuple):
    key: tuple[int, int]  # (sec, nanosec) of the stamp
    t: float
    q: tuple[float, ...]
    qd: tuple[float, ...]
    effort: tuple[float, ...] | None = None  # failover only: applied efforts, joint order
    timing: timing.TimingVerdict | None = None  # the state's class (control/timing.py)


class _Counters:
    """Event counts over one diagnostics period."""

    def __init__(self) -> None:
        self.steps = 0
        self.saturated = 0
        self.singular = 0
        self.rejected = 0
        self.held = 0
        self.warnings = 0
        self.late = 0
        self.stale = 0
        self.old = 0
        self.stalls = 0
        self.missed = 0


class ControllerNode(Node):
    """
    The ``controller`` node (topics, parameters and services in docs/controller.md).

    :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``cli_args``,
        ``parameter_overrides``, ...).
    :raises ValueError: when the parameters do not make a valid law (the core's sentence).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.params = ValidatedParameters(self, TABLE, build=build_setup,
                                          on_change=self._reconfigure)
        self._values = self.params.values
        self.law = self.params.config.law
        self.model = self.params.config.model
        self._failover = isinstance(self.law, FailoverLaw)
        self._setup_state_reading()
        self._setup_reference()
        self._counters = _Counters()
        self._total_steps = 0
        self._totals = dict.fromkeys(TOTAL_KEYS, 0)
        self._timing = StateTiming(self.params.config.timing)
        self._late = LatePolicy(self.law, self.params.config.timing)
        self._last_t = float('-inf')
        self._answered: tuple[int, int] | None = None
        self._pending: _Pending | None = None
        self._waiting_since: float | None = None
        self._holding = False
        self._received_at: float | None = None
        self._stale = False
        self._logged: dict[str, float] = {}
        self._last_diag = monotonic()
        self._apply_timeouts()
        self._make_interfaces()
        if self._failover:
            self._make_failover_interfaces()

    def _reconfigure(self, setup: ControllerSetup, changed: frozenset[str]) -> None:
        """Hand accepted gains to the running law (next step on; estimates stay)."""
        self.law.set_gains(setup.gains)
        self._timing.settings = setup.timing
        self._late.settings = setup.timing
        if self._failover:
            self.law.brake_gain = self._values['failover.brake_gain']
        self._apply_timeouts()
        self.get_logger().info(f'parameters changed: {sorted(changed)}')

    def _apply_timeouts(self) -> None:
        self._state_timeout = self._values['state_timeout']
        self._reference_timeout = self._values['reference_timeout']

    # ---- set-up -----------------------------------------------------------------------------

    def _setup_state_reading(self) -> None:
        self._joint_names = (tuple(self._values['arm.joint_names']) if self.model == 'arm'
                             else (self._values['joint.joint_name'],))
        self._n = len(self._joint_names)
        self._order_cache: dict[tuple[str, ...], tuple[int, ...]] = {}
        self._dt = self._values['dt']
        # Safety zeros answer no state (tag 'none'): a lockstep simulator never steps on them,
        # a realtime one applies its own timeout policy instead (docs/simulator.md).
        self._zero = float64_array_message(self.law.n_commands, tagged=True)
        self._command = float64_array_message(self.law.n_commands, tagged=True)
        self._state_msg = JointState(name=list(self.law.signal_names))

    def _setup_reference(self) -> None:
        self._reference_names = REFERENCE_NAMES[self.model]
        self._buffer = ReferenceBuffer(len(self._reference_names))
        self._scalar = self.model == 'joint'
        self._reference_fn: Callable = (self._buffer.evaluate_scalar if self._scalar
                                        else self._buffer.evaluate)

    def _make_interfaces(self) -> None:
        self._command_pub = self.create_publisher(Float64MultiArray, 'effort_commands',
                                                  STATE_PUBLISHER_QOS)
        self._state_pub = self.create_publisher(JointState, '~/state', STATE_PUBLISHER_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        # Raw: reading the CDR bytes costs about 3 us, rclpy's deserialization about 25 us.
        self.create_subscription(JointState, 'joint_states', self._on_state, NEWEST_STATE_QOS,
                                 raw=True)
        # Raw: a 101-point window costs about 2 ms to deserialize into Python objects and
        # about 0.2 ms to read straight from CDR (nodes/reference_conversions.py).
        self.create_subscription(JointTrajectory, 'reference', self._on_reference,
                                 REFERENCE_QOS, raw=True)
        self.create_service(Trigger, '~/reset_adaptation', self._on_reset)
        self.create_service(SetBool, '~/freeze_adaptation', self._on_freeze)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(WATCHDOG_PERIOD, self._on_watchdog, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD, self._on_diagnostics, clock=steady)

    # ---- hot path ---------------------------------------------------------------------------

    def _on_state(self, data: bytes) -> None:
        now = monotonic()
        self._received_at = now
        if self._stale:
            self._stale = False
            self.get_logger().info('joint_states resumed')
        try:
            if self._failover:
                sec, nanosec, names, q, qd, effort = serialized_joint_state_effort(data)
            else:
                sec, nanosec, names, q, qd = serialized_joint_state(data)
        except ValueError as err:
            self._log('unreadable', f'joint_states ignored: {err}', error=True)
            return
        key = (sec, nanosec)
        if key == self._answered:
            return
        order = None if names == self._joint_names else self._order(names)
        n = self._n
        if order is False or len(q) != n or len(qd) != n:
            self._reject(self._shape_problem(names, q, qd))
            return
        if order is not None:
            q, qd = tuple(q[i] for i in order), tuple(qd[i] for i in order)
        if not isfinite(sum(q) + sum(qd)):
            self._reject(self._value_problem(q, qd))
            return
        t = sec + nanosec * 1e-9
        shifts = self._timing.clock_shifts
        verdict = self._timing.observe(t, now)
        kind = verdict.kind
        if self._timing.clock_shifts != shifts:
            self._log('clock shift', f'the simulation clock is '
                      f'{self._timing.clock_shift_total * 1e3:.1f} ms behind wall time in all '
                      f'(the simulator skipped periods; {self._timing.clock_shifts} shift(s)): '
                      'state ages are measured from the new offset', period=LATE_LOG_PERIOD)
        if kind is not timing.FRESH and not self._untimely(key, t, verdict):
            return
        if self._pending is not None:  # replaced before it was answered: keep its resume
            verdict = timing.carry_resume(self._pending.timing, verdict)
        if self._failover:
            self._pending = _Pending(key, t, q, qd, self._efforts(effort, order), verdict)
        else:
            self._pending = _Pending(key, t, q, qd, None, verdict)
        self._try_answer(now)

    def _untimely(self, key: tuple[int, int], t: float, verdict: timing.TimingVerdict) -> bool:
        """Count and log a state that is not fresh; return whether it is still answered."""
        counters, kind = self._counters, verdict.kind
        counters.missed += verdict.missed
        if kind is timing.OLD:
            counters.old += 1
            self._log('old', f'joint_states stamped t = {t:.6f} s ignored: not after the '
                      f'newest state read (t = {self._timing.last_t:.6f} s); '
                      f'{self._totals["old"] + counters.old} so far', period=THROTTLE)
            return False
        if kind is timing.STALE:
            counters.stale += 1
            self._log('stale state', f'state at t = {t:.6f} s not answered: '
                      f'{verdict.age * 1e3:.1f} ms old after {verdict.missed} missed step(s) '
                      f'(late.stale_age {self._timing.settings.stale_age * 1e3:g} ms); a newer '
                      'one is on its way',
                      period=LATE_LOG_PERIOD)
            return False
        if kind is timing.RESUME:
            counters.stalls += 1
            return True
        counters.late += 1
        self._log('late', f'late state at t = {t:.6f} s ({verdict.age * 1e3:.2f} ms old, '
                  f'{verdict.missed} missed step(s)): answered with the adaptation frozen; late '
                  f'states are counted in diagnostics', period=LATE_LOG_PERIOD)
        return True

    def _try_answer(self, now: float) -> None:
        if not self._command_pub.get_subscription_count():
            # Nobody would receive the command (the first samples after matching can be lost):
            # keep the state; a lockstep simulator re-publishes it, the watchdog retries.
            return
        pending = self._pending
        t = pending.t
        if self._buffer.covers(t, t + self._dt):
            if self._holding:
                self._holding = False
                self.get_logger().info('the reference covers the states again')
            self._waiting_since = None
            self._answer(pending, self._reference_fn)
            return
        if self._waiting_since is None:
            self._waiting_since = now
        if now - self._waiting_since < self._reference_timeout:
            return
        self._answer_held(pending)

    def _answer(self, pending: _Pending, reference: Callable) -> None:
        verdict = pending.timing or FRESH_VERDICT
        if verdict.kind is timing.RESUME:
            self._log_resume(pending)
        if self._failover:
            def run(ref: Callable) -> Any:
                return self._failover_step(pending, ref)
        else:
            def run(ref: Callable) -> Any:
                try:
                    return self.law.step(pending.t, pending.q, pending.qd, ref)
                except ValueError:  # a catch-up after missed steps reached before the span
                    return self.law.step(pending.t, pending.q, pending.qd, self._clamped)
        try:
            result, command = self._late.answer(verdict, pending.t, pending.q, pending.qd,
                                                reference, run)
        except ValueError:  # a rejoin starting where the reference does not cover t
            result, command = self._late.answer(verdict, pending.t, pending.q, pending.qd,
                                                self._clamped, run)
        if self._failover and command is not result.command:
            self.law.note_sent(command)  # the detector compares efforts with what was sent
        tag_command(self._command, pending.key[0] * NS_PER_S + pending.key[1])
        self._command_pub.publish(fill_float64_array(self._command, command))
        state = self._state_msg
        state.header.stamp.sec, state.header.stamp.nanosec = pending.key
        state.position = array('d', result.values)
        self._state_pub.publish(state)
        self._answered = pending.key
        self._pending = None
        counters = self._counters
        counters.steps += 1
        if result.saturated:
            counters.saturated += 1
        if result.singular:
            counters.singular += 1
            self._log('singular', f'singular configuration at t = {pending.t:.3f} s: '
                      f'|det(Dhat_a Dhat_a^T)| < eps_d = {self._values["eps_d"]}; torques '
                      f'clipped')
        if not self._last_t <= pending.t <= self._last_t + PRUNE_MARGIN:
            self._last_t = pending.t
            self._buffer.prune(pending.t - PRUNE_MARGIN)

    # ---- actuator failures (law failover) ---------------------------------------------------

    def _make_failover_interfaces(self) -> None:
        self._switches = 0
        self._status_failed: set[int] = set()
        self._status_step = -1
        self._failures_msg = DiagnosticStatus(name=f'{self.get_name()}: actuators',
                                              hardware_id=f'{self.law.name}/{self.model}')
        self._failures_pub = self.create_publisher(DiagnosticStatus, '~/failures', STATUS_QOS)
        if self._values['failover.use_status']:
            self.create_subscription(DiagnosticStatus, 'simulator/status',
                                     self._on_simulator_status, STATUS_QOS)
        self._publish_failures()

    def _efforts(self, effort: Sequence[float], order: tuple[int, ...] | None
                 ) -> tuple[float, ...] | None:
        """Return the applied efforts in joint order, or None (no detection) if unusable."""
        if len(effort) != self._n:
            if self._values['failover.detect_from_effort']:
                self._log('effort', f'joint_states has {len(effort)} effort values for '
                          f'{self._n} joints: no failure detection from effort for this state')
            return None
        if order is not None:
            effort = tuple(effort[i] for i in order)
        if not isfinite(sum(effort)):
            self._log('effort', f'joint_states effort {list(effort)} is not finite: no failure '
                      'detection from effort for this state')
            return None
        return effort

    def _failover_step(self, pending: _Pending, reference: Callable) -> Any:
        law = self.law
        try:
            result = law.step(pending.t, pending.q, pending.qd, reference, effort=pending.effort)
        except ValueError:  # a catch-up after missed steps reached before the buffered span
            result = law.step(pending.t, pending.q, pending.qd, self._clamped,
                              effort=pending.effort)
        if len(law.switches) != self._switches:
            self._on_switches(law.switches[self._switches:])
            self._switches = len(law.switches)
        return result

    def _log_resume(self, pending: _Pending) -> None:
        settings = self._late.settings
        gap = (pending.timing.missed + 1) * settings.dt
        self.get_logger().warning(
            f'resumed after a gap of {gap:.3f} s (late.stall_gap {settings.stall_gap:g} s) at t '
            f'= {pending.t:.3f} s: rejoining the reference from the present state over '
            f'{settings.rejoin_time:g} s, adaptation frozen and torque rate limited to '
            f'{settings.torque_rate:g} N m/s meanwhile')

    def _on_switches(self, switches: Sequence[Any]) -> None:
        names = self._joint_names
        for switch in switches:
            detection = switch.detection
            how = ('notified by the simulator status' if detection.source == 'notified'
                   else f'detected from the applied effort, {detection.latency_steps} step(s) '
                   f'after the first mismatch at t = {detection.first_evidence:.3f} s')
            passive = [names[j] for j, p in enumerate(switch.passive) if p]
            then = ('braking: no Cartesian task is safe for this split, the working joints are '
                    'damped to rest' if switch.braking else
                    f'tracking with the underactuated law, passive {", ".join(passive)}')
            self.get_logger().warning(
                f'actuator of {names[detection.joint]} failed ({how}); switched at t = '
                f'{switch.t:.3f} s, estimates kept; {then}')
        self._publish_failures()

    def _publish_failures(self) -> None:
        """Publish ``~/failures``: which actuators the law takes as failed, and the switch."""
        law, names = self.law, self._joint_names
        failed = sorted(law.detector.failed)
        last = law.switches[-1] if law.switches else None
        msg = self._failures_msg
        if not failed:
            msg.level, msg.message = DiagnosticStatus.OK, 'all actuators working'
        elif law.braking:
            msg.level = DiagnosticStatus.ERROR
            msg.message = (f'failed: {", ".join(names[j] for j in failed)}; braking (no '
                           'Cartesian task is safe)')
        else:
            msg.level = DiagnosticStatus.WARN
            msg.message = (f'failed: {", ".join(names[j] for j in failed)}; tracking with the '
                           'underactuated law')
        values = {
            'failed_joints': ','.join(names[j] for j in failed),
            'passive_joints': ','.join(names[j] for j, p in enumerate(law.passive) if p),
            'switch_time': '' if last is None else f'{last.t:.9f}',
            'source': '' if last is None else ('status' if last.detection.source == 'notified'
                                               else 'effort'),
            'detection_latency_steps': '' if last is None else str(last.detection.latency_steps),
            'braking': str(law.braking).lower(),
        }
        msg.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        self._failures_pub.publish(msg)

    def _on_simulator_status(self, msg: DiagnosticStatus) -> None:
        """Notification: joints the simulator lists as failed; a restore or reset undoes it."""
        values = {kv.key: kv.value for kv in msg.values}
        text = values.get(FAILED_JOINTS_KEY)
        if text is None:
            return
        passive = tuple(j not in self.law.actuated for j in range(self._n))
        try:
            failed = set(parse_failed_joints(text, self._joint_names, passive))
        except ValueError as err:
            self._log('status', f'simulator status ignored: {err}', error=True)
            return
        step = _number(values.get('step'))
        t = _number(values.get('sim_time'))
        changed = False
        if step is not None and step < self._status_step and (self.law.detector.failed
                                                              or self._status_failed):
            self.get_logger().info('the simulator was reset: every actuator taken as working')
            self.law.clear_failures()
            self._status_failed = set()
            self._switches = 0
            changed = True
        self._status_step = step if step is not None else self._status_step
        for joint in sorted(self._status_failed - failed):
            self.law.restore_joint(joint)
            self.get_logger().info(f'{self._joint_names[joint]}: actuator restored (simulator '
                                   'status); back to the law of the new split')
            changed = True
        for joint in sorted(failed - self._status_failed):
            self.law.report_failure(joint, float('nan') if t is None else t)
        self._status_failed = failed
        if changed:
            self._publish_failures()

    # ---- off the hot path -------------------------------------------------------------------

    def _answer_held(self, pending: _Pending) -> None:
        self._holding = True
        self._counters.held += 1
        if not len(self._buffer):
            self._log('no reference', f'no reference received for {self._reference_timeout} '
                      f's: zero effort')
            self._publish_zero()
            self._answered, self._pending = pending.key, None
            return
        pos, _, _ = self._buffer.nearest(pending.t)
        self._log('hold', f'the reference does not cover t = {pending.t:.3f} s (buffered span '
                  f'{self._buffer.span}); holding the reference point {pos}')
        self._answer(pending, self._hold(pos))

    def _clamped(self, t: float) -> tuple:
        """Evaluate the buffered reference at t, or hold the nearest sample (zero rates)."""
        if self._buffer.coverage(t) is Coverage.INSIDE:
            return self._reference_fn(t)
        return self._hold(self._buffer.nearest(t)[0])(t)

    def _hold(self, pos: tuple[float, ...]) -> Callable:
        if self._scalar:
            held = (pos[0], 0.0, 0.0)
        else:
            zero = (0.0,) * len(pos)
            held = (pos, zero, zero)

        def reference(t: float) -> tuple:
            return held

        return reference

    def _order(self, names: Sequence[str]) -> tuple[int, ...] | bool:
        """Index of each expected joint in ``names``; False when names are unknown or missing."""
        key = tuple(names)
        order = self._order_cache.get(key)
        if order is None:
            if sorted(key) != sorted(self._joint_names):
                return False
            order = tuple(key.index(name) for name in self._joint_names)
            self._order_cache[key] = order
        return order

    def _shape_problem(self, names: Sequence[str], q: Sequence[float],
                       qd: Sequence[float]) -> str:
        names = list(names)
        unknown = sorted(set(names) - set(self._joint_names))
        missing = [j for j in self._joint_names if j not in names]
        if unknown or missing or len(names) != len(set(names)):
            return (f'name {names}: unknown {unknown}, missing {missing}; expected '
                    f'{list(self._joint_names)}')
        for field, values in (('position', q), ('velocity', qd)):
            got = len(values)
            if got != self._n:
                return (f'{field} has {got} values; expected {self._n} '
                        f'({list(self._joint_names)})')
        return 'inconsistent message'

    def _value_problem(self, q: Sequence[float], qd: Sequence[float]) -> str:
        for field, values in (('position', q), ('velocity', qd)):
            for i, value in enumerate(values):
                if not isfinite(value):
                    return f'{field}[{i}] ({self._joint_names[i]}) is {value}'
        return 'a value is not finite'

    def _reject(self, problem: str) -> None:
        self._counters.rejected += 1
        self._log('rejected', f'joint_states rejected, zero effort: {problem}', error=True)
        self._publish_zero()
        # The stamp is not taken as answered: a foreign publisher's malformed state may carry
        # the stamp of the simulator's waiting state, whose own (valid) re-publication must
        # still be answered. The zero answers no state (a lockstep simulator ignores it).
        self._pending = None

    def _publish_zero(self) -> None:
        self._command_pub.publish(self._zero)

    def _log(self, topic: str, text: str, error: bool = False, period: float = THROTTLE) -> None:
        """
        Log a warning (or an error) at most once per ``period`` s per ``topic``; count it.

        rclpy's own throttle keys on the call site, which would let one topic hide another.
        """
        now = monotonic()
        if now - self._logged.get(topic, float('-inf')) < period:
            return
        self._logged[topic] = now
        self._counters.warnings += 1
        # One call site per severity: rclpy binds a call site to the severity of its first call
        # and raises ValueError if another severity comes through the same line.
        if error:
            self.get_logger().error(text)
        else:
            self.get_logger().warning(text)

    def _on_reference(self, data: bytes) -> None:
        try:
            names, window = serialized_trajectory_to_window(data)
            if names != self._reference_names:
                raise ValueError(f'joint_names is {list(names)}; the {self.model} '
                                 f'reference needs {list(self._reference_names)}')
            self._buffer.merge(window)
        except ValueError as err:
            self._log('reference', f'reference rejected: {err}', error=True)
            return
        if self._pending is not None:
            self._try_answer(monotonic())

    def _on_watchdog(self) -> None:
        now = monotonic()
        if self._received_at is None:
            return
        if now - self._received_at > self._state_timeout:
            self._stale = True
            self._pending = None
            self._log('stale', f'no joint_states for {now - self._received_at:.2f} s '
                      f'(state_timeout {self._state_timeout} s): zero effort')
            self._publish_zero()
        elif self._pending is not None:
            self._try_answer(now)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self.law.reset()
        response.success = True
        response.message = f'{self.law.name}: estimates back to their initial values'
        self.get_logger().info(response.message)
        return response

    def _on_freeze(self, request: SetBool.Request, response: SetBool.Response
                   ) -> SetBool.Response:
        self.law.frozen = bool(request.data)
        response.success = True
        response.message = (f'{self.law.name}: adaptation '
                            f'{"frozen" if request.data else "running"}')
        self.get_logger().info(response.message)
        return response

    def _on_diagnostics(self) -> None:
        now = monotonic()
        elapsed = max(now - self._last_diag, 1e-9)
        self._last_diag = now
        counters, self._counters = self._counters, _Counters()
        self._total_steps += counters.steps
        totals = self._totals
        for key in TOTAL_KEYS:
            totals[key] += getattr(counters, key, 0)
        level, message = self._status(counters)
        steps = counters.steps
        status = DiagnosticStatus(level=level, name=f'{self.get_name()}: control loop',
                                  message=message,
                                  hardware_id=f'{self.law.name}/{self.model}')
        values = {
            'state': message, 'rate_achieved': f'{steps / elapsed:.1f}',
            'steps': str(self._total_steps),
            'saturation_share': f'{counters.saturated / steps if steps else 0.0:.4f}',
            'singular_share': f'{counters.singular / steps if steps else 0.0:.4f}',
            'rejected_states': str(counters.rejected), 'held_reference_steps': str(counters.held),
            'warnings': str(counters.warnings), 'frozen': str(self.law.frozen).lower(),
            'reference_span': str(self._buffer.span),
            'late_states': str(totals['late']), 'stale_states': str(totals['stale']),
            'old_states': str(totals['old']), 'stalls': str(totals['stalls']),
            'missed_steps': str(totals['missed']),
            'rate_limited_steps': str(self._late.rate_limited),
            'state_age_max_ms': f'{self._timing.max_age * 1e3:.3f}',
            'clock_shifts': str(self._timing.clock_shifts),
            'clock_shift_ms': f'{self._timing.clock_shift_total * 1e3:.3f}',
            'realtime_clock': str(self._timing.realtime_clock).lower(),
            'rejoining': str(self._late.rejoining(self._latest_t())).lower(),
        }
        if self._failover:
            law = self.law
            values.update(
                failed_joints=','.join(self._joint_names[j] for j in sorted(law.detector.failed)),
                braking=str(law.braking).lower(),
                switch_time=f'{law.switches[-1].t:.9f}' if law.switches else '')
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        diag = DiagnosticArray(status=[status])
        diag.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(diag)

    def _latest_t(self) -> float:
        last = self._timing.last_t
        return float('-inf') if last is None else last

    def totals(self) -> dict[str, int]:
        """Return the counts since the start: steps, late/stale/old states, stalls, missed."""
        counters = self._counters
        out = {key: self._totals[key] + getattr(counters, key) for key in TOTAL_KEYS}
        out['rate_limited'] = self._late.rate_limited
        out['state_age_max_us'] = round(self._timing.max_age * 1e6)
        out['clock_shifts'] = self._timing.clock_shifts
        return out

    def summary(self) -> str:
        """Return :meth:`totals` as ``key=value`` pairs (logged when the node stops)."""
        return ' '.join(f'{key}={value}' for key, value in self.totals().items())

    def apply_scheduling(self) -> None:
        """Apply ``realtime_priority`` and ``cpu_affinity`` to every thread of the process."""
        priority = self._values['realtime_priority']
        cpus = self.params.config.cpus
        if priority == 0 and not cpus:
            return
        applied = scheduling.apply_scheduling(priority, cpus)
        if applied.problem is not None:
            self.get_logger().warning(
                f'realtime_priority {priority}, cpu_affinity {list(cpus)}: refused '
                f'({applied.problem}); the controller runs with normal scheduling')
            return
        self.get_logger().info(f'controller: {applied.description} (every thread)')

    def _status(self, counters: _Counters) -> tuple[bytes, str]:
        if counters.rejected:
            return DiagnosticStatus.ERROR, 'rejected: malformed joint_states, zero effort'
        if self._received_at is None:
            return DiagnosticStatus.WARN, 'stale: no joint_states yet'
        if self._stale:
            return DiagnosticStatus.WARN, 'stale: zero effort'
        if self._holding:
            return DiagnosticStatus.WARN, 'holding the nearest reference point'
        if self._pending is not None and not counters.steps:
            return DiagnosticStatus.WARN, 'waiting for the reference'
        if self._failover and self.law.detector.failed:
            failed = ', '.join(self._joint_names[j] for j in sorted(self.law.detector.failed))
            if self.law.braking:
                return DiagnosticStatus.ERROR, f'actuator failed ({failed}): braking'
            return DiagnosticStatus.WARN, f'actuator failed ({failed}): underactuated law'
        if counters.singular:
            return DiagnosticStatus.WARN, 'ok, singular configurations saturated'
        return DiagnosticStatus.OK, 'ok'


def _number(text: str | None) -> float | None:
    """Read a status value as a number; None when absent or unreadable."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if isfinite(value) else None


def spin_frozen(node: Node, executor: Executor) -> None:
    """
    Freeze the set-up objects out of the garbage collector, then spin until a stop request.

    ``gc.freeze()`` moves everything allocated so far to a permanent generation, so the
    collections that still run (of the few short-lived cycles) never walk the set-up objects;
    the long full-collection pauses (about 12 ms) go away. ``spin_until_future_complete`` on a
    future that never completes keeps the event loop in C++ for ``SPIN_PERIOD`` at a time;
    SIGINT/SIGTERM set the stop flag of :mod:`.params`, seen within that period.
    """
    if isinstance(node, ControllerNode):
        node.apply_scheduling()
    gc.collect()
    gc.freeze()
    never = Future()
    try:
        while running(node):
            executor.spin_until_future_complete(never, timeout_sec=SPIN_PERIOD)
    finally:
        if isinstance(node, ControllerNode):
            get_logger(f'{node.get_name()}.summary').info(f'final counts: {node.summary()}')


def main(args: list[str] | None = None) -> int:
    """
    Run the controller with the EventsExecutor until SIGINT/SIGTERM or shutdown.

    :param args: command line (``--ros-args -p law:=mrac ...``); default ``sys.argv``.
    :return: 0 on a clean stop, 1 when the parameters are invalid.
    """
    return run_node(ControllerNode, args, executor_factory=EventsExecutor, spin=spin_frozen,
                    restore_signals=False)


if __name__ == '__main__':
    sys.exit(main())
