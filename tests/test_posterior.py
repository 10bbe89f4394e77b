"""PyMC posteriors: the compiled Op against its Python implementation, and a real sampling run."""

from __future__ import annotations

import warnings

import arviz as az
import numpy as np
import pymc as pm  # a hard dependency: a broken install fails here, it does not skip
import pytensor
import pytensor.tensor as pt
import pytest
import threadpoolctl
import xarray as xr

import gpnoise
from gpnoise import InputError
from gpnoise.errors import ConvergenceWarning, SamplerFallbackWarning
from gpnoise.fit import family, family_log_likelihood
from gpnoise.fit.posterior import FamilyLogLikelihood, build_model, fit_posterior, sample_nuts
from gpnoise.kernels import Matern32, White

TRUTH = {"variance": 1.0, "lengthscale": 2.0, "white_variance": 0.05}


@pytest.fixture(scope="module")
def series():
    times = np.cumsum(np.random.default_rng(0).uniform(0.3, 0.7, 250))
    values = gpnoise.simulate.noise(Matern32(1.0, 2.0) + White(0.05), times, 2, rng=1)
    values[7, 0] = np.nan
    return times, values


@pytest.mark.parametrize("name", ["white", "exponential", "matern32+white", "matern52+white", "rbf+white"])
def test_compiled_op_matches_python_perform_and_gradient(series, name):
    times, values = series
    fam = family(name)
    op = FamilyLogLikelihood(fam, times, values)
    params = pt.dvector("params")
    total, _ = op(params)
    outputs = [total, pytensor.grad(total, params)]
    compiled = pytensor.function([params], outputs, mode="NUMBA")
    python = pytensor.function([params], outputs, mode=pytensor.compile.mode.Mode(linker="py", optimizer="fast_run"))
    rng = np.random.default_rng(3)
    for _ in range(3):
        point = np.exp(rng.normal(size=len(fam.param_names)) * 0.5) * np.array(
            [1.0, 2.0, 0.05, 1.0][: len(fam.param_names)]
        )
        reference_total, reference_grad, _ = family_log_likelihood(fam, point, times, values)
        for function in (compiled, python):
            got_total, got_grad = function(point)
            assert float(got_total) == pytest.approx(reference_total, rel=1e-10)
            np.testing.assert_allclose(got_grad, reference_grad, rtol=1e-9, atol=1e-10)


@pytest.mark.short_chains
@pytest.mark.slow
def test_posterior_run_has_arviz_groups_and_recovers_truth(series):
    times, values = series
    tree = fit_posterior(values, times, "matern32+white", draws=300, tune=300, chains=2, random_seed=4)
    posterior = tree["posterior"]
    for name, value in TRUTH.items():
        draws = posterior[name].values
        assert draws.shape == (2, 300)
        low, high = np.quantile(draws, [0.005, 0.995])
        assert low < value < high, name
    summary = az.summary(tree, var_names=list(TRUTH), round_to="none")
    assert (summary["r_hat"] < 1.05).all()
    log_lik = tree["log_likelihood"]["v"]
    # One missing cell: observed cells along "obs", with their time and axis as coordinates.
    assert log_lik.dims == ("chain", "draw", "obs")
    assert log_lik.shape == (2, 300, values.size - 1)
    assert not np.any((log_lik["time"].values == times[7]) & (log_lik["axis"].values == 0))
    # Pointwise terms sum to the joint log-likelihood of that draw.
    draw = {name: float(posterior[name].values[1, 17]) for name in ("variance", "lengthscale", "white_variance")}
    joint = family_log_likelihood("matern32+white", np.array(list(draw.values())), times, values, False)[0]
    assert float(log_lik.values[1, 17].sum()) == pytest.approx(joint, rel=1e-10)
    np.testing.assert_array_equal(tree["observed_data"]["v"].values, values[~np.isnan(values)])
    loo = az.loo(tree)
    assert np.isfinite(loo.elpd)
    # Posterior predictive ACF check straight from the tree (missing cell mirrored).
    from gpnoise.fit.checks import acf_check

    check = acf_check(tree, values, times, max_lag=10, num_draws=200, rng=0)
    assert check.simulated.shape == (200, 11, 2)
    # The model is the truth, so p is about uniform per axis: p > 0.05 on both axes failed about one run
    # in ten (p = 1/30 with 30 draws in one CI run); at least 2 of 200 draws as extreme fails about 1 in 100.
    assert np.all(check.p_value > 0.005)


