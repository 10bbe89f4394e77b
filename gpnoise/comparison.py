"""Kernel-family comparison by predictive accuracy, with ArviZ.

The pointwise scores are the one-step predictive densities log p(v_t | v_<t): each
observation is scored by a model that has seen only its past. With ``method="nuts"`` the
table is ``arviz.compare`` over PSIS-LOO of those pointwise terms: LOO removes one term
log p(v_t | v_<t, theta) from the posterior, but that posterior was still fitted on the
future too, so the score is leave-future-out *flavoured*, not exact LFO (Burkner, Gabry &
Vehtari 2020, "Approximate leave-future-out cross-validation for Bayesian time series
models"). :func:`lfo_ml2` gives an exact one-step-ahead LFO score for ML-II plug-in fits
(refitting on each training prefix), cheap because the fits are O(T).

With ``method="ml2"`` the table has the same columns from the plug-in one-step predictive
densities at the ML-II optimum: elpd = sum_t log p(v_t | v_<t, theta_hat), which is
optimistic by about the number of parameters (reported as ``p``); weights are
Akaike-type, exp(elpd - p) normalised.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
import scipy  # its submodules load on first use (SciPy imports them lazily)

from gpnoise.errors import InputError
from gpnoise.families.registry import family
from gpnoise.fit.likelihood import check_series, family_log_likelihood
from gpnoise.fit.ml2 import fit_ml2
from gpnoise.validation import check_keywords

__all__ = ["COLUMNS", "COMPARE_METHODS", "DEFAULT_FAMILIES", "compare", "lfo_ml2", "table_from_pointwise"]

#: Columns of the comparison table, as ``arviz.compare`` returns them.
COLUMNS = ["rank", "elpd_diff", "dse", "p_worse", "diag_diff", "diag_elpd", "p", "elpd", "se", "weight"]
DEFAULT_FAMILIES = ("white", "exponential+white", "matern32+white", "matern52+white")


#: "ml2" / "map": plug-in scores at a point; "nuts" / "laplace": PSIS-LOO over posterior draws.
COMPARE_METHODS = ("ml2", "map", "nuts", "laplace")


def table_from_pointwise(pointwise: dict[str, np.ndarray], num_params: dict[str, float]) -> pd.DataFrame:
    """A compare-shaped table from pointwise scores (each (N,), same observations)."""
    names = list(pointwise)
    elpd = {name: float(np.sum(pointwise[name])) for name in names}
    best = max(names, key=lambda name: elpd[name])
    rows = []
    penalised = {name: elpd[name] - num_params[name] for name in names}
    top = max(penalised.values())
    weights = {name: math.exp(penalised[name] - top) for name in names}
    total_weight = sum(weights.values())
    for name in names:
        size = pointwise[name].size
        diff = pointwise[best] - pointwise[name]
        dse = float(np.sqrt(size * np.var(diff))) if name != best else 0.0
        elpd_diff = float(elpd[name] - elpd[best])
        rows.append(
            {
                "elpd_diff": elpd_diff,
                "dse": dse,
                "p_worse": float(scipy.stats.norm.cdf(-elpd_diff / dse)) if dse > 0 else np.nan,
                "diag_diff": False,
                "diag_elpd": False,
                "p": num_params[name],
                "elpd": elpd[name],
                "se": float(np.sqrt(size * np.var(pointwise[name]))),
                "weight": weights[name] / total_weight,
            }
        )
    table = pd.DataFrame(rows, index=names).sort_values("elpd", ascending=False)
    table.insert(0, "rank", np.arange(len(table)))
    return table[COLUMNS]


def _fit_map():
    from gpnoise.fit.laplace import fit_map

    return fit_map


def _fit_laplace():
    from gpnoise.fit.laplace import fit_laplace

    return fit_laplace


def _fit_posterior():
    from gpnoise.fit.posterior import fit_posterior

    return fit_posterior


#: The fit each comparison method runs per family (imported when used: PyMC is slow to import).
_COMPARE_FITTERS = {"ml2": lambda: fit_ml2, "map": _fit_map, "laplace": _fit_laplace, "nuts": _fit_posterior}


def compare(
    v: object,
    t: object = None,
    kernels: Sequence[str] = DEFAULT_FAMILIES,
    method: str = "ml2",
    progress: Callable[[str], None] | bool = False,
    system: str | None = None,
    axes: str | None = None,
    **fit_kwargs,
) -> pd.DataFrame:
    """Compare kernel families on a noise series by one-step predictive accuracy.

    Parameters
    ----------
    v : (T, m) noise series;  t : (T,) times
    kernels : family names ("white", "matern32+white", ...); "scaled:<family>" gives each axis its own
        variances (shared shape parameters), so a list may rank the shared model against the scaled one
    method : "ml2" (plug-in at the ML-II optimum), "map" (plug-in at the posterior mode), "nuts"
        (posterior, PSIS-LOO via ArviZ) or "laplace" (the same over Laplace draws)
    progress : report each fit (stderr if True)
    system : a motion model ("constant_velocity", ...): v are then measurements and each family is
        fitted with that system's parameter (see :func:`gpnoise.fit_ml2`); the scores are the
        filter's one-step predictive densities log p(z_t | z_<t)
    axes : "scaled" makes every family in ``kernels`` the scaled model (see :func:`gpnoise.fit_ml2`)
    **fit_kwargs : passed to :func:`gpnoise.fit_ml2`, :func:`gpnoise.fit_map`, :func:`gpnoise.fit_posterior`
        or :func:`gpnoise.fit_laplace`

    Returns
    -------
    pandas.DataFrame
        Index: family name, best first. Columns as ``arviz.compare``: rank, elpd_diff, dse,
        p_worse, diag_diff, diag_elpd, p, elpd, se, weight.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32
    >>> t = np.arange(400) * 0.1
    >>> v = gpnoise.simulate.noise(Matern32(1.0, 1.0), t, rng=4)
    >>> table = gpnoise.compare(v, t, ["white", "matern32"])  # ML-II plug-in scores, best first
    >>> list(table.index), bool(table["weight"].iloc[0] > 0.99)
    (['matern32', 'white'], True)
    """
    values, times = check_series(v, t, system)
    if not isinstance(method, str) or method not in COMPARE_METHODS:
        raise InputError(f"method: expected one of {', '.join(COMPARE_METHODS)}, got {method!r}")
    if isinstance(kernels, str) or not isinstance(kernels, Sequence) or isinstance(kernels, bytes):
        raise InputError(
            f"kernels: expected a list of family names such as ['white', 'matern32+white'], got {kernels!r}"
        )
    fitter = _COMPARE_FITTERS[method]()
    check_keywords("compare", fit_kwargs, fitter, passed_on=("v", "t", "kernel", "progress", "system", "axes"))
    families = [family(name, system, axes, dims=values.shape[1]) for name in kernels]
    if len({f.name for f in families}) != len(families):
        raise InputError("kernels: each family may appear once")
    if len(families) < 2:
        raise InputError("kernels: compare needs at least two kernel families")
    report = (lambda text: print(text, file=sys.stderr)) if progress is True else (progress or None)
    observed = ~np.isnan(values)
    if method in ("ml2", "map"):
        pointwise, num_params = {}, {}
        for fam in families:
            fit = fitter(values, times, fam, **fit_kwargs)
            if report:
                report(f"compare: {fam.name} {method} log-likelihood {fit.log_likelihood:.2f}")
            pointwise[fam.name] = fit.log_pred[observed]
            num_params[fam.name] = float(len(fam.param_names))
        return table_from_pointwise(pointwise, num_params)
    if method in ("nuts", "laplace"):
        import arviz as az

        trees = {}
        for fam in families:
            if report:
                report(f"compare: {'sampling' if method == 'nuts' else 'Laplace at the mode of'} {fam.name} ...")
            trees[fam.name] = fitter(values, times, fam, **fit_kwargs)
        try:
            table = az.compare(trees, round_to="none")
        except (ValueError, IndexError, ZeroDivisionError) as error:
            reason = str(error).splitlines()[0] if str(error) else type(error).__name__
            raise InputError(
                f"compare: PSIS-LOO could not score the posteriors ({reason}); sample more draws"
            ) from None
        return table[COLUMNS]
    raise InputError(f"method: expected one of {', '.join(COMPARE_METHODS)}, got {method!r}")


def lfo_ml2(
    v: object,
    t: object = None,
    kernel: str = "matern32+white",
    min_observations: int | None = None,
    refit_every: int = 1,
) -> tuple[float, np.ndarray]:
    """Exact one-step-ahead leave-future-out score of the ML-II plug-in.

    For each forecast origin i >= L, refit ML-II on v_<i (every ``refit_every`` origins; the
    last fit is reused in between, so ``refit_every > 1`` is an approximation) and score
    log p(v_i | v_<i, theta_hat(v_<i)).

    Returns
    -------
    elpd : float
    pointwise : ndarray, shape (T - L, m), NaN where v is missing
    """
    values, times = check_series(v, t)
    fam = family(kernel, dims=values.shape[1])  # the scaled and coregionalised models need the axes
    num_steps = values.shape[0]
    first = min_observations if min_observations is not None else max(num_steps // 2, 10)
    if not 2 <= first < num_steps:
        raise InputError(f"min_observations: expected 2 <= L < T = {num_steps}, got {first}")
    if refit_every < 1:
        raise InputError(f"refit_every: expected an integer >= 1, got {refit_every}")
    pointwise = np.full((num_steps - first, values.shape[1]), np.nan)
    params = None
    for i in range(first, num_steps):
        if params is None or (i - first) % refit_every == 0:
            fit = fit_ml2(values[:i], times[:i], fam, restarts=1 if params is not None else 3)
            params = np.array([fit.params[name] for name in fam.param_names])
        _, _, log_pred = family_log_likelihood(fam, params, times[: i + 1], values[: i + 1], with_grad=False)
        pointwise[i - first] = np.where(np.isnan(values[i]), np.nan, log_pred[i])
    return float(np.nansum(pointwise)), pointwise
