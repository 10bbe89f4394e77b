"""The unscented filter's halves on the augmented state of :mod:`gpnoise.filters.nonlinear`: van der Merwe's scaled
sigma points (filterpy's ``MerweScaledSigmaPoints``), the user's f and h on their state parts, and the compiled
weighted moments of the prediction and the update (filterpy's ``UnscentedKalmanFilter``, observed axes only).

``system`` below is a :class:`gpnoise.NonlinearSystem` (its f, h and their checked forms); the functions take it
as an argument so that this module sits below the one that defines it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
from numba import njit

from gpnoise._constants import LOG_2PI
from gpnoise.errors import InputError
from gpnoise.filters.factors import cholesky_into
from gpnoise.filters.steps import symmetrize

__all__ = ["sigma_point_set", "sigma_points", "ukf_moved", "ukf_predict", "ukf_update", "unscented_predict",
           "unscented_update"]  # fmt: skip


def sigma_point_set(mean: np.ndarray, cov: np.ndarray, scale: float, n: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """(2N + 1, N): the mean, then mean +/- the columns of the lower Cholesky factor of scale * cov (filterpy's
    points), and the rows whose state part (the first n coordinates) differs from the mean's: the factor's
    columns past n are zero there, so those points repeat the mean's f(x) and h(x). A covariance that is only
    semi-definite (a noise state the data determine, with no white part on its axis) has no Cholesky factor:
    then the symmetric root V sqrt(max(L, 0)) of its eigendecomposition, which gives the same moments for a
    linear f and h."""
    size = mean.size
    sigmas = np.empty((2 * size + 1, size))
    if sigma_points(mean, cov, scale, sigmas):
        return sigmas, _state_rows(size, n)
    values, vectors = np.linalg.eigh(scale * cov)
    if values.min() < -1e-9 * max(values.max(), 1e-300):
        raise InputError("ukf: the state covariance is not positive semi-definite; check Q, P0 and the "
                         "sigma-point parameters") from None  # fmt: skip
    root = vectors * np.sqrt(np.maximum(values, 0.0))
    sigmas = np.vstack([mean, mean + root.T, mean - root.T])
    return sigmas, tuple(np.flatnonzero(np.any(sigmas[:, :n] != mean[:n], axis=1)).tolist())


#: :func:`unscented_update`'s code when the measured points are not all finite.
NOT_FINITE = 2


@functools.cache
def _state_rows(size: int, n: int) -> tuple[int, ...]:
    """The sigma points (of 2 size + 1) that a Cholesky factor's first n columns move in the state part."""
    return (*range(1, n + 1), *range(size + 1, size + n + 1))


@njit(cache=True, nogil=True, error_model="numpy")
def sigma_points(mean, cov, scale, out):
    """The sigma points (2N + 1, N) of mean (N,) and cov (N, N) into out, from the lower Cholesky factor of
    scale * cov (its lower triangle read); False, out unfinished, when that is not positive definite."""
    size = mean.shape[0]
    root = np.zeros((size, size))
    if not cholesky_into(cov, np.arange(size), size, scale, root):
        return False
    for i in range(size):
        out[0, i] = mean[i]
    for j in range(size):
        for i in range(size):
            out[1 + j, i] = mean[i] + root[i, j]
            out[1 + size + j, i] = mean[i] - root[i, j]
    return True


def _each_state(raw: Callable, checked: Callable, sigmas: np.ndarray, n: int, rows: tuple[int, ...],
                size: int) -> np.ndarray:  # fmt: skip
    """The user's function of point[:n] for every sigma point (k, N), (k, size): ``raw`` called once for all the
    points outside ``rows`` (those whose state part is the mean's, with the same values) and once for each of
    ``rows``. Its finiteness is left to the compiled step that reads it (which returns a code, and then
    :func:`_each_state_checked` names the point); a wrong shape or type goes to it at once."""
    states = sigmas[:, :n]
    try:
        values = [raw(states[0])] * sigmas.shape[0]
        for i in rows:
            values[i] = raw(states[i])
        out = np.array(values, dtype=float)
        if out.shape == (sigmas.shape[0], size):
            return out
    except (TypeError, ValueError):  # a wrong shape or type: checked names it, or converts it
        pass
    return _each_state_checked(checked, sigmas, n, rows)


def _each_state_checked(checked: Callable, sigmas: np.ndarray, n: int, rows: tuple[int, ...]) -> np.ndarray:
    """:func:`_each_state` through ``checked`` (the function with its output checked and converted, an error
    naming it and the point otherwise): the first point, then every point of ``rows``."""
    states = sigmas[:, :n]
    first = checked(states[0])
    out = np.empty((sigmas.shape[0], first.size))
    out[:] = first
    for i in rows:
        out[i] = checked(states[i])
    return out


