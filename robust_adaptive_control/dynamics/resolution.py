"""
Whether a fixed-step integrator resolves the plant: its fastest own mode against the step.

The ranges of each datum are in :mod:`robust_adaptive_control.dynamics.ranges` (checked by the
parameter classes); this module adds the bound that depends on the step:

- **resolution** (:func:`fastest_arm_rate`, :func:`fastest_joint_rate`): the fastest mode of
  the plant's own dynamics (viscous friction against the smallest inertia, or the joint's
  stiffness and damping) times the step must stay at most :data:`MAX_RATE_STEP`. The RK4 step
  is stable up to about 2.79 on the negative real axis; at 1 the fastest mode decays by 1/e per
  step and is still followed to a few per cent. Beyond it a simulation runs away to NaN (the
  plant guard would then stop it) or, below the stability limit, is simply wrong.
"""

from __future__ import annotations

import math

import numpy as np
from robust_adaptive_control.dynamics import planar_arm
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.dynamics.space_joint import SpaceJointParams

MAX_RATE_STEP = 1.0
# Relative joint angles sampled for the arm's smallest inertia (the mass matrix depends on q2..qn).
_SAMPLES = 24


def fastest_arm_rate(params: PlanarArmParams) -> float:
    """
    Return the fastest decay rate of the arm's friction modes over its configurations (1/s).

    The largest generalised eigenvalue of (F, M(q)), F = diag(friction), over a grid of the
    relative angles q2..qn (M does not depend on q1); 0 without friction.
    """
    friction = np.asarray(params.friction)
    if not friction.any():
        return 0.0
    n = params.n
    grid = np.linspace(-math.pi, math.pi, _SAMPLES, endpoint=False)
    angles = np.stack(np.meshgrid(*([grid] * (n - 1)), indexing='ij'), -1).reshape(-1, n - 1) \
        if n > 1 else np.zeros((1, 0))
    if len(angles) > 4096:  # n > 4: a random subset of the grid, fixed seed
        angles = np.random.default_rng(0).choice(angles, 4096, replace=False)
    f_half = np.sqrt(friction)
    fastest = 0.0
    for rel in angles:
        m = planar_arm.mass_matrix(params, np.concatenate([[0.0], rel]))
        # eig(F, M) = eig(F^1/2 M^-1 F^1/2): symmetric, F may be singular.
        sym = f_half[:, None] * np.linalg.inv(m) * f_half[None, :]
        fastest = max(fastest, float(np.linalg.eigvalsh(0.5 * (sym + sym.T))[-1]))
    return fastest


def fastest_joint_rate(params: SpaceJointParams) -> float:
    """Return the largest |root| of s^2 + (alpha1 + beta f_v) s + alpha0 (1/s)."""
    damping = params.alpha1 + params.beta * params.f_v
    return float(np.abs(np.roots([1.0, damping, params.alpha0])).max())


def check_resolution(rate: float, dt: float, what: str) -> None:
    """
    Refuse a plant whose fastest mode ``rate`` (1/s) the step ``dt`` (s) does not resolve.

    :raises ValueError: with the product, the bound and what to change.
    """
    if rate * dt > MAX_RATE_STEP:
        raise ValueError(
            f'{what}: its fastest mode decays at {rate:.4g} 1/s, and dt * rate = {rate * dt:.3g} '
            f'> {MAX_RATE_STEP:g}: the integrator cannot follow it at dt = {dt:g} s. Lower it '
            f'(at most {MAX_RATE_STEP / dt:.4g} 1/s) or raise the simulation rate to at least '
            f'{rate / MAX_RATE_STEP:.4g} Hz')
