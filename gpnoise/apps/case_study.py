"""The paper's SLAM case study, reproduced on TUM fr1_xyz and extended.

Kurtz & Lin fit an exponential-kernel GP (ML-II) to RGBDSLAM's position error on TUM
freiburg1_room and show its autocorrelation. Here, on the sister sequence freiburg1_xyz:

1. the error series and its ACF per axis against i.i.d. noise of the same variance (Fig. 2);
2. ML-II and NUTS fits of several kernel families, with the kernel comparison table;
3. the hyperparameters in physical units beside the paper's figures;
4. a real-noise filtering experiment: truth = ground-truth positions, measurement = truth +
   the real error (that is, the aligned SLAM estimate); the noise model is fitted on the first
   half and every filter runs on the second half with a constant-velocity model;
5. what each noise family does to the one-step predictive density, to the predictive ACF check
   and to the exact filter's calibration (:func:`model_checks`), oscillatory kernels included.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.optimize

from gpnoise import simulate
from gpnoise.data import ErrorSeries, fr1_xyz_error
from gpnoise.families.registry import family
from gpnoise.filters.api import filter as run_filter
from gpnoise.fit.ml2 import ML2Result
from gpnoise.series import acf, white_noise_band
from gpnoise.system import LinearGaussian, constant_velocity

__all__ = ["CASE_FAMILIES", "PAPER_LENGTHSCALE_STEPS", "PAPER_VARIANCE", "CaseStudy", "FieldFit",
           "FieldRow", "FilterRow", "ModelCheck", "UnitsRow", "acf_dips", "aliased_fits",
           "correlation_trough", "exact_filter_scores", "field_fit", "fit_accel_var", "format_comparison",
           "format_field", "format_filtering", "format_model_checks", "format_units", "model_checks",
           "physical_units", "position_scores", "real_noise_filtering", "run_case_study"]  # fmt: skip

#: The paper's ML-II fit on freiburg1_room (exponential kernel): sigma^2 and l in steps.
PAPER_VARIANCE = 1.2e-3
PAPER_LENGTHSCALE_STEPS = 135.0

CASE_FAMILIES = ("white", "exponential", "matern32", "matern52", "rbf")


@dataclass(frozen=True)
class UnitsRow:
    """A fitted kernel in physical units: variance (m^2), sigma (mm), lengthscale (s and steps)."""

    family: str
    variance_m2: float
    sigma_mm: float
    lengthscale_s: float
    lengthscale_steps: float
    white_sigma_mm: float


@dataclass(frozen=True)
class FilterRow:
    """A filter on the held-out half: position RMSE (mm), position NEES (3 for calibrated), 95% coverage."""

    label: str
    rmse_mm: float
    nees: float
    coverage95: float


@dataclass(frozen=True)
class ModelCheck:
    """One noise family on fr1_xyz, judged three ways.

    log_likelihood: ML-II on the whole error series; lpd_per_point: that divided by the observed
    values (the mean one-step predictive log density, nats); acf_p: (3,) the plug-in predictive
    ACF check's p-value per axis (x, y, z); rmse_mm, nees, coverage95: the exact filter on the
    held-out half, noise fitted on the first half (as :func:`real_noise_filtering`); params: the
    ML-II optimum on the whole series.
    """

    family: str
    params: dict
    log_likelihood: float
    lpd_per_point: float
    acf_p: np.ndarray
    rmse_mm: float
    nees: float
    coverage95: float


@dataclass(frozen=True)
class CaseStudy:
    """Everything the case study computes (see the module docstring)."""

    error: ErrorSeries
    acf: np.ndarray
    iid_acf: np.ndarray
    acf_band: float
    ml2: dict[str, ML2Result]
    comparison_ml2: object
    units: list[UnitsRow]
    posteriors: dict = field(default_factory=dict)
    comparison_nuts: object = None
    filtering: list[FilterRow] = field(default_factory=list)
    filtering_posterior: object = None
    accel_var: float = math.nan
    timings: dict[str, float] = field(default_factory=dict)


def physical_units(fit: ML2Result, median_dt: float) -> UnitsRow:
    params = fit.params
    variance = params.get("variance", math.nan) if fit.family != "white" else math.nan
    lengthscale = params.get("lengthscale", math.nan)
    white = params.get("white_variance", params["variance"] if fit.family == "white" else 0.0)
    return UnitsRow(
        family=fit.family,
        variance_m2=float(variance),
        sigma_mm=float(1e3 * math.sqrt(variance)) if math.isfinite(variance) else math.nan,
        lengthscale_s=float(lengthscale),
        lengthscale_steps=float(lengthscale / median_dt),
        white_sigma_mm=float(1e3 * math.sqrt(white)),
    )


def fit_accel_var(times: np.ndarray, z: np.ndarray, noise, start: np.ndarray) -> float:
    """Process-noise density q of the constant-velocity model by ML on (times, z) with the noise known."""

    def negative_log_likelihood(log_q: float) -> float:
        system = _system(times, math.exp(log_q), start)
        return -run_filter(system, z, times, noise=noise, method="augmented").log_likelihood

    best = scipy.optimize.minimize_scalar(negative_log_likelihood, bounds=(-12.0, 6.0), method="bounded")
    return float(math.exp(best.x))


def _system(times: np.ndarray, accel_var: float, start: np.ndarray) -> LinearGaussian:
    base = constant_velocity(np.diff(times), accel_var, dims=3)
    x0 = np.zeros(6)
    x0[0::2] = start
    p0 = np.diag(np.tile([1e-2, 1.0], 3))  # positions known to ~10 cm, velocities to ~1 m/s
    return LinearGaussian(F=base.F, H=base.H, Q=base.Q, x0=x0, P0=p0)


def position_scores(result, truth: np.ndarray) -> tuple[float, float, float]:
    """Position RMSE (mm), mean position NEES (dof 3), mean 95% coverage over the 3 axes."""
    positions = result.mean[:, 0::2]
    cov = result.cov[:, 0::2][:, :, 0::2]
    errors = positions - truth
    nees = np.einsum("ti,ti->t", errors, np.linalg.solve(cov, errors[..., None])[..., 0])
    half = 1.959963984540054 * np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    return (
        float(1e3 * np.sqrt(np.mean(np.sum(errors**2, axis=1)))),
        float(np.mean(nees)),
        float(np.mean(np.abs(errors) <= half)),
    )


def real_noise_filtering(
    series: ErrorSeries,
    fam_name: str = "exponential+white",
    posterior=None,
    split: float = 0.5,
    window_sizes: Sequence[int] = (2, 5),
    report: Callable[[str], None] | None = None,
) -> tuple[list[FilterRow], float]:
    """Fit the noise on the first part, filter the rest with every method; position scores."""
    from gpnoise.fit.ml2 import fit_ml2
    from gpnoise.propagation import filter_draws

    cut = int(split * series.t.size)
    train_t, test_t = series.t[:cut], series.t[cut:]
    fit = fit_ml2(series.error[:cut], train_t, fam_name)
    kernel = fit.kernel
    truth_train, truth_test = series.reference[:cut], series.reference[cut:]
    z_train = truth_train + series.error[:cut]
    z_test = truth_test + series.error[cut:]
    accel_var = fit_accel_var(train_t, z_train, kernel, z_train[0])
    system = _system(test_t, accel_var, z_test[0])
    regular_t = test_t[0] + np.median(np.diff(test_t)) * np.arange(test_t.size)
    rows = []
    runs = [("kalman (white)", "kalman", None, test_t)]
    runs += [(f"paper N={n}", "paper", n, test_t) for n in window_sizes]
    runs += [("paper full", "paper", None, test_t), ("paper-conditioned N=5", "paper_conditioned", 5, test_t)]
    runs += [("paper-conditioned full", "paper_conditioned", None, test_t)]
    runs += [("ar N=5 (regular-grid approx.)", "ar", 5, regular_t)]
    runs += [("exact (augmented, ML-II)", "augmented", None, test_t)]
    for label, method, window, times in runs:
        result = run_filter(system, z_test, times, noise=kernel, method=method, window=window)
        rows.append(FilterRow(label, *position_scores(result, truth_test)))
        if report:
            report(f"case study: filtered with {label}")
    if posterior is not None:
        mixture = filter_draws(system, z_test, test_t, fam_name, posterior, num_draws=200, random_seed=0).mixture()
        rows.append(FilterRow("exact, posterior mixture", *position_scores(mixture, truth_test)))
    return rows, accel_var


def exact_filter_scores(series: ErrorSeries, fam_name: str, split: float = 0.5) -> FilterRow:
    """The exact (augmented) filter on the held-out part, noise by ML-II on the first part."""
    from gpnoise.fit.ml2 import fit_ml2

    cut = int(split * series.t.size)
    fit = fit_ml2(series.error[:cut], series.t[:cut], fam_name)
    z_train = series.reference[:cut] + series.error[:cut]
    z_test = series.reference[cut:] + series.error[cut:]
    accel_var = fit_accel_var(series.t[:cut], z_train, fit.kernel, z_train[0])
    system = _system(series.t[cut:], accel_var, z_test[0])
    result = run_filter(system, z_test, series.t[cut:], noise=fit.kernel, method="augmented")
    return FilterRow(fam_name, *position_scores(result, series.reference[cut:]))


def model_checks(
    path: str | Path | None = None,
    families: Sequence[str] = ("exponential+white", "sho+white", "exponential*cosine+white", "matern32*cosine+white"),
    max_lag: int = 80,
    num_draws: int = 200,
    seed: int = 0,
) -> list[ModelCheck]:
    """Each family's ML-II fit on fr1_xyz: one-step predictive density, ACF check, filter calibration.

    The ACF check is the plug-in predictive check of :func:`gpnoise.fit.checks.acf_check` (``max_lag``
    lags, ``num_draws`` simulated series); the filter is :func:`exact_filter_scores` on the series
    aligned on its first half only (no leak of the held-out half through the alignment).
    """
    import warnings

    from gpnoise.errors import AliasingWarning, LengthscaleWarning
    from gpnoise.fit.checks import acf_check
    from gpnoise.fit.ml2 import fit_ml2

    series = fr1_xyz_error(path)
    held_out = fr1_xyz_error(path, align_fraction=0.5)
    observed = int(np.sum(~np.isnan(series.error)))
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LengthscaleWarning)
        warnings.simplefilter("ignore", AliasingWarning)  # reported beside the table (:func:`aliased_fits`)
        for name in families:
            fit = fit_ml2(series.error, series.t, name)
            check = acf_check(fit, series.error, series.t, max_lag=max_lag, num_draws=num_draws, rng=seed)
            scores = exact_filter_scores(held_out, name)
            rows.append(ModelCheck(name, dict(fit.params), fit.log_likelihood, fit.log_likelihood / observed,
                                   check.p_value,
                                   scores.rmse_mm, scores.nees, scores.coverage95))  # fmt: skip
    return rows


def aliased_fits(rows: Sequence[ModelCheck], times: np.ndarray) -> list[str]:
    """The fits whose oscillation is above the Nyquist frequency pi / gap of the median gap of ``times``
    (:class:`gpnoise.errors.AliasingWarning`), each as "family param f rad/s"."""
    from gpnoise.fit.ml2 import oscillation_frequencies

    nyquist = math.pi / float(np.median(np.diff(times)))
    return [f"{row.family} {name} {frequency:.0f} rad/s" for row in rows
            for name, frequency in oscillation_frequencies(family(row.family, dims=3), row.params).items()
            if frequency > nyquist]  # fmt: skip


def correlation_trough(row: ModelCheck, max_lag_s: float = 10.0) -> float:
    """The lowest correlation a fitted family's colored part reaches over lags up to ``max_lag_s``
    (about 0 for a fit whose oscillation ML-II sent to a non-oscillating limit)."""
    fam = family(row.family, dims=3)
    lags = np.linspace(1e-3, max_lag_s, 4000)
    colored = fam.covariance({name: np.array([value]) for name, value in row.params.items()}, lags)[0]
    return float(np.min(colored)) / float(colored[0])


def acf_dips(series: ErrorSeries, max_lag: int = 80) -> tuple[np.ndarray, np.ndarray]:
    """(depth (3,), lag in seconds (3,)) of the error's sample ACF minimum per axis over ``max_lag`` lags."""
    values = acf(series.error, max_lag)[1:]
    return np.nanmin(values, axis=0), (np.nanargmin(values, axis=0) + 1) * float(np.median(np.diff(series.t)))


