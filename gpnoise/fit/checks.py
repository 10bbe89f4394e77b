"""Predictive checks: noise series drawn from a fitted model, their autocorrelation beside the data's.

A model that captures the noise's correlation produces series whose sample ACF brackets
the data's; the white model's ACF is ~0 beyond lag 0 while perception errors' is not.
Lags are in samples (for irregular times, the ACF is over sample index).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from gpnoise import simulate
from gpnoise.errors import InputError
from gpnoise.families.coregional import icm_model
from gpnoise.families.registry import Family, family
from gpnoise.filters.kalman import kalman
from gpnoise.filters.model import noise_model
from gpnoise.fit.likelihood import check_series, coregional_inputs, one_step_predictive, scaling_for
from gpnoise.series import acf

__all__ = ["ACFCheck", "acf_check", "coregional_one_step", "log_correlation", "simulate_from_fit",
           "with_one_step_predictive"]  # fmt: skip


@dataclass(frozen=True)
class ACFCheck:
    """Data ACF against the ACFs of series simulated from the model.

    Attributes
    ----------
    lags : ndarray, shape (L + 1,)
    data : ndarray, shape (L + 1, m)            ACF of the observed series
    simulated : ndarray, shape (S, L + 1, m)    ACF of each simulated series
    lower, upper : ndarray, shape (L + 1, m)    central 95% band of the simulated ACFs
    outside : ndarray, shape (m,)               fraction of lags 1..L where the data leave the band
                                                (descriptive: one series' ACF errors are correlated
                                                across lags, so it leaves a pointwise band in runs)
    p_value : ndarray, shape (m,)               posterior predictive p-value of the discrepancy
                                                D = sum_k (r_k - mean simulated r_k)^2 over lags
                                                1..L: the fraction of simulated series with D at
                                                least the data's (~uniform for a right model)
    """

    lags: np.ndarray
    data: np.ndarray
    simulated: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    outside: np.ndarray
    p_value: np.ndarray


def _draws_from(source: object, fam: Family | None, num_draws: int, rng: np.random.Generator, dims: int | None = None):
    """(family, list of parameter dicts) from a DataTree, an ML2Result or MAPResult (a plug-in point) or explicit
    draws."""
    from gpnoise.fit.laplace import MAPResult
    from gpnoise.fit.ml2 import ML2Result

    if isinstance(source, (ML2Result, MAPResult)):
        return family(source.family, dims=dims), [dict(source.params)] * num_draws
    if hasattr(source, "children") and "posterior" in source.children:  # a fit_posterior DataTree
        fam = fam or family(source.attrs.get("gpnoise_family", ""), dims=dims)
        posterior = source["posterior"]
        stacked = {name: posterior[name].values.ravel() for name in fam.param_names}
        return _draws_from(stacked, fam, num_draws, rng, dims)
    if isinstance(source, Mapping):
        if fam is None:
            raise InputError("kernel: give the family when passing parameter draws")
        arrays = {name: np.atleast_1d(np.asarray(source[name], dtype=float)).ravel() for name in fam.param_names}
        size = next(iter(arrays.values())).size
        picks = rng.choice(size, size=num_draws, replace=size < num_draws)
        return fam, [{name: float(arrays[name][i]) for name in fam.param_names} for i in picks]
    raise InputError("source: expected a fit_posterior DataTree, an ML2Result, a MAPResult or a dict of draws")


def simulate_from_fit(
    source: object, t: object, axes: int, num_draws: int = 100, kernel: str | Family | None = None, rng=None
) -> np.ndarray:
    """Noise series drawn from a fitted model: shape (S, T, axes), one parameter draw per series.

    ``source`` is a fit_posterior DataTree (posterior predictive), an ML2Result or a MAPResult (plug-in),
    or a dict of parameter draws with ``kernel`` naming the family.
    """
    rng = np.random.default_rng(rng)
    chosen = family(kernel, dims=axes) if kernel is not None else None
    fam, draws = _draws_from(source, chosen, num_draws, rng, axes)
    times = np.asarray(t, dtype=float)
    if all(params == draws[0] for params in draws[1:]):  # a plug-in fit: every series under one kernel
        return _one_kernel_draws(fam, draws[0], times, axes, len(draws), rng)
    if fam.coregional:  # the axes drawn jointly, mixed from independent copies of the base kernel
        return np.stack([simulate.coregional_noise(fam.kernels(params), times, rng) for params in draws])
    if fam.scaled:  # one kernel per axis
        return np.stack([simulate.axes_noise_draws([fam.kernel(params, a) for a in range(axes)], times, 1, rng)[0]
                         for params in draws])  # fmt: skip
    return np.stack([simulate.noise(fam.kernel(params), times, axes, rng) for params in draws])


def _one_kernel_draws(fam: Family, params: Mapping[str, float], times, axes: int, num: int, rng) -> np.ndarray:
    """``num`` series under one parameter set: the numbers of the loops of :func:`simulate_from_fit`, one
    draw after another, with each recursion run once over all of them (simulate's ``*_draws``)."""
    if fam.coregional:
        return simulate.coregional_noise_draws(fam.kernels(params), times, num, rng)
    if fam.scaled:
        return simulate.axes_noise_draws([fam.kernel(params, a) for a in range(axes)], times, num, rng)
    return simulate.noise_draws(fam.kernel(params), times, num, axes, rng)


def acf_check(
    source: object,
    v: object,
    t: object = None,
    max_lag: int = 30,
    num_draws: int = 100,
    kernel: str | Family | None = None,
    rng=None,
) -> ACFCheck:
    """Posterior (or plug-in) predictive check of the autocorrelation of a noise series."""
    values, times = check_series(v, t)
    if not isinstance(max_lag, int) or max_lag < 1:
        raise InputError(f"max_lag: expected an integer >= 1, got {max_lag!r}")
    simulated = simulate_from_fit(source, times, values.shape[1], num_draws, kernel, rng)
    simulated[:, np.isnan(values)] = np.nan  # same missingness as the data
    data_acf = acf(values, max_lag)
    sim_acf = np.stack([acf(series, max_lag) for series in simulated])
    lower, upper = np.quantile(sim_acf, [0.025, 0.975], axis=0)
    outside = np.mean((data_acf[1:] < lower[1:]) | (data_acf[1:] > upper[1:]), axis=0)
    centre = sim_acf.mean(axis=0)
    discrepancy_data = np.sum((data_acf[1:] - centre[1:]) ** 2, axis=0)
    discrepancy_sim = np.sum((sim_acf[:, 1:] - centre[1:]) ** 2, axis=1)
    p_value = np.mean(discrepancy_sim >= discrepancy_data, axis=0)
    return ACFCheck(np.arange(max_lag + 1), data_acf, sim_acf, lower, upper, outside, p_value)


def with_one_step_predictive(tree, v: object, t: object = None, rng=None):
    """A copy of a fit_posterior DataTree with a ``posterior_predictive`` group for LOO-PIT.

    For each posterior draw s, one replicate per cell from the one-step predictive of that draw,
    v_rep[s, t] ~ N(mean_t(theta_s), variance_t(theta_s)) given the observed v_<t: the
    predictive whose log density is the tree's ``log_likelihood``, so that ``arviz.loo_pit`` /
    ``arviz.plot_loo_pit`` check its calibration (PIT values near uniform for a right model).
    Needs a complete series (no missing cells) and a family with a state-space form. For a model that
    correlates the axes (icm:, lmc:) the predictive of cell (t, a) is also conditioned on the axes before a
    at step t, as its log_likelihood is (:func:`coregional_one_step`).
    """
    if not (hasattr(tree, "children") and "posterior" in tree.children and "gpnoise_family" in tree.attrs):
        raise InputError("tree: expected a fit_posterior DataTree")
    values, times = check_series(v, t)
    if np.isnan(values).any():
        raise InputError("v: the one-step predictive replicates need a series without missing cells")
    if tree["observed_data"]["v"].shape != values.shape:
        raise InputError(f"v: shape {values.shape} is not the fitted series' {tree['observed_data']['v'].shape}")
    fam, rng = family(tree.attrs["gpnoise_family"], dims=values.shape[1]), np.random.default_rng(rng)
    posterior = tree["posterior"]
    chains, draws = posterior.sizes["chain"], posterior.sizes["draw"]
    replicates = np.empty((chains, draws, *values.shape))
    for c in range(chains):
        for d in range(draws):
            params = {name: float(posterior[name].values[c, d]) for name in fam.param_names}
            if fam.coregional:  # the sequential conditionals its log_likelihood holds, not each axis' marginal
                mean, variance = coregional_one_step(fam, params, times, values)
            elif fam.scaled:  # each axis under its own kernel
                parts = [one_step_predictive(values[:, [a]], times, fam.kernel(params, a)) for a in range(fam.axes)]
                mean, variance = (np.column_stack([part[k][:, 0] for part in parts]) for k in (0, 1))
            else:
                mean, variance = one_step_predictive(values, times, fam.kernel(params))
            replicates[c, d] = mean + np.sqrt(variance) * rng.standard_normal(values.shape)
    import xarray as xr

    coords = {"chain": posterior["chain"].values, "draw": posterior["draw"].values,
              "time": tree["observed_data"]["time"].values, "axis": tree["observed_data"]["axis"].values}  # fmt: skip
    group = xr.Dataset({"v": (("chain", "draw", "time", "axis"), replicates)}, coords=coords)
    out = tree.copy()
    out["posterior_predictive"] = xr.DataTree(group)
    return out


def coregional_one_step(fam: Family, params: Mapping[str, float], t: np.ndarray, v: np.ndarray):
    """The one-step predictive of a coregionalised model (icm:, lmc:) cell by cell: mean, variance (T, m) of
    v_t,a given v_<t and v_t,<a, the sequential conditionals whose log densities its log_likelihood holds
    (:func:`gpnoise.fit.likelihood.icm_pointwise`). ``v`` (T, m) complete; ``params`` by name.

    The joint filter gives each step's predictive N(mu_t, S_t) over its m axes; with S_t = L_t L_t^T and
    w_t = L_t^-1 (v_t - mu_t), axis a given the axes before it has variance L_t[a, a]^2 and mean
    v_t,a - L_t[a, a] w_t,a. Computed in the series' own units (:func:`gpnoise.fit.likelihood.standardise`).
    """
    scaling = scaling_for(fam, t, v)
    scaled = np.array([float(params[name]) for name in fam.param_names]) / scaling.factors(fam)
    gaps, gap, z = coregional_inputs(scaling.times, scaling.values)
    model = noise_model(icm_model(fam.codes, fam.nugget, scaled, fam.axes, gaps, False), gap)
    moments = kalman(model, z, keep=1)
    if moments.failed[0]:
        raise InputError(f"params: the {fam.name} innovation covariance is not positive definite at step "
                         f"{int(moments.failed[0]) - 1}")  # fmt: skip
    mu, cov = moments.predicted_z[0], moments.result.innovation_cov[0]
    factor = np.linalg.cholesky(cov)
    whitened = np.linalg.solve(factor, (scaling.values - mu)[..., None])[..., 0]
    scale = np.diagonal(factor, axis1=1, axis2=2)
    mean = scaling.values - scale * whitened
    return mean * scaling.value_scale, scale**2 * scaling.value_scale**2


def log_correlation(tree, names: Sequence[str] | None = None):
    """The posterior correlation matrix of the log parameters (a pandas DataFrame, names x names).

    From measurements (a fit with a system) the entry between ``variance`` and the motion's
    intensity says how far noise and motion trade off: near -1 is the unidentified ridge.
    """
    import pandas as pd

    posterior = tree["posterior"]
    chosen = list(names) if names is not None else [
        str(name) for name in posterior.data_vars if posterior[name].dims == ("chain", "draw")]  # fmt: skip
    logs = []
    for name in chosen:
        if name not in posterior.data_vars:
            raise InputError(f"names: the posterior has no {name!r}")
        values = np.asarray(posterior[name].values, dtype=float).ravel()
        if not np.all(values > 0):
            raise InputError(f"names: {name} has non-positive draws; its log is undefined")
        logs.append(np.log(values))
    return pd.DataFrame(np.corrcoef(np.array(logs)), index=chosen, columns=chosen)
