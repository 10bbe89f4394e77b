"""The front door: ``gpnoise.filter`` and ``gpnoise.smooth`` with input checks.

Data flow: (system, z, t, noise kernel) -> step classes -> noise blocks -> augmented model
-> the Kalman core (or the paper's filter, or the dense reference) -> FilterResult.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from gpnoise.budget import check_cost
from gpnoise.errors import InputError
from gpnoise.filters.exact import exact_filter, exact_smoother
from gpnoise.filters.kalman import kalman
from gpnoise.filters.model import (
    NoiseBlock,
    StepClasses,
    assemble,
    kernel_noise,
    method_block,
    step_classes,
)
from gpnoise.filters.nonlinear import (
    NONLINEAR_METHODS,
    NonlinearSystem,
    check_nonlinear_call,
    nonlinear_filter,
    nonlinear_smoother,
)
from gpnoise.filters.paper import paper_filter
from gpnoise.filters.result import FIELDS, FilterResult, SmootherResult
from gpnoise.filters.steps import rts
from gpnoise.filters.windows import WindowRule, check_window, correlation_window
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, check_system
from gpnoise.validation import check_choice, check_kernels, check_measurements, check_times, regular_spacing

__all__ = ["CHUNK_STEPS", "CORE_METHODS", "FORMS", "METHODS", "check_finite", "check_form", "filter",
           "filter_chunks", "noise_blocks", "raise_if_failed", "run_core", "smooth"]  # fmt: skip

#: The filter methods gpnoise.filter takes (docs/guide/filters.md has the table of when to use which); "ekf" and
#: "ukf" are a NonlinearSystem's.
METHODS = ("kalman", "exact", "augmented", "paper", "paper_conditioned", "ar", *NONLINEAR_METHODS)

#: How the Kalman core represents the covariance: "auto" runs the covariance form and, where it loses positive
#: definiteness, the square-root form ("sqrt") again; "covariance" never falls back.
FORMS = ("auto", "covariance", "sqrt")

#: The methods that run through the Kalman core (and take ``form``).
CORE_METHODS = ("augmented", "kalman", "ar")


def raise_if_failed(failed: np.ndarray, times: np.ndarray, kernels: Sequence[Kernel] = ()) -> None:
    """One clear error when a member's innovation covariance lost positive definiteness;
    ``failed`` (S,) is the core's code per member (0, or k + 1 for step k)."""
    members = np.flatnonzero(failed)
    if members.size:
        step = int(failed[members[0]]) - 1
        where = (
            f"noise: the innovation covariance at step {step} (t = {float(times[step]):.6g}) is not positive definite"
        )
        if kernels and all(kernel.split_white()[0] > 0 for kernel in kernels):
            raise InputError(
                f"{where} although every axis has a white part: the kernel's parameters or the system are out of "
                "numerical range for these time gaps (check lengthscales against the gaps, and the variances)"
            )
        raise InputError(
            f"{where}: an observed axis has no measurement-noise variance left (a kernel without a white part "
            "whose state the data already determine); add a White term or check the system"
        )


def noise_blocks(
    method: str, kernels: list[Kernel], classes: StepClasses, times: np.ndarray, window
) -> list[NoiseBlock]:
    """One noise block per axis for the core's methods: 'augmented', 'kalman' or 'ar' (:func:`method_block`)."""
    lags = regular_spacing(times) * np.arange(min(window - 1, times.size - 1) + 1) if method == "ar" else np.zeros(1)
    blocks = []
    for kernel in kernels:

        def parts(kernel=kernel):  # the white part white, the rest AR (a Coregional or LMC has only its exact block)
            white, colored = kernel.split_white()
            return (np.array([kernel.variance_at_zero]), np.array([white]),
                    (lambda lags: colored(lags)[None]) if colored else None)  # fmt: skip

        blocks.append(method_block(method, classes, lags, lambda kernel=kernel: kernel_noise(kernel, classes), parts))
    return blocks


def _checked(system, z, t, noise):
    system = check_system(system)
    if noise is None:
        raise InputError("noise: a noise kernel is required (for example gpnoise.kernels.Matern32(...))")
    z = check_measurements(z, system.measurement_dim)
    times = check_times(t, z.shape[0])
    return system, z, times, check_kernels(noise, system.measurement_dim)


