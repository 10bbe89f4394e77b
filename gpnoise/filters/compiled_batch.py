"""Compiled Kalman recursion over many noise models at once (numba, parallel over draws).

Each draw's augmented model is block diagonal: the system block (F_k, Q_k), shared by all
draws, and the noise block (A, Q) of that draw for the step's gap. The core assembles each
step's transition in scratch memory (no allocation inside the time loop) and runs the same
Joseph-form update as the NumPy steps; ``batched_kalman_compiled`` runs draws in parallel.
Tested equal to :func:`gpnoise.filters.batched.batched_kalman`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from gpnoise._constants import LOG_2PI
from gpnoise._linalg_numba import sandwich_into


@njit(cache=True)
def _kalman_one(
    x0,
    p0,
    sys_f,
    sys_q,
    noise_a,
    noise_q,
    gap_index,
    h,
    r,
    z,
    n,
    out_mean,
    out_cov,
    out_pmean,
    out_pcov,
    out_innov,
    out_icov,
    out_logp,
    out_zhat,
):
    num_steps, m = z.shape
    size = x0.shape[0]
    mean = x0.copy()
    cov = p0.copy()
    trans = np.zeros((size, size))
    proc = np.zeros((size, size))
    scratch = np.zeros((size, size))
    tmp = np.zeros((size, size))
    new_mean = np.zeros(size)
    cross = np.zeros((size, m))
    s_full = np.zeros((m, m))
    idx = np.zeros(m, dtype=np.int64)
    s_oo = np.zeros((m, m))
    chol = np.zeros((m, m))
    gain = np.zeros((size, m))
    resid = np.zeros(m)
    white = np.zeros(m)
    factor = np.zeros((size, size))
    for k in range(num_steps):
        if k > 0:
            gap = gap_index[k - 1]
            trans[:, :] = 0.0
            proc[:, :] = 0.0
            trans[:n, :n] = sys_f[k - 1]
            proc[:n, :n] = sys_q[k - 1]
            trans[n:, n:] = noise_a[gap]
            proc[n:, n:] = noise_q[gap]
            for i in range(size):
                total = 0.0
                for j in range(size):
                    total += trans[i, j] * mean[j]
                new_mean[i] = total
            mean[:] = new_mean
            sandwich_into(trans, cov, trans, scratch, tmp)
            for i in range(size):
                for j in range(size):
                    cov[i, j] = 0.5 * (tmp[i, j] + tmp[j, i]) + 0.5 * (proc[i, j] + proc[j, i])
        out_pmean[k] = mean[:n]
        out_pcov[k] = cov[:n, :n]
        # cross = P H^T, S = H P H^T + R
        for i in range(size):
            for a in range(m):
                total = 0.0
                for j in range(size):
                    total += cov[i, j] * h[a, j]
                cross[i, a] = total
        count = 0
        for a in range(m):
            zhat = 0.0
            for j in range(size):
                zhat += h[a, j] * mean[j]
            out_zhat[k, a] = zhat
            out_innov[k, a] = z[k, a] - zhat
            for b in range(m):
                total = r[a, b]
                for j in range(size):
                    total += h[a, j] * cross[j, b]
                s_full[a, b] = total
            if not math.isnan(z[k, a]):
                idx[count] = a
                count += 1
        for a in range(m):
            for b in range(a + 1, m):
                mid = 0.5 * (s_full[a, b] + s_full[b, a])
                s_full[a, b] = mid
                s_full[b, a] = mid
        out_icov[k] = s_full
        out_logp[k] = 0.0
        if count > 0:
            for i in range(count):
                for j in range(count):
                    s_oo[i, j] = s_full[idx[i], idx[j]]
            # Cholesky of the observed block
            for j in range(count):
                total = s_oo[j, j]
                for q in range(j):
                    total -= chol[j, q] * chol[j, q]
                if not total > 0.0:
                    out_logp[k] = np.nan
                    return
                chol[j, j] = math.sqrt(total)
                for i in range(j + 1, count):
                    acc = s_oo[i, j]
                    for q in range(j):
                        acc -= chol[i, q] * chol[j, q]
                    chol[i, j] = acc / chol[j, j]
            # gain^T = S_oo^{-1} cross_o^T, by forward and backward substitution per state row
            for row in range(size):
                for i in range(count):
                    acc = cross[row, idx[i]]
                    for q in range(i):
                        acc -= chol[i, q] * gain[row, q]
                    gain[row, i] = acc / chol[i, i]
                for i in range(count - 1, -1, -1):
                    acc = gain[row, i]
                    for q in range(i + 1, count):
                        acc -= chol[q, i] * gain[row, q]
                    gain[row, i] = acc / chol[i, i]
            for i in range(count):
                resid[i] = out_innov[k, idx[i]]
            for row in range(size):
                total = 0.0
                for i in range(count):
                    total += gain[row, i] * resid[i]
                mean[row] += total
            # Joseph form: (I - K H_o) P (I - K H_o)^T + K R_oo K^T
            for i in range(size):
                for j in range(size):
                    total = 1.0 if i == j else 0.0
                    for q in range(count):
                        total -= gain[i, q] * h[idx[q], j]
                    factor[i, j] = total
            sandwich_into(factor, cov, factor, scratch, tmp)
            for i in range(size):
                for j in range(size):
                    total = tmp[i, j]
                    for p in range(count):
                        for q in range(count):
                            total += gain[i, p] * r[idx[p], idx[q]] * gain[j, q]
                    scratch[i, j] = total
            for i in range(size):
                for j in range(size):
                    cov[i, j] = 0.5 * (scratch[i, j] + scratch[j, i])
            # log N(resid; 0, S_oo)
            quad = 0.0
            log_det = 0.0
            for i in range(count):
                acc = resid[i]
                for q in range(i):
                    acc -= chol[i, q] * white[q]
                white[i] = acc / chol[i, i]
                quad += white[i] * white[i]
                log_det += 2.0 * math.log(chol[i, i])
            out_logp[k] = -0.5 * (quad + log_det + count * LOG_2PI)
        out_mean[k] = mean[:n]
        out_cov[k] = cov[:n, :n]


@njit(cache=True, parallel=True)
def batched_kalman_compiled(x0, p0, sys_f, sys_q, noise_a, noise_q, gap_index, h, r, z, n):
    """All draws' recursions; shapes: x0 (N,), p0 (S, N, N), sys_f/sys_q (T-1, n, n),
    noise_a/noise_q (S, U, D, D) with N = n + D, gap_index (T-1,), h (m, N), r (S, m, m),
    z (T, m). Returns the system block: mean (S, T, n), cov (S, T, n, n), predicted mean and
    cov, innovation (S, T, m), innovation_cov (S, T, m, m), log_pred (S, T), predicted_z (S, T, m).
    A NaN in log_pred marks a draw whose innovation covariance lost positive definiteness."""
    size = p0.shape[0]
    num_steps, m = z.shape
    out_mean = np.empty((size, num_steps, n))
    out_cov = np.empty((size, num_steps, n, n))
    out_pmean = np.empty((size, num_steps, n))
    out_pcov = np.empty((size, num_steps, n, n))
    out_innov = np.empty((size, num_steps, m))
    out_icov = np.empty((size, num_steps, m, m))
    out_logp = np.zeros((size, num_steps))
    out_zhat = np.empty((size, num_steps, m))
    for s in prange(size):
        _kalman_one(
            x0,
            p0[s],
            sys_f,
            sys_q,
            noise_a[s],
            noise_q[s],
            gap_index,
            h,
            r[s],
            z,
            n,
            out_mean[s],
            out_cov[s],
            out_pmean[s],
            out_pcov[s],
            out_innov[s],
            out_icov[s],
            out_logp[s],
            out_zhat[s],
        )
    return out_mean, out_cov, out_pmean, out_pcov, out_innov, out_icov, out_logp, out_zhat
