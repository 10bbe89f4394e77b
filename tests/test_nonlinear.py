"""The EKF and UKF of a NonlinearSystem with GP noise: the exact filter on linear systems, filterpy on nonlinear
ones with white noise."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

import gpnoise
from gpnoise import InputError
from gpnoise.filters.nonlinear import numeric_jacobian as _jacobian
from gpnoise.kernels import Exponential, Matern32, White

FIELDS = ("mean", "cov", "predicted_mean", "predicted_cov", "innovation", "innovation_cov", "log_pred")


def _as_nonlinear(system: gpnoise.ContinuousLinear) -> gpnoise.NonlinearSystem:
    return gpnoise.NonlinearSystem(f=lambda x, dt: system.at(dt).F @ x, h=lambda x: system.H @ x,
                                   Q=lambda dt: system.at(dt).Q, x0=system.x0, P0=system.P0)  # fmt: skip


@pytest.mark.parametrize("method", ["ekf", "iekf", "ukf"])
def test_on_a_linear_system_the_ekf_and_ukf_are_the_exact_filter(method, rng):
    """Constant velocity in two axes on irregular times, Matern-3/2 + white on one axis and exponential (no white
    part) on the other, entries missing: every moment and log density equals the augmented filter's."""
    system = gpnoise.constant_velocity(accel_var=0.3, dims=2, prior_var=4.0)
    t = np.cumsum(rng.uniform(0.05, 0.3, 120))
    noise = [Matern32(0.2, 0.8) + White(0.01), Exponential(0.3, 1.5)]
    z = gpnoise.simulate.trajectory(system, t, noise, rng=1).z
    z[10:14, 0] = np.nan
    z[30, :] = np.nan
    exact = gpnoise.filter(system, z, t, noise=noise, method="augmented")
    ours = gpnoise.filter(_as_nonlinear(system), z, t, noise=noise, method=method)
    assert ours.method == method
    for name in FIELDS:
        np.testing.assert_allclose(getattr(ours, name), getattr(exact, name), rtol=1e-10, atol=1e-10, err_msg=name)


@pytest.mark.parametrize("method", ["ekf", "iekf", "ukf"])
def test_on_a_linear_system_the_nonlinear_smoothers_are_the_exact_smoother(method, rng):
    system = gpnoise.constant_velocity(accel_var=0.3, dims=2, prior_var=4.0)
    t = np.cumsum(rng.uniform(0.05, 0.3, 80))
    noise = [Matern32(0.2, 0.8) + White(0.01), Exponential(0.3, 1.5)]
    z = gpnoise.simulate.trajectory(system, t, noise, rng=2).z
    z[20:25, 1] = np.nan
    exact = gpnoise.smooth(system, z, t, noise=noise)
    ours = gpnoise.smooth(_as_nonlinear(system), z, t, noise=noise, method=method)
    assert ours.method == method
    np.testing.assert_allclose(ours.mean, exact.mean, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ours.cov, exact.cov, rtol=1e-10, atol=1e-10 * np.abs(exact.cov).max())


def test_the_unscented_smoother_with_white_noise_is_filterpys(rng):
    beacon = np.array([20.0, -15.0])
    h, _ = _range_bearing(beacon)
    t = np.arange(40.0)  # a regular grid: filterpy's rts_smoother takes one Q
    truth, z = np.array([0.0, 0.0, 1.0, 0.5]), np.empty((t.size, 2))
    for k in range(t.size):
        truth = _turning(truth, 1.0) if k else truth
        z[k] = h(truth) + rng.normal(0.0, [0.3, 0.02])
    white = (0.3**2, 0.02**2)
    x0, p0 = np.array([0.5, -0.5, 0.8, 0.6]), np.diag([1.0, 1.0, 0.25, 0.25])
    system = gpnoise.NonlinearSystem(f=_turning, h=h, Q=_q(1.0), x0=x0, P0=p0)
    ours = gpnoise.smooth(system, z, t, noise=[White(white[0]), White(white[1])], method="ukf")
    points = MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=0.0)
    ukf = UnscentedKalmanFilter(dim_x=4, dim_z=2, dt=1.0, hx=h, fx=_turning, points=points)
    ukf.x, ukf.P, ukf.R, ukf.Q = x0.copy(), p0.copy(), np.diag(white), _q(1.0)
    ukf.sigmas_f = points.sigma_points(x0, p0)
    means, covs = [], []
    for k in range(t.size):
        if k:
            ukf.predict()
        ukf.update(z[k])
        means.append(ukf.x.copy())
        covs.append(ukf.P.copy())
    smoothed_mean, smoothed_cov, _ = ukf.rts_smoother(np.array(means), np.array(covs))
    np.testing.assert_allclose(ours.mean, smoothed_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours.cov, smoothed_cov, rtol=1e-9, atol=1e-9 * np.abs(smoothed_cov).max())


