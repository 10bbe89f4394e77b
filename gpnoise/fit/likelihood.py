"""Exact log-likelihood of a noise series under a kernel: O(T) state-space or dense reference.

A noise series is v with shape (T, m) at times t (T,): m independent axes, NaN for missing.
With one kernel the axes share hyperparameters (the paper's isotropic model); a list of m
kernels gives one per axis. log p(v) = sum_t sum_a log p(v_{t,a} | v_{<t,a}).

State-space kernels run through the one Kalman core (:mod:`gpnoise.filters.kalman`), the
axes as members of one batch; for the fitting families the core also carries forward
sensitivities, so the gradient in (variance, lengthscale, white_variance) is exact.
Sources: Hartikainen & Sarkka (2010); Gupta & Mehra (1974) for filter sensitivities.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)

from gpnoise._arrays import median_gap, read_only
from gpnoise.budget import check_dense
from gpnoise.dense import cholesky_with_jitter, sequential_log_densities
from gpnoise.errors import DenseLikelihoodWarning, InputError, shown
from gpnoise.families.builders import family_model
from gpnoise.families.coregional import icm_model
from gpnoise.families.motion import motion_family_model
from gpnoise.families.registry import Family, beyond_limits, family, root_name
from gpnoise.filters.api import filter as run_filter
from gpnoise.filters.kalman import in_threads, kalman, kalman_loglik
from gpnoise.filters.model import StepClasses, kernel_noise, noise_model, series_classes
from gpnoise.filters.nonlinear import NONLINEAR_METHODS, NonlinearSystem
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, motion_model
from gpnoise.validation import check_kernels, check_measurements, check_times

__all__ = ["DENSE_WARN_POINTS", "MOTION_PRIOR_VAR", "PARAMETER_UNITS", "VALUE_SCALE_RANGE", "Likelihood",
           "Scaling", "check_series", "coregional_inputs", "dense_log_likelihood",
           "family_log_likelihood", "family_loglik", "family_loglik_axes", "family_pointwise",
           "fitted_kernels", "icm_loglik", "icm_pointwise", "log_likelihood", "measurement_system",
           "one_step_predictive", "scaling_for", "sequential_substeps", "series_inputs", "standardise",
           "standardised_log_likelihood"]  # fmt: skip

#: Above this many points per axis the dense likelihood warns (O(T^3) time, O(T^2) memory).
DENSE_WARN_POINTS = 3000


@dataclass(frozen=True)
class Likelihood:
    """A log-likelihood with its one-step predictive decomposition.

    Attributes
    ----------
    total : float
        log p(v) = sum of ``log_pred``.
    log_pred : ndarray, shape (T, m), or (T,) for a NonlinearSystem's measurements
        log p(v_{t,a} | v_{<t,a}); 0 where v is missing (a nonlinear filter's, log p(z_t | z_<t), joint over the
        axes).
    likelihood : str
        "exact", or the approximation: "ekf approximation", "ukf approximation".

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> likelihood = gpnoise.log_likelihood(np.zeros((4, 1)), np.arange(4.0), White(1.0))
    >>> round(float(likelihood.total), 6), round(float(-4 * 0.5 * np.log(2 * np.pi)), 6)  # four N(0, 1) densities at 0
    (-3.675754, -3.675754)
    """

    total: float
    log_pred: np.ndarray
    likelihood: str = "exact"

    def __post_init__(self) -> None:
        object.__setattr__(self, "log_pred", read_only(self.log_pred))


def check_series(v: object, t: object = None, system: str | None = None,
                 fit: bool = True) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """A noise series as (v (T, m), t (T,)) with the package's checks, naming ``v`` and ``t``
    (``z`` when a ``system`` makes them measurements). A ``fit`` also needs every axis observed somewhere: an
    axis with no value would only add a parameter nothing constrains (a scaled variance) or NaN summaries."""
    label = "z" if system else "v"
    try:
        values = check_measurements(v)
    except InputError as error:
        raise InputError(str(error).replace("z:", f"{label}:", 1)) from None
    if np.all(np.isnan(values)):
        raise InputError(f"{label}: every value is missing")
    empty = np.flatnonzero(np.all(np.isnan(values), axis=0))
    if fit and empty.size:
        raise InputError(f"{label}: axis {int(empty[0])} (counting from 0) has no observed value; drop it before "
                         "fitting")  # fmt: skip
    return values, check_times(t, values.shape[0])


def _state_space_axes(kernel: Kernel, classes: StepClasses, columns: np.ndarray) -> np.ndarray:
    """log p(v_t | v_<t) for axes (T, a) sharing one state-space kernel: one core batch."""
    moments = _series_moments(kernel, classes, columns, keep=0)
    if np.any(moments.failed):
        return np.full(columns.shape, -np.inf)
    return moments.result.log_pred.T


def one_step_predictive(v: object, t: object = None, kernel: Kernel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The one-step predictive p(v_t | v_<t) = N(mean_t, variance_t) of each axis of a noise series.

    Returns mean, variance, each (T, m), from the Kalman core on the kernel's state-space form
    (the predicted observation and the innovation variance); the terms whose log densities sum
    to :func:`log_likelihood`. A missing v_t still has its predictive (from v_<t).
    """
    values, times = check_series(v, t, fit=False)
    if not isinstance(kernel, Kernel):
        raise InputError(f"kernel: expected a gpnoise kernel, got {shown(kernel)}")
    if not kernel.has_state_space:  # its log densities must sum to log_likelihood's, which is dense here
        raise InputError(f"kernel: {kernel!r} has no exact state-space form; its one-step predictive needs one")
    moments = _series_moments(kernel, series_classes(times), values, keep=1)
    if np.any(moments.failed):
        raise InputError("kernel: the innovation variance is not positive; the kernel needs a white part here")
    return moments.predicted_z[:, :, 0].T.copy(), moments.result.innovation_cov[:, :, 0, 0].T.copy()


