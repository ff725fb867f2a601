"""
Re-plan the remaining circle after an actuator failure changes the active/passive split.

Source: docs/theory.md section 1.5 (Step 3: a path is safe only if every sample lies in the
nonsingular region of the split's singularity map) applied to the split left after a failure
. :func:`replan_after_failure` checks the REMAINING path, from the failure time to the
end of the motion, against the cached map of the new split (:func:`..singularity.
get_singularity_map`) and, if the path is no longer safe, applies the configured policy:

- ``'stop'``: come to rest at the reference point of the failure time, reached by a quintic
  blend (:func:`..circle.blend` to :func:`..circle.hold`);
- ``'shrink'``: the largest concentric circle with the same timing whose ring of half-width
  ``margin`` stays nonsingular and whose radial blend from the current reference is safe
  (:func:`..reference_source.change_plan`); if none exists, stop;
- ``'continue'``: keep the circle (the caller accepted the risk; the reason says what is wrong).

Stop and shrink need a safe place to go. When the reference point at the failure (or the stop
transition) is itself outside the nonsingular region, or fewer than two actuators remain, the
action is ``'brake'``: no Cartesian task is safe, the controller drops the tip task and damps the
working joints to rest (:class:`..control.failover.FailoverLaw`), and the reference comes to
rest as for a stop. The free joint drifts through singular configurations at such points
(theory 1.5, Step 2), so tracking there would only postpone a divergence.

Every outcome carries one sentence naming the failed joint and what was wrong, so that a node can
log it and a headless run can report it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import replace
import math

import numpy as np
from robust_adaptive_control.dynamics.planar_arm import PlanarArmParams
from robust_adaptive_control.planning.circle import blend
from robust_adaptive_control.planning.circle import circle_duration
from robust_adaptive_control.planning.circle import CircleParams
from robust_adaptive_control.planning.circle import hold
from robust_adaptive_control.planning.circle import make_circle_reference
from robust_adaptive_control.planning.circle import Reference
from robust_adaptive_control.planning.circle import reference_samples
from robust_adaptive_control.planning.reference_source import change_plan
from robust_adaptive_control.planning.reference_source import Plan
from robust_adaptive_control.planning.reference_source import TRANSITION_CHECK_STEP
from robust_adaptive_control.planning.singularity import check_path
from robust_adaptive_control.planning.singularity import DEFAULT_EPS_D
from robust_adaptive_control.planning.singularity import PathCheck
from robust_adaptive_control.planning.singularity import SingularityMap
from robust_adaptive_control.planning.singularity_cache import get_singularity_map

POLICIES = ('stop', 'shrink', 'continue')
ACTIONS = ('continue', 'stop', 'shrink', 'brake')
DEFAULT_BLEND_TIME = 0.5  # s: stop or shrink transition
DEFAULT_MARGIN = 0.01  # m: a shrunk circle keeps this clearance from the semi-singular bins
MIN_RADIUS = 0.01  # m: smallest circle the shrink search tries
RING_SAMPLES = 720  # points per circle of the shrink ring check (0.5 deg apart)
TASK_DIM = 2
BRAKE_WORDS = ('braking: no Cartesian task is safe, the controller drops the tip task and damps '
               'the working joints to rest, and')


@dataclass(frozen=True)
class Decision:
    """
    What to stream after a failure.

    :param ok: True if the remaining path is safe for the new split (nothing had to change).
    :param action: one of :data:`ACTIONS`: ``'continue'``, ``'stop'``, ``'shrink'`` or
        ``'brake'`` (no Cartesian task is safe: the controller damps the joints to rest).
    :param reason: one sentence: the failed joint(s), the check's verdict and what is done.
    :param plan: the plan to stream from the failure time on (the current one for
        ``'continue'``); its ``reference`` equals the current reference up to ``t_now``.
    :param check: the check of the remaining path against the new split's map (None when the
        split has fewer active joints than task coordinates, where no map exists).
    :param circle: the new circle of ``'shrink'``, else None.
    :param hold_point: the rest point (m) of ``'stop'`` and ``'brake'``, else None.
    :param t_now: the failure (decision) time (s).
    :param nonsingular_radius: radius of the new split's nonsingular disc (m), NaN without map.
    """

    ok: bool
    action: str
    reason: str
    plan: Plan
    check: PathCheck | None
    circle: CircleParams | None = None
    hold_point: tuple[float, float] | None = None
    t_now: float = 0.0
    nonsingular_radius: float = math.nan

    @property
    def reference(self) -> Reference:
        """The reference to stream (``plan.reference``)."""
        return self.plan.reference


def circle_plan(circle: CircleParams, t_start: float = 0.0) -> Plan:
    """
    Wrap a circle in a :class:`Plan` without checking it (it was checked for the old split).

    :param circle: geometry and timing.
    :param t_start: start of the motion (s).
    :return: the plan.
    """
    target = make_circle_reference(circle, t_start)
    return Plan(reference=target, target=target, geometry=circle, t_start=float(t_start),
                t_end=float(t_start) + circle_duration(circle))


def failed_joints_phrase(nominal: PlanarArmParams, passive_mask: Sequence[bool]) -> str:
    """
    Words for the joints that are passive in ``passive_mask`` but active in ``nominal``.

    :return: e.g. ``'joint 2 failed'`` or ``'joints 2 and 3 failed'`` (1-based), or ``'the
        split changed'`` when no joint was lost.
    """
    lost = [j + 1 for j in range(nominal.n) if passive_mask[j] and not nominal.passive[j]]
    if not lost:
        return 'the split changed'
    if len(lost) == 1:
        return f'joint {lost[0]} failed'
    return f'joints {", ".join(str(j) for j in lost[:-1])} and {lost[-1]} failed'


def remaining_path_check(smap: SingularityMap, plan: Plan, t_now: float) -> PathCheck:
    """
    Step 3 of theory 1.5 on the rest of ``plan``: samples from ``t_now`` to the end of the motion.

    :param smap: the new split's map.
    :param plan: the plan streamed now.
    :param t_now: failure time (s); the reason names absolute times.
    :return: the verdict (the first sample is the reference point at ``t_now``).
    """
    t_end = max(plan.t_end, plan.blend_end, t_now)
    count = max(1, math.ceil((t_end - t_now) / TRANSITION_CHECK_STEP) + 1)
    times = np.linspace(t_now, t_end, count)
    points, _, _ = reference_samples(plan.reference, times)
    return check_path(smap, points, times)


def _stop(plan: Plan, t_now: float, blend_time: float) -> tuple[Plan, tuple[float, float], str]:
    """Blend to a hold at the reference point of ``t_now``; describe it."""
    (px, py), _, _ = plan.reference(t_now)
    target = hold((px, py))
    reference = blend(plan.reference, target, t_now, blend_time)
    stop = Plan(reference=reference, target=target, geometry=plan.geometry, t_start=plan.t_start,
                t_end=t_now + blend_time, blend_end=t_now + blend_time)
    words = (f'the reference comes to rest at ({px:.3f}, {py:.3f}) m over a {blend_time:.3f} s '
             f'blend from t = {t_now:.3f} s')
    return stop, (float(px), float(py)), words


def _transition_is_safe(smap: SingularityMap, plan: Plan, t_now: float) -> bool:
    """Check that the samples of ``plan`` from ``t_now`` to its ``blend_end`` are nonsingular."""
    count = max(2, math.ceil((plan.blend_end - t_now) / TRANSITION_CHECK_STEP) + 1)
    times = np.linspace(t_now, plan.blend_end, count)
    points, _, _ = reference_samples(plan.reference, times)
    return check_path(smap, points, times).ok


def _ring_is_safe(smap: SingularityMap, circle: CircleParams, margin: float) -> bool:
    """Check that the circle and its concentric neighbours at +-margin are nonsingular."""
    angles = np.linspace(0.0, 2.0 * math.pi, RING_SAMPLES, endpoint=False)
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for radius in (circle.radius - margin, circle.radius, circle.radius + margin):
        if radius > 0.0 and not check_path(smap, np.asarray(circle.center) + radius * unit).ok:
            return False
    return True


def _shrink(plan: Plan, t_now: float, blend_time: float, smap: SingularityMap,
            margin: float) -> tuple[Plan, CircleParams] | None:
    """Find the largest safe concentric circle reached by a safe blend (None if none)."""
    circle = plan.geometry
    step = 0.5 * smap.bin_width
    radius = circle.radius - step
    while radius >= MIN_RADIUS:
        candidate = replace(circle, radius=radius)
        if _ring_is_safe(smap, candidate, margin):
            verdict = change_plan(plan, candidate, t_now, blend_time, smap)
            if verdict.ok:
                return verdict.plan, candidate
        radius -= step
    return None


def _unsafe_words(check: PathCheck) -> str:
    """Reword the check's sentence for the remaining circle and the new split's region."""
    words = check.reason.replace('the path starts outside', 'the circle is already outside', 1)
    words = words.replace('the path leaves', 'the circle leaves', 1)
    return words.replace('the nonsingular region', 'the nonsingular region of the new split', 1)


def prefetch_failure_maps(nominal: PlanarArmParams, eps_d: float = DEFAULT_EPS_D) -> int:
    """
    Load (compute once, then from the caches) the maps of every split one failure away.

    Only splits that keep at least two active joints have a map. A node calls this at start so
    that the first re-planning after a failure does not wait for a map (about 0.1 s each).

    :param nominal: the planner's arm as designed.
    :param eps_d: threshold of the maps.
    :return: the number of maps loaded.
    """
    count = 0
    for j in nominal.active:
        mask = tuple(p or i == j for i, p in enumerate(nominal.passive))
        if sum(not p for p in mask) >= TASK_DIM:
            get_singularity_map(nominal.with_passive(mask), eps_d)
            count += 1
    return count


def _check_inputs(nominal: PlanarArmParams, passive_mask: Sequence[bool], policy: str,
                  blend_time: float, margin: float) -> tuple[bool, ...]:
    mask = tuple(bool(p) for p in passive_mask)
    if len(mask) != nominal.n:
        raise ValueError(f'passive_mask needs one flag per joint ({nominal.n}); got {len(mask)}')
    if policy not in POLICIES:
        raise ValueError(f'unknown failure policy {policy!r}; choose one of {list(POLICIES)}')
    if not (math.isfinite(blend_time) and blend_time > 0.0):
        raise ValueError(f'blend_time must be positive (got {blend_time} s)')
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ValueError(f'margin must be zero or positive (got {margin} m)')
    return mask


def _as_plan(current: Plan | CircleParams, t_start: float) -> Plan:
    plan = circle_plan(current, t_start) if isinstance(current, CircleParams) else current
    if not isinstance(plan.geometry, CircleParams):
        raise ValueError('re-planning after a failure needs a circle plan (the arm task); got '
                         f'a {type(plan.geometry).__name__}')
    return plan


def replan_after_failure(nominal: PlanarArmParams, passive_mask: Sequence[bool],
                         current: Plan | CircleParams, t_now: float, policy: str = 'stop',
                         eps_d: float = DEFAULT_EPS_D, *, t_start: float = 0.0,
                         blend_time: float = DEFAULT_BLEND_TIME,
                         margin: float = DEFAULT_MARGIN) -> Decision:
    """
    Decide what to stream after a failure: keep, stop or shrink the circle (module docstring).

    :param nominal: the planner's (nominal) arm data; its masses and lengths are used, its
        ``passive`` flags are the split before the failure (for the sentence).
    :param passive_mask: the new split, one flag per joint (True: passive or failed).
    :param current: the plan streamed now, or its circle (then started at ``t_start``).
    :param t_now: failure (decision) time (s), on the plan's time axis.
    :param policy: what to do if the remaining path is unsafe: ``'stop'``, ``'shrink'`` or
        ``'continue'``.
    :param eps_d: singularity threshold of the map (SI units of D_a D_a^T).
    :param t_start: start of the motion when ``current`` is a CircleParams (s).
    :param blend_time: length of the stop or shrink transition (s), > 0.
    :param margin: clearance of a shrunk circle from the semi-singular region (m), >= 0.
    :return: the decision (see :class:`Decision`).
    :raises ValueError: for an unknown policy, a mask of the wrong length, a non-positive blend
        time, a negative margin or a non-circle plan.
    """
    mask = _check_inputs(nominal, passive_mask, policy, blend_time, margin)
    plan = _as_plan(current, t_start)
    t_now = float(t_now)
    lost = failed_joints_phrase(nominal, mask)
    stop, point, rest = _stop(plan, t_now, blend_time)
    if sum(not p for p in mask) < TASK_DIM:
        reason = (f'after {lost}, fewer than {TASK_DIM} actuators remain and the tip cannot be '
                  f'controlled; {BRAKE_WORDS} {rest}')
        return Decision(False, 'brake', reason, stop, None, hold_point=point, t_now=t_now)
    smap = get_singularity_map(nominal.with_passive(mask), eps_d)
    check = remaining_path_check(smap, plan, t_now)
    common = {'check': check, 't_now': t_now, 'nonsingular_radius': smap.nonsingular_radius}
    if check.ok:
        reason = (f'after {lost}, the remaining path (t = {t_now:.3f} .. '
                  f'{max(plan.t_end, t_now):.3f} s) stays nonsingular for the new split: '
                  f'{check.reason}; continuing')
        return Decision(True, 'continue', reason, plan, **common)
    wrong = f'after {lost}, {_unsafe_words(check)}'
    if policy == 'continue':
        reason = (f'{wrong}; continuing as configured (policy continue): expect large or '
                  'saturated torques and a possible divergence there')
        return Decision(False, 'continue', reason, plan, **common)
    if check.first_index == 0:
        reason = f'{wrong}; no rest point is safe there: {BRAKE_WORDS} {rest}'
        return Decision(False, 'brake', reason, stop, hold_point=point, **common)
    if policy == 'shrink':
        found = _shrink(plan, t_now, blend_time, smap, margin)
        if found is not None:
            new_plan, circle = found
            reason = (f'{wrong}; shrinking to the concentric circle of radius '
                      f'{circle.radius:.4f} m (clearance {margin:.3f} m), blended over '
                      f'{blend_time:.3f} s from t = {t_now:.3f} s')
            return Decision(False, 'shrink', reason, new_plan, circle=circle, **common)
        wrong += f'; no concentric circle of radius >= {MIN_RADIUS:.3f} m is reachable safely'
    if not _transition_is_safe(smap, stop, t_now):
        reason = f'{wrong}; the stop transition is not safe either: {BRAKE_WORDS} {rest}'
        return Decision(False, 'brake', reason, stop, hold_point=point, **common)
    return Decision(False, 'stop', f'{wrong}; stopping: {rest}', stop, hold_point=point,
                    **common)
