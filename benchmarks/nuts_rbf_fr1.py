"""rbf+white NUTS on the fr1_xyz error series (786 x 3) through the RBF's state-space approximation,
against the dense (exact) likelihood, 4 chains on the machine's cores, compilation included.

1. ``fit_posterior(..., "rbf+white", sampler="nutpie")`` (the demo's sampler) at 4 chains x (1000 + 1000)
   and at 4 chains x (300 + 300): wall time, divergences, r_hat and bulk ESS per parameter, and
   whether it converged (every r_hat <= 1.01 and every bulk ESS >= 400) within the issue's 2 minutes.
2. The dense path ``"dense:rbf+white"``: one log-likelihood value + gradient at the posterior mean for
   both, and the dense path's wall time estimated as the long run's wall times their ratio (as if
   the dense run took as many gradients); ``--dense`` runs it for real (the better part of an hour
   here), ``--pymc`` adds PyMC's NUTS on the approximation.

Run: ``uv run --extra test python benchmarks/nuts_rbf_fr1.py [--pymc] [--dense]``.
"""

from __future__ import annotations

import argparse
import logging
import os
import time
import warnings

import numpy as np

import gpnoise
from gpnoise.data import fr1_xyz_error

CHAINS = 4
TARGET_SECONDS = 120.0


def _summary(tree, family: str) -> str:
    import arviz as az

    names = list(gpnoise.fit.family(family).param_names)
    summary = az.summary(tree, var_names=names, round_to="none")
    return "; ".join(
        f"{name} mean {row['mean']:.4g} sd {row['sd']:.2g} r_hat {row['r_hat']:.3f} ess_bulk {row['ess_bulk']:.0f}"
        for name, row in summary.iterrows()
    )


def _run(series, family: str, sampler: str, tune: int, draws: int):
    import arviz as az

    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tree = gpnoise.fit_posterior(series.error, series.t, family, draws=draws, tune=tune, chains=CHAINS,
                                     random_seed=1, sampler=sampler)  # fmt: skip
    wall = time.perf_counter() - start
    stats = tree["sample_stats"]
    steps = int(stats["n_steps"].sum()) if "n_steps" in stats else None
    summary = az.summary(tree, var_names=list(gpnoise.fit.family(family).param_names), round_to="none")
    converged = bool((summary["r_hat"] <= 1.01).all() and (summary["ess_bulk"] >= 400).all())
    verdict = f"{'converged' if converged else 'not converged'}, {'within' if wall <= TARGET_SECONDS else 'over'} 2 min"
    print(f"| {family} | {sampler} | {tune} + {draws} | {wall:.1f} | {verdict} | {int(stats['diverging'].sum())} | "
          f"{_summary(tree, family)} |", flush=True)  # fmt: skip
    return tree, wall, steps


def _gradient_seconds(series, family: str, point: dict[str, float], repeats: int = 5) -> float:
    """Median wall time of one log-likelihood value + gradient of ``family`` at ``point``."""
    from gpnoise.fit.likelihood import family_log_likelihood

    fam = gpnoise.fit.family(family, dims=series.error.shape[1])
    params = np.array([point[name] for name in fam.param_names])
    family_log_likelihood(fam, params, series.t, series.error, with_grad=True)  # compile
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        family_log_likelihood(fam, params, series.t, series.error, with_grad=True)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pymc", action="store_true", help="also run PyMC's NUTS on the approximation")
    parser.add_argument("--dense", action="store_true", help="also run the dense path's full NUTS (about an hour)")
    args = parser.parse_args()
    import pymc  # noqa: F401 (its logger exists once imported)

    logging.getLogger("pymc").setLevel(logging.WARNING)
    series = fr1_xyz_error()
    print(f"rbf+white NUTS on fr1_xyz ({series.error.shape[0]} x {series.error.shape[1]}), {CHAINS} chains, "
          f"{os.cpu_count()} cores, compile included; converged: every r_hat <= 1.01 and bulk ESS >= 400")  # fmt: skip
    print("| family | sampler | tune + draws | wall (s) | verdict | divergences | posterior |")
    print("|---|---|---|---:|---|---:|---|")
    tree, wall, steps = _run(series, "rbf+white", "nutpie", 1000, 1000)
    _run(series, "rbf+white", "nutpie", 300, 300)
    if args.pymc:
        _run(series, "rbf+white", "pymc", 1000, 1000)
    point = {name: float(tree["posterior"][name].mean()) for name in tree["posterior"].data_vars}
    fast = _gradient_seconds(series, "rbf+white", point)
    dense = _gradient_seconds(series, "dense:rbf+white", point)
    print(f"one value + gradient at the posterior mean: O(T) form {1e3 * fast:.1f} ms, dense {1e3 * dense:.1f} ms "
          f"({dense / fast:.1f}x)")  # fmt: skip
    if steps is not None:
        cores = min(CHAINS, os.cpu_count() or 1)
        print(f"the 1000 + 1000 run: {steps:.0f} leapfrog steps after warmup over all chains "
              f"({steps * fast / cores:.0f} s of O(T) gradients on {cores} cores; warmup not recorded)")  # fmt: skip
    print(f"the dense path at the same gradient count: about {wall * dense / fast / 60:.0f} min wall "
          f"(the O(T) run's {wall:.0f} s times the per-gradient ratio; --dense measures it)")  # fmt: skip
    if args.dense:
        _run(series, "dense:rbf+white", "nutpie", 1000, 1000)


if __name__ == "__main__":
    main()
