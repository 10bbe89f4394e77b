"""Per-step cost of the paper's windowed filter as the window N grows, and its growth exponent.

The sliding Cholesky makes a step O(N^2 m^2) in arithmetic; at small N the fixed cost of
a Python-level step dominates. The script fits log(time) against log(N) over the larger
windows and prints the exponent it measured, next to refactoring the window's Cholesky
from scratch each step (O(N^3)) as the peer.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.linalg
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_seconds

import gpnoise
from gpnoise.kernels import Matern32

WINDOWS = (2, 5, 10, 20, 50, 100, 200)
AXES = 3


def refactor_cost(window: int, repeats: int = 200) -> float:
    """Seconds per step to Cholesky-factor and solve a fresh (N-1) m window each step."""
    rng = np.random.default_rng(0)
    size = (window - 1) * AXES
    a = rng.normal(size=(size, size))
    var = a @ a.T + size * np.eye(size)
    rhs = rng.normal(size=(size, AXES + 1))

    def steps():
        for _ in range(repeats):
            chol = np.linalg.cholesky(var)
            scipy.linalg.solve_triangular(chol, rhs, lower=True)

    return median_seconds(steps, repeats=3) / repeats


def main() -> None:
    system = gpnoise.constant_velocity(dt=1.0, accel_var=1e-3, dims=AXES)
    kernel = Matern32(variance=1.0, lengthscale=5.0)
    results = []
    for window in WINDOWS:
        num_steps = window + 400  # the window is full for most of the run
        times = np.arange(num_steps, dtype=float)
        z = gpnoise.simulate.trajectory(system, times, kernel, rng=window).z

        def run(z=z, times=times, window=window):
            return gpnoise.filter(system, z, times, noise=kernel, method="paper", window=window)

        per_step = median_seconds(run, repeats=3) / num_steps
        results.append((window, per_step, refactor_cost(window)))
    print(f"paper filter, m = {AXES} axes, per-step wall time by window N")
    print("      N   sliding (us/step)   refactor-only (us/step)")
    for window, per_step, refactor in results:
        print(f"  {window:5d}   {1e6 * per_step:17.1f}   {1e6 * refactor:23.1f}")
    big = [(w, s) for w, s, _ in results if w >= 20]
    slope = np.polyfit(np.log([w for w, _ in big]), np.log([s for _, s in big]), 1)[0]
    slope_ref = np.polyfit(
        np.log([w for w, _, _ in results if w >= 20]), np.log([r for w, _, r in results if w >= 20]), 1
    )[0]
    print(f"  measured growth exponent, N >= 20: sliding {slope:.2f}, refactor-only {slope_ref:.2f}")


if __name__ == "__main__":
    # One BLAS thread: on 2 cores OpenBLAS threading makes mid-size factorisations erratic.
    with threadpool_limits(limits=1):
        main()
