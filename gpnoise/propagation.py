"""Propagating noise-model uncertainty through the filter: many draws, one vectorised run.

Given S draws of the noise hyperparameters (a posterior from :func:`gpnoise.fit_posterior` or
:func:`gpnoise.fit_laplace`, or a dict of arrays; one draw is a plug-in: the ML-II optimum of
:func:`gpnoise.fit_ml2`, which ignores the priors, or the posterior mode of
:func:`gpnoise.fit_map`, which does not), run the filter for every draw
with batched linear algebra and combine the draws as a mixture (Bayesian model averaging):

    mean_t = sum_s w_s mean_{s,t},
    cov_t  = sum_s w_s (cov_{s,t} + (mean_{s,t} - mean_t)(mean_{s,t} - mean_t)^T)

(the law of total covariance). The default weights are equal (the draws already represent
the noise posterior); ``weights="likelihood"`` reweights them by p(z | theta_s), updating
the noise posterior with the filtered measurements themselves.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)

from gpnoise._arrays import as_float_array, read_only
from gpnoise.errors import InputError
from gpnoise.families.coregional import icm_model
from gpnoise.families.motion import MOTIONS
from gpnoise.families.registry import Family, family
from gpnoise.filters.api import check_finite
from gpnoise.filters.kalman import Moments, kalman
from gpnoise.filters.model import NoiseBlock, arrays_block, assemble, family_noise, method_block, step_classes
from gpnoise.filters.nonlinear import NONLINEAR_METHODS, NonlinearSystem, check_nonlinear_call, nonlinear_run
from gpnoise.filters.paper import paper_batch
from gpnoise.filters.result import FIELDS, FilterResult
from gpnoise.filters.windows import check_window
from gpnoise.fit.likelihood import measurement_system
from gpnoise.fit.nonlinear import nonlinear_noise
from gpnoise.system import ContinuousLinear, LinearGaussian, check_system
from gpnoise.validation import check_choice, check_integer, check_measurements, check_rng, check_times, regular_spacing

__all__ = ["CHUNK_BYTES", "DRAW_METHODS", "DrawsResult", "filter_draws"]

DRAW_METHODS = ("augmented", "ar", "paper", "paper_conditioned", "kalman")

#: Draws per chunk are chosen so one chunk's working arrays stay below this many bytes.
CHUNK_BYTES = 256 * 2**20


@dataclass(frozen=True)
class DrawsResult:
    """A filter run for each of S noise-parameter draws.

    Attributes
    ----------
    method : str
    family : str
    params : dict of str to ndarray (S,)
        The draws' hyperparameters.
    chain, draw : ndarray (S,)
        Each draw's chain and draw index (chain 0, draws 0..S-1 for a plain dict).
    result : FilterResult
        The runs, batched: mean (S, T, n), cov (S, T, n, n), predicted moments, innovation
        (S, T, m), innovation_cov (S, T, m, m), log_pred (S, T); each is also an attribute here
        (``draws.mean`` is ``draws.result.mean``).
    predicted_z : ndarray (S, T, m)
        E[z_t | z_<t] for every axis, missing ones included.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> t = np.arange(50.0)
    >>> draws = gpnoise.filter_draws(gpnoise.random_walk(0.01), np.sin(t / 5), t, "white", {"variance": [0.5, 1.0]})
    >>> type(draws).__name__, draws.num_draws, draws.log_likelihood.shape
    ('DrawsResult', 2, (2,))
    >>> mixed = draws.mixture()  # equal weights: the mean of the draws' means, the covariances with their spread
    >>> bool(np.allclose(mixed.mean, draws.mean.mean(axis=0)))
    True
    """

    method: str
    family: str
    params: dict
    chain: np.ndarray
    draw: np.ndarray
    result: FilterResult
    predicted_z: np.ndarray

    def __post_init__(self) -> None:
        for name in ("chain", "draw", "predicted_z"):
            object.__setattr__(self, name, read_only(getattr(self, name), dtype=None))
        object.__setattr__(self, "params", {k: read_only(v, dtype=None) for k, v in self.params.items()})

    def __getattr__(self, name: str):
        if name in FIELDS:
            return getattr(self.result, name)
        raise AttributeError(f"'DrawsResult' object has no attribute {name!r}")

    @property
    def num_draws(self) -> int:
        return int(self.result.mean.shape[0])

    @property
    def log_likelihood(self) -> np.ndarray:
        """log p(z | theta_s) for each draw, shape (S,)."""
        return self.result.log_pred.sum(axis=1)

    def draw_result(self, index: int) -> FilterResult:
        """The FilterResult of one draw."""
        return self.result.member(index)

    def weights(self, weights: str | np.ndarray | None = None) -> np.ndarray:
        """Mixture weights (S,): equal, by likelihood p(z | theta_s), or given."""
        if weights is None:
            return np.full(self.num_draws, 1.0 / self.num_draws)
        if isinstance(weights, str):
            if weights != "likelihood":
                raise InputError(f"weights: expected None, 'likelihood' or an array, got {weights!r}")
            if not np.any(np.isfinite(self.log_likelihood)):
                raise InputError("weights: every draw has log-likelihood -inf; there is nothing to weight by")
            return np.exp(self.log_likelihood - scipy.special.logsumexp(self.log_likelihood))
        values = as_float_array("weights", weights)
        if (
            values.shape != (self.num_draws,)
            or not np.all(np.isfinite(values))
            or np.any(values < 0)
            or not values.sum() > 0
        ):
            raise InputError(f"weights: expected {self.num_draws} finite non-negative weights with a positive sum")
        return values / values.sum()

    def mixture(self, weights: str | np.ndarray | None = None) -> FilterResult:
        """The Bayesian-model-average filter output over the draws (law of total covariance).

        Mean and covariance of the state, filtered and predicted, and of the predicted
        measurement (so NIS and innovation whiteness can be checked on the mixture), with the
        weights held fixed. Its ``log_pred`` is the model average's one-step predictive density,
        log sum_s w_s(t) p(z_t | z_<t, theta_s) with w_s(t) proportional to w_s p(z_<t | theta_s)
        (Bayes' rule, step by step), so its sum is log sum_s w_s p(z | theta_s), the marginal
        likelihood of the average.
        """
        w = self.weights(weights)

        def combine(means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            mean = np.einsum("s,st...->t...", w, means)
            spread = means - mean
            cov = np.einsum("s,st...->t...", w, covs) + np.einsum("s,sti,stj->tij", w, spread, spread)
            return mean, cov

        mean, cov = combine(self.mean, self.cov)
        predicted_mean, predicted_cov = combine(self.predicted_mean, self.predicted_cov)
        z = self.innovation[0] + self.predicted_z[0]  # the measurements (NaN where missing)
        zhat, innovation_cov = combine(self.predicted_z, self.innovation_cov)
        with np.errstate(divide="ignore"):
            log_w = np.log(w)[:, None]
        before = np.cumsum(self.log_pred, axis=1) - self.log_pred  # log p(z_<t | theta_s), (S, T)
        log_pred = scipy.special.logsumexp(log_w + before + self.log_pred, axis=0) - scipy.special.logsumexp(
            log_w + before, axis=0
        )
        return FilterResult(
            method=f"{self.method} mixture",
            mean=mean,
            cov=cov,
            predicted_mean=predicted_mean,
            predicted_cov=predicted_cov,
            innovation=z - zhat,
            innovation_cov=innovation_cov,
            log_pred=log_pred,
        )

    def to_dataset(self):
        """An xarray Dataset with dims (chain, draw, time, state[, state_bis], axis) for ArviZ."""
        import xarray as xr

        chains = np.unique(self.chain)
        draws = np.unique(self.draw)
        full = len(chains) * len(draws) == self.num_draws
        index = (np.searchsorted(chains, self.chain), np.searchsorted(draws, self.draw))

        def grid(values: np.ndarray) -> np.ndarray:
            if not full:
                return values[None]
            out = np.full((len(chains), len(draws), *values.shape[1:]), np.nan)
            out[index] = values
            return out

        chain_coord = chains if full else np.array([0])
        draw_coord = draws if full else np.arange(self.num_draws)
        variables = {
            "mean": (("chain", "draw", "time", "state"), grid(self.mean)),
            "cov": (("chain", "draw", "time", "state", "state_bis"), grid(self.cov)),
            "innovation": (("chain", "draw", "time", "axis"), grid(self.innovation)),
            "log_pred": (("chain", "draw", "time"), grid(self.log_pred)),
            "log_likelihood": (("chain", "draw"), grid(self.log_likelihood)),
        }
        variables.update({name: (("chain", "draw"), grid(values)) for name, values in self.params.items()})
        return xr.Dataset(variables, coords={"chain": chain_coord, "draw": draw_coord})


def _draws_from_params(params: object, fam: Family, num_draws: int | None, rng) -> tuple[dict, np.ndarray, np.ndarray]:
    """Parameter arrays (S,) plus chain and draw indices, from a DataTree or a dict."""
    if hasattr(params, "attrs") and params.attrs.get("gpnoise_method") == "population":
        from gpnoise.population import new_run

        params = new_run(params)  # a population fit: the noise of a new run
    if hasattr(params, "children") and "posterior" in params.children:
        posterior = params["posterior"]
        missing = [name for name in fam.param_names if name not in posterior.data_vars]
        if missing:
            raise InputError(f"params: the posterior has no {', '.join(missing)} (family {fam.name})")
        arrays = {name: np.asarray(posterior[name].values, dtype=float) for name in fam.param_names}
        chain, draw = np.meshgrid(posterior["chain"].values, posterior["draw"].values, indexing="ij")
        flat = {name: values.reshape(-1) for name, values in arrays.items()}
        chain, draw = chain.reshape(-1), draw.reshape(-1)
    elif isinstance(params, Mapping):
        missing = [name for name in fam.param_names if name not in params]
        if missing:
            raise InputError(f"params: family {fam.name} needs {', '.join(missing)}")
        unknown = sorted(str(name) for name in params if name not in fam.param_names)
        if unknown:
            raise InputError(f"params: family {fam.name} has no parameter {', '.join(unknown)} (it has "
                             f"{', '.join(fam.param_names)})")  # fmt: skip
        flat = {name: np.atleast_1d(np.asarray(params[name], dtype=float)).ravel() for name in fam.param_names}
        sizes = {values.size for values in flat.values()}
        if len(sizes) != 1:
            raise InputError(f"params: arrays must have equal lengths, got {sorted(sizes)}")
        size = sizes.pop()
        chain, draw = np.zeros(size, dtype=int), np.arange(size)
    else:
        raise InputError("params: expected a dict of equal-length arrays or a fit_posterior DataTree")
    for name, values in flat.items():
        if not np.all(np.isfinite(values) & (values > 0)):
            raise InputError(f"params: {name} must be positive and finite in every draw")
    if num_draws is not None:
        num_draws = check_integer("num_draws", num_draws)
        total = chain.size
        picks = np.sort(check_rng(rng, "random_seed").choice(total, size=min(num_draws, total), replace=False))
        flat = {name: values[picks] for name, values in flat.items()}
        chain, draw = chain[picks], draw[picks]
    return flat, chain, draw


def _draws_family(system: object, kernel: str | Family, params: object, dims: int | None) -> Family:
    """The family of the draws, with the motion model when they come from a measurement fit."""
    fitted = params.attrs.get("gpnoise_system") if hasattr(params, "attrs") else None
    named = system if isinstance(system, str) else None
    fam = family(kernel, dims=dims)
    motions = {name for name in (fitted, named, fam.system) if name is not None}
    if len(motions) > 1:
        raise InputError(f"system: the draws' motion models disagree ({', '.join(sorted(motions))})")
    if not motions:
        posterior = params["posterior"] if hasattr(params, "children") and "posterior" in params.children else params
        carried = [name for _, name in MOTIONS.values() if isinstance(posterior, Mapping) and name in posterior]
        if carried:  # dropping them would filter with a motion model the draws never had
            raise InputError(
                f"params: the draws carry {carried[0]}, a motion model's intensity; pass the motion's name as system "
                f"({', '.join(MOTIONS)}) so each draw's motion is rebuilt"
            )
        if system is None:
            raise InputError("system: give a LinearGaussian or ContinuousLinear (the draws carry no motion model)")
        return fam
    if not (system is None or isinstance(system, str)):
        raise InputError(
            f"system: the draws come from a fit of measurements with a {motions.pop()} motion, whose intensity is "
            "drawn too; pass system=None (or its name) so each draw's motion is rebuilt, not a fixed system"
        )
    return family(fam, motions.pop())


def _chunk_size(num_steps: int, size: int, m: int) -> int:
    per_draw = 8 * num_steps * (3 * size * size + 2 * m * m + 2 * size)
    return max(1, int(CHUNK_BYTES // max(per_draw, 1)))


def filter_draws(
    system: LinearGaussian | ContinuousLinear | NonlinearSystem | str | None,
    z: object,
    t: object = None,
    kernel: str | Family = "matern32",
    params: object = None,
    method: str = "augmented",
    window: int | None = None,
    num_draws: int | None = None,
    random_seed: int | None = None,
    chunk_size: int | None = None,
) -> DrawsResult:
    """Run a filter once per noise-parameter draw, vectorised over the draws.

    Parameters
    ----------
    system : LinearGaussian, ContinuousLinear, NonlinearSystem, str or None
        The system (a NonlinearSystem with ``method="ekf"`` or ``"ukf"``); or, for draws of a measurement fit
        (``fit_posterior(z, t, kernel, system="constant_velocity")``), the motion's name or None (read from the
        DataTree): each
        draw's motion intensity (``accel_var`` ...) then scales that fit's own motion model
        (:func:`gpnoise.fit.likelihood.measurement_system`), so the noise and the process
        parameters are propagated together and each draw's ``log_likelihood`` is the fit's
    z : (T, m) or (T,) measurements, NaN for missing;  t : (T,) times
    kernel : family name of the noise model (the same kernel on every axis)
    params : dict of equal-length arrays ({"variance": (S,), "lengthscale": (S,), ...}),
        or the DataTree from :func:`gpnoise.fit_posterior` (all chains and draws), or from
        :func:`gpnoise.fit_population` (its predictive for a new run)
    method : "augmented" (exact; the state-space families), "ar" (needs window), "paper" / "paper_conditioned"
        (window or None for full history), "kalman" (white noise, R = k(0)); "ekf", "ukf" for a NonlinearSystem
        (each draw's log-likelihood is then that filter's Gaussian approximation)
    num_draws : thin to this many draws, chosen at random (``random_seed``) without replacement
    chunk_size : draws per batch; by default chosen so a batch's working memory stays below
        CHUNK_BYTES (256 MiB); the returned arrays hold all S x T results regardless

    Returns
    -------
    DrawsResult
        One filter output per draw; ``.mixture()`` for the model average.

    Notes
    -----
    "augmented", "ar" and "kalman" run the one compiled Kalman core, draws in parallel
    threads; "paper" runs its batched NumPy recursion over all draws of a chunk at once; "ekf" and "ukf" run
    the nonlinear filter once per draw (its f and h are Python functions).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32
    >>> t = np.arange(100) * 0.1
    >>> system = gpnoise.random_walk(position_var=0.01)
    >>> run = gpnoise.simulate.trajectory(system, t, Matern32(0.1, 0.5), rng=5)
    >>> params = {"variance": np.array([0.08, 0.1, 0.12]), "lengthscale": np.array([0.4, 0.5, 0.6])}  # 3 draws
    >>> draws = gpnoise.filter_draws(system, run.z, t, "matern32", params)
    >>> draws.mean.shape  # (S, T, n): one filter per draw
    (3, 100, 1)
    >>> draws.mixture().mean.shape  # the model average over the draws
    (100, 1)
    """
    check_choice("method", method, DRAW_METHODS + NONLINEAR_METHODS)
    if isinstance(system, NonlinearSystem) or method in NONLINEAR_METHODS:
        return _nonlinear_draws(system, z, t, kernel, params, method, window, num_draws, random_seed)
    chunk_size = None if chunk_size is None else check_integer("chunk_size", chunk_size)
    check_rng(random_seed, "random_seed")
    if params is None:
        raise InputError("params: give a dict of draws or a fit_posterior DataTree")
    try:  # the scaled model's axes, read before z is checked (a ragged z is refused by that check)
        dims = np.shape(z)[1] if np.ndim(z) == 2 else 1
    except ValueError:
        dims = None
    fam = _draws_family(system, kernel, params, dims)
    if fam.system is None:
        system = check_system(system)
        z = check_measurements(z, system.measurement_dim)
    else:
        z = check_measurements(z)
    num_steps, m = z.shape
    times = check_times(t, num_steps)
    window = check_window(method, window, where="filter_draws")
    flat, chain, draw = _draws_from_params(params, fam, num_draws, random_seed)
    scale = None
    if fam.system is not None:
        if method.startswith("paper"):
            raise InputError(f"method: {method} does not propagate motion draws; use 'augmented', 'ar' or 'kalman'")
        system, scale = measurement_system(fam, times, z), flat[fam.param_names[-1]]
    if fam.coregional and method != "augmented":  # the others' per-axis noise would drop the cross-axis terms
        raise InputError(f"method: coregionalised noise propagates through 'augmented', not {method!r}")
    if method == "augmented" and not fam.is_state_space:
        raise InputError(f"kernel: {fam.name} has no exact state-space form; use method='ar' or 'paper'")
    size = chain.size
    state = system.state_dim + fam.state_dim * m
    step = chunk_size or _chunk_size(num_steps, max(state, system.state_dim + (window or 1) * m), m)
    chunks = [{name: values[start : start + step] for name, values in flat.items()} for start in range(0, size, step)]
    pieces = [
        _run_chunk(system, z, times, fam, chunk, method, window, None if scale is None else chunk[fam.param_names[-1]])
        for chunk in chunks
    ]
    # One chunk (the usual case) is taken as it is: concatenating would copy every (S, T, n, n) array.
    join = (lambda arrays: arrays[0]) if len(pieces) == 1 else np.concatenate
    result = FilterResult(method, *(join([getattr(p.result, f) for p in pieces]) for f in FIELDS))
    finite = [np.isfinite(getattr(result, name)).reshape(size, -1).all(axis=1) for name in ("mean", "cov", "log_pred")]
    bad = np.flatnonzero(~np.logical_and.reduce(finite))
    if bad.size:  # every draw's answer is finite, or the call names the first that is not
        try:
            check_finite(result.member(int(bad[0])), z, times)
        except InputError as error:
            raise InputError(f"draw {int(bad[0])}: {error}") from None
    predicted_z = join([piece.predicted_z for piece in pieces])
    return DrawsResult(method, fam.name, flat, chain, draw, result, predicted_z)


def _nonlinear_draws(system, z, t, kernel, params, method, window, num_draws, random_seed) -> DrawsResult:
    """filter_draws for a NonlinearSystem: the EKF or UKF once per draw, each with that draw's noise kernels."""
    check_nonlinear_call(system, method, window, "propagates draws")
    check_rng(random_seed, "random_seed")
    if params is None:
        raise InputError("params: give a dict of draws or a fit_posterior DataTree")
    z = check_measurements(z)
    times = check_times(t, z.shape[0])
    fam = family(kernel, dims=z.shape[1])
    problem = nonlinear_noise(system, method, fam, z, times)  # the fits' checks of the family and of h
    flat, chain, draw = _draws_from_params(params, fam, num_draws, random_seed)
    runs = []
    for s in range(chain.size):
        kernels = problem.kernels(np.array([flat[name][s] for name in fam.param_names]))
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # check_finite names the cause
                result, zhat = nonlinear_run(system, z, times, kernels, method)
            runs.append((check_finite(result, z, times), zhat))
        except InputError as error:
            raise InputError(f"draw {s}: {error}") from None
    result = FilterResult(method, *(np.stack([getattr(run, name) for run, _ in runs]) for name in FIELDS))
    return DrawsResult(method, fam.name, flat, chain, draw, result, np.stack([zhat for _, zhat in runs]))


