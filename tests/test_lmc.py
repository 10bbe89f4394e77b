"""The linear model of coregionalisation (LMC: latent kernels with their own B_q): the O(T) joint likelihood,
its gradient and the filter against dense references built from the full (T m) x (T m) covariance; the ICM
as its special case; simulation, fits and bad input."""

import numpy as np
import pytest

import gpnoise
from gpnoise.errors import InputError
from gpnoise.families.registry import family, latent_of, root_name
from gpnoise.fit.likelihood import family_log_likelihood
from gpnoise.kernels import LMC, SHO, Coregional, Exponential, Matern32
from tests.conftest import family_central_differences
from tests.test_coregional import (
    B3,
    assert_filter_equals_the_dense_conditional,
    assert_simulation_has_the_gram,
    correlated_series,
    dense_log_likelihood,
    odds_of,
)

#: A second latent's covariance across the axes, correlated differently from B3 (which is negative in x-z).
B2 = np.array([[1.0e-4, -4.0e-5, 2.0e-5], [-4.0e-5, 9.0e-5, 1.0e-5], [2.0e-5, 1.0e-5, 6.0e-5]])


def lmc_params(name: str, bs: list[np.ndarray], shapes: list[dict], white=None) -> dict:
    """The named parameters of an LMC family from each latent's B_q and shape parameters."""
    m = bs[0].shape[0]
    params = {}
    for q, (b, shape) in enumerate(zip(bs, shapes, strict=True)):
        own = {f"variance_{a}": b[a, a] for a in range(m)} | odds_of(b) | shape
        params |= {f"k{q}_{key}": value for key, value in own.items()}
    if white is not None:
        params |= {f"white_variance_{a}": w for a, w in enumerate(white)}
    return {key: params[key] for key in family(name, dims=m).param_names}


CASES = [
    ("lmc:exponential+sho+white", [B3, B2], [{"lengthscale": 0.4}, {"w0": 8.0, "Q": 2.0}], [1e-5, 2e-5, 5e-6],
     Coregional(Exponential(1.0, 0.4), B3, [1e-5, 2e-5, 5e-6]) + Coregional(SHO(S0=1 / 16, w0=8.0, Q=2.0), B2)),
    ("lmc:matern32+exponential", [B3[:2, :2], B2[:2, :2]], [{"lengthscale": 0.7}, {"lengthscale": 3.0}], None,
     Coregional(Matern32(1.0, 0.7), B3[:2, :2]) + Coregional(Exponential(1.0, 3.0), B2[:2, :2])),
]  # fmt: skip


@pytest.mark.parametrize("name, bs, shapes, white, noise", CASES)
def test_joint_likelihood_and_gradient_equal_the_dense_tm_by_tm_reference(name, bs, shapes, white, noise):
    times = np.cumsum(np.random.default_rng(1).uniform(0.02, 0.08, 150))
    values = correlated_series(noise, times, seed=2)
    params = lmc_params(name, bs, shapes, white)
    fam = family(name, dims=bs[0].shape[0])
    assert isinstance(fam.kernels(params), LMC) and repr(fam.kernels(params)) == repr(noise)
    point = np.array(list(params.values()))
    total, grad, log_pred = family_log_likelihood(name, point, times, values)
    assert total == pytest.approx(dense_log_likelihood(noise.gram(times), values), rel=1e-8)
    assert log_pred.sum() == pytest.approx(total, rel=1e-10)  # the sequential conditionals sum to the joint
    for q, b in enumerate(bs):
        np.testing.assert_allclose(fam.coregionalisation(params, q), b, rtol=1e-12)
    numeric = family_central_differences(name, point, times, values)
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-6 * np.max(np.abs(grad)))
    lags = np.array([0.0, 0.05, 0.3])
    draws = {key: np.array([value]) for key, value in params.items()}
    for axis in range(fam.axes):  # each axis' marginal kernel: sum_q B_q[a, a] k_q, the white part at lag 0
        np.testing.assert_allclose(fam.covariance(draws, lags, axis)[0], noise(lags)[:, axis, axis], rtol=1e-12)
        np.testing.assert_allclose(fam.kernel(params, axis)(lags), noise(lags)[:, axis, axis], rtol=1e-12)


