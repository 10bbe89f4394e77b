"""The approximate state-space forms: measured error against the kernel, state size, and cost per step
of the fitting families' O(T) likelihood beside the Matern-3/2 and the dense likelihood.

Part 1 (kernel forms): for tol 1e-2 and 1e-4, each kernel's order and achieved max |k_form - k| / k(0)
over [0, 10 l] (three periods for the periodic kernel), as ``kernel.state_space(tol)`` reports it.
Part 2 (fitting families, T = 10,000 irregular times, one axis, one thread): microseconds per step of
``family_log_likelihood`` (value; value + gradient), and the dense likelihood's time on T = 2,000
(O(T^3): the ratio grows with T).

Run: ``NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 uv run --extra test python benchmarks/approximation_cost.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_seconds

from gpnoise.fit import family_log_likelihood
from gpnoise.kernels import RBF, Matern32, Periodic, RationalQuadratic

KERNELS = {
    "RBF": RBF(1.0, 1.0),
    "periodic, l = 1.5": Periodic(1.0, 1.5, 1.0),
    "periodic, l = 0.7": Periodic(1.0, 0.7, 1.0),
    "periodic x Matern-3/2": Periodic(1.0, 1.0, 1.0) * Matern32(1.0, 4.0),
    "rational quadratic, alpha = 2": RationalQuadratic(1.0, 1.0, 2.0),
}
STEPS = 10_000
DENSE_STEPS = 2_000
FAMILIES = {
    "matern32+white": {"variance": 1.3, "lengthscale": 1.7, "white_variance": 0.02},
    "rbf+white": {"variance": 1.3, "lengthscale": 1.7, "white_variance": 0.02},
    "periodic+white": {"variance": 1.3, "gamma": 1.5, "period": 2.5, "white_variance": 0.02},
    "quasiperiodic+white": {"variance": 1.3, "gamma": 1.5, "period": 2.5, "lengthscale": 6.0, "white_variance": 0.02},
}


def main() -> None:
    print("| kernel | tol | state | method | max error / k(0) |")
    print("|---|---:|---:|---|---:|")
    for label, kernel in KERNELS.items():
        for tol in (1e-2, 1e-4):
            form = kernel.state_space(tol=tol)
            a = form.approximation
            print(f"| {label} | {tol:g} | {form.dim} | {a.method} | {a.error:.1e} |")
    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.05, 0.15, STEPS))
    values = rng.normal(size=(STEPS, 1))
    print(f"\nT = {STEPS} irregular times, one axis, one thread; microseconds per step (median of 5)")
    print("| family | state | value | value + gradient | dense value, T = 2000 (s) |")
    print("|---|---:|---:|---:|---:|")
    from gpnoise.families import family

    for name, params in FAMILIES.items():
        point = np.array(list(params.values()))
        fam = family(name)
        value = median_seconds(lambda f=fam, p=point: family_log_likelihood(f, p, times, values, False)) / STEPS * 1e6
        grad = median_seconds(lambda f=fam, p=point: family_log_likelihood(f, p, times, values, True)) / STEPS * 1e6
        dense = "-"
        if name.startswith("rbf"):
            short_t, short_v = times[:DENSE_STEPS], values[:DENSE_STEPS]
            dense_fam = family("dense:" + name)
            seconds = median_seconds(
                lambda f=dense_fam, p=point, t=short_t, v=short_v: family_log_likelihood(f, p, t, v, False), 3
            )
            dense = f"{seconds:.3f}"
        print(f"| {name} | {fam.state_dim} | {value:.2f} | {grad:.2f} | {dense} |")


if __name__ == "__main__":
    main()
