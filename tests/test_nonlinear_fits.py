"""A NonlinearSystem's noise beyond one filter run: step by step (OnlineFilter), over posterior draws
(filter_draws), as a likelihood (log_likelihood) and fitted (fit_ml2, fit_map, fit_laplace, fit_posterior).

The oracles: the batch EKF/UKF (bit for bit); the exact augmented likelihood and its exact gradient on a linear
system written as a NonlinearSystem; the noise series' own exact fits when the state is known (P0 -> 0, h = x,
so z is the noise)."""

from __future__ import annotations

import warnings

import numpy as np
import pymc as pm
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.errors import ConvergenceWarning
from gpnoise.families.registry import family
from gpnoise.fit.fused import fused_log_likelihood
from gpnoise.fit.nonlinear import NonlinearNoise
from gpnoise.kernels import Exponential, Matern32, White

BEACON = np.array([10.0, 0.0])


def _range_bearing() -> gpnoise.NonlinearSystem:
    return gpnoise.NonlinearSystem(
        f=lambda x, dt: np.array([x[0] + dt * x[2], x[1] + dt * x[3], x[2], x[3]]),
        h=lambda x: np.array([np.hypot(*(x[:2] - BEACON)), np.arctan2(x[1] - BEACON[1], x[0] - BEACON[0])]),
        Q=lambda dt: 0.01 * dt * np.eye(4), x0=[0.0, 5.0, 1.0, 0.0], P0=np.eye(4))  # fmt: skip


def _stream(rng, steps: int = 60):
    t = np.cumsum(rng.uniform(0.5, 1.5, steps))
    z = np.c_[np.hypot(t - 10.0, 5.0), np.arctan2(5.0, t - 10.0)] + 0.05 * rng.normal(size=(steps, 2))
    z[5, 0] = np.nan
    z[9] = np.nan
    return t, z


def _known_state() -> gpnoise.NonlinearSystem:
    """x = 0 known exactly (P0 = 1e-14, no motion) and h(x) = x: z is the noise series itself."""
    return gpnoise.NonlinearSystem(f=lambda x, dt: x, h=lambda x: x, Q=np.zeros((1, 1)), x0=[0.0], P0=[[1e-14]])


NOISE = [Matern32(0.01, 20.0) + White(1e-3), Exponential(0.01, 3.0) + White(1e-3)]


@pytest.mark.parametrize("method", ["ekf", "iekf", "ukf"])
def test_the_online_filter_of_a_nonlinear_system_is_the_batch_filter_bit_for_bit(method, rng):
    system = _range_bearing()
    t, z = _stream(rng)
    batch = gpnoise.filter(system, z, t, noise=NOISE, method=method)
    online = gpnoise.OnlineFilter(system, NOISE, method=method)
    for k in range(t.size):
        online.step(t[k], z[k])
        np.testing.assert_array_equal(online.mean, batch.mean[k])
        np.testing.assert_array_equal(online.cov, batch.cov[k])
        np.testing.assert_array_equal(online.innovation, batch.innovation[k])
    assert online.log_likelihood == pytest.approx(batch.log_likelihood, rel=1e-13)
    assert repr(online).startswith(f"OnlineFilter({method}, ")
    one = gpnoise.OnlineFilter(system, Exponential(0.01, 3.0), method=method)  # one kernel for both axes: m from h
    assert one.step(t[0], z[0]).mean.shape == (4,)


def test_the_online_filter_refuses_a_method_that_does_not_fit_the_system():
    with pytest.raises(InputError, match=r"^method: a NonlinearSystem runs through 'ekf', 'iekf' or 'ukf'"):
        gpnoise.OnlineFilter(_range_bearing(), NOISE)
    with pytest.raises(InputError, match=r"^method: 'ekf' filters a gpnoise.NonlinearSystem, not a ContinuousLinear"):
        gpnoise.OnlineFilter(gpnoise.random_walk(0.1), Exponential(1.0, 1.0), method="ekf")
    with pytest.raises(InputError, match=r"^noise: expected a Kernel or a list of 2 Kernels"):
        gpnoise.OnlineFilter(_range_bearing(), NOISE * 2, method="ekf")


