"""The posterior mode and the Laplace posterior: against PyMC's find_MAP, NUTS, and as a DataTree."""

from __future__ import annotations

import json
import math

import arviz as az
import numpy as np
import pymc as pm
import pytest

import gpnoise
from gpnoise.apps.cli import main
from gpnoise.data import write_noise_csv
from gpnoise.errors import InputError
from gpnoise.fit.laplace import fit_laplace, fit_map, laplace_covariance, negative_hessian
from gpnoise.fit.posterior import build_model, fit_posterior
from gpnoise.kernels import Matern32, White

TRUTH = Matern32(1.0, 2.0) + White(0.05)


@pytest.fixture(scope="module")
def series():
    t = 0.1 * np.arange(400)
    return t, gpnoise.simulate.noise(TRUTH, t, 2, rng=11)


def test_the_map_is_pymcs_find_map(series):
    t, v = series
    ours = fit_map(v, t, "matern32+white")
    model = build_model(v, t, "matern32+white")
    theirs = pm.find_MAP(model=model, progressbar=False, return_inferencedata=True, jitter=False)
    assert ours.converged
    for name in ("variance", "lengthscale", "white_variance"):
        their_value = float(np.asarray(theirs["posterior"][name]).ravel()[0])
        np.testing.assert_allclose(ours.params[name], their_value, rtol=1e-4, err_msg=name)
    # the log posterior it reports is the model's own, at the mode
    model = build_model(v, t, "matern32+white")
    point = {f"{name}_log__": math.log(value) for name, value in ours.params.items()}
    np.testing.assert_allclose(ours.log_posterior, float(model.compile_logp(jacobian=False)(point)), rtol=1e-10)
    total = gpnoise.log_likelihood(v, t, ours.kernel).total
    np.testing.assert_allclose(ours.log_likelihood, total, rtol=1e-10)


def test_map_differs_from_ml2_by_the_prior():
    """With few points the prior pulls the mode away from the ML-II corner."""
    t = 0.1 * np.arange(40)
    v = gpnoise.simulate.noise(TRUTH, t, 1, rng=3)
    ml2 = gpnoise.fit_ml2(v, t, "matern32+white")
    mode = fit_map(v, t, "matern32+white")
    assert mode.log_likelihood <= ml2.log_likelihood + 1e-6  # ML-II maximises the likelihood alone
    assert any(abs(math.log(mode.params[n] / ml2.params[n])) > 1e-3 for n in mode.params)


def test_negative_hessian_of_a_gaussian_is_its_precision():
    precision = np.array([[4.0, 1.0], [1.0, 3.0]])
    hessian = negative_hessian(lambda x: -precision @ (x - 1.0), np.array([0.3, -2.0]))
    np.testing.assert_allclose(hessian, precision, rtol=1e-8)


def test_a_singular_hessian_names_the_flat_parameter():
    with pytest.raises(InputError, match="mostly along lengthscale"):
        laplace_covariance(np.array([[2.0, 0.0], [0.0, 0.0]]), ("variance", "lengthscale"))
    with pytest.raises(InputError, match="not positive definite"):
        laplace_covariance(np.array([[1.0, 0.0], [0.0, -1.0]]), ("variance", "lengthscale"))


@pytest.mark.slow
def test_laplace_matches_nuts_on_a_long_series():
    """Gaussian-shaped posterior (T = 3000): Laplace means and sds within Monte Carlo error of NUTS."""
    t = 0.1 * np.arange(3000)
    v = gpnoise.simulate.noise(Matern32(1.0, 2.0), t, 1, rng=5)
    laplace = fit_laplace(v, t, "matern32", draws=1000, chains=4, random_seed=1)
    # 4 chains, sampled longer if they have not converged: at 2 x 1000 the bulk ESS of the variance was 275 and its
    # r_hat 1.010 on one fresh clone, a ConvergenceWarning that depends on rounding.
    nuts = fit_posterior(v, t, "matern32", draws=1000, tune=1000, chains=4, random_seed=2, retries=1)
    summary = az.summary(nuts, var_names=["variance", "lengthscale"], round_to="none")
    for name in ("variance", "lengthscale"):
        a, b = np.log(laplace["posterior"][name].values), np.log(nuts["posterior"][name].values)
        sd = b.std()
        mcse = sd / math.sqrt(float(summary.loc[name, "ess_bulk"]))
        # the means of log theta agree within 4 Monte Carlo standard errors (both samplers) ...
        assert abs(a.mean() - b.mean()) < 4 * math.hypot(mcse, a.std() / math.sqrt(a.size)), name
        # ... and the spreads within 10% (the sd of an sd estimate from ~1000 draws is ~2-3%)
        assert abs(a.std() / sd - 1) < 0.1, name


