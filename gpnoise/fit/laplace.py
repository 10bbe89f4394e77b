"""The posterior mode (MAP) and a Laplace approximation there: between ML-II and NUTS.

Both use the model :func:`gpnoise.fit.posterior.build_model` builds for NUTS: the same
priors (defaults and overrides), the same likelihood Op through the one Kalman core with its
exact gradient, the same unconstrained parameters (log for the default LogNormal priors).

- :func:`fit_map` maximises log p(v | theta) + log p(theta) in theta, which is what
  ``pymc.find_MAP`` does (no Jacobian of the transform), optimised on the unconstrained
  scale with L-BFGS-B.
- :func:`fit_laplace` approximates the posterior of the unconstrained parameters eta by a
  Gaussian N(eta*, H^-1) at their own mode eta* (with the Jacobian: the density NUTS samples),
  H the negative Hessian there, by central differences of the exact gradient. Its draws are
  returned as a DataTree shaped like :func:`gpnoise.fit_posterior`'s, so ``arviz.summary``,
  ``gpnoise.compare`` and ``gpnoise.filter_draws`` take it unchanged.

The Laplace approximation is exact only for a Gaussian posterior: good on long series, where
the likelihood dominates; on short ones the lengthscale's posterior is skewed and NUTS is
the reference (the plug-in table of docs/guide/propagation.md shows both).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)

from gpnoise.budget import check_draws
from gpnoise.errors import InputError
from gpnoise.families.registry import CPC_ROOT, Family, family, root_name
from gpnoise.filters.nonlinear import NonlinearSystem
from gpnoise.fit.likelihood import check_series, family_log_likelihood, fitted_kernels
from gpnoise.fit.optimise import gradient_hessian, lbfgs
from gpnoise.fit.posterior import LKJ_BETA_SUFFIX, PriorFactory, build_model, nonlinear_problem, posterior_tree
from gpnoise.validation import check_integer, check_rng

__all__ = ["MAPResult", "fit_laplace", "fit_map", "free_variable", "laplace_covariance", "negative_hessian"]


@dataclass(frozen=True)
class MAPResult:
    """The posterior mode of a kernel family's hyperparameters.

    Attributes
    ----------
    family : str
    params : mapping of str to float   the mode (read-only)
    log_posterior : float              log p(v | params) + log p(params), up to the evidence (with the
                                       log-Jacobian of the transform when ``jacobian=True``)
    log_likelihood : float             log p(v | params)
    kernel : Kernel, list of Kernel    the kernel at the mode: one per axis for the scaled model, a
             or Coregional / LMC       Coregional or LMC over every axis for the coregionalised ones
    converged : bool                   whether L-BFGS-B reported success
    message : str
    log_pred : ndarray, shape (T, m)   one-step predictive log densities at the mode ((T,) for a NonlinearSystem)
    likelihood : str                   "exact", or "ekf approximation" / "ukf approximation"
    """

    family: str
    params: MappingProxyType
    log_posterior: float
    log_likelihood: float
    kernel: object
    converged: bool
    message: str
    log_pred: np.ndarray
    likelihood: str = "exact"


class _Posterior:
    """log p(eta | v) and its gradient on the unconstrained scale, and eta -> theta, compiled once."""

    def __init__(self, model, fam: Family, jacobian: bool):
        import pytensor

        outputs = {var.name: var for var in model.unobserved_value_vars}
        self.value_vars = [model.rvs_to_values[free_variable(model, name)[0]] for name in fam.param_names]
        logp = model.logp(jacobian=jacobian)
        grads = pytensor.gradient.grad(logp, self.value_vars)
        # The Python linker: the graph is a few scalar priors and the one likelihood Op (compiled
        # already); numba would spend ~10 s compiling the graph for a few dozen evaluations.
        self._logp_grad = model.compile_fn([logp, *grads], inputs=self.value_vars, point_fn=False, mode="FAST_COMPILE")
        self._natural = model.compile_fn(
            [outputs[name] for name in fam.param_names], inputs=self.value_vars, point_fn=False, mode="FAST_COMPILE"
        )
        start = model.initial_point()
        self.start = np.array([float(start[var.name]) for var in self.value_vars])

    def __call__(self, eta: np.ndarray) -> tuple[float, np.ndarray]:
        logp, *grads = self._logp_grad(*(np.asarray(x) for x in eta))
        return float(logp), np.array([float(g) for g in grads])

    def natural(self, eta: np.ndarray) -> np.ndarray:
        return np.array([float(x) for x in self._natural(*(np.asarray(x) for x in eta))])


def free_variable(model, name: str):
    """(the free random variable of parameter ``name``, the map from the parameter's value to that variable's):
    the parameter itself, or for a coregionalised model's ``cpc_odds`` under its LKJ prior the Beta variable
    u with odds x = u / (1 - u) (:func:`gpnoise.fit.posterior.lkj_priors`), so u = x / (1 + x)."""
    rv = model[name]
    if rv in model.free_RVs:
        return rv, lambda value: value
    beta = f"{name}{LKJ_BETA_SUFFIX}"
    if root_name(name) == CPC_ROOT and beta in model.named_vars and model[beta] in model.free_RVs:
        return model[beta], lambda value: value / (1.0 + value)
    raise InputError(f"priors: the mode needs one free random variable per parameter; {name}'s prior is a "
                     "function of other variables")  # fmt: skip


def _mode(posterior: _Posterior, starts: list[np.ndarray], dense: bool) -> scipy.optimize.OptimizeResult:
    def objective(eta: np.ndarray) -> tuple[float, np.ndarray]:
        logp, grad = posterior(eta)
        if not (np.isfinite(logp) and np.all(np.isfinite(grad))):
            return 1e300, np.zeros_like(eta)
        return -logp, -grad

    best = None
    for start in starts:
        result = lbfgs(objective, start, dense=dense)
        if best is None or result.fun < best.fun:
            best = result
    if not best.fun < 1e300:
        raise InputError("v: the posterior density is not finite at any starting point; check the series")
    return best


def _starts(posterior: _Posterior, model, fam: Family, values: np.ndarray, times: np.ndarray,
            problem=None) -> list[np.ndarray]:  # fmt: skip
    """The priors' initial point, and the ML-II optimum mapped through each prior's transform (log, or the
    interval of a truncated periodic gamma), when it lies within the priors' support."""
    import warnings

    import pytensor.tensor as pt

    from gpnoise.errors import LengthscaleWarning
    from gpnoise.fit.ml2 import fit_ml2

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LengthscaleWarning)  # a degenerate ML-II start is still a start
        ml2 = fit_ml2(values, times, fam, restarts=1) if problem is None else \
            fit_ml2(values, times, fam, restarts=1, system=problem.system, method=problem.method)  # fmt: skip
    start = []
    for name in fam.param_names:
        rv, to_free = free_variable(model, name)
        value = to_free(ml2.params[name])
        transform = model.rvs_to_transforms.get(rv)
        start.append(
            value if transform is None else float(transform.forward(pt.as_tensor(value), *rv.owner.inputs).eval())
        )
    start = np.array(start)
    return [posterior.start, start] if np.all(np.isfinite(start)) else [posterior.start]


