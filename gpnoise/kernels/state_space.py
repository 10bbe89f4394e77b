"""State-space (linear SDE) forms and their one exact discretisation.

A kernel k(tau) has an exact state-space form when the process it describes is

    ds = drift @ s dt + d beta,      Cov(d beta) = diffusion dt,
    v(t) = observation @ s(t) + e(t),   e white with variance ``white_variance``,

started in its stationary distribution s ~ N(0, stationary_cov). Then
k(tau) = observation @ expm(drift tau) @ stationary_cov @ observation + white_variance * delta(tau).

Discretisation. The Matern family, the continuous-time motion models, and sums and products of
them are block diagonal with blocks whose drift is F = -lambda I + N with N nilpotent (N^K = 0).
Then, exactly,

    A(dt) = exp(-lambda dt) sum_{j<K} (N dt)^j / j!,
    Q(dt) = int_0^dt e^{F s} W e^{F^T s} ds = sum_{p<2K-1} gamma_p(dt) G_p,
    G_p   = sum_{i+j=p} N^i W (N^j)^T / (i! j!),    gamma_p(dt) = int_0^dt s^p e^{-2 lambda s} ds,

with W the diffusion. gamma_p is a lower incomplete gamma function, evaluated by its series
(for small 2 lambda dt) or by its complement (for large), so no step subtracts nearly
equal numbers: the textbook Q = P_inf - A P_inf A^T loses every digit of Q[0, 0] ~ dt^5 of
a Matern-5/2 below dt/l ~ 1e-3, this does not. Derivatives with respect to parameters come
from the same sums (d gamma_p / d lambda = -2 gamma_{p+1}). The oscillatory fitting families have
closed forms of their own (the SHO: :func:`sho_unit_step`, derivatives by complex steps; a Matern
times a cosine: the Matern's closed form (x) a rotation). Any other drift
is discretised by its Taylor series on dt / 2^k followed by k doublings of (A, Q) (the general
path: :func:`discretise_series`), which adds positive semi-definite parts and never subtracts.

Sources: Hartikainen & Sarkka (2010), "Kalman filtering and smoothing solutions to temporal
Gaussian process regression models"; Sarkka & Solin (2019), "Applied Stochastic
Differential Equations", ch. 6 and 12; Van Loan (1978), "Computing integrals involving the
matrix exponential".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numba import njit

from gpnoise._arrays import read_only
from gpnoise._compiled import compiled_version

#: Matern order index -> sqrt(2 nu): 0 = nu 1/2 (exponential), 1 = nu 3/2, 2 = nu 5/2.
MATERN_SCALE = (1.0, math.sqrt(3.0), math.sqrt(5.0))


@njit(cache=True, nogil=True, error_model="numpy")
def matern_unit(order, lam):
    """N = drift + lambda I, W / variance and P_inf / variance of a Matern-(order + 1/2), and their
    derivatives in lambda. Drift: companion form with characteristic polynomial (x + lambda)^d.

    Returns n, dn, w, dw, p, dp, each (d, d) with d = order + 1.
    """
    d = order + 1
    n = np.zeros((d, d))
    dn = np.zeros((d, d))
    w = np.zeros((d, d))
    dw = np.zeros((d, d))
    p = np.zeros((d, d))
    dp = np.zeros((d, d))
    p[0, 0] = 1.0
    if order == 0:  # ds = -lambda s dt + dbeta, q = 2 variance lambda
        w[0, 0] = 2.0 * lam
        dw[0, 0] = 2.0
    elif order == 1:  # drift [[0, 1], [-l^2, -2 l]]
        n[0, 0], n[0, 1], n[1, 0], n[1, 1] = lam, 1.0, -lam * lam, -lam
        dn[0, 0], dn[1, 0], dn[1, 1] = 1.0, -2.0 * lam, -1.0
        w[1, 1], dw[1, 1] = 4.0 * lam**3, 12.0 * lam**2
        p[1, 1], dp[1, 1] = lam * lam, 2.0 * lam
    else:  # drift [[0, 1, 0], [0, 0, 1], [-l^3, -3 l^2, -3 l]]
        n[0, 0], n[0, 1], n[1, 1], n[1, 2] = lam, 1.0, lam, 1.0
        n[2, 0], n[2, 1], n[2, 2] = -(lam**3), -3.0 * lam * lam, -2.0 * lam
        dn[0, 0], dn[1, 1], dn[2, 0], dn[2, 1], dn[2, 2] = 1.0, 1.0, -3.0 * lam * lam, -6.0 * lam, -2.0
        w[2, 2], dw[2, 2] = 16.0 / 3.0 * lam**5, 80.0 / 3.0 * lam**4
        kappa = lam * lam / 3.0
        p[0, 2] = p[2, 0] = -kappa
        p[1, 1] = kappa
        p[2, 2] = lam**4
        dp[0, 2] = dp[2, 0] = -2.0 * lam / 3.0
        dp[1, 1] = 2.0 * lam / 3.0
        dp[2, 2] = 4.0 * lam**3
    return n, dn, w, dw, p, dp


@njit(cache=True, nogil=True, error_model="numpy")
def matern_params(order, variance, lengthscale):
    """The Matern block with its derivatives in (variance, lengthscale).

    Returns lam, n, w, p (each (d, d)) and dlam (2,), dn, dw, dp (each (2, d, d)).
    """
    lam = MATERN_SCALE[order] / lengthscale
    n, dn_lam, w1, dw1, p1, dp1 = matern_unit(order, lam)
    dlam_dl = -lam / lengthscale
    d = order + 1
    dlam = np.zeros(2)
    dlam[1] = dlam_dl
    w = np.empty((d, d))
    p = np.empty((d, d))
    dn = np.zeros((2, d, d))
    dw = np.zeros((2, d, d))
    dp = np.zeros((2, d, d))
    # Element loops, not array expressions: numba compiles a shape check with a formatted error
    # message for every array assignment, which took most of this function's 10 s compile.
    for i in range(d):
        for j in range(d):
            w[i, j] = variance * w1[i, j]
            p[i, j] = variance * p1[i, j]
            dn[1, i, j] = dn_lam[i, j] * dlam_dl
            dw[0, i, j] = w1[i, j]
            dw[1, i, j] = variance * dw1[i, j] * dlam_dl
            dp[0, i, j] = p1[i, j]
            dp[1, i, j] = variance * dp1[i, j] * dlam_dl
    return lam, n, w, p, dlam, dn, dw, dp


@njit(cache=True, nogil=True, error_model="numpy")
def _mm(a, b):
    """a @ b for small dense matrices."""
    out = np.zeros((a.shape[0], b.shape[1]))
    _mm_add(a, b, 1.0, out)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _mm_add(a, b, scale, out):
    """out += scale a @ b for small dense matrices (in place: no temporary, no array expression)."""
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            aik = scale * a[i, k]
            if aik != 0.0:
                for j in range(b.shape[1]):
                    out[i, j] += aik * b[k, j]


@njit(cache=True, nogil=True, error_model="numpy")
def _mmt_add(a, b, out):
    """out += a @ b.T for small dense matrices."""
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            total = 0.0
            for k in range(a.shape[1]):
                total += a[i, k] * b[j, k]
            out[i, j] += total


#: A typed zero offset for :func:`_place2` / :func:`_place3`: a literal 0 from compiled code makes
#: numba compile a separate version for the constant.
_ZERO = np.int64(0)
_TWO = np.int64(2)
#: _empty_model's ``written`` flag, as numpy scalars: a Python bool literal would compile a version per value.
_WRITTEN, _ZEROED = np.bool_(True), np.bool_(False)


@njit(cache=True, nogil=True, error_model="numpy")
def _place2(dst, src, row, col, scale):
    """dst[row:row + a, col:col + b] = scale src for src (a, b): element loops, because numba compiles
    every array assignment with a shape check that formats its error message (seconds each)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[row + i, col + j] = scale * src[i, j]


@njit(cache=True, nogil=True, error_model="numpy")
def _place3(dst, src, row, col, scale):
    """:func:`_place2` for each of the U leading entries: dst (U, ., .), src (U, a, b)."""
    for u in range(src.shape[0]):
        for i in range(src.shape[1]):
            for j in range(src.shape[2]):
                dst[u, row + i, col + j] = scale * src[u, i, j]


@njit(cache=True, nogil=True, error_model="numpy")
def nilpotent_parts(n, w, order, dn, dw):
    """Gap-independent pieces of the closed form for nilpotency index K = ``order``.

    Returns powers (K, d, d) = N^j / j!, g (2K - 1, d, d) = G_p, and their derivatives for the
    P parameters of dn, dw (P, d, d): dpowers (P, K, d, d), dg (P, 2K - 1, d, d).
    """
    d = n.shape[0]
    num = dn.shape[0]
    powers = np.zeros((order, d, d))
    dpowers = np.zeros((num, order, d, d))
    for i in range(d):
        powers[0, i, i] = 1.0
    for j in range(1, order):
        _mm_add(powers[j - 1], n, 1.0 / j, powers[j])
        for g in range(num):  # d(N^j / j!) = (d(N^{j-1}/(j-1)!) N + N^{j-1}/(j-1)! dN) / j
            _mm_add(dpowers[g, j - 1], n, 1.0 / j, dpowers[g, j])
            _mm_add(powers[j - 1], dn[g], 1.0 / j, dpowers[g, j])
    gs = np.zeros((2 * order - 1, d, d))
    dgs = np.zeros((num, 2 * order - 1, d, d))
    for i in range(order):
        left = _mm(powers[i], w)
        for j in range(order):
            _mmt_add(left, powers[j], gs[i + j])
            for g in range(num):
                _mmt_add(_mm(dpowers[g, i], w), powers[j], dgs[g, i + j])
                _mmt_add(_mm(powers[i], dw[g]), powers[j], dgs[g, i + j])
                _mmt_add(left, dpowers[g, j], dgs[g, i + j])
    return powers, gs, dpowers, dgs


