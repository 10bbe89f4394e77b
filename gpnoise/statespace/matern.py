"""The Matern family's exact discretisation: a nilpotent drift, A and Q in closed form from incomplete gamma
moments, with their derivatives (the module docstring of :mod:`gpnoise.statespace` gives the algebra).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gpnoise._compiled import compiled_version
from gpnoise.statespace.linalg import mm, mm_add, mmt_add

__all__ = ["MATERN_SCALE", "NILPOTENT", "SATURATED_DECAY", "SERIES_TERMS", "discretise_nilpotent",
           "gamma_moments", "matern_params", "matern_unit", "nilpotent_any", "nilpotent_for",
           "nilpotent_parts"]  # fmt: skip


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
        mm_add(powers[j - 1], n, 1.0 / j, powers[j])
        for g in range(num):  # d(N^j / j!) = (d(N^{j-1}/(j-1)!) N + N^{j-1}/(j-1)! dN) / j
            mm_add(dpowers[g, j - 1], n, 1.0 / j, dpowers[g, j])
            mm_add(powers[j - 1], dn[g], 1.0 / j, dpowers[g, j])
    gs = np.zeros((2 * order - 1, d, d))
    dgs = np.zeros((num, 2 * order - 1, d, d))
    for i in range(order):
        left = mm(powers[i], w)
        for j in range(order):
            mmt_add(left, powers[j], gs[i + j])
            for g in range(num):
                mmt_add(mm(dpowers[g, i], w), powers[j], dgs[g, i + j])
                mmt_add(mm(powers[i], dw[g]), powers[j], dgs[g, i + j])
                mmt_add(left, dpowers[g, j], dgs[g, i + j])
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
    if dt == 0.0:  # no time passes: every moment is 0 (the recurrence below divides by dt)
        for p in range(top + 1):
            out[p] = 0.0
        return 1.0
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

    def nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad, p_inf, dp_inf):
        order, d = powers.shape[0], powers.shape[1]
        if fixed_order:
            order = d = fixed_order  # a Matern block's size is its nilpotency index
        num_g = 2 * order - 1
        gam = np.zeros(num_g + 1)
        dt_powers = np.zeros(order)
        top = num_g if with_grad else num_g - 1  # the gradient's d gamma_p / d lambda reads gamma_{p+1}
        for u in range(gaps.shape[0]):
            # Past lam dt = 750, exp(-lam dt) is exactly 0 in double precision: A = 0 and Q = P_inf exactly, written
            # so when P_inf is given (with a lengthscale some 40 orders of magnitude below the gaps, where nutpie's
            # tuning once took a chain, the closed form's powers of lambda overflow: dQ was NaN beside a finite
            # density). Without P_inf the gap is capped there, which keeps dt^k and the partial sums finite.
            dt = gaps[u]
            if lam * dt > SATURATED_DECAY:  # never for a kinematic block (lam 0, or -0.0)
                if p_inf.shape[0]:
                    for i in range(d):
                        for j in range(d):
                            a_out[u, i, j] = 0.0
                            q_out[u, i, j] = p_inf[i, j]
                            if with_grad:
                                for g in range(dlam.shape[0]):
                                    da_out[g, u, i, j] = 0.0
                                    dq_out[g, u, i, j] = dp_inf[g, i, j]
                    continue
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


NILPOTENT = tuple(_nilpotent_source(order) for order in range(4))


nilpotent_any, _nilpotent_1, _nilpotent_2, _nilpotent_3 = NILPOTENT


def nilpotent_for(powers: np.ndarray):
    """:func:`discretise_nilpotent`'s choice of version for ``powers`` (K, d, d), made in Python: a caller
    outside compiled code compiles only the version it runs (each takes about 0.8 s to compile)."""
    order = powers.shape[0]
    return NILPOTENT[order] if order == powers.shape[1] and 1 <= order <= 3 else nilpotent_any


@njit(cache=True, nogil=True, error_model="numpy")
def discretise_nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad, p_inf,
                         dp_inf):  # fmt: skip
    """A(dt), Q(dt) (and dA, dQ per parameter) of one nilpotent block for every gap.

    Shapes: gaps (U,); a_out, q_out (U, d, d); da_out, dq_out (P, U, d, d) (unused unless with_grad); p_inf (d, d)
    and dp_inf (P, d, d) the block's stationary covariance and its derivatives, written where lam dt is past
    SATURATED_DECAY (or (0, 0) and (0, 0, 0): the gap capped there instead).
    Its choice of version is :func:`nilpotent_for`'s, made here for compiled callers.
    """
    order = powers.shape[0]
    args = (lam, powers, gs, dlam, dpowers, dgs, gaps, a_out, q_out, da_out, dq_out, with_grad, p_inf, dp_inf)
    if order != powers.shape[1] or order > 3:
        nilpotent_any(*args)
    elif order == 1:
        _nilpotent_1(*args)
    elif order == 2:
        _nilpotent_2(*args)
    else:
        _nilpotent_3(*args)