def _series_moments(kernel: Kernel, classes: StepClasses, columns: np.ndarray, keep: int):
    """The core over the axes (T, a) of a noise series sharing one state-space kernel."""
    model = noise_model(kernel_noise(kernel, classes), np.concatenate([[-1], classes.index]))
    z = np.ascontiguousarray(columns.T)[:, :, None]
    return kalman(model, z, np.zeros(columns.shape[1], np.int64), np.arange(columns.shape[1]), keep=keep)


def _coregional_cells(noise, classes: StepClasses, values: np.ndarray) -> np.ndarray:
    """log p(v_t,a | v_t,<a, v_<t) (T, m) under Coregional or LMC noise, 0 at a missing cell: the joint block
    (:func:`gpnoise.filters.model.coregional_block`) with each step split into m sub-steps a zero gap apart
    (A = I, Q = 0), sub-step a observing axis a alone, as :func:`icm_pointwise` does for the families."""
    from gpnoise.filters.model import coregional_block

    steps, m = values.shape
    _, gap, cells = sequential_substeps(classes.gaps, np.concatenate([[-1], classes.index]), values)
    block = coregional_block(noise, classes)
    size = block.observation.shape[1]
    # the zero gap's class, appended exactly (A = I, Q = 0; a form's own transition at 0 is so only to rounding)
    transition = np.concatenate([block.transition, np.eye(size)[None, None]], axis=1)
    process_cov = np.concatenate([block.process_cov, np.zeros((1, 1, size, size))], axis=1)
    model = noise_model(block._replace(transition=transition, process_cov=process_cov), gap)
    moments = kalman(model, cells)
    if moments.failed[0]:
        step = (int(moments.failed[0]) - 1) // m
        raise InputError(f"kernel: the innovation covariance is not positive definite at step {step}; the "
                         "coregional noise needs a white part on every axis")  # fmt: skip
    return moments.result.log_pred[0].reshape(steps, m)


def _dense_axis(kernel: Kernel, times: np.ndarray, y: np.ndarray) -> np.ndarray:
    observed = np.flatnonzero(~np.isnan(y))
    chol = cholesky_with_jitter(kernel.gram(times[observed]))
    white = scipy.linalg.solve_triangular(chol, y[observed], lower=True)
    log_pred = np.zeros(y.size)
    log_pred[observed] = sequential_log_densities(chol, white)
    return log_pred


