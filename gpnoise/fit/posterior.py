"""Full posteriors over kernel hyperparameters with PyMC (beyond the paper's ML-II).

The likelihood enters PyMC through :func:`gpnoise.pymc.noise_loglike`, the public building
block: one PyTensor Op evaluated by the O(T) compiled filter with forward sensitivities.

The returned DataTree holds ``posterior``, ``sample_stats``, ``observed_data`` and a
``log_likelihood`` group whose variable ``v`` (dims chain, draw, time, axis) holds the
one-step predictive densities log p(v_t | v_<t, theta): they sum to the joint
log-likelihood, and are what ``arviz.loo`` / ``arviz.compare`` read (for a time series
that is a leave-future-out flavoured score: see :mod:`gpnoise.comparison`).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Mapping
from contextlib import nullcontext

import numpy as np
import pymc as pm
import pytensor.tensor as pt
import xarray as xr

from gpnoise._arrays import median_gap
from gpnoise.budget import check_draws
from gpnoise.errors import ConvergenceWarning, InputError, SamplerFallbackWarning, shown
from gpnoise.families.registry import (
    CPC_ROOT,
    LATENT_ROOT,
    Family,
    axis_of,
    family,
    periodic_gamma_limit,
    root_name,
    upper_limits,
)
from gpnoise.filters.nonlinear import NonlinearSystem
from gpnoise.fit.convergence import converged, convergence, next_run, unconverged
from gpnoise.fit.likelihood import (
    MOTION_PRIOR_VAR,
    check_series,
    coregional_inputs,
    family_log_likelihood,
    family_pointwise,
    icm_pointwise,
    scaling_for,
    series_inputs,
)
from gpnoise.fit.nonlinear import NonlinearNoise, nonlinear_noise
from gpnoise.fit.optimise import one_blas_thread
from gpnoise.fit.trees import map_chain_groups
from gpnoise.pymc import FamilyLogLikelihood, NonlinearLogLikelihood, noise_loglike

__all__ = ["FamilyLogLikelihood", "build_model", "calibration_priors", "default_priors", "fit_posterior",
           "log_normal_moments", "pool_chains", "prior_settings", "sample_nuts"]  # fmt: skip

PriorFactory = Callable[[str], object]


def prior_settings(fam: Family, values: np.ndarray, times: np.ndarray) -> dict[str, tuple[float, float]]:
    """(mu, sigma) of the default LogNormal prior of each parameter (see :func:`default_priors`)."""
    variance = float(np.nanvar(values)) or 1.0
    motion = {}
    if fam.system:  # measurements: the noise's scale from first differences, the motion's from k-th ones
        from gpnoise.fit.ml2 import motion_guesses

        variance, q = motion_guesses(fam, values, times)
        motion = {fam.param_names[-1]: (math.log(q), 3.0)}
    span = float(times[-1] - times[0]) or 1.0
    gap = median_gap(times)
    log_ratio = max(math.log(span / gap), 1.0)
    settings = {
        "variance": (math.log(variance), 2.0),
        "lengthscale": (0.5 * (math.log(gap) + math.log(span)), log_ratio / 4.0),
        "white_variance": (math.log(0.01 * variance), 3.0),
        "alpha": (0.0, 1.0),
        "gamma": (0.0, 1.0),
        "cpc_odds": (0.0, 1.0),
        "period": (0.5 * (math.log(gap) + math.log(span)), log_ratio / 4.0),
        "w0": (math.log(2.0 * math.pi) - 0.5 * (math.log(gap) + math.log(span)), log_ratio / 4.0),
        "Q": (0.0, 1.5),
        **motion,
    }
    if not fam.scaled:
        return {name: settings[name] for name in fam.param_names}
    from gpnoise.fit.ml2 import axis_ratios

    logs = np.log(axis_ratios(fam, values))  # each axis' variances centred on its own scale
    out = {}
    for name in fam.param_names:
        mu, sigma = settings[root_name(name)]
        axis = axis_of(name)
        out[name] = (mu + (logs[axis] if axis is not None else 0.0), sigma)
    return out


def default_priors(fam: Family, values: np.ndarray, times: np.ndarray) -> dict[str, PriorFactory]:
    """Weakly informative priors on the data's own scales (each a LogNormal).

    - variance: median the sample variance of v, sigma 2 (95% within a factor ~50).
    - lengthscale (units of t): median sqrt(gap x span), sigma log(span / gap) / 4, so
      95% of the mass lies between the median sample gap and the data span (the median, so that
      one near-duplicate timestamp cannot pull the prior to tiny lengthscales): shorter is
      indistinguishable from white noise, longer is drift.
    - white_variance: median 1% of the sample variance, sigma 3.
    - cpc_odds_i_j (coregionalised): an LKJ(2) prior on the correlation matrix (:func:`lkj_priors`);
      MAP and Laplace use LogNormal(0, 1) on the odds (a normal prior on 2 atanh of each partial correlation).
    - alpha (rational quadratic): median 1, sigma 1; gamma (periodic, exp(-gamma sin^2)): median 1
      (MacKay lengthscale 1.4), sigma 1, truncated at :func:`gpnoise.families.periodic_gamma_limit`
      (5.44: beyond it the family's 7 resonators leave their 1e-4 error budget, and the likelihood is -inf).
    - period (Matern x cosine): as the lengthscale; w0 (SHO) as 2 pi / period; Q (SHO): median 1,
      sigma 1.5 (95% between 0.05, heavily damped, and 19, ringing).
    - From measurements (a family with a system): "the sample variance" is half the variance of
      first differences, and the motion's q has median var(k-th differences) / gap^(2k - 1), sigma 3.
    """
    priors = {
        name: (lambda label, mu=mu, sigma=sigma: pm.LogNormal(label, mu=mu, sigma=sigma))
        for name, (mu, sigma) in prior_settings(fam, values, times).items()
    }
    for name, limit in upper_limits(fam).items():  # a periodic gamma: no mass where the O(T) form fails
        priors[name] = _truncated_log_normal(*prior_settings(fam, values, times)[name], limit)
    if fam.coregional:
        for latent in range(len(fam.latents)) if fam.latents else (None,):
            priors.update(lkj_priors(fam.axes, prefix="" if latent is None else f"{LATENT_ROOT}{latent}_"))
    return priors


#: The LKJ prior's shape on the coregionalised model's correlation matrix (2: mildly towards independence).
LKJ_ETA = 2.0
#: The suffix of each partial correlation's free Beta variable ("cpc_odds_1_0" is a function of "cpc_odds_1_0_beta").
LKJ_BETA_SUFFIX = "_beta"


def lkj_priors(m: int, eta: float = LKJ_ETA, prefix: str = "") -> dict[str, PriorFactory]:
    """An LKJ(eta) prior on the correlation matrix, through its canonical partial correlations: z_ij
    (level j + 1 of the vine) has (z + 1) / 2 ~ Beta(b, b) with b = eta + (m - 2 - j) / 2, independent
    (Lewandowski, Kurowicka & Joe 2009, sec. 3.2), so the odds x = (1 + z) / (1 - z) = u / (1 - u), u ~ Beta.
    ``prefix`` names an LMC latent's parameters ("k1_"): each latent's B_q gets its own LKJ prior."""
    out = {}
    for i in range(1, m):
        for j in range(i):
            shape = eta + (m - 2 - j) / 2.0

            def factory(label, shape=shape):
                u = pm.Beta(f"{label}{LKJ_BETA_SUFFIX}", alpha=shape, beta=shape)
                return pm.Deterministic(label, u / (1.0 - u))

            out[f"{prefix}{CPC_ROOT}_{i}_{j}"] = factory
    return out


def calibration_priors(tree, names: tuple[str, ...] | None = None, widen: float = 1.0) -> dict[str, PriorFactory]:
    """Priors fitted to an earlier posterior: "calibrate once (with ground truth), deploy anywhere".

    Each parameter of ``tree``'s posterior (or those in ``names``) gets LogNormal(mu, widen x sigma)
    with mu and sigma the mean and standard deviation of its log draws (log-normal by moments,
    :func:`log_normal_moments`); a periodic gamma's is truncated as its default prior is.
    ``widen`` > 1 allows for the field differing from the calibration run.
    """
    out: dict[str, PriorFactory] = {}
    for name, (mu, sigma) in log_normal_moments(tree, names, widen).items():
        if root_name(name) == "gamma":  # a periodic gamma, truncated where the family's form holds
            out[name] = _truncated_log_normal(mu, sigma, periodic_gamma_limit())
        else:
            out[name] = lambda label, mu=mu, sigma=sigma: pm.LogNormal(label, mu=mu, sigma=sigma)
    return out


def log_normal_moments(tree, names: tuple[str, ...] | None = None, widen: float = 1.0) -> dict[str, tuple]:
    """(mu, widen x sigma) of the log draws of each parameter of ``tree``'s posterior (or of those in ``names``
    that it has): the calibration priors' moments, for :func:`calibration_priors` and ``gpnoise.fit_fused``."""
    if not (hasattr(tree, "children") and "posterior" in tree.children):
        raise InputError("priors: expected a dict of prior factories or a DataTree with a posterior group")
    if not (isinstance(widen, (int, float)) and 0 < widen < math.inf):
        raise InputError(f"widen: expected a positive number, got {widen!r}")
    posterior = tree["posterior"]
    chosen = list(names) if names is not None else [str(name) for name in posterior.data_vars]
    out = {}
    for name in chosen:
        if name not in posterior.data_vars:
            continue
        draws = np.asarray(posterior[name].values, dtype=float).ravel()
        if draws.size < 2 or not np.all(np.isfinite(draws) & (draws > 0)):
            raise InputError(f"priors: the calibration posterior's {name} needs at least 2 positive, finite draws")
        logs = np.log(draws)
        out[name] = (float(logs.mean()), max(float(logs.std()), 1e-6) * float(widen))
    return out


