"""
Run a study: its runs in chunks, on this machine's cores or on a Dask cluster, resumably.

:func:`run_chunk` is the unit of work: the study (as its plain mapping), the first run index
and the chunk's varied values in, the chunk's results table out; it runs the chunk's scenarios
through :func:`..batch.batch_runs.run_batch`. :class:`Executor` hands chunks to Dask
(``distributed``): a :class:`distributed.LocalCluster` with one single-threaded worker process
per core by default, or an existing scheduler (``tcp://HOST:PORT``) with no change to the
study; ``workers=0`` runs the chunks in this process. A worker that dies takes no result with it:
the scheduler runs its chunk again elsewhere, and the driver writes a chunk only once it has its
table.

:func:`sweep` keeps every finished chunk as ``<output>/chunks/chunk_NNNNNN.parquet`` as it
arrives: a study interrupted at any point continues where it stopped (the chunk files that are
there are not computed again; a study file that changed is refused, not mixed in). At the end:
``results.parquet`` (and ``results.csv`` on request), ``summary.json``, ``summary.md`` and the
figures (:mod:`.study_figures`).
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Iterator
from collections.abc import Mapping
from dataclasses import dataclass
import json
import logging
import os
from pathlib import Path
import shutil
import sys
from typing import Any
import uuid

import numpy as np
from robust_adaptive_control.batch.batch_runs import run_batch
from robust_adaptive_control.studies import results as res
from robust_adaptive_control.studies.study import parse_study
from robust_adaptive_control.studies.study import Study
from robust_adaptive_control.studies.summary import summarize
from robust_adaptive_control.studies.summary import summary_markdown

REFUSED = 'refused'
MANIFEST = 'study.json'
CHUNKS = 'chunks'
OUTPUTS = ('results.parquet', 'results.csv', 'summary.json', 'summary.md', 'figures')


def chunk_columns(study: Study) -> list[str]:
    """Every column of a results table, in order."""
    return [res.RUN, *study.names, res.DIVERGED, REFUSED,
            *res.scalar_metric_names(study.base.model)]


def run_chunk(source: Mapping[str, Any], start: int, values: Mapping[str, np.ndarray],
              fixed: Mapping[str, float] | None = None) -> res.Table:
    """
    Run one chunk of a study and return its table.

    :param source: the study's mapping (as in the file); checked again here, on the worker.
    :param start: the run index of the chunk's first row.
    :param values: the varied values of the chunk's runs, ``{name: array}``.
    :param fixed: values applied to every run on top of the study's own ``fixed`` (the gains
        of a tuning trial); None for none.
    :return: the table, one row per run. A run whose values the plant or the law refuse
        (an unstable gain at this dt, a plant too stiff for dt, a start out of reach) gets the
        reason in ``refused`` and NaN metrics.
    """
    study = parse_study(source)
    count = len(next(iter(values.values()))) if values else 0
    extra = dict(fixed or {})
    scenarios: list[Any] = []
    reasons = [''] * count
    for i in range(count):
        try:
            scenarios.append(study.scenario_for(
                {**extra, **{k: float(v[i]) for k, v in values.items()}}))
        except ValueError as exc:  # a value the gains or the plant data refuse
            scenarios.append(None)
            reasons[i] = str(exc)
    ran = [i for i, s in enumerate(scenarios) if s is not None]
    # run_batch builds every run as run_scenario does (plant: a reachable start, resolved at
    # dt; law: stable gains) and keeps the reason of one it refuses
    batch = run_batch([scenarios[i] for i in ran], keep_refused=True)
    results: dict[int, tuple[dict[str, Any], bool]] = {}
    for j, i in enumerate(ran):
        if batch.refused[j]:
            reasons[i] = batch.refused[j]
        else:
            results[i] = (batch.metrics[j], batch.diverged[j])
    names = res.scalar_metric_names(study.base.model)
    rows = []
    for i in range(count):
        row: dict[str, Any] = {res.RUN: start + i, REFUSED: reasons[i]}
        row.update({k: float(v[i]) for k, v in values.items()})
        if i not in results:
            row[res.DIVERGED] = False
            row.update(dict.fromkeys(names, float('nan')))
        else:
            metrics, bad = results[i]
            row[res.DIVERGED] = bool(bad)
            row.update(res.flatten(metrics))
        rows.append(row)
    table = res.rows_to_table(rows, chunk_columns(study))
    table[res.RUN] = table[res.RUN].astype(np.int64)
    table[res.DIVERGED] = table[res.DIVERGED].astype(bool)
    table[REFUSED] = np.asarray([str(r) for r in table[REFUSED]], dtype=object)
    return table


def chunk_bounds(study: Study) -> list[tuple[int, int]]:
    """``(start, stop)`` run indices of every chunk."""
    size = study.chunk_size
    return [(start, min(start + size, study.runs)) for start in range(0, study.runs, size)]


class ExecutorError(RuntimeError):
    """The executor lost a chunk for good (its workers died); finished chunks are kept."""


class Executor:
    """
    Where chunks run: in this process, on a local Dask cluster, or on a given scheduler.

    :param scheduler: ``tcp://HOST:PORT`` of a running Dask scheduler; None for a local one.
    :param workers: local worker processes (one thread each); None for one per core; 0 runs
        the chunks in this process without Dask. Ignored with ``scheduler``.
    :param timeout: how long to try to reach ``scheduler`` (s).
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None,
                 timeout: float = 20.0) -> None:
        if workers is not None and workers < 0:
            raise ValueError(f'workers must be >= 0 (got {workers})')
        self.scheduler = scheduler
        self.workers = (os.cpu_count() or 1) if workers is None else workers
        self.timeout = float(timeout)
        self.client: Any = None
        self._cluster: Any = None

    @property
    def description(self) -> str:
        """Where the chunks run, in words."""
        if self.scheduler:
            return f'Dask scheduler {self.scheduler}'
        if self.workers == 0:
            return 'this process'
        return f'local Dask cluster, {self.workers} worker process(es)'

    def __enter__(self) -> Executor:
        if self.scheduler is None and self.workers == 0:
            return self
        from distributed import Client
        from distributed import LocalCluster
        try:
            if self.scheduler is not None:
                self.client = Client(self.scheduler, timeout=f'{self.timeout}s')
            else:
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                             processes=True, dashboard_address=None,
                                             silence_logs=logging.ERROR)
                self.client = Client(self._cluster)
        except (OSError, TimeoutError) as exc:
            if self.scheduler is None:
                raise ValueError(f'cannot start the local Dask cluster: {exc}') from None
            raise ValueError(f'cannot reach the Dask scheduler {self.scheduler}: {exc}'
                             ) from None
        except RuntimeError as exc:  # the worker processes did not start
            raise ValueError(f'cannot start the local Dask cluster ({exc}); a script that starts '
                             f'one must do so under `if __name__ == "__main__":` (its worker '
                             f'processes import the script)') from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()
        self.client = self._cluster = None

    def map(self, fn: Callable[..., res.Table], jobs: list[tuple[Any, ...]],
            keys: list[str]) -> Iterator[tuple[int, res.Table]]:
        """Run ``fn(*job)`` for every job; yield ``(job index, table)`` as each finishes."""
        if self.client is None:
            for i, job in enumerate(jobs):
                yield i, fn(*job)
            return
        from distributed import as_completed
        from distributed import KilledWorker
        futures = [self.client.submit(fn, *job, key=key, pure=False)
                   for job, key in zip(jobs, keys, strict=True)]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for future in as_completed(futures):
                try:
                    table = future.result()
                except KilledWorker as exc:
                    raise ExecutorError(f'a chunk was running on every worker that died '
                                        f'({exc}); the finished chunks are kept, start the '
                                        f'study again') from None
                yield index[future.key], table
        finally:  # a study stopped early leaves nothing running on the cluster
            for future in futures:
                if not future.done():
                    future.cancel()