def log_likelihood(v: object, t: object = None, kernel: Kernel | list[Kernel] | None = None, system: object = None,
                   method: str | None = None) -> Likelihood:  # fmt: skip
    """Exact log p(v) of a noise series, O(T) for state-space kernels, dense otherwise.

    Parameters
    ----------
    v : array_like, shape (T, m) or (T,)
    t : array_like, shape (T,), optional (default 0..T-1)
    kernel : Kernel, list of m Kernels, or a :class:`gpnoise.kernels.Coregional` or
        :class:`gpnoise.kernels.LMC` over the m axes (its log_pred then the sequential conditionals
        log p(v_t,a | v_t,<a, v_<t), as :func:`icm_pointwise` gives a coregionalised family's)
    system : NonlinearSystem, optional
        v are then its measurements z (T, m) through the noise ``kernel`` (state-space, one per axis or shared),
        and the result is the ``method`` filter's approximation of log p(z), the sum of its one-step densities
        (gpnoise.filter's log_likelihood; what :func:`gpnoise.fit_ml2` maximises for such a system).
    method : "ekf" or "ukf", with ``system``

    Returns
    -------
    Likelihood

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32
    >>> t = np.arange(300) * 0.1
    >>> v = gpnoise.simulate.noise(Matern32(1.0, 0.5), t, axes=2, rng=0)  # a noise series (T, 2)
    >>> fast = gpnoise.log_likelihood(v, t, Matern32(1.0, 0.5))  # O(T) by the state-space form
    >>> dense = gpnoise.fit.dense_log_likelihood(v, t, Matern32(1.0, 0.5))  # O(T^3) Cholesky reference
    >>> bool(np.isclose(fast.total, dense.total, rtol=1e-10)), fast.log_pred.shape
    (True, (300, 2))
    """
    from gpnoise.kernels.coregional import LMC, Coregional

    values, times = check_series(v, t, system, fit=False)
    if kernel is None:
        raise InputError("kernel: a Kernel is required")
    if system is not None or method is not None:
        return _filter_likelihood(values, times, kernel, system, method)
    kernels = check_kernels(kernel, values.shape[1])
    log_pred = np.zeros(values.shape)
    classes = series_classes(times)
    if isinstance(kernel, (Coregional, LMC)):
        log_pred = _coregional_cells(kernel, classes, values)
        kernels = []
    for k in dict.fromkeys(kernels):  # axes sharing a kernel run as one batch
        axes = [axis for axis, other in enumerate(kernels) if other is k]
        if k.has_state_space and len(axes) == values.shape[1]:  # one batch of every axis: no copies
            log_pred = _state_space_axes(k, classes, values)
            continue
        if k.has_state_space:
            log_pred[:, axes] = _state_space_axes(k, classes, values[:, axes])
            continue
        check_dense(f"the likelihood of {k!r}", values.shape[0])
        if values.shape[0] > DENSE_WARN_POINTS:
            warnings.warn(
                f"{k!r} has no state-space form: dense O(T^3) likelihood on T = {values.shape[0]} points",
                DenseLikelihoodWarning,
                stacklevel=2,
            )
        for axis in axes:
            with np.errstate(over="ignore", invalid="ignore"):
                log_pred[:, axis] = _dense_axis(k, times, values[:, axis])
    bad = np.flatnonzero(~np.isfinite(log_pred).all(axis=1))
    if bad.size:
        step = int(bad[0])
        seen = np.abs(values[step][~np.isnan(values[step])])
        largest = f"largest |v| there {float(seen.max()):.3g}" if seen.size else "v missing there"
        gaps = np.diff(times)
        raise InputError(
            f"v: log p(v_{step} | v_<{step}) is not finite (t = {float(times[step]):.6g}, {largest}; time gaps "
            f"{float(gaps.min()) if gaps.size else 0.0:.3g} to {float(gaps.max()) if gaps.size else 0.0:.3g}): the "
            "values, the kernel's parameters against these gaps (a lengthscale far from them, no white part), or "
            "the time units are beyond floating-point range"
        )
    return Likelihood(float(np.sum(log_pred)), log_pred)


def _filter_likelihood(values: np.ndarray, times: np.ndarray, kernel, system, method) -> Likelihood:
    """log_likelihood of a NonlinearSystem's measurements: the EKF's or UKF's one-step densities."""
    if not isinstance(system, NonlinearSystem):
        raise InputError(f"system: log_likelihood takes a gpnoise.NonlinearSystem's measurements (with method "
                         f"'ekf', 'iekf' or 'ukf'), got {type(system).__name__}; a linear system's is "
                         "gpnoise.filter(...).log_pred")  # fmt: skip
    if method not in NONLINEAR_METHODS:
        raise InputError(
            f"method: a NonlinearSystem's likelihood is the 'ekf', 'iekf' or 'ukf' filter's, got {method!r}"
        )
    result = run_filter(system, values, times, noise=kernel, method=method)
    return Likelihood(float(result.log_pred.sum()), result.log_pred, f"{method} approximation")


def dense_log_likelihood(v: object, t: object = None, kernel: Kernel | list[Kernel] | None = None) -> Likelihood:
    """The dense Cholesky reference for :func:`log_likelihood`, for any kernel (a Coregional or LMC one over the
    (T m) x (T m) covariance of its observed cells, time-major, so that log_pred holds the same conditionals).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import RBF
    >>> t = np.arange(100) * 0.1
    >>> v = gpnoise.simulate.noise(RBF(1.0, 0.5), t, rng=0)
    >>> exact = gpnoise.fit.dense_log_likelihood(v, t, RBF(1.0, 0.5))  # O(T^3): the reference for approximations
    >>> approximate = gpnoise.log_likelihood(v, t, RBF(1.0, 0.5))  # the Pade state-space form
    >>> bool(abs(exact.total - approximate.total) < 1.0)
    True
    """
    from gpnoise.kernels.coregional import LMC, Coregional

    values, times = check_series(v, t, fit=False)
    kernels = check_kernels(kernel, values.shape[1])
    if isinstance(kernel, (Coregional, LMC)):
        observed = ~np.isnan(values).ravel()
        factor = np.linalg.cholesky(kernel.gram(times)[np.ix_(observed, observed)])
        whitened = scipy.linalg.solve_triangular(factor, values.ravel()[observed], lower=True)
        cells = np.zeros(values.size)
        cells[observed] = sequential_log_densities(factor, whitened)
        log_pred = cells.reshape(values.shape)
        return Likelihood(float(np.sum(log_pred)), log_pred)
    log_pred = np.column_stack([_dense_axis(k, times, values[:, a]) for a, k in enumerate(kernels)])
    return Likelihood(float(np.sum(log_pred)), log_pred)


