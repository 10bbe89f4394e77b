"""Coregionalisation of the fitting families: the ICM and LMC builders and their mixing matrices."""

from __future__ import annotations

import numpy as np
from numba import njit

from gpnoise.families.builders import ZEROED, NoiseArrays, code_shape, family_model, gap_arrays
from gpnoise.statespace.linalg import place2, place3

__all__ = ["coregional_arrays", "coregionalisation", "cpc_cholesky", "icm_model"]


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


def icm_model(codes, nugget: bool, params: np.ndarray, m: int, gaps: np.ndarray, with_grad: bool) -> NoiseArrays:
    """The intrinsic coregionalisation model K(tau) = B rho(tau) + diag(white) delta(tau) of m axes, with
    sensitivities: rho the unit-variance base kernel of ``codes`` (one code, :func:`family_model`); with
    several codes, the linear model of coregionalisation sum_q B_q rho_q(tau) + diag(white) delta(tau).

    params = (variance_0..m-1, cpc_odds (m(m-1)/2), the base's shape parameters) for each latent kernel,
    then white_variance_0..m-1 when ``nugget``. With v = (L (x) h) s for m independent unit copies s of
    the base state and B = L L^T, the state (L (x) I) s has A = I (x) A_1, Q = B (x) Q_1, P_inf = B (x)
    P_1 and H = I (x) h: B enters only covariances, so the core's sensitivities (no derivative of H) give
    the exact gradient. The LMC stacks the latents' states (A, Q, P_inf block diagonal, H side by side),
    each latent written straight into its block of the one set of arrays.
    The :class:`~gpnoise.families.builders.NoiseArrays` of N = m sum_q d_q states and m measurement axes.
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
        b, db = coregionalisation(params[start : start + count], m)
        _coregionalise_into(tuple(unit), b, db, m, gaps, bool(with_grad), out, state, start)
        start, state = start + count, state + m * code_shape(code)[0]
    out = NoiseArrays(*out)
    if nugget:
        for a in range(m):
            out.measurement_cov[0, a, a] = params[start + a]
            out.d_measurement_cov[0, start + a, a, a] = 1.0
    return out


def coregional_arrays(units, mixing, white: np.ndarray, gaps: np.ndarray) -> NoiseArrays:
    """The joint model of m axes from discretised latent kernels, without sensitivities: the one assembly of
    :func:`icm_model`, for kernel objects (:class:`gpnoise.kernels.Coregional`, :class:`~gpnoise.kernels.LMC`).

    units[q] = (A_q (U, d, d), Q_q (U, d, d), P_q (d, d), h_q (d,)) latent q's discrete form on ``gaps`` (U,);
    mixing[q] = B_q (m, m); white (m, m) the measurement covariance. States stacked per latent as
    :func:`icm_model`'s: A = I (x) A_q, Q = B_q (x) Q_q, P_inf = B_q (x) P_q, H = I (x) h_q.
    """
    m = white.shape[0]
    size = m * sum(unit[2].shape[0] for unit in units)
    out = _coregional_arrays(0, size, m, gaps.shape[0], False)
    no_grad = np.zeros((0, m, m))
    state = 0
    for (trans, proc, prior, obs), b in zip(units, mixing, strict=True):
        d = prior.shape[0]
        empty = np.zeros((1, 0, gaps.shape[0], d, d))
        unit = (np.ascontiguousarray(trans, dtype=float)[None], np.ascontiguousarray(proc, dtype=float)[None],
                np.ascontiguousarray(obs, dtype=float).reshape(1, 1, d), np.zeros((1, 1, 1)),
                np.ascontiguousarray(prior, dtype=float)[None], empty, empty.copy(), np.zeros((1, 0, 1, 1)),
                np.zeros((1, 0, d, d)), np.zeros(0, dtype=np.bool_))  # fmt: skip
        _coregionalise_into(unit, np.ascontiguousarray(b, dtype=float), no_grad, m, gaps, False, out, state, 0)
        state += m * d
    out[3][0] = white
    return NoiseArrays(*out)


@njit(cache=True, nogil=True, error_model="numpy")
def _coregional_arrays(num, size, m, unique, with_grad):
    """Zeroed model arrays (shapes as :func:`family_model`) of a coregionalised model: ``size`` states,
    m measurement axes, ``num`` parameters; the four per-gap arrays in one block (see :func:`_empty_model`)."""
    trans, proc, dtrans, dproc = gap_arrays(num, size, unique, with_grad, ZEROED)
    h = np.zeros((1, m, size))
    r = np.zeros((1, m, m))
    dr = np.zeros((1, num, m, m))
    p0 = np.zeros((1, size, size))
    dp0 = np.zeros((1, num, size, size))
    varies = np.zeros(num, dtype=np.bool_)
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _coregionalise_into(unit, b, db, m, gaps, with_grad, out, state, first):
    """Write m coregionalised copies of a base model (the tuple of :func:`family_model`) into the model ``out``
    (:func:`_coregional_arrays`): states [state, state + m d), B = ``b`` (m, m) and its derivatives ``db``
    (G, m, m) in the parameters from ``first`` on (G = 0: none), the base's shape parameters after them."""
    trans1, proc1, h1, _, p1, dtrans1, dproc1, _, dp1, varies1 = unit
    trans, proc, h, _, p0, dtrans, dproc, _, dp0, varies = out
    d = p1.shape[1]
    base = varies1.shape[0]
    mixing = db.shape[0]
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
    shape0 = first + mixing  # the first shape parameter's slot
    for a in range(m):
        for c in range(m):
            row, col = state + a * d, state + c * d
            place3(proc[0], proc1[0], row, col, b[a, c])
            place2(p0[0], p1[0], row, col, b[a, c])
            for g in range(mixing):
                place2(dp0[0, first + g], p1[0], row, col, db[g, a, c])
                if with_grad:
                    place3(dproc[0, first + g], proc1[0], row, col, db[g, a, c])
            for j in range(base - 1):
                place2(dp0[0, shape0 + j], dp1[0, 1 + j], row, col, b[a, c])
                if with_grad:
                    place3(dproc[0, shape0 + j], dproc1[0, 1 + j], row, col, b[a, c])
        row = state + a * d
        place3(trans[0], trans1[0], row, row, 1.0)
        for i in range(d):
            h[0, a, row + i] = h1[0, 0, i]
        if with_grad:
            for j in range(base - 1):
                place3(dtrans[0, shape0 + j], dtrans1[0, 1 + j], row, row, 1.0)
    for j in range(base - 1):
        varies[shape0 + j] = varies1[1 + j]
