"""Accuracy and calibration of a filter's output against a known truth.

NEES (normalised estimation error squared, Bar-Shalom et al. 2001, sec. 5.4): for a
calibrated filter e_t^T P_t^{-1} e_t ~ chi^2(n), so its mean over runs is n.
"""

from __future__ import annotations

import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)

from gpnoise._arrays import as_float_array
from gpnoise.errors import InputError
from gpnoise.filters.result import FilterResult, SmootherResult
from gpnoise.series import acf
from gpnoise.validation import check_integer, check_number

__all__ = ["chi2_band", "coverage", "evaluate", "ljung_box", "monte_carlo_mean", "nees", "nis", "rmse"]


def _result(result: object) -> FilterResult | SmootherResult:
    if not isinstance(result, (FilterResult, SmootherResult)):
        raise InputError(f"result: expected a FilterResult or SmootherResult, got {type(result).__name__}")
    return result


def _moments(result: FilterResult, truth: np.ndarray, H: object = None) -> tuple[np.ndarray, np.ndarray]:
    """The errors (T, k) and covariances (T, k, k) of the quantity the truth is of: the state (k = n), or H x."""
    result = _result(result)
    truth = as_float_array("truth", truth)
    if truth.ndim == 1:
        truth = truth[:, None]
    mean, cov = result.mean, result.cov
    if H is not None:
        H = as_float_array("H", H)
        if H.ndim != 2 or H.shape[1] != mean.shape[1]:
            raise InputError(f"H: expected shape (k, {mean.shape[1]}) (the state's size), got {H.shape}")
        mean, cov = mean @ H.T, H @ cov @ H.T
    if truth.shape != mean.shape:
        what = "the filter's mean" if H is None else "H times the filter's mean"
        raise InputError(f"truth: expected shape {mean.shape} ({what}), got {truth.shape}")
    return mean - truth, cov


def rmse(result: FilterResult, truth: np.ndarray, H: object = None) -> np.ndarray:
    """Root mean squared error per component over time, shape (n,) (or (k,) with ``H``).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> t = np.arange(100.0)
    >>> system = gpnoise.constant_velocity(accel_var=0.01)
    >>> run = gpnoise.simulate.trajectory(system, t, White(0.2), rng=0)
    >>> result = gpnoise.filter(system, run.z, t, noise=White(0.2))
    >>> gpnoise.diagnostics.rmse(result, run.states).shape  # position and velocity
    (2,)
    >>> gpnoise.diagnostics.rmse(result, run.states[:, :1], H=[[1.0, 0.0]]).shape  # the position's alone
    (1,)
    """
    return np.sqrt(np.mean(_moments(result, truth, H)[0] ** 2, axis=0))


def nees(result: FilterResult, truth: np.ndarray, H: object = None) -> np.ndarray:
    """The normalised estimation error squared e_t^T P_t^{-1} e_t per step, shape (T,).

    Parameters
    ----------
    result : FilterResult or SmootherResult
        The estimate: its ``mean`` (T, n) and ``cov`` (T, n, n).
    truth : array_like
        (T, n) the true states, or (T, k) the true values of H x_t when ``H`` is given.
    H : array_like, optional
        (k, n): the truth is of H x (positions only, say), whose error covariance is H P_t H^T.

    Returns
    -------
    numpy.ndarray
        (T,), chi^2(n) (chi^2(k) with ``H``) distributed at each step when the filter is calibrated.

    Examples
    --------
    >>> import numpy as np, gpnoise
    >>> t = np.arange(50.0)
    >>> system = gpnoise.constant_velocity(accel_var=0.01)
    >>> run = gpnoise.simulate.trajectory(system, t, gpnoise.kernels.White(0.1), rng=0)
    >>> result = gpnoise.filter(system, run.z, t, noise=gpnoise.kernels.White(0.1))
    >>> gpnoise.diagnostics.nees(result, run.states).shape
    (50,)
    >>> positions = gpnoise.diagnostics.nees(result, run.states[:, :1], H=[[1.0, 0.0]])  # the position alone
    >>> bool(positions.mean() < 2.0)  # chi^2(1): mean 1
    True
    """
    errors, cov = _moments(result, truth, H)
    solved = np.linalg.solve(cov, errors[..., None])[..., 0]
    return np.sum(errors * solved, axis=-1)