def run_core(system, z, times, kernels, method, window, keep: int, prior=None, form: str = "auto"):
    """Assemble the augmented model and run the core, keeping ``keep`` state coordinates: (Model, Moments).

    ``prior`` (mean (N,), cov (N, N)) replaces the model's prior on the whole augmented state:
    a continuation of an earlier run. ``form`` (:data:`FORMS`): "auto" reruns the square-root form when the
    covariance form's innovation covariance loses positive definiteness (a near-singular covariance: little or
    no white noise where the data pin the state down), and raises only if that fails too.
    """
    classes = step_classes(system, times)
    model = assemble(system, classes, noise_blocks(method, kernels, classes, times, window))
    if prior is not None:
        model = model._replace(prior_mean=prior[0][None], prior_cov=prior[1][None])
    moments = kalman(model, z[None], keep=keep, sqrt=form == "sqrt")
    if form == "auto" and moments.failed.any():
        moments = kalman(model, z[None], keep=keep, sqrt=True)
    raise_if_failed(moments.failed, times, kernels)
    return model, moments


def check_form(form: object, method: str) -> str:
    """``form`` checked: one of :data:`FORMS`, and "sqrt" only for the core's methods."""
    check_choice("form", form, FORMS)
    if form == "sqrt" and method not in CORE_METHODS:
        raise InputError(f"form: the square-root form runs in the Kalman core ({', '.join(CORE_METHODS)}), not in "
                         f"{method!r}")  # fmt: skip
    return form


def check_finite(result: FilterResult, z: np.ndarray, times: np.ndarray, offset: int = 0) -> FilterResult:
    """``result`` if every moment and log density is finite; else an InputError naming the cause.

    A finite model meets data it cannot represent in floating point (a measurement near
    1e300, a transition that overflows): the error names the first step and the input at fault.
    """
    bad = np.zeros(len(result), dtype=bool)
    for name in ("mean", "cov", "log_pred"):
        values = getattr(result, name)
        bad |= ~np.isfinite(values).reshape(values.shape[0], -1).all(axis=1)
    if not bad.any():
        return result
    k = int(np.argmax(bad))
    step = k + offset
    row = z[k]
    observed = row[~np.isnan(row)]
    if np.isfinite(result.mean[k]).all() and np.isfinite(result.cov[k]).all() and observed.size:
        largest = float(np.max(np.abs(observed)))
        raise InputError(
            f"z: log p(z_{step} | z_<{step}) is not finite at t = {float(times[k]):.6g}: the measurement "
            f"(largest |z| = {largest:.3g}) lies beyond floating-point range of the model's prediction; "
            "rescale the data or check it"
        )
    raise InputError(
        f"system: the filter's moments overflowed at step {step} (t = {float(times[k]):.6g}); the system or "
        "the measurements are out of floating-point range (check F, Q, P0 and the scale of z)"
    )


def _piece_system(system, first: int, stop: int):
    """The system over steps first..stop-1: per-step F, Q stacks sliced to that piece's gaps."""
    if isinstance(system, LinearGaussian) and (system.F.ndim == 3 or system.Q.ndim == 3):
        return replace(
            system,
            F=system.F[first : stop - 1] if system.F.ndim == 3 else system.F,
            Q=system.Q[first : stop - 1] if system.Q.ndim == 3 else system.Q,
        )
    return system


#: Steps per chunk when filtering a long series in pieces (bounds the stored moments).
CHUNK_STEPS = 100_000


def filter_chunks(
    system: LinearGaussian | ContinuousLinear,
    z: object,
    t: object = None,
    noise: Kernel | Sequence[Kernel] | None = None,
    method: str = "augmented",
    window: int | None = None,
    chunk: int | None = None,
    form: str = "auto",
):
    """:func:`filter` in pieces of ``chunk`` steps (default ``CHUNK_STEPS``, read when called): yields
    (first step index, FilterResult of that piece).

    The core methods ("augmented", "kalman", "ar") carry the whole augmented state from one
    piece to the next, so the pieces are exactly the rows of one :func:`filter` run, with memory
    bounded by the piece; the other methods need the whole history and yield one piece.
    """
    check_choice("method", method, METHODS)
    form = check_form(form, method)
    chunk = CHUNK_STEPS if chunk is None else chunk
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 2:
        raise InputError(f"chunk: expected an integer >= 2, got {chunk!r}")
    system, z, times, kernels = _checked(system, z, t, noise)
    window = check_window(method, window, where="filter_chunks")
    if method not in ("augmented", "kalman", "ar") or times.size <= chunk:
        # the noise as given: a Coregional or LMC one is one kernel over every axis, not a list of them
        yield 0, filter(system, z, times, noise, method, window, form=form)
        return
    prior = None
    for start in range(0, times.size, chunk):
        # A continuation re-enters at the previous piece's last step with no measurement, so the
        # carried state is its prior there and the first gap is predicted exactly.
        first = max(start - 1, 0)
        pz = z[first : start + chunk].copy()
        if start:
            pz[0] = np.nan
        piece_system = _piece_system(system, first, start + chunk)
        _, moments = run_core(piece_system, pz, times[first : start + chunk], kernels, method, window,
                              keep=system.state_dim, prior=prior, form=form)  # fmt: skip
        piece = moments.result.member(0)
        if start:
            piece = FilterResult(method, *(getattr(piece, name)[1:] for name in FIELDS), window, moments.form)
        else:
            piece = replace(piece, method=method, window=window, form=moments.form)
        yield start, check_finite(piece, z[start : start + chunk], times[start : start + chunk], start)
        prior = (moments.final_mean[0], moments.final_cov[0])


