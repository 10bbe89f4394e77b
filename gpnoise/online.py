"""Exact GP-noise filtering one measurement at a time, for a robot, a tracker or a live notebook.

:class:`OnlineFilter` keeps the augmented state [x; s_1; ...; s_m] (the system's state and
each axis's noise state) and advances it through the one Kalman core's compiled step
(:func:`gpnoise.filters.recursion.kalman_step`) on a one-step model: ``predict(t)`` discretises the
system and the noise exactly on the gap since the last time, ``update(z)`` conditions on a
measurement (NaN entries are missing). Run over a series it gives exactly the rows of
:func:`gpnoise.filter` with ``method="augmented"``. A :class:`gpnoise.NonlinearSystem` steps through the
extended or unscented filter's own step (:class:`gpnoise.filters.nonlinear.Augmentation`) instead, and gives
the rows of ``gpnoise.filter(..., method="ekf" | "ukf")``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from gpnoise._arrays import as_float_array
from gpnoise._constants import REGULAR_GRID_RTOL
from gpnoise.errors import InputError
from gpnoise.filters.api import raise_if_failed
from gpnoise.filters.model import StepClasses, one_step_model
from gpnoise.filters.nonlinear import NONLINEAR_METHODS, Augmentation, NonlinearSystem, check_nonlinear_call
from gpnoise.filters.recursion import kalman_step
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, check_system
from gpnoise.validation import check_choice, check_kernels, check_measurements, check_number

__all__ = ["CACHED_GAPS", "OnlineFilter"]

#: Distinct gaps whose one-step models are kept (a regular or clock-quantised stream repeats few).
CACHED_GAPS = 256


class OnlineFilter:
    """The exact filter for a linear-Gaussian system measured through GP noise, step by step.

    Parameters
    ----------
    system : ContinuousLinear (any gaps), LinearGaussian (one constant step, learnt from the
        first gap; F = I, Q = 0 for any gap) or NonlinearSystem (any gaps; with ``method``)
    noise : Kernel or list of m Kernels with exact state-space forms
    t0 : float, optional
        The time of the prior (x0, P0); default the time of the first ``step``.
    method : {"augmented", "ekf", "iekf", "ukf"}
        "augmented" (the exact filter) for a linear system; "ekf" or "ukf" for a NonlinearSystem, whose
        ``log_likelihood`` is then that filter's Gaussian approximation.

    Attributes
    ----------
    t : float or None            the current time
    mean : ndarray (n,)          E[x_t | measurements so far]
    cov : ndarray (n, n)         its covariance
    innovation : ndarray (m,)    the last update's z - E[z | before] (NaN where missing)
    innovation_cov : ndarray (m, m)
    log_likelihood : float       sum of log p(z_k | z_<k) over the updates so far

    Each step is one call of the compiled core's step (:func:`gpnoise.filters.recursion.kalman_step`)
    on the one-step model of its gap, discretised exactly once per distinct gap and cached
    (the last ``CACHED_GAPS``): a regular or clock-quantised stream pays the discretisation once.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> online_noise = Exponential(1.0, 5.0)
    >>> online = gpnoise.OnlineFilter(gpnoise.random_walk(0.01), online_noise, t0=0.0)
    >>> for time, z in [(0.0, [0.3]), (1.0, [0.1]), (2.5, [0.4])]:  # irregular times, one measurement each
    ...     online = online.step(time, z)
    >>> online.mean.shape, online.cov.shape
    ((1,), (1, 1))
    >>> batch = gpnoise.filter(gpnoise.random_walk(0.01), [0.3, 0.1, 0.4], [0.0, 1.0, 2.5], noise=online_noise)
    >>> bool(np.allclose(online.mean, batch.mean[-1]))  # the same estimate as the batch filter's last step
    True
    """

    def __init__(self, system: LinearGaussian | ContinuousLinear | NonlinearSystem, noise: Kernel | Sequence[Kernel],
                 t0=None, method: str = "augmented"):  # fmt: skip
        check_choice("method", method, ("augmented", *NONLINEAR_METHODS))
        self._augmentation = None
        self.t = None if t0 is None else check_number("t0", t0)
        self.log_likelihood = 0.0
        if isinstance(system, NonlinearSystem) or method != "augmented":
            self._nonlinear(system, noise, method)
            return
        self._system = check_system(system)
        if isinstance(system, LinearGaussian) and (system.F.ndim == 3 or system.Q.ndim == 3):
            raise InputError("system: an online filter needs one constant F and Q, or a gpnoise.ContinuousLinear")
        self._kernels = check_kernels(noise, self._system.measurement_dim)
        for kernel in self._kernels:
            kernel.state_space()  # InputError for a kernel without an exact state-space form
        self._steps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._step_size: float | None = None  # a LinearGaussian's one step, fixed by the first gap
        prior = one_step_model(self._system, self._kernels, 1.0)
        self._h = np.ascontiguousarray(prior.measurement[0])
        self._r = np.ascontiguousarray(prior.measurement_cov[0])
        # Not applied (an update has no prediction), but the core needs arrays of the right shape.
        self._update_only = (np.ascontiguousarray(prior.transition[0]), np.ascontiguousarray(prior.process_cov[0]))
        self._state = (prior.prior_mean[0].copy(), prior.prior_cov[0].copy())
        self._spare = (np.empty_like(self._state[0]), np.empty_like(self._state[1]))
        m = self._system.measurement_dim
        self._innovation = np.full(m, np.nan)
        self._innovation_cov = np.full((m, m), np.nan)
        self._n, self._m = self._system.state_dim, m

    def _nonlinear(self, system: object, noise: object, method: str) -> None:
        """The EKF's or UKF's state: m from h(x0), the augmentation's prior."""
        check_nonlinear_call(system, method)
        m = system.measurement_dim
        kernels = check_kernels(noise, m)
        if not all(isinstance(kernel, Kernel) and kernel.has_state_space for kernel in kernels):
            raise InputError(f"noise: the {method!r} filter augments the noise's states: one state-space Kernel "
                             "per axis")  # fmt: skip
        self._system, self._kernels, self._steps = system, kernels, {}
        self._augmentation = Augmentation(system, kernels, method)
        self._state = self._augmentation.prior
        self._innovation, self._innovation_cov = np.full(m, np.nan), np.full((m, m), np.nan)
        self._n, self._m = system.state_dim, m

    @property
    def mean(self) -> np.ndarray:
        return self._state[0][: self._n].copy()

    @property
    def cov(self) -> np.ndarray:
        return self._state[1][: self._n, : self._n].copy()

    @property
    def innovation(self) -> np.ndarray:
        return self._innovation.copy()

    @property
    def innovation_cov(self) -> np.ndarray:
        return self._innovation_cov.copy()

    def _cached(self, gap: float, discretise) -> tuple[np.ndarray, np.ndarray]:
        """``discretise(gap)``'s (transition, process covariance), made once per distinct gap; the oldest of
        CACHED_GAPS gaps makes way for a new one."""
        step = self._steps.get(gap)
        if step is None:
            step = discretise(gap)
            if len(self._steps) >= CACHED_GAPS:
                self._steps.pop(next(iter(self._steps)))
            self._steps[gap] = step
        return step

    def _transition(self, gap: float) -> tuple[np.ndarray, np.ndarray]:
        """The augmented (A, Q) over one gap, each (1, N, N), as the core reads them."""

        def discretise(gap):
            model = one_step_model(self._system, self._kernels, gap)
            return np.ascontiguousarray(model.transition[0]), np.ascontiguousarray(model.process_cov[0])

        return self._cached(gap, discretise)

    def _gap(self, t: float) -> float:
        gap = t - self.t
        if isinstance(self._system, LinearGaussian) and not self._system.time_invariant:
            if self._step_size is None:
                self._step_size = gap
            elif abs(gap - self._step_size) > REGULAR_GRID_RTOL * self._step_size:
                raise InputError(
                    f"t: a gap of {gap:.6g} after steps of {self._step_size:.6g}, but the system's F and Q hold for "
                    "one step; use a gpnoise.ContinuousLinear system for irregular times"
                )
        return gap

    def _noise_part(self, gap: float) -> tuple[np.ndarray, np.ndarray]:
        """The augmentation's noise transition and process covariance over one gap, (N, N) each, cached."""

        def discretise(gap):
            trans, proc = self._augmentation.noise_parts(StepClasses(np.array([gap]), np.zeros(1, dtype=np.int64)))
            return trans[0], proc[0]

        return self._cached(gap, discretise)

    def _run_nonlinear(self, t: float, z: np.ndarray, predict: bool) -> None:
        mean, cov = self._state
        if predict:
            gap = t - self.t
            mean, cov, _ = self._augmentation.predict(mean, cov, gap, self._noise_part(gap))
        step, _ = self._augmentation.update(mean, cov, z)
        if not (np.isfinite(step.mean).all() and np.isfinite(step.cov).all()):
            raise InputError(f"step at t = {t!r}: the state is not finite; check z's scale and the system's f and h")
        self._state = (step.mean, step.cov)
        self._innovation, self._innovation_cov = step.innovation, step.innovation_cov
        self.log_likelihood += float(step.log_pred)
        self.t = t

    def _run(self, t: float, z: np.ndarray, predict: bool) -> None:
        if self._augmentation is not None:
            return self._run_nonlinear(t, z, predict)
        trans, proc = self._transition(self._gap(t)) if predict else self._update_only
        mean, cov = self._state
        new_mean, new_cov = self._spare
        logp, code = kalman_step(
            mean, cov, new_mean, new_cov, trans, proc, self._h, self._r, z, predict, self._innovation,
            self._innovation_cov,
        )  # fmt: skip
        if code:
            self._explain(code, t, z)
        self._spare, self._state = self._state, self._spare
        self.log_likelihood += logp
        self.t = t

    def _explain(self, code: int, t: float, z: np.ndarray) -> None:
        """The one-line error for a failed step (the state is left as it was before the step)."""
        if code == -1:
            check_measurements(z.reshape(1, -1), self._m)  # names the infinite entry
        if code == 1:
            raise_if_failed(np.ones(1, dtype=np.int64), np.array([t]), self._kernels)
        largest = f" (largest |z| {np.nanmax(np.abs(z)):.3g})" if not np.all(np.isnan(z)) else ""
        raise InputError(f"step at t = {t!r}: the state overflowed{largest}; "
                         "check the measurement's scale and the system's matrices")  # fmt: skip

    def _row(self, z: object) -> np.ndarray:
        if type(z) is np.ndarray and z.dtype == np.float64 and z.shape == (self._m,):
            return z if z.flags.c_contiguous else z.copy()  # the fast path; infinities are caught by the core
        return check_measurements(as_float_array("z", z).reshape(1, -1), self._m)[0]

    def predict(self, t: float) -> OnlineFilter:
        """Advance the state to time ``t`` (> the current time) without a measurement."""
        t = check_number("t", t)
        if self.t is None:
            self.t = t
        elif t < self.t:
            raise InputError(f"t: {t!r} is before the filter's current time {self.t!r}")
        elif t > self.t:
            self._run(t, np.full(self._m, np.nan), predict=True)
        return self

    def update(self, z: object) -> OnlineFilter:
        """Condition on a measurement z (m,) at the current time; NaN entries are missing."""
        if self.t is None:
            raise InputError("update: the filter has no time yet; call step(t, z) or predict(t) first")
        self._run(self.t, self._row(z), predict=False)
        return self

    def step(self, t: float, z: object) -> OnlineFilter:
        """``predict(t)`` then ``update(z)``: one measurement at time t, in one pass of the core."""
        if not isinstance(t, float) or not math.isfinite(t):  # np.float64 is a float
            t = check_number("t", t)
        row = self._row(z)
        if self.t is None:
            self.t = t
        elif t < self.t:
            raise InputError(f"t: {t!r} is before the filter's current time {self.t!r}")
        self._run(t, row, predict=t > self.t)
        return self

    def __repr__(self) -> str:
        axes = len(self._kernels)
        kind = "" if self._augmentation is None else f"{self._augmentation.method}, "
        loglik = f"log-likelihood {self.log_likelihood:.4g}"
        return f"OnlineFilter({kind}t={self.t!r}, state {self._n}, {axes} axes, {loglik})"
