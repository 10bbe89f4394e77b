"""The Kalman recursion compiled with numba: the fast path behind "kalman", "augmented", "ar".

Same mathematics as :func:`gpnoise.filters.steps.predict` and
:func:`gpnoise.filters.steps.update` (Joseph form, missing axes skipped), written with
explicit loops so that small matrices cost no NumPy call overhead. Tested against the
NumPy steps and against the dense exact reference.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gpnoise._constants import LOG_2PI


@njit(cache=True)
def _matmul(a, b):
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            aik = a[i, k]
            if aik != 0.0:
                for j in range(b.shape[1]):
                    out[i, j] += aik * b[k, j]
    return out


@njit(cache=True)
def _matvec(a, x):
    out = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        total = 0.0
        for k in range(a.shape[1]):
            total += a[i, k] * x[k]
        out[i] = total
    return out


@njit(cache=True)
def _matmul_bt(a, b):
    """a @ b.T"""
    out = np.zeros((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            total = 0.0
            for k in range(a.shape[1]):
                total += a[i, k] * b[j, k]
            out[i, j] = total
    return out


@njit(cache=True)
def _symmetrize(a):
    for i in range(a.shape[0]):
        for j in range(i + 1, a.shape[0]):
            mid = 0.5 * (a[i, j] + a[j, i])
            a[i, j] = mid
            a[j, i] = mid


@njit(cache=True)
def _cholesky(a):
    """Lower Cholesky factor; raises ValueError when a is not positive definite."""
    size = a.shape[0]
    chol = np.zeros((size, size))
    for j in range(size):
        total = a[j, j]
        for k in range(j):
            total -= chol[j, k] * chol[j, k]
        if not total > 0.0:
            raise ValueError("innovation covariance is not positive definite")
        chol[j, j] = math.sqrt(total)
        for i in range(j + 1, size):
            acc = a[i, j]
            for k in range(j):
                acc -= chol[i, k] * chol[j, k]
            chol[i, j] = acc / chol[j, j]
    return chol


@njit(cache=True)
def _forward(chol, b):
    """Solve chol y = b for lower-triangular chol; b is (k, r)."""
    y = b.copy()
    for c in range(b.shape[1]):
        for i in range(chol.shape[0]):
            acc = y[i, c]
            for k in range(i):
                acc -= chol[i, k] * y[k, c]
            y[i, c] = acc / chol[i, i]
    return y


@njit(cache=True)
def _backward(chol, b):
    """Solve chol^T x = b for lower-triangular chol; b is (k, r)."""
    x = b.copy()
    size = chol.shape[0]
    for c in range(b.shape[1]):
        for i in range(size - 1, -1, -1):
            acc = x[i, c]
            for k in range(i + 1, size):
                acc -= chol[k, i] * x[k, c]
            x[i, c] = acc / chol[i, i]
    return x


@njit(cache=True)
def kalman_loop(prior_mean, prior_cov, transition, process_cov, measurement, measurement_cov, z):
    """Kalman recursion over z (T, m) with NaN for missing entries.

    Shapes: prior_mean (N,), prior_cov (N, N), transition and process_cov (T - 1, N, N),
    measurement (m, N), measurement_cov (m, m). Returns filtered mean (T, N) and cov
    (T, N, N), predicted mean and cov, innovation (T, m), innovation_cov (T, m, m),
    log_pred (T,).
    """
    num_steps, m = z.shape
    size = prior_mean.shape[0]
    means = np.empty((num_steps, size))
    covs = np.empty((num_steps, size, size))
    pred_means = np.empty((num_steps, size))
    pred_covs = np.empty((num_steps, size, size))
    innovations = np.empty((num_steps, m))
    innovation_covs = np.empty((num_steps, m, m))
    log_pred = np.zeros(num_steps)
    mean = prior_mean.copy()
    cov = prior_cov.copy()
    for k in range(num_steps):
        if k > 0:
            a = transition[k - 1]
            mean = _matvec(a, mean)
            cov = _matmul_bt(_matmul(a, cov), a) + process_cov[k - 1]
            _symmetrize(cov)
        pred_means[k] = mean
        pred_covs[k] = cov
        cross = _matmul_bt(cov, measurement)  # P H^T, (N, m)
        s = _matmul(measurement, cross) + measurement_cov
        _symmetrize(s)
        innovation_covs[k] = s
        zhat = _matvec(measurement, mean)
        count = 0
        idx = np.empty(m, dtype=np.int64)
        for i in range(m):
            innovations[k, i] = z[k, i] - zhat[i]
            if not math.isnan(z[k, i]):
                idx[count] = i
                count += 1
        if count > 0:
            s_oo = np.empty((count, count))
            r_oo = np.empty((count, count))
            residual = np.empty((count, 1))
            cross_o = np.empty((size, count))
            h_o = np.empty((count, size))
            for i in range(count):
                residual[i, 0] = innovations[k, idx[i]]
                h_o[i] = measurement[idx[i]]
                for j in range(count):
                    s_oo[i, j] = s[idx[i], idx[j]]
                    r_oo[i, j] = measurement_cov[idx[i], idx[j]]
                for n in range(size):
                    cross_o[n, i] = cross[n, idx[i]]
            chol = _cholesky(s_oo)
            gain = _backward(chol, _forward(chol, cross_o.T.copy())).T.copy()  # (N, count)
            mean = mean + _matvec(gain, residual[:, 0])
            factor = -_matmul(gain, h_o)
            for n in range(size):
                factor[n, n] += 1.0
            cov = _matmul_bt(_matmul(factor, cov), factor) + _matmul_bt(_matmul(gain, r_oo), gain)
            _symmetrize(cov)
            white = _forward(chol, residual)
            quad = 0.0
            log_det = 0.0
            for i in range(count):
                quad += white[i, 0] * white[i, 0]
                log_det += 2.0 * math.log(chol[i, i])
            log_pred[k] = -0.5 * (quad + log_det + count * LOG_2PI)
        means[k] = mean
        covs[k] = cov
    return means, covs, pred_means, pred_covs, innovations, innovation_covs, log_pred