def _range_bearing(beacon):
    def h(x):
        dx, dy = x[0] - beacon[0], x[1] - beacon[1]
        return np.array([np.hypot(dx, dy), np.arctan2(dy, dx)])

    def h_jacobian(x):
        dx, dy = x[0] - beacon[0], x[1] - beacon[1]
        r2 = dx * dx + dy * dy
        r = np.sqrt(r2)
        return np.array([[dx / r, dy / r, 0.0, 0.0], [-dy / r2, dx / r2, 0.0, 0.0]])

    return h, h_jacobian


def _turning(x, dt):
    """A unicycle-like motion: velocity rotating by 0.2 rad/s, a nonlinear f of the state."""
    speed, heading = np.hypot(x[2], x[3]), np.arctan2(x[3], x[2]) + 0.2 * dt
    return np.array([x[0] + dt * x[2], x[1] + dt * x[3], speed * np.cos(heading), speed * np.sin(heading)])


def _filterpy_problem(rng):
    beacon = np.array([20.0, -15.0])
    h, h_jacobian = _range_bearing(beacon)
    t = np.cumsum(rng.uniform(0.5, 1.5, 60))
    truth = np.array([0.0, 0.0, 1.0, 0.5])
    z = np.empty((t.size, 2))
    for k in range(t.size):
        if k:
            truth = _turning(truth, t[k] - t[k - 1])
        z[k] = h(truth) + rng.normal(0.0, [0.3, 0.02])
    z[[7, 31], :] = np.nan  # whole steps missing (filterpy: update(None))
    return t, z, h, h_jacobian, (0.3**2, 0.02**2)


def _q(dt):
    return 0.01 * np.array([[dt**3 / 3, 0, dt**2 / 2, 0], [0, dt**3 / 3, 0, dt**2 / 2],
                            [dt**2 / 2, 0, dt, 0], [0, dt**2 / 2, 0, dt]])  # fmt: skip


