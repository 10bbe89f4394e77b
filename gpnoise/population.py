"""One sensor across its runs: a hierarchical noise model with partial pooling.

Each run r has its own hyperparameters theta_r (variance, lengthscale, ...), tied together on the
log scale by a population (non-centred, so the sampler sees no funnel):

    log theta_{r,k} = mu_k + sigma_k eps_{r,k},   eps_{r,k} ~ N(0, 1)
    mu_k ~ N(m_k, s_k),   sigma_k ~ HalfNormal(population_scale)

where (m_k, s_k) are the single-fit default prior's settings (:func:`gpnoise.fit.posterior.prior_settings`),
averaged over the runs (m_k) and the widest over the runs (s_k). Every run's series enters through
:func:`gpnoise.pymc.noise_loglike`, the O(T) likelihood of the single Kalman core.

A periodic family's gamma holds its O(T) form only below a limit
(:func:`gpnoise.families.periodic_gamma_limit`), so its population lives on the log-odds of
gamma / limit instead, logit(gamma_r / limit) = mu + sigma eps_r with mu centred on the log-odds of the
prior's median: well below the limit that is the log scale shifted by log(limit), and no run's gamma,
nor a new run's, reaches the limit (the single-fit prior is truncated there too).

``pooling="none"`` gives each run the single-fit prior LogNormal(m_k, s_k) independently;
``pooling="complete"`` gives all runs one theta with that prior. The three share the layout of
their ``log_likelihood`` group (one-step predictive terms of every observed cell of every run),
so ``arviz.compare({"partial": ..., "none": ..., "complete": ...})`` ranks them by PSIS-LOO.

The noise model of a *new* run is the population predictive: theta_new = exp(mu + sigma eps_new)
(a periodic gamma's limit * sigmoid(mu + sigma eps_new)), one eps_new per posterior draw.
:func:`new_run` returns it as a DataTree that :func:`gpnoise.filter_draws` accepts (and ``filter_draws``
accepts the population DataTree itself).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping

import numpy as np
import pymc as pm
import pytensor.tensor as pt
import scipy  # its submodules load on first use (SciPy imports them lazily)
import xarray as xr

from gpnoise._arrays import as_float_array
from gpnoise.batch import load_items
from gpnoise.budget import check_simulation
from gpnoise.errors import ConvergenceWarning, InputError
from gpnoise.families.registry import Family, family, upper_limits
from gpnoise.fit.convergence import unconverged
from gpnoise.fit.posterior import pointwise_log_likelihood, prior_settings, sample_nuts
from gpnoise.pymc import noise_loglike
from gpnoise.validation import check_integer, check_rng

__all__ = ["POOLINGS", "build_population_model", "fit_population", "log_odds", "new_run",
           "population_settings", "simulate_runs"]  # fmt: skip

POOLINGS = ("partial", "none", "complete")


def population_settings(fam: Family, runs: list) -> dict[str, tuple[float, float]]:
    """(m_k, s_k) per parameter: the mean over runs of the default prior's mu, the largest sigma."""
    each = [prior_settings(fam, run.v, run.t) for run in runs]
    return {
        name: (float(np.mean([s[name][0] for s in each])), float(max(s[name][1] for s in each)))
        for name in fam.param_names
    }


def build_population_model(runs: list, fam: Family, pooling: str = "partial", population_scale: float = 1.0):
    """The PyMC model of :func:`fit_population` over loaded runs (each with name, t, v)."""
    settings = population_settings(fam, runs)
    limits = upper_limits(fam)
    names = [run.name for run in runs]
    with pm.Model(coords={"run": names}) as model:
        per_run = {}
        for key, (centre, spread) in settings.items():
            limit = limits.get(key)
            if pooling == "partial":
                mu = pm.Normal(f"mu_{key}", mu=centre if limit is None else log_odds(centre, limit), sigma=spread)
                sigma = pm.HalfNormal(f"sigma_{key}", sigma=population_scale)
                eps = pm.Normal(f"eps_{key}", 0.0, 1.0, dims="run")
                level = mu + sigma * eps
                value = pt.exp(level) if limit is None else limit * pt.sigmoid(level)
                per_run[key] = pm.Deterministic(key, value, dims="run")
            elif pooling == "none":
                per_run[key] = _log_normal(key, centre, spread, limit, dims="run")
            else:
                shared = _log_normal(f"{key}_shared", centre, spread, limit)
                per_run[key] = pm.Deterministic(key, pt.stack([shared] * len(runs)), dims="run")
        for index, run in enumerate(runs):
            noise_loglike(f"loglik_{index}", run.v, run.t, fam, **{key: per_run[key][index] for key in per_run})
    return model


