"""Filtering over posterior draws: vectorised runs equal single runs; mixtures; calibration diagnostics."""

from __future__ import annotations

import numpy as np
import pytest

import gpnoise
from gpnoise import InputError, diagnostics
from gpnoise.filters.result import FIELDS
from gpnoise.fit import family
from gpnoise.propagation import filter_draws
from gpnoise.system import LinearGaussian

FAMILIES = ["white", "exponential", "matern32+white", "matern52"]


def irregular_system(rng, times):
    gaps = np.diff(times)
    F = np.stack([[[1.0, dt], [0.0, 1.0]] for dt in gaps])
    Q = np.stack([1e-2 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) for dt in gaps])
    return LinearGaussian(F=F, H=[[1.0, 0.0]], Q=Q, x0=[0.0, 0.0], P0=10 * np.eye(2))


def draws_for(fam, rng, size=4):
    params = {name: rng.uniform(0.5, 2.0, size) for name in fam.param_names}
    if "white_variance" in params:
        params["white_variance"] *= 0.05
    return params


def kernel_of(fam, params, s):
    return fam.kernel({name: params[name][s] for name in fam.param_names})


@pytest.mark.parametrize("name", FAMILIES)
@pytest.mark.parametrize(
    ("method", "window"),
    [("augmented", None), ("kalman", None), ("paper", 3), ("paper", None), ("paper_conditioned", 3)],
)
def test_each_draw_equals_a_single_filter_run(name, method, window, rng):
    fam = family(name)
    times = np.cumsum(rng.uniform(0.5, 1.5, 40))
    system = irregular_system(rng, times)
    params = draws_for(fam, rng)
    z = gpnoise.simulate.trajectory(system, times, kernel_of(fam, params, 0), rng=1).z
    z[5] = np.nan
    draws = filter_draws(system, z, times, name, params, method=method, window=window)
    for s in range(4):
        single = gpnoise.filter(system, z, times, noise=kernel_of(fam, params, s), method=method, window=window)
        for field in ("mean", "cov", "predicted_mean", "predicted_cov", "innovation_cov", "log_pred"):
            np.testing.assert_allclose(
                getattr(draws, field)[s], getattr(single, field), rtol=1e-10, atol=1e-10, err_msg=field
            )
        assert draws.log_likelihood[s] == pytest.approx(single.log_likelihood, rel=1e-10)


@pytest.mark.parametrize("name", ["matern32+white", "rbf+white", "rationalquadratic+white", "white"])
def test_ar_draws_equal_single_runs_on_a_regular_grid(name, rng):
    fam = family(name)
    times = np.arange(50.0)
    system = gpnoise.constant_velocity(dt=1.0, accel_var=1e-2, dims=2)
    params = draws_for(fam, rng, 3)
    z = gpnoise.simulate.trajectory(system, times, kernel_of(fam, params, 0), rng=2).z
    z[7, 1] = np.nan
    draws = filter_draws(system, z, times, name, params, method="ar", window=5)
    for s in range(3):
        single = gpnoise.filter(system, z, times, noise=kernel_of(fam, params, s), method="ar", window=5)
        np.testing.assert_allclose(draws.mean[s], single.mean, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(draws.log_pred[s], single.log_pred, rtol=1e-9, atol=1e-9)


def test_parallel_batch_equals_serial_batch(rng):
    from gpnoise.filters.kalman import kalman
    from gpnoise.filters.model import assemble, family_noise, step_classes

    fam = family("matern52+white")
    times = np.cumsum(rng.uniform(0.2, 1.0, 30))
    system = gpnoise.constant_velocity(accel_var=0.1, dims=3)
    params = draws_for(fam, rng, 5)
    z = gpnoise.simulate.trajectory(system, times, kernel_of(fam, params, 0), rng=3).z
    z[4, 0] = np.nan
    z[9] = np.nan
    classes = step_classes(system, times)
    model = assemble(system, classes, [family_noise(fam, params, classes)] * 3)
    parallel, serial = kalman(model, z[None], keep=-1, parallel=True), kalman(model, z[None], keep=-1)
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(parallel.result, field), getattr(serial.result, field), err_msg=field)
    np.testing.assert_array_equal(parallel.predicted_z, serial.predicted_z)


