"""The O(T) noise likelihood as a PyMC building block.

:func:`noise_loglike` adds log p(v | theta) of one noise series under a kernel family to the
PyMC model in context, with the hyperparameters given as PyTensor variables (or numbers), so a
PyMC user can write their own model around it: their own priors, parameters shared between
series, the noise inside a larger model. :func:`gpnoise.fit_posterior` and
:func:`gpnoise.fit_population` are built with it.

Example (a shared lengthscale, one variance per sequence)::

    import pymc as pm
    from gpnoise.pymc import noise_loglike

    with pm.Model() as model:
        lengthscale = pm.LogNormal("lengthscale", mu=0.0, sigma=1.0)
        for name, (t, v) in runs.items():
            variance = pm.LogNormal(f"variance_{name}", mu=-9.0, sigma=2.0)
            noise_loglike(f"noise_{name}", v, t, "matern32", variance=variance, lengthscale=lengthscale)
        tree = pm.sample()

The likelihood is one PyTensor Op with two outputs, log p(v | theta) and its gradient, evaluated
by the compiled O(T) Kalman core with forward sensitivities (a dense Cholesky for RBF / rational
quadratic). Its ``pullback`` returns the second output, and PyTensor merges the two identical
applications, so each NUTS step runs the filter once.
"""

from __future__ import annotations

import warnings

import numpy as np
import pymc as pm
import pytensor.tensor as pt
from numba import njit, objmode
from pytensor.graph.basic import Apply
from pytensor.graph.op import Op
from pytensor.link.numba.dispatch import numba_funcify
from pytensor.link.numba.dispatch.basic import generate_fallback_impl

from gpnoise.errors import InputError
from gpnoise.families.registry import Family, beyond_limits, family, upper_limits
from gpnoise.fit.likelihood import (
    MOTION_PRIOR_VAR,
    check_series,
    coregional_inputs,
    family_log_likelihood,
    family_loglik_axes,
    icm_loglik,
    scaling_for,
    series_inputs,
)

__all__ = ["FamilyLogLikelihood", "NonlinearLogLikelihood", "noise_loglike"]


def noise_loglike(
    name: str, v: object, t: object = None, kernel: str | Family = "matern32", system: str | None = None, **params
):
    """Add log p(v | params) of a noise series to the PyMC model in context.

    Parameters
    ----------
    name : str
        Name of the ``pm.Potential`` that carries the term.
    v : array_like, shape (T, m) or (T,)
        Noise series, NaN for missing; the m axes share the hyperparameters.
    t : array_like, shape (T,), optional
        Times (default 0, 1, ...), strictly increasing.
    kernel : family name ("matern32", "exponential+white", "rbf", ...)
    system : "random_walk", "constant_velocity" or "constant_acceleration", optional
        v are then measurements z of that motion model (per axis) through the noise, and the term
        is the filter's log p(z | theta); params then include the motion's ``position_var`` /
        ``accel_var`` / ``jerk_var``.
    **params : one scalar PyTensor variable (or number) per hyperparameter of the family,
        by name (``variance``, ``lengthscale``, ``white_variance``, ``alpha``), on the natural
        (positive) scale.

    Returns
    -------
    The Potential: a scalar tensor equal to sum_t log p(v_t | v_<t, params).
    """
    values, times = check_series(v, t, system)
    fam = family(kernel, system, dims=values.shape[1])
    missing = [key for key in fam.param_names if key not in params]
    extra = [key for key in params if key not in fam.param_names]
    if missing or extra:
        wrong = f"missing {', '.join(missing)}" if missing else f"no parameter {', '.join(map(repr, extra))}"
        raise InputError(f"noise_loglike {name!r}: {fam.label} takes {', '.join(fam.param_names)}; {wrong}")
    stacked = pt.stack([pt.cast(pt.as_tensor_variable(params[key]), "float64").reshape(()) for key in fam.param_names])
    total, _ = FamilyLogLikelihood(fam, times, values)(stacked)
    return pm.Potential(name, total)


class _LogLikelihoodOp(Op):
    """params (p,) -> (log p(data | params), d/dparams (p,)): -inf and a zero gradient wherever either is not
    finite. A subclass gives ``evaluate(params) -> (total, grad)``."""

    __props__ = ()

    # One data set per Op instance: compare by identity, never merge two different series.
    def __eq__(self, other: object) -> bool:
        return self is other

    def __hash__(self) -> int:
        return id(self)

    def make_node(self, params):
        params = pt.as_tensor_variable(params)
        return Apply(self, [params], [pt.dscalar(), pt.dvector()])

    def perform(self, node, inputs, outputs):
        params = np.asarray(inputs[0], dtype=float)
        total, grad = self.evaluate(params)
        finite = bool(np.isfinite(total) and np.all(np.isfinite(grad)))
        outputs[0][0] = np.asarray(total if finite else -np.inf)
        outputs[1][0] = np.asarray(grad if finite else np.zeros(params.size), dtype=float)

    def pullback(self, inputs, outputs, cotangents):
        return [cotangents[0] * outputs[1]]