def ukf_moved(system, sigmas, rows, dt, n, noise_trans) -> np.ndarray:
    """The sigma points (2N + 1, N) through the augmented motion: f on the state, the noise's transition on s."""
    moved = _each_state(lambda x: system.f(x, dt), lambda x: system.motion(x, dt), sigmas, n, rows, n)
    if not math.isfinite(moved.sum()):
        moved = _each_state_checked(lambda x: system.motion(x, dt), sigmas, n, rows)
    return np.hstack([moved, sigmas[:, n:] @ noise_trans[n:, n:].T])


def ukf_predict(system, mean, cov, dt, n, noise_part, scale, mean_weights, cov_weights, out_mean, out_cov):
    """filterpy's UnscentedKalmanFilter.predict on the augmented state into out_mean (N,), out_cov (N, N): f on
    the sigma points' state parts, the noise's transition on theirs, then the weighted moments plus the
    augmented process covariance (compiled)."""
    sigmas, rows = sigma_point_set(mean, cov, scale, n)
    moved = _each_state(lambda x: system.f(x, dt), lambda x: system.motion(x, dt), sigmas, n, rows, n)
    if unscented_predict(sigmas, moved, noise_part[0], noise_part[1], system.process_cov(dt), mean_weights,
                         cov_weights, out_mean, out_cov):  # fmt: skip
        _each_state_checked(lambda x: system.motion(x, dt), sigmas, n, rows)  # names the point f failed at


@njit(cache=True, nogil=True)
def _centre(points, weights, out):
    """The weighted mean of points (k, d) into out (d,), then subtracted from every point (in place)."""
    for i in range(points.shape[1]):
        acc = 0.0
        for p in range(points.shape[0]):
            acc += weights[p] * points[p, i]
        out[i] = acc
    for p in range(points.shape[0]):
        for i in range(points.shape[1]):
            points[p, i] -= out[i]


@njit(cache=True, nogil=True, error_model="numpy")
def unscented_predict(sigmas, moved, noise_trans, noise_proc, q, mean_weights, cov_weights, out_mean, out_cov):
    """The unscented prediction into out_mean (N,), out_cov (N, N): the points (k, N) moved, their state parts
    to moved (k, n) and their noise parts by noise_trans's noise block; the weighted mean and covariance plus
    the process covariance, q (n, n) on the state's block and noise_proc's noise block (N, N) beside it. Returns
    1 when moved is not all finite (nothing written), else 0."""
    points, size, n = sigmas.shape[0], sigmas.shape[1], moved.shape[1]
    if not math.isfinite(moved.sum()):
        return 1
    through = np.empty((points, size))
    for p in range(points):
        for i in range(n):
            through[p, i] = moved[p, i]
        for i in range(n, size):
            acc = 0.0
            for j in range(n, size):
                acc += noise_trans[i, j] * sigmas[p, j]
            through[p, i] = acc
    _centre(through, mean_weights, out_mean)
    for i in range(size):
        for j in range(i + 1):
            acc = 0.0
            for p in range(points):
                acc += cov_weights[p] * through[p, i] * through[p, j]
            if i < n:
                acc += 0.5 * (q[i, j] + q[j, i])
            elif j >= n:
                acc += 0.5 * (noise_proc[i, j] + noise_proc[j, i])
            out_cov[i, j] = acc
            out_cov[j, i] = acc
    return 0


def ukf_update(system, mean, cov, z, sigmas, rows, n, m, noise_h, white, mean_weights, cov_weights, new_mean,
                new_cov, innovation, innovation_cov, zhat) -> float:  # fmt: skip
    """filterpy's UnscentedKalmanFilter.update on the sigma points of the prediction, observed axes only:
    S = sum W_c (Z - zhat)(Z - zhat)^T + R, K = P_xz S^-1, x = x^- + K (z - zhat), P = P^- - K S K^T, written
    into new_mean, new_cov, innovation, innovation_cov and zhat; compiled (:func:`unscented_update`) unless
    the measurements have the user's residual. Returns log p(z | past)."""
    measured = _each_state(system.h, lambda x: system.measure(x, m), sigmas, n, rows, m)
    if system.residual is None:
        logp, code = unscented_update(mean, cov, sigmas, measured, noise_h, white, z, mean_weights, cov_weights,
                                      zhat, innovation, new_mean, new_cov, innovation_cov)  # fmt: skip
        if code == NOT_FINITE:
            _each_state_checked(lambda x: system.measure(x, m), sigmas, n, rows)  # names the point h failed at
        if code:
            raise InputError("noise: the innovation covariance is not positive definite (an observed axis has no "
                             "measurement-noise variance left)")  # fmt: skip
        return logp
    if not math.isfinite(measured.sum()):
        measured = _each_state_checked(lambda x: system.measure(x, m), sigmas, n, rows)
    points = measured + sigmas[:, n:] @ noise_h.T
    zhat[:] = system.average(points, mean_weights)
    spread = np.array([system.difference(p, zhat) for p in points])
    innovation_cov[:] = symmetrize((cov_weights[:, None] * spread).T @ spread + white)
    innovation[:] = system.difference(z, zhat)
    observed = np.flatnonzero(~np.isnan(z))
    new_mean[:], new_cov[:] = mean, cov
    if not observed.size:
        return 0.0
    s_oo = innovation_cov[np.ix_(observed, observed)]
    cross = (cov_weights[:, None] * (sigmas - mean)).T @ spread[:, observed]  # P_xz, (N, k)
    try:
        chol = np.linalg.cholesky(s_oo)
    except np.linalg.LinAlgError:
        raise InputError("noise: the innovation covariance is not positive definite (an observed axis has no "
                         "measurement-noise variance left)") from None  # fmt: skip
    gain = np.linalg.solve(s_oo, cross.T).T
    new_cov[:] = symmetrize(cov - gain @ s_oo @ gain.T)
    new_mean += gain @ innovation[observed]
    whitened = np.linalg.solve(chol, innovation[observed])
    return -0.5 * float(whitened @ whitened + observed.size * LOG_2PI) - float(np.log(np.diag(chol)).sum())