def coverage(result: FilterResult, truth: np.ndarray, level: float = 0.95, H: object = None) -> np.ndarray:
    """Fraction of steps whose truth lies in the central ``level`` marginal interval, shape (n,) (or (k,) with
    ``H``, the truth then of H x).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> t = np.arange(400.0)
    >>> system = gpnoise.random_walk(0.01)
    >>> run = gpnoise.simulate.trajectory(system, t, White(0.2), rng=0)
    >>> result = gpnoise.filter(system, run.z, t, noise=White(0.2))
    >>> share = gpnoise.diagnostics.coverage(result, run.states, 0.95)  # (n,)
    >>> share.shape, bool(0.9 < share[0] <= 1.0)
    ((1,), True)
    """
    level = check_number("level", level, 0.0, 1.0)
    errors, cov = _moments(result, truth, H)
    half_width = scipy.stats.norm.ppf(0.5 + level / 2.0) * np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    return np.mean(np.abs(errors) <= half_width, axis=0)


def monte_carlo_mean(values: object, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The mean of independent Monte Carlo replicates along ``axis`` and its standard error,
    std / sqrt(R) with R the number of replicates (R >= 2): what a number averaged over seeds
    is known to, so that "NEES 1.04 +- 0.06" can be told apart from "NEES 1".

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> mean, error = gpnoise.diagnostics.monte_carlo_mean(np.array([1.0, 1.2, 0.9, 1.1]))
    >>> round(float(mean), 3), round(float(error), 3)
    (1.05, 0.065)
    """
    values = as_float_array("values", values)
    count = values.shape[axis] if values.ndim else 0
    if count < 2:
        raise InputError(f"values: a standard error needs at least 2 replicates along axis {axis}, got {count}")
    return values.mean(axis=axis), values.std(axis=axis, ddof=1) / np.sqrt(count)


def chi2_band(dof: int, count: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided band for the average of ``count`` independent chi^2(dof) values.

    For NEES averaged over N Monte Carlo runs at one step (Bar-Shalom et al. 2001, sec. 5.4.2),
    or NIS averaged over time (innovations of a correct filter are independent).

    Examples
    --------
    >>> import gpnoise
    >>> low, high = gpnoise.diagnostics.chi2_band(dof=3, count=50)  # the mean of 50 chi^2(3), 95%
    >>> round(low, 3), round(high, 3)
    (2.36, 3.716)
    """
    dof, count = check_integer("dof", dof), check_integer("count", count)
    level = check_number("level", level, 0.0, 1.0)
    low, high = scipy.stats.chi2.ppf([(1 - level) / 2, (1 + level) / 2], df=float(dof) * float(count))
    return float(low / count), float(high / count)


def _whitened_innovations(result: FilterResult) -> tuple[np.ndarray, np.ndarray]:
    """Innovations whitened by the Cholesky factor of their covariance, observed axes only.

    Returns (T, m) whitened values (NaN where missing) and the number observed per step.
    """
    if not isinstance(result, FilterResult):
        raise InputError(f"result: expected a FilterResult, got {type(result).__name__}")
    innovation, cov = result.innovation, result.innovation_cov
    out = np.full(innovation.shape, np.nan)
    counts = np.zeros(innovation.shape[0], dtype=int)
    for k in range(innovation.shape[0]):
        idx = np.flatnonzero(~np.isnan(innovation[k]))
        counts[k] = idx.size
        if idx.size:
            try:
                chol = np.linalg.cholesky(cov[k][np.ix_(idx, idx)])
            except np.linalg.LinAlgError:
                raise InputError(f"result: the innovation covariance at step {k} is not positive definite") from None
            out[k, idx] = np.linalg.solve(chol, innovation[k, idx])
    return out, counts


def nis(result: FilterResult) -> np.ndarray:
    """Normalised innovation squared per step, shape (T,): chi^2(observed axes) when calibrated; NaN if none.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> t = np.arange(400.0)
    >>> system = gpnoise.random_walk(0.01)
    >>> run = gpnoise.simulate.trajectory(system, t, White(0.2), rng=0)
    >>> values = gpnoise.diagnostics.nis(gpnoise.filter(system, run.z, t, noise=White(0.2)))  # (T,), chi^2(m)
    >>> low, high = gpnoise.diagnostics.chi2_band(1, values.size)
    >>> bool(low < values.mean() < high)  # inside the 95% band of the mean of 400 chi^2(1)
    True
    """
    whitened, counts = _whitened_innovations(result)
    values = np.nansum(whitened**2, axis=1)
    return np.where(counts > 0, values, np.nan)


def ljung_box(series: np.ndarray, lags: int = 10) -> tuple[float, float]:
    """Ljung-Box portmanteau test of whiteness: (Q, p-value) over lags 1..``lags``.

    Q = T (T + 2) sum_k r_k^2 / (T - k) ~ chi^2(lags) for white noise (Ljung & Box 1978).
    NaN entries are dropped first.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> rng = np.random.default_rng(0)
    >>> white = rng.standard_normal(500)
    >>> q, p = gpnoise.diagnostics.ljung_box(white, lags=10)
    >>> bool(p > 0.01)
    True
    >>> q, p = gpnoise.diagnostics.ljung_box(np.convolve(white, np.ones(5), "same"), lags=10)  # correlated
    >>> bool(p < 1e-6)
    True
    """
    values = as_float_array("series", series).ravel()
    values = values[~np.isnan(values)]
    size = values.size
    if not isinstance(lags, int) or not 1 <= lags < size:
        raise InputError(f"lags: expected an integer in [1, {size}), got {lags!r}")
    correlation = acf(values, lags)[1:, 0]
    q = size * (size + 2) * np.sum(correlation**2 / (size - np.arange(1, lags + 1)))
    return float(q), float(scipy.stats.chi2.sf(q, df=lags))


def evaluate(result: FilterResult, truth: np.ndarray, levels: tuple[float, ...] = (0.5, 0.9, 0.95), lags: int = 10):
    """Accuracy and calibration of a filter result (or a draws mixture) against a truth.

    Rows: RMSE per state; mean NEES with the chi^2 band it would have if errors were
    independent over time (they are not for a single run: a guide, not a test); mean NIS
    with its chi^2 band (innovations of a correct filter *are* independent); coverage of the
    central intervals at ``levels`` per state; and the Ljung-Box test of the whitened
    innovations (each axis), whose p-value should not be small for a well-modelled filter.

    Returns
    -------
    pandas.DataFrame
        Index: metric name. Columns: value, expected, low, high (the band, NaN where none).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> t = np.arange(200.0)
    >>> system = gpnoise.random_walk(0.01)
    >>> run = gpnoise.simulate.trajectory(system, t, White(0.2), rng=0)
    >>> table = gpnoise.diagnostics.evaluate(gpnoise.filter(system, run.z, t, noise=White(0.2)), run.states)
    >>> list(table.columns), "nees" in table.index and "nis" in table.index
    (['value', 'expected', 'low', 'high'], True)
    """
    import pandas as pd

    truth = np.asarray(truth, dtype=float)
    truth = truth[:, None] if truth.ndim == 1 else truth
    num_steps, n = result.mean.shape
    rows = {}
    for i, value in enumerate(rmse(result, truth)):
        rows[f"rmse[{i}]"] = (value, np.nan, np.nan, np.nan)
    nees_band = chi2_band(n, num_steps)
    rows["nees"] = (float(np.mean(nees(result, truth))), float(n), *nees_band)
    nis_values = nis(result)
    observed = np.isfinite(nis_values)
    whitened, counts = _whitened_innovations(result)
    mean_dof = float(np.mean(counts[observed])) if observed.any() else np.nan
    nis_band = chi2_band(max(round(mean_dof), 1), int(observed.sum()))
    rows["nis"] = (float(np.nanmean(nis_values)), mean_dof, *nis_band)
    for level in levels:
        for i, value in enumerate(coverage(result, truth, level)):
            rows[f"coverage{level:g}[{i}]"] = (float(value), float(level), np.nan, np.nan)
    for axis in range(whitened.shape[1]):
        q, p = ljung_box(whitened[:, axis], lags)
        rows[f"ljung_box_q[{axis}]"] = (q, float(lags), np.nan, float(scipy.stats.chi2.ppf(0.95, lags)))
        rows[f"ljung_box_p[{axis}]"] = (p, np.nan, 0.05, 1.0)
    return pd.DataFrame.from_dict(rows, orient="index", columns=["value", "expected", "low", "high"])
