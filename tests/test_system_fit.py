"""Fitting from measurements: a motion model and the noise, through the one Kalman core."""

from __future__ import annotations

import dataclasses
import json
import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pymc as pm
import pytensor
import pytensor.tensor as pt
import pytest
import xarray as xr

import gpnoise
from gpnoise import InputError
from gpnoise.apps.cli import main
from gpnoise.apps.plot import plot_pair
from gpnoise.batch import fit_many
from gpnoise.data.noise_csv import write_noise_csv
from gpnoise.errors import IdentifiabilityWarning
from gpnoise.families import family
from gpnoise.fit.checks import log_correlation
from gpnoise.fit.likelihood import MOTION_PRIOR_VAR, family_log_likelihood, family_loglik, scaling_for, series_inputs
from gpnoise.fit.posterior import build_model, calibration_priors, fit_posterior
from gpnoise.kernels import Exponential, White
from gpnoise.pymc import noise_loglike

MOTIONS = {"random_walk": (gpnoise.random_walk, 1), "constant_velocity": (gpnoise.constant_velocity, 2),
           "constant_acceleration": (gpnoise.constant_acceleration, 3)}  # fmt: skip
NOISE = {"variance": 0.3, "lengthscale": 0.7, "white_variance": 0.05, "w0": 2.0, "Q": 2.0, "period": 3.0}


def _problem(system_name: str, family_name: str, seed: int = 0, length: int = 120):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, 20.0, length))
    fam = family(family_name, system_name)
    params = {name: NOISE.get(name, 0.2) for name in fam.param_names}
    maker, states = MOTIONS[system_name]
    system = maker(**{fam.param_names[-1]: params[fam.param_names[-1]]}, dims=2)
    z = gpnoise.simulate.trajectory(system, t, fam.kernel(params), rng=seed + 1).z + np.array([5.0, -3.0])
    z[rng.random(z.shape) < 0.1] = np.nan
    z[3, 0] = np.nan  # one axis missing only
    return fam, np.array([params[name] for name in fam.param_names]), system, states, t, z


