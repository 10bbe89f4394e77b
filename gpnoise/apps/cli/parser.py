"""The command line's parser: the subcommands, their options and help."""

from __future__ import annotations

import argparse

from gpnoise import __version__
from gpnoise.apps.cli import commands
from gpnoise.apps.cli.config import DEFAULT_FAMILY
from gpnoise.apps.cli.fusion import FUSE_METHODS, fuse_command
from gpnoise.families.names import ALIASES, BASE_NAMES, COREGIONAL_PREFIX, DENSE_PREFIX, LMC_PREFIX, SCALED_PREFIX

__all__ = ["DEFAULT_FAMILIES", "DESCRIPTION", "FAMILY_HELP", "build_parser"]


DESCRIPTION = """Kalman filtering with Gaussian-process measurement noise.

examples:
  gpnoise demo --out gpnoise-demo                      the paper's example with every filter, as a report
  gpnoise fit noise.csv --kernel matern32+white        ML-II fit of a noise series (CSV: t,x,y,...)
  gpnoise fit noise.csv --method nuts --out post.nc    full posterior with NUTS, saved for ArviZ
  gpnoise compare noise.csv --kernels white,matern32   which kernel family predicts the noise best
  gpnoise fit-many 'runs/*.csv' --kernels a,b -o results.csv   every run x family, on Dask
  gpnoise noise est.txt ref.txt -o noise.csv           position error of an estimate against ground truth
  gpnoise fuse --config fusion.toml -o est.csv         several sensors on their own clocks, one CSV each
  gpnoise notebooks notebooks/*.ipynb --out html       run the teaching notebooks, write HTML copies
"""


#: Every family name and prefix the fitting layer parses, for the commands' help.
FAMILY_HELP = (
    f"white, {', '.join(name for name in BASE_NAMES if name not in ALIASES)}, each optionally +white (a nugget); "
    f"prefixes {SCALED_PREFIX} (a variance per axis), {COREGIONAL_PREFIX} (noise correlated across axes), "
    f"{LMC_PREFIX}<base>+<base>[+white] (several latent kernels), {DENSE_PREFIX}rbf / {DENSE_PREFIX}rationalquadratic "
    "(the exact dense likelihood)"
)