def format_model_checks(rows: Sequence[ModelCheck], level: float = 0.05) -> str:
    """A Markdown table of :func:`model_checks` and a verdict on the ACF check at ``level``."""
    lines = [
        "| family | ML-II log p | per point (nats) | ACF check p (x / y / z) | RMSE (mm) | NEES (3 ideal) "
        "| 95% coverage |",
        "|---|---:|---:|---|---:|---:|---:|",
    ]
    for row in rows:
        p_text = " / ".join(f"{p:.2f}" for p in row.acf_p)
        lines.append(f"| {row.family} | {row.log_likelihood:.1f} | {row.lpd_per_point:.4f} | {p_text} "
                     f"| {row.rmse_mm:.2f} | {row.nees:.2f} | {row.coverage95:.3f} |")  # fmt: skip
    passing = [row.family for row in rows if np.all(row.acf_p >= level)]
    verdict = (f"No family passes the ACF check on every axis (p >= {level:g})." if not passing
               else f"Passing the ACF check on every axis (p >= {level:g}): {', '.join(passing)}.")  # fmt: skip
    return "\n".join([*lines, "", verdict])


def run_case_study(
    path: str | Path | None = None,
    families: Sequence[str] = CASE_FAMILIES,
    nuts: bool = True,
    draws: int = 1000,
    tune: int = 1000,
    max_lag: int = 60,
    seed: int = 0,
    report: Callable[[str], None] | None = None,
    nuts_families: Sequence[str] | None = None,
    sampler: str = "pymc",
    retries: int = 0,
    max_draws: int = 2000,
    nuts_top: int | None = None,
) -> CaseStudy:
    """The whole case study on fr1_xyz (InputError when the data cannot be found).

    ``families`` are fitted as given and with a white nugget ("+white"); NUTS is run for the
    exact state-space families among them, or for ``nuts_families`` when given (approximate forms
    only then: rbf+white takes about 4.5 minutes at 4 chains x (1000 + 1000) here, ``benchmarks/nuts_rbf_fr1.py``),
    with ``sampler`` ("pymc" or "nutpie", see :func:`gpnoise.fit_posterior`). A posterior that has not
    converged is sampled up to ``retries`` more times, longer (at most ``max_draws`` a chain) or with more
    chains (see :func:`gpnoise.fit_posterior`). ``nuts_top`` keeps NUTS for the first ``nuts_top`` of those by
    their ML-II log-likelihood (families without an ML-II fit here rank last).
    """
    import warnings

    from gpnoise.comparison import table_from_pointwise
    from gpnoise.errors import LengthscaleWarning
    from gpnoise.fit.ml2 import fit_ml2

    say = report or (lambda text: None)
    timings = {}
    series = fr1_xyz_error(path)
    values, times = series.error, series.t
    median_dt = float(np.median(np.diff(times)))
    data_acf = acf(values, max_lag)
    iid = simulate.noise(family("white").kernel({"variance": 1.0}), times, 3, rng=seed) * values.std(axis=0)
    names = []
    for name in families:
        names += [name] if name == "white" else [name, f"{name}+white"]
    start = time.perf_counter()
    fits = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LengthscaleWarning)
        for name in names:
            began = time.perf_counter()
            fits[name] = fit_ml2(values, times, name)
            say(f"case study: ML-II {name}: log-likelihood {fits[name].log_likelihood:.1f} "
                f"({time.perf_counter() - began:.1f} s)")  # fmt: skip
    timings["ml2"] = time.perf_counter() - start
    observed = ~np.isnan(values)
    table = table_from_pointwise(
        {n: f.log_pred[observed] for n, f in fits.items()}, {n: float(len(f.params)) for n, f in fits.items()}
    )
    units = [physical_units(fit, median_dt) for fit in fits.values()]
    posteriors, nuts_table = {}, None
    if nuts:
        import arviz as az

        from gpnoise.fit.posterior import fit_posterior

        start = time.perf_counter()

        def exact(name: str) -> bool:  # an exact O(T) form (the approximate ones cost minutes each here)
            fam = family(name, dims=values.shape[1])
            return fam.is_state_space and fam.approximation is None

        candidates = list(nuts_families) if nuts_families is not None else [name for name in names if exact(name)]
        if nuts_top is not None:
            ranked = sorted(candidates, key=lambda name: -fits[name].log_likelihood if name in fits else np.inf)
            candidates = ranked[:nuts_top]
        for name in candidates:
            say(f"case study: NUTS {name} ...")
            began = time.perf_counter()
            posteriors[name] = fit_posterior(values, times, name, draws=draws, tune=tune, chains=4, random_seed=seed,
                                             sampler=sampler, retries=retries, max_draws=max_draws,
                                             report=lambda text: say(f"case study: {text}"))  # fmt: skip
            say(f"case study: NUTS {name}: {time.perf_counter() - began:.1f} s")
        timings["nuts"] = time.perf_counter() - start
        with warnings.catch_warnings():  # not hidden: the table's diag_elpd column counts the high k's
            warnings.filterwarnings("ignore", message="Estimated shape parameter of Pareto", category=UserWarning)
            nuts_table = az.compare(posteriors, round_to="none")
    best = str(table.index[0])
    start = time.perf_counter()
    # The filtering experiment trains on the first half: align on that half only, so the test
    # half does not leak into training through the alignment.
    held_out = fr1_xyz_error(path, align_fraction=0.5)
    posterior = None
    best_family = family(best, dims=values.shape[1])
    if nuts and best_family.is_state_space and best_family.approximation is None:
        from gpnoise.fit.posterior import fit_posterior

        cut = int(0.5 * held_out.t.size)
        train = (held_out.error[:cut], held_out.t[:cut])
        posterior = fit_posterior(*train, best, draws=draws, tune=tune, chains=4, random_seed=seed, sampler=sampler)
    filtering, accel_var = real_noise_filtering(held_out, best, posterior, split=0.5, report=say)
    timings["filtering"] = time.perf_counter() - start
    return CaseStudy(
        error=series,
        acf=data_acf,
        iid_acf=acf(iid, max_lag),
        acf_band=white_noise_band(times.size),
        ml2=fits,
        comparison_ml2=table,
        units=units,
        posteriors=posteriors,
        comparison_nuts=nuts_table,
        filtering=filtering,
        filtering_posterior=posterior,
        accel_var=accel_var,
        timings=timings,
    )