def test_an_lmc_of_one_kernel_twice_is_the_icm_with_the_summed_b():
    """Two latents with the same kernel: K = (B1 + B2) k, the ICM's likelihood to rounding."""
    times = np.cumsum(np.random.default_rng(3).uniform(0.02, 0.08, 200))
    icm = Coregional(Exponential(1.0, 0.5), B3 + B2, [1e-5, 1e-5, 1e-5])
    values = correlated_series(icm, times, seed=4)
    lmc = lmc_params("lmc:exponential+exponential+white", [B3, B2], [{"lengthscale": 0.5}] * 2, [1e-5] * 3)
    single = {f"variance_{a}": (B3 + B2)[a, a] for a in range(3)} | odds_of(B3 + B2) | {"lengthscale": 0.5}
    single |= {f"white_variance_{a}": 1e-5 for a in range(3)}
    single = {key: single[key] for key in family("icm:exponential+white", dims=3).param_names}
    joint = family_log_likelihood("lmc:exponential+exponential+white", np.array(list(lmc.values())), times, values)
    one = family_log_likelihood("icm:exponential+white", np.array(list(single.values())), times, values)
    assert joint[0] == pytest.approx(one[0], rel=1e-11)
    np.testing.assert_allclose(joint[2], one[2], rtol=1e-8, atol=1e-10)


def test_filter_with_lmc_noise_equals_the_dense_gaussian_conditional():
    assert_filter_equals_the_dense_conditional(CASES[0][-1])


def test_filter_draws_of_the_lmc_family_equal_filters_with_their_lmc_noise():
    times = np.cumsum(np.random.default_rng(14).uniform(0.05, 0.2, 50))
    system = gpnoise.constant_velocity(accel_var=0.3, dims=2)
    z = np.cumsum(np.random.default_rng(15).normal(size=(50, 2)), axis=0) * 0.01
    z[5, 0] = np.nan
    name = "lmc:matern32+exponential+white"
    fam = family(name, dims=2)
    first = lmc_params(name, [B3[:2, :2], B2[:2, :2]], [{"lengthscale": 0.5}, {"lengthscale": 4.0}], [1e-5, 2e-5])
    second = lmc_params(name, [B2[:2, :2], B3[:2, :2]], [{"lengthscale": 2.0}, {"lengthscale": 0.2}], [3e-5, 1e-5])
    draws = {key: np.array([first[key], second[key]]) for key in fam.param_names}
    out = gpnoise.filter_draws(system, z, times, name, draws)
    for s, params in enumerate((first, second)):
        single = gpnoise.filter(system, z, times, noise=fam.kernels(params))
        np.testing.assert_allclose(out.result.mean[s], single.mean, rtol=1e-9, atol=1e-12)
        assert out.result.log_likelihood[s] == pytest.approx(single.log_likelihood, rel=1e-10)


@pytest.mark.slow
def test_simulated_lmc_noise_has_the_model_covariance():
    """The sum of the terms' independent draws."""
    noise = Coregional(Exponential(1.0, 0.2), B3 / 1e-4, [0.2, 0.0, 0.05]) + Coregional(Matern32(1.0, 3.0), B2 / 1e-4)
    assert_simulation_has_the_gram(noise, 16)