def _truncated_log_normal(mu: float, sigma: float, limit: float) -> PriorFactory:
    """LogNormal(mu, sigma) truncated above at ``limit`` (PyMC samples it through an interval transform)."""
    return lambda label: pm.Truncated(label, pm.LogNormal.dist(mu=mu, sigma=sigma), lower=0.0, upper=limit)


def build_model(
    v: object,
    t: object = None,
    kernel: str | Family = "matern32",
    priors: Mapping[str, PriorFactory] | None = None,
    system: str | NonlinearSystem | None = None,
    axes: str | None = None,
    method: str | None = None,
):
    """The PyMC model of a noise series under a kernel family (shared across axes).

    Parameters
    ----------
    v : (T, m) noise series; t : (T,) times; kernel : family name
    system, axes, method : as :func:`fit_posterior` (a NonlinearSystem's model uses the filter's approximate
        likelihood, :class:`gpnoise.pymc.NonlinearLogLikelihood`)
    priors : mapping from parameter name to a function ``name -> PyMC random variable``,
        overriding :func:`default_priors` for those parameters; or the DataTree of an earlier fit,
        whose posterior gives the shared parameters their priors (:func:`calibration_priors`)

    Returns
    -------
    pymc.Model with one free variable per hyperparameter and a Potential "loglik".
    """
    values, times = check_series(v, t, system)
    problem = nonlinear_problem(values, times, kernel, system, axes, method)
    fam = family(kernel, system, axes, dims=values.shape[1]) if problem is None else problem.fam
    # a nonlinear sensor's z holds h(x) as well as the noise: its priors are centred on the first differences
    chosen = default_priors(fam, values if problem is None else np.diff(values, axis=0) / math.sqrt(2.0),
                            times if problem is None else times[1:])  # fmt: skip
    if priors is not None and hasattr(priors, "children"):  # a DataTree (itself a Mapping of groups)
        priors = calibration_priors(priors, fam.param_names)
        if not priors:  # a tree of another model: it would calibrate nothing
            raise InputError(f"priors: the calibration posterior has none of {fam.label}'s parameters "
                             f"({', '.join(fam.param_names)})")  # fmt: skip
    if priors is not None and not isinstance(priors, Mapping):
        raise InputError("priors: expected a dict from parameter name to a function name -> PyMC variable, or the "
                         f"DataTree of an earlier fit, got {type(priors).__name__}")  # fmt: skip
    for name, factory in (priors or {}).items():
        if name not in fam.param_names:
            raise InputError(f"priors: {fam.label} has no parameter {name!r} (it has {', '.join(fam.param_names)})")
        if not callable(factory):
            raise InputError(f"priors: {name} must be a function name -> PyMC variable (e.g. lambda name: "
                             f"pm.LogNormal(name, 0, 1)), got {type(factory).__name__} {factory!r}")  # fmt: skip
        chosen[name] = factory
    coords = {"time": times, "axis": np.arange(values.shape[1])}
    with pm.Model(coords=coords) as model:
        params = {name: chosen[name](name) for name in fam.param_names}
        if problem is None:
            noise_loglike("loglik", values, times, fam, **params)
        else:
            stacked = pt.stack([pt.cast(pt.as_tensor_variable(params[key]), "float64").reshape(())
                                for key in fam.param_names])  # fmt: skip
            pm.Potential("loglik", NonlinearLogLikelihood(problem)(stacked)[0])
    return model


