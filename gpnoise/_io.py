"""Writing outputs without losing data: refuse an output that is an input, write atomically.

An output is written to a temporary file in its own directory and renamed over the target
only once complete, so a failure half way (disk full, ``ulimit -f``, an error in the
writer) leaves the previous file untouched. An output that is a symlink is written through to its
target (the link stays); one that is a character device or a FIFO (``-o /dev/stdout``) is written
into as it is, never replaced; a block device or a socket is refused. The output's folder is checked
before any work starts (:func:`refuse_clobbering`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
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
    _check_writable_kind(target, flag)
    folder = Path(os.path.realpath(target)).parent
    if not folder.is_dir():
        raise InputError(f"{flag}: cannot write {output}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK) and not _in_place(target):
        raise InputError(f"{flag}: cannot write {output}: the folder {folder} is not writable")
    return target


def _in_place(target: Path) -> bool:
    """Whether an output is written into as it is (a character device or a FIFO, as ``cat > /dev/null`` writes),
    not replaced by a new file: renaming a file over a device or a FIFO would destroy it."""
    try:
        mode = os.stat(target).st_mode  # follows a symlink to its target
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def _check_writable_kind(target: Path, flag: str) -> None:
    """InputError for an existing output that is neither a regular file nor written in place (a block device,
    a socket): nothing is written to those."""
    try:
        mode = os.stat(target).st_mode
    except OSError:
        return  # not there yet (or a dangling link, whose target is created)
    if not (stat.S_ISREG(mode) or stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)):
        raise InputError(f"{flag}: {target} is not a regular file (a block device or a socket); give a file name")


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
    # through a symlink to its target (the link stays a link); a device or a FIFO is written as it is
    _check_writable_kind(Path(path), flag)
    if _in_place(Path(path)):  # opened through any link, as the shell opens /dev/stdout
        _write_in_place(Path(path), make, flag)
        return
    target = Path(os.path.realpath(path)) if os.path.islink(path) else Path(path)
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


def _write_in_place(target: Path, make: Callable[[Path], None], flag: str) -> None:
    """``make`` writes a temporary file (in the system's temporary folder), whose bytes are then copied into
    ``target``, a character device or a FIFO, opened for writing as it is."""
    handle, temporary = tempfile.mkstemp(prefix="gpnoise-", suffix=".partial")
    os.close(handle)
    try:
        make(Path(temporary))
        with open(temporary, "rb") as source, open(target, "wb") as sink:
            shutil.copyfileobj(source, sink)
    except OSError as error:
        raise InputError(f"{flag}: cannot write {target}: {error.strerror or error}") from None
    finally:
        with contextlib.suppress(OSError):
            os.unlink(temporary)


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current