def filter(  # noqa: A001 - the public name the design asks for
    system: LinearGaussian | ContinuousLinear,
    z: object,
    t: object = None,
    noise: Kernel | Sequence[Kernel] | None = None,
    method: str = "augmented",
    window: int | str | None = None,
    k_min: float | None = None,
    p_max: float | np.ndarray | None = None,
    form: str = "auto",
) -> FilterResult:
    """Filter measurements z of a linear-Gaussian system whose noise is a Gaussian process.

    Parameters
    ----------
    system : LinearGaussian, ContinuousLinear or NonlinearSystem
        x_{k+1} = F x_k + w_k (or the SDE dx = A x dt + L d beta, discretised on the gaps of t),
        z_k = H x_k + v_k; or x_k = f(x_{k-1}, dt) + w_k, z_k = h(x_k) + v_k (``method="ekf"`` or ``"ukf"``).
    z : array_like, shape (T, m) or (T,)
        Measurements; NaN entries are missing (predict without update; the noise process
        still advances).
    t : array_like, shape (T,), optional
        Strictly increasing measurement times, default 0..T-1.
    noise : Kernel or list of m Kernels
        Measurement-noise kernel, independent on every axis (one shared kernel, the paper's
        isotropic model), or one kernel per axis.
    method : {"augmented", "exact", "kalman", "paper", "paper_conditioned", "ar"}
        "augmented": exact, O(1) per step, needs a state-space kernel.
        "exact": dense batch conditioning, any kernel, O(T^3): the reference.
        "kalman": white noise with R = k(0) per axis (ignores correlation).
        "paper": Kurtz & Lin Theorem 1 as printed ('+' in L_t); an approximation (``window`` N or None).
        "paper_conditioned": the same with the sign that conditioning gives ('-'); an approximation.
        "ar": AR(N-1) approximation of any stationary kernel on a regular grid.
        "ekf", "iekf", "ukf": the extended, the iterated extended and the unscented Kalman filter of a
        :class:`gpnoise.NonlinearSystem`, the noise's states augmented (Gaussian approximations, exact on a
        linear system).
    window : int or "auto", optional
        N for the paper's filter (None: full history) and "ar" (required): the current step and the N - 1
        before it. ``"auto"`` chooses N by one of the paper's rules (Section 4, :mod:`gpnoise.filters.windows`):
    k_min : float, optional
        With ``window="auto"``: the smallest N that leaves out only measurements whose noise correlates
        with the newest by less than ``k_min`` (abs(k(tau) / k(0)) on every axis, k(0) with the white part).
    p_max : float or array_like, shape (n,), optional
        With ``window="auto"``, the paper's filter only: the full history until every filtered variance
        P_t[i, i] is below p_max (one number, or one per state coordinate; np.inf leaves one out), then a
        window of the length reached slides.
    form : {"auto", "covariance", "sqrt"}
        The Kalman core's representation (methods "augmented", "kalman", "ar"): "covariance" propagates P,
        "sqrt" a Cholesky factor of it (positive semi-definite whatever the conditioning, 1.3-2.6 times the
        cost); "auto" runs the covariance form and, where it loses positive definiteness, the square-root form.

    Returns
    -------
    FilterResult
        With ``window`` the N used (None: the full history, as when P_t never fell below p_max) and ``form``
        the representation that ran.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32, White
    >>> t = np.arange(200) * 0.1  # s
    >>> system = gpnoise.constant_velocity(accel_var=0.1)
    >>> noise = Matern32(variance=0.04, lengthscale=1.0) + White(1e-4)  # m^2, s
    >>> run = gpnoise.simulate.trajectory(system, t, noise, rng=1)
    >>> result = gpnoise.filter(system, run.z, t, noise=noise)  # exact: the noise's states augment x
    >>> result.mean.shape, result.cov.shape  # (T, n), (T, n, n)
    ((200, 2), (200, 2, 2))
    >>> bool(gpnoise.diagnostics.nees(result, run.states).mean() < 4.0)  # chi^2(2): mean 2 when calibrated
    True
    """
    check_choice("method", method, METHODS)
    form = check_form(form, method)
    if isinstance(system, NonlinearSystem) or method in NONLINEAR_METHODS:
        return _nonlinear(system, z, t, noise, method, window)
    system, z, times, kernels = _checked(system, z, t, noise)
    if method != "augmented" and not all(isinstance(kernel, Kernel) for kernel in kernels):
        raise InputError(f"method: Coregional noise runs through the 'augmented' filter, not {method!r}")
    window = check_window(method, window, k_min, p_max, system.state_dim)
    p_max = window.p_max if isinstance(window, WindowRule) else None
    if isinstance(window, WindowRule):
        window = None if p_max is not None else correlation_window(kernels, times, window.k_min)
    check_cost(method, system, z, window)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # check_finite names the cause
        if method == "exact":
            result = exact_filter(system, z, times, kernels)
        elif method in ("paper", "paper_conditioned"):
            result = paper_filter(system, z, times, kernels, window, 1 if method == "paper" else -1, p_max)
        else:
            _, moments = run_core(system, z, times, kernels, method, window, keep=system.state_dim, form=form)
            result = replace(moments.result.member(0), method=method, window=window, form=moments.form)
    return check_finite(result, z, times)