def test_priors_can_be_overridden(series):
    times, values = series
    model = build_model(values, times, "matern32", priors={"lengthscale": lambda name: pm.Gamma(name, 2.0, 1.0)})
    assert {rv.name for rv in model.free_RVs} == {"variance", "lengthscale"}
    assert model["lengthscale"].owner.op.name == "gamma"
    with pytest.raises(InputError, match="priors: matern32 has no parameter 'alpha'"):
        build_model(values, times, "matern32", priors={"alpha": lambda name: pm.Gamma(name, 2.0, 1.0)})


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"draws": 0}, "draws: expected a positive integer"),
        ({"sampler": "emcee"}, "sampler: expected"),
        ({"sampler": "nutpie", "adaptation": "dense"}, "adaptation: expected 'low_rank' or 'diag', got 'dense'"),
    ],
)
def test_fit_posterior_rejects_bad_settings(series, kwargs, message):
    times, values = series
    with pytest.raises(InputError, match=message):
        fit_posterior(values, times, "matern32", **kwargs)


@pytest.mark.slow
def test_nutpie_on_fr1_gives_pymcs_posterior_whichever_adaptation_ran():
    # On the real fr1_xyz error (matern32, 4 chains on 2 cores) nuts-rs's low-rank adaptation has aborted runs
    # with a Rust panic. Whether it does on this machine or not, the fit comes back (a warning, never a
    # PanicException) with the posterior PyMC's sampler finds (benchmarks/fit_speed.py: variance 5.0e-5,
    # lengthscale 0.0774), and says which adaptation it used. That the fallback itself runs, warns and is
    # reported is tested on a forced panic (test_sample_nuts_falls_back_only_for_a_nuts_rs_panic).
    from gpnoise.data import fr1_xyz_error

    series = fr1_xyz_error()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tree = fit_posterior(series.error, series.t, "matern32", draws=1000, tune=1000, chains=4, cores=2,
                             random_seed=1, sampler="nutpie")  # fmt: skip
    fallbacks = [w for w in caught if issubclass(w.category, SamplerFallbackWarning)]
    assert len(fallbacks) <= 1  # one fallback at most, and the tree says so exactly when it happened
    assert tree.attrs.get("gpnoise_nuts_adaptation", "low_rank").startswith("diag") == bool(fallbacks)
    posterior = tree["posterior"]
    assert posterior.sizes["chain"] == 4 and np.all(np.isfinite(posterior["variance"].values))
    assert float(posterior["variance"].mean()) == pytest.approx(5.0e-5, rel=0.05)
    assert float(posterior["lengthscale"].mean()) == pytest.approx(0.0774, rel=0.05)
    assert float(az.rhat(tree["posterior"].to_dataset())["lengthscale"]) < 1.01


def test_sample_nuts_falls_back_only_for_a_nuts_rs_panic(series, monkeypatch):
    class PanicException(BaseException):  # the name pyo3 gives a Rust panic
        pass

    calls = []

    def fake_sample(**kwargs):
        calls.append(kwargs["nuts"]["adaptation"])
        if kwargs["nuts"]["adaptation"] == "low_rank":
            raise PanicException("Poisoned sampler state mutex\nbacktrace")
        return az.from_dict({"posterior": {"variance": np.ones((1, 2))}})

    monkeypatch.setattr(pm, "sample", fake_sample)
    times, values = series
    model = build_model(values, times, "matern32")
    options = {"nuts_sampler": "nutpie", "nuts": {"adaptation": "low_rank", "target_accept": 0.9}}
    with pytest.warns(SamplerFallbackWarning, match="low_rank mass-matrix adaptation aborted .Poisoned sampler"):
        tree = sample_nuts(model, 2, 1, 1, **options)
    assert calls == ["low_rank", "diag"] and tree.attrs["gpnoise_nuts_adaptation"].startswith("diag")

    def silent_panic(**kwargs):  # a panic without a message still gets a readable warning
        if kwargs["nuts"]["adaptation"] == "low_rank":
            raise PanicException()
        return az.from_dict({"posterior": {"variance": np.ones((1, 2))}})

    monkeypatch.setattr(pm, "sample", silent_panic)
    with pytest.warns(SamplerFallbackWarning, match=r"aborted \(PanicException\)"):
        sample_nuts(model, 2, 1, 1, **options)

    def interrupted(**kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pm, "sample", interrupted)
    with pytest.raises(KeyboardInterrupt):
        sample_nuts(model, 2, 1, 1, **options)


