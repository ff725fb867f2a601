"""
Interface shared by every control law, and the small validation and saturation helpers they use.

A law is sampled once per control period (docs/theory.md section 3): it reads the state at
``t_k``, computes the command with the estimates of step k, then advances its estimates by
forward Euler. The signals it returns are the values used for that command (before the update),
in a fixed order (``signal_names``) so that a node can publish them as a fixed-layout array.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Mapping
from collections.abc import Sequence
import math
from typing import Any
from typing import NamedTuple
from typing import Protocol
from typing import runtime_checkable

Reference = Callable[[float], tuple]
"""``reference(t)`` returns (p_d, p_d', p_d'') as 2-tuples (arm) or (r, r', r'') floats (joint)."""


class StepResult(NamedTuple):
    """
    Outcome of one control step.

    :param command: one torque per actuated joint after saturation (N m), in joint order.
    :param values: signal values in the order of ``names`` (SI units; flags as 0.0 / 1.0).
    :param names: the law's ``signal_names``.
    :param saturated: True when a torque limit clipped the command.
    :param singular: True when the singularity guard was active (arm laws).
    """

    command: tuple[float, ...]
    values: tuple[float, ...]
    names: tuple[str, ...]
    saturated: bool
    singular: bool

    @property
    def signals(self) -> dict[str, float]:
        """The signals as a flat ``{name: value}`` dict (built on demand)."""
        return dict(zip(self.names, self.values, strict=True))


@runtime_checkable
class ControlLaw(Protocol):
    """Structural type of the laws in :mod:`robust_adaptive_control.control`."""

    name: str
    n_commands: int
    frozen: bool
    signal_names: tuple[str, ...]

    def reset(self) -> None:
        """Put the estimates (and any internal reference model) back to their initial values."""

    def set_gains(self, gains: Any) -> None:
        """Replace the gains (Gains object or mapping of fields to change) from the next step."""

    def step(self, t: float, q: Sequence[float], qd: Sequence[float],
             reference: Reference) -> StepResult:
        """Compute the command for the state (q, q') sampled at time t (s)."""


def finite(name: str, value: float, unit: str) -> float:
    """Return ``value`` as a float or raise ValueError if it is not a finite number."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number (got {value!r})') from None
    if not math.isfinite(out):
        raise ValueError(f'{name} must be a finite number (got {out} {unit})'.rstrip())
    return out


def positive(name: str, value: float, unit: str = '') -> float:
    """Return ``value`` as a float or raise ValueError if it is not finite and > 0."""
    out = finite(name, value, unit)
    if out <= 0.0:
        raise ValueError(f'{name} must be positive (got {out} {unit})'.replace(' )', ')'))
    return out


def non_negative(name: str, value: float, unit: str = '') -> float:
    """Return ``value`` as a float or raise ValueError if it is not finite and >= 0."""
    out = finite(name, value, unit)
    if out < 0.0:
        raise ValueError(
            f'{name} must be zero or positive (got {out} {unit})'.replace(' )', ')'))
    return out


def vector(name: str, values: Sequence[float] | float, length: int, check: Callable,
           unit: str = '') -> tuple[float, ...]:
    """
    Validate a per-axis or per-joint parameter; a single number is repeated ``length`` times.

    :param check: :func:`positive`, :func:`non_negative` or :func:`finite`.
    """
    items = (values,) * length if isinstance(values, (int, float)) else tuple(values)
    if len(items) != length:
        raise ValueError(f'{name} needs {length} values (got {len(items)})')
    return tuple(check(f'{name}[{i}]', v, unit) for i, v in enumerate(items))


def optional_vector(name: str, values: Sequence[float] | float | None, length: int,
                    unit: str = '') -> tuple[float, ...] | None:
    """Like :func:`vector` with :func:`positive`, but None (meaning: no limit) passes through."""
    return None if values is None else vector(name, values, length, positive, unit)


def updated(current: Any, gains: Any) -> Any:
    """
    Gains for ``set_gains``: a complete Gains object, or ``current`` with some fields replaced.

    :param current: the law's present Gains (a frozen dataclass).
    :param gains: a Gains object of the same type, or a mapping of field names to new values.
    """
    if isinstance(gains, type(current)):
        return gains
    if isinstance(gains, Mapping):
        fields = current.__dataclass_fields__
        unknown = sorted(set(gains) - set(fields))
        if unknown:
            raise ValueError(f'unknown gain names {unknown}; allowed: {sorted(fields)}')
        values = {f: getattr(current, f) for f in fields}
        values.update(gains)
        return type(current)(**values)
    raise ValueError(
        f'gains must be a {type(current).__name__} or a mapping of its fields '
        f'(got {type(gains).__name__})')


def clip(values: Sequence[float],
         limits: Sequence[float] | None) -> tuple[tuple[float, ...], bool]:
    """
    Saturate each value to ``[-limit, limit]``.

    :param values: raw torques (N m).
    :param limits: one positive limit per value (N m), or None for no saturation.
    :return: the clipped values and whether any of them was clipped.
    """
    if limits is None:
        return tuple(values), False
    out = tuple(min(lim, max(-lim, v)) for v, lim in zip(values, limits, strict=True))
    return out, out != tuple(values)
