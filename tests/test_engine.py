"""The single engine: the exact discretisation against high precision, the Kalman core on random
batches against single runs and the dense reference, long runs, and the time base."""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gpnoise
from gpnoise import InputError
from gpnoise.kernels import Exponential, Matern32, Matern52, White
from tests.conftest import EXACT_ATOL, EXACT_RTOL

FORMS = {
    "exponential": Exponential(1.0, 1.0),
    "matern32": Matern32(1.0, 1.0),
    "matern52": Matern52(1.0, 1.0),
    "sum": Matern32(2.0, 0.5) + Matern52(1.0, 3.0),
    "product": Matern32(1.0, 1.0) * Matern52(1.0, 2.0),
}
RATIOS = (1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e3)


def van_loan_reference(drift: np.ndarray, diffusion: np.ndarray, dt: float, digits: int = 100):
    """A and Q = int_0^dt e^{Fs} W e^{F^T s} ds by Van Loan's block exponential in ``digits`` digits."""
    mp.mp.dps = digits
    d = drift.shape[0]
    block = mp.zeros(2 * d)
    for i in range(d):
        for j in range(d):
            block[i, j] = -mp.mpf(drift[i, j]) * dt
            block[i, d + j] = mp.mpf(diffusion[i, j]) * dt
            block[d + i, d + j] = mp.mpf(drift[j, i]) * dt
    exp = mp.expm(block)
    transition = exp[d:, d:].T
    return transition, transition * exp[:d, d:]


@pytest.mark.parametrize("name", list(FORMS))
def test_discretisation_matches_high_precision(name):
    form = FORMS[name].state_space()
    for ratio in RATIOS:
        transition, process_cov = form.transition([ratio])
        ref_a, ref_q = van_loan_reference(np.asarray(form.drift), np.asarray(form.diffusion), mp.mpf(ratio))
        exact_eigs = mp.eigsy(ref_q)[0]
        ours_eigs = mp.eigsy(mp.matrix(process_cov[0].tolist()))[0]  # float64 entries, converted exactly
        for ours, exact in zip(ours_eigs, exact_eigs, strict=True):
            assert exact > 0 and ours > 0, (name, ratio)  # Q positive definite, not only in exact arithmetic
            assert abs(ours - exact) / exact <= 1e-10, (name, ratio, float(ours), float(exact))
        scale = max(float(mp.mnorm(ref_a, 1)), 1e-300)
        assert float(mp.mnorm(mp.matrix(transition[0].tolist()) - ref_a, 1)) <= 1e-12 * max(scale, 1e-290), ratio
        np.testing.assert_array_equal(process_cov[0], process_cov[0].T)


def test_the_textbook_formula_loses_what_the_closed_form_keeps():
    form = Matern52(1.0, 1.0).state_space()
    a, q = form.transition([1e-4])
    p_inf = np.asarray(form.stationary_cov)
    textbook = p_inf - a[0] @ p_inf @ a[0].T
    assert np.min(np.linalg.eigvalsh(textbook)) < 0  # the cancellation the issue measured
    _, ref_q = van_loan_reference(np.asarray(form.drift), np.asarray(form.diffusion), mp.mpf("1e-4"))
    assert float(q[0, 0, 0]) == pytest.approx(float(ref_q[0, 0]), rel=1e-12)


def test_continuous_models_discretise_to_the_textbook_kinematics():
    gaps = np.array([0.1, 0.25, 0.05])
    system = gpnoise.constant_velocity(accel_var=2.0, dims=2)
    discrete = system.at(gaps)
    np.testing.assert_allclose(discrete.F[1, 0, 1], 0.25)
    q = 2.0 * np.array([[0.05**3 / 3, 0.05**2 / 2], [0.05**2 / 2, 0.05]])
    np.testing.assert_allclose(discrete.Q[2, 2:, 2:], q, rtol=1e-14)
    jerk = gpnoise.constant_acceleration(jerk_var=3.0).at(0.2)
    dt = 0.2
    expected = 3.0 * np.array(
        [[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]]
    )
    np.testing.assert_allclose(jerk.Q, expected, rtol=1e-14)
    np.testing.assert_allclose(gpnoise.random_walk(position_var=0.7).at(0.3).Q, [[0.21]], rtol=1e-14)


def matern_mp(order: int, lengthscale: float, tau):
    """A unit-variance Matern-(order + 1/2) covariance evaluated in mpmath."""
    r = mp.sqrt(2 * order + 1) * abs(tau) / mp.mpf(lengthscale)
    return mp.exp(-r) * (1, 1 + r, 1 + r + r**2 / 3)[order]


def dense_log_likelihood_mp(order: int, lengthscale: float, times, values, digits: int = 80) -> float:
    """log N(values; 0, K) with K and its Cholesky factor in ``digits`` digits (the times as given)."""
    mp.mp.dps = digits
    size = times.size
    gram = mp.matrix(size, size)
    for i in range(size):
        for j in range(size):
            gram[i, j] = matern_mp(order, lengthscale, mp.mpf(times[i]) - mp.mpf(times[j]))
    chol = mp.cholesky(gram)
    white = mp.lu_solve(chol, mp.matrix(values.tolist()))
    log_det = 2 * mp.fsum(mp.log(chol[i, i]) for i in range(size))
    return float(-0.5 * mp.fsum(w**2 for w in white) - 0.5 * log_det - 0.5 * size * mp.log(2 * mp.pi))


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("ratio", [1e-3, 1e-4])
@pytest.mark.slow
def test_log_likelihood_without_nugget_matches_high_precision(order, ratio):
    kernel = (Matern32, Matern52)[order - 1](1.0, 1.0)
    times = ratio * np.arange(120)
    values = gpnoise.simulate.noise(kernel, times, 1, rng=5)[:, 0]
    ours = gpnoise.log_likelihood(values, times, kernel).total
    assert ours == pytest.approx(dense_log_likelihood_mp(order, 1.0, times, values), rel=1e-6)


