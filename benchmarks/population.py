"""The hierarchical noise model on simulated runs from a known population (not a speed race).

12 runs x T = 200 of exponential noise whose log variance and log lengthscale are drawn from
N(0, 0.5^2) and N(log 2, 0.3^2). Fits partial, no and complete pooling by NUTS (2 chains x
500 + 500) and prints the wall time of each, the population posterior against the truth
(90% intervals), and arviz.compare by PSIS-LOO over the same one-step predictive terms.

    uv run --extra test python benchmarks/population.py
"""

from __future__ import annotations

import logging
import math
import time

import arviz as az
import numpy as np

from gpnoise.population import fit_population, simulate_runs

TRUE_MU = {"variance": 0.0, "lengthscale": math.log(2.0)}
TRUE_SIGMA = {"variance": 0.5, "lengthscale": 0.3}


def runs(count: int = 12, length: int = 200, seed: int = 7):
    return simulate_runs("exponential", TRUE_MU, TRUE_SIGMA, count, np.arange(length) * 0.5, rng=seed)


def main() -> None:
    logging.getLogger("pymc").setLevel(logging.WARNING)
    items = runs()
    fits = {}
    for pooling in ("partial", "none", "complete"):
        start = time.perf_counter()
        fits[pooling] = fit_population(items, "exponential", pooling=pooling, draws=500, tune=500, chains=2,
                                       random_seed=11)  # fmt: skip
        divergences = int(fits[pooling]["sample_stats"]["diverging"].sum())
        print(f"{pooling:9s} pooling: {time.perf_counter() - start:5.1f} s wall (2 chains x (500 + 500)), "
              f"{divergences} divergences")  # fmt: skip
    population = fits["partial"]["population"]
    print("population posterior (partial pooling): mean [90% interval] against the truth")
    for key in TRUE_MU:
        for prefix, truth in (("mu", TRUE_MU[key]), ("sigma", TRUE_SIGMA[key])):
            draws = population[f"{prefix}_{key}"].values.ravel()
            low, high = np.quantile(draws, [0.05, 0.95])
            print(f"  {prefix + "_" + key:18s} {draws.mean():6.3f} [{low:6.3f}, {high:6.3f}]  truth {truth:6.3f}  "
                  f"{'inside' if low <= truth <= high else 'OUTSIDE'}")  # fmt: skip
    table = az.compare(fits, round_to="none")
    print("arviz.compare (PSIS-LOO of the one-step predictive terms, 2400 observations):")
    for name, row in table.iterrows():
        print(f"  {name:9s} elpd {row['elpd']:9.1f}  se {row['se']:5.1f}  elpd_diff {row['elpd_diff']:7.1f}  "
              f"dse {row['dse']:5.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