#: 1 / k for k < 128 (entry 0 unused), a constant of the compiled series below.
_RECIPROCALS = 1.0 / np.maximum(np.arange(128.0), 1.0)
#: S_n(x) = sum_j c[n, j] x^j with c[n, j] = n! / (n + j)!: its first SERIES_TERMS terms for n <= 16, summed
#: as a fixed polynomial while x < _SERIES_FIXED_BELOW[n], where the first term left out,
#: c[n, SERIES_TERMS] x^SERIES_TERMS, is below 1e-17 of the sum (which is at least 1): x < 0.70 for n = 1.
SERIES_TERMS = 16
_SERIES_COEFFICIENTS = np.array(
    [[math.factorial(n) / math.factorial(n + j) for j in range(SERIES_TERMS)] for n in range(17)]
)
_SERIES_FIXED_BELOW = np.array(
    [(1e-17 * math.factorial(n + SERIES_TERMS) / math.factorial(n)) ** (1.0 / SERIES_TERMS) for n in range(17)]
)


@njit(cache=True, nogil=True, error_model="numpy")
def _series_fixed(c, n, x):
    """sum_j c[n, j] x^j over SERIES_TERMS = 16 terms by Estrin's scheme: a tree of depth 4, not a chain
    of 16 dependent steps (the gamma moments' series at 2x the speed of the term-by-term loop). Indexed,
    not a row view: a view made per gap costs reference counting."""
    x2 = x * x
    x4 = x2 * x2
    a0, a1, a2, a3 = c[n, 0] + x * c[n, 1], c[n, 2] + x * c[n, 3], c[n, 4] + x * c[n, 5], c[n, 6] + x * c[n, 7]
    a4, a5 = c[n, 8] + x * c[n, 9], c[n, 10] + x * c[n, 11]
    a6, a7 = c[n, 12] + x * c[n, 13], c[n, 14] + x * c[n, 15]
    low = (a0 + x2 * a1) + x4 * (a2 + x2 * a3)
    high = (a4 + x2 * a5) + x4 * (a6 + x2 * a7)
    return low + (x4 * x4) * high


#: Inlined (numba IR) into the Matern loop, where its moments then stay out of memory: 1.6x faster per gap.
@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def gamma_moments(lam, dt, top, out):
    """out[p] = int_0^dt s^p exp(-2 lam s) ds for p = 0..top, accurate for every lam dt >= 0.

    With x = 2 lam dt and S_n(x) = sum_j x^j n! / (n + j)!, gamma_p = e^{-x} dt^{p+1} / (p + 1)
    S_{p+1}(x): every term positive. While x < p + 2, S is summed (for the top p: 16 terms by a
    fixed polynomial for x below about 0.7-2, else term by term to 1e-17) and recurred down,
    S_n = 1 + x S_{n+1} / (n + 1), adding positive terms; otherwise
    gamma_p = p! / (2 lam)^{p+1} (1 - e^{-x} sum_{k<=p} x^k / k!), whose bracket is at least
    about 1/2, so nothing cancels. Returns exp(-lam dt), the block's decay over the gap.
    """
    x = 2.0 * lam * dt
    half = math.exp(-lam * dt)
    decay = half * half
    split = top + 1 if x >= top + 3.0 else max(0, math.ceil(x - 2.0))  # p < split: complement, else series
    partial = 0.0
    term = 1.0
    factorial = 1.0
    scale = 1.0 / (2.0 * lam) if split > 0 else 0.0
    power = scale
    for p in range(split):
        if p > 0:
            term *= x / p
            factorial *= p
            power *= scale
        partial += term
        out[p] = factorial * power * (1.0 - decay * partial)
    if split > top:
        return half
    n = top + 1
    if n < _SERIES_FIXED_BELOW.size and x < _SERIES_FIXED_BELOW[n]:
        series = _series_fixed(_SERIES_COEFFICIENTS, n, x)
    else:
        term = 1.0
        series = 1.0
        j = 1
        while term > 1e-17 * series:  # 1 / (n + j) from a table: a multiply, not a division, per term in this chain
            term *= x * (_RECIPROCALS[n + j] if n + j < _RECIPROCALS.size else 1.0 / (n + j))
            series += term
            j += 1
    power = decay * dt
    for _ in range(top):  # dt^(top + 1) by products: pow costs more than a few multiplies
        power *= dt
    for p in range(top, split - 1, -1):
        inverse = _RECIPROCALS[p + 1] if p + 1 < _RECIPROCALS.size else 1.0 / (p + 1)
        out[p] = power * inverse * series
        series = 1.0 + x * series * inverse
        power /= dt
    return half


#: lam dt beyond which exp(-lam dt) underflows to exactly 0 (it does from about 745.2 on).
SATURATED_DECAY = 750.0


def _nilpotent_source(fixed_order: int):
    """:func:`discretise_nilpotent`'s loop, compiled once per ``fixed_order`` (0: the order read from
    ``powers``): the closure's value is a constant to numba, so the small loops of a Matern block of
    order 1-3 unroll (1.4x faster for Matern-3/2 at 10^5 gaps)."""

    def nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad):
        order, d = powers.shape[0], powers.shape[1]
        if fixed_order:
            order = d = fixed_order  # a Matern block's size is its nilpotency index
        num_g = 2 * order - 1
        gam = np.zeros(num_g + 1)
        dt_powers = np.zeros(order)
        top = num_g if with_grad else num_g - 1  # the gradient's d gamma_p / d lambda reads gamma_{p+1}
        for u in range(gaps.shape[0]):
            # past lam dt = 750, exp(-lam dt) is exactly 0 in double precision and so are A and every gamma's
            # decaying part: the gap changes nothing more, and capping it keeps dt^k and the partial sums finite
            dt = gaps[u]
            if lam * dt > SATURATED_DECAY:  # never for a kinematic block (lam 0, or -0.0)
                dt = SATURATED_DECAY / lam
            decay = gamma_moments(lam, dt, top, gam)
            step = 1.0
            for k in range(order):
                dt_powers[k] = step
                step *= dt
            for i in range(d):
                for j in range(d):
                    total = 0.0
                    for k in range(order):
                        total += dt_powers[k] * powers[k, i, j]
                    a_out[u, i, j] = decay * total
                for j in range(i, d):  # one triangle, mirrored: Q exactly symmetric
                    q = 0.0
                    for p in range(num_g):
                        q += gam[p] * gs[p, i, j]
                    q_out[u, i, j] = q
                    q_out[u, j, i] = q
            if with_grad:
                for g in range(dlam.shape[0]):
                    for i in range(d):
                        for j in range(d):
                            total = 0.0
                            for k in range(order):
                                total += dt_powers[k] * dpowers[g, k, i, j]
                            da_out[g, u, i, j] = decay * total - dlam[g] * dt * a_out[u, i, j]
                        for j in range(i, d):
                            dq = 0.0
                            for p in range(num_g):
                                dq += gam[p] * dgs[g, p, i, j] - 2.0 * dlam[g] * gam[p + 1] * gs[p, i, j]
                            dq_out[g, u, i, j] = dq
                            dq_out[g, u, j, i] = dq

    return compiled_version(nilpotent, f"order{fixed_order}")


_NILPOTENT = tuple(_nilpotent_source(order) for order in range(4))
_nilpotent_any, _nilpotent_1, _nilpotent_2, _nilpotent_3 = _NILPOTENT


@njit(cache=True, nogil=True, error_model="numpy")
def discretise_nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad):
    """A(dt), Q(dt) (and dA, dQ per parameter) of one nilpotent block for every gap.

    Shapes: gaps (U,); a_out, q_out (U, d, d); da_out, dq_out (P, U, d, d) (unused unless with_grad).
    """
    order = powers.shape[0]
    if order != powers.shape[1] or order > 3:
        _nilpotent_any(lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad)
    elif order == 1:
        _nilpotent_1(lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad)
    elif order == 2:
        _nilpotent_2(lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad)
    else:
        _nilpotent_3(lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad)


