"""Filters vectorised over a batch of S noise models (posterior draws): one loop over time.

Every draw shares the system and the measurements; only the noise kernel's parameters
differ. The noise state-space forms of all draws are built at once in closed form for the
Matern families (A = exp(-lambda dt) sum_j (N dt)^j / j!, see gpnoise.fit.sensitivity),
then a single time loop runs predict/update on (S, ...) arrays with batched linear algebra
(the same Joseph-form steps as every other filter, gpnoise.filters.steps).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from gpnoise.filters.steps import predict, update
from gpnoise.kernels.families import Family
from gpnoise.system import LinearGaussian


class BatchedNoise(NamedTuple):
    """Discrete noise models for S draws over a series' gaps.

    transition, process_cov : (S, U, d, d) for the U distinct gaps; gap_index : (T - 1,) into U;
    initial_cov : (S, d, d); observation : (d,); white_variance : (S,).
    """

    transition: np.ndarray
    process_cov: np.ndarray
    gap_index: np.ndarray
    initial_cov: np.ndarray
    observation: np.ndarray
    white_variance: np.ndarray


def _unit_stationary(order: int, lam: np.ndarray) -> np.ndarray:
    """P_inf / variance for Matern order 0, 1, 2, shape (S, d, d)."""
    size = lam.size
    d = order + 1
    out = np.zeros((size, d, d))
    out[:, 0, 0] = 1.0
    if order == 1:
        out[:, 1, 1] = lam**2
    elif order == 2:
        out[:, 0, 2] = out[:, 2, 0] = -(lam**2) / 3.0
        out[:, 1, 1] = lam**2 / 3.0
        out[:, 2, 2] = lam**4
    return out


def _nilpotent(order: int, lam: np.ndarray) -> np.ndarray:
    """N = F + lambda I for the Matern companion drift, shape (S, d, d)."""
    d = order + 1
    out = np.zeros((lam.size, d, d))
    for i in range(d):
        out[:, i, i] = lam
    for i in range(d - 1):
        out[:, i, i + 1] = 1.0
    if order == 1:
        out[:, 1, 0] = -(lam**2)
        out[:, 1, 1] -= 2.0 * lam
    elif order == 2:
        out[:, 2, 0] = -(lam**3)
        out[:, 2, 1] = -3.0 * lam**2
        out[:, 2, 2] -= 3.0 * lam
    return out


def matern_noise_batch(fam: Family, params: dict[str, np.ndarray], times: np.ndarray) -> BatchedNoise:
    """Closed-form discrete noise models of a Matern(+white) or white family for S draws."""
    gaps = np.diff(times)
    unique_gaps, gap_index = np.unique(gaps, return_inverse=True)
    order = fam.matern_order
    size = next(iter(params.values())).size
    if order is None:
        raise ValueError(f"{fam.name} has no state-space form")
    if order < 0:
        empty = np.zeros((size, unique_gaps.size, 0, 0))
        return BatchedNoise(empty, empty, gap_index, np.zeros((size, 0, 0)), np.zeros(0), params["variance"])
    variance, lengthscale = params["variance"], params["lengthscale"]
    white = params["white_variance"] if fam.nugget else np.zeros(size)
    lam = (1.0, math.sqrt(3.0), math.sqrt(5.0))[order] / lengthscale
    p_inf = variance[:, None, None] * _unit_stationary(order, lam)
    n = _nilpotent(order, lam)[:, None]  # (S, 1, d, d)
    dt = unique_gaps[None, :, None, None]  # (1, U, 1, 1)
    d = order + 1
    poly = np.broadcast_to(np.eye(d), (size, unique_gaps.size, d, d)).copy()
    if order >= 1:
        poly = poly + dt * n
    if order >= 2:
        poly = poly + 0.5 * dt**2 * (n @ n)
    transition = np.exp(-lam[:, None, None, None] * dt) * poly
    process_cov = p_inf[:, None] - transition @ p_inf[:, None] @ np.swapaxes(transition, -1, -2)
    process_cov = 0.5 * (process_cov + np.swapaxes(process_cov, -1, -2))
    observation = np.zeros(d)
    observation[0] = 1.0
    return BatchedNoise(transition, process_cov, gap_index, p_inf, observation, white)


def ar_noise_batch(fam: Family, params: dict[str, np.ndarray], spacing: float, order: int, num_steps: int):
    """AR(order) noise models of a family's colored part on a regular grid, for S draws.

    Yule-Walker for every draw at once through a batched solve of the Toeplitz systems.
    """
    from gpnoise._constants import DENSE_JITTER

    size = next(iter(params.values())).size
    white = params["white_variance"] if fam.nugget else np.zeros(size)
    if fam.base is None:
        white = params["variance"]
    if fam.base is None or order == 0:
        colored_zero = np.zeros(size) if fam.base is None else params["variance"]
        return white_noise_batch(white + colored_zero, num_steps)
    lags = spacing * np.arange(order + 1)
    base_params = {n: params[n] for n in fam.param_names if n != "white_variance"}
    autocov = _colored_autocov(fam, base_params, lags)  # (S, order + 1)
    toeplitz_index = np.abs(np.arange(order)[:, None] - np.arange(order)[None, :])
    gram = autocov[:, toeplitz_index]  # (S, p, p)
    gram[:, np.arange(order), np.arange(order)] *= 1.0 + DENSE_JITTER
    coefficients = np.linalg.solve(gram, autocov[:, 1:, None])[..., 0]  # (S, p)
    innovation_var = np.clip(autocov[:, 0] - np.sum(coefficients * autocov[:, 1:], axis=1), 0.0, None)
    companion = np.zeros((size, 1, order, order))
    companion[:, 0, 0, :] = coefficients
    companion[:, 0, 1:, :-1] = np.eye(order - 1)
    noise = np.zeros((size, 1, order, order))
    noise[:, 0, 0, 0] = innovation_var
    observation = np.zeros(order)
    observation[0] = 1.0
    gap_index = np.zeros(max(num_steps - 1, 0), dtype=int)
    return BatchedNoise(companion, noise, gap_index, autocov[:, toeplitz_index], observation, white)


def _colored_autocov(fam: Family, base_params: dict[str, np.ndarray], lags: np.ndarray) -> np.ndarray:
    """The base kernel's covariance at ``lags`` for every draw, (S, L), vectorised."""
    variance = base_params["variance"][:, None]
    ell = base_params["lengthscale"][:, None]
    tau = lags[None, :]
    if fam.base == "exponential":
        return variance * np.exp(-tau / ell)
    if fam.base == "matern32":
        r = math.sqrt(3.0) * tau / ell
        return variance * (1.0 + r) * np.exp(-r)
    if fam.base == "matern52":
        r = math.sqrt(5.0) * tau / ell
        return variance * (1.0 + r + r**2 / 3.0) * np.exp(-r)
    if fam.base == "rbf":
        return variance * np.exp(-0.5 * (tau / ell) ** 2)
    alpha = base_params["alpha"][:, None]
    return variance * (1.0 + tau**2 / (2.0 * alpha * ell**2)) ** (-alpha)


