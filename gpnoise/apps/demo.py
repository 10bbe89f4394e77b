"""`gpnoise demo`: the whole story end to end, as figures, a Markdown report and its HTML copy.

1. The paper's simulated example (needs nothing downloaded): the noise's ACF, every filter
   on one run (the paper's Fig. 3, with the exact filter beside it), and RMSE / NEES /
   coverage over many seeds, for the constant and the moving target.
2. The real fr1_xyz case, when its data is found: the error's ACF (Fig. 2), the actual error
   beside GP and i.i.d. samples (Fig. 1), the kernel comparison (ML-II and NUTS), a
   posterior trace, hyperparameters in physical units, and the real-noise filtering table.

Each stage says when it starts and how long it took (stderr, and a table at the end of the
report); ``report.html`` beside ``report.md`` embeds every figure and opens offline.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from gpnoise import diagnostics, simulate
from gpnoise._io import replace_atomically, write_atomically
from gpnoise.apps import plot
from gpnoise.apps.experiments import PAPER_FILTERS, FilterScores, format_table, paper_example_scores, paper_system
from gpnoise.apps.report import markdown_to_html
from gpnoise.budget import FLOPS, require
from gpnoise.errors import AliasingWarning, InputError, LengthscaleWarning, LooReliabilityWarning
from gpnoise.filters.api import filter as run_filter
from gpnoise.kernels import Matern32, White
from gpnoise.validation import check_integer

__all__ = ["CHECK_FAMILIES", "DEMO_SAMPLER", "FULL_ONLY", "MODES", "NUTS_FAMILIES", "NUTS_TOP", "REAL_FAMILIES",
           "STACKED", "Stages", "real_section", "run_demo", "simulated_section"]  # fmt: skip

NUTS_FAMILIES = ("exponential+white", "matern32+white", "matern52+white", "sho+white", "exponential*cosine+white",
                 "matern32*cosine+white", "rbf+white", "scaled:exponential+white",
                 "scaled:exponential*cosine+white", "icm:exponential+white")  # fmt: skip
#: Families only ``--full`` samples (minutes each here: benchmarks/nuts_left_out_fr1.py and fr1_coregional.py
#: --nuts measure them), and the one whose chains it stacks (gpnoise.stack_chains) rather than pools: the
#: periodic's period posterior is a comb of separated modes, each chain settling on one.
FULL_ONLY = ("scaled:sho+white", "icm:exponential*cosine+white", "lmc:exponential+exponential+white",
             "lmc:exponential+sho+white", "quasiperiodic+white", "rationalquadratic+white")  # fmt: skip
STACKED = "periodic+white"
#: The runs of the demo: "default" samples NUTS for the NUTS_TOP families that ML-II ranks first among
#: NUTS_FAMILIES (the winner and its closest rivals), "quick" the same with shorter chains, "full" every family.
MODES = ("default", "quick", "full")
NUTS_TOP = 3
#: NUTS draws (and as many tuning steps) per chain. A posterior that has not converged (r_hat >= 1.01 or bulk
#: ESS < 400) is sampled again, up to RETRIES more times by default and FULL_RETRIES with --full (never with
#: --quick): longer, sized from its ESS per chain (at most MAX_DRAWS, FULL_MAX_DRAWS), or with four more chains
#: pooled with it when its chains were long enough (gpnoise.fit_posterior's retries).
DEMO_DRAWS, QUICK_DRAWS, RETRIES, MAX_DRAWS, FULL_RETRIES, FULL_MAX_DRAWS = 300, 100, 1, 2000, 4, 4000
#: The demo's NUTS: nutpie's low-rank mass matrix follows the SHO's w0-Q ridge, where PyMC's diagonal one
#: took 42 leapfrog steps per draw against nutpie's 10 (fr1_xyz, 2 chains x 600, one run).
DEMO_SAMPLER = "nutpie"
#: The families the real section fits by ML-II (each also with "+white").
REAL_FAMILIES = ("white", "exponential", "matern32", "matern52", "sho", "exponential*cosine", "matern32*cosine", "rbf")
#: The families judged by the one-step density, the ACF check and the filter's calibration.
CHECK_FAMILIES = ("exponential+white", "matern32+white", "sho+white", "exponential*cosine+white",
                  "matern32*cosine+white", "scaled:exponential+white", "scaled:sho+white",
                  "scaled:exponential*cosine+white", "icm:exponential+white",
                  "icm:exponential*cosine+white", "lmc:exponential+exponential+white",
                  "lmc:exponential+sho+white")  # fmt: skip


class Stages:
    """Progress per stage: ``with stages("name"):`` says when it starts and how long it took."""

    def __init__(self, say: Callable[[str], None]):
        self.say = say
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        self.say(f"gpnoise demo: {name} ...")
        start = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - start
        self.say(f"gpnoise demo: {name}: done in {self.seconds[name]:.1f} s")

    def table(self) -> str:
        """A Markdown table of the stages' wall times, in the order they ran."""
        rows = [f"| {name} | {seconds:.1f} |" for name, seconds in self.seconds.items()]
        return "\n".join(["| stage | wall time (s) |", "|---|---:|", *rows])


