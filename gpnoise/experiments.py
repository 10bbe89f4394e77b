"""The paper's simulated example, reproduced with every filter, in numbers.

Kurtz & Lin, Sec. V: estimate a scalar constant from measurements whose noise is a GP
(Matern, lengthscale 5), T = 100. The paper does not say which Matern or which variance;
we use Matern-3/2 with unit variance and draw the constant from its prior N(0, 1) so
that calibration (NEES) is meaningful. The "moving" scenario measures the position of a
constant-velocity target through the same noise.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from gpnoise import diagnostics, simulate
from gpnoise.filters.api import filter as run_filter
from gpnoise.kernels import Kernel, Matern32
from gpnoise.system import LinearGaussian, constant_velocity

#: (label, method, window) for the comparison tables.
PAPER_FILTERS: tuple[tuple[str, str, int | None], ...] = (
    ("kalman (white)", "kalman", None),
    ("paper N=2", "paper", 2),
    ("paper N=5", "paper", 5),
    ("paper full", "paper", None),
    ("ar N=5", "ar", 5),
    ("exact (augmented)", "augmented", None),
)


def paper_system() -> LinearGaussian:
    """The paper's example: a scalar constant x ~ N(0, 1) measured directly."""
    return LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])


def moving_system() -> LinearGaussian:
    """A constant-velocity target (white acceleration, q = 1e-3) measured in position."""
    return constant_velocity(dt=1.0, accel_var=1e-3)


@dataclass(frozen=True)
class ComparisonRow:
    """One filter's scores over many simulated runs (position coordinate).

    rmse : root-mean-square error of the estimate.
    rms_from_exact : RMS difference between this filter's estimate and the exact filter's.
    nees : mean NEES of the full state (n for a calibrated filter).
    coverage95 : fraction of steps whose truth lies in the 95% band.
    """

    label: str
    rmse: float
    rms_from_exact: float
    nees: float
    coverage95: float


def compare_filters(
    system: LinearGaussian,
    noise_kernel: Kernel,
    seeds: Iterable[int],
    num_steps: int = 100,
    filters: Sequence[tuple[str, str, int | None]] = PAPER_FILTERS,
) -> list[ComparisonRow]:
    """Simulate one run per seed and score every filter on it; position is coordinate 0."""
    times = np.arange(num_steps, dtype=float)
    sq_err = {label: [] for label, _, _ in filters}
    sq_gap = {label: [] for label, _, _ in filters}
    nees = {label: [] for label, _, _ in filters}
    covered = {label: [] for label, _, _ in filters}
    for seed in seeds:
        run = simulate.trajectory(system, times, noise_kernel, rng=seed)
        exact = run_filter(system, run.z, times, noise=noise_kernel, method="augmented")
        for label, method, window in filters:
            result = run_filter(system, run.z, times, noise=noise_kernel, method=method, window=window)
            sq_err[label].append((result.mean[:, 0] - run.states[:, 0]) ** 2)
            sq_gap[label].append((result.mean[:, 0] - exact.mean[:, 0]) ** 2)
            nees[label].append(diagnostics.nees(result, run.states))
            covered[label].append(diagnostics.coverage(result, run.states, 0.95)[0])
    return [
        ComparisonRow(
            label=label,
            rmse=float(np.sqrt(np.mean(sq_err[label]))),
            rms_from_exact=float(np.sqrt(np.mean(sq_gap[label]))),
            nees=float(np.mean(nees[label])),
            coverage95=float(np.mean(covered[label])),
        )
        for label, _, _ in filters
    ]


def paper_example(seeds: Iterable[int] = range(200), num_steps: int = 100, moving: bool = False) -> list[ComparisonRow]:
    """The paper's example (or its moving-target variant) scored over many seeds."""
    system = moving_system() if moving else paper_system()
    return compare_filters(system, Matern32(variance=1.0, lengthscale=5.0), seeds, num_steps)


def format_table(rows: Sequence[ComparisonRow]) -> str:
    """A Markdown table of comparison rows."""
    lines = [
        "| filter | RMSE | RMS gap to exact | mean NEES | 95% coverage |",
        "|---|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {r.label} | {r.rmse:.4f} | {r.rms_from_exact:.4f} | {r.nees:.2f} | {r.coverage95:.3f} |" for r in rows
    ]
    return "\n".join(lines)