class BatchedRecursion(NamedTuple):
    """System-block output over S draws: mean (S, T, n), cov (S, T, n, n), predicted_mean,
    predicted_cov, innovation (S, T, m), innovation_cov (S, T, m, m), log_pred (S, T), and
    predicted_z (S, T, m), the predicted measurement for every axis (missing ones included)."""

    mean: np.ndarray
    cov: np.ndarray
    predicted_mean: np.ndarray
    predicted_cov: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    log_pred: np.ndarray
    predicted_z: np.ndarray


def _empty_recursion(size: int, num_steps: int, n: int, m: int) -> BatchedRecursion:
    return BatchedRecursion(
        np.empty((size, num_steps, n)),
        np.empty((size, num_steps, n, n)),
        np.empty((size, num_steps, n)),
        np.empty((size, num_steps, n, n)),
        np.empty((size, num_steps, m)),
        np.empty((size, num_steps, m, m)),
        np.empty((size, num_steps)),
        np.empty((size, num_steps, m)),
    )


def white_noise_batch(white_variance: np.ndarray, num_steps: int) -> BatchedNoise:
    """White noise for S draws: no state, variance ``white_variance`` (S,)."""
    empty = np.zeros((white_variance.size, 1, 0, 0))
    gap_index = np.zeros(max(num_steps - 1, 0), dtype=int)
    return BatchedNoise(empty, empty, gap_index, np.zeros((white_variance.size, 0, 0)), np.zeros(0), white_variance)