@njit(cache=True, nogil=True, error_model="numpy")
def unscented_update(mean, cov, sigmas, measured, noise_h, white, z, mean_weights, cov_weights, zhat, innovation,
                     out_mean, out_cov, innovation_cov):  # fmt: skip
    """The unscented update on z (m,), NaN where missing: the points (k, N) measured as measured (k, m) plus
    noise_h (m, N - n) times their noise parts; zhat, the innovation z - zhat, innovation_cov (m, m) and the
    updated out_mean (N,), out_cov (N, N) written (the prediction's where nothing is observed). Over the
    observed axes o: S_oo = L L^T, W = P_xo L^-T, x = x^- + W L^-1 (z - zhat)_o, P = P^- - W W^T. Returns
    (log p(z | past), code): NOT_FINITE when measured is not all finite (nothing written), 1 when S_oo is not
    positive definite, else 0."""
    points, size, m = sigmas.shape[0], sigmas.shape[1], z.shape[0]
    if not math.isfinite(measured.sum()):
        return 0.0, NOT_FINITE
    n = size - noise_h.shape[1]
    spread = np.empty((points, m))
    for p in range(points):
        for c in range(m):
            acc = measured[p, c]
            for i in range(n, size):
                acc += noise_h[c, i - n] * sigmas[p, i]
            spread[p, c] = acc
    _centre(spread, mean_weights, zhat)
    for c in range(m):
        innovation[c] = z[c] - zhat[c]
    for c in range(m):
        for b in range(c + 1):
            acc = 0.5 * (white[c, b] + white[b, c])
            for p in range(points):
                acc += cov_weights[p] * spread[p, c] * spread[p, b]
            innovation_cov[c, b] = acc
            innovation_cov[b, c] = acc
    observed = np.empty(m, dtype=np.int64)
    k = 0
    for c in range(m):
        if not math.isnan(z[c]):
            observed[k] = c
            k += 1
    out_mean[:] = mean
    out_cov[:] = cov
    if k == 0:
        return 0.0, 0
    chol = np.zeros((k, k))
    if not cholesky_into(innovation_cov, observed, k, 1.0, chol):
        return 0.0, 1
    logdet = 0.0
    for a in range(k):
        logdet += math.log(chol[a, a])
    whitened = np.empty(k)
    quad = 0.0
    for a in range(k):
        acc = innovation[observed[a]]
        for e in range(a):
            acc -= chol[a, e] * whitened[e]
        whitened[a] = acc / chol[a, a]
        quad += whitened[a] * whitened[a]
    # W = P_xo L^-T, row by row: L W_i^T = P_xo,i^T
    gain = np.empty((size, k))
    for i in range(size):
        for a in range(k):
            acc = 0.0
            for p in range(points):
                acc += cov_weights[p] * (sigmas[p, i] - mean[i]) * spread[p, observed[a]]
            for e in range(a):
                acc -= chol[a, e] * gain[i, e]
            gain[i, a] = acc / chol[a, a]
    for i in range(size):
        acc = 0.0
        for a in range(k):
            acc += gain[i, a] * whitened[a]
        out_mean[i] += acc
    for i in range(size):
        for j in range(i + 1):
            acc = 0.0
            for a in range(k):
                acc += gain[i, a] * gain[j, a]
            value = 0.5 * (cov[i, j] + cov[j, i]) - acc
            out_cov[i, j] = value
            out_cov[j, i] = value
    return -0.5 * (quad + k * LOG_2PI) - logdet, 0
