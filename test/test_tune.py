"""Gain tuning: the constrained search, the parameter file, and its check in the ROS loop."""

import signal
import subprocess
import sys

import pytest
from robust_adaptive_control.analysis.metrics import metrics
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.studies.study import parse_study
from robust_adaptive_control.studies.sweep import Executor
from robust_adaptive_control.studies.tune import baseline_better
from robust_adaptive_control.studies.tune import params_file
from robust_adaptive_control.studies.tune import PENALTY
from robust_adaptive_control.studies.tune import tune
from robust_adaptive_control.studies.tune import tuned_scenario
from robust_adaptive_control.studies.tune import TuneOutcome
import yaml

STUDY = {'name': 'tune_small', 'scenario': 'arm_default', 'runs': 6, 'seed': 1,
         'chunk_size': 3, 'duration': 2.5,
         'parameters': {'mass_1': {'range': [0.7, 1.3]}, 'inertia_3': {'range': [0.7, 1.3]}},
         'tune': {'trials': 5, 'torque_limit': 50.0, 'seed': 2,
                  'parameters': {'lam_x': {'range': [6.0, 14.0]},
                                 'k_y': {'range': [6.0, 14.0]}}}}


def test_tune_keeps_the_best_feasible_trial():
    study = parse_study(STUDY)
    outcome = tune(study, Executor(workers=0))
    assert len(outcome.trials) == 5
    feasible = [t for t in outcome.trials if t['feasible']]
    assert feasible and outcome.value == min(t['value'] for t in feasible)
    assert outcome.gains == next(t['gains'] for t in feasible if t['value'] == outcome.value)
    assert 6.0 <= outcome.gains['lam_x'] <= 14.0 and outcome.peak <= 50.0
    assert outcome.baseline['value'] < PENALTY


def test_a_torque_limit_no_trial_meets_leaves_no_gains():
    study = parse_study(STUDY | {'tune': STUDY['tune'] | {'torque_limit': 0.5, 'trials': 3}})
    outcome = tune(study, Executor(workers=0))
    assert outcome.gains is None and not any(t['feasible'] for t in outcome.trials)


def test_an_executor_failure_ends_the_tuning_instead_of_scoring_a_trial():
    from robust_adaptive_control.studies.sweep import ExecutorError

    class Dying(Executor):
        calls = 0

        def map(self, fn, jobs, keys):
            Dying.calls += 1
            if Dying.calls > 2:  # the baseline's chunks, then the first trial's
                raise ExecutorError('every worker died')
            return super().map(fn, jobs, keys)

    with pytest.raises(ExecutorError, match='every worker died'):
        tune(parse_study(STUDY), Dying(workers=0))


def test_score_counts_unbounded_runs_and_takes_the_peak_of_every_run_that_did_not_diverge():
    import numpy as np
    from robust_adaptive_control.studies.tune import score
    study = parse_study(STUDY | {'objective': 'settle_time_1cm'})
    table = {'settle_time_1cm': np.array([0.3, np.nan, 0.4, np.nan]),
             'torque_peak_max': np.array([5.0, 900.0, 6.0, np.inf]),
             'diverged': np.array([False, False, False, True]),
             'refused': np.array(['', '', '', ''], dtype=object)}
    value, peak, unbounded = score(study, table)
    assert (value, peak, unbounded) == (PENALTY + 2, 900.0, 2)


def test_the_parameter_file_holds_the_whole_tuned_gain_vectors():
    study = parse_study(STUDY)
    params = params_file(study, {'lam_x': 7.5, 'k_y': 12.0})['/**']['ros__parameters']
    assert params['cartesian']['lambda'] == [7.5, 10.0]
    assert params['cartesian']['k'] == [10.0, 12.0]
    assert params['cartesian']['gamma'] == [2.0] * 5
    assert params['arm']['torque_limit'] == [50.0, 50.0]
    joint = parse_study({'scenario': 'mrac_default', 'runs': 2, 'parameters': {
        'beta': {'range': [0.9, 1.1]}}, 'tune': {'parameters': {'f_max': {'range': [1, 3]}}}})
    params = params_file(joint, {'f_max': 2.0})['/**']['ros__parameters']
    assert params['mrac']['f_max'] == 2.0 and params['joint']['torque_limit'] == [50.0]


def test_the_parameter_file_keeps_the_fixed_gains_and_the_law_switches():
    study = parse_study(STUDY | {'fixed': {'gamma': 0.5, 'sigma': 0.2, 'd_max': 0.1}})
    params = params_file(study, {'lam_x': 7.5})['/**']['ros__parameters']['cartesian']
    assert params['gamma'] == [0.5] * 5 and params['sigma'] == 0.2 and params['robust'] is True
    scenario = tuned_scenario(study, {'lam_x': 7.5})
    assert scenario.d_max == 0.0  # the disturbance is the uncertainty set's, not the controller's
    off = parse_study({'scenario': 'mrac_adaptation_off', 'runs': 2,
                       'parameters': {'beta': {'range': [0.9, 1.1]}},
                       'tune': {'parameters': {'f_max': {'range': [1, 3]}}}})
    mrac = params_file(off, {'f_max': 2.0})['/**']['ros__parameters']['mrac']
    assert mrac['adaptation'] is False and mrac['robust'] is True and mrac['q'] == [40.0, 40.0]


