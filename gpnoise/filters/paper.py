"""Kurtz & Lin's filter (Theorem 1), full history or a window of N steps, corrected.

The paper conditions the measurement prediction on past measurements:

    zhat_t = H x^-_t + C_t Var(Z_{t-1})^{-1} (Z_{t-1} - E[Z_{t-1}]),
    L_t    = H P^-_t H^T + k(t, t) - C_t Var(Z_{t-1})^{-1} C_t^T,
    K_t    = P^-_t H^T L_t^{-1},   x_t = x^-_t + K_t (z_t - zhat_t),   P_t = P^-_t - K_t H P^-_t,

with C_t = Cov(v_t, V_{t-1}) (noise covariances only), E[z_i] = H x^-_i and
Var(Z_{t-1}) = blockdiag(H P^-_i H^T) + K_noise. Corrections to the paper as printed
(see MATH.md): the inverse is of Var(Z_{t-1}) (past window only), and L_t is a Schur
complement (the paper prints '+'). Var(Z_{t-1}) ignores the cross-covariances of past
prediction errors: that is where the approximation lives, so this filter is *not*
exact, not even with the full history. N = 1 is the white Kalman filter.

Cost: the window's Cholesky factor slides. Appending the newest measurements reuses the
solve already done for zhat (O(p^2)); dropping the oldest is a rank-q Cholesky update
of the trailing block (O(p^2) each), so a step costs O(N^2 m^2) rather than the
O((N m)^3) of refactoring. The paper's claim of O(N) via Woodbury does not hold.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import scipy.linalg
from numba import njit

from gpnoise.filters.result import FilterResult
from gpnoise.filters.steps import predict, update
from gpnoise.kernels import Kernel
from gpnoise.system import LinearGaussian


def cholesky_update_python(chol: np.ndarray, columns: np.ndarray) -> np.ndarray:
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


# The compiled twin; the Python version stays as the test oracle.
cholesky_update = njit(cache=True)(cholesky_update_python)


def _lower_solve(chol: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    return scipy.linalg.solve_triangular(chol, rhs, lower=True, check_finite=False)


def paper_filter(
    system: LinearGaussian,
    z: np.ndarray,
    times: np.ndarray,
    kernels: list[Kernel],
    window: int | None,
) -> FilterResult:
    """The corrected Theorem-1 filter over z (T, m) with a window of N steps (None: all).

    The window is counted in time steps: at step t it holds the observed entries of the
    N - 1 previous steps (a missing entry leaves its slot empty).
    """
    num_steps, m = z.shape
    n = system.state_dim
    F, Q = system.transitions(num_steps)
    H = system.H
    white_variance = np.diag([kernel.variance_at_zero for kernel in kernels])
    out = {key: np.empty(shape) for key, shape in _shapes(num_steps, n, m).items()}

    entry_step = np.zeros(0, dtype=int)  # time index of each window entry, oldest first
    entry_axis = np.zeros(0, dtype=int)
    residuals = np.zeros(0)  # z_i - (H x^-_i) per entry
    chol = np.zeros((0, 0))  # lower Cholesky factor of Var(Z_window)
    entries_per_step: deque[int] = deque()
    mean, cov = system.x0, system.P0
    for k in range(num_steps):
        if k > 0:
            mean, cov = predict(mean, cov, F[k - 1], Q[k - 1])
        out["predicted_mean"][k], out["predicted_cov"][k] = mean, cov
        predicted_z = H @ mean
        cross_t = np.zeros((entry_step.size, m))  # C_t^T: noise covariance of window entries with v_t
        for axis, kernel in enumerate(kernels):
            rows = np.flatnonzero(entry_axis == axis)
            cross_t[rows, axis] = kernel(times[k] - times[entry_step[rows]])
        solved_cross = _lower_solve(chol, cross_t)  # L^{-1} C^T, (p, m)
        solved_residual = _lower_solve(chol, residuals)  # L^{-1} r, (p,)
        conditional_noise = white_variance - solved_cross.T @ solved_cross
        step = update(mean, cov, z[k], H, conditional_noise, predicted_z + solved_cross.T @ solved_residual)
        mean, cov = step.mean, step.cov
        out["mean"][k], out["cov"][k] = mean, cov
        out["innovation"][k], out["innovation_cov"][k], out["log_pred"][k] = (
            step.innovation,
            step.innovation_cov,
            step.log_pred,
        )
        if window == 1:
            continue
        observed = np.flatnonzero(~np.isnan(z[k]))
        if observed.size:
            # New entries: cross-covariance with the window is C_t^T, so the factor's new rows
            # are the solve above and its new diagonal block the innovation covariance.
            new_block = np.linalg.cholesky(step.innovation_cov[np.ix_(observed, observed)])
            p = entry_step.size
            grown = np.zeros((p + observed.size, p + observed.size))
            grown[:p, :p] = chol
            grown[p:, :p] = solved_cross[:, observed].T
            grown[p:, p:] = new_block
            chol = grown
            entry_step = np.concatenate([entry_step, np.full(observed.size, k)])
            entry_axis = np.concatenate([entry_axis, observed])
            residuals = np.concatenate([residuals, z[k, observed] - predicted_z[observed]])
        entries_per_step.append(observed.size)
        if window is not None and len(entries_per_step) > window - 1:
            q = entries_per_step.popleft()
            if q:
                chol = cholesky_update(np.ascontiguousarray(chol[q:, q:]), np.ascontiguousarray(chol[q:, :q]))
                entry_step, entry_axis, residuals = entry_step[q:], entry_axis[q:], residuals[q:]
    return FilterResult(method="paper", **out)


def _shapes(num_steps: int, n: int, m: int) -> dict[str, tuple[int, ...]]:
    return {
        "mean": (num_steps, n),
        "cov": (num_steps, n, n),
        "predicted_mean": (num_steps, n),
        "predicted_cov": (num_steps, n, n),
        "innovation": (num_steps, m),
        "innovation_cov": (num_steps, m, m),
        "log_pred": (num_steps,),
    }
