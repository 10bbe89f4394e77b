"""Approximate state-space forms (RBF, periodic, quasi-periodic, rational quadratic) against their kernels,
the dense likelihood and the dense exact filter; the fitting families built on them; bad input."""

import numpy as np
import pytest
import scipy.linalg

import gpnoise
from gpnoise.errors import InputError
from gpnoise.families import family
from gpnoise.fit.likelihood import dense_log_likelihood, family_log_likelihood
from gpnoise.kernels import RBF, Exponential, Matern32, Periodic, RationalQuadratic, White
from tests.conftest import family_central_differences

KERNELS = {
    "rbf short": (RBF(2.0, 0.3), 10 * 0.3),
    "rbf long": (RBF(0.5, 7.0), 10 * 7.0),
    "periodic smooth": (Periodic(1.0, 1.5, 2.0), 3 * 2.0),
    "periodic sharp": (Periodic(1.0, 0.5, 0.7), 3 * 0.7),
    "quasi-periodic": (Periodic(1.0, 1.0, 1.0) * Matern32(1.0, 4.0), 10.0),
    "rational quadratic": (RationalQuadratic(1.0, 1.0, 2.0), 10.0),
}


def covariance_by_expm(form, lags):
    """k_form(tau) = h expm(F tau) P_inf h by scipy's expm, independent of the package's discretisation."""
    return np.array([form.observation @ scipy.linalg.expm(form.drift * tau) @ form.stationary_cov @ form.observation
                     for tau in lags])  # fmt: skip


@pytest.mark.parametrize("tol", [1e-2, 1e-4])
@pytest.mark.parametrize("name", list(KERNELS))
@pytest.mark.slow
def test_approximate_covariance_is_within_tol_and_reported(name, tol):
    kernel, span = KERNELS[name]
    form = kernel.state_space(tol=tol)
    assert not form.is_exact and form.approximation.tol == tol
    lags = np.linspace(0.0, span, 401)
    error = np.max(np.abs(covariance_by_expm(form, lags) - kernel(lags))) / kernel(0.0)
    assert error <= tol
    # the reported error is measured on a finer grid of the same span: at least what a coarser grid sees
    assert form.approximation.error >= error - 1e-12 and form.approximation.error <= tol


def test_tighter_budgets_take_larger_states_and_exact_kernels_stay_exact():
    assert RBF(1.0, 1.0).state_space(tol=1e-2).dim < RBF(1.0, 1.0).state_space(tol=1e-4).dim
    assert Periodic(1.0, 1.0, 1.0).state_space(1e-2).dim < Periodic(1.0, 1.0, 1.0).state_space(1e-4).dim
    exact = (Matern32(1.0, 1.0) + White(0.1)).state_space(tol=1e-2)
    assert exact.is_exact and exact.dim == 2
    mixed = (RBF(1.0, 1.0) + Exponential(0.5, 2.0)).state_space()
    assert "RBF" in mixed.approximation.method and mixed.approximation.error <= 1e-4


def simulate(kernel, times, axes, seed, missing=0.1):
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(kernel.gram(times) + 1e-12 * np.eye(times.size))
    values = chol @ rng.normal(size=(times.size, axes))
    values[rng.random(values.shape) < missing] = np.nan
    return values


FAMILY_CASES = [
    ("rbf+white", {"variance": 1.0, "lengthscale": 0.3, "white_variance": 0.05}),
    ("periodic+white", {"variance": 1.0, "gamma": 1.5, "period": 1.3, "white_variance": 0.05}),
    ("quasiperiodic+white", {"variance": 1.0, "gamma": 1.5, "period": 1.3, "lengthscale": 4.0, "white_variance": 0.05}),
]


@pytest.mark.parametrize("name, params", FAMILY_CASES)
def test_family_likelihood_is_within_a_tenth_of_a_nat_per_thousand_points_of_the_dense_one(name, params):
    fam = family(name)
    kernel = fam.kernel(params)
    times = np.cumsum(np.random.default_rng(1).uniform(0.02, 0.06, 700))
    values = simulate(kernel, times, axes=3, seed=2)
    total, _, _ = family_log_likelihood(fam, np.array(list(params.values())), times, values)
    reference = dense_log_likelihood(values, times, kernel)
    observed = np.count_nonzero(~np.isnan(values))
    assert abs(total - reference.total) <= 0.1 * observed / 1000
    assert fam.approximation is not None and family("dense:rbf+white").approximation is None


@pytest.mark.parametrize("name, params", FAMILY_CASES)
def test_family_gradient_matches_central_differences(name, params):
    fam = family(name)
    times = np.cumsum(np.random.default_rng(3).uniform(0.05, 0.3, 150))
    values = simulate(fam.kernel(params), times, axes=2, seed=4)
    point = np.array(list(params.values()))
    _, grad, _ = family_log_likelihood(fam, point, times, values)
    numeric = family_central_differences(fam, point, times, values)
    for i in range(point.size):
        assert grad[i] == pytest.approx(numeric[i], rel=1e-5, abs=1e-5)


