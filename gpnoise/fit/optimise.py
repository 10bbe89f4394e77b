"""L-BFGS-B for the fitting layer, with the BLAS it calls held to one thread.

SciPy's L-BFGS-B (C since SciPy 1.15) calls BLAS on its small history matrices at every iteration.
OpenBLAS's pool has one thread per core. Each call wakes the pool, and a woken thread that finds its
core busy costs milliseconds. Measured on 2 cores with 3 parameters: 0.07-0.1 ms per evaluation on
one thread, against 0.1-10 ms on the default two while the other core was busy. The O(T) likelihoods never call BLAS on
large matrices, so one thread costs them nothing. The dense likelihoods (an O(T^3) Cholesky) keep
the pool.

The limit applies to the whole process, and OpenBLAS ignores a change of its pool made from any
thread but the main one once the pool has started (measured with OpenBLAS 0.3.31). So the limit is
set only from the main thread, and it is counted: the outermost block restores the pool. A fit in a
worker thread (``fit_many`` on a threaded Dask worker) runs on the pool as it finds it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from functools import cache

import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)

__all__ = ["HESSIAN_STEP", "gradient_hessian", "lbfgs", "one_blas_thread"]

#: Relative step of the finite-difference Hessians: central differences of an exact gradient, whose error is
#: O(step^2) of the curvature's own scale.
HESSIAN_STEP = 1e-4

_depth = [0]  # blocks open in the main thread


@cache
def _controller():
    """threadpoolctl's view of the loaded BLAS libraries, taken once (it reads every loaded library: a few
    ms). SciPy's own OpenBLAS, the one L-BFGS-B calls, is loaded by ``import scipy.optimize`` above."""
    import threadpoolctl

    return threadpoolctl.ThreadpoolController()


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS on one thread inside the block (from the main thread; elsewhere, nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    limiter = _controller().limit(limits=1, user_api="blas") if _depth[0] == 0 else None
    _depth[0] += 1
    try:
        yield
    finally:
        _depth[0] -= 1
        if limiter is not None:
            limiter.restore_original_limits()


def lbfgs(
    objective: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: np.ndarray,
    bounds: list[tuple[float, float]] | None = None,
    dense: bool = False,
) -> scipy.optimize.OptimizeResult:
    """Minimise ``objective`` (returning the value and its gradient) from x0 (n,) by L-BFGS-B.

    BLAS stays on one thread unless ``dense`` (the objective factorises large matrices itself).
    """
    with nullcontext() if dense else one_blas_thread():
        return scipy.optimize.minimize(objective, x0, jac=True, method="L-BFGS-B", bounds=bounds)


def gradient_hessian(gradient: Callable[[np.ndarray], np.ndarray], x: np.ndarray, step: float = HESSIAN_STEP):
    """The Hessian (P, P) of a function at ``x`` (P,) from its exact ``gradient`` (P,) -> (P,): central
    differences with the step ``step`` max(1, |x_j|) in coordinate j, symmetrised. The one Hessian of the
    fitting layer (ML-II's and the Laplace approximation's covariances).

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.fit.optimise import gradient_hessian
    >>> gradient_hessian(lambda x: np.array([2.0 * x[0] + x[1], x[0]]), np.zeros(2)).round(6)
    array([[2., 1.],
           [1., 0.]])
    """
    size = x.size
    hessian = np.empty((size, size))
    for j in range(size):
        delta = step * max(1.0, abs(float(x[j])))
        up, down = x.copy(), x.copy()
        up[j] += delta
        down[j] -= delta
        hessian[:, j] = (gradient(up) - gradient(down)) / (2.0 * delta)
    return 0.5 * (hessian + hessian.T)


#: The step of :func:`central_gradient` (in the log parameters: a relative step of 1e-5).
DIFFERENCE_STEP = 1e-5


def central_gradient(value: Callable[[np.ndarray], float], x: np.ndarray, step: float = DIFFERENCE_STEP) -> np.ndarray:
    """The gradient (P,) of ``value`` at ``x`` (P,) by central differences (2 P evaluations): the gradient of
    the likelihoods the package does not differentiate (the extended and unscented filters'), an error of order
    step^2 in the log parameters.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.fit.optimise import central_gradient
    >>> central_gradient(lambda x: float(x[0] ** 2 + 3.0 * x[1]), np.array([1.0, 0.0])).round(6)
    array([2., 3.])
    """
    grad = np.zeros(x.size)
    for j in range(x.size):
        up, down = x.copy(), x.copy()
        up[j] += step
        down[j] -= step
        grad[j] = (value(up) - value(down)) / (2.0 * step)
    return grad
