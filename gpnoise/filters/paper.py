"""Kurtz & Lin's filter (Theorem 1), full history or a window of N steps, in both readings.

The paper conditions the measurement prediction on past measurements:

    zhat_t = H x^-_t + C_t Var(Z_{t-1})^{-1} (Z_{t-1} - E[Z_{t-1}]),
    L_t    = H P^-_t H^T + k(t, t) +/- C_t Var(Z_{t-1})^{-1} C_t^T,
    K_t    = P^-_t H^T L_t^{-1},   x_t = x^-_t + K_t (z_t - zhat_t),   P_t = P^-_t - K_t H P^-_t,

with C_t = Cov(v_t, V_{t-1}) (noise covariances only), E[z_i] = H x^-_i and
Var(Z_{t-1}) = blockdiag(H P^-_i H^T) + K_noise. Both readings take the inverse of
Var(Z_{t-1}), the past window only (the paper's Var(Z_t) is a typo). They differ in L_t:

- ``sign=+1``, method "paper": the '+' the paper prints, the faithful reproduction. Its
  larger L_t is what the paper calls "more conservative error covariances".
- ``sign=-1``, method "paper_conditioned": the '-' that conditioning gives (L_t as a Schur
  complement).

Either way Var(Z_{t-1}) ignores the cross-covariances of past prediction errors and J_t =
P^-_t H^T ignores the correlation of the state error with the noise: that is where the
approximation lives, so neither reading is exact, not even with the full history. With the
true joint moments and '-', the theorem's form is dense conditioning. N = 1 is the white
Kalman filter in both.

One implementation serves a single kernel and S posterior draws at once (a single run is S = 1).

Cost: the window's Cholesky factor slides. Appending the newest measurements reuses the
solve already done for zhat (O(p^2) with p = (N - 1) m entries); dropping the oldest is a
rank-q Cholesky update of the trailing block, so a step costs O(N^2 m^3) rather than the
O((N m)^3) of refactoring. The paper's claim of O(N) via Woodbury does not hold.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numba import njit

from gpnoise.errors import InputError
from gpnoise.filters.kalman import Moments
from gpnoise.filters.result import FIELDS, FilterResult
from gpnoise.filters.steps import predict, update
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, per_step

__all__ = ["Autocov", "cholesky_update", "paper_batch", "paper_filter", "paper_filters"]

#: autocov(lags (L,), axis) -> (S, L): each draw's noise covariance on one axis, white part at lag 0.
Autocov = Callable[[np.ndarray, int], np.ndarray]


@njit(cache=True, nogil=True)
def cholesky_update(chol: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of chol chol^T + columns columns^T, by rank-1 updates.

    Each column is folded in with Givens-like rotations (Golub & Van Loan, sec. 6.5.4).
    chol : (p, p) lower triangular; columns : (p, q). Returns a new (p, p) factor.
    """
    factor = chol.copy()
    work = columns.copy()
    p = factor.shape[0]
    for c in range(work.shape[1]):
        x = work[:, c]
        for k in range(p):
            diag = factor[k, k]
            radius = np.sqrt(diag * diag + x[k] * x[k])
            cos, sin = radius / diag, x[k] / diag
            factor[k, k] = radius
            factor[k + 1 :, k] = (factor[k + 1 :, k] + sin * x[k + 1 :]) / cos
            x[k + 1 :] = cos * x[k + 1 :] - sin * factor[k + 1 :, k]
    return factor


@njit(cache=True, nogil=True)
def _update_batch(chol, columns):
    out = np.empty_like(chol)
    for s in range(chol.shape[0]):
        out[s] = cholesky_update(chol[s], columns[s])
    return out


@njit(cache=True, nogil=True)
def _forward_batch(chol, rhs):
    """Solve chol[s] y = rhs[s] for lower-triangular factors; shapes (S, p, p), (S, p, r)."""
    out = rhs.copy()
    for s in range(chol.shape[0]):
        for c in range(rhs.shape[2]):
            for i in range(chol.shape[1]):
                acc = out[s, i, c]
                for k in range(i):
                    acc -= chol[s, i, k] * out[s, k, c]
                out[s, i, c] = acc / chol[s, i, i]
    return out


def paper_filter(
    system: LinearGaussian | ContinuousLinear,
    z: np.ndarray,
    times: np.ndarray,
    kernels: list[Kernel],
    window: int | None,
    sign: int = 1,
    p_max: np.ndarray | None = None,
) -> FilterResult:
    """The Theorem-1 filter for one kernel per axis; see :func:`paper_batch`."""
    return paper_filters(system, np.asarray(z)[None], times, kernels, window, sign, p_max)[0]


def paper_filters(
    system: LinearGaussian | ContinuousLinear,
    zs: np.ndarray,
    times: np.ndarray,
    kernels: list[Kernel],
    window: int | None,
    sign: int = 1,
    p_max: np.ndarray | None = None,
) -> list[FilterResult]:
    """The Theorem-1 filter on S measurement series zs (S, T, m) with one missing pattern, under one
    kernel per axis: one result per series, from one recursion over all of them (:func:`paper_batch`)."""
    zs = np.asarray(zs, dtype=float)
    moments = paper_batch(system, zs, times, lambda lags, axis: kernels[axis](lags)[None], window, zs.shape[0], sign,
                          p_max)  # fmt: skip
    method = "paper" if sign > 0 else "paper_conditioned"
    return [replace(moments.result.member(s), method=method) for s in range(zs.shape[0])]


