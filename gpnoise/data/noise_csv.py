"""Noise series as CSV: a header, a time column ``t`` and one column per axis.

Empty cells are missing values (NaN). Errors name the file and the line.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gpnoise._arrays import read_text
from gpnoise.errors import InputError


class NoiseSeries(NamedTuple):
    """t (T,), v (T, m), axes: the m column names."""

    t: np.ndarray
    v: np.ndarray
    axes: tuple[str, ...]


def read_noise_csv(path: str | Path) -> NoiseSeries:
    """Read a noise series CSV (header ``t,<axis>,...``); InputError naming file and line."""
    path = Path(path)
    text = read_text(path)
    rows = [row for row in csv.reader(text.splitlines()) if row and any(cell.strip() for cell in row)]
    if not rows:
        raise InputError(f"{path}: empty file (expected a header line 't,x,...')")
    header = [cell.strip() for cell in rows[0]]
    if "t" not in header:
        raise InputError(f"{path}:1: no time column 't' in the header {','.join(header)!r}")
    if len(header) < 2:
        raise InputError(f"{path}:1: expected a time column 't' and at least one axis column")
    time_index = header.index("t")
    axes = tuple(name for i, name in enumerate(header) if i != time_index)
    data = np.empty((len(rows) - 1, len(header)))
    for line_number, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(f"{path}:{line_number}: expected {len(header)} fields, got {len(row)}")
        for j, cell in enumerate(row):
            cell = cell.strip()
            if cell == "" and j != time_index:
                data[line_number - 2, j] = np.nan
                continue
            try:
                data[line_number - 2, j] = float(cell)
            except ValueError:
                raise InputError(f"{path}:{line_number}: not a number in column {header[j]!r}: {cell!r}") from None
            if not np.isfinite(data[line_number - 2, j]) and not (
                j != time_index and np.isnan(data[line_number - 2, j])
            ):
                raise InputError(f"{path}:{line_number}: non-finite value in column {header[j]!r}")
    if data.shape[0] < 2:
        raise InputError(f"{path}: expected at least two data rows, got {data.shape[0]}")
    times = data[:, time_index]
    bad = np.flatnonzero(np.diff(times) <= 0)
    if bad.size:
        line = int(bad[0]) + 3  # header is line 1, first data row line 2
        raise InputError(
            f"{path}:{line}: times must be strictly increasing (t = {times[bad[0] + 1]!r} after {times[bad[0]]!r})"
        )
    values = np.delete(data, time_index, axis=1)
    return NoiseSeries(times, values, axes)


def write_noise_csv(path: str | Path, t: np.ndarray, v: np.ndarray, axes: tuple[str, ...] = ("x", "y", "z")) -> None:
    """Write ``t,<axes>`` rows; NaN becomes an empty cell."""
    v = np.asarray(v, dtype=float).reshape(len(t), -1)
    axes = tuple(axes)[: v.shape[1]] if len(axes) >= v.shape[1] else tuple(f"v{i}" for i in range(v.shape[1]))
    lines = [",".join(("t", *axes))]
    for time, row in zip(t, v, strict=True):
        cells = [repr(float(time)), *("" if np.isnan(x) else repr(float(x)) for x in row)]
        lines.append(",".join(cells))
    Path(path).write_text("\n".join(lines) + "\n")