def _figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (7.0, 3.6)):
    import matplotlib.pyplot as plt

    return plt.subplots(rows, cols, figsize=size, layout="constrained", squeeze=False)


def _save(figure, out: Path, name: str) -> str:
    import matplotlib.pyplot as plt

    replace_atomically(out / name, lambda path: figure.savefig(path, dpi=110, format="png"), "--out")
    plt.close(figure)
    return name


def simulated_section(out: Path, seeds: int, stages: Stages) -> str:
    with stages("simulated: the noise's ACF and one run of every filter"):
        lines = _one_run_figures(out)
    scores = {}
    for title, moving in (("Constant scalar (the paper's example)", False), ("Constant-velocity target", True)):
        with stages(f"simulated: {title.lower()}, {seeds} seeds"):
            scores[moving] = paper_example_scores(seeds=range(seeds), moving=moving)
        lines += [f"### {title}, {seeds} seeds", "", format_table(scores[moving].rows()), ""]
    with stages(f"simulated: NEES and MSE over time, {seeds} seeds (the paper's example's runs)"):
        lines += _over_time(out, scores[False])
    return "\n".join(lines)


def _one_run_figures(out: Path) -> list[str]:
    kernel = Matern32(variance=1.0, lengthscale=5.0)
    lines = ["## 1. The paper's simulated example", ""]
    # ACF of the noise model against white noise.
    long_t = np.arange(2000.0)
    noise = simulate.noise(kernel, long_t, 1, rng=1)
    iid = simulate.noise(White(1.0), long_t, 1, rng=2)
    figure, axes = _figure(1, 2, (9.0, 3.4))
    plot.plot_acf(noise, 30, ax=axes[0, 0], label="Matern-3/2 l=5")
    plot.plot_acf(iid, 30, ax=axes[0, 1], label="i.i.d.")
    axes[0, 0].set_title("GP noise (Matern-3/2, lengthscale 5 steps)")
    axes[0, 1].set_title("white noise of the same variance")
    name = _save(figure, out, "acf_simulated.png")
    lines += [
        f"![ACF of simulated noise]({name})",
        "",
        "GP noise stays correlated for many steps; white noise drops inside the band at lag 1.",
        "",
    ]
    # Every filter on one run (the paper's Fig. 3).
    system = paper_system()
    times = np.arange(100.0)
    run = simulate.trajectory(system, times, kernel, rng=7)
    figure, axes = _figure(2, 4, (14.0, 5.6))
    for ax, (label, method, window) in zip(axes.ravel(), PAPER_FILTERS, strict=True):
        result = run_filter(system, run.z, times, noise=kernel, method=method, window=window)
        colour = plot.method_style(method)["color"]
        plot.plot_filter(result, times, truth=run.states[:, 0], z=run.z, ax=ax, label=label, color=colour)
        ax.set_title(label)
        ax.get_legend().remove()
    axes[0, 0].legend(fontsize="x-small", loc="upper right")
    name = _save(figure, out, "filters_paper_example.png")
    lines += [
        f"![Every filter on one run]({name})",
        "",
        "One run of the paper's example: the white Kalman filter and both readings of the paper's filter "
        "('paper': the '+' in L_t as printed; 'paper-conditioned': the '-' of conditioning) chase the "
        "correlated measurements; the exact filter's band covers the truth.",
        "",
    ]
    return lines


