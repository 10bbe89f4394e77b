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
from gpnoise.families.registry import family
from gpnoise.filters.api import filter as run_filter
from gpnoise.filters.paper import paper_filters
from gpnoise.kernels import Kernel, Matern32
from gpnoise.system import LinearGaussian, constant_velocity

__all__ = ["PAPER_EXAMPLE_SEED", "PAPER_FILTERS", "PLUGIN_METHODS", "ComparisonRow", "FilterScores",
           "PluginRow", "compare_filters", "format_plugin_table", "format_table", "moving_system",
           "paper_example", "paper_example_run", "paper_example_scores", "paper_system",
           "plugin_vs_posterior", "score_filters", "window_rule_filters", "window_rules_example",
           "write_paper_example_csv"]  # fmt: skip

#: (label, method, window) for the comparison tables.
PAPER_FILTERS: tuple[tuple[str, str, int | None], ...] = (
    ("kalman (white)", "kalman", None),
    ("paper N=2", "paper", 2),
    ("paper N=5", "paper", 5),
    ("paper full", "paper", None),
    ("paper-conditioned N=5", "paper_conditioned", 5),
    ("paper-conditioned full", "paper_conditioned", None),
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


@dataclass(frozen=True)
class FilterScores:
    """Every filter's scores on each simulated run, step by step (position coordinate 0).

    Attributes
    ----------
    labels : tuple of the filters' labels, in table order
    sq_err : dict label -> ndarray (S, T)    squared error of the estimate, per run and step
    sq_gap : dict label -> ndarray (S, T)    squared difference from the exact filter's estimate
    nees : dict label -> ndarray (S, T)      NEES of the full state (n for a calibrated filter)
    covered : dict label -> ndarray (S, T)   whether the truth lies in the 95% band
    """

    labels: tuple[str, ...]
    sq_err: dict
    sq_gap: dict
    nees: dict
    covered: dict

    def rows(self) -> list[ComparisonRow]:
        """Each filter's scores averaged over runs and steps, in table order."""
        return [ComparisonRow(label=label, rmse=float(np.sqrt(np.mean(self.sq_err[label]))),
                              rms_from_exact=float(np.sqrt(np.mean(self.sq_gap[label]))),
                              nees=float(np.mean(self.nees[label])), coverage95=float(np.mean(self.covered[label])))
                for label in self.labels]  # fmt: skip


def score_filters(
    system: LinearGaussian,
    noise_kernel: Kernel,
    seeds: Iterable[int],
    num_steps: int = 100,
    filters: Sequence[tuple[str, str, int | None]] = PAPER_FILTERS,
) -> FilterScores:
    """Simulate one run per seed and score every filter on it, step by step (:class:`FilterScores`).

    The paper's filter runs once over all the runs (:func:`gpnoise.filters.paper.paper_filters`, the
    same numbers as one run at a time); the others run one run at a time."""
    times = np.arange(num_steps, dtype=float)
    runs = [simulate.trajectory(system, times, noise_kernel, rng=seed) for seed in seeds]
    zs = np.stack([run.z for run in runs])
    kernels = [noise_kernel] * zs.shape[2]
    exact = [run_filter(system, run.z, times, noise=noise_kernel, method="augmented") for run in runs]
    scores = {name: {} for name in ("sq_err", "sq_gap", "nees", "covered")}
    for label, method, window in filters:
        if method in ("paper", "paper_conditioned"):
            results = paper_filters(system, zs, times, kernels, window, 1 if method == "paper" else -1)
        elif method == "augmented":
            results = exact
        else:
            results = [run_filter(system, run.z, times, noise=noise_kernel, method=method, window=window)
                       for run in runs]  # fmt: skip
        per_run = [_run_scores(*each) for each in zip(results, runs, exact, strict=True)]
        for name, values in zip(scores, zip(*per_run, strict=True), strict=True):
            scores[name][label] = np.array(values)
    return FilterScores(labels=tuple(label for label, _, _ in filters), **scores)


def _run_scores(result, run, exact) -> tuple[np.ndarray, ...]:
    """(squared error, squared gap to the exact filter, NEES, 95% covered) of one run, each (T,)."""
    return ((result.mean[:, 0] - run.states[:, 0]) ** 2, (result.mean[:, 0] - exact.mean[:, 0]) ** 2,
            diagnostics.nees(result, run.states), diagnostics.coverage(result, run.states, 0.95)[0])  # fmt: skip


def compare_filters(
    system: LinearGaussian,
    noise_kernel: Kernel,
    seeds: Iterable[int],
    num_steps: int = 100,
    filters: Sequence[tuple[str, str, int | None]] = PAPER_FILTERS,
) -> list[ComparisonRow]:
    """Simulate one run per seed and score every filter on it; position is coordinate 0."""
    return score_filters(system, noise_kernel, seeds, num_steps, filters).rows()


def paper_example_scores(seeds: Iterable[int] = range(200), num_steps: int = 100, moving: bool = False) -> FilterScores:
    """The paper's example (or its moving-target variant): every filter's scores on each run."""
    system = moving_system() if moving else paper_system()
    return score_filters(system, Matern32(variance=1.0, lengthscale=5.0), seeds, num_steps)


def paper_example(seeds: Iterable[int] = range(200), num_steps: int = 100, moving: bool = False) -> list[ComparisonRow]:
    """The paper's example (or its moving-target variant) scored over many seeds."""
    return paper_example_scores(seeds, num_steps, moving).rows()


def window_rule_filters(
    k_mins: Sequence[float] = (0.5, 0.1, 0.01),
    p_maxes: Sequence[float] | None = None,
    num_steps: int = 100,
    moving: bool = False,
) -> tuple[tuple[str, str, int | None], ...]:
    """The paper's filter ('+') with the windows its two rules choose on the paper's example (or its moving
    variant), beside fixed windows and the exact filter: (label, method, window) rows for :func:`score_filters`.

    Both rules are data-independent here: k_min reads the kernel, and P_t's recursion does not depend on z.
    p_max watches the position variance (default thresholds: 0.3, 0.2, 0.1 for the constant, whose filtered variance
    falls from 0.5 at the first step to 0.02 at the last, and 0.7, 0.5, 0.35 for the moving target's, which
    settles near 0.34); each rule's N is the one ``gpnoise.filter(window="auto")`` reports,
    and its filter is the fixed window of that N, exactly (tests/test_windows.py)."""
    system = moving_system() if moving else paper_system()
    noise, times = Matern32(variance=1.0, lengthscale=5.0), np.arange(num_steps, dtype=float)
    z = simulate.trajectory(system, times, noise, rng=0).z
    rows = [("kalman (white)", "kalman", None), ("paper N=2", "paper", 2), ("paper N=5", "paper", 5),
            ("paper N=20", "paper", 20), ("paper full", "paper", None)]  # fmt: skip
    for k_min in k_mins:
        window = run_filter(system, z, times, noise=noise, method="paper", window="auto", k_min=k_min).window
        rows.append((f"paper k_min={k_min:g} (N={window})", "paper", window))
    watched = np.full(system.state_dim, np.inf)
    for p_max in p_maxes or ((0.7, 0.5, 0.35) if moving else (0.3, 0.2, 0.1)):
        watched[0] = p_max
        window = run_filter(system, z, times, noise=noise, method="paper", window="auto", p_max=watched).window
        rows.append((f"paper p_max={p_max:g} (N={window or 'full'})", "paper", window))
    return (*rows, ("exact (augmented)", "augmented", None))


def window_rules_example(seeds: Iterable[int] = range(200), num_steps: int = 100, moving: bool = False) -> str:
    """The paper's example scored with the windows of its rules (:func:`window_rule_filters`), as a table."""
    system = moving_system() if moving else paper_system()
    filters = window_rule_filters(num_steps=num_steps, moving=moving)
    return format_table(compare_filters(system, Matern32(variance=1.0, lengthscale=5.0), seeds, num_steps, filters))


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


@dataclass(frozen=True)
class PluginRow:
    """Calibration of each way of fitting the noise, for one training length.

    coverage95, nees and fit_seconds map a method ("ml2", "map": plug-ins; "laplace", "nuts":
    posterior mixtures) to its 95% coverage and NEES, averaged over seeds and test steps, and
    the median wall time of one fit; lengthscale_ratio is the median ML-II lengthscale / truth
    (its spread shows how uncertain a short series is).
    """

    train_steps: int
    coverage95: dict
    nees: dict
    fit_seconds: dict
    lengthscale_ratio_median: float
    lengthscale_ratio_iqr: tuple[float, float]


#: The fits compared by :func:`plugin_vs_posterior`, in table order.
PLUGIN_METHODS = ("ml2", "map", "laplace", "nuts")


def plugin_vs_posterior(
    train_sizes: Sequence[int] = (100, 300, 1000),
    seeds: Iterable[int] = range(8),
    test_steps: int = 200,
    draws: int = 500,
    mixture_draws: int = 200,
) -> list[PluginRow]:
    """Does propagating the noise posterior calibrate better than a plug-in?

    Truth: Matern-3/2 + white noise (variance 1, lengthscale 2 s, white 0.05), sampled at
    10 Hz. For each seed, a training noise series of ``train_steps`` is fitted by ML-II, by
    the MAP, by a Laplace posterior and by NUTS (the last three under the same priors); a
    separate constant-velocity run of ``test_steps`` measured through the true noise is
    filtered with each plug-in (one draw) and each posterior mixture.
    """
    import time

    from gpnoise.propagation import filter_draws

    truth = {"variance": 1.0, "lengthscale": 2.0, "white_variance": 0.05}
    fam = "matern32+white"
    kernel = family(fam).kernel(truth)
    system = constant_velocity(dt=0.1, accel_var=0.5)
    test_times = 0.1 * np.arange(test_steps)
    seeds = list(seeds)
    warm = simulate.noise(kernel, 0.1 * np.arange(50), 1, rng=0)
    for method in PLUGIN_METHODS:  # compile numba's caches first, so fit times are per-fit costs
        _fit_by(method, warm, 0.1 * np.arange(50), fam, 50, 0)
    rows = []
    for size in train_sizes:
        cover = {method: [] for method in PLUGIN_METHODS}
        nees_values = {method: [] for method in PLUGIN_METHODS}
        seconds = {method: [] for method in PLUGIN_METHODS}
        ratios = []
        for seed in seeds:
            train_times = 0.1 * np.arange(size)
            v = simulate.noise(kernel, train_times, 1, rng=10_000 + seed)
            run = simulate.trajectory(system, test_times, kernel, rng=20_000 + seed)
            for method in PLUGIN_METHODS:
                start = time.perf_counter()
                fitted = _fit_by(method, v, train_times, fam, draws, seed)
                seconds[method].append(time.perf_counter() - start)
                if method in ("ml2", "map"):
                    params = {name: [value] for name, value in fitted.params.items()}
                    result = filter_draws(system, run.z, test_times, fam, params)
                    if method == "ml2":
                        ratios.append(fitted.params["lengthscale"] / truth["lengthscale"])
                else:
                    result = filter_draws(system, run.z, test_times, fam, fitted, num_draws=mixture_draws,
                                          random_seed=seed)  # fmt: skip
                mix = result.mixture()
                cover[method].append(diagnostics.coverage(mix, run.states, 0.95)[0])
                nees_values[method].append(float(np.mean(diagnostics.nees(mix, run.states))))
        q1, q3 = np.quantile(ratios, [0.25, 0.75])
        rows.append(
            PluginRow(
                train_steps=size,
                coverage95={m: float(np.mean(cover[m])) for m in PLUGIN_METHODS},
                nees={m: float(np.mean(nees_values[m])) for m in PLUGIN_METHODS},
                fit_seconds={m: float(np.median(seconds[m])) for m in PLUGIN_METHODS},
                lengthscale_ratio_median=float(np.median(ratios)),
                lengthscale_ratio_iqr=(float(q1), float(q3)),
            )
        )
    return rows


def _fit_by(method: str, v, t, fam: str, draws: int, seed: int):
    """One fit of the plug-in experiment: an ML2Result / MAPResult, or a Laplace / NUTS DataTree."""
    from gpnoise.fit.laplace import fit_laplace, fit_map
    from gpnoise.fit.posterior import fit_posterior

    if method == "ml2":
        return _fit_quietly(v, t, fam)
    if method == "map":
        return fit_map(v, t, fam)
    if method == "laplace":
        return fit_laplace(v, t, fam, draws=draws, chains=2, random_seed=seed)
    return fit_posterior(v, t, fam, draws=draws, tune=draws, chains=2, random_seed=seed)


def _fit_quietly(v, t, fam):
    """ML-II without the drift warning (short series may push the lengthscale out; that is the point)."""
    import warnings

    from gpnoise.errors import LengthscaleWarning
    from gpnoise.fit.ml2 import fit_ml2

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LengthscaleWarning)
        return fit_ml2(v, t, fam)