def format_units(rows: Sequence[UnitsRow]) -> str:
    lines = [
        "| family | variance (m^2) | sigma (mm) | lengthscale (s) | lengthscale (steps) | white sigma (mm) |",
        "|---|---:|---:|---:|---:|---:|",
    ]

    def cell(value: float, spec: str) -> str:
        return "-" if not math.isfinite(value) else format(value, spec)

    for r in rows:
        lines.append(
            f"| {r.family} | {cell(r.variance_m2, '.3g')} | {cell(r.sigma_mm, '.2f')} | "
            f"{cell(r.lengthscale_s, '.3g')} | {cell(r.lengthscale_steps, '.3g')} | {cell(r.white_sigma_mm, '.2f')} |"
        )
    lines.append(
        f"| paper, fr1_room, exponential (ML-II) | {PAPER_VARIANCE:.3g} | {1e3 * math.sqrt(PAPER_VARIANCE):.1f} "
        f"| - | {PAPER_LENGTHSCALE_STEPS:.0f} | - |"
    )
    return "\n".join(lines)


def format_filtering(rows: Sequence[FilterRow]) -> str:
    lines = ["| filter | position RMSE (mm) | position NEES (3 if calibrated) | 95% coverage |", "|---|---:|---:|---:|"]
    lines += [f"| {r.label} | {r.rmse_mm:.2f} | {r.nees:.2f} | {r.coverage95:.3f} |" for r in rows]
    return "\n".join(lines)