def fit_map(
    v: object,
    t: object = None,
    kernel: str | Family = "matern32",
    priors: Mapping[str, PriorFactory] | None = None,
    jacobian: bool = False,
    system: NonlinearSystem | None = None,
    method: str | None = None,
) -> MAPResult:
    """The posterior mode of a kernel family's hyperparameters under :func:`gpnoise.fit_posterior`'s priors.

    Parameters
    ----------
    v : array_like, shape (T, m) or (T,)    noise series, NaN for missing; axes share the parameters
    t : array_like, shape (T,), optional
    kernel : family name ("matern32", "matern32+white", ...)
    priors : overrides of :func:`gpnoise.fit.posterior.default_priors`, by parameter name
    jacobian : False (default) for the mode of p(theta | v), as ``pymc.find_MAP``; True for the
        mode of the unconstrained (log) parameters, the centre of :func:`fit_laplace`. With
        LogNormal priors the first sits where their densities in theta peak, well below their
        medians: on short series it pulls variances small (see the plug-in table in docs/guide/propagation.md).
    system, method : a :class:`gpnoise.NonlinearSystem` and "ekf" or "ukf", optional
        v are then its measurements z, and the likelihood that filter's approximation (as
        :func:`gpnoise.fit_posterior`).

    Returns
    -------
    MAPResult

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(200.0)
    >>> v = gpnoise.simulate.noise(Exponential(1.0, 5.0), t, rng=3)
    >>> mode = gpnoise.fit_map(v, t, "exponential")  # the posterior mode under the default priors
    >>> bool(mode.log_posterior < mode.log_likelihood + 50), sorted(mode.params)
    (True, ['lengthscale', 'variance'])
    """
    values, times = check_series(v, t, system)
    problem = nonlinear_problem(values, times, kernel, system, None, method)
    fam = family(kernel, dims=values.shape[1]) if problem is None else problem.fam
    if not isinstance(jacobian, bool):
        raise InputError(f"jacobian: expected True or False, got {jacobian!r}")
    model = build_model(values, times, fam, priors, system, method=method)
    posterior = _Posterior(model, fam, jacobian=jacobian)
    best = _mode(posterior, _starts(posterior, model, fam, values, times, problem), not fam.is_state_space)
    theta = posterior.natural(best.x)
    if problem is None:
        total, _, log_pred = family_log_likelihood(fam, theta, times, values, with_grad=False)
    else:
        total, _, log_pred = problem.log_likelihood(theta, with_grad=False)
    params = dict(zip(fam.param_names, map(float, theta), strict=True))
    log_pred.flags.writeable = False
    return MAPResult(
        family=fam.name,
        params=MappingProxyType(params),
        log_posterior=-float(best.fun),
        log_likelihood=float(total),
        kernel=fitted_kernels(fam, params),  # all the axes (fam.kernel(params) is axis 0's alone)
        converged=bool(best.success),
        message=str(best.message),
        log_pred=log_pred,
        likelihood="exact" if problem is None else problem.label,
    )


