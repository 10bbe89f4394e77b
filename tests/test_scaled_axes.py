"""Axes with their own scales (axes="scaled"): one variance and white variance per axis, the shape
parameters shared; against dense references built axis by axis, in every layer."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.families import family
from gpnoise.fit.likelihood import dense_log_likelihood, family_log_likelihood, log_likelihood
from tests.conftest import EXACT_RTOL

TRUTH = {"variance_0": 4.0, "variance_1": 1.0, "variance_2": 0.05, "lengthscale": 0.8,
         "white_variance_0": 0.05, "white_variance_1": 0.02, "white_variance_2": 0.002}  # fmt: skip


def scaled_series(base: str = "exponential+white", size: int = 300, seed: int = 1):
    fam = family(base, axes="scaled", dims=3)
    params = {name: TRUTH.get(name, {"period": 2.0, "w0": 3.0, "Q": 2.0}.get(name)) for name in fam.param_names}
    times = np.cumsum(np.random.default_rng(seed).uniform(0.05, 0.2, size))
    values = np.column_stack([gpnoise.simulate.noise(kernel, times, 1, rng=seed + a)[:, 0]
                              for a, kernel in enumerate(fam.kernels(params))])  # fmt: skip
    values[np.random.default_rng(seed + 9).random(values.shape) < 0.05] = np.nan  # missing on some axes only
    return fam, params, times, values


@pytest.mark.parametrize("base", ["exponential+white", "matern32+white", "sho+white", "dense:rbf+white"])
def test_scaled_likelihood_equals_the_dense_reference_axis_by_axis(base):
    fam, params, times, values = scaled_series(base, size=150 if "rbf" in base else 300)
    theta = np.array([params[n] for n in fam.param_names])
    total, grad, log_pred = family_log_likelihood(fam, theta, times, values)
    dense = dense_log_likelihood(values, times, fam.kernels(params))
    assert total == pytest.approx(dense.total, rel=1e-10)
    np.testing.assert_allclose(log_pred, dense.log_pred, atol=1e-8)
    assert log_likelihood(values, times, fam.kernels(params)).total == pytest.approx(total, rel=1e-11)
    for i in range(theta.size):  # Richardson-extrapolated differences in log parameters

        def at(step, i=i):
            shifted = theta.copy()
            shifted[i] *= np.exp(step)
            return family_log_likelihood(fam, shifted, times, values, with_grad=False)[0]

        richardson = (4 * (at(5e-4) - at(-5e-4)) / 1e-3 - (at(1e-3) - at(-1e-3)) / 2e-3) / 3
        assert grad[i] * theta[i] == pytest.approx(richardson, rel=1e-6, abs=1e-6), fam.param_names[i]


def test_equal_scales_give_back_the_shared_model_exactly():
    fam, _, times, values = scaled_series()
    shared = family("exponential+white")
    point = {"variance": 0.7, "lengthscale": 0.8, "white_variance": 0.03}
    equal = {name: point[name.rsplit("_", 1)[0] if name != "lengthscale" else name] for name in fam.param_names}
    scaled_total = family_log_likelihood(fam, np.array([equal[n] for n in fam.param_names]), times, values)[0]
    shared_total = family_log_likelihood(shared, np.array([point[n] for n in shared.param_names]), times, values)[0]
    assert scaled_total == pytest.approx(shared_total, rel=1e-13)


def test_ml2_recovers_per_axis_scales_and_beats_the_shared_model():
    _, params, times, values = scaled_series(size=1500, seed=3)
    scaled = gpnoise.fit_ml2(values, times, "exponential+white", axes="scaled")
    shared = gpnoise.fit_ml2(values, times, "exponential+white")
    assert scaled.family == "scaled:exponential+white" and isinstance(scaled.kernel, list)
    for axis in range(3):
        assert scaled.params[f"variance_{axis}"] == pytest.approx(params[f"variance_{axis}"], rel=0.35)
    assert scaled.params["lengthscale"] == pytest.approx(params["lengthscale"], rel=0.3)
    assert scaled.log_likelihood > shared.log_likelihood + 100
    by_name = gpnoise.fit_ml2(values, times, "scaled:exponential+white")
    assert by_name.log_likelihood == pytest.approx(scaled.log_likelihood, rel=1e-9)


def test_fr1_xyz_per_axis_scales_raise_the_likelihood():
    """The issue's measurement: exponential kernel, shared lengthscale, ML in-sample on fr1_xyz."""
    series = gpnoise.data.fr1_xyz_error()
    shared = gpnoise.fit_ml2(series.error, series.t, "exponential")
    scaled = gpnoise.fit_ml2(series.error, series.t, "exponential", axes="scaled")
    assert shared.log_likelihood == pytest.approx(10161.0, abs=1.0)
    assert scaled.log_likelihood == pytest.approx(10386.0, abs=1.0)


