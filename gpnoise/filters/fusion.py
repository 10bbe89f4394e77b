"""Several sensors, each on its own clock, with its own measurement model and its own noise process.

A robot fuses a fast visual odometry with strongly correlated error and a slow GNSS whose error is a
Gauss-Markov process, each reporting on its own irregular clock. :class:`Sensor` holds one stream (times,
measurements with NaN for a missing entry, a linear ``H`` or a function ``h``, a noise kernel per axis);
:func:`fuse` filters them together in time order.

The streams meet on the sorted union of their times: at each union time the measurement vector stacks every
sensor's axes, NaN where a sensor did not report, so that sensors reporting at the same time update together and
the others' noise states only advance. A Markovian noise process advanced over the union's gaps is the same
process as on its own gaps (exact discretisation composes: A(a) A(b) = A(a + b), with the matching process
covariances), so each sensor's noise is exactly its own, and there is one filter, the one core (or the EKF / UKF
of :mod:`gpnoise.filters.nonlinear` on the same augmented state), not a second recursion.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from gpnoise._arrays import as_float_array, read_only
from gpnoise.errors import InputError
from gpnoise.filters.api import filter as run_filter
from gpnoise.filters.nonlinear import NonlinearSystem, checked_output, numeric_jacobian
from gpnoise.filters.result import FilterResult
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, per_step
from gpnoise.validation import check_choice, check_kernels, check_measurements, check_times, shown

__all__ = [
    "FUSION_METHODS",
    "FusedResult",
    "Sensor",
    "SensorResult",
    "checked_sensors",
    "fuse",
    "stacked_system",
    "union_grid",
]

#: How :func:`fuse` filters: the exact augmented filter (linear sensors and motion), its white-noise baseline
#: ("kalman": R = k(0), correlation ignored), or the extended / unscented filter (any sensor's ``h``).
FUSION_METHODS = ("augmented", "kalman", "ekf", "iekf", "ukf")


@dataclass(frozen=True)
class Sensor:
    """One measurement stream: its times, its measurements, how it sees the state, and its noise.

    Parameters
    ----------
    name : str
        The sensor's name (the key of its results in :attr:`FusedResult.sensors`).
    t : array_like, shape (T_s,)
        Strictly increasing times of its reports (s); may be empty (a sensor that never reported).
    z : array_like, shape (T_s, m_s) or (T_s,)
        Its measurements; NaN entries are missing.
    H : array_like, shape (m_s, n), optional
        A linear measurement z = H x + v. Exactly one of ``H`` and ``h``.
    h : callable x (n,) -> (m_s,), optional
        A nonlinear measurement z = h(x) + v (``fuse`` with method "ekf" or "ukf").
    noise : Kernel or list of m_s Kernels
        Its measurement noise, one state-space kernel shared by its axes (independent draws) or one per axis.
    h_jacobian : callable x (n,) -> (m_s, n), optional
        d h / d x; by complex step (or central differences) when not given.
    residual : callable (a (m_s,), b (m_s,)) -> (m_s,), optional
        a - b for measurements on a circle (wrap a bearing into [-pi, pi)); default a - b.
    measurement_mean : callable (points (k, m_s), weights (k,)) -> (m_s,), optional
        The UKF's weighted mean of this sensor's sigma points (a bearing: the circular mean).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential, White
    >>> gnss = gpnoise.Sensor("gnss", t=[0.0, 1.0, 2.1], z=[[0.1], [0.9], [2.2]], H=[[1.0, 0.0]],
    ...                       noise=Exponential(0.25, 30.0) + White(0.01))  # m^2, s
    >>> gnss.z.shape, gnss.dim
    ((3, 1), 1)
    """

    name: str
    t: object
    z: object
    H: object = None
    h: Callable | None = None
    noise: object = None
    h_jacobian: Callable | None = None
    residual: Callable | None = None
    measurement_mean: Callable | None = None
    kernels: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip() or self.name != self.name.strip():
            raise InputError(
                f"name: expected a non-empty sensor name without surrounding spaces, got {shown(self.name)}"
            )
        where = f"sensor {self.name!r}"
        if (self.H is None) == (self.h is None):
            raise InputError(f"{where}: give exactly one of H (a linear measurement) and h (a function)")
        for name in ("h", "h_jacobian", "residual", "measurement_mean"):
            value = getattr(self, name)
            if value is not None and not callable(value):
                raise InputError(f"{where}: {name} must be a function, got {shown(value)}")
        matrix = None
        if self.H is not None:
            matrix = as_float_array(f"{where}: H", self.H)
            matrix = matrix[None] if matrix.ndim == 1 else matrix
            if matrix.ndim != 2 or not matrix.size or not np.isfinite(matrix).all():
                raise InputError(f"{where}: H must be a finite (m, n) matrix, got shape {np.shape(self.H)}")
        if self.t is None:
            raise InputError(f"{where}: t is required (the times of its measurements)")
        try:  # the package's own checks of a series, each error prefixed with the sensor
            z = check_measurements(self.z, None if matrix is None else matrix.shape[0], empty=True)
            times = check_times(self.t, z.shape[0])
        except InputError as error:
            raise InputError(f"{where}: {error}") from None
        if self.noise is None:
            raise InputError(f"{where}: a noise kernel is required (for example gpnoise.kernels.Matern32(...))")
        try:
            kernels = check_kernels(self.noise, z.shape[1])
        except InputError as error:
            raise InputError(f"{where}: {error}") from None
        if not all(isinstance(kernel, Kernel) and kernel.has_state_space for kernel in kernels):
            raise InputError(f"{where}: noise must be state-space Kernels, one shared or one per axis (a Coregional "
                             "noise spans one sensor's axes in gpnoise.filter, not in fuse)")  # fmt: skip
        for name, value in (("t", times), ("z", z), ("H", matrix)):
            object.__setattr__(self, name, value if value is None else read_only(value))
        object.__setattr__(self, "kernels", tuple(kernels))

    @property
    def dim(self) -> int:
        """m_s, the sensor's measurement axes."""
        return int(self.z.shape[1])

    def measure(self, x: np.ndarray) -> np.ndarray:
        """h(x) or H x, checked: (m_s,) finite."""
        if self.H is not None:
            return self.H @ x
        return checked_output(f"sensor {self.name!r}: h", self.h(x), (self.dim,), x)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """d h / d x at x, (m_s, n), checked finite."""
        if self.H is not None:
            return self.H
        if self.h_jacobian is not None:
            return checked_output(f"sensor {self.name!r}: h_jacobian", self.h_jacobian(x), (self.dim, x.size), x)
        return numeric_jacobian(self.h, x, self.dim, f"sensor {self.name!r}: h")


