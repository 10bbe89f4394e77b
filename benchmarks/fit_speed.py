"""Fitting speed: ML-II against scikit-learn, and NUTS posteriors against a dense pm.gp.Marginal.

1. ML-II, Matern-3/2 + white, T = 2000: gpnoise.fit_ml2 (median of 5 fits after a warm-up) vs one
   sklearn GaussianProcessRegressor fit (same optimum within 2%?, time ratio), and T = 50,000 with
   gpnoise alone (one fit).
2. NUTS on the fr1_xyz RGBDSLAM error series (3 axes, ~790 steps), Matern-3/2 (and with a
   white nugget), 4 chains x (1000 + 1000) on this machine's cores with PyMC's sampler (and
   nutpie, when installed): wall time including PyTensor's compilation (gpnoise's own numba
   code cached, as after a first use), r_hat, ess_bulk, divergences.
3. The same Matern-3/2 model at T = 300 with a dense pm.gp.Marginal beside gpnoise's.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_seconds

import gpnoise
from gpnoise.data import fr1_xyz_error
from gpnoise.kernels import Matern32, White


def ml2_against_sklearn() -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process import kernels as k

    times = 0.1 * np.arange(2000)
    values = gpnoise.simulate.noise(Matern32(1.0, 1.5) + White(0.05), times, 1, rng=3)
    gpnoise.fit_ml2(values[:50], times[:50], "matern32+white")  # load compiled code first
    ours = gpnoise.fit_ml2(values, times, "matern32+white")
    t_ours = median_seconds(lambda: gpnoise.fit_ml2(values, times, "matern32+white"))  # a shared host is noisy
    kernel = k.ConstantKernel(1.0, (1e-5, 1e5)) * k.Matern(1.0, (1e-3, 1e4), nu=1.5) + k.WhiteKernel(0.1, (1e-8, 1e3))
    start = time.perf_counter()
    fitted = GaussianProcessRegressor(kernel, alpha=0.0, n_restarts_optimizer=0, random_state=0).fit(
        times[:, None], values[:, 0]
    )
    t_sk = time.perf_counter() - start
    theirs = {
        "variance": fitted.kernel_.k1.k1.constant_value,
        "lengthscale": fitted.kernel_.k1.k2.length_scale,
        "white_variance": fitted.kernel_.k2.noise_level,
    }
    print("1. ML-II, Matern-3/2 + white, T = 2000")
    for name, value in theirs.items():
        diff = ours.params[name] / value - 1
        print(f"   {name:15s} gpnoise {ours.params[name]:.5g}   sklearn {value:.5g}   rel. diff {diff:+.2%}")
    print(f"   log-likelihood  gpnoise {ours.log_likelihood:.4f}   sklearn {fitted.log_marginal_likelihood_value_:.4f}")
    print(f"   time: gpnoise {t_ours:.3f} s ({ours.restarts} restarts), sklearn {t_sk:.2f} s (1 start)")
    print(f"   ratio sklearn / gpnoise = {t_sk / t_ours:.0f}x")
    times = 0.1 * np.arange(50_000)
    values = gpnoise.simulate.noise(Matern32(1.0, 1.5) + White(0.05), times, 1, rng=4)
    start = time.perf_counter()
    big = gpnoise.fit_ml2(values, times, "matern32+white")
    print(
        f"   T = 50,000: {time.perf_counter() - start:.2f} s, {big.evaluations} evaluations, params "
        + ", ".join(f"{k} {v:.4g}" for k, v in big.params.items())
    )


def posterior_on_fr1_xyz() -> tuple[np.ndarray, np.ndarray] | None:
    import arviz as az

    try:
        series = fr1_xyz_error()
    except gpnoise.InputError as error:
        print(f"2. skipped: {error}")
        return None
    print(f"2. NUTS on fr1_xyz RGBDSLAM error, {series.error.shape[0]} steps x 3 axes, 4 chains x (1000 + 1000)")
    import importlib.util

    runs = [("matern32", "pymc", "diag"), ("matern32+white", "pymc", "diag")]
    if importlib.util.find_spec("nutpie"):
        runs += [
            (fam, "nutpie", adaptation) for fam in ("matern32", "matern32+white") for adaptation in ("diag", "low_rank")
        ]
    for fam, sampler, adaptation in runs:
        start = time.perf_counter()
        tree = gpnoise.fit_posterior(
            series.error, series.t, fam, draws=1000, tune=1000, chains=4, random_seed=1, sampler=sampler,
            **({"adaptation": adaptation} if sampler == "nutpie" else {}),
        )  # fmt: skip
        wall = time.perf_counter() - start
        summary = az.summary(tree, var_names=list(gpnoise.fit.family(fam).param_names), round_to="none")
        divergences = int(tree["sample_stats"]["diverging"].sum())
        used = tree.attrs.get("gpnoise_nuts_adaptation", adaptation)
        print(f"   {fam}, {sampler} ({used}): {wall:.1f} s wall (compile included), {divergences} divergences")
        for name, row in summary.iterrows():
            stats = f"r_hat {row['r_hat']:.3f}  ess_bulk {row['ess_bulk']:.0f}"
            print(f"     {name:15s} mean {row['mean']:.4g}  sd {row['sd']:.2g}  {stats}")
    return series.t, series.error


def dense_marginal_at_300(t: np.ndarray, v: np.ndarray) -> None:
    import pymc as pm

    t, v = t[:300], v[:300]
    start = time.perf_counter()
    gpnoise.fit_posterior(v, t, "matern32", draws=1000, tune=1000, chains=2, random_seed=1, sampler="pymc")
    t_ours = time.perf_counter() - start
    priors = gpnoise.fit.posterior.default_priors(gpnoise.fit.family("matern32"), v, t)
    start = time.perf_counter()
    with pm.Model():
        variance = priors["variance"]("variance")
        lengthscale = priors["lengthscale"]("lengthscale")
        cov = variance * pm.gp.cov.Matern32(1, ls=lengthscale)
        for axis in range(v.shape[1]):
            gp = pm.gp.Marginal(cov_func=cov)
            gp.marginal_likelihood(f"v{axis}", X=t[:, None], y=v[:, axis], sigma=1e-6)
        pm.sample(
            draws=1000, tune=1000, chains=2, random_seed=1, progressbar=False, compute_convergence_checks=False,
            nuts_sampler="pymc",
        )  # fmt: skip
    t_dense = time.perf_counter() - start
    print("3. Matern-3/2 posterior at T = 300 x 3 axes, 2 chains x (1000 + 1000), PyMC's sampler for both")
    print(f"   gpnoise O(T) Op {t_ours:.1f} s, dense pm.gp.Marginal {t_dense:.1f} s: {t_dense / t_ours:.1f}x")


def main() -> None:
    ml2_against_sklearn()
    data = posterior_on_fr1_xyz()
    if data is not None:
        dense_marginal_at_300(*data)


if __name__ == "__main__":
    main()
