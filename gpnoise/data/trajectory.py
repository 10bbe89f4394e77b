"""Trajectory files, timestamp association, rigid alignment, and the position-error series.

Formats, named the same everywhere (`format=` here, `--format` on the command line):

- ``tum``: ``t x y z qx qy qz qw`` per line, whitespace separated, ``#`` comments (TUM RGB-D).
- ``kitti``: 12 numbers per line, the row-major 3x4 pose [R | p]; times from a separate
  file (one per line, KITTI ``times.txt``) or the line index.
- ``euroc``: EuRoC ground-truth CSV, nanosecond timestamps first, then p (x, y, z) and
  q (w, x, y, z), further columns ignored; ``#`` header line.
- ``csv``: a header naming ``t,x,y,z`` (and optionally ``qx,qy,qz,qw``).

The error series follows the TUM/evo convention: associate each estimate with the nearest
reference pose in time (within ``max_dt``), align the estimate to the reference rigidly
(Umeyama 1991, "Least-squares estimation of transformation parameters between two point
patterns"), and take estimate minus reference positions.
"""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gpnoise._arrays import read_text
from gpnoise._io import check_path
from gpnoise.errors import InputError, shown

__all__ = ["ALIGNMENTS", "FORMATS", "KITTI_ROTATION_TOL", "DuplicateTimestampWarning", "ErrorSeries",
           "Trajectory", "associate", "position_error", "read_csv_trajectory", "read_euroc", "read_kitti",
           "read_trajectory", "read_tum", "umeyama"]  # fmt: skip

#: The trajectory formats read_trajectory reads.
FORMATS = ("tum", "kitti", "euroc", "csv")
#: The alignments of position_error: rigid (se3), with a scale (sim3), or none.
ALIGNMENTS = ("se3", "sim3", "none")


class DuplicateTimestampWarning(UserWarning):
    """A trajectory file repeated timestamps; the repeats were dropped.

    Examples
    --------
    >>> import tempfile, pathlib, warnings
    >>> from gpnoise.data import DuplicateTimestampWarning, read_trajectory
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "track.txt"
    >>> rows = ["0.0 0 0 0 0 0 0 1", "0.0 1 0 0 0 0 0 1", "0.1 2 0 0 0 0 0 1"]  # a repeated time
    >>> _ = path.write_text("".join(row + chr(10) for row in rows))
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     track = read_trajectory(path, "tum")
    >>> track.t.tolist(), [w.category is DuplicateTimestampWarning for w in caught]
    ([0.0, 0.1], [True])
    """


class Trajectory(NamedTuple):
    """Poses over time: t (T,) seconds, increasing; position (T, 3); orientation (T, 4) xyzw or None.

    Examples
    --------
    >>> from gpnoise.data import Trajectory, find_dataset, read_trajectory
    >>> track = read_trajectory(find_dataset() / "groundtruth.txt")
    >>> isinstance(track, Trajectory), track._fields
    (True, ('t', 'position', 'orientation'))
    """

    t: np.ndarray
    position: np.ndarray
    orientation: np.ndarray | None


def _numbers(path: Path, line_number: int, fields: list[str], expected: int | None, minimum: int = 0) -> list[float]:
    if expected is not None and len(fields) != expected:
        raise InputError(f"{path}:{line_number}: expected {expected} values, got {len(fields)}")
    if len(fields) < minimum:
        raise InputError(f"{path}:{line_number}: expected at least {minimum} values, got {len(fields)}")
    try:
        values = [float(field) for field in fields]
    except ValueError:
        bad = next(f for f in fields if not _is_float(f))
        raise InputError(f"{path}:{line_number}: not a number: {bad!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{path}:{line_number}: non-finite value")
    return values


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _finish(path: Path, times: np.ndarray, position: np.ndarray, orientation: np.ndarray | None) -> Trajectory:
    """Sort checks, duplicate removal (with a warning that counts them), minimum size."""
    if times.size == 0:
        raise InputError(f"{path}: no poses found")
    if np.any(np.diff(times) < 0):
        i = int(np.flatnonzero(np.diff(times) < 0)[0]) + 1
        raise InputError(
            f"{path}: timestamps must not decrease (pose {i + 1} at t = {shown(times[i])} after {shown(times[i - 1])})"
        )
    repeated = np.concatenate([[False], np.diff(times) == 0])
    if repeated.any():
        warnings.warn(
            f"{path}: dropped {int(repeated.sum())} poses with repeated timestamps",
            DuplicateTimestampWarning,
            stacklevel=3,
        )
        keep = ~repeated
        times, position = times[keep], position[keep]
        orientation = orientation[keep] if orientation is not None else None
    return Trajectory(times, position, orientation)


