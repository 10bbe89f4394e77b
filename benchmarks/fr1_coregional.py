"""What correlating the axes does on fr1_xyz: ML-II log-likelihoods of the shared, scaled and coregionalised
(ICM, and LMC with two latent kernels) models on the whole error series (the issue's in-sample measurement,
exponential kernel with a shared lengthscale, with and without a white part), and the fitted correlations
across the axes.

Run: ``uv run --extra test python benchmarks/fr1_coregional.py [--nuts]``; ``--nuts`` also samples the two LMC
models' posteriors as the demo samples its NUTS families (nutpie, 4 chains x (300 + 300), compilation included)
and prints each one's wall time, worst r_hat and least bulk ESS.
"""

from __future__ import annotations

import sys
import time
import warnings

import arviz as az
import numpy as np

import gpnoise
from gpnoise.data import fr1_xyz_error
from gpnoise.errors import LengthscaleWarning
from gpnoise.families import family


def main() -> None:
    series = fr1_xyz_error()
    print("| model | exponential | exponential+white | seconds (+white) |")
    print("|---|---:|---:|---:|")
    fits = {}
    for prefix, base in [("", "exponential"), ("scaled:", "exponential"), ("icm:", "exponential"),
                         ("lmc:", "exponential+exponential"), ("lmc:", "exponential+sho")]:  # fmt: skip
        row = []
        for name in (prefix + base, prefix + base + "+white"):
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", LengthscaleWarning)
                fits[name] = gpnoise.fit_ml2(series.error, series.t, name)
            row.append((fits[name].log_likelihood, time.perf_counter() - start))
        label = f"{prefix or 'shared:'}<family>" if base == "exponential" else prefix + base
        print(f"| {label} | {row[0][0]:.1f} | {row[1][0]:.1f} | {row[1][1]:.1f} |")
    fit = fits["icm:exponential+white"]
    b = family("icm:exponential+white", dims=3).coregionalisation(fit.params)
    corr = b / np.sqrt(np.outer(np.diag(b), np.diag(b)))
    print(f"icm:exponential+white correlation xy / xz / yz: {corr[0, 1]:+.2f} / {corr[0, 2]:+.2f} / {corr[1, 2]:+.2f}; "
          f"lengthscale {fit.params['lengthscale']:.3f} s")  # fmt: skip
    name = "lmc:exponential+exponential+white"
    fit = fits[name]
    for q in range(2):
        b = family(name, dims=3).coregionalisation(fit.params, q)
        corr = b / np.sqrt(np.outer(np.diag(b), np.diag(b)))
        print(f"{name} latent {q}: lengthscale {fit.params[f'k{q}_lengthscale']:.3f} s, rms x / y / z "
              f"{' / '.join(f'{1e3 * v:.1f}' for v in np.sqrt(np.diag(b)))} mm, correlation xy / xz / yz "
              f"{corr[0, 1]:+.2f} / {corr[0, 2]:+.2f} / {corr[1, 2]:+.2f}")  # fmt: skip
    values = series.error[np.all(~np.isnan(series.error), axis=1)]
    sample = np.corrcoef(values.T)
    print(
        f"sample correlation of the error xy / xz / yz: {sample[0, 1]:+.2f} / {sample[0, 2]:+.2f} / {sample[1, 2]:+.2f}"
    )


def nuts() -> None:
    series = fr1_xyz_error()
    print("| model | wall (s) | worst r_hat | least bulk ESS |")
    print("|---|---:|---:|---:|")
    for name in ("lmc:exponential+exponential+white", "lmc:exponential+sho+white"):
        start = time.perf_counter()
        tree = gpnoise.fit_posterior(series.error, series.t, name, draws=300, tune=300, chains=4, random_seed=1,
                                     sampler="nutpie")  # fmt: skip
        elapsed = time.perf_counter() - start
        summary = az.summary(tree, kind="diagnostics")
        print(f"| {name} | {elapsed:.1f} | {summary['r_hat'].max():.4f} | {summary['ess_bulk'].min():.0f} |")


if __name__ == "__main__":
    main()
    if "--nuts" in sys.argv[1:]:
        nuts()
