"""Accuracy and calibration of a filter's output against a known truth.

NEES (normalised estimation error squared, Bar-Shalom et al. 2001, sec. 5.4): for a
calibrated filter e_t^T P_t^{-1} e_t ~ chi^2(n), so its mean over runs is n.
"""

from __future__ import annotations

import numpy as np
import scipy.stats

from gpnoise.errors import InputError
from gpnoise.filters.result import FilterResult


def _errors(result: FilterResult, truth: np.ndarray) -> np.ndarray:
    truth = np.asarray(truth, dtype=float)
    if truth.ndim == 1:
        truth = truth[:, None]
    if truth.shape != result.mean.shape:
        raise InputError(f"truth: expected shape {result.mean.shape} (the filter's mean), got {truth.shape}")
    return result.mean - truth


def rmse(result: FilterResult, truth: np.ndarray) -> np.ndarray:
    """Root-mean-square error per state coordinate over time, shape (n,)."""
    return np.sqrt(np.mean(_errors(result, truth) ** 2, axis=0))


def nees(result: FilterResult, truth: np.ndarray) -> np.ndarray:
    """e_t^T P_t^{-1} e_t per step, shape (T,); chi^2(n) distributed when calibrated."""
    errors = _errors(result, truth)
    solved = np.linalg.solve(result.cov, errors[..., None])[..., 0]
    return np.sum(errors * solved, axis=-1)


def coverage(result: FilterResult, truth: np.ndarray, level: float = 0.95) -> np.ndarray:
    """Fraction of steps whose truth lies in the central ``level`` marginal interval, shape (n,)."""
    if not 0.0 < level < 1.0:
        raise InputError(f"level: expected a probability in (0, 1), got {level!r}")
    half_width = scipy.stats.norm.ppf(0.5 + level / 2.0) * result.std
    return np.mean(np.abs(_errors(result, truth)) <= half_width, axis=0)