@pytest.mark.parametrize("method", ["ekf", "iekf", "ukf"])
def test_filter_draws_of_a_nonlinear_system_are_its_filter_per_draw(method, rng):
    system = _range_bearing()
    t, z = _stream(rng, 40)
    params = {"variance": [0.01, 0.02], "lengthscale": [20.0, 10.0], "white_variance": [1e-3, 2e-3]}
    draws = gpnoise.filter_draws(system, z, t, "matern32+white", params, method=method)
    assert draws.method == method and draws.mean.shape == (2, 40, 4) and draws.predicted_z.shape == (2, 40, 2)
    for s in range(2):
        kernel = Matern32(params["variance"][s], params["lengthscale"][s]) + White(params["white_variance"][s])
        one = gpnoise.filter(system, z, t, noise=kernel, method=method)
        np.testing.assert_array_equal(draws.mean[s], one.mean)
        assert draws.log_likelihood[s] == one.log_likelihood
        if method == "iekf":  # its innovation is linearised at its last iterate; zhat is the prediction's
            np.testing.assert_array_equal(draws.predicted_z[s, 0], system.h(system.prior_mean))  # s^- = 0 at first
        else:
            observed = ~np.isnan(z)  # without a residual function, zhat = z - innovation where z is observed
            np.testing.assert_allclose(draws.predicted_z[s][observed], (z - one.innovation)[observed], rtol=1e-12)
    assert np.isfinite(draws.predicted_z).all()  # the missing axes' predictions too
    mixed = draws.mixture()
    assert np.isfinite(mixed.innovation_cov).all() and mixed.mean.shape == (40, 4)


def test_filter_draws_refuses_what_a_nonlinear_filter_cannot_propagate(rng):
    t, z = _stream(rng, 10)
    params = {"variance": [0.01], "lengthscale": [2.0]}
    with pytest.raises(InputError, match=r"^method: a NonlinearSystem propagates draws through 'ekf', 'iekf' or 'ukf'"):
        gpnoise.filter_draws(_range_bearing(), z, t, "matern32", params)
    with pytest.raises(InputError, match=r"^kernel: the 'ekf' filter augments one shared state-space kernel per axis"):
        gpnoise.filter_draws(_range_bearing(), z, t, "rationalquadratic", {**params, "alpha": [1.0]}, method="ekf")


@pytest.mark.parametrize("method", ["ekf", "iekf", "ukf"])
def test_log_likelihood_of_a_nonlinear_system_is_its_filters(method, rng):
    system = _range_bearing()
    t, z = _stream(rng, 30)
    likelihood = gpnoise.log_likelihood(z, t, NOISE, system=system, method=method)
    result = gpnoise.filter(system, z, t, noise=NOISE, method=method)
    assert likelihood.total == result.log_likelihood and likelihood.likelihood == f"{method} approximation"
    np.testing.assert_array_equal(likelihood.log_pred, result.log_pred)
    with pytest.raises(
        InputError, match=r"^method: a NonlinearSystem's likelihood is the 'ekf', 'iekf' or 'ukf' filter's"
    ):
        gpnoise.log_likelihood(z, t, NOISE, system=system)
    with pytest.raises(InputError, match=r"^system: log_likelihood takes a gpnoise.NonlinearSystem's measurements"):
        gpnoise.log_likelihood(z, t, NOISE, system=gpnoise.random_walk(1.0), method="ekf")


@pytest.mark.parametrize("method", ["ekf", "ukf"])
def test_on_a_linear_system_the_difference_gradient_is_the_exact_gradient(method, rng):
    """The EKF/UKF likelihood of a linear system is the exact one; its central-difference gradient agrees with
    the one core's exact gradient (fused_log_likelihood) to the differences' truncation error."""
    linear = gpnoise.constant_velocity(accel_var=0.3, dims=1, prior_var=4.0)
    t = np.cumsum(rng.uniform(0.05, 0.3, 80))
    kernel = Matern32(0.2, 0.8) + White(0.01)
    z = gpnoise.simulate.trajectory(linear, t, kernel, rng=3).z
    exact, exact_grad = fused_log_likelihood(linear, [gpnoise.Sensor("z", t, z, H=linear.H, noise=kernel)])
    nonlinear = gpnoise.NonlinearSystem(f=lambda x, dt: linear.at(dt).F @ x, h=lambda x: linear.H @ x,
                                        Q=lambda dt: linear.at(dt).Q, x0=linear.x0, P0=linear.P0)  # fmt: skip
    problem = NonlinearNoise(nonlinear, method, family("matern32+white"), t, z)
    total, grad, log_pred = problem.log_likelihood(np.array([0.2, 0.8, 0.01]))
    assert total == pytest.approx(exact, rel=1e-10) and log_pred.shape == (80,)
    np.testing.assert_allclose(grad, exact_grad, rtol=1e-6, atol=1e-6 * np.abs(exact_grad).max())


