"""The families the demo's NUTS comparison leaves out, measured on the fr1_xyz error (786 x 3).

1. periodic+white, quasiperiodic+white and rationalquadratic+white (dense) by nutpie at the demo's 4 chains
   x (300 + 300), compile included: wall time, r_hat and bulk ESS (converged: every r_hat <= 1.01 and bulk
   ESS >= 400), and each chain's period. The periodic run, whose chains do not mix, is then stacked
   (:func:`gpnoise.stack_chains`): each chain's weight, period, gamma, own r_hat and PSIS-LOO score, and the
   stacked score, beside exponential+white's NUTS score on the same data (sampled here too) and beside
   arviz's PSIS-LOO over the stacked draws (which importance weights across separated modes make unreliable).
2. One log-likelihood value + gradient at each family's ML-II point, as NUTS evaluates it (the coregionalised
   models by their joint filter alone), beside exponential+white (the cheapest sampled family), the ICM (the
   coregionalised model the demo samples) and the dense rational quadratic (it has no O(T) fitting form).

Run: ``uv run --extra test python benchmarks/nuts_left_out_fr1.py [--costs] [--families a,b]`` (about 25
minutes on 2 cores; ``--costs``: the second table alone, about a minute; ``--families``: sample only these).
"""

from __future__ import annotations

import logging
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from nuts_rbf_fr1 import CHAINS, _gradient_seconds, _run

import gpnoise
from gpnoise.data import fr1_xyz_error
from gpnoise.fit.convergence import converged
from gpnoise.fit.optimise import one_blas_thread

SAMPLED = ("periodic+white", "quasiperiodic+white", "rationalquadratic+white")
COSTED = ("exponential+white", "icm:exponential+white", "periodic+white", "quasiperiodic+white",
          "rationalquadratic+white", "lmc:exponential+exponential+white", "lmc:exponential+sho+white")  # fmt: skip


def _coregional_gradient_seconds(series, name: str, point: dict[str, float], repeats: int = 5) -> float:
    """Median wall time of the joint filter's value + gradient (what NUTS calls for a coregionalised model)."""
    from gpnoise.fit.likelihood import coregional_inputs, icm_loglik, scaling_for

    fam = gpnoise.fit.family(name, dims=series.error.shape[1])
    scaling = scaling_for(fam, series.t, series.error)
    params = np.array([point[key] for key in fam.param_names]) / scaling.factors(fam)
    gaps, gap, z = coregional_inputs(scaling.times, scaling.values)
    icm_loglik(fam.codes, fam.nugget, params, fam.axes, gaps, gap, z, True)  # compile
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        icm_loglik(fam.codes, fam.nugget, params, fam.axes, gaps, gap, z, True)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def _stacked_table(series, unmixed: dict) -> None:
    """The unmixed periodic runs' chains stacked, beside exponential+white's NUTS score on the same data."""
    import arviz as az

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = gpnoise.fit_posterior(series.error, series.t, "exponential+white", draws=300, tune=300,
                                          chains=CHAINS, random_seed=1, sampler="nutpie", retries=2)  # fmt: skip
        reference_elpd = float(az.loo(reference).elpd)
    print(f"\nChains stacked (gpnoise.stack_chains); exponential+white's NUTS PSIS-LOO score: {reference_elpd:.1f}")
    print("| family | chain | weight | period (s) | gamma | own r_hat | PSIS-LOO score | Pareto k high |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, tree in unmixed.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            start = time.perf_counter()
            stacking = gpnoise.stack_chains(tree)
            seconds = time.perf_counter() - start
        post = tree["posterior"]
        for chain in range(post.sizes["chain"]):
            print(f"| {name} | {chain} | {stacking.weights[chain]:.3f} | {float(post['period'][chain].median()):.3g} | "
                  f"{float(post['gamma'][chain].median()):.3g} | {stacking.chain_r_hat[chain]:.4f} | "
                  f"{stacking.chain_elpd[chain]:.1f} | {int(stacking.chain_bad_k[chain])} |")  # fmt: skip
        print(f"| {name} | stacked | 1 | | | | {stacking.elpd:.1f} +- {stacking.se:.1f} | ({seconds:.1f} s) |",
              flush=True)  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            naive = az.loo(stacking.tree, pointwise=True)  # what the stacked score replaces
        high = int(np.sum(np.asarray(naive.pareto_k) > naive.good_k))
        print(f"| {name} | PSIS-LOO of the stacked draws (unreliable) | | | | | {float(naive.elpd):.1f} | {high} |")


def main() -> None:
    import pymc  # noqa: F401 (its logger exists once imported)

    logging.getLogger("pymc").setLevel(logging.WARNING)
    series = fr1_xyz_error()
    arguments = sys.argv[1:]
    chosen = arguments[arguments.index("--families") + 1].split(",") if "--families" in arguments else SAMPLED
    sampled = () if "--costs" in arguments else tuple(chosen)
    if sampled:
        print(f"fr1_xyz ({series.error.shape[0]} x {series.error.shape[1]}), {CHAINS} chains, {os.cpu_count()} cores, "
              "compile included; converged: every r_hat <= 1.01 and bulk ESS >= 400")  # fmt: skip
        print("| family | sampler | tune + draws | wall (s) | verdict | divergences | posterior |")
        print("|---|---|---|---:|---|---:|---|")
    periods, unmixed = [], {}
    for name in sampled:
        tree, _, _ = _run(series, name, "nutpie", 300, 300)
        if "period" not in tree["posterior"]:
            continue
        period = tree["posterior"]["period"]
        means, spreads = period.mean("draw").values, period.std("draw").values
        periods.append(f"{name}: " + ", ".join(f"{m:.3g} +- {s:.2g}" for m, s in zip(means, spreads, strict=True)))
        # stacking is for chains in separate modes (the periodic's comb of periods); the quasi-periodic's
        # chains overlap (its period is unidentified) and mix slowly, which stacking does not mend
        if name == "periodic+white" and not converged(tree):
            unmixed[name] = tree
    if periods:  # one mode per chain is a multimodal posterior the chains did not cross
        print("\nEach chain's period (s), mean +- sd over its draws:\n" + "\n".join(periods))
    if unmixed:
        _stacked_table(series, unmixed)
    print("\n| family | value + gradient at the ML-II point (ms) | against exponential+white |")
    print("|---|---:|---:|")
    base = None
    for name in COSTED:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = gpnoise.fit_ml2(series.error, series.t, name)
        fam = gpnoise.fit.family(name, dims=3)
        timer = _coregional_gradient_seconds if fam.coregional else _gradient_seconds
        seconds = timer(series, name, dict(fit.params))
        base = base or seconds
        print(f"| {name}{'' if fam.is_state_space else ' (dense)'} | {1e3 * seconds:.1f} | {seconds / base:.0f}x |",
              flush=True)  # fmt: skip
        if not fam.is_state_space:  # NUTS runs its chains with one BLAS thread each (sample_nuts)
            rounds = [[], []]
            for _ in range(5):  # interleaved: the host's speed drifts
                rounds[0].append(_gradient_seconds(series, name, dict(fit.params), repeats=3))
                with one_blas_thread():
                    rounds[1].append(_gradient_seconds(series, name, dict(fit.params), repeats=3))
            default, single = (float(np.median(times)) for times in rounds)
            print(f"| {name} (dense), one BLAS thread against the default ({os.cpu_count()} cores), interleaved "
                  f"| {1e3 * single:.1f} against {1e3 * default:.1f} | {default / single:.2f}x faster |",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
