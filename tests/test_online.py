"""The online filter and filterpy interop: both equal gpnoise.filter on the same series."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

import gpnoise
from gpnoise import InputError, OnlineFilter
from gpnoise.interop import from_filterpy, to_filterpy
from gpnoise.kernels import RBF, Matern32, Matern52, White

NOISE = Matern32(1e-2, 0.5) + White(1e-4)


def _series(regular: bool, missing: float = 0.1, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = 0.1 * np.arange(150) if regular else np.cumsum(rng.uniform(0.05, 0.15, 150))
    system = gpnoise.constant_velocity(None, 0.5, 2)
    z = gpnoise.simulate.trajectory(system, t, NOISE, rng=seed + 1).z
    z[rng.random(z.shape) < missing] = np.nan
    return t, system, z


@pytest.mark.parametrize("regular", [False, True])
def test_online_steps_equal_the_batch_filter(regular):
    t, system, z = _series(regular)
    batch = gpnoise.filter(system, z, t, NOISE)
    online = OnlineFilter(system, NOISE)
    for k in range(t.size):
        online.step(t[k], z[k])
        # the batch filter uses one exact class on a regular grid, the online one each actual gap
        np.testing.assert_allclose(online.mean, batch.mean[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(online.cov, batch.cov[k], rtol=1e-12, atol=1e-12)
        observed = ~np.isnan(z[k])
        np.testing.assert_allclose(online.innovation[observed], batch.innovation[k][observed], rtol=1e-9,
                                   atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(online.log_likelihood, batch.log_likelihood, rtol=1e-12)


def test_predict_then_update_is_step():
    t, system, z = _series(False, missing=0.0)
    a, b = OnlineFilter(system, NOISE), OnlineFilter(system, NOISE, t0=t[0])
    for k in range(20):
        a.step(t[k], z[k])
        b.predict(t[k]).update(z[k])
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-13)
    np.testing.assert_allclose(a.log_likelihood, b.log_likelihood, rtol=1e-13)
    c = OnlineFilter(system, NOISE).step(t[0], z[0])
    c.predict(t[1] - 1e-3).predict(t[1]).update(z[1])  # two predictions compose to one
    d = OnlineFilter(system, NOISE).step(t[0], z[0]).step(t[1], z[1])
    np.testing.assert_allclose(c.mean, d.mean, rtol=1e-10, atol=1e-13)


def test_a_discrete_system_takes_its_own_step_only():
    system = gpnoise.constant_velocity(0.1, 0.5, 1)
    online = OnlineFilter(system, NOISE).step(0.0, [0.1]).step(0.1, [0.2])
    with pytest.raises(InputError, match="use a gpnoise\\.ContinuousLinear"):
        online.step(0.35, [0.3])


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda f: f.update([1.0, 2.0]), "has no time yet"),
        (lambda f: f.step(1.0, [1.0, 2.0]).step(0.5, [1.0, 2.0]), "before the filter's current time"),
        (lambda f: f.step(0.0, "ab"), "expected real numbers"),
        (lambda f: f.step(0.0, [1.0]), "expected 2 columns"),
        (lambda f: f.step(np.nan, [1.0, 2.0]), "t: expected a finite number"),
    ],
)
def test_bad_online_input_is_an_input_error(call, message):
    with pytest.raises(InputError, match=message):
        call(OnlineFilter(gpnoise.constant_velocity(None, 0.5, 2), NOISE))


def test_a_failed_step_names_the_cause_and_keeps_the_state():
    online = OnlineFilter(gpnoise.constant_velocity(None, 0.5, 2), NOISE).step(0.0, np.array([1.0, 2.0]))
    before = (online.t, online.mean, online.cov, online.log_likelihood)
    with pytest.raises(InputError, match=r"z: .*inf"):
        online.step(0.1, np.array([np.inf, 2.0]))  # the compiled fast path sees the infinity
    assert (online.t, online.log_likelihood) == (before[0], before[3])
    np.testing.assert_array_equal(online.mean, before[1])
    np.testing.assert_array_equal(online.cov, before[2])
    online.step(0.1, np.array([1.0, 2.0]))  # and goes on from where it was
    no_white = OnlineFilter(gpnoise.random_walk(1.0, 1), Matern52(1.0, 1.0)).step(0.0, np.array([0.5]))
    with pytest.raises(InputError, match="add a White term"):
        no_white.update(np.array([0.5]))  # the same noise value twice: nothing left to learn, S = 0
    assert no_white.t == 0.0


def test_online_filter_takes_an_rbf_through_its_approximate_form_as_the_augmented_filter_does():
    times = np.arange(1.0, 21.0)
    z = np.sin(times)[:, None]
    system = gpnoise.random_walk(1.0, 1)
    online = OnlineFilter(system, RBF(1.0, 1.0) + White(0.1), t0=0.0)
    for t, row in zip(times, z, strict=True):
        online.step(t, row)
    batch = gpnoise.filter(system, z, times, noise=RBF(1.0, 1.0) + White(0.1), method="augmented")
    np.testing.assert_allclose(online.mean, batch.mean[-1], rtol=1e-7, atol=1e-10)  # one step at a time: other rounding


def test_a_filterpy_loop_over_to_filterpy_equals_the_augmented_filter():
    t, system, z = _series(True, missing=0.0, seed=4)
    noise = [NOISE, Matern52(2e-2, 0.3) + White(1e-4)]
    batch = gpnoise.filter(system, z, t, noise)
    kf = to_filterpy(system, noise, dt=0.1)
    n = system.state_dim
    means = []
    for k in range(t.size):
        if k:
            kf.predict()
        kf.update(z[k])
        means.append(kf.x[:n, 0].copy())
    np.testing.assert_allclose(np.array(means), batch.mean, rtol=1e-10, atol=1e-10)
    assert kf.dim_x == n + 2 + 3  # Matern-3/2 and Matern-5/2 noise states


def test_from_filterpy_reads_a_users_filter():
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1.0, 0.1], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.Q = np.array([[1e-4, 1e-3], [1e-3, 2e-2]])
    kf.R = np.array([[0.05]])
    kf.x = np.array([[0.5], [0.0]])
    kf.P = np.eye(2)
    system, whites = from_filterpy(kf)
    z = np.sin(0.1 * np.arange(60))
    ours = gpnoise.filter(system, z, 0.1 * np.arange(60), whites, method="kalman")
    means = []
    for k, value in enumerate(z):
        if k:
            kf.predict()
        kf.update(value)
        means.append(kf.x[:, 0].copy())
    np.testing.assert_allclose(np.array(means), ours.mean, rtol=1e-10, atol=1e-12)
    kf.R = np.array([[0.05, 0.01], [0.01, 0.05]])
    with pytest.raises(InputError, match="R must be diagonal"):
        from_filterpy(kf)
    with pytest.raises(InputError, match="expected a filterpy KalmanFilter"):
        from_filterpy(object())