def log_odds(centre: float, limit: float) -> float:
    """The log-odds of exp(centre) / limit, the population centre of a parameter bounded by ``limit`` (a median
    at or above the limit is taken as half of it: the default prior's gamma median, 1, is 0.18 of it)."""
    fraction = min(math.exp(centre) / limit, 0.5)
    return math.log(fraction / (1.0 - fraction))


def _log_normal(label: str, centre: float, spread: float, limit: float | None, **dims):
    """LogNormal(centre, spread), truncated above at ``limit`` unless None."""
    if limit is None:
        return pm.LogNormal(label, mu=centre, sigma=spread, **dims)
    return pm.Truncated(label, pm.LogNormal.dist(mu=centre, sigma=spread), lower=0.0, upper=limit, **dims)


def fit_population(
    items: object,
    kernel: str | Family = "matern32",
    pooling: str = "partial",
    draws: int = 1000,
    tune: int = 1000,
    chains: int = 4,
    random_seed: int | None = None,
    population_scale: float = 1.0,
    target_accept: float = 0.9,
    cores: int | None = None,
    progressbar: bool = False,
):
    """NUTS over the noise of one sensor across its runs, with partial pooling.

    Parameters
    ----------
    items : list or mapping
        The R runs: noise-CSV paths and/or (name, t, v) triples, or a mapping name -> (t, v).
    kernel : family name, shared by every run (each run has its own hyperparameters)
    pooling : "partial" (the hierarchical model), "none" (independent runs) or "complete" (one theta)
    population_scale : scale of the HalfNormal prior on each sigma_k (log units: 1 lets runs differ by
        a factor of about e at one sigma)
    draws, tune, chains, random_seed, cores, progressbar : NUTS settings; target_accept 0.9 by
        default (hierarchical posteriors have tighter curvature than single fits)

    Returns
    -------
    xarray.DataTree
        ``posterior``: per-run parameters (chain, draw, run) under the family's names; with
        partial pooling also mu_<name>, sigma_<name> (chain, draw) and eps_<name>.
        ``population``: mu_<name>, sigma_<name> (partial pooling only; a periodic gamma's on the log-odds
        of gamma / limit, see the module's docstring).
        ``new_run``: the predictive parameters of a new run (chain, draw), see :func:`new_run`.
        ``log_likelihood``: v (chain, draw, obs), the one-step predictive terms of every observed
        cell, with coordinates run, time and axis; ``observed_data``: v (obs,); ``sample_stats``.
        Attributes gpnoise_family, gpnoise_method = "population", gpnoise_pooling.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(100.0)
    >>> items = [(f"run{i}", t, gpnoise.simulate.noise(Exponential(1.0, 5.0), t, rng=i)) for i in range(3)]
    >>> import warnings
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     tree = gpnoise.fit_population(items, "exponential", draws=100, tune=100, chains=2, random_seed=0)
    >>> sorted(tree["population"].data_vars)
    ['mu_lengthscale', 'mu_variance', 'sigma_lengthscale', 'sigma_variance']
    >>> any(w.category is gpnoise.errors.ConvergenceWarning for w in caught)  # 2 x 100 draws are too few
    True
    """
    if pooling not in POOLINGS:
        raise InputError(f"pooling: expected one of {', '.join(POOLINGS)}, got {pooling!r}")
    if not (isinstance(population_scale, (int, float)) and 0 < population_scale < np.inf):
        raise InputError(f"population_scale: expected a positive number, got {population_scale!r}")
    runs = load_items(items)
    bad = [run for run in runs if run.error]
    if bad:
        raise InputError(f"items: {bad[0].error}")
    axes = {run.v.shape[1] for run in runs}
    if len(axes) > 1:
        raise InputError(f"items: the runs have {', '.join(map(str, sorted(axes)))} axes; a population shares one")
    fam = family(kernel, dims=axes.pop())  # a scaled family's per-axis variances need the axes
    if fam.coregional:
        raise InputError(f"kernel: {fam.name}: the coregionalised models are not pooled across runs here (their "
                         "LKJ correlation has no log-normal population); pool a shared or scaled: family")  # fmt: skip
    model = build_population_model(runs, fam, pooling, float(population_scale))
    tree = sample_nuts(model, draws, tune, chains, random_seed, progressbar, cores, target_accept=target_accept)
    if (why := unconverged(tree, f"{fam.name} population ({pooling} pooling)")) is not None:
        warnings.warn(why, ConvergenceWarning, stacklevel=2)
    posterior = tree["posterior"].to_dataset()
    rng = np.random.default_rng(None if random_seed is None else random_seed + 1)
    predictive = _new_run_draws(posterior, fam, pooling, population_settings(fam, runs), rng)
    tree["new_run"] = predictive
    if pooling == "partial":
        population = [f"{prefix}_{key}" for key in fam.param_names for prefix in ("mu", "sigma")]
        tree["population"] = posterior[population]
    tree["log_likelihood"], tree["observed_data"] = _population_likelihood(fam, posterior, runs)
    tree.attrs.update(gpnoise_family=fam.name, gpnoise_method="population", gpnoise_pooling=pooling)
    return tree