def batched_kalman_fast(system: LinearGaussian, z: np.ndarray, noise: list[BatchedNoise]) -> BatchedRecursion:
    """The compiled, draw-parallel twin of :func:`batched_kalman` (same inputs, same output)."""
    from gpnoise.errors import InputError
    from gpnoise.filters.compiled_batch import batched_kalman_compiled

    num_steps, m = z.shape
    n = system.state_dim
    size = noise[0].initial_cov.shape[0]
    dims = [block.observation.size for block in noise]
    total_noise = sum(dims)
    unique = noise[0].transition.shape[1]
    noise_a = np.zeros((size, unique, total_noise, total_noise))
    noise_q = np.zeros_like(noise_a)
    p0 = np.zeros((size, n + total_noise, n + total_noise))
    p0[:, :n, :n] = system.P0
    h = np.zeros((m, n + total_noise))
    h[:, :n] = system.H
    r = np.zeros((size, m, m))
    offset = 0
    for axis, (block, d) in enumerate(zip(noise, dims, strict=True)):
        part = slice(offset, offset + d)
        noise_a[:, :, part, part] = block.transition
        noise_q[:, :, part, part] = block.process_cov
        p0[:, n + offset : n + offset + d, n + offset : n + offset + d] = block.initial_cov
        h[axis, n + offset : n + offset + d] = block.observation
        r[:, axis, axis] = block.white_variance
        offset += d
    F, Q = system.transitions(num_steps)
    x0 = np.concatenate([system.x0, np.zeros(total_noise)])
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (x0, p0, F, Q, noise_a, noise_q)]
    out = batched_kalman_compiled(
        *arrays,
        np.ascontiguousarray(noise[0].gap_index, dtype=np.int64),
        np.ascontiguousarray(h),
        np.ascontiguousarray(r),
        np.ascontiguousarray(z, dtype=float),
        n,
    )
    if np.any(np.isnan(out[6])):
        raise InputError("params: for some draws the innovation covariance became singular (no white variance left)")
    return BatchedRecursion(*out)


def batched_kalman(system: LinearGaussian, z: np.ndarray, noise: list[BatchedNoise]) -> BatchedRecursion:
    """Kalman recursion on the augmented model of every draw at once (one loop over time).

    ``noise`` holds one BatchedNoise per measurement axis (the same object repeated for a
    shared kernel). NumPy reference for :func:`batched_kalman_fast`.
    """
    num_steps, m = z.shape
    n = system.state_dim
    size = noise[0].initial_cov.shape[0]
    dims = [block.observation.size for block in noise]
    total = n + sum(dims)
    F, Q = system.transitions(num_steps)
    measurement = np.zeros((m, total))
    measurement[:, :n] = system.H
    prior_cov = np.zeros((size, total, total))
    prior_cov[:, :n, :n] = system.P0
    measurement_cov = np.zeros((size, m, m))
    slices = []
    offset = n
    for axis, (block, d) in enumerate(zip(noise, dims, strict=True)):
        block_slice = slice(offset, offset + d)
        slices.append(block_slice)
        measurement[axis, block_slice] = block.observation
        prior_cov[:, block_slice, block_slice] = block.initial_cov
        measurement_cov[:, axis, axis] = block.white_variance
        offset += d
    transition = np.zeros((size, total, total))
    process_cov = np.zeros((size, total, total))
    out = _empty_recursion(size, num_steps, n, m)
    mean = np.broadcast_to(np.concatenate([system.x0, np.zeros(total - n)]), (size, total)).copy()
    cov = prior_cov
    for k in range(num_steps):
        if k > 0:
            transition[:, :n, :n] = F[k - 1]
            process_cov[:, :n, :n] = Q[k - 1]
            for block, block_slice in zip(noise, slices, strict=True):
                gap = block.gap_index[k - 1]
                transition[:, block_slice, block_slice] = block.transition[:, gap]
                process_cov[:, block_slice, block_slice] = block.process_cov[:, gap]
            mean, cov = predict(mean, cov, transition, process_cov)
        out.predicted_mean[:, k], out.predicted_cov[:, k] = mean[:, :n], cov[:, :n, :n]
        out.predicted_z[:, k] = mean @ measurement.T
        step = update(mean, cov, z[k], measurement, measurement_cov)
        mean, cov = step.mean, step.cov
        out.mean[:, k], out.cov[:, k] = mean[:, :n], cov[:, :n, :n]
        out.innovation[:, k], out.innovation_cov[:, k], out.log_pred[:, k] = (
            step.innovation,
            step.innovation_cov,
            step.log_pred,
        )
    return out