# --- family likelihoods with gradients (the fitting layer's workhorse) ----------------------


def _dense_unit_gram(fam: Family, params: np.ndarray, tau: np.ndarray):
    """Unit-variance base Gram and its derivatives in (lengthscale[, alpha]); tau (T, T) is overwritten."""
    lengthscale = params[1]
    square = np.square(tau, out=tau)
    if fam.base == "rbf":
        unit = np.exp(square * (-0.5 / lengthscale**2))
        return unit, [unit * square * (1.0 / lengthscale**3)]
    alpha = params[2]
    u = np.multiply(square, 1.0 / (2.0 * alpha * lengthscale**2), out=square)
    log_base = np.log1p(u)
    unit = np.exp(log_base * -alpha)
    fraction = u / (1.0 + u)  # u / (1 + u), both derivatives use it
    d_lengthscale = unit * fraction * (2.0 * alpha / lengthscale)
    d_alpha = unit * (fraction - log_base)
    return unit, [d_lengthscale, d_alpha]


def _dense_family_axes(fam: Family, params: np.ndarray, times: np.ndarray, ys: np.ndarray, with_grad: bool):
    """Dense log p and gradient for axes that share one observation mask: ys (T_obs, a).

    One Cholesky serves every axis (same times, same kernel), and one weight matrix every parameter:
    d log p / d theta = 0.5 sum(W * dK), W = sum_a alpha_a alpha_a^T - a K^{-1}, alpha_a = K^{-1} y_a
    (Rasmussen & Williams eq. 5.9); K^{-1} from the factor by LAPACK's potri.
    """
    tau = np.abs(times[:, None] - times[None, :])
    unit, d_units = _dense_unit_gram(fam, params, tau)
    variance = params[0]
    gram = variance * unit
    white = params[-1] if fam.nugget else 0.0
    gram[np.diag_indices_from(gram)] += white
    chol = cholesky_with_jitter(gram)
    whitened = scipy.linalg.solve_triangular(chol, ys, lower=True, check_finite=False)  # (T_obs, a)
    log_pred = sequential_log_densities(chol, whitened)
    grad = np.zeros(len(fam.param_names))
    if with_grad:
        alpha = scipy.linalg.solve_triangular(chol, whitened, lower=True, trans="T", check_finite=False)
        inverse, info = scipy.linalg.lapack.dpotri(chol, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"potri failed: info {info}")
        inverse = np.tril(inverse)
        inverse += np.tril(inverse, -1).T
        weight = alpha @ alpha.T
        weight -= ys.shape[1] * inverse
        grad[0] = 0.5 * np.vdot(weight, unit)
        for i, d_unit in enumerate(d_units, start=1):
            grad[i] = 0.5 * variance * np.vdot(weight, d_unit)
        if fam.nugget:
            grad[-1] = 0.5 * np.trace(weight)
    return log_pred, grad


def family_loglik(code, nugget, params, gaps, gap, z, with_grad, motion=0, prior_var=0.0):
    """log p(z) and its gradient for a family (``code``: :attr:`Family.code`); z (A, T, 1) holds the A
    axes sharing the parameters.

    With ``motion`` = k > 0 each axis is a measurement: a motion model of k states (position and
    k - 1 derivatives, prior N(0, prior_var I)) seen in position through the family's noise, and
    params end with the motion's q (:func:`gpnoise.families.motion.motion_family_model`).

    Python over compiled calls, the family's model builder and the core's recursion (about 20
    microseconds of dispatch each): numba compiles each family's builder alone and the recursion once.

    Returns total, grad (P,), log_pred (A, T); total is -inf where the parameters are
    numerically impossible (an innovation variance lost positivity).
    """
    params = np.ascontiguousarray(params, dtype=float)
    if not np.all((params > 0.0) & (params < np.inf)):  # NUTS may step to 0 or inf on the log scale
        return -np.inf, np.zeros(params.shape[0]), np.zeros((z.shape[0], z.shape[1]))
    if motion > 0:
        model = motion_family_model(motion, code, nugget, params, gaps, prior_var, with_grad)
    else:
        model = family_model(code, nugget, params, gaps, with_grad)
    if not with_grad or motion > 0 or code < 0:
        return _axes_loglik(model, gap, z, with_grad)[:3]
    return _scale_identity_loglik(model, gap, z, params, nugget)