def _over_time(out: Path, scores: FilterScores) -> list[str]:
    """The paper's example's NEES and MSE at each step, averaged over its runs (``scores``)."""
    nees = {label: scores.nees[label].mean(axis=0) for label in scores.labels}
    mse = {label: scores.sq_err[label].mean(axis=0) for label in scores.labels}
    seeds = scores.nees[scores.labels[0]].shape[0]
    figure, axes = _figure(1, 2, (13.0, 3.8))
    plot.plot_nees(nees, 1, ax=axes[0, 0], band=diagnostics.chi2_band(1, seeds))
    axes[0, 0].set_title(f"mean NEES over {seeds} runs (1 when calibrated)")
    for label, values in mse.items():
        axes[0, 1].plot(values, label=label, linewidth=1.0, **plot.method_style(label))
    axes[0, 1].set(yscale="log", xlabel="step", ylabel="MSE of the estimate", title=f"MSE over {seeds} runs")
    name = _save(figure, out, "nees_paper_example.png")
    final = {label: values[-1] for label, values in mse.items()}
    return [
        f"![NEES and MSE over time]({name})",
        "",
        "Averaged over runs, only the exact filter (and the AR window) stays inside the chi-square band "
        "of a calibrated filter. At the last step the MSE is "
        + ", ".join(f"{label} {value:.3f}" for label, value in final.items())
        + (
            ": the paper's filter, in either reading, ends less accurate than the white Kalman filter."
            if all(final[label] > final["kalman (white)"] for label in final if label.startswith("paper"))
            else "."
        ),
        "",
    ]


def real_section(out: Path, data: str | Path | None, mode: str, stages: Stages) -> str:
    from gpnoise.apps.case_study import run_case_study

    draws = QUICK_DRAWS if mode == "quick" else DEMO_DRAWS
    full = mode == "full"
    sampled = "every family but " + STACKED if full else f"the {NUTS_TOP} families ML-II ranks first"
    stage = f"real data: ML-II fits of every family, NUTS for {sampled}, real-noise filtering ({draws} + {draws} draws)"
    with stages(stage), warnings.catch_warnings():
        warnings.simplefilter("ignore", LengthscaleWarning)
        warnings.simplefilter("ignore", AliasingWarning)  # the checks section names the aliased fits
        study = run_case_study(
            data,
            families=REAL_FAMILIES,
            nuts=True,
            draws=draws,
            tune=draws,
            nuts_families=NUTS_FAMILIES + FULL_ONLY if full else NUTS_FAMILIES,
            nuts_top=None if full else NUTS_TOP,
            report=stages.say,
            sampler=DEMO_SAMPLER,
            retries={"quick": 0, "default": RETRIES, "full": FULL_RETRIES}[mode],
            max_draws=FULL_MAX_DRAWS if full else MAX_DRAWS,
        )
    stacked = None
    if full:
        with stages(f"real data: NUTS for {STACKED}, its chains stacked"):
            stacked = _stacked(study, draws)
    with stages("real data: figures and tables"):
        text = _real_figures(out, study, mode, stacked)
    with stages("real data: one-step density, ACF check and filter calibration per family"):
        text += "\n" + _checks_section(data, 100 if mode == "quick" else 200)
    if not full:
        return text
    with stages(f"real data: calibrate on the first half, fit the second from measurements ({draws} + {draws} draws)"):
        return text + "\n" + _field_section(out, study.error, draws)