def test_smooth_matern52_without_white_filters_at_a_millisecond():
    kernel = Matern52(1e-4, 0.5)
    times = 1e-3 * np.arange(2000)
    system = gpnoise.constant_velocity(accel_var=1e-2)
    run = gpnoise.simulate.trajectory(system, times, kernel, rng=3)
    result = gpnoise.filter(system, run.z, times, noise=kernel)
    assert np.all(np.isfinite(result.mean)) and np.isfinite(result.log_likelihood)
    assert np.min(np.linalg.eigvalsh(result.cov)) >= 0.0


# --- random batches: every member equals its own single run and the dense reference --------

FAMILIES = ("white", "exponential", "matern32+white", "matern52", "matern52+white")


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, 6),
    m=st.integers(1, 3),
    size=st.integers(1, 7),
    steps=st.integers(2, 18),
    name=st.sampled_from(FAMILIES),
    seed=st.integers(0, 2**31),
)
def test_random_batches_equal_single_runs_and_the_dense_reference(n, m, size, steps, name, seed):
    rng = np.random.default_rng(seed)
    fam = gpnoise.fit.family(name)
    skew, c = rng.normal(size=(n, n)), rng.normal(size=(n, n))
    system = gpnoise.ContinuousLinear(
        A=0.3 * (skew - skew.T) - 0.1 * (c @ c.T / n + 0.5 * np.eye(n)),
        L=np.eye(n),
        Qc=0.05 * np.eye(n),
        H=rng.normal(size=(m, n)),
        x0=rng.normal(size=n),
        P0=np.eye(n),
    )
    times = np.cumsum(rng.uniform(0.1, 2.0, steps))
    params = {p: rng.uniform(0.5, 2.0, size) * (0.05 if p == "white_variance" else 1.0) for p in fam.param_names}
    kernels = [fam.kernel({p: params[p][s] for p in fam.param_names}) for s in range(size)]
    z = gpnoise.simulate.trajectory(system, times, kernels[0], rng=rng).z
    z[rng.uniform(size=z.shape) < 0.2] = np.nan  # any subset of axes at any step
    draws = gpnoise.filter_draws(system, z, times, fam, params)
    for s, kernel in enumerate(kernels):
        single = gpnoise.filter(system, z, times, noise=kernel)
        exact = gpnoise.filter(system, z, times, noise=kernel, method="exact")
        for field in ("mean", "cov", "predicted_mean", "predicted_cov", "innovation_cov", "log_pred"):
            np.testing.assert_allclose(getattr(draws, field)[s], getattr(single, field), rtol=1e-11, atol=1e-11)
            np.testing.assert_allclose(
                getattr(single, field), getattr(exact, field), rtol=EXACT_RTOL, atol=EXACT_ATOL, err_msg=field
            )


# --- long runs and the time base ------------------------------------------------------------


@pytest.mark.slow
def test_a_million_steps_keep_covariances_symmetric_positive_definite():
    steps = 1_000_000
    times = 0.01 * np.arange(steps)
    constant = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])  # near-deterministic
    # Smooth noise and a white part 1e-10 of it (1e-5 in std): the state and the noise are told
    # apart only through the dynamics. (At 1e-12 the covariance form loses definiteness within
    # a few steps; that needs a square-root filter.)
    kernel = Matern52(1.0, 50.0) + White(1e-10)
    z = gpnoise.simulate.noise(kernel, times, 1, rng=2) + 0.3
    result = gpnoise.filter(constant, z, times, noise=kernel)
    assert np.all(result.cov[:, 0, 0] > 0.0)
    assert np.all(np.isfinite(result.log_pred))
    moving = gpnoise.constant_velocity(accel_var=1e-4)
    run = gpnoise.simulate.trajectory(moving, times, kernel, rng=3)
    result = gpnoise.filter(moving, run.z, times, noise=kernel)
    np.testing.assert_array_equal(result.cov, np.swapaxes(result.cov, -1, -2))
    assert np.min(np.linalg.eigvalsh(result.cov)) > 0.0
    assert np.all(np.isfinite(result.log_pred))


def test_constant_discrete_system_refuses_irregular_times():
    system = gpnoise.constant_velocity(dt=0.1, accel_var=0.1)
    times = np.cumsum([0.1, 0.1, 0.3, 0.1])
    with pytest.raises(InputError, match=r"per-step F and Q stacks .* gpnoise.ContinuousLinear"):
        gpnoise.filter(system, np.zeros(4), times, noise=Matern32())
    still = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])
    assert np.isfinite(gpnoise.filter(still, np.zeros(4), times, noise=Matern32()).log_likelihood)