@pytest.mark.parametrize("system_name", list(MOTIONS))
@pytest.mark.parametrize(
    "family_name", ["white", "exponential+white", "matern32+white", "matern52", "sho+white", "matern32*cosine+white"]
)
def test_measurement_likelihood_is_the_augmented_filters(system_name, family_name):
    fam, params, system, states, t, z = _problem(system_name, family_name)
    scaling = scaling_for(fam, t, z)
    # The same prior in the data's units: N(0, 100 (value_scale / time_scale^j)^2) per motion state,
    # centred on each axis' observed mean.
    prior = np.diag([MOTION_PRIOR_VAR * scaling.value_scale**2 / scaling.time_scale ** (2 * j)
                     for _ in range(2) for j in range(states)])  # fmt: skip
    kernel = fam.kernel(dict(zip(fam.param_names, params, strict=True)))
    centred = z - np.nanmean(z, axis=0)
    reference = gpnoise.filter(dataclasses.replace(system, P0=prior), centred, t, noise=kernel, method="augmented")
    total, _, log_pred = family_log_likelihood(fam, params, t, z, with_grad=False)
    assert total == pytest.approx(reference.log_likelihood, rel=1e-10, abs=1e-9)
    np.testing.assert_allclose(log_pred.sum(axis=1), reference.log_pred, rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("system_name", list(MOTIONS))
@pytest.mark.parametrize("family_name", ["white", "exponential+white", "matern32+white", "sho+white",
                                         "exponential*cosine+white"])  # fmt: skip
def test_measurement_gradient_equals_finite_differences(system_name, family_name):
    fam, params, _, _, t, z = _problem(system_name, family_name, seed=3)
    _, grad, _ = family_log_likelihood(fam, params, t, z)

    def central(i: int, step: float) -> float:
        shift = np.zeros(params.size)
        shift[i] = step * params[i]
        upper = family_log_likelihood(fam, params + shift, t, z, with_grad=False)[0]
        lower = family_log_likelihood(fam, params - shift, t, z, with_grad=False)[0]
        return (upper - lower) / (2 * shift[i])

    # Richardson-extrapolated central differences (error O(h^4)); compared in log parameters,
    # relative to the gradient's largest component there.
    numeric = np.array([(4 * central(i, 5e-3) - central(i, 1e-2)) / 3 for i in range(params.size)])
    scale = np.max(np.abs(grad * params))
    # Constant acceleration under the diffuse N(0, 100) prior on three motion states: the likelihood
    # itself carries evaluation noise near 1e-6 nats (the differences scatter by 1e-5 relative as
    # the step shrinks), so there the check can only be 1e-4; it is 1e-6 for the other motions.
    tolerance = 1e-4 if system_name == "constant_acceleration" else 1e-6
    np.testing.assert_allclose(grad * params, numeric * params, rtol=0, atol=tolerance * scale)


def test_fit_ml2_from_measurements_recovers_identifiable_parameters():
    t = np.arange(2000) / 30.0
    system = gpnoise.constant_velocity(accel_var=0.06, dims=3)
    z = gpnoise.simulate.trajectory(system, t, White(1e-4), rng=4).z + 3.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # white noise and motion are separable: no warning
        fit = gpnoise.fit_ml2(z, t, "white", system="constant_velocity")
    assert fit.family == "white | constant_velocity" and set(fit.params) == {"variance", "accel_var"}
    assert fit.params["variance"] == pytest.approx(1e-4, rel=0.1)
    assert fit.params["accel_var"] == pytest.approx(0.06, rel=0.25)
    truth = family_log_likelihood(family("white", "constant_velocity"), np.array([1e-4, 0.06]), t, z, False)[0]
    assert fit.log_likelihood >= truth - 1e-6  # the optimiser reached at least the truth's likelihood


def test_fit_ml2_warns_on_the_noise_motion_ridge():
    t = np.arange(800) / 30.0
    kernel = Exponential(variance=6e-5, lengthscale=0.4) + White(variance=1e-6)
    z = gpnoise.simulate.trajectory(gpnoise.constant_velocity(accel_var=0.06, dims=3), t, kernel, rng=3).z
    with pytest.warns(IdentifiabilityWarning, match="not identified|spans a factor"):
        gpnoise.fit_ml2(z, t, "exponential+white", system="constant_velocity")


def test_noise_loglike_with_a_system_is_the_measurement_likelihood():
    fam, params, _, _, t, z = _problem("constant_velocity", "exponential+white", seed=5)
    symbols = [pt.dscalar(name) for name in fam.param_names]
    with pm.Model():
        term = noise_loglike("z", z, t, "exponential+white", system="constant_velocity",
                             **dict(zip(fam.param_names, symbols, strict=True)))  # fmt: skip
    total, *grad = pytensor.function(symbols, [term, *pytensor.grad(term, symbols)])(*params)
    expected, expected_grad, _ = family_log_likelihood(fam, params, t, z)
    assert total == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(grad, expected_grad, rtol=1e-10)


@pytest.mark.short_chains
@pytest.mark.slow
def test_fit_posterior_from_measurements_and_a_calibration_prior():
    fam, _, _, _, t, z = _problem("random_walk", "exponential+white", seed=6, length=150)
    tree = fit_posterior(z, t, "exponential+white", system="random_walk", draws=150, tune=150, chains=2,
                         random_seed=1)  # fmt: skip
    assert set(fam.param_names) <= set(tree["posterior"].data_vars)
    assert tree.attrs["gpnoise_system"] == "random_walk"
    assert tree["log_likelihood"]["v"].shape[:2] == (2, 150)
    # calibration prior: log-normal by moments of the earlier posterior, widened on request
    priors = calibration_priors(tree, widen=2.0)
    model = build_model(z, t, "exponential+white", priors=tree, system="random_walk")
    assert {rv.name for rv in model.free_RVs} == set(fam.param_names)
    with pm.Model():
        prior = priors["variance"]("variance")
        draws = pm.draw(prior, draws=4000, random_seed=0)
    logs = np.log(tree["posterior"]["variance"].values.ravel())
    assert np.log(draws).mean() == pytest.approx(logs.mean(), abs=0.1)
    assert np.log(draws).std() == pytest.approx(2.0 * logs.std(), rel=0.1)
    with pytest.raises(InputError, match="expected a dict of prior factories or a DataTree"):
        calibration_priors({"variance": 1.0})
    # identifiability, said out loud: the log-scale correlation, and the pair plot that shows it
    corr = log_correlation(tree)
    assert list(corr.index) == list(fam.param_names)
    logs = np.log([tree["posterior"][name].values.ravel() for name in ("variance", "position_var")])
    assert corr.loc["variance", "position_var"] == pytest.approx(np.corrcoef(logs)[0, 1], rel=1e-12)
    ax = plot_pair(tree)
    assert ax.get_ylabel() == "position_var" and ax.get_xscale() == "log"
    assert f"{corr.loc['variance', 'position_var']:+.2f}" in ax.get_title()
    plt.close(ax.figure)


def test_fit_many_and_the_cli_take_a_system(tmp_path, capsys):
    _, _, _, _, t, z = _problem("constant_velocity", "white", seed=7, length=300)
    table = fit_many([("run", t, z)], ["white"], client="serial", system="constant_velocity")
    assert table.loc[0, "system"] == "constant_velocity" and table.loc[0, "error"] == ""
    fit = gpnoise.fit_ml2(z, t, "white", system="constant_velocity")
    assert table.loc[0, "accel_var"] == fit.params["accel_var"]
    write_noise_csv(tmp_path / "z.csv", t, z, axes=("x", "y"))
    assert main(["fit", str(tmp_path / "z.csv"), "--kernel", "white", "--system", "constant_velocity", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["system"] == "constant_velocity"
    assert payload["params"]["accel_var"] == pytest.approx(fit.params["accel_var"], rel=1e-12)
    assert main(["fit", str(tmp_path / "z.csv"), "--prior", str(tmp_path / "none.nc"), "--method", "map"]) == 2
    assert "--prior: no such file" in capsys.readouterr().err
    # white data: the exponential part's variance is undetermined, and fit_ml2 says so
    with warnings.catch_warnings():
        warnings.simplefilter("default")  # the CLI prints warnings as one line each
        code = main(["compare", str(tmp_path / "z.csv"), "--kernels", "white,exponential+white", "--system",
                     "constant_velocity", "--json"])  # fmt: skip
    assert code == 0
    out, err = capsys.readouterr()
    assert "gpnoise compare: warning: fit_ml2: the noise variance's Laplace 95% interval" in err
    assert "barely determine it" in err
    ranked = json.loads(out)
    with pytest.warns(IdentifiabilityWarning):
        direct = gpnoise.compare(z, t, ["white", "exponential+white"], system="constant_velocity")
    assert [row["kernel"] for row in ranked] == list(direct.index)
    assert ranked[0]["elpd"] == pytest.approx(float(direct["elpd"].iloc[0]), rel=1e-12)


def test_system_input_errors():
    with pytest.raises(InputError, match="system: expected one of random_walk"):
        family("white", "bicycle")
    with pytest.raises(InputError, match="needs a state-space family; rationalquadratic has none"):
        family("rationalquadratic", "constant_velocity")
    t = np.arange(10.0)
    with pytest.raises(InputError, match="z: every observed value is constant"):
        gpnoise.fit_ml2(np.ones((10, 1)), t, "white", system="random_walk")
    with pytest.raises(InputError, match="z: every value is missing"):
        gpnoise.fit_ml2(np.full((10, 2), np.nan), t, "white", system="random_walk")
    with pytest.raises(InputError, match="z: every value is missing"):
        gpnoise.fit_posterior(np.full((10, 2), np.nan), t, "exponential", system="constant_velocity")
    other = xr.DataTree.from_dict({"posterior": xr.Dataset({"alpha": (("chain", "draw"), np.ones((1, 5)))})})
    with pytest.raises(InputError, match=r"posterior has none of exponential \| constant_velocity's parameters"):
        build_model(np.ones((10, 1)) * np.arange(10.0)[:, None], t, "exponential", other, "constant_velocity")
    with pytest.raises(InputError, match=r"z: expected 2 columns \(the rows of H\), got shape \(10, 3\)"):
        gpnoise.filter(gpnoise.constant_velocity(dims=2), np.zeros((10, 3)), t, noise=White(1.0))


@pytest.mark.parametrize("system_name", list(MOTIONS))
@pytest.mark.parametrize("family_name", ["exponential+white", "matern32", "sho+white"])
def test_filter_draws_propagates_noise_and_motion_draws(system_name, family_name):
    fam, params, _, states, t, z = _problem(system_name, family_name)
    rng = np.random.default_rng(5)
    spread = np.exp(0.3 * rng.standard_normal((params.size, 3)))
    draws = {name: params[i] * spread[i] for i, name in enumerate(fam.param_names)}
    out = gpnoise.filter_draws(system_name, z, t, family_name, draws)
    assert out.mean.shape == (3, t.size, 2 * states)
    for s in range(3):
        theta = np.array([draws[name][s] for name in fam.param_names])
        total, _, log_pred = family_log_likelihood(fam, theta, t, z, with_grad=False)
        # Each draw's filter is the fit's own model: its log-likelihood is the fitted one.
        assert out.log_likelihood[s] == pytest.approx(total, rel=1e-10, abs=1e-9)
        np.testing.assert_allclose(out.result.log_pred[s], log_pred.sum(axis=1), rtol=1e-9, atol=1e-10)
        # ... and equal to the exact filter on the motion model at that draw's intensity.
        motion = maker_at(system_name, theta[-1], states, t, z)
        kernel = fam.kernel(dict(zip(fam.param_names, theta, strict=True)))
        exact = gpnoise.filter(motion, z, t, noise=kernel, method="augmented")
        np.testing.assert_allclose(out.mean[s], exact.mean, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(out.cov[s], exact.cov, rtol=1e-9, atol=1e-12)
    # A posterior DataTree of a measurement fit carries its system: no name needed.
    from gpnoise.fit.posterior import posterior_tree

    tree = posterior_tree(fam, {name: values[None] for name, values in draws.items()}, t, z)
    tree.attrs["gpnoise_system"] = system_name
    from_tree = gpnoise.filter_draws(None, z, t, family_name, tree)
    np.testing.assert_array_equal(from_tree.mean, out.mean)
    assert set(from_tree.params) == set(fam.param_names)
    mixture = from_tree.mixture()
    assert mixture.cov.shape == (t.size, 2 * states, 2 * states)


def maker_at(system_name: str, intensity: float, states: int, t, z):
    """The motion model that measurement fits assume (prior centred on each axis' mean), built by hand."""
    fam = family("white", system_name)
    scaling = scaling_for(fam, t, z)
    maker, _ = MOTIONS[system_name]
    base = maker(**{fam.param_names[-1]: intensity}, dims=2)
    prior = np.diag([MOTION_PRIOR_VAR * scaling.value_scale**2 / scaling.time_scale ** (2 * j)
                     for _ in range(2) for j in range(states)])  # fmt: skip
    x0 = np.zeros(2 * states)
    x0[0::states] = np.nanmean(z, axis=0)
    return gpnoise.ContinuousLinear(A=base.A, L=base.L, Qc=base.Qc, H=base.H, x0=x0, P0=prior)


def test_filter_draws_of_a_measurement_fit_errors():
    fam, params, system, _, t, z = _problem("constant_velocity", "exponential+white")
    draws = {name: np.array([value]) for name, value in zip(fam.param_names, params, strict=True)}
    with pytest.raises(InputError, match="draws carry accel_var"):
        gpnoise.filter_draws(system, z, t, "exponential+white", draws)  # motion draws would be dropped
    with pytest.raises(InputError, match="pass system=None"):
        gpnoise.filter_draws(system, z, t, family("exponential+white", "constant_velocity"), draws)
    with pytest.raises(InputError, match="motion models disagree"):
        gpnoise.filter_draws("random_walk", z, t, family("exponential+white", "constant_velocity"), draws)
    with pytest.raises(InputError, match="does not propagate motion draws"):
        gpnoise.filter_draws("constant_velocity", z, t, "exponential+white", draws, method="paper")
    with pytest.raises(InputError, match="needs accel_var"):
        gpnoise.filter_draws("constant_velocity", z, t, "exponential+white", {k: draws[k] for k in fam.noise_names})
    with pytest.raises(InputError, match="give a LinearGaussian"):
        gpnoise.filter_draws(None, z, t, "exponential+white", {k: draws[k] for k in fam.noise_names})


@pytest.mark.parametrize(
    "family_name", ["white", "exponential+white", "matern32+white", "matern52+white", "sho+white", "matern32*cosine"]
)
def test_constant_acceleration_gradient_to_1e6_under_a_prior_that_keeps_the_likelihood_smooth(family_name):
    # The same compiled gradient as under the diffuse prior, checked where the likelihood carries no
    # ~1e-6-nat evaluation noise (motion prior N(0, I) in the series' units): 1e-6 like the other motions.
    # Matern-5/2 without a white part stays noisy even so (its innovations are nearly deterministic:
    # central differences scatter by 1e-4 as the step shrinks), so it keeps the 1e-4 check above.
    fam, params, _, _, t, z = _problem("constant_acceleration", family_name, seed=3)
    scaling = scaling_for(fam, t, z)
    theta = params / scaling.factors(fam)
    gaps, gap, values = series_inputs(scaling.times, scaling.values)

    def value(point: np.ndarray, with_grad: bool = False):
        return family_loglik(fam.code, fam.nugget, point, gaps, gap, values, with_grad, fam.motion, 1.0)

    _, grad, _ = value(theta, True)

    def central(i: int, step: float) -> float:
        shift = np.zeros(theta.size)
        shift[i] = step * theta[i]
        return (value(theta + shift)[0] - value(theta - shift)[0]) / (2 * shift[i])

    numeric = np.array([(4 * central(i, 5e-3) - central(i, 1e-2)) / 3 for i in range(theta.size)])
    scale = np.max(np.abs(grad * theta))
    np.testing.assert_allclose(grad * theta, numeric * theta, rtol=0, atol=1e-6 * scale)


@pytest.mark.short_chains
@pytest.mark.slow
def test_nutpie_samples_the_same_measurement_posterior_as_pymc():
    fam, _, _, _, t, z = _problem("constant_velocity", "exponential+white", seed=4, length=150)
    settings = {"system": "constant_velocity", "draws": 400, "tune": 400, "chains": 2, "random_seed": 9}
    trees = {name: fit_posterior(z, t, "exponential+white", sampler=name, **settings) for name in ("pymc", "nutpie")}
    assert set(trees["nutpie"].children) >= {"posterior", "sample_stats", "log_likelihood", "observed_data"}
    assert trees["nutpie"].attrs["gpnoise_system"] == "constant_velocity"
    for name in fam.param_names:
        logs = {sampler: np.log(tree["posterior"][name].values.ravel()) for sampler, tree in trees.items()}
        spread = np.std(logs["pymc"])
        # Both are MCMC estimates of one posterior (effective sizes of some hundreds): their means of
        # the log parameter agree to a third of its posterior sd, and so do the sds themselves.
        assert abs(np.mean(logs["nutpie"]) - np.mean(logs["pymc"])) < 0.35 * spread, name
        assert np.std(logs["nutpie"]) == pytest.approx(spread, rel=0.3), name
