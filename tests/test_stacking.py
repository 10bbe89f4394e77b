"""Chain stacking (gpnoise.stack_chains): the weights against ArviZ's stacking and the optimality conditions,
the stacked draws and score, a real NUTS run through the filter, bad input."""

from __future__ import annotations

import warnings

import arviz as az
import numpy as np
import pytest
import xarray as xr

import gpnoise
from gpnoise import InputError
from gpnoise.errors import LooReliabilityWarning
from gpnoise.fit.stacking import best_mixture, stacked_counts, stacking_weights, within_chain_r_hat


def _multimodal_run(seed: int, chains: int = 4, draws: int = 200, cells: int = 60) -> xr.DataTree:
    """A DataTree shaped like fit_posterior's whose chains sit in modes of their own (means 0, 3, 6, ...),
    each predicting its own share of the observations better: a run that did not mix."""
    rng = np.random.default_rng(seed)
    centre = 3.0 * np.arange(chains)[:, None]
    level = centre + 0.1 * rng.normal(size=(chains, draws))
    good = rng.integers(0, chains, cells)  # the chain that predicts each cell best
    base = rng.normal(-1.0, 0.2, size=cells)
    loglik = base[None, None, :] + 0.05 * rng.normal(size=(chains, draws, cells))
    loglik -= 1.5 * (good[None, None, :] != np.arange(chains)[:, None, None]) * rng.uniform(0.5, 1.5, cells)
    coords = {"chain": np.arange(chains), "draw": np.arange(draws)}
    loglik = loglik.reshape(chains, draws, cells, 1)
    tree = xr.DataTree.from_dict({
        "posterior": xr.Dataset({"period": (("chain", "draw"), np.exp(level))}, coords=coords),
        "sample_stats": xr.Dataset({"diverging": (("chain", "draw"), np.zeros((chains, draws), bool))}, coords=coords),
        "log_likelihood": xr.Dataset({"v": (("chain", "draw", "time", "axis"), loglik)}, coords=coords),
        "observed_data": xr.Dataset({"v": (("time", "axis"), np.zeros((cells, 1)))}),
    })  # fmt: skip
    tree.attrs["gpnoise_family"] = "periodic+white"
    return tree


def _per_chain(tree: xr.DataTree, chain: int) -> xr.DataTree:
    groups = {name: group.to_dataset() for name, group in tree.children.items()}
    for name, data in groups.items():
        if "chain" in data.dims:
            groups[name] = data.isel(chain=[chain])
    return xr.DataTree.from_dict(groups)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weights_match_arviz_stacking_of_the_chains_as_models(seed):
    tree = _multimodal_run(seed)
    stacking = gpnoise.stack_chains(tree)
    table = az.compare({f"chain {k}": _per_chain(tree, k) for k in range(4)}, method="stacking", round_to="none")
    expected = np.array([table.loc[f"chain {k}", "weight"] for k in range(4)])
    np.testing.assert_allclose(stacking.weights, expected, atol=2e-3)
    assert stacking.weights.sum() == pytest.approx(1.0, abs=1e-12)
    # each chain's own PSIS-LOO score is arviz's
    for k in range(4):
        assert stacking.chain_elpd[k] == pytest.approx(table.loc[f"chain {k}", "elpd"], rel=1e-12)
    # the stacked score is its pointwise mixture, and no worse than the best chain's
    assert stacking.elpd == stacking.pointwise.sum() and stacking.elpd >= stacking.chain_elpd.max()
    assert stacking.se == pytest.approx(np.sqrt(60 * np.var(stacking.pointwise)))


@pytest.mark.parametrize("seed", range(5))
def test_the_weights_meet_the_simplex_optimality_conditions(seed):
    # sum_i log sum_k w_k p_ik is concave: at its maximum on the simplex d/dw_k = n where w_k > 0, <= n where 0
    rng = np.random.default_rng(seed)
    count, size = int(rng.integers(2, 6)), int(rng.integers(20, 200))
    density = rng.normal(0.0, 2.0, size=(size, count)) - 50.0 * rng.uniform(size=count)[None, :] * (seed % 2)
    weights = stacking_weights(density)
    scaled = np.exp(density - density.max(axis=1, keepdims=True))
    grad = (scaled / (scaled @ weights)[:, None]).sum(axis=0)
    active = weights > 1e-6
    np.testing.assert_allclose(grad[active], size, rtol=1e-4)
    assert np.all(grad[~active] <= size * (1 + 1e-4))
    # and no point of a fine grid of the simplex scores higher (two and three candidates)
    if count <= 3:
        grid = np.linspace(0.0, 1.0, 201)
        points = [np.array([a, 1 - a]) for a in grid] if count == 2 else [
            np.array([a, b, 1 - a - b]) for a in grid for b in grid if a + b <= 1]  # fmt: skip

        def score(w):
            return np.sum(np.log(scaled @ w + 1e-300))

        assert score(weights) >= max(score(w) for w in points) - 1e-9


