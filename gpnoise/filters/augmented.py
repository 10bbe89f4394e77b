"""State augmentation: the noise process's state stacked under the system state.

For a Markovian noise kernel, v_t = h^T s_t + e_t with s a linear Gauss-Markov process;
the augmented state y = [x; s_1; ...; s_m] follows a linear-Gaussian model with white
measurement noise e (possibly zero), so the ordinary Kalman recursion on y is exact
(Bryson & Henrikson 1968 for AR(1), generalised here to any Markovian GP).

The same machinery runs the white Kalman filter (no noise state, R = k(0)) and the AR(p)
window (a discrete-time noise state of the last p noise values).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg

from gpnoise._constants import DENSE_JITTER
from gpnoise.errors import InputError
from gpnoise.filters.compiled import kalman_loop
from gpnoise.filters.result import FilterResult, SmootherResult
from gpnoise.filters.steps import predict, symmetrize, update
from gpnoise.kernels import Kernel
from gpnoise.system import LinearGaussian


class NoiseBlock(NamedTuple):
    """Discrete-time model of one axis's noise: v_t = observation @ s_t + e_t.

    transition : (T - 1, d, d)   s_{k+1} = A_k s_k + u_k
    process_cov : (T - 1, d, d)  Cov(u_k)
    initial_cov : (d, d)         Cov(s_0) (the stationary covariance)
    observation : (d,)
    white_variance : float       Var(e_t)
    """

    transition: np.ndarray
    process_cov: np.ndarray
    initial_cov: np.ndarray
    observation: np.ndarray
    white_variance: float


def white_block(kernel: Kernel, num_steps: int) -> NoiseBlock:
    """The white-noise model of a kernel: no state, variance k(0) (the classical Kalman filter)."""
    empty = np.zeros((max(num_steps - 1, 0), 0, 0))
    return NoiseBlock(empty, empty, np.zeros((0, 0)), np.zeros(0), kernel.variance_at_zero)


def state_space_block(kernel: Kernel, times: np.ndarray) -> NoiseBlock:
    """The exact discretisation of a kernel's state-space form over the gaps of ``times``."""
    form = kernel.state_space()
    transition, process_cov = form.transition(np.diff(times))
    return NoiseBlock(
        transition, process_cov, np.array(form.stationary_cov), np.array(form.observation), form.white_variance
    )


def yule_walker(autocov: np.ndarray) -> tuple[np.ndarray, float]:
    """AR(p) coefficients and innovation variance from autocovariances gamma_0..gamma_p.

    Solves Toeplitz(gamma_0..gamma_{p-1}) a = (gamma_1..gamma_p) (Levinson recursion);
    the innovation variance is gamma_0 - a^T gamma_{1..p}, clipped at 0. A relative jitter
    on gamma_0 keeps nearly singular Toeplitz systems (smooth kernels) solvable.
    """
    p = autocov.size - 1
    if p == 0:
        return np.zeros(0), float(autocov[0])
    column = autocov[:p].copy()
    column[0] *= 1.0 + DENSE_JITTER
    coefficients = scipy.linalg.solve_toeplitz(column, autocov[1:])
    innovation_var = max(float(autocov[0] - coefficients @ autocov[1:]), 0.0)
    return coefficients, innovation_var


def ar_block(kernel: Kernel, spacing: float, order: int, num_steps: int) -> NoiseBlock:
    """AR(order) approximation of a kernel on a regular grid of ``spacing``.

    The kernel's white part stays white; its colored part is replaced by the AR(p) process
    matching its autocovariances at lags 0..p (the best linear predictor of v_t from its
    last p values). State: (v_t, v_{t-1}, ..., v_{t-p+1}); stationary covariance the
    Toeplitz matrix of the lags. Exact for the exponential kernel at order 1.
    """
    white, colored = kernel.split_white()
    if colored is None or order == 0:
        return white_block(kernel, num_steps)
    autocov = colored(spacing * np.arange(order + 1))
    coefficients, innovation_var = yule_walker(autocov)
    companion = np.zeros((order, order))
    companion[0] = coefficients
    companion[1:, :-1] = np.eye(order - 1)
    noise = np.zeros((order, order))
    noise[0, 0] = innovation_var
    steps = max(num_steps - 1, 0)
    observation = np.zeros(order)
    observation[0] = 1.0
    return NoiseBlock(
        np.broadcast_to(companion, (steps, order, order)),
        np.broadcast_to(noise, (steps, order, order)),
        scipy.linalg.toeplitz(autocov[:order]),
        observation,
        white,
    )


class AugmentedModel(NamedTuple):
    """The linear-Gaussian model of y = [x; s_1; ...; s_m], with N = n + sum d_a.

    transition : (T - 1, N, N); process_cov : (T - 1, N, N); measurement : (m, N);
    measurement_cov : (m, m) diagonal white parts; prior_mean : (N,); prior_cov : (N, N);
    state_dim : n, the size of the system block.
    """

    transition: np.ndarray
    process_cov: np.ndarray
    measurement: np.ndarray
    measurement_cov: np.ndarray
    prior_mean: np.ndarray
    prior_cov: np.ndarray
    state_dim: int


