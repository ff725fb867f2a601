"""Study files: the checks with their reasons, deterministic sampling, applying the values."""

from pathlib import Path

import numpy as np
import pytest
from robust_adaptive_control.scenarios import get_scenario
from robust_adaptive_control.studies.study import apply
from robust_adaptive_control.studies.study import load_study
from robust_adaptive_control.studies.study import parse_study
import yaml

EXAMPLE = Path(__file__).resolve().parents[1] / 'studies' / 'arm_inertia_30pct.yaml'


def _study(**changes):
    data = {'name': 't', 'scenario': 'arm_default', 'runs': 20, 'seed': 3,
            'parameters': {'mass_1': {'range': [0.7, 1.3]}, 'seed': {'integers': [0, 9]}}}
    data.update(changes)
    return data


@pytest.mark.parametrize('path', sorted(EXAMPLE.parent.glob('*.yaml')), ids=lambda p: p.name)
def test_every_shipped_study_file_loads(path):
    study = load_study(path)
    assert study.runs >= 1 and study.names
    assert study.name == path.stem


def test_the_example_study_loads():
    study = load_study(EXAMPLE)
    assert study.runs == 1000 and study.scenario == 'arm_default'
    # every inertial parameter of the three links
    assert set(study.names) >= {f'{w}_{i}' for w in ('mass', 'com', 'inertia') for i in (1, 2, 3)}
    assert study.tune is not None and study.tune.statistic == 'max'


def test_monte_carlo_samples_depend_on_the_seed_alone():
    a = parse_study(_study()).samples()
    b = parse_study(_study()).samples()
    c = parse_study(_study(seed=4)).samples()
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a['mass_1'], c['mass_1'])
    assert a['mass_1'].min() >= 0.7 and a['mass_1'].max() <= 1.3
    assert set(a['seed']) <= set(range(10)) and len(a['mass_1']) == 20
    swapped = _study(parameters=dict(reversed(list(_study()['parameters'].items()))))
    d = parse_study(swapped).samples()
    assert all(np.array_equal(a[k], d[k]) for k in a)  # the file's order does not matter


def test_grid_sampling_is_the_product_of_its_axes():
    data = _study(sampling='grid', parameters={
        'mass_3': {'range': [0.8, 1.2], 'points': 3}, 'lam_x': {'values': [5.0, 10.0]}})
    del data['runs']
    study = parse_study(data)
    assert study.runs == 6
    samples = study.samples()
    pairs = set(zip(samples['mass_3'], samples['lam_x'], strict=True))
    assert pairs == {(m, lam) for m in (0.8, 1.0, 1.2) for lam in (5.0, 10.0)}