@njit(cache=True, nogil=True, error_model="numpy")
def _mmt(a, b):
    """a @ b.T for small dense matrices."""
    out = np.zeros((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            total = 0.0
            for k in range(a.shape[1]):
                total += a[i, k] * b[j, k]
            out[i, j] = total
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _settled(term, total):
    """Whether every entry of a series term is below 1e-17 of its partial sum (or zero)."""
    for i in range(term.shape[0]):
        for j in range(term.shape[1]):
            if term[i, j] != 0.0 and abs(term[i, j]) > 1e-17 * abs(total[i, j]):
                return False
    return True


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
    _mm_add(a_step, q, 1.0, nxt)  # A(delta) Q(u')
    _mm_add(a, a_step, 1.0, fg)  # A(u') A(delta)
    for i in range(d):
        for j in range(d):
            left[i, j] = a_step[j, i]
            a[i, j] = fg[i, j]
    q[:] = 0.0
    _mm_add(nxt, left, 1.0, q)  # A(delta) Q(u') A(delta)^T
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
            dterm[c] = (_mm(dterm[c], f) + _mm(term, df[c])) * (h / p)
            dg[c] = (_mm(df[c], g_p) + _mm(f, dg[c]) + _mmt(dg[c], f) + _mmt(g_p, df[c])) / p
        term = _mm(term, f) * (h / p)
        g_p = (_mm(f, g_p) + _mmt(g_p, f)) / p
        power *= h
        q_term = g_p * (power / (p + 1))
        a += term
        q += q_term
        for c in range(num):
            da[c] += dterm[c]
            dq[c] += dg[c] * (power / (p + 1))
        if p >= 2 * d + 2 and _settled(term, a) and _settled(q_term, q):
            break
    for _ in range(doublings):
        if with_grad:
            for c in range(num):
                left = _mm(da[c], q)
                dq[c] = dq[c] + _mmt(left, a) + _mmt(_mm(a, dq[c]), a) + _mmt(_mm(a, q), da[c])
                da[c] = _mm(da[c], a) + _mm(a, da[c])
        q = _mmt(_mm(a, q), a) + q
        a = _mm(a, a)
    return a, q, da, dq


@njit(cache=True, nogil=True, error_model="numpy")
def sho_params(variance, w0, quality):
    """The stochastically driven damped harmonic oscillator x'' + (w0 / Q) x' + w0^2 x = noise, with
    derivatives in (variance, w0, Q).

    State (x, x'): drift [[0, 1], [-w0^2, -w0 / Q]], P_inf = diag(variance, w0^2 variance), diffusion
    2 w0^3 variance / Q on x' (from F P + P F^T + W = 0). variance = S0 w0 Q in celerite2's terms.
    Returns f, w, p (2, 2) and df, dw, dp (3, 2, 2).
    """
    f = np.array([[0.0, 1.0], [-w0 * w0, -w0 / quality]])
    w = np.zeros((2, 2))
    p = np.zeros((2, 2))
    w[1, 1] = 2.0 * w0**3 * variance / quality
    p[0, 0], p[1, 1] = variance, w0 * w0 * variance
    df = np.zeros((3, 2, 2))
    dw = np.zeros((3, 2, 2))
    dp = np.zeros((3, 2, 2))
    dw[0], dp[0] = w / variance, p / variance
    df[1, 1, 0], df[1, 1, 1] = -2.0 * w0, -1.0 / quality
    dw[1, 1, 1] = 6.0 * w0 * w0 * variance / quality
    dp[1, 1, 1] = 2.0 * w0 * variance
    df[2, 1, 1] = w0 / quality**2
    dw[2, 1, 1] = -2.0 * w0**3 * variance / quality**2
    return f, w, p, df, dw, dp


#: The SHO's step and its two helpers are compiled twice, for real arguments and for the complex step of
#: its derivatives, so they are not cached on disk themselves: numba keeps one function's versions in one
#: cache index, which two processes compiling from a cold cache at once can cross (the index pointing a
#: version at the other's code; :func:`gpnoise._compiled.compiled_version`). Their cached callers
#: compile them in-process and hold their code.
@njit(nogil=True, error_model="numpy")
def _expm1_neg(z):
    """-(e^{-z} - 1) = 1 - e^{-z} for complex z, by its series where |z| < 1 (no cancellation)."""
    if abs(z) >= 1.0:
        return 1.0 - np.exp(-z)
    total = 0.0 * z
    term = -1.0 + 0.0 * z
    for n in range(1, 30):
        term = -term * z / n
        total += term
        if abs(term) <= 1e-18 * abs(total):
            break
    return total


#: Terms of the SHO's near-critical series: with |kappa dt^2| <= 1 the n-th is below 4^n / (2n)! of the first.
SHO_SERIES_TERMS = 12


@njit(nogil=True, error_model="numpy")  # not cached: see the note above _expm1_neg
def _even_moments(a, dt, out):
    """out[n] = int_0^dt s^{2n} e^{-2 a s} ds for n = 1..len(out) - 1 (out[0] unused), complex a with
    |2 a dt| < 4: gamma_p = e^{-x} dt^{p+1} / (p + 1) S_{p+1}(x), x = 2 a dt, S_k = sum_j x^j k! / (k + j)!
    summed once at the top and recurred down, S_k = 1 + x S_{k+1} / (k + 1) (positive terms for real x)."""
    x = 2.0 * a * dt
    top = 2 * (out.shape[0] - 1)
    term = 1.0 + 0.0 * x
    series = term
    for j in range(1, 80):
        term = term * x / (top + 1 + j)
        series += term
        if abs(term) <= 1e-18 * abs(series):
            break
    power = np.exp(-x) * dt ** (top + 1)  # e^{-x} dt^{p+1}, divided by dt as p falls
    for p in range(top, 1, -1):  # series = S_{p+1}
        if p % 2 == 0:
            out[p // 2] = power / (p + 1) * series
        series = 1.0 + x * series / (p + 1)
        power /= dt


@njit(nogil=True, error_model="numpy")  # not cached: see the note above _expm1_neg
def sho_unit_step(w0, quality, dt, trans, proc, moments):
    """A(dt) and Q(dt) / variance of the SHO in closed form (complex arguments give complex-step
    derivatives: every branch is chosen on real parts and every operation is analytic).

    With a = w0 / (2 Q), kappa = a^2 - w0^2, M = F + a I (M^2 = kappa I), C = cosh(sqrt(kappa) dt) and
    S = sinh(sqrt(kappa) dt) / sqrt(kappa) (cos and sin / eta when underdamped, series in kappa dt^2
    near critical damping): A = e^{-a dt} (C I + S M). Q = q [[J, E], [E, g0 - w0^2 J - 2 a E]] with
    q = 2 w0^3 / Q, J = int_0^dt e^{-2as} S(s)^2 ds, E = e^{-2a dt} S(dt)^2 / 2, g0 = (1 - e^{-2a dt}) / (2a),
    each a sum of non-negative terms or a difference bounded away from cancellation; once the slowest
    decay rate r has r dt >= 1, Q = P_inf - A P_inf A^T loses at most a factor 1.2.
    Fills trans, proc (2, 2) with A and Q (complex); moments (SHO_SERIES_TERMS + 1,) complex scratch.
    """
    a = w0 / (2.0 * quality)
    kappa = a * a - w0 * w0
    x = kappa * dt * dt
    if abs(x.real) <= 1.0:
        c = 1.0 + 0.0 * x
        s = 1.0 + 0.0 * x
        term = 1.0 + 0.0 * x
        for n in range(1, 16):
            term = term * x / ((2 * n - 1) * (2 * n))
            c += term
            s += term / (2 * n + 1)
            if abs(term) <= 1e-18:
                break
        decay = np.exp(-a * dt)
        ct, st = decay * c, decay * s * dt
        slow = w0 * w0 / (a + np.sqrt(kappa)) if kappa.real > 0 else a
    elif x.real > 0:
        eta = np.sqrt(kappa)
        slow = w0 * w0 / (a + eta)  # a - eta without cancellation
        e1, e2 = np.exp(-slow * dt), np.exp(-(a + eta) * dt)
        ct, st = 0.5 * (e1 + e2), 0.5 * (e1 - e2) / eta
    else:
        eta = np.sqrt(-kappa)
        decay = np.exp(-a * dt)
        ct, st = decay * np.cos(eta * dt), decay * np.sin(eta * dt) / eta
        slow = a
    trans[0, 0], trans[0, 1] = ct + a * st, st
    trans[1, 0], trans[1, 1] = -w0 * w0 * st, ct - a * st
    if slow.real * dt >= 1.0:
        p11 = w0 * w0
        for i in range(2):
            for j in range(2):
                proc[i, j] = (1.0 if i == j == 0 else 0.0) + (p11 if i == j == 1 else 0.0)
                proc[i, j] -= trans[i, 0] * trans[j, 0] + trans[i, 1] * p11 * trans[j, 1]
        return
    q = 2.0 * w0**3 / quality
    g0 = _expm1_neg(2.0 * a * dt) / (2.0 * a)
    e = 0.5 * st * st
    if abs(x.real) <= 1.0:  # S^2 = sum_{n>=1} 4^n kappa^{n-1} s^{2n} / (2 (2n)!)
        _even_moments(a, dt, moments)
        j_int = 0.0 * x
        coef = 1.0 + 0.0 * x
        for n in range(1, SHO_SERIES_TERMS + 1):
            coef = coef * 4.0 / ((2 * n - 1) * (2 * n)) * (kappa if n > 1 else 1.0)
            j_int += 0.5 * coef * moments[n]
    elif x.real > 0:
        eta = np.sqrt(kappa)
        fast = a + eta
        j_int = (_expm1_neg(2.0 * slow * dt) / (2.0 * slow) + _expm1_neg(2.0 * fast * dt) / (2.0 * fast) - 2.0 * g0) / (
            4.0 * kappa
        )
    else:
        eta = np.sqrt(-kappa)
        decay2 = np.exp(-2.0 * a * dt)
        ic = (2.0 * a - decay2 * (2.0 * a * np.cos(2.0 * eta * dt) - 2.0 * eta * np.sin(2.0 * eta * dt))) / (
            4.0 * w0 * w0
        )
        j_int = (g0 - ic) / (2.0 * eta * eta)
    proc[0, 0] = q * j_int
    proc[0, 1] = proc[1, 0] = q * e
    proc[1, 1] = q * (g0 - w0 * w0 * j_int - 2.0 * a * e)


@njit(cache=True, nogil=True, error_model="numpy")
def discretise_sho(variance, w0, quality, gaps, a_out, q_out, da_out, dq_out, with_grad):
    """The SHO's A, Q per gap with derivatives in (variance, w0, Q): Q's by a complex step of 1e-20
    relative (exact to rounding: no difference is taken), w0's from the same A and Q by the time
    rescaling (below), so one complex evaluation a gap. Shapes as :func:`discretise_series` (P = 3)."""
    if not with_grad:  # the same closed form in real arithmetic
        real_trans, real_proc = np.empty((2, 2)), np.empty((2, 2))
        real_moments = np.empty(SHO_SERIES_TERMS + 1)
        for u in range(gaps.shape[0]):
            sho_unit_step(w0, quality, gaps[u], real_trans, real_proc, real_moments)
            a_out[u] = real_trans
            q_out[u] = variance * real_proc
        return
    step = 1e-20
    trans = np.empty((2, 2), dtype=np.complex128)
    proc = np.empty((2, 2), dtype=np.complex128)
    moments = np.empty(SHO_SERIES_TERMS + 1, dtype=np.complex128)
    a, qn, move = np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2))
    diffusion = 2.0 * w0**3 / quality  # W[1, 1] / variance
    for u in range(gaps.shape[0]):
        dt = gaps[u]
        sho_unit_step(w0 + 0j, quality + 1j * step * quality, dt, trans, proc, moments)
        for i in range(2):
            for j in range(2):
                a[i, j], qn[i, j] = trans[i, j].real, proc[i, j].real
                a_out[u, i, j] = a[i, j]
                q_out[u, i, j] = variance * qn[i, j]
                da_out[0, u, i, j] = 0.0
                dq_out[0, u, i, j] = qn[i, j]
                da_out[2, u, i, j] = trans[i, j].imag / (step * quality)
                dq_out[2, u, i, j] = variance * proc[i, j].imag / (step * quality)
        # w0 by the time rescaling x = T y, T = diag(1, w0), y a unit-frequency SHO in u = w0 t:
        # A = T A_1(w0 dt) T^-1 and Q = variance T Q_1(w0 dt) T give, with E = diag(0, 1 / w0),
        # dA/dw0 = E A - A E + (dt / w0) F A and dQ/dw0 = E Q + Q E + (dt / w0) A W A^T (dQ_1/du = A_1 W_1 A_1^T).
        rate = dt / w0
        for j in range(2):  # F A, F = [[0, 1], [-w0^2, -w0 / Q]]
            move[0, j] = a[1, j]
            move[1, j] = -w0 * w0 * a[0, j] - w0 / quality * a[1, j]
        for i in range(2):
            for j in range(2):
                da = rate * move[i, j] + ((a[i, j] if i == 1 else 0.0) - (a[i, j] if j == 1 else 0.0)) / w0
                dq = rate * diffusion * a[i, 1] * a[j, 1] + qn[i, j] * ((i == 1) + (j == 1)) / w0
                da_out[1, u, i, j] = da
                dq_out[1, u, i, j] = variance * dq


@njit(cache=True, nogil=True, error_model="numpy")
def _matern_cosine(order, variance, lengthscale, period, gaps, trans, proc, p0, dtrans, dproc, dp0, with_grad):
    """A Matern-(order + 1/2) block times cos(2 pi tau / period), exactly: the product's drift is the
    Kronecker sum F_m (+) omega J (J the rotation generator) with diffusion W_m (x) I_2, and the two
    commute, so A = A_m (x) R(omega dt) and Q = Q_m (x) I_2, with A_m, Q_m the Matern closed form;
    P_inf = P_m (x) I_2. Fills the (U, 2d, 2d) outputs and their derivatives in (variance,
    lengthscale, period) (dtrans, dproc: (3, U, 2d, 2d); dp0 (3, 2d, 2d))."""
    d = order + 1
    lam, n, w, p, dlam, dn, dw, dp = matern_params(order, variance, lengthscale)
    powers, gs, dpowers, dgs = nilpotent_parts(n, w, d, dn, dw)
    unique = gaps.shape[0]
    a_m = np.zeros((unique, d, d))
    q_m = np.zeros((unique, d, d))
    da_m = np.zeros((2, unique, d, d))
    dq_m = np.zeros((2, unique, d, d))
    discretise_nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, a_m, q_m, da_m, dq_m, with_grad)
    omega = 2.0 * math.pi / period
    domega = -omega / period
    for i in range(d):
        for j in range(d):
            for c in range(2):
                p0[2 * i + c, 2 * j + c] = p[i, j]
                dp0[0, 2 * i + c, 2 * j + c] = dp[0, i, j]
                dp0[1, 2 * i + c, 2 * j + c] = dp[1, i, j]
    for u in range(unique):
        dt = gaps[u]
        cos, sin = math.cos(omega * dt), math.sin(omega * dt)
        rate = dt * domega  # d rotation / d period = rate J R, J R = [[-sin, -cos], [cos, -sin]]
        for i in range(d):
            for j in range(d):
                am = a_m[u, i, j]
                r0, r1 = 2 * i, 2 * i + 1
                c0, c1 = 2 * j, 2 * j + 1
                trans[u, r0, c0], trans[u, r0, c1] = am * cos, -am * sin
                trans[u, r1, c0], trans[u, r1, c1] = am * sin, am * cos
                proc[u, r0, c0] = proc[u, r1, c1] = q_m[u, i, j]
                if with_grad:
                    for g in range(2):
                        dam = da_m[g, u, i, j]
                        dtrans[g, u, r0, c0], dtrans[g, u, r0, c1] = dam * cos, -dam * sin
                        dtrans[g, u, r1, c0], dtrans[g, u, r1, c1] = dam * sin, dam * cos
                        dproc[g, u, r0, c0] = dproc[g, u, r1, c1] = dq_m[g, u, i, j]
                    dtrans[2, u, r0, c0], dtrans[2, u, r0, c1] = -am * sin * rate, -am * cos * rate
                    dtrans[2, u, r1, c0], dtrans[2, u, r1, c1] = am * cos * rate, -am * sin * rate


