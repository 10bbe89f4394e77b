"""The one-step predictive of a noise series (against a dense conditional), and its LOO-PIT replicates."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.stats

import gpnoise
from gpnoise import InputError
from gpnoise.families import family
from gpnoise.fit.checks import coregional_one_step, with_one_step_predictive
from gpnoise.fit.likelihood import one_step_predictive
from gpnoise.fit.posterior import posterior_tree
from gpnoise.kernels import RBF, Exponential, Matern32, Matern52, White


@pytest.mark.parametrize("kernel", [Matern32(1.0, 2.0) + White(0.05), Exponential(0.5, 0.3), Matern52(2.0, 1.0)])
def test_one_step_predictive_is_the_dense_conditional(kernel):
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.05, 0.3, 60))
    v = gpnoise.simulate.noise(kernel, t, axes=2, rng=5)
    v[[7, 30], [0, 1]] = np.nan
    mean, variance = one_step_predictive(v, t, kernel)
    gram = kernel.gram(t)
    for axis in range(2):
        for k in range(1, t.size):
            past = np.flatnonzero(~np.isnan(v[:k, axis]))
            weights = np.linalg.solve(gram[np.ix_(past, past)], gram[past, k])
            np.testing.assert_allclose(mean[k, axis], weights @ v[past, axis], rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(variance[k, axis], gram[k, k] - weights @ gram[past, k], rtol=1e-8)
    assert mean[0] == pytest.approx([0.0, 0.0]) and variance[0] == pytest.approx([kernel(0.0)] * 2)
    densities = scipy.stats.norm.logpdf(v, mean, np.sqrt(variance))
    assert np.nansum(densities) == pytest.approx(gpnoise.log_likelihood(v, t, kernel).total, rel=1e-12)


def test_one_step_predictive_refuses_what_it_cannot_do():
    t = 0.1 * np.arange(20)
    with pytest.raises(InputError, match="no exact state-space form"):
        one_step_predictive(np.zeros((20, 1)), t, RBF(1.0, 1.0))
    with pytest.raises(InputError, match="expected a gpnoise kernel"):
        one_step_predictive(np.zeros((20, 1)), t, "matern32")


def test_loo_pit_replicates_are_calibrated_for_the_right_model():
    kernel = Matern32(1.0, 2.0) + White(0.05)
    t = 0.1 * np.arange(400)
    v = gpnoise.simulate.noise(kernel, t, axes=2, rng=1)
    rng = np.random.default_rng(2)
    # A tight "posterior" around the truth: the replicates' PIT must be close to uniform.
    samples = {
        "variance": 1.0 + 0.01 * rng.standard_normal((2, 50)),
        "lengthscale": 2.0 + 0.01 * rng.standard_normal((2, 50)),
        "white_variance": 0.05 + 0.0005 * rng.standard_normal((2, 50)),
    }
    tree = posterior_tree(family("matern32+white"), samples, t, v)
    checked = with_one_step_predictive(tree, v, t, rng=3)
    replicates = checked["posterior_predictive"]["v"].values
    assert replicates.shape == (2, 50, 400, 2)
    pit = np.mean(replicates < v, axis=(0, 1)).ravel()
    assert scipy.stats.kstest(pit, "uniform").pvalue > 0.01
    wider = {name: values * 9 if "variance" in name else values for name, values in samples.items()}
    wrong = posterior_tree(family("matern32+white"), wider, t, v)  # every variance 9x: PIT piles up at 0.5
    wrong_replicates = with_one_step_predictive(wrong, v, t, rng=3)["posterior_predictive"]["v"].values
    too_wide = np.mean(wrong_replicates < v, axis=(0, 1))
    assert scipy.stats.kstest(too_wide.ravel(), "uniform").pvalue < 1e-6  # a wrong model is seen
    with pytest.raises(InputError, match="without missing cells"):
        with_one_step_predictive(tree, np.where(t[:, None] < 1, np.nan, v), t)


@pytest.mark.parametrize("name", ["icm:exponential+white", "lmc:exponential+matern32+white", "icm:sho+white"])
def test_coregional_one_step_is_the_dense_sequential_conditional(name):
    # Cell (t, a) given every cell before it in time-major order: from the Cholesky factor of the full
    # (T m) x (T m) covariance, variance L_ii^2 and mean v_i - L_ii (L^-1 v)_i.
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.05, 0.3, 40))
    fam = family(name, dims=3)
    params = {key: float(rng.uniform(0.3, 1.5)) for key in fam.param_names}
    params = {key: 1e-6 * value if "variance" in key else value for key, value in params.items()}  # micro-units
    kernel = fam.kernels(params)
    v = gpnoise.simulate.coregional_noise(kernel, t, np.random.default_rng(8))
    factor = np.linalg.cholesky(kernel.gram(t))
    flat = v.ravel()
    scale = np.diag(factor)
    expected_mean = (flat - scale * scipy.linalg.solve_triangular(factor, flat, lower=True)).reshape(v.shape)
    mean, variance = coregional_one_step(fam, params, t, v)
    np.testing.assert_allclose(variance, (scale**2).reshape(v.shape), rtol=1e-9)
    np.testing.assert_allclose(mean, expected_mean, rtol=1e-8, atol=1e-9 * np.abs(v).max())
    # their log densities are the model's log_likelihood terms
    tree = posterior_tree(fam, {key: np.full((1, 1), value) for key, value in params.items()}, t, v)
    np.testing.assert_allclose(scipy.stats.norm.logpdf(v, mean, np.sqrt(variance)),
                               tree["log_likelihood"]["v"].values[0, 0], rtol=1e-10)  # fmt: skip


def test_loo_pit_replicates_of_a_coregionalised_model_are_calibrated_and_not_the_marginal():
    t = 0.1 * np.arange(300)
    fam = family("icm:exponential+white", dims=2)
    truth = {
        "variance_0": 1.0,
        "variance_1": 1.0,
        "cpc_odds_1_0": 19.0,
        "lengthscale": 1.0,
        "white_variance_0": 0.05,
        "white_variance_1": 0.05,
    }  # fmt: skip  (correlation 0.9)
    v = gpnoise.simulate.coregional_noise(fam.kernels(truth), t, np.random.default_rng(1))
    samples = {key: np.full((2, 40), value) for key, value in truth.items()}
    tree = posterior_tree(fam, samples, t, v)
    replicates = with_one_step_predictive(tree, v, t, rng=3)["posterior_predictive"]["v"].values
    pit = np.mean(replicates < v, axis=(0, 1))
    assert scipy.stats.kstest(pit.ravel(), "uniform").pvalue > 0.01
    # the second axis' replicates are conditioned on the first at the same step: their spread is that
    # conditional's, about 0.7 of the axis' own one-step predictive (which ignores the first axis)
    spread = replicates.std(axis=(0, 1))
    marginal = np.sqrt(one_step_predictive(v[:, [1]], t, fam.kernel(truth, 1))[1][:, 0])
    conditional = np.sqrt(coregional_one_step(fam, truth, t, v)[1][:, 1])
    assert np.median(spread[:, 1] / marginal) == pytest.approx(np.median(conditional / marginal), rel=0.05)
    assert np.median(conditional / marginal) < 0.8
