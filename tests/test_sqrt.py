"""The square-root form of the one Kalman core: the covariance form's numbers where both are defined, positive
semi-definite where the covariance form is not, and chosen by form="auto" when the covariance form fails."""

from __future__ import annotations

import numpy as np
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.filters.api import noise_blocks
from gpnoise.filters.factors import lower_triangularise, psd_factor, scalar_root_update
from gpnoise.filters.kalman import kalman
from gpnoise.filters.model import assemble, step_classes
from gpnoise.kernels import LMC, Coregional, Exponential, Matern32, Matern52, White

FIELDS = ("mean", "cov", "predicted_mean", "predicted_cov", "innovation", "innovation_cov", "log_pred")


def _close(a, b, name):
    scale = max(float(np.nanmax(np.abs(b))), 1.0)
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * scale, err_msg=name)


@pytest.mark.parametrize("seed", range(4))
def test_the_square_root_form_equals_the_covariance_form(seed):
    """Random problems: irregular times, two axes (one with no white part), missing entries and whole rows."""
    rng = np.random.default_rng(seed)
    system = gpnoise.constant_velocity(accel_var=float(rng.uniform(0.05, 1.0)), dims=2, prior_var=4.0)
    t = np.cumsum(rng.uniform(0.05, 0.5, 250))
    noise = [Matern32(float(rng.uniform(0.1, 1.0)), float(rng.uniform(0.3, 3.0))) + White(0.01),
             Exponential(float(rng.uniform(0.1, 1.0)), float(rng.uniform(0.3, 3.0)))]  # fmt: skip
    z = gpnoise.simulate.trajectory(system, t, noise, rng=rng).z
    z[rng.random(z.shape) < 0.1] = np.nan
    z[40:44] = np.nan
    a = gpnoise.filter(system, z, t, noise=noise, form="covariance")
    b = gpnoise.filter(system, z, t, noise=noise, form="sqrt")
    assert (a.form, b.form) == ("covariance", "sqrt")
    for name in FIELDS:
        _close(getattr(b, name), getattr(a, name), name)


def test_the_square_root_form_with_a_full_white_covariance_and_the_white_filter(rng):
    """A Coregional and an LMC noise (white covariances R full, not diagonal; a latent with none) and the white
    filter."""
    system = gpnoise.random_walk(position_var=0.1, dims=2)
    t = np.arange(300) * 0.2
    noise = Coregional(Matern32(1.0, 2.0) + White(0.05), B=[[1.0, 0.6], [0.6, 1.5]], white=[0.01, 0.02])
    walk = np.cumsum(rng.normal(0.0, np.sqrt(0.1 * 0.2), (t.size, 2)), axis=0)
    z = walk + gpnoise.simulate.coregional_noise(noise, t, rng=rng)
    z[::7, 1] = np.nan
    a = gpnoise.filter(system, z, t, noise=noise, form="covariance")
    b = gpnoise.filter(system, z, t, noise=noise, form="sqrt")
    for name in FIELDS:
        _close(getattr(b, name), getattr(a, name), name)
    white_a = gpnoise.filter(system, z, t, noise=Matern32(1.0, 2.0) + White(0.05), method="kalman", form="covariance")
    white_b = gpnoise.filter(system, z, t, noise=Matern32(1.0, 2.0) + White(0.05), method="kalman", form="sqrt")
    _close(white_b.cov, white_a.cov, "kalman cov")
    lmc = LMC([Coregional(Exponential(1.0, 3.0), B=[[1.0, 0.3], [0.3, 1.0]], white=[0.01, 0.01]),
               Coregional(Matern52(0.5, 1.0), B=[[0.5, 0.0], [0.0, 0.2]], white=[0.0, 0.0])])  # fmt: skip
    _close(gpnoise.filter(system, z, t, noise=lmc, form="sqrt").mean,
           gpnoise.filter(system, z, t, noise=lmc, form="covariance").mean, "lmc")  # fmt: skip


