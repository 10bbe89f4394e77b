"""The public datasets the package ships, and where else to look for them.

TUM RGB-D fr1_xyz (ground truth and an RGBDSLAM estimate, CC BY 4.0, Sturm et al. 2012) is
package data (``gpnoise/data/tum_fr1_xyz``, with its PROVENANCE.md), so a fresh clone or a
``pip install`` has it. Search order for a dataset directory: an explicit path, then
``$GPNOISE_DATA`` (the dataset directory itself or its parent), then the embedded copy.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from gpnoise.data.trajectory import ErrorSeries, position_error, read_tum
from gpnoise.errors import InputError

__all__ = ["FR1_XYZ", "find_dataset", "fr1_xyz_error"]

FR1_XYZ = "tum_fr1_xyz"
_FR1_FILES = ("groundtruth.txt", "rgbdslam.txt")


def find_dataset(name: str = FR1_XYZ, path: str | Path | None = None) -> Path | None:
    """The directory holding dataset ``name`` (the embedded copy unless told otherwise), or None.

    Examples
    --------
    >>> from gpnoise.data import find_dataset
    >>> folder = find_dataset()  # the fr1_xyz copy inside the package, unless $GPNOISE_DATA names another
    >>> sorted(p.name for p in folder.glob("*.txt"))
    ['groundtruth.txt', 'rgbdslam.txt']
    """
    if path is not None:  # an explicit path is the only place to look
        for candidate in (Path(path), Path(path) / name):
            if all((candidate / file).is_file() for file in _FR1_FILES):
                return candidate.resolve()
        raise InputError(f"{path}: no {name} dataset here (expected {' and '.join(_FR1_FILES)})")
    candidates: list[Path] = []
    env = os.environ.get("GPNOISE_DATA")
    if env:
        candidates += [Path(env), Path(env) / name]
    candidates.append(Path(str(resources.files("gpnoise.data") / name)))
    for candidate in candidates:
        if all((candidate / file).is_file() for file in _FR1_FILES):
            return candidate.resolve()
    return None


def fr1_xyz_error(
    path: str | Path | None = None, max_dt: float = 0.02, align: str = "se3", align_fraction: float = 1.0
) -> ErrorSeries:
    """RGBDSLAM's position error on TUM fr1_xyz, times in seconds from the first pose
    (``align_fraction``: fit the alignment on that first fraction of the poses only).

    Raises InputError when the dataset cannot be found (see :func:`find_dataset`).

    Examples
    --------
    >>> from gpnoise.data import fr1_xyz_error
    >>> run = fr1_xyz_error()  # the embedded TUM fr1_xyz: RGBDSLAM against motion capture
    >>> run.error.shape, round(float(run.scale), 4)
    ((786, 3), 1.0)
    """
    directory = find_dataset(FR1_XYZ, path)
    if directory is None:
        raise InputError(f"the {FR1_XYZ} dataset was not found: pass its directory or set GPNOISE_DATA")
    estimate = read_tum(directory / "rgbdslam.txt")
    reference = read_tum(directory / "groundtruth.txt")
    series = position_error(estimate, reference, max_dt=max_dt, align=align, align_fraction=align_fraction)
    return series._replace(t=series.t - series.t[0])