def test_continuous_system_equals_its_per_step_discretisation():
    times = np.cumsum(np.random.default_rng(1).uniform(0.05, 0.5, 40))
    system = gpnoise.constant_velocity(accel_var=0.3, dims=2)
    kernel = Exponential(0.4, 1.0) + White(0.01)
    z = gpnoise.simulate.trajectory(system, times, kernel, rng=4).z
    continuous = gpnoise.filter(system, z, times, noise=kernel)
    discrete = gpnoise.filter(system.at(np.diff(times)), z, times, noise=kernel)
    np.testing.assert_allclose(continuous.mean, discrete.mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(continuous.log_pred, discrete.log_pred, rtol=1e-12, atol=1e-12)


def test_core_sensitivities_equal_finite_differences_on_a_random_model(rng):
    """The general core: state 5, three axes with partial missing entries, two parameters entering
    the transition, process, measurement and prior covariances."""
    from gpnoise.filters.kalman import Model, kalman

    size, m, steps, classes = 5, 3, 40, 4
    h = rng.normal(size=(m, size))

    def psd(scale):
        b = rng.normal(size=(size, size))
        return scale * b @ b.T / size

    a0 = 0.9 * np.eye(size) + 0.05 * rng.normal(size=(classes, size, size))
    a1 = 0.05 * rng.normal(size=(classes, size, size))
    q0, q1 = np.stack([psd(0.1) for _ in range(classes)]), np.stack([psd(0.05) for _ in range(classes)])
    r0, r1 = np.diag(rng.uniform(0.1, 0.3, m)), np.diag(rng.uniform(0.0, 0.1, m))
    p0, p1 = psd(1.0) + np.eye(size), psd(0.2)
    gap = np.concatenate([[-1], rng.integers(0, classes, steps - 1)])
    z = rng.normal(size=(1, steps, m))
    z[0, rng.uniform(size=(steps, m)) < 0.25] = np.nan

    def model(theta):
        first, second = theta
        return Model(
            (a0 + first * a1)[None], (q0 + first * q1 + second * q1)[None], gap, h[None],
            (r0 + second * r1)[None], np.zeros((1, size)), (p0 + first * p1)[None],
            np.stack([a1, np.zeros_like(a1)])[None], np.stack([q1, q1])[None], np.stack([0 * r1, r1])[None],
            np.stack([p1, 0 * p1])[None], np.array([True, False]),
        )  # fmt: skip

    theta = np.array([0.3, 0.7])
    grad = kalman(model(theta), z, with_grad=True).grad[0]
    for g in range(2):
        step = np.zeros(2)
        step[g] = 1e-6
        up = kalman(model(theta + step), z).result.log_likelihood
        down = kalman(model(theta - step), z).result.log_likelihood
        assert grad[g] == pytest.approx((up[0] - down[0]) / 2e-6, rel=1e-6)


@pytest.mark.parametrize(("with_grad", "sqrt"), [(False, False), (True, False), (False, True)])
@pytest.mark.parametrize("axes", [2, 1])
def test_the_steady_state_on_a_regular_grid_is_bit_for_bit_the_full_recursion(with_grad, sqrt, axes):
    """On one gap class the core stops recomputing covariances once they cycle in floating point; the
    same model given as two identical classes taken in turn never forms a run, so it recomputes every
    step. Both must agree exactly: moments, log_pred, gradient, final state, through missing runs on
    one axis and on both (each leaves and re-enters the steady state) and lone missing entries. The
    seed gives a cycle of period 2 on two axes, so the cycle's phases are exercised, not only a fixed
    point; one axis runs the compiled version with fixed sizes (4 states, scalar measurements). The square-root
    form's ring watches its factor: the same agreement."""
    from gpnoise.filters.kalman import Model, kalman

    rng = np.random.default_rng(3)
    size, m, steps = 4, 2, 900
    h = rng.normal(size=(m, size))
    b = rng.normal(size=(size, size))
    a0 = 0.7 * np.eye(size) + 0.04 * rng.normal(size=(size, size))
    a1 = 0.05 * rng.normal(size=(size, size))
    q0, q1 = 0.1 * b @ b.T / size + 0.01 * np.eye(size), 0.02 * np.eye(size)
    r0, r1 = np.diag([0.2, 0.3]), np.diag([0.05, 0.0])
    p0 = np.eye(size)
    z = rng.normal(size=(1, steps, m))
    z[0, 200:260, 1] = np.nan
    z[0, 400:430] = np.nan
    z[0, 600 + rng.choice(300, 15, replace=False), 0] = np.nan
    h, r0, r1, z, m = h[:axes], r0[:axes, :axes], r1[:axes, :axes], z[..., :axes], axes

    def model(classes):
        gap = np.concatenate([[-1], np.arange(steps - 1) % classes])
        stack = lambda x: np.repeat(x[None], classes, axis=0)  # noqa: E731
        return Model(
            stack(a0)[None], stack(q0)[None], gap, h[None], r0[None], np.zeros((1, size)), p0[None],
            np.stack([stack(a1), 0 * stack(a1)])[None], np.stack([stack(q1), stack(q1)])[None],
            np.stack([0 * r1, r1])[None], np.stack([0.1 * p0, 0 * p0])[None], np.array([True, False]),
        )  # fmt: skip

    steady, full = (kalman(model(c), z, keep=-1, with_grad=with_grad, sqrt=sqrt) for c in (1, 2))
    for field in ("mean", "cov", "predicted_mean", "predicted_cov", "innovation", "innovation_cov", "log_pred"):
        np.testing.assert_array_equal(getattr(steady.result, field), getattr(full.result, field), err_msg=field)
    for field in ("grad", "final_mean", "final_cov", "predicted_z"):
        np.testing.assert_array_equal(getattr(steady, field), getattr(full, field), err_msg=field)
    # the premise: late in each long run the filtered covariance repeats bit for bit, here with period 2
    cov = steady.result.cov[0]
    for last in (199, 399, 599):
        periods = [lag for lag in range(1, 20) if np.array_equal(cov[last], cov[last - lag])]
        assert periods and (periods[0] == 2 or axes == 1 or sqrt), (last, periods)


@pytest.mark.parametrize("sqrt", [False, True])
@pytest.mark.parametrize("axes", [2, 1])
def test_a_series_ending_in_the_steady_state_returns_its_last_steps_covariance(axes, sqrt):
    """The state a continuation starts from (final_mean, final_cov) is the last step's, bit for bit the full
    recursion's, whichever phase of the covariances' cycle the series ends on; in both forms."""
    from gpnoise.filters.kalman import Model, kalman

    rng = np.random.default_rng(3)
    size = 4
    h, b = rng.normal(size=(axes, size)), rng.normal(size=(size, size))
    a0 = 0.7 * np.eye(size) + 0.04 * rng.normal(size=(size, size))
    q0, r0 = 0.1 * b @ b.T / size + 0.01 * np.eye(size), np.diag([0.2, 0.3])[:axes, :axes]
    z = rng.normal(size=(1, 1400, axes))
    for steps in (1400, 1399):  # the cycle's two phases (period 2 on two axes)

        def model(classes, steps=steps):
            gap = np.concatenate([[-1], np.arange(steps - 1) % classes])
            stack = lambda x: np.repeat(x[None], classes, axis=0)  # noqa: E731
            return Model(
                stack(a0)[None], stack(q0)[None], gap, h[None], r0[None], np.zeros((1, size)), np.eye(size)[None]
            )

        steady, full = (kalman(model(c), z[:, :steps], keep=-1, sqrt=sqrt) for c in (1, 2))
        np.testing.assert_array_equal(steady.final_cov, full.final_cov)
        np.testing.assert_array_equal(steady.final_mean, full.final_mean)
        np.testing.assert_array_equal(steady.final_cov[0], steady.result.cov[0, -1])


def test_repeated_gaps_share_step_classes_and_stay_exact(monkeypatch):
    """Clock-quantised times repeat a few gaps: one class each, bit for bit the per-gap answer."""
    import gpnoise.filters.model as model
    from gpnoise.filters.model import step_classes

    rng = np.random.default_rng(12)
    t = 0.125 * np.cumsum(rng.choice([1, 2, 3], size=80))  # clock ticks: the gaps repeat exactly
    system = gpnoise.constant_velocity(None, 0.5, 2)
    classes = step_classes(system, t)
    assert classes.gaps.size == 3 and np.array_equal(classes.gaps[classes.index], np.diff(t))
    noise = Matern52(0.02, 0.4) + White(1e-4)
    z = gpnoise.simulate.trajectory(system, t, noise, rng=3).z
    z[rng.random(z.shape) < 0.15] = np.nan
    shared = gpnoise.filter(system, z, t, noise)
    exact = gpnoise.filter(system, z, t, noise, method="exact")
    np.testing.assert_allclose(shared.mean, exact.mean, rtol=EXACT_RTOL, atol=EXACT_ATOL)
    np.testing.assert_allclose(shared.cov, exact.cov, rtol=EXACT_RTOL, atol=EXACT_ATOL)
    monkeypatch.setattr(model, "SHARED_CLASS_LIMIT", 0)
    monkeypatch.setattr(model, "SHARED_CLASS_FRACTION", 0.0)
    assert step_classes(system, t).gaps.size == 79
    per_gap = gpnoise.filter(system, z, t, noise)
    for field in ("mean", "cov", "log_pred"):
        np.testing.assert_array_equal(getattr(shared, field), getattr(per_gap, field))


def test_a_float_grid_is_one_gap_class_at_any_length_and_jitter_is_not(monkeypatch):
    """0.1 * arange(T): the gaps differ by the rounding of t, which grows with t (at T = 50,000 they
    fall into 17 exact values); up to that rounding they are one class, so long regular series get the
    core's steady state. The merged class moves the likelihood only at rounding level (against one class
    per gap); gaps jittered by more than the rounding stay distinct."""
    import gpnoise.filters.model as model
    from gpnoise.filters.model import step_classes

    t = 0.1 * np.arange(50_000)
    assert np.unique(np.diff(t)).size > 1 and step_classes(None, t).gaps.size == 1
    jittered = t + np.random.default_rng(1).uniform(-1e-9, 1e-9, t.size)
    assert step_classes(None, jittered).gaps.size == t.size - 1
    kernel = Matern32(1.0, 1.5) + White(0.05)
    v = gpnoise.simulate.noise(kernel, t, 1, rng=4)
    merged = gpnoise.log_likelihood(v, t, kernel).total
    monkeypatch.setattr(model, "GRID_ROUNDING", 0.0)
    monkeypatch.setattr(model, "SHARED_CLASS_LIMIT", 0)
    monkeypatch.setattr(model, "SHARED_CLASS_FRACTION", 0.0)
    assert step_classes(None, t).gaps.size == t.size - 1
    assert merged == pytest.approx(gpnoise.log_likelihood(v, t, kernel).total, rel=1e-11)


def test_block_structured_transitions_equal_the_same_model_in_a_dense_basis(rng):
    """The core skips the zero columns of each transition row (its row profile); a block-diagonal,
    quasi-triangular model must give the log-likelihood, its gradient and the filtered moments of the
    same model after a random change of basis (dense transitions, nothing to skip)."""
    from gpnoise.filters.kalman import Model, kalman
    from gpnoise.filters.reverse import row_profile

    size, m, steps, classes = 6, 2, 60, 5
    blocks = [slice(0, 2), slice(2, 3), slice(3, 6)]
    a0 = np.zeros((classes, size, size))
    a1 = np.zeros((classes, size, size))
    for part in blocks:
        width = part.stop - part.start
        a0[:, part, part] = np.triu(0.8 * np.eye(width) + 0.1 * rng.normal(size=(classes, width, width)), -1)
        a1[:, part, part] = np.triu(0.05 * rng.normal(size=(classes, width, width)))
    a1[:, 0, 1] = 0.0  # a zero of dA inside A's profile, and dA non-zero where A is zero below:
    a0[:, 5, 3] = 0.0
    a1[:, 5, 3] = 0.07
    root = rng.normal(size=(classes, size, size))
    q0 = 0.05 * root @ root.transpose(0, 2, 1) / size
    p0 = np.eye(size) + 0.1 * np.ones((size, size))
    h = rng.normal(size=(m, size))
    r0 = np.diag([0.2, 0.3])
    gap = np.concatenate([[-1], rng.integers(0, classes, steps - 1)])
    z = rng.normal(size=(1, steps, m))
    z[0, rng.uniform(size=(steps, m)) < 0.2] = np.nan
    lo, hi = row_profile(a0, a1[None])
    assert lo.tolist() == [0, 0, 2, 3, 3, 3] and hi.tolist() == [2, 2, 3, 6, 6, 6]
    basis = np.linalg.qr(rng.normal(size=(size, size)))[0] @ np.diag(rng.uniform(0.5, 2.0, size))
    inverse = np.linalg.inv(basis)

    def model(change):
        to, back = (inverse, basis) if change else (np.eye(size), np.eye(size))
        a, da, q = to @ a0 @ back, to @ a1 @ back, to @ q0 @ to.T
        p = to @ p0 @ to.T
        return Model(a[None], q[None], gap, (h @ back)[None], r0[None], np.zeros((1, size)), p[None],
                     np.stack([da, 0 * da])[None], np.stack([q, 0 * q])[None],
                     np.stack([0 * r0, r0])[None], np.stack([0 * p, p])[None], np.array([True, False]))  # fmt: skip

    structured = kalman(model(False), z, keep=-1, with_grad=True)
    dense = kalman(model(True), z, keep=-1, with_grad=True)
    assert row_profile(model(True).transition)[0].tolist() == [0] * size  # the dense basis has nothing to skip
    np.testing.assert_allclose(structured.result.log_pred, dense.result.log_pred, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(structured.grad, dense.grad, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(structured.result.mean[0], dense.result.mean[0] @ basis.T, rtol=1e-9, atol=1e-11)


def test_all_zero_transition_rows_get_an_empty_profile():
    from gpnoise.filters.reverse import row_profile

    trans = np.zeros((3, 4, 4))
    trans[:, 1, 2] = 1.0
    trans[1, 3, 0] = 2.0
    lo, hi = row_profile(trans)
    assert lo.tolist() == [0, 2, 0, 0] and hi.tolist() == [0, 3, 0, 1]
    lo, hi = row_profile(np.zeros((2, 0, 0)), np.zeros((1, 2, 0, 0)))  # white noise: no state
    assert lo.shape == hi.shape == (0,) and lo.dtype == np.int64


def test_row_profile_equals_the_union_of_every_matrix_pattern(rng):
    """row_profile reads only the columns outside each row's current range and stops a row at full
    width; on random sparse stacks it must equal the plain union of non-zero patterns, with and
    without the ``varies`` mask (a parameter that does not move A is not read by the core)."""
    from gpnoise.filters.reverse import row_profile

    for _ in range(60):
        n, count, params = int(rng.integers(1, 8)), int(rng.integers(1, 5)), int(rng.integers(1, 4))
        trans = rng.normal(size=(count, n, n)) * (rng.uniform(size=(count, n, n)) < 0.3)
        dtrans = rng.normal(size=(params, count, n, n)) * (rng.uniform(size=(params, count, n, n)) < 0.2)
        varies = rng.uniform(size=params) < 0.5
        for mask, read in ((None, dtrans), (varies, dtrans[varies])):
            union = (np.concatenate([trans, read.reshape(-1, n, n)]) != 0.0).any(axis=0)
            used = union.any(axis=1)
            expected_lo = np.where(used, union.argmax(axis=1), 0)
            expected_hi = np.where(used, n - union[:, ::-1].argmax(axis=1), 0)
            lo, hi = row_profile(trans, dtrans, mask)
            assert lo.tolist() == expected_lo.tolist() and hi.tolist() == expected_hi.tolist()


@pytest.mark.parametrize("nugget", [True, False])
def test_variance_gradient_from_the_scaling_identity_equals_the_full_sensitivities(nugget, rng):
    """family_loglik takes d/d variance from sum_v theta_v dL/dtheta_v = -(n_obs - sum q) / 2 and runs
    the core with one sensitivity fewer; for every family code, with missing entries on one axis, it
    must equal the gradient of the core carrying every sensitivity."""
    from gpnoise.families.builders import code_shape, family_model
    from gpnoise.fit.likelihood import _axes_loglik, family_loglik

    steps = 150
    times = np.cumsum(rng.uniform(0.05, 0.3, steps))
    gaps, gap = np.unique(np.diff(times), return_inverse=True)
    gap = np.concatenate(([-1], gap)).astype(np.int64)
    z = rng.normal(size=(3, steps, 1))
    z[1, 5:9] = np.nan
    checked = 0
    for code in range(9):
        base = code_shape(code)[1]
        params = np.array([1.3, 0.9, 2.1, 1.7][:base] + ([0.2] if nugget else []))
        total, grad, _ = family_loglik(code, nugget, params, gaps, gap, z, True)
        full_total, full_grad, *_ = _axes_loglik(family_model(code, nugget, params, gaps, True), gap, z, True)
        assert total == full_total or (np.isinf(total) and np.isinf(full_total))
        if np.isfinite(total):
            # Without a nugget the smooth families are nearly singular on this white test data (the RBF's
            # log-likelihood is about -1e11): the full sensitivities then keep about 7 digits, while the
            # identity is exact given the sum of whitened innovations, which the value itself uses.
            rtol = 1e-9 if nugget or np.abs(full_grad).max() < 1e8 else 1e-6
            np.testing.assert_allclose(grad, full_grad, rtol=rtol, atol=0.0)
            checked += 1
    assert checked >= 8  # only the periodic family without a nugget is numerically impossible here


def test_compiled_builders_and_core_release_the_gil():
    """nutpie samples chains in threads that enter the likelihood through one object-mode call, so
    a compiled builder that held the GIL serialised them (rbf+white NUTS on fr1_xyz, 4 chains: 174 s
    of sampling, 76 s with the GIL released); every compiled function of the engine releases it."""
    from numba.core.registry import CPUDispatcher

    from gpnoise.families import builders, coregional, motion
    from gpnoise.filters import kalman, paper, recursion, reverse
    from gpnoise.statespace import approximations, linalg, matern, oscillators, series

    engine = (
        linalg,
        matern,
        series,
        oscillators,
        approximations,
        builders,
        motion,
        coregional,
        recursion,
        reverse,
        kalman,
        paper,
    )
    compiled = [(module.__name__, name, value) for module in engine
                for name, value in vars(module).items() if isinstance(value, CPUDispatcher)]  # fmt: skip
    assert len(compiled) > 30
    holding = [f"{module}.{name}" for module, name, value in compiled if not value.targetoptions.get("nogil")]
    assert holding == []


def test_pointwise_likelihoods_in_threads_equal_one_call_per_draw(rng):
    """A posterior's pointwise log-likelihoods run in threads when there are many draws; each draw
    must equal its own call (no shared scratch between threads)."""
    from gpnoise.fit.likelihood import family_loglik_axes, family_pointwise, scaling_for, series_inputs

    times = np.cumsum(rng.uniform(0.05, 0.2, 120))
    series = gpnoise.simulate.noise(Matern32(1.0, 0.5) + White(0.1), times, 2, rng=4)
    fam = gpnoise.fit.family("matern32+white", dims=2)
    scaling = scaling_for(fam, times, series)
    inputs = series_inputs(scaling.times, scaling.values)
    draws = np.exp(rng.normal(0.0, 0.3, size=(200, 3)))
    draws[7, 1] = 0.0  # an impossible draw gives a -inf row
    out = family_pointwise(fam.code, fam.nugget, draws, fam.axis_index(), *inputs)
    for s in (0, 7, 100, 199):
        total, _, expected = family_loglik_axes(fam.code, fam.nugget, draws[s], fam.axis_index(), *inputs, False)
        np.testing.assert_array_equal(out[s], expected if np.isfinite(total) else np.full_like(expected, -np.inf))
    assert np.isinf(out[7]).all() and np.isfinite(out[[0, 100, 199]]).all()


@pytest.mark.parametrize("drift_kind", ["rbf", "companion", "random"])
def test_chained_series_equals_the_series_of_each_gap(drift_kind, rng):
    """Jittered timestamps make every gap distinct; discretise_series chains the sorted gaps
    (A(u) = A(u') A(delta), Q(u) = A(delta) Q(u') A(delta)^T + Q(delta)). Each gap's result must equal
    the full series of that gap alone: A to 1e-13 of max(|A|, 1) and Q to 1e-13 of sqrt(Q_ii Q_jj)."""
    import scipy.linalg

    from gpnoise.families.builders import rbf_fit_form
    from gpnoise.statespace.series import discretise_series

    if drift_kind == "rbf":
        drift, diffusion, _ = rbf_fit_form()
    elif drift_kind == "companion":  # (d/dt + 1)^5 x = white noise: Q's entries span many decades
        coeffs = np.poly(-np.ones(5))[::-1]
        drift = np.zeros((5, 5))
        drift[:-1, 1:] = np.eye(4)
        drift[-1] = -coeffs[:-1]
        diffusion = np.zeros((5, 5))
        diffusion[-1, -1] = 1.0
    else:
        drift = rng.normal(size=(4, 4)) - 3.0 * np.eye(4)
        root = rng.normal(size=(4, 2))
        diffusion = root @ root.T
    d = drift.shape[0]
    stationary = scipy.linalg.solve_continuous_lyapunov(drift, -diffusion)
    scale = np.sqrt(np.diag(stationary))
    jittered = np.concatenate([
        1e-6 * rng.uniform(1.0, 1.1, 200), 0.03 * rng.uniform(0.9, 1.1, 300), rng.uniform(0.3, 3.0, 200),
        np.full(5, 0.0301), 300.0 * rng.uniform(1.0, 1.5, 20),
    ])  # fmt: skip
    gaps = rng.permutation(jittered)

    def discretised(values):
        count = values.size
        a, q = np.empty((count, d, d)), np.empty((count, d, d))
        empty, none = np.zeros((0, count, d, d)), np.zeros((0, d, d))
        discretise_series(drift, diffusion, scale, none, none, values, a, q, empty, empty, np.bool_(False))
        return a, q

    chained_a, chained_q = discretised(gaps)
    for k in range(0, gaps.size, 7):
        single_a, single_q = discretised(gaps[k : k + 1])
        assert np.abs(chained_a[k] - single_a[0]).max() <= 1e-13 * max(np.abs(single_a[0]).max(), 1.0), gaps[k]
        spread = np.sqrt(np.outer(np.diag(single_q[0]), np.diag(single_q[0])))
        assert np.all(np.abs(chained_q[k] - single_q[0]) <= 1e-13 * spread), gaps[k]
        np.testing.assert_array_equal(chained_q[k], chained_q[k].T)


def test_series_saturation_counts_the_terms_a_structured_drift_needs():
    from gpnoise.statespace.series import series_saturation

    n = 5
    companion = np.diag(np.ones(n - 1), 1)
    companion[-1] = -1.0
    corner = np.zeros((n, n))
    corner[-1, -1] = 1.0
    # Q[0, 0] is reached only through G_{2n-2}: term 2n - 1 is the first to add no new non-zero
    assert series_saturation(companion, corner) == 2 * n - 1
    assert series_saturation(-np.eye(n) + 0.1, np.eye(n)) == 2  # full after term 1; term 2 adds nothing
    upper = np.triu(np.ones((n, n)))
    assert series_saturation(upper, np.eye(n)) == 2  # A upper triangular after term 1, Q full after term 1


# --- the gradient by reverse mode -------------------------------------------------------------


def _random_sensitivity_problem(rng, size, m, steps, classes, num, regular=False):
    """kalman_loglik's inputs for a random model whose matrices move linearly with ``num`` parameters
    (A's with the first half only), irregular gap classes with a few steps without a transition,
    partial missing entries, and a prior mean that moves too."""

    def psd(scale, n=size):
        b = rng.normal(size=(n, n))
        return scale * b @ b.T / n

    h = rng.normal(size=(m, size))
    trans = 0.9 * np.eye(size) + 0.08 * rng.normal(size=(classes, size, size))
    proc = np.stack([psd(0.1) + 1e-3 * np.eye(size) for _ in range(classes)])
    r = psd(0.2, m) + 0.05 * np.eye(m)
    p0 = psd(1.0) + np.eye(size)
    varies = np.arange(num) < (num + 1) // 2
    dtrans = np.where(varies[:, None, None, None], 0.05 * rng.normal(size=(num, classes, size, size)), 0.0)
    dproc = np.stack([np.stack([psd(0.05) for _ in range(classes)]) for _ in range(num)])
    dr = np.stack([psd(0.05, m) for _ in range(num)])
    dp0 = np.stack([psd(0.2) for _ in range(num)])
    dmean0 = 0.1 * rng.normal(size=(1, num, size))
    gap = np.zeros(steps, dtype=np.int64) if regular else rng.integers(0, classes, steps)
    if not regular:
        gap[rng.uniform(size=steps) < 0.1] = -1  # no transition into these steps
    z = rng.normal(size=(1, steps, m))
    z[0, rng.uniform(size=(steps, m)) < 0.25] = np.nan
    return [np.zeros((1, size)), p0, trans, proc, gap, h, r, z, dmean0, dp0, dtrans, dproc, dr, varies]


def _loglik(problem, with_grad, adjoint):
    """kalman_loglik on copies of ``problem``, its gradient by reverse mode or by forward sensitivities."""
    import gpnoise.filters.kalman as core

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(core, "reverse_mode", lambda *args: adjoint)
        return core.kalman_loglik(*[np.array(a, copy=True) for a in problem], with_grad)


@settings(max_examples=40, deadline=None)
@given(size=st.integers(1, 6), m=st.integers(1, 3), steps=st.integers(1, 30), classes=st.integers(1, 4),
       num=st.integers(1, 6), seed=st.integers(0, 2**31))  # fmt: skip
def test_reverse_mode_gradient_equals_the_forward_sensitivities(size, m, steps, classes, num, seed):
    """The adjoint sweep and the forward sensitivities differentiate the same recursion: equal to
    rounding on random models (state 1-6, 1-3 axes, missing entries, steps without a transition,
    parameters in A, Q, R, the prior mean and covariance), with the same log-likelihood."""
    problem = _random_sensitivity_problem(np.random.default_rng(seed), size, m, steps, classes, num)
    failed_f, logp_f, grad_f, quads_f = _loglik(problem, True, False)
    failed_a, logp_a, grad_a, quads_a = _loglik(problem, True, True)
    assert failed_f == failed_a == 0
    np.testing.assert_array_equal(logp_a, logp_f)
    np.testing.assert_allclose(quads_a, quads_f, rtol=1e-13)
    np.testing.assert_allclose(grad_a, grad_f, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(grad_f).max()))


def test_reverse_mode_gradient_equals_finite_differences(rng):
    """Anchored outside the core: central differences of the value along each parameter's direction."""
    size, m, steps, classes, num = 5, 3, 60, 4, 5
    problem = _random_sensitivity_problem(rng, size, m, steps, classes, num)
    grad = _loglik(problem, True, True)[2]
    mean, p0, trans, proc, gap, h, r, z, dmean0, dp0, dtrans, dproc, dr, varies = problem
    for g in range(num):

        def shifted(eps, g=g):
            moved = [mean + eps * dmean0[:, g], p0 + eps * dp0[g], trans + eps * dtrans[g], proc + eps * dproc[g],
                     gap, h, r + eps * dr[g], z, dmean0, dp0, dtrans, dproc, dr, varies]  # fmt: skip
            return _loglik(moved, False, True)[1].sum()

        assert grad[g] == pytest.approx((shifted(1e-6) - shifted(-1e-6)) / 2e-6, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("with_missing", [False, True])
def test_reverse_mode_through_the_steady_state(with_missing):
    """On one gap class the forward run stops recomputing covariances; the stored moments it hands the
    adjoint sweep must still be every step's, so the gradient equals the forward sensitivities'."""
    rng = np.random.default_rng(5)
    problem = _random_sensitivity_problem(rng, 4, 2, 800, 1, 4, regular=True)
    if not with_missing:
        problem[7] = rng.normal(size=problem[7].shape)
    grad_f = _loglik(problem, True, False)[2]
    grad_a = _loglik(problem, True, True)[2]
    np.testing.assert_allclose(grad_a, grad_f, rtol=1e-9, atol=1e-9 * np.abs(grad_f).max())


@pytest.mark.parametrize("name, axes", [("icm:exponential+white", 3), ("icm:sho+white", 3),
                                        ("scaled:sho+white", 3), ("periodic+white", 1)])  # fmt: skip
def test_family_gradients_by_reverse_mode_equal_the_forward_sensitivities(name, axes, monkeypatch):
    """The families whose one-series gradients take the reverse mode (many parameters, or a large
    state), on the fr1_xyz error, at the priors' medians (off the optimum); the sweep is counted, so
    the comparison cannot be of the forward sensitivities with themselves."""
    import gpnoise.filters.kalman as core
    from gpnoise.data import fr1_xyz_error
    from gpnoise.fit.posterior import prior_settings

    series = fr1_xyz_error()
    values, times = series.error[:300, :axes], series.t[:300]
    fam = gpnoise.fit.family(name, dims=axes)
    params = np.exp([prior_settings(fam, values, times)[p][0] for p in fam.param_names])
    sweeps = []
    adjoint = core.adjoint
    monkeypatch.setattr(core, "adjoint", lambda *args: sweeps.append(1) or adjoint(*args))
    monkeypatch.setattr(core, "reverse_mode", lambda *args: False)
    value_f, grad_f, _ = gpnoise.fit.family_log_likelihood(fam, params, times, values, with_grad=True)
    assert not sweeps
    monkeypatch.setattr(core, "reverse_mode", lambda *args: True)
    value_a, grad_a, _ = gpnoise.fit.family_log_likelihood(fam, params, times, values, with_grad=True)
    assert sweeps
    assert np.isfinite(value_f) and value_a == value_f
    np.testing.assert_allclose(grad_a, grad_f, rtol=1e-8, atol=1e-8 * np.abs(grad_f).max())


def test_the_reverse_mode_is_taken_where_it_is_the_faster():
    """One series, enough parameters, room for the stored moments, and gaps that change (on runs of
    equal gaps the forward sensitivities ride the steady state)."""
    from gpnoise.filters.reverse import (
        ADJOINT_BUDGET,
        ADJOINT_MIN_PARAMS,
        ADJOINT_SMALL_STATE,
        ADJOINT_SMALL_STATE_PARAMS,
        reverse_mode,
    )

    irregular, regular = np.arange(1000), np.zeros(1000, dtype=np.int64)
    large, small = ADJOINT_SMALL_STATE + 1, ADJOINT_SMALL_STATE
    assert ADJOINT_SMALL_STATE_PARAMS > ADJOINT_MIN_PARAMS
    assert reverse_mode(1, ADJOINT_MIN_PARAMS, irregular, large)
    assert not reverse_mode(1, ADJOINT_MIN_PARAMS, regular, large)
    assert not reverse_mode(3, ADJOINT_MIN_PARAMS, irregular, large)
    assert not reverse_mode(1, ADJOINT_MIN_PARAMS - 1, irregular, large)
    # a small state takes more parameters before the backward sweep pays
    assert not reverse_mode(1, ADJOINT_SMALL_STATE_PARAMS - 1, irregular, small)
    assert reverse_mode(1, ADJOINT_SMALL_STATE_PARAMS, irregular, small)
    assert not reverse_mode(1, ADJOINT_MIN_PARAMS, irregular, int(np.sqrt(ADJOINT_BUDGET / 1000)) + 1)


# --- the recursion's versions for fixed sizes -------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(size=st.integers(1, 6), rhs=st.integers(1, 3), steps=st.integers(1, 40), num=st.integers(1, 4),
       regular=st.booleans(), with_grad=st.booleans(), seed=st.integers(0, 2**31))  # fmt: skip
def test_the_fixed_size_versions_equal_the_general_recursion(size, rhs, steps, num, regular, with_grad, seed):
    """recursion_for's versions (one axis, one series, 1-4 states: loops unrolled by the compiler) give the
    general version's numbers bit for bit on random scalar-measurement models: R series sharing one missing
    pattern, steps without a transition, sensitivities, the steady state of a regular grid, stored moments."""
    import gpnoise.filters.kalman as core
    from gpnoise.filters.recursion import general_recursion

    rng = np.random.default_rng(seed)
    _, p0, trans, proc, gap, h, r, z, dmean0, dp0, dtrans, dproc, dr, varies = _random_sensitivity_problem(
        rng, size, 1, steps, 2, num, regular
    )
    series = np.repeat(z, rhs, axis=0)
    series[1:] += rng.normal(size=series[1:].shape)  # other values, the first series' missing pattern
    lo, hi = core.row_profile(trans, dtrans, varies)
    chosen = core.recursion_for(rhs, 1, size)
    assert chosen is not general_recursion  # a version of its own for scalar measurements
    versions = [general_recursion, chosen]
    if not with_grad:  # and the version without sensitivities, which the filters take
        versions.append(core.recursion_for(rhs, 1, size, sensitive=False))
        assert versions[-1] is not chosen
    results = []
    for recursion in versions:
        outputs = [np.zeros((rhs, steps)), np.zeros(num), np.zeros(rhs), np.zeros((steps, size)),
                   np.zeros((steps, size, size)), np.zeros((steps, size)), np.zeros((steps, size, size)),
                   np.zeros((steps, 1)), np.zeros((steps, 1, 1)), np.zeros((steps, 1))]  # fmt: skip
        state = [np.zeros((rhs, size)), p0.copy(), np.repeat(dmean0, rhs, axis=0), dp0.copy()]
        failed = recursion(state[0], state[1], trans, proc, gap, h, r, series, state[2], state[3], dtrans, dproc, dr,
                           varies, lo, hi, with_grad, size, *outputs)  # fmt: skip
        results.append([failed, *state, *outputs])
    for fixed in results[1:]:
        for ours, general in zip(fixed, results[0], strict=True):
            np.testing.assert_array_equal(ours, general)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_the_fixed_order_discretisations_equal_the_general_loop(order, rng):
    """A Matern block's closed form compiled for its order equals the loop that reads the order from the
    arrays, value and sensitivities, bit for bit."""
    from gpnoise.statespace import matern as ss

    lam, n, w, _, dlam, dn, dw, _ = ss.matern_params(order - 1, 1.3, 0.7)
    powers, gs, dpowers, dgs = ss.nilpotent_parts(n, w, order, dn, dw)
    gaps = np.concatenate([[0.0, 1e-6], rng.uniform(0.0, 5.0, 30)])
    runs = []
    assert ss.nilpotent_for(powers) is ss.NILPOTENT[order]  # the choice made in Python: the compiled caller's
    for discretise in (ss.discretise_nilpotent, ss.nilpotent_for(powers), ss.nilpotent_any):
        out = [np.zeros((gaps.size, order, order)) for _ in range(2)]
        out += [np.zeros((dlam.size, gaps.size, order, order)) for _ in range(2)]
        discretise(lam, powers, gs, dlam, dpowers, dgs, gaps, *out, True, np.zeros((0, 0)), np.zeros((0, 0, 0)))
        runs.append(out)
    for compiled_choice, python_choice, general in zip(*runs, strict=True):
        np.testing.assert_array_equal(compiled_choice, general)
        np.testing.assert_array_equal(python_choice, general)
    assert np.all(runs[0][0][2:] != 0.0)  # the arrays were written


@pytest.mark.parametrize("order", [1, 2, 3])
def test_saturated_gaps_give_the_stationary_covariance_exactly(order):
    """Past lam dt = SATURATED_DECAY the nilpotent loop writes A = 0, Q = P_inf and their derivatives exactly
    when P_inf is given (finite at a lengthscale 40 orders of magnitude below the gap, where the closed form's
    powers of lambda overflow); without it the gap is capped, and Q is P_inf to rounding."""
    from gpnoise.statespace import matern as ss

    for lengthscale, gap in ((0.7, 1e4), (1e-40, 1.0)):
        lam, n, w, p, dlam, dn, dw, dp = ss.matern_params(order - 1, 1.3, lengthscale)
        powers, gs, dpowers, dgs = ss.nilpotent_parts(n, w, order, dn, dw)
        gaps = np.array([gap])
        assert lam * gap > ss.SATURATED_DECAY
        out = [np.full((1, order, order), np.nan) for _ in range(2)]
        out += [np.full((2, 1, order, order), np.nan) for _ in range(2)]
        ss.discretise_nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, *out, True, p, dp)
        np.testing.assert_array_equal(out[0][0], 0.0)
        np.testing.assert_array_equal(out[1][0], p)
        np.testing.assert_array_equal(out[2][:, 0], 0.0)
        np.testing.assert_array_equal(out[3][:, 0], dp)
        if lengthscale == 0.7:  # capped, not written: the closed form's own limit
            capped = [np.zeros((1, order, order)) for _ in range(2)] + [np.zeros((2, 1, order, order))] * 2
            ss.discretise_nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, *capped, False, np.zeros((0, 0)),
                                    np.zeros((0, 0, 0)))  # fmt: skip
            np.testing.assert_array_equal(capped[0][0], 0.0)
            np.testing.assert_allclose(capped[1][0], p, rtol=1e-12, atol=1e-12 * p[0, 0])
