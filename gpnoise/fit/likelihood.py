"""Exact log-likelihood of a noise series under a kernel: O(T) state-space or dense reference.

A noise series is v with shape (T, m) at times t (T,): m independent axes, NaN for missing.
With one kernel the axes share hyperparameters (the paper's isotropic model); a list of m
kernels gives one per axis. log p(v) = sum_t sum_a log p(v_{t,a} | v_{<t,a}).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from gpnoise._arrays import read_only
from gpnoise._constants import LOG_2PI
from gpnoise.errors import DenseLikelihoodWarning, InputError
from gpnoise.filters.compiled import kalman_loop
from gpnoise.filters.exact import cholesky_with_jitter
from gpnoise.fit.sensitivity import matern_loglik
from gpnoise.kernels import Kernel
from gpnoise.kernels.families import Family, family
from gpnoise.validation import check_kernels, check_measurements, check_times

#: Above this many points per axis the dense likelihood warns (O(T^3) time, O(T^2) memory).
DENSE_WARN_POINTS = 3000


@dataclass(frozen=True)
class Likelihood:
    """A log-likelihood with its one-step predictive decomposition.

    Attributes
    ----------
    total : float
        log p(v) = sum of ``log_pred``.
    log_pred : ndarray, shape (T, m)
        log p(v_{t,a} | v_{<t,a}); 0 where v is missing.
    """

    total: float
    log_pred: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "log_pred", read_only(self.log_pred))


def check_series(v: object, t: object = None) -> tuple[np.ndarray, np.ndarray]:
    """A noise series as (v (T, m), t (T,)) with the package's checks, naming ``v`` and ``t``."""
    try:
        values = check_measurements(v)
    except InputError as error:
        raise InputError(str(error).replace("z:", "v:", 1)) from None
    if np.all(np.isnan(values)):
        raise InputError("v: every value is missing")
    return values, check_times(t, values.shape[0])


def _state_space_axis(kernel: Kernel, times: np.ndarray, y: np.ndarray) -> np.ndarray:
    form = kernel.state_space()
    if form.dim == 0:
        log_pred = np.where(
            np.isnan(y), 0.0, -0.5 * (LOG_2PI + np.log(form.white_variance) + y**2 / form.white_variance)
        )
        return np.nan_to_num(log_pred)
    transition, process_cov = form.transition(np.diff(times))
    arrays = (
        np.zeros(form.dim),
        np.array(form.stationary_cov),
        transition,
        process_cov,
        np.array(form.observation)[None, :],
        np.array([[form.white_variance]]),
        y[:, None],
    )
    return kalman_loop(*[np.ascontiguousarray(a, dtype=float) for a in arrays])[-1]


def _dense_axis(kernel: Kernel, times: np.ndarray, y: np.ndarray) -> np.ndarray:
    observed = np.flatnonzero(~np.isnan(y))
    chol = cholesky_with_jitter(kernel.gram(times[observed]))
    white = scipy.linalg.solve_triangular(chol, y[observed], lower=True)
    log_pred = np.zeros(y.size)
    log_pred[observed] = -0.5 * white**2 - np.log(np.diag(chol)) - 0.5 * LOG_2PI
    return log_pred


def log_likelihood(v: object, t: object = None, kernel: Kernel | list[Kernel] | None = None) -> Likelihood:
    """Exact log p(v) of a noise series, O(T) for state-space kernels, dense otherwise.

    Parameters
    ----------
    v : array_like, shape (T, m) or (T,)
    t : array_like, shape (T,), optional (default 0..T-1)
    kernel : Kernel or list of m Kernels

    Returns
    -------
    Likelihood
    """
    values, times = check_series(v, t)
    if kernel is None:
        raise InputError("kernel: a Kernel is required")
    kernels = check_kernels(kernel, values.shape[1])
    columns = []
    for axis, k in enumerate(kernels):
        if k.has_state_space:
            columns.append(_state_space_axis(k, times, values[:, axis]))
        else:
            if values.shape[0] > DENSE_WARN_POINTS:
                warnings.warn(
                    f"{k!r} has no state-space form: dense O(T^3) likelihood on T = {values.shape[0]} points",
                    DenseLikelihoodWarning,
                    stacklevel=2,
                )
            columns.append(_dense_axis(k, times, values[:, axis]))
    log_pred = np.column_stack(columns)
    return Likelihood(float(np.sum(log_pred)), log_pred)


def dense_log_likelihood(v: object, t: object = None, kernel: Kernel | list[Kernel] | None = None) -> Likelihood:
    """The dense Cholesky reference for :func:`log_likelihood`, for any kernel."""
    values, times = check_series(v, t)
    kernels = check_kernels(kernel, values.shape[1])
    log_pred = np.column_stack([_dense_axis(k, times, values[:, a]) for a, k in enumerate(kernels)])
    return Likelihood(float(np.sum(log_pred)), log_pred)


