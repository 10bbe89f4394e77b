"""ML-II (type-II maximum likelihood) fits of a kernel family to a noise series.

The paper's method: maximise log p(v | phi) over the hyperparameters phi. Here with the
O(T) likelihood and its exact gradient for the state-space families (dense for RBF and rational
quadratic), L-BFGS-B on log parameters, data-driven starting points and several restarts.
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from types import MappingProxyType

import numba
import numpy as np

from gpnoise._arrays import median_gap
from gpnoise.errors import AliasingWarning, IdentifiabilityWarning, InputError, LengthscaleWarning
from gpnoise.families.registry import CPC_ROOT, Family, axis_of, family, latent_of, periodic_gamma_limit, root_name
from gpnoise.filters.nonlinear import NonlinearSystem
from gpnoise.fit.likelihood import (
    check_series,
    family_log_likelihood,
    fitted_kernels,
    scaling_for,
    series_inputs,
    standardised_log_likelihood,
)
from gpnoise.fit.nonlinear import (
    RESTART_FACTORS,
    SEARCH_FACTOR,
    NonlinearNoise,
    generic_start,
    nonlinear_noise,
    rescaled_start,
)
from gpnoise.fit.optimise import gradient_hessian, lbfgs, one_blas_thread
from gpnoise.kernels import Kernel
from gpnoise.series import acf

__all__ = ["LATENT_SCANS", "MAX_RESTARTS", "PERIODOGRAM_SIZE", "PERIOD_GRID", "PERIOD_PEAKS", "ML2Result",
           "axis_ratios", "fit_ml2", "laplace_log_cov", "motion_guesses", "oscillation_frequencies",
           "per_name", "resolve_family", "sample_cpc_odds", "starting_points"]  # fmt: skip


@dataclass(frozen=True)
class ML2Result:
    """An ML-II fit.

    Attributes
    ----------
    family : str
        The kernel family, e.g. "matern32+white".
    params : mapping of str to float
        The maximising hyperparameters (read-only).
    log_likelihood : float
        log p(v | params).
    kernel : Kernel, or list of Kernel (one per axis: the scaled model)
        The fitted kernel.
    converged : bool
        Whether the best restart's optimiser reported success.
    message : str
        The best restart's optimiser message.
    restarts : int
        How many starting points were tried.
    evaluations : int
        Likelihood evaluations over all restarts.
    log_pred : ndarray, shape (T, m), or (T,) for a NonlinearSystem's fit
        The one-step predictive log densities at the optimum (a nonlinear filter's are joint over the axes).
    likelihood : str
        "exact", or what approximated it: "ekf approximation", "ukf approximation" (a NonlinearSystem's fit).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(200.0)
    >>> fit = gpnoise.fit_ml2(gpnoise.simulate.noise(Exponential(1.0, 5.0), t, rng=3), t, "exponential")
    >>> type(fit).__name__, fit.family, sorted(fit.params)
    ('ML2Result', 'exponential', ['lengthscale', 'variance'])
    >>> fit.log_pred.shape  # (T, m): each observation's one-step predictive log density
    (200, 1)
    """

    family: str
    params: MappingProxyType
    log_likelihood: float
    kernel: Kernel
    converged: bool
    message: str
    restarts: int
    evaluations: int
    log_pred: np.ndarray
    likelihood: str = "exact"


def _pooled_acf(values: np.ndarray, min_steps: int) -> np.ndarray | None:
    """The sample ACF pooled over axes by their sums of squares (constant axes weigh 0), lags
    0..min(T - 1, 2000); None for fewer than ``min_steps`` steps or no variation at all."""
    weights = np.nansum((values - np.nanmean(values, axis=0)) ** 2, axis=0)
    if values.shape[0] < min_steps or not np.sum(weights) > 0:
        return None
    max_lag = min(values.shape[0] - 1, 2000)
    return np.nan_to_num(acf(values, max_lag)) @ weights / np.sum(weights)


def _autocorrelation_time(values: np.ndarray, times: np.ndarray) -> float:
    """Time at which the pooled sample autocorrelation first drops below 1/e (a lengthscale guess)."""
    spacing = median_gap(times)
    pooled = _pooled_acf(values, 3)
    if pooled is None:
        return spacing
    below = np.flatnonzero(pooled[1:] < math.exp(-1.0))
    return (int(below[0]) + 1 if below.size else pooled.size - 1) * spacing


def motion_guesses(fam: Family, values: np.ndarray, times: np.ndarray) -> tuple[float, float]:
    """(noise variance, motion q) guesses from measurements: half the variance of first differences
    (what white-ish noise contributes to them), and the variance of k-th differences over gap^(2k - 1)."""
    gap = median_gap(times)
    first = np.diff(values, axis=0)
    variance = 0.5 * float(np.nanvar(first)) if np.isfinite(np.nanvar(first)) else 1.0
    kth = np.diff(values, n=fam.motion, axis=0)
    q = float(np.nanvar(kth)) / gap ** (2 * fam.motion - 1) if kth.size else 1.0
    return (variance if variance > 0 else 1.0), (q if q > 0 and math.isfinite(q) else 1.0)


def _oscillation_period(values: np.ndarray, times: np.ndarray, tau: float) -> float:
    """Twice the lag of the pooled sample ACF's deepest dip below zero (a period guess; 4 tau if none)."""
    spacing = median_gap(times)
    pooled = _pooled_acf(values, 4)
    if pooled is None:
        return 4.0 * tau
    lag = int(np.argmin(pooled[1:])) + 1
    return 2.0 * lag * spacing if pooled[lag] < 0 else 4.0 * tau


def axis_ratios(fam: Family, values: np.ndarray) -> np.ndarray:
    """(m,) each axis' share of the pooled scale (of v, or of z's first differences from measurements):
    what the scaled model's per-axis variances start from and centre their priors on."""
    series = np.diff(values, axis=0) if fam.system else values
    per_axis = np.nanvar(series, axis=0)
    pooled = float(np.nanvar(series))
    ratios = per_axis / pooled if pooled > 0 else np.ones(values.shape[1])
    return np.where(np.isfinite(ratios) & (ratios > 0), ratios, 1.0)


def sample_cpc_odds(values: np.ndarray) -> dict[str, float]:
    """The coregionalised model's start: the odds (1 + z) / (1 - z) of the canonical partial correlations
    z of the series' sample correlation (over the times where every axis is observed), z clipped to
    +-0.9; 1 (z = 0) where too few times are complete."""
    m = values.shape[1]
    complete = values[np.all(~np.isnan(values), axis=1)]
    corr = np.corrcoef(complete.T) if complete.shape[0] > m + 2 else np.eye(m)
    try:
        chol = np.linalg.cholesky(corr + 1e-9 * np.eye(m))
    except np.linalg.LinAlgError:
        chol = np.eye(m)
    out = {}
    for i in range(1, m):
        used = 0.0
        for j in range(i):
            z = float(np.clip(chol[i, j] / math.sqrt(max(1.0 - used, 1e-12)), -0.9, 0.9))
            used += chol[i, j] ** 2
            out[f"{CPC_ROOT}_{i}_{j}"] = (1.0 + z) / (1.0 - z)
    return out


def per_name(fam: Family, shared: dict, values: np.ndarray) -> np.ndarray:
    """A parameter vector in ``fam.param_names`` order from values by root name; the scaled model's
    per-axis variances are the shared value times :func:`axis_ratios`; the coregionalised model's
    correlations start at the sample ones (:func:`sample_cpc_odds`)."""
    ratios = axis_ratios(fam, values) if fam.scaled else None
    odds = sample_cpc_odds(values) if fam.coregional else {}
    out = []
    for name in fam.param_names:
        axis, root, latent = axis_of(name), root_name(name), latent_of(name)
        own = name.partition("_")[2] if latent is not None else name
        value = odds[own] if own in odds else shared[root]
        if latent is not None:  # an LMC: the latents share the variance, their timescales a decade apart
            value *= {"variance": 1.0 / len(fam.latents), "lengthscale": 10.0**latent}.get(root, 1.0)
        out.append(value * (ratios[axis] if axis is not None else 1.0))
    return np.array(out)


#: The most ML-II starting points: restart i starts the lengthscale at 5^(+-ceil(i/2)) times its guess, and past
#: 5^12 (about 2.4e8) every start lies beyond the optimiser's bounds (a few data spans) and is clipped to them.
MAX_RESTARTS = 25


def starting_points(fam: Family, values: np.ndarray, times: np.ndarray, restarts: int) -> list[np.ndarray]:
    """Data-driven starts: sample variance, ACF-based lengthscale spread over decades.

    Oscillatory families start their period (2 pi / w0 for the SHO) at twice the lag of the ACF's
    deepest dip below zero (4 lengthscale guesses without one), the SHO's Q at 1 and, over the
    restarts, at its 1/e decay time spread like a lengthscale (Q = w0 tau / 2).

    From measurements (a family with a system) the noise variance and the motion's q start at
    :func:`motion_guesses` and the lengthscale at a few sample gaps.
    """
    variance = float(np.nanvar(values)) or 1.0
    if fam.system:
        variance, q = motion_guesses(fam, values, times)
        tau = 3.0 * median_gap(times)
    else:
        tau = _autocorrelation_time(values, times)
    # 1, 1/5, 5, 1/25, 25, ...: as many starts as asked for, spread over decades of lengthscale
    factors = [5.0 ** (((i + 1) // 2) * (-1 if i % 2 else 1)) for i in range(max(restarts, 1))]
    period = _oscillation_period(values, times, tau) if {"period", "w0"} & set(fam.param_names) else 1.0
    starts = []
    for i, factor in enumerate(factors):
        point = {"variance": variance, "lengthscale": tau * factor, "alpha": 1.0, "gamma": 1.0,
                 "white_variance": 0.1 * variance,
                 "period": period, "w0": 2.0 * math.pi / period,
                 "Q": 1.0 if i == 0 else max(math.pi * tau * factor / period, 0.05)}  # fmt: skip
        if fam.system:
            point[fam.param_names[-1]] = q
        if fam.nugget:
            point["variance"] = 0.9 * variance
        starts.append(per_name(fam, point, values))
        if fam.base is None:
            break  # white noise: one parameter, concave in log variance
    return starts


def _bounds(fam: Family, values: np.ndarray, times: np.ndarray) -> list[tuple[float, float]]:
    variance = float(np.nanvar(values)) or 1.0
    span = float(times[-1] - times[0]) or 1.0
    min_gap = float(np.min(np.diff(times))) if times.size > 1 else 1.0
    q = 1.0
    if fam.system:  # measurements: the noise's scale is not the motion-dominated variance of z
        variance, q = motion_guesses(fam, values, times)
    ranges = {
        "position_var": (q * 1e-10, q * 1e6),
        "accel_var": (q * 1e-10, q * 1e6),
        "jerk_var": (q * 1e-10, q * 1e6),
        "variance": (variance * 1e-8, variance * 1e4),
        "lengthscale": (min_gap * 1e-2, span * 1e3),
        "alpha": (1e-3, 1e3),
        "cpc_odds": (1e-3, 1e3),  # partial correlations within +-0.998
        "period": (min_gap * 1e-1, span * 1e2),
        "w0": (2.0 * math.pi / (span * 1e2), 2.0 * math.pi / (min_gap * 1e-1)),
        "Q": (1e-3, 1e4),
        "white_variance": (variance * 1e-12, variance * 1e2),
    }
    if any(root_name(name) == "gamma" for name in fam.param_names):  # where the resonators hold (periodic)
        ranges["gamma"] = (1e-2, periodic_gamma_limit())
    return [(math.log(ranges[root_name(n)][0]), math.log(ranges[root_name(n)][1])) for n in fam.param_names]


#: The scanned starts an LMC with an oscillating latent adds to its own (the best candidates').
LATENT_SCANS = 2
#: A periodic family's candidate periods: the PERIOD_PEAKS highest peaks of the series' periodogram and
#: twice each (a sharp periodic kernel's power can sit in its second harmonic), ranked by the likelihood.
PERIOD_PEAKS = 8
#: And PERIOD_GRID log-spaced periods from 4 gaps to the span (broad modes a periodogram ranks low).
PERIOD_GRID = 24
#: The periodogram's frequencies: 4 per 1 / span from 1 / span to 1 / (4 gaps), at most this many.
PERIODOGRAM_SIZE = 4000


def _periodogram_peaks(times: np.ndarray, values: np.ndarray, low: float, high: float) -> np.ndarray:
    """Periods in [low, high] at the highest local maxima of the Lomb-Scargle periodogram summed over axes."""
    from scipy.signal import lombscargle

    size = int(min(PERIODOGRAM_SIZE, max(16.0, 4.0 * (high / low))))
    freqs = np.linspace(1.0 / high, 1.0 / low, size)
    power = np.zeros(size)
    for axis in range(values.shape[1]):
        seen = ~np.isnan(values[:, axis])
        if np.count_nonzero(seen) > 3:
            y = values[seen, axis] - values[seen, axis].mean()
            power += lombscargle(times[seen], y, 2.0 * math.pi * freqs)
    padded = np.concatenate(([-np.inf], power, [-np.inf]))
    peaks = [k for k in range(size) if padded[k + 1] > padded[k] and padded[k + 1] >= padded[k + 2]]
    return 1.0 / freqs[sorted(peaks, key=lambda k: -power[k])[:PERIOD_PEAKS]]


def _scanned_periods(fam: Family, starts: list[np.ndarray], times: np.ndarray, values: np.ndarray, bounds):
    """The starts of a periodic family (gamma in its parameters) with their periods set to the best
    candidates (:data:`PERIOD_PEAKS`, :data:`PERIOD_GRID`) by the likelihood at the first start's other parameters. The
    likelihood has a mode near every period that fits, and the ACF's guess finds one of them
    (periodic+white on fr1_xyz: the white limit, 8105 nats, from it alone). An LMC's first oscillating
    latent (its period or w0 = 2 pi / period) is scanned the same way: the pooled ACF's dip, which sets the
    other families' start, is the sum of every latent's and need not show the oscillating one; its
    :data:`LATENT_SCANS` best candidates are added to the starts (from the first one), not put in their place."""
    names = [root_name(name) for name in fam.param_names]
    if times.size < 8:
        return starts
    if "gamma" in names:
        slot = names.index("period")
    elif fam.latents and {"period", "w0"} & set(names):
        slot = next(k for k, name in enumerate(names) if name in ("period", "w0"))
    else:
        return starts
    frequency = names[slot] == "w0"  # scanned as periods, set as 2 pi / period
    edges = [2.0 * math.pi / math.exp(bounds[slot][1]), 2.0 * math.pi / math.exp(bounds[slot][0])] if frequency \
        else [math.exp(bounds[slot][0]), math.exp(bounds[slot][1])]  # fmt: skip
    low = max(4.0 * median_gap(times), edges[0])
    high = min(float(times[-1] - times[0]), edges[1])
    peaks = _periodogram_peaks(times, values, low, high)
    grid = np.exp(np.linspace(math.log(low), math.log(high), PERIOD_GRID))
    first = 2.0 * math.pi / starts[0][slot] if frequency else starts[0][slot]
    candidates = np.unique(np.concatenate((peaks, 2.0 * peaks[2.0 * peaks <= high], grid, [first])))
    if frequency:
        candidates = 2.0 * math.pi / candidates
    scores = []
    for period in candidates:
        point = starts[0].copy()
        point[slot] = period
        total = family_log_likelihood(fam, point, times, values, with_grad=False)[0]
        scores.append(total if np.isfinite(total) else -np.inf)
    out = [start.copy() for start in (starts if not fam.latents else starts[:1] * LATENT_SCANS)]
    for start, k in zip(out, np.argsort(scores)[::-1], strict=False):
        start[slot] = candidates[k]
    return out if not fam.latents else [*starts, *out]  # the LMC keeps its ACF starts beside the scan's


def fit_ml2(
    v: object,
    t: object = None,
    kernel: str | Family | Kernel = "matern32",
    restarts: int = 3,
    progress: Callable[[str], None] | bool = False,
    system: str | NonlinearSystem | None = None,
    axes: str | None = None,
    method: str | None = None,
) -> ML2Result:
    """Maximise the marginal likelihood of a noise series over a kernel family's hyperparameters.

    The axes of v share the hyperparameters (the paper's isotropic model) unless ``axes`` is
    "scaled" (or the family is named "scaled:<family>"): then each axis has its own variance and
    white variance (``variance_0``, ..., ``white_variance_0``, ...) and shares the shape parameters
    (lengthscale, period, w0, Q, ...).

    Parameters
    ----------
    v : array_like, shape (T, m) or (T,)
        Noise series (measurement minus truth), NaN for missing.
    t : array_like, shape (T,), optional
        Strictly increasing times; the lengthscale comes out in their units.
    kernel : str, Family or Kernel
        A family name ("matern32", "matern32+white", "rbf", ...) or a kernel of such a family
        (its parameters are used as the first starting point).
    restarts : int
        Number of starting points (lengthscale guess times 1, 0.2, 5, 0.05, 20).
    progress : bool or callable
        Report each restart (to stderr if True).
    system : "random_walk", "constant_velocity" or "constant_acceleration", optional
        Fit from measurements: v is then z (T, m), each axis that motion model measured in position
        through the noise, and params hold the noise's hyperparameters and the motion's intensity
        (``position_var``, ``accel_var`` or ``jerk_var``), maximising the filter's log p(z | theta)
        (exact gradient, the same Kalman core). Slow correlated noise and motion trade off along a
        ridge; see docs/guide/calibrate.md on identifiability before trusting such a fit alone.
        Or a :class:`gpnoise.NonlinearSystem` (with ``method``): v is then its measurements z (T, m), and
        the fit maximises the extended or unscented filter's approximation of log p(z | theta), its gradient by
        central differences (:mod:`gpnoise.fit.nonlinear`); the system's f, Q and h are not fitted.
    axes : "shared" or "scaled", optional
        One variance and white variance per axis with "scaled" (see above).
    method : "ekf" or "ukf", optional
        The filter of a NonlinearSystem's fit (and only of one).

    Returns
    -------
    ML2Result

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32, White
    >>> t = np.arange(500) * 0.1
    >>> v = gpnoise.simulate.noise(Matern32(1.0, 0.5) + White(0.01), t, axes=2, rng=1)
    >>> fit = gpnoise.fit_ml2(v, t, "matern32+white")
    >>> sorted(fit.params)
    ['lengthscale', 'variance', 'white_variance']
    >>> abs(fit.params["lengthscale"] / 0.5 - 1) < 0.3  # 1000 points recover the lengthscale
    True
    >>> type(fit.kernel).__name__  # the fitted kernel, for gpnoise.filter(..., noise=fit.kernel)
    'Sum'
    """
    values, times = check_series(v, t, system)
    if times.size < 3 or np.count_nonzero(~np.isnan(values)) < 3:
        raise InputError(f"v: a fit needs at least 3 times with observed values, got T = {times.size}")
    fam, first_start = resolve_family(kernel, values.shape[1])
    if isinstance(restarts, bool) or not isinstance(restarts, int) or not 1 <= restarts <= MAX_RESTARTS:
        raise InputError(
            f"restarts: expected an integer from 1 to {MAX_RESTARTS} (the starts spread the lengthscale "
            f"over 5^-12 .. 5^12 of its first guess; more only repeat the bounds), got {restarts!r}"
        )
    report = (lambda text: print(text, file=sys.stderr)) if progress is True else (progress or None)
    if isinstance(system, NonlinearSystem):
        if axes is not None:
            raise InputError("axes: a NonlinearSystem's fit shares the parameters over the axes")
        problem = nonlinear_noise(system, method, fam, values, times)
        return _nonlinear_ml2(problem, first_start, min(restarts, len(RESTART_FACTORS)), report)
    if method is not None:
        raise InputError(f"method: only a gpnoise.NonlinearSystem's fit takes a filter ('ekf', 'iekf' or 'ukf'), got "
                         f"{method!r}")  # fmt: skip
    if system is not None or axes is not None:
        fam = family(fam, system, axes, dims=values.shape[1])
        first_start = None if system is not None or fam.scaled else first_start
    original_values, original_times = values, times
    # Optimise in the series' own units (RMS 1, median gap 1): the objective is then O(T), not
    # offset by T log(scale), so the optimiser's relative tolerances mean the same at any scale.
    scaling = scaling_for(fam, times, values)
    factors = scaling.factors(fam)
    values, times = scaling.values, scaling.times
    starts = starting_points(fam, values, times, restarts)
    if first_start is not None:
        starts = [first_start / factors, *starts[: max(restarts - 1, 0)]]
    bounds = _bounds(fam, values, times)
    starts = _scanned_periods(fam, starts, times, values, bounds)
    calls = []  # one entry per evaluation (list.append is atomic: restarts run in threads)
    # the series is in its own units: each evaluation skips standardising it again and its gap classes
    inputs = series_inputs(times, values) if fam.is_state_space and not fam.coregional else None

    def objective(log_params: np.ndarray) -> tuple[float, np.ndarray]:
        calls.append(None)
        params = np.exp(log_params)
        total, grad, _ = standardised_log_likelihood(fam, params, times, values, True, inputs)
        if not np.isfinite(total):
            return 1e300, np.zeros_like(log_params)
        return -total, -grad * params  # chain rule to log parameters

    results = [None] * len(starts)

    def restart(i: int) -> None:
        x0 = np.clip(np.log(starts[i]), [b[0] for b in bounds], [b[1] for b in bounds])
        results[i] = lbfgs(objective, x0, bounds, dense=not fam.is_state_space)
        if report:  # as each finishes, so that a long fit shows progress
            report(f"ml2 {fam.name}: restart {i + 1}/{len(starts)} log-likelihood {-results[i].fun:.3f}")

    # The restarts are independent and the O(T) likelihood releases the GIL: one thread per core (a dense
    # family's Cholesky already uses every core through BLAS).
    threads = min(numba.config.NUMBA_NUM_THREADS, len(starts)) if fam.is_state_space else 1
    with one_blas_thread() if fam.is_state_space else nullcontext():  # held from here, the main thread
        if threads > 1:
            with ThreadPoolExecutor(threads) as pool:  # a future per restart: they differ in length
                list(pool.map(restart, range(len(starts))))
        else:  # in this thread, where warnings point at the caller
            for i in range(len(starts)):
                restart(i)
    best = None
    for result in results:
        if best is None or result.fun < best.fun:
            best = result
    if fam.system:
        _warn_if_ridge(objective, best.x, fam)
    best_params = np.exp(best.x) * factors
    params = dict(zip(fam.param_names, (float(p) for p in best_params), strict=True))
    total, _, log_pred = family_log_likelihood(fam, best_params, original_times, original_values, with_grad=False)
    if not np.isfinite(total):
        if fam.base == "periodic" and not fam.nugget:  # undamped resonators: a covariance of rank 2 J + 1
            raise InputError(
                f"v: {fam.name} without a white term is a finite-rank model (its resonators never "
                f'decay), degenerate for more than {fam.state_dim} values an axis; use "periodic+white"'
            )
        raise InputError(f"v: no finite likelihood under {fam.name} for any starting point; check the series")
    times = original_times
    span = float(times[-1] - times[0])
    for name, value in params.items():
        if root_name(name) == "lengthscale" and value > span:
            warnings.warn(
                f"fit_ml2: {fam.name} {name} {value:.3g} exceeds the data span {span:.3g}: "
                "the series looks like drift, not noise",
                LengthscaleWarning,
                stacklevel=2,
            )
    _warn_if_aliased(fam, params, times)
    log_pred.flags.writeable = False
    return ML2Result(
        family=fam.label,
        params=MappingProxyType(params),
        log_likelihood=total,
        kernel=fitted_kernels(fam, params),
        converged=bool(best.success),
        message=str(best.message),
        restarts=len(starts),
        evaluations=len(calls),
        log_pred=log_pred,
    )


def _nonlinear_ml2(problem: NonlinearNoise, first_start: np.ndarray | None, restarts: int, report) -> ML2Result:
    """ML-II of a NonlinearSystem's noise: L-BFGS-B on log theta from the given kernel's parameters (or
    :func:`gpnoise.fit.nonlinear.generic_start`) and its timescales rescaled, in the measurements' own units."""
    fam = problem.fam
    first = first_start if first_start is not None else generic_start(fam, problem.times, problem.values)
    centre = np.log(first)
    bounds = [(c - np.log(SEARCH_FACTOR), c + np.log(SEARCH_FACTOR)) for c in centre]
    calls = [0]

    def objective(eta: np.ndarray) -> tuple[float, np.ndarray]:
        calls[0] += 1 + 2 * eta.size
        total, grad, _ = problem.log_likelihood(np.exp(eta))
        if not np.isfinite(total):
            return 1e300, np.zeros_like(eta)
        return -total, -grad * np.exp(eta)

    best = None
    for i, factor in enumerate(RESTART_FACTORS[:restarts]):
        x0 = np.clip(np.log(rescaled_start(fam, first, factor)), [b[0] for b in bounds], [b[1] for b in bounds])
        result = lbfgs(objective, x0, bounds)
        if report:
            report(f"ml2 {fam.name} ({problem.label}): restart {i + 1}/{restarts} log-likelihood {-result.fun:.3f}")
        if best is None or result.fun < best.fun:
            best = result
    if not best.fun < 1e300:
        raise InputError(f"z: the {problem.method} filter fails under {fam.label} at every starting point; give a "
                         "Kernel as the starting point (its parameters on the measurements' scale)")  # fmt: skip
    params = dict(zip(fam.param_names, map(float, np.exp(best.x)), strict=True))
    log_pred = problem.log_pred(np.exp(best.x))
    log_pred.flags.writeable = False
    return ML2Result(family=fam.label, params=MappingProxyType(params), log_likelihood=float(log_pred.sum()),
                     kernel=fitted_kernels(fam, params), converged=bool(best.success), message=str(best.message),
                     restarts=restarts, evaluations=calls[0], log_pred=log_pred, likelihood=problem.label)  # fmt: skip


def laplace_log_cov(objective: Callable, log_params: np.ndarray) -> np.ndarray | None:
    """Inverse of the Hessian of ``objective`` (value, gradient in log parameters) at its minimum
    (:func:`gpnoise.fit.optimise.gradient_hessian`); None when that Hessian is not positive definite."""
    hessian = gradient_hessian(lambda x: objective(x)[1], log_params)
    try:
        np.linalg.cholesky(hessian)
    except np.linalg.LinAlgError:
        return None
    return np.linalg.inv(hessian)


def oscillation_frequencies(fam: Family, params: dict) -> dict[str, float]:
    """The angular frequency (rad per time unit) of each oscillating part of a fit, by the parameter that
    sets it: an underdamped SHO's w0 sqrt(1 - 1 / (4 Q^2)) (Q > 1/2), a cosine's or periodic kernel's
    2 pi / period (its fundamental)."""
    out = {}
    for name, value in params.items():
        root = root_name(name)
        if root == "period":
            out[name] = 2.0 * math.pi / value
        elif root == "w0":
            quality = params[name.removesuffix("w0") + "Q"]
            if quality > 0.5:
                out[name] = value * math.sqrt(1.0 - 0.25 / quality**2)
    return out


def _warn_if_aliased(fam: Family, params: dict, times: np.ndarray) -> None:
    """Warn (:class:`AliasingWarning`) when a fitted oscillation is above the Nyquist frequency pi / gap of
    the median gap: only the times' jitter tells it from its aliases, so the fit may have chosen one."""
    if times.size < 3:
        return
    nyquist = math.pi / median_gap(times)
    for name, frequency in oscillation_frequencies(fam, params).items():
        if frequency > nyquist:
            warnings.warn(
                f"fit_ml2: {fam.name} {name} gives an oscillation at {frequency:.3g} rad per time unit, above the "
                f"Nyquist frequency {nyquist:.3g} of the median gap: an alias below it fits these times almost "
                "as well",
                AliasingWarning,
                stacklevel=3,
            )


def _warn_if_ridge(objective: Callable, log_params: np.ndarray, fam: Family) -> None:
    """Fitted from measurements: warn when the Laplace 95% interval of the noise variance spans more than
    a decade (the noise/motion ridge), naming its correlation with the motion's parameter."""
    cov = laplace_log_cov(objective, log_params)
    motion = fam.param_names[-1]
    if cov is None:
        warnings.warn(f"fit_ml2: the likelihood is flat or saddle-shaped at the optimum ({fam.label}): noise and "
                      f"{motion} are not identified from these measurements; use a calibration prior "
                      "(fit_posterior(..., priors=calibration_tree))",
                      IdentifiabilityWarning, stacklevel=3)  # fmt: skip
        return
    sd = math.sqrt(cov[0, 0])
    span = math.exp(2 * 1.96 * sd)
    if span > 10.0:
        corr = cov[0, -1] / math.sqrt(cov[0, 0] * cov[-1, -1])
        reason = ("noise and motion trade off along a ridge" if abs(corr) > 0.5
                  else "these measurements barely determine it")  # fmt: skip
        warnings.warn(f"fit_ml2: the noise variance's Laplace 95% interval spans a factor {span:.3g} ({fam.label}; "
                      f"correlation with {motion} {corr:+.2f} on the log scale): {reason}; a calibration prior "
                      "helps (fit_posterior(..., priors=calibration_tree))",
                      IdentifiabilityWarning, stacklevel=3)  # fmt: skip


def resolve_family(kernel: str | Family | Kernel, dims: int) -> tuple[Family, np.ndarray | None]:
    """The family of ``kernel`` and, for a Kernel instance, its parameters as a starting point."""
    if not isinstance(kernel, Kernel):
        return family(kernel, dims=dims), None
    from gpnoise.families.registry import ALIASES, BASES
    from gpnoise.kernels import SHO, Sum, White

    terms = kernel.terms if isinstance(kernel, Sum) else (kernel,)
    whites = [term for term in terms if isinstance(term, White)]
    bases = [term for term in terms if not isinstance(term, White)]
    names_by_class = {spec.kernel: base for base, spec in BASES.items() if base not in ALIASES}
    name = None
    if len(bases) == 1 and len(whites) <= 1:
        name = names_by_class.get(type(bases[0]))
    elif not bases and len(whites) == 1:
        return family("white"), np.array([whites[0].variance])
    if name is None:
        raise InputError(f"kernel: fit_ml2 fits a base kernel with an optional White nugget; cannot fit {kernel!r}")
    fam = family(name + ("+white" if whites else ""))
    values = dict(bases[0].params)
    if isinstance(bases[0], SHO):
        values["variance"] = bases[0].variance
    if whites:
        values["white_variance"] = whites[0].variance
    return fam, np.array([values[p] for p in fam.param_names])