def test_the_ekf_with_white_noise_is_filterpys(rng):
    t, z, h, h_jacobian, white = _filterpy_problem(rng)
    x0, p0 = np.array([0.5, -0.5, 0.8, 0.6]), np.diag([1.0, 1.0, 0.25, 0.25])
    f_jacobian = lambda x, dt: _jacobian(lambda y: _turning(y, dt), x, 4, "f")  # noqa: E731 (the same for both)
    system = gpnoise.NonlinearSystem(f=_turning, h=h, Q=_q, x0=x0, P0=p0, f_jacobian=f_jacobian, h_jacobian=h_jacobian)
    ours = gpnoise.filter(system, z, t, noise=[White(white[0]), White(white[1])], method="ekf")

    class Turning(ExtendedKalmanFilter):
        def predict_x(self, u=0):
            self.x = _turning(self.x[:, 0], self.dt)[:, None]

    ekf = Turning(dim_x=4, dim_z=2)
    ekf.x, ekf.P, ekf.R = x0[:, None].copy(), p0.copy(), np.diag(white)
    for k in range(t.size):
        if k:
            ekf.dt = t[k] - t[k - 1]
            ekf.F, ekf.Q = f_jacobian(ekf.x[:, 0], ekf.dt), _q(ekf.dt)
            ekf.predict()
        observed = None if np.isnan(z[k]).any() else z[k][:, None]
        ekf.update(observed, lambda x: h_jacobian(x[:, 0]), lambda x: h(x[:, 0])[:, None])
        np.testing.assert_allclose(ours.mean[k], ekf.x[:, 0], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(ours.cov[k], ekf.P, rtol=1e-10, atol=1e-10 * np.abs(ekf.P).max())


def test_the_ukf_with_white_noise_is_filterpys(rng):
    t, z, h, _, white = _filterpy_problem(rng)
    x0, p0 = np.array([0.5, -0.5, 0.8, 0.6]), np.diag([1.0, 1.0, 0.25, 0.25])
    system = gpnoise.NonlinearSystem(f=_turning, h=h, Q=_q, x0=x0, P0=p0)
    ours = gpnoise.filter(system, z, t, noise=[White(white[0]), White(white[1])], method="ukf")
    points = MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=0.0)
    ukf = UnscentedKalmanFilter(dim_x=4, dim_z=2, dt=1.0, hx=h, fx=_turning, points=points)
    ukf.x, ukf.P, ukf.R = x0.copy(), p0.copy(), np.diag(white)
    ukf.sigmas_f = points.sigma_points(x0, p0)  # the first step updates the prior's points, as ours does
    for k in range(t.size):
        if k:
            ukf.Q = _q(t[k] - t[k - 1])
            ukf.predict(dt=t[k] - t[k - 1])
        ukf.update(None if np.isnan(z[k]).any() else z[k])
        np.testing.assert_allclose(ours.mean[k], ukf.x, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(ours.cov[k], ukf.P, rtol=1e-10, atol=1e-10 * np.abs(ukf.P).max())


def _wrapped(a, b):
    """a - b with the bearing (entry 1) wrapped into [-pi, pi)."""
    out = np.asarray(a - b, dtype=float).copy()
    out[1] = (out[1] + np.pi) % (2 * np.pi) - np.pi
    return out


def _circular_mean(points, weights):
    return np.array(
        [weights @ points[:, 0], np.arctan2(weights @ np.sin(points[:, 1]), weights @ np.cos(points[:, 1]))]
    )


@pytest.mark.parametrize("method", ["ekf", "ukf"])
def test_a_bearing_across_pi_with_a_wrapping_residual_is_filterpys(method, rng):
    """Range and bearing to a beacon the robot passes with the bearing crossing +/- pi: with a wrapping residual
    (and, for the UKF, the circular mean of the sigma points) both filters are filterpy's with residual_z and
    z_mean_fn; without them the innovation jumps by 2 pi."""
    beacon = np.array([25.0, 2.0])
    h, h_jacobian = _range_bearing(beacon)
    t = np.cumsum(rng.uniform(0.5, 1.5, 40))
    truth, z = np.array([0.0, 0.0, 1.0, 0.2]), np.empty((t.size, 2))
    for k in range(t.size):
        if k:
            truth = _turning(truth, t[k] - t[k - 1])
        z[k] = h(truth) + rng.normal(0.0, [0.3, 0.02])
    z[:, 1] = (z[:, 1] + np.pi) % (2 * np.pi) - np.pi
    assert np.any(z[:, 1] > 3.0) and np.any(z[:, 1] < -3.0)  # the bearing crosses +/- pi
    white = (0.3**2, 0.02**2)
    x0, p0 = np.array([0.5, -0.5, 0.8, 0.3]), np.diag([1.0, 1.0, 0.25, 0.25])
    system = gpnoise.NonlinearSystem(f=_turning, h=h, Q=_q, x0=x0, P0=p0, h_jacobian=h_jacobian, residual=_wrapped,
                                     measurement_mean=_circular_mean)  # fmt: skip
    ours = gpnoise.filter(system, z, t, noise=[White(white[0]), White(white[1])], method=method)
    if method == "ekf":
        f_jacobian = lambda x, dt: _jacobian(lambda y: _turning(y, dt), x, 4, "f")  # noqa: E731

        class Turning(ExtendedKalmanFilter):
            def predict_x(self, u=0):
                self.x = _turning(self.x[:, 0], self.dt)[:, None]

        peer = Turning(dim_x=4, dim_z=2)
        peer.x, peer.P, peer.R = x0[:, None].copy(), p0.copy(), np.diag(white)
    else:
        points = MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=0.0)
        peer = UnscentedKalmanFilter(dim_x=4, dim_z=2, dt=1.0, hx=h, fx=_turning, points=points,
                                     residual_z=_wrapped, z_mean_fn=_circular_mean)  # fmt: skip
        peer.x, peer.P, peer.R = x0.copy(), p0.copy(), np.diag(white)
        peer.sigmas_f = points.sigma_points(x0, p0)
    for k in range(t.size):
        dt = t[k] - t[k - 1] if k else 0.0
        if method == "ekf":
            if k:
                peer.dt = dt
                peer.F, peer.Q = f_jacobian(peer.x[:, 0], dt), _q(dt)
                peer.predict()
            peer.update(z[k][:, None], lambda x: h_jacobian(x[:, 0]), lambda x: h(x[:, 0])[:, None],
                        residual=lambda a, b: _wrapped(a[:, 0], b[:, 0])[:, None])  # fmt: skip
            mean = peer.x[:, 0]
        else:
            if k:
                peer.Q = _q(dt)
                peer.predict(dt=dt)
            peer.update(z[k])
            mean = peer.x
        np.testing.assert_allclose(ours.mean[k], mean, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ours.cov[k], peer.P, rtol=1e-9, atol=1e-9 * np.abs(peer.P).max())
    assert np.all(np.abs(ours.innovation[:, 1]) < 1.0)  # wrapped: no innovation of about 2 pi
    plain = gpnoise.filter(dataclasses.replace(system, residual=None, measurement_mean=None), z, t,
                           noise=[White(white[0]), White(white[1])], method=method)  # fmt: skip
    assert np.any(np.abs(plain.innovation[:, 1]) > 3.0)


