"""Noise series and result tables as CSV: a header, a time column ``t`` and one column per axis.

Empty cells are missing values (NaN). Errors name the file and the line.

Reading has two paths with one meaning: Arrow's C++ parser reads well-formed files (10^6 rows
in about a second); anything it does not accept cleanly goes to the strict line-by-line
parser, which is the definition (and names the line at fault). Writing goes through Arrow
too (shortest round-trip decimal for every float), in chunks, into a temporary file that
replaces the target only when complete.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, NamedTuple

import numpy as np

from gpnoise._arrays import as_float_array, decode_text, read_bytes
from gpnoise._io import check_path, write_atomically
from gpnoise.errors import InputError

__all__ = ["WRITE_CHUNK", "NoiseSeries", "check_header", "format_rows", "read_noise_csv",
           "write_noise_csv", "write_table"]  # fmt: skip

#: Rows per chunk when writing (bounds the memory of the text being formatted).
WRITE_CHUNK = 100_000


class NoiseSeries(NamedTuple):
    """t (T,), v (T, m), axes: the m column names.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> from gpnoise.data import NoiseSeries, read_noise_csv, write_noise_csv
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "noise.csv"
    >>> write_noise_csv(path, np.arange(3.0), np.zeros((3, 1)), axes=("x",))
    >>> series = read_noise_csv(path)
    >>> isinstance(series, NoiseSeries), series._fields
    (True, ('t', 'v', 'axes'))
    """

    t: np.ndarray
    v: np.ndarray
    axes: tuple[str, ...]


def check_header(path: Path, header: list[str]) -> tuple[int, tuple[str, ...]]:
    """(index of 't', axis names); InputError for a missing 't', empty or duplicate names."""
    shown = ",".join(header)
    if "t" not in header:
        raise InputError(f"{path}:1: no time column 't' in the header {shown!r}")
    empty = [i + 1 for i, name in enumerate(header) if not name]
    if empty:
        raise InputError(f"{path}:1: column {empty[0]} of the header {shown!r} has no name (a trailing comma?)")
    seen: set[str] = set()
    for name in header:
        if name in seen:
            raise InputError(f"{path}:1: column name {name!r} appears twice in the header {shown!r}")
        seen.add(name)
    if len(header) < 2:
        raise InputError(f"{path}:1: expected a time column 't' and at least one axis column")
    time_index = header.index("t")
    return time_index, tuple(name for i, name in enumerate(header) if i != time_index)


def _number(path: Path, line: int, column: str, cell: str, missing_ok: bool) -> float:
    """One cell by the strict rules: plain ASCII decimal, no digit separators, empty = missing."""
    if cell == "" and missing_ok:
        return np.nan
    if not cell.isascii() or "_" in cell:
        raise InputError(f"{path}:{line}: not a plain number in column {column!r}: {cell!r}")
    try:
        value = float(cell)
    except ValueError:
        raise InputError(f"{path}:{line}: not a number in column {column!r}: {cell!r}") from None
    if np.isinf(value) or (np.isnan(value) and not missing_ok):
        raise InputError(f"{path}:{line}: non-finite value in column {column!r}: {cell!r}")
    return value


def _strict_table(path: Path, text: str, header: list[str], time_index: int, header_line: int) -> np.ndarray:
    """The defining parser: every data row, blank rows skipped, errors with their line number."""
    rows = []
    for line_number, row in enumerate(csv.reader(text.splitlines()), start=1):
        if line_number <= header_line or not row or not any(cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise InputError(f"{path}:{line_number}: expected {len(header)} fields, got {len(row)}")
        rows.append(
            [_number(path, line_number, header[j], cell.strip(), j != time_index) for j, cell in enumerate(row)]
        )
    return np.array(rows, dtype=float).reshape(len(rows), len(header))


def _fast_table(data: bytes, width: int, time_index: int) -> np.ndarray | None:
    """Arrow's parse of a well-formed file, or None for anything it does not accept cleanly."""
    import pyarrow as pa
    import pyarrow.csv as pc

    names = [f"c{i}" for i in range(width)]
    try:
        table = pc.read_csv(
            pa.py_buffer(data),
            read_options=pc.ReadOptions(skip_rows=1, column_names=names, use_threads=True),
            convert_options=pc.ConvertOptions(
                column_types=dict.fromkeys(names, pa.float64()), null_values=[""], strings_can_be_null=False
            ),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError):
        return None
    if table.num_rows == 0 or table.column(time_index).null_count:
        return None
    out = np.empty((table.num_rows, width))
    for j in range(width):
        out[:, j] = table.column(j).to_numpy(zero_copy_only=False)
    if np.any(np.isinf(out)) or np.any(np.isnan(out[:, time_index])):
        return None  # the strict parser names the line
    return out


