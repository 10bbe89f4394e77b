"""The PyMC building block and the hierarchical model of one sensor across its runs."""

from __future__ import annotations

import math

import arviz as az
import numpy as np
import pymc as pm
import pytensor
import pytensor.tensor as pt
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.fit.likelihood import family_log_likelihood
from gpnoise.fit.posterior import fit_posterior, prior_settings
from gpnoise.population import fit_population, new_run, population_settings, simulate_runs
from gpnoise.pymc import noise_loglike

#: The population fits sample 2 chains of a few hundred draws (a two-core suite): short by design, so the
#: ConvergenceWarning they give is expected here (the hierarchical runs' recovery is what these tests check).
pytestmark = pytest.mark.short_chains

#: The population the runs are drawn from (log scale): mean and scale of log variance, log lengthscale.
TRUE_MU = {"variance": math.log(1.0), "lengthscale": math.log(2.0)}
TRUE_SIGMA = {"variance": 0.5, "lengthscale": 0.3}


def _population_runs(count: int, length: int = 200, seed: int = 7):
    return simulate_runs("exponential", TRUE_MU, TRUE_SIGMA, count, np.arange(length) * 0.5, rng=seed)


@pytest.mark.parametrize("kernel", ["matern32+white", "exponential", "rbf"])
def test_noise_loglike_is_the_family_likelihood_with_its_gradient(kernel):
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0, 30, 80))
    v = rng.normal(size=(80, 2))
    v[rng.random(v.shape) < 0.1] = np.nan
    fam = gpnoise.fit.family(kernel)
    symbols = [pt.dscalar(name) for name in fam.param_names]
    with pm.Model():
        term = noise_loglike("noise", v, t, kernel, **dict(zip(fam.param_names, symbols, strict=True)))
    evaluate = pytensor.function(symbols, [term, *pytensor.grad(term, symbols)])
    params = np.array([0.8, 1.7, 0.05][: len(symbols)])
    total, *grad = evaluate(*params)
    expected, expected_grad, _ = family_log_likelihood(fam, params, t, v)
    assert total == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(grad, expected_grad, rtol=1e-10)


def test_noise_loglike_names_wrong_parameters():
    v = np.zeros((5, 1)) + np.arange(5.0)[:, None]
    with pm.Model(), pytest.raises(InputError, match="matern32 takes variance, lengthscale; missing lengthscale"):
        noise_loglike("n", v, None, "matern32", variance=1.0)
    with pm.Model(), pytest.raises(InputError, match="no parameter 'alpha'"):
        noise_loglike("n", v, None, "matern32", variance=1.0, lengthscale=1.0, alpha=2.0)


@pytest.fixture(scope="module")
def population():
    runs = _population_runs(12)
    fits = {pooling: fit_population(runs, "exponential", pooling=pooling, draws=300, tune=400, chains=2,
                                    random_seed=11) for pooling in ("partial", "none", "complete")}  # fmt: skip
    return runs, fits


@pytest.mark.slow
def test_population_mean_and_scale_are_recovered(population):
    _, fits = population
    tree = fits["partial"]
    assert int(tree["sample_stats"]["diverging"].sum()) <= 5
    summary = az.summary(tree, var_names=[f"{p}_{k}" for k in TRUE_MU for p in ("mu", "sigma")], round_to="none")
    assert (summary["r_hat"] < 1.05).all()
    for key in TRUE_MU:
        for prefix, truth in (("mu", TRUE_MU[key]), ("sigma", TRUE_SIGMA[key])):
            draws = tree["population"][f"{prefix}_{key}"].values.ravel()
            low, high = np.quantile(draws, [0.05, 0.95])
            assert low <= truth <= high, f"{prefix}_{key}: {truth} outside its 90% interval [{low}, {high}]"


@pytest.mark.slow
def test_pooling_is_compared_by_loo_on_the_same_observations(population):
    runs, fits = population
    assert {tree["log_likelihood"]["v"].shape[-1] for tree in fits.values()} == {sum(v.size for _, _, v in runs)}
    table = az.compare(fits, round_to="none")
    assert set(table.index) == {"partial", "none", "complete"}
    # The runs' lengthscales and variances differ (population scales 0.3 and 0.5): one shared theta predicts worst.
    assert table.index[-1] == "complete"


