"""Noise correlated across axes (ICM): the O(T) joint likelihood and filter against dense references built
from the full (T m) x (T m) covariance, the independent limit, gradients, fits and bad input."""

import numpy as np
import pytest

import gpnoise
from gpnoise.errors import InputError
from gpnoise.families import family
from gpnoise.fit.likelihood import family_log_likelihood
from gpnoise.kernels import Coregional, Exponential, Matern32, White
from tests.conftest import family_central_differences

B3 = np.array([[2.0e-4, 3.0e-5, -5.0e-5], [3.0e-5, 1.2e-4, -1.0e-5], [-5.0e-5, -1.0e-5, 4.0e-5]])


def odds_of(b: np.ndarray) -> dict[str, float]:
    """The cpc_odds parameters of the correlation of ``b`` (the inverse of cpc_cholesky)."""
    d = np.sqrt(np.diag(b))
    chol = np.linalg.cholesky(b / np.outer(d, d))
    out = {}
    for i in range(1, b.shape[0]):
        used = 0.0
        for j in range(i):
            z = chol[i, j] / np.sqrt(1.0 - used)
            used += chol[i, j] ** 2
            out[f"cpc_odds_{i}_{j}"] = (1 + z) / (1 - z)
    return out


def icm_params(name: str, b: np.ndarray, shape: dict, white=None) -> dict:
    params = {f"variance_{a}": b[a, a] for a in range(b.shape[0])} | odds_of(b) | shape
    if white is not None:
        params |= {f"white_variance_{a}": w for a, w in enumerate(white)}
    fam = family(name, dims=b.shape[0])
    return {key: params[key] for key in fam.param_names}


def dense_log_likelihood(gram: np.ndarray, values: np.ndarray) -> float:
    y = values.ravel()
    observed = ~np.isnan(y)
    chol = np.linalg.cholesky(gram[np.ix_(observed, observed)])
    white = np.linalg.solve(chol, y[observed])
    return float(-0.5 * white @ white - np.log(np.diag(chol)).sum() - 0.5 * observed.sum() * np.log(2 * np.pi))


def correlated_series(noise: Coregional, times: np.ndarray, seed: int, missing: float = 0.15) -> np.ndarray:
    rng = np.random.default_rng(seed)
    values = (np.linalg.cholesky(noise.gram(times)) @ rng.normal(size=times.size * noise.axes)).reshape(-1, noise.axes)
    hole = rng.random(values.shape) < missing
    hole[:, 0] &= False  # the first axis complete: some axes missing only
    values[hole] = np.nan
    return values


CASES = [
    ("icm:exponential+white", B3, {"lengthscale": 0.4}, [1e-5, 2e-5, 5e-6], Exponential(1.0, 0.4)),
    ("icm:matern32+white", B3, {"lengthscale": 0.7}, [1e-5, 2e-5, 5e-6], Matern32(1.0, 0.7)),
    ("icm:exponential", B3[:2, :2], {"lengthscale": 1.5}, None, Exponential(1.0, 1.5)),
]


@pytest.mark.parametrize("name, b, shape, white, kernel", CASES)
def test_joint_likelihood_equals_the_dense_tm_by_tm_reference(name, b, shape, white, kernel):
    noise = Coregional(kernel, b, white)
    times = np.cumsum(np.random.default_rng(1).uniform(0.02, 0.08, 150))
    values = correlated_series(noise, times, seed=2)
    params = icm_params(name, b, shape, white)
    total, grad, log_pred = family_log_likelihood(name, np.array(list(params.values())), times, values)
    reference = dense_log_likelihood(noise.gram(times), values)
    assert total == pytest.approx(reference, rel=1e-8)
    assert log_pred.sum() == pytest.approx(total, rel=1e-10)  # the sequential conditionals sum to the joint
    np.testing.assert_allclose(family(name, dims=b.shape[0]).coregionalisation(params), b, rtol=1e-12)
    point = np.array(list(params.values()))
    numeric = family_central_differences(name, point, times, values)
    for i in range(point.size):
        assert grad[i] == pytest.approx(numeric[i], rel=1e-5, abs=1e-3 * np.max(np.abs(grad)) * 1e-3)