@pytest.mark.slow
@pytest.mark.ros
def test_tune_verify_reproduces_the_headless_metrics_in_the_lockstep_demo(tmp_path):
    study_file = tmp_path / 'study.yaml'
    study_file.write_text(yaml.safe_dump(STUDY | {'duration': 5.0}))
    out = tmp_path / 'out'
    proc = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.tune',
                           str(study_file), '-o', str(out), '--workers', '0', '--trials', '3',
                           '--verify'], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'verified: the lockstep demo with tuned_gains.yaml gives the headless metrics' in \
        proc.stdout
    tuned = yaml.safe_load((out / 'tuned_gains.yaml').read_text())['/**']['ros__parameters']
    gains = {'lam_x': tuned['cartesian']['lambda'][0], 'k_y': tuned['cartesian']['k'][1]}
    # The check can fail: the tuned run differs from the base gains' run by far more than the
    # 1e-5 the verification allows, so a demo that ignored the file would not pass.
    study = parse_study(STUDY | {'duration': 5.0})
    base = metrics(run_scenario(study.base))['error_rms_after_2s']
    assert abs(metrics(run_scenario(tuned_scenario(study, gains)))['error_rms_after_2s']
               - base) > 1e-3 * base


@pytest.mark.slow
def test_tune_refuses_a_study_without_a_tune_section(tmp_path):
    study_file = tmp_path / 'study.yaml'
    study_file.write_text(yaml.safe_dump({k: v for k, v in STUDY.items() if k != 'tune'}))
    proc = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.tune',
                           str(study_file), '--workers', '0'], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1
    assert proc.stderr.strip().endswith('has no "tune:" section')


@pytest.mark.slow
def test_an_interrupted_tuning_exits_130_and_writes_nothing(tmp_path):
    study_file = tmp_path / 'study.yaml'
    study_file.write_text(yaml.safe_dump(STUDY | {'runs': 60, 'chunk_size': 30, 'tune': STUDY[
        'tune'] | {'trials': 100000}}))
    out = tmp_path / 'out'
    proc = subprocess.Popen([sys.executable, '-m', 'robust_adaptive_control.cli.tune',
                             str(study_file), '-o', str(out), '--workers', '0'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stderr.readline()  # printed once the executor is up, before the trials
        assert first.startswith('tune: 100000 trials of 60 runs'), first
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert 'Traceback' not in stderr
    assert stderr.strip().splitlines()[-1] == (
        'tune: interrupted: no trial is kept (a tuning is not resumed; start it again)')
    assert not out.exists()


class _DemoInterrupted:
    """A demo process whose wait is cut by Ctrl-C; it records the signals it gets."""

    def __init__(self, *args, **kwargs):
        self.signals = []
        self.calls = 0
        _DemoInterrupted.last = self

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def communicate(self, timeout=None):
        self.calls += 1
        if self.calls == 1:
            raise KeyboardInterrupt
        return '', ''

    def send_signal(self, signum):
        self.signals.append(signum)

    def kill(self):
        self.signals.append(signal.SIGKILL)


def test_an_interrupted_verification_stops_the_demo_with_sigint_and_keeps_the_gains(
        tmp_path, monkeypatch, capsys):
    from robust_adaptive_control.cli import tune as tune_cli
    monkeypatch.setattr(tune_cli.subprocess, 'Popen', _DemoInterrupted)
    study_file = tmp_path / 'study.yaml'
    study_file.write_text(yaml.safe_dump(STUDY | {'tune': STUDY['tune'] | {'trials': 2}}))
    out = tmp_path / 'out'
    code = tune_cli.main([str(study_file), '-o', str(out), '--workers', '0', '--verify'])
    assert code == 130
    # SIGINT, as a terminal's Ctrl-C: the demo then stops its nodes (a kill would leave them).
    assert _DemoInterrupted.last.signals == [signal.SIGINT]
    assert (out / 'tuned_gains.yaml').is_file()
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f'tune: interrupted: the tuned gains are in {out / "tuned_gains.yaml"}, not verified')


@pytest.mark.parametrize(('baseline', 'better'), [
    ({'value': 0.001, 'peak': 20.0, 'unbounded': 0}, True),
    ({'value': 0.003, 'peak': 20.0, 'unbounded': 0}, False),   # scores worse
    ({'value': 0.001, 'peak': 60.0, 'unbounded': 0}, False),   # over the torque limit
    ({'value': 1001.0, 'peak': None, 'unbounded': 1}, False),  # a run diverged
])
def test_baseline_better_only_when_the_own_gains_are_feasible_and_score_lower(baseline, better):
    outcome = TuneOutcome(gains={'lam_x': 8.0}, value=0.002, peak=30.0, baseline=baseline,
                          trials=[])
    assert baseline_better(outcome, 50.0) is better
    assert not baseline_better(TuneOutcome(None, None, None, baseline, []), 50.0)