@pytest.mark.slow
def test_filter_draws_takes_the_population_predictive(population):
    runs, fits = population
    tree = fits["partial"]
    system = gpnoise.random_walk(position_var=0.01)
    t, v = runs[0][1], runs[0][2]
    z = np.cumsum(np.random.default_rng(0).normal(0, 0.1, t.size))[:, None] + v
    direct = gpnoise.filter_draws(system, z, t, "exponential", params=tree, num_draws=20, random_seed=3)
    via = gpnoise.filter_draws(system, z, t, "exponential", params=new_run(tree), num_draws=20, random_seed=3)
    np.testing.assert_array_equal(direct.result.mean, via.result.mean)
    assert np.isin(direct.params["variance"], tree["new_run"]["variance"].values.ravel()).all()
    assert direct.params["variance"].size == 20
    # the predictive of a new run is wider than any one run's posterior
    spread = np.log(tree["new_run"]["variance"].values).std()
    assert spread > np.log(tree["posterior"]["variance"].values[..., 0]).std()


@pytest.mark.slow
def test_one_run_reduces_to_the_single_fit_with_the_same_marginal_prior():
    runs = _population_runs(1, length=300, seed=5)
    _, t, v = runs[0]
    fam = gpnoise.fit.family("exponential")
    tree = fit_population(runs, fam, draws=1500, tune=1000, chains=4, random_seed=1)
    settings = population_settings(fam, [gpnoise.batch.load_item(runs[0])])
    assert settings == prior_settings(fam, v, t)

    # The same prior on log theta, written the other way: mu integrated out, centred in sigma.
    def marginal(label, centre_spread):
        centre, spread = centre_spread
        sigma = pm.HalfNormal(f"sigma_{label}", sigma=1.0)
        log_theta = pm.Normal(f"log_{label}", mu=centre, sigma=pt.sqrt(spread**2 + sigma**2))
        return pm.Deterministic(label, pt.exp(log_theta))

    priors = {key: (lambda label, cs=settings[key]: marginal(label, cs)) for key in fam.param_names}
    single = fit_posterior(v, t, fam, draws=1500, tune=1000, chains=4, random_seed=2, priors=priors)
    for key in fam.param_names:
        a = np.log(tree["posterior"][key].values[..., 0])
        b = np.log(single["posterior"][key].values)
        se = math.hypot(
            float(az.mcse(xr_of(a))["x"]), float(az.mcse(xr_of(b))["x"])
        )  # Monte Carlo standard errors of the two means
        assert abs(a.mean() - b.mean()) < 4 * se, f"{key}: {a.mean()} vs {b.mean()} (se {se})"
        assert a.std() == pytest.approx(b.std(), rel=0.15)


def xr_of(values: np.ndarray):
    import xarray as xr

    return xr.Dataset({"x": (("chain", "draw"), values)})


def test_fit_population_rejects_bad_input():
    runs = _population_runs(2, length=20)
    with pytest.raises(InputError, match="pooling: expected one of partial, none, complete"):
        fit_population(runs, "exponential", pooling="some")
    with pytest.raises(InputError, match="population_scale: expected a positive number"):
        fit_population(runs, "exponential", population_scale=0.0)
    with pytest.raises(InputError, match="items: bad: v: every value is missing"):
        fit_population([*runs, ("bad", np.arange(3.0), np.full(3, np.nan))], "exponential")
    with pytest.raises(InputError, match="items: no items given"):
        fit_population([], "exponential")
    with pytest.raises(InputError, match=r"expected the DataTree of gpnoise\.fit_population"):
        new_run(fit_posterior(runs[0][2], runs[0][1], "exponential", draws=20, tune=20, chains=1))


