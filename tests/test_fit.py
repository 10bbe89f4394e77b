"""The fitting layer: O(T) likelihoods against dense and celerite2, gradients, ML-II against scikit-learn."""

from __future__ import annotations

import numpy as np
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise.errors import DenseLikelihoodWarning, LengthscaleWarning
from gpnoise.fit import dense_log_likelihood, family, family_log_likelihood, log_likelihood
from gpnoise.fit import likelihood as likelihood_module
from gpnoise.kernels import RBF, Exponential, Matern32, Matern52, White
from tests.conftest import family_central_differences

#: Each family with test parameters (the catalogue every fitting test loops over).
FAMILY_PARAMS = {
    "white": [0.5],
    "exponential": [0.7, 2.0],
    "exponential+white": [0.7, 2.0, 0.05],
    "matern32": [1.0, 3.0],
    "matern32+white": [1.0, 3.0, 0.1],
    "matern52": [0.8, 2.5],
    "matern52+white": [0.8, 2.5, 0.05],
    "dense:rbf+white": [1.0, 2.0, 0.1],
    "rationalquadratic+white": [1.0, 2.0, 0.7, 0.1],
}


def irregular_series(fam_name: str, seed: int = 0, size: int = 150, axes: int = 2):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.2, 1.5, size))
    fam = family(fam_name)
    kernel = fam.kernel(dict(zip(fam.param_names, FAMILY_PARAMS[fam_name], strict=True)))
    values = gpnoise.simulate.noise(kernel, times, axes, rng=seed + 1)
    values[rng.uniform(size=values.shape) < 0.1] = np.nan
    return fam, kernel, times, values


@pytest.mark.parametrize("name", FAMILY_PARAMS)
def test_family_likelihood_equals_dense(name):
    fam, kernel, times, values = irregular_series(name)
    total, _, log_pred = family_log_likelihood(fam, FAMILY_PARAMS[name], times, values)
    dense = dense_log_likelihood(values, times, kernel)
    assert total == pytest.approx(dense.total, rel=1e-10, abs=1e-9)
    np.testing.assert_allclose(log_pred, dense.log_pred, rtol=1e-8, atol=1e-9)
    assert np.all(log_pred[np.isnan(values)] == 0.0)


@pytest.mark.parametrize("name", FAMILY_PARAMS)
def test_family_gradient_matches_finite_differences(name):
    fam, _, times, values = irregular_series(name, seed=3)
    params = np.array(FAMILY_PARAMS[name], dtype=float)
    _, grad, _ = family_log_likelihood(fam, params, times, values)
    numeric = family_central_differences(fam, params, times, values)
    for i in range(params.size):
        assert grad[i] == pytest.approx(numeric[i], rel=1e-5, abs=1e-6), fam.param_names[i]


@pytest.mark.parametrize(
    "kernel",
    [
        Matern32(1.0, 2.0) + Exponential(0.3, 5.0) + White(0.05),
        Matern52(0.5, 1.0) * Exponential(1.0, 8.0),
        2.0 * Matern32(0.4, 1.5),
        White(0.3),
    ],
)
def test_generic_state_space_likelihood_equals_dense(kernel):
    rng = np.random.default_rng(5)
    times = np.cumsum(rng.uniform(0.2, 1.5, 120))
    values = gpnoise.simulate.noise(kernel, times, 3, rng=6)
    values[10:13, 1] = np.nan
    fast, dense = log_likelihood(values, times, kernel), dense_log_likelihood(values, times, kernel)
    assert fast.total == pytest.approx(dense.total, rel=1e-10)
    np.testing.assert_allclose(fast.log_pred, dense.log_pred, rtol=1e-8, atol=1e-9)


def test_per_axis_kernels():
    rng = np.random.default_rng(2)
    times = np.arange(80.0)
    kernels = [Matern32(1.0, 3.0), Exponential(0.5, 1.0) + White(0.1)]
    values = np.column_stack([gpnoise.simulate.noise(k, times, 1, rng=rng)[:, 0] for k in kernels])
    joint = log_likelihood(values, times, kernels)
    separate = sum(log_likelihood(values[:, [a]], times, k).total for a, k in enumerate(kernels))
    assert joint.total == pytest.approx(separate, rel=1e-12)


