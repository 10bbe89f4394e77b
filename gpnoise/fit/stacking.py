"""Chains that do not mix, combined by stacking: a predictive mixture of the modes NUTS found.

A periodic kernel's likelihood has a mode near every period that fits the data, and NUTS does not cross
the valleys between them: each chain settles on a mode of its own and r_hat stays far above 1. Pooling
those chains would weight each mode by how many chains happened to land there. Stacking weights them by
how well each predicts the data instead (Yao, Vehtari & Gelman 2022, "Stacking for non-mixing Bayesian
computations: the curse and blessing of multimodal posteriors", JMLR 23(79)): with l_ik the PSIS-LOO
log predictive density of observation i under chain k alone, the weights w on the simplex maximise

    sum_i log sum_k w_k exp(l_ik)

(the leave-one-out stacking of Yao, Vehtari, Simpson & Gelman 2018, "Using stacking to average Bayesian
predictive distributions", with the chains as the candidates).

The result is a predictive distribution, not the posterior: the chains' modes are weighted by their
leave-one-out fit, not by their posterior mass, and each chain is only checked for converging within its
own mode (its split r_hat). Each observation i is one observed cell of the series' one-step predictive
decomposition, as in the package's other comparisons (:func:`gpnoise.compare`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)
import xarray as xr

from gpnoise._arrays import read_only
from gpnoise.errors import InputError, LooReliabilityWarning
from gpnoise.fit.trees import map_chain_groups

__all__ = ["STACKED_ATTR", "ChainStacking", "best_mixture", "stack_chains", "stacked_counts",
           "stacking_weights", "within_chain_r_hat"]  # fmt: skip

#: The stacked tree's attribute naming what it is (a predictive mixture of chains, not a posterior).
STACKED_ATTR = "gpnoise_stacked_chains"


def stacking_weights(log_density: np.ndarray) -> np.ndarray:
    """Stacking weights (K,) of K predictive distributions from their pointwise log densities (n, K).

    Maximises sum_i log sum_k w_k exp(log_density[i, k]) over the simplex, with w = softmax(z) so that the
    search is unconstrained; the objective is concave in w, so the maximum is global. Each row is shifted
    by its maximum first, which leaves the maximiser unchanged and keeps exp from underflowing.
    """
    density = np.asarray(log_density, dtype=float)
    if density.ndim != 2 or density.shape[1] < 1 or density.shape[0] < 1:
        raise InputError(f"log_density: expected shape (n, K) with n, K >= 1, got {density.shape}")
    if not np.all(np.isfinite(density)):
        raise InputError("log_density: every pointwise log density must be finite")
    count = density.shape[1]
    if count == 1:
        return np.ones(1)
    scaled = np.exp(density - density.max(axis=1, keepdims=True))  # (n, K), each row's largest entry 1

    def negative_score(z: np.ndarray) -> tuple[float, np.ndarray]:
        weights = _softmax(z)
        mixture = scaled @ weights  # (n,)
        grad_w = -(scaled / mixture[:, None]).sum(axis=0)  # d(-score)/dw
        return -float(np.log(mixture).sum()), weights * (grad_w - weights @ grad_w)  # the softmax's chain rule

    found = scipy.optimize.minimize(negative_score, np.zeros(count), jac=True, method="L-BFGS-B",
                                    options={"gtol": 1e-10, "ftol": 1e-15, "maxiter": 1000})  # fmt: skip
    return _softmax(found.x)


def _softmax(z: np.ndarray) -> np.ndarray:
    shifted = np.exp(z - z.max())
    return shifted / shifted.sum()


@dataclass(frozen=True)
class ChainStacking:
    """Chains of one NUTS run weighted by stacking (:func:`stack_chains`).

    Attributes
    ----------
    weights : ndarray, shape (chains,)
        Stacking weights, summing to 1. Chains that found the same mode predict alike, so how they share
        its weight is arbitrary (the mixture is the same).
    elpd, se : float
        The stacked predictive's leave-one-out score, sum_i log sum_k w_k exp(l_ik), and its standard error
        sqrt(n var_i): at least the best chain's own (weight 1 on it is one of the candidates).
    pointwise : ndarray, shape (n,)
        Its terms, one per observed cell (time-major, as :func:`gpnoise.compare`'s plug-in scores), so the
        stacked fit can be ranked beside others by :func:`gpnoise.comparison.table_from_pointwise`.
    chain_elpd : ndarray, shape (chains,)
        Each chain's own PSIS-LOO score.
    chain_r_hat : ndarray, shape (chains,)
        Each chain's worst r_hat over the parameters with its two halves as two chains
        (:func:`within_chain_r_hat`): whether it converged within its own mode.
    chain_bad_k : ndarray, shape (chains,)
        Observations whose Pareto k in that chain's PSIS-LOO exceeds ArviZ's threshold (its l_ik unreliable).
    tree : xarray.DataTree
        One chain of draws taken from the chains in proportion to ``weights`` (each chain's share evenly
        spaced over its draws), every group with a chain dimension so sliced; its attribute
        ``gpnoise_stacked_chains`` gives the weights. For :func:`gpnoise.filter_draws` and summaries; not for
        ``arviz.loo``, whose importance weights cannot span draws from separated modes (use ``elpd``).
    """

    weights: np.ndarray
    elpd: float
    se: float
    pointwise: np.ndarray
    chain_elpd: np.ndarray
    chain_r_hat: np.ndarray
    chain_bad_k: np.ndarray
    tree: xr.DataTree

    def __post_init__(self) -> None:
        for name in ("weights", "pointwise", "chain_elpd", "chain_r_hat"):
            object.__setattr__(self, name, read_only(getattr(self, name)))
        object.__setattr__(self, "chain_bad_k", read_only(self.chain_bad_k, dtype=np.int64))


def stack_chains(tree: xr.DataTree) -> ChainStacking:
    """Weight a NUTS run's chains by stacking their leave-one-out predictive densities (module docstring).

    Parameters
    ----------
    tree : DataTree from :func:`gpnoise.fit_posterior` (groups posterior and log_likelihood), two or more
        chains of at least 4 draws; typically a run whose chains settled in separate modes (r_hat far above 1)

    Returns
    -------
    ChainStacking

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Exponential
    >>> t = np.arange(200.0)
    >>> v = gpnoise.simulate.noise(Exponential(1.0, 5.0), t, rng=3)
    >>> tree = gpnoise.fit_laplace(v, t, "exponential", draws=500, chains=3, random_seed=0)
    >>> stacked = gpnoise.stack_chains(tree)  # chain weights that maximise the pooled PSIS-LOO elpd
    >>> stacked.weights.shape, bool(np.isclose(stacked.weights.sum(), 1.0))
    ((3,), True)
    """
    import arviz as az

    for group in ("posterior", "log_likelihood"):
        if group not in tree.children:
            raise InputError(f"stack_chains: the posterior has no {group} group (fit it with gpnoise.fit_posterior)")
    chains, draws = tree["posterior"].sizes["chain"], tree["posterior"].sizes["draw"]
    if chains < 2:
        raise InputError(f"stack_chains: expected two or more chains, got {chains}")
    pointwise, elpd, r_hat, bad_k = [], [], [], []
    for chain in range(chains):
        one = _select(tree, [chain])
        r_hat.append(within_chain_r_hat(one["posterior"].to_dataset()))
        with warnings.catch_warnings():  # one warning for all the chains below, with the counts
            warnings.filterwarnings("ignore", message="Estimated shape parameter of Pareto", category=UserWarning)
            loo = az.loo(one, pointwise=True)
        pointwise.append(np.asarray(loo.elpd_i).ravel())
        elpd.append(float(loo.elpd))
        bad_k.append(int(np.sum(np.asarray(loo.pareto_k) > loo.good_k)))
    if any(bad_k):
        warnings.warn(f"stack_chains: PSIS-LOO's Pareto k exceeds {loo.good_k:.2f} at {', '.join(map(str, bad_k))} "
                      "observations of the chains (in order): their scores, and the weights, are less reliable "
                      "there; longer chains help", LooReliabilityWarning, stacklevel=2)  # fmt: skip
    density = np.column_stack(pointwise)  # (n, chains)
    weights, stacked = best_mixture(density)
    chain_elpd = np.array([_score(density[:, k]) for k in range(chains)])
    se = float(np.sqrt(stacked.size * np.var(stacked)))
    return ChainStacking(weights, _score(stacked), se, stacked, chain_elpd, np.array(r_hat),
                         np.array(bad_k), _stacked_tree(tree, weights, draws))  # fmt: skip


def best_mixture(log_density: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The stacking weights (K,) and the mixture's pointwise log density (n,), never scoring below a lone column.

    The optimiser's answer is compared with the K one-hot weights (each candidate alone), whose pointwise
    densities are the columns themselves, and the best score is kept: so the stacked score is at least every
    candidate's own, exactly, and not only up to the optimiser's tolerance.
    """
    density = np.asarray(log_density, dtype=float)
    weights = stacking_weights(density)
    with np.errstate(divide="ignore"):  # a weight of 0 adds nothing
        mixture = scipy.special.logsumexp(density, axis=1, b=weights[None, :])
    best = int(np.argmax([_score(density[:, k]) for k in range(density.shape[1])]))
    if _score(density[:, best]) >= _score(mixture):
        weights, mixture = np.eye(density.shape[1])[best], np.ascontiguousarray(density[:, best])
    return weights, mixture


def _score(pointwise: np.ndarray) -> float:
    """The sum of pointwise log densities, always over a contiguous copy so equal terms sum to equal floats."""
    return float(np.ascontiguousarray(pointwise, dtype=float).sum())


def within_chain_r_hat(posterior: xr.Dataset) -> float:
    """The worst rank-normalised split r_hat over a one-chain posterior's parameters, its two halves taken as
    two chains: whether the chain agrees with itself (arviz gives NaN for a single chain)."""
    import arviz as az

    half = posterior.sizes["draw"] // 2
    if half < 2:
        raise InputError(f"stack_chains: a chain needs at least 4 draws, got {posterior.sizes['draw']}")
    parts = [posterior.isel(chain=0, draw=slice(start, start + half)).assign_coords(draw=np.arange(half))
             for start in (0, half)]  # fmt: skip
    halves = xr.concat(parts, dim="chain").assign_coords(chain=[0, 1])
    return float(max(float(value.max()) for value in az.rhat(halves).data_vars.values()))


def _select(tree: xr.DataTree, chains: list[int], draws: np.ndarray | None = None) -> xr.DataTree:
    """The groups with a chain dimension, restricted to ``chains`` (and ``draws`` of them), the others as they are."""

    def restrict(name: str, data: xr.Dataset) -> xr.Dataset:
        data = data.isel(chain=chains)
        return data if draws is None else data.isel(draw=draws)

    return map_chain_groups(tree, restrict)


def stacked_counts(weights: np.ndarray, total: int) -> np.ndarray:
    """Draws (K,) a chain gives to ``total`` draws in proportion to ``weights``, by largest remainder
    (the counts sum to ``total`` and each is within 1 of weights x total)."""
    exact = np.asarray(weights, dtype=float) * total
    counts = np.floor(exact).astype(np.int64)
    short = total - int(counts.sum())
    counts[np.argsort(-(exact - counts), kind="stable")[:short]] += 1
    return counts


def _stacked_tree(tree: xr.DataTree, weights: np.ndarray, draws: int) -> xr.DataTree:
    """One chain of ``draws`` draws: chain k's share evenly spaced over its draws, the chains in order."""
    parts = []
    for chain, count in enumerate(stacked_counts(weights, draws)):
        if count:
            picks = np.unique(np.linspace(0, draws - 1, count).round().astype(np.int64))
            parts.append(_select(tree, [chain], picks))

    def one_chain(name: str, data: xr.Dataset) -> xr.Dataset:
        # each part relabelled chain 0 first, or concat would align the chains' labels instead
        data = xr.concat([part[name].to_dataset().assign_coords(chain=[0]) for part in parts], dim="draw",
                         combine_attrs="override")  # fmt: skip
        return data.assign_coords(draw=np.arange(data.sizes["draw"]))

    return map_chain_groups(tree, one_chain, **{STACKED_ATTR: [float(w) for w in weights]})