def format_comparison(table, psis: bool = True) -> str:
    """A comparison table in Markdown; with PSIS-LOO (``psis``), its diagnostic column too (how many
    observations have a Pareto k above the threshold: their LOO estimate is unreliable; an ML-II table
    carries the column, all False, only to match ArviZ's layout). A family fitted through an
    approximate state-space form says so beside its name."""
    from gpnoise.families.registry import approximation_of

    diagnosed = psis and "diag_elpd" in table.columns
    lines = ["| kernel | elpd | elpd_diff | dse | weight |" + (" PSIS diagnostic |" if diagnosed else ""),
             "|---|---:|---:|---:|---:|" + ("---|" if diagnosed else "")]  # fmt: skip
    for name, row in table.iterrows():
        approximation = approximation_of(name)
        label = f"{name} (approximation: {approximation})" if approximation else name
        line = f"| {label} | {row['elpd']:.1f} | {row['elpd_diff']:.1f} | {row['dse']:.1f} | {row['weight']:.3f} |"
        if diagnosed:
            flag = row["diag_elpd"]
            line += f" {flag if isinstance(flag, str) and flag else 'every k below the threshold'} |"
        lines.append(line)
    return "\n".join(lines)


@dataclass(frozen=True)
class FieldRow:
    """One way of getting the noise (and motion) parameters for the field half, scored there.

    params: the family's noise parameters and accel_var (the fit's point: ML-II optimum or
    posterior means); rmse_mm, nees, coverage95 of the filter on the field half (the posterior
    row's filter is the mixture over its draws); seconds: the fit's wall time.
    """

    label: str
    params: dict
    rmse_mm: float
    nees: float
    coverage95: float
    seconds: float