def test_the_laplace_tree_is_taken_by_arviz_compare_and_filter_draws(series):
    t, v = series
    tree = fit_laplace(v[:200], t[:200], "matern32+white", draws=200, chains=4, random_seed=3)
    assert tree.attrs["gpnoise_method"] == "laplace"
    assert tree["log_likelihood"]["v"].shape == (4, 200, 200, 2)
    summary = az.summary(tree, var_names=["variance", "lengthscale", "white_variance"], round_to="none")
    assert (summary["r_hat"] < 1.02).all()  # independent draws
    np.testing.assert_allclose(tree["laplace"]["covariance"].values, tree["laplace"]["covariance"].values.T)
    system = gpnoise.random_walk(1.0, 2)
    draws = gpnoise.filter_draws(system, v[:200], t[:200], "matern32+white", tree, num_draws=50, random_seed=1)
    assert draws.mean.shape == (50, 200, 2) and np.all(np.isfinite(draws.mixture().mean))
    # seeded: with 200 draws PSIS warns (k-hat > 0.57) for some seeds, and warnings are errors here
    table = gpnoise.compare(v[:200], t[:200], ["white", "matern32+white"], method="laplace", draws=100, chains=2,
                            random_seed=0)  # fmt: skip
    assert table.index[0] == "matern32+white"


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: fit_map(np.zeros(50)), "every observed value is zero"),
        (lambda: fit_map("abc"), "expected real numbers"),
        (lambda: fit_map(np.ones(20), kernel="matern33"), "unknown kernel family"),
        (lambda: fit_laplace(np.random.default_rng(0).standard_normal(30), draws=0), "draws"),
        (lambda: fit_map(np.ones(20), priors={"alpha": None}), "has no parameter 'alpha'"),
    ],
)
def test_bad_input_is_an_input_error(call, message):
    with pytest.raises(InputError, match=message):
        call()


def test_cli_map_and_laplace(series, tmp_path, capsys):
    import xarray as xr

    t, v = series
    path = tmp_path / "n.csv"
    write_noise_csv(path, t[:200], v[:200], ("x", "y"))
    assert main(["fit", str(path), "--kernel", "matern32+white", "--method", "map", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["method"] == "map" and payload["log_posterior"] < payload["log_likelihood"] + 50
    out = tmp_path / "post.nc"
    args = ["fit", str(path), "--kernel", "matern32", "--method", "laplace", "--json", "--draws", "100", "--chains",
            "2", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload["diagnostics"]["sd"]) == {"variance", "lengthscale"}
    assert xr.open_datatree(out)["posterior"]["lengthscale"].shape == (2, 100)


def test_the_unconstrained_mode_is_the_laplace_centre(series):
    t, v = series
    mode = fit_map(v[:150], t[:150], "matern32+white", jacobian=True)
    tree = fit_laplace(v[:150], t[:150], "matern32+white", draws=10, chains=2, random_seed=0)
    centre = np.exp(tree["laplace"]["mean"].values)
    np.testing.assert_allclose([mode.params[n] for n in mode.params], centre, rtol=1e-4)
    natural = fit_map(v[:150], t[:150], "matern32+white")
    assert natural.params["white_variance"] < mode.params["white_variance"]  # the LogNormal's density mode
    with pytest.raises(InputError, match="jacobian"):
        fit_map(v[:150], t[:150], "matern32+white", jacobian="yes")


def test_the_map_kernel_of_the_scaled_model_covers_every_axis(series):
    t, v = series
    scaled = v[:200] * np.array([1.0, 3.0])  # the second axis three times the first
    mode = fit_map(scaled, t[:200], "scaled:matern32+white")
    assert isinstance(mode.kernel, list) and len(mode.kernel) == 2
    assert mode.kernel[1](0.0) / mode.kernel[0](0.0) == pytest.approx(9.0, rel=0.3)
    assert gpnoise.log_likelihood(scaled, t[:200], mode.kernel).total == pytest.approx(mode.log_likelihood, rel=1e-10)


def test_the_acf_check_takes_the_mode_as_a_plug_in_point(series):
    from gpnoise.fit.checks import _draws_from, acf_check

    t, v = series
    mode = fit_map(v[:200], t[:200], "matern32+white")
    fam, draws = _draws_from(mode, None, 3, np.random.default_rng(0), dims=2)
    assert fam.name == "matern32+white" and draws == [dict(mode.params)] * 3
    check = acf_check(mode, v[:200], t[:200], max_lag=5, num_draws=20, rng=1)
    assert check.p_value.shape == (2,) and np.all((check.p_value >= 0) & (check.p_value <= 1))