@pytest.mark.slow
def test_ml2_separates_a_slow_and_a_fast_latent_and_beats_the_icm():
    """Axes sharing a fast component in one proportion and a slow one in another: the LMC recovers both
    timescales and both correlations, and the single-kernel ICM cannot express it."""
    times = np.cumsum(np.random.default_rng(8).uniform(0.02, 0.05, 1500))
    fast = np.array([[1.0, 0.8], [0.8, 1.0]]) * 1e-4
    slow = np.array([[1.0, -0.7], [-0.7, 1.0]]) * 1e-4
    noise = Coregional(Exponential(1.0, 0.05), fast, [1e-6, 1e-6]) + Coregional(Exponential(1.0, 0.7), slow)
    values = correlated_series(noise, times, seed=9, missing=0.05)
    fit = gpnoise.fit_ml2(values, times, "lmc:exponential+exponential+white")
    icm = gpnoise.fit_ml2(values, times, "icm:exponential+white")
    assert fit.log_likelihood > icm.log_likelihood + 50
    fam = family("lmc:exponential+exponential+white", dims=2)
    latents = sorted(range(2), key=lambda q: fit.params[f"k{q}_lengthscale"])
    for q, truth, length in zip(latents, (fast, slow), (0.05, 0.7), strict=True):
        b = fam.coregionalisation(fit.params, q)
        assert b[0, 1] / np.sqrt(b[0, 0] * b[1, 1]) == pytest.approx(truth[0, 1] / 1e-4, abs=0.15)
        assert fit.params[f"k{q}_lengthscale"] == pytest.approx(length, rel=0.5)
    assert isinstance(fit.kernel, LMC) and fit.kernel.axes == 2
    table = gpnoise.compare(values, times, kernels=["icm:exponential+white", "lmc:exponential+exponential+white"])
    assert table.index[0] == "lmc:exponential+exponential+white"


@pytest.mark.short_chains
@pytest.mark.slow
def test_nuts_gives_each_latent_its_own_lkj_prior():
    times = np.cumsum(np.random.default_rng(10).uniform(0.05, 0.1, 600))
    noise = Coregional(Exponential(1.0, 0.1), np.array([[1.0, 0.7], [0.7, 1.0]]), [0.01, 0.01]) + Coregional(
        Matern32(1.0, 1.0), np.array([[1.0, -0.6], [-0.6, 0.8]])
    )
    values = correlated_series(noise, times, seed=11, missing=0.0)
    name = "lmc:exponential+matern32+white"
    tree = gpnoise.fit_posterior(values, times, name, draws=300, tune=300, chains=2, random_seed=1,
                                 sampler="nutpie")  # fmt: skip
    posterior = tree["posterior"]
    assert {"k0_cpc_odds_1_0_beta", "k1_cpc_odds_1_0_beta"} <= set(posterior.data_vars)
    assert set(family(name, dims=2).param_names) <= set(posterior.data_vars)
    assert tree["log_likelihood"]["v"].shape[-2:] == values.shape
    odds = [posterior[f"k{q}_cpc_odds_1_0"].values.ravel() for q in range(2)]
    fast, slow = ((x - 1) / (x + 1) for x in odds)
    assert np.quantile(fast, 0.01) < 0.7 < np.quantile(fast, 0.99) and np.quantile(fast, 0.05) > 0.0
    assert np.quantile(slow, 0.01) < -0.6 < np.quantile(slow, 0.99) and np.quantile(slow, 0.95) < 0.0