# --- approximate state-space forms: RBF (spectral Pade), periodic (resonator series) ---------------


def _pade_exp_neg(m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The [m/n] Pade approximant of e^{-x}: (numerator (m+1,), denominator (n+1,)), coefficients from x^0 up.

    Closed form (Baker & Graves-Morris, "Pade approximants", sec. 1.2): for e^z, P_j = (m+n-j)! m! /
    ((m+n)! j! (m-j)!) and Q_j = (m+n-j)! n! / ((m+n)! j! (n-j)!) (-1)^j; here z = -x.
    """
    f = math.factorial
    num = np.array([f(m + n - j) * f(m) / (f(m + n) * f(j) * f(m - j)) * (-1.0) ** j for j in range(m + 1)])
    den = np.array([f(m + n - j) * f(n) / (f(m + n) * f(j) * f(n - j)) for j in range(n + 1)])
    return num, den


def _stable_factor(coeffs_x: np.ndarray) -> np.ndarray:
    """Monic b(s) (coefficients from s^0 up) with its roots in the left half-plane and |b(i w)|^2
    proportional to p(w^2 / 2), p given by ``coeffs_x`` (x^0 up), positive for x >= 0."""
    degree = coeffs_x.size - 1
    in_s = np.zeros(2 * degree + 1)
    in_s[::2] = coeffs_x * (-0.5) ** np.arange(degree + 1)  # x = w^2 / 2 = -s^2 / 2
    roots = np.roots(in_s[::-1])
    stable = roots[roots.real < 0.0]
    if stable.size != degree:
        raise ValueError("the spectral polynomial has roots on the imaginary axis")
    return np.real(np.poly(stable))[::-1].copy()


def balanced_form(drift: np.ndarray, diffusion: np.ndarray, observation: np.ndarray):
    """(F, W, h) of the same process in coordinates where P_inf = I, scaled to k(0) = 1, and F in
    real Schur form (quasi-upper-triangular).

    With P_inf = L L^T the state L^{-1} s has identity covariance; a companion form's P_inf spans
    many decades (cond ~1e8 at order 9), the balanced one none, so the core's covariances stay well
    conditioned. An orthogonal change of basis keeps P_inf = I; the Schur basis makes F, and so every
    A(dt) = e^{F dt}, zero below its first subdiagonal (exactly: products of such matrices keep the
    zeros), which the core's prediction skips (about half its work at 9 states)."""
    p = scipy.linalg.solve_continuous_lyapunov(drift, -diffusion)
    chol = np.linalg.cholesky(0.5 * (p + p.T))
    inv = np.linalg.inv(chol)
    f, rotation = scipy.linalg.schur(inv @ drift @ chol, output="real")
    f = np.triu(f, -1)  # LAPACK's zeros below the subdiagonal, made exact
    h = observation @ chol @ rotation
    variance = float(h @ h)
    w = -(f + f.T)  # F I + I F^T + W = 0
    return np.ascontiguousarray(f), np.ascontiguousarray(w), h / math.sqrt(variance)


#: State dimensions the spectral RBF approximation is offered at.
RBF_ORDERS = range(3, 13)


def rbf_unit_form(order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The RBF k(tau) = exp(-tau^2 / 2) (unit variance, lengthscale 1) approximated by a state of
    ``order`` dimensions: S(w) = sqrt(2 pi) e^{-w^2/2} with e^{-x} (x = w^2 / 2) replaced by its
    [2/order] Pade approximant, spectrally factorised (Hartikainen & Sarkka 2010 use the Taylor
    series of e^{x}, the [0/order] approximant; the [2/order] one reaches 1e-4 at order 9 against 11),
    renormalised to k(0) = 1 and balanced (P_inf = I). Returns F, W (order, order), h (order,).
    """
    num, den = _pade_exp_neg(2, order)
    a = _stable_factor(den)
    b = _stable_factor(num)
    drift = np.zeros((order, order))
    drift[:-1, 1:] = np.eye(order - 1)
    drift[-1] = -a[:-1]
    diffusion = np.zeros((order, order))
    diffusion[-1, -1] = 1.0
    observation = np.zeros(order)
    observation[: b.size] = b  # v = b(d/dt) x with a(d/dt) x = white noise
    return balanced_form(drift, diffusion, observation)


@njit(cache=True, nogil=True, error_model="numpy")
def unit_scaled_model(f, w, variance, lengthscale, gaps, trans, proc, dtrans, dproc, with_grad):
    """A process whose form in time units of its lengthscale is fixed (F, W with P_inf = I):
    A(dt) = A_1(dt / l), Q(dt) = variance Q_1(dt / l), P_inf = variance I, by the general series.

    Derivatives (slot 0 variance, 1 lengthscale) from d A_1(u) / du = F A_1 and d Q_1 / du = A_1 W A_1^T
    at u = dt / l, du / dl = -u / l. Shapes: trans, proc (U, d, d); dtrans, dproc (2, U, d, d).
    """
    d = f.shape[0]
    unique = gaps.shape[0]
    u = gaps / lengthscale
    none = np.zeros((0, d, d))
    empty = np.zeros((0, unique, d, d))
    a = np.empty((unique, d, d))
    q = np.empty((unique, d, d))
    # np.bool_, not the literal False, so numba compiles one version of the callee (not one per constant)
    discretise_series(f, w, np.ones(d), none, none, u, a, q, empty, empty, np.bool_(False))
    _place3(trans, a, _ZERO, _ZERO, 1.0)
    _place3(proc, q, _ZERO, _ZERO, variance)
    if with_grad:
        _place3(dproc[0], q, _ZERO, _ZERO, 1.0)
        for k in range(unique):
            rate = -u[k] / lengthscale
            _place2(dtrans[1, k], _mm(f, a[k]), _ZERO, _ZERO, rate)
            _place2(dproc[1, k], _mmt(_mm(a[k], w), a[k]), _ZERO, _ZERO, variance * rate)


@njit(cache=True, nogil=True, error_model="numpy")
def periodic_weights(x, harmonics, weights, dweights):
    """Weights of the resonator series e^{x (cos theta - 1)} ~ sum_{j<=J} c_j cos(j theta) and d/dx.

    c_0 = I_0(x) e^{-x}, c_j = 2 I_j(x) e^{-x} (the modified Bessel functions), renormalised over
    j <= J = ``harmonics`` so they sum to 1 (the truncated kernel keeps k(0)). I_j e^{-x} come from
    Miller's backward recurrence I_{j-1} = I_{j+1} + (2 j / x) I_j normalised by I_0 + 2 sum I_j = e^x,
    which is stable for every x > 0; d(I_j e^{-x})/dx = (I_{j-1} + I_{j+1}) / 2 e^{-x} - I_j e^{-x}.
    Source: Solin & Sarkka (2014), "Explicit link between periodic covariance functions and state
    space models". Shapes: weights, dweights (J + 1,).
    """
    top = harmonics + 30 + int(12.0 * math.sqrt(x))
    ive = np.zeros(top + 2)
    ive[top] = 1.0
    for j in range(top, 0, -1):
        ive[j - 1] = ive[j + 1] + (2.0 * j / x) * ive[j]
        if ive[j - 1] > 1e200:  # rescale; the normalisation below removes the factor
            for i in range(j - 1, top + 2):
                ive[i] *= 1e-200
    total = ive[0]
    for j in range(1, top + 1):
        total += 2.0 * ive[j]
    for j in range(top + 2):
        ive[j] /= total
    c_sum = 0.0
    dc_sum = 0.0
    c = np.zeros(harmonics + 1)
    dc = np.zeros(harmonics + 1)
    for j in range(harmonics + 1):
        below = ive[1] if j == 0 else ive[j - 1]
        factor = 1.0 if j == 0 else 2.0
        c[j] = factor * ive[j]
        dc[j] = factor * (0.5 * (below + ive[j + 1]) - ive[j])
        c_sum += c[j]
        dc_sum += dc[j]
    for j in range(harmonics + 1):
        weights[j] = c[j] / c_sum
        dweights[j] = dc[j] / c_sum - c[j] * dc_sum / (c_sum * c_sum)


@njit(cache=True, nogil=True, error_model="numpy")
def periodic_model(harmonics, variance, gamma, period, lengthscale, gaps, trans, proc, h, p0, dtrans, dproc, dp0,
                   with_grad):  # fmt: skip
    """The periodic kernel variance exp(-gamma sin^2(pi tau / period)) by J = ``harmonics`` resonators,
    times exp(-tau / lengthscale) when ``lengthscale`` is finite (the quasi-periodic kernel).

    State: c_0 (one coordinate), then (a_j, b_j) per harmonic j, rotating at j omega (omega = 2 pi /
    period) and, with a decay, each coordinate an Ornstein-Uhlenbeck process of that lengthscale:
    A_j = e^{-dt/l} R(j omega dt), Q_j = variance w_j (1 - e^{-2 dt/l}) I (zero without decay),
    P_inf = variance diag(w_j), h picks the first coordinate of each (w_j: :func:`periodic_weights` at
    x = gamma / 2). MacKay's lengthscale l_p is gamma = 2 / l_p^2. Derivative slots: variance, gamma,
    period, lengthscale. Shapes: trans, proc (U, d, d), d = 2 J + 1; dtrans, dproc (4, U, d, d).
    """
    weights = np.zeros(harmonics + 1)
    dweights = np.zeros(harmonics + 1)
    periodic_weights(0.5 * gamma, harmonics, weights, dweights)
    omega = 2.0 * math.pi / period
    decays = lengthscale < np.inf
    for j in range(harmonics + 1):
        first = 0 if j == 0 else 2 * j - 1
        size = 1 if j == 0 else 2
        h[first] = 1.0
        for c in range(size):
            p0[first + c, first + c] = variance * weights[j]
            dp0[0, first + c, first + c] = weights[j]
            dp0[1, first + c, first + c] = 0.5 * variance * dweights[j]
    for k in range(gaps.shape[0]):
        dt = gaps[k]
        envelope = math.exp(-dt / lengthscale) if decays else 1.0
        spread = _expm1_neg(2.0 * dt / lengthscale) if decays else 0.0  # 1 - e^{-2 dt / l}
        dspread = -2.0 * dt / lengthscale**2 * math.exp(-2.0 * dt / lengthscale) if decays else 0.0
        for j in range(harmonics + 1):
            first = 0 if j == 0 else 2 * j - 1
            size = 1 if j == 0 else 2
            cos, sin = math.cos(j * omega * dt), math.sin(j * omega * dt)
            if size == 1:
                trans[k, first, first] = envelope
            else:
                trans[k, first, first], trans[k, first, first + 1] = envelope * cos, -envelope * sin
                trans[k, first + 1, first], trans[k, first + 1, first + 1] = envelope * sin, envelope * cos
            for c in range(size):
                proc[k, first + c, first + c] = variance * weights[j] * spread
            if with_grad:
                rate = -j * omega * dt / period  # d (j omega dt) / d period
                for c in range(size):
                    dproc[0, k, first + c, first + c] = weights[j] * spread
                    dproc[1, k, first + c, first + c] = 0.5 * variance * dweights[j] * spread
                    if decays:
                        dproc[3, k, first + c, first + c] = variance * weights[j] * dspread
                if size == 2:
                    dtrans[2, k, first, first], dtrans[2, k, first, first + 1] = (
                        -envelope * sin * rate,
                        -envelope * cos * rate,
                    )
                    dtrans[2, k, first + 1, first], dtrans[2, k, first + 1, first + 1] = (
                        envelope * cos * rate,
                        -envelope * sin * rate,
                    )
                if decays:
                    for r in range(size):
                        for c in range(size):
                            dtrans[3, k, first + r, first + c] = trans[k, first + r, first + c] * dt / lengthscale**2


#: Compiled codes of the fitting families' noise models: -1 white, 0..2 Matern-1/2..5/2, then these.
SHO_CODE = 3
EXP_COSINE_CODE = 4
MATERN32_COSINE_CODE = 5
#: Approximate forms (labelled so wherever they appear): the RBF at RBF_FIT_ORDER states, the periodic
#: kernel and the periodic times an exponential (quasi-periodic) at PERIODIC_HARMONICS resonators.
RBF_CODE = 6
PERIODIC_CODE = 7
QUASIPERIODIC_CODE = 8
#: Default error budget of an approximate form: max |k_approx(tau) - k(tau)| / k(0).
DEFAULT_TOL = 1e-4
#: The fitting families' orders, chosen for DEFAULT_TOL: the RBF's over every lengthscale (the error is
#: scale free); the periodic's for gamma up to PERIODIC_GAMMA_MAX (the error grows with gamma).
RBF_FIT_ORDER = 9
PERIODIC_HARMONICS = 7
_RBF_F, _RBF_W, _RBF_H = rbf_unit_form(RBF_FIT_ORDER)


def code_shape(code: int) -> tuple[int, int]:
    """(state dimension, base parameters) of a family code."""
    if code < 0:
        return 0, 1
    if code <= 2:
        return code + 1, 2
    if code == SHO_CODE:
        return 2, 3
    if code <= MATERN32_COSINE_CODE:
        return 2 * (code - 3), 3
    if code == RBF_CODE:
        return RBF_FIT_ORDER, 2
    return 2 * PERIODIC_HARMONICS + 1, 3 if code == PERIODIC_CODE else 4


# One compiled builder per family, chosen in Python by :func:`family_model`: numba compiles only
# the family a fit uses (one builder holding every family compiled all of them, with the core, at
# the first call of any), and every builder returns the same ten array types, so the likelihood
# that consumes them compiles once for all families.


@njit(cache=True, nogil=True, error_model="numpy")
def _gap_arrays(num, d, unique, with_grad, written):
    """The four per-gap arrays of a model, (1, U, d, d) transitions and process covariances and their
    (1, P, U, d, d) sensitivities (U = 0 without ``with_grad``), as views of one zeroed block (the
    transitions and process covariances left uninitialised when ``written``): see :func:`_empty_model`."""
    step = unique * d * d
    sens = num * (unique if with_grad else 0) * d * d
    block = np.empty(2 * step + 2 * sens)
    for i in range(0 if not written else 2 * step, block.size):  # element loops: see _place2
        block[i] = 0.0
    trans = block[:step].reshape((1, unique, d, d))
    proc = block[step : 2 * step].reshape((1, unique, d, d))
    dtrans = block[2 * step : 2 * step + sens].reshape((1, num, unique if with_grad else 0, d, d))
    dproc = block[2 * step + sens :].reshape((1, num, unique if with_grad else 0, d, d))
    return trans, proc, dtrans, dproc


@njit(cache=True, nogil=True, error_model="numpy")
def _empty_model(num, d, unique, with_grad, written):
    """Zeroed model arrays for a family of ``num`` parameters and state dimension d (shapes as
    :func:`family_model`); with ``written`` the transitions and process covariances are left
    uninitialised, for a builder that writes each of their entries (zeroing 10^5 gaps costs a twentieth
    of a likelihood). Their derivatives stay zeroed: a parameter that does not enter them reads zeros.

    The four per-gap arrays are views of one block: one allocation, not four. At 10^5 gaps a gradient's
    arrays are about 25 MB; in four pieces the C library returned them to the system after each evaluation,
    and the next one paid about 6,000 page faults, a third of its time here (glibc keeps freed memory for
    reuse only up to about twice the largest block it has released)."""
    trans, proc, dtrans, dproc = _gap_arrays(num, d, unique, with_grad, written)
    h = np.zeros((1, 1, d))
    if d:
        h[0, 0, 0] = 1.0
    r = np.zeros((1, 1, 1))
    dr = np.zeros((1, num, 1, 1))
    p0 = np.zeros((1, d, d))
    dp0 = np.zeros((1, num, d, d))
    varies = np.zeros(num, dtype=np.bool_)
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _white_model(params, gaps, with_grad):
    model = _empty_model(params.shape[0], _ZERO, gaps.shape[0], with_grad, _ZEROED)
    model[3][0, 0, 0] = params[0]
    model[7][0, 0, 0, 0] = 1.0
    return model


@njit(cache=True, nogil=True, error_model="numpy")
def _matern_model(order, params, gaps, with_grad):
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], order + 1, gaps.shape[0],
                                                                         with_grad, _WRITTEN)  # fmt: skip
    lam, n, w, p, dlam, dn, dw, dp = matern_params(order, params[0], params[1])
    powers, gs, dpowers, dgs = nilpotent_parts(n, w, order + 1, dn, dw)
    discretise_nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, trans[0], proc[0], dtrans[0], dproc[0],
                         with_grad)  # fmt: skip
    _place2(p0[0], p, _ZERO, _ZERO, 1.0)
    _place3(dp0[0], dp, _ZERO, _ZERO, 1.0)
    varies[1] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _sho_model(params, gaps, with_grad):
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], _TWO, gaps.shape[0],
                                                                         with_grad, _ZEROED)  # fmt: skip
    _, _, p, _, _, dp = sho_params(params[0], params[1], params[2])
    discretise_sho(params[0], params[1], params[2], gaps, trans[0], proc[0], dtrans[0], dproc[0], with_grad)
    _place2(p0[0], p, _ZERO, _ZERO, 1.0)
    _place3(dp0[0], dp, _ZERO, _ZERO, 1.0)
    varies[1] = varies[2] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _matern_cosine_model(order, params, gaps, with_grad):
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], 2 * (order + 1),
                                                                         gaps.shape[0], with_grad, _ZEROED)  # fmt: skip
    _matern_cosine(order, params[0], params[1], params[2], gaps, trans[0], proc[0], p0[0], dtrans[0], dproc[0],
                   dp0[0], with_grad)  # fmt: skip
    varies[1] = varies[2] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _rbf_model(drift, diffusion, observation, params, gaps, with_grad):
    d = observation.shape[0]
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], d, gaps.shape[0], with_grad,
                                                                         _ZEROED)  # fmt: skip
    unit_scaled_model(drift, diffusion, params[0], params[1], gaps, trans[0], proc[0], dtrans[0], dproc[0], with_grad)
    for i in range(d):
        p0[0, i, i] = params[0]
        dp0[0, 0, i, i] = 1.0
        h[0, 0, i] = observation[i]
    varies[1] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _periodic_family_model(harmonics, quasi, params, gaps, with_grad):
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], 2 * harmonics + 1,
                                                                         gaps.shape[0], with_grad, _ZEROED)  # fmt: skip
    decay = params[3] if quasi else np.inf
    periodic_model(harmonics, params[0], params[1], params[2], decay, gaps, trans[0], proc[0], h[0, 0], p0[0],
                   dtrans[0], dproc[0], dp0[0], with_grad)  # fmt: skip
    varies[2] = True
    if quasi:
        varies[3] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


def family_model(code: int, nugget: bool, params: np.ndarray, gaps: np.ndarray, with_grad: bool):
    """The noise model of a fitting family with its sensitivities in ``params``.

    ``code``: -1 white (params (variance,)); 0..2 Matern-(code + 1/2) (variance, lengthscale); 3 the
    SHO (variance, w0, Q); 4, 5 Matern-1/2, -3/2 times cosine (variance, lengthscale, period); the approximate
    forms 6 RBF (variance, lengthscale), 7 periodic (variance, gamma, period), 8 quasi-periodic (variance,
    gamma, period, lengthscale); each followed by white_variance when ``nugget``.

    Returns transition, process_cov (1, U, d, d), measurement (1, 1, d), measurement_cov
    (1, 1, 1), prior_cov (1, d, d) and d_transition, d_process_cov (1, P, U, d, d),
    d_measurement_cov (1, P, 1, 1), d_prior_cov (1, P, d, d), transition_varies (P,).
    """
    params = np.ascontiguousarray(params, dtype=float)
    with_grad = bool(with_grad)
    if code < 0:
        model = _white_model(params, gaps, with_grad)
    elif code <= 2:
        model = _matern_model(code, params, gaps, with_grad)
    elif code == SHO_CODE:
        model = _sho_model(params, gaps, with_grad)
    elif code <= MATERN32_COSINE_CODE:
        model = _matern_cosine_model(code - 4, params, gaps, with_grad)
    elif code == RBF_CODE:
        model = _rbf_model(_RBF_F, _RBF_W, _RBF_H, params, gaps, with_grad)
    else:
        model = _periodic_family_model(PERIODIC_HARMONICS, code == QUASIPERIODIC_CODE, params, gaps, with_grad)
    if nugget:  # the white part: R = white_variance, its parameter the last
        model[3][0, 0, 0] = params[-1]
        model[7][0, -1, 0, 0] = 1.0
    return model


#: Motion models for fitting from measurements: name -> (k, the parameter's name). k states per axis
#: (position and its first k - 1 derivatives), driven by white noise in the k-th derivative.
MOTIONS = {"random_walk": (1, "position_var"), "constant_velocity": (2, "accel_var"),
           "constant_acceleration": (3, "jerk_var")}  # fmt: skip


def motion_family_model(motion: int, code: int, nugget: bool, params: np.ndarray, gaps: np.ndarray,
                        prior_var: float, with_grad: bool):  # fmt: skip
    """One axis of a motion model measured in position through a family's noise, with sensitivities.

    The state is [position, its first ``motion - 1`` derivatives, the noise state]; the motion block
    has drift N = the shift matrix (lambda = 0, N^motion = 0) and diffusion q e_k e_k^T, so it is
    discretised by the same closed form as the Matern blocks (for a constant velocity, A = [[1, dt],
    [0, 1]], Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]). params = (noise params..., q); the motion prior is
    N(0, prior_var I). Shapes as :func:`family_model`, with N = motion + d.
    """
    params = np.ascontiguousarray(params, dtype=float)
    noise = family_model(code, nugget, params[:-1], gaps, with_grad)
    return _with_motion(motion, noise, params[-1], gaps, float(prior_var), bool(with_grad))


@njit(cache=True, nogil=True, error_model="numpy")
def _with_motion(motion, noise, q, gaps, prior_var, with_grad):
    """The motion model of k = ``motion`` states beside a family's noise model (the tuple of
    :func:`family_model`); the parameters are the noise's, then q."""
    trans_n, proc_n, h_n, r_n, p0_n, dtrans_n, dproc_n, dr_n, dp0_n, varies_n = noise
    num = varies_n.shape[0] + 1
    k = motion
    d = p0_n.shape[1]
    size = k + d
    unique = gaps.shape[0]
    n = np.zeros((k, k))
    for i in range(k - 1):
        n[i, i + 1] = 1.0
    w = np.zeros((k, k))
    w[k - 1, k - 1] = q
    dn = np.zeros((1, k, k))
    dw = np.zeros((1, k, k))
    dw[0, k - 1, k - 1] = 1.0
    powers, gs, dpowers, dgs = nilpotent_parts(n, w, k, dn, dw)
    trans_m = np.zeros((unique, k, k))
    proc_m = np.zeros((unique, k, k))
    dtrans_m = np.zeros((1, unique, k, k))
    dproc_m = np.zeros((1, unique, k, k))
    discretise_nilpotent(0.0, powers, gs, np.zeros(1), dpowers, dgs, gaps, trans_m, proc_m, dtrans_m, dproc_m,
                         with_grad)  # fmt: skip
    trans = np.zeros((1, unique, size, size))
    proc = np.zeros((1, unique, size, size))
    dtrans = np.zeros((1, num, unique if with_grad else 0, size, size))
    dproc = np.zeros((1, num, unique if with_grad else 0, size, size))
    _place3(trans[0], trans_m, _ZERO, _ZERO, 1.0)
    _place3(proc[0], proc_m, _ZERO, _ZERO, 1.0)
    _place3(trans[0], trans_n[0], k, k, 1.0)
    _place3(proc[0], proc_n[0], k, k, 1.0)
    h = np.zeros((1, 1, size))
    h[0, 0, 0] = 1.0
    for i in range(d):
        h[0, 0, k + i] = h_n[0, 0, i]
    p0 = np.zeros((1, size, size))
    dp0 = np.zeros((1, num, size, size))
    for i in range(k):
        p0[0, i, i] = prior_var
    _place2(p0[0], p0_n[0], k, k, 1.0)
    dr = np.zeros((1, num, 1, 1))
    for g in range(num - 1):
        dr[0, g, 0, 0] = dr_n[0, g, 0, 0]
        _place2(dp0[0, g], dp0_n[0, g], k, k, 1.0)
        if with_grad:
            _place3(dtrans[0, g], dtrans_n[0, g], k, k, 1.0)
            _place3(dproc[0, g], dproc_n[0, g], k, k, 1.0)
    if with_grad:
        _place3(dproc[0, num - 1], dproc_m[0], _ZERO, _ZERO, 1.0)
    varies = np.zeros(num, dtype=np.bool_)
    for g in range(num - 1):
        varies[g] = varies_n[g]
    return trans, proc, h, r_n.copy(), p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def cpc_cholesky(cpc, m):
    """The Cholesky factor L (m, m) of the correlation matrix with canonical partial correlations ``cpc``
    (in (-1, 1), ordered (1, 0), (2, 0), (2, 1), (3, 0), ...): L[i, j] = cpc_ij sqrt(1 - sum_{q<j} L[i, q]^2),
    L[i, i] = sqrt(1 - sum_{q<i} L[i, q]^2). Every cpc in (-1, 1)^{m(m-1)/2} gives a valid correlation
    matrix (Lewandowski, Kurowicka & Joe 2009); complex-step safe (``cpc`` may be complex)."""
    chol = np.zeros((m, m), dtype=cpc.dtype)
    chol[0, 0] = 1.0
    k = 0
    for i in range(1, m):
        used = 0.0 * cpc[0]
        for j in range(i):
            chol[i, j] = cpc[k] * np.sqrt(1.0 - used)
            used = used + chol[i, j] * chol[i, j]
            k += 1
        chol[i, i] = np.sqrt(1.0 - used)
    return chol