def test_dense_rbf_family_is_the_exact_dense_likelihood():
    params = np.array([1.0, 0.3, 0.05])
    fam = family("dense:rbf+white")
    times = np.cumsum(np.random.default_rng(5).uniform(0.02, 0.06, 200))
    values = simulate(fam.kernel(dict(zip(fam.param_names, params, strict=True))), times, axes=2, seed=6)
    total, _, _ = family_log_likelihood(fam, params, times, values)
    reference = dense_log_likelihood(values, times, RBF(1.0, 0.3) + White(0.05)).total
    assert total == pytest.approx(reference, rel=1e-10)


def test_augmented_filter_with_an_rbf_noise_is_close_to_the_dense_exact_filter():
    times = np.cumsum(np.random.default_rng(7).uniform(0.02, 0.06, 300))
    system = gpnoise.constant_velocity(accel_var=0.5)
    kernel = RBF(0.02, 0.3) + White(1e-3)
    run = gpnoise.simulate.trajectory(system, times, White(1e-12), rng=8)
    z = run.z + simulate(kernel, times, axes=1, seed=9, missing=0.0)  # the noise the filter assumes
    approx = gpnoise.filter(system, z, times, noise=kernel, method="augmented")
    exact = gpnoise.filter(system, z, times, noise=kernel, method="exact")
    scale = np.sqrt(np.diagonal(exact.cov, axis1=1, axis2=2))
    assert np.max(np.abs(approx.mean - exact.mean) / scale) < 1e-2
    assert abs(approx.log_likelihood - exact.log_likelihood) <= 0.1 * z.size / 1000


def test_filter_draws_of_the_rbf_family_equal_the_filter_with_its_kernel():
    """The fitting layer's RBF model and the kernel's default form are the same form (order 9)."""
    times = np.cumsum(np.random.default_rng(9).uniform(0.05, 0.3, 80))
    system = gpnoise.constant_velocity(accel_var=0.3)
    run = gpnoise.simulate.trajectory(system, times, Matern32(0.02, 1.0) + White(1e-3), rng=10)
    draws = {"variance": np.array([0.01, 0.03]), "lengthscale": np.array([0.5, 2.0]),
             "white_variance": np.array([1e-3, 2e-3])}  # fmt: skip
    out = gpnoise.filter_draws(system, run.z, times, "rbf+white", draws)
    fam = family("rbf+white")
    for s in range(2):
        single = gpnoise.filter(system, run.z, times, noise=fam.kernel({k: float(v[s]) for k, v in draws.items()}))
        np.testing.assert_allclose(out.result.mean[s], single.mean, rtol=1e-8, atol=1e-11)


@pytest.mark.slow
def test_ml2_of_the_approximate_rbf_family_agrees_with_the_dense_one():
    times = np.cumsum(np.random.default_rng(11).uniform(0.02, 0.06, 400))
    values = simulate(RBF(1.0, 0.4) + White(0.05), times, axes=2, seed=12, missing=0.0)
    approx = gpnoise.fit_ml2(values, times, "rbf+white")
    dense = gpnoise.fit_ml2(values, times, "dense:rbf+white")
    for name in ("variance", "lengthscale", "white_variance"):
        assert approx.params[name] == pytest.approx(dense.params[name], rel=0.02)
    assert approx.log_likelihood == pytest.approx(dense.log_likelihood, abs=0.1 * values.size / 1000)


def _white_series(size: int) -> np.ndarray:
    return np.random.default_rng(0).normal(size=(size, 1))


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: RBF(1.0, 1.0).state_space(tol=1e-9), "below what the RBF"),
        (lambda: RBF(1.0, 1.0).state_space(tol=0.0), "tol: expected a number in (0, 1)"),
        (lambda: RBF(1.0, 1.0).state_space(tol="tight"), "tol: expected a number"),
        (lambda: Periodic(1.0, 0.05, 1.0).state_space(tol=1e-6), "resonators"),
        (lambda: Periodic(1.0, 1.0, 0.0), "period must be positive"),
        (lambda: RationalQuadratic(1.0, 1.0, 0.05).state_space(tol=1e-6), "quadrature nodes"),
        (lambda: family("dense:matern32"), "dense likelihood of"),
        (lambda: gpnoise.fit_ml2(_white_series(200), np.linspace(0.0, 50.0, 200), "periodic"), "finite-rank model"),
    ],
)
def test_bad_input_is_refused_in_one_line(make, message):
    with pytest.raises(InputError) as error:
        make()
    assert message in str(error.value) and "\n" not in str(error.value)