def format_plugin_table(rows: Sequence[PluginRow]) -> str:
    """A Markdown table: per training length and method, 95% coverage, NEES and fit time."""
    labels = {"ml2": "ML-II plug-in", "map": "MAP plug-in", "laplace": "Laplace mixture", "nuts": "NUTS mixture"}
    lines = [
        "| training steps | fit | 95% coverage | NEES | fit time (median) | ML-II l / true l, median (IQR) |",
        "|---:|---|---:|---:|---:|---|",
    ]
    for r in rows:
        spread = f"{r.lengthscale_ratio_median:.2f} ({r.lengthscale_ratio_iqr[0]:.2f}-{r.lengthscale_ratio_iqr[1]:.2f})"
        for i, method in enumerate(PLUGIN_METHODS):
            lines.append(
                f"| {r.train_steps if i == 0 else ''} | {labels[method]} | {r.coverage95[method]:.3f} "
                f"| {r.nees[method]:.2f} | {r.fit_seconds[method]:.2f} s | {spread if i == 0 else ''} |"
            )
    return "\n".join(lines)


#: The seed of the stored copy of the paper's example (data/paper_example.csv).
PAPER_EXAMPLE_SEED = 2020


def paper_example_run(seed: int = PAPER_EXAMPLE_SEED, num_steps: int = 100):
    """One run of the paper's example: (t (T,), truth (T,), z (T,)), Matern-3/2 noise, l = 5."""
    run = simulate.trajectory(paper_system(), np.arange(num_steps, dtype=float), Matern32(1.0, 5.0), rng=seed)
    return run.t, run.states[:, 0], run.z[:, 0]


def write_paper_example_csv(path, seed: int = PAPER_EXAMPLE_SEED) -> None:
    """Write one run of the paper's example as CSV: t, truth, z (full precision)."""
    from gpnoise.data.noise_csv import write_table

    t, truth, z = paper_example_run(seed)
    write_table(path, ("t", "truth", "z"), [np.column_stack([t, truth, z])], "path")


if __name__ == "__main__":  # python -m gpnoise.apps.experiments: the window rules on the paper's example
    for scenario in (False, True):
        print("Constant-velocity target:" if scenario else "Constant scalar (the paper's example):")
        print(window_rules_example(moving=scenario), end="\n\n")
