"""
A study's results table: one row per run, the varied values and the metrics as flat columns.

Metrics of :mod:`..analysis.metrics` that are lists become numbered columns
(``torque_peak_0`` .. ``torque_peak_2``, per command; ``theta_hat_final_0`` ..), the passive
range two columns, a missing value (None, a command the split does not have) NaN, and
``torque_peak_max`` is added. Tables are ``{column: numpy array}`` in memory and Parquet (or CSV)
on disk, through pyarrow.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence
import math
import os
from pathlib import Path
from typing import Any
import uuid

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq

Table = dict[str, np.ndarray]
RUN, DIVERGED = 'run', 'diverged'
_LISTS = {'torque_peak': 3, 'theta_hat_final': 5, 'gains_final': 3}
_ARM = ('error_rms_after_2s', 'error_max_after_2s', 'settle_time_1cm', 'torque_peak_0',
        'torque_peak_1', 'torque_peak_2', 'torque_peak_max', 'passive_angle_min',
        'passive_angle_max', 'passive_rate_max', 'det_min', 'det_min_nominal', 'mismatch_max',
        *(f'theta_hat_final_{i}' for i in range(5)))
_JOINT = ('error_rms_after_20s', 'error_max_after_100s', 'input_peak',
          *(f'gains_final_{i}' for i in range(3)))


def scalar_metric_names(model: str) -> tuple[str, ...]:
    """Return the metric columns of a study of the ``arm`` or the ``joint``."""
    return _ARM if model == 'arm' else _JOINT


def _float(value: Any) -> float:
    return math.nan if value is None else float(value)


def flatten(metrics: Mapping[str, Any]) -> dict[str, float]:
    """One run's metrics as ``{column: float}`` (None and absent entries NaN)."""
    out: dict[str, float] = {}
    for key, value in metrics.items():
        if key in _LISTS:
            values = list(value) if value is not None else []
            for i in range(_LISTS[key]):
                out[f'{key}_{i}'] = _float(values[i]) if i < len(values) else math.nan
            if key == 'torque_peak':
                out['torque_peak_max'] = max(values) if values else math.nan
        elif key == 'passive_angle_range':
            low, high = value if value is not None else (None, None)
            out['passive_angle_min'], out['passive_angle_max'] = _float(low), _float(high)
        else:
            out[key] = _float(value)
    return out


def unflatten(row: Mapping[str, float], model: str) -> dict[str, Any]:
    """Return the metrics mapping of :mod:`..analysis.metrics` from one row (for the bands)."""
    def value(name: str) -> float | None:
        v = float(row[name])
        return None if math.isnan(v) else v

    out: dict[str, Any] = {}
    for name in scalar_metric_names(model):
        base, _, index = name.rpartition('_')
        if base in _LISTS and index.isdigit():
            if int(index) == 0:
                items = [value(f'{base}_{i}') for i in range(_LISTS[base])]
                items = [v for v in items if v is not None]
                out[base] = items or None
        elif name in ('passive_angle_min', 'passive_angle_max', 'torque_peak_max'):
            continue
        else:
            out[name] = value(name)
    if model == 'arm':
        low, high = value('passive_angle_min'), value('passive_angle_max')
        out['passive_angle_range'] = None if low is None else [low, high]
    return out


def rows_to_table(rows: Sequence[Mapping[str, float]], columns: Sequence[str]) -> Table:
    """Columns from rows (every row has every column)."""
    return {c: np.asarray([row[c] for row in rows]) for c in columns}


def concat(tables: Sequence[Table]) -> Table:
    """Tables with the same columns, one after the other, sorted by run."""
    if not tables:
        return {}
    columns = list(tables[0])
    out = {c: np.concatenate([t[c] for t in tables]) for c in columns}
    order = np.argsort(out[RUN], kind='stable')
    return {c: v[order] for c, v in out.items()}


def write_parquet(table: Table, path: Path) -> None:
    """Write the table to ``path`` (Parquet), atomically: a reader never sees half a file."""
    tmp = path.with_name(f'{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.part')
    pq.write_table(pa.table(table), tmp)
    tmp.replace(path)


def read_parquet(path: Path) -> Table:
    """Read a table written by :func:`write_parquet`."""
    return {name: column.to_numpy(zero_copy_only=False)
            for name, column in zip(*_columns(pq.read_table(path)), strict=True)}


def _columns(table: pa.Table) -> tuple[list[str], list[Any]]:
    return table.column_names, [table.column(i) for i in range(table.num_columns)]


def write_csv(table: Table, path: Path) -> None:
    """Write the table as CSV (header row, one run per line)."""
    pa_csv.write_csv(pa.table(table), path)
