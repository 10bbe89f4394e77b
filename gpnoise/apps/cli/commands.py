"""The command line's handlers: one function per subcommand, each a thin layer over the public functions.

Each takes the parsed arguments and returns the exit code; an error the user can cause is an InputError, which
:func:`gpnoise.apps.cli.main` prints as one line (exit code 2).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from gpnoise._io import refuse_clobbering, replace_atomically
from gpnoise.apps.cli.config import (
    FILTER_KEYS,
    FILTER_METHODS,
    check_keys,
    filter_system,
    load_config,
    noise_kernel,
    parse_float,
    read_fit,
    state_names,
)
from gpnoise.errors import InputError

__all__ = ["compare_command", "demo_command", "filter_command", "fit_command", "fit_many_command",
           "noise_command", "notebooks_command", "observed_series"]  # fmt: skip


def demo_command(args: argparse.Namespace) -> int:
    from gpnoise.apps.demo import run_demo

    if not args.no_real:
        _quiet_sampler_logs(args.command)
    start = time.perf_counter()
    report = run_demo(
        args.out,
        data=args.data,
        seeds=args.seeds,
        mode="quick" if args.quick else "full" if args.full else "default",
        real=not args.no_real,
        say=lambda text: print(text, file=sys.stderr),
    )
    page = report.with_suffix(".html")
    print(f"gpnoise demo: wrote {report}, {page.name} and the figures in {time.perf_counter() - start:.0f} s",
          file=sys.stderr)  # fmt: skip
    print(report.read_text())
    return 0


def fit_command(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from gpnoise.families.registry import family

    if args.out and args.method not in ("nuts", "laplace"):
        raise InputError("--out: saving a posterior needs --method nuts or laplace")
    if args.out:
        refuse_clobbering(args.out, [args.file], "--out")
    series = observed_series(args.file, every_column=True)
    fam = family(args.kernel, args.system, args.axes, dims=series.v.shape[1])
    if args.prior and args.method == "ml2":
        raise InputError("--prior: ML-II has no prior; use --method map, laplace or nuts")
    args.priors = _load_prior(args.prior) if args.prior else None
    say = (lambda text: print(text, file=sys.stderr)) if not args.json else (lambda text: None)
    if args.method in ("ml2", "map"):
        from gpnoise.fit.laplace import fit_map
        from gpnoise.fit.ml2 import fit_ml2

        if args.method == "ml2":
            fit = fit_ml2(series.v, series.t, fam, restarts=args.restarts, progress=not args.json)
        else:
            fit = fit_map(series.v, series.t, fam, priors=args.priors)
        payload = {"kernel": fam.name, "method": args.method, "params": dict(fit.params),
                   "log_likelihood": fit.log_likelihood}  # fmt: skip
        if args.method == "map":
            payload["log_posterior"] = fit.log_posterior
    else:
        from gpnoise.fit.likelihood import family_log_likelihood

        tree, diagnostics = _sample(args, fam, series, say)
        means = {name: float(tree["posterior"][name].mean()) for name in fam.param_names}
        at_mean = family_log_likelihood(fam, np.array(list(means.values())), series.t, series.v, with_grad=False)[0]
        payload = {
            "kernel": fam.name,
            "method": args.method,
            "params": means,
            "log_likelihood": at_mean,
            "diagnostics": diagnostics,
        }
        if args.out:
            replace_atomically(args.out, tree.to_netcdf, "--out")
            say(f"gpnoise fit: wrote {args.out}")
    if fam.system:
        payload["system"] = fam.system
    _require_finite(payload)
    if args.json:
        print(json.dumps(payload, allow_nan=False))
    else:
        print(f"{payload['kernel']} ({payload['method']}), log-likelihood {payload['log_likelihood']:.3f}")
        for name, value in payload["params"].items():
            extra = ""
            if "diagnostics" in payload and "r_hat" in payload["diagnostics"]:
                diag = payload["diagnostics"]
                r_hat, ess = _shown(diag["r_hat"][name], ".3f"), _shown(diag["ess_bulk"][name], ".0f")
                extra = f"   r_hat {r_hat}  ess_bulk {ess}"
            elif "diagnostics" in payload:
                extra = f"   sd {payload['diagnostics']['sd'][name]:.3g}"
            print(f"  {name:15s} {value:.6g}{extra}")
        if "log_posterior" in payload:
            print(f"  log posterior   {payload['log_posterior']:.3f}")
        if "diagnostics" in payload and "divergences" in payload["diagnostics"]:
            print(f"  divergences     {payload['diagnostics']['divergences']}")
    return 0


def _sample(args: argparse.Namespace, fam, series, say) -> tuple[object, dict]:
    """A Laplace or NUTS posterior DataTree and its diagnostics (None where undefined)."""
    if args.method == "laplace":
        from gpnoise.fit.laplace import fit_laplace

        tree = fit_laplace(series.v, series.t, fam, draws=args.draws, chains=args.chains, random_seed=args.seed,
                           priors=args.priors)  # fmt: skip
        return tree, {"sd": {name: float(tree["posterior"][name].std()) for name in fam.param_names}}
    import arviz as az

    from gpnoise.fit.posterior import fit_posterior

    _quiet_sampler_logs(args.command)
    say(f"gpnoise fit: sampling {fam.name} with {args.sampler}, {args.chains} chains x ({args.tune} tune + "
        f"{args.draws} draws) ...")  # fmt: skip
    start = time.perf_counter()
    tree = fit_posterior(
        series.v,
        series.t,
        fam,
        draws=args.draws,
        tune=args.tune,
        chains=args.chains,
        random_seed=args.seed,
        progressbar=sys.stderr.isatty() and not args.json,
        priors=args.priors,
        sampler=args.sampler,
    )
    say(f"gpnoise fit: sampled in {time.perf_counter() - start:.1f} s")
    summary = az.summary(tree, var_names=list(fam.param_names), round_to="none")
    return tree, {
        "r_hat": {name: _finite_or_none(summary.loc[name, "r_hat"]) for name in fam.param_names},
        "ess_bulk": {name: _finite_or_none(summary.loc[name, "ess_bulk"]) for name in fam.param_names},
        "divergences": int(tree["sample_stats"]["diverging"].sum()),
    }


def observed_series(path: str, every_column: bool):
    """The noise CSV at ``path``; InputError when no cell is observed, or (``every_column``, for a fit) when a
    column is empty, naming it."""
    import numpy as np

    from gpnoise.data import read_noise_csv

    series = read_noise_csv(path)
    observed = ~np.isnan(series.v)
    if not observed.any():
        task = "fit" if every_column else "filter"
        raise InputError(f"{path}: no observed value in any column; there is nothing to {task}")
    empty = [name for name, seen in zip(series.axes, observed.any(axis=0), strict=True) if not seen]
    if every_column and empty:
        raise InputError(f"{path}: column {empty[0]!r} has no observed value; drop it before fitting")
    return series


def _load_prior(path: str):
    """The DataTree of an earlier fit (``gpnoise fit --out``), whose posterior becomes the prior."""
    import xarray as xr

    if not Path(path).is_file():
        raise InputError(f"--prior: no such file: {path}")
    try:
        tree = xr.open_datatree(path)
    except (OSError, ValueError) as error:
        reason = " ".join(str(error).split()).split(". ")[0][:160]  # xarray's first sentence, not its advice
        raise InputError(f"--prior: {path} is not a posterior NetCDF file ({reason})") from None
    if "posterior" not in tree.children:
        raise InputError(f"--prior: {path} has no posterior group (write it with gpnoise fit --method nuts --out)")
    return tree.load()


def _quiet_sampler_logs(command: str) -> None:
    """PyMC logs each run's set-up at INFO on stderr; the commands print their own progress instead, and PyMC's
    warnings (a short trace, divergences) as one prefixed line each, like the package's own."""
    import logging

    import pymc  # noqa: F401  (importing it sets its logger's level, so ours goes after)

    class OneLine(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            print(f"gpnoise {command}: warning: {record.getMessage().splitlines()[0]}", file=sys.stderr)

    logger = logging.getLogger("pymc")
    logger.setLevel(logging.WARNING)
    logger.handlers = [OneLine()]
    logger.propagate = False


def _finite_or_none(value: object) -> float | None:
    import math

    number = float(value)
    return number if math.isfinite(number) else None


def _shown(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _require_finite(payload: dict) -> None:
    """A result's fitted numbers must be finite: never print or save NaN or inf as an answer."""
    import math

    numbers = {"log_likelihood": payload["log_likelihood"], **payload["params"]}
    numbers.update({"log_posterior": payload["log_posterior"]} if "log_posterior" in payload else {})
    numbers.update(payload.get("diagnostics", {}).get("sd", {}))
    bad = [name for name, value in numbers.items() if not math.isfinite(value)]
    if bad:
        raise InputError(f"fit: the fit gave non-finite {', '.join(bad)}; check the series (its scale, outliers)")


def compare_command(args: argparse.Namespace) -> int:
    import json
    import math

    from gpnoise.comparison import compare

    series = observed_series(args.file, every_column=True)
    names = [name.strip() for name in args.kernels.split(",") if name.strip()]
    kwargs = {}
    if args.method == "nuts":
        _quiet_sampler_logs(args.command)
        kwargs = {"draws": args.draws, "tune": args.tune, "chains": args.chains, "random_seed": args.seed,
                  "sampler": args.sampler}  # fmt: skip
    elif args.method == "laplace":
        kwargs = {"draws": args.draws, "chains": args.chains, "random_seed": args.seed}
    table = compare(series.v, series.t, names, method=args.method, progress=not args.json, system=args.system,
                    axes=args.axes, **kwargs)  # fmt: skip
    rows = [
        {
            "kernel": name,
            "elpd": float(row["elpd"]),
            "elpd_diff": float(row["elpd_diff"]),
            "dse": float(row["dse"]),
            "weight": float(row["weight"]),
        }
        for name, row in table.iterrows()
    ]
    for row in rows:
        if not all(math.isfinite(row[key]) for key in ("elpd", "elpd_diff", "dse", "weight")):
            raise InputError(f"compare: the score of {row['kernel']} is not finite; check the series")
    if args.json:
        print(json.dumps(rows, allow_nan=False))
    else:
        print(f"{'kernel':22s} {'elpd':>12s} {'elpd_diff':>12s} {'dse':>10s} {'weight':>8s}")
        for row in rows:
            numbers = f"{row['elpd']:12.2f} {row['elpd_diff']:12.2f} {row['dse']:10.2f} {row['weight']:8.3f}"
            print(f"{row['kernel']:22s} {numbers}")
    return 0


def noise_command(args: argparse.Namespace) -> int:
    import warnings

    import numpy as np

    from gpnoise.data import DuplicateTimestampWarning, position_error, read_trajectory, write_noise_csv

    inputs = [args.estimate, args.reference, args.times, args.reference_times]
    output = refuse_clobbering(args.output, inputs, "-o")
    extra = {flag: refuse_clobbering(path, [*inputs, args.output], flag)
             for flag, path in (("--measurements", args.measurements), ("--truth", args.truth)) if path}  # fmt: skip
    if args.measurements and args.measurements == args.truth:
        raise InputError("--measurements, --truth: give two different files")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DuplicateTimestampWarning)
        estimate = read_trajectory(args.estimate, args.format, args.times)
        reference = read_trajectory(args.reference, args.reference_format or args.format, args.reference_times)
    for warning in caught:
        print(f"gpnoise noise: warning: {warning.message}", file=sys.stderr)
    series = position_error(estimate, reference, max_dt=args.max_dt, align=args.align)
    write_noise_csv(output, series.t, series.error, ("x", "y", "z"))
    # The aligned estimate is the filter's measurement of the reference: z = reference + error, on the same times.
    for flag, values in (("--measurements", series.reference + series.error), ("--truth", series.reference)):
        if flag in extra:
            write_noise_csv(extra[flag], series.t, values, ("x", "y", "z"))
    rmse = float(np.sqrt(np.mean(np.sum(series.error**2, axis=1))))
    print(
        f"gpnoise noise: {series.t.size} associated poses of {estimate.t.size}, {args.align} alignment "
        f"(scale {series.scale:.4f}), position RMSE {rmse:.4g}; wrote "
        f"{', '.join(path for path in (args.output, args.measurements, args.truth) if path)}",
        file=sys.stderr,
    )
    return 0


def filter_command(args: argparse.Namespace) -> int:
    import numpy as np

    from gpnoise.data.noise_csv import write_table
    from gpnoise.filters.api import filter_chunks

    output = refuse_clobbering(args.output, [args.file, args.config, args.noise, args.truth], "-o")
    config = load_config(args.config)
    system_settings = dict(config.get("system", {}))
    noise_settings = dict(config.get("noise", {}))
    filter_settings = dict(config.get("filter", {}))
    check_keys("filter", filter_settings, FILTER_KEYS)
    if args.model:
        system_settings["model"] = args.model
    for key in ("position_var", "accel_var", "jerk_var", "prior_var"):
        if getattr(args, key) is not None:
            system_settings[key] = getattr(args, key)
    if args.kernel:
        noise_settings["kernel"] = args.kernel
    for item in args.param or []:
        name, equals, value = item.partition("=")
        if not equals or not name.strip():
            raise InputError(f"--param: expected name=value, got {item!r}")
        noise_settings[name.strip()] = parse_float(f"--param {name.strip()}", value)
    method = args.method or filter_settings.get("method", "augmented")
    if method not in FILTER_METHODS:
        raise InputError(f"filter: method must be one of {', '.join(FILTER_METHODS)}, got {method!r}")
    window = args.window if args.window is not None else filter_settings.get("window")
    fit = read_fit(args.noise) if args.noise else None
    if (args.draws or args.plug_in) and not (fit and fit.posterior is not None):
        raise InputError("--draws, --plug-in: only with a NetCDF posterior (--noise post.nc from gpnoise fit --out)")
    if args.draws and args.plug_in:
        raise InputError("--draws, --plug-in: give one (propagate draws, or filter at the posterior mean)")
    if fit and noise_settings:
        raise InputError("--noise: give the noise model once: a fit, or --kernel / --param / [noise]")
    if fit and fit.system and system_settings:
        raise InputError(f"--noise: the fit brings its own {fit.system} motion model and intensity; drop --model, "
                         "the intensity flags and [system]")  # fmt: skip
    series = observed_series(args.file, every_column=False)
    plug_in = fit is None or (fit.posterior is None and not fit.system)  # a kernel: the streaming filter
    if plug_in:
        fam, kernel = noise_kernel(noise_settings if fit is None else fit.settings(), series.v.shape[1])
        k_min = args.k_min if args.k_min is not None else filter_settings.get("k_min")
        if window == "auto" or k_min is not None:  # the k_min rule's N, once, for every piece
            window = _auto_window(method, window, k_min, kernel, series)
    # The state starts at the first observed value of each axis (zero for an axis never observed).
    first = np.array([column[~np.isnan(column)][0] if np.any(~np.isnan(column)) else 0.0 for column in series.v.T])
    if fit and fit.system:
        from gpnoise.families.motion import MOTIONS

        system, names = None, state_names(MOTIONS[fit.system][0], series.v.shape[1])
    else:
        system, names = filter_system(system_settings, series.v.shape[1], first)
    header = ["t", *names, *(f"cov_{names[i]}_{names[j]}" for i in range(len(names)) for j in range(i, len(names)))]
    upper = np.triu_indices(len(names))
    total, began = 0.0, time.perf_counter()

    calibration = None
    if args.truth:  # the measured quantity: H x, or a fit's motion model's positions
        positions = [index for index, name in enumerate(names) if name[0] == "p"]
        measured = system.H if system is not None else np.eye(len(names))[positions]
        calibration = _Calibration(_read_truth(args.truth, series), measured)

    def rows(start, piece):
        if calibration is not None:
            calibration.add(start, piece)
        return np.column_stack([series.t[start : start + len(piece)], piece.mean, piece.cov[:, upper[0], upper[1]]])

    if plug_in:
        label = f"{fam.name} noise"

        def pieces():
            nonlocal total
            for start, piece in filter_chunks(system, series.v, series.t, kernel, method, window):
                total += piece.log_likelihood
                yield rows(start, piece)
                if len(piece) < series.t.size:  # a long run in pieces: say how far it is
                    done = start + len(piece)
                    print(f"gpnoise filter: {done} / {series.t.size} steps ({time.perf_counter() - began:.1f} s)",
                          file=sys.stderr)  # fmt: skip

        write_table(output, header, pieces())
    else:  # a posterior's draws, or a measurement fit's own model: propagated as gpnoise.filter_draws does
        from gpnoise.propagation import filter_draws

        params, count = fit.draws(args.draws, args.plug_in)
        draws = filter_draws(system or fit.system, series.v, series.t, fit.kernel, params, method, window,
                             num_draws=count, random_seed=0 if count else None)  # fmt: skip
        result = draws.mixture()
        total = result.log_likelihood
        label = f"{fit.kernel} noise, {draws.mean.shape[0]} draw(s)" + (f", {fit.system}" if fit.system else "")
        write_table(output, header, iter([rows(0, result)]))
    if window is not None:
        label += f", window N = {window}"
    print(f"gpnoise filter: {method} filter, {label}, {series.t.size} steps, log-likelihood {total:.3f}; wrote "
          f"{args.output}", file=sys.stderr)  # fmt: skip
    if calibration is not None:
        print(f"gpnoise filter: against {args.truth}: {calibration.summary()}", file=sys.stderr)
    return 0


def _auto_window(method: str, window, k_min, kernel, series) -> int:
    """--window auto --k-min: the paper's k_min rule for the filter's kernels (gpnoise.filter's window='auto')."""
    from gpnoise.filters.windows import WindowRule, check_window, correlation_window
    from gpnoise.validation import check_kernels

    rule = check_window(method, window, k_min, None, 0)
    if not isinstance(rule, WindowRule):
        raise InputError("--k-min: goes with --window auto")
    return correlation_window(check_kernels(kernel, series.v.shape[1]), series.t, rule.k_min)


def _read_truth(path: str, series):
    """The truth CSV for --truth: the measured quantity (one column per axis) at the measurements' times."""
    import numpy as np

    from gpnoise.data import read_noise_csv

    truth = read_noise_csv(path)
    if truth.v.shape[1] != series.v.shape[1]:
        raise InputError(f"--truth: {path} has {truth.v.shape[1]} axes, the measurements {series.v.shape[1]}")
    if truth.t.shape != series.t.shape or not np.array_equal(truth.t, series.t):
        raise InputError(f"--truth: {path} must have the measurements' times (gpnoise noise --truth writes them)")
    missing = np.argwhere(np.isnan(truth.v))
    if missing.size:
        raise InputError(f"--truth: {path} has no value at t = {truth.t[missing[0, 0]]!r} ({truth.axes[missing[0, 1]]})"
                         "; the truth must be complete")  # fmt: skip
    return truth.v


class _Calibration:
    """Running mean NEES and 95% coverage of the measured quantity H x against a complete truth (T, k), piece by
    piece as the filter writes them (gpnoise.diagnostics on each piece)."""

    def __init__(self, truth, H) -> None:
        self.truth, self.H = truth, H
        self.nees, self.inside, self.steps = 0.0, 0.0, 0

    def add(self, start: int, piece) -> None:
        from gpnoise.diagnostics import coverage, nees

        truth = self.truth[start : start + len(piece)]
        self.nees += float(nees(piece, truth, self.H).sum())
        self.inside += float(coverage(piece, truth, 0.95, self.H).sum()) * len(piece)
        self.steps += len(piece)

    def summary(self) -> str:
        dof = self.H.shape[0]
        return (f"mean NEES {self.nees / self.steps:.3f} over {self.steps} steps ({dof} dof: {dof} when calibrated), "
                f"95% intervals cover {100 * self.inside / (self.steps * dof):.1f}% of the truth")  # fmt: skip


def fit_many_command(args: argparse.Namespace) -> int:
    from gpnoise.batch import fit_many, items_from_patterns, kernel_names, read_results

    paths = items_from_patterns(args.patterns)
    output = refuse_clobbering(args.output, paths, "-o")
    if output.exists() and not output.is_file():  # a device or a FIFO: no table to resume from or to rewrite
        raise InputError(f"-o: {args.output} is not a regular file; fit-many rewrites its table after every fit and "
                         "resumes from it, so give a file name")  # fmt: skip
    read_results(output)  # a file that is not a table of ours is refused before the banner and any fit
    start = time.perf_counter()
    width = 30

    def progress(done: int, total: int, row: dict) -> None:
        filled = width * done // total
        status = "error: " + row["error"] if row["error"] else f"{row.get('wall_time', 0.0):.1f} s"
        print(f"[{'#' * filled}{'.' * (width - filled)}] {done}/{total}  {row['item']} {row['kernel']}: {status}",
              file=sys.stderr)  # fmt: skip

    families = kernel_names(args.kernels, args.system, args.axes)  # a bad name is then the only line printed
    print(f"gpnoise fit-many: {len(paths)} files x {len(families)} families on {args.scheduler}", file=sys.stderr)
    table = fit_many(paths, args.kernels, method=args.method, client=args.scheduler, output=output,
                     random_seed=0 if args.seed is None else args.seed, draws=args.draws, tune=args.tune,
                     chains=args.chains, progress=progress, system=args.system, axes=args.axes,
                     sampler=args.sampler)  # fmt: skip
    failed = int((table["error"] != "").sum())
    print(f"gpnoise fit-many: wrote {output} ({len(table)} rows, {failed} with an error) in "
          f"{time.perf_counter() - start:.0f} s", file=sys.stderr)  # fmt: skip
    if failed:
        first = table[table["error"] != ""].iloc[0]
        print(f"gpnoise fit-many: error: {failed} rows failed, first {first['item']} {first['kernel']}: "
              f"{first['error']}", file=sys.stderr)  # fmt: skip
        return 1
    return 0


def notebooks_command(args: argparse.Namespace) -> int:
    from importlib.resources import files

    from gpnoise.apps.notebooks import render

    # By default the teaching notebooks the package ships (notebooks/ in a clone is the same folder).
    paths = [Path(p) for p in args.paths] or sorted(Path(str(files("gpnoise.apps") / "teaching")).glob("*.ipynb"))
    if not paths:
        raise InputError("no notebooks given, and the package ships none (a broken install?)")
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise InputError(f"no such notebook: {missing[0]}")
    start = time.perf_counter()
    rendered = render(paths, args.out, quick=args.quick, say=lambda text: print(text, file=sys.stderr))
    print(f"gpnoise notebooks: {len(rendered)} rendered in {time.perf_counter() - start:.0f} s", file=sys.stderr)
    return 0