@njit(cache=True, nogil=True, error_model="numpy")
def coregionalisation(params, m):
    """B = D C D (m, m) from params (variance_0..m-1, cpc_odds ...) and dB (m + m(m-1)/2, m, m).

    D = diag(sqrt(variance_a)); C from the canonical partial correlations z = (x - 1) / (x + 1) of the
    positive odds x (so every parameter is positive and a log scale covers the correlations); the
    odds' derivatives by complex steps of 1e-20 through :func:`cpc_cholesky`."""
    pairs = m * (m - 1) // 2
    sd = np.sqrt(params[:m])
    odds = params[m : m + pairs]
    cpc = (odds - 1.0) / (odds + 1.0)
    # .real / .imag are strided views: copy them so '@' gets contiguous operands.
    chol = np.ascontiguousarray(cpc_cholesky(cpc.astype(np.complex128), m).real)
    chol_t = np.ascontiguousarray(chol.T)
    corr = chol @ chol_t
    b = np.empty((m, m))
    db = np.zeros((m + pairs, m, m))
    for i in range(m):
        for j in range(m):
            b[i, j] = sd[i] * sd[j] * corr[i, j]
    for a in range(m):
        for j in range(m):
            db[a, a, j] += 0.5 * b[a, j] / params[a]
            db[a, j, a] += 0.5 * b[j, a] / params[a]
    step = 1e-20
    for k in range(pairs):
        shifted = cpc.astype(np.complex128)
        shifted[k] += 1j * step
        dchol = np.ascontiguousarray(cpc_cholesky(shifted, m).imag) / step
        dcorr = dchol @ chol_t + chol @ np.ascontiguousarray(dchol.T)
        dz = 2.0 / (odds[k] + 1.0) ** 2
        for i in range(m):
            for j in range(m):
                db[m + k, i, j] = sd[i] * sd[j] * dcorr[i, j] * dz
    return b, db