@pytest.mark.parametrize("name, b, shape, white, kernel", CASES)
def test_log_likelihood_takes_coregional_noise_cell_by_cell(name, b, shape, white, kernel):
    # gpnoise.log_likelihood of a Coregional kernel: each observed cell's sequential conditional, equal to the
    # dense (T m) x (T m) Cholesky's and to the family's pointwise terms; the whole its joint log density.
    noise = Coregional(kernel, b, white)
    times = np.cumsum(np.random.default_rng(3).uniform(0.02, 0.08, 120))
    values = correlated_series(noise, times, seed=4)
    ours = gpnoise.log_likelihood(values, times, noise)
    dense = gpnoise.fit.likelihood.dense_log_likelihood(values, times, noise)
    np.testing.assert_allclose(ours.log_pred, dense.log_pred, rtol=1e-8, atol=1e-10)
    assert ours.total == pytest.approx(dense_log_likelihood(noise.gram(times), values), rel=1e-10)
    assert np.all(ours.log_pred[np.isnan(values)] == 0.0)
    params = icm_params(name, b, shape, white)
    _, _, family_terms = family_log_likelihood(name, np.array(list(params.values())), times, values, with_grad=False)
    np.testing.assert_allclose(ours.log_pred, family_terms, rtol=1e-9, atol=1e-10)


def test_log_likelihood_takes_lmc_noise_and_the_map_kernel_of_a_coregionalised_fit():
    from gpnoise.fit.laplace import fit_laplace, fit_map
    from gpnoise.kernels import SHO

    times = np.cumsum(np.random.default_rng(5).uniform(0.02, 0.08, 100))
    lmc = Coregional(Exponential(1.0, 0.4), B3[:2, :2], [1e-5, 2e-5]) + Coregional(SHO(1.0, 6.0, 3.0), B3[1:, 1:])
    values = correlated_series(lmc, times, seed=6)
    ours = gpnoise.log_likelihood(values, times, lmc)
    dense = gpnoise.fit.likelihood.dense_log_likelihood(values, times, lmc)
    np.testing.assert_allclose(ours.log_pred, dense.log_pred, rtol=1e-8, atol=1e-10)
    # MAP and Laplace of the ICM (its LKJ partial correlations are Beta variables, the odds their functions):
    # the mode's kernel is the Coregional over both axes, whose likelihood is the one reported.
    mode = fit_map(values, times, "icm:exponential+white")
    assert isinstance(mode.kernel, Coregional) and mode.kernel.axes == 2
    assert gpnoise.log_likelihood(values, times, mode.kernel).total == pytest.approx(mode.log_likelihood, rel=1e-10)
    tree = fit_laplace(values, times, "icm:exponential+white", draws=50, chains=2, random_seed=1)
    assert tree["posterior"]["cpc_odds_1_0"].shape == (2, 50) and np.all(tree["posterior"]["cpc_odds_1_0"] > 0)
    assert "cpc_odds_1_0_beta_logodds__" in tree["laplace"]["param"].values


def test_diagonal_b_gives_back_the_independent_scaled_model_exactly():
    times = np.cumsum(np.random.default_rng(3).uniform(0.02, 0.08, 200))
    b = np.diag(np.diag(B3))
    values = correlated_series(Coregional(Matern32(1.0, 0.5), b, [1e-5, 1e-5, 1e-5]), times, seed=4)
    params = icm_params("icm:matern32+white", b, {"lengthscale": 0.5}, [1e-5, 1e-5, 1e-5])
    assert all(value == 1.0 for key, value in params.items() if key.startswith("cpc"))
    scaled = {key: value for key, value in params.items() if not key.startswith("cpc")}
    icm = family_log_likelihood("icm:matern32+white", np.array(list(params.values())), times, values)
    independent = family_log_likelihood("scaled:matern32+white", np.array(list(scaled.values())), times, values)
    assert icm[0] == pytest.approx(independent[0], rel=1e-12)
    np.testing.assert_allclose(icm[2], independent[2], rtol=1e-9, atol=1e-12)


def assert_filter_equals_the_dense_conditional(noise) -> None:
    """A random walk in 3 axes measured through ``noise`` (Coregional or LMC): log p(z) and E[x_T | z] of the
    augmented filter against the dense Gaussian joint of motion and noise."""
    times = np.cumsum(np.random.default_rng(5).uniform(0.05, 0.2, 60))
    q, prior = 1e-4, 1e-2
    system = gpnoise.random_walk(position_var=q, dims=3, prior_var=prior)
    rng = np.random.default_rng(6)
    path = np.cumsum(np.sqrt(q * np.diff(times, prepend=times[0]))[:, None] * rng.normal(size=(60, 3)), axis=0)
    z = path + correlated_series(noise, times, seed=7, missing=0.0)
    z[10, 1] = z[30, 2] = np.nan
    result = gpnoise.filter(system, z, times, noise=noise, method="augmented")
    elapsed = np.minimum.outer(times, times) - times[0]
    motion = np.kron(prior + q * elapsed, np.eye(3))  # x_0 ~ N(0, prior I), independent increments
    gram = motion + noise.gram(times)
    assert result.log_likelihood == pytest.approx(dense_log_likelihood(gram, z), rel=1e-9)
    y = z.ravel()
    observed = ~np.isnan(y)
    last = slice(3 * 59, 3 * 60)
    mean = motion[last][:, observed] @ np.linalg.solve(gram[np.ix_(observed, observed)], y[observed])
    np.testing.assert_allclose(result.mean[-1], mean, rtol=1e-7, atol=1e-12)