def test_the_iterated_ekf_update_is_the_map_of_its_update_problem():
    """One update of a range and bearing to a near beacon from a wide prior, GP noise (Matern-3/2 + white) on
    both axes: the iterated EKF's mean minimises J(y) = |y - y^-|^2_{P^-} + |z - h(x) - H_s s|^2_R over the
    augmented state (scipy's BFGS as the oracle), where the EKF's single linearisation lands far from it; the
    innovation the IEKF reports is z - h(y_i) - H_i (y^- - y_i) at its last linearisation y_i."""
    import scipy.optimize

    beacon = np.array([2.0, 1.0])
    h, h_jacobian = _range_bearing(beacon)
    x0, p0 = np.array([0.0, 0.0, 1.0, 0.0]), np.diag([4.0, 4.0, 0.25, 0.25])
    system = gpnoise.NonlinearSystem(f=_turning, h=h, Q=_q, x0=x0, P0=p0, h_jacobian=h_jacobian)
    noise = [Matern32(0.04, 2.0) + White(0.01), Matern32(1e-3, 2.0) + White(1e-4)]
    z = (h(np.array([3.5, 2.5, 1.0, 0.0])) + np.array([0.05, -0.01]))[None]
    ekf, iekf = (gpnoise.filter(system, z, np.zeros(1), noise=noise, method=m) for m in ("ekf", "iekf"))
    forms = [kernel.state_space() for kernel in noise]
    prior_cov = np.zeros((8, 8))
    prior_cov[:4, :4] = p0
    prior_cov[4:6, 4:6], prior_cov[6:, 6:] = (np.asarray(form.stationary_cov) for form in forms)
    prior_mean = np.concatenate([x0, np.zeros(4)])
    noise_h = np.zeros((2, 4))
    noise_h[0, :2], noise_h[1, 2:] = (np.asarray(form.observation) for form in forms)
    white = np.array([0.01, 1e-4])
    inverse = np.linalg.inv(prior_cov)

    def objective(y):
        r = z[0] - h(y[:4]) - noise_h @ y[4:]
        return (y - prior_mean) @ inverse @ (y - prior_mean) + np.sum(r**2 / white)

    best = scipy.optimize.minimize(objective, prior_mean, method="BFGS", options={"gtol": 1e-10}).x
    np.testing.assert_allclose(iekf.mean[0], best[:4], atol=2e-6)
    assert np.abs(ekf.mean[0] - best[:4]).max() > 0.1  # the problem discriminates: one linearisation is far off
    # at convergence the last linearisation point is the MAP: the innovation is linearised there
    jacobian = np.hstack([h_jacobian(best[:4]), noise_h])
    linearised = z[0] - h(best[:4]) - noise_h @ best[4:] - jacobian @ (prior_mean - best)
    np.testing.assert_allclose(iekf.innovation[0], linearised, atol=1e-5)
    np.testing.assert_allclose(
        iekf.innovation_cov[0], jacobian @ prior_cov @ jacobian.T + np.diag(white), rtol=1e-5, atol=1e-12
    )
    assert iekf.method == "iekf"


