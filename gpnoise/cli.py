"""The command line: a thin layer over the public functions.

Every error the user can cause prints one line on stderr and exits with code 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from gpnoise._io import refuse_clobbering, replace_atomically
from gpnoise.errors import InputError

DESCRIPTION = """Kalman filtering with Gaussian-process measurement noise.

examples:
  gpnoise demo --out gpnoise-demo                      the paper's example with every filter, as a report
  gpnoise fit noise.csv --kernel matern32+white        ML-II fit of a noise series (CSV: t,x,y,...)
  gpnoise fit noise.csv --method nuts --out post.nc    full posterior with NUTS, saved for ArviZ
  gpnoise compare noise.csv --kernels white,matern32   which kernel family predicts the noise best
  gpnoise fit-many 'runs/*.csv' --kernels a,b -o results.csv   every run x family, on Dask
  gpnoise noise est.txt ref.txt -o noise.csv           position error of an estimate against ground truth
  gpnoise notebooks notebooks/*.ipynb --out html       run the teaching notebooks, write HTML copies
"""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2); subcommand parsers inherit it."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _demo(args: argparse.Namespace) -> int:
    from gpnoise.demo import run_demo

    if not args.no_real:
        _quiet_sampler_logs(args.command)
    start = time.perf_counter()
    report = run_demo(
        args.out,
        data=args.data,
        seeds=args.seeds,
        quick=args.quick,
        real=not args.no_real,
        say=lambda text: print(text, file=sys.stderr),
    )
    page = report.with_suffix(".html")
    print(f"gpnoise demo: wrote {report}, {page.name} and the figures in {time.perf_counter() - start:.0f} s",
          file=sys.stderr)  # fmt: skip
    print(report.read_text())
    return 0


def _fit(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from gpnoise.kernels.families import family

    if args.out and args.method not in ("nuts", "laplace"):
        raise InputError("--out: saving a posterior needs --method nuts or laplace")
    if args.out:
        refuse_clobbering(args.out, [args.file], "--out")
    series = _observed_series(args.file, every_column=True)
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
    say(f"gpnoise fit: sampling {fam.name}, {args.chains} chains x ({args.tune} tune + {args.draws} draws) ...")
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
    )
    say(f"gpnoise fit: sampled in {time.perf_counter() - start:.1f} s")
    summary = az.summary(tree, var_names=list(fam.param_names), round_to="none")
    return tree, {
        "r_hat": {name: _finite_or_none(summary.loc[name, "r_hat"]) for name in fam.param_names},
        "ess_bulk": {name: _finite_or_none(summary.loc[name, "ess_bulk"]) for name in fam.param_names},
        "divergences": int(tree["sample_stats"]["diverging"].sum()),
    }


def _observed_series(path: str, every_column: bool):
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


def _compare(args: argparse.Namespace) -> int:
    import json
    import math

    from gpnoise.comparison import compare

    series = _observed_series(args.file, every_column=True)
    names = [name.strip() for name in args.kernels.split(",") if name.strip()]
    kwargs = {}
    if args.method == "nuts":
        _quiet_sampler_logs(args.command)
        kwargs = {"draws": args.draws, "tune": args.tune, "chains": args.chains, "random_seed": args.seed}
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


def _noise(args: argparse.Namespace) -> int:
    import warnings

    import numpy as np

    from gpnoise.data import DuplicateTimestampWarning, position_error, read_trajectory, write_noise_csv

    output = refuse_clobbering(args.output, [args.estimate, args.reference, args.times, args.reference_times], "-o")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DuplicateTimestampWarning)
        estimate = read_trajectory(args.estimate, args.format, args.times)
        reference = read_trajectory(args.reference, args.reference_format or args.format, args.reference_times)
    for warning in caught:
        print(f"gpnoise noise: warning: {warning.message}", file=sys.stderr)
    series = position_error(estimate, reference, max_dt=args.max_dt, align=args.align)
    write_noise_csv(output, series.t, series.error, ("x", "y", "z"))
    rmse = float(np.sqrt(np.mean(np.sum(series.error**2, axis=1))))
    print(
        f"gpnoise noise: {series.t.size} associated poses of {estimate.t.size}, {args.align} alignment "
        f"(scale {series.scale:.4f}), position RMSE {rmse:.4g}; wrote {args.output}",
        file=sys.stderr,
    )
    return 0


#: What each section of a filter configuration accepts (model-specific keys in SYSTEM_KEYS).
SECTIONS = ("system", "noise", "filter")
SYSTEM_KEYS = {
    "constant_velocity": ("accel_var", "position_var", "velocity_var"),
    "random_walk": ("process_var", "position_var"),
    "matrices": ("F", "H", "Q", "x0", "P0"),
}
FILTER_KEYS = ("method", "window")
FILTER_METHODS = ("augmented", "exact", "kalman", "paper", "paper_conditioned", "ar")


def _load_config(path: str | None) -> dict:
    """A TOML or JSON filter configuration (sections system, noise, filter), every key checked."""
    if path is None:
        return {}
    import json
    import tomllib

    from gpnoise._arrays import read_text

    file = Path(path)
    kind = "JSON" if file.suffix.lower() == ".json" else "TOML"
    text = read_text(file)
    try:
        config = json.loads(text) if kind == "JSON" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        raise InputError(f"{path}: not valid {kind}: {error}") from None
    if not isinstance(config, dict):
        raise InputError(f"{path}: expected a {kind} table with sections system, noise, filter")
    unknown = set(config) - set(SECTIONS)
    if unknown:
        raise InputError(f"{path}: unknown section(s) {', '.join(sorted(unknown))} (expected system, noise, filter)")
    for section in SECTIONS:
        if not isinstance(config.get(section, {}), dict):
            raise InputError(f"{path}: [{section}] must be a table of settings")
    return config


def _number_setting(where: str, name: str, value: object, positive: bool = True) -> float:
    """A finite number (not a boolean or a string), positive unless ``positive`` is False (then >= 0)."""
    import math

    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: {name} must be a finite number, got {value!r}")
    if (value <= 0) if positive else (value < 0):
        raise InputError(f"{where}: {name} must be {'positive' if positive else 'non-negative'}, got {value!r}")
    return float(value)


def _check_keys(where: str, settings: dict, accepted: Sequence[str]) -> None:
    unknown = sorted(set(settings) - set(accepted))
    if unknown:
        raise InputError(f"{where}: unknown setting(s) {', '.join(unknown)} (accepted: {', '.join(accepted)})")


def _filter_system(settings: dict, times, axes: int, first):
    from dataclasses import replace

    import numpy as np

    from gpnoise.system import LinearGaussian, constant_velocity, random_walk

    model = settings.get("model", "constant_velocity")
    if not isinstance(model, str) or model not in SYSTEM_KEYS:
        raise InputError(f"system: unknown model {model!r} (expected constant_velocity, random_walk or matrices)")
    _check_keys(f"system (model {model})", settings, ("model", *SYSTEM_KEYS[model]))
    where = "system"
    if model == "constant_velocity":
        accel = _number_setting(where, "accel_var", settings.get("accel_var", 1.0), positive=False)
        base = constant_velocity(None, accel, axes)  # continuous: discretised exactly on every gap
        x0 = np.zeros(2 * axes)
        x0[0::2] = first
        variances = [_number_setting(where, key, settings.get(key, 1.0)) for key in ("position_var", "velocity_var")]
        system = replace(base, x0=x0, P0=np.diag(np.tile(variances, axes)))
        return system, [n for axis in range(axes) for n in (f"p{axis}", f"v{axis}")]
    if model == "random_walk":
        q = _number_setting(where, "process_var", settings.get("process_var", 0.0), positive=False)
        position = _number_setting(where, "position_var", settings.get("position_var", 1.0))
        system = replace(random_walk(q, axes), x0=first, P0=position * np.eye(axes))
        return system, [f"p{axis}" for axis in range(axes)]
    missing = [key for key in SYSTEM_KEYS["matrices"] if key not in settings]
    if missing:
        raise InputError(f"system: the 'matrices' model needs F, H, Q, x0 and P0 (missing {', '.join(missing)})")
    system = LinearGaussian(**{key: settings[key] for key in SYSTEM_KEYS["matrices"]})
    return system, [f"x{i}" for i in range(system.state_dim)]


def _noise_kernel(settings: dict, dims: int):
    """The noise kernel from [noise]: ``kernel`` and exactly the family's parameters, over ``dims`` axes (a list
    of one kernel per axis for a scaled family, a Coregional or LMC for a coregionalised one)."""
    from gpnoise.kernels.families import family

    fam = family(settings.get("kernel", "matern32+white"), dims=dims)
    _check_keys(f"noise (kernel {fam.name})", settings, ("kernel", *fam.param_names))
    missing = [name for name in fam.param_names if name not in settings]
    if missing:
        raise InputError(f"noise: kernel {fam.name} needs {', '.join(fam.param_names)} (missing {', '.join(missing)})")
    params = {name: _number_setting("noise", name, settings[name]) for name in fam.param_names}
    return fam, fam.kernels(params)


def _filter(args: argparse.Namespace) -> int:
    import numpy as np

    from gpnoise.data.noise_csv import write_table
    from gpnoise.filters.api import filter_chunks

    output = refuse_clobbering(args.output, [args.file, args.config], "-o")
    config = _load_config(args.config)
    system_settings = dict(config.get("system", {}))
    noise_settings = dict(config.get("noise", {}))
    filter_settings = dict(config.get("filter", {}))
    _check_keys("filter", filter_settings, FILTER_KEYS)
    if args.model:
        system_settings["model"] = args.model
    if args.accel_var is not None:
        system_settings["accel_var"] = args.accel_var
    if args.kernel:
        noise_settings["kernel"] = args.kernel
    for item in args.param or []:
        name, equals, value = item.partition("=")
        if not equals or not name.strip():
            raise InputError(f"--param: expected name=value, got {item!r}")
        noise_settings[name.strip()] = _parse_float(f"--param {name.strip()}", value)
    method = args.method or filter_settings.get("method", "augmented")
    if method not in FILTER_METHODS:
        raise InputError(f"filter: method must be one of {', '.join(FILTER_METHODS)}, got {method!r}")
    window = args.window if args.window is not None else filter_settings.get("window")
    series = _observed_series(args.file, every_column=False)
    fam, kernel = _noise_kernel(noise_settings, series.v.shape[1])
    # The state starts at the first observed value of each axis (zero for an axis never observed).
    first = np.array([column[~np.isnan(column)][0] if np.any(~np.isnan(column)) else 0.0 for column in series.v.T])
    system, names = _filter_system(system_settings, series.t, series.v.shape[1], first)
    header = ["t", *names, *(f"cov_{names[i]}_{names[j]}" for i in range(len(names)) for j in range(i, len(names)))]
    upper = np.triu_indices(len(names))
    total, began = 0.0, time.perf_counter()

    def pieces():
        nonlocal total
        for start, piece in filter_chunks(system, series.v, series.t, kernel, method, window):
            total += piece.log_likelihood
            times = series.t[start : start + len(piece)]
            yield np.column_stack([times, piece.mean, piece.cov[:, upper[0], upper[1]]])
            if len(piece) < series.t.size:  # a long run in pieces: say how far it is
                done = start + len(piece)
                print(f"gpnoise filter: {done} / {series.t.size} steps ({time.perf_counter() - began:.1f} s)",
                      file=sys.stderr)  # fmt: skip

    write_table(output, header, pieces())
    print(
        f"gpnoise filter: {method} filter, {fam.name} noise, {series.t.size} steps, "
        f"log-likelihood {total:.3f}; wrote {args.output}",
        file=sys.stderr,
    )
    return 0


def _parse_float(where: str, text: str) -> float:
    """A command-line number: plain decimal, finite (no '1_000', 'true' or 'nan')."""
    import math

    cell = text.strip()
    try:
        value = float(cell) if cell.isascii() and "_" not in cell else math.nan
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {text!r}")
    return value


def _max_dt(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return value


def _sampler_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--draws", type=_positive_int, default=1000, help="NUTS draws per chain (default 1000)")
    parser.add_argument("--tune", type=_positive_int, default=1000, help="NUTS tuning steps per chain (default 1000)")
    parser.add_argument(
        "--chains", type=_positive_int, default=4, help="NUTS chains (default 4, as ArviZ's r_hat needs)"
    )
    parser.add_argument("--seed", type=int, default=None, help="random seed for the sampler")


def _system_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--system",
        choices=("random_walk", "constant_velocity", "constant_acceleration"),
        help="the file holds measurements of this motion model (per axis), not a noise series: fit the noise "
        "and the motion's intensity (position_var / accel_var / jerk_var) together",
    )


def _axes_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--axes",
        choices=("shared", "scaled"),
        default="shared",
        help="shared: the axes share every parameter (default); scaled: one variance and white variance per "
        "axis, the shape parameters shared (also as a family name: scaled:exponential+white)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="gpnoise", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = commands.add_parser(
        "demo",
        help="the whole story: the paper's example and the real SLAM case, as figures and a report",
        description="Run the paper's simulated example with every filter, then the real SLAM case study on "
        "TUM fr1_xyz (embedded in the package; --data or GPNOISE_DATA name another copy): ACF, noise-model and "
        "kernel-comparison figures, NUTS posteriors, real-noise filtering. Writes PNG figures and report.md "
        "into --out.\n\nexamples:\n  gpnoise demo --out gpnoise-demo\n  gpnoise demo --out quick --quick --seeds 20",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    demo.add_argument("--out", default="gpnoise-demo", help="output directory (default: gpnoise-demo)")
    demo.add_argument("--seeds", type=_positive_int, default=100, help="simulated runs per scenario (default: 100)")
    demo.add_argument("--data", help="directory of the TUM fr1_xyz files (groundtruth.txt, rgbdslam.txt)")
    demo.add_argument("--quick", action="store_true", help="shorter NUTS runs (300 + 300 draws)")
    demo.add_argument("--no-real", action="store_true", help="skip the real-data case study")
    demo.set_defaults(run=_demo)

    fit = commands.add_parser(
        "fit",
        help="fit a kernel to a noise series (ML-II or NUTS posterior)",
        description="Fit a GP kernel family to a noise series CSV (header: a time column 't' and one "
        "column per axis; empty cells are missing). Axes share the hyperparameters.\n\nexamples:\n"
        "  gpnoise fit noise.csv --kernel matern32+white\n"
        "  gpnoise fit noise.csv --kernel matern32+white --method nuts --json --out post.nc",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    fit.add_argument("file", help="noise series CSV")
    fit.add_argument(
        "--kernel",
        default="matern32",
        help="family: white, exponential, matern32, matern52, sho, exponential*cosine, matern32*cosine, rbf, "
        "rationalquadratic, each optionally +white (default matern32)",
    )
    _axes_option(fit)
    fit.add_argument(
        "--method",
        choices=("ml2", "map", "laplace", "nuts"),
        default="ml2",
        help="ML-II, the posterior mode (map), a Laplace posterior at it, or NUTS (default ml2)",
    )
    fit.add_argument("--restarts", type=_positive_int, default=3, help="ML-II starting points (default 3)")
    _system_option(fit)
    fit.add_argument(
        "--prior",
        help="posterior NetCDF of an earlier fit (gpnoise fit --out): its shared parameters' priors "
        "(log-normal by moments); map, laplace or nuts",
    )
    _sampler_options(fit)
    fit.add_argument("--json", action="store_true", help="print one JSON object")
    fit.add_argument("--out", help="save the posterior DataTree as NetCDF (nuts or laplace)")
    fit.set_defaults(run=_fit)

    comp = commands.add_parser(
        "compare",
        help="compare kernel families by one-step predictive accuracy",
        description="Fit each kernel family and rank them by the expected log predictive density of "
        "one-step-ahead predictions (see gpnoise.comparison for the leave-future-out caveat).\n\nexample:\n"
        "  gpnoise compare noise.csv --kernels white,exponential+white,matern32+white --json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    comp.add_argument("file", help="noise series CSV")
    comp.add_argument(
        "--kernels",
        default="white,exponential+white,matern32+white,matern52+white",
        help="comma-separated families (default white,exponential+white,matern32+white,matern52+white)",
    )
    comp.add_argument(
        "--method",
        choices=("ml2", "map", "laplace", "nuts"),
        default="ml2",
        help="plug-in at ML-II or the MAP, or PSIS-LOO over Laplace or NUTS draws (default ml2)",
    )
    _sampler_options(comp)
    _system_option(comp)
    _axes_option(comp)
    comp.add_argument("--json", action="store_true", help="print the table as JSON, best first")
    comp.set_defaults(run=_compare)

    noise = commands.add_parser(
        "noise",
        help="extract the position-error series of an estimate against a reference trajectory",
        description="Associate estimate and reference poses by timestamp, align rigidly (Umeyama) and "
        "write the position error (estimate minus reference) as a noise series CSV t,x,y,z.\n\n"
        "formats: tum (t x y z qx qy qz qw), kitti (3x4 poses; times via --times), euroc (ground-truth "
        "CSV, ns), csv (header t,x,y,z)\n\nexample:\n"
        "  gpnoise noise rgbdslam.txt groundtruth.txt --format tum -o noise.csv",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    noise.add_argument("estimate", help="estimated trajectory")
    noise.add_argument("reference", help="reference (ground-truth) trajectory")
    noise.add_argument("--format", default="tum", choices=("tum", "kitti", "euroc", "csv"), help="estimate format")
    noise.add_argument("--reference-format", choices=("tum", "kitti", "euroc", "csv"), help="default: --format")
    noise.add_argument("--times", help="times file for a kitti estimate")
    noise.add_argument("--reference-times", help="times file for a kitti reference")
    noise.add_argument("--max-dt", type=_max_dt, default=0.02, help="association tolerance in s (default 0.02)")
    noise.add_argument("--align", choices=("se3", "sim3", "none"), default="se3", help="alignment (default se3)")
    noise.add_argument("-o", "--output", required=True, help="output CSV (t,x,y,z)")
    noise.set_defaults(run=_noise)

    filt = commands.add_parser(
        "filter",
        help="filter a measurement CSV with a GP noise model, writing estimates and covariances",
        description="Run a filter on measurements (CSV: a time column 't' and one column per axis; empty cells "
        "are missing). The system and noise model come from flags or a TOML/JSON file with sections "
        "[system] (model = constant_velocity | random_walk | matrices, accel_var, position_var, velocity_var, "
        "process_var, or F/H/Q/x0/P0), [noise] (kernel and its parameters) and [filter] (method, window); "
        "flags override the file. Writes t, the state means and the upper triangle of each covariance (columns "
        "cov_<a>_<b>).\n\n"
        "examples:\n"
        "  gpnoise filter z.csv --kernel exponential+white --param variance=6e-5 --param lengthscale=0.4 "
        "--param white_variance=1e-6 --accel-var 0.06 -o estimates.csv\n"
        "  gpnoise filter z.csv --config model.toml --method paper --window 5 -o estimates.csv",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    filt.add_argument("file", help="measurement CSV (t, one column per axis)")
    filt.add_argument("--config", help="TOML or JSON file with [system], [noise], [filter]")
    filt.add_argument("--model", choices=("constant_velocity", "random_walk", "matrices"), help="system model")
    filt.add_argument("--accel-var", type=float, help="constant-velocity process noise density")
    filt.add_argument("--kernel", help="noise family, e.g. matern32+white (default matern32+white)")
    filt.add_argument("--param", action="append", help="noise parameter name=value (repeatable)")
    filt.add_argument(
        "--method", choices=("augmented", "exact", "kalman", "paper", "paper_conditioned", "ar"), help="filter method"
    )
    filt.add_argument("--window", type=_positive_int, help="window N for paper / ar")
    filt.add_argument("-o", "--output", required=True, help="output CSV")
    filt.set_defaults(run=_filter)
    many = commands.add_parser(
        "fit-many",
        help="fit kernel families to many noise series in parallel on Dask, one table row per file x family",
        description="Fit every family to every noise-series CSV on a Dask cluster (the dask extra) and write one "
        "row per file x family to -o: the parameters, log_likelihood, elpd_loo (nuts), diagnostics, wall time and "
        "error. A file that cannot be read or fitted gets an error row; the others complete. The output is "
        "rewritten after every finished fit, and a rerun skips the rows already there without an error.\n\n"
        "examples:\n  gpnoise fit-many 'runs/*.csv' --kernels exponential+white,matern32+white -o results.csv\n"
        "  gpnoise fit-many 'runs/*.csv' --kernels matern32+white --method nuts --scheduler tcp://10.0.0.5:8786 "
        "-o results.csv",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    many.add_argument("patterns", nargs="+", help="noise CSV files or quoted glob patterns")
    many.add_argument(
        "--kernels",
        default="exponential+white,matern32+white",
        help="comma-separated families (default exponential+white,matern32+white)",
    )
    many.add_argument("--method", choices=("ml2", "nuts"), default="ml2", help="ML-II or NUTS (default ml2)")
    many.add_argument(
        "--scheduler",
        default="local",
        help="local (one worker per core), local:N (N workers), a scheduler address such as tcp://host:8786, "
        "or serial (this process, no Dask) (default local)",
    )
    _sampler_options(many)
    _system_option(many)
    many.add_argument("-o", "--output", required=True, help="results CSV (resumed if it exists)")
    many.set_defaults(run=_fit_many)

    books = commands.add_parser(
        "notebooks",
        help="run notebooks and write executed HTML copies, for reading without Jupyter",
        description="Execute each notebook in a fresh kernel and write <name>.html into --out (figures embedded). "
        "With no paths, every notebooks/*.ipynb under the current directory. Needs the notebooks extra.\n\n"
        "examples:\n  gpnoise notebooks --out html\n  gpnoise notebooks notebooks/01_*.ipynb --out html --quick",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    books.add_argument("paths", nargs="*", help="notebook files (default: notebooks/*.ipynb)")
    books.add_argument("--out", default="notebooks-html", help="output directory (default: notebooks-html)")
    books.add_argument("--quick", action="store_true", help="the small settings the test suite uses")
    books.set_defaults(run=_notebooks)
    return parser


def _fit_many(args: argparse.Namespace) -> int:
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

    families = kernel_names(args.kernels, args.system)  # a bad name is then the only line printed
    print(f"gpnoise fit-many: {len(paths)} files x {len(families)} families on {args.scheduler}", file=sys.stderr)
    table = fit_many(paths, args.kernels, method=args.method, client=args.scheduler, output=output,
                     random_seed=0 if args.seed is None else args.seed, draws=args.draws, tune=args.tune,
                     chains=args.chains, progress=progress, system=args.system)  # fmt: skip
    failed = int((table["error"] != "").sum())
    print(f"gpnoise fit-many: wrote {output} ({len(table)} rows, {failed} with an error) in "
          f"{time.perf_counter() - start:.0f} s", file=sys.stderr)  # fmt: skip
    if failed:
        first = table[table["error"] != ""].iloc[0]
        print(f"gpnoise fit-many: error: {failed} rows failed, first {first['item']} {first['kernel']}: "
              f"{first['error']}", file=sys.stderr)  # fmt: skip
        return 1
    return 0


def _notebooks(args: argparse.Namespace) -> int:
    from gpnoise.notebooks import render

    paths = [Path(p) for p in args.paths] or sorted(Path("notebooks").glob("*.ipynb"))
    if not paths:
        raise InputError("no notebooks given, and none in ./notebooks")
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise InputError(f"no such notebook: {missing[0]}")
    start = time.perf_counter()
    rendered = render(paths, args.out, quick=args.quick, say=lambda text: print(text, file=sys.stderr))
    print(f"gpnoise notebooks: {len(rendered)} rendered in {time.perf_counter() - start:.0f} s", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    import warnings

    parser = build_parser()
    args = parser.parse_args(argv)

    def one_line(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"gpnoise {args.command}: warning: {str(message).splitlines()[0]}", file=sys.stderr)

    saved = warnings.showwarning
    warnings.showwarning = one_line  # the package's warnings, as one line each
    try:
        return args.run(args)
    except InputError as error:
        print(f"gpnoise {args.command}: error: {error}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"gpnoise {args.command}: error: out of memory (the input is too large here)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gpnoise: interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = saved


if __name__ == "__main__":
    sys.exit(main())