def negative_hessian(gradient, eta: np.ndarray) -> np.ndarray:
    """-d^2 log p / d eta^2 (P, P) from the exact gradient of log p (:func:`gpnoise.fit.optimise.gradient_hessian`)."""
    return -gradient_hessian(gradient, eta)


def laplace_covariance(hessian: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """H^-1 for a positive definite negative Hessian H; InputError naming the flat direction otherwise."""
    eigenvalues, eigenvectors = np.linalg.eigh(hessian)
    if not np.all(np.isfinite(eigenvalues)) or eigenvalues[0] <= 1e-10 * max(abs(eigenvalues[-1]), 1e-300):
        worst = names[int(np.argmax(np.abs(eigenvectors[:, 0])))] if np.all(np.isfinite(eigenvectors)) else names[0]
        raise InputError(
            f"laplace: the Hessian at the mode is not positive definite (smallest eigenvalue "
            f"{eigenvalues[0]:.3g}, mostly along {worst}): the posterior is flat or not unimodal there; "
            "use fit_posterior (NUTS) or a more informative prior on it"
        )
    return (eigenvectors / eigenvalues) @ eigenvectors.T


def fit_laplace(
    v: object,
    t: object = None,
    kernel: str | Family = "matern32",
    priors: Mapping[str, PriorFactory] | None = None,
    draws: int = 1000,
    chains: int = 4,
    random_seed: int | None = None,
    system: NonlinearSystem | None = None,
    method: str | None = None,
):
    """A Laplace approximation of the hyperparameter posterior, as draws in a DataTree.

    Parameters
    ----------
    v, t, kernel, priors, system, method : as :func:`fit_map`
    draws, chains : draws per "chain" (independent Gaussian draws, grouped as ArviZ expects)
    random_seed : int, optional

    Returns
    -------
    xarray.DataTree
        As :func:`gpnoise.fit_posterior`: groups posterior, log_likelihood, observed_data; and a
        ``laplace`` group with the mode ``mean`` and ``covariance`` on the unconstrained scale
        (dims param, param2). ``attrs``: gpnoise_family, gpnoise_method = "laplace".

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(200.0)
    >>> v = gpnoise.simulate.noise(Exponential(1.0, 5.0), t, rng=3)
    >>> tree = gpnoise.fit_laplace(v, t, "exponential", draws=100, chains=2, random_seed=0)
    >>> dict(tree["posterior"].sizes), sorted(tree["posterior"].data_vars)
    ({'chain': 2, 'draw': 100}, ['lengthscale', 'variance'])
    """
    import xarray as xr

    draws, chains = check_integer("draws", draws), check_integer("chains", chains)
    rng = check_rng(random_seed)
    values, times = check_series(v, t, system)
    problem = nonlinear_problem(values, times, kernel, system, None, method)
    fam = family(kernel, dims=values.shape[1]) if problem is None else problem.fam
    check_draws("the Laplace posterior", chains, draws, len(fam.param_names), values.size)
    model = build_model(values, times, fam, priors, system, method=method)
    posterior = _Posterior(model, fam, jacobian=True)
    best = _mode(posterior, _starts(posterior, model, fam, values, times, problem), not fam.is_state_space)
    covariance = laplace_covariance(negative_hessian(lambda eta: posterior(eta)[1], best.x), fam.param_names)
    eta = rng.multivariate_normal(best.x, covariance, size=(chains, draws), method="eigh")
    theta = np.array([posterior.natural(row) for row in eta.reshape(-1, eta.shape[-1])]).reshape(eta.shape)
    samples = {name: theta[..., i] for i, name in enumerate(fam.param_names)}
    tree = posterior_tree(fam, samples, times, values, problem)
    unconstrained = [var.name for var in posterior.value_vars]
    tree["laplace"] = xr.Dataset(
        {"mean": (("param",), best.x), "covariance": (("param", "param2"), covariance)},
        coords={"param": unconstrained, "param2": unconstrained},
    )
    tree.attrs["gpnoise_method"] = "laplace"
    return tree
