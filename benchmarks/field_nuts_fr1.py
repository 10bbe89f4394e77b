"""NUTS from measurements on the whole of fr1_xyz: the issue's target of <= 60 s, converged.

Constant-velocity motion, exponential + white noise, z = truth + the real error (786 x 3), default
priors, 4 chains x (1000 tune + 1000 draws) on the machine's cores, compilation included (the wall
time of one ``gpnoise.fit_posterior`` call, log_likelihood group and all). Converged means
r_hat <= 1.01 and ess_bulk >= 400 for every parameter; divergences are reported. nutpie (the ``nutpie``
extra, low-rank mass matrix) and PyMC's sampler run in the same process one after the other, so the
ratio between them is measured on the same machine; leapfrog steps per draw are printed too.

    uv run --extra test python benchmarks/field_nuts_fr1.py
"""

from __future__ import annotations

import logging
import os
import time

import arviz as az
import numpy as np
import pymc  # noqa: F401  (imported first so that its logger exists to be quietened)
from _timing import median_seconds

import gpnoise
from gpnoise.data.datasets import fr1_xyz_error
from gpnoise.families import family
from gpnoise.fit.likelihood import MOTION_PRIOR_VAR, family_loglik, scaling_for, series_inputs

TARGET_SECONDS = 60.0


def main() -> None:
    logging.getLogger("pymc").setLevel(logging.WARNING)
    series = fr1_xyz_error()
    z = series.reference + series.error
    print(f"fr1_xyz measurements {z.shape[0]} x {z.shape[1]}, constant velocity + exponential+white, "
          f"4 chains x (1000 + 1000), {os.cpu_count()} cores")  # fmt: skip
    # The log density and gradient NUTS evaluates (the compiled part, inputs prepared once as the Op does):
    # the three axes as one member of the core (shared covariances) against one axis at a time.
    fam = family("exponential+white", "constant_velocity")
    scaling = scaling_for(fam, series.t, z)
    params = np.array([7.7e-6, 0.0426, 9e-8, 0.0622]) / scaling.factors(fam)  # near the posterior mean
    gaps, gap, values = series_inputs(scaling.times, scaling.values)
    args = (fam.code, fam.nugget, params, gaps, gap)

    def together() -> None:
        family_loglik(*args, values, True, fam.motion, MOTION_PRIOR_VAR)

    def apart() -> None:
        for axis in range(3):
            family_loglik(*args, values[axis : axis + 1], True, fam.motion, MOTION_PRIOR_VAR)

    shared, single = median_seconds(together, 20), median_seconds(apart, 20)
    print(f"log density + gradient: {1e3 * shared:.2f} ms with the axes sharing the core's covariances, "
          f"{1e3 * single:.2f} ms one axis at a time ({single / shared:.2f}x)")  # fmt: skip
    walls = {}
    for sampler in ("nutpie", "pymc"):
        start = time.perf_counter()
        tree = gpnoise.fit_posterior(z, series.t, "exponential+white", system="constant_velocity", draws=1000,
                                     tune=1000, chains=4, random_seed=3, sampler=sampler)  # fmt: skip
        walls[sampler] = wall = time.perf_counter() - start
        summary = az.summary(tree, kind="diagnostics")
        r_hat, ess = float(summary["r_hat"].max()), float(summary["ess_bulk"].min())
        divergences = int(tree["sample_stats"]["diverging"].sum())
        steps = float(tree["sample_stats"]["n_steps"].mean())
        converged = r_hat <= 1.01 and ess >= 400
        print(f"{sampler:7s} wall {wall:6.1f} s ({wall / TARGET_SECONDS:.2f} x the {TARGET_SECONDS:.0f} s target); "
              f"max r_hat {r_hat:.3f}, min ess_bulk {ess:.0f}, {divergences} divergences, {steps:.1f} steps/draw; "
              f"{'converged' if converged else 'NOT converged'}")  # fmt: skip
    print(f"pymc / nutpie wall time: {walls['pymc'] / walls['nutpie']:.2f}x")


if __name__ == "__main__":
    main()
