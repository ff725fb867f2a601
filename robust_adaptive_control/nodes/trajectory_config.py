"""
The trajectory node's parameters: the table as plain data and the one reader of its values.

:data:`TABLE` (docs/trajectory.md has the rules) and :func:`build_config`, which checks every
value and builds the :class:`TrajectoryConfig` the node runs on. No ROS here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import math
from typing import Any

from robust_adaptive_control.dynamics.planar_arm import nominal_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.nodes.arm_params import arm_from_parameters
from robust_adaptive_control.nodes.arm_params import arm_rows
from robust_adaptive_control.nodes.arm_params import joint_names_from_parameters
from robust_adaptive_control.planning import limits as motion_limits
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.failure_replan import DEFAULT_BLEND_TIME
from robust_adaptive_control.planning.failure_replan import DEFAULT_MARGIN
from robust_adaptive_control.planning.failure_replan import POLICIES
from robust_adaptive_control.planning.sine import SineParams
from robust_adaptive_control.settings import ParamSpec

MODES = ('circle', 'sine')
SINE_RUN_TIME = 150.0  # s, theory 4.2: the single-joint run, the sine's end for exit_when_done
CIRCLE_NAMES = ('circle.center', 'circle.radius', 'circle.period', 'circle.phase',
                'circle.laps')
SINE_NAMES = ('sine.amplitude', 'sine.omega')
_NOMINAL = nominal_arm('default')
_DEFAULT_CIRCLE = CircleParams()
_DEFAULT_SINE = SineParams()
_CIRCLE_LIMITS = motion_limits.CIRCLE_LIMITS
_SINE_LIMITS = motion_limits.SINE_LIMITS

TABLE = (
    ParamSpec('mode', 'circle', "reference kind: 'circle' (tip circle, joint_names x, y; m) or "
              "'sine' (MRAC input r, joint_names r; rad)", read_only=True,
              constraints='circle | sine'),
    ParamSpec('circle.center', list(_DEFAULT_CIRCLE.center), 'circle centre c (x, y) in the arm '
              'base frame (m), two finite values'),
    ParamSpec('circle.radius', _DEFAULT_CIRCLE.radius, 'circle radius R (m), > 0',
              range=(0.0, 10.0)),
    ParamSpec('circle.period', _DEFAULT_CIRCLE.period, 'time per lap T (s), > 0 (rest-to-rest '
              'quintic timing over laps * T)', range=(0.0, 3600.0)),
    ParamSpec('circle.phase', _DEFAULT_CIRCLE.phase, 'start angle phi_0 of the tip on the '
              'circle, measured at the centre (rad)', range=(-2.0 * math.pi, 2.0 * math.pi)),
    ParamSpec('circle.laps', _DEFAULT_CIRCLE.laps, 'number of laps (-), >= 1',
              range=(1, 1000)),
    ParamSpec('circle.max_speed', _CIRCLE_LIMITS.speed, 'largest peak tip speed a circle may '
              'ask for (m/s), > 0: a faster circle (short period, large radius) is refused '
              'with the shortest period that fits', range=(1e-6, 100.0)),
    ParamSpec('circle.max_acceleration', _CIRCLE_LIMITS.acceleration, 'largest peak tip '
              'acceleration a circle may ask for (m/s^2), > 0', range=(1e-6, 1e4)),
    ParamSpec('start_delay', 1.0, 'delay from the node start to the motion start when '
              'start_time is negative (s), >= 0', read_only=True, range=(0.0, 3600.0)),
    ParamSpec('start_time', -1.0, 'motion start on the node clock (s; sim time under '
              'use_sim_time); negative: node clock at start + start_delay', read_only=True),
    ParamSpec('sine.amplitude', _DEFAULT_SINE.amplitude, 'sine mode: amplitude A of '
              'r = A sin(omega t) (rad)', range=(-100.0, 100.0)),
    ParamSpec('sine.omega', _DEFAULT_SINE.omega, 'sine mode: angular frequency omega (rad/s), '
              '> 0', range=(0.0, 1000.0)),
    ParamSpec('sine.max_rate', _SINE_LIMITS.speed, 'sine mode: largest peak rate |A| omega of '
              'the command (rad/s), > 0', range=(1e-6, 1e4)),
    ParamSpec('sine.max_acceleration', _SINE_LIMITS.acceleration, 'sine mode: largest peak '
              'acceleration |A| omega^2 of the command (rad/s^2), > 0', range=(1e-6, 1e6)),
    ParamSpec('eps_d', 0.01, 'singularity threshold on |det(D_a D_a^T)| of the planner (SI '
              'units of D_a D_a^T), >= 0', read_only=True, range=(0.0, 1e6)),
    *arm_rows(_NOMINAL, "planner's arm: ", 'joint names as used in failed_joints of the '
              'failure reports, in joint order', nominal=True),
    ParamSpec('failover.policy', 'stop', 'what to stream when the remaining circle is not '
              "nonsingular for the split left by an actuator failure: 'stop' (come to rest at "
              "the reference point of the failure), 'shrink' (largest safe concentric circle, "
              "else stop) or 'continue' (keep it); a point already unsafe always brakes",
              constraints='stop | shrink | continue', renamed_from='failure_policy'),
    ParamSpec('failover.blend_time', DEFAULT_BLEND_TIME, 'length of the stop or shrink '
              'transition after an actuator failure (s), > 0', range=(0.0, 60.0),
              renamed_from='failure_blend_time'),
    ParamSpec('failover.margin', DEFAULT_MARGIN, 'clearance of a shrunk circle from the '
              'semi-singular region of the new split (m), >= 0', range=(0.0, 1.0),
              renamed_from='failure_margin'),
    ParamSpec('prefetch_failure_maps', True, 'circle mode: load the singularity maps of the '
              'splits one actuator failure away at start, so that a re-plan never waits for a '
              'map', read_only=True),
    ParamSpec('sample_period', 0.01, 'time between reference samples (s), > 0',
              read_only=True, range=(1e-4, 1.0)),
    ParamSpec('horizon', 1.0, 'time covered by each window after its first sample (s), longer '
              'than one publish period', read_only=True, range=(0.0, 60.0)),
    ParamSpec('publish_rate', 20.0, 'windows per second on the node clock (Hz), > 0',
              read_only=True, range=(0.01, 1000.0)),
    ParamSpec('blend_time', 0.5, 'length of the smooth transition after an accepted run-time '
              'change (s), > 0', range=(0.0, 60.0)),
    ParamSpec('frame_id', 'base_link', 'frame of the reference and the ~/path markers (the '
              'arm base frame)', read_only=True),
    ParamSpec('exit_when_done', False, 'exit (status 0) settle_time after the end of the '
              'reference; a refused start never ends', read_only=True),
    ParamSpec('duration', 0.0, 'length of the reference from its start, for exit_when_done '
              f'(s); 0: laps * period for the circle, {SINE_RUN_TIME} s for the sine',
              read_only=True, range=(0.0, 1e6)),
    ParamSpec('settle_time', 0.5, 'time after the end of the reference before exit_when_done '
              'exits (s)', read_only=True, range=(0.0, 3600.0)),
)


@dataclass(frozen=True)
class TrajectoryConfig:
    """
    The node's settings, validated (each invalid value raises ``ValueError`` with a sentence).

    :param mode: 'circle' or 'sine'.
    :param circle: the circle geometry and timing.
    :param sine: the sine command.
    :param arm: the planner's (nominal) arm data.
    :param eps_d: singularity threshold.
    :param start_time: motion start (s), negative: now + ``start_delay``.
    :param start_delay: (s).
    :param sample_period: (s).
    :param horizon: (s).
    :param publish_period: 1 / publish_rate (s).
    :param blend_time: (s).
    :param frame_id: frame of the reference and markers.
    :param exit_when_done: exit after the reference ends.
    :param duration: reference length for exit_when_done (s), 0 = the mode's own.
    :param settle_time: (s).
    :param joint_names: joint names of the arm, one per link (failure reports name them).
    :param failure_policy: one of ``POLICIES``: what to do when the remaining circle is unsafe
        for the split left by a failure.
    :param failure_blend_time: stop or shrink transition after a failure (s).
    :param failure_margin: clearance of a shrunk circle from the semi-singular region (m).
    :param prefetch_failure_maps: load the maps of the splits one failure away at start.
    """

    mode: str
    circle: CircleParams
    sine: SineParams
    arm: PlanarArmParams
    eps_d: float
    start_time: float
    start_delay: float
    sample_period: float
    horizon: float
    publish_period: float
    blend_time: float
    frame_id: str
    exit_when_done: bool
    duration: float
    settle_time: float
    joint_names: tuple[str, ...]
    failure_policy: str
    failure_blend_time: float
    failure_margin: float
    prefetch_failure_maps: bool

    @property
    def geometry(self) -> CircleParams | SineParams:
        """The geometry of the active mode."""
        return self.circle if self.mode == 'circle' else self.sine


def build_config(p: Mapping[str, Any]) -> TrajectoryConfig:
    """
    Build the settings from parameter values (names as declared); the core validates.

    :param p: parameter values by name (plain Python, arrays as tuples).
    :return: the settings.
    :raises ValueError: with a sentence naming the invalid value.
    """
    if p['mode'] not in MODES:
        raise ValueError(f"mode must be 'circle' or 'sine' (got {p['mode']!r})")
    if p['blend_time'] <= 0.0:
        raise ValueError(f"blend_time must be positive (got {p['blend_time']} s)")
    publish_period = 1.0 / p['publish_rate']
    if p['horizon'] < publish_period + p['sample_period']:
        raise ValueError(
            f"horizon ({p['horizon']} s) must exceed one publish period ({publish_period} s) "
            f"plus one sample period ({p['sample_period']} s), or the stream has gaps")
    arm = arm_from_parameters(p)
    names = joint_names_from_parameters(p, arm.n)
    if p['failover.policy'] not in POLICIES:
        raise ValueError(f"failover.policy must be one of {list(POLICIES)} (got "
                         f"{p['failover.policy']!r})")
    blend, margin = p['failover.blend_time'], p['failover.margin']
    if not blend > 0.0:
        raise ValueError(f'failover.blend_time must be positive (got {blend} s)')
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ValueError(f'failover.margin must be zero or positive (got {margin} m)')
    circle = CircleParams(center=p['circle.center'], radius=p['circle.radius'],
                          period=p['circle.period'], phase=p['circle.phase'],
                          laps=p['circle.laps'])
    sine = SineParams(amplitude=p['sine.amplitude'], omega=p['sine.omega'])
    if p['mode'] == 'circle':
        motion_limits.check_circle(circle, motion_limits.MotionLimits(
            p['circle.max_speed'], p['circle.max_acceleration']))
    else:
        motion_limits.check_sine(sine, motion_limits.MotionLimits(
            p['sine.max_rate'], p['sine.max_acceleration']))
    return TrajectoryConfig(
        mode=p['mode'], circle=circle, sine=sine, arm=arm,
        eps_d=p['eps_d'], start_time=p['start_time'], start_delay=p['start_delay'],
        sample_period=p['sample_period'], horizon=p['horizon'], publish_period=publish_period,
        blend_time=p['blend_time'], frame_id=p['frame_id'],
        exit_when_done=p['exit_when_done'], duration=p['duration'],
        settle_time=p['settle_time'], joint_names=names, failure_policy=p['failover.policy'],
        failure_blend_time=p['failover.blend_time'], failure_margin=p['failover.margin'],
        prefetch_failure_maps=p['prefetch_failure_maps'])
