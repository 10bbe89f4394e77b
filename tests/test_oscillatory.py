"""Oscillatory kernels (the SHO, Matern-1/2 and -3/2 times a cosine) in every layer: the exact
discretisation against high precision, the O(T) likelihood against celerite2 and the dense
Cholesky, gradients, ML-II, NUTS, comparison and the filters against their exact references."""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.families import family
from gpnoise.families.builders import family_model
from gpnoise.fit.likelihood import dense_log_likelihood, family_log_likelihood, log_likelihood
from gpnoise.kernels import SHO, Cosine, Exponential, Matern32, White
from tests.conftest import EXACT_RTOL

RATIOS = (1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e3)
FAMILY_CASES = {  # family -> natural parameters
    "sho+white": {"variance": 0.8, "w0": 2.0, "Q": 3.0, "white_variance": 0.05},
    "sho": {"variance": 0.8, "w0": 2.0, "Q": 0.3},
    "exponential*cosine+white": {"variance": 0.8, "lengthscale": 1.5, "period": 2.0, "white_variance": 0.05},
    "matern32*cosine+white": {"variance": 0.8, "lengthscale": 1.5, "period": 2.0, "white_variance": 0.05},
}


def reference_discretisation(drift: np.ndarray, diffusion: np.ndarray, dt, digits: int = 90):
    """A = expm(F dt) and Q = P - A P A^T in ``digits`` digits, P solving F P + P F^T + W = 0 there
    (the float64 F and W converted exactly): no cancellation survives at this precision."""
    mp.mp.dps = digits
    d = drift.shape[0]
    f = mp.matrix(drift.tolist())
    w = mp.matrix(diffusion.tolist())
    system = mp.zeros(d * d)
    for i in range(d):
        for j in range(d):
            for k in range(d):
                system[i * d + j, k * d + j] += f[i, k]  # (F P)_ij
                system[i * d + j, i * d + k] += f[j, k]  # (P F^T)_ij
    rhs = mp.matrix([-w[i, j] for i in range(d) for j in range(d)])
    flat = mp.lu_solve(system, rhs)
    p = mp.matrix(d, d)
    for i in range(d):
        for j in range(d):
            p[i, j] = flat[i * d + j]
    a = mp.expm(f * dt)
    return a, p - a * p * a.T


def assert_close_to_reference(name, transition, process_cov, drift, diffusion, ratio):
    ref_a, ref_q = reference_discretisation(drift, diffusion, mp.mpf(ratio))
    exact = mp.eigsy((ref_q + ref_q.T) / 2)[0]
    ours = mp.eigsy(mp.matrix(process_cov.tolist()))[0]
    for mine, true in zip(ours, exact, strict=True):
        assert true > 0 and mine > 0, (name, ratio)
        assert abs(mine - true) / true <= 1e-10, (name, ratio, float(mine), float(true))
    scale = float(mp.mnorm(ref_a, 1))
    error = float(mp.mnorm(mp.matrix(transition.tolist()) - ref_a, 1))
    # Beyond dt/l = 100, A has decayed below 1e-40 and k doublings compound rounding (~2^k eps): 1e-10 there.
    assert error <= (1e-12 if ratio <= 1 else 1e-10) * scale or error <= 1e-300, (name, ratio, error, scale)
    np.testing.assert_array_equal(process_cov, process_cov.T)


KERNEL_FORMS = {
    "sho Q=0.2": SHO(1.0, 1.0, 0.2),
    "sho Q=0.5": SHO(1.0, 1.0, 0.5),
    "sho Q=0.5001": SHO(1.0, 1.0, 0.5001),
    "sho Q=1": SHO(1.0, 1.0, 1.0),
    "sho Q=20": SHO(1.0, 1.0, 20.0),
    "exponential*cosine": Exponential(1.0, 1.0) * Cosine(2.0),
    "matern32*cosine": Matern32(1.0, 1.0) * Cosine(2.0),
    "sho*exponential": SHO(1.0, 1.0, 3.0) * Exponential(1.0, 2.0),
}


@pytest.mark.parametrize("name", list(KERNEL_FORMS))
def test_kernel_forms_discretise_to_high_precision(name):
    """The kernel layer: the SHO's closed form, and the general path (series on dt / 2^k, then
    doubling) for products with a cosine or an SHO; dt/l from 1e-6 to 1e3."""
    form = KERNEL_FORMS[name].state_space()
    for ratio in RATIOS:
        a, q = form.transition([ratio])
        assert_close_to_reference(name, a[0], q[0], np.asarray(form.drift), np.asarray(form.diffusion), ratio)


