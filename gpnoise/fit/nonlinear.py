"""The noise of a nonlinear sensor, fitted through the extended or unscented filter's likelihood.

A :class:`gpnoise.NonlinearSystem` measured in z (T, m) through a GP-noise family: log p(z | theta) is here the
filter's Gaussian approximation, the sum of the EKF's or UKF's one-step densities (exact on a linear system, an
approximation otherwise), and its gradient comes from central differences in log theta (the filters are not
differentiated; 2 P + 1 filter runs a gradient). :func:`gpnoise.fit_ml2`, :func:`gpnoise.fit_map`,
:func:`gpnoise.fit_laplace` and :func:`gpnoise.fit_posterior` take ``system=NonlinearSystem, method="ekf" | "ukf"``
and fit through :class:`NonlinearNoise`; their results name the approximation (``likelihood`` of ML2Result and
MAPResult, the DataTree's ``gpnoise_likelihood`` attribute).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpnoise.errors import InputError
from gpnoise.families.registry import Family
from gpnoise.filters.nonlinear import NONLINEAR_METHODS, NonlinearSystem, nonlinear_filter
from gpnoise.fit.optimise import central_gradient
from gpnoise.kernels import Kernel

__all__ = ["RESTART_FACTORS", "SEARCH_FACTOR", "NonlinearNoise", "generic_start", "nonlinear_noise", "rescaled_start"]

#: How far (a factor either way) the log parameters may move from the first start.
SEARCH_FACTOR = 1e8

#: Lengthscale-like starts of the restarts, as multiples of the first (the same spread as fit_ml2's).
RESTART_FACTORS = (1.0, 0.2, 5.0, 0.05, 20.0)


@dataclass(frozen=True)
class NonlinearNoise:
    """z (T, m) at times (T,) of ``system`` through the noise family ``fam`` (its axes share the parameters),
    filtered by ``method`` ("ekf" or "ukf")."""

    system: NonlinearSystem
    method: str
    fam: Family
    times: np.ndarray
    values: np.ndarray

    @property
    def label(self) -> str:
        """What the likelihood is: "ekf approximation" or "ukf approximation"."""
        return f"{self.method} approximation"

    def kernels(self, theta: np.ndarray) -> list[Kernel]:
        """One kernel per axis at the parameters theta (P,)."""
        kernels = self.fam.kernels(dict(zip(self.fam.param_names, map(float, theta), strict=True)))
        return list(kernels) if isinstance(kernels, list) else [kernels] * self.values.shape[1]

    def log_pred(self, theta: np.ndarray) -> np.ndarray:
        """The filter's one-step log densities (T,) at theta; -inf everywhere where it fails there (an innovation
        covariance that lost definiteness, a kernel the parameters cannot make)."""
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                log_pred = nonlinear_filter(self.system, self.values, self.times, self.kernels(theta), self.method)
        except InputError:
            return np.full(self.times.size, -np.inf)
        log_pred = log_pred.log_pred
        return log_pred if np.isfinite(log_pred).all() else np.full(self.times.size, -np.inf)

    def log_likelihood(self, theta: np.ndarray, with_grad: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
        """(log p(z | theta), its gradient in theta (P,) by central differences in log theta, log_pred (T,))."""
        log_pred = self.log_pred(theta)
        total = float(log_pred.sum())
        if not with_grad or not np.isfinite(total):
            return total, np.zeros(theta.size), log_pred
        grad = central_gradient(lambda eta: float(self.log_pred(np.exp(eta)).sum()), np.log(theta))
        return total, grad / theta, log_pred


def nonlinear_noise(system: NonlinearSystem, method: object, fam: Family, values: np.ndarray,
                    times: np.ndarray) -> NonlinearNoise:  # fmt: skip
    """The checked problem: ``method`` one of the nonlinear filters, ``fam`` a state-space family without motion
    or coregionalisation, and h returning the m values of each row of z."""
    if method not in NONLINEAR_METHODS:
        raise InputError(f"method: a NonlinearSystem's noise fits through 'ekf', 'iekf' or 'ukf', got {method!r}")
    if fam.system is not None or fam.coregional or fam.scaled or not fam.is_state_space:
        raise InputError(f"kernel: the {method!r} filter augments one shared state-space kernel per axis; "
                         f"{fam.label} is not one (use a Matern, exponential, SHO, exponential*cosine, rbf or "
                         "periodic family)")  # fmt: skip
    m = system.measurement_dim
    if m != values.shape[1]:
        raise InputError(f"z: the system's h returns {m} values, z has {values.shape[1]} columns")
    return NonlinearNoise(system, method, fam, times, values)


def generic_start(fam: Family, times: np.ndarray, z: np.ndarray) -> np.ndarray:
    """A starting point (P,) from the measurements alone: the variance from the spread of their first
    differences, the timescales from ten median gaps. Where h moves much between steps the differences hold the
    motion too; a Kernel given as the family is then the better start."""
    gap = float(np.median(np.diff(times))) if times.size > 1 else 1.0
    spread = np.diff(z, axis=0)
    variance = float(np.nanmean(spread**2)) / 2.0 if np.isfinite(spread).any() else 1.0
    variance = variance if variance > 0 else 1.0
    guess = {"variance": variance, "white_variance": 0.1 * variance, "lengthscale": 10.0 * gap,
             "period": 20.0 * gap, "w0": 2.0 * np.pi / (20.0 * gap), "Q": 1.0, "gamma": 1.0}  # fmt: skip
    return np.array([guess[name] for name in fam.param_names])


def rescaled_start(fam: Family, start: np.ndarray, factor: float) -> np.ndarray:
    """``start`` with its timescales (lengthscale, period; 1 / w0) multiplied by ``factor``: a restart."""
    out = start.copy()
    for j, name in enumerate(fam.param_names):
        if name in ("lengthscale", "period"):
            out[j] *= factor
        elif name == "w0":
            out[j] /= factor
    return out
