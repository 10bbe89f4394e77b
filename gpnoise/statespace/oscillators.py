"""Oscillating kernels' closed forms: the stochastic harmonic oscillator (SHO) and a Matern times a cosine."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gpnoise.statespace.linalg import ZERO
from gpnoise.statespace.matern import discretise_nilpotent, matern_params, nilpotent_parts

__all__ = ["SHO_SERIES_TERMS", "discretise_sho", "expm1_neg", "matern_cosine", "rotate_into",
           "sho_params", "sho_unit_step"]  # fmt: skip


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
def expm1_neg(z):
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


@njit(nogil=True, error_model="numpy")  # not cached: see the note above expm1_neg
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


@njit(nogil=True, error_model="numpy")  # not cached: see the note above expm1_neg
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
    if dt == 0.0:  # no time passes: A = I, Q = 0 (the moments below divide by dt)
        for i in range(2):
            for j in range(2):
                trans[i, j] = 1.0 if i == j else 0.0
                proc[i, j] = 0.0
        return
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
    g0 = expm1_neg(2.0 * a * dt) / (2.0 * a)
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
        j_int = (expm1_neg(2.0 * slow * dt) / (2.0 * slow) + expm1_neg(2.0 * fast * dt) / (2.0 * fast) - 2.0 * g0) / (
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
def rotate_into(a_n, q_n, omega, gaps, trans, proc, offset):
    """A block that rotates: the drift (-lambda I + N) (x) I_2 + I_d (x) omega J (J the rotation generator) and
    the diffusion W (x) I_2 commute, so A = A_n (x) R(omega dt) and Q = Q_n (x) I_2 exactly, with A_n, Q_n the
    nilpotent factor's closed form (U, d, d). Writes the block of trans, proc (U, N, N) from state ``offset`` on,
    its state 2 i + c (c the rotation's coordinate). The one discretisation of every rotating kernel (a Matern or
    exponential times a cosine, the periodic and quasi-periodic resonators), on the filter and the fitting path."""
    d = a_n.shape[1]
    for u in range(gaps.shape[0]):
        angle = omega * gaps[u]
        cos, sin = math.cos(angle), math.sin(angle)
        for i in range(d):
            for j in range(d):
                am, qm = a_n[u, i, j], q_n[u, i, j]
                r0, r1 = offset + 2 * i, offset + 2 * i + 1
                c0, c1 = offset + 2 * j, offset + 2 * j + 1
                trans[u, r0, c0], trans[u, r0, c1] = am * cos, -am * sin
                trans[u, r1, c0], trans[u, r1, c1] = am * sin, am * cos
                proc[u, r0, c0] = proc[u, r1, c1] = qm
                proc[u, r0, c1] = proc[u, r1, c0] = 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def matern_cosine(order, variance, lengthscale, period, gaps, trans, proc, p0, dtrans, dproc, dp0, with_grad):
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
    discretise_nilpotent(lam, powers, gs, dlam, dpowers, dgs, gaps, a_m, q_m, da_m, dq_m, with_grad, p, dp)
    omega = 2.0 * math.pi / period
    domega = -omega / period
    for i in range(d):
        for j in range(d):
            for c in range(2):
                p0[2 * i + c, 2 * j + c] = p[i, j]
                dp0[0, 2 * i + c, 2 * j + c] = dp[0, i, j]
                dp0[1, 2 * i + c, 2 * j + c] = dp[1, i, j]
    rotate_into(a_m, q_m, omega, gaps, trans, proc, ZERO)
    if not with_grad:
        return
    for g in range(2):  # the Matern's parameters move its factor only
        rotate_into(da_m[g], dq_m[g], omega, gaps, dtrans[g], dproc[g], ZERO)
    for u in range(unique):
        dt = gaps[u]
        cos, sin = math.cos(omega * dt), math.sin(omega * dt)
        rate = dt * domega  # d rotation / d period = rate J R, J R = [[-sin, -cos], [cos, -sin]]
        for i in range(d):
            for j in range(d):
                am = a_m[u, i, j]
                r0, r1 = 2 * i, 2 * i + 1
                c0, c1 = 2 * j, 2 * j + 1
                dtrans[2, u, r0, c0], dtrans[2, u, r0, c1] = -am * sin * rate, -am * cos * rate
                dtrans[2, u, r1, c0], dtrans[2, u, r1, c1] = am * cos * rate, -am * sin * rate
