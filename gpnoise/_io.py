"""Writing outputs without losing data: refuse an output that is an input, write atomically.

An output is written to a temporary file in its own directory and renamed over the target
only once complete, so a failure half way (disk full, ``ulimit -f``, an error in the
writer) leaves the previous file untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO

from gpnoise.errors import InputError


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def check_path(name: str, value: object) -> Path:
    """``value`` as a Path: a non-empty str or os.PathLike (not bytes, None or a number); InputError otherwise."""
    if isinstance(value, str) or (isinstance(value, os.PathLike) and isinstance(os.fspath(value), str)):
        if str(value):
            return Path(value)
    raise InputError(f"{name}: expected a file path (a str or pathlib.Path), got {type(value).__name__} {value!r}")


def refuse_clobbering(output: str | os.PathLike, inputs: Iterable[str | os.PathLike | None], flag: str) -> Path:
    """``output`` as a Path; InputError when it names (or links to) any of ``inputs``."""
    target = Path(output)
    for source in inputs:
        if source is not None and _same_file(target, Path(source)):
            raise InputError(f"{flag}: {output} is also an input ({source}); choose another output path")
    if target.is_dir():
        raise InputError(f"{flag}: {output} is a directory; give a file name")
    return target


def write_atomically(path: str | os.PathLike, write: Callable[[IO], None], flag: str, binary: bool = False) -> None:
    """Call ``write(handle)`` on a temporary file beside ``path``, then rename it into place.

    The previous content of ``path`` survives any failure; the error names ``flag`` and the path.
    """

    def make(temporary: Path) -> None:
        with open(temporary, "wb" if binary else "w", newline=None if binary else "") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())

    replace_atomically(path, make, flag)


def replace_atomically(path: str | os.PathLike, make: Callable[[Path], None], flag: str) -> None:
    """``make(temporary_path)`` writes a file beside ``path`` (a library that wants a path, e.g.
    NetCDF); it is renamed into place, keeping the target's permissions, only when ``make`` returns."""
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    try:
        handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".partial", dir=directory)
        os.close(handle)
    except OSError as error:
        raise InputError(f"{flag}: cannot write {path}: {error.strerror or error}") from None
    try:
        make(Path(temporary))
        os.chmod(temporary, target.stat().st_mode & 0o777 if target.exists() else 0o666 & ~_umask())
        os.replace(temporary, target)
    except OSError as error:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        reason = error.strerror or error
        raise InputError(f"{flag}: cannot write {path}: {reason}; the previous file is unchanged") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current
