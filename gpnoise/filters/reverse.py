"""The core's reverse mode: the likelihood's gradient by one backward sweep over the stored forward moments
(the adjoints of every A, Q, R and the prior), and the sparsity profile of the transitions that both sweeps skip
zeros by.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gpnoise.filters.factors import chol_solve

__all__ = [
    "ADJOINT_BUDGET",
    "ADJOINT_MIN_PARAMS",
    "ADJOINT_SMALL_STATE",
    "ADJOINT_SMALL_STATE_PARAMS",
    "adjoint",
    "reverse_mode",
    "row_profile",
]


#: The likelihood's gradient by reverse mode (:func:`adjoint`) for one series with at least
#: ADJOINT_MIN_PARAMS parameters (ADJOINT_SMALL_STATE_PARAMS on a state of at most ADJOINT_SMALL_STATE, where
#: a forward sensitivity is cheap), while its stored moments (2 T N^2 numbers) stay within ADJOINT_BUDGET
#: numbers a copy; otherwise by forward sensitivities in the forward recursion, whose cost grows with P.
ADJOINT_MIN_PARAMS, ADJOINT_SMALL_STATE, ADJOINT_SMALL_STATE_PARAMS, ADJOINT_BUDGET = 3, 4, 6, 1 << 23


@njit(cache=True, nogil=True, error_model="numpy")
def adjoint(mean0, cov0, trans, gap, h, z, dmean0, dcov0, dtrans, dproc, dr, varies, lo, hi, f_mean, f_cov,
             p_cov, innov, icov, grad):  # fmt: skip
    """Reverse mode of the forward recursion for one series: grad (P,) += d log p(z) / d theta, from the moments
    a forward run without sensitivities stored (keep = N), in one backward sweep whatever P.

    The forward sensitivities cost O(P) covariance recursions; this costs about two, then a contraction
    with the model's derivatives per distinct gap (the matrix adjoints as in Giles 2008, "An extended
    collection of matrix derivative results for forward and reverse mode algorithmic differentiation"),
    derived here step by step and tested against the forward sensitivities. Per step, with C = P- H_o^T, K = C S^-1,
    w = S^-1 r and the adjoints mb, Pb of the filtered mean and covariance (zero after the last step):

        v = K^T mb,   Sb = -S^-1 / 2 - v w^T + K^T Pb K + w w^T / 2,   Cb = mb w^T - 2 Pb K,
        mb- = mb + H_o^T (w - v),   Pb- = sym(Pb + Cb H_o + H_o^T Sb H_o),   Rb_oo += Sb,

    and through the prediction x- = A x, P- = A P A^T + Q: Ab += mb- x^T + 2 Pb- A P, Qb += Pb-,
    mb = A^T mb-, Pb = A^T Pb- A. The Joseph update's derivative equals the standard form's at the
    optimal gain, which these equations differentiate. mean0 (N,), cov0 (N, N): the state before step 0's
    transition (the core's inputs); dmean0 (P, N), dcov0 (P, N, N) their derivatives; f_mean, f_cov
    (T, N[, N]) the filtered and p_cov (T, N, N) the predicted moments, innov (T, m), icov (T, m, m) the
    forward run's innovations and their covariances; z (1, T, m) gives the missing pattern.
    """
    num_steps, m = z.shape[1], z.shape[2]
    size = cov0.shape[0]
    num = grad.shape[0]
    bar_a, bar_q = np.zeros((trans.shape[0], size, size)), np.zeros((trans.shape[0], size, size))
    bar_r = np.zeros((m, m))
    bar_m, bar_p = np.zeros(size), np.zeros((size, size))
    new_m, scratch, pred_bar = np.zeros(size), np.zeros((size, size)), np.zeros((size, size))
    idx = np.zeros(m, dtype=np.int64)
    chol, s_inv, s_bar = np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m))
    cross, gain, g_bar, c_bar = np.zeros((size, m)), np.zeros((size, m)), np.zeros((size, m)), np.zeros((size, m))
    w, v, s_h = np.zeros(m), np.zeros(m), np.zeros((m, size))
    for k in range(num_steps - 1, -1, -1):
        count = 0
        for c in range(m):
            if not math.isnan(z[0, k, c]):
                idx[count] = c
                count += 1
        if count > 0:
            for j in range(count):  # the forward run's S_oo, factorised again
                total = icov[k, idx[j], idx[j]]
                for q in range(j):
                    total -= chol[j, q] * chol[j, q]
                chol[j, j] = math.sqrt(total)
                for i in range(j + 1, count):
                    acc = icov[k, idx[i], idx[j]]
                    for q in range(j):
                        acc -= chol[i, q] * chol[j, q]
                    chol[i, j] = acc / chol[j, j]
            for col in range(count):
                for i in range(count):
                    s_inv[col, i] = 1.0 if i == col else 0.0
                chol_solve(chol, np.int64(count), s_inv, col)
            for i in range(size):  # C = P- H_o^T
                for a in range(count):
                    total = 0.0
                    for j in range(size):
                        total += p_cov[k, i, j] * h[idx[a], j]
                    cross[i, a] = total
            for i in range(size):  # K = C S^-1
                for a in range(count):
                    total = 0.0
                    for b in range(count):
                        total += cross[i, b] * s_inv[b, a]
                    gain[i, a] = total
            for a in range(count):
                total = 0.0
                for b in range(count):
                    total += s_inv[a, b] * innov[k, idx[b]]
                w[a] = total
                total = 0.0
                for i in range(size):
                    total += gain[i, a] * bar_m[i]
                v[a] = total
            for i in range(size):  # Pb K, and Cb = mb w^T - 2 Pb K
                for a in range(count):
                    total = 0.0
                    for j in range(size):
                        total += bar_p[i, j] * gain[j, a]
                    g_bar[i, a] = total
                    c_bar[i, a] = bar_m[i] * w[a] - 2.0 * total
            for a in range(count):
                for b in range(count):
                    total = -0.5 * s_inv[a, b] - v[a] * w[b] + 0.5 * w[a] * w[b]
                    for i in range(size):
                        total += gain[i, a] * g_bar[i, b]
                    s_bar[a, b] = total
                    bar_r[idx[a], idx[b]] += total
            for j in range(size):
                total = 0.0
                for a in range(count):
                    total += h[idx[a], j] * (w[a] - v[a])
                bar_m[j] += total
            for a in range(count):  # Sb H_o
                for j in range(size):
                    total = 0.0
                    for b in range(count):
                        total += s_bar[a, b] * h[idx[b], j]
                    s_h[a, j] = total
            for i in range(size):
                for j in range(size):
                    total = bar_p[i, j]
                    for a in range(count):
                        total += c_bar[i, a] * h[idx[a], j] + h[idx[a], i] * s_h[a, j]
                    scratch[i, j] = total
            for i in range(size):
                for j in range(i + 1):
                    mid = 0.5 * (scratch[i, j] + scratch[j, i])
                    bar_p[i, j] = mid
                    bar_p[j, i] = mid
        u = gap[k]
        if u < 0:  # no transition into step k: the moments pass through
            continue
        for i in range(size):
            for j in range(size):
                bar_q[u, i, j] += bar_p[i, j]
                scratch[i, j] = 0.0
        for q in range(size):  # X = Pb- A over A's non-zero columns
            for j in range(lo[q], hi[q]):
                a_qj = trans[u, q, j]
                for i in range(size):
                    scratch[i, j] += bar_p[i, q] * a_qj
        for i in range(size):  # Ab += mb- x^T + 2 X P, on row i's profile (where dA can be non-zero)
            for j in range(lo[i], hi[i]):
                total = 0.0
                for q in range(size):
                    prev = f_cov[k - 1, q, j] if k > 0 else cov0[q, j]
                    total += scratch[i, q] * prev
                prev_m = f_mean[k - 1, j] if k > 0 else mean0[j]
                bar_a[u, i, j] += bar_m[i] * prev_m + 2.0 * total
        for j in range(size):
            new_m[j] = 0.0
            for l2 in range(size):
                pred_bar[j, l2] = 0.0
        for i in range(size):  # mb = A^T mb-, Pb = A^T X
            for j in range(lo[i], hi[i]):
                a_ij = trans[u, i, j]
                new_m[j] += a_ij * bar_m[i]
                for l2 in range(size):
                    pred_bar[j, l2] += a_ij * scratch[i, l2]
        for i in range(size):
            bar_m[i] = new_m[i]
            for j in range(i + 1):
                mid = 0.5 * (pred_bar[i, j] + pred_bar[j, i])
                bar_p[i, j] = mid
                bar_p[j, i] = mid
    for g in range(num):
        total = 0.0
        for i in range(size):
            total += bar_m[i] * dmean0[g, i]
            for j in range(size):
                total += bar_p[i, j] * dcov0[g, i, j]
        for a in range(m):
            for b in range(m):
                total += bar_r[a, b] * dr[g, a, b]
        for u in range(trans.shape[0]):
            for i in range(size):
                for j in range(size):
                    total += bar_q[u, i, j] * dproc[g, u, i, j]
                if varies[g]:
                    for j in range(lo[i], hi[i]):
                        total += bar_a[u, i, j] * dtrans[g, u, i, j]
        grad[g] += total


def row_profile(trans: np.ndarray, dtrans: np.ndarray | None = None, varies: np.ndarray | None = None):
    """(lo, hi) (N,) int64: the columns lo[i]:hi[i] hold every non-zero of row i of the transitions
    (..., N, N) and of their derivatives (..., P, U, N, N), over all models, classes and parameters;
    with ``varies`` (P,) only the derivatives the core reads (those of parameters that move A).

    An all-zero row gets the empty range 0:0. For a block-diagonal transition row i's range is its
    block, so the core's prediction skips the zero blocks without a test per entry.
    """
    n = trans.shape[-1]
    lo, hi = np.full(n, n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    if n == 0:  # white noise has no state (and reshape(-1, 0, 0) cannot infer -1)
        return lo, hi
    mats = np.ascontiguousarray(trans, dtype=float).reshape(-1, n, n)
    if dtrans is None or not dtrans.size:
        slots, reads = np.zeros((0, 0, 0, n, n)), np.zeros(0, dtype=np.bool_)
    else:
        # (models, P, classes, N, N); without ``varies`` every slot is read
        slots = np.ascontiguousarray(dtrans, dtype=float).reshape(-1, *dtrans.shape[-4:])
        reads = np.ones(slots.shape[1], np.bool_) if varies is None else np.ascontiguousarray(varies, np.bool_)
    _profile(mats, slots, reads, lo, hi)  # one compiled call: the fitting path asks on every gradient
    return lo, hi


@njit(cache=True, nogil=True, error_model="numpy")
def _profile(mats, slots, reads, lo, hi):
    """:func:`row_profile`'s ranges of mats (K, N, N) and of slots (M, P, U, N, N) where reads (P,)."""
    _widen_profile(mats, lo, hi)
    for k in range(slots.shape[0]):
        for g in range(slots.shape[1]):
            if reads[g]:
                _widen_profile(slots[k, g], lo, hi)
    n = lo.shape[0]
    for i in range(n):
        if lo[i] == n:  # an all-zero row
            lo[i] = hi[i] = 0


@njit(cache=True, nogil=True, error_model="numpy")
def _widen_profile(mats, lo, hi):
    """Widen lo[i]:hi[i] (start lo = N, hi = 0) to every non-zero of row i of mats (K, N, N).

    Only the columns outside the current range are read, and a row stops once it spans all N: a
    dense model costs O(N^2), not a pass over K matrices (the fitting path calls this per gradient)."""
    count, n = mats.shape[0], mats.shape[1]
    for i in range(n):
        for k in range(count):
            if lo[i] == 0 and hi[i] == n:
                break
            for j in range(lo[i]):
                if mats[k, i, j] != 0.0:
                    lo[i] = j
                    break
            for j in range(n - 1, hi[i] - 1, -1):
                if mats[k, i, j] != 0.0:
                    hi[i] = j + 1
                    break


def reverse_mode(rhs: int, num: int, gap: np.ndarray, size: int) -> bool:
    """Whether :func:`kalman_loglik` takes the gradient by reverse mode: one series (R series share the
    forward sensitivities' covariance side, not the adjoints'), at least ADJOINT_MIN_PARAMS parameters
    (ADJOINT_SMALL_STATE_PARAMS on a state of at most ADJOINT_SMALL_STATE), stored moments within
    ADJOINT_BUDGET, and gaps that mostly change from step to step: on runs of equal gaps the forward run's
    steady state leaves the forward sensitivities only the means to carry, which a backward sweep (its
    adjoints depend on the data) cannot do (benchmarks/gradient_modes.py: 4-5 times slower on a regular grid,
    1.8-2.2 times faster on fr1_xyz's irregular times with 10-11 parameters; with 3-5 parameters on 2-4 states,
    a SHO or a motion model beside the noise, from 9% faster to 30% slower, and 1.2-1.3 times faster from 5
    states)."""
    steps = gap.shape[0]
    least = ADJOINT_SMALL_STATE_PARAMS if size <= ADJOINT_SMALL_STATE else ADJOINT_MIN_PARAMS
    if rhs != 1 or num < least or steps * size * size > ADJOINT_BUDGET:
        return False
    return 2 * int(np.count_nonzero(gap[1:] == gap[:-1])) < steps
