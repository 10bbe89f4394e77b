"""The one result type every filter returns, and the smoother's."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpnoise._arrays import read_only

__all__ = ["FIELDS", "FilterResult", "SmootherResult"]

#: The per-step arrays of a FilterResult, in order.
FIELDS = ("mean", "cov", "predicted_mean", "predicted_cov", "innovation", "innovation_cov", "log_pred")


@dataclass(frozen=True)
class FilterResult:
    """Per-step output of a filter over T measurements of an n-state, m-axis system.

    The one result record: a batch of S runs (posterior draws, the Kalman core's members)
    carries the same fields with a leading axis S; ``member(s)`` is one run.

    Attributes
    ----------
    method : str
        The filter that produced it ("kalman", "exact", "augmented", "paper", "paper_conditioned", "ar", "ekf",
        "ukf"; the last two Gaussian approximations, whose ``log_pred`` is the approximation's).
    mean : ndarray, shape (T, n)
        Filtered mean E[x_t | z_1..t].
    cov : ndarray, shape (T, n, n)
        Filtered covariance Cov[x_t | z_1..t] (as the filter believes it).
    predicted_mean : ndarray, shape (T, n)
        E[x_t | z_1..t-1]; row 0 is the prior x0.
    predicted_cov : ndarray, shape (T, n, n)
        Cov[x_t | z_1..t-1]; row 0 is the prior P0.
    innovation : ndarray, shape (T, m)
        z_t - E[z_t | z_1..t-1]; NaN where z_t is missing.
    innovation_cov : ndarray, shape (T, m, m)
        Cov[z_t | z_1..t-1] for all axes, observed or not.
    log_pred : ndarray, shape (T,)
        log p(z_t | z_1..t-1) over the observed axes of z_t (0 where none is observed).
        Their sum is the exact log-likelihood when the filter is exact.
    window : int or None
        The window N the paper's filter or the AR filter used (given, or chosen by ``window="auto"``);
        None for the full history and for the other filters.
    form : str or None
        How the Kalman core represented the covariance ("covariance", or "sqrt": the square-root form); None for
        the filters outside the core.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> t = np.arange(20.0)
    >>> result = gpnoise.filter(gpnoise.random_walk(0.1), np.sin(t), t, noise=White(0.5))
    >>> result.mean.shape, result.cov.shape, result.innovation.shape, result.log_pred.shape
    ((20, 1), (20, 1, 1), (20, 1), (20,))
    >>> bool(np.isclose(result.log_likelihood, result.log_pred.sum()))  # log p(z) = sum_t log p(z_t | z_<t)
    True
    """

    method: str
    mean: np.ndarray
    cov: np.ndarray
    predicted_mean: np.ndarray
    predicted_cov: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    log_pred: np.ndarray
    window: int | None = None
    form: str | None = None

    def __post_init__(self) -> None:
        for name in FIELDS:
            object.__setattr__(self, name, read_only(getattr(self, name)))

    def member(self, index: int) -> FilterResult:
        """Run ``index`` of a batched result, as a plain FilterResult."""
        return FilterResult(self.method, *(getattr(self, name)[index] for name in FIELDS), self.window, self.form)

    @property
    def log_likelihood(self) -> float | np.ndarray:
        """sum_t log p(z_t | z_1..t-1): the log marginal likelihood of z under the filter's model
        (one per run, shape (S,), for a batch)."""
        total = np.sum(self.log_pred, axis=-1)
        return float(total) if np.ndim(total) == 0 else total

    @property
    def std(self) -> np.ndarray:
        """Filtered standard deviations sqrt(diag(cov)), shape (T, n)."""
        return np.sqrt(np.diagonal(self.cov, axis1=-2, axis2=-1))

    def __len__(self) -> int:
        return int(self.mean.shape[-2])


@dataclass(frozen=True)
class SmootherResult:
    """Smoothed moments E[x_t | z_1..T] and Cov[x_t | z_1..T].

    Attributes
    ----------
    method : str
    mean : ndarray, shape (T, n)
    cov : ndarray, shape (T, n, n)

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> t = np.arange(20.0)
    >>> smoothed = gpnoise.smooth(gpnoise.random_walk(0.1), np.sin(t), t, noise=White(0.5))
    >>> type(smoothed).__name__, smoothed.mean.shape, smoothed.cov.shape
    ('SmootherResult', (20, 1), (20, 1, 1))
    """

    method: str
    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", read_only(self.mean))
        object.__setattr__(self, "cov", read_only(self.cov))

    @property
    def std(self) -> np.ndarray:
        """Smoothed standard deviations, shape (T, n)."""
        return np.sqrt(np.diagonal(self.cov, axis1=-2, axis2=-1))