def _stacked(study, draws: int):
    """The STACKED family's NUTS on the whole fr1_xyz error series, its chains weighted by stacking."""
    from gpnoise.fit.posterior import fit_posterior
    from gpnoise.fit.stacking import stack_chains

    series = study.error
    tree = fit_posterior(series.error, series.t, STACKED, draws=draws, tune=draws, chains=4, random_seed=0,
                         sampler=DEMO_SAMPLER)  # fmt: skip
    with warnings.catch_warnings():  # the report gives each chain's count of unreliable Pareto k's instead
        warnings.simplefilter("ignore", LooReliabilityWarning)
        return stack_chains(tree)


def _checks_section(data, num_draws: int) -> str:
    from gpnoise import data as gpnoise_data
    from gpnoise.apps.case_study import acf_dips, aliased_fits, correlation_trough, format_model_checks, model_checks

    rows = model_checks(data, CHECK_FAMILIES, num_draws=num_draws)
    by_name = {row.family: row for row in rows}
    base = by_name["exponential+white"]
    gains = ", ".join(f"{row.family} {row.log_likelihood - base.log_likelihood:+.1f}" for row in rows[1:])
    series = gpnoise_data.fr1_xyz_error(data)
    data_min, dip_s = acf_dips(series)
    troughs = [f"{row.family} {correlation_trough(row):+.3f}" for row in rows]
    rms_mm = 1e3 * np.sqrt(np.nanmean(series.error**2, axis=0))
    aliased = aliased_fits(rows, series.t)
    nyquist = np.pi / float(np.median(np.diff(series.t)))
    alias_note = (f" Fits that oscillate above the Nyquist frequency of the median gap ({nyquist:.0f} rad/s), "
                  f"told apart from their aliases only by the times' jitter: {', '.join(aliased)}."
                  if aliased else "")  # fmt: skip
    return "\n".join([
        "### Oscillatory kernels, the ACF check and the filter's calibration (ML-II)",
        "",
        f"The error's ACF dips below zero, deepest at {' / '.join(f'{s:.2f}' for s in dip_s)} s (x / y / z), which "
        "no Matern can do; the SHO and the Matern x cosine kernels can. Its scale differs by axis too (rms "
        f"{' / '.join(f'{r:.1f}' for r in rms_mm)} mm), which the "
        "scaled models (\"scaled:\": one variance and white variance per axis, the shape shared) follow; the "
        "coregionalised ones correlate the axes too (\"icm:\": one covariance B across the axes; \"lmc:\": two "
        "latent kernels, each with its own B_q). "
        "Each family below is fitted by ML-II on the whole series (log p, and per "
        f"observed value), checked by the plug-in predictive ACF check over 80 lags ({num_draws} simulated "
        "series; p near 0 rejects), and used by the exact filter on the held-out half (noise fitted on the first).",
        "",
        format_model_checks(rows),
        "",
        f"Log-likelihood against exponential+white: {gains} nats. The deepest correlation each fit reaches "
        f"(its colored part, lags to 10 s): {', '.join(troughs)}; the data's ACF reaches "
        f"{' / '.join(f'{value:+.2f}' for value in data_min)} (x / y / z, 80 lags).{alias_note}",
        "",
    ])  # fmt: skip