def test_derived_jacobians_complex_step_where_possible_central_differences_elsewhere():
    x = np.array([0.3, -1.2, 0.7])
    analytic = lambda y: np.array([y[0] * y[1], np.exp(y[2]) + y[0] ** 2])  # noqa: E731 (takes complex input)
    expected = np.array([[x[1], x[0], 0.0], [2 * x[0], 0.0, np.exp(x[2])]])
    np.testing.assert_allclose(_jacobian(analytic, x, 2, "h"), expected, rtol=1e-14, atol=1e-15)  # complex step
    real_only = lambda y: np.array([np.arctan2(y[1], y[0])])  # noqa: E731 (refuses complex input)
    r2 = x[0] ** 2 + x[1] ** 2
    np.testing.assert_allclose(_jacobian(real_only, x, 1, "h"), [[-x[1] / r2, x[0] / r2, 0.0]], rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize(
    ("build", "kwargs", "message"),
    [
        ({"f": lambda x, dt: x[:3]}, {}, "f: expected shape (4,), got shape (3,) at x = "),
        ({"h": lambda x: np.array([np.nan])}, {}, "h: returned NaN or infinite values at x = "),
        ({"Q": lambda dt: -np.eye(4)}, {}, "Q(dt = 1): covariance must be positive semi-definite"),
        ({"P0": np.eye(3)}, {}, "P0: expected matrices of shape (4, 4), got shape (3, 3)"),
        ({"f": 3.0}, {}, "f: expected a function, got 3.0"),
        ({}, {"method": "augmented"}, "method: a NonlinearSystem runs through 'ekf', 'iekf' or 'ukf', not 'augmented'"),
        ({}, {"method": "ekf", "window": 3}, "window: the 'ekf' filter is exact in its noise model"),
        ({}, {"method": "ukf", "noise": None}, "noise: a noise kernel is required"),
    ],
)
def test_bad_nonlinear_input_gets_one_line_errors(build, kwargs, message):
    settings = {"f": lambda x, dt: x + dt, "h": lambda x: x[:1], "Q": np.eye(4) * 0.1, "x0": np.zeros(4),
                "P0": np.eye(4), **build}  # fmt: skip
    options = {"method": "ekf", "noise": White(1.0), **kwargs}
    with pytest.raises(InputError) as error:
        gpnoise.filter(gpnoise.NonlinearSystem(**settings), np.ones((5, 1)), **options)
    assert str(error.value).startswith(message) and "\n" not in str(error.value), str(error.value)


def _from_call(limit: int, good, bad):
    """A function that is ``good`` for its first ``limit`` calls and ``bad`` from then on."""
    calls = []

    def function(*args):
        calls.append(1)
        return (good if len(calls) <= limit else bad)(*args)

    return function


def _nan_like(x, *_):
    return np.full(np.shape(x), np.nan)


def _inf_jacobian(x, dt):
    return np.full((x.size, x.size), np.inf)


def _refuses_nan(x):
    if not np.all(np.isfinite(x)):
        raise ValueError("h cannot take NaN")
    return x[:1]


#: Each case's functions, made afresh for every test (their call counters start at zero), and its error.
_FAILING_LATER = {
    "f NaN": (lambda: {"f": _from_call(2, lambda x, dt: x + dt, _nan_like)}, "f: returned NaN or infinite values"),
    "f NaN, h refusing it": (lambda: {"f": _from_call(2, lambda x, dt: x + dt, _nan_like), "h": _refuses_nan},
                             "f: returned NaN or infinite values"),
    "f_jacobian inf": (lambda: {"f_jacobian": _from_call(2, lambda x, dt: np.eye(4), _inf_jacobian)},
                       "f_jacobian: returned NaN or infinite values"),
    "h NaN": (lambda: {"h": _from_call(2, lambda x: x[:1], lambda x: np.array([np.nan]))},
              "h: returned NaN or infinite values"),
    "h_jacobian NaN": (lambda: {"h_jacobian": _from_call(2, lambda x: np.eye(1, 4), lambda x: np.eye(1, 4) * np.nan)},
                       "h_jacobian: returned NaN or infinite values"),
    "h shape": (lambda: {"h": _from_call(2, lambda x: x[:1], lambda x: x[:2])},
                "h: expected shape (1,), got shape (2,)"),
}  # fmt: skip


@pytest.mark.parametrize(
    ("case", "method"),
    [(case, method) for case in _FAILING_LATER for method in ("ekf", "iekf", "ukf")
     if method != "ukf" or "jacobian" not in case],  # the UKF calls no Jacobian
)  # fmt: skip
def test_a_user_function_failing_after_the_first_steps_is_named_by_every_nonlinear_filter(case, method):
    """The plain EKF's steps after the first run in one compiled call (the iterated EKF's in Python), and the
    UKF's sigma points are checked in its compiled halves: a user function that goes wrong there is still
    named, as at the first step."""
    settings = {"f": lambda x, dt: x + dt, "h": lambda x: x[:1], "Q": np.eye(4) * 0.1, "x0": np.zeros(4),
                "P0": np.eye(4), "f_jacobian": lambda x, dt: np.eye(4),
                "h_jacobian": lambda x: np.eye(1, 4)}  # fmt: skip
    build, message = _FAILING_LATER[case]
    with pytest.raises(InputError) as error:
        gpnoise.filter(gpnoise.NonlinearSystem(**{**settings, **build()}), np.ones((6, 1)), noise=White(1.0),
                       method=method)  # fmt: skip
    assert str(error.value).startswith(message + " at x = ") and "\n" not in str(error.value), str(error.value)


def test_a_linear_system_is_refused_by_the_nonlinear_methods():
    with pytest.raises(InputError, match=r"method: .ukf. filters a gpnoise\.NonlinearSystem, not a ContinuousLinear"):
        gpnoise.filter(gpnoise.constant_velocity(accel_var=1.0), np.ones(5), noise=White(1.0), method="ukf")


@pytest.mark.slow
def test_the_gp_noise_ukf_is_calibrated_where_the_white_one_is_overconfident():
    """Range and bearing to two beacons from a constant-velocity robot (the bearings kept away from +/- pi), with
    Matern-3/2 + white noise on the ranges and exponential + white on the bearings; 200 seeds, T = 80. The
    UKF with the noise model's states has its mean final-step NEES inside the 99.9% chi-square(4) band; the
    white UKF (R = k(0)) is far above it."""
    beacons = np.array([[-10.0, -10.0], [50.0, -20.0]])

    def h(x):
        d = x[:2] - beacons
        return np.array([np.hypot(*d[0]), np.arctan2(d[0, 1], d[0, 0]), np.hypot(*d[1]), np.arctan2(d[1, 1], d[1, 0])])

    def q(dt):
        return 0.05 * np.array([[dt**3 / 3, 0, dt**2 / 2, 0], [0, dt**3 / 3, 0, dt**2 / 2],
                                [dt**2 / 2, 0, dt, 0], [0, dt**2 / 2, 0, dt]])  # fmt: skip

    def f(x, dt):
        return np.array([x[0] + dt * x[2], x[1] + dt * x[3], x[2], x[3]])

    x0, p0 = np.array([0.0, 0.0, 1.0, 0.5]), np.diag([1.0, 1.0, 0.1, 0.1])
    ranges, bearings = Matern32(0.25, 3.0) + White(0.01), Exponential(1e-3, 3.0) + White(1e-5)
    noise = [ranges, bearings, ranges, bearings]
    white = [White(noise_k.variance_at_zero) for noise_k in noise]
    system = gpnoise.NonlinearSystem(f=f, h=h, Q=q, x0=x0, P0=p0)
    t = 0.5 * np.arange(80)
    final = {"gp": [], "white": []}
    for seed in range(200):
        draw = np.random.default_rng(seed)
        states = [draw.multivariate_normal(x0, p0)]
        for _ in range(1, t.size):
            states.append(f(states[-1], 0.5) + draw.multivariate_normal(np.zeros(4), q(0.5)))
        states = np.array(states)
        errors = np.column_stack([gpnoise.simulate.noise(k, t, rng=7 * seed + a)[:, 0] for a, k in enumerate(noise)])
        z = np.array([h(state) for state in states]) + errors
        for label, kernels in (("gp", noise), ("white", white)):
            result = gpnoise.filter(system, z, t, noise=kernels, method="ukf")
            final[label].append(gpnoise.diagnostics.nees(result, states)[-1])
    low, high = gpnoise.diagnostics.chi2_band(4, 200, 0.999)
    assert low < np.mean(final["gp"]) < high
    assert np.mean(final["white"]) > 2 * high


def _particle_moments(augmentation, h_many, z, steps_apart: float, particles: int, seed: int):
    """A bootstrap particle filter over the augmented state [x; s] of a linear motion (f = F x, exact) and GP
    noise: the filtered mean (N,) and covariance (N, N) after the last measurement, weighted by the white part's
    density of z given h(x) + H_s s (``h_many``: h of every particle's x, (P, n) -> (P, m)). Systematic resampling
    when the effective sample size halves."""
    rng = np.random.default_rng(seed)
    classes = gpnoise.filters.model.series_classes(np.arange(z.shape[0]) * steps_apart)
    trans, proc = augmentation.noise_parts(classes)
    system, n = augmentation.system, augmentation.n
    trans[0][:n, :n] = numeric_jacobian(lambda x: system.f(x, steps_apart), system.prior_mean, n, "f")
    proc[0][:n, :n] = system.process_cov(steps_apart)
    step_root = np.linalg.cholesky(proc[0] + 1e-300 * np.eye(trans.shape[-1]))
    mean, cov = augmentation.prior
    y = mean + rng.standard_normal((particles, mean.size)) @ np.linalg.cholesky(cov).T
    log_w = np.zeros(particles)
    white = np.diag(augmentation.white)
    for k in range(z.shape[0]):
        if k:
            y = y @ trans[0].T + rng.standard_normal(y.shape) @ step_root.T
        predicted = h_many(y[:, :n]) + y[:, n:] @ augmentation.noise_h.T
        log_w += -0.5 * np.sum((z[k] - predicted) ** 2 / white, axis=1)
        w = np.exp(log_w - log_w.max())
        w /= w.sum()
        if 1.0 / np.sum(w**2) < particles / 2 and k + 1 < z.shape[0]:
            picks = np.searchsorted(np.cumsum(w), (rng.random() + np.arange(particles)) / particles)
            y, log_w = y[np.minimum(picks, particles - 1)], np.zeros(particles)
    w = np.exp(log_w - log_w.max())
    w /= w.sum()
    centre = w @ y
    return centre, ((y - centre) * w[:, None]).T @ (y - centre)


def numeric_jacobian(function, x, rows, name):
    return _jacobian(function, x, rows, name)


@pytest.mark.slow
def test_the_gp_noise_ukf_agrees_with_a_particle_filter_within_its_monte_carlo_error():
    """Range and bearing to two beacons from a constant-velocity robot, Matern-3/2 + white noise on the ranges and
    exponential + white on the bearings, 12 steps: the UKF's filtered mean and covariance of the robot's state
    against 8 independent bootstrap particle filters of 100,000 particles each on the same augmented state. The
    tolerance is 6 standard errors of the replicates' mean (Student's t with 7 degrees of freedom puts 99.9% within
    5.4); the approximation error of the UKF, of order sd^2 / range, is below it at these ranges."""
    beacons = np.array([[-30.0, -25.0], [40.0, -30.0]])

    def h(x):
        d = x[:2] - beacons
        return np.array([np.hypot(*d[0]), np.arctan2(d[0, 1], d[0, 0]), np.hypot(*d[1]), np.arctan2(d[1, 1], d[1, 0])])

    def h_many(x):  # h of every particle at once, (P, 4)
        d = x[:, None, :2] - beacons  # (P, 2 beacons, 2)
        r, b = np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0])
        return np.column_stack([r[:, 0], b[:, 0], r[:, 1], b[:, 1]])

    def f(x, dt):
        return np.array([x[0] + dt * x[2], x[1] + dt * x[3], x[2], x[3]])

    def q(dt):
        return 0.05 * np.array([[dt**3 / 3, 0, dt**2 / 2, 0], [0, dt**3 / 3, 0, dt**2 / 2],
                                [dt**2 / 2, 0, dt, 0], [0, dt**2 / 2, 0, dt]])  # fmt: skip

    ranges, bearings = Matern32(0.04, 3.0) + White(0.01), Exponential(1e-4, 3.0) + White(2e-5)
    noise = [ranges, bearings, ranges, bearings]
    system = gpnoise.NonlinearSystem(f=f, h=h, Q=q, x0=[0.0, 0.0, 1.0, 0.5], P0=np.diag([0.05, 0.05, 0.01, 0.01]))
    t = 0.5 * np.arange(12)
    draw = np.random.default_rng(3)
    states = [draw.multivariate_normal(system.prior_mean, system.prior_cov)]
    for _ in range(1, t.size):
        states.append(f(states[-1], 0.5) + draw.multivariate_normal(np.zeros(4), q(0.5)))
    errors = np.column_stack([gpnoise.simulate.noise(k, t, rng=11 + a)[:, 0] for a, k in enumerate(noise)])
    z = np.array([h(state) for state in states]) + errors
    ukf = gpnoise.filter(system, z, t, noise=noise, method="ukf")
    augmentation = gpnoise.filters.nonlinear.Augmentation(system, noise, "ukf")
    replicas = [_particle_moments(augmentation, h_many, z, 0.5, 100_000, seed) for seed in range(8)]
    means = np.array([mean[:4] for mean, _ in replicas])
    covs = np.array([cov[:4, :4] for _, cov in replicas])
    se_mean, se_cov = means.std(axis=0, ddof=1) / np.sqrt(8), covs.std(axis=0, ddof=1) / np.sqrt(8)
    assert np.all(np.abs(ukf.mean[-1] - means.mean(axis=0)) < 6 * se_mean), (ukf.mean[-1], means.mean(axis=0), se_mean)
    diagonal = np.diag_indices(4)
    assert np.all(np.abs(ukf.cov[-1][diagonal] - covs.mean(axis=0)[diagonal]) < 6 * se_cov[diagonal]), (
        ukf.cov[-1][diagonal], covs.mean(axis=0)[diagonal], se_cov[diagonal])  # fmt: skip
    # the reference resolves the GP noise: the white-noise UKF's mean is many standard errors away
    white = gpnoise.filter(system, z, t, noise=[White(k.variance_at_zero) for k in noise], method="ukf")
    print("white UKF z-scores", (white.mean[-1] - means.mean(axis=0)) / se_mean)
    assert np.max(np.abs(white.mean[-1] - means.mean(axis=0)) / se_mean) > 6