def test_mixture_moments_by_the_law_of_total_covariance(rng):
    fam = family("matern32+white")
    times = np.arange(30.0)
    system = gpnoise.constant_velocity()
    params = draws_for(fam, rng, 6)
    z = gpnoise.simulate.trajectory(system, times, kernel_of(fam, params, 0), rng=4).z
    draws = filter_draws(system, z, times, fam, params)
    for weights in (None, "likelihood"):
        mix = draws.mixture(weights)
        w = np.full(6, 1 / 6) if weights is None else np.exp(draws.log_likelihood - draws.log_likelihood.max())
        w = w / w.sum()
        for k in (0, 13, 29):
            mean = sum(w[s] * draws.mean[s, k] for s in range(6))
            cov = sum(
                w[s] * (draws.cov[s, k] + np.outer(draws.mean[s, k] - mean, draws.mean[s, k] - mean)) for s in range(6)
            )
            np.testing.assert_allclose(mix.mean[k], mean, rtol=1e-12)
            np.testing.assert_allclose(mix.cov[k], cov, rtol=1e-12)
            # Bayes' rule step by step: weights w_s p(z_<k | theta_s), normalised
            prior = np.array([w[s] * np.exp(draws.log_pred[s, :k].sum()) for s in range(6)])
            density = sum(prior[s] * np.exp(draws.log_pred[s, k]) for s in range(6)) / prior.sum()
            assert mix.log_pred[k] == pytest.approx(np.log(density), rel=1e-10)
        # ... so the mixture's log-likelihood is that of the model average
        average = np.log(np.sum(w * np.exp(draws.log_likelihood - draws.log_likelihood.max())))
        assert mix.log_likelihood == pytest.approx(average + draws.log_likelihood.max(), rel=1e-10)
    one = filter_draws(system, z, times, fam, {k: v[:1] for k, v in params.items()}).mixture()
    np.testing.assert_allclose(one.cov, draws.cov[0], rtol=1e-12)  # one draw: the plug-in


def test_params_from_a_posterior_datatree_and_named_dims(rng):
    import xarray as xr

    fam = family("matern32+white")
    shape = (2, 5)
    posterior = xr.Dataset(
        {
            name: (("chain", "draw"), rng.uniform(0.5, 1.5, shape) * (0.05 if name == "white_variance" else 1))
            for name in fam.param_names
        },
        coords={"chain": [0, 1], "draw": np.arange(5)},
    )
    tree = xr.DataTree.from_dict({"posterior": posterior})
    times = np.arange(20.0)
    system = gpnoise.constant_velocity()
    z = gpnoise.simulate.trajectory(
        system, times, kernel_of(fam, {k: posterior[k].values.ravel() for k in fam.param_names}, 0), rng=5
    ).z
    draws = filter_draws(system, z, times, fam, tree)
    assert draws.num_draws == 10
    single = gpnoise.filter(
        system, z, times, noise=fam.kernel({k: float(posterior[k].values[1, 3]) for k in fam.param_names})
    )
    np.testing.assert_allclose(draws.mean[8], single.mean, rtol=1e-10)  # chain 1, draw 3
    data = draws.to_dataset()
    assert data["mean"].dims == ("chain", "draw", "time", "state")
    assert data["mean"].shape == (2, 5, 20, 2)
    np.testing.assert_allclose(data["mean"].values[1, 3], single.mean, rtol=1e-10)
    thinned = filter_draws(system, z, times, fam, tree, num_draws=4, random_seed=0)
    assert thinned.num_draws == 4
    chunked = filter_draws(system, z, times, fam, tree, chunk_size=3)
    np.testing.assert_array_equal(chunked.mean, draws.mean)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"params": {"variance": [1.0, 2.0], "lengthscale": [1.0]}}, "equal lengths"),
        ({"params": {"variance": [1.0]}}, "needs lengthscale"),
        ({"params": {"variance": [-1.0], "lengthscale": [1.0]}}, "variance must be positive"),
        ({"method": "exact"}, "method: expected one of augmented, ar, paper, paper_conditioned, kalman"),
        (
            {"kernel": "rationalquadratic", "params": {"variance": [1.0], "lengthscale": [1.0], "alpha": [2.0]}},
            "no exact state-space form",
        ),
        ({"method": "ar"}, "window: the 'ar' method needs"),
        ({"params": [1.0, 2.0]}, "expected a dict of equal-length arrays or a fit_posterior DataTree"),
    ],
)
def test_filter_draws_rejects_bad_input(kwargs, message):
    arguments = {"kernel": "matern32", "params": {"variance": [1.0], "lengthscale": [1.0]}, **kwargs}
    with pytest.raises(InputError, match=message):
        filter_draws(gpnoise.constant_velocity(), np.zeros(10), **arguments)