def icm_model(codes, nugget: bool, params: np.ndarray, m: int, gaps: np.ndarray, with_grad: bool):
    """The intrinsic coregionalisation model K(tau) = B rho(tau) + diag(white) delta(tau) of m axes, with
    sensitivities: rho the unit-variance base kernel of ``codes`` (one code, :func:`family_model`); with
    several codes, the linear model of coregionalisation sum_q B_q rho_q(tau) + diag(white) delta(tau).

    params = (variance_0..m-1, cpc_odds (m(m-1)/2), the base's shape parameters) for each latent kernel,
    then white_variance_0..m-1 when ``nugget``. With v = (L (x) h) s for m independent unit copies s of
    the base state and B = L L^T, the state (L (x) I) s has A = I (x) A_1, Q = B (x) Q_1, P_inf = B (x)
    P_1 and H = I (x) h: B enters only covariances, so the core's sensitivities (no derivative of H) give
    the exact gradient. The LMC stacks the latents' states (A, Q, P_inf block diagonal, H side by side),
    each latent written straight into its block of the one set of arrays.
    Shapes as :func:`family_model` with N = m sum_q d_q states and m measurement axes.
    """
    params = np.ascontiguousarray(params, dtype=float)
    codes = (int(codes),) if np.ndim(codes) == 0 else tuple(int(code) for code in codes)
    pairs = m * (m - 1) // 2
    size = m * sum(code_shape(code)[0] for code in codes)
    out = _coregional_arrays(params.shape[0], size, m, gaps.shape[0], bool(with_grad))
    start, state = 0, 0
    for code in codes:
        base = code_shape(code)[1]
        count = m + pairs + base - 1
        shape = np.ones(base)
        shape[1:] = params[start + m + pairs : start + count]
        unit = family_model(code, False, shape, gaps, with_grad)
        _coregionalise_into(unit, params[start : start + count], m, gaps, bool(with_grad), out, state, start)
        start, state = start + count, state + m * code_shape(code)[0]
    if nugget:
        r, dr = out[3], out[7]
        for a in range(m):
            r[0, a, a] = params[start + a]
            dr[0, start + a, a, a] = 1.0
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _coregional_arrays(num, size, m, unique, with_grad):
    """Zeroed model arrays (shapes as :func:`family_model`) of a coregionalised model: ``size`` states,
    m measurement axes, ``num`` parameters; the four per-gap arrays in one block (see :func:`_empty_model`)."""
    trans, proc, dtrans, dproc = _gap_arrays(num, size, unique, with_grad, _ZEROED)
    h = np.zeros((1, m, size))
    r = np.zeros((1, m, m))
    dr = np.zeros((1, num, m, m))
    p0 = np.zeros((1, size, size))
    dp0 = np.zeros((1, num, size, size))
    varies = np.zeros(num, dtype=np.bool_)
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _coregionalise_into(unit, params, m, gaps, with_grad, out, state, first):
    """Write m coregionalised copies of a unit-variance base model (the tuple of :func:`family_model`) into
    the model ``out`` (:func:`_coregional_arrays`): states [state, state + m d), parameters from ``first``
    on, ``params`` their values (variance_0..m-1, cpc_odds, the base's shape parameters)."""
    trans1, proc1, h1, _, p1, dtrans1, dproc1, _, dp1, varies1 = unit
    trans, proc, h, _, p0, dtrans, dproc, _, dp0, varies = out
    pairs = m * (m - 1) // 2
    d = p1.shape[1]
    base = varies1.shape[0]
    for u in range(gaps.shape[0]):
        if gaps[u] == 0.0:  # a zero gap (the sub-steps of :func:`icm_pointwise`): nothing moves
            for i in range(d):
                for j in range(d):
                    trans1[0, u, i, j] = 1.0 if i == j else 0.0
                    proc1[0, u, i, j] = 0.0
                    if with_grad:
                        for g in range(base):
                            dtrans1[0, g, u, i, j] = 0.0
                            dproc1[0, g, u, i, j] = 0.0
    b, db = coregionalisation(params, m)
    shape0 = first + m + pairs  # the first shape parameter's slot
    for a in range(m):
        for c in range(m):
            row, col = state + a * d, state + c * d
            _place3(proc[0], proc1[0], row, col, b[a, c])
            _place2(p0[0], p1[0], row, col, b[a, c])
            for g in range(m + pairs):
                _place2(dp0[0, first + g], p1[0], row, col, db[g, a, c])
                if with_grad:
                    _place3(dproc[0, first + g], proc1[0], row, col, db[g, a, c])
            for j in range(base - 1):
                _place2(dp0[0, shape0 + j], dp1[0, 1 + j], row, col, b[a, c])
                if with_grad:
                    _place3(dproc[0, shape0 + j], dproc1[0, 1 + j], row, col, b[a, c])
        row = state + a * d
        _place3(trans[0], trans1[0], row, row, 1.0)
        for i in range(d):
            h[0, a, row + i] = h1[0, 0, i]
        if with_grad:
            for j in range(base - 1):
                _place3(dtrans[0, shape0 + j], dtrans1[0, 1 + j], row, row, 1.0)
    for j in range(base - 1):
        varies[shape0 + j] = varies1[1 + j]