def test_filter_with_coregional_noise_equals_the_dense_gaussian_conditional():
    assert_filter_equals_the_dense_conditional(Coregional(Exponential(1.0, 0.6), B3, [1e-5, 2e-5, 5e-6]))


def test_filter_draws_of_the_coregionalised_family_equal_filters_with_their_coregional_noise():
    times = np.cumsum(np.random.default_rng(14).uniform(0.05, 0.2, 50))
    system = gpnoise.constant_velocity(accel_var=0.3, dims=2)
    z = np.cumsum(np.random.default_rng(15).normal(size=(50, 2)), axis=0) * 0.01
    z[5, 0] = np.nan
    fam = family("icm:matern32+white", dims=2)
    draws = {"variance_0": np.array([1e-4, 3e-4]), "variance_1": np.array([2e-4, 1e-4]),
             "cpc_odds_1_0": np.array([0.3, 4.0]), "lengthscale": np.array([0.5, 2.0]),
             "white_variance_0": np.array([1e-5, 2e-5]), "white_variance_1": np.array([3e-5, 1e-5])}  # fmt: skip
    out = gpnoise.filter_draws(system, z, times, "icm:matern32+white", draws)
    for s in range(2):
        noise = fam.kernels({name: float(values[s]) for name, values in draws.items()})
        single = gpnoise.filter(system, z, times, noise=noise)
        np.testing.assert_allclose(out.result.mean[s], single.mean, rtol=1e-9, atol=1e-12)
        assert out.result.log_likelihood[s] == pytest.approx(single.log_likelihood, rel=1e-10)
    # The other methods filter each axis' noise alone: refused, not answered without the cross-axis terms.
    for method, extra in (("kalman", {}), ("ar", {"window": 3}), ("paper", {"window": 3})):
        with pytest.raises(InputError, match=f"coregionalised noise propagates through 'augmented', not '{method}'"):
            gpnoise.filter_draws(system, z, times, "icm:matern32+white", draws, method=method, **extra)


@pytest.mark.parametrize("name", ["icm:exponential+white", "icm:matern32+white", "icm:sho+white",
                                  "lmc:exponential+sho+white", "lmc:matern32+exponential+white"])  # fmt: skip
def test_a_coregional_kernel_and_its_family_share_one_assembly(name):
    """gpnoise.filter's Coregional/LMC block and the fitting family's compiled model are the same arrays: the
    one assembly, fed by the kernel's form on one side and the family's builder on the other (bitwise for the
    Matern bases; the SHO's form and builder parameterise its variance differently, to rounding)."""
    from gpnoise.families.coregional import icm_model
    from gpnoise.filters.model import arrays_block, coregional_block, series_classes

    rng = np.random.default_rng(7)
    fam = family(name, dims=3)
    params = {n: float(rng.uniform(0.5, 2.0)) for n in fam.noise_names}
    classes = series_classes(np.cumsum(rng.uniform(0.05, 0.15, 40)))
    from_kernel = coregional_block(fam.kernels(params), classes)
    values = np.array([params[n] for n in fam.noise_names])
    from_family = arrays_block(icm_model(fam.codes, fam.nugget, values, 3, classes.gaps, False))
    for field, a, b in zip(from_kernel._fields, from_kernel, from_family, strict=True):
        if "sho" in name:
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15 * np.abs(b).max(), err_msg=field)
        else:
            np.testing.assert_array_equal(a, b, err_msg=field)


def test_ml2_recovers_the_cross_axis_correlation_and_beats_the_scaled_model():
    times = np.cumsum(np.random.default_rng(8).uniform(0.02, 0.05, 800))
    noise = Coregional(Exponential(1.0, 0.4), B3, [1e-5, 1e-5, 1e-5])
    values = correlated_series(noise, times, seed=9, missing=0.05)
    fit = gpnoise.fit_ml2(values, times, "icm:exponential+white")
    scaled = gpnoise.fit_ml2(values, times, "scaled:exponential+white")
    b = family("icm:exponential+white", dims=3).coregionalisation(fit.params)
    corr = b / np.sqrt(np.outer(np.diag(b), np.diag(b)))
    truth = B3 / np.sqrt(np.outer(np.diag(B3), np.diag(B3)))
    np.testing.assert_allclose(corr, truth, atol=0.12)
    assert fit.log_likelihood > scaled.log_likelihood + 20
    assert isinstance(fit.kernel, Coregional) and fit.kernel.axes == 3


