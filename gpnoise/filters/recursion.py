"""The forward recursion of the one Kalman core, compiled: predict, the Joseph-form update on the observed axes,
the log predictive density and (optionally) forward sensitivities, with the steady-state ring that runs only the
means once the covariances cycle. :mod:`gpnoise.filters.kalman` gives the algorithm and drives it; the small
compiled pieces it calls are :mod:`gpnoise.filters.factors` (factorisations, solves, the square-root update) and
:mod:`gpnoise.filters.ring` (the ring's copies).
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np
from numba import njit

from gpnoise._compiled import compiled_version, local_zeros
from gpnoise._constants import LOG_2PI
from gpnoise.filters.factors import (
    chol_solve,
    cholesky_into,
    lower_triangularise,
    psd_factor,
    scalar_root_update,
    square_root_update,
    unfactor,
)
from gpnoise.filters.ring import (
    RING,
    RING_BUDGET,
    copy_back,
    copy_state,
    load_moments,
    ring_gains,
    same_moments,
    save_moments,
    store_moments,
)

__all__ = ["FIXED_STATES", "compiled_recursion", "kalman_step", "recursion_for"]


def compiled_recursion(series: int, axes: int, states: int, sensitive: bool = True, sqrt: bool = False):
    """The recursion's source, compiled for fixed counts of series, axes and states (0: read from the
    data): a closure's values are constants to numba, so with a small fixed count the compiler unrolls
    those loops and keeps the small matrices' entries in registers. :func:`recursion_for` picks the
    version; each is compiled on first use and cached on disk like the rest. With every count fixed, the
    state and the small working matrices are arrays on the stack (:func:`gpnoise._compiled.local_zeros`),
    which the compiler knows alias nothing: the state is copied in and, on return, back out. Not
    ``sensitive``: without the sensitivities (``with_grad`` must then be False).

    ``sqrt``: the square-root form (not ``sensitive``). The same recursion carries a lower-triangular factor S
    of the covariance (P = S S^T) instead of P: the prediction lower-triangularises [A S, Q^(1/2)] and the
    update the array [[R_oo^(1/2), H_o S], [0, S]] (orthogonal transformations, Morf & Kailath 1975), whose
    blocks give the innovation covariance's factor, the gain and the filtered factor. P = S S^T is positive
    semi-definite by construction, whatever the conditioning: no white part at all on a constant state. The
    steady-state ring watches the factor: once the predicted S cycles bit for bit, only the means run, as in the
    covariance form. The inputs and outputs are covariances, as in the covariance form."""
    return _compiled_recursion(int(series), int(axes), int(states), bool(sensitive) and not sqrt, bool(sqrt))


@functools.cache
def _compiled_recursion(series: int, axes: int, states: int, sensitive: bool, sqrt: bool = False):
    local = bool(series and axes and states)
    root = sqrt  # a closure constant: the covariance form's version compiles none of the square-root code
    # without ``sensitive`` every ``if sensitive and with_grad`` block is pruned before typing (a constant branch)
    n_n, n_m, m_m = states * states, states * axes, axes * axes
    r_m, r_n = series * axes, series * states

    def member(
        mean_in,
        cov_in,
        trans,
        proc,
        gap,
        h,
        r,
        z,
        dmean,
        dcov,
        dtrans,
        dproc,
        dr,
        varies,
        lo,
        hi,
        with_grad,
        keep,
        logp,
        grad,
        quads,
        o_mean,
        o_cov,
        o_pmean,
        o_pcov,
        o_innov,
        o_icov,
        o_zhat,
    ):
        """One member's recursion; returns 0, or k + 1 when step k's innovation covariance is not PD.

        A member filters R series (right-hand sides) through one model: the covariances, gains and
        their sensitivities do not depend on the data, so they are computed once and shared, and
        only the means run per series (the R axes of a noise fit that share parameters and missing
        pattern cost little more than one). mean (R, N), cov (N, N) enter as the prediction for
        step 0 and leave filtered at the last step; z (R, T, m) must share one missing pattern (the
        first series' is used); gap (T,) indexes trans/proc (U, N, N) for the transition into step k
        (-1: none). Sensitivities: dmean (R, P, N), dcov (P, N, N) in/out, dtrans/dproc (P, U, N, N),
        dr (P, m, m); varies[g] says whether dtrans[g] is non-zero. lo, hi (N,): row i of every
        transition and its derivatives is zero outside columns lo[i]:hi[i] (:func:`row_profile`), so a
        block-diagonal transition (a sum of kernels, an augmented model, resonators) costs O(N^2 b) a
        prediction for blocks of b, not O(N^3). logp (R, T); grad (P,) sums the series; quads (R,)
        accumulates each series' sum of squared whitened innovations r^T S^{-1} r (the scale
        derivative, see :func:`gpnoise.fit.likelihood.family_loglik`). ``keep`` leading state
        coordinates of the first series are stored.
        """
        rhs, num_steps, m = z.shape
        size = cov_in.shape[0]
        num = dmean.shape[1]
        if series:  # compile-time constants: the compiler unrolls the loops they bound
            rhs = series
        if axes:
            m = axes
        if states:
            size = states
        if local:
            mean = numba.carray(local_zeros(r_n), (series, states))
            cov = numba.carray(local_zeros(n_n), (states, states))
            for i in range(size):
                for j in range(size):
                    cov[i, j] = cov_in[i, j]
                for s in range(rhs):
                    mean[s, i] = mean_in[s, i]
            scratch = numba.carray(local_zeros(n_n), (states, states))
            tmp2 = numba.carray(local_zeros(n_n), (states, states))
            new_mean = numba.carray(local_zeros(states), (states,))
            resid = numba.carray(local_zeros(r_m), (series, axes))
            white = numba.carray(local_zeros(axes), (axes,))
            cross_gain = numba.carray(local_zeros(n_m), (states, axes))
            cross = numba.carray(local_zeros(n_m), (states, axes))
            gain = numba.carray(local_zeros(n_m), (states, axes))
            s_full = numba.carray(local_zeros(m_m), (axes, axes))
            chol = numba.carray(local_zeros(m_m), (axes, axes))
            s_inv = numba.carray(local_zeros(m_m), (axes, axes))
        else:
            mean, cov = mean_in, cov_in
            scratch = np.zeros((size, size))
            tmp2 = np.zeros((size, size))
            new_mean = np.zeros(size)
            resid = np.zeros((rhs, m))
            white = np.zeros(m)
            cross_gain = np.zeros((size, m))
            cross, gain = np.zeros((size, m)), np.zeros((size, m))
            s_full, chol, s_inv = np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m))
        idx = np.zeros(m, dtype=np.int64)
        buffer = np.zeros(m)
        dresid = np.zeros((rhs, m))
        gain_ds = np.zeros((size, m))
        solved = np.zeros((rhs, m))
        if root:  # the factors of Q per step class, the prediction's and the update's arrays (none otherwise)
            qfac = np.zeros((trans.shape[0], size, size))
            wide, pre, full = np.zeros((size, 2 * size)), np.zeros((m + size, m + size)), np.zeros((size, size))
            g_arr, r_oo, r_fac = np.zeros((m, size)), np.zeros((m, m)), np.zeros((m, m))
            support = np.zeros(m + 2 * size, dtype=np.int64)  # the reflections' column lists
            for i in range(size):
                for j in range(size):
                    scratch[i, j] = cov[i, j]
            if not psd_factor(scratch, np.int64(size), cov):
                if local:
                    copy_state(mean, scratch, mean_in, cov_in)
                return 1
            for c in range(trans.shape[0]):
                if not psd_factor(proc[c], np.int64(size), qfac[c]):  # rounding made it indefinite: its eigen-root
                    values, vectors = np.linalg.eigh(proc[c])
                    for i in range(size):
                        for j in range(size):
                            qfac[c, i, j] = vectors[i, j] * math.sqrt(max(values[j], 0.0))
        # The steady state: on a run of equal gaps and one missing pattern the covariance recursion
        # settles, within a few time constants, into a floating-point cycle (rounding makes the last bits
        # repeat with a short period: 1 to about 20 steps for a few states, 30-60 for 18; the square-root
        # form's factor usually stands still). Once the predicted P and dP equal those of p
        # steps back bit for bit (hist_* keep the last ``ring`` steps', step k in slot k % ring), every
        # covariance, gain and sensitivity repeats exactly with period p: the next p steps run in full
        # and record their phase's gains and moments (slots 0..p-1), then only the means run until the
        # gap or the pattern changes.
        # a run of T steps shows no cycle longer than T - 1 steps: a one-step call (the online and nonlinear
        # filters' step, every step) keeps two slots, not 64 (1.4 us less a call for 4 states)
        ring = max(2, min(RING, num_steps, RING_BUDGET // (size * size * (num + 1) + 1)))
        hist_cov, hist_dcov = np.empty((ring, size, size)), np.empty((ring, num, size, size))
        dgain = np.zeros((num, size, m))
        ds, traces, log_det = np.zeros((num, m, m)), np.zeros(num), 0.0
        r_cross, r_gain, r_dgain = np.empty((ring, size, m)), np.empty((ring, size, m)), np.empty((ring, num, size, m))
        r_s_full, r_chol, r_s_inv = np.empty((ring, m, m)), np.empty((ring, m, m)), np.empty((ring, m, m))
        r_ds, r_traces, r_log_det = np.empty((ring, num, m, m)), np.empty((ring, num)), np.empty(ring)
        loaded = -1  # the phase whose gains the working buffers above hold (-1: none)
        # each phase's filtered moments (to leave the cycle) and predicted covariance (only for output)
        filt_cov, filt_dcov = np.empty((ring, size, size)), np.empty((ring, num, size, size))
        pred_cov, no_sens = np.empty((ring, size, size)), np.empty((0, size, size))
        filt_full = np.empty((ring if root else 0, size, size))  # the square-root form's filtered covariances
        no_ring_sens = np.empty((ring, 0, 1, 1))
        prev_u = -2
        streak = 0  # earlier steps in a row with this step's gap and pattern
        frozen = False
        base, period, phase, record = 0, 1, 0, 0  # the cycle's first step, period, this step's phase; steps to record
        next_look = wait = 1  # look for a cycle when the streak reaches next_look, then wait steps more
        for k in range(num_steps):
            u = gap[k]
            count = 0
            for c in range(m):
                if not math.isnan(z[0, k, c]):
                    idx[count] = c
                    count += 1
            same = u >= 0 and u == prev_u
            if same:  # and the same missing pattern
                for c in range(m):
                    same = same and math.isnan(z[0, k, c]) == math.isnan(z[0, k - 1, c])
            prev_u = u
            streak = streak + 1 if same else 0
            if not same:
                if frozen:  # leave the cycle from the last step's filtered moments
                    load_moments(filt_cov, filt_dcov, np.int64(phase), cov, dcov)
                frozen, record, next_look, wait = False, 0, 1, 1
            if u >= 0:
                if sensitive and with_grad:  # derivatives first: they need the moments before the prediction
                    for g in range(num):
                        # dx = A dx (+ dA x);  dP = A dP A^T + dQ (+ dA P A^T + A P dA^T)
                        for s in range(rhs):
                            for i in range(size):
                                total = 0.0
                                for j in range(0 if states else lo[i], states if states else hi[i]):
                                    total += trans[u, i, j] * dmean[s, g, j]
                                    if varies[g]:
                                        total += dtrans[g, u, i, j] * mean[s, j]
                                new_mean[i] = total
                            for i in range(size):
                                dmean[s, g, i] = new_mean[i]
                        if frozen:
                            continue
                        for i in range(size):
                            for j in range(size):
                                acc = 0.0
                                for q in range(0 if states else lo[i], states if states else hi[i]):
                                    acc += trans[u, i, q] * dcov[g, q, j]
                                scratch[i, j] = acc
                        if varies[g]:  # scratch = A dP + dA P, and tmp2 = dA P for the A P dA^T term
                            for i in range(size):
                                for j in range(size):
                                    acc = 0.0
                                    for q in range(0 if states else lo[i], states if states else hi[i]):
                                        acc += dtrans[g, u, i, q] * cov[q, j]
                                    tmp2[i, j] = acc
                                    scratch[i, j] += acc
                        for i in range(size):
                            for j in range(i + 1):
                                acc = dproc[g, u, i, j]
                                for q in range(0 if states else lo[j], states if states else hi[j]):
                                    acc += scratch[i, q] * trans[u, j, q]
                                if varies[g]:
                                    for q in range(0 if states else lo[i], states if states else hi[i]):
                                        acc += trans[u, i, q] * tmp2[j, q]
                                dcov[g, i, j] = acc
                                dcov[g, j, i] = acc
                # x = A x, P = A P A^T + Q over each row's non-zero columns only
                for s in range(rhs):
                    for i in range(size):
                        total = 0.0
                        for j in range(0 if states else lo[i], states if states else hi[i]):
                            total += trans[u, i, j] * mean[s, j]
                        new_mean[i] = total
                    for i in range(size):
                        mean[s, i] = new_mean[i]
                if root and not frozen:  # [A S, Q^(1/2)] lower-triangularised: S^- S^-T = A S S^T A^T + Q
                    for i in range(size):
                        for j in range(size):
                            acc = 0.0
                            for q in range(max(j, lo[i]) if not states else j, states if states else hi[i]):
                                acc += trans[u, i, q] * cov[q, j]
                            wide[i, j] = acc
                            wide[i, size + j] = qfac[u, i, j]
                    lower_triangularise(wide, np.int64(size), np.int64(2 * size), support)
                    for i in range(size):
                        for j in range(size):
                            cov[i, j] = wide[i, j] if j <= i else 0.0
                elif not frozen:
                    for i in range(size):
                        for j in range(size):
                            acc = 0.0
                            for q in range(0 if states else lo[i], states if states else hi[i]):
                                acc += trans[u, i, q] * cov[q, j]
                            scratch[i, j] = acc
                    for i in range(size):
                        for j in range(i + 1):
                            acc = proc[u, i, j]
                            for q in range(0 if states else lo[j], states if states else hi[j]):
                                acc += scratch[i, q] * trans[u, j, q]
                            cov[i, j] = acc
                            cov[j, i] = acc
            if not frozen and record == 0 and streak >= next_look:
                for lag in range(1, min(streak, ring - 1) + 1):  # this step's predicted moments are lag steps back's
                    if same_moments(cov, dcov, hist_cov, hist_dcov, np.int64((k - lag) % ring)):
                        base, period, record = k, lag, lag
                        break
                if record == 0:  # look less often while no cycle shows (a slow or long one)
                    wait = min(2 * wait, ring)
                    next_look = streak + wait
            if frozen or record > 0:  # only a cycle's steps read the phase (an integer division a step otherwise)
                phase = (k - base) % period
            if not frozen and record == 0 and k + 1 < num_steps and gap[k + 1] == u and u >= 0:
                save_moments(cov, dcov, hist_cov, hist_dcov, np.int64(k % ring))
            if keep > 0:
                if root:  # the covariance of the factor, kept per phase as the covariance form keeps its own
                    if not frozen:
                        unfactor(cov, full)
                    if record > 0:
                        save_moments(full, no_sens, pred_cov, no_ring_sens, np.int64(phase))
                    store_moments(mean, full, pred_cov, np.int64(phase), np.bool_(frozen), keep, o_pmean, o_pcov, k)
                else:
                    if record > 0:
                        save_moments(cov, no_sens, pred_cov, no_ring_sens, np.int64(phase))
                    store_moments(mean, cov, pred_cov, np.int64(phase), np.bool_(frozen), keep, o_pmean, o_pcov, k)
            for s in range(rhs):
                logp[s, k] = 0.0
                pos = 0
                for c in range(m):
                    zhat = 0.0
                    for j in range(size):
                        zhat += h[c, j] * mean[s, j]
                    if keep > 0 and s == 0:
                        o_zhat[k, c] = zhat
                        o_innov[k, c] = z[0, k, c] - zhat
                    if pos < count and idx[pos] == c:
                        resid[s, pos] = z[s, k, c] - zhat
                        pos += 1
            if root and not frozen:  # G = H S, cross = S G^T = P H^T, S_full = G G^T + R
                for c in range(m):
                    for j in range(size):
                        acc = 0.0
                        for q in range(j, size):
                            acc += h[c, q] * cov[q, j]
                        g_arr[c, j] = acc
                for i in range(size):
                    for c in range(m):
                        total = 0.0
                        for j in range(i + 1):
                            total += cov[i, j] * g_arr[c, j]
                        cross[i, c] = total
                for c in range(m):
                    for b in range(m):
                        total = r[c, b]
                        for j in range(size):
                            total += g_arr[c, j] * g_arr[b, j]
                        s_full[c, b] = total
                if count > 0:
                    if count == 1:  # one axis: the factor updated in place, O(N^2)
                        updated = scalar_root_update(cov, g_arr, idx[0], r, new_mean, chol, gain)
                    else:
                        updated = square_root_update(pre, cov, g_arr, r, idx, np.int64(count), r_oo, r_fac, chol,
                                                     gain, support)  # fmt: skip
                    if not updated:
                        unfactor(cov, full)
                        if local:
                            copy_state(mean, full, mean_in, cov_in)
                        else:
                            copy_back(full, cov)
                        return k + 1
                    log_det = 0.0
                    for i in range(count):
                        log_det += 2.0 * math.log(chol[i, i])
            elif not frozen:
                for i in range(size):  # cross = P H^T
                    for c in range(m):
                        total = 0.0
                        for j in range(size):
                            total += cov[i, j] * h[c, j]
                        cross[i, c] = total
                for c in range(m):
                    for b in range(m):
                        total = r[c, b]
                        for j in range(size):
                            total += h[c, j] * cross[j, b]
                        s_full[c, b] = total
                for c in range(m):
                    for b in range(c + 1, m):
                        mid = 0.5 * (s_full[c, b] + s_full[b, c])
                        s_full[c, b] = mid
                        s_full[b, c] = mid
                if count > 0:
                    if not cholesky_into(s_full, idx, count, 1.0, chol):  # the observed block S_oo
                        if local:
                            copy_state(mean, cov, mean_in, cov_in)
                        return k + 1
                    for row in range(size):  # gain = P H_o^T S_oo^{-1}, row by row
                        for i in range(count):
                            gain[row, i] = cross[row, idx[i]]
                        # np.int64: one compiled version (not one per literal)
                        chol_solve(chol, np.int64(count), gain, row)
                    log_det = 0.0
                    for i in range(count):
                        log_det += 2.0 * math.log(chol[i, i])
                    if sensitive and with_grad:
                        for col in range(count):  # S_oo^{-1} (symmetric) row by row
                            for i in range(count):
                                s_inv[col, i] = 1.0 if i == col else 0.0
                            chol_solve(chol, np.int64(count), s_inv, col)
                        for g in range(num):
                            # dS = H_o dP H_o^T + dR_oo
                            for i in range(count):
                                for q in range(count):
                                    acc = dr[g, idx[i], idx[q]]
                                    for j in range(size):
                                        hj = h[idx[i], j]
                                        if hj != 0.0:
                                            for l2 in range(size):
                                                acc += hj * dcov[g, j, l2] * h[idx[q], l2]
                                    ds[g, i, q] = acc
                            trace = 0.0
                            for i in range(count):
                                for q in range(count):
                                    trace += s_inv[i, q] * ds[g, q, i]
                            traces[g] = trace
                            for row in range(size):  # dK = (dP H_o^T - K dS) S^-1
                                for i in range(count):
                                    acc = 0.0
                                    for j in range(size):
                                        acc += dcov[g, row, j] * h[idx[i], j]
                                    for q in range(count):
                                        acc -= gain[row, q] * ds[g, q, i]
                                    buffer[i] = acc
                                for i in range(count):
                                    total = 0.0
                                    for q in range(count):
                                        total += buffer[q] * s_inv[q, i]
                                    dgain[g, row, i] = total
            if record > 0 or (frozen and loaded != phase):  # record this phase's gains, or take them back
                to_ring = record > 0  # a runtime flag (a literal would compile another version)
                ring_gains(to_ring, np.int64(phase), cross, gain, dgain, s_full, chol, s_inv, ds, traces, r_cross,
                            r_gain, r_dgain, r_s_full, r_chol, r_s_inv, r_ds, r_traces)  # fmt: skip
                if to_ring:
                    r_log_det[phase] = log_det
                else:
                    log_det = r_log_det[phase]
                loaded = phase
            elif not frozen:
                loaded = -1
            if keep > 0:
                for c in range(m):
                    for b in range(m):
                        o_icov[k, c, b] = s_full[c, b]
            if count > 0:
                for s in range(rhs):
                    quad = 0.0
                    for i in range(count):
                        acc = resid[s, i]
                        for q in range(i):
                            acc -= chol[i, q] * white[q]
                        white[i] = acc / chol[i, i]
                        quad += white[i] * white[i]
                    logp[s, k] = -0.5 * (quad + log_det + count * LOG_2PI)
                    quads[s] += quad
                if sensitive and with_grad:
                    for s in range(rhs):
                        for i in range(count):
                            total = 0.0
                            for q in range(count):
                                total += s_inv[i, q] * resid[s, q]
                            solved[s, i] = total  # S^{-1} r
                    for g in range(num):
                        for i in range(count):  # dr = -H_o dmean
                            for s in range(rhs):
                                acc = 0.0
                                for j in range(size):
                                    acc -= h[idx[i], j] * dmean[s, g, j]
                                dresid[s, i] = acc
                        # d log p = -0.5 (tr(S^-1 dS) + 2 dr^T S^-1 r - r^T S^-1 dS S^-1 r), per series
                        for s in range(rhs):
                            quad_d = 0.0
                            lin = 0.0
                            for i in range(count):
                                lin += dresid[s, i] * solved[s, i]
                                for q in range(count):
                                    quad_d += solved[s, i] * ds[g, i, q] * solved[s, q]
                            grad[g] += -0.5 * (traces[g] + 2.0 * lin - quad_d)
                        for s in range(rhs):  # dmean += dK r + K dr
                            for row in range(size):
                                total = 0.0
                                for i in range(count):
                                    total += dgain[g, row, i] * resid[s, i] + gain[row, i] * dresid[s, i]
                                dmean[s, g, row] += total
                for s in range(rhs):
                    for row in range(size):
                        total = 0.0
                        for i in range(count):
                            total += gain[row, i] * resid[s, i]
                        mean[s, row] += total
                if root and not frozen:  # the filtered factor (one axis: already in place): the update array's block
                    if count > 1:
                        for i in range(size):
                            for j in range(size):
                                cov[i, j] = pre[count + i, count + j] if j <= i else 0.0
                elif not frozen:
                    if sensitive and with_grad:
                        for g in range(num):  # dP -= dK S K^T + K dS K^T + K S dK^T, with S K^T = H_o P
                            for i in range(size):  # K dS first: the K dS K^T term then costs O(N^2 c), not O(N^2 c^2)
                                for q2 in range(count):
                                    total = 0.0
                                    for q in range(count):
                                        total += gain[i, q] * ds[g, q, q2]
                                    gain_ds[i, q2] = total
                            for i in range(size):  # the update is symmetric: one triangle, subtracted from both sides
                                for j in range(i + 1):
                                    total = 0.0
                                    for q in range(count):
                                        total += (dgain[g, i, q] * cross[j, idx[q]]
                                                  + cross[i, idx[q]] * dgain[g, j, q]
                                                  + gain_ds[i, q] * gain[j, q])  # fmt: skip
                                    dcov[g, i, j] -= total
                                    if j != i:
                                        dcov[g, j, i] -= total
                    # Joseph form (I - K H_o) P (I - K H_o)^T + K R_oo K^T, associated so that it costs
                    # O(N^2 c), not O(N^3): X = P - K (H_o P) = (I - K H_o) P, then X (I - K H_o)^T =
                    # X - (X H_o^T) K^T. The same product, not the expanded P - K S K^T form.
                    for i in range(size):
                        for j in range(size):
                            total = cov[i, j]
                            for q in range(count):
                                total -= gain[i, q] * cross[j, idx[q]]  # H_o P = (P H_o^T)^T
                            scratch[i, j] = total
                    for i in range(size):
                        for q in range(count):
                            total = 0.0
                            for j in range(size):
                                total += scratch[i, j] * h[idx[q], j]
                            for p in range(count):
                                total -= gain[i, p] * r[idx[p], idx[q]]  # minus K R_oo, folded into one product
                            cross_gain[i, q] = total
                    for i in range(size):  # symmetrised as it is formed: (X_ij + X_ji) / 2, one triangle
                        for j in range(i + 1):
                            upper, lower = scratch[i, j], scratch[j, i]
                            for q in range(count):
                                upper -= cross_gain[i, q] * gain[j, q]
                                lower -= cross_gain[j, q] * gain[i, q]
                            mid = 0.5 * (upper + lower)
                            cov[i, j] = mid
                            cov[j, i] = mid
            recorded = record > 0
            if recorded:  # the working moments (the square-root form's factor), to leave the cycle from
                save_moments(cov, dcov, filt_cov, filt_dcov, np.int64(phase))
                record -= 1
                frozen = record == 0  # every phase recorded: from the next step on, the covariances stand still
            if keep > 0:
                if root:
                    if recorded or not frozen:
                        unfactor(cov, full)
                    if recorded:
                        save_moments(full, no_sens, filt_full, no_ring_sens, np.int64(phase))
                    store_moments(mean, full, filt_full, np.int64(phase), np.bool_(frozen), keep, o_mean, o_cov, k)
                else:
                    store_moments(mean, cov, filt_cov, np.int64(phase), np.bool_(frozen), keep, o_mean, o_cov, k)
        if frozen:  # the working moments are the last recorded phase's: the last step's phase is returned
            load_moments(filt_cov, filt_dcov, np.int64(phase), cov, dcov)
        if root:  # the caller's covariance, not its factor
            unfactor(cov, full)
            if local:
                copy_state(mean, full, mean_in, cov_in)
            else:
                copy_back(full, cov)
        elif local:
            copy_state(mean, cov, mean_in, cov_in)
        return 0

    return compiled_version(member, f"r{series}_m{axes}_n{states}" + ("" if sensitive else "_values")
                            + ("_sqrt" if root else ""))  # fmt: skip


#: The general version: any counts (the online filter's step calls it from compiled code).
general_recursion = compiled_recursion(0, 0, 0)


#: State sizes with a version of their own, for scalar measurements (the Matern, SHO and oscillator
#: blocks, and a motion model with one of them).
FIXED_STATES = 4


def recursion_for(rhs: int, m: int, size: int, sensitive: bool = True, sqrt: bool = False):
    """The compiled version of the recursion (:func:`compiled_recursion`) for R series of m axes and N states:
    scalar measurements (m = 1) get a version with the axis loop unrolled, and for N <= FIXED_STATES
    the state loops too; one series (R = 1) unrolls the series loop. Elsewhere the general version.
    Not ``sensitive``: the scalar versions without the sensitivities' code, for callers that never take a
    gradient (the filters, a kernel's likelihood): a quarter less to compile (6.2 s, not 8.3 s, from a cold
    cache here); the fits take the sensitive version for values too, so that a fit compiles one.
    benchmarks/core_ab.py times the versions against the general one. ``sqrt``: the square-root form's versions
    (the same choice of counts, no sensitivities), compiled only when first asked for."""
    if m != 1:
        return compiled_recursion(0, 0, 0, False, True) if sqrt else general_recursion
    fixed = size if size <= FIXED_STATES else 0
    return compiled_recursion(1 if rhs == 1 else 0, 1, fixed, bool(sensitive) and not sqrt, sqrt)


@njit(cache=True, nogil=True, error_model="numpy")
def kalman_step(mean, cov, out_mean, out_cov, trans, proc, h, r, z, predict, innovation, innovation_cov):
    """One step of the core for an online filter: the state (mean (N,), cov (N, N)) is
    predicted through trans, proc (1, N, N) when ``predict`` and updated on z (m,); the result
    goes to out_mean, out_cov (the input state is left as it was, so a failure loses nothing),
    and, when some entry of z is observed, the innovation (m,) and its covariance (m, m).

    Returns (log p(z | past), code): code 0, 1 when the innovation covariance is not positive
    definite, -1 for an infinite entry of z, -2 when the new state is not finite.
    """
    size, m = mean.shape[0], z.shape[0]
    for c in range(m):
        if math.isinf(z[c]):
            return 0.0, -1
    for i in range(size):
        out_mean[i] = mean[i]
        for j in range(size):
            out_cov[i, j] = cov[i, j]
    # the recursion's arguments, one allocation per shape where they share one (each costs a malloc and a free;
    # views are no slower here, for one step, though they are in the recursion's loops over long runs)
    gap_profile = np.empty((3, size), dtype=np.int64)  # the gap class, then every row's columns 0..size
    gap, lo, hi = gap_profile[0, :1], gap_profile[1], gap_profile[2]
    gap[0] = 0 if predict else -1
    lo[:] = 0
    hi[:] = size
    scalars = np.zeros((3, 1, 1))  # logp (1, 1), o_mean (1, 1), o_cov (1, 1, 1)
    logp, o_mean, o_cov = scalars[0], scalars[1], scalars[2:]
    by_axis, o_icov, no_dtrans = np.zeros((2, 1, m)), np.zeros((1, m, m)), np.zeros((0, 1, size, size))
    o_innov, o_zhat = by_axis[0], by_axis[1]
    code = general_recursion(
        out_mean.reshape((1, size)), out_cov, trans, proc, gap, h, r, z.reshape((1, 1, m)),
        np.zeros((1, 0, size)), np.zeros((0, size, size)), no_dtrans, no_dtrans, np.zeros((0, m, m)),
        np.zeros(0, dtype=np.bool_), lo, hi, np.bool_(False), np.int64(1), logp, np.zeros(0), np.zeros(1), o_mean,
        o_cov, o_mean, o_cov, o_innov, o_icov, o_zhat,
    )  # fmt: skip
    if code:
        return 0.0, 1
    for i in range(size):
        if not math.isfinite(out_mean[i]):
            return 0.0, -2
        for j in range(size):
            if not math.isfinite(out_cov[i, j]):
                return 0.0, -2
    observed = False
    for c in range(m):
        observed = observed or not math.isnan(z[c])
    if observed:
        for c in range(m):
            innovation[c] = o_innov[0, c]
            for b in range(m):
                innovation_cov[c, b] = o_icov[0, c, b]
    return logp[0, 0], 0