@dataclass(frozen=True)
class SensorResult:
    """One sensor's view of a fused run, at its own T_s times.

    Attributes
    ----------
    name : str
    t : ndarray, shape (T_s,)
    innovation : ndarray, shape (T_s, m_s)
        z - E[z | everything before], NaN where missing.
    innovation_cov : ndarray, shape (T_s, m_s, m_s)
        Its predicted covariance (the sensor's block of the joint one).
    nis : ndarray, shape (T_s,)
        The normalised innovation squared of its observed axes: chi^2(observed) when the model is calibrated,
        NaN where it reported nothing.
    """

    name: str
    t: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    nis: np.ndarray

    def __post_init__(self) -> None:
        for name in ("t", "innovation", "innovation_cov", "nis"):
            object.__setattr__(self, name, read_only(getattr(self, name)))


@dataclass(frozen=True)
class FusedResult:
    """The state's filtered moments at the union of the sensors' times, and each sensor's innovations.

    Attributes
    ----------
    method : str
        "augmented", "kalman", "ekf" or "ukf".
    t : ndarray, shape (T,)
        The sorted union of the sensors' times (and the span's ends).
    result : FilterResult
        The filter on that grid: ``mean`` (T, n), ``cov`` (T, n, n), ``log_pred`` (T,) and the innovations of
        every sensor's axes side by side (in the order the sensors were given).
    sensors : Mapping[str, SensorResult]
        Each sensor's innovations and NIS at its own times.
    columns : Mapping[str, slice]
        Each sensor's columns of the stacked measurement vector.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> fixes = gpnoise.Sensor("fixes", [0.0, 1.0, 2.0], [0.1, 1.1, 1.9], H=[[1.0]], noise=White(0.04))
    >>> beacon = gpnoise.Sensor("beacon", [0.5, 1.0], [0.4, 1.0], H=[[1.0]], noise=White(0.01))
    >>> fused = gpnoise.fuse(gpnoise.random_walk(1.0), [fixes, beacon])
    >>> fused.t.tolist(), fused.mean.shape, fused.columns["beacon"]  # the union of times; the beacon's column
    ([0.0, 0.5, 1.0, 2.0], (4, 1), slice(1, 2, None))
    >>> fused.sensors["beacon"].t.tolist()
    [0.5, 1.0]
    """

    method: str
    t: np.ndarray
    result: FilterResult
    sensors: Mapping[str, SensorResult]
    columns: Mapping[str, slice]

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", read_only(self.t))

    @property
    def mean(self) -> np.ndarray:
        """E[x_t | every report up to t], shape (T, n)."""
        return self.result.mean

    @property
    def cov(self) -> np.ndarray:
        """Its covariance, shape (T, n, n)."""
        return self.result.cov

    @property
    def std(self) -> np.ndarray:
        """sqrt(diag(cov)), shape (T, n)."""
        return self.result.std

    @property
    def log_likelihood(self) -> float:
        """log p(all reports) under the filter's model (its Gaussian approximation for "ekf" and "ukf")."""
        return self.result.log_likelihood

    def __len__(self) -> int:
        return int(self.t.size)