# --- diagnostics ---------------------------------------------------------------------


def test_ljung_box_matches_statsmodels(rng):
    diagnostic = pytest.importorskip("statsmodels.stats.diagnostic")
    series = np.cumsum(rng.normal(size=300)) * 0.1 + rng.normal(size=300)
    q, p = diagnostics.ljung_box(series, 10)
    expected = diagnostic.acorr_ljungbox(series, lags=[10])
    assert q == pytest.approx(float(expected["lb_stat"].iloc[0]), rel=1e-10)
    assert p == pytest.approx(float(expected["lb_pvalue"].iloc[0]), rel=1e-8)


def test_exact_filter_is_calibrated_and_white_kalman_is_not():
    """Known kernel: exact NEES in its chi-square band over runs; innovations white; Kalman's not."""
    kernel = family("matern32+white").kernel({"variance": 1.0, "lengthscale": 2.0, "white_variance": 0.05})
    system = gpnoise.constant_velocity(dt=0.5, accel_var=0.05)
    times = 0.5 * np.arange(400)
    final_nees = []
    for seed in range(200):
        run = gpnoise.simulate.trajectory(system, times[:60], kernel, rng=seed)
        final_nees.append(diagnostics.nees(gpnoise.filter(system, run.z, times[:60], noise=kernel), run.states)[-1])
    low, high = diagnostics.chi2_band(2, 200, level=0.999)
    assert low < np.mean(final_nees) < high
    run = gpnoise.simulate.trajectory(system, times, kernel, rng=1000)
    exact = diagnostics.evaluate(gpnoise.filter(system, run.z, times, noise=kernel), run.states)
    white = diagnostics.evaluate(gpnoise.filter(system, run.z, times, noise=kernel, method="kalman"), run.states)
    assert exact.loc["ljung_box_p[0]", "value"] > 0.01
    assert white.loc["ljung_box_p[0]", "value"] < 1e-6
    assert exact.loc["nis", "low"] < exact.loc["nis", "value"] < exact.loc["nis", "high"]
    assert abs(exact.loc["coverage0.95[0]", "value"] - 0.95) < 0.05
    assert white.loc["coverage0.95[0]", "value"] < exact.loc["coverage0.95[0]", "value"]


def test_evaluate_works_on_a_mixture(rng):
    fam = family("matern32+white")
    times = np.arange(80.0)
    system = gpnoise.constant_velocity(accel_var=0.01)
    params = {
        "variance": np.array([0.8, 1.0, 1.2]),
        "lengthscale": np.array([1.5, 2.0, 2.5]),
        "white_variance": np.full(3, 0.05),
    }
    run = gpnoise.simulate.trajectory(system, times, kernel_of(fam, params, 1), rng=6)
    table = diagnostics.evaluate(filter_draws(system, run.z, times, fam, params).mixture(), run.states)
    assert {"rmse[0]", "nees", "nis", "coverage0.9[1]", "ljung_box_p[0]"} <= set(table.index)
    assert np.isfinite(table["value"]).all()
    # Ljung-Box on the mixture's whitened innovations, by statsmodels (an independent implementation)
    diagnostic = pytest.importorskip("statsmodels.stats.diagnostic")
    mix = filter_draws(system, run.z, times, fam, params).mixture()
    whitened = mix.innovation[:, 0] / np.sqrt(mix.innovation_cov[:, 0, 0])
    peer = diagnostic.acorr_ljungbox(whitened, lags=[10])
    assert table.loc["ljung_box_q[0]", "value"] == pytest.approx(float(peer["lb_stat"].iloc[0]), rel=1e-10)
    assert table.loc["ljung_box_p[0]", "value"] == pytest.approx(float(peer["lb_pvalue"].iloc[0]), rel=1e-8)