def _field_section(out: Path, series, draws: int) -> str:
    from gpnoise.apps.case_study import field_fit, format_field

    fit = field_fit(series, draws=draws, tune=draws)
    figure, axes = _figure(1, 2, (10.0, 3.8))
    plot.plot_pair(fit.posterior, "variance", "accel_var", ax=axes[0, 0])
    plot.plot_pair(fit.uncalibrated, "variance", "accel_var", ax=axes[0, 1])
    axes[0, 0].set_title("calibration prior: " + axes[0, 0].get_title(), fontsize=9)
    axes[0, 1].set_title("default priors: " + axes[0, 1].get_title(), fontsize=9)
    name = _save(figure, out, "field_pair_fr1_xyz.png")
    ml2, calibrated, default, reference = fit.rows
    # The verdicts follow the numbers of this run, not those of the run the text was written from.
    default_verdict = "does no better" if default.coverage95 <= ml2.coverage95 + 0.05 else "does better"
    variance = default.params["variance"]
    ridge = (f"Without it the posterior sits on the ridge of small noise and fast motion that ML-II found (noise "
             f"variance {variance:.2g} m^2)." if variance < 0.5 * reference.params["variance"]
             else f"Without it the posterior's noise variance is {variance:.2g} m^2.")  # fmt: skip
    lines = [
        "## 3. Without ground truth: calibrate once, fit the field run from measurements",
        "",
        f"The first half ({fit.calibration_steps} poses) is a calibration run: its noise series "
        "(estimate - truth) gets a NUTS posterior, which becomes the prior of the noise parameters for the "
        f"second half ({fit.field_steps} poses), fitted from the measurements z alone (constant-velocity motion, "
        f"{fit.family}; noise and accel_var together). The posterior rows' filters are the mixtures over "
        "posterior draws of both. The last row uses the field half's truth and is the reference.",
        "",
        format_field(fit),
        "",
        f"From z alone, slow correlated noise and motion are nearly unidentifiable: ML-II puts the noise variance "
        f"at {ml2.params['variance']:.2g} m^2 against the reference {reference.params['variance']:.2g}, and its band "
        f"covers the truth {ml2.coverage95:.0%} of the time"
        + (f" (it warns: {fit.warnings[0].split(':', 1)[0]})" if fit.warnings else "")
        + f"; the default-prior posterior {default_verdict} ({default.coverage95:.0%}, {fit.divergences[1]} "
        f"divergences). With the calibration prior the coverage is {calibrated.coverage95:.0%}.",
        "",
        " ".join(
            _posterior_verdict(label, tree)
            for label, tree in (
                ("The calibration posterior (the noise series of the first half)", fit.calibration),
                ("The field posterior with the calibration prior", fit.posterior),
                ("With the default priors", fit.uncalibrated),
            )
        ),
        "",
        f"![Noise variance against accel_var in the field posteriors]({name})",
        "",
        f"Posterior correlation of log variance and log accel_var with the calibration prior: {fit.correlation:+.2f}. "
        + ridge,
        "",
    ]
    return "\n".join(lines)


