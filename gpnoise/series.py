"""The sample autocorrelation of a series: one estimator for fitting, checks, diagnostics and plots."""

from __future__ import annotations

import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)

from gpnoise._arrays import as_float_array
from gpnoise.errors import InputError

__all__ = ["acf", "white_noise_band"]


def acf(v: np.ndarray, max_lag: int = 30) -> np.ndarray:
    """Sample autocorrelation per axis, NaN-aware: shape (max_lag + 1, m), row 0 = 1.

    r_k = sum_t x_t x_{t+k} / sum_t x_t^2 over pairs where both values exist, x = v - mean
    (the standard biased estimator of Box & Jenkins, which keeps the ACF positive definite),
    computed for all lags at once by FFT in O(T log T). An axis that never varies has no
    autocorrelation: its column is NaN.
    """
    values = as_float_array("v", v)
    values = values[:, None] if values.ndim == 1 else values
    if values.ndim != 2 or values.shape[0] == 0:
        raise InputError(f"v: expected a series of shape (T, m) or (T,), got shape {np.shape(values)}")
    if isinstance(max_lag, bool) or not isinstance(max_lag, int) or max_lag < 0 or max_lag >= values.shape[0]:
        raise InputError(f"max_lag: expected an integer in [0, T) = [0, {values.shape[0]}), got {max_lag!r}")
    if np.any(np.isinf(values)):
        raise InputError("v: contains infinite values (use NaN for a missing value)")
    if np.all(np.isnan(values)):
        raise InputError("v: every value is missing")
    largest = np.max(np.abs(np.nan_to_num(values)), axis=0)
    # Correlation is scale-free: work in units of each axis's largest value, so squares cannot overflow.
    units = np.where(largest > 0, largest, 1.0)
    centred = np.nan_to_num(values / units - np.nanmean(values / units, axis=0))
    size = 1 << int(np.ceil(np.log2(2 * values.shape[0])))
    spectrum = np.fft.rfft(centred, n=size, axis=0)
    products = np.fft.irfft(spectrum * np.conj(spectrum), n=size, axis=0)[: max_lag + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(products[0] > 0, products / products[0], np.nan)


def white_noise_band(num_steps: int, level: float = 0.95) -> float:
    """Half-width of the band in which the ACF of white noise lies at each lag (about 1.96/sqrt(T))."""
    return float(scipy.stats.norm.ppf(0.5 + level / 2.0) / np.sqrt(num_steps))