def batched_paper(
    system: LinearGaussian, z: np.ndarray, times: np.ndarray, autocov_fn, window: int | None, size: int
) -> BatchedRecursion:
    """The corrected Kurtz & Lin filter for S noise models at once.

    ``autocov_fn(lags)`` returns each draw's noise covariance at lags, shape (S, *lags.shape),
    white part included at lag 0. The window's Var(Z) is refactored every step with a batched
    Cholesky (O(S (N m)^3) per step): simpler than the single-draw sliding update, and
    equal to it (tested).
    """
    num_steps, m = z.shape
    n = system.state_dim
    F, Q = system.transitions(num_steps)
    H = system.H
    out = _empty_recursion(size, num_steps, n, m)
    k_zero = autocov_fn(np.zeros(1))[:, 0]  # (S,)
    mean = np.broadcast_to(system.x0, (size, n)).copy()
    cov = np.broadcast_to(system.P0, (size, n, n)).copy()
    entries: list[tuple[int, int]] = []  # (step, axis) of observed window entries
    residuals: list[np.ndarray] = []  # (S,) each
    predicted_var: dict[int, np.ndarray] = {}  # step -> H P^- H^T, (S, m, m)
    for k in range(num_steps):
        if k > 0:
            mean, cov = predict(mean, cov, F[k - 1], Q[k - 1])
        out.predicted_mean[:, k], out.predicted_cov[:, k] = mean, cov
        predicted_z = mean @ H.T
        hph = H @ cov @ H.T
        conditional = np.broadcast_to(np.eye(m) * k_zero[:, None, None], (size, m, m)).copy()
        zhat = predicted_z.copy()
        if window is not None:
            low = k - window + 1
            keep = [i for i, (step, _) in enumerate(entries) if step >= low]
            entries = [entries[i] for i in keep]
            residuals = [residuals[i] for i in keep]
        if entries:
            steps = np.array([e[0] for e in entries])
            axes = np.array([e[1] for e in entries])
            same_axis = axes[:, None] == axes[None, :]
            var = autocov_fn(np.abs(times[steps][:, None] - times[steps][None, :])) * same_axis
            for step in np.unique(steps):
                rows = np.flatnonzero(steps == step)
                var[:, rows[:, None], rows[None, :]] += predicted_var[step][:, axes[rows][:, None], axes[rows][None, :]]
            cross = autocov_fn(times[k] - times[steps])[:, None, :] * (np.arange(m)[:, None] == axes[None, :])
            chol = np.linalg.cholesky(var)
            solved_cross = np.linalg.solve(chol, np.swapaxes(cross, -1, -2))  # (S, p, m)
            solved_res = np.linalg.solve(chol, np.stack(residuals, axis=-1)[..., None])[..., 0]  # (S, p)
            zhat = zhat + np.einsum("spm,sp->sm", solved_cross, solved_res)
            conditional = conditional - np.swapaxes(solved_cross, -1, -2) @ solved_cross
        out.predicted_z[:, k] = zhat
        step = update(mean, cov, z[k], H, conditional, zhat)
        mean, cov = step.mean, step.cov
        out.mean[:, k], out.cov[:, k] = mean, cov
        out.innovation[:, k], out.innovation_cov[:, k], out.log_pred[:, k] = (
            step.innovation,
            step.innovation_cov,
            step.log_pred,
        )
        if window == 1:
            continue
        predicted_var[k] = hph
        for axis in np.flatnonzero(~np.isnan(z[k])):
            entries.append((k, int(axis)))
            residuals.append(z[k, axis] - predicted_z[:, axis])
    return out