def test_ml2_of_a_periodic_family_finds_the_period_away_from_the_acf_guess():
    # the likelihood has a mode near every period that fits; the scan over periods finds the true one, 6.3 s,
    # where the ACF's first dip alone (a few seconds of a series whose ACF is shaped by the white part too) need not
    times = np.sort(np.random.default_rng(21).uniform(0.0, 120.0, 400))
    values = simulate(Periodic(1.0, 1.0, 6.3) + White(0.3), times, axes=2, seed=22, missing=0.0)
    fit = gpnoise.fit_ml2(values, times, "periodic+white")
    assert fit.params["period"] == pytest.approx(6.3, rel=0.02)
    assert fit.params["gamma"] == pytest.approx(2.0, rel=0.5)  # MacKay's l = 1: gamma = 2 / l^2


def test_ml2_of_periodic_white_on_fr1_beats_the_white_limit():
    # on fr1_xyz the ACF-based start alone sent periodic+white to the white limit (8105.4 nats, variance 1e-12)
    from gpnoise.data import fr1_xyz_error

    series = fr1_xyz_error()
    white = gpnoise.fit_ml2(series.error, series.t, "white")
    periodic = gpnoise.fit_ml2(series.error, series.t, "periodic+white")
    assert periodic.log_likelihood > white.log_likelihood + 300.0
    assert periodic.params["variance"] > 1e-3 * periodic.params["white_variance"]


def test_the_periodic_gamma_limit_is_where_the_fitting_form_leaves_its_budget():
    from gpnoise.families.builders import PERIODIC_HARMONICS
    from gpnoise.families.registry import periodic_gamma_limit
    from gpnoise.statespace.approximations import DEFAULT_TOL, periodic_form

    limit = periodic_gamma_limit()
    lags = np.linspace(0.0, 3.0, 601)  # three periods of 1

    def error(gamma):  # the fitting form's covariance by scipy's expm against the kernel
        form = periodic_form(1.0, gamma, 1.0, PERIODIC_HARMONICS)
        return np.max(np.abs(covariance_by_expm(form, lags) - np.exp(-gamma * np.sin(np.pi * lags) ** 2)))

    assert error(limit) <= DEFAULT_TOL < error(1.05 * limit)


def test_every_fitting_path_keeps_a_periodic_gamma_below_the_limit():
    import pymc as pm

    from gpnoise.families.registry import periodic_gamma_limit
    from gpnoise.fit.posterior import build_model, default_priors
    from gpnoise.pymc import FamilyLogLikelihood

    limit = periodic_gamma_limit()
    fam = family("periodic+white")
    times = np.cumsum(np.random.default_rng(11).uniform(0.05, 0.15, 120))
    values = simulate(fam.kernel({"variance": 1.0, "gamma": 1.5, "period": 1.3, "white_variance": 0.05}), times, 1, 12)
    inside, outside = np.array([1.0, 0.99 * limit, 1.3, 0.05]), np.array([1.0, 1.2 * limit, 1.3, 0.05])
    assert np.isfinite(family_log_likelihood(fam, inside, times, values)[0])
    with pytest.raises(InputError, match=r"params: gamma = .* exceeds 5\.4.*resonators") as error:
        family_log_likelihood(fam, outside, times, values)
    assert "\n" not in str(error.value)
    # the default prior has no mass beyond the limit (a truncated LogNormal, its density renormalised)
    with pm.Model():
        gamma = default_priors(fam, values, times)["gamma"]("gamma")
        draws = pm.draw(gamma, 4000, random_seed=13)
    assert draws.max() <= limit and draws.min() > 0.0
    # and so has a calibration prior fitted to gamma draws near the limit
    import xarray as xr

    from gpnoise.fit.posterior import calibration_priors

    near = xr.DataTree.from_dict(
        {
            "posterior": xr.Dataset(
                {"gamma": (("chain", "draw"), np.full((1, 50), 5.0) * np.exp(np.linspace(-0.3, 0.3, 50)))}
            )
        }
    )
    with pm.Model():
        calibrated = pm.draw(calibration_priors(near, widen=2.0)["gamma"]("gamma"), 4000, random_seed=14)
    assert calibrated.max() <= limit and np.mean(calibrated > 0.9 * limit) > 0.1
    # the PyMC Op, in Python and compiled by the numba backend (what nutpie samples): -inf beyond, the value inside
    import pytensor
    import pytensor.tensor as pt

    x = pt.dvector("x")
    total = FamilyLogLikelihood(fam, times, values)(x)[0]
    expected = family_log_likelihood(fam, inside, times, values)[0]
    for mode in ("FAST_COMPILE", "NUMBA"):
        evaluate = pytensor.function([x], total, mode=mode)
        assert evaluate(outside) == -np.inf and float(evaluate(inside)) == pytest.approx(expected, rel=1e-12)
    assert np.isfinite(build_model(values, times, fam).compile_logp()(build_model(values, times, fam).initial_point()))