@dataclass
class SweepOutcome:
    """
    What :func:`sweep` did.

    :param table: the results table, sorted by run.
    :param summary: the summary (:func:`.summarize`).
    :param output: the output folder.
    :param reused: chunks found finished in the folder (a resumed study).
    :param computed: chunks computed now.
    """

    table: res.Table
    summary: dict[str, Any]
    output: Path
    reused: int
    computed: int


def _manifest(study: Study) -> dict[str, Any]:
    return {'fingerprint': study.fingerprint(), 'runs': study.runs,
            'chunk_size': study.chunk_size, 'study': study.source}


def prepare_output(study: Study, output: Path, restart: bool = False) -> None:
    """
    Create the output folder, or check that it holds this same study (to resume it).

    :param restart: a study folder's chunks and manifest are removed first (any study's).
    :raises ValueError: the folder holds another study's results (without ``restart``), or is
        not a study folder.
    """
    manifest = output / MANIFEST
    if restart and manifest.is_file():
        foreign = sorted(p.name for p in output.iterdir()
                         if p.name not in (MANIFEST, CHUNKS, *OUTPUTS) and not _partial(p))
        if foreign:  # checked before anything is removed
            raise ValueError(f"{output} holds files that are not a study's "
                             f'({", ".join(foreign)}); --restart removes only a study\'s own '
                             f'files: move them or choose another --output')
        remove_chunks(output)
        for path in output.iterdir():
            if path.name in OUTPUTS or _partial(path):
                shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
        manifest.unlink()
    if output.exists():
        if not manifest.is_file():
            if any(output.iterdir()):
                raise ValueError(f'{output} exists and is not a study folder; choose another '
                                 f'--output')
        else:
            try:
                old = json.loads(manifest.read_text(encoding='utf-8'))
            except (OSError, ValueError) as exc:
                raise ValueError(f'cannot read {manifest}: {exc}') from None
            if old.get('fingerprint') != study.fingerprint():
                raise ValueError(f'{output} holds the results of another study (the study file '
                                 f'changed); choose another --output or remove the folder')
    (output / CHUNKS).mkdir(parents=True, exist_ok=True)
    manifest.write_text(json.dumps(_manifest(study), indent=2, default=str) + '\n',
                        encoding='utf-8')


