"""Sensors on their own clocks fused by gpnoise.fuse: the augmented filter on the hand-built union grid, the dense
exact filter (each noise at its own times) as the oracle, the EKF and UKF on linear problems, and bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.kernels import Exponential, Matern32, White

FIELDS = ("mean", "cov", "predicted_mean", "predicted_cov", "innovation", "innovation_cov", "log_pred")


def _clocks(rng, steps_fast=150, steps_slow=12):
    """A ~10 Hz and a ~1 Hz clock, irregular, sharing a few times (the slow one on every 10th fast tick and more)."""
    fast = np.cumsum(rng.uniform(0.07, 0.13, steps_fast))
    own = fast[0] + np.cumsum(rng.uniform(0.8, 1.2, steps_slow - steps_slow // 2))
    slow = np.sort(np.concatenate([fast[5::15][: steps_slow // 2], own]))
    return fast, np.unique(slow[slow <= fast[-1]])


def _problem(rng):
    """Constant velocity in the plane; 'odometry' sees both positions through Matern-3/2 + white, 'gnss' the
    first position through an exponential (Gauss-Markov) process with a white part."""
    system = gpnoise.constant_velocity(accel_var=0.2, dims=2, prior_var=4.0)
    fast, slow = _clocks(rng)
    union = np.union1d(fast, slow)
    h_odo = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    h_gnss = np.array([[1.0, 0, 0, 0]])
    noise_odo = [Matern32(0.05, 1.5) + White(1e-3), Matern32(0.02, 0.7) + White(1e-3)]
    noise_gnss = Exponential(0.3, 8.0) + White(0.01)
    stacked = dataclasses.replace(system, H=np.vstack([h_odo, h_gnss]))
    run = gpnoise.simulate.trajectory(stacked, union, [*noise_odo, noise_gnss], rng=rng)
    odo_rows, gnss_rows = np.searchsorted(union, fast), np.searchsorted(union, slow)
    z_odo = run.z[odo_rows, :2].copy()
    z_odo[20:24, 1] = np.nan  # an axis missing for a while
    odometry = gpnoise.Sensor("odometry", fast, z_odo, H=h_odo, noise=noise_odo)
    gnss = gpnoise.Sensor("gnss", slow, run.z[gnss_rows, 2:], H=h_gnss, noise=noise_gnss)
    return system, odometry, gnss, stacked, run


def _hand_union(sensors):
    union = np.unique(np.concatenate([sensor.t for sensor in sensors]))
    z = np.full((union.size, sum(sensor.dim for sensor in sensors)), np.nan)
    first = 0
    for sensor in sensors:
        z[np.searchsorted(union, sensor.t), first : first + sensor.dim] = sensor.z
        first += sensor.dim
    return union, z


def test_fusion_equals_the_augmented_filter_on_the_hand_built_union_grid(rng):
    system, odometry, gnss, stacked, _ = _problem(rng)
    assert np.intersect1d(odometry.t, gnss.t).size >= 3  # some reports at the same time update together
    fused = gpnoise.fuse(system, [odometry, gnss])
    union, z = _hand_union([odometry, gnss])
    reference = gpnoise.filter(stacked, z, union, noise=[*odometry.kernels, *gnss.kernels])
    np.testing.assert_array_equal(fused.t, union)
    for name in FIELDS:
        np.testing.assert_allclose(getattr(fused.result, name), getattr(reference, name), rtol=1e-12, atol=1e-12)
    assert fused.columns["gnss"] == slice(2, 3)
    assert fused.mean.shape == (union.size, 4) and fused.cov.shape == (union.size, 4, 4)


def test_each_noise_is_its_own_process_on_its_own_times_the_dense_exact_filter_agrees(rng):
    """The dense filter conditions on each sensor's noise covariance k(t_i - t_j) at its own report times, no union
    grid and no discretisation: the fused filter equals it (means, covariances, log-likelihood)."""
    system, odometry, gnss, stacked, _ = _problem(rng)
    fused = gpnoise.fuse(system, [odometry, gnss])
    union, z = _hand_union([odometry, gnss])
    dense = gpnoise.filter(stacked, z, union, noise=[*odometry.kernels, *gnss.kernels], method="exact")
    np.testing.assert_allclose(fused.mean, dense.mean, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(fused.cov, dense.cov, rtol=1e-7, atol=1e-9)
    assert fused.log_likelihood == pytest.approx(dense.log_likelihood, rel=1e-9)


def test_a_sensor_that_never_reports_changes_nothing(rng):
    system, odometry, _, _, _ = _problem(rng)
    alone = gpnoise.fuse(system, [odometry])
    silent = gpnoise.Sensor("wheel", [], [], H=[[0.0, 1.0, 0.0, 0.0]], noise=Matern32(0.1, 1.0))
    with_silent = gpnoise.fuse(system, [odometry, silent])
    for name in ("mean", "cov", "predicted_mean", "predicted_cov", "log_pred"):
        np.testing.assert_array_equal(getattr(with_silent.result, name), getattr(alone.result, name))
    np.testing.assert_array_equal(with_silent.result.innovation[:, :2], alone.result.innovation)
    np.testing.assert_array_equal(with_silent.result.innovation_cov[:, :2, :2], alone.result.innovation_cov)
    assert with_silent.sensors["wheel"].nis.shape == (0,)
    # reports that are all missing add union times where nothing is measured: the prediction composes exactly
    times = np.sort(rng.uniform(odometry.t[0], odometry.t[-1], 30))
    blank = gpnoise.Sensor("wheel", times, np.full(30, np.nan), H=[[0.0, 1.0, 0.0, 0.0]], noise=Matern32(0.1, 1.0))
    with_blank = gpnoise.fuse(system, [odometry, blank])
    rows = np.searchsorted(with_blank.t, odometry.t)
    np.testing.assert_allclose(with_blank.mean[rows], alone.mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(with_blank.cov[rows], alone.cov, rtol=1e-10, atol=1e-14)
    assert with_blank.log_likelihood == pytest.approx(alone.log_likelihood, rel=1e-11)
    assert np.isnan(with_blank.sensors["wheel"].nis).all()


def test_per_sensor_innovations_and_nis(rng):
    system, odometry, gnss, _, _ = _problem(rng)
    fused = gpnoise.fuse(system, [odometry, gnss])
    view = fused.sensors["gnss"]
    rows = np.searchsorted(fused.t, gnss.t)
    np.testing.assert_array_equal(view.t, gnss.t)
    np.testing.assert_array_equal(view.innovation, fused.result.innovation[rows, 2:])
    expected = view.innovation[:, 0] ** 2 / view.innovation_cov[:, 0, 0]
    np.testing.assert_allclose(view.nis, expected, rtol=1e-13)
    # one sensor: its NIS is diagnostics.nis of the plain filter
    one = gpnoise.fuse(system, [odometry])
    plain = gpnoise.filter(
        dataclasses.replace(system, H=odometry.H), odometry.z, odometry.t, noise=list(odometry.kernels)
    )
    np.testing.assert_allclose(one.sensors["odometry"].nis, gpnoise.diagnostics.nis(plain), rtol=1e-12)


def test_fused_nis_is_calibrated_and_the_white_filter_is_not(rng):
    """Long run: the GP-noise fusion's mean NIS per sensor lies in the chi-square band; the white filter's NEES on
    the state does not (overconfident against strongly correlated odometry error)."""
    system = gpnoise.constant_velocity(accel_var=0.05, dims=1, prior_var=4.0)
    fast = np.cumsum(rng.uniform(0.02, 0.05, 3000))
    slow = np.cumsum(rng.uniform(0.7, 1.3, int(fast[-1] / 1.0) - 2))
    union = np.union1d(fast, slow)
    noises = [Matern32(0.04, 3.0) + White(1e-4), Exponential(0.5, 20.0) + White(0.05)]
    stacked = dataclasses.replace(system, H=[[1.0, 0.0], [1.0, 0.0]])
    run = gpnoise.simulate.trajectory(stacked, union, noises, rng=rng)
    fast_rows, slow_rows = np.searchsorted(union, fast), np.searchsorted(union, slow)
    sensors = [gpnoise.Sensor("odometry", fast, run.z[fast_rows, 0], H=[[1.0, 0.0]], noise=noises[0]),
               gpnoise.Sensor("gnss", slow, run.z[slow_rows, 1], H=[[1.0, 0.0]], noise=noises[1])]  # fmt: skip
    fused = gpnoise.fuse(system, sensors)
    for sensor in sensors:
        values = fused.sensors[sensor.name].nis
        low, high = gpnoise.diagnostics.chi2_band(1, values.size, level=0.999)
        assert low < values.mean() < high, sensor.name
    white = gpnoise.fuse(system, sensors, method="kalman")
    nees_gp = gpnoise.diagnostics.nees(fused.result, run.states).mean()
    nees_white = gpnoise.diagnostics.nees(white.result, run.states).mean()
    assert nees_white > 3 * nees_gp


@pytest.mark.parametrize("method", ["ekf", "ukf"])
def test_on_a_linear_problem_the_nonlinear_fusion_is_the_exact_one(method, rng):
    system, odometry, gnss, _, _ = _problem(rng)
    exact = gpnoise.fuse(system, [odometry, gnss])
    ours = gpnoise.fuse(system, [odometry, gnss], method=method)
    for name in FIELDS:
        np.testing.assert_allclose(getattr(ours.result, name), getattr(exact.result, name), rtol=1e-9, atol=1e-10)
    as_function = dataclasses.replace(gnss, H=None, h=lambda x: x[:1])  # the same sensor through h
    ours = gpnoise.fuse(system, [odometry, as_function], method=method)
    np.testing.assert_allclose(ours.mean, exact.mean, rtol=1e-9, atol=1e-10)


def test_a_range_sensor_and_a_bearing_with_its_residual(rng):
    """A bearing to a beacon beside position fixes, the robot driving along the bearing's cut at +/- pi: with the
    sensor's wrapped residual and circular mean every innovation is a small angle (without them, ~2 pi)."""
    system = gpnoise.constant_velocity(accel_var=0.01, dims=2, prior_var=1.0)
    system = dataclasses.replace(system, x0=[-5.0, 1.0, -0.01, 0.0])  # heading through the bearing's cut
    beacon = np.array([0.0, 0.0])
    t = np.arange(1, 41) * 0.075  # it stops 2 m short of the beacon
    truth = np.array([-5.0 + t, -0.01 + 0 * t]).T

    def bearing(x):
        return np.array([np.arctan2(x[2] - beacon[1], x[0] - beacon[0])])

    angles = np.arctan2(truth[:, 1], truth[:, 0]) + 0.01 * rng.standard_normal(t.size)
    angles = (angles + np.pi) % (2 * np.pi) - np.pi
    wrap = gpnoise.Sensor("bearing", t, angles, h=bearing, noise=Exponential(1e-4, 2.0) + White(1e-4),
                          residual=lambda a, b: (a - b + np.pi) % (2 * np.pi) - np.pi,
                          measurement_mean=lambda p, w: np.arctan2(w @ np.sin(p), w @ np.cos(p)))  # fmt: skip
    fixes = gpnoise.Sensor("gps", t[::4], truth[::4] + 0.05, H=[[1.0, 0, 0, 0], [0, 0, 1.0, 0]], noise=White(0.01))
    fused = gpnoise.fuse(system, [wrap, fixes], method="ukf")
    assert np.all(np.abs(fused.sensors["bearing"].innovation) < 0.5)
    np.testing.assert_allclose(fused.mean[-1, [0, 2]], truth[-1], atol=0.3)
    plain = gpnoise.fuse(system, [dataclasses.replace(wrap, residual=None, measurement_mean=None), fixes], "ukf")
    assert np.abs(plain.sensors["bearing"].innovation).max() > 3.0