def _scale_identity_loglik(model, gap, z, params, nugget):
    """:func:`_axes_loglik` with the gradient in the variance (slot 0) from the scaling identity, so the
    core carries one sensitivity fewer (a third less work for a two-parameter family with a nugget).

    The variance scales the prior and process covariances and the white variance (the last slot,
    when ``nugget``) scales R, so scaling both by c scales every innovation covariance S_k by c:
    log p(z) = sum_k -(n_k log(2 pi c) + log|S_k| + q_k / c) / 2 with q_k = r_k^T S_k^{-1} r_k, and
    at c = 1: variance dL/dvariance + white_variance dL/dwhite_variance = -(n_obs - sum_k q_k) / 2.
    (True of every family code >= 0; tested against the full sensitivities.)
    """
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = model
    rest = (trans, proc, h, r, p0, dtrans[:, 1:], dproc[:, 1:], dr[:, 1:], dp0[:, 1:], varies[1:])
    total, grad_rest, log_pred, quad, observed = _axes_loglik(rest, gap, z, True)
    grad = np.zeros(params.shape[0])
    if not np.isfinite(total):
        return total, grad, log_pred
    grad[1:] = grad_rest
    scaled = -0.5 * (observed - quad) - (params[-1] * grad[-1] if nugget else 0.0)
    grad[0] = scaled / params[0]
    return total, grad, log_pred


def _axes_loglik(model, gap, z, with_grad):
    """The core over the A axes of z (A, T, m), one model shared by all: (total, grad (P,), log_pred (A, T),
    the sum of squared whitened innovations over the axes, the number of observed entries).

    Axes with the same missing pattern run as one member of the core (its series share the
    covariances, gains and their sensitivities, which do not depend on the data), so three axes of a
    position cost about 1.5 times one.
    """
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = model
    num, d = varies.shape[0], p0.shape[1]
    grad = np.zeros(num)
    quad = 0.0
    log_pred = np.zeros(z.shape[:2])
    patterns = np.isnan(z).reshape(z.shape[0], -1)
    groups: dict[bytes, list[int]] = {}
    for axis in range(z.shape[0]):
        groups.setdefault(patterns[axis].tobytes() if z.shape[0] > 1 else b"", []).append(axis)
    for axes in groups.values():
        series = np.ascontiguousarray(z) if len(axes) == z.shape[0] else z[axes]  # one group: no copy
        failed, logp, grad_group, quads = kalman_loglik(np.zeros((len(axes), d)), p0[0].copy(), trans[0], proc[0],
                                                        gap, h[0], r[0], series, np.zeros((len(axes), num, d)),
                                                        dp0[0].copy(), np.ascontiguousarray(dtrans[0]),
                                                        np.ascontiguousarray(dproc[0]), np.ascontiguousarray(dr[0]),
                                                        np.ascontiguousarray(varies), with_grad)  # fmt: skip
        if failed != 0:
            return -np.inf, np.zeros(num), log_pred, 0.0, 0
        if len(axes) == z.shape[0]:
            log_pred = logp
        else:
            log_pred[axes] = logp
        grad += grad_group
        quad += float(quads.sum())
    return float(log_pred.sum()), grad, log_pred, quad, int(np.count_nonzero(~patterns))


def family_loglik_axes(code, nugget, params, index, gaps, gap, z, with_grad, motion=0, prior_var=0.0):
    """:func:`family_loglik` with the axes' parameters picked from ``params`` by ``index`` (rows, P_axis)
    (:meth:`Family.axis_index`): one row, every axis shares them (one call, shared covariances);
    one row per axis, the scaled model (axis a runs with params[index[a]], its gradient added back).

    Python over compiled calls (a few microseconds each): a compiled wrapper would make numba link
    and optimise the whole likelihood once more.
    """
    params = np.ascontiguousarray(params, dtype=float)
    grad = np.zeros(params.shape[0])
    if index.shape[0] == 1:
        total, grad_axis, log_pred = family_loglik(code, nugget, params[index[0]], gaps, gap, z, with_grad, motion,
                                                   prior_var)  # fmt: skip
        grad[index[0]] = grad_axis
        return total, grad, log_pred
    log_pred = np.zeros((z.shape[0], z.shape[1]))
    total = 0.0
    for a in range(z.shape[0]):
        part, grad_axis, pred = family_loglik(code, nugget, params[index[a]], gaps, gap, z[a : a + 1], with_grad,
                                              motion, prior_var)  # fmt: skip
        total += part
        log_pred[a] = pred[0]
        np.add.at(grad, index[a], grad_axis)
    return total, grad, log_pred


def family_pointwise(code, nugget, draws, index, gaps, gap, z, motion=0, prior_var=0.0):
    """log p(z_t | z_<t) for S parameter draws (S, P): shape (S, A, T), -inf rows where impossible."""
    out = np.empty((draws.shape[0], z.shape[0], z.shape[1]))

    def one(s: int) -> None:
        total, _, log_pred = family_loglik_axes(code, nugget, draws[s], index, gaps, gap, z, False, motion, prior_var)
        out[s] = log_pred if np.isfinite(total) else -np.inf

    _each_draw(one, draws.shape[0])
    return out