def _run_chunk(system, z, times, fam: Family, chunk: dict, method: str, window, scale=None) -> Moments:
    m = z.shape[1]
    size = chunk[fam.param_names[0]].size
    if method in ("paper", "paper_conditioned"):
        sign = 1 if method == "paper" else -1
        return paper_batch(system, z, times, lambda lags, axis: fam.covariance(chunk, lags, axis), window, size, sign)
    classes = step_classes(system, times)
    if fam.coregional:  # one joint block over the axes per draw
        gaps = np.ascontiguousarray(classes.gaps, dtype=float)
        joint = [arrays_block(icm_model(fam.codes, fam.nugget, np.array([chunk[name][s] for name in fam.noise_names]),
                                        m, gaps, False)) for s in range(size)]  # fmt: skip
        block = NoiseBlock(*(np.concatenate([getattr(b, name) for b in joint]) for name in NoiseBlock._fields[:3]),
                           joint[0].observation, np.concatenate([b.white_variance for b in joint]))  # fmt: skip
        moments = kalman(assemble(system, classes, [block], scale), z[None], keep=system.state_dim, parallel=True)
        if np.any(moments.failed):
            raise InputError("params: for some draws the innovation covariance became singular")
        return moments
    unscaled = dataclasses.replace(fam, axes=0)  # each axis' noise under the unscaled family's names
    blocks = []
    lags = regular_spacing(times) * np.arange(min(window - 1, times.size - 1) + 1) if method == "ar" else np.zeros(1)
    for axis in range(m if fam.scaled else 1):
        params = fam.axis_params(chunk, axis)

        def parts(params=params):
            white = params["white_variance"] if fam.nugget else np.zeros(size)
            if fam.base is None:
                return unscaled.covariance(params, np.zeros(1))[:, 0], white, None

            def colored(lags):  # the autocovariance without the white part at lag 0
                autocov = unscaled.covariance(params, lags)
                autocov[:, 0] -= white
                return autocov

            return unscaled.covariance(params, np.zeros(1))[:, 0], white, colored

        blocks.append(method_block(method, classes, lags, lambda params=params: family_noise(unscaled, params, classes),
                                   parts))  # fmt: skip
    blocks = blocks if fam.scaled else blocks * m
    moments = kalman(assemble(system, classes, blocks, scale), z[None], keep=system.state_dim, parallel=True)
    if np.any(moments.failed):
        raise InputError("params: for some draws the innovation covariance became singular (no white variance left)")
    return moments
