"""Small shared helpers: read-only arrays for immutable results, text files with one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpnoise.errors import InputError


def _holds_bool(value: list | tuple) -> bool:
    """Whether a nested list or tuple holds a Python or NumPy boolean anywhere."""
    return any(_holds_bool(item) if isinstance(item, (list, tuple)) else isinstance(item, (bool, np.bool_))
               for item in value)  # fmt: skip


def as_float_array(name: str, value: object) -> np.ndarray:
    """``value`` as a new float array; InputError naming ``name`` for text, ragged or non-numeric input."""
    if value is None:
        raise InputError(f"{name}: expected numbers, got None")
    if isinstance(value, (list, tuple)) and _holds_bool(value):  # [[True, 0]] would become the integer 1
        raise InputError(f"{name}: expected real numbers, got a boolean (true / false) among them")
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:  # ragged nested lists
        raise InputError(f"{name}: expected a rectangular array of numbers ({str(error).split('.')[0]})") from None
    if array.dtype.kind not in "iuf" or array.dtype == object:
        kind = {"U": "text", "S": "bytes", "O": "objects", "b": "booleans", "c": "complex numbers"}.get(
            array.dtype.kind, str(array.dtype)
        )
        raise InputError(f"{name}: expected real numbers, got {kind}")
    return np.array(array, dtype=float)


def read_only(array: object, dtype: type | None = float) -> np.ndarray:
    """A C-contiguous array that cannot be written (no copy when ``array`` already is one)."""
    out = np.ascontiguousarray(array, dtype=dtype)
    out.flags.writeable = False
    return out


def read_bytes(path: Path) -> bytes:
    """A file's bytes, or an InputError that names the file and says why in one line."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a file") from None
    except OSError as error:
        raise InputError(f"{path}: cannot read: {error.strerror or error}") from None


def decode_text(path: Path, data: bytes) -> str:
    """UTF-8 text (a byte-order mark is dropped); InputError for binary or undecodable bytes."""
    if b"\x00" in data:
        raise InputError(f"{path}: not a text file (NUL byte at offset {data.index(b'\x00')})")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise InputError(f"{path}: not a text file (undecodable byte at offset {error.start})") from None


def read_text(path: Path) -> str:
    """A file's text, or an InputError that names the file and says why in one line."""
    return decode_text(path, read_bytes(path))


def median_gap(times: np.ndarray) -> float:
    """The median of the gaps between sorted times (T,), 1.0 for fewer than two: np.median's value, by
    one partition (np.median partitions twice and checks for NaN, 3x the time at 10^5 gaps, and a
    likelihood evaluation standardises its series with it)."""
    if times.size < 2:
        return 1.0
    gaps = np.diff(times)
    half = gaps.size // 2
    gaps.partition(half)  # in place: the gaps are this function's own
    upper = float(gaps[half])
    return upper if gaps.size % 2 else 0.5 * (float(gaps[:half].max()) + upper)