def test_a_chain_that_predicts_every_point_best_takes_all_the_weight():
    density = np.column_stack([np.full(50, -1.0), np.full(50, -3.0), np.full(50, -2.0)])
    np.testing.assert_allclose(stacking_weights(density), [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(stacking_weights(density[:, :1]), [1.0])


@pytest.mark.parametrize("seed", range(20))
def test_the_stacked_score_is_never_below_a_lone_candidate_exactly(seed):
    # one candidate close to dominant, as a periodic run's best chain is: the optimiser stops a hair away from
    # its vertex, and the guarantee must hold exactly, not within the optimiser's tolerance
    rng = np.random.default_rng(seed)
    count, size = int(rng.integers(2, 5)), int(rng.integers(30, 300))
    density = rng.normal(-1.0, 0.3, size=(size, 1)) + rng.normal(0.0, 0.01, size=(size, count))
    density[:, 1:] -= rng.uniform(0.0, 0.5, count - 1)[None, :]
    weights, mixture = best_mixture(density)
    score = float(np.ascontiguousarray(mixture).sum())
    assert all(score >= float(np.ascontiguousarray(density[:, k]).sum()) for k in range(count))
    assert weights.sum() == pytest.approx(1.0, abs=1e-12) and np.all(weights >= 0.0)
    # the pointwise mixture is the one those weights give
    np.testing.assert_allclose(mixture, np.log(np.exp(density) @ weights), rtol=1e-12)


def test_stacked_counts_sum_to_the_total_and_follow_the_weights():
    for weights, total in (([0.7126, 0.1492, 0.0909, 0.0473], 300), ([0.5, 0.5], 7), ([1.0, 0.0, 0.0], 10)):
        counts = stacked_counts(np.array(weights), total)
        assert counts.sum() == total and np.all(np.abs(counts - np.array(weights) * total) < 1.0)


def test_the_stacked_tree_takes_each_chains_share_of_its_draws():
    tree = _multimodal_run(3)
    stacking = gpnoise.stack_chains(tree)
    stacked = stacking.tree
    assert stacked["posterior"].sizes == {"chain": 1, "draw": 200}
    assert stacked.attrs["gpnoise_stacked_chains"] == pytest.approx(list(stacking.weights))
    period = tree["posterior"]["period"].values
    picked = stacked["posterior"]["period"].values[0]
    counts = stacked_counts(stacking.weights, 200)
    for k in range(4):  # every stacked draw is one of chain k's, in the chain's share
        assert np.isin(picked, period[k]).sum() == counts[k]
    # the log-likelihood and sample stats are sliced with the draws
    loglik, drawn = tree["log_likelihood"]["v"].values, stacked["log_likelihood"]["v"].values[0]
    for draw in range(200):
        chain, index = np.argwhere(period == picked[draw])[0]
        np.testing.assert_array_equal(drawn[draw], loglik[chain, index])
    assert stacked["sample_stats"].sizes["draw"] == 200
    assert stacked["observed_data"].to_dataset().equals(tree["observed_data"].to_dataset())


def test_within_chain_r_hat_flags_a_chain_that_drifts():
    rng = np.random.default_rng(4)
    steady = xr.Dataset({"a": (("chain", "draw"), rng.normal(size=(1, 4000)))})  # r_hat noise ~ 1 / draws
    drifting = xr.Dataset({"a": (("chain", "draw"), rng.normal(size=(1, 400)) + np.linspace(0, 4, 400)[None, :])})
    assert within_chain_r_hat(steady) < 1.01 < 1.1 < within_chain_r_hat(drifting)


@pytest.mark.slow
@pytest.mark.short_chains
def test_a_real_run_stacks_and_its_draws_filter():
    times = np.cumsum(np.random.default_rng(5).uniform(0.3, 0.7, 120))
    values = gpnoise.simulate.noise(gpnoise.kernels.Exponential(1.0, 2.0), times, 1, rng=6)
    tree = gpnoise.fit_posterior(values, times, "exponential", draws=200, tune=200, chains=2, random_seed=7,
                                 sampler="nutpie")  # fmt: skip
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        stacking = gpnoise.stack_chains(tree)
    # any Pareto k above the threshold gives one warning that counts them, nothing from arviz
    assert stacking.chain_bad_k.dtype == np.int64
    assert [type(w.message) for w in caught] == ([LooReliabilityWarning] if stacking.chain_bad_k.any() else [])
    # one mode: both chains predict alike, so the stacked score is within a nat of each chain's
    assert np.all(np.abs(stacking.elpd - stacking.chain_elpd) < 1.0) and np.all(stacking.chain_r_hat < 1.2)
    result = gpnoise.filter_draws(gpnoise.random_walk(0.1), values, times, "exponential", stacking.tree)
    assert result.mean.shape == (200, 120, 1) and np.all(np.isfinite(result.mean))
    for name in ("variance", "lengthscale"):  # the filter ran each stacked draw
        np.testing.assert_array_equal(result.params[name], stacking.tree["posterior"][name].values.ravel())


def test_bad_input_is_refused_in_one_line():
    tree = _multimodal_run(0)
    one = _per_chain(tree, 0)
    cases = [
        (lambda: gpnoise.stack_chains(one), "expected two or more chains, got 1"),
        (lambda: gpnoise.stack_chains(xr.DataTree.from_dict({"posterior": tree["posterior"].to_dataset()})),
         "no log_likelihood group"),
        (lambda: stacking_weights(np.array([[0.0, np.nan]])), "must be finite"),
        (lambda: stacking_weights(np.zeros(3)), "expected shape (n, K)"),
        (lambda: within_chain_r_hat(tree["posterior"].to_dataset().isel(chain=[0], draw=slice(0, 3))),
         "at least 4 draws"),
    ]  # fmt: skip
    for make, message in cases:
        with pytest.raises(InputError) as error:
            make()
        assert message in str(error.value) and "\n" not in str(error.value)
