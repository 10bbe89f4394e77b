"""Every filter against an exact reference on random problems (irregular times, missing data included)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

import gpnoise
from gpnoise import InputError
from gpnoise.filters.paper import cholesky_update
from gpnoise.filters.steps import predict, update
from gpnoise.kernels import RBF, Exponential, Matern32, Matern52, RationalQuadratic, White
from gpnoise.system import per_step as per_step_matrices
from tests.conftest import (
    EXACT_ATOL,
    EXACT_RTOL,
    irregular_times,
    random_noise_kernels,
    random_system,
    with_missing,
)

CASES = [(1, 1, 0), (2, 1, 1), (2, 2, 2), (3, 2, 3), (3, 3, 4), (1, 3, 5)]


def random_problem(n: int, m: int, seed: int, num_steps: int = 30, per_step: bool = False):
    rng = np.random.default_rng(seed)
    system = random_system(rng, n, m, num_steps, per_step=per_step)
    times = irregular_times(rng, num_steps)
    kernels = random_noise_kernels(rng, m)
    run = gpnoise.simulate.trajectory(system, times, kernels, rng=rng)
    return system, times, kernels, with_missing(rng, run.z), run


# --- an independent dense oracle: plain conditioning, one linear solve per step -------------


def naive_joint(system, times, kernels):
    """Joint prior of x and z built from transition products and kernel(tau), time-major."""
    num_steps, n, m = times.size, system.state_dim, system.measurement_dim
    F, Q = per_step_matrices(system, times)
    means = [system.x0]
    marginals = [system.P0]
    for k in range(num_steps - 1):
        means.append(F[k] @ means[-1])
        marginals.append(F[k] @ marginals[-1] @ F[k].T + Q[k])
    cov_x = np.zeros((num_steps * n, num_steps * n))
    for k in range(num_steps):
        phi = np.eye(n)
        for j in range(k, num_steps):
            if j > k:
                phi = F[j - 1] @ phi
            block = phi @ marginals[k]
            cov_x[j * n : (j + 1) * n, k * n : (k + 1) * n] = block
            cov_x[k * n : (k + 1) * n, j * n : (j + 1) * n] = block.T
    big_h = np.kron(np.eye(num_steps), system.H)
    noise = np.zeros((num_steps * m, num_steps * m))
    for a, kernel in enumerate(kernels):
        idx = np.arange(num_steps) * m + a
        noise[np.ix_(idx, idx)] = kernel(times[:, None] - times[None, :])
    return np.concatenate(means), big_h, cov_x, big_h @ cov_x @ big_h.T + noise


def naive_filter(system, z, times, kernels):
    num_steps, m = z.shape
    n = system.state_dim
    mean_x, big_h, cov_x, cov_z = naive_joint(system, times, kernels)
    mean_z, flat = big_h @ mean_x, z.ravel()
    means, covs, log_pred = [], [], []
    for k in range(num_steps):
        obs = np.flatnonzero(~np.isnan(flat[: (k + 1) * m]))
        xs = slice(k * n, (k + 1) * n)
        gain = np.linalg.solve(cov_z[np.ix_(obs, obs)], (cov_x @ big_h.T)[xs, obs].T).T
        means.append(mean_x[xs] + gain @ (flat[obs] - mean_z[obs]))
        covs.append(cov_x[xs, xs] - gain @ (cov_x @ big_h.T)[xs, obs].T)
        before = obs[obs < k * m]

        def logpdf(idx):
            if idx.size == 0:
                return 0.0
            return scipy.stats.multivariate_normal(mean_z[idx], cov_z[np.ix_(idx, idx)]).logpdf(flat[idx])

        log_pred.append(logpdf(obs) - logpdf(before))
    return np.array(means), np.array(covs), np.array(log_pred)


@pytest.mark.parametrize(("n", "m", "seed"), CASES)
def test_exact_matches_independent_dense_oracle(n, m, seed):
    system, times, kernels, z, _ = random_problem(n, m, seed)
    result = gpnoise.filter(system, z, times, noise=kernels, method="exact")
    means, covs, log_pred = naive_filter(system, z, times, kernels)
    np.testing.assert_allclose(result.mean, means, rtol=EXACT_RTOL, atol=EXACT_ATOL)
    np.testing.assert_allclose(result.cov, covs, rtol=EXACT_RTOL, atol=EXACT_ATOL)
    np.testing.assert_allclose(result.log_pred, log_pred, rtol=EXACT_RTOL, atol=EXACT_ATOL)


@pytest.mark.parametrize("per_step", [False, True])
@pytest.mark.parametrize(("n", "m", "seed"), CASES)
def test_augmented_matches_exact(n, m, seed, per_step):
    system, times, kernels, z, _ = random_problem(n, m, seed, per_step=per_step)
    exact = gpnoise.filter(system, z, times, noise=kernels, method="exact")
    augmented = gpnoise.filter(system, z, times, noise=kernels, method="augmented")
    for field in ("mean", "cov", "predicted_mean", "predicted_cov", "innovation_cov", "log_pred"):
        np.testing.assert_allclose(
            getattr(augmented, field), getattr(exact, field), rtol=EXACT_RTOL, atol=EXACT_ATOL, err_msg=field
        )
    np.testing.assert_array_equal(np.isnan(augmented.innovation), np.isnan(z))
    np.testing.assert_allclose(augmented.innovation, exact.innovation, rtol=EXACT_RTOL, atol=EXACT_ATOL)


@pytest.mark.parametrize(("n", "m", "seed"), CASES)
def test_log_likelihood_is_the_dense_gaussian_log_density(n, m, seed):
    system, times, kernels, z, _ = random_problem(n, m, seed)
    mean_x, big_h, _, cov_z = naive_joint(system, times, kernels)
    obs = np.flatnonzero(~np.isnan(z.ravel()))
    dense = scipy.stats.multivariate_normal((big_h @ mean_x)[obs], cov_z[np.ix_(obs, obs)]).logpdf(z.ravel()[obs])
    for method in ("exact", "augmented"):
        result = gpnoise.filter(system, z, times, noise=kernels, method=method)
        assert result.log_likelihood == pytest.approx(dense, rel=1e-9), method


def test_shared_kernel_is_independent_per_axis():
    system, times, _, z, _ = random_problem(2, 2, 11)
    kernel = Matern32(0.5, 2.0) + White(0.05)
    shared = gpnoise.filter(system, z, times, noise=kernel)
    listed = gpnoise.filter(system, z, times, noise=[kernel, kernel])
    np.testing.assert_array_equal(shared.mean, listed.mean)


# --- the white Kalman filter against filterpy --------------------------------------------


@pytest.mark.parametrize(("n", "m", "seed"), CASES)
def test_kalman_and_paper_window_one_equal_filterpy(n, m, seed):
    kalman_module = pytest.importorskip("filterpy.kalman")
    system, times, kernels, z, _ = random_problem(n, m, seed)
    ours = gpnoise.filter(system, z, times, noise=kernels, method="kalman")
    paper_one = gpnoise.filter(system, z, times, noise=kernels, method="paper", window=1)
    conditioned_one = gpnoise.filter(system, z, times, noise=kernels, method="paper_conditioned", window=1)
    R = np.diag([k.variance_at_zero for k in kernels])
    kf = kalman_module.KalmanFilter(dim_x=n, dim_z=m)
    kf.x, kf.P, kf.H = system.x0.copy(), system.P0.copy(), system.H.copy()
    F, Q = per_step_matrices(system, times)
    means, covs, log_pred = [], [], []
    for k in range(z.shape[0]):
        if k > 0:
            kf.predict(F=F[k - 1], Q=Q[k - 1])
        observed = ~np.isnan(z[k])
        if observed.all():
            kf.update(z[k], R=R)
            log_pred.append(kf.log_likelihood)
        elif observed.any():  # filterpy has no partial update: give it the observed rows
            kf.update(z[k][observed], R=R[np.ix_(observed, observed)], H=system.H[observed])
            log_pred.append(kf.log_likelihood)
        else:
            log_pred.append(0.0)
        means.append(kf.x.copy())
        covs.append(kf.P.copy())
    np.testing.assert_allclose(ours.mean, np.array(means), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ours.cov, np.array(covs), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ours.log_pred, np.array(log_pred), rtol=1e-10, atol=1e-10)
    for field in ("mean", "cov", "log_pred", "innovation_cov"):
        np.testing.assert_allclose(getattr(paper_one, field), getattr(ours, field), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(getattr(conditioned_one, field), getattr(ours, field), rtol=1e-12, atol=1e-12)


# --- the paper's filter against a naive implementation of its formulas -------------------


def naive_paper(system, z, times, kernels, window, sign):
    """Theorem 1 straight from the formulas, L_t with ``sign`` (+1 as printed, -1 conditioned):
    build Var(Z_{t-1}) and solve, every step."""
    num_steps, m = z.shape
    F, Q = per_step_matrices(system, times)
    H = system.H
    mean, cov = system.x0, system.P0
    history = []  # (step, axis, residual, H P^- H^T) of observed past entries
    means, covs = [], []
    for k in range(num_steps):
        if k > 0:
            mean, cov = F[k - 1] @ mean, F[k - 1] @ cov @ F[k - 1].T + Q[k - 1]
        low = 0 if window is None else k - window + 1
        past = [e for e in history if e[0] >= low]
        hph = H @ cov @ H.T
        k_tt = np.diag([kern(0.0) for kern in kernels])
        zhat, cond = H @ mean, hph + k_tt
        if past:
            var = np.array(
                [
                    [
                        (e[3][e[1], f[1]] if e[0] == f[0] else 0.0)
                        + (kernels[e[1]](times[e[0]] - times[f[0]]) if e[1] == f[1] else 0.0)
                        for f in past
                    ]
                    for e in past
                ]
            )
            c = np.array([[kernels[b](times[k] - times[e[0]]) if e[1] == b else 0.0 for e in past] for b in range(m)])
            r = np.array([e[2] for e in past])
            zhat = zhat + c @ np.linalg.solve(var, r)
            cond = cond + sign * c @ np.linalg.solve(var, c.T)
        obs = np.flatnonzero(~np.isnan(z[k]))
        if obs.size:
            gain = cov @ H[obs].T @ np.linalg.inv(cond[np.ix_(obs, obs)])
            residual = z[k, obs] - zhat[obs]
            for a in obs:
                history.append((k, a, z[k, a] - (H @ mean)[a], hph))
            mean, cov = mean + gain @ residual, cov - gain @ H[obs] @ cov
        means.append(mean)
        covs.append(cov)
    return np.array(means), np.array(covs)


@pytest.mark.parametrize(("method", "sign"), [("paper", 1), ("paper_conditioned", -1)])
@pytest.mark.parametrize("window", [None, 2, 4, 7])
@pytest.mark.parametrize(("n", "m", "seed"), [(1, 1, 0), (2, 2, 2), (3, 2, 3)])
def test_paper_filter_matches_its_formulas(n, m, seed, window, method, sign):
    system, times, kernels, z, _ = random_problem(n, m, seed, num_steps=25)
    ours = gpnoise.filter(system, z, times, noise=kernels, method=method, window=window)
    assert ours.method == method
    means, covs = naive_paper(system, z, times, kernels, window, sign)
    np.testing.assert_allclose(ours.mean, means, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ours.cov, covs, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("method", ["paper", "paper_conditioned"])
def test_paper_window_covering_the_series_equals_full_history(method):
    system, times, kernels, z, _ = random_problem(2, 2, 4)
    full = gpnoise.filter(system, z, times, noise=kernels, method=method)
    wide = gpnoise.filter(system, z, times, noise=kernels, method=method, window=z.shape[0] + 1)
    np.testing.assert_allclose(wide.mean, full.mean, rtol=1e-12, atol=1e-12)


def test_cholesky_rank_update_matches_refactoring(rng):
    for p, q in [(1, 1), (5, 2), (40, 3)]:
        a = rng.normal(size=(p, p))
        chol = np.linalg.cholesky(a @ a.T + p * np.eye(p))
        columns = rng.normal(size=(p, q))
        expected = np.linalg.cholesky(chol @ chol.T + columns @ columns.T)
        np.testing.assert_allclose(cholesky_update(chol, columns), expected, rtol=1e-10, atol=1e-12)


# --- the AR(p) window ----------------------------------------------------------------


def regular_problem(seed: int, kernel, n: int = 2, m: int = 2, num_steps: int = 60):
    rng = np.random.default_rng(seed)
    system = random_system(rng, n, m, num_steps, kind="constant")
    times = 0.5 * np.arange(num_steps)
    run = gpnoise.simulate.trajectory(system, times, kernel, rng=rng)
    return system, times, with_missing(rng, run.z)


def test_ar_window_two_is_exact_for_the_exponential_kernel():
    kernel = Exponential(0.8, 2.0) + White(0.05)
    system, times, z = regular_problem(1, kernel)
    ar = gpnoise.filter(system, z, times, noise=kernel, method="ar", window=2)
    exact = gpnoise.filter(system, z, times, noise=kernel, method="exact")
    for field in ("mean", "cov", "log_pred"):
        np.testing.assert_allclose(getattr(ar, field), getattr(exact, field), rtol=EXACT_RTOL, atol=EXACT_ATOL)


def test_ar_window_one_is_the_white_kalman_filter():
    kernel = Matern32(0.8, 2.0) + White(0.05)
    system, times, z = regular_problem(2, kernel)
    ar = gpnoise.filter(system, z, times, noise=kernel, method="ar", window=1)
    kalman = gpnoise.filter(system, z, times, noise=kernel, method="kalman")
    np.testing.assert_allclose(ar.mean, kalman.mean, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kernel", [Matern32(0.8, 2.0), Matern52(1.0, 1.5) + White(0.02), RBF(1.0, 1.0) + White(0.05)])
def test_ar_window_converges_to_exact(kernel):
    system, times, z = regular_problem(3, kernel)
    exact = gpnoise.filter(system, z, times, noise=kernel, method="exact")
    gaps = []
    for window in (2, 4, 8, 16, 32, 48):
        ar = gpnoise.filter(system, z, times, noise=kernel, method="ar", window=window)
        gaps.append(np.max(np.abs(ar.mean - exact.mean)))
    # Monotone convergence (down to round-off); smooth kernels converge slowest.
    assert np.all(np.diff(gaps) <= 1e-9), gaps
    assert gaps[-1] < 0.01 * gaps[0]
    assert gaps[-1] < 1e-3


def test_ar_handles_kernels_without_state_space():
    kernel = RationalQuadratic(1.0, 2.0, 1.0) + White(0.1)
    system, times, z = regular_problem(4, kernel)
    ar = gpnoise.filter(system, z, times, noise=kernel, method="ar", window=12)
    exact = gpnoise.filter(system, z, times, noise=kernel, method="exact")
    assert np.max(np.abs(ar.mean - exact.mean)) < 0.05 * np.max(exact.std)


# --- smoothing -----------------------------------------------------------------------


@pytest.mark.parametrize(("n", "m", "seed"), CASES)
def test_rts_smoother_matches_dense_conditioning(n, m, seed):
    system, times, kernels, z, _ = random_problem(n, m, seed)
    rts = gpnoise.smooth(system, z, times, noise=kernels)
    dense = gpnoise.smooth(system, z, times, noise=kernels, method="exact")
    np.testing.assert_allclose(rts.mean, dense.mean, rtol=EXACT_RTOL, atol=EXACT_ATOL)
    np.testing.assert_allclose(rts.cov, dense.cov, rtol=EXACT_RTOL, atol=EXACT_ATOL)
    filtered = gpnoise.filter(system, z, times, noise=kernels)
    np.testing.assert_allclose(rts.mean[-1], filtered.mean[-1], rtol=1e-12, atol=1e-12)


# --- numerical soundness -------------------------------------------------------------


@pytest.mark.slow
def test_covariances_stay_symmetric_positive_definite_over_long_runs():
    """10^5 steps, constant velocity, smooth noise with no white part (singular R)."""
    num_steps = 100_000
    system = gpnoise.constant_velocity(dt=0.01, accel_var=1e-2)
    kernel = Matern52(variance=1e-2, lengthscale=0.5)
    times = 0.01 * np.arange(num_steps)
    run = gpnoise.simulate.trajectory(system, times, kernel, rng=5)
    result = gpnoise.filter(system, run.z, times, noise=kernel)
    assert np.all(np.isfinite(result.cov))
    np.testing.assert_array_equal(result.cov, np.swapaxes(result.cov, 1, 2))
    assert np.min(np.linalg.eigvalsh(result.cov)) > 0.0
    assert np.min(result.innovation_cov[:, 0, 0]) > 0.0
    # Still calibrated at the end of the run: position error within a few standard deviations.
    error = result.mean[-1000:, 0] - run.states[-1000:, 0]
    assert np.mean(error**2 / result.cov[-1000:, 0, 0]) < 5.0


def test_results_are_immutable():
    system, times, kernels, z, _ = random_problem(1, 1, 0)
    result = gpnoise.filter(system, z, times, noise=kernels)
    with pytest.raises(ValueError):
        result.mean[0, 0] = 1.0
    with pytest.raises(AttributeError):
        result.method = "x"  # type: ignore[misc]


# --- bad input -----------------------------------------------------------------------


@pytest.fixture
def scalar():
    return gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"z": np.zeros((5, 2))}, r"z: expected 1 columns"),
        ({"z": np.array([0.0, np.inf, 0.0])}, r"z: contains infinite"),
        ({"t": [0.0, 1.0, 1.0, 2.0, 3.0]}, r"t: times must be strictly increasing; t\[2\]"),
        ({"t": [0.0, 1.0]}, r"t: expected 5 times"),
        ({"noise": [Matern32(), Matern32()]}, r"noise: expected a Kernel or a list of 1"),
        ({"noise": "matern32"}, r"noise: expected a Kernel"),
        ({"method": "magic"}, r"method: expected one of"),
        ({"method": "paper", "window": 0}, r"window: expected an integer N >= 1"),
        ({"method": "ar"}, r"window: the 'ar' method needs"),
        ({"method": "exact", "window": 3}, r"window: only the 'paper', 'paper_conditioned', 'ar' methods"),
        ({"method": "ar", "window": 3, "t": [0.0, 1.0, 2.5, 3.0, 4.0]}, r"t: the 'ar' method needs a regular"),
    ],
)
def test_filter_rejects_bad_input_naming_the_argument(scalar, kwargs, message):
    arguments = {"z": np.zeros(5), "noise": Matern32(), **kwargs}
    with pytest.raises(InputError, match=message):
        gpnoise.filter(scalar, **arguments)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"F": [[1.0, 0.0]]}, r"F: must be square"),
        ({"Q": [[1.0, 2.0], [0.0, 1.0]]}, r"Q: expected matrices of shape \(1, 1\)"),
        ({"Q": [[-1.0]]}, r"Q: covariance must be positive semi-definite"),
        (
            {"P0": [[1.0, 0.5], [0.2, 1.0]], "F": np.eye(2), "Q": np.eye(2), "H": [[1.0, 0.0]], "x0": [0, 0]},
            r"P0: covariance must be symmetric",
        ),
        ({"x0": [0.0, 1.0]}, r"x0: expected 1 finite values"),
        ({"H": [[np.nan]]}, r"H: contains NaN"),
    ],
)
def test_system_rejects_bad_matrices(kwargs, message):
    arguments = {"F": [[1.0]], "H": [[1.0]], "Q": [[0.0]], "x0": [0.0], "P0": [[1.0]], **kwargs}
    with pytest.raises(InputError, match=message):
        gpnoise.LinearGaussian(**arguments)


def test_per_step_matrices_must_match_the_series(scalar):
    system = gpnoise.LinearGaussian(F=np.ones((3, 1, 1)), H=[[1.0]], Q=np.zeros((3, 1, 1)), x0=[0.0], P0=[[1.0]])
    with pytest.raises(InputError, match=r"F: a per-step stack needs T - 1 = 4 entries"):
        gpnoise.filter(system, np.zeros(5), noise=Matern32())


def kalman_reference(prior_mean, prior_cov, transition, process_cov, measurement, measurement_cov, z):
    """The Kalman recursion with the NumPy steps, one model: the compiled core's reference.

    Shapes: prior (N,), (N, N); transition, process_cov (T - 1, N, N); measurement (m, N);
    measurement_cov (m, m); z (T, m). Returns mean, cov, predicted_mean, predicted_cov,
    innovation, innovation_cov, log_pred, per step.
    """
    num_steps = z.shape[0]
    rows: list[tuple] = []
    mean, cov = prior_mean, prior_cov
    for k in range(num_steps):
        if k > 0:
            mean, cov = predict(mean, cov, transition[k - 1], process_cov[k - 1])
        step = update(mean, cov, z[k], measurement, measurement_cov)
        rows.append((step.mean, step.cov, mean, cov, step.innovation, step.innovation_cov, step.log_pred))
        mean, cov = step.mean, step.cov
    return tuple(np.array(column) for column in zip(*rows, strict=True))


@pytest.mark.parametrize(("n", "m", "seed"), CASES)
def test_compiled_core_matches_numpy_steps(n, m, seed):
    from gpnoise.filters.kalman import kalman
    from gpnoise.filters.model import assemble, kernel_noise, step_classes

    system, times, kernels, z, _ = random_problem(n, m, seed, per_step=True)
    classes = step_classes(system, times)
    model = assemble(system, classes, [kernel_noise(k, classes) for k in kernels])
    core = kalman(model, z[None], keep=-1)
    steps = model.gap[1:]
    reference = kalman_reference(
        model.prior_mean[0], model.prior_cov[0], model.transition[0][steps], model.process_cov[0][steps],
        model.measurement[0], model.measurement_cov[0], z,
    )  # fmt: skip
    fields = ("mean", "cov", "predicted_mean", "predicted_cov", "innovation", "innovation_cov", "log_pred")
    for field, expected in zip(fields, reference, strict=True):
        np.testing.assert_allclose(getattr(core.result, field)[0], expected, rtol=1e-11, atol=1e-12, err_msg=field)
