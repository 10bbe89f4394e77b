"""Locating the public datasets the package reads in place (never copied into the project).

Search order for a dataset directory: an explicit path, ``$GPNOISE_DATA`` (the dataset
directory itself or its parent), then ``../shared/data`` beside the current directory and
beside this checkout.
"""

from __future__ import annotations

import os
from pathlib import Path

from gpnoise.data.trajectory import ErrorSeries, position_error, read_tum
from gpnoise.errors import InputError

FR1_XYZ = "tum_fr1_xyz"
_FR1_FILES = ("groundtruth.txt", "rgbdslam.txt")


def find_dataset(name: str = FR1_XYZ, path: str | Path | None = None) -> Path | None:
    """The directory holding dataset ``name``, or None when it is nowhere to be found."""
    if path is not None:  # an explicit path is the only place to look
        for candidate in (Path(path), Path(path) / name):
            if all((candidate / file).is_file() for file in _FR1_FILES):
                return candidate.resolve()
        raise InputError(f"{path}: no {name} dataset here (expected {' and '.join(_FR1_FILES)})")
    candidates: list[Path] = []
    env = os.environ.get("GPNOISE_DATA")
    if env:
        candidates += [Path(env), Path(env) / name]
    repo_root = Path(__file__).resolve().parents[2]
    candidates += [Path.cwd() / ".." / "shared" / "data" / name, repo_root / ".." / "shared" / "data" / name]
    for candidate in candidates:
        if all((candidate / file).is_file() for file in _FR1_FILES):
            return candidate.resolve()
    return None


def fr1_xyz_error(path: str | Path | None = None, max_dt: float = 0.02, align: str = "se3") -> ErrorSeries:
    """RGBDSLAM's position error on TUM fr1_xyz, times in seconds from the first pose.

    Raises InputError when the dataset cannot be found (see :func:`find_dataset`).
    """
    directory = find_dataset(FR1_XYZ, path)
    if directory is None:
        raise InputError(f"the {FR1_XYZ} dataset was not found: pass its directory or set GPNOISE_DATA")
    estimate = read_tum(directory / "rgbdslam.txt")
    reference = read_tum(directory / "groundtruth.txt")
    series = position_error(estimate, reference, max_dt=max_dt, align=align)
    return series._replace(t=series.t - series.t[0])