def test_exponential_and_matern32_match_celerite2():
    celerite2 = pytest.importorskip("celerite2")
    terms = pytest.importorskip("celerite2.terms")
    rng = np.random.default_rng(9)
    times = np.cumsum(rng.uniform(0.1, 1.0, 400))
    cases = [
        (Exponential(0.7, 2.0) + White(0.05), terms.RealTerm(a=0.7, c=1 / 2.0), 0.05),
        (Matern32(1.3, 1.7) + White(0.02), terms.Matern32Term(sigma=np.sqrt(1.3), rho=1.7, eps=1e-12), 0.02),
    ]
    for kernel, term, white in cases:
        y = gpnoise.simulate.noise(kernel, times, 1, rng=10)[:, 0]
        gp = celerite2.GaussianProcess(term, mean=0.0)
        gp.compute(times, yerr=np.sqrt(white))
        assert log_likelihood(y, times, kernel).total == pytest.approx(gp.log_likelihood(y), rel=1e-9)


def test_dense_likelihood_warns_on_long_series(monkeypatch):
    monkeypatch.setattr(likelihood_module, "DENSE_WARN_POINTS", 50)
    times = np.arange(60.0)
    with pytest.warns(DenseLikelihoodWarning, match="no state-space form"):
        log_likelihood(np.zeros(60), times, RBF(1.0, 2.0) + White(0.1))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"v": np.zeros((5, 2)), "t": [0, 1, 1, 2, 3]}, "t: times must be strictly increasing"),
        ({"v": np.full(5, np.nan)}, "v: every value is missing"),
        ({"v": np.zeros((0, 2))}, "v: expected shape"),
        ({"kernel": None}, "kernel: a Kernel is required"),
    ],
)
def test_likelihood_rejects_bad_input(kwargs, message):
    arguments = {"v": np.zeros(5), "kernel": Matern32(), **kwargs}
    with pytest.raises(InputError, match=message):
        log_likelihood(**arguments)


# --- ML-II ---------------------------------------------------------------------------


def test_ml2_matches_scikit_learn_optimum():
    gp_module = pytest.importorskip("sklearn.gaussian_process")
    k = pytest.importorskip("sklearn.gaussian_process.kernels")
    times = 0.1 * np.arange(300)
    values = gpnoise.simulate.noise(Matern32(1.0, 1.5) + White(0.05), times, 1, rng=3)
    ours = gpnoise.fit_ml2(values, times, "matern32+white")
    kernel = k.ConstantKernel(1.0, (1e-5, 1e5)) * k.Matern(1.0, (1e-3, 1e4), nu=1.5) + k.WhiteKernel(0.1, (1e-8, 1e3))
    theirs = gp_module.GaussianProcessRegressor(kernel, alpha=0.0, n_restarts_optimizer=2, random_state=0)
    theirs.fit(times[:, None], values[:, 0])
    fitted = theirs.kernel_
    # the README says "agree to 5 digits": both optimisers reach the same optimum
    assert ours.params["variance"] == pytest.approx(fitted.k1.k1.constant_value, rel=1e-5)
    assert ours.params["lengthscale"] == pytest.approx(fitted.k1.k2.length_scale, rel=1e-5)
    assert ours.params["white_variance"] == pytest.approx(fitted.k2.noise_level, rel=1e-5)
    assert ours.log_likelihood >= theirs.log_marginal_likelihood_value_ - 1e-6
    assert ours.converged


@pytest.mark.parametrize("name", ["exponential+white", "matern32+white", "matern52"])
def test_ml2_recovers_the_generating_parameters(name):
    fam = family(name)
    truth = dict(zip(fam.param_names, FAMILY_PARAMS[name], strict=True))
    times = 0.25 * np.arange(4000)
    values = gpnoise.simulate.noise(fam.kernel(truth), times, 2, rng=4)
    fit = gpnoise.fit_ml2(values, times, fam)
    for param, value in truth.items():
        assert fit.params[param] == pytest.approx(value, rel=0.25), param
    assert fit.log_pred.shape == values.shape
    assert fit.log_likelihood == pytest.approx(float(fit.log_pred.sum()))
    assert isinstance(fit.kernel, gpnoise.kernels.Kernel)
    with pytest.raises(TypeError):
        fit.params["variance"] = 1.0  # type: ignore[index]


def test_ml2_accepts_a_kernel_as_family_and_start():
    times = np.arange(200.0)
    values = gpnoise.simulate.noise(Matern52(1.0, 4.0) + White(0.1), times, 1, rng=8)
    from_kernel = gpnoise.fit_ml2(values, times, Matern52(2.0, 2.0) + White(0.5))
    from_name = gpnoise.fit_ml2(values, times, "matern52+white")
    assert from_kernel.family == "matern52+white"
    assert from_kernel.log_likelihood == pytest.approx(from_name.log_likelihood, abs=1e-4)