def test_no_white_part_on_a_constant_state_for_a_million_steps():
    """x constant, z = x + v, v Matern-3/2 with no white part at all: the square-root form stays positive
    semi-definite over 10^6 steps (every stored variance positive, the last augmented covariance PSD)."""
    system = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])
    steps = 10**6
    t = np.arange(steps) * 0.1
    noise = [Matern32(1.0, 5.0)]
    z = 0.7 + gpnoise.simulate.noise(Matern32(1.0, 5.0), t[:5000], rng=3)
    z = np.tile(z, (steps // 5000, 1))  # a long series without simulating 10^6 correlated values
    classes = step_classes(system, t)
    model = assemble(system, classes, noise_blocks("augmented", noise, classes, t, None))
    out = kalman(model, z[None], keep=1, sqrt=True)
    assert out.failed[0] == 0 and out.form == "sqrt"
    variances = out.result.cov[0, :, 0, 0]
    assert np.all(variances > 0) and np.all(np.isfinite(out.result.log_pred))
    assert np.all(np.diff(variances[1000:]) <= 1e-18)  # a constant state: each measurement can only sharpen it
    final = out.final_cov[0]
    assert np.linalg.eigvalsh(final).min() >= -1e-15 * np.abs(final).max()
    first = kalman(model._replace(), z[None, :5000], keep=1)  # where both are defined, the same numbers
    _close(out.result.cov[0, :5000], first.result.cov[0], "cov")
    _close(out.result.log_pred[0, :5000], first.result.log_pred[0], "log_pred")


def test_auto_reruns_the_square_root_form_where_the_covariance_form_fails(rng):
    """A very smooth noise (Matern-5/2, lengthscale 5000 gaps) with no white part on a constant state: the
    covariance form's innovation variance loses positivity within a few steps; "auto" gives the square-root
    form's result, finite and PSD."""
    system = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])
    t = np.arange(2000) * 0.1
    noise = Matern52(1.0, 500.0)
    z = 0.5 + gpnoise.simulate.noise(noise + White(1e-12), t, rng=rng)
    with pytest.raises(InputError, match="not positive definite"):
        gpnoise.filter(system, z, t, noise=noise, form="covariance")
    auto = gpnoise.filter(system, z, t, noise=noise)
    sqrt = gpnoise.filter(system, z, t, noise=noise, form="sqrt")
    assert auto.form == "sqrt"
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(auto, name), getattr(sqrt, name))
    assert np.all(auto.cov[:, 0, 0] > 0) and np.isfinite(auto.log_likelihood)


def test_form_errors_are_one_line(rng):
    system = gpnoise.random_walk(0.1)
    t = np.arange(20.0)
    for kwargs, words in ((dict(form="cholesky"), "form"), (dict(form="sqrt", method="exact"), "Kalman core")):
        with pytest.raises(InputError) as caught:
            gpnoise.filter(system, np.zeros(20), t, noise=White(1.0), **kwargs)
        assert words in str(caught.value) and "\n" not in str(caught.value)


def test_the_array_steps_on_random_matrices(rng):
    """lower_triangularise keeps W W^T and leaves a lower-triangular W with a non-negative diagonal; psd_factor
    factors a singular PSD matrix exactly and refuses an indefinite one."""
    for rows, cols in ((4, 8), (6, 6), (3, 5)):
        w = rng.normal(size=(rows, cols))
        gram = w @ w.T
        lower_triangularise(w, rows, cols, np.empty(cols, dtype=np.int64))
        np.testing.assert_allclose(w @ w.T, gram, rtol=1e-12, atol=1e-12)
        assert np.all(np.triu(w, 1) == 0.0) and np.all(np.diag(w) >= 0)
    root = rng.normal(size=(5, 3))
    singular = root @ root.T  # rank 3
    out = np.zeros((5, 5))
    assert psd_factor(singular, 5, out)
    np.testing.assert_allclose(out @ out.T, singular, rtol=1e-10, atol=1e-10)
    assert not psd_factor(np.array([[1.0, 2.0], [2.0, 1.0]]), 2, np.zeros((2, 2)))


@pytest.mark.parametrize("variance", [0.3, 1e-30, 0.0])
def test_the_scalar_update_is_the_covariance_update_on_random_factors(variance, rng):
    """scalar_root_update on one observed axis: S+ S+^T = P - P h h^T P / s, the gain P h / s and chol^2 = s
    (s = r + h P h^T), S+ lower-triangular; with no white variance too, where the observed direction is then
    known exactly (h P+ h^T = 0). A negative variance or s = 0 is refused and the factor left as it was."""
    for n in (1, 2, 4, 7):
        factor = np.tril(rng.normal(size=(n, n)))
        cov, h = factor @ factor.T, rng.normal(size=n)
        g_arr, r = np.zeros((2, n)), np.zeros((2, 2))
        g_arr[1], r[1, 1] = factor.T @ h, variance
        s = variance + h @ cov @ h
        chol, gain, updated = np.zeros((1, 1)), np.zeros((n, 1)), factor.copy()
        assert scalar_root_update(updated, g_arr, 1, r, np.zeros(n), chol, gain)
        expected = cov - np.outer(cov @ h, cov @ h) / s
        np.testing.assert_allclose(updated @ updated.T, expected, rtol=1e-10, atol=1e-12 * np.abs(cov).max())
        np.testing.assert_allclose(gain[:, 0], cov @ h / s, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(chol[0, 0] ** 2, s, rtol=1e-12)
        assert np.all(np.triu(updated, 1) == 0.0)
        if variance == 0.0:
            assert abs(h @ updated @ updated.T @ h) <= 1e-12 * s
    factor = np.tril(rng.normal(size=(3, 3)))
    for g_row, variance in ((factor.T @ np.ones(3), -1e-3), (np.zeros(3), 0.0)):
        g_arr, r, kept = np.zeros((1, 3)), np.full((1, 1), variance), factor.copy()
        g_arr[0] = g_row
        assert not scalar_root_update(kept, g_arr, 0, r, np.zeros(3), np.zeros((1, 1)), np.zeros((3, 1)))
        assert np.array_equal(kept, factor)
