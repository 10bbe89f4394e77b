"""PyMC posteriors: the compiled Op against its Python implementation, and a real sampling run."""

from __future__ import annotations

import arviz as az
import numpy as np
import pymc as pm  # a hard dependency: a broken install fails here, it does not skip
import pytensor
import pytensor.tensor as pt
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.fit import family, family_log_likelihood
from gpnoise.fit.posterior import FamilyLogLikelihood, build_model, fit_posterior
from gpnoise.kernels import Matern32, White

TRUTH = {"variance": 1.0, "lengthscale": 2.0, "white_variance": 0.05}


@pytest.fixture(scope="module")
def series():
    times = np.cumsum(np.random.default_rng(0).uniform(0.3, 0.7, 250))
    values = gpnoise.simulate.noise(Matern32(1.0, 2.0) + White(0.05), times, 2, rng=1)
    values[7, 0] = np.nan
    return times, values


@pytest.mark.parametrize("name", ["white", "exponential", "matern32+white", "matern52+white", "rbf+white"])
def test_compiled_op_matches_python_perform_and_gradient(series, name):
    times, values = series
    fam = family(name)
    op = FamilyLogLikelihood(fam, times, values)
    params = pt.dvector("params")
    total, _ = op(params)
    outputs = [total, pytensor.grad(total, params)]
    compiled = pytensor.function([params], outputs, mode="NUMBA")
    python = pytensor.function([params], outputs, mode=pytensor.compile.mode.Mode(linker="py", optimizer="fast_run"))
    rng = np.random.default_rng(3)
    for _ in range(3):
        point = np.exp(rng.normal(size=len(fam.param_names)) * 0.5) * np.array(
            [1.0, 2.0, 0.05, 1.0][: len(fam.param_names)]
        )
        reference_total, reference_grad, _ = family_log_likelihood(fam, point, times, values)
        for function in (compiled, python):
            got_total, got_grad = function(point)
            assert float(got_total) == pytest.approx(reference_total, rel=1e-10)
            np.testing.assert_allclose(got_grad, reference_grad, rtol=1e-9, atol=1e-10)


def test_posterior_run_has_arviz_groups_and_recovers_truth(series):
    times, values = series
    tree = fit_posterior(values, times, "matern32+white", draws=300, tune=300, chains=2, random_seed=4)
    posterior = tree["posterior"]
    for name, value in TRUTH.items():
        draws = posterior[name].values
        assert draws.shape == (2, 300)
        low, high = np.quantile(draws, [0.005, 0.995])
        assert low < value < high, name
    summary = az.summary(tree, var_names=list(TRUTH), round_to="none")
    assert (summary["r_hat"] < 1.05).all()
    log_lik = tree["log_likelihood"]["v"]
    # One missing cell: observed cells along "obs", with their time and axis as coordinates.
    assert log_lik.dims == ("chain", "draw", "obs")
    assert log_lik.shape == (2, 300, values.size - 1)
    assert not np.any((log_lik["time"].values == times[7]) & (log_lik["axis"].values == 0))
    # Pointwise terms sum to the joint log-likelihood of that draw.
    draw = {name: float(posterior[name].values[1, 17]) for name in ("variance", "lengthscale", "white_variance")}
    joint = family_log_likelihood("matern32+white", np.array(list(draw.values())), times, values, False)[0]
    assert float(log_lik.values[1, 17].sum()) == pytest.approx(joint, rel=1e-10)
    np.testing.assert_array_equal(tree["observed_data"]["v"].values, values[~np.isnan(values)])
    loo = az.loo(tree)
    assert np.isfinite(loo.elpd)
    # Posterior predictive ACF check straight from the tree (missing cell mirrored).
    from gpnoise.fit.checks import acf_check

    check = acf_check(tree, values, times, max_lag=10, num_draws=30, rng=0)
    assert check.simulated.shape == (30, 11, 2)
    assert np.all(check.p_value > 0.05)


def test_priors_can_be_overridden(series):
    times, values = series
    model = build_model(values, times, "matern32", priors={"lengthscale": lambda name: pm.Gamma(name, 2.0, 1.0)})
    assert {rv.name for rv in model.free_RVs} == {"variance", "lengthscale"}
    assert model["lengthscale"].owner.op.name == "gamma"
    with pytest.raises(InputError, match="priors: matern32 has no parameter 'alpha'"):
        build_model(values, times, "matern32", priors={"alpha": lambda name: pm.Gamma(name, 2.0, 1.0)})


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"draws": 0}, "draws: expected a positive integer"), ({"sampler": "emcee"}, "sampler: expected")],
)
def test_fit_posterior_rejects_bad_settings(series, kwargs, message):
    times, values = series
    with pytest.raises(InputError, match=message):
        fit_posterior(values, times, "matern32", **kwargs)