def test_ml2_warns_when_the_lengthscale_outruns_the_data():
    times = np.arange(200.0)
    walk = np.cumsum(np.random.default_rng(1).normal(size=200)) + 50.0  # drift, not noise
    with pytest.warns(LengthscaleWarning, match="drift, not noise"):
        gpnoise.fit_ml2(walk, times, "exponential")  # a random walk is the OU limit l -> inf


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kernel": "matern33"}, "unknown kernel family 'matern33'"),
        ({"kernel": "matern32+rbf"}, "unknown kernel family"),
        ({"kernel": Matern32() * Exponential()}, "cannot fit"),
        ({"restarts": 0}, "restarts: expected an integer from 1 to 25"),
    ],
)
def test_ml2_rejects_bad_input(kwargs, message):
    with pytest.raises(InputError, match=message):
        gpnoise.fit_ml2(np.random.default_rng(0).normal(size=50), None, **kwargs)


# --- predictive checks ---------------------------------------------------------------


def test_acf_matches_statsmodels():
    tsa = pytest.importorskip("statsmodels.tsa.stattools")
    v = gpnoise.simulate.noise(Matern32(1.0, 3.0), np.arange(300.0), 2, rng=1)
    from gpnoise.series import acf

    ours = acf(v, 20)
    for axis in range(2):
        np.testing.assert_allclose(ours[:, axis], tsa.acf(v[:, axis], nlags=20, fft=False), rtol=1e-12)


def test_predictive_acf_check_separates_correlated_from_white_models():
    from gpnoise.fit.checks import acf_check

    times = 0.1 * np.arange(600)
    v = gpnoise.simulate.noise(Matern32(1.0, 1.0) + White(0.02), times, 2, rng=2)
    good = acf_check(gpnoise.fit_ml2(v, times, "matern32+white"), v, times, max_lag=25, num_draws=60, rng=3)
    white = acf_check(gpnoise.fit_ml2(v, times, "white"), v, times, max_lag=25, num_draws=60, rng=3)
    assert good.simulated.shape == (60, 26, 2)
    assert np.all(good.p_value > 0.05)
    assert np.all(white.p_value == 0.0)
    assert np.all(white.outside > 0.5)
    draws = {"variance": np.full(5, 1.0), "lengthscale": np.full(5, 1.0), "white_variance": np.full(5, 0.02)}
    explicit = acf_check(draws, v, times, max_lag=5, num_draws=10, kernel="matern32+white", rng=1)
    assert explicit.data.shape == (6, 2)


def test_ml2_uses_every_restart_it_is_asked_for():
    times = np.arange(200.0)
    values = gpnoise.simulate.noise(Matern32(1.0, 4.0) + White(0.05), times, 1, rng=3)
    fit = gpnoise.fit_ml2(values, times, "matern32+white", restarts=7)
    assert fit.restarts == 7
    assert fit.converged