def _real_figures(out: Path, study, mode: str, stacked) -> str:
    import arviz as az

    from gpnoise.apps.case_study import format_comparison, format_filtering, format_units

    series = study.error
    median_dt = float(np.median(np.diff(series.t)))
    lines = [
        "## 2. Real noise: RGBDSLAM on TUM fr1_xyz",
        "",
        f"{series.t.size} associated poses, SE(3)-aligned; position RMSE "
        f"{1e3 * np.sqrt(np.mean(np.sum(series.error**2, axis=1))):.2f} mm.",
        "",
    ]
    figure, axes = _figure(1, 2, (10.0, 3.6))
    plot.plot_acf(series.error, 60, ax=axes[0, 0], dt=median_dt)
    iid = simulate.noise(White(1.0), series.t, 3, rng=3) * series.error.std(axis=0)
    plot.plot_acf(iid, 60, ax=axes[0, 1], dt=median_dt)
    axes[0, 0].set_title("RGBDSLAM position error (paper Fig. 2a)")
    axes[0, 1].set_title("i.i.d. Gaussian of the same variance (Fig. 2b)")
    name = _save(figure, out, "acf_fr1_xyz.png")
    lines += [
        f"![ACF of the real error]({name})",
        "",
        "The real error is strongly autocorrelated; i.i.d. noise is not. Lag-1 autocorrelation "
        + " / ".join(f"{value:.2f}" for value in study.acf[1])
        + " (x / y / z), lag 10 "
        + " / ".join(f"{value:.2f}" for value in study.acf[10])
        + f", against a white-noise band of +-{study.acf_band:.2f}.",
        "",
    ]
    best = str(study.comparison_ml2.index[0])
    gp_fit, white_fit = study.ml2[best], study.ml2["white"]
    figure, axes = _figure(3, 2, (11.0, 7.0))
    for axis in range(3):
        gp = simulate.noise(gp_fit.kernel, series.t, 3, rng=10 + axis).T
        flat = simulate.noise(white_fit.kernel, series.t, 3, rng=20 + axis).T
        plot.plot_noise_samples(series.t, series.error[:, axis], gp, ax=axes[axis, 0], label=best, scale=1e3, unit="mm")
        plot.plot_noise_samples(
            series.t,
            series.error[:, axis],
            flat,
            ax=axes[axis, 1],
            label="i.i.d.",
            color=plot.COLORS["iid"],
            scale=1e3,
            unit="mm",
        )
        axes[axis, 0].set_title(f"{plot.AXIS_NAMES[axis]}: actual vs ML-II {best} samples (Fig. 1a)")
        axes[axis, 1].set_title(f"{plot.AXIS_NAMES[axis]}: actual vs i.i.d. samples (Fig. 1b)")
    name = _save(figure, out, "noise_model_fr1_xyz.png")
    lines += [
        f"![Actual error beside model samples]({name})",
        "",
        f"Samples from the fitted {best} GP wander like the actual error; i.i.d. samples do not.",
        "",
    ]
    figure, axes = _figure(1, 2 if study.comparison_nuts is not None else 1, (11.0, 3.8))
    plot.plot_comparison(study.comparison_ml2, ax=axes[0, 0], title="ML-II plug-in, one-step predictive")
    if study.comparison_nuts is not None:
        plot.plot_comparison(study.comparison_nuts, ax=axes[0, 1], title="NUTS posteriors, PSIS-LOO")
    name = _save(figure, out, "comparison_fr1_xyz.png")
    lines += [
        f"![Kernel comparison]({name})",
        "",
        "Higher is better: correlated kernels beat white noise by thousands of nats; "
        f"{study.comparison_ml2.index[0]} ranks first.",
        "",
        "### Kernel comparison (ML-II)",
        "",
        format_comparison(study.comparison_ml2, psis=False),
        "",
    ]
    if study.comparison_nuts is not None:
        lines += [
            f"### Kernel comparison (NUTS by {DEMO_SAMPLER}, PSIS-LOO over one-step predictive densities)",
            "",
            format_comparison(study.comparison_nuts),
            "",
            _convergence(study.posteriors, mode),
            "",
            _stacked_line(stacked, study.comparison_nuts)
            if stacked is not None
            else f"NUTS here for the {NUTS_TOP} families ML-II ranks first among {len(NUTS_FAMILIES)}; `gpnoise demo "
            f"--full` samples all of them, the per-axis and coregionalised models, {', '.join(FULL_ONLY)} and "
            f"{STACKED} (its chains stacked) too, until each converges (well over an hour here).",
            "",
        ]
        top = str(study.comparison_nuts.index[0])
        figure = plot.plot_posterior(study.posteriors[top], kind="trace")
        name = _save(figure, out, "posterior_fr1_xyz.png")
        tree = study.posteriors[top]
        summary = az.summary(tree, var_names=list(tree["posterior"].data_vars), round_to="none")
        chains = tree["posterior"].sizes["chain"]
        divergences = int(tree["sample_stats"]["diverging"].sum())
        worst = float(summary["r_hat"].max())
        verdict = "the chains agree" if worst < 1.01 else "the chains do NOT agree (r_hat >= 1.01): do not trust it"
        lines += [
            f"![Posterior trace]({name})",
            "",
            f"The {top} posterior, {chains} chains: max r_hat {worst:.3f}, min ess_bulk "
            f"{float(summary['ess_bulk'].min()):.0f}, {divergences} divergences; {verdict}.",
            "",
        ]
    lines += [
        "### Hyperparameters in physical units (ML-II)",
        "",
        format_units(study.units),
        "",
        "fr1_xyz is a short hand-held sequence in front of one desk, fr1_room a loop through a room where "
        "RGBDSLAM drifts: its errors are larger and slower, hence the paper's bigger variance and lengthscale.",
        "",
        "### Real-noise filtering (alignment and noise model fitted on the first half, filters run on the second)",
        "",
        format_filtering(study.filtering),
        "",
        "No filter removes much error here, but only the GP-aware filters report honest uncertainty.",
        "",
    ]
    if study.filtering_posterior is not None:
        lines[-1:-1] = [_posterior_verdict("The posterior mixture's draws: NUTS of "
                                           f"{study.filtering_posterior.attrs['gpnoise_family']} on the first half",
                                           study.filtering_posterior), ""]  # fmt: skip
    return "\n".join(lines)