@pytest.mark.parametrize("pooling", ["partial", "none", "complete"])
def test_a_periodic_gamma_stays_below_its_limit_in_the_population_and_a_new_run(pooling):
    from gpnoise.batch import load_items
    from gpnoise.families.registry import periodic_gamma_limit
    from gpnoise.population import _new_run_draws, build_population_model, log_odds

    limit = periodic_gamma_limit()
    times = 0.1 * np.arange(60)
    runs = load_items([(f"run{k}", times, np.sin(times + k)) for k in range(3)])
    fam = gpnoise.fit.family("periodic+white")
    # A wide population (scale 3 on the log-odds) puts plenty of mass near the limit, none beyond it.
    model = build_population_model(runs, fam, pooling, population_scale=3.0)
    draws = pm.draw(model["gamma"], draws=4000, random_seed=1)
    assert draws.shape == (4000, 3) and np.all(draws > 0) and np.all(draws < limit)
    assert np.quantile(draws, 0.99) > 0.5 * limit
    # The other parameters keep their log-normal prior: the variance's log median is the settings' centre.
    settings = population_settings(fam, runs)
    centre, spread = settings["variance"]
    variances = np.log(pm.draw(model["variance"], draws=4000, random_seed=2))
    if pooling != "partial":
        # within 4 standard errors of a sample median, sqrt(pi / 2) spread / sqrt(n)
        assert np.median(variances) == pytest.approx(centre, abs=4 * math.sqrt(math.pi / 2) * spread / math.sqrt(4000))
    # A new run's predictive stays below the limit too, from posterior-like population draws.
    rng = np.random.default_rng(3)
    shape = (2, 500)
    posterior = {"gamma_shared": rng.uniform(0.1, limit, shape)}
    for key in fam.param_names:
        posterior[f"mu_{key}"] = rng.normal(log_odds(settings[key][0], limit) if key == "gamma" else 0.0, 2.0, shape)
        posterior[f"sigma_{key}"] = np.abs(rng.normal(0.0, 3.0, shape))
        posterior[f"{key}_shared"] = posterior.get(f"{key}_shared", rng.uniform(0.1, 1.0, shape))
    import xarray as xr

    data = xr.Dataset({name: (("chain", "draw"), value) for name, value in posterior.items()},
                      coords={"chain": [0, 1], "draw": np.arange(500)})  # fmt: skip
    predictive = _new_run_draws(data, fam, pooling, settings, np.random.default_rng(4))["gamma"].values
    assert predictive.shape == shape and np.all(predictive > 0) and np.all(predictive < limit)


def test_log_odds_is_the_log_scale_shifted_by_the_limit_well_below_it():
    from gpnoise.population import log_odds

    assert log_odds(math.log(0.01), 10.0) == pytest.approx(math.log(0.001) - math.log(0.999), rel=1e-14)
    assert log_odds(math.log(0.01), 10.0) == pytest.approx(math.log(0.01) - math.log(10.0), abs=2e-3)
    assert log_odds(math.log(50.0), 10.0) == 0.0  # a median beyond the limit: half of it


@pytest.mark.slow
def test_a_scaled_family_is_pooled_per_axis_and_a_coregionalised_one_is_refused():
    times = 0.5 * np.arange(80)
    rng = np.random.default_rng(3)
    runs = [(f"run{k}", times, rng.normal(size=(80, 2)) * np.array([1.0, 3.0])) for k in range(2)]
    tree = fit_population(runs, "scaled:exponential+white", draws=30, tune=30, chains=2, random_seed=1)
    for name in ("variance_0", "variance_1", "white_variance_1", "lengthscale"):
        assert tree["posterior"][name].shape == (2, 30, 2) and f"mu_{name}" in tree["population"]
    assert tree["log_likelihood"]["v"].shape == (2, 30, 2 * 80 * 2)
    with pytest.raises(InputError, match="the coregionalised models are not pooled across runs here"):
        fit_population(runs, "icm:exponential+white")
    with pytest.raises(InputError, match="items: the runs have 1, 2 axes; a population shares one"):
        fit_population([*runs, ("one", times, rng.normal(size=80))], "exponential")
