"""gpnoise.fit_fused: every sensor's noise family fitted jointly from the fused measurements; its likelihood is
gpnoise.fuse's, its gradient exact, its optimum at least as likely as the truth, calibration priors pin a sensor."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.fit.fused import fused_log_likelihood
from gpnoise.kernels import Exponential, Matern32, White

TRUTH = {"odometry": Matern32(0.04, 3.0) + White(1e-4), "gnss": Exponential(0.5, 20.0) + White(0.05)}
START = {"odometry": Matern32(0.1, 1.0) + White(1e-3), "gnss": Exponential(0.1, 5.0) + White(0.01)}


def _fused_problem(rng, fast_steps=3000):
    system = gpnoise.constant_velocity(accel_var=0.05, dims=1, prior_var=4.0)
    fast = np.cumsum(rng.uniform(0.02, 0.05, fast_steps))
    slow = np.cumsum(rng.uniform(0.7, 1.3, int(fast[-1]) - 2))
    union = np.union1d(fast, slow)
    stacked = dataclasses.replace(system, H=[[1.0, 0.0], [1.0, 0.0]])
    run = gpnoise.simulate.trajectory(stacked, union, [TRUTH["odometry"], TRUTH["gnss"]], rng=rng)
    fast_rows, slow_rows = np.searchsorted(union, fast), np.searchsorted(union, slow)
    sensors = [gpnoise.Sensor("odometry", fast, run.z[fast_rows, 0], H=[[1.0, 0.0]], noise=START["odometry"]),
               gpnoise.Sensor("gnss", slow, run.z[slow_rows, 1], H=[[1.0, 0.0]], noise=START["gnss"])]  # fmt: skip
    return system, sensors


def _with(sensors, kernels):
    return [dataclasses.replace(sensor, noise=kernels[sensor.name]) for sensor in sensors]


def test_the_fused_likelihood_is_fuses_and_its_gradient_exact(rng):
    """Two sensors on irregular clocks, one with two axes sharing a Matern-3/2 + white, one white only."""
    system = gpnoise.constant_velocity(accel_var=0.1, dims=2, prior_var=4.0)
    fast = np.cumsum(rng.uniform(0.05, 0.15, 200))
    slow = np.sort(rng.uniform(fast[0], fast[-1], 25))
    z_fast = np.cumsum(rng.normal(size=(200, 2)), axis=0) * 0.1
    z_fast[40:45, 1] = np.nan
    sensors = [gpnoise.Sensor("camera", fast, z_fast, H=[[1.0, 0, 0, 0], [0, 0, 1.0, 0]],
                              noise=Matern32(0.2, 0.8) + White(0.01)),
               gpnoise.Sensor("wheel", slow, rng.normal(size=25), H=[[0, 1.0, 0, 0]], noise=White(0.3))]  # fmt: skip
    total, grad = fused_log_likelihood(system, sensors)
    assert total == pytest.approx(gpnoise.fuse(system, sensors).log_likelihood, rel=1e-12)
    theta = np.array([0.2, 0.8, 0.01, 0.3])

    def at(values):
        kernels = {"camera": Matern32(values[0], values[1]) + White(values[2]), "wheel": White(values[3])}
        return gpnoise.fuse(system, _with(sensors, kernels)).log_likelihood

    for j in range(theta.size):
        step = np.zeros(theta.size)
        step[j] = 1e-6 * theta[j]
        assert grad[j] == pytest.approx((at(theta + step) - at(theta - step)) / (2 * step[j]), rel=1e-5, abs=1e-4)


def test_fit_fused_reaches_at_least_the_truths_likelihood(rng):
    """Without ground truth the split of error between two sensors of one position is weakly identified (a flat
    ridge: docs/guide/fusion.md), so the guarantee is the optimiser's: the fit is at least as likely as the truth
    and as its start, its gradient vanishes, and fuse with the fitted sensors gives its likelihood."""
    system, sensors = _fused_problem(rng)
    fit = gpnoise.fit_fused(system, sensors)
    assert fit.converged and fit.method == "augmented"
    assert dict(fit.families) == {"odometry": "matern32+white", "gnss": "exponential+white"}
    truth = gpnoise.fuse(system, _with(sensors, TRUTH)).log_likelihood
    start = gpnoise.fuse(system, sensors).log_likelihood
    assert fit.log_likelihood >= truth - 1e-6 and fit.log_likelihood > start
    assert fit.log_likelihood == pytest.approx(gpnoise.fuse(system, fit.sensors).log_likelihood, rel=1e-12)
    assert [sensor.name for sensor in fit.sensors] == ["odometry", "gnss"]
    np.testing.assert_array_equal(fit.sensors[1].z, sensors[1].z)
    assert fit.log_posterior is None


def test_calibration_priors_pin_a_sensor_and_the_other_is_recovered(rng):
    """Calibrate-then-deploy: the odometry's noise known from a calibration run (log-normal priors, sigma 0.05);
    the GNSS's Gauss-Markov error is then found from the fused reports alone (about five of its lengthscales in
    the data: within a factor of 2.5, its white part of 2)."""
    system, sensors = _fused_problem(rng)
    priors = {"odometry": {"variance": (np.log(0.04), 0.05), "lengthscale": (np.log(3.0), 0.05),
                           "white_variance": (np.log(1e-4), 0.05)}}  # fmt: skip
    fit = gpnoise.fit_fused(system, sensors, priors=priors)
    odometry, gnss = fit.params["odometry"], fit.params["gnss"]
    assert odometry["lengthscale"] == pytest.approx(3.0, rel=0.1)
    assert odometry["variance"] == pytest.approx(0.04, rel=0.1)
    assert 0.5 / 2.5 < gnss["variance"] < 0.5 * 2.5
    assert 20.0 / 2.5 < gnss["lengthscale"] < 20.0 * 2.5
    assert 0.05 / 2 < gnss["white_variance"] < 0.05 * 2
    assert fit.log_posterior < fit.log_likelihood  # the priors' penalty, at sigma 0.05 never zero


def test_priors_from_a_calibration_posterior(rng):
    """A DataTree's posterior gives the log-normal moments of its draws, as calibration_priors does."""
    import arviz as az

    system, sensors = _fused_problem(rng, fast_steps=600)
    draws = {"variance": np.full((1, 50), 0.04) * np.exp(0.01 * rng.standard_normal((1, 50))),
             "lengthscale": np.full((1, 50), 3.0) * np.exp(0.01 * rng.standard_normal((1, 50))),
             "white_variance": np.full((1, 50), 1e-4) * np.exp(0.01 * rng.standard_normal((1, 50)))}  # fmt: skip
    tree = az.from_dict({"posterior": draws})
    fit = gpnoise.fit_fused(system, sensors, priors={"odometry": tree}, restarts=1)
    assert fit.params["odometry"]["lengthscale"] == pytest.approx(3.0, rel=0.05)