def union_grid(
    sensors: Sequence[Sensor], span: tuple[float, float] | None = None
) -> tuple[np.ndarray, np.ndarray, dict[str, slice], dict[str, np.ndarray]]:
    """The fused problem: union times (T,), stacked measurements (T, m) with NaN where a sensor did not report,
    each sensor's columns, and the union row of each of its reports (T_s,)."""
    reports = [sensor.t for sensor in sensors]
    if span is None:
        if not any(times.size for times in reports):
            raise InputError("sensors: none reported; give span=(start, end) for a prediction without data")
        start = min(float(times[0]) for times in reports if times.size)
        end = max(float(times[-1]) for times in reports if times.size)
    else:
        bounds = as_float_array("span", span).reshape(-1)
        if bounds.size != 2 or not np.isfinite(bounds).all() or bounds[1] < bounds[0]:
            raise InputError(f"span: expected (start, end) with start <= end, got {shown(span)}")
        start, end = float(bounds[0]), float(bounds[1])
        for sensor in sensors:
            outside = (sensor.t < start) | (sensor.t > end)
            if outside.any():
                when = float(sensor.t[np.argmax(outside)])
                raise InputError(f"sensor {sensor.name!r}: time {when:.9g} lies outside the span "
                                 f"[{start:.9g}, {end:.9g}]")  # fmt: skip
    times = np.unique(np.concatenate([[start, end], *reports]))
    offsets = np.cumsum([0, *(sensor.dim for sensor in sensors)])
    z = np.full((times.size, int(offsets[-1])), np.nan)
    columns, rows = {}, {}
    for sensor, first, stop in zip(sensors, offsets[:-1], offsets[1:], strict=True):
        columns[sensor.name] = slice(int(first), int(stop))
        rows[sensor.name] = np.searchsorted(times, sensor.t)  # exact: the union holds these very floats
        z[rows[sensor.name], first:stop] = sensor.z
    return times, z, columns, rows


def checked_sensors(sensors: object) -> list[Sensor]:
    """``sensors`` as a non-empty list of Sensors with distinct names (one Sensor alone is a list of one)."""
    if isinstance(sensors, Sensor):
        sensors = [sensors]
    if not isinstance(sensors, (list, tuple)) or not sensors:
        raise InputError(f"sensors: expected a non-empty list of gpnoise.Sensor, got {shown(sensors)}")
    for item in sensors:
        if not isinstance(item, Sensor):
            raise InputError(f"sensors: expected gpnoise.Sensor items, got a {type(item).__name__}")
    names = [sensor.name for sensor in sensors]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise InputError(f"sensors: each sensor needs its own name; {repeated[0]!r} is given twice")
    return list(sensors)