def nonlinear_problem(values: np.ndarray, times: np.ndarray, kernel, system, axes, method) -> NonlinearNoise | None:
    """The checked NonlinearNoise of a NonlinearSystem's fit, or None for every other fit (which takes no
    ``method``)."""
    if not isinstance(system, NonlinearSystem):
        if method is not None:
            raise InputError(f"method: only a gpnoise.NonlinearSystem's fit takes a filter ('ekf', 'iekf' or "
                             f"'ukf'), got {method!r}")  # fmt: skip
        return None
    if axes is not None:
        raise InputError("axes: a NonlinearSystem's fit shares the parameters over the axes")
    return nonlinear_noise(system, method, family(kernel, dims=values.shape[1]), values, times)


def pointwise_log_likelihood(fam: Family | str, draws: Mapping[str, np.ndarray], times, values) -> np.ndarray:
    """log p(v_t | v_<t, theta) for each draw: shape (*draw_shape, T, m)."""
    fam = family(fam, dims=np.shape(values)[1])
    stacked = np.stack([np.asarray(draws[name], dtype=float) for name in fam.param_names], axis=-1)
    flat = np.ascontiguousarray(stacked.reshape(-1, len(fam.param_names)))
    if fam.coregional:  # the sequential conditionals of the joint model, each draw one compiled call
        scaling = scaling_for(fam, times, values)
        flat = np.ascontiguousarray(flat / scaling.factors(fam))
        gaps, gap, z = coregional_inputs(scaling.times, scaling.values)
        out = icm_pointwise(fam.codes, fam.nugget, flat, fam.axes, gaps, gap, z)
        out = np.where(scaling.observed, out - math.log(scaling.value_scale), 0.0)
    elif fam.is_state_space:  # each draw one compiled call, in the series' own units
        scaling = scaling_for(fam, times, values)
        inputs = series_inputs(scaling.times, scaling.values)
        flat = np.ascontiguousarray(flat / scaling.factors(fam))
        out = family_pointwise(fam.code, fam.nugget, flat, fam.axis_index(), *inputs, fam.motion, MOTION_PRIOR_VAR)
        out = np.swapaxes(out, 1, 2)
        out = np.where(scaling.observed, out - math.log(scaling.value_scale), 0.0)
    else:
        out = np.stack([family_log_likelihood(fam, params, times, values, with_grad=False)[2] for params in flat])
    return out.reshape(*stacked.shape[:-1], *values.shape)


