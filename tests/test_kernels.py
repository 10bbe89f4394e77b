"""The kernel catalogue: values against scikit-learn, and state-space invariants for every Markovian kernel."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from gpnoise import InputError
from gpnoise.kernels import (
    RBF,
    SHO,
    Cosine,
    Exponential,
    Kernel,
    Matern32,
    Matern52,
    Periodic,
    RationalQuadratic,
    Scaled,
    Sum,
    White,
)

# Each entry: a kernel with test parameters. Invariant tests loop over all of them.
STATE_SPACE_KERNELS: dict[str, Kernel] = {
    "white": White(variance=0.3),
    "exponential": Exponential(variance=0.7, lengthscale=2.5),
    "matern32": Matern32(variance=1.3, lengthscale=1.7),
    "matern52": Matern52(variance=0.9, lengthscale=3.1),
    "matern32+white": Matern32(variance=1.0, lengthscale=2.0) + White(variance=0.05),
    "scaled matern52": 2.5 * Matern52(variance=0.4, lengthscale=0.8),
    "three-term sum": Exponential(0.5, 4.0) + Matern32(0.3, 0.7) + White(0.02),
    "product": Matern32(1.0, 2.0) * Exponential(0.8, 5.0),
    "product with white": (Matern32(1.0, 2.0) + White(0.1)) * Exponential(0.8, 5.0),
    "sho underdamped": SHO(S0=0.5, w0=2.0, Q=4.0),
    "sho critical": SHO(S0=1.0, w0=1.5, Q=0.5),
    "sho overdamped": SHO(S0=1.0, w0=1.5, Q=0.3),
    "exponential*cosine": Exponential(0.7, 2.5) * Cosine(3.0),
    "matern32*cosine+white": Matern32(1.2, 2.0) * Cosine(1.5) + White(0.05),
    "sho+matern52": SHO(0.2, 3.0, 2.0) + Matern52(0.9, 3.1),
}
OTHER_KERNELS: dict[str, Kernel] = {
    "rbf": RBF(variance=0.8, lengthscale=1.5),
    "periodic": Periodic(variance=0.6, lengthscale=0.9, period=3.0),
    "rationalquadratic": RationalQuadratic(variance=1.1, lengthscale=2.0, alpha=0.7),
    "rbf+white": RBF(1.0, 2.0) + White(0.1),
}
ALL_KERNELS = {**STATE_SPACE_KERNELS, **OTHER_KERNELS}
GAPS = np.array([0.0, 0.05, 0.3, 1.0, 2.7, 10.0])


def sorted_irregular_times(seed: int = 7, size: int = 25) -> np.ndarray:
    return np.cumsum(np.random.default_rng(seed).uniform(0.05, 2.0, size))


@pytest.mark.parametrize("name", STATE_SPACE_KERNELS)
def test_transition_is_matrix_exponential(name):
    form = STATE_SPACE_KERNELS[name].state_space()
    transition, _ = form.transition(GAPS)
    for dt, a in zip(GAPS, transition, strict=True):
        np.testing.assert_allclose(a, scipy.linalg.expm(form.drift * dt), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", STATE_SPACE_KERNELS)
def test_stationary_covariance_solves_lyapunov(name):
    form = STATE_SPACE_KERNELS[name].state_space()
    p = form.stationary_cov
    residual = form.drift @ p + p @ form.drift.T + form.diffusion
    assert np.max(np.abs(residual), initial=0.0) <= 1e-10 * max(1.0, np.max(np.abs(p), initial=1.0))
    if form.dim:
        assert np.min(np.linalg.eigvalsh(p)) > -1e-12
        _, process_cov = form.transition(GAPS[1:])
        assert np.min(np.linalg.eigvalsh(process_cov)) > -1e-10


@pytest.mark.parametrize("name", STATE_SPACE_KERNELS)
def test_variance_from_state_equals_k0(name):
    kernel = STATE_SPACE_KERNELS[name]
    form = kernel.state_space()
    from_state = (form.observation @ form.stationary_cov @ form.observation if form.dim else 0.0) + form.white_variance
    assert from_state == pytest.approx(kernel.variance_at_zero, rel=1e-12)


@pytest.mark.parametrize("name", STATE_SPACE_KERNELS)
def test_gram_from_state_space_chain_equals_gram(name):
    """Cov(v_i, v_j) = h A(t_j - t_i) P_inf h, with A chained gap by gap over irregular times."""
    kernel = STATE_SPACE_KERNELS[name]
    form = kernel.state_space()
    times = sorted_irregular_times()
    transition, _ = form.transition(np.diff(times))
    size = times.size
    gram = np.zeros((size, size))
    for i in range(size):
        carried = form.stationary_cov @ form.observation if form.dim else np.zeros(0)
        for j in range(i, size):
            if j > i:
                carried = transition[j - 1] @ carried
            gram[j, i] = gram[i, j] = (form.observation @ carried if form.dim else 0.0) + form.white_variance * (i == j)
    np.testing.assert_allclose(gram, kernel.gram(times), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", ALL_KERNELS)
def test_gram_is_positive_semidefinite_and_symmetric(name):
    gram = ALL_KERNELS[name].gram(sorted_irregular_times(size=40))
    np.testing.assert_array_equal(gram, gram.T)
    assert np.min(np.linalg.eigvalsh(gram)) > -1e-9 * np.max(np.diag(gram))


@pytest.mark.parametrize("name", OTHER_KERNELS)
def test_kernels_without_exact_state_space_say_so_and_give_a_labelled_approximation(name):
    kernel = OTHER_KERNELS[name]
    assert not kernel.has_state_space
    form = kernel.state_space()
    assert not form.is_exact and form.approximation.error <= form.approximation.tol == 1e-4


def test_values_match_scikit_learn():
    gp_kernels = pytest.importorskip("sklearn.gaussian_process.kernels")
    x = sorted_irregular_times(size=12)[:, None]
    c = gp_kernels.ConstantKernel
    pairs = [
        (Exponential(0.7, 2.5), c(0.7) * gp_kernels.Matern(length_scale=2.5, nu=0.5)),
        (Matern32(1.3, 1.7), c(1.3) * gp_kernels.Matern(length_scale=1.7, nu=1.5)),
        (Matern52(0.9, 3.1), c(0.9) * gp_kernels.Matern(length_scale=3.1, nu=2.5)),
        (RBF(0.8, 1.5), c(0.8) * gp_kernels.RBF(length_scale=1.5)),
        (Periodic(0.6, 0.9, 3.0), c(0.6) * gp_kernels.ExpSineSquared(length_scale=0.9, periodicity=3.0)),
        (RationalQuadratic(1.1, 2.0, 0.7), c(1.1) * gp_kernels.RationalQuadratic(length_scale=2.0, alpha=0.7)),
        (White(0.3), gp_kernels.WhiteKernel(noise_level=0.3)),
    ]
    for ours, theirs in pairs:
        np.testing.assert_allclose(ours.gram(x[:, 0]), theirs(x), rtol=1e-12, atol=1e-14, err_msg=repr(ours))


def test_rbf_has_the_minus_sign_the_paper_dropped():
    assert RBF(1.0, 1.0)(3.0) == pytest.approx(math.exp(-4.5))


def test_kernel_algebra():
    a, b = Matern32(1.0, 2.0), Exponential(0.5, 3.0)
    tau = np.linspace(0, 5, 11)
    np.testing.assert_allclose((a + b)(tau), a(tau) + b(tau))
    np.testing.assert_allclose((2.0 * a)(tau), 2.0 * a(tau))
    np.testing.assert_allclose((a * b)(tau), a(tau) * b(tau))
    np.testing.assert_allclose(sum([a, b, White(0.1)])(tau), a(tau) + b(tau) + 0.1 * (tau == 0))
    assert isinstance(a + b + White(0.1), Sum) and len((a + b + White(0.1)).terms) == 3
    assert isinstance(3 * a, Scaled)
    with pytest.raises(InputError, match="scale"):
        -1.0 * a


def test_split_white_reassembles_the_kernel():
    tau = np.array([0.0, 0.5, 2.0])
    for kernel in ALL_KERNELS.values():
        white, colored = kernel.split_white()
        rebuilt = white * (tau == 0) + (colored(tau) if colored is not None else 0.0)
        np.testing.assert_allclose(rebuilt, kernel(tau), rtol=1e-12, err_msg=repr(kernel))


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Matern32(lengthscale=-1.0), "Matern32: lengthscale must be positive"),
        (lambda: Exponential(variance=0.0), "Exponential: variance must be positive"),
        (lambda: RBF(lengthscale=float("nan")), "RBF: lengthscale must be positive"),
        (lambda: Periodic(period=float("inf")), "Periodic: period must be positive"),
        (lambda: RationalQuadratic(alpha="x"), "RationalQuadratic: alpha must be a positive number"),
        (lambda: White(variance=-2), "White: variance must be positive"),
        (lambda: SHO(Q=0.0), "SHO: Q must be positive"),
        (lambda: Cosine(period=0.0), "Cosine: period must be positive"),
    ],
)
def test_bad_parameters_raise_clear_errors(make, message):
    with pytest.raises(InputError, match=message):
        make()


def test_kernels_are_immutable():
    kernel = Matern32(1.0, 2.0)
    with pytest.raises(AttributeError):
        kernel.lengthscale = 3.0  # type: ignore[misc]
    form = kernel.state_space()
    with pytest.raises(ValueError):
        form.drift[0, 0] = 1.0
