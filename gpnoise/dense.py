"""Dense Gaussian algebra shared by the exact references, the dense likelihoods and the simulators: one jittered
Cholesky factor and one whitened log density, so every dense path computes them the same way."""

from __future__ import annotations

import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)

from gpnoise._constants import DENSE_JITTER, LOG_2PI

__all__ = ["cholesky_with_jitter", "lower_solve", "sequential_log_densities"]


def cholesky_with_jitter(matrix: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of ``matrix`` (k, k); retries with a relative diagonal jitter if it fails.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.dense import cholesky_with_jitter
    >>> cholesky_with_jitter(np.array([[4.0, 2.0], [2.0, 2.0]]))
    array([[2., 0.],
           [1., 1.]])
    """
    try:
        return np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        scale = DENSE_JITTER * max(float(np.max(np.diag(matrix))), 1e-300)
        return np.linalg.cholesky(matrix + scale * np.eye(matrix.shape[0]))


def lower_solve(chol: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``chol``^-1 ``rhs`` for a lower-triangular ``chol`` (k, k) and ``rhs`` (k,) or (k, a)."""
    return scipy.linalg.solve_triangular(chol, rhs, lower=True, check_finite=False)


def sequential_log_densities(chol: np.ndarray, white: np.ndarray) -> np.ndarray:
    """log p(y_i | y_<i) of each entry of a Gaussian vector, from its covariance's lower Cholesky factor ``chol``
    (k, k) and its whitened residual ``white = chol^-1 (y - mean)``, (k,) or (k, a) for ``a`` vectors sharing the
    covariance. Their sum is the joint log density.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.dense import sequential_log_densities
    >>> float(sequential_log_densities(np.eye(1), np.zeros(1))[0])  # log N(0; 0, 1)
    -0.9189385332046727
    """
    log_diagonal = np.log(np.diag(chol)).reshape(-1, *([1] * (white.ndim - 1)))
    return -0.5 * white**2 - log_diagonal - 0.5 * LOG_2PI
