"""
Simulated plants stepped at a fixed rate: one code path for the simulator node and headless runs.

Protocol of docs/theory.md section 3: the command is held over ``[t_k, t_k+1)``, the plant is
integrated by RK4, time is ``t_k = k dt`` from the integer step count (never accumulated), and
the disturbance is piecewise constant. Commands carry one value per joint that is active by
design (the ros2_control forward-command convention); a passive joint, or one whose actuator
has failed, receives no torque whatever is commanded.
"""

from __future__ import annotations

from collections.abc import Sequence
import math

import numpy as np
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics import space_joint
from robust_adaptive_control.dynamics.arm3 import Arm3
from robust_adaptive_control.dynamics.disturbance import PiecewiseConstantDisturbance
from robust_adaptive_control.dynamics.integrate import rk4_step
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.dynamics.resolution import check_resolution
from robust_adaptive_control.dynamics.resolution import fastest_arm_rate
from robust_adaptive_control.dynamics.resolution import fastest_joint_rate
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams


def _check_dt(dt: float) -> float:
    if not math.isfinite(dt) or dt <= 0.0:
        raise ValueError(f'the step dt must be a positive number of seconds (got {dt})')
    return float(dt)


def _finite(values: Sequence[float], what: str, length: int) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != length:
        raise ValueError(f'{what} needs {length} values (got {len(out)})')
    for i, v in enumerate(out):
        if not math.isfinite(v):
            raise ValueError(f'{what}[{i}] is {v}; it must be a finite number')
    return out


def _arm_rhs(t: float, x: np.ndarray, tau: np.ndarray, params: PlanarArmParams) -> np.ndarray:
    n = params.n
    q, qd = x[:n], x[n:]
    rhs = tau - planar_arm.bias_forces(params, q, qd)
    return np.concatenate([qd, np.linalg.solve(planar_arm.mass_matrix(params, q), rhs)])


class ArmPlant:
    """
    Planar arm plant with passive joints, actuator failures and a joint disturbance.

    :param params: real arm data; ``params.passive`` fixes which joints have an actuator.
    :param q0: initial joint angles (rad), length n.
    :param qd0: initial joint rates (rad/s), length n; zeros if None.
    :param dt: step (s).
    :param disturbance: joint disturbance (n channels) or None.
    """

    def __init__(self, params: PlanarArmParams, q0: Sequence[float],
                 qd0: Sequence[float] | None = None, dt: float = 1e-3,
                 disturbance: PiecewiseConstantDisturbance | None = None) -> None:
        self.params = params
        self.dt = _check_dt(dt)
        check_resolution(fastest_arm_rate(params), self.dt, 'the arm with this friction')
        n = params.n
        if disturbance is not None and disturbance.n != n:
            raise ValueError(
                f'the disturbance has {disturbance.n} channels; the arm has {n} joints')
        self.disturbance = disturbance
        self._x0 = _finite(q0, 'initial positions', n) + _finite(
            qd0 if qd0 is not None else (0.0,) * n, 'initial velocities', n)
        self._fast = Arm3(params) if n == 3 else None
        self.actuated = params.active
        self.reset()

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.params.n

    @property
    def t(self) -> float:
        """Simulation time t_k = k dt (s)."""
        return self.k * self.dt

    @property
    def positions(self) -> tuple[float, ...]:
        """Joint angles q (rad)."""
        return self.x[: self.n]

    @property
    def velocities(self) -> tuple[float, ...]:
        """Joint rates q' (rad/s)."""
        return self.x[self.n:]

    @property
    def working(self) -> tuple[bool, ...]:
        """Per joint: True when it has an actuator that has not failed."""
        return tuple(i in self.actuated and i not in self.failed for i in range(self.n))

    def reset(self) -> None:
        """Back to the initial state at t = 0, zero applied effort, actuators restored."""
        self.k = 0
        self.x = self._x0
        self.applied = (0.0,) * self.n
        self.failed: set[int] = set()
        if self.disturbance is not None:
            self.disturbance.reset()

    def fail_joint(self, joint: int) -> None:
        """Fail the actuator (and brake) of ``joint`` (0-based): it swings freely from now on."""
        if joint not in self.actuated:
            raise ValueError(f'joint {joint + 1} has no actuator that could fail')
        self.failed.add(joint)

    def restore_joint(self, joint: int) -> None:
        """Give ``joint`` its actuator back."""
        self.failed.discard(joint)

    def joint_torques(self, command: Sequence[float]) -> tuple[float, ...]:
        """Map a command (one value per actuated joint) to applied joint efforts (N m)."""
        if len(command) != len(self.actuated):
            raise ValueError(
                f'the command has {len(command)} values; this arm has {len(self.actuated)} '
                f'actuated joints')
        tau = [0.0] * self.n
        for value, joint in zip(command, self.actuated, strict=True):
            if joint not in self.failed:
                tau[joint] = float(value)
        return tuple(tau)

    def step(self, command: Sequence[float]) -> tuple[float, ...]:
        """
        Advance one step with ``command`` held; return the efforts that were applied (N m).

        :param command: torques (N m) of the actuated joints, in joint order.
        """
        tau = self.joint_torques(command)
        d = self.disturbance.at(self.t) if self.disturbance is not None else (0.0,) * self.n
        total = tuple(a + b for a, b in zip(tau, d, strict=True))
        if self._fast is not None:
            self.x = self._fast.rk4_step(self.x, total[0], total[1], total[2], self.dt)
        else:
            x = rk4_step(_arm_rhs, self.t, np.array(self.x), np.array(total), self.dt, self.params)
            self.x = tuple(float(v) for v in x)
        self.k += 1
        self.applied = tau
        return tau


