"""The linear-Gaussian state-space system whose measurements carry GP noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpnoise._arrays import as_float_array, read_only
from gpnoise._constants import REGULAR_GRID_RTOL
from gpnoise.budget import check_state
from gpnoise.errors import InputError
from gpnoise.families.motion import MOTIONS
from gpnoise.statespace.form import Block, discretise
from gpnoise.validation import check_integer, check_number

__all__ = ["ContinuousLinear", "LinearGaussian", "check_covariance", "check_system", "constant_acceleration",
           "constant_velocity", "is_regular", "motion_model", "per_step", "random_walk"]  # fmt: skip


def _as_matrix_stack(name: str, value: object, rows: int | None, cols: int | None) -> np.ndarray:
    array = as_float_array(name, value)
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


def check_covariance(name: str, cov: np.ndarray) -> None:
    """InputError naming ``name`` unless ``cov`` is symmetric and positive semi-definite (to rounding)."""
    scale = max(float(np.max(np.abs(cov))), 1e-300)
    if np.max(np.abs(cov - np.swapaxes(cov, -1, -2)), initial=0.0) > 1e-10 * scale:
        raise InputError(f"{name}: covariance must be symmetric")
    if cov.shape[-1] and np.min(np.linalg.eigvalsh(cov)) < -1e-9 * scale:
        raise InputError(f"{name}: covariance must be positive semi-definite")


def _observation_and_prior(n: int, H: object, x0: object, P0: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """H (m, n), x0 (n,) and P0 (n, n), checked for a state of size n."""
    matrix = as_float_array("H", H)
    matrix = _as_matrix_stack("H", matrix.reshape(1, n) if matrix.ndim == 1 and matrix.size == n else matrix, None, n)
    if matrix.ndim != 2:
        raise InputError(f"H: expected shape (m, {n}), got shape {matrix.shape}")
    return (matrix, *check_prior(n, x0, P0))


def check_prior(n: int, x0: object, P0: object) -> tuple[np.ndarray, np.ndarray]:
    """x0 (n,) finite and P0 (n, n) a covariance, checked for a state of size n (any system's prior)."""
    mean = as_float_array("x0", x0).reshape(-1)
    if mean.shape != (n,) or not np.all(np.isfinite(mean)):
        raise InputError(f"x0: expected {n} finite values, got shape {np.shape(x0)}")
    cov = _as_matrix_stack("P0", P0, n, n)
    if cov.ndim != 2:
        raise InputError(f"P0: expected shape ({n}, {n}), got shape {cov.shape}")
    check_covariance("P0", cov)
    return mean, cov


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

    Examples
    --------
    >>> import gpnoise
    >>> system = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.01]], x0=[0.0], P0=[[1.0]])
    >>> system.state_dim, system.measurement_dim
    (1, 1)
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
        Q = _as_matrix_stack("Q", self.Q, n, n)
        check_covariance("Q", Q)
        if F.ndim == 3 and Q.ndim == 3 and F.shape[0] != Q.shape[0]:
            raise InputError(f"Q: per-step stack has {Q.shape[0]} entries but F has {F.shape[0]}")
        H, x0, P0 = _observation_and_prior(n, self.H, self.x0, self.P0)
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

    @property
    def time_invariant(self) -> bool:
        """F = I and Q = 0: the same model for any gap (a constant state)."""
        return self.F.ndim == 2 and np.array_equal(self.F, np.eye(self.state_dim)) and not np.any(self.Q)

    def discretise(self, gaps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F, Q) per step class and the class of each gap: F, Q (U, n, n), index (T - 1,).

        A constant F and Q hold for one step length: gaps that differ by more than
        REGULAR_GRID_RTOL are refused rather than combined with noise discretised on the
        real gaps (two time bases in one model).
        """
        steps = gaps.size
        if self.F.ndim == 3 or self.Q.ndim == 3:
            for name, value in (("F", self.F), ("Q", self.Q)):
                if value.ndim == 3 and value.shape[0] != steps:
                    raise InputError(
                        f"{name}: a per-step stack needs T - 1 = {steps} entries for T = {steps + 1} "
                        f"measurements, got {value.shape[0]}"
                    )
            shape = (steps, self.state_dim, self.state_dim)
            return np.broadcast_to(self.F, shape), np.broadcast_to(self.Q, shape), np.arange(steps)
        if steps and not self.time_invariant and not is_regular(gaps):
            low, high = float(gaps.min()), float(gaps.max())
            raise InputError(
                f"t: the times are irregular (gaps from {low:.6g} to {high:.6g}) but the system has one constant "
                "F and Q; give per-step F and Q stacks (T - 1, n, n), or a gpnoise.ContinuousLinear system, "
                "which is discretised exactly on each gap"
            )
        return self.F[None], self.Q[None], np.zeros(steps, dtype=np.int64)


def is_regular(gaps: np.ndarray, rtol: float = REGULAR_GRID_RTOL) -> bool:
    """Whether all gaps equal their mean within ``rtol``."""
    if gaps.size == 0:
        return True
    spacing = float(np.mean(gaps))
    # max |gap - mean| is at the largest or the smallest gap (rounding a difference is monotone): two
    # reductions, no temporary arrays, the same number
    return bool(max(float(np.max(gaps)) - spacing, spacing - float(np.min(gaps))) <= rtol * spacing)


@dataclass(frozen=True)
class ContinuousLinear:
    """dx = A x dt + L d beta, Cov(d beta) = Qc dt;  z(t_k) = H x(t_k) + v(t_k);  x(t_0) ~ N(x0, P0).

    Discretised exactly on the actual gaps of the measurement times: F = expm(A dt),
    Q = int_0^dt e^{A s} L Qc L^T e^{A^T s} ds (closed form when A is nilpotent up to a shift,
    as for every kinematic model; Van Loan otherwise), by the same code as the noise kernels.

    Parameters
    ----------
    A : array_like, shape (n, n)   drift
    L : array_like, shape (n, s)   noise input
    Qc : array_like, shape (s, s)  spectral density of the driving white noise
    H : array_like, shape (m, n)
    x0 : array_like, shape (n,)
    P0 : array_like, shape (n, n)

    Examples
    --------
    >>> import gpnoise
    >>> motion = gpnoise.constant_velocity(accel_var=0.5)  # continuous: discretised exactly on every gap
    >>> type(motion).__name__, motion.state_dim
    ('ContinuousLinear', 2)
    >>> motion.at(0.1).F.round(3).tolist()  # the exact discretisation over a gap of 0.1 s
    [[1.0, 0.1], [0.0, 1.0]]
    """

    A: np.ndarray
    L: np.ndarray
    Qc: np.ndarray
    H: np.ndarray
    x0: np.ndarray
    P0: np.ndarray

    def __post_init__(self) -> None:
        A = _as_matrix_stack("A", self.A, None, None)
        n = A.shape[-1]
        if A.ndim != 2 or A.shape[0] != n:
            raise InputError(f"A: expected a square matrix, got shape {A.shape}")
        L = _as_matrix_stack("L", self.L, n, None)
        Qc = _as_matrix_stack("Qc", self.Qc, L.shape[1], L.shape[1])
        check_covariance("Qc", Qc)
        H, x0, P0 = _observation_and_prior(n, self.H, self.x0, self.P0)
        for name, value in (("A", A), ("L", L), ("Qc", Qc), ("H", H), ("x0", x0), ("P0", P0)):
            object.__setattr__(self, name, read_only(value))

    @property
    def state_dim(self) -> int:
        return int(self.A.shape[0])

    @property
    def measurement_dim(self) -> int:
        return int(self.H.shape[0])

    def _blocks(self) -> tuple[Block, ...]:
        n = self.state_dim
        shift = -float(np.trace(self.A)) / n
        nil = self.A + shift * np.eye(n)
        scale = max(float(np.max(np.abs(self.A))), 1.0)
        if np.max(np.abs(np.linalg.matrix_power(nil, n))) <= 1e-12 * scale**n:
            return (Block(0, n, shift, n),)
        return ()

    def discretise(self, gaps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F, Q) for each gap, shapes (U, n, n), and the class of each gap (its own)."""
        F, Q = discretise(self.A, self.L @ self.Qc @ self.L.T, self._blocks(), gaps if gaps.size else np.ones(1))
        return F, Q, np.arange(gaps.size)

    def at(self, dt: float | np.ndarray) -> LinearGaussian:
        """The exact discrete system for one step ``dt`` (or per-step stacks for an array of gaps)."""
        gaps = np.atleast_1d(as_float_array("dt", dt))
        if gaps.ndim != 1 or gaps.size == 0:
            raise InputError(f"dt: expected a step or a 1-d array of gaps, got shape {np.shape(dt)}")
        if not np.all(np.isfinite(gaps)) or np.any(gaps <= 0):
            raise InputError("dt: time steps must be positive and finite")
        F, Q = discretise(self.A, self.L @ self.Qc @ self.L.T, self._blocks(), gaps)
        if np.ndim(dt) == 0:
            F, Q = F[0], Q[0]
        return LinearGaussian(F=F, H=self.H, Q=Q, x0=self.x0, P0=self.P0)