#: What ``gpnoise compare`` ranks unless told otherwise.
DEFAULT_FAMILIES = "white,exponential+white,matern32+white,matern52+white"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2); subcommand parsers inherit it."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _window(text: str) -> int | str:
    return "auto" if text == "auto" else _positive_int(text)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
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
    parser.add_argument(
        "--sampler",
        choices=("nutpie", "pymc"),
        default="nutpie",
        help="NUTS implementation: nutpie (compiled, a low-rank mass matrix: 3x faster than pymc on the SHO's "
        "fr1_xyz posterior, 1.2x slower on Matern-3/2's, docs/benchmarks.md) or pymc (PyMC's own, a diagonal "
        "mass matrix; the library's default) (default nutpie)",
    )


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
    parser.add_argument("--version", action="version", version=f"gpnoise {__version__}")
    subcommands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo = subcommands.add_parser(
        "demo",
        help="the whole story: the paper's example and the real SLAM case, as figures and a report",
        description="Run the paper's simulated example with every filter, then the real SLAM case study on "
        "TUM fr1_xyz (embedded in the package; --data or GPNOISE_DATA name another copy): ACF, noise-model and "
        "kernel-comparison figures, NUTS posteriors, real-noise filtering. Writes PNG figures, report.md "
        "and report.html (self-contained, opens offline) into --out. The default run takes about two minutes "
        "(NUTS for the three families ML-II ranks first); --full samples every family until it converges "
        "(well over an hour).\n\nexamples:\n  gpnoise demo --out gpnoise-demo\n"
        "  gpnoise demo --out quick --quick --seeds 20\n  gpnoise demo --out full --full",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    demo.add_argument("--out", default="gpnoise-demo", help="output directory (default: gpnoise-demo)")
    demo.add_argument("--seeds", type=_positive_int, default=100, help="simulated runs per scenario (default: 100)")
    demo.add_argument("--data", help="directory of the TUM fr1_xyz files (groundtruth.txt, rgbdslam.txt)")
    run = demo.add_mutually_exclusive_group()
    run.add_argument("--quick", action="store_true",
                     help="shorter NUTS runs (100 + 100 draws, no second runs) and fewer checks")  # fmt: skip
    run.add_argument("--full", action="store_true",
                     help="NUTS for every family (per-axis, coregionalised, periodic stacked), each sampled again "
                     "until it converges (up to four times), and the fit from measurements; no time limit")  # fmt: skip
    demo.add_argument("--no-real", action="store_true", help="skip the real-data case study")
    demo.set_defaults(run=commands.demo_command)

    fit = subcommands.add_parser(
        "fit",
        help="fit a kernel to a noise series (ML-II or NUTS posterior)",
        description="Fit a GP kernel family to a noise series CSV (header: a time column 't' and one "
        "column per axis; empty cells are missing). Axes share the hyperparameters unless --axes scaled. "
        "--json prints what `gpnoise filter --noise` reads; --out saves a posterior it reads too.\n\nexamples:\n"
        "  gpnoise fit noise.csv --kernel matern32+white\n"
        "  gpnoise fit noise.csv --kernel matern32+white --method nuts --json --out post.nc",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    fit.add_argument("file", help="noise series CSV")
    fit.add_argument("--kernel", default=DEFAULT_FAMILY, help=f"family: {FAMILY_HELP} (default {DEFAULT_FAMILY})")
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
    fit.set_defaults(run=commands.fit_command)

    comp = subcommands.add_parser(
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
        default=DEFAULT_FAMILIES,
        help=f"comma-separated families (default {DEFAULT_FAMILIES}): {FAMILY_HELP}",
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
    comp.set_defaults(run=commands.compare_command)

    noise = subcommands.add_parser(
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
    noise.add_argument("--measurements", help="also write the aligned estimate's positions (t,x,y,z): the "
                       "measurements for gpnoise filter")  # fmt: skip
    noise.add_argument("--truth", help="also write the reference's positions at the same times (t,x,y,z): "
                       "gpnoise filter --truth")  # fmt: skip
    noise.set_defaults(run=commands.noise_command)

    filt = subcommands.add_parser(
        "filter",
        help="filter a measurement CSV with a GP noise model, writing estimates and covariances",
        description="Run a filter on measurements (CSV: a time column 't' and one column per axis; empty cells "
        "are missing). The noise model is a fit (--noise: the JSON of `gpnoise fit --json`, or the NetCDF "
        "posterior of `gpnoise fit --out`, whose draws are propagated) or a family and its parameters (--kernel, "
        "--param or [noise]). The system is a motion model (--model and its intensity: --position-var, --accel-var "
        "or --jerk-var; the state starts at the first observed values, every component with variance --prior-var, "
        "default 1) or matrices F, H, Q, x0, P0, from flags or the "
        "[system] section of a TOML/JSON --config ([noise], [filter] likewise; flags override the file). A fit "
        "from measurements (`gpnoise fit --system ...`) brings its own motion model. Writes t, the state means "
        "and the upper triangle of each covariance (columns cov_<a>_<b>).\n\n"
        "examples:\n"
        "  gpnoise fit noise.csv --kernel exponential+white --json > fit.json\n"
        "  gpnoise filter z.csv --noise fit.json --accel-var 0.06 -o estimates.csv\n"
        "  gpnoise fit noise.csv --kernel exponential+white --method nuts --out post.nc\n"
        "  gpnoise filter z.csv --noise post.nc --draws 200 --accel-var 0.06 -o estimates.csv\n"
        "  gpnoise filter z.csv --config model.toml --method paper --window 5 -o estimates.csv",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    filt.add_argument("file", help="measurement CSV (t, one column per axis)")
    filt.add_argument("--config", help="TOML or JSON file with [system], [noise], [filter]")
    filt.add_argument("--noise", metavar="FIT", help="a fit: fit --json's JSON (its parameters) or fit --out's NetCDF")
    filt.add_argument("--draws", type=_positive_int,
                      help="with a NetCDF posterior: propagate this many of its draws, at random (seed 0), and write "
                      "their mixture (default 200)")  # fmt: skip
    filt.add_argument("--plug-in", action="store_true", help="with a NetCDF posterior: filter at its posterior mean")
    filt.add_argument("--model", choices=("constant_velocity", "random_walk", "constant_acceleration", "matrices"),
                      help="system model (default constant_velocity)")  # fmt: skip
    filt.add_argument("--position-var", type=float, help="random-walk intensity (position diffusion per second)")
    filt.add_argument("--accel-var", type=float, help="constant-velocity intensity (white acceleration's density)")
    filt.add_argument("--jerk-var", type=float, help="constant-acceleration intensity (white jerk's density)")
    filt.add_argument("--prior-var", type=float, help="every state component's starting variance (default 1)")
    filt.add_argument("--kernel", help=f"noise family (default {DEFAULT_FAMILY}): {FAMILY_HELP}")
    filt.add_argument("--param", action="append", help="noise parameter name=value (repeatable)")
    filt.add_argument(
        "--method", choices=("augmented", "exact", "kalman", "paper", "paper_conditioned", "ar"),
        help="filter method (default augmented, the exact filter)",
    )  # fmt: skip
    filt.add_argument("--window", type=_window, help="window N for paper / ar, or 'auto' with --k-min")
    filt.add_argument("--k-min", type=float, help="with --window auto: the smallest N that leaves out only "
                      "measurements whose noise correlates with the newest by less than this")  # fmt: skip
    filt.add_argument("--truth", help="CSV of the measured quantity's true values at the measurements' times "
                      "(gpnoise noise --truth): print the filter's mean NEES and 95%% coverage against it")  # fmt: skip
    filt.add_argument("-o", "--output", required=True, help="output CSV")
    filt.set_defaults(run=commands.filter_command)
    fused = subcommands.add_parser(
        "fuse",
        help="fuse several sensors on their own clocks, each with its own GP noise, writing estimates",
        description="Filter several sensors together: a TOML or JSON --config with [system] (a motion model and "
        "its intensity, axes = the position axes; or matrices F, H, Q, x0, P0), [filter] method, and one "
        "[sensor.NAME] per sensor: file (a CSV with t and one column per axis, relative to the configuration's "
        "folder; empty cells are missing), axes (the position axis each column measures, default 0, 1, ...; H for "
        "the matrices model), kernel and its parameters. --fit first fits every sensor's family jointly from the "
        "fused measurements (the parameters are the start). Writes t (the union of the sensors' times), the state "
        "means and the upper triangle of each covariance; prints each sensor's mean NIS.\n\nexamples:\n"
        "  gpnoise fuse --config fusion.toml -o estimates.csv\n"
        "  gpnoise fuse --config fusion.toml --fit --method kalman -o white.csv",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    fused.add_argument("--config", required=True, help="TOML or JSON file with [system], [filter], [sensor.NAME]")
    fused.add_argument("--method", choices=FUSE_METHODS,
                       help="augmented (exact, the default) or kalman (white noise, R = k(0))")  # fmt: skip
    fused.add_argument("--fit", action="store_true", help="fit every sensor's noise family first (ML-II, jointly)")
    fused.add_argument("--restarts", type=_positive_int, default=3, help="--fit's starting points (default 3)")
    fused.add_argument("-o", "--output", required=True, help="output CSV")
    fused.set_defaults(run=fuse_command)
    many = subcommands.add_parser(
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
    _axes_option(many)
    many.add_argument("-o", "--output", required=True, help="results CSV (resumed if it exists)")
    many.set_defaults(run=commands.fit_many_command)

    books = subcommands.add_parser(
        "notebooks",
        help="run notebooks and write executed HTML copies, for reading without Jupyter",
        description="Execute each notebook in a fresh kernel and write <name>.html into --out (figures embedded). "
        "With no paths, the four teaching notebooks the package ships (notebooks/ in a clone). Needs the notebooks "
        "extra.\n\n"
        "examples:\n  gpnoise notebooks --out html\n  gpnoise notebooks notebooks/01_*.ipynb --out html --quick",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    books.add_argument("paths", nargs="*", help="notebook files (default: the package's teaching notebooks)")
    books.add_argument("--out", default="notebooks-html", help="output directory (default: notebooks-html)")
    books.add_argument("--quick", action="store_true", help="fewer seeds and draws, as the docs build")
    books.set_defaults(run=commands.notebooks_command)
    return parser