def test_the_ekf_fit_of_a_linear_sensor_is_the_exact_fit(rng):
    """The GNSS seen through a function h(x) = x[:1]: the EKF's likelihood is then exact and its differenced
    gradient finds the same optimum as the exact gradient (to the optimiser's tolerance)."""
    system, sensors = _fused_problem(rng, fast_steps=150)
    sensors[0] = dataclasses.replace(sensors[0], noise=White(1e-3))  # three parameters in all: a short fit
    sensors[1] = dataclasses.replace(sensors[1], noise=Exponential(0.1, 5.0))
    exact = gpnoise.fit_fused(system, sensors, restarts=1)
    through_h = [sensors[0], dataclasses.replace(sensors[1], H=None, h=lambda x: x[:1])]
    ekf = gpnoise.fit_fused(system, through_h, method="ekf", restarts=1)
    assert ekf.method == "ekf"
    assert ekf.log_likelihood == pytest.approx(exact.log_likelihood, abs=1e-3)
    for name in ("odometry", "gnss"):
        for param, value in exact.params[name].items():
            assert ekf.params[name][param] == pytest.approx(value, rel=0.05), (name, param)


def test_fit_fused_errors_are_one_line(rng):
    system, sensors = _fused_problem(rng, fast_steps=100)
    nonlinear = [sensors[0], dataclasses.replace(sensors[1], H=None, h=lambda x: x[:1])]
    cases = [
        (lambda: gpnoise.fit_fused(system, sensors, families={"lidar": "matern32"}), "no sensor is named 'lidar'"),
        (lambda: gpnoise.fit_fused(system, sensors, families={"gnss": "icm:matern32"}), "sensor 'gnss'"),
        (lambda: gpnoise.fit_fused(system, sensors, families={"gnss": "rationalquadratic"}), "no exact state-space"),
        (lambda: gpnoise.fit_fused(system, sensors, families={"gnss": "nonsense"}), "sensor 'gnss'"),
        (lambda: gpnoise.fit_fused(system, sensors, method="kalman"), "method"),
        (lambda: gpnoise.fit_fused(system, sensors, restarts=0), "restarts"),
        (lambda: gpnoise.fit_fused(system, sensors, priors={"gnss": {"period": (0.0, 1.0)}}), "no parameter"),
        (lambda: gpnoise.fit_fused(system, sensors, priors={"gnss": {"lengthscale": (0.0, -1.0)}}), "sigma > 0"),
        (lambda: gpnoise.fit_fused(system, sensors, priors={"radar": {}}), "no sensor is named"),
        (lambda: gpnoise.fit_fused(system, nonlinear), "'ekf', 'iekf' or 'ukf'"),
    ]
    for call, words in cases:
        with pytest.raises(InputError) as caught:
            call()
        assert words in str(caught.value) and "\n" not in str(caught.value), str(caught.value)