def test_bad_input_gives_one_line_errors(rng):
    system, odometry, gnss, _, _ = _problem(rng)
    cases = [
        (lambda: gpnoise.fuse(system, [odometry, gnss], span=(odometry.t[1], odometry.t[-1])), "outside the span"),
        (lambda: gpnoise.Sensor("gnss", gnss.t[::-1], gnss.z, H=gnss.H, noise=White(1.0)), "strictly increasing"),
        (lambda: gpnoise.Sensor("gnss", gnss.t, gnss.z, noise=White(1.0)), "exactly one of H"),
        (lambda: gpnoise.Sensor("gnss", gnss.t, gnss.z, H=gnss.H, h=np.sin, noise=White(1.0)), "exactly one of H"),
        (lambda: gpnoise.Sensor("gnss", gnss.t, gnss.z, H=gnss.H), "noise kernel is required"),
        (lambda: gpnoise.Sensor("gnss", gnss.t[:-1], gnss.z, H=gnss.H, noise=White(1.0)), "expected"),
        (lambda: gpnoise.Sensor("", gnss.t, gnss.z, H=gnss.H, noise=White(1.0)), "name"),
        (
            lambda: gpnoise.Sensor("gnss", gnss.t, gnss.z, H=[[1.0, 0.0]] * 2, noise=White(1.0)),
            "2 columns (the rows of H)",
        ),
        (lambda: gpnoise.fuse(system, [odometry, odometry]), "given twice"),
        (lambda: gpnoise.fuse(system, []), "non-empty list"),
        (lambda: gpnoise.fuse(system, [dataclasses.replace(gnss, H=[[1.0, 0.0]])]), "the state has 4"),
        (
            lambda: gpnoise.fuse(system, [dataclasses.replace(gnss, H=None, h=lambda x: x[:1])]),
            "'ekf', 'iekf' or 'ukf'",
        ),
        (
            lambda: gpnoise.fuse(system, [dataclasses.replace(gnss, H=None, h=lambda x: x[:2])], method="ekf"),
            "shape (1,)",
        ),
        (
            lambda: gpnoise.fuse(
                system,
                [dataclasses.replace(gnss, H=None, h=lambda x: x[:1], h_jacobian=lambda x: np.full((1, 4), np.nan))],
                method="ekf",
            ),
            "h_jacobian: returned NaN",
        ),
        (
            lambda: gpnoise.fuse(system, [gpnoise.Sensor("w", [], [], H=[[1.0, 0, 0, 0]], noise=White(1.0))]),
            "none reported",
        ),
        (lambda: gpnoise.fuse(system, [odometry], method="particle"), "method"),
        (lambda: gpnoise.fuse("cv", [odometry]), "system"),
    ]
    for call, words in cases:
        with pytest.raises(InputError, match=None) as caught:
            call()
        message = str(caught.value)
        assert words in message and "\n" not in message, message
    assert "sensor 'gnss'" in _message(lambda: gpnoise.fuse(
        system, [dataclasses.replace(gnss, H=None, h=lambda x: x[:2])], method="ukf"))  # fmt: skip


def _message(call) -> str:
    with pytest.raises(InputError) as caught:
        call()
    return str(caught.value)
