"""
Physical limits of a simulated plant and its self-check, as a drive and its safety loop do.

:class:`PlantLimits` holds the actuator effort limit and the joint-rate limit of each joint.
:class:`PlantGuard` steps a plant (:class:`.ArmPlant` or :class:`.JointPlant`) through them:

- every command is **clamped** to the effort limits before it is applied, as an actuator
  saturates (the ros2_control joint-limits saturation, or Gazebo's effort limit, do the same);
  the applied effort, reported with each state, is the clamped one;
- after each step the new state is checked: a non-finite value, or a joint rate beyond its
  limit (a runaway), raises a **fault** that stays until the plant is reset. A non-finite
  state is never kept: the plant is held at the last finite positions, at rest. What the plant
  gets while faulted (the brake or zero torque) is the caller's choice.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math
from typing import Protocol

# Initial joint angles beyond this many radians from zero are refused (more than a turn away:
# a typo or a unit error, never a start a user means).
MAX_INITIAL_ANGLE = 2.0 * math.pi


class SteppedPlant(Protocol):
    """What the guard needs of a plant (both plant classes of :mod:`.plant` have it)."""

    n: int
    x: tuple[float, ...]
    k: int

    def step(self, command: Sequence[float]) -> tuple[float, ...]:
        """Advance one step with ``command`` held."""


def _limits(values: Sequence[float] | float, n: int, name: str, unit: str) -> tuple[float, ...]:
    items = (values,) * n if isinstance(values, (int, float)) else tuple(values)
    if len(items) != n:
        raise ValueError(f'{name} needs {n} values, one per joint (got {len(items)})')
    out = []
    for i, value in enumerate(items):
        v = float(value)
        if not math.isfinite(v) or v <= 0.0:
            raise ValueError(f'{name}[{i}] must be a finite number > 0 {unit} (got {value})')
        out.append(v)
    return tuple(out)


@dataclass(frozen=True)
class PlantLimits:
    """
    Per-joint physical limits.

    :param effort: actuator effort limit |tau_i| <= effort_i (N m), > 0; a passive joint's
        value is not used.
    :param velocity: joint-rate limit |q'_i| <= velocity_i (rad/s), > 0: beyond it the state
        is a runaway.
    """

    effort: tuple[float, ...]
    velocity: tuple[float, ...]

    @classmethod
    def of(cls, n: int, effort: Sequence[float] | float,
           velocity: Sequence[float] | float, prefix: str = '') -> PlantLimits:
        """Check and build the limits of ``n`` joints; a single number applies to every one."""
        return cls(_limits(effort, n, f'{prefix}effort limit', 'N m'),
                   _limits(velocity, n, f'{prefix}velocity limit', 'rad/s'))

    def check_initial(self, q0: Sequence[float], qd0: Sequence[float],
                      names: Sequence[str]) -> None:
        """
        Refuse an initial state that is not finite, more than a turn away, or too fast.

        :raises ValueError: naming the joint, the value and the bound.
        """
        for i, name in enumerate(names):
            q, qd = float(q0[i]), float(qd0[i])
            if not math.isfinite(q) or abs(q) > MAX_INITIAL_ANGLE:
                raise ValueError(f'the initial angle of {name} must be finite and within '
                                 f'+-{MAX_INITIAL_ANGLE:.4f} rad (got {q} rad)')
            if not math.isfinite(qd) or abs(qd) > self.velocity[i]:
                raise ValueError(f'the initial rate of {name} must be within its velocity '
                                 f'limit +-{self.velocity[i]:g} rad/s (got {qd} rad/s)')


def state_problem(x: Sequence[float], n: int, velocity: Sequence[float],
                  names: Sequence[str]) -> str | None:
    """
    Check a plant state ``x = (q, q')``.

    :return: None when it is finite and every rate within its limit, else the sentence.
    """
    for i in range(n):
        if not math.isfinite(x[i]):
            return f'the angle of {names[i]} is {x[i]}'
    for i in range(n):
        rate = x[n + i]
        if not math.isfinite(rate):
            return f'the rate of {names[i]} is {rate}'
        if abs(rate) > velocity[i]:
            return (f'{names[i]} runs away at {rate:.4g} rad/s, beyond its velocity limit '
                    f'{velocity[i]:g} rad/s')
    return None


class PlantGuard:
    """
    Clamp commands to the effort limits; stop at the first non-finite or runaway state.

    :param limits: the plant's limits.
    :param actuated: the joints that take a command, in command order.
    :param names: joint names (for the reasons).
    """

    def __init__(self, limits: PlantLimits, actuated: Sequence[int],
                 names: Sequence[str]) -> None:
        self.limits = limits
        self.names = tuple(names)
        self._bounds = tuple(limits.effort[j] for j in actuated)
        self.clamped = 0  # commands with at least one value clamped
        self.fault: str | None = None
        self.fault_step: int | None = None

    def clear(self) -> None:
        """Forget the fault (the plant was reset); the clamp count stays."""
        self.fault = None
        self.fault_step = None

    def clamp(self, command: Sequence[float]) -> tuple[float, ...]:
        """Return ``command`` with each value saturated at its joint's effort limit."""
        out = command
        for value, bound in zip(command, self._bounds, strict=True):
            if value > bound or value < -bound:
                out = tuple(min(bound, max(-bound, v))
                            for v, bound in zip(command, self._bounds, strict=True))
                self.clamped += 1
                break
        return out

    def step(self, plant: SteppedPlant, command: Sequence[float]) -> str | None:
        """
        Step ``plant`` with ``command`` clamped, then check the new state.

        :return: the reason of a fault raised by this step (None: none, or one already
            raised before: :attr:`fault` holds it).
        """
        before = plant.x
        plant.step(self.clamp(command))
        n = plant.n
        problem = state_problem(plant.x, n, self.limits.velocity, self.names)
        if problem is None:
            return None
        if not all(math.isfinite(v) for v in plant.x):
            plant.x = tuple(before[:n]) + (0.0,) * n  # never keep (or publish) a NaN
        if self.fault is not None:
            return None
        self.fault = problem
        self.fault_step = plant.k
        return problem
