"""
The reference a trajectory streams: a checked start, checked run-time changes, smooth switching.

Source: docs/theory.md section 1.5 (Step 3: a circle is accepted only if every sample lies in
the nonsingular region) and 1.6 (circle timing), 2.1 (sine command). A :class:`Plan` is an
immutable description of what is streamed; :func:`plan_circle` / :func:`plan_sine` start one and
:func:`change_plan` returns the next plan after a geometry change, or the reason it is refused,
so the node only keeps the current plan. Times are seconds on the caller's time axis (the
trajectory node uses seconds since its first start time).

Switching rule: the new reference blends in from the switch time over ``blend_time``
(:func:`..circle.blend`, continuous position, velocity and acceleration). A circle keeps the
motion's start time while the motion runs (or has not started), so the new geometry is traced
with the same timing; once the motion has ended, the new circle starts ``blend_time`` after the
switch, so the tip first moves at rest-to-rest from the old end point to the new start point.
A circle change is checked twice: the new circle (:func:`..singularity.check_circle`) and the
transition samples (:func:`..singularity.check_path`), because the nonsingular region need not
be convex. The sine (joint command r, carried as the x component of a 2-D reference with y = 0)
needs no check.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from robust_adaptive_control.planning.circle import blend
from robust_adaptive_control.planning.circle import circle_duration
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.circle import make_circle_reference
from robust_adaptive_control.planning.circle import Reference
from robust_adaptive_control.planning.circle import reference_samples
from robust_adaptive_control.planning.circle import RefSample
from robust_adaptive_control.planning.sine import sine_reference
from robust_adaptive_control.planning.sine import SineParams
from robust_adaptive_control.planning.singularity import check_circle
from robust_adaptive_control.planning.singularity import check_path
from robust_adaptive_control.planning.singularity import RegionMap

Geometry = CircleParams | SineParams

# Transition samples for the path check: at most this far apart (s); the 5 mm bins are never
# skipped since the reference moves well below 1 m/s.
TRANSITION_CHECK_STEP = 0.002


@dataclass(frozen=True)
class Plan:
    """
    What the trajectory streams: a reference, the geometry it settles on, and its timing.

    :param reference: ``ref(t) -> (p, pd, pdd)``, including a transition in progress.
    :param target: the reference without the transition (what ``reference`` equals after
        ``blend_end``).
    :param geometry: the CircleParams or SineParams of ``target``.
    :param t_start: start of the motion (s).
    :param t_end: end of the motion (s): ``t_start + laps * period`` for a circle, inf for a
        sine.
    :param blend_end: end of the transition (s), -inf if there is none.
    """

    reference: Reference
    target: Reference
    geometry: Geometry
    t_start: float
    t_end: float
    blend_end: float = -math.inf


@dataclass(frozen=True)
class Verdict:
    """
    Outcome of a start or a change.

    :param ok: True if the plan is accepted.
    :param reason: one sentence: what is streamed, or why it is refused.
    :param plan: the accepted plan, or None.
    """

    ok: bool
    reason: str
    plan: Plan | None = None


def describe(geometry: Geometry) -> str:
    """One-line description of a circle or a sine, with units."""
    if isinstance(geometry, CircleParams):
        cx, cy = geometry.center
        laps = 'lap' if geometry.laps == 1 else 'laps'
        return (f'circle centre ({cx:.3f}, {cy:.3f}) m, radius {geometry.radius:.3f} m, '
                f'{geometry.laps} {laps} of {geometry.period:.3f} s, phase '
                f'{geometry.phase:.3f} rad')
    return f'sine r = {geometry.amplitude:.4g} sin({geometry.omega:.4g} t) rad'


def make_sine_reference(params: SineParams, t_start: float = 0.0) -> Reference:
    """
    Build the command ``r(t) = A sin(omega (t - t_start))`` as a 2-D reference ``((r, 0), ...)``.

    :param params: amplitude (rad) and frequency (rad/s).
    :param t_start: time at which the sine phase is zero (s).
    :return: ``ref(t) -> ((r, 0), (r', 0), (r'', 0))`` (rad, rad/s, rad/s^2).
    """

    def ref(t: float) -> RefSample:
        r, rd, rdd = sine_reference(params, t - t_start)
        return (r, 0.0), (rd, 0.0), (rdd, 0.0)

    return ref


def plan_circle(params: CircleParams, t_start: float, smap: RegionMap) -> Verdict:
    """
    Start a circle at ``t_start`` if it stays in the nonsingular region (theory 1.5 Step 3).

    :param params: circle geometry and timing.
    :param t_start: start of the motion (s); before it the tip rests at the start point.
    :param smap: the planner's singularity map.
    :return: the verdict; its reason is the check's sentence (with the circle named if refused).
    """
    check = check_circle(smap, params)
    if not check.ok:
        return Verdict(False, f'the {describe(params)} is refused: {check.reason}')
    target = make_circle_reference(params, t_start)
    plan = Plan(reference=target, target=target, geometry=params, t_start=float(t_start),
                t_end=float(t_start) + circle_duration(params))
    return Verdict(True, f'streaming the {describe(params)}: {check.reason}', plan)


def plan_sine(params: SineParams, t_start: float) -> Verdict:
    """
    Start the sine command with zero phase at ``t_start`` (no singularity check).

    :param params: amplitude and frequency.
    :param t_start: time of zero phase (s).
    :return: an accepted verdict.
    """
    target = make_sine_reference(params, t_start)
    plan = Plan(reference=target, target=target, geometry=params, t_start=float(t_start),
                t_end=math.inf)
    return Verdict(True, f'streaming the {describe(params)}', plan)


def _current(plan: Plan, t_now: float) -> Reference:
    """Pick the reference to blend from: the transition while it lasts, else the target."""
    return plan.reference if t_now < plan.blend_end else plan.target


def _transition(current: Plan, target: Reference, geometry: Geometry, t_start: float,
                t_end: float, t_now: float, blend_time: float) -> Plan:
    reference = blend(_current(current, t_now), target, t_now, blend_time)
    return Plan(reference=reference, target=target, geometry=geometry, t_start=t_start,
                t_end=t_end, blend_end=t_now + blend_time)


def check_transition(smap: RegionMap, plan: Plan, t_from: float) -> Verdict:
    """
    Check the transition samples of ``plan`` from ``t_from`` to its ``blend_end``.

    :param smap: the planner's singularity map.
    :param plan: a plan with a transition.
    :param t_from: start of the transition (s).
    :return: accepted, or refused with the check's sentence.
    """
    count = max(2, math.ceil((plan.blend_end - t_from) / TRANSITION_CHECK_STEP) + 1)
    times = np.linspace(t_from, plan.blend_end, count)
    points, _, _ = reference_samples(plan.reference, times)
    check = check_path(smap, points, times - t_from)
    if not check.ok:
        return Verdict(False, f'the transition to the {describe(plan.geometry)} is refused '
                              f'(times from the switch): {check.reason}')
    return Verdict(True, check.reason, plan)


def change_plan(current: Plan, geometry: Geometry, t_now: float, blend_time: float,
                smap: RegionMap | None = None) -> Verdict:
    """
    Switch the stream to new geometry at ``t_now``, blending over ``blend_time``.

    :param current: the plan streamed now.
    :param geometry: the new CircleParams (needs ``smap``) or SineParams, of the same kind as
        ``current.geometry``.
    :param t_now: switch time (s); the stream equals ``current`` up to it.
    :param blend_time: length of the transition (s), > 0.
    :param smap: the planner's singularity map (circles only).
    :return: the verdict: the new plan, or the reason it is refused (then keep ``current``).
    :raises ValueError: if the kinds differ, ``blend_time`` is not positive, or a circle
        comes without a map.
    """
    if type(geometry) is not type(current.geometry):
        raise ValueError(f'cannot switch from a {type(current.geometry).__name__} to a '
                         f'{type(geometry).__name__}: the reference mode is fixed at start')
    if not (math.isfinite(blend_time) and blend_time > 0.0):
        raise ValueError(f'blend_time must be positive (got {blend_time} s)')
    if isinstance(geometry, SineParams):
        target = make_sine_reference(geometry, current.t_start)
        plan = _transition(current, target, geometry, current.t_start, math.inf, t_now,
                           blend_time)
        return Verdict(True, f'blending to the {describe(geometry)} over {blend_time:.3f} s',
                       plan)
    if smap is None:
        raise ValueError('a circle change needs the singularity map')
    t_start = current.t_start if t_now < current.t_end else t_now + blend_time
    start = plan_circle(geometry, t_start, smap)
    if not start.ok:
        return start
    plan = _transition(current, start.plan.target, geometry, t_start, start.plan.t_end, t_now,
                       blend_time)
    transition = check_transition(smap, plan, t_now)
    if not transition.ok:
        return transition
    return Verdict(True, f'blending to the {describe(geometry)} over {blend_time:.3f} s from '
                         f't = {t_now:.3f} s', plan)