def _linear_motion(system: LinearGaussian | ContinuousLinear, times: np.ndarray) -> NonlinearSystem:
    """The linear motion as a NonlinearSystem: F and Q discretised exactly on the union's gaps, once each."""
    F, Q = per_step(system, times)
    table = {float(dt): (f, q) for dt, f, q in zip(np.diff(times), F, Q, strict=True)}
    return NonlinearSystem(f=lambda x, dt: table[dt][0] @ x, h=lambda x: x[:0], Q=lambda dt: table[dt][1],
                           x0=system.x0, P0=system.P0, f_jacobian=lambda x, dt: table[dt][0])  # fmt: skip


def _sensor_system(motion: NonlinearSystem, sensors: list[Sensor], columns: dict[str, slice]) -> NonlinearSystem:
    """The motion of ``motion`` measured by every sensor at once: h stacks the sensors' h (or H x), its Jacobian
    theirs, and the residual and UKF mean act on each sensor's columns with that sensor's functions."""
    blocks = [(sensor, columns[sensor.name]) for sensor in sensors]

    def residual(a, b):
        out = a - b
        for sensor, cols in blocks:
            if sensor.residual is not None:
                out[cols] = checked_output(f"sensor {sensor.name!r}: residual", sensor.residual(a[cols], b[cols]),
                                           (sensor.dim,), b[cols])  # fmt: skip
        return out

    def measurement_mean(points, weights):
        out = weights @ points
        for sensor, cols in blocks:
            if sensor.measurement_mean is not None:
                out[cols] = checked_output(f"sensor {sensor.name!r}: measurement_mean",
                                           sensor.measurement_mean(points[:, cols], weights), (sensor.dim,),
                                           points[0, cols])  # fmt: skip
        return out

    circular = any(sensor.residual is not None for sensor in sensors)
    averaged = any(sensor.measurement_mean is not None for sensor in sensors)
    return NonlinearSystem(
        f=motion.f, Q=motion.Q, x0=motion.x0, P0=motion.P0, f_jacobian=motion.f_jacobian,
        h=lambda x: np.concatenate([sensor.measure(x) for sensor in sensors]),
        h_jacobian=lambda x: np.vstack([sensor.jacobian(x) for sensor in sensors]),
        residual=residual if circular else None, measurement_mean=measurement_mean if averaged else None,
    )  # fmt: skip