def _stacked_line(stacked, table) -> str:
    """One sentence: the stacked family's score beside the NUTS table's first, and its chains."""
    top = str(table.index[0])
    weights = ", ".join(f"{weight:.2f}" for weight in stacked.weights)
    within = ", ".join(f"{r_hat:.3f}" for r_hat in stacked.chain_r_hat)
    bad_k = ", ".join(str(count) for count in stacked.chain_bad_k)
    return (f"{STACKED}, 4 chains stacked (weights {weights}; each chain's own r_hat {within}; observations "
            f"whose Pareto k is above ArviZ's threshold, per chain: {bad_k}): elpd {stacked.elpd:.1f} +- "
            f"{stacked.se:.1f}, {float(table['elpd'].iloc[0]) - stacked.elpd:.1f} below {top}.")  # fmt: skip


def _posterior_verdict(label: str, tree) -> str:
    """One sentence: a posterior's chains x draws, worst r_hat and least bulk ESS, and whether it converged."""
    from gpnoise.fit.convergence import MAX_R_HAT, MIN_ESS, convergence

    r_hat, ess = convergence(tree)
    chains, draws = tree["posterior"].sizes["chain"], tree["posterior"].sizes["draw"]
    verdict = ("converged" if r_hat < MAX_R_HAT and ess >= MIN_ESS else
               f"NOT converged (r_hat < {MAX_R_HAT}, bulk ESS >= {MIN_ESS:.0f}): not sampled again here, to keep the "
               "demo within its two minutes, so read its rows as indicative")  # fmt: skip
    return f"{label}, {chains} x {draws} draws: worst r_hat {r_hat:.3f}, least bulk ESS {ess:.0f}; {verdict}."


def _convergence(posteriors: dict, mode: str) -> str:
    """One sentence: the worst r_hat and the least bulk ESS over every posterior, whose they are, and
    which posteriors were sampled again for not converging at the first length."""
    from gpnoise.fit.convergence import MAX_R_HAT, MIN_ESS, convergence

    stats = {name: convergence(tree) for name, tree in posteriors.items()}
    worst = max((r_hat, name) for name, (r_hat, _) in stats.items())
    least = min((ess, name) for name, (_, ess) in stats.items())
    again = [f"{name} ({tree['posterior'].sizes['chain']} x {tree['posterior'].sizes['draw']})"
             for name, tree in posteriors.items()
             if tree["posterior"].sizes["chain"] > 4 or tree["posterior"].sizes["draw"] > DEMO_DRAWS]  # fmt: skip
    ok = worst[0] < MAX_R_HAT and least[0] >= MIN_ESS
    verdict = "every posterior converged" if ok else "NOT every posterior converged"
    return (f"Over all {len(posteriors)} posteriors: worst r_hat {worst[0]:.4f} ({worst[1]}), least bulk ESS "
            f"{least[0]:.0f} ({least[1]}); {verdict} (r_hat < {MAX_R_HAT} and bulk ESS >= {MIN_ESS:.0f})"
            + (f"; sampled again, longer or with more chains (chains x draws), for not converging at 4 x "
               f"({DEMO_DRAWS} + {DEMO_DRAWS}): " + ", ".join(again) if again else "")
            + (f" (at most {FULL_RETRIES if mode == 'full' else RETRIES} times)" if mode != "quick" else
               " (--quick: never sampled again)") + ".")  # fmt: skip