@pytest.mark.parametrize("system", [None, "constant_velocity"])
@pytest.mark.parametrize("name", ["exponential+white", "matern52+white"])
def test_axes_sharing_a_missing_pattern_share_one_core_member_without_changing_any_number(name, system):
    # Axes 0, 2 and 3 have one missing pattern and run as one member (shared covariances); axis 1
    # has its own. Every number equals the axes fitted one at a time, and the dense Cholesky.
    rng = np.random.default_rng(11)
    t = np.sort(rng.uniform(0.0, 30.0, 90))
    v = gpnoise.simulate.noise(Matern32(0.5, 1.3) + White(0.05), t, axes=4, rng=2)
    if system:
        v = v + np.cumsum(rng.normal(size=(90, 4)), axis=0)
    holes = rng.random(90) < 0.15
    v[holes, 0] = v[holes, 2] = v[holes, 3] = np.nan
    v[5, 1] = np.nan
    fam = family(name, system)
    params = np.array(
        [{"variance": 0.4, "lengthscale": 1.1, "white_variance": 0.06}.get(p, 0.3) for p in fam.param_names]
    )
    total, grad, log_pred = family_log_likelihood(fam, params, t, v)
    if system is None:
        parts = [family_log_likelihood(fam, params, t, v[:, [a]]) for a in range(4)]
        assert total == pytest.approx(sum(p[0] for p in parts), rel=1e-12, abs=1e-9)
        np.testing.assert_allclose(grad, sum(p[1] for p in parts), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(log_pred, np.column_stack([p[2][:, 0] for p in parts]), rtol=1e-10, atol=1e-11)
        kernel = fam.kernel(dict(zip(fam.param_names, params, strict=True)))
        assert total == pytest.approx(dense_log_likelihood(v, t, kernel).total, rel=1e-9)
        return
    # Measurements: the motion prior depends on all axes' scale, so the oracle is the filter of the
    # whole augmented model (every axis one block of one member), and finite differences.
    draws = gpnoise.filter_draws(
        system, v, t, fam, {p: np.array([x]) for p, x in zip(fam.param_names, params, strict=True)}
    )
    assert total == pytest.approx(draws.log_likelihood[0], rel=1e-11)
    np.testing.assert_allclose(log_pred.sum(axis=1), draws.result.log_pred[0], rtol=1e-9, atol=1e-10)
    for i in range(params.size):
        step = np.zeros(params.size)
        step[i] = 1e-5 * params[i]
        central = (family_log_likelihood(fam, params + step, t, v, False)[0]
                   - family_log_likelihood(fam, params - step, t, v, False)[0]) / (2 * step[i])  # fmt: skip
        assert grad[i] == pytest.approx(central, rel=1e-6, abs=1e-6 * np.max(np.abs(grad * params)) / params[i])


def _blas_threads() -> list[int]:
    import threadpoolctl

    return [info["num_threads"] for info in threadpoolctl.threadpool_info() if info["user_api"] == "blas"]


def test_the_optimiser_holds_blas_to_one_thread_and_restores_the_pool_after_the_last_fit(monkeypatch):
    import threading

    import scipy.optimize

    from gpnoise.fit.optimise import one_blas_thread

    before = _blas_threads()
    assert before, "no BLAS library loaded"
    seen = []
    minimize = scipy.optimize.minimize

    def recording(*args, **kwargs):
        seen.append(_blas_threads())
        return minimize(*args, **kwargs)

    monkeypatch.setattr(scipy.optimize, "minimize", recording)
    times = 0.1 * np.arange(300)
    values = gpnoise.simulate.noise(Matern32(1.0, 1.5) + White(0.05), times, 1, rng=3)
    gpnoise.fit_ml2(values, times, "matern32+white")
    assert seen == [[1] * len(before)] * 3  # three restarts, each on one BLAS thread
    assert _blas_threads() == before
    seen.clear()
    gpnoise.fit_ml2(values[:60], times[:60], "dense:rbf+white", restarts=1)  # a dense fit keeps the pool
    assert seen == [before]
    with one_blas_thread():  # counted: the pool comes back when the outer block leaves, not the inner
        with one_blas_thread():
            pass
        assert _blas_threads() == [1] * len(before)
        with pytest.raises(RuntimeError):
            with one_blas_thread():
                raise RuntimeError("inside")
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before
    inside = []

    def in_a_worker():  # OpenBLAS ignores a worker thread's change once its pool runs: nothing is changed there
        with one_blas_thread():
            inside.append(_blas_threads())

    worker = threading.Thread(target=in_a_worker)
    worker.start()
    worker.join(30)
    assert inside == [before]
    assert _blas_threads() == before


def test_restarts_side_by_side_give_the_fit_of_restarts_one_after_another(monkeypatch):
    import numba

    times = np.cumsum(np.random.default_rng(5).uniform(0.05, 0.15, 400))
    values = gpnoise.simulate.noise(Matern32(1.0, 1.5) + White(0.05), times, 2, rng=5)
    reports = []
    parallel = gpnoise.fit_ml2(values, times, "matern32+white", restarts=3, progress=reports.append)
    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 1)
    serial = gpnoise.fit_ml2(values, times, "matern32+white", restarts=3)
    assert dict(parallel.params) == dict(serial.params)
    assert (parallel.log_likelihood, parallel.evaluations) == (serial.log_likelihood, serial.evaluations)
    assert sorted(text.split(":")[1].split()[1] for text in reports) == ["1/3", "2/3", "3/3"]


@pytest.mark.parametrize("family_name", ["matern32", "matern52"])
def test_a_matern_whose_lengthscale_is_far_below_the_gaps_is_white_noise_with_finite_derivatives(family_name):
    # Every gap saturates (A = 0, Q = P_inf): the series is white noise of the kernel's variance, whatever the
    # lengthscale, so the likelihood and its variance derivative are the white family's and the lengthscale's
    # derivative is 0; at 1e-45 the closed form's powers of 1 / lengthscale overflowed and made dQ NaN.
    from gpnoise.fit import family_log_likelihood

    rng = np.random.default_rng(5)
    times = np.cumsum(rng.uniform(0.5, 1.5, 300))
    values = rng.normal(0.0, 2.0, (300, 2))
    white, white_grad, _ = family_log_likelihood("white", np.array([3.0]), times, values)
    for lengthscale in (1e-5, 1e-20, 1e-45, 1e-60):
        total, grad, _ = family_log_likelihood(family_name, np.array([3.0, lengthscale]), times, values)
        assert np.isfinite(total) and np.all(np.isfinite(grad)), (lengthscale, total, grad)
        assert total == pytest.approx(white, rel=1e-12)
        assert grad[0] == pytest.approx(white_grad[0], rel=1e-10)
        assert abs(grad[1]) * lengthscale < 1e-9 * abs(white)
