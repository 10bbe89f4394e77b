"""Pure predict and update steps in NumPy: the paper's filter, the RTS smoother, and the
reference the compiled core (:mod:`gpnoise.filters.kalman`) is tested against.

Every function broadcasts over leading axes (for example a batch of posterior draws):
means are (..., n), covariances (..., n, n). The measurement mask is shared by the batch.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gpnoise._constants import LOG_2PI
from gpnoise.errors import InputError

__all__ = ["Update", "gaussian_logpdf_chol", "predict", "rts", "symmetrize", "update"]


def symmetrize(cov: np.ndarray) -> np.ndarray:
    """(P + P^T) / 2 over the last two axes: removes round-off asymmetry."""
    return 0.5 * (cov + np.swapaxes(cov, -1, -2))


def predict(mean: np.ndarray, cov: np.ndarray, transition: np.ndarray, process_cov: np.ndarray):
    """Time update: x^- = F x, P^- = F P F^T + Q.

    Shapes: mean (..., n), cov (..., n, n), transition (..., n, n), process_cov (..., n, n).
    """
    mean = np.einsum("...ij,...j->...i", transition, mean)
    cov = transition @ cov @ np.swapaxes(transition, -1, -2) + process_cov
    return mean, symmetrize(cov)


class Update(NamedTuple):
    """Output of a measurement update; shapes as in :func:`update`."""

    mean: np.ndarray
    cov: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    log_pred: np.ndarray


def gaussian_logpdf_chol(residual: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """log N(residual; 0, S) given the lower Cholesky factor of S; shapes (..., k), (..., k, k)."""
    k = residual.shape[-1]
    white = np.linalg.solve(chol, residual[..., None])[..., 0]
    log_det = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    return -0.5 * (np.sum(white**2, axis=-1) + log_det + k * LOG_2PI)


def update(
    mean: np.ndarray,
    cov: np.ndarray,
    z: np.ndarray,
    measurement: np.ndarray,
    measurement_cov: np.ndarray,
    predicted_z: np.ndarray | None = None,
) -> Update:
    """Measurement update in Joseph form, skipping missing (NaN) axes of ``z``.

    S = H P H^T + R,  K = P H_o^T S_oo^{-1},  x = x^- + K (z_o - zhat_o),
    P = (I - K H_o) P (I - K H_o)^T + K R_oo K^T.
    The Joseph form keeps P symmetric positive semi-definite, also for a singular R
    (noise with no white part).

    Parameters
    ----------
    mean : (..., n) predicted mean.
    cov : (..., n, n) predicted covariance.
    z : (m,) measurement shared by the batch, or (..., m) one per member, NaN where missing (one pattern
        for the whole batch).
    measurement : (m, n) or (..., m, n) H.
    measurement_cov : (m, m) or (..., m, m) R (may be singular).
    predicted_z : (..., m), optional
        The predicted measurement; H x^- by default (the paper's filter passes its own).

    Returns
    -------
    Update
        mean (..., n), cov (..., n, n), innovation (..., m) NaN where missing,
        innovation_cov (..., m, m) for all axes, log_pred (...) over observed axes.
    """
    H = measurement
    predicted_z = np.einsum("...ij,...j->...i", H, mean) if predicted_z is None else predicted_z
    cross = cov @ np.swapaxes(H, -1, -2)  # P H^T, (..., n, m)
    innovation_cov = symmetrize(H @ cross + measurement_cov)
    innovation = z - predicted_z
    observed = ~np.isnan(z.reshape(-1, z.shape[-1])[0])  # the batch's one pattern
    if not np.any(observed):
        return Update(mean, cov, innovation, innovation_cov, np.zeros(mean.shape[:-1]))
    idx = np.flatnonzero(observed)
    s_oo = innovation_cov[..., idx[:, None], idx[None, :]]
    r_oo = np.broadcast_to(measurement_cov, innovation_cov.shape)[..., idx[:, None], idx[None, :]]
    residual = innovation[..., idx]
    try:
        chol = np.linalg.cholesky(s_oo)
    except np.linalg.LinAlgError:
        raise InputError(
            "noise: the innovation covariance is not positive definite (an observed axis has no "
            "measurement-noise variance left)"
        ) from None
    # K = P H_o^T S_oo^{-1}, via two triangular solves on the transposed system.
    gain_t = np.linalg.solve(np.swapaxes(chol, -1, -2), np.linalg.solve(chol, np.swapaxes(cross[..., idx], -1, -2)))
    gain = np.swapaxes(gain_t, -1, -2)  # (..., n, k)
    new_mean = mean + np.einsum("...ik,...k->...i", gain, residual)
    h_o = np.broadcast_to(H, (*mean.shape[:-1], *H.shape[-2:]))[..., idx, :]
    n = mean.shape[-1]
    factor = np.eye(n) - gain @ h_o
    new_cov = factor @ cov @ np.swapaxes(factor, -1, -2) + gain @ r_oo @ gain_t
    log_pred = gaussian_logpdf_chol(residual, chol)
    return Update(new_mean, symmetrize(new_cov), innovation, innovation_cov, log_pred)


def _solve_psd(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """matrix^{-1} rhs for a symmetric PSD matrix; least squares if it is singular."""
    try:
        return np.linalg.solve(matrix, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(matrix, rhs, rcond=None)[0]


def rts(
    mean: np.ndarray, cov: np.ndarray, predicted_mean: np.ndarray, predicted_cov: np.ndarray, transition: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel smoother over filtered and predicted moments (T, N), (T, N, N).

    G_k = P_k F_k^T (P_{k+1}^-)^{-1},  x^s_k = x_k + G_k (x^s_{k+1} - x^-_{k+1}),
    P^s_k = P_k + G_k (P^s_{k+1} - P^-_{k+1}) G_k^T  (Sarkka 2013, "Bayesian Filtering and
    Smoothing", Theorem 8.2); ``transition`` (T - 1, N, N) holds F_k from step k to k + 1.
    """
    smoothed_mean, smoothed_cov = mean.copy(), cov.copy()
    for k in range(mean.shape[0] - 2, -1, -1):
        gain = _solve_psd(predicted_cov[k + 1], transition[k] @ cov[k]).T
        smoothed_mean[k] = mean[k] + gain @ (smoothed_mean[k + 1] - predicted_mean[k + 1])
        smoothed_cov[k] = symmetrize(cov[k] + gain @ (smoothed_cov[k + 1] - predicted_cov[k + 1]) @ gain.T)
    return smoothed_mean, smoothed_cov