def fuse(
    system: LinearGaussian | ContinuousLinear | NonlinearSystem,
    sensors: Sequence[Sensor],
    method: str = "augmented",
    span: tuple[float, float] | None = None,
    form: str = "auto",
) -> FusedResult:
    """Filter several asynchronous sensors together, each with its own measurement model and noise process.

    Parameters
    ----------
    system : LinearGaussian, ContinuousLinear or NonlinearSystem
        The motion (its F and Q, or A and L Qc L^T, or f and Q) and the prior x0, P0 at the span's start. Its
        own measurement model (H or h) is not used: each sensor brings its own. On irregular clocks a
        LinearGaussian needs F = I, Q = 0; a ContinuousLinear is discretised exactly on every gap.
    sensors : list of Sensor
        The streams, in any order of times; their names must differ.
    method : {"augmented", "kalman", "ekf", "iekf", "ukf"}
        "augmented": the exact filter, every sensor's noise states augmenting x (linear H and motion).
        "kalman": the white-noise filter, R = k(0) per axis: the usual filter's overconfidence, for comparison.
        "ekf", "ukf": the extended or unscented filter (a sensor's ``h``, or a NonlinearSystem's motion); on a
        linear problem they equal "augmented".
    span : (start, end), optional
        The prior's time and the last time of the result (a prediction to ``end``); default from the first to
        the last report. A report outside it is an error.
    form : {"auto", "covariance", "sqrt"}
        The Kalman core's covariance representation for "augmented" and "kalman" (see :func:`gpnoise.filter`).

    Returns
    -------
    FusedResult
        ``t`` the sorted union of the times, ``mean`` (T, n) and ``cov`` (T, n, n) the state's filtered moments
        there, ``sensors[name]`` that sensor's innovations and NIS at its own times.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential, Matern32, White
    >>> rng = np.random.default_rng(0)
    >>> system = gpnoise.constant_velocity(accel_var=0.01)  # position, velocity
    >>> t_odo = np.cumsum(rng.uniform(0.03, 0.04, 300))  # ~30 Hz, irregular
    >>> t_gnss = np.cumsum(rng.uniform(0.9, 1.1, 9))  # ~1 Hz
    >>> odometry = gpnoise.Sensor("odometry", t_odo, 0.5 * t_odo, H=[[1.0, 0.0]],
    ...                           noise=Matern32(0.01, 2.0) + White(1e-4))
    >>> gnss = gpnoise.Sensor("gnss", t_gnss, 0.5 * t_gnss, H=[[1.0, 0.0]], noise=Exponential(0.25, 30.0))
    >>> fused = gpnoise.fuse(system, [odometry, gnss])
    >>> fused.t.size == np.union1d(t_odo, t_gnss).size, fused.mean.shape[1]
    (True, 2)
    >>> fused.sensors["gnss"].nis.shape  # one NIS per GNSS report
    (9,)
    """
    check_choice("method", method, FUSION_METHODS)
    sensors = checked_sensors(sensors)
    if not isinstance(system, (LinearGaussian, ContinuousLinear, NonlinearSystem)):
        raise InputError(f"system: expected a gpnoise.LinearGaussian, ContinuousLinear or NonlinearSystem, got "
                         f"{type(system).__name__}")  # fmt: skip
    n = system.state_dim
    for sensor in sensors:
        if sensor.H is not None and sensor.H.shape[1] != n:
            raise InputError(f"sensor {sensor.name!r}: H has {sensor.H.shape[1]} columns but the state has {n}")
    times, z, columns, rows = union_grid(sensors, span)
    kernels = [kernel for sensor in sensors for kernel in sensor.kernels]
    if method in ("augmented", "kalman"):
        if isinstance(system, NonlinearSystem):
            raise InputError(f"method: a NonlinearSystem fuses through 'ekf', 'iekf' or 'ukf', not {method!r}")
        nonlinear = [sensor.name for sensor in sensors if sensor.H is None]
        if nonlinear:
            raise InputError(f"sensor {nonlinear[0]!r}: a measurement function h fuses through method 'ekf', "
                             f"'iekf' or 'ukf', not {method!r} (or give its linear H)")  # fmt: skip
        result = run_filter(stacked_system(system, sensors), z, times, noise=kernels, method=method, form=form)
    else:
        motion = system if isinstance(system, NonlinearSystem) else _linear_motion(system, times)
        result = run_filter(_sensor_system(motion, sensors, columns), z, times, noise=kernels, method=method)
    views = {sensor.name: _sensor_view(sensor, result, rows[sensor.name], columns[sensor.name]) for sensor in sensors}
    return FusedResult(method, times, result, MappingProxyType(views), MappingProxyType(columns))


def stacked_system(
    system: LinearGaussian | ContinuousLinear, sensors: list[Sensor]
) -> LinearGaussian | ContinuousLinear:
    """``system`` measured by every (linear) sensor at once: H the sensors' H stacked, (sum m_s, n)."""
    stacked = np.vstack([sensor.H for sensor in sensors])
    names = ("F", "Q", "x0", "P0") if isinstance(system, LinearGaussian) else ("A", "L", "Qc", "x0", "P0")
    return type(system)(H=stacked, **{name: getattr(system, name) for name in names})


def _sensor_view(sensor: Sensor, result: FilterResult, rows: np.ndarray, cols: slice) -> SensorResult:
    innovation = result.innovation[rows, cols]
    cov = result.innovation_cov[rows][:, cols, cols]
    nis = np.full(rows.size, np.nan)
    seen = ~np.isnan(innovation)
    patterns, which = np.unique(seen, axis=0, return_inverse=True)
    for number, pattern in enumerate(patterns):  # one batched solve per pattern of observed axes
        if pattern.any():
            at = np.flatnonzero(which.reshape(-1) == number)
            axes = np.flatnonzero(pattern)
            try:
                chol = np.linalg.cholesky(cov[at][:, axes][:, :, axes])
            except np.linalg.LinAlgError:
                raise InputError(f"sensor {sensor.name!r}: its innovation covariance is not positive definite at "
                                 "some report (an axis with no measurement-noise variance left)") from None  # fmt: skip
            white = np.linalg.solve(chol, innovation[at][:, axes, None])[..., 0]
            nis[at] = np.sum(white**2, axis=1)
    return SensorResult(sensor.name, sensor.t, innovation, cov, nis)
