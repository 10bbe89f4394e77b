"""Nonlinear systems measured through GP noise: the extended and the unscented Kalman filter.

The noise process stays linear and Gaussian, so its state augments the nonlinear state exactly as it augments
a linear one (:mod:`gpnoise.filters.model`): y = [x; s_1; ...; s_m], with

    x_k = f(x_{k-1}, dt_k) + w_k,  w_k ~ N(0, Q(dt_k)),    s_k = A_s(dt_k) s_{k-1} + u_k,
    z_k = h(x_k) + H_s s_k + e_k,   e_k ~ N(0, diag(white variances)).

"ekf" linearises f and h at the current mean (Jacobians given, or by complex step, or central differences
where f or h cannot take complex input) and updates by the one core's step on the linearised measurement;
"iekf" relinearises h at each new estimate of the update (Gauss-Newton, Bell & Cathey 1993) until it stops
moving, each pass the same core step from the same prediction;
"ukf" propagates the scaled sigma points of van der Merwe (alpha, beta, kappa; filterpy's
``MerweScaledSigmaPoints`` and ``UnscentedKalmanFilter``, the same points and the same update). Both are
Gaussian approximations: ``log_pred`` is the approximation's one-step density, and on a linear system both
are the exact (augmented) filter.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy
from numba import njit

from gpnoise.errors import InputError
from gpnoise.filters.model import kernel_noise, series_classes
from gpnoise.filters.recursion import kalman_step
from gpnoise.filters.result import FilterResult
from gpnoise.filters.steps import Update, symmetrize
from gpnoise.filters.unscented import sigma_point_set, ukf_moved, ukf_predict, ukf_update
from gpnoise.kernels import Kernel
from gpnoise.system import check_covariance, check_prior
from gpnoise.validation import check_number, shown

__all__ = [
    "NONLINEAR_METHODS",
    "Augmentation",
    "NonlinearSystem",
    "check_nonlinear_call",
    "checked_output",
    "nonlinear_filter",
    "nonlinear_run",
    "nonlinear_smoother",
    "numeric_jacobian",
]

#: The filters of a NonlinearSystem.
NONLINEAR_METHODS = ("ekf", "iekf", "ukf")

#: The filters that linearise f and h at a point (their prediction and smoother are the EKF's).
LINEARISED_METHODS = ("ekf", "iekf")

#: The iterated EKF's update: at most this many relinearisations, stopping once no state coordinate moves by
#: more than IEKF_TOL of its prior standard deviation (or of its size, where that is larger): Gauss-Newton on
#: the update's MAP problem.
IEKF_ITERATIONS, IEKF_TOL = 20, 1e-10

#: The complex step's size: the Jacobian's error is of order step^2 (Squire & Trapp 1998), below rounding here.
COMPLEX_STEP = 1e-30


@dataclass(frozen=True)
class NonlinearSystem:
    """x_k = f(x_{k-1}, dt) + w_k, w_k ~ N(0, Q(dt)); z_k = h(x_k) + v_k, v_k the GP noise.

    Parameters
    ----------
    f : callable (x (n,), dt float) -> (n,)
        The motion over a gap of dt (s).
    h : callable x (n,) -> (m,)
        The measurement function.
    Q : array_like (n, n), or callable dt -> (n, n)
        The process noise covariance of a gap.
    x0, P0 : array_like (n,), (n, n)
        The prior at the first time.
    f_jacobian, h_jacobian : callable, optional
        d f / d x (x, dt) -> (n, n) and d h / d x (x) -> (m, n); by complex step when not given (central
        differences where f or h cannot take complex input).
    residual : callable (a (m,), b (m,)) -> (m,), optional
        The measurement difference a - b, for measurements on a circle (a bearing: wrap it into [-pi, pi));
        filterpy's ``residual_z``. Default a - b.
    measurement_mean : callable (points (k, m), weights (k,)) -> (m,), optional
        The UKF's weighted mean of measurement sigma points (a bearing: the circular mean); filterpy's
        ``z_mean_fn``. Default weights @ points.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32, White
    >>> beacon = np.array([10.0, 0.0])
    >>> system = gpnoise.NonlinearSystem(  # constant velocity in the plane, measured in range to a beacon
    ...     f=lambda x, dt: np.array([x[0] + dt * x[2], x[1] + dt * x[3], x[2], x[3]]),
    ...     h=lambda x: np.array([np.hypot(*(x[:2] - beacon))]),
    ...     Q=lambda dt: 0.01 * dt * np.eye(4), x0=[0.0, 5.0, 1.0, 0.0], P0=np.eye(4))
    >>> t = np.arange(50.0)
    >>> z = np.hypot(t - 10.0, 5.0)[:, None] + 0.1  # ranges with a constant error
    >>> result = gpnoise.filter(system, z, t, noise=Matern32(0.01, 20.0) + White(1e-4), method="ekf")
    >>> result.mean.shape, result.method
    ((50, 4), 'ekf')
    """

    f: Callable
    h: Callable
    Q: object
    x0: object
    P0: object
    f_jacobian: Callable | None = None
    h_jacobian: Callable | None = None
    residual: Callable | None = None
    measurement_mean: Callable | None = None
    _prior: tuple = field(init=False, repr=False, compare=False)
    # Q(dt) checked once per distinct dt: a cache, not state (Q is a function of dt alone)
    _q_cache: dict = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("f", "h", "f_jacobian", "h_jacobian", "residual", "measurement_mean"):
            value = getattr(self, name)
            if not callable(value) and (value is not None or name in ("f", "h")):
                raise InputError(f"{name}: expected a function, got {shown(value)}")
        size = np.size(self.x0)
        if not size:
            raise InputError(f"x0: expected finite values, got {shown(self.x0)}")
        mean, cov = check_prior(size, self.x0, self.P0)
        if not callable(self.Q):
            self._checked_q(self.Q, "Q")
        object.__setattr__(self, "_prior", (mean, cov))

    @property
    def state_dim(self) -> int:
        """n, the state's size."""
        return self._prior[0].size

    @property
    def measurement_dim(self) -> int:
        """m, the size of h(x0)."""
        out = np.asarray(self.h(self._prior[0]), dtype=float).reshape(-1)
        return checked_output("h", out, (out.size,), self._prior[0]).size

    @property
    def prior_mean(self) -> np.ndarray:
        """x0 as checked, (n,)."""
        return self._prior[0].copy()

    @property
    def prior_cov(self) -> np.ndarray:
        """P0 as checked, (n, n)."""
        return self._prior[1].copy()

    def _checked_q(self, value: object, where: str) -> np.ndarray:
        n = self.state_dim if hasattr(self, "_prior") else np.asarray(self.x0).size
        q = np.asarray(value, dtype=float)
        if q.shape != (n, n) or not np.all(np.isfinite(q)):
            raise InputError(f"{where}: expected a finite ({n}, {n}) covariance, got {shown(value)}")
        check_covariance(where, q)
        return q

    def process_cov(self, dt: float) -> np.ndarray:
        """Q over a gap of dt, (n, n), checked once per distinct dt (Q is a function of dt alone)."""
        if not callable(self.Q):
            return np.asarray(self.Q, dtype=float)
        cache = self._q_cache
        if dt not in cache:
            cache[dt] = self._checked_q(self.Q(dt), f"Q(dt = {dt:g})")
        return cache[dt]

    def motion(self, x: np.ndarray, dt: float) -> np.ndarray:
        """f(x, dt), checked: (n,) finite."""
        return checked_output("f", self.f(x, dt), (self.state_dim,), x, dt)

    def measure(self, x: np.ndarray, m: int) -> np.ndarray:
        """h(x), checked: (m,) finite."""
        return checked_output("h", self.h(x), (m,), x)

    def motion_jacobian(self, x: np.ndarray, dt: float) -> np.ndarray:
        if self.f_jacobian is not None:
            return checked_output("f_jacobian", self.f_jacobian(x, dt), (x.size, x.size), x, dt)
        return numeric_jacobian(lambda y: self.f(y, dt), x, x.size, "f", key=self.f)

    def difference(self, z: np.ndarray, zhat: np.ndarray) -> np.ndarray:
        """z - zhat, or the given residual; NaN where z is missing."""
        if self.residual is None:
            return z - zhat
        missing = np.isnan(z)
        out = checked_output("residual", self.residual(np.where(missing, zhat, z), zhat), zhat.shape, zhat)
        return np.where(missing, np.nan, out)

    def average(self, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """The weighted mean of measurement points (k, m), or the given measurement_mean."""
        if self.measurement_mean is None:
            return weights @ points
        return checked_output("measurement_mean", self.measurement_mean(points, weights), points.shape[1:],
                               points[0])  # fmt: skip

    def measurement_jacobian(self, x: np.ndarray, m: int) -> np.ndarray:
        if self.h_jacobian is not None:
            return checked_output("h_jacobian", self.h_jacobian(x), (m, x.size), x)
        return numeric_jacobian(self.h, x, m, "h")


def check_nonlinear_call(system: object, method: str, window: object = None, doing: str = "runs") -> None:
    """InputError unless ``system`` is a NonlinearSystem with an "ekf", "iekf" or "ukf" ``method`` and no window."""
    if not isinstance(system, NonlinearSystem):
        raise InputError(f"method: {method!r} filters a gpnoise.NonlinearSystem, not a {type(system).__name__}")
    if method not in NONLINEAR_METHODS:
        raise InputError(f"method: a NonlinearSystem {doing} through 'ekf', 'iekf' or 'ukf', not {method!r}")
    if window is not None:
        raise InputError(f"window: the {method!r} filter is exact in its noise model and takes no window")


def checked_output(name: str, value: object, shape: tuple, x: np.ndarray, dt: float | None = None) -> np.ndarray:
    """A user function's ``value`` as a finite float array of ``shape``; else an InputError naming ``name`` and
    the x (and dt) it was called at."""
    out = value if type(value) is np.ndarray and value.dtype == np.float64 else np.asarray(value, dtype=float)
    if out.shape != shape and len(shape) == 1 and out.size == shape[0]:
        out = out.reshape(-1)
    # a finite sum has finite terms (an inf or a NaN would carry into it): one reduction where values are right
    if out.shape == shape and (math.isfinite(out.sum()) or np.isfinite(out).all()):
        return out
    where = f"x = {x}" + ("" if dt is None else f", dt = {dt:g}")  # formatted only for the error
    if out.shape != shape:
        raise InputError(f"{name}: expected shape {shape}, got shape {np.shape(value)} at {where}")
    raise InputError(f"{name}: returned NaN or infinite values at {where}")


def numeric_jacobian(
    function: Callable, x: np.ndarray, rows: int, name: str, key: Callable | None = None
) -> np.ndarray:
    """d function / d x at x, (rows, n): by complex step (exact to rounding for analytic functions), else by
    central differences (a relative step of about eps^(1/3)). ``key`` (default ``function``) is the user's
    function behind it: once it has refused complex input it is differenced directly on later calls."""
    n = x.size
    key = function if key is None else key
    jac = np.empty((rows, n))
    try:
        if key in _REAL_ONLY:
            raise TypeError
        point = x.astype(complex)
        for i in range(n):  # one coordinate perturbed at a time, in place: no (n, n) identity per call
            point[i] = complex(x[i], COMPLEX_STEP)
            jac[:, i] = np.asarray(function(point), dtype=complex).reshape(rows).imag
            point[i] = x[i]
        jac /= COMPLEX_STEP
    except (TypeError, ValueError) as error:  # a function of real input only (np.arctan2, np.hypot, int casts)
        if isinstance(error, TypeError):
            _REAL_ONLY[key] = True
        step = np.cbrt(np.finfo(float).eps) * np.maximum(np.abs(x), 1.0)
        point = x.copy()
        for i in range(n):
            point[i] = x[i] + step[i]
            up = np.asarray(function(point), dtype=float).reshape(-1)
            point[i] = x[i] - step[i]
            down = np.asarray(function(point), dtype=float).reshape(-1)
            point[i] = x[i]
            if up.size != rows or down.size != rows:
                raise InputError(f"{name}: its Jacobian at x = {x} is not a finite ({rows}, {n}) matrix") from None
            jac[:, i] = (up - down) / (2 * step[i])
    if not np.all(np.isfinite(jac)):
        raise InputError(f"{name}: its Jacobian at x = {x} is not a finite ({rows}, {n}) matrix")
    return jac


#: The user functions that refused complex input (complex step impossible): differenced from then on.
_REAL_ONLY: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _merwe_points(alpha: float, beta: float, kappa: float, size: int) -> tuple[float, np.ndarray, np.ndarray]:
    """van der Merwe's scaled sigma points for a state of ``size``: (scale, mean weights, covariance weights)."""
    lam = alpha**2 * (size + kappa) - size
    weights = np.full(2 * size + 1, 0.5 / (size + lam))
    mean_weights, cov_weights = weights.copy(), weights.copy()
    mean_weights[0] = lam / (size + lam)
    cov_weights[0] = lam / (size + lam) + (1.0 - alpha**2 + beta)
    return size + lam, mean_weights, cov_weights


def nonlinear_filter(
    system: NonlinearSystem, z: np.ndarray, times: np.ndarray, kernels: list[Kernel], method: str,
    sigma_points: tuple[float, float, float] = (1.0, 2.0, 0.0),
) -> FilterResult:  # fmt: skip
    """The EKF or UKF of ``system`` with the GP noise of ``kernels`` (one per axis) as augmented states.

    z (T, m) with NaN for missing entries, times (T,) increasing; ``sigma_points`` (alpha, beta, kappa) for the
    UKF. Returns the state's moments (the first n coordinates of the augmented state) as a FilterResult.
    """
    return nonlinear_run(system, z, times, kernels, method, sigma_points)[0]


def nonlinear_run(
    system: NonlinearSystem, z: np.ndarray, times: np.ndarray, kernels: list[Kernel], method: str,
    sigma_points: tuple[float, float, float] = (1.0, 2.0, 0.0),
) -> tuple[FilterResult, np.ndarray]:  # fmt: skip
    """:func:`nonlinear_filter`'s result and the predicted measurements zhat (T, m) of its updates (the missing
    axes' included)."""
    full, run = _augmented_run(system, z, times, kernels, method, sigma_points)
    n = system.state_dim
    result = FilterResult(method, full.mean[:, :n], full.cov[:, :n, :n], full.predicted_mean[:, :n],
                          full.predicted_cov[:, :n, :n], full.innovation, full.innovation_cov,
                          full.log_pred)  # fmt: skip
    return result, run.predicted_z


def nonlinear_smoother(
    system: NonlinearSystem, z: np.ndarray, times: np.ndarray, kernels: list[Kernel], method: str,
    sigma_points: tuple[float, float, float] = (1.0, 2.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The extended or unscented RTS smoother over :func:`nonlinear_filter`'s augmented moments: smoothed means
    (T, n) and covariances (T, n, n) of the state. G_k = C_k (P^-_{k+1})^{-1} with C_k = P_k F_k^T (F_k the
    augmented Jacobian at the filtered mean) for "ekf", and the sigma points' cross-covariance of x_k and
    x_{k+1} for "ukf" (Sarkka 2013, "Bayesian Filtering and Smoothing", Theorems 9.1 and 9.3; filterpy's
    ``UnscentedKalmanFilter.rts_smoother``)."""
    full, run = _augmented_run(system, z, times, kernels, method, sigma_points)
    n = system.state_dim
    mean, cov = full.mean.copy(), full.cov.copy()
    for k in range(times.size - 2, -1, -1):
        dt, u = float(times[k + 1] - times[k]), run.classes.index[k]
        if method in LINEARISED_METHODS:
            cross = full.cov[k] @ _augmented(run.noise_trans[u], run.jacobians[k], n).T  # the filter's own F_k
        else:
            sigmas, rows = sigma_point_set(full.mean[k], full.cov[k], run.augmentation.scale, n)
            moved = ukf_moved(system, sigmas, rows, dt, n, run.noise_trans[u])
            weighted = run.augmentation.cov_weights[:, None] * (sigmas - full.mean[k])
            cross = weighted.T @ (moved - full.predicted_mean[k + 1])
        gain = scipy.linalg.solve(full.predicted_cov[k + 1], cross.T, assume_a="sym").T
        mean[k] = full.mean[k] + gain @ (mean[k + 1] - full.predicted_mean[k + 1])
        cov[k] = symmetrize(full.cov[k] + gain @ (cov[k + 1] - full.predicted_cov[k + 1]) @ gain.T)
    return mean[:, :n], cov[:, :n, :n]


@dataclass(frozen=True)
class _Run:
    """What a smoother needs of the filter's run besides its moments."""

    classes: object
    noise_trans: np.ndarray
    augmentation: Augmentation
    jacobians: list  # the EKF's motion Jacobian of each gap, at the filtered mean it predicted from
    predicted_z: np.ndarray  # (T, m) each step's zhat, E[z_t | z_<t] under the filter's approximation


class Augmentation:
    """One EKF or UKF step over the augmented state y = [x; s] of ``system`` and the noise of ``kernels`` (one
    state-space kernel per axis): the batch filter, its smoothers and :class:`gpnoise.OnlineFilter` all step
    through it.

    ``noise_parts(classes)`` discretises the noise exactly on a set of gaps; ``predict`` and ``update`` are the
    filter's two halves on (N,) means and (N, N) covariances, N = n + the noise's states.
    """

    def __init__(self, system: NonlinearSystem, kernels: list[Kernel], method: str,
                 sigma_points: tuple[float, float, float] = (1.0, 2.0, 0.0)):  # fmt: skip
        alpha, beta, kappa = (check_number(name, value, None, None) for name, value in
                              zip(("alpha", "beta", "kappa"), sigma_points, strict=True))  # fmt: skip
        self.system, self.kernels, self.method = system, kernels, method
        self.n, self.m = system.state_dim, len(kernels)
        forms = [kernel.state_space() for kernel in kernels]
        sizes = [np.asarray(form.stationary_cov).shape[-1] for form in forms]
        self.size = self.n + sum(sizes)
        self.offsets = self.n + np.cumsum([0, *sizes])
        self.noise_h = np.zeros((self.m, self.size - self.n))
        for axis, form in enumerate(forms):
            self.noise_h[axis, self.offsets[axis] - self.n : self.offsets[axis + 1] - self.n] = form.observation
        self.white = np.diag([float(form.white_variance) for form in forms])
        self.prior = (
            np.concatenate([system.prior_mean, np.zeros(self.size - self.n)]),
            scipy.linalg.block_diag(system.prior_cov, *(np.asarray(form.stationary_cov) for form in forms)),
        )
        self.scale, self.mean_weights, self.cov_weights = _merwe_points(alpha, beta, kappa, self.size)  # fmt: skip
        # the EKF's linearised measurement: the noise's columns written once, the state's at every update
        self._measurement = np.zeros((self.m, self.size))
        self._measurement[:, self.n :] = self.noise_h

    def noise_parts(self, classes) -> tuple[np.ndarray, np.ndarray]:
        """The augmented transition and process covariance of each gap class, (U, N, N) each, with the state's
        block left zero (the exact discretisation of every axis's noise)."""
        trans, proc = np.zeros((2, classes.gaps.size, self.size, self.size))
        for axis, kernel in enumerate(self.kernels):
            block = kernel_noise(kernel, classes)
            part = slice(self.offsets[axis], self.offsets[axis + 1])
            trans[:, part, part], proc[:, part, part] = block.transition[0], block.process_cov[0]
        return trans, proc

    def predict(self, mean, cov, dt: float, noise_part, out=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The prediction over a gap of dt: (mean (N,), cov (N, N), the EKF's motion Jacobian (n, n) or None for
        the UKF), written into ``out`` (mean, cov) when given (a batch run's rows), else into new arrays.
        ``noise_part`` (trans, proc), each (N, N): the noise's blocks of the gap (the EKF writes the state's
        blocks, the Jacobian and Q, into them in place: they are read nowhere else)."""
        out_mean, out_cov = (np.empty(self.size), np.empty((self.size, self.size))) if out is None else out
        if self.method in LINEARISED_METHODS:
            return out_mean, out_cov, self._ekf_predict(mean, cov, dt, noise_part, out_mean, out_cov)
        ukf_predict(self.system, mean, cov, dt, self.n, noise_part, self.scale, self.mean_weights,
                    self.cov_weights, out_mean, out_cov)  # fmt: skip
        return out_mean, out_cov, None

    def update(self, mean, cov, z: np.ndarray, out=None) -> tuple[Update, np.ndarray]:
        """The update on z (m,), NaN where missing, and the predicted measurement zhat (m,) it compared z with;
        written into ``out`` (mean (N,), cov (N, N), innovation (m,), innovation_cov (m, m), zhat (m,)) when
        given, else into new arrays."""
        size, m = self.size, self.m
        if out is None:
            out = (np.empty(size), np.empty((size, size)), np.empty(m), np.empty((m, m)), np.empty(m))
        if self.method in LINEARISED_METHODS:
            logp = self._ekf_update(mean, cov, z, *out)
        else:
            # drawn again from the prediction, as filterpy does
            sigmas, rows = sigma_point_set(mean, cov, self.scale, self.n)
            logp = ukf_update(self.system, mean, cov, z, sigmas, rows, self.n, self.m, self.noise_h, self.white,
                              self.mean_weights, self.cov_weights, *out)  # fmt: skip
        new_mean, new_cov, innovation, innovation_cov, zhat = out
        return Update(new_mean, new_cov, innovation, innovation_cov, logp), zhat

    def ekf_step_into(self, k: int, dt: float, u: int, parts: tuple, rows: tuple) -> np.ndarray:
        """Step k >= 1 of a batch EKF (no user residual) in one compiled call (:func:`ekf_step`): the prediction
        from row k - 1 of the run's arrays over a gap dt of class u (parts: the (U, N, N) noise transitions and
        process covariances), then the update on row k of z with h linearised at the predicted
        state f(x, dt), which h and its Jacobian are called at before the compiled call. rows: the run's
        (z, mean, cov, predicted_mean, predicted_cov, innovation, innovation_cov, zhat, log_pred), written in
        row k. Returns the motion Jacobian (n, n). The same numbers as :meth:`predict` then :meth:`update`."""
        system = self.system
        moved, jacobian = self._motion_at(rows[1][k - 1, : self.n], dt)
        try:
            measured, h_jacobian = self._measurement_at(moved)
        except Exception:
            if not _finite(moved, jacobian):  # h failed on f's non-finite output: name f
                self._failed_step(k, dt, u, parts, rows, PREDICT_NOT_FINITE)
            raise
        code = ekf_step(k, u, moved, jacobian, measured, h_jacobian, system.process_cov(dt), parts[0], parts[1],
                        self._measurement, self.white, *rows)  # fmt: skip
        if code:
            self._failed_step(k, dt, u, parts, rows, code)
        return jacobian

    def _failed_step(self, k, dt, u, parts, rows, code) -> None:
        """Step k of :meth:`ekf_step_into` again through :meth:`predict`'s or :meth:`update`'s checks, which raise
        the one-line error naming the user function (or the innovation covariance) that failed."""
        if code == PREDICT_NOT_FINITE:
            self._ekf_predict(rows[1][k - 1], rows[2][k - 1], dt, (parts[0][u], parts[1][u]), rows[3][k], rows[4][k])
        self._linearised_update(rows[3][k], rows[4][k], rows[0][k], rows[3][k], *(row[k] for row in rows[1:3]),
                                *(row[k] for row in rows[5:8]))  # fmt: skip

    def _motion_at(self, x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """f(x, dt) (n,) and its Jacobian (n, n), shaped (their finiteness is the compiled step's to check)."""
        n, system = self.n, self.system
        moved = _shaped("f", system.f(x, dt), (n,), x, dt)
        if system.f_jacobian is None:
            return moved, system.motion_jacobian(x, dt)
        return moved, _shaped("f_jacobian", system.f_jacobian(x, dt), (n, n), x, dt)

    def _measurement_at(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h(x) (m,) and its Jacobian (m, n), shaped (their finiteness is the compiled step's to check)."""
        n, m, system = self.n, self.m, self.system
        measured = _shaped("h", system.h(x), (m,), x)
        if system.h_jacobian is None:
            return measured, system.measurement_jacobian(x, m)
        return measured, _shaped("h_jacobian", system.h_jacobian(x), (m, n), x)

    def _ekf_predict(self, mean, cov, dt, noise_part, out_mean, out_cov):
        """x^- = [f(x, dt); A_s s], P^- = F P F^T + Q with F, Q the augmented Jacobian and process covariance:
        f and its Jacobian called once each, then one compiled call (:func:`linearised_predict`). Returns the
        motion Jacobian (n, n)."""
        n, system, x = self.n, self.system, mean[: self.n]
        moved, jacobian = self._motion_at(x, dt)
        code = linearised_predict(cov, mean, moved, jacobian, system.process_cov(dt), noise_part[0], noise_part[1],
                                  out_mean, out_cov)  # fmt: skip
        if code:  # a non-finite output: checked again in Python to name it
            system.motion(x, dt)
            checked_output("f_jacobian", jacobian, (n, n), x, dt)
        return jacobian

    def _ekf_update(self, mean, cov, z, new_mean, new_cov, innovation, innovation_cov, zhat) -> float:
        """The EKF's update: the one core's step (:func:`gpnoise.filters.recursion.kalman_step`, Joseph form) on
        the linearised measurement H = [dh/dx, H_s], given the pseudo-measurement z - zhat + H x^-, whose
        innovation z - zhat is the EKF's (zhat = h(x^-) + H_s s^-); one compiled call
        (:func:`linearised_update`) after h and its Jacobian. The iterated EKF linearises again at the
        updated mean y_i: the same step from the same prediction on z - h(y_i) + H_i y_i, until y stops moving;
        its innovation is then z - h(y_i) - H_i (y^- - y_i), with the covariance H_i P^- H_i^T + R. zhat is the
        prediction's, h(x^-) + H_s s^-, in both. Returns log p(z | past)."""
        at, logp = mean, self._linearised_update(mean, cov, z, mean, new_mean, new_cov, innovation, innovation_cov,
                                                  zhat)  # fmt: skip
        if self.method == "iekf" and not np.isnan(z).all():
            spread = np.sqrt(np.diagonal(cov)[: self.n])
            scratch = np.empty_like(zhat)  # zhat stays the prediction's
            for _ in range(IEKF_ITERATIONS):
                moved = np.abs(new_mean[: self.n] - at[: self.n])
                if np.all(moved <= IEKF_TOL * np.maximum(spread, np.abs(at[: self.n]))):
                    break
                at = new_mean.copy()  # each pass reads only the prediction and this copy: it may overwrite new_mean
                logp = self._linearised_update(mean, cov, z, at, new_mean, new_cov, innovation, innovation_cov,
                                               scratch)  # fmt: skip
        return logp

    def _linearised_update(self, mean, cov, z, at, new_mean, new_cov, innovation, innovation_cov, zhat) -> float:
        """One update on h linearised at ``at`` (N,): the core's step from the prediction (mean, cov)."""
        n, m, system, x = self.n, self.m, self.system, at[: self.n]
        measured, jacobian = self._measurement_at(x)
        given = system.residual is not None
        if given:  # the user's residual, in Python: z - zhat on a circle or a manifold
            np.add(checked_output("h", measured, (m,), x), self.noise_h @ at[n:], out=zhat)
            innovation[:] = system.difference(z, zhat)
        logp, code = linearised_update(mean, cov, at, measured, jacobian, self._measurement, self.white, z, given,
                                       zhat, innovation, new_mean, new_cov, innovation_cov)  # fmt: skip
        if code == 3:  # a non-finite output: checked again in Python to name it
            system.measure(x, m)
            checked_output("h_jacobian", jacobian, (m, n), x)
        if code:
            raise InputError("noise: the innovation covariance is not positive definite (an observed axis has no "
                             "measurement-noise variance left)")  # fmt: skip
        return logp


def _shaped(name: str, value: object, shape: tuple, x: np.ndarray, dt: float | None = None) -> np.ndarray:
    """A user function's output as a C-contiguous float array of ``shape`` (its finiteness is checked by the
    compiled step that reads it); else :func:`checked_output`'s conversion or one-line error."""
    if type(value) is np.ndarray and value.shape == shape and value.dtype == np.float64 and value.flags.c_contiguous:
        return value
    return np.ascontiguousarray(checked_output(name, value, shape, x, dt))


@njit(cache=True, nogil=True)
def _finite(value, jacobian):
    """Whether a user function's output (k,) and its Jacobian (k, n) are all finite."""
    return math.isfinite(value.sum() + jacobian.sum())


@njit(cache=True, nogil=True, error_model="numpy")
def linearised_predict(cov, mean, moved, jacobian, q, noise_trans, noise_proc, out_mean, out_cov):
    """The EKF's prediction over one gap into out_mean (N,), out_cov (N, N): the augmented transition and
    process covariance are noise_trans, noise_proc (N, N) with their state blocks overwritten (in place) by the
    motion Jacobian (n, n) and q (n, n). Returns 1 when moved (n,) or the Jacobian is not finite, else 0."""
    size, n = cov.shape[0], moved.shape[0]
    if not _finite(moved, jacobian):
        return 1
    for i in range(n):
        for j in range(n):
            noise_trans[i, j] = jacobian[i, j]
            noise_proc[i, j] = q[i, j]
    for i in range(n):
        out_mean[i] = moved[i]
    for i in range(n, size):
        acc = 0.0
        for j in range(n, size):
            acc += noise_trans[i, j] * mean[j]
        out_mean[i] = acc
    _sandwich(noise_trans, cov, noise_proc, out_cov)
    return 0


@njit(cache=True, nogil=True, error_model="numpy")
def _sandwich(outer, cov, extra, out):
    """out (k, k) = A P A^T + Q for A = outer (k, N), P = cov (N, N), Q = extra (k, k), each term symmetrised
    (the mean of the two triangles, so that round-off leaves out exactly symmetric)."""
    rows, size = outer.shape
    if size > 16:  # BLAS pays beyond a few states
        product = outer @ cov
    else:
        product = np.empty((rows, size))
        for i in range(rows):
            for j in range(size):
                acc = 0.0
                for k in range(size):
                    acc += outer[i, k] * cov[k, j]
                product[i, j] = acc
    for i in range(rows):
        for j in range(i + 1):
            acc = 0.0
            other = 0.0
            for k in range(size):
                acc += product[i, k] * outer[j, k]
                other += product[j, k] * outer[i, k]
            value = 0.5 * (acc + other) + 0.5 * (extra[i, j] + extra[j, i])
            out[i, j] = value
            out[j, i] = value


@njit(cache=True, nogil=True, error_model="numpy")
def linearised_update(mean, cov, at, measured, jacobian, measurement, white, z, given, zhat, innovation, out_mean,
                      out_cov, innovation_cov):  # fmt: skip
    """The EKF's update on z (m,), NaN where missing, through the core's step from the prediction mean (N,), cov
    (N, N), with h linearised at ``at`` (N,; the prediction's mean for the EKF): measurement (m, N) is the
    linearised H, its state columns overwritten by the Jacobian (m, n) at ``at``; zhat = measured + H_s s_at and
    z - zhat are written unless ``given`` (the user's residual, already in zhat and innovation). The step's
    pseudo-measurement is z - zhat + H at, so that its innovation is z - zhat - H (mean - at), written to
    innovation (z - zhat when at is the mean). out_mean, out_cov receive the filtered state (the predicted one
    when no entry of z is observed) and innovation_cov (m, m) the innovation's covariance. Returns
    (log p(z | past), code): 3 when measured or the Jacobian is not finite, a non-zero code of
    :func:`gpnoise.filters.recursion.kalman_step`, else 0."""
    size, m, n = mean.shape[0], z.shape[0], jacobian.shape[1]
    if not _finite(measured, jacobian):
        return 0.0, 3
    for c in range(m):
        for i in range(n):
            measurement[c, i] = jacobian[c, i]
    if not given:
        for c in range(m):
            acc = measured[c]
            for i in range(n, size):
                acc += measurement[c, i] * at[i]
            zhat[c] = acc
            innovation[c] = z[c] - acc
    observed = False
    for c in range(m):
        observed = observed or not math.isnan(z[c])
    if not observed:  # the state unchanged; the prediction's measurement covariance H P H^T + R
        out_mean[:] = mean
        out_cov[:] = cov
        _sandwich(measurement, cov, white, innovation_cov)
        return 0.0, 0
    pseudo = np.empty(m)
    for c in range(m):
        acc = innovation[c]
        for i in range(size):
            acc += measurement[c, i] * at[i]
        pseudo[c] = acc
    none = np.zeros((1, 1, 1))
    # np.bool_: a literal False would compile kalman_step and the recursion under it again for that constant
    return kalman_step(mean, cov, out_mean, out_cov, none, none, measurement, white, pseudo, np.bool_(False),
                       innovation, innovation_cov)  # fmt: skip


#: :func:`ekf_step`'s code when f's output or its Jacobian is not finite (the update's codes are 1, 3, -1, -2).
PREDICT_NOT_FINITE = 4


@njit(cache=True, nogil=True, error_model="numpy")
def ekf_step(k, u, moved, jacobian, measured, h_jacobian, q, noise_trans, noise_proc, measurement, white, z, mean,
             cov, predicted_mean, predicted_cov, innovation, innovation_cov, zhat, log_pred):  # fmt: skip
    """Step k >= 1 of the batch EKF: :func:`linearised_predict` from row k - 1 of mean (T, N), cov (T, N, N)
    into row k of predicted_mean, predicted_cov over gap class u (noise_trans, noise_proc (U, N, N), q (n, n)),
    then :func:`linearised_update` on z[k] (z (T, m)) with h linearised at the prediction (measured (m,) and
    h_jacobian (m, n) there) into row k of the rest (log_pred (T,)). One compiled call for the two halves: a
    step's Python work is then only f, h and their Jacobians. Returns 0, PREDICT_NOT_FINITE, or the update's
    non-zero code."""
    if linearised_predict(cov[k - 1], mean[k - 1], moved, jacobian, q, noise_trans[u], noise_proc[u],
                          predicted_mean[k], predicted_cov[k]):  # fmt: skip
        return PREDICT_NOT_FINITE
    # np.bool_: a literal False would compile linearised_update again for that constant
    logp, code = linearised_update(predicted_mean[k], predicted_cov[k], predicted_mean[k], measured, h_jacobian,
                                   measurement, white, z[k], np.bool_(False), zhat[k], innovation[k], mean[k],
                                   cov[k], innovation_cov[k])  # fmt: skip
    log_pred[k] = logp
    return code


def _augmented_run(system, z, times, kernels, method, sigma_points) -> tuple[FilterResult, _Run]:
    """The filter over the augmented state y = [x; s]: a FilterResult of all N coordinates, and its _Run. Each
    step writes into its rows of the result's arrays."""
    augmentation = Augmentation(system, kernels, method, sigma_points)
    classes = series_classes(times)
    noise_trans, noise_proc = augmentation.noise_parts(classes)
    parts = list(zip(noise_trans, noise_proc, strict=True))  # one (trans, proc) per class
    steps, size, m = z.shape[0], augmentation.size, augmentation.m
    mean, predicted_mean = np.empty((2, steps, size))
    cov, predicted_cov = np.empty((2, steps, size, size))
    innovation, innovation_cov, zhat = np.empty((steps, m)), np.empty((steps, m, m)), np.empty((steps, m))
    log_pred = np.empty(steps)
    predicted_mean[0], predicted_cov[0] = augmentation.prior
    gaps, index, jacobians = np.diff(times).tolist(), classes.index.tolist(), []
    # the plain EKF's steps in one compiled call each (the iterated EKF's and a user residual's in Python)
    fused = method == "ekf" and system.residual is None
    rows = (z, mean, cov, predicted_mean, predicted_cov, innovation, innovation_cov, zhat, log_pred)
    for k in range(steps):
        if fused and k > 0:
            jacobians.append(augmentation.ekf_step_into(k, gaps[k - 1], index[k - 1], (noise_trans, noise_proc), rows))
            continue
        if k > 0:
            moved = (predicted_mean[k], predicted_cov[k])
            jacobians.append(augmentation.predict(mean[k - 1], cov[k - 1], gaps[k - 1], parts[index[k - 1]], moved)[2])
        step, _ = augmentation.update(predicted_mean[k], predicted_cov[k], z[k],
                                      (mean[k], cov[k], innovation[k], innovation_cov[k], zhat[k]))  # fmt: skip
        log_pred[k] = step.log_pred
    full = FilterResult(method, mean, cov, predicted_mean, predicted_cov, innovation, innovation_cov, log_pred)
    return full, _Run(classes, noise_trans, augmentation, jacobians, zhat)


def _augmented(noise_part: np.ndarray, state_part: np.ndarray, n: int) -> np.ndarray:
    """The augmented (N, N) matrix: the state's (n, n) block beside the noise's."""
    out = noise_part.copy()
    out[:n, :n] = state_part
    return out
