"""Simulation-based calibration of measurement fits: posteriors drawn over many simulated datasets
cover the parameters they were simulated from as often as their stated level says."""

from __future__ import annotations

import logging

import numpy as np
import pymc as pm
import pytest
import scipy.stats

import gpnoise
from gpnoise.fit.posterior import sample_nuts
from gpnoise.kernels import Exponential
from gpnoise.pymc import noise_loglike

#: LogNormal (mu, sigma) priors of exponential noise seen through a constant-velocity motion:
#: fast noise (lengthscale about half a gap) and a slow, smooth motion, the identifiable case.
PRIORS = {"variance": (0.0, 0.4), "lengthscale": (np.log(0.5), 0.3), "accel_var": (np.log(0.01), 0.4)}
DATASETS, LENGTH, LEVEL = 50, 60, 0.9


def _datasets(rng: np.random.Generator) -> tuple[dict[str, np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
    """Truths drawn from the priors, and one simulated measurement series (t, z) for each."""
    truths = {name: np.exp(mu + sigma * rng.standard_normal(DATASETS)) for name, (mu, sigma) in PRIORS.items()}
    series = []
    for i in range(DATASETS):
        t = np.cumsum(rng.uniform(0.5, 1.5, LENGTH))  # irregular times
        system = gpnoise.constant_velocity(accel_var=truths["accel_var"][i], prior_var=1.0)
        kernel = Exponential(truths["variance"][i], truths["lengthscale"][i])
        z = gpnoise.simulate.trajectory(system, t, kernel, rng=rng).z
        z[rng.random(z.shape) < 0.05] = np.nan  # a few missing measurements
        series.append((t, z))
    return truths, series


@pytest.mark.slow
def test_measurement_posteriors_cover_the_truth_at_their_level_over_50_datasets():
    logging.getLogger("pymc").setLevel(logging.WARNING)
    truths, series = _datasets(np.random.default_rng(20261215))
    # The datasets are independent, so one model holding all of them has a posterior that factorises
    # into their separate posteriors: one NUTS run samples all 50 (each through its own noise_loglike).
    with pm.Model() as model:
        params = {name: pm.LogNormal(name, mu=mu, sigma=sigma, shape=DATASETS) for name, (mu, sigma) in PRIORS.items()}
        for i, (t, z) in enumerate(series):
            noise_loglike(f"z{i}", z, t, "exponential", system="constant_velocity",
                          **{name: values[i] for name, values in params.items()})  # fmt: skip
    tree = sample_nuts(model, draws=300, tune=300, chains=2, random_seed=3)
    posterior = tree["posterior"]
    tail = (1.0 - LEVEL) / 2.0
    # The binomial 99% band of the number of covered truths if the intervals are calibrated.
    low, high = scipy.stats.binom.ppf([0.005, 0.995], DATASETS, LEVEL)
    for name in PRIORS:
        draws = posterior[name].values.reshape(-1, DATASETS)
        lower, upper = np.quantile(draws, [tail, 1.0 - tail], axis=0)
        covered = int(np.sum((lower <= truths[name]) & (truths[name] <= upper)))
        print(f"{name}: {covered} of {DATASETS} truths inside the 90% intervals (99% band {low:.0f}-{high:.0f})")
        assert low <= covered <= high, f"{name}: {covered} of {DATASETS} truths inside the 90% intervals"
        # The intervals are informative: the data narrow the prior's 90% interval.
        prior_width = 2 * scipy.stats.norm.ppf(1.0 - tail) * PRIORS[name][1]
        assert np.median(np.log(upper / lower)) < prior_width
    divergences = int(tree["sample_stats"]["diverging"].sum())
    assert divergences <= 8, f"{divergences} divergences"