def paper_batch(
    system: LinearGaussian | ContinuousLinear,
    z: np.ndarray,
    times: np.ndarray,
    autocov: Autocov,
    window: int | None,
    size: int,
    sign: int = 1,
    p_max: np.ndarray | None = None,
) -> Moments:
    """The Theorem-1 filter over z (T, m) for S noise models, window N (None: all), L_t's sign;
    or over S series z (S, T, m), member s filtering z[s] under noise model s (one missing pattern).

    The window is counted in time steps: at step t it holds the observed entries of the
    N - 1 previous steps (a missing entry leaves its slot empty). With ``p_max`` (n,) and no window, the
    paper's covariance rule: the full history until every member's filtered variances P_t[i, i] are below
    p_max[i] at a step k, then a window of N = k + 1 (the history reached) slides. The result's ``window``
    is the N used (None: the full history).
    """
    num_steps, m = z.shape[-2:]
    missing = np.isnan(z) if z.ndim == 2 else np.isnan(z[0])
    if z.ndim == 3 and (z.shape[0] != size or not np.array_equal(np.isnan(z), np.broadcast_to(missing, z.shape))):
        raise InputError(f"z: expected {size} series with one missing pattern, got shape {z.shape} and other patterns")
    n = system.state_dim
    F, Q = per_step(system, times)
    H = system.H
    k_zero = np.stack([autocov(np.zeros(1), axis)[:, 0] for axis in range(m)], axis=1)  # (S, m)
    shapes = ((n,), (n, n), (n,), (n, n), (m,), (m, m), ())
    out = {name: np.empty((size, num_steps, *shape)) for name, shape in zip(FIELDS, shapes, strict=True)}
    out_z = np.empty((size, num_steps, m))
    entry_step = np.zeros(0, dtype=int)  # time index of each window entry, oldest first
    entry_axis = np.zeros(0, dtype=int)
    residuals = np.zeros((size, 0))  # z_i - (H x^-_i) per entry and draw
    chol = np.zeros((size, 0, 0))  # lower Cholesky factors of Var(Z_window)
    entries_per_step: deque[int] = deque()
    mean = np.broadcast_to(system.x0, (size, n)).copy()
    cov = np.broadcast_to(system.P0, (size, n, n)).copy()
    for k in range(num_steps):
        if k > 0:
            mean, cov = predict(mean, cov, F[k - 1], Q[k - 1])
        out["predicted_mean"][:, k], out["predicted_cov"][:, k] = mean, cov
        predicted_z = mean @ H.T
        cross_t = np.zeros((size, entry_step.size, m))  # C_t^T: noise covariance of window entries with v_t
        for axis in range(m):
            rows = np.flatnonzero(entry_axis == axis)
            if rows.size:
                cross_t[:, rows, axis] = autocov(times[k] - times[entry_step[rows]], axis)
        solved_cross = _forward_batch(chol, cross_t)  # L^{-1} C^T, (S, p, m)
        solved_residual = _forward_batch(chol, residuals[..., None])[..., 0]  # L^{-1} r, (S, p)
        explained = np.swapaxes(solved_cross, -1, -2) @ solved_cross  # C Var(Z)^{-1} C^T, (S, m, m)
        noise_part = k_zero[:, :, None] * np.eye(m) + sign * explained  # L_t - H P^- H^T
        zhat = predicted_z + np.einsum("spm,sp->sm", solved_cross, solved_residual)
        hph = H @ cov @ H.T
        z_k = z[k] if z.ndim == 2 else z[:, k]  # (m,) shared or (S, m)
        step = update(mean, cov, z_k, H, noise_part, zhat)
        mean, cov = step.mean, step.cov
        out["mean"][:, k], out["cov"][:, k], out_z[:, k] = mean, cov, zhat
        out["innovation"][:, k], out["innovation_cov"][:, k], out["log_pred"][:, k] = (
            step.innovation,
            step.innovation_cov,
            step.log_pred,
        )
        if p_max is not None and window is None and np.all(np.diagonal(cov, axis1=1, axis2=2) < p_max):
            window = k + 1  # the history so far, steps 0..k: from here on the oldest step leaves as one enters
        if window == 1:
            continue
        observed = np.flatnonzero(~missing[k])
        if observed.size:
            # New entries: cross-covariance with the window is C_t^T, so the factor's new rows
            # are the solve above and its new diagonal block the Schur complement of Var(Z):
            # H P^- H^T + k(t, t) - C Var^{-1} C^T (whatever sign L_t was given).
            schur = hph + k_zero[:, :, None] * np.eye(m) - explained
            try:
                new_block = np.linalg.cholesky(schur[:, observed[:, None], observed[None, :]])
            except np.linalg.LinAlgError:
                raise InputError(
                    f"noise: the paper filter's window covariance lost positive definiteness at step {k}"
                ) from None
            p = entry_step.size
            grown = np.zeros((size, p + observed.size, p + observed.size))
            grown[:, :p, :p] = chol
            grown[:, p:, :p] = np.swapaxes(solved_cross[:, :, observed], -1, -2)
            grown[:, p:, p:] = new_block
            chol = grown
            entry_step = np.concatenate([entry_step, np.full(observed.size, k)])
            entry_axis = np.concatenate([entry_axis, observed])
            residuals = np.concatenate([residuals, z_k[..., observed] - predicted_z[:, observed]], axis=1)
        entries_per_step.append(observed.size)
        if window is not None and len(entries_per_step) > window - 1:
            q = entries_per_step.popleft()
            if q:
                chol = _update_batch(np.ascontiguousarray(chol[:, q:, q:]), np.ascontiguousarray(chol[:, q:, :q]))
                entry_step, entry_axis, residuals = entry_step[q:], entry_axis[q:], residuals[:, q:]
    return Moments(FilterResult("paper", **out, window=window), out_z, np.zeros((size, 0)),
                   np.zeros(size, dtype=np.int64), np.zeros((size, 0)), np.zeros((size, 0, 0)))  # fmt: skip