@dataclass(frozen=True)
class Block:
    """A diagonal block [start, stop) of a form: drift -decay I + N with N^order = 0 (the closed
    form); ``order`` -1 for an SHO (drift [[0, 1], [-w0^2, -w0 / Q]], its closed form); ``order`` 0
    for a block without known structure (the general series with doubling)."""

    start: int
    stop: int
    decay: float
    order: int


@dataclass(frozen=True)
class Approximation:
    """How an approximate state-space form departs from its kernel.

    Attributes
    ----------
    method : str
        What was approximated and how, e.g. "RBF: [2/10] Pade spectral form".
    order : int
        The form's state dimension.
    error : float
        The achieved max |k_form(tau) - k(tau)| / k(0), over ``lags`` (NaN until measured).
    tol : float
        The error budget the order was chosen for.
    lags : float
        The error was measured on 2001 lags spanning [0, lags] (10 lengthscales, or three periods).
    """

    method: str
    order: int
    error: float
    tol: float
    lags: float


@dataclass(frozen=True)
class StateSpaceForm:
    """Continuous-time state-space form of a kernel, with a state of dimension d.

    Attributes
    ----------
    drift : ndarray, shape (d, d)
        The feedback matrix F of the SDE.
    diffusion : ndarray, shape (d, d)
        W = L q L^T, the covariance rate of the driving Wiener process.
    stationary_cov : ndarray, shape (d, d)
        P_inf, solving F P + P F^T + W = 0.
    observation : ndarray, shape (d,)
        h with v(t) = h @ s(t) + e(t).
    white_variance : float
        Variance of the white (nugget) part e(t); 0 when the kernel has none.
    blocks : tuple of Block
        The lambda-shifted nilpotent diagonal blocks that partition the state (empty: none
        known, the general series with doubling is used).
    approximation : Approximation or None
        None for an exact form; else the approximation and its measured error.
    """

    drift: np.ndarray
    diffusion: np.ndarray
    stationary_cov: np.ndarray
    observation: np.ndarray
    white_variance: float = 0.0
    blocks: tuple[Block, ...] = ()
    approximation: Approximation | None = None

    @property
    def is_exact(self) -> bool:
        """Whether the form is the kernel's exact one (not an approximation)."""
        return self.approximation is None

    def __post_init__(self) -> None:
        for name in ("drift", "diffusion", "stationary_cov"):
            object.__setattr__(self, name, read_only(np.reshape(getattr(self, name), (self.dim, self.dim))))
        object.__setattr__(self, "observation", read_only(self.observation))
        object.__setattr__(self, "white_variance", float(self.white_variance))

    @property
    def dim(self) -> int:
        """State dimension d (0 for a purely white kernel)."""
        return int(np.size(self.observation))

    def transition(self, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact discretisation over gaps ``dt``: A = expm(F dt) and Q = Cov(s(t + dt) | s(t)).

        Parameters
        ----------
        dt : array_like, shape (k,)
            Non-negative time gaps.

        Returns
        -------
        transition : ndarray, shape (k, d, d)
        process_cov : ndarray, shape (k, d, d), symmetric positive semi-definite
        """
        gaps = np.atleast_1d(np.asarray(dt, dtype=float))
        return discretise(self.drift, self.diffusion, self.blocks, gaps, np.diag(self.stationary_cov))

    def covariance(self, tau: np.ndarray) -> np.ndarray:
        """k(tau) computed from the state-space form (the colored part plus the white part)."""
        tau = np.abs(np.asarray(tau, dtype=float))
        flat = tau.ravel()
        if self.dim == 0:
            colored = np.zeros_like(flat)
        else:
            a, _ = self.transition(flat)
            colored = np.einsum("i,kij,jl,l->k", self.observation, a, self.stationary_cov, self.observation)
        return (colored + self.white_variance * (flat == 0.0)).reshape(tau.shape)


_NO_GRAD = (np.zeros(0), np.zeros((0, 1, 1, 1)))


def discretise(
    drift: np.ndarray,
    diffusion: np.ndarray,
    blocks: tuple[Block, ...],
    gaps: np.ndarray,
    variances: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(A, Q) per gap, shapes (k, d, d), block by block: the nilpotent closed form, or for general
    blocks (and for no blocks at all) the series with doubling (:func:`discretise_series`), balanced
    by the stationary ``variances`` (d,) when known."""
    d = drift.shape[0]
    gaps = np.ascontiguousarray(gaps, dtype=float)
    if not d:
        return (np.zeros((gaps.size, 0, 0)),) * 2
    blocks = blocks or (Block(0, d, 0.0, 0),)
    variances = np.ones(d) if variances is None else np.asarray(variances, dtype=float)
    single = len(blocks) == 1 and blocks[0].stop - blocks[0].start == d
    transition = None if single else np.zeros((gaps.size, d, d))
    process_cov = None if single else np.zeros((gaps.size, d, d))
    for block in blocks:
        part = slice(block.start, block.stop)
        size = block.stop - block.start
        w = np.array(diffusion[part, part], dtype=float)  # a writable copy: one compiled version
        a, q = np.empty((2, gaps.size, size, size))  # one allocation (see _empty_model)
        empty = np.zeros((0, gaps.size, size, size))
        if block.order == -1:  # the SHO: w0 and Q from its drift, the variance from P_inf
            w0 = math.sqrt(-drift[block.start + 1, block.start])
            quality = w0 / -drift[block.start + 1, block.start + 1]
            discretise_sho(float(variances[block.start]), w0, quality, gaps, a, q, empty, empty, False)
        elif block.order == 0:
            scale = np.sqrt(np.where(variances[part] > 0, variances[part], 1.0))
            local = np.array(drift[part, part], dtype=float)
            none = np.zeros((0, size, size))
            discretise_series(local, w, scale, none, none, gaps, a, q, empty, empty, False)
        else:
            nil = np.ascontiguousarray(drift[part, part] + block.decay * np.eye(size))
            powers, gs, _, _ = nilpotent_parts(nil, w, block.order, np.zeros((0, size, size)),
                                               np.zeros((0, size, size)))  # fmt: skip
            discretise_nilpotent(block.decay, powers, gs, _NO_GRAD[0], _NO_GRAD[1], empty, gaps, a, q, empty, empty,
                                 False)  # fmt: skip
        if single:
            return a, q
        transition[:, part, part] = a
        process_cov[:, part, part] = q
    return transition, process_cov


def general_form(drift, diffusion, stationary_cov, observation) -> StateSpaceForm:
    """A form discretised by the general series (one block without nilpotent structure)."""
    dim = np.size(observation)
    return StateSpaceForm(drift, diffusion, stationary_cov, np.asarray(observation, dtype=float), 0.0,
                          (Block(0, dim, 0.0, 0),) if dim else ())  # fmt: skip


def _blocks_of(form: StateSpaceForm) -> tuple[Block, ...]:
    return form.blocks or ((Block(0, form.dim, 0.0, 0),) if form.dim else ())


def matern_form(order: int, variance: float, lengthscale: float) -> StateSpaceForm:
    """The Matern-(order + 1/2) form (companion drift, noise on the highest derivative)."""
    lam, n, w, p, *_ = matern_params(order, variance, lengthscale)
    d = order + 1
    observation = np.zeros(d)
    observation[0] = 1.0
    return StateSpaceForm(n - lam * np.eye(d), w, p, observation, 0.0, (Block(0, d, lam, d),))


def block_diagonal(forms: list[StateSpaceForm]) -> StateSpaceForm:
    """State-space form of a sum of kernels: independent states stacked block-diagonally."""
    blocks, offset = [], 0
    for form in forms:
        blocks.extend(Block(b.start + offset, b.stop + offset, b.decay, b.order) for b in _blocks_of(form))
        offset += form.dim
    return StateSpaceForm(
        drift=scipy.linalg.block_diag(*[f.drift for f in forms]),
        diffusion=scipy.linalg.block_diag(*[f.diffusion for f in forms]),
        stationary_cov=scipy.linalg.block_diag(*[f.stationary_cov for f in forms]),
        observation=np.concatenate([f.observation for f in forms]),
        white_variance=sum(f.white_variance for f in forms),
        blocks=tuple(blocks),
        approximation=combined_approximation([f.approximation for f in forms]),
    )


def combined_approximation(parts: list[Approximation | None]) -> Approximation | None:
    """The label of a sum's or product's form: its parts' methods, the error still to be measured."""
    known = [part for part in parts if part is not None]
    if not known:
        return None
    methods = "; ".join(dict.fromkeys(part.method for part in known))
    return Approximation(methods, sum(part.order for part in known), math.nan, max(part.tol for part in known),
                         max(part.lags for part in known))  # fmt: skip


def _block_form(form: StateSpaceForm, block: Block) -> StateSpaceForm:
    part = slice(block.start, block.stop)
    return StateSpaceForm(
        form.drift[part, part],
        form.diffusion[part, part],
        form.stationary_cov[part, part],
        form.observation[part],
        0.0,
        (Block(0, block.stop - block.start, block.decay, block.order),),
    )


def _kron_colored(left: StateSpaceForm, right: StateSpaceForm, blocks: tuple[Block, ...]) -> StateSpaceForm:
    eye1, eye2 = np.eye(left.dim), np.eye(right.dim)
    return StateSpaceForm(
        drift=np.kron(left.drift, eye2) + np.kron(eye1, right.drift),
        diffusion=np.kron(left.diffusion, right.stationary_cov) + np.kron(left.stationary_cov, right.diffusion),
        stationary_cov=np.kron(left.stationary_cov, right.stationary_cov),
        observation=np.kron(left.observation, right.observation),
        blocks=blocks,
    )


def kronecker(left: StateSpaceForm, right: StateSpaceForm) -> StateSpaceForm:
    """State-space form of a product of two kernels.

    The colored parts multiply through the Kronecker sum of the drifts (expm of it is
    A1 (x) A2) with stationary covariance P1 (x) P2; a product of blocks (-l1 I + N1) and
    (-l2 I + N2) is a block with decay l1 + l2 and nilpotency index K1 + K2 - 1, and a
    product of sums distributes into a sum of block products (general when either factor is). The
    white parts combine as
    delta(tau) f(tau) = delta(tau) f(0): white = w1 w2 + w1 k2_colored(0) + w2 k1_colored(0).
    """
    k1_zero = float(left.observation @ left.stationary_cov @ left.observation) if left.dim else 0.0
    k2_zero = float(right.observation @ right.stationary_cov @ right.observation) if right.dim else 0.0
    white = left.white_variance * right.white_variance + left.white_variance * k2_zero + right.white_variance * k1_zero
    if left.dim == 0 or right.dim == 0:
        return StateSpaceForm(np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), np.zeros(0), white)
    pairs = []
    for a in _blocks_of(left):
        for b in _blocks_of(right):
            size = (a.stop - a.start) * (b.stop - b.start)
            order = 0 if min(a.order, b.order) <= 0 else a.order + b.order - 1  # general unless both nilpotent
            block = (Block(0, size, a.decay + b.decay, order),)
            pairs.append(_kron_colored(_block_form(left, a), _block_form(right, b), block))
    product = pairs[0] if len(pairs) == 1 else block_diagonal(pairs)
    return StateSpaceForm(
        product.drift, product.diffusion, product.stationary_cov, product.observation, white, product.blocks,
        combined_approximation([left.approximation, right.approximation]),
    )  # fmt: skip