def read_noise_csv(path: str | Path) -> NoiseSeries:
    """Read a noise series CSV (header ``t,<axis>,...``); InputError naming file and line.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> from gpnoise.data import read_noise_csv, write_noise_csv
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "noise.csv"
    >>> write_noise_csv(path, np.array([0.0, 0.1, 0.2]), np.array([[1.0, 2.0], [np.nan, 2.5], [1.5, 3.0]]))
    >>> series = read_noise_csv(path)
    >>> series.axes, series.t.tolist(), series.v[1].tolist()  # empty cells are missing (NaN)
    (('x', 'y'), [0.0, 0.1, 0.2], [nan, 2.5])
    """
    path = check_path("path", path)
    text = decode_text(path, read_bytes(path))
    lines = text.splitlines()
    header_line = next((i + 1 for i, line in enumerate(lines) if line.strip(" \t,")), None)
    if header_line is None:
        raise InputError(f"{path}: empty file (expected a header line 't,x,...')")
    header = [cell.strip() for cell in next(csv.reader([lines[header_line - 1]]))]
    time_index, axes = check_header(path, header)
    fast = header_line == 1 and text.isascii()
    data = _fast_table(text.encode("ascii"), len(header), time_index) if fast else None
    if data is None:
        data = _strict_table(path, text, header, time_index, header_line)
    if data.shape[0] < 2:
        raise InputError(f"{path}: expected at least two data rows, got {data.shape[0]}")
    times = data[:, time_index]
    bad = np.flatnonzero(np.diff(times) <= 0)
    if bad.size:
        line = _data_line(lines, header_line, int(bad[0]) + 1)
        raise InputError(
            f"{path}:{line}: times must be strictly increasing (t = {float(times[bad[0] + 1])!r} "
            f"after {float(times[bad[0]])!r})"
        )
    values = np.delete(data, time_index, axis=1)
    return NoiseSeries(times, values, axes)


def _data_line(lines: list[str], header_line: int, row: int) -> int:
    """The file line of data row ``row`` (0-based), counting blank lines the parsers skip."""
    count = -1
    for number, line in enumerate(lines, start=1):
        if number > header_line and line.strip(" \t,"):
            count += 1
            if count == row:
                return number
    return row + header_line + 1


def write_table(path: str | Path, header: Sequence[str], columns: Iterable[np.ndarray], flag: str = "-o") -> None:
    """Write a CSV atomically: ``header`` then the rows of each (rows, len(header)) chunk in ``columns``.

    NaN becomes an empty cell; every other float is written as its shortest round-trip decimal.
    """

    def write(stream: IO) -> None:
        stream.write(",".join(header) + "\n")
        for chunk in columns:
            for start in range(0, chunk.shape[0], WRITE_CHUNK):
                stream.write(format_rows(chunk[start : start + WRITE_CHUNK]))

    write_atomically(path, write, flag)


def format_rows(rows: np.ndarray) -> str:
    """CSV text of a float array (rows, c): shortest round-trip decimals, NaN as an empty cell."""
    import pyarrow as pa
    import pyarrow.csv as pc

    rows = np.asarray(rows, dtype=float)
    if rows.shape[0] == 0:
        return ""
    arrays = [pa.array(rows[:, j], mask=np.isnan(rows[:, j])) for j in range(rows.shape[1])]
    table = pa.Table.from_arrays(arrays, names=[f"c{j}" for j in range(rows.shape[1])])
    sink = pa.BufferOutputStream()
    pc.write_csv(table, sink, write_options=pc.WriteOptions(include_header=False, quoting_style="none"))
    return sink.getvalue().to_pybytes().decode("ascii")


def write_noise_csv(path: str | Path, t: np.ndarray, v: np.ndarray, axes: Sequence[str] | None = None) -> None:
    """Write ``t,<axes>`` rows atomically; NaN becomes an empty cell.

    Parameters
    ----------
    path : str or Path
        The CSV to write (replaced only once complete).
    t : array_like, shape (T,)
        Strictly increasing finite times.
    v : array_like, shape (T, m) or (T,)
        Values, NaN for missing (no infinities).
    axes : sequence of m str, optional
        Column names; default x, y, z for up to three axes, else v0, v1, ...

    Raises
    ------
    InputError
        For anything :func:`read_noise_csv` would refuse to read back.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> from gpnoise.data import write_noise_csv
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "noise.csv"
    >>> write_noise_csv(path, np.array([0.0, 0.1]), np.array([[1.0, 2.0], [np.nan, 2.5]]), axes=("x", "y"))
    >>> path.read_text().splitlines()
    ['t,x,y', '0,1,2', '0.1,,2.5']
    """
    path = check_path("path", path)
    t = as_float_array("t", t)
    if t.ndim != 1 or t.size < 2:
        raise InputError(f"t: expected shape (T,) with T >= 2, got shape {t.shape}")
    v = as_float_array("v", v)
    v = v[:, None] if v.ndim == 1 else v
    if v.ndim != 2 or v.shape[0] != t.size or v.shape[1] < 1:
        raise InputError(f"v: expected shape ({t.size}, m) or ({t.size},) to match t, got shape {np.shape(v)}")
    if not np.all(np.isfinite(t)) or np.any(np.isinf(v)):
        raise InputError("write_noise_csv: times must be finite and values finite or NaN (missing)")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(f"t: times must be strictly increasing; t[{i}] = {float(t[i])!r} follows "
                         f"t[{i - 1}] = {float(t[i - 1])!r}")  # fmt: skip
    m = v.shape[1]
    if axes is None:
        axes = ("x", "y", "z")[:m] if m <= 3 else tuple(f"v{i}" for i in range(m))
    if isinstance(axes, str) or not isinstance(axes, Sequence) or len(axes) != m:
        raise InputError(f"axes: expected {m} column names (one per column of v), got {axes!r}")
    axes = tuple(axes)
    if not all(isinstance(name, str) and name.strip() == name and name and not set(name) & set(',"\r\n')
               for name in axes):  # fmt: skip
        raise InputError(f"axes: each name must be non-empty text without commas, quotes or line breaks, got {axes!r}")
    check_header(path, ["t", *axes])
    write_table(path, ("t", *axes), [np.column_stack([t, v])])
