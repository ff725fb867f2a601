"""
Study files: a base scenario, the parameters to vary and how to sample them (docs/studies.md).

A study is plain YAML, read by :func:`load_study` into a :class:`Study` (every key checked, with
the reason of a refusal). :meth:`Study.samples` draws the table of varied values, one row per
run, from the study's seed alone (grid or Monte-Carlo; a Monte-Carlo parameter's values depend
on the seed and its name, not on the order of the file), so a resumed or distributed study
sees the same runs; :meth:`Study.scenario_for` builds run i's :class:`..scenarios.Scenario`.

Parameter names (:data:`ARM_PARAMETERS`, :data:`JOINT_PARAMETERS`): the plant's data are
*factors* of the base scenario's value (``mass_1: {range: [0.7, 1.3]}`` is +-30 % on link 1's
mass); everything else is an absolute value in SI units (``d_max`` N m, ``offset_x`` m,
``lam_x`` 1/s, ...), ``seed`` an integer.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from dataclasses import field
from dataclasses import replace
import hashlib
import itertools
import json
import math
from pathlib import Path
from typing import Any
import zlib

import numpy as np
from robust_adaptive_control.batch.batch_runs import BATCHED_LAWS
from robust_adaptive_control.control.cartesian import CartesianGains
from robust_adaptive_control.control.mrac import MracGains
from robust_adaptive_control.control.pd import PdArmGains
from robust_adaptive_control.control.pd import PdJointGains
from robust_adaptive_control.scenarios import build_law
from robust_adaptive_control.scenarios import build_plant
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.scenarios import Scenario
from robust_adaptive_control.settings import read_yaml
from robust_adaptive_control.studies.results import scalar_metric_names

SAMPLINGS = ('monte_carlo', 'grid')
STATISTICS = ('max', 'p50', 'p90', 'p95', 'p99', 'mean')
KINDS = ('range', 'values', 'integers')
MAX_RUNS = 10_000_000

_ARM_PLANT = {f'{what}_{i + 1}': (field_name, i) for what, field_name in
              (('mass', 'masses'), ('com', 'com'), ('inertia', 'inertias'),
               ('friction', 'friction'))
              for i in range(3)}
_JOINT_PLANT = {name: (name, None) for name in ('alpha0', 'alpha1', 'beta', 'f_v', 'f_c')}
_RUN = ('d_max', 'seed')
_ARM_RUN = ('offset_x', 'offset_y', 'q3_0')
_JOINT_RUN = ('th0', 'w0')
# gain parameter -> (gains field, element index or None for a scalar, or 'all' for every element)
_CARTESIAN_GAINS = {'lam_x': ('lam', 0), 'lam_y': ('lam', 1), 'k_x': ('k', 0), 'k_y': ('k', 1),
                    'gamma': ('gamma', 'all'), 'sigma': ('sigma', None), 'eps': ('eps', None),
                    'torque_limit': ('torque_limit', None),
                    **{f'gamma_{i}': ('gamma', i) for i in range(5)}}
_PD_ARM_GAINS = {name: _CARTESIAN_GAINS[name] for name in
                 ('lam_x', 'lam_y', 'k_x', 'k_y', 'torque_limit')}
_MRAC_GAINS = {'gamma': ('gamma', 'all'), 'f_max': ('f_max', None), 'phi': ('phi', None),
               'a0': ('a0', None), 'a1': ('a1', None), 'b': ('b', None),
               'torque_limit': ('torque_limit', None),
               **{f'gamma_{i}': ('gamma', i) for i in range(3)}}
_PD_JOINT_GAINS = {name: (name, None) for name in ('kp', 'kd', 'a0', 'a1', 'b', 'torque_limit')}
GAINS = {('arm', 'cartesian'): (CartesianGains, _CARTESIAN_GAINS),
         ('arm', 'pd'): (PdArmGains, _PD_ARM_GAINS),
         ('joint', 'mrac'): (MracGains, _MRAC_GAINS),
         ('joint', 'pd'): (PdJointGains, _PD_JOINT_GAINS)}
ARM_PARAMETERS = (*_ARM_PLANT, *_RUN, *_ARM_RUN, *_CARTESIAN_GAINS)
JOINT_PARAMETERS = (*_JOINT_PLANT, *_RUN, *_JOINT_RUN, *_MRAC_GAINS, 'kp', 'kd')
DEFAULT_OBJECTIVE = {'arm': 'error_rms_after_2s', 'joint': 'error_rms_after_20s'}
# the metrics' windows (analysis.metrics): a run must be longer for the metric to have a value
WINDOWS = {'error_rms_after_2s': 2.0, 'error_max_after_2s': 2.0, 'error_rms_after_20s': 20.0,
           'error_max_after_100s': 100.0}
_INTEGER_PARAMETERS = ('seed',)
_NON_NEGATIVE = ('d_max',)


@dataclass(frozen=True)
class Parameter:
    """
    One varied parameter.

    :param name: its name (:data:`ARM_PARAMETERS` / :data:`JOINT_PARAMETERS`).
    :param kind: ``range`` (uniform in [low, high]; a grid takes ``points`` values), ``values``
        (one of a list) or ``integers`` (an integer in [low, high]).
    :param low: lower bound (range, integers).
    :param high: upper bound (range, integers).
    :param values: the list (values).
    :param points: grid points of a range (>= 2), None outside a grid.
    """

    name: str
    kind: str
    low: float = math.nan
    high: float = math.nan
    values: tuple[float, ...] = ()
    points: int | None = None

    def count(self) -> int:
        """Return the number of grid values of this parameter (without building them)."""
        if self.kind == 'values':
            return len(self.values)
        if self.kind == 'integers':
            return int(self.high) - int(self.low) + 1
        return int(self.points or 0)

    def grid(self) -> np.ndarray:
        """Return the grid values of this parameter."""
        if self.kind == 'values':
            return np.asarray(self.values, dtype=float)
        if self.kind == 'integers':
            return np.arange(int(self.low), int(self.high) + 1, dtype=float)
        if self.points is None:
            raise ValueError(f'parameter {self.name!r}: a grid over a range needs "points"')
        return np.linspace(self.low, self.high, self.points)

    def draw(self, rng: np.random.Generator, runs: int) -> np.ndarray:
        """Return ``runs`` Monte-Carlo samples of this parameter."""
        if self.kind == 'values':
            return rng.choice(np.asarray(self.values, dtype=float), runs)
        if self.kind == 'integers':
            return rng.integers(int(self.low), int(self.high), runs, endpoint=True).astype(float)
        return rng.uniform(self.low, self.high, runs)


@dataclass(frozen=True)
class TuneSpec:
    """
    The ``tune:`` section: which gains to tune and against what.

    :param parameters: the gains to search, with their ranges (gain parameters only).
    :param trials: optimiser trials (>= 1).
    :param statistic: what of the objective over the uncertainty set is minimised: ``max``
        (the worst case), ``p50`` .. ``p99`` or ``mean``.
    :param torque_limit: every run's peak torque must stay at or below it (N m).
    :param seed: the optimiser's seed.
    """

    parameters: tuple[Parameter, ...]
    trials: int = 30
    statistic: str = 'max'
    torque_limit: float = 50.0
    seed: int = 0


@dataclass(frozen=True)
class Study:
    """
    A checked study file.

    :param name: the study's name (file names, the progress bar).
    :param scenario: the base scenario's name (:func:`..scenarios.scenario_names`).
    :param sampling: ``monte_carlo`` or ``grid``.
    :param runs: number of runs (Monte-Carlo; a grid's is the product of its axes).
    :param seed: the sampling seed.
    :param parameters: the varied parameters, in file order.
    :param fixed: parameter values applied to every run before the varied ones.
    :param duration: simulated time per run (s); None for the scenario's.
    :param chunk_size: runs per task (a task is the unit that is distributed and resumed).
    :param objective: the metric whose largest value is the worst case.
    :param heatmap: the two parameters of the heat map; None for the first two.
    :param tune: the ``tune:`` section, or None.
    :param source: the file's mapping as read (kept in the output folder).
    """

    name: str
    scenario: str
    sampling: str
    runs: int
    seed: int
    parameters: tuple[Parameter, ...]
    fixed: Mapping[str, float] = field(default_factory=dict)
    duration: float | None = None
    chunk_size: int = 100
    objective: str = ''
    heatmap: tuple[str, str] | None = None
    tune: TuneSpec | None = None
    source: Mapping[str, Any] = field(default_factory=dict)

    @property
    def base(self) -> Scenario:
        """The base scenario (duration as studied)."""
        base = get_scenario(self.scenario)
        return base if self.duration is None else replace(base, duration=self.duration)

    @property
    def names(self) -> tuple[str, ...]:
        """The varied parameters' names."""
        return tuple(p.name for p in self.parameters)

    def fingerprint(self) -> str:
        """Return a hash of what decides the runs and their metrics (not name, objective, tune)."""
        decisive = {k: v for k, v in self.source.items()
                    if k not in ('name', 'objective', 'tune', 'heatmap')}
        decisive['order'] = list(self.names)  # a grid's run order follows the file's order
        text = json.dumps(decisive, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def samples(self) -> dict[str, np.ndarray]:
        """Return the varied values of every run, ``{name: array (runs,)}``, from the seed."""
        if self.sampling == 'grid':
            axes = [p.grid() for p in self.parameters]
            rows = np.array(list(itertools.product(*axes)), dtype=float).reshape(
                -1, len(axes))
            return {name: rows[:, i].copy() for i, name in enumerate(self.names)}
        # One stream per parameter, from the seed and its name: the file's order does not matter.
        return {p.name: p.draw(np.random.default_rng([self.seed, zlib.crc32(p.name.encode())]),
                               self.runs) for p in self.parameters}

    def scenario_for(self, values: Mapping[str, float]) -> Scenario:
        """Return the run with these varied values (on top of ``fixed``), validated by the law."""
        return apply(self.base, {**self.fixed, **values})


def _number(study: str, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value):
        raise ValueError(f'study {study!r}: {where} must be a finite number (got {value!r})')
    return float(value)


def _integer(study: str, where: str, value: Any, low: int, high: int | None = None) -> int:
    """Return ``value`` checked to be an integer in ``low .. high`` (no bound: None)."""
    if (isinstance(value, bool) or not isinstance(value, int) or value < low
            or (high is not None and value > high)):
        bound = f'in {low} .. {high}' if high is not None else f'>= {low}'
        raise ValueError(f'study {study!r}: {where} must be an integer {bound} (got {value!r})')
    return value


def _parameter(study: str, name: str, spec: Any, model: str, sampling: str,
               allowed: tuple[str, ...]) -> Parameter:
    if name not in allowed:
        raise ValueError(f'study {study!r}: unknown parameter {name!r} for the {model}; choose '
                         f'from {", ".join(allowed)}')
    if not isinstance(spec, Mapping):
        raise ValueError(f'study {study!r}: parameter {name!r} needs a mapping such as '
                         f'{{range: [low, high]}} (got {spec!r})')
    kinds = [k for k in KINDS if k in spec]
    extra = set(spec) - {*KINDS, 'points'}
    if len(kinds) != 1 or extra:
        raise ValueError(f'study {study!r}: parameter {name!r} takes exactly one of '
                         f'{", ".join(KINDS)} (and "points" for a grid range); got '
                         f'{sorted(spec)}')
    kind = kinds[0]
    if 'points' in spec and (kind != 'range' or sampling != 'grid'):
        raise ValueError(f'study {study!r}: {name}.points belongs to a range of a grid study '
                         f'(here: {kind}, {sampling}); drop it')
    body = spec[kind]
    if not isinstance(body, (list, tuple)) or not body:
        raise ValueError(f'study {study!r}: {name}.{kind} must be a non-empty list')
    where = f'{name}.{kind}'
    if kind == 'values':
        values = tuple(_number(study, where, v) for v in body)
        if name in _INTEGER_PARAMETERS and any(v != int(v) or v < 0 for v in values):
            raise ValueError(f'study {study!r}: {where} must be non-negative integers')
        if name in _NON_NEGATIVE and min(values) < 0.0:
            raise ValueError(f'study {study!r}: {where} must be >= 0 (got {min(values)})')
        return Parameter(name, kind, values=values)
    if len(body) != 2:
        raise ValueError(f'study {study!r}: {where} must be [low, high] (got {body!r})')
    low, high = (_number(study, where, v) for v in body)
    if not low <= high:
        raise ValueError(f'study {study!r}: {where} needs low <= high (got {low}, {high})')
    if kind == 'integers' and (low != int(low) or high != int(high)):
        raise ValueError(f'study {study!r}: {where} bounds must be integers')
    points = spec.get('points')
    if points is not None and (isinstance(points, bool) or not isinstance(points, int)
                               or points < 2):
        raise ValueError(f'study {study!r}: {name}.points must be an integer >= 2 '
                         f'(got {points!r})')
    if name in _INTEGER_PARAMETERS and kind == 'range':
        raise ValueError(f'study {study!r}: {name} is an integer: use {{integers: [low, high]}} '
                         f'or {{values: [...]}}')
    if name in _NON_NEGATIVE and low < 0.0:
        raise ValueError(f'study {study!r}: {where} must be >= 0 (got {low})')
    if sampling == 'grid' and kind == 'range' and points is None:
        raise ValueError(f'study {study!r}: a grid over the range of {name!r} needs "points"')
    return Parameter(name, kind, low, high, points=points)


def _parameters(study: str, section: Any, what: str, model: str, sampling: str,
                allowed: tuple[str, ...]) -> tuple[Parameter, ...]:
    if not isinstance(section, Mapping) or not section:
        raise ValueError(f'study {study!r}: "{what}" must be a non-empty mapping of parameter '
                         f'names to their ranges')
    return tuple(_parameter(study, str(k), v, model, sampling, allowed)
                 for k, v in section.items())


def allowed_parameters(scenario: Scenario) -> tuple[str, ...]:
    """Return the parameter names a study of this scenario may vary."""
    _, gains = GAINS[(scenario.model, scenario.law)]
    if scenario.model == 'arm':
        return (*_ARM_PLANT, *_RUN, *_ARM_RUN, *gains)
    return (*_JOINT_PLANT, *_RUN, *_JOINT_RUN, *gains)


def gain_parameters(scenario: Scenario) -> tuple[str, ...]:
    """Return the gain parameter names of this scenario's law."""
    return tuple(GAINS[(scenario.model, scenario.law)][1])


_KEYS = {'name', 'scenario', 'sampling', 'runs', 'seed', 'parameters', 'fixed', 'duration',
         'chunk_size', 'objective', 'heatmap', 'tune'}
_TUNE_KEYS = {'parameters', 'trials', 'statistic', 'torque_limit', 'seed'}


def parse_study(data: Any, default_name: str = 'study') -> Study:
    """
    Check a study mapping (a parsed YAML file) and return the :class:`Study`.

    :raises ValueError: any key that is missing, unknown or out of range, with the reason.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f'a study file holds a mapping (got {type(data).__name__})')
    name = str(data.get('name', default_name))
    unknown = set(data) - _KEYS
    if unknown:
        raise ValueError(f'study {name!r}: unknown keys {sorted(unknown)}; allowed: '
                         f'{", ".join(sorted(_KEYS))}')
    if 'scenario' not in data:
        raise ValueError(f'study {name!r}: "scenario" (the base scenario) is missing')
    base = get_scenario(str(data['scenario']))
    if base.law not in BATCHED_LAWS or base.failure is not None:
        raise ValueError(f'study {name!r}: scenario {base.name!r} (law {base.law!r}) cannot be '
                         f'batched; studies cover the laws {", ".join(BATCHED_LAWS)}')
    sampling = str(data.get('sampling', 'monte_carlo'))
    if sampling not in SAMPLINGS:
        raise ValueError(f'study {name!r}: sampling must be one of {", ".join(SAMPLINGS)} '
                         f'(got {sampling!r})')
    allowed = allowed_parameters(base)
    parameters = _parameters(name, data.get('parameters'), 'parameters', base.model, sampling,
                             allowed)
    _check_factors(name, base, [p.name for p in parameters])
    if sampling == 'grid':
        if 'runs' in data:
            raise ValueError(f'study {name!r}: a grid has as many runs as points; drop "runs"')
        runs = math.prod(p.count() for p in parameters)
    else:
        runs = _integer(name, '"runs"', data.get('runs'), 1, MAX_RUNS)
    if runs > MAX_RUNS:
        raise ValueError(f'study {name!r}: {runs} runs is more than {MAX_RUNS}')
    seed = _integer(name, '"seed"', data.get('seed', 0), 0)
    chunk = _integer(name, '"chunk_size"', data.get('chunk_size', 100), 1)
    fixed_section = data.get('fixed', {}) or {}
    if not isinstance(fixed_section, Mapping):
        raise ValueError(f'study {name!r}: "fixed" must map parameter names to values')
    fixed = {}
    for key, value in fixed_section.items():
        if key not in allowed:
            raise ValueError(f'study {name!r}: unknown fixed parameter {key!r}; choose from '
                             f'{", ".join(allowed)}')
        value = _number(name, f'fixed.{key}', value)
        if key in _INTEGER_PARAMETERS and (value != int(value) or value < 0):
            raise ValueError(f'study {name!r}: fixed.{key} must be a non-negative integer '
                             f'(got {value})')
        if key in _NON_NEGATIVE and value < 0.0:
            raise ValueError(f'study {name!r}: fixed.{key} must be >= 0 (got {value})')
        fixed[str(key)] = value
    _check_factors(name, base, list(fixed))
    twice = sorted(set(fixed) & {p.name for p in parameters})
    if twice:
        raise ValueError(f'study {name!r}: {", ".join(twice)} is both fixed and varied; give it '
                         f'in one of the two')
    duration = data.get('duration')
    if duration is not None:
        duration = _number(name, 'duration', duration)
        if duration <= 0.0:
            raise ValueError(f'study {name!r}: "duration" must be positive (got {duration} s)')
    objective = str(data.get('objective', DEFAULT_OBJECTIVE[base.model]))
    window = WINDOWS.get(objective)
    length = base.duration if duration is None else duration
    last = (max(1, round(length / base.dt)) - 1) * base.dt  # the last sample's time
    if window is not None and not last >= window - 1e-9:
        raise ValueError(f'study {name!r}: the objective {objective} needs samples at or after '
                         f'{window:g} s (the last sample of a {length:g} s run is at {last:g} s)')
    available = available_metrics(base)
    if objective not in available:
        raise ValueError(f'study {name!r}: objective {objective!r} is not a metric of '
                         f'{base.name!r} (law {base.law}); choose from {", ".join(available)}')
    names = [p.name for p in parameters]
    heatmap = data.get('heatmap')
    if heatmap is not None:
        if (not isinstance(heatmap, (list, tuple)) or len(heatmap) != 2
                or any(h not in names for h in heatmap) or heatmap[0] == heatmap[1]):
            raise ValueError(f'study {name!r}: "heatmap" must name two different varied '
                             f'parameters (got {heatmap!r})')
        heatmap = (str(heatmap[0]), str(heatmap[1]))
    tune = _tune(name, data.get('tune'), base)
    if tune is not None:
        _check_tuned(name, base, [*names, *fixed], [p.name for p in tune.parameters])
    study = Study(name=name, scenario=base.name, sampling=sampling, runs=int(runs), seed=seed,
                  parameters=parameters, fixed=fixed, duration=duration, chunk_size=chunk,
                  objective=objective, heatmap=heatmap,
                  tune=tune, source=dict(data))
    first = study.scenario_for(first_values(study))
    build_plant(first)  # the plant and the law accept a first run
    build_law(first)
    return study


def available_metrics(scenario: Scenario) -> tuple[str, ...]:
    """Return the metric columns that have a value for this scenario's law and split."""
    out = []
    for metric in scalar_metric_names(scenario.model):
        if metric.startswith(('theta_hat_final_',)) and scenario.law != 'cartesian':
            continue
        if metric.startswith('gains_final_') and scenario.law != 'mrac':
            continue
        if metric.startswith('torque_peak_') and metric[-1].isdigit() and (
                int(metric[-1]) >= len(scenario.real.active)):
            continue
        if metric.startswith('passive_') and not scenario.real.passive_indices:
            continue
        out.append(metric)
    return tuple(out)


def _check_tuned(study: str, base: Scenario, given: list[str], tuned: list[str]) -> None:
    """Refuse a tuned gain that the uncertainty set also sets (by alias too), and a limit."""
    _, gain_map = GAINS[(base.model, base.law)]
    if 'torque_limit' in given:
        raise ValueError(f'study {study!r}: with "tune", the torque limit is tune.torque_limit, '
                         f'a constraint; drop torque_limit from parameters and fixed')
    for t in tuned:
        field_t, index_t = gain_map[t]
        for g in given:
            if g not in gain_map:
                continue
            field_g, index_g = gain_map[g]
            if field_g == field_t and (index_g == index_t or 'all' in (index_g, index_t)
                                       or None in (index_g, index_t)):
                raise ValueError(f'study {study!r}: {t} is tuned and {g} sets the same gain in '
                                 f'the uncertainty set; a gain is either varied or tuned')


def _check_factors(study: str, base: Scenario, names: list[str]) -> None:
    """Refuse a factor on plant data that is zero in the base scenario (it would do nothing)."""
    plant = _ARM_PLANT if base.model == 'arm' else _JOINT_PLANT
    for name in names:
        if name not in plant:
            continue
        field_name, index = plant[name]
        value = getattr(base.real, field_name)
        value = value if index is None else (value[index] if len(value) > index else 0.0)
        if value == 0.0:
            raise ValueError(f"study {study!r}: {name} is a factor of the base scenario's value, "
                             f'which is 0 in {base.name!r}: the factor would change nothing')


def first_values(study: Study) -> dict[str, float]:
    """Return the values of run 0 (to check that the law accepts a run before any is started)."""
    return {p.name: float(p.grid()[0] if p.kind != 'range' else p.low)
            for p in study.parameters}


def _tune(name: str, section: Any, base: Scenario) -> TuneSpec | None:
    if section is None:
        return None
    if not isinstance(section, Mapping):
        raise ValueError(f'study {name!r}: "tune" must be a mapping')
    unknown = set(section) - _TUNE_KEYS
    if unknown:
        raise ValueError(f'study {name!r}: unknown tune keys {sorted(unknown)}; allowed: '
                         f'{", ".join(sorted(_TUNE_KEYS))}')
    gains = gain_parameters(base)
    parameters = _parameters(name, section.get('parameters'), 'tune.parameters', base.model,
                             'monte_carlo', tuple(g for g in gains if g != 'torque_limit'))
    trials = _integer(name, 'tune.trials', section.get('trials', 30), 1)
    statistic = str(section.get('statistic', 'max'))
    if statistic not in STATISTICS:
        raise ValueError(f'study {name!r}: tune.statistic must be one of '
                         f'{", ".join(STATISTICS)} (got {statistic!r})')
    limit = _number(name, 'tune.torque_limit', section.get('torque_limit', 50.0))
    if limit <= 0.0:
        raise ValueError(f'study {name!r}: tune.torque_limit must be positive (got {limit})')
    seed = _integer(name, 'tune.seed', section.get('seed', 0), 0)
    return TuneSpec(parameters, trials, statistic, limit, seed)


def load_study(path: str | Path) -> Study:
    """
    Read and check a study file.

    :raises ValueError: the file cannot be read, is not YAML, or does not check out.
    """
    path = Path(path)
    return parse_study(read_yaml(path, 'the study file'), default_name=path.stem)


def apply(base: Scenario, values: Mapping[str, float]) -> Scenario:
    """
    Return the base scenario with the named values applied (plant data as factors).

    :raises ValueError: an unknown name, or values the plant or the law refuse.
    """
    changes: dict[str, Any] = {}
    real = base.real
    gains_type, gain_map = GAINS[(base.model, base.law)]
    gains = base.gains if base.gains is not None else gains_type()
    gain_changes: dict[str, Any] = {}
    plant = _ARM_PLANT if base.model == 'arm' else _JOINT_PLANT
    plant_changes: dict[str, Any] = {}
    for name, value in values.items():
        value = float(value)
        if name in plant:
            field_name, index = plant[name]
            current = plant_changes.get(field_name, getattr(real, field_name))
            if index is None:
                plant_changes[field_name] = current * value
            else:
                current = list(current) if current else [0.0] * 3
                current[index] = current[index] * value
                plant_changes[field_name] = tuple(current)
        elif name == 'd_max':
            changes['d_max'] = value
        elif name == 'seed':
            if value != int(value) or value < 0:
                raise ValueError(f'seed must be a non-negative integer (got {value})')
            changes['seed'] = int(value)
        elif name in ('offset_x', 'offset_y'):
            offset = list(changes.get('initial_offset', base.initial_offset))
            offset[0 if name == 'offset_x' else 1] = value
            changes['initial_offset'] = tuple(offset)
        elif name == 'q3_0':
            changes['q3_0'] = value
        elif name in ('th0', 'w0'):
            x0 = list(changes.get('joint_initial', base.joint_initial))
            x0[0 if name == 'th0' else 1] = value
            changes['joint_initial'] = tuple(x0)
        elif name in gain_map:
            field_name, index = gain_map[name]
            if index is None:
                gain_changes[field_name] = value
            else:
                current = list(gain_changes.get(field_name, getattr(gains, field_name)))
                if index == 'all':
                    current = [value] * len(current)
                else:
                    current[index] = value
                gain_changes[field_name] = tuple(current)
        else:
            raise ValueError(f'unknown study parameter {name!r}')
    if plant_changes:
        changes['real'] = replace(real, **plant_changes)
    if gain_changes:
        changes['gains'] = replace(gains, **gain_changes)
    return replace(base, **changes)