def _nonlinear(system, z, t, noise, method, window) -> FilterResult:
    """gpnoise.filter for a NonlinearSystem: the EKF or the UKF with the noise's states augmented."""
    z, times, kernels = _nonlinear_inputs(system, z, t, noise, method, window)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # check_finite names the cause
        return check_finite(nonlinear_filter(system, z, times, kernels, method), z, times)


def _nonlinear_inputs(system, z, t, noise, method, window):
    """z (T, m), times (T,) and one state-space kernel per axis for a NonlinearSystem's filter or smoother."""
    check_nonlinear_call(system, method, window)
    if noise is None:
        raise InputError("noise: a noise kernel is required (for example gpnoise.kernels.Matern32(...))")
    z = check_measurements(z)
    times = check_times(t, z.shape[0])
    kernels = check_kernels(noise, z.shape[1])
    if not all(isinstance(kernel, Kernel) and kernel.has_state_space for kernel in kernels):
        raise InputError(f"noise: the {method!r} filter augments the noise's states: one state-space Kernel per axis")
    return z, times, kernels


def smooth(
    system: LinearGaussian | ContinuousLinear,
    z: object,
    t: object = None,
    noise: Kernel | Sequence[Kernel] | None = None,
    method: str = "augmented",
) -> SmootherResult:
    """Exact smoothing E[x_t | z_1..T]: RTS on the augmented model, or the dense reference.

    Parameters as in :func:`filter`; ``method`` is "augmented" (O(T), state-space kernels)
    or "exact" (dense, any kernel); for a :class:`gpnoise.NonlinearSystem`, "ekf" or "ukf" (the extended or
    unscented RTS smoother, a Gaussian approximation).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(100.0)
    >>> system = gpnoise.random_walk(position_var=0.01)
    >>> run = gpnoise.simulate.trajectory(system, t, Exponential(1.0, 5.0), rng=2)
    >>> forward = gpnoise.filter(system, run.z, t, noise=Exponential(1.0, 5.0))
    >>> smoothed = gpnoise.smooth(system, run.z, t, noise=Exponential(1.0, 5.0))  # RTS over the augmented state
    >>> bool(np.all(smoothed.cov[:, 0, 0] <= forward.cov[:, 0, 0] + 1e-12))  # every step sees all the data
    True
    """
    if isinstance(system, NonlinearSystem):
        z, times, kernels = _nonlinear_inputs(system, z, t, noise, method, None)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            mean, cov = nonlinear_smoother(system, z, times, kernels, method)
        if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            raise InputError("system: the smoother's moments overflowed; check f, Q, P0 and the scale of z")
        return SmootherResult(method, mean, cov)
    check_choice("method", method, ("augmented", "exact"))
    system, z, times, kernels = _checked(system, z, t, noise)
    check_cost(method, system, z, None)
    if method == "exact":
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            result = exact_smoother(system, z, times, kernels)
        if not (np.isfinite(result.mean).all() and np.isfinite(result.cov).all()):
            raise InputError("system: the smoother's moments overflowed; check F, Q, P0 and the scale of z")
        return result
    model, moments = run_core(system, z, times, kernels, "augmented", None, keep=-1)
    n = system.state_dim
    transition = model.transition[0][model.gap[1:]]
    full = check_finite(moments.result.member(0), z, times)
    mean, cov = rts(full.mean, full.cov, full.predicted_mean, full.predicted_cov, transition)
    if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
        raise InputError("system: the smoother's moments overflowed; check F, Q, P0 and the scale of z")
    return SmootherResult("augmented", mean[:, :n], cov[:, :n, :n])