def _new_run_draws(posterior: xr.Dataset, fam: Family, pooling: str, settings: Mapping, rng) -> xr.Dataset:
    """theta of a new run, one per posterior draw (chain, draw)."""
    shape = (posterior.sizes["chain"], posterior.sizes["draw"])
    limits = upper_limits(fam)
    out = {}
    for key in fam.param_names:
        limit = limits.get(key)
        if pooling == "partial":
            mu, sigma = posterior[f"mu_{key}"].values, posterior[f"sigma_{key}"].values
            level = mu + sigma * rng.standard_normal(shape)
            value = np.exp(level) if limit is None else limit * scipy.special.expit(level)
        elif pooling == "none":  # no population: a new run has only the prior (truncated by inversion)
            centre, spread = settings[key]
            top = 1.0 if limit is None else scipy.stats.norm.cdf((math.log(limit) - centre) / spread)
            value = np.exp(centre + spread * scipy.stats.norm.ppf(top * rng.uniform(size=shape)))
        else:
            value = posterior[f"{key}_shared"].values
        out[key] = (("chain", "draw"), value)
    return xr.Dataset(out, coords={"chain": posterior["chain"].values, "draw": posterior["draw"].values})


def _population_likelihood(fam: Family, posterior: xr.Dataset, runs: list) -> tuple[xr.Dataset, xr.Dataset]:
    """log_likelihood and observed_data over the observed cells of every run (one ``obs`` dimension)."""
    pieces, values, run_of, time_of, axis_of = [], [], [], [], []
    for index, run in enumerate(runs):
        samples = {key: posterior[key].values[..., index] for key in fam.param_names}
        pointwise = pointwise_log_likelihood(fam, samples, run.t, run.v)  # (chain, draw, T, m)
        rows, cols = np.nonzero(~np.isnan(run.v))
        pieces.append(pointwise[..., rows, cols])
        values.append(run.v[rows, cols])
        run_of += [run.name] * rows.size
        time_of.append(run.t[rows])
        axis_of.append(cols)
    coords = {"run": ("obs", np.array(run_of)), "time": ("obs", np.concatenate(time_of)),
              "axis": ("obs", np.concatenate(axis_of))}  # fmt: skip
    chain_coords = {"chain": posterior["chain"].values, "draw": posterior["draw"].values}
    log_likelihood = xr.Dataset(
        {"v": (("chain", "draw", "obs"), np.concatenate(pieces, axis=-1))}, coords={**chain_coords, **coords}
    )
    return log_likelihood, xr.Dataset({"v": (("obs",), np.concatenate(values))}, coords=coords)


def simulate_runs(kernel: str | Family, mu: Mapping[str, float], sigma: Mapping[str, float], count: int,
                  times: np.ndarray, axes: int = 1, rng=None) -> list[tuple[str, np.ndarray, np.ndarray]]:  # fmt: skip
    """``count`` noise series ("run0", t, v) from a known population: each run's log theta_k is
    drawn from N(mu[k], sigma[k]^2), then v ~ GP(0, kernel(theta)) at ``times`` with ``axes`` axes."""
    from gpnoise.simulate import noise

    fam = family(kernel)
    count, axes = check_integer("count", count), check_integer("axes", axes)
    generator = check_rng(rng)
    times = as_float_array("times", times).ravel()
    # every run is kept: their size is checked before the first is drawn
    check_simulation("simulating runs", times.size, axes, count, max(fam.state_dim, 1) if fam.is_state_space else None)
    runs = []
    for index in range(count):
        theta = {key: math.exp(mu[key] + sigma[key] * generator.standard_normal()) for key in fam.param_names}
        runs.append((f"run{index}", times, noise(fam.kernel(theta), times, axes=axes, rng=generator)))
    return runs


def new_run(tree) -> xr.DataTree:
    """The population predictive of a new run's noise parameters, as a DataTree ``filter_draws`` accepts.

    Its ``posterior`` group holds one value per parameter and posterior draw (chain, draw).
    """
    if tree.attrs.get("gpnoise_method") != "population" or "new_run" not in tree.children:
        raise InputError("tree: expected the DataTree of gpnoise.fit_population")
    out = xr.DataTree.from_dict({"posterior": tree["new_run"].to_dataset()})
    out.attrs["gpnoise_family"] = tree.attrs["gpnoise_family"]
    return out