@pytest.mark.parametrize(
    ("fam_name", "params"),
    [
        ("sho", [1.0, 1.0, 0.2]),
        ("sho", [1.0, 1.0, 0.5]),
        ("sho", [1.0, 1.0, 0.4999]),
        ("sho", [1.0, 1.0, 0.5001]),
        ("sho", [1.0, 1.0, 1.0]),
        ("sho", [1.0, 1.0, 20.0]),
        ("sho", [1.0, 1.0, 0.01]),
        ("sho", [1.0, 1.0, 1e3]),
        ("exponential*cosine", [1.0, 1.0, 2.0]),
        ("matern32*cosine", [1.0, 1.0, 2.0]),
    ],
)
def test_fitting_closed_forms_discretise_to_high_precision(fam_name, params):
    """The fitting layer's closed forms (the SHO's, Matern (x) rotation) on every dt/l."""
    fam = family(fam_name)
    kernel = fam.kernel(dict(zip(fam.noise_names, params, strict=True)))
    form = kernel.state_space()
    gaps = np.array(RATIOS)
    trans, proc, h, _, p0, *_ = family_model(fam.code, False, np.array(params), gaps, False)
    np.testing.assert_allclose(p0[0], form.stationary_cov, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(h[0, 0], form.observation)
    for u, ratio in enumerate(RATIOS):
        assert_close_to_reference(fam_name, trans[0, u], proc[0, u], np.asarray(form.drift),
                                  np.asarray(form.diffusion), ratio)  # fmt: skip


def test_sho_matches_celerite2_and_dips_below_zero():
    terms = pytest.importorskip("celerite2.terms")
    tau = np.linspace(0.0, 30.0, 400)
    for quality in (0.1, 0.3, 0.7, 1.0, 5.0, 50.0):  # celerite2 approximates Q = 1/2 itself
        kernel = SHO(S0=0.7, w0=1.3, Q=quality)
        ours = kernel(tau)
        np.testing.assert_allclose(ours, terms.SHOTerm(S0=0.7, w0=1.3, Q=quality).get_value(tau), atol=1e-13)
        np.testing.assert_allclose(kernel.state_space().covariance(tau), ours, atol=1e-12 * kernel.variance)
        assert (ours.min() < 0) == (quality > 0.5)
    critical = SHO(S0=2.0, w0=1.5, Q=0.5)
    np.testing.assert_allclose(critical(tau), Matern32(variance=1.5, lengthscale=np.sqrt(3.0) / 1.5)(tau), rtol=1e-12)


@pytest.mark.parametrize("fam_name", list(FAMILY_CASES))
def test_family_covariance_for_draws_equals_the_kernel(fam_name):
    fam = family(fam_name)
    params = FAMILY_CASES[fam_name]
    lags = np.linspace(0.0, 12.0, 200)
    drawn = fam.covariance({name: np.array([value, value]) for name, value in params.items()}, lags)
    np.testing.assert_allclose(drawn[1], fam.kernel(params)(lags), rtol=1e-13, atol=1e-15)


def simulated(fam_name: str, size: int = 300, axes: int = 2, seed: int = 3):
    fam = family(fam_name)
    params = FAMILY_CASES[fam_name]
    times = np.cumsum(np.random.default_rng(seed).uniform(0.05, 0.3, size))
    values = gpnoise.simulate.noise(fam.kernel(params), times, axes, rng=seed + 1)
    values[np.random.default_rng(seed + 2).random(values.shape) < 0.05] = np.nan  # missing on some axes only
    return fam, np.array([params[n] for n in fam.param_names]), times, values


def celerite2_log_likelihood(fam_name: str, params: dict, times: np.ndarray, values: np.ndarray) -> float:
    celerite2 = pytest.importorskip("celerite2")
    terms = pytest.importorskip("celerite2.terms")
    if fam_name.startswith("sho"):
        term = terms.SHOTerm(S0=params["variance"] / (params["w0"] * params["Q"]), w0=params["w0"], Q=params["Q"])
    else:  # e^{-c tau} (a cos(d tau) + b sin(d tau)) with b = 0
        term = terms.ComplexTerm(a=params["variance"], b=0.0, c=1.0 / params["lengthscale"],
                                 d=2.0 * np.pi / params["period"])  # fmt: skip
    gp = celerite2.GaussianProcess(term, mean=0.0)
    total = 0.0
    for axis in range(values.shape[1]):
        observed = ~np.isnan(values[:, axis])
        gp.compute(times[observed], yerr=np.sqrt(params.get("white_variance", 0.0)))
        total += gp.log_likelihood(values[observed, axis])
    return total


@pytest.mark.parametrize("fam_name", list(FAMILY_CASES))
def test_likelihood_matches_celerite2_dense_and_kernel_layer(fam_name):
    fam, params, times, values = simulated(fam_name)
    total, _, log_pred = family_log_likelihood(fam, params, times, values)
    dense = dense_log_likelihood(values, times, fam.kernel(FAMILY_CASES[fam_name]))
    assert total == pytest.approx(dense.total, rel=1e-11)
    np.testing.assert_allclose(log_pred, dense.log_pred, atol=1e-9)
    assert log_likelihood(values, times, fam.kernel(FAMILY_CASES[fam_name])).total == pytest.approx(total, rel=1e-12)
    if not fam_name.startswith("matern32"):  # celerite2 has no exact Matern-3/2 x cosine term
        assert total == pytest.approx(celerite2_log_likelihood(fam_name, FAMILY_CASES[fam_name], times, values),
                                      rel=1e-10)  # fmt: skip


@pytest.mark.parametrize("fam_name", list(FAMILY_CASES))
def test_gradient_matches_richardson_differences(fam_name):
    fam, params, times, values = simulated(fam_name, size=120)
    _, grad, _ = family_log_likelihood(fam, params, times, values)
    for i in range(params.size):

        def at(step, i=i):
            shifted = params.copy()
            shifted[i] *= np.exp(step)
            return family_log_likelihood(fam, shifted, times, values, with_grad=False)[0]

        h = 1e-3
        first = (at(h) - at(-h)) / (2 * h)
        half = (at(h / 2) - at(-h / 2)) / h
        richardson = (4 * half - first) / 3  # d / d log(param), error O(h^4)
        assert grad[i] * params[i] == pytest.approx(richardson, rel=1e-6, abs=1e-6), (fam.param_names[i], grad)


def test_augmented_filter_equals_the_dense_exact_filter():
    times = np.cumsum(np.random.default_rng(4).uniform(0.05, 0.3, 120))
    system = gpnoise.constant_velocity(accel_var=0.3, dims=2)
    for noise in (SHO(0.05, 3.0, 4.0) + White(1e-3), Matern32(0.1, 1.0) * Cosine(1.3) + White(1e-3)):
        run = gpnoise.simulate.trajectory(system, times, noise, rng=5)
        z = run.z.copy()
        z[10, 0] = np.nan
        ours = gpnoise.filter(system, z, times, noise=noise, method="augmented")
        exact = gpnoise.filter(system, z, times, noise=noise, method="exact")
        np.testing.assert_allclose(ours.mean, exact.mean, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(ours.cov, exact.cov, rtol=1e-7, atol=1e-12)
        assert ours.log_likelihood == pytest.approx(exact.log_likelihood, rel=EXACT_RTOL)


def test_filter_draws_of_an_oscillatory_family_equal_single_filters():
    times = np.cumsum(np.random.default_rng(6).uniform(0.05, 0.3, 80))
    system = gpnoise.constant_velocity(accel_var=0.3)
    run = gpnoise.simulate.trajectory(system, times, SHO(0.05, 3.0, 4.0) + White(1e-3), rng=7)
    draws = {"variance": np.array([0.01, 0.02]), "w0": np.array([3.0, 5.0]), "Q": np.array([0.4, 4.0]),
             "white_variance": np.array([1e-3, 2e-3])}  # fmt: skip
    out = gpnoise.filter_draws(system, run.z, times, "sho+white", draws)
    fam = family("sho+white")
    for s in range(2):
        kernel = fam.kernel({name: float(values[s]) for name, values in draws.items()})
        single = gpnoise.filter(system, run.z, times, noise=kernel)
        np.testing.assert_allclose(out.result.mean[s], single.mean, rtol=1e-9, atol=1e-12)
        assert out.result.log_likelihood[s] == pytest.approx(single.log_likelihood, rel=1e-10)


def test_ml2_reaches_celerite2s_optimum():
    """On SHO data ML-II finds the maximum that a generic optimiser on celerite2's likelihood finds."""
    scipy_optimize = pytest.importorskip("scipy.optimize")
    fam, truth, times, values = simulated("sho+white", size=1500, axes=1, seed=11)
    fit = gpnoise.fit_ml2(values, times, "sho+white", restarts=3)
    names = fam.param_names

    def negative(logs):
        return -celerite2_log_likelihood("sho+white", dict(zip(names, np.exp(logs), strict=True)), times, values)

    best = min((scipy_optimize.minimize(negative, np.log(start), method="Nelder-Mead",
                                        options={"maxiter": 4000, "xatol": 1e-8, "fatol": 1e-9})
                for start in (truth, np.array([fit.params[n] for n in names]))), key=lambda r: r.fun)  # fmt: skip
    assert fit.log_likelihood >= -best.fun - 1e-6
    assert fit.log_likelihood == pytest.approx(-best.fun, abs=1e-3)
    assert fit.params["Q"] == pytest.approx(truth[2], rel=0.35) and fit.params["w0"] == pytest.approx(truth[1], rel=0.1)


@pytest.mark.short_chains
@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded, use of fork:DeprecationWarning")
@pytest.mark.slow
def test_nuts_and_compare_prefer_the_oscillator_on_oscillating_noise():
    import arviz as az

    fam, truth, times, values = simulated("sho+white", size=250, axes=2, seed=21)
    trees = {}
    for name in ("exponential+white", "sho+white"):
        trees[name] = gpnoise.fit_posterior(values, times, name, draws=300, tune=300, chains=2, random_seed=4)
    table = az.compare(trees, round_to="none")
    worse = table.loc["exponential+white"]
    assert table.index[0] == "sho+white" and abs(worse["elpd_diff"]) > 3 * worse["dse"]
    posterior = trees["sho+white"]["posterior"]
    for name, true in zip(fam.param_names, truth, strict=True):
        draws = np.asarray(posterior[name].values).ravel()
        low, high = np.quantile(draws, [0.005, 0.995])
        assert low <= true <= high, (name, low, true, high)
    assert float(az.rhat(posterior)["w0"].max()) < 1.05


def test_bad_oscillatory_input_is_refused():
    with pytest.raises(InputError, match="params: family 'sho\\+white' needs w0"):
        family("sho+white").kernel({"variance": 1.0, "Q": 1.0, "white_variance": 0.1})
    with pytest.raises(InputError, match="Cosine: period must be positive"):
        family("matern32*cosine").kernel({"variance": 1.0, "lengthscale": 1.0, "period": 0.0})
    with pytest.raises(InputError, match="unknown kernel family"):
        family("sho*cosine")


@pytest.mark.parametrize("w0, quality", [(1.0, 0.3), (2.0, 0.5), (2.0, 0.5000001), (0.7, 2.0), (5.0, 30.0),
                                         (1.0, 2**-0.5), (3.0, 0.05)])  # fmt: skip
@pytest.mark.slow
def test_sho_w0_derivative_by_time_rescaling_equals_a_complex_step(w0, quality):
    """dA/dw0 and dQ/dw0 come from A and Q themselves (the SHO in units of 1 / w0); a complex step
    through the closed form is the reference, from overdamped to ringing and at critical damping."""
    from gpnoise.statespace.oscillators import SHO_SERIES_TERMS, discretise_sho, sho_unit_step

    gaps = np.array([1e-6, 1e-3, 0.03, 0.3, 1.0, 3.0, 10.0, 100.0])
    size = gaps.size
    a, q, da, dq = np.zeros((size, 2, 2)), np.zeros((size, 2, 2)), np.zeros((3, size, 2, 2)), np.zeros((3, size, 2, 2))
    discretise_sho(1.3, w0, quality, gaps, a, q, da, dq, True)
    trans, proc = np.empty((2, 2), complex), np.empty((2, 2), complex)
    for u, dt in enumerate(gaps):
        sho_unit_step(w0 + 1e-20j * w0, quality + 0j, dt, trans, proc, np.empty(SHO_SERIES_TERMS + 1, complex))
        ref_a, ref_q = trans.imag / (1e-20 * w0), 1.3 * proc.imag / (1e-20 * w0)
        np.testing.assert_allclose(da[1, u], ref_a, rtol=0, atol=1e-12 * np.abs(ref_a).max(), err_msg=str(dt))
        np.testing.assert_allclose(dq[1, u], ref_q, rtol=0, atol=1e-12 * np.abs(ref_q).max(), err_msg=str(dt))