@pytest.mark.short_chains
@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded, use of fork:DeprecationWarning")
@pytest.mark.slow
def test_posterior_filter_draws_and_compare_run_the_scaled_model():
    import arviz as az

    fam, params, times, values = scaled_series(size=200, seed=5)
    tree = gpnoise.fit_posterior(values, times, "exponential+white", axes="scaled", draws=300, tune=300,
                                 chains=2, random_seed=2)  # fmt: skip
    table = gpnoise.compare(values, times, ["exponential+white", "scaled:exponential+white"])
    assert tree.attrs["gpnoise_family"] == "scaled:exponential+white"
    for axis in range(3):
        draws = np.asarray(tree["posterior"][f"variance_{axis}"].values).ravel()
        low, high = np.quantile(draws, [0.005, 0.995])
        assert low <= params[f"variance_{axis}"] <= high
    assert float(az.rhat(tree["posterior"])["lengthscale"]) < 1.05
    assert table.index[0] == "scaled:exponential+white"
    # Each draw filters each axis with its own kernel: equal to gpnoise.filter with the per-axis list.
    system = gpnoise.constant_velocity(accel_var=0.5, dims=3)
    z = gpnoise.simulate.trajectory(system, times, fam.kernels(params), rng=7).z
    out = gpnoise.filter_draws(system, z, times, "scaled:exponential+white", tree, num_draws=3, random_seed=1)
    for s in range(3):
        point = {name: float(out.params[name][s]) for name in fam.param_names}
        single = gpnoise.filter(system, z, times, noise=fam.kernels(point))
        np.testing.assert_allclose(out.result.mean[s], single.mean, rtol=1e-9, atol=1e-12)
        assert out.result.log_likelihood[s] == pytest.approx(single.log_likelihood, rel=EXACT_RTOL)


def test_scaled_measurement_fit_is_the_augmented_filter_with_per_axis_kernels():
    fam = family("exponential+white", "constant_velocity", axes="scaled", dims=2)
    times = np.cumsum(np.random.default_rng(2).uniform(0.05, 0.2, 150))
    point = {"variance_0": 0.02, "variance_1": 0.001, "lengthscale": 0.5, "white_variance_0": 1e-3,
             "white_variance_1": 1e-4, "accel_var": 0.3}  # fmt: skip
    run = gpnoise.simulate.trajectory(gpnoise.constant_velocity(accel_var=0.3, dims=2), times, fam.kernels(point),
                                      rng=3)  # fmt: skip
    theta = np.array([point[n] for n in fam.param_names])
    total, _, _ = family_log_likelihood(fam, theta, times, run.z)
    system = gpnoise.fit.likelihood.measurement_system(fam, times, run.z)
    scaled = gpnoise.ContinuousLinear(A=system.A, L=system.L, Qc=0.3 * np.asarray(system.Qc), H=system.H,
                                      x0=system.x0, P0=system.P0)  # fmt: skip
    assert gpnoise.filter(scaled, run.z, times, noise=fam.kernels(point)).log_likelihood == pytest.approx(
        total, rel=1e-10
    )


@pytest.mark.slow
def test_cli_fits_the_scaled_model(tmp_path):
    from gpnoise.data import write_noise_csv

    _, _, times, values = scaled_series(size=200, seed=8)
    path = tmp_path / "noise.csv"
    write_noise_csv(path, times, values, ("x", "y", "z"))
    done = subprocess.run([sys.executable, "-m", "gpnoise.apps.cli", "fit", str(path), "--kernel", "exponential+white",
                           "--axes", "scaled", "--json"], capture_output=True, text=True, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    payload = json.loads(done.stdout)
    assert payload["kernel"] == "scaled:exponential+white"
    assert {"variance_0", "variance_1", "variance_2", "lengthscale"} <= set(payload["params"])


def test_bad_axes_input_is_refused():
    with pytest.raises(InputError, match="axes: expected one of shared, scaled"):
        family("exponential", axes="diagonal")
    with pytest.raises(InputError, match="needs the number of axes"):
        family("scaled:exponential")
    fam = family("exponential", axes="scaled", dims=3)
    with pytest.raises(InputError, match="built for 3 axes; the series has 2"):
        family_log_likelihood(fam, np.ones(4), np.arange(10.0), np.zeros((10, 2)))