@pytest.mark.parametrize(('changes', 'reason'), [
    ({'scenario': 'nope'}, 'unknown scenario'),
    ({'scenario': 'arm_failure_joint3'}, 'cannot be batched'),
    ({'runs': 0}, '"runs" must be an integer'),
    ({'runs': True}, '"runs" must be an integer'),
    ({'sampling': 'latin'}, 'sampling must be one of'),
    ({'parameters': {}}, 'non-empty mapping'),
    ({'parameters': {'mass_9': {'range': [0.7, 1.3]}}}, "unknown parameter 'mass_9'"),
    ({'parameters': {'th0': {'range': [0.0, 1.0]}}}, "unknown parameter 'th0' for the arm"),
    ({'parameters': {'mass_1': {'range': [1.3, 0.7]}}}, 'low <= high'),
    ({'parameters': {'mass_1': {'range': [0.7]}}}, r'\[low, high\]'),
    ({'parameters': {'mass_1': {'range': [0.7, 'x']}}}, 'finite number'),
    ({'parameters': {'mass_1': {'range': [0.7, 1.3], 'values': [1]}}}, 'exactly one of'),
    ({'parameters': {'mass_1': [0.7, 1.3]}}, 'needs a mapping'),
    ({'sampling': 'grid', 'runs': None}, 'needs "points"'),
    ({'sampling': 'grid', 'runs': None, 'parameters': {'mass_1': {'values': [1.0]}},
      'fixed': {'mass_1': 1.0}}, 'both fixed and varied'),
    ({'chunk_size': 0}, 'chunk_size'),
    ({'objective': 'speed'}, "objective 'speed' is not a metric"),
    ({'heatmap': ['mass_1', 'mass_1']}, 'two different varied parameters'),
    ({'colour': 'red'}, 'unknown keys'),
    ({'fixed': {'lam_x': 5000.0}}, 'K \\+ Lambda'),
    ({'tune': {'parameters': {'mass_1': {'range': [1, 2]}}}}, "unknown parameter 'mass_1'"),
    ({'tune': {'statistic': 'p101', 'parameters': {'lam_x': {'range': [5, 20]}}}},
     'tune.statistic'),
    ({'parameters': {'seed': {'range': [0, 100]}}}, 'seed is an integer'),
    ({'parameters': {'seed': {'values': [1, 2.5]}}}, 'non-negative integers'),
    ({'parameters': {'d_max': {'range': [-0.1, 0.1]}}}, 'must be >= 0'),
    ({'parameters': {'friction_1': {'range': [0.5, 2.0]}}}, 'which is 0'),
    ({'duration': 1.5}, 'needs samples at or after 2 s'),
    ({'duration': 2.0004}, 'the last sample of a 2.0004 s run is at 1.999 s'),
    ({'parameters': {'lam_x': {'range': [5, 20]}},
      'tune': {'parameters': {'lam_x': {'range': [5, 20]}}}}, 'either varied or tuned'),
    ({'parameters': {'gamma': {'range': [1, 2]}},
      'tune': {'parameters': {'gamma_0': {'range': [0.5, 3]}}}}, 'gamma_0 is tuned and gamma'),
    ({'fixed': {'torque_limit': 5.0},
      'tune': {'parameters': {'lam_x': {'range': [5, 20]}}}}, 'tune.torque_limit, a constraint'),
    ({'fixed': {'d_max': -1.0}}, 'fixed.d_max must be >= 0'),
    ({'fixed': {'seed': 1.5}}, 'fixed.seed must be a non-negative integer'),
    ({'fixed': {'friction_1': 2.0}}, 'which is 0'),
    ({'fixed': {'mass_1': 1.1}}, 'both fixed and varied'),
    ({'scenario': 'arm_pd', 'objective': 'theta_hat_final_0'}, "not a metric of 'arm_pd'"),
    ({'objective': 'torque_peak_2'}, "not a metric of 'arm_default'"),
    ({'parameters': {'mass_1': {'range': [0.7, 1.3], 'points': 3}}}, 'points belongs to'),
    ({'sampling': 'grid', 'runs': None, 'parameters': {'seed': {'integers': [0, 10**10]}}},
     'more than 10000000'),
    ({'parameters': {'offset_x': {'range': [3.0, 4.0]}}}, 'out of reach'),
])
def test_bad_studies_are_refused_with_the_reason(changes, reason):
    data = _study(**changes)
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(ValueError, match=reason):
        parse_study(data)


def test_bad_files_give_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match='cannot read the study file'):
        load_study(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: [unclosed\n')
    with pytest.raises(ValueError, match='not valid YAML'):
        load_study(bad)
    bad.write_text('- a list\n')
    with pytest.raises(ValueError, match='holds a mapping'):
        load_study(bad)


def test_apply_scales_plant_data_and_sets_gains_and_initial_errors():
    base = get_scenario('arm_default')
    run = apply(base, {'mass_2': 1.2, 'inertia_3': 0.8, 'com_3': 1.1, 'lam_y': 7.0,
                       'gamma': 3.0, 'd_max': 0.05, 'seed': 12.0, 'offset_y': 0.01,
                       'q3_0': 1.4})
    assert run.real.masses[1] == pytest.approx(base.real.masses[1] * 1.2, rel=1e-15)
    assert run.real.masses[0] == base.real.masses[0]
    assert run.real.inertias[2] == pytest.approx(base.real.inertias[2] * 0.8, rel=1e-15)
    assert run.real.com[2] == pytest.approx(base.real.com[2] * 1.1, rel=1e-15)
    assert run.real.com[:2] == base.real.com[:2]
    assert run.nominal == base.nominal  # the controller's model stays
    assert run.gains.lam == (10.0, 7.0) and run.gains.gamma == (3.0,) * 5
    assert (run.d_max, run.seed, run.initial_offset, run.q3_0) == (0.05, 12, (0.05, 0.01), 1.4)
    joint = apply(get_scenario('mrac_default'), {'beta': 0.5, 'th0': 0.2, 'f_max': 2.0})
    assert joint.real.beta == pytest.approx(35.0) and joint.joint_initial == (0.2, 0.0)
    assert joint.gains.f_max == 2.0
    with pytest.raises(ValueError, match='seed must be a non-negative integer'):
        apply(base, {'seed': 1.5})


def test_fingerprint_follows_what_decides_the_runs():
    a = parse_study(_study())
    assert a.fingerprint() == parse_study(_study()).fingerprint()
    assert a.fingerprint() != parse_study(_study(seed=9)).fingerprint()
    tuned = _study(tune={'parameters': {'lam_x': {'range': [5, 20]}}})
    assert parse_study(tuned).fingerprint() == a.fingerprint()  # tuning does not change runs
    renamed = _study(name='other', objective='settle_time_1cm')
    assert parse_study(renamed).fingerprint() == a.fingerprint()  # nor do name and objective
    assert yaml.safe_load(EXAMPLE.read_text())['name'] == load_study(EXAMPLE).name