def test_parameter_names_carry_their_latent():
    fam = family("LMC: Matern12 + SHO + white", dims=2)
    assert fam.name == "lmc:exponential+sho+white" and fam.latents == ("exponential", "sho")
    assert fam.param_names == ("k0_variance_0", "k0_variance_1", "k0_cpc_odds_1_0", "k0_lengthscale",
                               "k1_variance_0", "k1_variance_1", "k1_cpc_odds_1_0", "k1_w0", "k1_Q",
                               "white_variance_0", "white_variance_1")  # fmt: skip
    assert [root_name(n) for n in fam.param_names[:4]] == ["variance", "variance", "cpc_odds", "lengthscale"]
    assert [latent_of(n) for n in fam.param_names] == [0, 0, 0, 0, 1, 1, 1, 1, 1, None, None]
    assert fam.state_dim == 3 and fam.codes == (0, 3)
    assert family("lmc:rbf+exponential", dims=2).approximation.startswith("rbf: ")


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: family("lmc:exponential", dims=3), "2 to 4 state-space latent kernels"),
        (lambda: family("lmc:exponential+white", dims=3), "2 to 4 state-space latent kernels"),
        (lambda: family("lmc:exponential+rationalquadratic", dims=3), "2 to 4 state-space latent kernels"),
        (lambda: family("lmc:exponential+bogus", dims=3), "2 to 4 state-space latent kernels"),
        (lambda: family("lmc:exponential+matern32", dims=1), "at least 2 axes"),
        (lambda: family("lmc:exponential+matern32", "random_walk", dims=2), "noise series"),
        (lambda: LMC((Coregional(Exponential(), np.eye(2)), Coregional(Exponential(), np.eye(3)))), "same axes"),
        (lambda: LMC((Coregional(Exponential(), np.eye(2)), Exponential())), "Coregional terms"),
        (lambda: family("lmc:exponential+matern32", dims=2).kernels({"k0_lengthscale": 1.0}), "needs"),
    ],
)
def test_bad_input_is_refused_in_one_line(make, message):
    with pytest.raises(InputError) as error:
        make()
    assert message in str(error.value) and "\n" not in str(error.value)


def test_an_oscillation_above_the_nyquist_frequency_is_flagged():
    """On a regular grid (gap 0.05 s, Nyquist 62.8 rad/s) ML-II may pick an alias of a ringing at 8 rad/s;
    fit_ml2 says so. The frequencies are those of the oscillating parts only (an overdamped SHO has none)."""
    from gpnoise.errors import AliasingWarning
    from gpnoise.fit.ml2 import _warn_if_aliased, oscillation_frequencies

    fam = family("lmc:exponential+sho+white", dims=2)
    assert oscillation_frequencies(fam, {"k0_lengthscale": 1.0, "k1_w0": 10.0, "k1_Q": 0.4}) == {}
    ringing = oscillation_frequencies(fam, {"k0_lengthscale": 1.0, "k1_w0": 10.0, "k1_Q": 2.0})
    assert ringing == {"k1_w0": pytest.approx(10.0 * np.sqrt(1 - 1 / 16))}
    grid = 0.05 * np.arange(10)
    with pytest.warns(AliasingWarning, match="k1_w0 gives an oscillation at 70"):
        _warn_if_aliased(fam, {"k1_w0": 70.0, "k1_Q": 50.0}, grid)
    _warn_if_aliased(fam, {"k1_w0": 60.0, "k1_Q": 50.0}, grid)  # below pi / 0.05: silent (warnings are errors)
    assert oscillation_frequencies(family("matern32*cosine"), {"period": 0.5}) == {"period": pytest.approx(4 * np.pi)}
    b = np.array([[2e-4, 3e-5], [3e-5, 1e-4]])
    noise = Coregional(Exponential(1.0, 0.5), b, [1e-5, 1e-5]) + Coregional(SHO(S0=1 / 16, w0=8.0, Q=2.0), B2[:2, :2])
    times = 0.05 * np.arange(400)
    values = gpnoise.simulate.coregional_noise(noise, times, rng=5)
    with pytest.warns(AliasingWarning, match="Nyquist frequency 62.8"):
        fit = gpnoise.fit_ml2(values, times, "lmc:exponential+sho+white")
    assert fit.params["k1_w0"] > np.pi / 0.05  # an alias of the ringing at 8 rad/s ...
    truth = lmc_params(fam.name, [b, B2[:2, :2]], [{"lengthscale": 0.5}, {"w0": 8.0, "Q": 2.0}], [1e-5, 1e-5])
    simulated = family_log_likelihood(fam, np.array(list(truth.values())), times, values, False)[0]
    assert fit.log_likelihood > simulated  # ... that these regular times favour over the simulated parameters
