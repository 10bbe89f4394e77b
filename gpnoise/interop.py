"""filterpy interop: put a GP noise model into a filterpy loop, or bring a filterpy filter here.

filterpy is optional (``pip install gpnoise[interop]``) and imported only when called.

- :func:`to_filterpy` returns a ``filterpy.kalman.KalmanFilter`` on the augmented state
  [x; s_1; ...; s_m] (the system's state first, so ``kf.x[:n]`` is the state estimate), with F
  and Q the exact discretisation of the system and the noise over one step ``dt`` and R the
  white part of the noise. A filterpy loop (``predict`` before every measurement but the
  first, then ``update``) reproduces ``gpnoise.filter(..., method="augmented")`` on that grid.
- :func:`from_filterpy` reads a user's filter (F, H, Q, x, P, R) as a :class:`LinearGaussian`
  and one White kernel per axis from the diagonal of R, ready for a GP noise term to be added.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gpnoise.errors import InputError
from gpnoise.filters.model import one_step_model
from gpnoise.kernels import Kernel, White
from gpnoise.system import ContinuousLinear, LinearGaussian, check_system
from gpnoise.validation import check_kernels, check_number

__all__ = ["from_filterpy", "to_filterpy"]


def _filterpy():
    try:
        from filterpy.kalman import KalmanFilter
    except ImportError:
        raise InputError("filterpy is not installed: pip install 'gpnoise[interop]' (or filterpy)") from None
    return KalmanFilter


def to_filterpy(system: LinearGaussian | ContinuousLinear, noise: Kernel | Sequence[Kernel], dt: float):
    """A ``filterpy.kalman.KalmanFilter`` running the exact augmented filter on a regular step ``dt``.

    Parameters
    ----------
    system : ContinuousLinear (discretised on dt) or LinearGaussian (its F, Q taken as one step)
    noise : Kernel or list of m Kernels with exact state-space forms
    dt : float, the step between measurements

    Returns
    -------
    filterpy.kalman.KalmanFilter with dim_x = n + sum of the noise states, dim_z = m; x, P hold
    the prior at the first measurement (call ``update`` first, ``predict`` before each later one).

    Examples
    --------
    >>> import gpnoise
    >>> from gpnoise.interop import to_filterpy
    >>> from gpnoise.kernels import Matern32, White
    >>> kf = to_filterpy(gpnoise.constant_velocity(accel_var=0.1), Matern32(0.04, 1.0) + White(1e-4), dt=0.1)
    >>> kf.x.shape, kf.F.shape  # the augmented state: position, velocity and the Matern-3/2's two states
    ((4, 1), (4, 4))
    """
    kalman_filter = _filterpy()
    system = check_system(system)
    if isinstance(system, LinearGaussian) and (system.F.ndim == 3 or system.Q.ndim == 3):
        raise InputError("system: filterpy takes one constant F and Q; give a constant system or ContinuousLinear")
    kernels = check_kernels(noise, system.measurement_dim)
    dt = check_number("dt", dt, 0.0)
    model = one_step_model(system, kernels, dt)
    size, m = model.transition.shape[-1], system.measurement_dim
    kf = kalman_filter(dim_x=size, dim_z=m)
    kf.F = model.transition[0, 0].copy()
    kf.Q = model.process_cov[0, 0].copy()
    kf.H = model.measurement[0].copy()
    kf.R = model.measurement_cov[0].copy()
    kf.x = model.prior_mean[0].copy().reshape(size, 1)
    kf.P = model.prior_cov[0].copy()
    return kf


def from_filterpy(kf) -> tuple[LinearGaussian, list[White]]:
    """(LinearGaussian from kf's F, H, Q, x, P; one White kernel per axis from the diagonal of R).

    Examples
    --------
    >>> import numpy as np
    >>> from filterpy.kalman import KalmanFilter
    >>> from gpnoise.interop import from_filterpy
    >>> kf = KalmanFilter(dim_x=2, dim_z=1)
    >>> kf.F = np.array([[1.0, 0.1], [0.0, 1.0]])
    >>> kf.H = np.array([[1.0, 0.0]])
    >>> kf.R *= 0.5
    >>> system, noise = from_filterpy(kf)  # its white R becomes a White kernel per axis
    >>> system.state_dim, noise
    (2, [White(variance=0.5)])
    """
    missing = [name for name in ("F", "H", "Q", "x", "P", "R") if not hasattr(kf, name)]
    if missing:
        raise InputError(f"kf: expected a filterpy KalmanFilter, missing {', '.join(missing)}")
    R = np.atleast_2d(np.asarray(kf.R, dtype=float))
    if R.shape[0] != R.shape[1] or np.any(R != np.diag(np.diag(R))):
        raise InputError("kf.R: gpnoise's measurement noise is independent per axis; R must be diagonal")
    system = LinearGaussian(F=kf.F, H=kf.H, Q=kf.Q, x0=np.ravel(kf.x), P0=kf.P)
    if R.shape[0] != system.measurement_dim:
        raise InputError(f"kf.R: expected {system.measurement_dim} x {system.measurement_dim} (the rows of H)")
    return system, [White(variance) for variance in np.diag(R)]
