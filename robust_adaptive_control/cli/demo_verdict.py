"""
The demo's verdict: the bands and the realtime health of a run, or the aims of a stall run.

:func:`judge` and :func:`judge_stall` return a :class:`Verdict`, the one line the demo ends
with; the thresholds are documented in docs/demo.md ("The verdict").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from robust_adaptive_control.analysis.bands import BandResult
from robust_adaptive_control.analysis.bands import format_value
from robust_adaptive_control.analysis.stall import BACK_UNDER_THRESHOLD
from robust_adaptive_control.analysis.stall import MIN_STALL_STEPS
from robust_adaptive_control.cli.demo_options import DEFAULT_THRESHOLDS
from robust_adaptive_control.cli.demo_options import PROG
from robust_adaptive_control.cli.demo_options import StallPlan
from robust_adaptive_control.cli.demo_options import Thresholds

VERDICT_BANDS_NAMED = 3  # failed bands named in the verdict line (the rest are counted)
# The aims of a stall run (--stall-controller), judged instead of the bands and the realtime
# health; docs/demo.md ("Stall injection") says why these values.
STALL_MAX_TORQUE = 15.0  # N m, largest |torque| applied after the resume
STALL_MAX_RATE = 10.0  # rad/s, largest |joint rate| after the resume
STALL_BACK_WITHIN = 2.0  # s after the resume by which the tip error stays below 1 cm
STALL_ERROR_THRESHOLD = BACK_UNDER_THRESHOLD  # m, the 1 cm of STALL_BACK_WITHIN


# ---------------------------------------------------------------- the verdict


@dataclass(frozen=True)
class HealthCheck:
    """
    One realtime health check of the loop, from the simulator's final counts.

    :param name: ``missed``, ``latency_p99`` or ``overruns``.
    :param value: the measured figure in ``unit``; None when the simulator did not report it.
    :param limit: the threshold (same unit); the check passes when ``value <= limit``.
    :param unit: ``%`` or ``ms``.
    :param text: the check in words, for the verdict line (``latency p99 11 ms > 2 ms``).
    :param count: for ``missed`` and ``overruns``, the number of steps behind the share.
    """

    name: str
    value: float | None
    limit: float
    unit: str
    text: str
    count: int | None = None

    @property
    def measured(self) -> bool:
        """Whether the simulator reported the figure."""
        return self.value is not None

    @property
    def passed(self) -> bool:
        """Measured and within the threshold."""
        return self.value is not None and self.value <= self.limit

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {'name': self.name, 'value': self.value, 'count': self.count,
                'limit': self.limit, 'unit': self.unit, 'measured': self.measured,
                'passed': self.passed, 'text': self.text}


def format_number(value: float) -> str:
    """Three significant digits, no exponent for the shares and latencies met here."""
    return f'{value:.3g}' if abs(value) >= 1e-4 or value == 0.0 else f'{value:.1e}'


def _shown(value: float, unit: str, count: int | None = None) -> str:
    """Show a figure with its unit; for a share, the count and the share unless it is 0."""
    shown = f'{format_number(value)} {unit}'
    if count is not None:
        shown = f'{count}' if count == 0 else f'{count} = {shown}'
    return shown


def _check(name: str, label: str, value: float | None, limit: float, unit: str,
           count: int | None = None) -> HealthCheck:
    if value is None:
        return HealthCheck(name, None, limit, unit, f'{label} not measured', count)
    shown = _shown(value, unit, count)
    bound = f'{format_number(limit)} {unit}'
    text = (f'{label} {shown} (<= {bound})' if value <= limit
            else f'{label} {shown} > {bound}')
    return HealthCheck(name, value, limit, unit, text, count)


def _share(part: int | None, whole: int | None) -> float | None:
    """``100 part / whole`` (%), None when either is unknown or ``whole`` is not positive."""
    if part is None or whole is None or whole <= 0:
        return None
    return 100.0 * part / whole


def health_checks(counts: Mapping[str, int], thresholds: Thresholds) -> list[HealthCheck]:
    """
    Check the realtime loop's health from the simulator's ``final counts`` (realtime only).

    - missed: ``loop_missed`` (else ``loop_steps - loop_on_time``) in % of ``loop_steps``;
    - latency p99: ``loop_latency_p99_us`` in ms;
    - overruns: ``overruns`` in % of ``steps``.

    A key the simulator did not report (an older simulator) gives a check that is not measured,
    and that fails: the plant could not be checked.

    :param counts: the simulator's final counters (:func:`parse_summary`).
    :param thresholds: the limits.
    :return: the three checks, in that order.
    """
    loop_steps = counts.get('loop_steps')
    missed = counts.get('loop_missed')
    if missed is None and loop_steps is not None and 'loop_on_time' in counts:
        missed = loop_steps - counts['loop_on_time']
    missed_share = _share(missed, loop_steps)
    p99 = counts.get('loop_latency_p99_us')
    overruns = counts.get('overruns')
    overrun_share = _share(overruns, counts.get('steps'))
    return [
        _check('missed', 'missed', missed_share, thresholds.missed_pct, '%',
               missed if missed_share is not None else None),
        _check('latency_p99', 'latency p99', None if p99 is None else p99 / 1000.0,
               thresholds.latency_p99_ms, 'ms'),
        _check('overruns', 'overruns', overrun_share, thresholds.overruns_pct, '%',
               overruns if overrun_share is not None else None),
    ]


_FAILED_OP = {'<': '>=', '<=': '>', '>': '<=', '>=': '<'}


def describe_failed_band(result: BandResult) -> str:
    """Describe a failed band in words: ``error_rms_after_2s 0.012 > 0.002``."""
    band = result.band
    if result.value is None:
        return f'{band.quantity} not measured (needs {band.condition})'
    value = format_value(result.value)
    if band.op == 'in':
        return f'{band.quantity} {value} not {band.condition}'
    return f'{band.quantity} {value} {_FAILED_OP[band.op]} {band.limits:g}'


@dataclass(frozen=True)
class Verdict:
    """
    The run's verdict: the acceptance bands and, in realtime, the loop's health.

    :param ok: every band passed and every health check passed (none is left unmeasured).
    :param line: the one line the demo prints last (``demo: PASS  ...`` / ``demo: FAIL  ...``).
    :param bands: the band results judged (empty: no bands for this duration).
    :param health: the health checks (empty in lockstep).
    :param thresholds: the health thresholds.
    :param reason: for a run that did not complete (a dead node, a stall, an unreadable bag,
        an interruption), why; None for a completed run.
    :param aims: a stall run's aims (:func:`judge_stall`; empty otherwise), judged instead of
        the bands and the health.
    """

    ok: bool
    line: str
    bands: tuple[BandResult, ...] = ()
    health: tuple[HealthCheck, ...] = ()
    thresholds: Thresholds = DEFAULT_THRESHOLDS
    reason: str | None = None
    aims: tuple[HealthCheck, ...] = ()

    @property
    def failed_bands(self) -> list[BandResult]:
        """The bands that did not pass."""
        return [r for r in self.bands if not r.passed]

    @property
    def failed_health(self) -> list[HealthCheck]:
        """The health checks that failed or were not measured."""
        return [c for c in self.health if not c.passed]

    def to_dict(self) -> dict[str, Any]:
        """JSON form, for ``metrics.json`` (``stall_aims``, ``failed_stall_aims``: stall runs)."""
        out = {'ok': self.ok, 'line': self.line, 'reason': self.reason,
               'bands_passed': len(self.bands) - len(self.failed_bands),
               'bands_total': len(self.bands),
               'failed_bands': [r.to_dict() for r in self.failed_bands],
               'health': [c.to_dict() for c in self.health],
               'failed_health': [c.to_dict() for c in self.failed_health],
               'thresholds': self.thresholds.to_dict()}
        if self.aims:
            out['stall_aims'] = [c.to_dict() for c in self.aims]
            out['failed_stall_aims'] = [c.to_dict() for c in self.aims if not c.passed]
        return out


def judge(scenario: str, mode: str, bands: list[BandResult] | tuple[BandResult, ...],
          counts: Mapping[str, int], thresholds: Thresholds = DEFAULT_THRESHOLDS) -> Verdict:
    """
    Judge a completed run: its acceptance bands and, in realtime, its loop health.

    The line names the first :data:`VERDICT_BANDS_NAMED` failed bands (value and bound) and
    every failed health check; a run without bands (a shortened reference) says so and is
    judged on its health alone; lockstep has no health checks (the loop waits for every
    answer).

    :param scenario: the scenario name, for the line.
    :param mode: ``realtime`` or ``lockstep``.
    :param bands: the band results (:func:`band_results`).
    :param counts: the simulator's final counters (:func:`parse_summary`); only realtime uses
        them.
    :param thresholds: the health thresholds.
    :return: the verdict; ``verdict.ok`` and ``verdict.line`` are the outcome and its line.
    """
    bands = tuple(bands)
    failed = [r for r in bands if not r.passed]
    if not bands:
        band_part = 'no bands for this duration'
    elif not failed:
        band_part = f'{len(bands)}/{len(bands)} bands'
    else:
        named = [describe_failed_band(r) for r in failed[:VERDICT_BANDS_NAMED]]
        if len(failed) > VERDICT_BANDS_NAMED:
            named.append(f'and {len(failed) - VERDICT_BANDS_NAMED} more')
        band_part = f'{len(failed)} of {len(bands)} bands failed ({", ".join(named)})'
    health = tuple(health_checks(counts, thresholds)) if mode == 'realtime' else ()
    unhealthy = [c for c in health if not c.passed]
    if mode != 'realtime':
        health_part = f'no realtime health checks in {mode}'
    else:
        health_part = ', '.join(c.text for c in (unhealthy or health))
    ok = not failed and not unhealthy
    line = f'{PROG}: {"PASS" if ok else "FAIL"}  {scenario} {mode}: {band_part}; {health_part}'
    return Verdict(ok, line, bands, health, thresholds)


def stall_aims(figures: Mapping[str, Any] | None) -> list[HealthCheck]:
    """
    Check a stall run's recovery against the aims (docs/demo.md, "Stall injection").

    - ``peak_torque_after`` <= :data:`STALL_MAX_TORQUE` (N m);
    - ``peak_rate_after`` <= :data:`STALL_MAX_RATE` (rad/s);
    - ``back_under`` (below :data:`STALL_ERROR_THRESHOLD`) <= :data:`STALL_BACK_WITHIN` (s).

    :param figures: :func:`..analysis.stall.stall_metrics` of the run, None when the bag shows
        no stall (every aim is then not measured, and fails).
    :return: the three checks, in that order.
    """
    figures = figures or {}
    cm = f'{STALL_ERROR_THRESHOLD * 100:g} cm'
    back = figures.get('back_under')
    checks = [
        _check('peak_torque_after', 'peak torque after the resume',
               figures.get('peak_torque_after'), STALL_MAX_TORQUE, 'N m'),
        _check('peak_rate_after', 'peak joint rate after the resume',
               figures.get('peak_rate_after'), STALL_MAX_RATE, 'rad/s'),
    ]
    if back is None:
        never = figures.get('resume') is not None
        checks.append(HealthCheck(
            'back_under', None, STALL_BACK_WITHIN, 's',
            f'never back under {cm} after the resume' if never else
            f'back under {cm} not measured'))
    else:
        text = (f'back under {cm} {format_number(back)} s after the resume '
                + (f'(<= {format_number(STALL_BACK_WITHIN)} s)' if back <= STALL_BACK_WITHIN
                   else f'> {format_number(STALL_BACK_WITHIN)} s'))
        checks.append(HealthCheck('back_under', back, STALL_BACK_WITHIN, 's', text))
    return checks


def judge_stall(scenario: str, mode: str, figures: Mapping[str, Any] | None,
                plan: StallPlan, counts: Mapping[str, int],
                thresholds: Thresholds = DEFAULT_THRESHOLDS) -> Verdict:
    """
    Judge a completed stall run on its aims (:func:`stall_aims`), not on bands or health.

    A stall run has no bands (its reference length and its course differ from the headless
    twin's) and its realtime health is broken by design (every step of the stall is missed);
    the line shows the health figures without judging them. A PASS line shows the three aims,
    a FAIL line the failed ones.

    :param figures: :func:`..analysis.stall.stall_metrics` of the run (None: no stall found).
    :param plan: the injected stall, for the line.
    :param counts: the simulator's final counters (health figures, shown only).
    """
    aims = tuple(stall_aims(figures))
    failed = [c for c in aims if not c.passed]
    where = f'{scenario} {mode}: stall at {plan.at:g} s for {plan.duration:g} s'
    if figures is None:
        aim_part = (f'no controller stall in the bag (no {MIN_STALL_STEPS} consecutive '
                    f'unanswered steps)')
    else:
        aim_part = ', '.join(c.text for c in (failed or aims))
    shown = []
    for check in health_checks(counts, thresholds):
        label = check.name.replace('_', ' ')  # missed, latency p99, overruns
        shown.append(f'{label} not measured' if check.value is None else
                     f'{label} {_shown(check.value, check.unit, check.count)}')
    ok = not failed
    line = (f'{PROG}: {"PASS" if ok else "FAIL"}  {where}; {aim_part}; health not judged: '
            f'{", ".join(shown)}')
    return Verdict(ok, line, thresholds=thresholds, aims=aims)


def incomplete_verdict(scenario: str, mode: str, reason: str, *, interrupted: bool = False,
                       thresholds: Thresholds = DEFAULT_THRESHOLDS) -> Verdict:
    """
    Return the verdict of a run that did not complete: not judged on bands or health.

    :param reason: why, in a few words (the first clause of the failure).
    :param interrupted: the run was interrupted (``INTERRUPTED`` instead of ``FAIL``).
    """
    word = 'INTERRUPTED' if interrupted else 'FAIL'
    return Verdict(False, f'{PROG}: {word}  {scenario} {mode}: {reason}; not judged',
                   thresholds=thresholds, reason=reason)


def short_reason(failure: str) -> str:
    """Return the first clause of a failure (``the controller node died (killed by ...)``)."""
    return failure.splitlines()[0].split('; ')[0].rstrip(':') if failure else 'failed'