def test_fit_ml2_of_a_known_state_is_the_noise_series_fit(rng):
    """With the state known and h(x) = x, z is the noise series: the EKF's ML-II is the series' exact ML-II."""
    t = np.arange(200.0)
    v = gpnoise.simulate.noise(Exponential(0.5, 4.0), t, rng=4)
    exact = gpnoise.fit_ml2(v, t, "exponential")
    fit = gpnoise.fit_ml2(v, t, Exponential(0.3, 2.0), system=_known_state(), method="ekf", restarts=1)
    assert fit.likelihood == "ekf approximation" and exact.likelihood == "exact"
    assert fit.log_likelihood == pytest.approx(exact.log_likelihood, abs=1e-6)
    for name in ("variance", "lengthscale"):
        assert fit.params[name] == pytest.approx(exact.params[name], rel=1e-3)
    assert fit.log_pred.shape == (200,)
    with pytest.raises(InputError, match=r"^method: a NonlinearSystem's noise fits through 'ekf', 'iekf' or 'ukf'"):
        gpnoise.fit_ml2(v, t, "exponential", system=_known_state())
    with pytest.raises(InputError, match=r"^method: only a gpnoise.NonlinearSystem's fit takes a filter"):
        gpnoise.fit_ml2(v, t, "exponential", method="ekf")
    with pytest.raises(InputError, match=r"^z: the system's h returns 1 values, z has 2 columns"):
        gpnoise.fit_ml2(np.c_[v, v], t, "exponential", system=_known_state(), method="ekf")


def _priors():
    return {"variance": lambda name: pm.LogNormal(name, mu=-0.5, sigma=1.0),
            "lengthscale": lambda name: pm.LogNormal(name, mu=1.0, sigma=1.0)}  # fmt: skip


def test_fit_map_and_laplace_of_a_known_state_are_the_noise_series_fits():
    t = np.arange(120.0)
    v = gpnoise.simulate.noise(Exponential(0.5, 4.0), t, rng=5)
    exact = gpnoise.fit_map(v, t, "exponential", priors=_priors())
    mode = gpnoise.fit_map(v, t, "exponential", priors=_priors(), system=_known_state(), method="ekf")
    assert mode.likelihood == "ekf approximation"
    assert mode.log_posterior == pytest.approx(exact.log_posterior, abs=1e-5)
    for name in ("variance", "lengthscale"):
        assert mode.params[name] == pytest.approx(exact.params[name], rel=1e-3)
    reference = gpnoise.fit_laplace(v, t, "exponential", priors=_priors(), draws=20, chains=2, random_seed=0)
    tree = gpnoise.fit_laplace(v, t, "exponential", priors=_priors(), draws=20, chains=2, random_seed=0,
                               system=_known_state(), method="ekf")  # fmt: skip
    assert tree.attrs["gpnoise_likelihood"] == "ekf approximation"
    np.testing.assert_allclose(tree["laplace"]["mean"].values, reference["laplace"]["mean"].values, atol=1e-3)
    np.testing.assert_allclose(tree["laplace"]["covariance"].values, reference["laplace"]["covariance"].values,
                               rtol=1e-2, atol=1e-4)  # fmt: skip
    assert tree["log_likelihood"]["v"].dims == ("chain", "draw", "time") and tree["log_likelihood"]["v"].shape[2] == 120


@pytest.mark.slow
def test_nuts_samples_a_nonlinear_sensors_noise_with_its_pointwise_likelihood(rng):
    system = _range_bearing()
    t, z = _stream(rng, 25)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # 1 x 30 draws: a plumbing check, not a posterior
        tree = gpnoise.fit_posterior(z, t, "exponential+white", draws=30, tune=30, chains=1, random_seed=0,
                                     cores=1, system=system, method="ekf")  # fmt: skip
    assert tree.attrs["gpnoise_likelihood"] == "ekf approximation"
    posterior = tree["posterior"]
    pointwise = tree["log_likelihood"]["v"]
    assert pointwise.dims == ("chain", "draw", "time") and pointwise.shape == (1, 30, 24)  # row 9 is all missing
    for draw in (0, 29):
        kernel = Exponential(float(posterior["variance"][0, draw]), float(posterior["lengthscale"][0, draw])) + White(
            float(posterior["white_variance"][0, draw]))  # fmt: skip
        assert float(pointwise[0, draw].sum()) == pytest.approx(
            gpnoise.filter(system, z, t, noise=kernel, method="ekf").log_likelihood, rel=1e-12)  # fmt: skip
    draws = gpnoise.filter_draws(system, z, t, "exponential+white", tree, method="ekf", num_draws=5, random_seed=0)
    assert draws.mean.shape == (5, 25, 4)
