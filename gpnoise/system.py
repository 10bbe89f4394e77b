"""The linear-Gaussian state-space system whose measurements carry GP noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpnoise._arrays import read_only
from gpnoise.errors import InputError


def _as_matrix_stack(name: str, value: object, rows: int | None, cols: int | None) -> np.ndarray:
    array = np.array(value, dtype=float)
    if array.ndim == 0:
        array = array.reshape(1, 1)
    if array.ndim not in (2, 3):
        raise InputError(f"{name}: expected a matrix or a per-step stack of matrices, got shape {array.shape}")
    if (rows is not None and array.shape[-2] != rows) or (cols is not None and array.shape[-1] != cols):
        expected = f"({rows if rows is not None else 'any'}, {cols if cols is not None else 'any'})"
        raise InputError(f"{name}: expected matrices of shape {expected}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InputError(f"{name}: contains NaN or infinite entries")
    return array


def _check_covariance(name: str, cov: np.ndarray) -> None:
    scale = max(float(np.max(np.abs(cov))), 1e-300)
    if not np.allclose(cov, np.swapaxes(cov, -1, -2), rtol=0.0, atol=1e-10 * scale):
        raise InputError(f"{name}: covariance must be symmetric")
    if cov.shape[-1] and np.min(np.linalg.eigvalsh(cov)) < -1e-9 * scale:
        raise InputError(f"{name}: covariance must be positive semi-definite")


@dataclass(frozen=True)
class LinearGaussian:
    """x_{k+1} = F_k x_k + w_k, w_k ~ N(0, Q_k);  z_k = H x_k + v_k;  x_0 ~ N(x0, P0).

    Parameters
    ----------
    F : array_like, shape (n, n) or (T - 1, n, n)
        State transition; a stack gives one matrix per step, F[k] mapping x_k to x_{k+1}
        (for irregular sampling).
    H : array_like, shape (m, n)
        Measurement matrix.
    Q : array_like, shape (n, n) or (T - 1, n, n)
        Process-noise covariance, constant or per step like ``F``.
    x0 : array_like, shape (n,)
        Prior mean of the first state, before its measurement.
    P0 : array_like, shape (n, n)
        Prior covariance of the first state.
    """

    F: np.ndarray
    H: np.ndarray
    Q: np.ndarray
    x0: np.ndarray
    P0: np.ndarray

    def __post_init__(self) -> None:
        F = _as_matrix_stack("F", self.F, None, None)
        n = F.shape[-1]
        if F.shape[-2] != n:
            raise InputError(f"F: must be square, got shape {F.shape}")
        H = np.array(self.H, dtype=float)
        if H.ndim == 1 and n == H.size:
            H = H.reshape(1, n)
        H = _as_matrix_stack("H", H, None, n)
        if H.ndim != 2:
            raise InputError(f"H: expected shape (m, {n}), got shape {H.shape}")
        Q = _as_matrix_stack("Q", self.Q, n, n)
        _check_covariance("Q", Q)
        if F.ndim == 3 and Q.ndim == 3 and F.shape[0] != Q.shape[0]:
            raise InputError(f"Q: per-step stack has {Q.shape[0]} entries but F has {F.shape[0]}")
        x0 = np.array(self.x0, dtype=float).reshape(-1)
        if x0.shape != (n,) or not np.all(np.isfinite(x0)):
            raise InputError(f"x0: expected {n} finite values, got shape {np.shape(self.x0)}")
        P0 = _as_matrix_stack("P0", self.P0, n, n)
        if P0.ndim != 2:
            raise InputError(f"P0: expected shape ({n}, {n}), got shape {P0.shape}")
        _check_covariance("P0", P0)
        for name, value in (("F", F), ("H", H), ("Q", Q), ("x0", x0), ("P0", P0)):
            object.__setattr__(self, name, read_only(value))

    @property
    def state_dim(self) -> int:
        """n, the state dimension."""
        return int(self.F.shape[-1])

    @property
    def measurement_dim(self) -> int:
        """m, the measurement dimension."""
        return int(self.H.shape[0])

    def transitions(self, num_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-step (F, Q) for a series of ``num_steps`` measurements.

        Returns
        -------
        F : ndarray, shape (num_steps - 1, n, n)
        Q : ndarray, shape (num_steps - 1, n, n)
        """
        steps = max(num_steps - 1, 0)
        out = []
        for name, value in (("F", self.F), ("Q", self.Q)):
            if value.ndim == 3:
                if value.shape[0] != steps:
                    raise InputError(
                        f"{name}: a per-step stack needs T - 1 = {steps} entries for T = {num_steps} "
                        f"measurements, got {value.shape[0]}"
                    )
                out.append(np.asarray(value))
            else:
                out.append(np.broadcast_to(value, (steps, *value.shape)))
        return out[0], out[1]


def constant_velocity(
    dt: float | np.ndarray = 1.0, accel_var: float = 1.0, dims: int = 1, prior_var: float = 1e2
) -> LinearGaussian:
    """Constant-velocity model measured in position, the workhorse of tracking.

    State per dimension (position, velocity), ordered [p_1, v_1, p_2, v_2, ...];
    white-acceleration process noise with spectral density ``accel_var``:
    Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]] (Bar-Shalom, Li & Kirubarajan 2001, sec. 6.2).
    ``dt`` may be an array of T - 1 gaps (irregular sampling): F and Q are then per step.
    Prior: zero mean, covariance ``prior_var`` I.
    """
    gaps = np.atleast_1d(np.asarray(dt, dtype=float))
    if not np.all(np.isfinite(gaps)) or np.any(gaps <= 0):
        raise InputError("dt: time steps must be positive and finite")
    if not np.isfinite(accel_var) or accel_var < 0:
        raise InputError(f"accel_var: must be non-negative and finite, got {accel_var!r}")
    eye = np.eye(dims)
    f1 = np.zeros((gaps.size, 2, 2))
    f1[:, 0, 0] = f1[:, 1, 1] = 1.0
    f1[:, 0, 1] = gaps
    q1 = accel_var * np.stack(
        [np.stack([gaps**3 / 3.0, gaps**2 / 2.0], -1), np.stack([gaps**2 / 2.0, gaps], -1)], axis=-2
    )
    F = np.stack([np.kron(eye, f) for f in f1])
    Q = np.stack([np.kron(eye, q) for q in q1])
    if np.ndim(dt) == 0:
        F, Q = F[0], Q[0]
    return LinearGaussian(
        F=F,
        H=np.kron(eye, np.array([[1.0, 0.0]])),
        Q=Q,
        x0=np.zeros(2 * dims),
        P0=prior_var * np.eye(2 * dims),
    )
