"""Many series of one model from one recursion, against one series at a time (the same numbers).

Part 1: the plug-in ACF check's simulation on fr1_xyz (786 x 3): 200 noise series of each family's ML-II
fit, by ``gpnoise.simulate``'s batched draws against 200 calls that draw one series each (what the check
did before: the discretisation, the square roots and a Python loop over the times once per series).
Part 2: the paper's filter on the runs of the paper's example (100 seeds, T = 100), all runs in one
recursion (``gpnoise.filters.paper.paper_filters``) against one ``gpnoise.filter`` call per run.
Each pair is checked equal before it is timed, and timed interleaved (the host's speed drifts).

Run: ``uv run --extra test python benchmarks/batched_draws.py``.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved_medians

import gpnoise
from gpnoise.apps.case_study import fr1_xyz_error
from gpnoise.apps.experiments import paper_system
from gpnoise.families import family
from gpnoise.filters.paper import paper_filters
from gpnoise.fit.checks import simulate_from_fit
from gpnoise.kernels import Matern32

FAMILIES = ("exponential+white", "scaled:sho+white", "icm:exponential+white", "lmc:exponential+exponential+white",
            "rbf+white")  # fmt: skip
SERIES = 200


def one_at_a_time(fam, params, times, axes: int, rng) -> np.ndarray:
    """The series drawn one after another, each by one call (per axis for per-axis scales)."""
    if fam.coregional:
        return np.stack([gpnoise.simulate.coregional_noise(fam.kernels(params), times, rng) for _ in range(SERIES)])
    if fam.scaled:
        return np.stack([np.column_stack([gpnoise.simulate.noise(fam.kernel(params, a), times, 1, rng)[:, 0]
                                          for a in range(axes)]) for _ in range(SERIES)])  # fmt: skip
    return np.stack([gpnoise.simulate.noise(fam.kernel(params), times, axes, rng) for _ in range(SERIES)])


def simulation() -> None:
    series = fr1_xyz_error(None)
    times, axes = series.t, series.error.shape[1]
    print(f"| family ({SERIES} series of 786 x 3) | one at a time (s) | batched (s) | ratio |")
    print("|---|---:|---:|---:|")
    for name in FAMILIES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = gpnoise.fit_ml2(series.error, series.t, name)
        fam, params = family(name, dims=axes), dict(fit.params)
        batched = simulate_from_fit(fit, times, axes, SERIES, rng=0)
        assert np.array_equal(batched, one_at_a_time(fam, params, times, axes, np.random.default_rng(0)))
        medians = interleaved_medians({
            "loop": lambda fam=fam, params=params: one_at_a_time(fam, params, times, axes, np.random.default_rng(0)),
            "batched": lambda fit=fit: simulate_from_fit(fit, times, axes, SERIES, rng=0),
        }, repeats=3)  # fmt: skip
        print(row(name, medians))


def row(label: str, medians: dict[str, float]) -> str:
    loop, batched = medians["loop"], medians["batched"]
    return f"| {label} | {loop:.3f} | {batched:.3f} | {loop / batched:.1f}x |"


def paper_filter() -> None:
    system, kernel, times = paper_system(), Matern32(1.0, 5.0), np.arange(100.0)
    zs = np.stack([gpnoise.simulate.trajectory(system, times, kernel, rng=seed).z for seed in range(100)])
    print("\n| paper's filter, 100 runs of T = 100 | one call per run (s) | batched (s) | ratio |")
    print("|---|---:|---:|---:|")
    for window in (2, 5, None):

        def loop(window=window):
            return [gpnoise.filter(system, z, times, noise=kernel, method="paper", window=window) for z in zs]

        def batched(window=window):
            return paper_filters(system, zs, times, [kernel], window, 1)

        for alone, together in zip(loop(), batched(), strict=True):
            np.testing.assert_allclose(together.mean, alone.mean, rtol=1e-12, atol=1e-14)
        medians = interleaved_medians({"loop": loop, "batched": batched}, repeats=3)
        print(row("full" if window is None else f"N = {window}", medians))


if __name__ == "__main__":
    simulation()
    paper_filter()