def per_step(system: LinearGaussian | ContinuousLinear, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) for every step, shapes (T - 1, n, n), for the filters that need them one by one."""
    F, Q, index = system.discretise(np.diff(times))
    return F[index], Q[index]


def check_system(system: object) -> LinearGaussian | ContinuousLinear:
    """The system, or InputError naming what was given instead."""
    if not isinstance(system, (LinearGaussian, ContinuousLinear)):
        raise InputError(f"system: expected a gpnoise.LinearGaussian or ContinuousLinear, got {type(system).__name__}")
    return system


def motion_model(
    name: str, intensity: float = 1.0, dims: int = 1, prior_var: float = 1e2, dt: float | np.ndarray | None = None
) -> ContinuousLinear | LinearGaussian:
    """The motion model ``name`` of :data:`gpnoise.families.motion.MOTIONS` (the one table of them): per axis the
    state (position and its first k - 1 derivatives) driven by white noise of spectral density ``intensity`` in
    the k-th derivative, measured in position; prior N(0, ``prior_var`` I). Without ``dt`` a ContinuousLinear
    (discretised exactly on the actual gaps); with a step ``dt`` (or T - 1 gaps) the discrete system.

    Examples
    --------
    >>> from gpnoise.system import motion_model
    >>> motion_model("constant_velocity", 0.5, dims=2).state_dim
    4
    """
    if not isinstance(name, str) or name not in MOTIONS:
        raise InputError(f"system: expected one of {', '.join(MOTIONS)}, got {name!r}")
    order, parameter = MOTIONS[name]
    intensity = check_number(parameter, intensity, 0.0, None, inclusive=True)
    prior_var = check_number("prior_var", prior_var, 0.0)
    dims = check_integer("dims", dims)
    check_state(f"a {order}-derivative motion model over {dims} axes", order * dims)
    eye, unit = np.eye(dims), np.eye(order)
    system = ContinuousLinear(
        A=np.kron(eye, np.eye(order, k=1)),
        L=np.kron(eye, unit[:, -1:]),
        Qc=intensity * eye,
        H=np.kron(eye, unit[:1]),
        x0=np.zeros(order * dims),
        P0=prior_var * np.eye(order * dims),
    )
    return system if dt is None else system.at(dt)


def random_walk(
    position_var: float = 1.0, dims: int = 1, prior_var: float = 1e2, dt: float | np.ndarray | None = None
) -> ContinuousLinear | LinearGaussian:
    """Brownian position: dx = sqrt(position_var) d beta per axis, measured directly.

    Q = position_var dt. With ``dt`` the discrete system for that step (or per-step stacks).

    Examples
    --------
    >>> import gpnoise
    >>> gpnoise.random_walk(position_var=0.7).at(0.3).Q.round(12).tolist()  # position_var * dt
    [[0.21]]
    """
    return motion_model("random_walk", position_var, dims, prior_var, dt)


def constant_velocity(
    dt: float | np.ndarray | None = None, accel_var: float = 1.0, dims: int = 1, prior_var: float = 1e2
) -> ContinuousLinear | LinearGaussian:
    """Constant-velocity model measured in position, the workhorse of tracking.

    State per dimension (position, velocity), ordered [p_1, v_1, p_2, v_2, ...];
    white-acceleration process noise with spectral density ``accel_var``, so over a gap dt
    Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]] (Bar-Shalom, Li & Kirubarajan 2001, sec. 6.2).
    Without ``dt`` a ContinuousLinear, discretised on the actual gaps of t; with a step
    ``dt`` (or an array of T - 1 gaps) the discrete LinearGaussian. Prior: zero mean,
    covariance ``prior_var`` I.

    Examples
    --------
    >>> import gpnoise
    >>> gpnoise.constant_velocity(0.1, accel_var=0.5, dims=2).F.shape  # with dt: the LinearGaussian of that step
    (4, 4)
    >>> gpnoise.constant_velocity(accel_var=0.5).at(0.1).Q.round(6).tolist()  # q [dt^3/3, dt^2/2; dt^2/2, dt]
    [[0.000167, 0.0025], [0.0025, 0.05]]
    """
    return motion_model("constant_velocity", accel_var, dims, prior_var, dt)


def constant_acceleration(
    dt: float | np.ndarray | None = None, jerk_var: float = 1.0, dims: int = 1, prior_var: float = 1e2
) -> ContinuousLinear | LinearGaussian:
    """Constant-acceleration model (position, velocity, acceleration) driven by white jerk.

    Examples
    --------
    >>> import gpnoise
    >>> motion = gpnoise.constant_acceleration(jerk_var=0.1, dims=3)  # position, velocity, acceleration per axis
    >>> motion.state_dim, motion.measurement_dim
    (9, 3)
    """
    return motion_model("constant_acceleration", jerk_var, dims, prior_var, dt)
