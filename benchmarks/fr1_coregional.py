"""What correlating the axes does on fr1_xyz: ML-II log-likelihoods of the shared, scaled and coregionalised
(ICM) models on the whole error series (the issue's in-sample measurement, exponential kernel with a
shared lengthscale, with and without a white part), and the fitted correlation across the axes.

Run: ``uv run --extra test python benchmarks/fr1_coregional.py``.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

import gpnoise
from gpnoise.data import fr1_xyz_error
from gpnoise.errors import LengthscaleWarning
from gpnoise.kernels.families import family


def main() -> None:
    series = fr1_xyz_error()
    print("| model | exponential | exponential+white | seconds (+white) |")
    print("|---|---:|---:|---:|")
    fits = {}
    for prefix in ("", "scaled:", "icm:"):
        row = []
        for base in ("exponential", "exponential+white"):
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", LengthscaleWarning)
                fits[prefix + base] = gpnoise.fit_ml2(series.error, series.t, prefix + base)
            row.append((fits[prefix + base].log_likelihood, time.perf_counter() - start))
        print(f"| {prefix or 'shared:'}<family> | {row[0][0]:.1f} | {row[1][0]:.1f} | {row[1][1]:.1f} |")
    fit = fits["icm:exponential+white"]
    b = family("icm:exponential+white", dims=3).coregionalisation(fit.params)
    corr = b / np.sqrt(np.outer(np.diag(b), np.diag(b)))
    print(f"icm:exponential+white correlation xy / xz / yz: {corr[0, 1]:+.2f} / {corr[0, 2]:+.2f} / {corr[1, 2]:+.2f}; "
          f"lengthscale {fit.params['lengthscale']:.3f} s")  # fmt: skip
    values = series.error[np.all(~np.isnan(series.error), axis=1)]
    sample = np.corrcoef(values.T)
    print(
        f"sample correlation of the error xy / xz / yz: {sample[0, 1]:+.2f} / {sample[0, 2]:+.2f} / {sample[1, 2]:+.2f}"
    )


if __name__ == "__main__":
    main()