def _each_draw(one, count: int) -> None:
    """one(s) for s < count, in threads when there are many draws: the builders and the core are compiled
    without the GIL, so a posterior's thousands of pointwise likelihoods use every core."""
    in_threads(one, count, min(numba.config.NUMBA_NUM_THREADS, count // 64))


def icm_loglik(code, nugget, params, m, gaps, gap, z, with_grad):
    """log p(z) and its gradient under the coregionalised model (:func:`icm_model`): z (1, T, m) holds
    the m axes of one series, filtered jointly (one m-axis measurement a step, any axes missing).

    Returns total, grad (P,), log_pred (T,) (joint over the axes observed at each step); -inf where
    the parameters are impossible."""
    params = np.ascontiguousarray(params, dtype=float)
    if not np.all((params > 0.0) & (params < np.inf)):
        return -np.inf, np.zeros(params.shape[0]), np.zeros(z.shape[1])
    total, grad, log_pred, _, _ = _axes_loglik(icm_model(code, nugget, params, m, gaps, with_grad), gap, z,
                                               bool(with_grad))  # fmt: skip
    return total, grad, log_pred[0]


def sequential_substeps(gaps: np.ndarray, gap: np.ndarray, z: np.ndarray):
    """Each step of z (T, m) split into m sub-steps a zero gap apart, sub-step a observing axis a alone, so that
    the core's one-step densities are the sequential conditionals log p(z_t,a | z_t,<a, z_<t): the class gaps
    (U + 1,) with the zero gap last (A = I, Q = 0), the gap index (T m,) and the sub-steps' z (1, T m, m)."""
    steps, m = z.shape
    sub_gap = np.full((steps, m), gaps.shape[0], dtype=np.int64)
    sub_gap[:, 0] = gap
    sub_z = np.full((steps, m, m), np.nan)
    sub_z[:, np.arange(m), np.arange(m)] = z
    return np.concatenate((gaps, np.zeros(1))), sub_gap.reshape(steps * m), sub_z.reshape(1, steps * m, m)


def icm_pointwise(code, nugget, draws, m, gaps, gap, z):
    """log p(z_{t,a} | z_{t,<a}, z_<t) for S draws (S, P): shape (S, T, m), -inf rows where impossible.

    Each step is split into m sub-steps a zero gap apart (A = I, Q = 0), sub-step a observing axis a
    only: the core's one-step densities are then the sequential conditionals, which sum to the joint
    and, for independent axes, equal the per-axis densities of the shared and scaled models, so
    pointwise comparisons (PSIS-LOO) use the same units for every model."""
    steps = z.shape[1]
    sub_gaps, sub_gap, sub_z = sequential_substeps(gaps, gap, z[0])
    out = np.empty((draws.shape[0], steps, m))

    def one(s: int) -> None:
        total, _, log_pred = icm_loglik(code, nugget, draws[s], m, sub_gaps, sub_gap, sub_z, False)
        out[s] = log_pred.reshape(steps, m) if np.isfinite(total) else -np.inf

    _each_draw(one, draws.shape[0])
    return out


#: Each parameter's unit as (power of the value scale, power of the time scale): see :meth:`Scaling.factors`.
PARAMETER_UNITS = {"variance": (2, 0), "white_variance": (2, 0), "lengthscale": (0, 1), "alpha": (0, 0),
                   "gamma": (0, 0), "cpc_odds": (0, 0), "period": (0, 1), "w0": (0, -1), "Q": (0, 0),
                   "position_var": (2, -1), "accel_var": (2, -3), "jerk_var": (2, -5)}  # fmt: skip

#: Series RMS values whose square (a variance) is a normal double with room for the fit's bounds.
VALUE_SCALE_RANGE = (1e-150, 1e150)


class Scaling(NamedTuple):
    """A noise series in its own units: values / value_scale, times / time_scale.

    Both scales are powers of two (the division is exact). A family's parameters scale as
    ``factors`` (value_scale^2 for variances, time_scale for a lengthscale, 1 for alpha), so
    log p(v | theta) = log p(v / a | theta / factors) - n_obs log a, and a series of values
    near 1e-160 or 1e200 is fitted exactly as well as one near 1.
    """

    values: np.ndarray
    times: np.ndarray
    value_scale: float
    time_scale: float
    observed: np.ndarray

    def factors(self, fam: Family) -> np.ndarray:
        """(P,) parameter units in the order of ``fam.param_names``.

        A motion model's q is the spectral density of white noise in the k-th derivative of
        position: units value^2 / time^(2k - 1) (m^2/s for a random walk, m^2/s^3 for an acceleration).
        Both scales are powers of two, so each unit is one too, formed from its exponent: InputError when a
        parameter's unit at these scales is beyond double precision (times in nanoseconds for a jerk density).
        """
        value_exponent, time_exponent = math.frexp(self.value_scale)[1] - 1, math.frexp(self.time_scale)[1] - 1
        out = np.empty(len(fam.param_names))
        for i, name in enumerate(fam.param_names):
            value_power, time_power = PARAMETER_UNITS[root_name(name)]
            exponent = value_power * value_exponent + time_power * time_exponent
            if not -1022 <= exponent <= 1023:
                raise InputError(
                    f"t: at this time scale (median gap {self.time_scale:.3g}) and value scale (RMS about "
                    f"{self.value_scale:.3g}) the parameter {name} of {fam.name} is outside double precision; "
                    "express the times in other units (e.g. seconds instead of nanoseconds)"
                )
            out[i] = math.ldexp(1.0, exponent)
        return out

    @property
    def log_offset(self) -> float:
        """n_obs log(value_scale): what the standardised log-likelihood exceeds the original by."""
        return float(self.observed.sum()) * math.log(self.value_scale)


def _power_of_two(value: float) -> float:
    return 2.0 ** round(math.log2(value)) if value > 0 and math.isfinite(value) else 1.0


#: The motion state's prior variance in a measurement series' own units (per-axis mean removed,
#: RMS 1, median gap 1): N(0, 100 I) is diffuse against the data, whose positions are O(1) there.
MOTION_PRIOR_VAR = 1e2


def standardise(times: np.ndarray, values: np.ndarray, centre: bool = False) -> Scaling:
    """The series in units of its RMS and of its median gap (checked series in; see :class:`Scaling`).

    ``centre`` (measurements of a motion model): each axis' observed mean is removed first, so the
    motion prior N(0, MOTION_PRIOR_VAR) is centred on the data; a translation of z changes nothing.
    """
    label = "z" if centre else "v"
    observed = ~np.isnan(values)
    if centre:
        values = values - np.nanmean(values, axis=0)
    seen = values[observed]
    largest = max(float(seen.max()), -float(seen.min()))  # max |v| without a temporary array
    if largest == 0.0:
        raise InputError(f"{label}: every observed value is {'constant' if centre else 'zero'}; there is nothing "
                         "to fit")  # fmt: skip
    seen /= largest
    rms = largest * math.sqrt(float(np.dot(seen, seen)) / seen.size)
    value_scale = _power_of_two(rms)
    if not VALUE_SCALE_RANGE[0] <= value_scale <= VALUE_SCALE_RANGE[1]:
        raise InputError(
            f"{label}: the series' scale (RMS {rms:.3g}) puts its variance near {rms:.3g}^2, outside double precision "
            "(about 1e-308 to 1e308); express it in other units (e.g. metres instead of kilometres)"
        )
    time_scale = _power_of_two(median_gap(times))
    return Scaling(values / value_scale, times / time_scale, value_scale, time_scale, observed)


def fitted_kernels(fam: Family, params: Mapping[str, float]):
    """``fam.kernels(params)`` for a fit's result: a parameter the fit found in the data's own units but which a
    kernel object cannot hold (a lengthscale of 1e-301 s) is refused naming the times' units, not the kernel."""
    try:
        return fam.kernels(params)
    except InputError as error:
        raise InputError(
            f"t: the fitted {fam.name} is outside what a kernel object holds in these time units ({error}); "
            "express t in other units (the fit itself is unit-free)"
        ) from None


def scaling_for(fam: Family, times: np.ndarray, values: np.ndarray) -> Scaling:
    """:func:`standardise` as the family needs it: measurements (a family with a system) are centred."""
    return standardise(times, values, centre=fam.system is not None)


def measurement_system(fam: Family, times: np.ndarray, z: np.ndarray) -> ContinuousLinear:
    """The motion model that a measurement fit's likelihood assumes, at unit intensity.

    Per axis the state is (position, its first k - 1 derivatives), driven by white noise of
    intensity 1 in the k-th derivative (so Q scales linearly with the fitted ``accel_var`` etc.);
    the prior is the fit's: mean (observed mean of the axis, 0, ...), covariance
    MOTION_PRIOR_VAR value_scale^2 / time_scale^(2i) for the i-th derivative (the standardised
    units' N(0, MOTION_PRIOR_VAR I)). A filter run on it with Q scaled by q reproduces
    :func:`family_log_likelihood` exactly. times (T,) checked; z (T, m) checked.
    """
    if fam.system is None:
        raise InputError(f"kernel: {fam.name} has no motion model; it describes a noise series")
    scaling = scaling_for(fam, times, z)
    k, m = fam.motion, z.shape[1]
    prior = MOTION_PRIOR_VAR * scaling.value_scale**2 / scaling.time_scale ** (2.0 * np.arange(k))
    mean = np.zeros((m, k))
    mean[:, 0] = np.nanmean(z, axis=0)
    motion = motion_model(fam.system, 1.0, m)
    return dataclasses.replace(motion, x0=mean.ravel(), P0=np.diag(np.tile(prior, m)))


def series_inputs(times: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(class gaps (U,), gap index (T,), z (m, T, 1)) for :func:`family_loglik`."""
    classes = series_classes(times)
    gap = np.concatenate([[-1], classes.index]).astype(np.int64, copy=False)
    return classes.gaps, gap, np.ascontiguousarray(values.T, dtype=float)[:, :, None]


def family_log_likelihood(
    fam: Family | str, params: np.ndarray, times: np.ndarray, values: np.ndarray, with_grad: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """log p(v | params) for a family, shared over axes, with its gradient in the parameters.

    Parameters
    ----------
    fam : Family or name; with a ``system`` the values are measurements of that motion model
        (z, per axis) and the likelihood is the filter's, noise and motion together
    params : (p,) in the order of ``fam.param_names`` (natural scale, all positive)
    times : (T,) checked times;  values : (T, m) checked series

    Returns
    -------
    total : float
    grad : (p,) d total / d params
    log_pred : (T, m)

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.fit import family_log_likelihood
    >>> from gpnoise.kernels import Matern32
    >>> t = np.arange(200) * 0.1
    >>> v = gpnoise.simulate.noise(Matern32(1.0, 0.5), t, rng=0)
    >>> value, gradient, _ = family_log_likelihood("matern32", np.array([1.0, 0.5]), t, v)  # and d/d params
    >>> bool(np.isclose(value, gpnoise.log_likelihood(v, t, Matern32(1.0, 0.5)).total)), gradient.shape
    (True, (2,))
    """
    fam = family(fam, dims=values.shape[1])
    params = np.asarray(params, dtype=float)
    if (beyond := beyond_limits(fam, params)) is not None:
        raise InputError(f"params: {beyond}")
    scaling = scaling_for(fam, times, values)
    factors = scaling.factors(fam)
    total, grad, log_pred = standardised_log_likelihood(fam, params / factors, scaling.times, scaling.values,
                                                        with_grad)  # fmt: skip
    log_pred = log_pred - math.log(scaling.value_scale)
    log_pred[~scaling.observed] = 0.0
    return total - scaling.log_offset, grad / factors, log_pred


def coregional_inputs(times: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(class gaps (U,), gap index (T,), z (1, T, m)) for :func:`icm_loglik`: the axes filtered jointly."""
    gaps, gap, _ = series_inputs(times, values)
    return gaps, gap, np.ascontiguousarray(values, dtype=float)[None]


def _coregional_log_likelihood(fam: Family, params: np.ndarray, times, values, with_grad: bool):
    """The coregionalised family (its own units): total and gradient from the joint filter, log_pred
    (T, m) the sequential conditionals log p(v_{t,a} | v_{t,<a}, v_<t) (:func:`icm_pointwise`)."""
    gaps, gap, z = coregional_inputs(times, values)
    pointwise = icm_pointwise(fam.codes, fam.nugget, params[None], fam.axes, gaps, gap, z)[0]
    grad = np.zeros(params.size)
    if with_grad:
        total, grad, _ = icm_loglik(fam.codes, fam.nugget, params, fam.axes, gaps, gap, z, True)
    else:
        total = float(pointwise.sum())
    if not np.isfinite(total):
        return -np.inf, np.zeros(params.size), np.full(values.shape, -np.inf)
    return float(total), grad, np.where(np.isnan(values), 0.0, pointwise)


def standardised_log_likelihood(fam: Family, params: np.ndarray, times: np.ndarray, values: np.ndarray,
                                with_grad: bool, inputs: tuple | None = None):  # fmt: skip
    """:func:`family_log_likelihood` on a series already in its own units (:func:`standardise`: RMS 1,
    median gap 1, where standardising again changes nothing), for an optimiser's repeated calls.
    ``inputs``: :func:`series_inputs` of (times, values), computed once by the caller (a state-space,
    not coregionalised family); None computes them."""
    code = fam.code
    log_pred = np.zeros(values.shape)
    grad = np.zeros(params.size)
    if fam.coregional:
        return _coregional_log_likelihood(fam, params, times, values, with_grad)
    if code is None:
        # Dense: axes with the same missing pattern (and parameters) share one factorisation.
        masks = ~np.isnan(values)
        index = fam.axis_index()
        unscaled = dataclasses.replace(fam, axes=0)
        patterns: dict[tuple, list[int]] = {}
        for axis in range(values.shape[1]):
            row = tuple(index[0 if index.shape[0] == 1 else axis])
            patterns.setdefault((masks[:, axis].tobytes(), row), []).append(axis)
        for (_, row), axes in patterns.items():
            rows = np.flatnonzero(masks[:, axes[0]])
            check_dense(f"the {fam.name} likelihood", rows.size)
            block, axis_grad = _dense_family_axes(unscaled, params[list(row)], times[rows], values[np.ix_(rows, axes)],
                                                  with_grad)  # fmt: skip
            log_pred[np.ix_(rows, axes)] = block
            grad[list(row)] += axis_grad
        return float(log_pred.sum()), grad, log_pred
    gaps, gap, z = series_inputs(times, values) if inputs is None else inputs
    total, grad, log_pred = family_loglik_axes(code, fam.nugget, params, fam.axis_index(), gaps, gap, z, with_grad,
                                               fam.motion, MOTION_PRIOR_VAR)  # fmt: skip
    return float(total), grad, log_pred.T