def augment(system: LinearGaussian, blocks: list[NoiseBlock], num_steps: int) -> AugmentedModel:
    """Stack the system and the per-axis noise blocks into one linear-Gaussian model."""
    F, Q = system.transitions(num_steps)
    n, m = system.state_dim, system.measurement_dim
    dims = [block.observation.size for block in blocks]
    size = n + sum(dims)
    steps = max(num_steps - 1, 0)
    transition = np.zeros((steps, size, size))
    process_cov = np.zeros((steps, size, size))
    measurement = np.zeros((m, size))
    prior_cov = np.zeros((size, size))
    transition[:, :n, :n] = F
    process_cov[:, :n, :n] = Q
    measurement[:, :n] = system.H
    prior_cov[:n, :n] = system.P0
    offset = n
    for axis, (block, d) in enumerate(zip(blocks, dims, strict=True)):
        block_slice = slice(offset, offset + d)
        transition[:, block_slice, block_slice] = block.transition
        process_cov[:, block_slice, block_slice] = block.process_cov
        measurement[axis, block_slice] = block.observation
        prior_cov[block_slice, block_slice] = block.initial_cov
        offset += d
    measurement_cov = np.diag([block.white_variance for block in blocks])
    prior_mean = np.concatenate([system.x0, np.zeros(size - n)])
    return AugmentedModel(transition, process_cov, measurement, measurement_cov, prior_mean, prior_cov, n)


class Recursion(NamedTuple):
    """Full-state output of the Kalman recursion on an augmented model (shapes (T, N, ...))."""

    mean: np.ndarray
    cov: np.ndarray
    predicted_mean: np.ndarray
    predicted_cov: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    log_pred: np.ndarray


def kalman_recursion(model: AugmentedModel, z: np.ndarray) -> Recursion:
    """Run predict/update over z (T, m) on the augmented model (compiled); missing entries are NaN."""
    ordered = (model.prior_mean, model.prior_cov, model.transition, model.process_cov, model.measurement)
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (*ordered, model.measurement_cov, z)]
    try:
        return Recursion(*kalman_loop(*arrays))
    except ValueError:
        raise InputError(
            "noise: the innovation covariance became singular (an observed axis has no measurement noise "
            "variance left; add a White term to the kernel)"
        ) from None


def kalman_recursion_numpy(model: AugmentedModel, z: np.ndarray) -> Recursion:
    """The same recursion with the NumPy steps: the reference for the compiled loop."""
    num_steps, m = z.shape
    size = model.prior_mean.size
    out = Recursion(
        np.empty((num_steps, size)),
        np.empty((num_steps, size, size)),
        np.empty((num_steps, size)),
        np.empty((num_steps, size, size)),
        np.empty((num_steps, m)),
        np.empty((num_steps, m, m)),
        np.empty(num_steps),
    )
    mean, cov = model.prior_mean, model.prior_cov
    for k in range(num_steps):
        if k > 0:
            mean, cov = predict(mean, cov, model.transition[k - 1], model.process_cov[k - 1])
        out.predicted_mean[k], out.predicted_cov[k] = mean, cov
        step = update(mean, cov, z[k], model.measurement, model.measurement_cov)
        mean, cov = step.mean, step.cov
        out.mean[k], out.cov[k] = mean, cov
        out.innovation[k], out.innovation_cov[k], out.log_pred[k] = step.innovation, step.innovation_cov, step.log_pred
    return out


def project(method: str, recursion: Recursion, n: int) -> FilterResult:
    """The system block (first n coordinates) of a full-state recursion, as a FilterResult."""
    return FilterResult(
        method=method,
        mean=recursion.mean[:, :n],
        cov=recursion.cov[:, :n, :n],
        predicted_mean=recursion.predicted_mean[:, :n],
        predicted_cov=recursion.predicted_cov[:, :n, :n],
        innovation=recursion.innovation,
        innovation_cov=recursion.innovation_cov,
        log_pred=recursion.log_pred,
    )


def _solve_psd(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """matrix^{-1} rhs for a symmetric PSD matrix; least squares if it is singular."""
    try:
        return scipy.linalg.solve(matrix, rhs, assume_a="pos")
    except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
        return np.linalg.lstsq(matrix, rhs, rcond=None)[0]


def rts_smoother(model: AugmentedModel, recursion: Recursion) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel smoother on the full augmented state.

    G_k = P_k F_k^T (P_{k+1}^-)^{-1},  x^s_k = x_k + G_k (x^s_{k+1} - x^-_{k+1}),
    P^s_k = P_k + G_k (P^s_{k+1} - P^-_{k+1}) G_k^T  (Sarkka 2013, "Bayesian Filtering and
    Smoothing", Theorem 8.2). Exact on the augmented model, hence for the GP noise model.

    Returns
    -------
    mean : (T, N), cov : (T, N, N)
    """
    mean = recursion.mean.copy()
    cov = recursion.cov.copy()
    for k in range(mean.shape[0] - 2, -1, -1):
        cross = recursion.cov[k] @ model.transition[k].T
        gain = _solve_psd(recursion.predicted_cov[k + 1], cross.T).T
        mean[k] = recursion.mean[k] + gain @ (mean[k + 1] - recursion.predicted_mean[k + 1])
        cov[k] = symmetrize(recursion.cov[k] + gain @ (cov[k + 1] - recursion.predicted_cov[k + 1]) @ gain.T)
    return mean, cov


def smooth_augmented(model: AugmentedModel, z: np.ndarray) -> SmootherResult:
    """Exact RTS smoothing of the system state on an augmented model."""
    n = model.state_dim
    mean, cov = rts_smoother(model, kalman_recursion(model, z))
    return SmootherResult("augmented", mean[:, :n], cov[:, :n, :n])
