"""Exact GP-noise filtering one measurement at a time, for a robot, a tracker or a live notebook.

:class:`OnlineFilter` keeps the augmented state [x; s_1; ...; s_m] (the system's state and
each axis's noise state) and advances it through the one Kalman core
(:func:`gpnoise.filters.kalman.kalman`) on a one-step model: ``predict(t)`` discretises the
system and the noise exactly on the gap since the last time, ``update(z)`` conditions on a
measurement (NaN entries are missing). Run over a series it gives exactly the rows of
:func:`gpnoise.filter` with ``method="augmented"``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gpnoise._arrays import as_float_array
from gpnoise._constants import REGULAR_GRID_RTOL
from gpnoise.errors import InputError
from gpnoise.filters.api import check_finite, raise_if_failed
from gpnoise.filters.kalman import Model, kalman
from gpnoise.filters.model import StepClasses, assemble, kernel_noise
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, check_system
from gpnoise.validation import check_kernels, check_measurements, check_number

#: Distinct gaps whose one-step models are kept (a regular or clock-quantised stream repeats few).
CACHED_GAPS = 256


class OnlineFilter:
    """The exact filter for a linear-Gaussian system measured through GP noise, step by step.

    Parameters
    ----------
    system : ContinuousLinear (any gaps) or LinearGaussian (one constant step, learnt from the
        first gap; F = I, Q = 0 for any gap)
    noise : Kernel or list of m Kernels with exact state-space forms
    t0 : float, optional
        The time of the prior (x0, P0); default the time of the first ``step``.

    Attributes
    ----------
    t : float or None            the current time
    mean : ndarray (n,)          E[x_t | measurements so far]
    cov : ndarray (n, n)         its covariance
    innovation : ndarray (m,)    the last update's z - E[z | before] (NaN where missing)
    innovation_cov : ndarray (m, m)
    log_likelihood : float       sum of log p(z_k | z_<k) over the updates so far
    """

    def __init__(self, system: LinearGaussian | ContinuousLinear, noise: Kernel | Sequence[Kernel], t0=None):
        self._system = check_system(system)
        if isinstance(system, LinearGaussian) and (system.F.ndim == 3 or system.Q.ndim == 3):
            raise InputError("system: an online filter needs one constant F and Q, or a gpnoise.ContinuousLinear")
        self._kernels = check_kernels(noise, self._system.measurement_dim)
        for kernel in self._kernels:
            kernel.state_space()  # InputError for a kernel without an exact state-space form
        self._models: dict[float, Model] = {}
        self._step: float | None = None  # a LinearGaussian's one step, fixed by the first gap
        prior = self._model(1.0)
        self._state = (prior.prior_mean[0].copy(), prior.prior_cov[0].copy())
        self.t = None if t0 is None else check_number("t0", t0)
        n, m = self._system.state_dim, self._system.measurement_dim
        self.innovation = np.full(m, np.nan)
        self.innovation_cov = np.full((m, m), np.nan)
        self.log_likelihood = 0.0
        self._n = n

    @property
    def mean(self) -> np.ndarray:
        return self._state[0][: self._n].copy()

    @property
    def cov(self) -> np.ndarray:
        return self._state[1][: self._n, : self._n].copy()

    def _model(self, gap: float) -> Model:
        model = self._models.get(gap)
        if model is None:
            classes = StepClasses(np.array([gap]), np.zeros(1, dtype=np.int64))
            model = assemble(self._system, classes, [kernel_noise(kernel, classes) for kernel in self._kernels])
            if len(self._models) >= CACHED_GAPS:
                self._models.pop(next(iter(self._models)))
            self._models[gap] = model
        return model

    def _gap(self, t: float) -> float:
        gap = t - self.t
        if isinstance(self._system, LinearGaussian) and not self._system._time_invariant:
            if self._step is None:
                self._step = gap
            elif abs(gap - self._step) > REGULAR_GRID_RTOL * self._step:
                raise InputError(
                    f"t: a gap of {gap:.6g} after steps of {self._step:.6g}, but the system's F and Q hold for one "
                    "step; use a gpnoise.ContinuousLinear system for irregular times"
                )
        return gap

    def _run(self, t: float, z: np.ndarray, predict: bool) -> None:
        model = self._model(self._gap(t) if predict else 1.0)
        model = model._replace(prior_mean=self._state[0][None], prior_cov=self._state[1][None],
                               gap=np.array([0 if predict else -1], dtype=np.int64))  # fmt: skip
        moments = kalman(model, z[None, None], keep=-1)
        raise_if_failed(moments, np.array([t]), self._kernels)
        finite = np.isfinite(moments.final_mean).all() and np.isfinite(moments.final_cov).all()
        if not (finite and np.isfinite(moments.result.log_pred).all()):
            check_finite(moments.result.member(0), z[None], np.array([t]))  # names the cause
        if not np.all(np.isnan(z)):
            self.innovation = moments.result.innovation[0, 0].copy()
            self.innovation_cov = moments.result.innovation_cov[0, 0].copy()
            self.log_likelihood += float(moments.result.log_pred[0, 0])
        self._state = (moments.final_mean[0].copy(), moments.final_cov[0].copy())
        self.t = t

    def predict(self, t: float) -> OnlineFilter:
        """Advance the state to time ``t`` (> the current time) without a measurement."""
        t = check_number("t", t)
        if self.t is None:
            self.t = t
        elif t < self.t:
            raise InputError(f"t: {t!r} is before the filter's current time {self.t!r}")
        elif t > self.t:
            self._run(t, np.full(self._system.measurement_dim, np.nan), predict=True)
        return self

    def update(self, z: object) -> OnlineFilter:
        """Condition on a measurement z (m,) at the current time; NaN entries are missing."""
        if self.t is None:
            raise InputError("update: the filter has no time yet; call step(t, z) or predict(t) first")
        row = check_measurements(as_float_array("z", z).reshape(1, -1), self._system.measurement_dim)[0]
        self._run(self.t, row, predict=False)
        return self

    def step(self, t: float, z: object) -> OnlineFilter:
        """``predict(t)`` then ``update(z)``: one measurement at time t, in one pass of the core."""
        t = check_number("t", t)
        row = check_measurements(as_float_array("z", z).reshape(1, -1), self._system.measurement_dim)[0]
        if self.t is not None and t < self.t:
            raise InputError(f"t: {t!r} is before the filter's current time {self.t!r}")
        predict = self.t is not None and t > self.t
        if self.t is None:
            self.t = t
        self._run(t, row, predict=predict)
        return self

    def __repr__(self) -> str:
        axes = len(self._kernels)
        return f"OnlineFilter(t={self.t!r}, state {self._n}, {axes} axes, log-likelihood {self.log_likelihood:.4g})"