def test_parallel_chains_sample_with_one_blas_thread(series, monkeypatch):
    """Chains in parallel each get one BLAS thread (a dense likelihood's Cholesky per chain would otherwise
    oversubscribe the cores); one chain keeps the default, and the default is back afterwards."""
    controller = threadpoolctl.ThreadpoolController()
    seen = []

    def blas_threads() -> int:
        return max(info["num_threads"] for info in threadpoolctl.threadpool_info() if info["user_api"] == "blas")

    def fake_sample(**kwargs):
        seen.append((kwargs["cores"], blas_threads()))
        return az.from_dict({"posterior": {"variance": np.ones((1, 2))}})

    times, values = series
    model = build_model(values, times, "matern32")
    with controller.limit(limits=2, user_api="blas"):  # as on a 2-core machine, whatever this one has
        monkeypatch.setattr(pm, "sample", fake_sample)
        sample_nuts(model, 2, 1, 2, cores=2)
        sample_nuts(model, 2, 1, 1, cores=1)
        after = blas_threads()
    assert seen == [(2, 1), (1, 2)] and after == 2


def _synthetic_run(chains: int, draws: int, rho: float, seed: int, values=None):
    """A DataTree shaped like fit_posterior's, whose chains are AR(1) with coefficient rho (about
    chains x draws (1 - rho) / (1 + rho) effective draws) around one mean: a run that has sampled."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(chains, draws))
    x = np.empty_like(noise)
    x[:, 0] = noise[:, 0]
    for k in range(1, draws):
        x[:, k] = rho * x[:, k - 1] + np.sqrt(1.0 - rho**2) * noise[:, k]
    values = np.arange(6.0).reshape(3, 2) if values is None else values
    coords = {"chain": np.arange(chains), "draw": np.arange(draws)}
    tree = xr.DataTree.from_dict({
        "posterior": xr.Dataset({"variance": (("chain", "draw"), np.exp(x))}, coords=coords),
        "sample_stats": xr.Dataset({"diverging": (("chain", "draw"), np.zeros((chains, draws), bool))}, coords=coords),
        "log_likelihood": xr.Dataset({"v": (("chain", "draw", "time", "axis"), rng.normal(size=(chains, draws, 3, 2)))},
                                     coords=coords),
        "observed_data": xr.Dataset({"v": (("time", "axis"), values)}),
    })  # fmt: skip
    tree.attrs["gpnoise_family"] = "exponential"
    return tree


def test_pooled_chains_keep_every_draw_and_add_their_effective_draws():
    first, second = _synthetic_run(4, 2000, 0.8, 1), _synthetic_run(6, 2000, 0.8, 2)
    pooled = gpnoise.pool_chains([first, second])
    assert pooled["posterior"].sizes == {"chain": 10, "draw": 2000}
    np.testing.assert_array_equal(pooled["posterior"]["chain"].values, np.arange(10))
    for group in ("posterior", "sample_stats", "log_likelihood"):
        name = next(iter(first[group].data_vars))
        np.testing.assert_array_equal(pooled[group][name].values[:4], first[group][name].values)
        np.testing.assert_array_equal(pooled[group][name].values[4:], second[group][name].values)
    np.testing.assert_array_equal(pooled["observed_data"]["v"].values, first["observed_data"]["v"].values)
    assert pooled.attrs["gpnoise_pooled_runs"] == 2 and pooled.attrs["gpnoise_family"] == "exponential"

    def ess(tree):
        return float(az.ess(tree["posterior"].to_dataset())["variance"])

    # AR(1) at 0.8: 1/9 of the draws are effective, so about 889 and 1333, and 2222 pooled.
    assert ess(first) == pytest.approx(4 * 2000 / 9, rel=0.2) and ess(second) == pytest.approx(6 * 2000 / 9, rel=0.2)
    assert ess(pooled) == pytest.approx(ess(first) + ess(second), rel=0.15)
    assert np.isfinite(az.loo(pooled).elpd)


def test_pool_chains_refuses_runs_that_are_not_of_one_model_and_data():
    first = _synthetic_run(4, 50, 0.5, 1)
    with pytest.raises(InputError, match="pool_chains: expected at least one posterior"):
        gpnoise.pool_chains([])
    with pytest.raises(InputError, match="posterior 1 has 40 draws a chain, the first 50"):
        gpnoise.pool_chains([first, _synthetic_run(4, 40, 0.5, 2)])
    other = _synthetic_run(4, 50, 0.5, 2)
    other.attrs["gpnoise_family"] = "matern32"
    with pytest.raises(InputError, match="posterior 1 is of 'matern32', the first of 'exponential'"):
        gpnoise.pool_chains([first, other])
    with pytest.raises(InputError, match="posterior 1 was fitted to other data than the first"):
        gpnoise.pool_chains([first, _synthetic_run(4, 50, 0.5, 2, values=np.ones((3, 2)))])


def test_a_retry_lengthens_short_chains_and_pools_more_chains_of_a_long_enough_length():
    from gpnoise.fit.convergence import MIN_ESS, convergence, next_run

    slow = _synthetic_run(4, 300, 0.9, 3)  # about 300 / 19 = 16 effective draws a chain
    per_chain = convergence(slow)[1] / 4
    assert per_chain < MIN_ESS / 4
    # Sized to 1.5 x 100 effective draws a chain, in hundreds, at most max_draws; at max_draws it gives up.
    assert next_run(slow, 4, 10**6) == 100 * np.ceil(300 * 1.5 * MIN_ESS / 4 / per_chain / 100)
    assert next_run(slow, 4, 2000) == 2000 and next_run(slow, 4, 300) is None
    assert next_run(_synthetic_run(4, 300, 0.0, 3), 4, 2000) == 300  # ESS enough a chain (an r_hat failure): pool
    # Two chains a run: r_hat's 150 effective draws a chain are there, the ESS's 300 a chain are not: pool more.
    pair = _synthetic_run(2, 2000, 0.8, 3)  # about 222 a chain
    assert 150 <= convergence(pair)[1] / 2 < 300 and next_run(pair, 2, 10**6) == 2000
    # Too short for r_hat with two chains a run: sized to 1.5 x 200 a chain.
    short = _synthetic_run(2, 300, 0.9, 3)
    assert next_run(short, 2, 10**6) == 100 * np.ceil(300 * 1.5 * MIN_ESS / 2 / (convergence(short)[1] / 2) / 100)


@pytest.mark.slow
def test_fit_posterior_retries_longer_until_converged_or_at_its_limits(series):
    from gpnoise.fit.convergence import converged, convergence

    times, values = series
    said = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # 100 draws a chain (about 86 effective here): longer runs until it converges.
        tree = fit_posterior(values, times, "exponential", draws=100, tune=100, random_seed=5, sampler="nutpie",
                             retries=2, report=said.append)  # fmt: skip
    assert converged(tree) and tree["posterior"].sizes["chain"] == 4 and tree["posterior"].sizes["draw"] > 100
    assert not [w for w in caught if issubclass(w.category, ConvergenceWarning)]  # converged: no warning
    assert 1 <= len(said) <= 2 and all(text.startswith("NUTS exponential has not converged (r_hat ")
                                       and ": again at 100 + " in text for text in said)  # fmt: skip
    assert tree["log_likelihood"]["v"].sizes["draw"] == tree["posterior"].sizes["draw"]
    # 20 draws a chain at most 60: one longer run, still far too short a chain, and then it gives up, saying so.
    said.clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tree = fit_posterior(values, times, "exponential", draws=20, tune=20, random_seed=5, sampler="nutpie",
                             retries=2, max_draws=60, report=said.append)  # fmt: skip
    assert not converged(tree) and convergence(tree)[1] / 4 < 150
    assert len(said) == 1 and said[0].endswith(": again at 20 + 60 draws")
    assert tree["posterior"].sizes["chain"] == 4 and tree["posterior"].sizes["draw"] == 60
    (warned,) = [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)]
    assert warned.startswith("NUTS exponential has not converged over 4 x 60 draws: r_hat ") and "\n" not in warned
    assert warned.endswith("sample longer (draws, or retries) before trusting its summaries or its PSIS-LOO")


def test_unconverged_names_the_worst_parameters_and_separate_modes():
    from gpnoise.fit.convergence import MIN_ESS, SEPARATE_R_HAT, convergence, unconverged

    assert unconverged(_synthetic_run(4, 1000, 0.0, 1), "exponential") is None  # independent draws: converged
    slow = _synthetic_run(4, 300, 0.9, 3)
    r_hat, ess = convergence(slow)
    assert ess < MIN_ESS
    assert unconverged(slow, "exponential") == (
        f"NUTS exponential has not converged over 4 x 300 draws: r_hat {r_hat:.3f} (variance), bulk ESS {ess:.0f} "
        "(variance); converged means r_hat < 1.01 and bulk ESS >= 400; sample longer (draws, or retries) before "
        "trusting its summaries or its PSIS-LOO")  # fmt: skip
    # Chains that each mix around means 3 apart: separate modes, for stack_chains (not longer runs).
    apart = _synthetic_run(4, 300, 0.0, 4)
    shift = xr.DataArray(np.exp(3.0 * np.arange(4.0)), dims="chain")
    apart["posterior"]["variance"] = apart["posterior"]["variance"] * shift
    why = unconverged(apart, "periodic+white")
    assert convergence(apart)[0] >= SEPARATE_R_HAT
    assert why.endswith("but not with the others: they sit in separate modes, which longer runs do not mix; weight "
                        "them with gpnoise.stack_chains")  # fmt: skip
    # A chain that drifts does not agree with itself: sample longer, not stacking.
    drifting = _synthetic_run(4, 300, 0.0, 5)
    trend = xr.DataArray(np.exp(np.linspace(0.0, 6.0, 300)), dims="draw")
    drifting["posterior"]["variance"] = drifting["posterior"]["variance"] * trend
    # One chain has no r_hat, so it has not converged, whatever its ESS.
    one = unconverged(_synthetic_run(1, 4000, 0.0, 6), "exponential")
    assert one.startswith("NUTS exponential has not converged over 1 x 4000 draws: no r_hat (one chain), bulk ESS ")
    assert unconverged(drifting, "exponential").endswith("sample longer (draws, or retries) before trusting its "
                                                         "summaries or its PSIS-LOO")  # fmt: skip


@pytest.mark.short_chains
@pytest.mark.slow
def test_fit_posterior_pools_more_chains_when_only_r_hat_failed(series, monkeypatch):
    import gpnoise.fit.posterior as posterior_module

    times, values = series
    # As if r_hat failed with long enough chains: one retry of as many chains, pooled with the first.
    monkeypatch.setattr(posterior_module, "converged", lambda tree: False)
    monkeypatch.setattr(posterior_module, "next_run", lambda tree, chains, max_draws: tree["posterior"].sizes["draw"])
    said = []
    tree = fit_posterior(values, times, "exponential", draws=50, tune=50, chains=2, random_seed=5, sampler="nutpie",
                         retries=1, report=said.append)  # fmt: skip
    alone = fit_posterior(values, times, "exponential", draws=50, tune=50, chains=2, random_seed=5,
                          sampler="nutpie")  # fmt: skip
    assert len(said) == 1 and said[0].endswith(": 2 more chains")
    assert tree["posterior"].sizes == {"chain": 4, "draw": 50} and tree.attrs["gpnoise_pooled_runs"] == 2
    np.testing.assert_array_equal(tree["posterior"]["lengthscale"].values[:2], alone["posterior"]["lengthscale"].values)
    for group in ("sample_stats", "log_likelihood"):
        assert tree[group].sizes["chain"] == 4


@pytest.mark.parametrize(("kwargs", "message"), [({"retries": -1}, "retries: expected an integer >= 0, got -1"),
                                                 ({"max_draws": 0}, "max_draws: expected an integer >= 1, got 0"),
                                                 ({"retries": True}, "retries: expected an integer >= 0")])  # fmt: skip
def test_fit_posterior_rejects_bad_retry_settings(series, kwargs, message):
    times, values = series
    with pytest.raises(InputError, match=message):
        fit_posterior(values, times, "exponential", **kwargs)


@pytest.mark.slow
def test_a_compiled_nutpie_model_samples_the_chains_pymc_sample_does(series):
    """sample_nuts on a model compiled once gives the chains pymc.sample(nuts_sampler="nutpie") gives."""
    from gpnoise.fit.posterior import compile_nutpie

    times, values = series
    model = build_model(values, times, "exponential")
    options = {"nuts_sampler": "nutpie", "nuts": {"adaptation": "low_rank", "target_accept": 0.9}}
    through_pymc = sample_nuts(model, 30, 30, 2, random_seed=4, **options)
    compiled = compile_nutpie(model)
    direct = [sample_nuts(model, 30, 30, 2, random_seed=seed, compiled=compiled, **options) for seed in (4, 5)]
    for name in ("variance", "lengthscale"):
        np.testing.assert_array_equal(direct[0]["posterior"][name].values, through_pymc["posterior"][name].values)
        assert not np.array_equal(direct[1]["posterior"][name].values, direct[0]["posterior"][name].values)
    assert direct[0]["sample_stats"].to_dataset().equals(through_pymc["sample_stats"].to_dataset())
    assert direct[0]["posterior"].attrs["tuning_steps"] == 30
    with pytest.raises(InputError, match="compiled: a nutpie model is sampled with nuts_sampler 'nutpie', not None"):
        sample_nuts(model, 30, 30, 2, compiled=compiled)


@pytest.mark.short_chains
@pytest.mark.slow
def test_fit_posterior_compiles_once_and_scores_only_the_draws_it_keeps(series, monkeypatch):
    """A retry samples the one compiled model again, and the pointwise likelihood is computed once, for the
    posterior returned (not for the shorter run a longer one replaced): the same values as its reference."""
    import nutpie

    import gpnoise.fit.posterior as posterior_module

    compiles, scored = [], []
    compile_pymc_model, pointwise = nutpie.compile_pymc_model, posterior_module.pointwise_log_likelihood
    monkeypatch.setattr(nutpie, "compile_pymc_model", lambda *a, **k: compiles.append(1) or compile_pymc_model(*a, **k))
    monkeypatch.setattr(posterior_module, "pointwise_log_likelihood",
                        lambda fam, draws, *rest: scored.append(next(iter(draws.values())).shape)
                        or pointwise(fam, draws, *rest))  # fmt: skip
    times, values = series
    tree = fit_posterior(values, times, "exponential", draws=20, tune=20, random_seed=5, sampler="nutpie",
                         retries=1, max_draws=60)  # fmt: skip
    assert len(compiles) == 1 and scored == [(4, 60)] and tree["posterior"].sizes["draw"] == 60
    draws = {name: tree["posterior"][name].values for name in ("variance", "lengthscale")}
    expected = pointwise("exponential", draws, times, values)
    rows, cols = np.nonzero(~np.isnan(values))
    np.testing.assert_array_equal(tree["log_likelihood"]["v"].values, expected[..., rows, cols])


def test_a_compiled_model_falls_back_to_the_diagonal_adaptation_too(series, monkeypatch):
    import nutpie

    from gpnoise.fit.posterior import compile_nutpie

    class PanicException(BaseException):  # the name pyo3 gives a Rust panic
        pass

    times, values = series
    model = build_model(values, times, "exponential")
    compiled = compile_nutpie(model)
    sample, calls = nutpie.sample, []

    def panicking(*args, **kwargs):
        calls.append(kwargs["adaptation"])
        if kwargs["adaptation"] == "low_rank":
            raise PanicException("Poisoned sampler state mutex")
        return sample(*args, **kwargs)

    monkeypatch.setattr(nutpie, "sample", panicking)
    options = {"nuts_sampler": "nutpie", "nuts": {"adaptation": "low_rank", "target_accept": 0.9}}
    with pytest.warns(SamplerFallbackWarning, match="low_rank mass-matrix adaptation aborted .Poisoned sampler"):
        tree = sample_nuts(model, 10, 10, 1, random_seed=1, compiled=compiled, **options)
    assert calls == ["low_rank", "diag"] and tree.attrs["gpnoise_nuts_adaptation"].startswith("diag")
    assert tree["posterior"].sizes == {"chain": 1, "draw": 10}
