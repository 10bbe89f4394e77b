"""The general path: any drift discretised by its Taylor series on dt / 2^k and k doublings of (A, Q),
chained across nearby gaps (only positive semi-definite parts are added, nothing subtracted).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from gpnoise.statespace.linalg import mm, mm_add, mmt, settled

__all__ = ["CHAIN_LINKS", "CHAIN_SPREAD", "discretise_series", "series_saturation"]


@njit(cache=True, nogil=True, error_model="numpy")
def series_saturation(f, w):
    """The first series term p that adds no new non-zero to A or Q: the patterns of sum_{j<=p} F^j and
    sum_{j<=p} G_j (G_0 = W, G_j = F G_{j-1} + G_{j-1} F^T) have stopped growing at p.

    A series may stop only after this many terms: an entry that is structurally zero in the early
    terms (a companion drift fills Q[0, 0] at term 2 d - 2) would otherwise look settled. Once a
    union of patterns does not grow it never does again (a term's pattern is the previous one times F's).
    """
    d = f.shape[0]
    nz_f = f != 0.0
    term = np.eye(d) != 0.0
    g = w != 0.0
    seen_a = term.copy()
    seen_q = g.copy()
    for p in range(1, 4 * d + 4):
        new_term = np.zeros((d, d), dtype=np.bool_)
        new_g = np.zeros((d, d), dtype=np.bool_)
        for i in range(d):
            for j in range(d):
                for k in range(d):
                    if term[i, k] and nz_f[k, j]:
                        new_term[i, j] = True
                    if (nz_f[i, k] and g[k, j]) or (g[i, k] and nz_f[j, k]):
                        new_g[i, j] = True
        grew = False
        for i in range(d):
            for j in range(d):
                if new_term[i, j] and not seen_a[i, j]:
                    seen_a[i, j] = True
                    grew = True
                if new_g[i, j] and not seen_q[i, j]:
                    seen_q[i, j] = True
                    grew = True
        if not grew:
            return p
        term = new_term
        g = new_g
    return 4 * d + 4


@njit(cache=True, nogil=True, error_model="numpy")
def _chain_link(f, w, row_lo, row_hi, delta, minimum, a, q, work):
    """(A, Q)(u) from (A, Q)(u - delta) in place: A <- A A(delta), Q <- A(delta) Q A(delta)^T + Q(delta).

    (A(delta), Q(delta)) by their Taylor series for a small step (||F delta|| <= 1/2), summed until every
    term is below 1e-17 of the partial sum or of the entry of (A, Q)(u - delta) it is combined with (whose
    size the result's error is measured against); at least ``minimum`` terms (:func:`series_saturation`).
    work (7, d, d) is scratch: the link allocates nothing (it runs once per distinct gap); the products
    run row by row over contiguous rows and skip F's zeros (F[i, k] != 0 only for row_lo[i] <= k <
    row_hi[i]; the RBF's Schur form is quasi-triangular)."""
    d = f.shape[0]
    a_step, q_step, term, nxt, g_p, fg, left = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    for i in range(d):
        for j in range(d):
            a_step[i, j] = term[i, j] = 1.0 if i == j else 0.0
            g_p[i, j] = w[i, j]
            q_step[i, j] = w[i, j] * delta
    power = delta
    for p in range(1, 60):
        rate = delta / p
        power *= delta
        weight = power / (p + 1)
        nxt[:] = 0.0
        fg[:] = 0.0
        for i in range(d):  # nxt = term F delta / p;  fg = F G_{p-1}
            for k in range(d):
                t_ik = term[i, k] * rate
                if t_ik != 0.0:
                    for j in range(row_lo[k], row_hi[k]):
                        nxt[i, j] += t_ik * f[k, j]
            for k in range(row_lo[i], row_hi[i]):
                f_ik = f[i, k]
                for j in range(d):
                    fg[i, j] += f_ik * g_p[k, j]
        term, nxt = nxt, term
        for i in range(d):
            for j in range(d):
                g_p[i, j] = (fg[i, j] + fg[j, i]) / p  # F G + G F^T with G symmetric: one product
        settled = p >= minimum
        for i in range(d):
            for j in range(d):
                q_term = g_p[i, j] * weight
                a_step[i, j] += term[i, j]
                q_step[i, j] += q_term
                if settled and term[i, j] != 0.0 and abs(term[i, j]) > 1e-17 * max(abs(a_step[i, j]), abs(a[i, j])):
                    settled = False
                if settled and q_term != 0.0 and abs(q_term) > 1e-17 * max(abs(q_step[i, j]), abs(q[i, j])):
                    settled = False
        if settled:
            break
    nxt[:] = 0.0
    fg[:] = 0.0
    mm_add(a_step, q, 1.0, nxt)  # A(delta) Q(u')
    mm_add(a, a_step, 1.0, fg)  # A(u') A(delta)
    for i in range(d):
        for j in range(d):
            left[i, j] = a_step[j, i]
            a[i, j] = fg[i, j]
    q[:] = 0.0
    mm_add(nxt, left, 1.0, q)  # A(delta) Q(u') A(delta)^T
    for i in range(d):  # + Q(delta), symmetrised
        for j in range(i + 1):
            q[i, j] = q[j, i] = 0.5 * (q[i, j] + q[j, i]) + q_step[i, j]


#: Chained gaps: a gap within CHAIN_SPREAD of the next smaller one is discretised from it, and a chain
#: restarts from a full series every CHAIN_LINKS gaps (rounding grows at most linearly along a chain).
CHAIN_SPREAD = 0.25


CHAIN_LINKS = 64


@njit(cache=True, nogil=True, error_model="numpy")
def discretise_series(drift, diffusion, scale, ddrift, ddiffusion, gaps, a_out, q_out, da_out, dq_out, with_grad):
    """A(dt) = expm(F dt) and Q(dt) = int_0^dt e^{Fs} W e^{F^T s} ds for any drift, with derivatives.

    The general discretisation (drifts that are not lambda-shifted nilpotent: oscillators, products
    with a cosine, user systems). On h = dt / 2^k with ||F h|| <= 1/2 both are summed as series,
    A = sum_j (F h)^j / j! and Q = sum_p G_p h^{p+1} / (p + 1) with G_0 = W, G_p = (F G_{p-1} +
    G_{p-1} F^T) / p (the Taylor coefficients of e^{Fs} W e^{F^T s}), until every entry has settled,
    so a Q[0, 0] of order h^5 keeps its relative digits; then k doublings Q <- A Q A^T + Q,
    A <- A A add positive semi-definite parts (no subtraction of nearly equal covariances). The
    state is first rescaled by ``scale`` (the stationary standard deviations), which balances a
    companion drift; derivatives (ddrift, ddiffusion: (P, d, d)) follow every step exactly.

    Many nearly equal gaps (jittered timestamps: every gap distinct) are chained without derivatives:
    in increasing order, a gap u within CHAIN_SPREAD u of the previous one, u' = u - delta, is
    A(u) = A(u') A(delta), Q(u) = A(delta) Q(u') A(delta)^T + Q(delta), again sums of positive
    semi-definite parts, with (A, Q)(delta) from a short series (:func:`_chain_link`); about a quarter of
    the products of a full series for the RBF's 9 states.

    Shapes: gaps (U,); a_out, q_out (U, d, d); da_out, dq_out (P, U, d, d) (unused unless with_grad).
    """
    d = drift.shape[0]
    num = ddrift.shape[0] if with_grad else 0
    f = np.empty((d, d))
    w = np.empty((d, d))
    df = np.empty((num, d, d))
    dw = np.empty((num, d, d))
    for i in range(d):
        for j in range(d):
            f[i, j] = drift[i, j] * scale[j] / scale[i]
            w[i, j] = diffusion[i, j] / (scale[i] * scale[j])
            for g in range(num):
                df[g, i, j] = ddrift[g, i, j] * scale[j] / scale[i]
                dw[g, i, j] = ddiffusion[g, i, j] / (scale[i] * scale[j])
    norm = 0.0
    for i in range(d):
        row = 0.0
        for j in range(d):
            row += abs(f[i, j])
        norm = max(norm, row)
    order = np.argsort(gaps) if not with_grad else np.arange(gaps.shape[0])
    minimum = series_saturation(f, w) if not with_grad else 0
    a = np.eye(d)  # (A, Q) of the previous gap in the order, updated in place along a chain
    q = np.zeros((d, d))
    work = np.empty((7, d, d))
    row_lo, row_hi = np.full(d, d), np.zeros(d, dtype=np.int64)  # F's non-zero columns, row by row
    for i in range(d):
        for j in range(d):
            if f[i, j] != 0.0:
                row_lo[i], row_hi[i] = min(row_lo[i], j), max(row_hi[i], j + 1)
    u_prev = -1.0
    links = 0
    for position in range(gaps.shape[0]):
        u = order[position]
        delta = gaps[u] - u_prev
        close = u_prev > 0.0 and links < CHAIN_LINKS and delta <= CHAIN_SPREAD * gaps[u] and norm * delta <= 0.5
        if not with_grad and u_prev >= 0.0 and delta == 0.0:
            pass  # the same gap again
        elif not with_grad and close:
            _chain_link(f, w, row_lo, row_hi, delta, minimum, a, q, work)
            links += 1
        else:
            a, q, da, dq = _full_series(f, w, df, dw, norm, gaps[u], num, with_grad)
            links = 0
            for c in range(num):
                for i in range(d):
                    for j in range(d):
                        da_out[c, u, i, j] = da[c, i, j] * scale[i] / scale[j]
                        dq_out[c, u, i, j] = 0.5 * (dq[c, i, j] + dq[c, j, i]) * (scale[i] * scale[j])
            for i in range(d):
                for j in range(i):
                    q[i, j] = q[j, i] = 0.5 * (q[i, j] + q[j, i])
        for i in range(d):
            for j in range(d):
                a_out[u, i, j] = a[i, j] * scale[i] / scale[j]
                q_out[u, i, j] = q[i, j] * (scale[i] * scale[j])  # one product: exactly symmetric
        u_prev = gaps[u]


@njit(cache=True, nogil=True, error_model="numpy")
def _full_series(f, w, df, dw, norm, gap, num, with_grad):
    """(A, Q, dA, dQ) of one gap by the series on gap / 2^k and k doublings (see :func:`discretise_series`)."""
    d = f.shape[0]
    h = gap
    doublings = 0
    while norm * h > 0.5:
        h *= 0.5
        doublings += 1
    a = np.eye(d)
    term = np.eye(d)
    g_p = w.copy()
    q = w * h
    da = np.zeros((num, d, d))
    dterm = np.zeros((num, d, d))
    dg = dw.copy()
    dq = dw * h
    power = h
    for p in range(1, 60):
        for c in range(num):  # derivatives first: they use the previous terms
            dterm[c] = (mm(dterm[c], f) + mm(term, df[c])) * (h / p)
            dg[c] = (mm(df[c], g_p) + mm(f, dg[c]) + mmt(dg[c], f) + mmt(g_p, df[c])) / p
        term = mm(term, f) * (h / p)
        g_p = (mm(f, g_p) + mmt(g_p, f)) / p
        power *= h
        q_term = g_p * (power / (p + 1))
        a += term
        q += q_term
        for c in range(num):
            da[c] += dterm[c]
            dq[c] += dg[c] * (power / (p + 1))
        if p >= 2 * d + 2 and settled(term, a) and settled(q_term, q):
            break
    for _ in range(doublings):
        if with_grad:
            for c in range(num):
                left = mm(da[c], q)
                dq[c] = dq[c] + mmt(left, a) + mmt(mm(a, dq[c]), a) + mmt(mm(a, q), da[c])
                da[c] = mm(da[c], a) + mm(a, da[c])
        q = mmt(mm(a, q), a) + q
        a = mm(a, a)
    return a, q, da, dq