def _partial(path: Path) -> bool:
    """Whether ``path`` is a write of ours that was cut short (:func:`.write_parquet`)."""
    return path.is_file() and path.name.endswith('.part')


def chunk_path(output: Path, index: int) -> Path:
    """Where chunk ``index`` is kept."""
    return output / CHUNKS / f'chunk_{index:06d}.parquet'


def _progress(study: Study, done: int, enabled: bool) -> Any:
    from tqdm import tqdm
    return tqdm(total=study.runs, initial=done, unit='run', desc=study.name, disable=not enabled,
                file=sys.stderr, dynamic_ncols=True)


def evaluate(study: Study, executor: Executor, *, fixed: Mapping[str, float] | None = None,
             skip: Mapping[int, res.Table] | None = None,
             on_chunk: Callable[[int, res.Table], None] | None = None,
             progress: bool = False) -> res.Table:
    """
    Every run of the study, through the executor; the chunks in ``skip`` are taken as given.

    :param fixed: values applied to every run (a tuning trial's gains).
    :param on_chunk: called with (chunk index, table) as each new chunk arrives.
    :param progress: show a progress bar with the rate and the time left (stderr).
    """
    samples = study.samples()
    bounds = chunk_bounds(study)
    tables = dict(skip or {})
    todo = [i for i in range(len(bounds)) if i not in tables]
    jobs = [(study.source, bounds[i][0], {k: v[slice(*bounds[i])] for k, v in samples.items()},
             dict(fixed or {})) for i in todo]
    tag = f'{study.fingerprint()}-{uuid.uuid4().hex[:12]}'  # a new key set for every call
    keys = [f'chunk-{tag}-{i}' for i in todo]
    done_runs = sum(len(t[res.RUN]) for t in tables.values())
    with _progress(study, done_runs, progress) as bar:
        for j, table in executor.map(run_chunk, jobs, keys):
            i = todo[j]
            tables[i] = table
            if on_chunk is not None:
                on_chunk(i, table)
            bar.update(len(table[res.RUN]))
    return res.concat([tables[i] for i in sorted(tables)])


def sweep(study: Study, output: Path, executor: Executor, *, csv: bool = False,
          figures: bool = True, progress: bool = True, restart: bool = False) -> SweepOutcome:
    """
    Run (or resume) the study into ``output`` and write its results, summary and figures.

    :param restart: forget the chunks the folder holds (of this or another study) first.
    :raises ValueError: the output folder holds another study (without ``restart``).
    """
    output = Path(output)
    prepare_output(study, output, restart)
    bounds = chunk_bounds(study)
    finished = {i: res.read_parquet(chunk_path(output, i)) for i in range(len(bounds))
                if chunk_path(output, i).is_file()}

    def keep(i: int, table: res.Table) -> None:
        res.write_parquet(table, chunk_path(output, i))

    table = evaluate(study, executor, skip=finished, on_chunk=keep, progress=progress)
    res.write_parquet(table, output / 'results.parquet')
    if csv:
        res.write_csv(table, output / 'results.csv')
    summary = summarize(study, table)
    summary['executor'] = executor.description
    summary['figures'] = []
    if figures:
        from robust_adaptive_control.studies.study_figures import draw_figures
        summary['figures'] = [str(p.relative_to(output))
                              for p in draw_figures(study, table, output / 'figures')]
    (output / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n', encoding='utf-8')
    (output / 'summary.md').write_text(summary_markdown(summary), encoding='utf-8')
    return SweepOutcome(table, summary, output, len(finished), len(bounds) - len(finished))


def kept_chunks(study: Study, output: Path) -> tuple[int, int]:
    """``(finished, total)``: the chunks of ``study`` kept in ``output``, and how many it has."""
    bounds = chunk_bounds(study)
    return sum(chunk_path(output, i).is_file() for i in range(len(bounds))), len(bounds)


def remove_chunks(output: Path) -> None:
    """Forget the finished chunks of a study folder (to start it again)."""
    shutil.rmtree(Path(output) / CHUNKS, ignore_errors=True)
