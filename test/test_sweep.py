"""
Sweeps: results and summary files, resuming, refusals, and Dask giving the local results.

Dask: a local cluster, then a scheduler and workers started as processes with a worker killed
mid-study; both give the in-process results bit for bit.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from robust_adaptive_control.analysis.metrics import metrics
from robust_adaptive_control.scenarios import run_scenario
from robust_adaptive_control.studies import results as res
from robust_adaptive_control.studies.study import parse_study
from robust_adaptive_control.studies.sweep import chunk_path
from robust_adaptive_control.studies.sweep import evaluate
from robust_adaptive_control.studies.sweep import Executor
from robust_adaptive_control.studies.sweep import sweep
import yaml

ARM = {'name': 'small_arm', 'scenario': 'arm_default', 'runs': 12, 'seed': 5, 'chunk_size': 4,
       'duration': 2.5,
       'parameters': {'mass_2': {'range': [0.7, 1.3]}, 'inertia_3': {'range': [0.7, 1.3]},
                      'com_3': {'range': [0.7, 1.3]}, 'seed': {'integers': [0, 50]}},
       'fixed': {'d_max': 0.1}}
# Joint runs of the whole 150 s: a chunk of 30 takes about 0.3 s, long enough to kill a worker
# while it holds one.
JOINT = {'name': 'joint', 'scenario': 'mrac_default', 'runs': 240, 'seed': 2, 'chunk_size': 30,
         'parameters': {'beta': {'range': [0.7, 1.3]}, 'f_c': {'range': [0.5, 1.5]},
                        'd_max': {'range': [0.0, 0.2]}, 'seed': {'integers': [0, 1000]}}}


def assert_tables_identical(a, b):
    assert a.keys() == b.keys()
    for column in a:
        x, y = np.asarray(a[column]), np.asarray(b[column])
        assert x.dtype == y.dtype, column
        if x.dtype.kind == 'f':
            assert np.array_equal(x, y, equal_nan=True), column
        else:
            assert np.array_equal(x, y), column


@pytest.fixture(scope='module')
def arm_local(tmp_path_factory):
    study = parse_study(ARM)
    out = tmp_path_factory.mktemp('sweep') / 'arm'
    with Executor(workers=0) as executor:
        outcome = sweep(study, out, executor, csv=True, progress=False)
    return study, outcome


def test_sweep_writes_the_table_summary_and_figures(arm_local):
    study, outcome = arm_local
    out = outcome.output
    table = res.read_parquet(out / 'results.parquet')
    assert_tables_identical(table, outcome.table)
    assert list(table[res.RUN]) == list(range(12))
    samples = study.samples()
    for name in study.names:
        assert np.array_equal(table[name], samples[name])
    csv = (out / 'results.csv').read_text().splitlines()
    assert len(csv) == 13 and csv[0].startswith('"run"')
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['runs'] == 12 and summary['diverged'] == 0
    worst = int(np.argmax(table['error_rms_after_2s']))
    assert summary['worst']['run'] == worst
    assert summary['worst']['values'] == {n: float(table[n][worst]) for n in study.names}
    assert summary['percentiles']['error_rms_after_2s']['max'] == table['error_rms_after_2s'].max()
    bands = {b['quantity']: b for b in summary['bands']}
    share = np.mean(table['error_rms_after_2s'] < 0.002)
    assert bands['error_rms_after_2s']['share'] == pytest.approx(share)
    assert '## Worst case' in (out / 'summary.md').read_text()
    for name in ('objective_vs_parameters.png', 'heatmap.png', 'histogram.png'):
        assert (out / 'figures' / name).stat().st_size > 5000


def test_a_sweep_row_is_the_single_run(arm_local):
    study, outcome = arm_local
    samples = study.samples()
    for i in (0, 7):
        scenario = study.scenario_for({k: v[i] for k, v in samples.items()})
        expected = res.flatten(metrics(run_scenario(scenario)))
        for key, value in expected.items():
            assert outcome.table[key][i] == pytest.approx(value, rel=1e-9, nan_ok=True), key


class _Interrupt(Exception):
    pass


class _StopAfter(Executor):
    """An executor that stops the study after ``count`` chunks (a Ctrl-C, a lost machine)."""

    def __init__(self, count):
        super().__init__(workers=0)
        self.count = count

    def map(self, fn, jobs, keys):
        for n, item in enumerate(super().map(fn, jobs, keys)):
            if n == self.count:
                raise _Interrupt
            yield item


def test_an_interrupted_study_resumes_without_redoing_finished_chunks(arm_local, tmp_path):
    study, reference = arm_local
    out = tmp_path / 'arm'
    with pytest.raises(_Interrupt):
        sweep(study, out, _StopAfter(2), progress=False, figures=False)
    assert sorted(p.name for p in (out / 'chunks').iterdir()) == [
        'chunk_000000.parquet', 'chunk_000001.parquet']
    before = chunk_path(out, 0).stat().st_mtime_ns
    calls = []

    class Counting(Executor):
        def map(self, fn, jobs, keys):
            calls.extend(job[1] for job in jobs)
            return super().map(fn, jobs, keys)

    outcome = sweep(study, out, Counting(workers=0), progress=False, figures=False)
    assert (outcome.reused, outcome.computed) == (2, 1)
    assert calls == [8]  # only the third chunk (runs 8..11) ran again
    assert chunk_path(out, 0).stat().st_mtime_ns == before
    assert_tables_identical(outcome.table, reference.table)


def test_a_folder_of_another_study_is_refused(arm_local, tmp_path):
    study, _ = arm_local
    out = tmp_path / 'arm'
    sweep(parse_study(ARM | {'runs': 4}), out, Executor(workers=0), progress=False,
          figures=False)
    with pytest.raises(ValueError, match='holds the results of another study'):
        sweep(study, out, Executor(workers=0), progress=False, figures=False)
    (tmp_path / 'other').mkdir()
    (tmp_path / 'other' / 'notes.txt').write_text('mine')
    with pytest.raises(ValueError, match='not a study folder'):
        sweep(study, tmp_path / 'other', Executor(workers=0), progress=False, figures=False)
    assert (tmp_path / 'other' / 'notes.txt').read_text() == 'mine'


def test_runs_the_law_refuses_get_the_reason_and_the_others_run(tmp_path):
    data = ARM | {'sampling': 'grid', 'parameters': {'lam_x': {'values': [10.0, 4000.0]}}}
    del data['runs']
    study = parse_study(data)
    with Executor(workers=0) as executor:
        table = sweep(study, tmp_path / 'g', executor, progress=False, figures=False).table
    assert table['refused'][0] == '' and 'K + Lambda' in table['refused'][1]
    assert np.isfinite(table['error_rms_after_2s'][0])
    assert np.isnan(table['error_rms_after_2s'][1])
    summary = json.loads((tmp_path / 'g' / 'summary.json').read_text())
    assert summary['refused'] == 1 and summary['worst']['run'] == 0


def test_an_unreachable_start_is_a_refused_run_not_the_end_of_the_sweep(tmp_path):
    data = ARM | {'sampling': 'grid', 'parameters': {'offset_x': {'values': [0.05, 3.0]}}}
    del data['runs']
    table = sweep(parse_study(data), tmp_path / 'o', Executor(workers=0), progress=False,
                  figures=False).table
    assert table['refused'][0] == '' and 'out of reach' in table['refused'][1]


def test_figures_of_a_table_with_every_run_refused_are_none(arm_local, tmp_path):
    from robust_adaptive_control.studies.study_figures import draw_figures
    study, outcome = arm_local
    table = {k: v.copy() for k, v in outcome.table.items()}
    table['refused'] = np.asarray(['refused'] * len(table['run']), dtype=object)
    assert draw_figures(study, table, tmp_path / 'figures') == []


def test_restart_refuses_a_folder_with_other_files_before_removing_anything(tmp_path):
    out = tmp_path / 'arm'
    sweep(parse_study(ARM | {'runs': 4}), out, Executor(workers=0), progress=False,
          figures=False)
    (out / 'notes.txt').write_text('mine')
    (out / 'results.parquet.1.abc.part').write_text('cut short')
    before = sorted(p.name for p in out.rglob('*'))
    with pytest.raises(ValueError, match=r'not a study.s \(notes.txt\)'):
        sweep(parse_study(ARM), out, Executor(workers=0), progress=False, restart=True)
    assert sorted(p.name for p in out.rglob('*')) == before
    (out / 'notes.txt').unlink()
    sweep(parse_study(ARM), out, Executor(workers=0), progress=False, figures=False,
          restart=True)
    assert not list(out.glob('*.part'))


def test_restart_starts_a_changed_study_again(arm_local, tmp_path):
    out = tmp_path / 'arm'
    sweep(parse_study(ARM | {'runs': 4}), out, Executor(workers=0), progress=False,
          figures=False)
    study, reference = arm_local
    outcome = sweep(study, out, Executor(workers=0), progress=False, figures=False,
                    restart=True)
    assert (outcome.reused, outcome.computed) == (0, 3)
    assert_tables_identical(outcome.table, reference.table)


def test_an_objective_a_run_never_meets_is_its_worst_case(tmp_path):
    # settle_time_1cm is None for a run that never settles: the worst, with no value.
    data = ARM | {'objective': 'settle_time_1cm', 'runs': 3, 'chunk_size': 3,
                  'parameters': {'offset_x': {'values': [0.05]}},
                  'fixed': {'lam_x': 0.3, 'k_x': 0.3}}
    outcome = sweep(parse_study(data), tmp_path / 'o', Executor(workers=0), progress=False)
    worst = outcome.summary['worst']
    assert worst['value'] is None and worst['diverged'] is False
    assert np.isnan(outcome.table['settle_time_1cm']).all()
    assert 'never met it' in (tmp_path / 'o' / 'summary.md').read_text()


@pytest.mark.slow
def test_a_local_cluster_of_two_workers_gives_the_local_results_bit_for_bit(arm_local, tmp_path):
    """Run the sweep command on a LocalCluster of 2 workers, in its own process (as a user)."""
    study, reference = arm_local
    study_file = tmp_path / 'study.yaml'
    study_file.write_text(yaml.safe_dump(ARM))
    proc = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.sweep',
                           str(study_file), '-o', str(tmp_path / 'out'), '--workers', '2',
                           '--no-figures'], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert 'local Dask cluster, 2 worker process(es)' in proc.stderr
    table = res.read_parquet(tmp_path / 'out' / 'results.parquet')
    assert_tables_identical(table, reference.table)


DASK = Path(sys.executable).with_name('dask')  # the `dask` command of this environment


def _start(args, log):
    return subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _kill(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


@pytest.mark.slow
def test_scheduler_and_worker_processes_survive_a_killed_worker(tmp_path):
    """A `dask scheduler` and two `dask worker` processes; one worker is killed mid-study."""
    study = parse_study(JOINT)
    with Executor(workers=0) as executor:
        local = evaluate(study, executor)
    file = tmp_path / 'scheduler.json'
    log = open(tmp_path / 'dask.log', 'wb')  # noqa: SIM115 (closed in finally)
    procs = [_start(['scheduler', '--scheduler-file', str(file), '--port', '0',
                     '--no-dashboard', '--host', '127.0.0.1'], log)]
    try:
        deadline = time.monotonic() + 60
        while not file.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(file.read_text())['address']
        for _ in range(2):
            procs.append(_start(['worker', address, '--nthreads', '1', '--no-nanny',
                                 '--no-dashboard', '--host', '127.0.0.1'], log))
        killed = []
        with Executor(scheduler=address) as executor:
            client = executor.client
            client.wait_for_workers(2, timeout=60)
            pids = client.run(os.getpid)  # worker address -> its process id

            class KillOne(Executor):
                def map(self, fn, jobs, keys):
                    for n, item in enumerate(executor.map(fn, jobs, keys)):
                        if n == 0:  # the first chunk is back: kill a worker holding another
                            busy = client.processing()
                            victim = next(a for a, tasks in busy.items() if tasks)
                            os.kill(pids[victim], signal.SIGKILL)
                            killed.append(victim)
                        yield item

            table = evaluate(study, KillOne(workers=0))
            left = client.scheduler_info()['workers']
        assert killed and killed[0] not in left and len(left) == 1
        assert_tables_identical(table, local)
        assert sorted(table[res.RUN]) == list(range(study.runs))
    finally:
        for proc in reversed(procs):
            _kill(proc)
        log.close()


@pytest.mark.slow
def test_the_sweep_command_runs_a_study_and_reports(tmp_path):
    study_file = tmp_path / 'study.yaml'
    study_file.write_text(yaml.safe_dump(ARM | {'runs': 4}))
    out = tmp_path / 'out'
    proc = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.sweep',
                           str(study_file), '-o', str(out), '--workers', '0', '--no-figures'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert 'small_arm: 4 runs of arm_default (0 diverged, 0 refused)' in proc.stdout
    assert 'worst error_rms_after_2s' in proc.stdout
    assert (out / 'results.parquet').is_file()
    again = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.sweep',
                            str(study_file), '-o', str(out), '--workers', '0', '--no-figures'],
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and 'resumed: 1 chunks were already done, 0 computed' in \
        again.stderr
    bad = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.sweep',
                          str(tmp_path / 'none.yaml')], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines()[-1].startswith('sweep: error: cannot read')
    assert 'Traceback' not in bad.stderr
    unreachable = subprocess.run(
        [sys.executable, '-m', 'robust_adaptive_control.cli.sweep', str(study_file), '-o',
         str(tmp_path / 'u'), '--scheduler', 'tcp://127.0.0.1:9', '--connect-timeout', '2'],
        capture_output=True,
        text=True, timeout=120)
    assert unreachable.returncode == 1 and 'cannot reach the Dask scheduler' in \
        unreachable.stderr
    assert not Path(tmp_path / 'u' / 'results.parquet').exists()


def _first_chunk_then(signum, study_file, out):
    """
    Start ``sweep`` (``--workers 0``) and send ``signum`` once its first chunk is kept.

    :return: the finished process and its stderr.
    """
    # SIG_DFL in the child: a test run started in the background inherits an ignored SIGINT.
    proc = subprocess.Popen([sys.executable, '-m', 'robust_adaptive_control.cli.sweep',
                             str(study_file), '-o', str(out), '--workers', '0', '--no-figures',
                             '--no-progress'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 300
        while not chunk_path(out, 0).is_file():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, 'no chunk in 300 s'
            time.sleep(0.02)
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc, stderr


@pytest.mark.slow
@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_an_interrupted_sweep_command_says_what_it_kept_and_continues(signum, tmp_path):
    # 20 chunks of 30 whole joint runs (about 0.3 s each): the signal, sent when the first is
    # kept, comes seconds before the end.
    total = 20
    study_file = tmp_path / 'study.yaml'
    study_file.write_text(yaml.safe_dump(JOINT | {'runs': 30 * total}))
    out = tmp_path / 'out'
    proc, stderr = _first_chunk_then(signum, study_file, out)
    assert proc.returncode == 130, stderr
    assert 'Traceback' not in stderr
    last = stderr.strip().splitlines()[-1]
    kept = sorted((out / 'chunks').glob('chunk_*.parquet'))
    assert 1 <= len(kept) < total
    assert last == (f'sweep: interrupted: {len(kept)} of {total} chunks are kept in {out}; the '
                    f'same command continues the study')
    assert not (out / 'results.parquet').exists()
    # The rest of the study (a shorter file would be another study): only the missing chunks.
    mtimes = [p.stat().st_mtime_ns for p in kept]
    again = subprocess.run([sys.executable, '-m', 'robust_adaptive_control.cli.sweep',
                            str(study_file), '-o', str(out), '--workers', '0', '--no-figures',
                            '--no-progress'], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert (f'resumed: {len(kept)} chunks were already done, {total - len(kept)} computed now'
            in again.stderr)
    assert [p.stat().st_mtime_ns for p in kept] == mtimes
    assert len(res.read_parquet(out / 'results.parquet')[res.RUN]) == 30 * total
