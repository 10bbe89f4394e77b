"""The compiled small-matrix pieces of the one Kalman core (:mod:`gpnoise.filters.recursion`): a Cholesky solve,
a factor of a positive semi-definite matrix, the Householder triangularisation and the square-root form's update.
Every array is indexed in place, so that the core's loops make no temporaries.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "chol_solve",
    "cholesky_into",
    "lower_triangularise",
    "psd_factor",
    "scalar_root_update",
    "square_root_update",
    "unfactor",
]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def cholesky_into(a, idx, count, scale, out):
    """out[:count, :count] (its lower triangle) <- the lower Cholesky factor of scale * a[idx, idx] over the
    first ``count`` indices of idx (a's lower triangle read). False, out unfinished, where that is not positive
    definite. The core's innovation covariance, the UKF's sigma points and its update share it; inlined, so
    that the core's fixed-size versions keep their factors in registers."""
    for j in range(count):
        total = scale * a[idx[j], idx[j]]
        for q in range(j):
            total -= out[j, q] * out[j, q]
        if not total > 0.0:
            return False
        pivot = math.sqrt(total)
        out[j, j] = pivot
        for i in range(j + 1, count):
            acc = scale * a[idx[i], idx[j]]
            for q in range(j):
                acc -= out[i, q] * out[j, q]
            out[i, j] = acc / pivot
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def chol_solve(chol, count, x, row):
    """x[row, :count] <- S^{-1} x[row, :count] for S = chol chol^T (forward, then backward)."""
    for i in range(count):
        acc = x[row, i]
        for q in range(i):
            acc -= chol[i, q] * x[row, q]
        x[row, i] = acc / chol[i, i]
    for i in range(count - 1, -1, -1):
        acc = x[row, i]
        for q in range(i + 1, count):
            acc -= chol[q, i] * x[row, q]
        x[row, i] = acc / chol[i, i]


@njit(cache=True, nogil=True, error_model="numpy")
def psd_factor(a, size, out):
    """out[:size, :size] <- a lower-triangular L with L L^T = a[:size, :size] for a symmetric positive
    semi-definite a: Cholesky, a pivot at or below rounding (a direction a does not vary in) leaving its column
    zero. Returns False when a pivot is clearly negative or a dropped column is not (a is then not PSD)."""
    scale = 0.0
    for i in range(size):
        scale = max(scale, abs(a[i, i]))
    tol = 1e-13 * scale
    for j in range(size):
        for i in range(size):
            out[i, j] = 0.0
    for j in range(size):
        total = a[j, j]
        for q in range(j):
            total -= out[j, q] * out[j, q]
        if total > tol:
            root = math.sqrt(total)
            out[j, j] = root
            for i in range(j + 1, size):
                acc = a[i, j]
                for q in range(j):
                    acc -= out[i, q] * out[j, q]
                out[i, j] = acc / root
        else:
            if total < -1e-9 * scale:
                return False
            for i in range(j + 1, size):  # the column of a direction with no variance: what is left must be ~0
                acc = a[i, j]
                for q in range(j):
                    acc -= out[i, q] * out[j, q]
                if abs(acc) > 1e-7 * scale:
                    return False
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def lower_triangularise(w, rows, cols, support):
    """w[:rows, :cols] <- w Theta, lower-triangular, for an orthogonal Theta (Householder reflections from the
    right, row by row): the square-root filter's array step, W W^T unchanged. Diagonal entries end >= 0. Each
    reflection touches only the columns where its row is non-zero (the arrays' blocks are mostly zeros: a
    block-diagonal transition, triangular factors). ``support`` (cols int64) is the caller's scratch, so that
    no step allocates."""
    for i in range(min(rows, cols)):
        width = 0
        norm = 0.0
        for j in range(i, cols):
            if w[i, j] != 0.0:
                support[width] = j
                width += 1
                norm += w[i, j] * w[i, j]
        if width == 0:
            continue
        norm = math.sqrt(norm)
        if width == 1 and support[0] == i:  # already triangular in this row
            alpha = w[i, i]
        else:
            if w[i, i] == 0.0:  # the reflector needs column i in its support
                for q in range(width, 0, -1):
                    support[q] = support[q - 1]
                support[0] = i
                width += 1
            alpha = -norm if w[i, i] > 0.0 else norm
            w[i, i] -= alpha  # the reflector u = w[i, i:] - alpha e_1, applied to every later row
            beta = 0.0
            for q in range(width):
                beta += w[i, support[q]] * w[i, support[q]]
            for r in range(i + 1, rows):
                dot = 0.0
                for q in range(width):
                    dot += w[r, support[q]] * w[i, support[q]]
                if dot != 0.0:
                    factor = 2.0 * dot / beta
                    for q in range(width):
                        w[r, support[q]] -= factor * w[i, support[q]]
            w[i, i] = alpha
            for q in range(width):
                if support[q] != i:
                    w[i, support[q]] = 0.0
        if alpha < 0.0:  # a column's sign is free (Theta stays orthogonal): keep the diagonal positive
            for r in range(i, rows):
                w[r, i] = -w[r, i]


@njit(cache=True, nogil=True, error_model="numpy")
def square_root_update(pre, factor, g_arr, r, idx, count, r_oo, r_fac, chol, gain, support):
    """The square-root update on the ``count`` observed axes idx: the array [[R_oo^(1/2), G_o], [0, S]] (G = H S,
    S = ``factor``) lower-triangularised into [[X, 0], [Y, S^+]], so that X X^T = S_oo (X into chol), the gain
    K = Y X^-1 (into gain) and S^+ (left in pre's lower-right block). False when R_oo is not PSD or X singular."""
    size = factor.shape[0]
    rows = count + size
    for i in range(count):
        for j in range(count):
            r_oo[i, j] = r[idx[i], idx[j]]
    if not psd_factor(r_oo, count, r_fac):
        return False
    for i in range(rows):
        for j in range(rows):
            pre[i, j] = 0.0
    for i in range(count):
        for j in range(i + 1):
            pre[i, j] = r_fac[i, j]
        for j in range(size):
            pre[i, count + j] = g_arr[idx[i], j]
    for i in range(size):
        for j in range(i + 1):
            pre[count + i, count + j] = factor[i, j]
    lower_triangularise(pre, np.int64(rows), np.int64(rows), support)
    for i in range(count):
        if not pre[i, i] > 0.0:
            return False
        for j in range(count):
            chol[i, j] = pre[i, j] if j <= i else 0.0
    for row in range(size):  # K X = Y, X lower-triangular: back substitution along each row
        for i in range(count - 1, -1, -1):
            acc = pre[count + row, i]
            for q in range(i + 1, count):
                acc -= gain[row, q] * chol[q, i]
            gain[row, i] = acc / chol[i, i]
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def unfactor(factor, out):
    """out <- factor factor^T for a lower-triangular factor (N, N): the covariance of the square-root form."""
    size = factor.shape[0]
    for i in range(size):
        for j in range(i + 1):
            acc = 0.0
            for q in range(j + 1):
                acc += factor[i, q] * factor[j, q]
            out[i, j] = acc
            out[j, i] = acc


@njit(cache=True, nogil=True, error_model="numpy")
def scalar_root_update(factor, g_arr, axis, r, acc, chol, gain):
    """The square-root update on one observed axis, in place and in O(N^2) (Carlson's triangular form, its indices
    reversed for a lower factor): with P = S S^T (S = ``factor``), f = S^T h^T (g_arr[axis], (N,)) and
    s = r[axis, axis] + f^T f, S <- S M for the lower-triangular M with M M^T = I - f f^T / s, chol[0, 0] <-
    s^(1/2) and gain[:, 0] <- S f / s (``acc`` (N,) is scratch). No square root of a difference is taken, so a
    variance of 0 (no white part) is exact: a column whose later f are all zero is zeroed. False, with S
    unchanged, when the variance is negative or s is not positive."""
    size = factor.shape[0]
    variance = r[axis, axis]
    total = variance
    for k in range(size - 1, -1, -1):  # s, summed in the order of the update below
        total += g_arr[axis, k] * g_arr[axis, k]
    if not (variance >= 0.0 and total > 0.0):
        return False
    for i in range(size):
        acc[i] = 0.0  # the sum over j > k, j <= i of S_ij f_j: the old S's, as column k is replaced
    later = variance  # variance + the sum of f_j^2 over j > k
    for k in range(size - 1, -1, -1):
        fk = g_arr[axis, k]
        alpha = later + fk * fk
        if alpha == 0.0:  # nothing observed through columns k.. yet: column k stays
            continue
        if later == 0.0:  # the first direction seen without white noise: it is known exactly after the update
            for i in range(k, size):
                acc[i] += factor[i, k] * fk
                factor[i, k] = 0.0
        else:
            diag = math.sqrt(later / alpha)
            scale = fk / (math.sqrt(alpha) * math.sqrt(later))
            for i in range(k, size):
                old = factor[i, k]
                factor[i, k] = old * diag - scale * acc[i]
                acc[i] += old * fk
        later = alpha
    chol[0, 0] = math.sqrt(later)
    for i in range(size):
        gain[i, 0] = acc[i] / later
    return True