class JointPlant:
    """
    Single space-manipulator joint with friction and an input disturbance (theory 2.1).

    :param params: real joint data.
    :param th0: initial angle (rad).
    :param w0: initial rate (rad/s).
    :param dt: step (s).
    :param disturbance: input disturbance (1 channel) or None.
    """

    def __init__(self, params: SpaceJointParams, th0: float = 0.0, w0: float = 0.0,
                 dt: float = 1e-3,
                 disturbance: PiecewiseConstantDisturbance | None = None) -> None:
        self.params = params
        self.dt = _check_dt(dt)
        check_resolution(fastest_joint_rate(params), self.dt,
                         'the joint with this damping (alpha1 + beta f_v) and stiffness (alpha0)')
        if disturbance is not None and disturbance.n != 1:
            raise ValueError(f'the joint takes a 1-channel disturbance (got {disturbance.n})')
        self.disturbance = disturbance
        self._x0 = _finite((th0, w0), 'initial state', 2)
        self.n = 1
        self.actuated = (0,)
        self.reset()

    @property
    def t(self) -> float:
        """Simulation time t_k = k dt (s)."""
        return self.k * self.dt

    @property
    def positions(self) -> tuple[float, ...]:
        """Joint angle (rad), as a 1-tuple."""
        return self.x[:1]

    @property
    def velocities(self) -> tuple[float, ...]:
        """Joint rate (rad/s), as a 1-tuple."""
        return self.x[1:]

    @property
    def working(self) -> tuple[bool, ...]:
        """The joint's actuator always works."""
        return (True,)

    def reset(self) -> None:
        """Back to the initial state at t = 0."""
        self.k = 0
        self.x = self._x0
        self.applied = (0.0,)
        if self.disturbance is not None:
            self.disturbance.reset()

    def step(self, command: Sequence[float]) -> tuple[float, ...]:
        """Advance one step with the torque ``command[0]`` (N m) held; return it as applied."""
        if len(command) != 1:
            raise ValueError(f'the joint takes one command value (got {len(command)})')
        u = float(command[0])
        d = self.disturbance.at(self.t)[0] if self.disturbance is not None else 0.0
        self.x = space_joint.rk4_step(self.params, self.x[0], self.x[1], u, d, self.dt)
        self.k += 1
        self.applied = (u,)
        return self.applied
