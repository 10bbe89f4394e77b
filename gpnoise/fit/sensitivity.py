"""O(T) log-likelihood of a Matern(+white) noise series and its exact gradient.

The noise v(t) = h^T s(t) + e(t) with s the Matern-(order + 1/2) state. The drift is
F = -lambda I + N with N nilpotent ((F + lambda I)^(order+1) = 0, the characteristic
polynomial is (x + lambda)^(order+1)), so the transition has the closed form

    A(dt) = exp(-lambda dt) sum_{j <= order} (N dt)^j / j!,

and Q = P_inf - A P_inf A^T. The Kalman filter on s gives log p(v_k | v_<k); forward
sensitivities (the derivative of every filter quantity, propagated alongside it) give the
exact gradient with respect to (variance, lengthscale, white variance) at about four
times the cost of the likelihood alone. Missing values (NaN) skip the update.

Sources: Hartikainen & Sarkka (2010) for the state-space forms; Gupta & Mehra (1974),
"Computational aspects of maximum likelihood estimation and reduction in sensitivity
function calculations", for filter sensitivities.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gpnoise._constants import LOG_2PI
from gpnoise._linalg_numba import sandwich_into

#: Matern order index: 0 = nu 1/2 (exponential), 1 = nu 3/2, 2 = nu 5/2; -1 = white only.
ORDER_WHITE = -1
ORDER_SCALE = (1.0, math.sqrt(3.0), math.sqrt(5.0))

NUM_PARAMS = 3  # (variance, lengthscale, white_variance)


@njit(cache=True, error_model="numpy")
def _unit_stationary(order, lam):
    """P_inf / variance and its derivative in lambda."""
    d = order + 1
    p = np.zeros((d, d))
    dp = np.zeros((d, d))
    p[0, 0] = 1.0
    if order == 1:
        p[1, 1] = lam * lam
        dp[1, 1] = 2.0 * lam
    elif order == 2:
        p[0, 2] = p[2, 0] = -lam * lam / 3.0
        p[1, 1] = lam * lam / 3.0
        p[2, 2] = lam**4
        dp[0, 2] = dp[2, 0] = -2.0 * lam / 3.0
        dp[1, 1] = 2.0 * lam / 3.0
        dp[2, 2] = 4.0 * lam**3
    return p, dp


@njit(cache=True, error_model="numpy")
def _nilpotent(order, lam):
    """N = F + lambda I and dN / dlambda for the Matern companion drift."""
    d = order + 1
    n = np.zeros((d, d))
    dn = np.zeros((d, d))
    for i in range(d):
        n[i, i] = lam
        dn[i, i] = 1.0
    for i in range(d - 1):
        n[i, i + 1] = 1.0
    if order == 1:  # last row of F: (-lambda^2, -2 lambda)
        n[1, 0] = -lam * lam
        n[1, 1] += -2.0 * lam
        dn[1, 0] = -2.0 * lam
        dn[1, 1] += -2.0
    elif order == 2:  # last row of F: (-lambda^3, -3 lambda^2, -3 lambda)
        n[2, 0] = -(lam**3)
        n[2, 1] = -3.0 * lam * lam
        n[2, 2] += -3.0 * lam
        dn[2, 0] = -3.0 * lam * lam
        dn[2, 1] = -6.0 * lam
        dn[2, 2] += -3.0
    return n, dn


@njit(cache=True, error_model="numpy")
def _mm(a, b):  # allocating; used only per distinct gap
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            for j in range(b.shape[1]):
                out[i, j] += a[i, k] * b[k, j]
    return out


@njit(cache=True, error_model="numpy")
def matern_transition(order, lam, dt):
    """A(dt) and dA/dlambda in closed form."""
    d = order + 1
    n, dn = _nilpotent(order, lam)
    decay = math.exp(-lam * dt)
    poly = np.eye(d)
    dpoly = np.zeros((d, d))
    if order >= 1:
        poly += dt * n
        dpoly += dt * dn
    if order >= 2:
        n2 = _mm(n, n)
        poly += 0.5 * dt * dt * n2
        dpoly += 0.5 * dt * dt * (_mm(dn, n) + _mm(n, dn))
    a = decay * poly
    da = -dt * a + decay * dpoly
    return a, da


@njit(cache=True, error_model="numpy")
def matern_loglik(order, variance, lengthscale, white, times, y, with_grad):
    """log p(y) under Matern-(order+1/2)(variance, lengthscale) + White(white), with gradient.

    Parameters
    ----------
    order : int, 0..2, or -1 for white noise only (then variance and lengthscale are ignored)
    times : (T,) increasing;  y : (T,) with NaN for missing
    with_grad : bool

    Returns
    -------
    log_pred : (T,) log p(y_k | y_<k), 0 where missing
    grad_pred : (T, 3) d log_pred / d(variance, lengthscale, white)  (zeros if not with_grad)
    """
    num_steps = y.shape[0]
    log_pred = np.zeros(num_steps)
    grad_pred = np.zeros((num_steps, NUM_PARAMS))
    if order < 0:
        for k in range(num_steps):
            if not math.isnan(y[k]):
                log_pred[k] = -0.5 * (LOG_2PI + math.log(white) + y[k] * y[k] / white)
                grad_pred[k, 2] = -0.5 / white + 0.5 * y[k] * y[k] / (white * white)
        return log_pred, grad_pred
    d = order + 1
    scale = 1.0 if order == 0 else (math.sqrt(3.0) if order == 1 else math.sqrt(5.0))
    lam = scale / lengthscale
    dlam_dl = -lam / lengthscale
    unit_p, unit_dp = _unit_stationary(order, lam)
    p_inf = variance * unit_p
    # d P_inf / d theta for theta = (variance, lengthscale); the white variance does not enter.
    dp0 = unit_p
    dp1 = variance * unit_dp * dlam_dl

    # Per-gap quantities, recomputed only when the gap changes (regular grids: once).
    a = np.zeros((d, d))
    da = np.zeros((d, d))
    q = np.zeros((d, d))
    dq0 = np.zeros((d, d))
    dq1 = np.zeros((d, d))
    scratch = np.zeros((d, d))
    tmp = np.zeros((d, d))
    tmp2 = np.zeros((d, d))
    last_dt = -1.0

    mean = np.zeros(d)
    cov = p_inf.copy()
    dmean = np.zeros((NUM_PARAMS, d))
    dcov = np.zeros((NUM_PARAMS, d, d))
    dcov[0] = dp0
    dcov[1] = dp1
    new_mean = np.zeros(d)
    gain = np.zeros(d)
    dgain = np.zeros(d)
    for k in range(num_steps):
        if k > 0:
            dt = times[k] - times[k - 1]
            if dt != last_dt:
                a_new, da_dlam = matern_transition(order, lam, dt)
                a[:, :] = a_new
                da[:, :] = da_dlam * dlam_dl
                sandwich_into(a, p_inf, a, scratch, tmp)
                q[:, :] = p_inf - tmp  # Q = P_inf - A P_inf A^T
                if with_grad:
                    sandwich_into(a, dp0, a, scratch, tmp)
                    dq0[:, :] = dp0 - tmp
                    sandwich_into(a, dp1, a, scratch, tmp)
                    sandwich_into(da, p_inf, a, scratch, tmp2)
                    dq1[:, :] = dp1 - tmp - tmp2 - tmp2.T
                last_dt = dt
            for i in range(d):
                total = 0.0
                for j in range(d):
                    total += a[i, j] * mean[j]
                new_mean[i] = total
            if with_grad:
                # d(A m) = dA m + A dm ;  d(A P A^T + Q) = dA P A^T + A P dA^T + A dP A^T + dQ
                sandwich_into(da, cov, a, scratch, tmp2)
                for g in range(NUM_PARAMS):
                    for i in range(d):
                        total = 0.0
                        for j in range(d):
                            total += a[i, j] * dmean[g, j]
                            if g == 1:
                                total += da[i, j] * mean[j]
                        gain[i] = total  # reuse as scratch vector
                    dmean[g, :] = gain
                    sandwich_into(a, dcov[g], a, scratch, tmp)
                    if g == 0:
                        dcov[g] = tmp + dq0
                    elif g == 1:
                        dcov[g] = tmp + tmp2 + tmp2.T + dq1
                    else:
                        dcov[g] = tmp
            sandwich_into(a, cov, a, scratch, tmp)
            cov[:, :] = tmp + q
            mean[:] = new_mean
        if math.isnan(y[k]):
            continue
        # Scalar measurement y = h^T s + e with h = e_1.
        s = cov[0, 0] + white
        if not s > 0.0:
            # Round-off exhausted the predictive variance (no white part, extreme lengthscale):
            # the parameters are numerically impossible, not just unlikely.
            log_pred[k] = -np.inf
            return log_pred, np.zeros((num_steps, NUM_PARAMS))
        r = y[k] - mean[0]
        for i in range(d):
            gain[i] = cov[i, 0] / s
        log_pred[k] = -0.5 * (LOG_2PI + math.log(s) + r * r / s)
        if with_grad:
            for g in range(NUM_PARAMS):
                ds = dcov[g, 0, 0] + (1.0 if g == 2 else 0.0)
                dr = -dmean[g, 0]
                grad_pred[k, g] = -0.5 * (ds / s + 2.0 * r * dr / s - r * r * ds / (s * s))
                for i in range(d):
                    dgain[i] = (dcov[g, i, 0] - gain[i] * ds) / s
                for i in range(d):
                    dmean[g, i] += dgain[i] * r + gain[i] * dr
                # P = P^- - K S K^T
                for i in range(d):
                    for j in range(d):
                        dcov[g, i, j] -= dgain[i] * s * gain[j] + gain[i] * ds * gain[j] + gain[i] * s * dgain[j]
        for i in range(d):
            mean[i] += gain[i] * r
        for i in range(d):
            for j in range(d):
                cov[i, j] -= gain[i] * s * gain[j]
        for i in range(d):
            for j in range(i + 1, d):
                mid = 0.5 * (cov[i, j] + cov[j, i])
                cov[i, j] = mid
                cov[j, i] = mid
    return log_pred, grad_pred
