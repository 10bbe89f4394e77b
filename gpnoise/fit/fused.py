"""Every sensor's noise family fitted jointly from the fused measurements (:func:`gpnoise.fuse`'s problem).

The parameters are those of one state-space family per sensor (its axes share them, the paper's isotropic model),
fitted on the log scale by L-BFGS-B to the filter's log p(z_1..T | theta) over the union of the sensors' times:

- "augmented" (linear sensors and motion): the exact likelihood and its exact gradient from the one Kalman core
  (its sensitivities, or its reverse mode), on the augmented model that :func:`gpnoise.fuse` filters, assembled
  here with the compiled family builders' derivatives in place;
- "ekf", "ukf": the extended or unscented filter's Gaussian approximation of the likelihood, with central
  differences for its gradient (the filters are not differentiated), so it is slower and only as good as the
  approximation.

Calibration priors (a posterior from a run with ground truth, or log-normal moments) add
sum log N(log theta_i; mu_i, sigma_i): the fit is then the mode of the log parameters' posterior.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from gpnoise.errors import InputError
from gpnoise.families.builders import family_model
from gpnoise.families.registry import Family
from gpnoise.filters.fusion import FUSION_METHODS, Sensor, checked_sensors, fuse, stacked_system, union_grid
from gpnoise.filters.kalman import kalman_loglik
from gpnoise.filters.model import step_classes
from gpnoise.fit.likelihood import fitted_kernels
from gpnoise.fit.ml2 import MAX_RESTARTS, resolve_family
from gpnoise.fit.nonlinear import RESTART_FACTORS, SEARCH_FACTOR, generic_start, rescaled_start
from gpnoise.fit.optimise import central_gradient, lbfgs
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian
from gpnoise.validation import check_choice, shown

__all__ = ["FusedFit", "fit_fused", "fused_log_likelihood"]


@dataclass(frozen=True)
class FusedFit:
    """The jointly fitted noise of every sensor.

    Attributes
    ----------
    method : str
        The filter whose likelihood was maximised ("augmented": exact; "ekf", "ukf": their approximations).
    families : Mapping[str, str]
        Each sensor's family ("matern32+white", ...).
    params : Mapping[str, Mapping[str, float]]
        Each sensor's fitted hyperparameters by name (variances in the measurement's units squared, lengthscales
        in the times' units).
    kernels : Mapping[str, Kernel]
        Each sensor's fitted noise kernel.
    sensors : tuple of Sensor
        The sensors as given, each with its fitted noise: ``gpnoise.fuse(system, fit.sensors)`` filters with it.
    log_likelihood : float
        log p(z | params) at the fit (the filter's approximation for "ekf" and "ukf").
    log_posterior : float or None
        With calibration priors: log p(z | params) + sum log N(log theta; mu, sigma); None without.
    converged : bool
    message : str
    evaluations : int
        Likelihood evaluations over all restarts (each with its gradient).
    restarts : int

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> rng = np.random.default_rng(1)
    >>> t = np.arange(200.0)
    >>> sensor = gpnoise.Sensor("fixes", t, rng.normal(0.0, 0.5, 200), H=[[1.0]], noise=White(1.0))
    >>> fit = gpnoise.fit_fused(gpnoise.random_walk(1e-6), [sensor], restarts=1)
    >>> fit.families["fixes"], bool(abs(fit.params["fixes"]["variance"] / 0.25 - 1) < 0.3)
    ('white', True)
    """

    method: str
    families: Mapping[str, str]
    params: Mapping[str, Mapping[str, float]]
    kernels: Mapping[str, Kernel]
    sensors: tuple
    log_likelihood: float
    log_posterior: float | None
    converged: bool
    message: str
    evaluations: int
    restarts: int


@dataclass(frozen=True)
class _Layout:
    """The fused problem's parameter vector: sensor s's family ``fams[s]`` owns ``params[spans[s]]``."""

    names: tuple[str, ...]
    fams: tuple[Family, ...]
    spans: tuple[slice, ...]

    @property
    def size(self) -> int:
        return self.spans[-1].stop

    def split(self, theta: np.ndarray) -> dict[str, dict[str, float]]:
        return {name: dict(zip(fam.param_names, map(float, theta[span]), strict=True))
                for name, fam, span in zip(self.names, self.fams, self.spans, strict=True)}  # fmt: skip

    def kernels(self, theta: np.ndarray) -> dict[str, Kernel]:
        return {name: fitted_kernels(fam, params) for (name, params), fam in
                zip(self.split(theta).items(), self.fams, strict=True)}  # fmt: skip


def _layout(sensors: list[Sensor], families: Mapping | None) -> tuple[_Layout, np.ndarray | None]:
    """Each sensor's family (given by name or as a Kernel, or its own noise kernel's) and the starting point the
    kernels give (None where a family came by name: then :func:`gpnoise.fit.nonlinear.generic_start`)."""
    families = {} if families is None else families
    if not isinstance(families, Mapping):
        raise InputError(f"families: expected a mapping of sensor name to family, got {shown(families)}")
    unknown = sorted(set(families) - {sensor.name for sensor in sensors})
    if unknown:
        raise InputError(f"families: no sensor is named {unknown[0]!r}")
    fams, starts, spans, first = [], [], [], 0
    for sensor in sensors:
        given = families.get(sensor.name)
        if given is None:
            if len(set(sensor.kernels)) != 1:
                raise InputError(f"families: sensor {sensor.name!r} has one kernel per axis; name the family its "
                                 "axes share")  # fmt: skip
            given = sensor.kernels[0]
        try:
            fam, start = resolve_family(given, 1)
        except InputError as error:
            raise InputError(f"families: sensor {sensor.name!r}: {error}") from None
        if not fam.is_state_space or fam.coregional or fam.scaled or fam.system:
            raise InputError(f"families: sensor {sensor.name!r}: {fam.name} has no exact state-space form to fuse; "
                             "use a Matern, SHO, exponential*cosine, rbf or periodic family")  # fmt: skip
        fams.append(fam)
        starts.append(start)
        spans.append(slice(first, first + len(fam.param_names)))
        first += len(fam.param_names)
    layout = _Layout(tuple(sensor.name for sensor in sensors), tuple(fams), tuple(spans))
    return layout, starts


def _restart(start: np.ndarray, layout: _Layout, factor: float) -> np.ndarray:
    out = start.copy()
    for fam, span in zip(layout.fams, layout.spans, strict=True):
        out[span] = rescaled_start(fam, start[span], factor)
    return out


class _AugmentedObjective:
    """log p(z | theta) and its gradient through the one core, on the fused augmented model.

    The system's part (F, Q per step class, H, x0, P0) is fixed and built once; each evaluation writes the
    sensors' noise blocks and their derivatives (from the compiled family builders) into it."""

    def __init__(self, system, sensors: list[Sensor], layout: _Layout, times, z):
        stacked = stacked_system(system, sensors)
        self.classes = step_classes(stacked, times)
        n, units = stacked.state_dim, self.classes.gaps.size
        if self.classes.index.size:
            F, Q, _ = stacked.discretise(self.classes.gaps)
        else:  # one time: nothing is predicted
            F, Q = np.zeros((1, n, n)), np.zeros((1, n, n))
        self.n, self.system, self.layout = n, stacked, layout
        self.axis_sensor = [s for s, sensor in enumerate(sensors) for _ in range(sensor.dim)]
        self.dims = [fam.state_dim for fam in layout.fams]
        self.total = n + sum(self.dims[s] for s in self.axis_sensor)
        self.F = np.broadcast_to(F, (units, n, n))
        self.Q = np.broadcast_to(Q, (units, n, n))
        self.gap = np.concatenate([[-1], self.classes.index]).astype(np.int64)
        self.z = np.ascontiguousarray(z[None])
        self.calls = 0

    def __call__(self, theta: np.ndarray, with_grad: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
        """(log p(z | theta), its gradient (P,), log_pred (T,)); -inf where an innovation variance failed."""
        self.calls += 1
        n, total, units, size = self.n, self.total, self.classes.gaps.size, self.layout.size
        trans, proc = np.zeros((units, total, total)), np.zeros((units, total, total))
        trans[:, :n, :n], proc[:, :n, :n] = self.F, self.Q
        m = self.z.shape[2]
        h, r, p0 = np.zeros((m, total)), np.zeros((m, m)), np.zeros((total, total))
        h[:, :n], p0[:n, :n] = self.system.H, self.system.P0
        grads = size if with_grad else 0
        dtrans, dproc = np.zeros((grads, units, total, total)), np.zeros((grads, units, total, total))
        dr, dp0, varies = np.zeros((grads, m, m)), np.zeros((grads, total, total)), np.zeros(grads, dtype=np.bool_)
        arrays = [family_model(fam.code, fam.nugget, theta[span], self.classes.gaps, with_grad)
                  for fam, span in zip(self.layout.fams, self.layout.spans, strict=True)]  # fmt: skip
        offset = n
        for axis, s in enumerate(self.axis_sensor):
            block, span, d = arrays[s], self.layout.spans[s], self.dims[s]
            part = slice(offset, offset + d)
            trans[:, part, part], proc[:, part, part] = block.transition[0], block.process_cov[0]
            h[axis, part], r[axis, axis] = block.measurement[0, 0], block.measurement_cov[0, 0, 0]
            p0[part, part] = block.prior_cov[0]
            if with_grad:
                dtrans[span, :, part, part] = block.d_transition[0]
                dproc[span, :, part, part] = block.d_process_cov[0]
                dr[span, axis, axis] = block.d_measurement_cov[0, :, 0, 0]
                dp0[span, part, part] = block.d_prior_cov[0]
                varies[span] |= block.transition_varies
            offset += d
        mean = np.zeros((1, total))
        mean[0, :n] = self.system.x0
        dmean = np.zeros((1, grads, total))
        failed, logp, grad, _ = kalman_loglik(mean, p0, trans, proc, self.gap, h, r, self.z, dmean, dp0, dtrans, dproc,
                                              dr, varies, with_grad)  # fmt: skip
        if failed:
            return -np.inf, np.zeros(size), logp[0]
        return float(logp.sum()), grad, logp[0]


def fused_log_likelihood(system, sensors: Sequence[Sensor], span: tuple[float, float] | None = None,
                         with_grad: bool = True) -> tuple[float, np.ndarray]:  # fmt: skip
    """log p(z) of the fused reports under each sensor's own noise kernel (as a family's parameters), and its
    gradient in those parameters (concatenated in the sensors' order, each family's ``param_names``): the
    likelihood :func:`fit_fused` maximises, equal to ``gpnoise.fuse(system, sensors).log_likelihood``."""
    sensors = checked_sensors(sensors)
    layout, starts = _layout(sensors, None)
    times, z, _, _ = union_grid(sensors, span)
    objective = _AugmentedObjective(_linear(system, sensors), sensors, layout, times, z)
    total, grad, _ = objective(np.concatenate(starts), with_grad)
    return total, grad


def _linear(system, sensors: list[Sensor]):
    nonlinear = [sensor.name for sensor in sensors if sensor.H is None]
    if nonlinear:
        raise InputError(f"sensor {nonlinear[0]!r}: a measurement function h fits through method 'ekf', 'iekf' or "
                         "'ukf' (or give its linear H)")  # fmt: skip
    if not isinstance(system, (LinearGaussian, ContinuousLinear)):
        raise InputError(f"system: the 'augmented' fit takes a LinearGaussian or ContinuousLinear, got "
                         f"{type(system).__name__}; fit through method 'ekf', 'iekf' or 'ukf'")  # fmt: skip
    return system


def _prior_moments(priors: Mapping | None, layout: _Layout) -> tuple[np.ndarray, np.ndarray]:
    """(mu, 1 / sigma^2) per parameter of the layout (0 precision: no prior) from calibration posteriors or
    (mu, sigma) pairs of log theta."""
    mu, precision = np.zeros(layout.size), np.zeros(layout.size)
    if priors is None:
        return mu, precision
    if not isinstance(priors, Mapping):
        raise InputError(f"priors: expected a mapping of sensor name to a calibration posterior, got {shown(priors)}")
    for name, given in priors.items():
        if name not in layout.names:
            raise InputError(f"priors: no sensor is named {name!r}")
        s = layout.names.index(name)
        fam, span = layout.fams[s], layout.spans[s]
        if hasattr(given, "children"):  # a DataTree from fit_posterior, by the moments of its log draws
            from gpnoise.fit.posterior import log_normal_moments

            given = log_normal_moments(given, fam.param_names)
        if not isinstance(given, Mapping):
            raise InputError(f"priors: sensor {name!r}: expected a posterior DataTree or {{param: (mu, sigma)}}")
        for param, pair in given.items():
            if param not in fam.param_names:
                raise InputError(f"priors: sensor {name!r} ({fam.name}) has no parameter {param!r}")
            values = np.asarray(pair, dtype=float).reshape(-1)
            if values.size != 2 or not np.isfinite(values).all() or values[1] <= 0:
                raise InputError(f"priors: sensor {name!r}: {param} needs (mu, sigma) of its log with sigma > 0, "
                                 f"got {shown(pair)}")  # fmt: skip
            j = span.start + fam.param_names.index(param)
            mu[j], precision[j] = values[0], 1.0 / values[1] ** 2
    return mu, precision


def fit_fused(
    system: LinearGaussian | ContinuousLinear,
    sensors: Sequence[Sensor],
    families: Mapping[str, str | Kernel] | None = None,
    method: str = "augmented",
    priors: Mapping | None = None,
    restarts: int = 3,
    span: tuple[float, float] | None = None,
) -> FusedFit:
    """Fit every sensor's noise family jointly from the fused measurements (no ground truth).

    Parameters
    ----------
    system : LinearGaussian, ContinuousLinear (or NonlinearSystem with "ekf" / "ukf")
        The motion and prior, as for :func:`gpnoise.fuse`; not fitted.
    sensors : list of Sensor
        The streams; each one's noise kernel is its family's starting point unless ``families`` names another.
    families : mapping of sensor name to family name or Kernel, optional
        Each sensor's family ("matern32+white", "exponential+white", ...; a Kernel also gives the start); its axes
        share the parameters. Default each sensor's own noise kernel's family.
    method : {"augmented", "ekf", "ukf"}
        "augmented": the exact likelihood and gradient (linear sensors); "ekf", "ukf": their approximate
        likelihoods (any sensor's h), gradients by central differences.
    priors : mapping of sensor name to a calibration posterior (DataTree from :func:`gpnoise.fit_posterior`) or
        {param: (mu, sigma)} of log theta, optional
        Calibrate-then-deploy: each prior is LogNormal by the moments of the calibration's log draws.
    restarts : int
        Starting points (the timescales times 1, 0.2, 5, 0.05, 20).
    span : (start, end), optional
        As for :func:`gpnoise.fuse`.

    Returns
    -------
    FusedFit

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential, Matern32, White
    >>> rng = np.random.default_rng(0)
    >>> system = gpnoise.random_walk(position_var=1e-3)
    >>> fast, slow = np.cumsum(rng.uniform(0.05, 0.15, 600)), np.cumsum(rng.uniform(0.8, 1.2, 50))
    >>> union = np.union1d(fast, slow)
    >>> truth = [Matern32(0.04, 2.0) + White(1e-3), Exponential(0.25, 10.0) + White(0.01)]
    >>> both = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0], [1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])
    >>> z = gpnoise.simulate.trajectory(both, union, truth, rng=1).z
    >>> sensors = [gpnoise.Sensor("odometry", fast, z[np.searchsorted(union, fast), 0], H=[[1.0]],
    ...                           noise=Matern32(0.1, 1.0) + White(0.01)),  # the starting points
    ...            gpnoise.Sensor("gnss", slow, z[np.searchsorted(union, slow), 1], H=[[1.0]],
    ...                           noise=Exponential(0.1, 5.0) + White(0.01))]
    >>> fit = gpnoise.fit_fused(both, sensors)  # a constant state: F = I and Q = 0 on any gaps
    >>> sorted(fit.params), sorted(fit.params["gnss"])
    (['gnss', 'odometry'], ['lengthscale', 'variance', 'white_variance'])
    >>> fused = gpnoise.fuse(both, fit.sensors)  # filter with the fitted noise
    """
    check_choice("method", method, tuple(name for name in FUSION_METHODS if name != "kalman"))
    sensors = checked_sensors(sensors)
    if isinstance(restarts, bool) or not isinstance(restarts, int) or not 1 <= restarts <= MAX_RESTARTS:
        raise InputError(f"restarts: expected an integer from 1 to {MAX_RESTARTS}, got {restarts!r}")
    layout, starts = _layout(sensors, families)
    first = np.concatenate([start if start is not None else generic_start(fam, sensor.t, sensor.z)
                            for start, fam, sensor in zip(starts, layout.fams, sensors, strict=True)])  # fmt: skip
    mu, precision = _prior_moments(priors, layout)
    times, z, _, _ = union_grid(sensors, span)
    calls = [0]
    if method == "augmented":
        likelihood = _AugmentedObjective(_linear(system, sensors), sensors, layout, times, z)

        def log_likelihood(theta):
            total, grad, _ = likelihood(theta, True)
            return total, grad * theta  # d / d log theta
    else:
        log_likelihood = _differenced(system, sensors, layout, method, span, calls)

    def objective(eta: np.ndarray) -> tuple[float, np.ndarray]:
        calls[0] += 1
        total, grad = log_likelihood(np.exp(eta))
        if not np.isfinite(total):
            return 1e300, np.zeros_like(eta)
        total -= 0.5 * float(np.sum(precision * (eta - mu) ** 2))
        return -total, -(grad - precision * (eta - mu))

    centre = np.log(first)
    bounds = [(c - np.log(SEARCH_FACTOR), c + np.log(SEARCH_FACTOR)) for c in centre]
    best = None
    for factor in RESTART_FACTORS[:restarts]:
        x0 = np.clip(np.log(_restart(first, layout, factor)), [b[0] for b in bounds], [b[1] for b in bounds])
        result = lbfgs(objective, x0, bounds)
        if best is None or result.fun < best.fun:
            best = result
    if not np.isfinite(best.fun) or best.fun >= 1e300:
        raise InputError("sensors: no finite likelihood at any starting point; check the sensors' data and kernels")
    theta = np.exp(best.x)
    kernels = layout.kernels(theta)
    fitted = tuple(dataclasses.replace(sensor, noise=kernels[sensor.name]) for sensor in sensors)
    final = fuse(system, fitted, method=method, span=span).log_likelihood
    prior_part = -0.5 * float(np.sum(precision * (best.x - mu) ** 2))
    return FusedFit(
        method=method,
        families=MappingProxyType({name: fam.name for name, fam in zip(layout.names, layout.fams, strict=True)}),
        params=MappingProxyType({name: MappingProxyType(p) for name, p in layout.split(theta).items()}),
        kernels=MappingProxyType(kernels),
        sensors=fitted,
        log_likelihood=float(final),
        log_posterior=float(final + prior_part) if priors is not None else None,
        converged=bool(best.success),
        message=str(best.message),
        evaluations=calls[0],
        restarts=restarts,
    )


def _differenced(system, sensors, layout, method, span, calls):
    """The EKF's or UKF's log-likelihood in theta and its gradient in log theta by central differences."""

    def value(theta):
        kernels = layout.kernels(theta)
        fitted = [dataclasses.replace(sensor, noise=kernels[sensor.name]) for sensor in sensors]
        try:
            return fuse(system, fitted, method=method, span=span).log_likelihood
        except InputError:  # an innovation covariance lost definiteness at these parameters
            return -np.inf

    def log_likelihood(theta):
        eta = np.log(theta)
        calls[0] += 2 * theta.size
        return value(theta), central_gradient(lambda e: value(np.exp(e)), eta)

    return log_likelihood