#: What the report says of its run.
RUN_NOTE = {
    "default": f"This is the default run (about two minutes): ML-II for every family, NUTS for the {NUTS_TOP} that "
    "ML-II ranks first. `gpnoise demo --full` samples every family by NUTS until it converges and adds the "
    "calibrate-then-deploy fit from measurements.",
    "quick": "This is the quick run (`--quick`): as the default, with shorter NUTS chains that are never sampled "
    "again, so read the posterior rows as indicative.",
    "full": "This is the full run (`--full`): NUTS for every family, the per-axis and coregionalised models "
    f"included ({STACKED} with its chains stacked), each sampled again until it converges (at most "
    f"{FULL_RETRIES} times), and the calibrate-then-deploy fit from measurements.",
}
#: Memory (bytes) and time (s) of one simulated run per scenario in the demo's simulated section (measured order).
SEED_BYTES, SEED_SECONDS = 256.0 * 2**10, 0.06


def run_demo(
    out: str | Path,
    data: str | Path | None = None,
    seeds: int = 100,
    mode: str = "default",
    real: bool = True,
    say: Callable[[str], None] = lambda text: None,
) -> Path:
    """Write the figures, ``report.md`` and its self-contained copy ``report.html`` into ``out``;
    returns the Markdown report's path. ``mode`` is one of MODES; ``say`` receives one line per stage start
    and end."""
    import matplotlib

    matplotlib.use("Agg")  # files only; no display needed
    from gpnoise.data import find_dataset

    if mode not in MODES:
        raise InputError(f"demo: mode must be one of {', '.join(MODES)}, got {mode!r}")
    seeds = check_integer("seeds", seeds)
    # the simulated section holds every run's moments of every filter, both scenarios (about 256 KiB a run),
    # and takes about 0.06 s a run: a size that does not fit is refused before anything runs
    require(f"the demo's simulated section with {seeds} runs per scenario", SEED_BYTES * seeds,
            SEED_SECONDS * FLOPS * seeds, "give fewer --seeds (100 is the paper's)")  # fmt: skip
    if data is not None and real:
        find_dataset(path=data)  # a wrong --data path fails now, not after the simulated part
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"--out: cannot create directory {out}: {error.strerror}") from None
    start = time.perf_counter()
    sections = [
        "# gpnoise demo",
        "",
        "Kalman filtering with Gaussian-process measurement noise, after Kurtz & Lin. "
        "NEES is the state dimension for a calibrated filter; 95% coverage should be 0.95.",
        "",
        RUN_NOTE[mode],
        "",
    ]
    stages = Stages(say)
    sections.append(simulated_section(out, seeds, stages))
    if real:  # the embedded fr1_xyz data unless --data or GPNOISE_DATA names another copy
        sections.append(real_section(out, data, mode, stages))
    sections += ["## Time per stage", "", stages.table(), "", f"Total: {time.perf_counter() - start:.0f} s.", ""]
    text = "\n".join(sections)
    report = out / "report.md"
    write_atomically(report, lambda stream: stream.write(text), "--out")
    page = markdown_to_html(text, out, title="gpnoise demo")
    write_atomically(out / "report.html", lambda stream: stream.write(page), "--out")
    return report
