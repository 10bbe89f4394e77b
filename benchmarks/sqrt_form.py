"""The square-root form of the Kalman core against its covariance form, in the same run.

The exact augmented filter of a constant-velocity target measured through Matern-3/2 + white noise, one axis
(4 states) and three axes (12 states), T = 10^5, on a regular grid (where the covariance form reaches its
steady state and runs only the means; the square-root form runs every step in full) and on jittered times (every
step in full in both). Medians of interleaved rounds, one thread, warm caches. The issue's target: at most 1.5x.

Run: ``NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 uv run --extra test python benchmarks/sqrt_form.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved_medians

import gpnoise
from gpnoise.kernels import Matern32, White

STEPS = 100_000


def main() -> None:
    rng = np.random.default_rng(0)
    noise = Matern32(0.04, 2.0) + White(1e-3)
    grids = {"regular": np.arange(STEPS) * 0.1, "jittered": np.cumsum(rng.uniform(0.08, 0.12, STEPS))}
    runs, problems = {}, {}
    for dims in (1, 3):
        system = gpnoise.constant_velocity(accel_var=0.1, dims=dims)
        for grid, t in grids.items():
            z = np.cumsum(rng.normal(0, 0.05, (STEPS, dims)), axis=0)
            problems[(dims, grid)] = (system, z, t)
            for form in ("covariance", "sqrt"):
                runs[(dims, grid, form)] = (lambda s=system, z=z, t=t, f=form:
                                            gpnoise.filter(s, z, t, noise=noise, form=f))  # fmt: skip
    for key, run in runs.items():  # the same numbers before timing them
        if key[2] == "sqrt":
            a, b = runs[(*key[:2], "covariance")](), run()
            assert np.allclose(a.mean, b.mean, rtol=1e-8, atol=1e-8), key
    times = interleaved_medians(runs, repeats=5)
    print(f"T = {STEPS} steps, exact augmented filter, medians of 5 interleaved rounds (one thread, warm caches)")
    for dims in (1, 3):
        for grid in grids:
            cov, sqrt = times[(dims, grid, "covariance")], times[(dims, grid, "sqrt")]
            print(f"  {dims} axis/axes ({4 * dims} states), {grid:<8}: covariance {cov:.3f} s, sqrt {sqrt:.3f} s, "
                  f"sqrt / covariance {sqrt / cov:.2f}x (target <= 1.5x)")  # fmt: skip


if __name__ == "__main__":
    main()