def read_tum(path: str | Path) -> Trajectory:
    """A TUM trajectory: ``t x y z qx qy qz qw`` per line, comments with ``#``."""
    path = Path(path)
    rows = []
    for line_number, line in enumerate(read_text(path).splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if text:
            rows.append(_numbers(path, line_number, text.replace(",", " ").split(), 8))
    data = np.array(rows, dtype=float).reshape(-1, 8)
    return _finish(path, data[:, 0], data[:, 1:4], data[:, 4:8])


def _quaternion_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """xyzw quaternions from rotation matrices (..., 3, 3), via scipy."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rotation).as_quat()


#: How far from orthonormal a KITTI pose's rotation block may be (files carry ~1e-9 rounding).
KITTI_ROTATION_TOL = 1e-3


def read_kitti(path: str | Path, times: str | Path | None = None) -> Trajectory:
    """KITTI poses (3x4 row-major per line) with times from ``times`` (one per line) or the index."""
    path = Path(path)
    rows = []
    for line_number, line in enumerate(read_text(path).splitlines(), start=1):
        if line.strip():
            rows.append(_numbers(path, line_number, line.split(), 12))
    poses = np.array(rows, dtype=float).reshape(-1, 3, 4)
    if times is None:
        stamps = np.arange(poses.shape[0], dtype=float)
    else:
        times_path = Path(times)
        stamps_list = []
        for line_number, line in enumerate(read_text(times_path).splitlines(), start=1):
            if line.strip():
                stamps_list.append(_numbers(times_path, line_number, line.split(), 1)[0])
        stamps = np.array(stamps_list)
        if stamps.size != poses.shape[0]:
            raise InputError(f"{times_path}: {stamps.size} times for {poses.shape[0]} poses in {path}")
    rotations = poses[:, :, :3]
    # A pose's 3x3 block must be a rotation (orthonormal, det +1) up to the file's rounding.
    error = np.max(np.abs(rotations @ np.swapaxes(rotations, 1, 2) - np.eye(3)), axis=(1, 2)) if poses.size else []
    bad = np.flatnonzero(~(np.asarray(error) < KITTI_ROTATION_TOL))
    if bad.size or (poses.size and np.any(np.linalg.det(rotations) < 0)):
        index = int(bad[0]) if bad.size else int(np.flatnonzero(np.linalg.det(rotations) < 0)[0])
        raise InputError(f"{path}: pose {index + 1} is not a rotation (its 3x3 block must be orthonormal, det +1)")
    orientation = _quaternion_from_matrix(rotations) if poses.size else None
    return _finish(path, stamps, poses[:, :, 3], orientation)


def read_euroc(path: str | Path) -> Trajectory:
    """EuRoC ground truth CSV: ``t[ns], px, py, pz, qw, qx, qy, qz, ...``; ``#`` header."""
    path = Path(path)
    rows = []
    for line_number, line in enumerate(read_text(path).splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        rows.append(_numbers(path, line_number, [f.strip() for f in text.split(",")], None, minimum=8)[:8])
    data = np.array(rows, dtype=float).reshape(-1, 8)
    orientation = data[:, [5, 6, 7, 4]]  # wxyz -> xyzw
    return _finish(path, data[:, 0] * 1e-9, data[:, 1:4], orientation)


def read_csv_trajectory(path: str | Path) -> Trajectory:
    """A CSV with a header naming t, x, y, z (and optionally qx, qy, qz, qw)."""
    path = Path(path)
    lines = [row for row in csv.reader(read_text(path).splitlines()) if row and any(c.strip() for c in row)]
    if not lines:
        raise InputError(f"{path}: empty file (expected a header 't,x,y,z')")
    header = [cell.strip().lower() for cell in lines[0]]
    missing = [name for name in ("t", "x", "y", "z") if name not in header]
    if missing:
        raise InputError(f"{path}:1: header lacks column(s) {', '.join(missing)} (expected t,x,y,z)")
    has_q = all(name in header for name in ("qx", "qy", "qz", "qw"))
    wanted = ["t", "x", "y", "z", *(["qx", "qy", "qz", "qw"] if has_q else [])]
    index = [header.index(name) for name in wanted]
    rows = []
    for line_number, row in enumerate(lines[1:], start=2):
        values = _numbers(path, line_number, [c.strip() for c in row], len(header))
        rows.append([values[i] for i in index])
    data = np.array(rows, dtype=float).reshape(-1, len(wanted))
    return _finish(path, data[:, 0], data[:, 1:4], data[:, 4:8] if has_q else None)


def read_trajectory(path: str | Path, format: str = "tum", times: str | Path | None = None) -> Trajectory:  # noqa: A002
    """Read a trajectory in one of :data:`FORMATS`; ``times`` is the KITTI times file.

    Examples
    --------
    >>> from gpnoise.data import find_dataset, read_trajectory
    >>> track = read_trajectory(find_dataset() / "rgbdslam.txt", "tum")
    >>> track.t.shape, track.position.shape, track.orientation.shape  # times (s), positions (m), quaternions
    ((788,), (788, 3), (788, 4))
    """
    if not isinstance(format, str) or format not in FORMATS:
        raise InputError(f"format: expected one of {', '.join(FORMATS)}, got {format!r}")
    path = check_path("path", path)
    times = None if times is None else check_path("times", times)
    if times is not None and format != "kitti":
        raise InputError(f"times: a separate times file is only for the kitti format, not {format!r}")
    if format == "tum":
        return read_tum(path)
    if format == "kitti":
        return read_kitti(path, times)
    if format == "euroc":
        return read_euroc(path)
    return read_csv_trajectory(path)


def associate(estimate_t: np.ndarray, reference_t: np.ndarray, max_dt: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) matching each estimate time to the nearest reference time within max_dt.

    A reference pose is used at most once (by the estimate closest to it). Returns two
    increasing integer arrays of equal length.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.data import associate
    >>> estimate, reference = associate(np.array([0.0, 1.0, 2.0]), np.array([0.01, 0.99, 1.5, 2.05]))
    >>> estimate.tolist(), reference.tolist()  # pairs within max_dt = 0.02 s; 2.0 has none
    ([0, 1], [0, 1])
    """
    if isinstance(max_dt, bool) or not (isinstance(max_dt, (int, float)) and max_dt > 0 and math.isfinite(max_dt)):
        raise InputError(f"max_dt: expected a positive number of seconds, got {max_dt!r}")
    estimate_t, reference_t = _times("estimate_t", estimate_t), _times("reference_t", reference_t)
    right = np.clip(np.searchsorted(reference_t, estimate_t), 1, max(reference_t.size - 1, 1))
    left = right - 1
    left_gap = np.abs(estimate_t - reference_t[left])
    right_gap = np.abs(reference_t[np.minimum(right, reference_t.size - 1)] - estimate_t)
    nearest = np.where(right_gap < left_gap, np.minimum(right, reference_t.size - 1), left)
    gaps = np.abs(reference_t[nearest] - estimate_t)
    candidates = np.flatnonzero(gaps <= max_dt)
    # One estimate per reference pose: keep the closest.
    order = candidates[np.argsort(gaps[candidates], kind="stable")]
    _, first = np.unique(nearest[order], return_index=True)
    chosen = np.sort(order[first])
    return chosen, nearest[chosen]


def _times(name: str, values: object) -> np.ndarray:
    try:
        times = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected an array of times, got {type(values).__name__}") from None
    if times.size == 0:
        raise InputError(f"{name}: no times given")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0):
        raise InputError(f"{name}: times must be finite and sorted")
    return times


def _points(name: str, values: object) -> np.ndarray:
    try:
        points = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected an (N, 3) array of positions, got {type(values).__name__}") from None
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 3:
        raise InputError(f"{name}: expected an (N, 3) array of positions with N >= 3, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise InputError(f"{name}: positions must be finite")
    return points


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Rotation R, translation p and scale s minimising sum ||target - (s R source + p)||^2.

    source, target : (N, 3). Umeyama (1991), eqs. 40-42; a reflection is excluded. A scale
    needs a source that moves: InputError for one whose positions are all equal.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.data import umeyama
    >>> source = np.random.default_rng(0).standard_normal((20, 3))
    >>> turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    >>> R, shift, scale = umeyama(source, source @ turn.T + [1.0, 2.0, 3.0])  # target = R source + shift
    >>> bool(np.allclose(R, turn)), shift.round(6).tolist(), scale
    (True, [1.0, 2.0, 3.0], 1.0)
    """
    source, target = _points("source", source), _points("target", target)
    if source.shape != target.shape:
        raise InputError(f"umeyama: source {source.shape} and target {target.shape} differ in shape")
    mean_s, mean_t = source.mean(axis=0), target.mean(axis=0)
    centred_s, centred_t = source - mean_s, target - mean_t
    covariance = centred_t.T @ centred_s / source.shape[0]
    u, singular, vt = np.linalg.svd(covariance)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    rotation = u @ sign @ vt
    spread = float(np.mean(np.sum(centred_s**2, axis=1)))
    if with_scale and not spread > 1e-24 * max(float(np.max(np.abs(source))), 1e-300) ** 2:
        raise InputError("align: sim3 needs an estimate that moves; its positions are all equal (use se3 or none)")
    scale = float(np.trace(np.diag(singular) @ sign) / spread) if with_scale else 1.0
    if not scale > 0:
        raise InputError("align: sim3 found no positive scale (the reference does not move with the estimate)")
    translation = mean_t - scale * rotation @ mean_s
    return rotation, translation, scale


class ErrorSeries(NamedTuple):
    """The position error of an estimate: t (T,), error (T, 3) = aligned estimate - reference.

    reference (T, 3): the associated reference positions (the truth), so that
    reference + error is the aligned estimate; rotation (3, 3), translation (3,), scale:
    the alignment applied to the estimate.

    Examples
    --------
    >>> from gpnoise.data import ErrorSeries, fr1_xyz_error
    >>> run = fr1_xyz_error()
    >>> isinstance(run, ErrorSeries), run.reference.shape, run.rotation.shape  # the alignment's rotation
    (True, (786, 3), (3, 3))
    """

    t: np.ndarray
    error: np.ndarray
    reference: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    scale: float


def position_error(
    estimate: Trajectory,
    reference: Trajectory,
    max_dt: float = 0.02,
    align: str = "se3",
    min_pairs: int = 10,
    align_fraction: float = 1.0,
) -> ErrorSeries:
    """Associate, align (``se3`` default, ``sim3`` for monocular scale, ``none``) and subtract.

    ``align_fraction`` < 1 fits the alignment on the first fraction of the associated pairs
    only (then applies it to all), so that a later test part does not leak into it.

    Examples
    --------
    >>> from gpnoise.data import find_dataset, position_error, read_trajectory
    >>> folder = find_dataset()
    >>> run = position_error(read_trajectory(folder / "rgbdslam.txt"), read_trajectory(folder / "groundtruth.txt"))
    >>> run.t.shape, run.error.shape  # estimate minus reference after a rigid (se3) alignment, in m
    ((786,), (786, 3))
    """
    for name, value in (("estimate", estimate), ("reference", reference)):
        if not isinstance(value, Trajectory):
            raise InputError(
                f"{name}: expected a gpnoise.data.Trajectory (read_trajectory), got {type(value).__name__}"
            )
    if not isinstance(align, str) or align not in ALIGNMENTS:
        raise InputError(f"align: expected one of {', '.join(ALIGNMENTS)}, got {shown(align)}")
    if isinstance(min_pairs, bool) or not isinstance(min_pairs, (int, np.integer)) or min_pairs < 3:
        raise InputError(
            f"min_pairs: expected an integer >= 3 (a rigid fit needs three points), got {shown(min_pairs)}"
        )
    if not (isinstance(align_fraction, (int, float)) and 0.0 < align_fraction <= 1.0):
        raise InputError(f"align_fraction: expected a number in (0, 1], got {align_fraction!r}")
    i, j = associate(estimate.t, reference.t, max_dt)
    if i.size < min_pairs:
        raise InputError(
            f"only {i.size} estimate poses lie within max_dt = {max_dt} s of a reference pose "
            f"(need {min_pairs}); check that both files use the same clock"
        )
    source, target = estimate.position[i], reference.position[j]
    fitted = max(int(align_fraction * i.size), 3)
    if align == "none":
        rotation, translation, scale = np.eye(3), np.zeros(3), 1.0
    else:
        rotation, translation, scale = umeyama(source[:fitted], target[:fitted], with_scale=align == "sim3")
    aligned = scale * source @ rotation.T + translation
    return ErrorSeries(estimate.t[i], aligned - target, target, rotation, translation, scale)