def fit_posterior(
    v: object,
    t: object = None,
    kernel: str | Family = "matern32",
    draws: int = 1000,
    tune: int = 1000,
    chains: int = 4,
    random_seed: int | None = None,
    priors: Mapping[str, PriorFactory] | None = None,
    sampler: str = "pymc",
    progressbar: bool = False,
    cores: int | None = None,
    system: str | NonlinearSystem | None = None,
    axes: str | None = None,
    adaptation: str = "low_rank",
    retries: int = 0,
    max_draws: int = 2000,
    report: Callable[[str], None] | None = None,
    method: str | None = None,
):
    """Sample the posterior over a kernel family's hyperparameters with NUTS.

    Parameters
    ----------
    v : array_like, shape (T, m) or (T,)
        Noise series, NaN for missing; axes share the hyperparameters.
    t : array_like, shape (T,), optional
    kernel : family name ("matern32", "matern32+white", "exponential", "rbf", ...)
    draws, tune, chains : NUTS settings
    random_seed : int, optional
    priors : overrides of :func:`default_priors`, by parameter name, or the DataTree of an earlier
        fit (a calibration run with ground truth): see :func:`calibration_priors`
    sampler : "pymc" (PyMC's NUTS) or "nutpie" (the ``nutpie`` extra: compiled NUTS with a low-rank
        mass matrix, which follows these posteriors' correlations; about half the leapfrog steps and
        half the wall time on fr1_xyz measurements, benchmarks/field_nuts_fr1.py; where nuts-rs aborts
        the low-rank run, as it does for matern32 on the fr1_xyz error with 4 chains, the fit is sampled
        again with the diagonal adaptation and a SamplerFallbackWarning says so)
    adaptation : nutpie's mass matrix, "low_rank" (default) or "diag" (nutpie's own default; both are
        timed in benchmarks/fit_speed.py); ignored by PyMC's sampler, whose mass matrix is diagonal
    progressbar : show the sampler's progress
    cores : parallel chains (default min(chains, CPU count))
    system : "random_walk", "constant_velocity" or "constant_acceleration": v are measurements of
        that motion model, and the posterior is over the noise's and the motion's parameters
        together (see :func:`gpnoise.fit_ml2`); or a :class:`gpnoise.NonlinearSystem` with ``method`` "ekf" or
        "ukf": v are its measurements z, and the likelihood is that filter's approximation with a
        central-difference gradient (2 P + 1 filter runs per NUTS gradient: slow; the tree's attribute
        ``gpnoise_likelihood`` names the approximation, and its log_likelihood group holds one joint term per
        time, dims chain, draw, time)
    axes : "shared" (default) or "scaled": one variance and white variance per axis, shape
        parameters shared (see :func:`gpnoise.fit_ml2`); their priors centre on each axis' scale
    retries : while the posterior has not converged (every r_hat < 1.01 and bulk ESS >= 400,
        :mod:`gpnoise.fit.convergence`), sample again up to this many times, with seeds ``random_seed`` + 1,
        + 2, ...: longer when the chains have too few effective draws each (sized from the ESS per chain, at
        most ``max_draws``), which replaces the posterior, or with ``chains`` more chains of the same length,
        pooled with it (:func:`pool_chains`), when only r_hat failed (:func:`gpnoise.fit.convergence.next_run`).
        The result is returned converged or not; when not, a ConvergenceWarning says why in one line
        (:func:`gpnoise.fit.convergence.unconverged`: the worst r_hat and least bulk ESS, and whether the
        chains sit in separate modes, for :func:`gpnoise.stack_chains`).
    report : called with one line for each retry (why, and how it samples again)
    method : "ekf" or "ukf", only with a NonlinearSystem

    Returns
    -------
    xarray.DataTree
        Groups posterior (one variable per hyperparameter), sample_stats, observed_data
        (v with dims time, axis) and log_likelihood (v: chain, draw, time, axis). When v has
        missing entries both use one ``obs`` dimension over the observed cells instead, with
        ``time`` and ``axis`` as coordinates (a missing cell has no likelihood term).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(500.0)
    >>> v = gpnoise.simulate.noise(Exponential(1.0, 3.0), t, rng=3)
    >>> tree = gpnoise.fit_posterior(v, t, "exponential", draws=300, tune=300, chains=4, random_seed=0,
    ...                              sampler="nutpie")  # converged: no ConvergenceWarning
    >>> dict(tree["posterior"].sizes), sorted(tree["posterior"].data_vars)
    ({'chain': 4, 'draw': 300}, ['lengthscale', 'variance'])
    >>> tree["log_likelihood"]["v"].shape  # (chain, draw, T, m): pointwise, for ArviZ's PSIS-LOO
    (4, 300, 500, 1)
    """
    if sampler not in ("pymc", "nutpie"):
        raise InputError(f"sampler: expected 'pymc' or 'nutpie', got {sampler!r}")
    if adaptation not in ("low_rank", "diag"):
        raise InputError(f"adaptation: expected 'low_rank' or 'diag', got {shown(adaptation)}")
    for name, value, least in (("retries", retries, 0), ("max_draws", max_draws, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise InputError(f"{name}: expected an integer >= {least}, got {shown(value)}")
    values, times = check_series(v, t, system)
    problem = nonlinear_problem(values, times, kernel, system, axes, method)
    fam = family(kernel, system, axes, dims=values.shape[1]) if problem is None else problem.fam
    # the most a run and its retries may keep: every retry pooled, or one retry at max_draws
    longest = max(draws * (retries + 1), max_draws if retries else draws)
    check_draws("the NUTS posterior", chains, longest, len(fam.param_names), values.size)
    model = build_model(values, times, fam, priors) if problem is None else \
        build_model(values, times, fam, priors, system, method=method)  # fmt: skip
    # one compilation for every run (nutpie's takes about 3-5 s a model here, a retry's sampling often less)
    compiled = compile_nutpie(model) if sampler == "nutpie" else None
    runs = [_sample_once(model, compiled, fam, values, times, draws, tune, chains, random_seed, sampler, adaptation,
                         progressbar, cores, problem)]  # fmt: skip
    for attempt in range(1, retries + 1):
        tree = pool_chains(runs)
        if converged(tree) or (length := next_run(tree, chains, max_draws)) is None:
            break
        r_hat, ess = convergence(tree)
        same = length == tree["posterior"].sizes["draw"]
        if report is not None:
            report(f"NUTS {fam.label} has not converged (r_hat {r_hat:.4f}, bulk ESS {ess:.0f}): "
                   + (f"{chains} more chains" if same else f"again at {tune} + {length} draws"))  # fmt: skip
        seed = None if random_seed is None else random_seed + attempt
        run = _sample_once(model, compiled, fam, values, times, length, tune, chains, seed, sampler, adaptation,
                           progressbar, cores, problem)  # fmt: skip
        runs = [*runs, run] if same else [run]
    tree = runs[0] if len(runs) == 1 else pool_chains(runs)
    if (why := unconverged(tree, fam.label)) is not None:
        warnings.warn(why, ConvergenceWarning, stacklevel=2)
    # the pointwise likelihood once, of the draws kept (not of a shorter run that a longer one replaced)
    posterior = tree["posterior"].to_dataset()
    samples = {name: posterior[name].values for name in fam.param_names}
    chain_coords = {"chain": posterior["chain"].values, "draw": posterior["draw"].values}
    tree["log_likelihood"], tree["observed_data"] = _likelihood_groups(fam, samples, chain_coords, times, values,
                                                                       problem)  # fmt: skip
    return tree


def compile_nutpie(model):
    """``model`` compiled for nutpie (as ``pymc.sample(nuts_sampler="nutpie")`` compiles it on each call),
    to be sampled any number of times by :func:`sample_nuts`."""
    import nutpie

    return nutpie.compile_pymc_model(model, backend="numba")


def _sample_once(model, compiled, fam: Family, values, times, draws, tune, chains, random_seed, sampler, adaptation,
                 progressbar, cores, problem=None):  # fmt: skip
    """One NUTS run of ``model`` (``compiled`` for nutpie, or None), with the family's attributes and the
    observed values (the likelihood groups are added once, to the posterior :func:`fit_posterior` keeps)."""
    # nutpie's low-rank mass matrix follows the strong correlations of these posteriors (log variance
    # against log lengthscale, noise against motion): about half the leapfrog steps of a diagonal one.
    # Its larger steps diverge more often at the edge of a barely determined white variance (118 of
    # 4000 draws on fr1_xyz measurements at 0.8, 20 at 0.9), hence the higher acceptance target.
    options = {"nuts": {"adaptation": adaptation, "target_accept": 0.9}} if sampler == "nutpie" else {}
    tree = sample_nuts(model, draws, tune, chains, random_seed, progressbar, cores, nuts_sampler=sampler,
                       compiled=compiled, **options)  # fmt: skip
    tree["observed_data"] = _observed_group(times, values)
    tree.attrs["gpnoise_family"] = fam.name
    tree.attrs["gpnoise_method"] = "nuts"
    if fam.system:
        tree.attrs["gpnoise_system"] = fam.system
    if problem is not None:
        tree.attrs["gpnoise_likelihood"] = problem.label
    return tree


def pool_chains(trees) -> xr.DataTree:
    """One posterior from independent NUTS runs of one model on the same data: their chains side by side.

    After warm-up every chain of every run samples the same posterior, whatever its run's adapted step
    size and mass matrix, so the runs together are one larger set of chains: r_hat compares all of them
    and the bulk ESS adds up. A run whose chains were long enough but whose r_hat is still high can so be
    given more chains, keeping its draws (:func:`fit_posterior`'s ``retries``).

    Parameters
    ----------
    trees : sequence of DataTrees from :func:`fit_posterior` with the same family, number of draws and
        observed data

    Returns
    -------
    xarray.DataTree
        Every group with a ``chain`` dimension concatenated along it (chains renumbered 0..C-1, C the
        runs' chains together), the other groups and the attributes from the first run, and the attribute
        ``gpnoise_pooled_runs`` (how many runs).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(200.0)
    >>> v = gpnoise.simulate.noise(Exponential(1.0, 5.0), t, rng=3)
    >>> runs = [gpnoise.fit_laplace(v, t, "exponential", draws=50, chains=2, random_seed=seed) for seed in (0, 1)]
    >>> dict(gpnoise.pool_chains(runs)["posterior"].sizes)  # the chains of both, renumbered
    {'chain': 4, 'draw': 50}
    """
    trees = list(trees)
    if not trees:
        raise InputError("pool_chains: expected at least one posterior, got none")
    first = trees[0]
    for index, tree in enumerate(trees[1:], start=1):
        if tree.attrs.get("gpnoise_family") != first.attrs.get("gpnoise_family"):
            raise InputError(f"pool_chains: posterior {index} is of {tree.attrs.get('gpnoise_family')!r}, "
                             f"the first of {first.attrs.get('gpnoise_family')!r}")  # fmt: skip
        draws, first_draws = tree["posterior"].sizes["draw"], first["posterior"].sizes["draw"]
        if draws != first_draws:
            raise InputError(f"pool_chains: posterior {index} has {draws} draws a chain, the first {first_draws} "
                             "(pooled chains share a length)")  # fmt: skip
        if not tree["observed_data"].to_dataset().equals(first["observed_data"].to_dataset()):
            raise InputError(f"pool_chains: posterior {index} was fitted to other data than the first")

    def side_by_side(name: str, data: xr.Dataset) -> xr.Dataset:
        data = xr.concat([tree[name].to_dataset() for tree in trees], dim="chain", join="outer",
                         combine_attrs="override")  # fmt: skip
        return data.assign_coords(chain=np.arange(data.sizes["chain"]))

    return map_chain_groups(first, side_by_side, gpnoise_pooled_runs=len(trees))


def sample_nuts(model, draws: int, tune: int, chains: int, random_seed=None, progressbar: bool = False,
                cores: int | None = None, compiled=None, **options):  # fmt: skip
    """``pymc.sample`` on ``model`` with the package's checks and defaults (chains in parallel on up to
    ``cores`` processes, no convergence warnings: the callers report r_hat and ESS themselves).

    ``compiled`` (:func:`compile_nutpie` of ``model``, with ``nuts_sampler="nutpie"``) is sampled by nutpie
    without compiling again, with the seed ``pymc.sample`` would give it: the same chains as
    ``pymc.sample(nuts_sampler="nutpie")``, whose compilation is what a retry would otherwise repeat."""
    for name, value in (("draws", draws), ("tune", tune), ("chains", chains)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if name == "tune" else 1):
            raise InputError(f"{name}: expected a positive integer, got {shown(value)}")
    settings = dict(draws=draws, tune=tune, chains=chains, cores=cores or min(chains, os.cpu_count() or 1),
                    random_seed=random_seed, progressbar=progressbar, compute_convergence_checks=False)  # fmt: skip
    if compiled is not None and options.get("nuts_sampler") != "nutpie":
        raise InputError(f"compiled: a nutpie model is sampled with nuts_sampler 'nutpie', not "
                         f"{options.get('nuts_sampler')!r}")  # fmt: skip

    def run(**given):  # one run, compiled by pymc.sample or given compiled
        if compiled is None:
            return pm.sample(**settings, **given)
        return _sample_compiled(model, compiled, settings, **given)

    # Parallel chains are the parallelism: BLAS threads on top of them (a dense likelihood's Cholesky, one
    # per chain) oversubscribe the cores. On fr1_xyz (786 points, 2 cores) the dense rational quadratic's
    # gradient alone was 1.4x faster on one BLAS thread than on the default two
    # (benchmarks/nuts_left_out_fr1.py --costs).
    # (pymc.sample limits BLAS to ``cores`` threads itself, so a compiled model's one core gets one too.)
    with model, one_blas_thread() if settings["cores"] > 1 or compiled is not None else nullcontext():
        try:
            return run(**options)
        except BaseException as error:  # nuts-rs panics surface as pyo3's PanicException, a BaseException
            nuts = options.get("nuts", {})
            if type(error).__name__ != "PanicException" or nuts.get("adaptation", "diag") == "diag":
                raise
            # Seen on fr1_xyz (matern32, no nugget, 4 chains on 2 cores): early in tuning the low-rank
            # adaptation takes chains to log parameters of +-100 and more (the white-noise limit, lengthscale
            # -> 0), and nuts-rs aborts the run when a restarted chain's point is not finite instead of
            # retrying. The density and gradient there are finite (every one of 56,778 the Op returned on
            # that run): the failing point is in nuts-rs's own transformed coordinates. The diagonal
            # adaptation is nutpie's default and does not do this.
            warnings.warn(
                f"nutpie's {nuts['adaptation']} mass-matrix adaptation aborted ({_first_line(error)}); "
                "sampled again with its diagonal adaptation",
                SamplerFallbackWarning,
                stacklevel=3,
            )
            tree = run(**{**options, "nuts": {**nuts, "adaptation": "diag"}})
            tree.attrs["gpnoise_nuts_adaptation"] = "diag (after a low-rank failure)"
            return tree


def _sample_compiled(model, compiled, settings: dict, nuts_sampler: str = "nutpie", nuts: Mapping | None = None):
    """nutpie's NUTS on a compiled model as ``pymc.sample`` runs it (its seed, its ``tune >= 1``, its groups)."""
    import time

    import nutpie
    from pymc.backends.arviz import patch_nutpie_idata
    from pymc.util import get_random_generator

    chains = settings["chains"]
    seeds = [rng.integers(2**30) for rng in get_random_generator(settings["random_seed"]).spawn(chains)]
    start = time.time()
    tree = nutpie.sample(compiled, draws=settings["draws"], tune=max(settings["tune"], 1), chains=chains,
                         cores=min(settings["cores"], chains), seed=int(seeds[0]), save_warmup=False,
                         store_unconstrained=False, progress_bar=bool(settings["progressbar"]),
                         **dict(nuts or {}))  # fmt: skip
    patch_nutpie_idata(tree, model, sampling_time=time.time() - start)
    return tree


def _first_line(error: BaseException) -> str:
    return (str(error).splitlines() or [type(error).__name__])[0]


def _likelihood_groups(fam: Family, samples: Mapping[str, np.ndarray], chain_coords: dict, times, values,
                       problem: NonlinearNoise | None = None):  # fmt: skip
    """The log_likelihood (one-step predictive densities per draw) and observed_data groups; a nonlinear
    filter's densities are joint over the axes, one per time with an observed value (dims chain, draw, time)."""
    if problem is not None:
        shape = np.shape(samples[fam.param_names[0]])
        flat = np.stack([np.asarray(samples[name]).reshape(-1) for name in fam.param_names], axis=1)
        pointwise = np.stack([problem.log_pred(theta) for theta in flat]).reshape(*shape, times.size)
        seen = np.flatnonzero(~np.isnan(values).all(axis=1))
        return xr.Dataset({"v": (("chain", "draw", "time"), pointwise[..., seen])},
                          coords={**chain_coords, "time": times[seen]}), _observed_group(times, values)  # fmt: skip
    pointwise = pointwise_log_likelihood(fam, samples, times, values)
    observed = _observed_group(times, values)
    if np.isnan(values).any():  # missing cells carry no likelihood term; PSIS needs them absent, not zero
        rows, cols = np.nonzero(~np.isnan(values))
        return xr.Dataset({"v": (("chain", "draw", "obs"), pointwise[..., rows, cols])},
                          coords={**chain_coords, **observed.coords}), observed  # fmt: skip
    return xr.Dataset({"v": (("chain", "draw", "time", "axis"), pointwise)},
                      coords={**chain_coords, **observed.coords}), observed  # fmt: skip


def _observed_group(times, values) -> xr.Dataset:
    """The observed_data group: v (time, axis), or over the observed cells only (obs) when some are missing."""
    axis = np.arange(values.shape[1])
    if not np.isnan(values).any():
        return xr.Dataset({"v": (("time", "axis"), values)}, coords={"time": times, "axis": axis})
    rows, cols = np.nonzero(~np.isnan(values))
    coords = {"time": ("obs", times[rows]), "axis": ("obs", axis[cols])}
    return xr.Dataset({"v": (("obs",), values[rows, cols])}, coords=coords)


def posterior_tree(fam: Family, samples: Mapping[str, np.ndarray], times, values,
                   problem: NonlinearNoise | None = None):  # fmt: skip
    """A DataTree shaped like :func:`fit_posterior`'s from draws (chain, draw) of each parameter."""
    first = np.asarray(samples[fam.param_names[0]])
    chain_coords = {"chain": np.arange(first.shape[0]), "draw": np.arange(first.shape[1])}
    posterior = xr.Dataset({name: (("chain", "draw"), np.asarray(samples[name])) for name in fam.param_names},
                           coords=chain_coords)  # fmt: skip
    log_likelihood, observed = _likelihood_groups(fam, samples, chain_coords, times, values, problem)
    tree = xr.DataTree.from_dict({"posterior": posterior, "log_likelihood": log_likelihood, "observed_data": observed})
    tree.attrs["gpnoise_family"] = fam.name
    if problem is not None:
        tree.attrs["gpnoise_likelihood"] = problem.label
    return tree