# --- family likelihoods with gradients (the fitting layer's workhorse) ----------------------


def _dense_unit_gram(fam: Family, params: np.ndarray, tau: np.ndarray):
    """Unit-variance base Gram and its derivatives in (lengthscale[, alpha])."""
    lengthscale = params[1]
    if fam.base == "rbf":
        unit = np.exp(-0.5 * (tau / lengthscale) ** 2)
        return unit, [unit * tau**2 / lengthscale**3]
    alpha = params[2]
    u = tau**2 / (2.0 * alpha * lengthscale**2)
    unit = (1.0 + u) ** (-alpha)
    d_lengthscale = unit * tau**2 / (lengthscale**3 * (1.0 + u))
    d_alpha = unit * (-np.log1p(u) + u / (1.0 + u))
    return unit, [d_lengthscale, d_alpha]


def _dense_family_axes(fam: Family, params: np.ndarray, times: np.ndarray, ys: np.ndarray, with_grad: bool):
    """Dense log p and gradient for axes that share one observation mask: ys (T_obs, a).

    One Cholesky serves every axis (same times, same kernel):
    d log p / d theta = 0.5 sum_a alpha_a^T dK alpha_a - (a / 2) tr(K^{-1} dK)
    (Rasmussen & Williams eq. 5.9).
    """
    tau = np.abs(times[:, None] - times[None, :])
    unit, d_units = _dense_unit_gram(fam, params, tau)
    variance = params[0]
    gram = variance * unit
    white = params[-1] if fam.nugget else 0.0
    gram[np.diag_indices_from(gram)] += white
    chol = cholesky_with_jitter(gram)
    whitened = scipy.linalg.solve_triangular(chol, ys, lower=True)  # (T_obs, a)
    log_pred = -0.5 * whitened**2 - np.log(np.diag(chol))[:, None] - 0.5 * LOG_2PI
    grad = np.zeros(len(fam.param_names))
    if with_grad:
        alpha = scipy.linalg.cho_solve((chol, True), ys)  # (T_obs, a)
        inverse = scipy.linalg.cho_solve((chol, True), np.eye(times.size))
        count = ys.shape[1]
        derivatives = [unit, *[variance * d for d in d_units]]
        for i, dk in enumerate(derivatives):
            grad[i] = 0.5 * np.sum(alpha * (dk @ alpha)) - 0.5 * count * np.sum(inverse * dk)
        if fam.nugget:
            grad[-1] = 0.5 * np.sum(alpha**2) - 0.5 * count * np.trace(inverse)
    return log_pred, grad


def family_log_likelihood(
    fam: Family | str, params: np.ndarray, times: np.ndarray, values: np.ndarray, with_grad: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """log p(v | params) for a family, shared over axes, with its gradient in the parameters.

    Parameters
    ----------
    fam : Family or name
    params : (p,) in the order of ``fam.param_names`` (natural scale, all positive)
    times : (T,) checked times;  values : (T, m) checked series

    Returns
    -------
    total : float
    grad : (p,) d total / d params
    log_pred : (T, m)
    """
    fam = family(fam)
    params = np.asarray(params, dtype=float)
    order = fam.matern_order
    log_pred = np.zeros(values.shape)
    grad = np.zeros(params.size)
    if order is None:
        # Dense: axes with the same missing pattern share one factorisation.
        masks = ~np.isnan(values)
        patterns: dict[bytes, list[int]] = {}
        for axis in range(values.shape[1]):
            patterns.setdefault(masks[:, axis].tobytes(), []).append(axis)
        for axes in patterns.values():
            rows = np.flatnonzero(masks[:, axes[0]])
            block, axis_grad = _dense_family_axes(fam, params, times[rows], values[np.ix_(rows, axes)], with_grad)
            log_pred[np.ix_(rows, axes)] = block
            grad += axis_grad
        return float(log_pred.sum()), grad, log_pred
    for axis in range(values.shape[1]):
        y = np.ascontiguousarray(values[:, axis])
        if order < 0:
            column, grads = matern_loglik(-1, 1.0, 1.0, params[0], times, y, with_grad)
            axis_grad = grads[:, 2].sum(axis=0, keepdims=True)
        else:
            white = params[2] if fam.nugget else 0.0
            column, grads = matern_loglik(order, params[0], params[1], white, times, y, with_grad)
            axis_grad = grads.sum(axis=0)[: params.size] if fam.nugget else grads.sum(axis=0)[:2]
        log_pred[:, axis] = column
        grad += axis_grad
    return float(log_pred.sum()), grad, log_pred