class FamilyLogLikelihood(_LogLikelihoodOp):
    """params (p,) -> (log p(v | params), d/dparams (p,)) for one kernel family and noise series."""

    def __init__(self, fam: Family, times: np.ndarray, values: np.ndarray):
        self.family = fam
        self.times = np.ascontiguousarray(times, dtype=float)
        self.values = np.ascontiguousarray(values, dtype=float)

    def evaluate(self, params: np.ndarray) -> tuple[float, np.ndarray]:
        if beyond_limits(self.family, params) is not None:  # outside the O(T) form: no density there
            return -np.inf, np.zeros(params.size)
        total, grad, _ = family_log_likelihood(self.family, params, self.times, self.values, with_grad=True)
        return total, grad


@numba_funcify.register(FamilyLogLikelihood)
def _numba_family_loglik(op, node=None, **kwargs):
    """A compiled implementation for PyTensor's numba backend (every state-space family).

    Without it the backend runs ``perform`` in object mode; with it the NUTS log-density
    and gradient are one compiled function. Dense families (RBF, ...) keep ``perform``.
    """
    code = op.family.code
    if code is None:
        # Deliberate: the dense likelihood is LAPACK-bound, so object mode costs little.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Numba will use object mode", category=UserWarning)
            return generate_fallback_impl(op, node, **kwargs)
    fam = op.family
    nugget, motion = fam.nugget, fam.motion
    index = None if fam.coregional else fam.axis_index()  # the coregionalised model filters its axes jointly
    scaling = scaling_for(fam, op.times, op.values)  # the same units as family_log_likelihood
    factors, offset = scaling.factors(fam), scaling.log_offset
    if fam.coregional:
        gaps, gap, z = coregional_inputs(scaling.times, scaling.values)
    else:
        gaps, gap, z = series_inputs(scaling.times, scaling.values)

    limited = bool(upper_limits(fam))  # a periodic gamma: checked on each call, as family_log_likelihood does

    def evaluate(params: np.ndarray) -> tuple[float, np.ndarray]:
        if limited and beyond_limits(fam, params) is not None:
            return -np.inf, np.zeros(params.shape[0])
        if fam.coregional:  # the joint filter over the axes
            total, grad, _ = icm_loglik(fam.codes, nugget, params / factors, fam.axes, gaps, gap, z, True)
        else:
            total, grad, _ = family_loglik_axes(code, nugget, params / factors, index, gaps, gap, z, True, motion,
                                                MOTION_PRIOR_VAR)  # fmt: skip
        if not np.isfinite(total) or not np.all(np.isfinite(grad)):
            return -np.inf, np.zeros(params.shape[0])
        return float(total - offset), np.ascontiguousarray(grad / factors)

    # The series enters through an object-mode call of the already compiled (and disk-cached)
    # family_loglik: closing over the arrays in nopython mode would freeze them as constants
    # and recompile the whole likelihood for every new series (about 10 s per fit here).
    @njit
    def family_loglik_op(params):
        with objmode(total="float64", grad="float64[::1]"):
            total, grad = evaluate(params)
        return np.asarray(total), grad

    return family_loglik_op


class NonlinearLogLikelihood(_LogLikelihoodOp):
    """params (p,) -> (log p(z | params), d/dparams (p,)) of a NonlinearSystem's measurements: the extended or
    unscented filter's approximation and its central-difference gradient
    (:class:`gpnoise.fit.nonlinear.NonlinearNoise`). Evaluated in Python (f and h are Python functions), also
    under PyTensor's numba backend."""

    def __init__(self, problem):
        self.problem = problem

    def evaluate(self, params: np.ndarray) -> tuple[float, np.ndarray]:
        if not np.all(np.isfinite(params) & (params > 0)):
            return -np.inf, np.zeros(params.size)
        total, grad, _ = self.problem.log_likelihood(params)
        return total, grad


@numba_funcify.register(NonlinearLogLikelihood)
def _numba_nonlinear_loglik(op, node=None, **kwargs):
    """Object mode by design: the filter calls the user's Python f and h at every step."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Numba will use object mode", category=UserWarning)
        return generate_fallback_impl(op, node, **kwargs)