@pytest.mark.short_chains
@pytest.mark.slow
def test_nuts_with_the_lkj_prior_covers_the_correlation():
    times = np.cumsum(np.random.default_rng(10).uniform(0.05, 0.1, 300))
    b = np.array([[1.0, -0.6], [-0.6, 0.8]])
    values = correlated_series(Coregional(Exponential(1.0, 0.5), b, [0.01, 0.01]), times, seed=11, missing=0.0)
    tree = gpnoise.fit_posterior(values, times, "icm:exponential+white", draws=300, tune=300, chains=2,
                                 random_seed=1, sampler="nutpie")  # fmt: skip
    odds = tree["posterior"]["cpc_odds_1_0"].values.ravel()
    z = (odds - 1) / (odds + 1)
    assert np.quantile(z, 0.01) < -0.6 < np.quantile(z, 0.99)
    assert np.quantile(z, 0.99) < 0.0  # the data say negative
    assert tree["log_likelihood"]["v"].shape[-2:] == values.shape


def test_simulated_coregional_noise_has_the_model_covariance():
    """coregional_noise mixes independent copies of the base kernel."""
    assert_simulation_has_the_gram(Coregional(Exponential(1.0, 0.5) + White(0.1), B3 / 1e-4, [0.2, 0.0, 0.05]), 14)


def assert_simulation_has_the_gram(noise, seed: int) -> None:
    """Over many draws of ``noise`` (Coregional or LMC) the empirical (T m) x (T m) covariance matches the Gram
    matrix within five Monte Carlo standard errors."""
    times = np.array([0.0, 0.3, 0.5, 1.2])
    rng = np.random.default_rng(seed)
    count = 6000
    draws = np.stack([gpnoise.simulate.coregional_noise(noise, times, rng).ravel() for _ in range(count)])
    gram = noise.gram(times)
    empirical = draws.T @ draws / count
    standard_error = np.sqrt((np.outer(np.diag(gram), np.diag(gram)) + gram**2) / count)
    assert np.max(np.abs(empirical - gram) / standard_error) < 5.0
    assert np.max(np.abs(gram)) > 10 * np.max(standard_error)  # the check is sharp, not trivially loose


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Coregional(Exponential(), [[1.0, 2.0], [2.0, 1.0]]), "positive semi-definite"),
        (lambda: Coregional(Exponential(), [[1.0, 0.5], [0.4, 1.0]]), "symmetric"),
        (lambda: Coregional(Exponential(), np.eye(2), [1.0]), "one variance per axis"),
        (lambda: gpnoise.simulate.coregional_noise(Exponential(), [0.0, 1.0]), "expected a gpnoise Coregional"),
        (lambda: Coregional("exponential", np.eye(2)), "kernel must be a gpnoise kernel"),
        (lambda: family("icm:white", dims=3), "colored base"),
        (lambda: family("icm:matern32", dims=1), "at least 2 axes"),
        (lambda: family("icm:matern32", "constant_velocity", dims=3), "noise series"),
        (
            lambda: gpnoise.filter(
                gpnoise.random_walk(1.0, 2),
                np.zeros((5, 2)),
                noise=Coregional(Exponential(), np.eye(2)),
                method="kalman",
            ),
            "'augmented' filter",
        ),
        (
            lambda: gpnoise.filter(
                gpnoise.random_walk(1.0, 3), np.zeros((5, 3)), noise=Coregional(Exponential(), np.eye(2))
            ),
            "has 2 axes",
        ),
    ],
)
def test_bad_input_is_refused_in_one_line(make, message):
    with pytest.raises(InputError) as error:
        make()
    assert message in str(error.value) and "\n" not in str(error.value)


def test_white_only_in_the_kernel_is_coregionalised_too():
    """A kernel's own white part enters R as w B (K = B k), the independent one as diag(white)."""
    times = np.cumsum(np.random.default_rng(12).uniform(0.05, 0.1, 40))
    noise = Coregional(Exponential(1.0, 0.5) + White(0.1), B3, [1e-5, 1e-5, 1e-5])
    z = correlated_series(noise, times, seed=13, missing=0.0)
    system = gpnoise.random_walk(position_var=1e-8, dims=3, prior_var=1e-8)
    result = gpnoise.filter(system, z, times, noise=noise)
    gram = np.kron(1e-8 + 1e-8 * (np.minimum.outer(times, times) - times[0]), np.eye(3)) + noise.gram(times)
    assert result.log_likelihood == pytest.approx(dense_log_likelihood(gram, z), rel=1e-9)