@dataclass(frozen=True)
class FieldFit:
    """Calibrate on the first half (ground truth), deploy on the second from measurements alone.

    rows: ML-II from z alone; NUTS from z with the calibration prior (posterior propagated);
    NUTS from z with the default priors (no calibration); the reference fitted on the field
    half's own noise series. warnings: what fit_ml2 said from z alone. correlation:
    corr(log variance, log accel_var) in the calibrated field posterior. divergences: of
    the two field NUTS runs (calibrated, default). posterior, uncalibrated: their DataTrees; calibration: the
    calibration half's posterior (the DataTree its prior comes from).
    """

    family: str
    calibration_steps: int
    field_steps: int
    widen: float
    rows: list[FieldRow]
    warnings: list[str]
    correlation: float
    divergences: tuple[int, int]
    posterior: object
    uncalibrated: object
    calibration: object = None


def field_fit(
    series: ErrorSeries | None = None,
    fam_name: str = "exponential+white",
    draws: int = 1000,
    tune: int = 1000,
    chains: int = 4,
    widen: float = 1.0,
    num_draws: int = 500,
    seed: int = 1,
    report: Callable[[str], None] | None = None,
) -> FieldFit:
    """The calibrate-then-deploy workflow on fr1_xyz (constant-velocity motion).

    The first half is the calibration run: its noise series v = estimate - truth gets a NUTS
    posterior, which becomes the prior (:func:`gpnoise.fit.posterior.calibration_priors`, widened
    ``widen`` x) of a field fit on the second half from the measurements z alone. Every row's
    filter is the fit's own model (:func:`gpnoise.fit.likelihood.measurement_system`); the
    posterior rows propagate ``num_draws`` draws of noise and motion together.
    """
    import warnings

    from gpnoise.fit.ml2 import fit_ml2
    from gpnoise.fit.posterior import calibration_priors, fit_posterior
    from gpnoise.propagation import filter_draws

    say = report or (lambda text: None)
    series = series if series is not None else fr1_xyz_error()
    cut = series.t.size // 2
    calib_t, field_t = series.t[:cut], series.t[cut:] - series.t[cut]
    field_v, field_truth = series.error[cut:], series.reference[cut:]
    field_z = field_truth + field_v
    fam = family(fam_name, "constant_velocity")
    names = fam.param_names

    def scores(params) -> tuple[float, float, float]:
        if not isinstance(params, dict):  # a posterior: the mixture over its draws
            run = filter_draws(None, field_z, field_t, fam_name, params, num_draws=num_draws, random_seed=seed)
            return position_scores(run.mixture(), field_truth)
        point = {name: np.array([params[name]]) for name in names}
        return position_scores(filter_draws(None, field_z, field_t, fam, point).result.member(0), field_truth)

    rows = []

    def add(label: str, params, seconds: float, point: dict) -> None:
        rows.append(FieldRow(label, point, *scores(params), seconds))
        say(f"field fit: {label}: {seconds:.1f} s")

    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ml = fit_ml2(field_z, field_t, fam_name, system="constant_velocity")
    add("ML-II from z alone", dict(ml.params), time.perf_counter() - start, dict(ml.params))

    def means(tree) -> dict:
        return {name: float(tree["posterior"][name].mean()) for name in names}

    start = time.perf_counter()
    calibration = fit_posterior(series.error[:cut], calib_t, fam_name, draws=draws, tune=tune, chains=chains,
                                random_seed=seed)  # fmt: skip
    priors = calibration_priors(calibration, widen=widen)
    field = fit_posterior(field_z, field_t, fam_name, system="constant_velocity", priors=priors, draws=draws,
                          tune=tune, chains=chains, random_seed=seed + 1)  # fmt: skip
    label = "NUTS from z, calibration prior" + (f" (widened {widen:g}x)" if widen != 1.0 else "")
    add(label, field, time.perf_counter() - start, means(field))

    start = time.perf_counter()
    default = fit_posterior(field_z, field_t, fam_name, system="constant_velocity", draws=draws, tune=tune,
                            chains=chains, random_seed=seed + 2)  # fmt: skip
    add("NUTS from z, default priors", default, time.perf_counter() - start, means(default))

    start = time.perf_counter()
    reference = fit_ml2(field_v, field_t, fam.name)  # the same family, fitted where the truth is known
    noise = {name: np.array([reference.params[name]]) for name in fam.noise_names}

    def negative_log_likelihood(log_q: float) -> float:
        point = {**noise, "accel_var": np.array([math.exp(log_q)])}
        return -float(filter_draws(None, field_z, field_t, fam, point).log_likelihood[0])

    best = scipy.optimize.minimize_scalar(negative_log_likelihood, bounds=(-12.0, 6.0), method="bounded")
    point = {**reference.params, "accel_var": float(math.exp(best.x))}
    add("reference: noise series (truth) + ML accel_var", point, time.perf_counter() - start, point)

    posterior = field["posterior"]
    log_var, log_q = np.log(posterior["variance"].values.ravel()), np.log(posterior["accel_var"].values.ravel())
    divergences = tuple(int(tree["sample_stats"]["diverging"].sum()) for tree in (field, default))
    return FieldFit(fam_name, cut, series.t.size - cut, widen, rows,
                    [f"{type(w.message).__name__}: {w.message}" for w in caught],
                    float(np.corrcoef(log_var, log_q)[0, 1]), divergences, field, default, calibration)  # fmt: skip


def format_field(fit: FieldFit) -> str:
    """The field-fit rows as a Markdown table."""
    lines = ["| fit | variance (m^2) | lengthscale (s) | white (m^2) | accel_var (m^2/s^3) | RMSE (mm) | NEES | "
             "95% coverage | time (s) |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for row in fit.rows:
        p = row.params
        white = p.get("white_variance", 0.0)
        lines.append(f"| {row.label} | {p['variance']:.3g} | {p['lengthscale']:.3g} | {white:.3g} "
                     f"| {p['accel_var']:.3g} | {row.rmse_mm:.2f} | {row.nees:.2f} | {row.coverage95:.3f} | "
                     f"{row.seconds:.1f} |")  # fmt: skip
    return "\n".join(lines)
