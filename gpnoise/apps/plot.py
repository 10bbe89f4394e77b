"""Figures with matplotlib: every function takes data or results and an optional Axes, and returns the Axes.

Nothing here changes matplotlib's global style; colours come from one small palette.
The posterior figure is drawn by ArviZ, which lays out its own grid, so it returns a Figure.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gpnoise.errors import InputError
from gpnoise.series import acf as sample_acf
from gpnoise.series import white_noise_band

__all__ = ["AXIS_NAMES", "COLORS", "method_style", "plot_acf", "plot_comparison", "plot_filter",
           "plot_nees", "plot_noise_samples", "plot_pair", "plot_posterior"]  # fmt: skip

#: One palette for the package's figures (colour-blind safe: Okabe & Ito).
COLORS = {
    "data": "#000000",
    "truth": "#000000",
    "exact": "#0072B2",
    "kalman": "#D55E00",
    "paper": "#009E73",
    "paper_conditioned": "#F0E442",
    "ar": "#CC79A7",
    "gp": "#0072B2",
    "iid": "#E69F00",
    "band": "#56B4E9",
    "plugin": "#E69F00",  # a point estimate plugged in (ML-II, MAP)
    "posterior": "#0072B2",  # a posterior mixture (NUTS, Laplace)
}
AXIS_NAMES = ("x", "y", "z")
#: Method names and labels as they appear in tables (longest prefix first), to their palette key.
_METHOD_KEYS = (
    ("paper-conditioned", "paper_conditioned"),
    ("paper_conditioned", "paper_conditioned"),
    ("paper", "paper"),
    ("kalman", "kalman"),
    ("white", "kalman"),
    ("ar", "ar"),
    ("exact", "exact"),
    ("augmented", "exact"),
)


def method_style(label: str) -> dict:
    """Line style of a filter by its method name or table label ("paper N=5", "exact (augmented)"):
    one colour per method in every figure, and the window by dash (N=2 dotted, N=5 dashed, full solid)."""
    key = next((key for prefix, key in _METHOD_KEYS if label.lower().startswith(prefix)), None)
    style = {"color": COLORS[key]} if key else {}
    if "N=2" in label:
        style["linestyle"] = ":"
    elif "N=5" in label and key != "ar":
        style["linestyle"] = "--"
    return style


def _axes(ax):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    return ax


def plot_acf(v: np.ndarray, max_lag: int = 40, ax=None, label: str | None = None, color: str | None = None, dt=None):
    """Sample ACF per axis of v (T, m) with the 95% band of white noise (Box & Jenkins).

    ``dt``: the sampling step, to label lags in seconds as well.
    """
    ax = _axes(ax)
    values = np.asarray(v, dtype=float)
    values = values[:, None] if values.ndim == 1 else values
    correlation = sample_acf(values, max_lag)
    lags = np.arange(max_lag + 1)
    for axis in range(values.shape[1]):
        name = AXIS_NAMES[axis] if values.shape[1] <= 3 else str(axis)
        text = f"{label} {name}" if label else name
        ax.plot(lags, correlation[:, axis], marker="o", markersize=2.5, linewidth=1.0, label=text, color=color)
    band = white_noise_band(values.shape[0])
    ax.axhspan(-band, band, color=COLORS["band"], alpha=0.25, label="95% band of white noise")
    ax.axhline(0.0, color="0.4", linewidth=0.6)
    ax.set_xlabel("lag (steps)" if dt is None else f"lag (steps of {1e3 * dt:.1f} ms)")
    ax.set_ylabel("autocorrelation")
    ax.set_ylim(min(-0.3, float(np.min(correlation)) - 0.05), 1.05)
    ax.legend(fontsize="small", ncols=2)
    return ax


def plot_noise_samples(
    t: np.ndarray,
    actual: np.ndarray,
    samples: np.ndarray,
    ax=None,
    label: str = "GP model",
    color: str | None = None,
    scale: float = 1.0,
    unit: str = "",
):
    """One axis of an actual noise series beside series sampled from a model (the paper's Fig. 1).

    actual : (T,); samples : (k, T). ``scale`` multiplies the values (1e3 for mm).
    """
    ax = _axes(ax)
    colour = color or COLORS["gp"]
    for i, series in enumerate(np.atleast_2d(samples)):
        ax.plot(
            t, scale * series, color=colour, alpha=0.55, linewidth=0.8, label=f"samples, {label}" if i == 0 else None
        )
    ax.plot(t, scale * np.asarray(actual), color=COLORS["data"], linewidth=1.1, label="actual")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"noise{f' ({unit})' if unit else ''}")
    ax.legend(fontsize="small", loc="upper right")
    return ax


def plot_filter(
    result,
    t: np.ndarray,
    truth: np.ndarray | None = None,
    z: np.ndarray | None = None,
    state: int = 0,
    ax=None,
    level: float = 0.95,
    label: str | None = None,
    color: str | None = None,
):
    """A filter's estimate of one state coordinate with its central ``level`` band (the paper's Fig. 3)."""
    import scipy.stats

    ax = _axes(ax)
    colour = color or COLORS["exact"]
    mean = result.mean[:, state]
    half = scipy.stats.norm.ppf(0.5 + level / 2) * np.sqrt(result.cov[:, state, state])
    if z is not None:
        zz = np.asarray(z, dtype=float)
        ax.plot(t, zz if zz.ndim == 1 else zz[:, 0], ".", color="0.55", markersize=3, label="measurements")
    ax.fill_between(t, mean - half, mean + half, color=colour, alpha=0.2, linewidth=0, label=f"{level:.0%} band")
    ax.plot(t, mean, color=colour, linewidth=1.4, label=label or result.method)
    if truth is not None:
        tr = np.asarray(truth, dtype=float)
        ax.plot(t, tr if tr.ndim == 1 else tr[:, state], "--", color=COLORS["truth"], linewidth=1.0, label="truth")
    ax.set_xlabel("time")
    ax.legend(fontsize="small", loc="upper right")
    return ax


def plot_comparison(table, ax=None, title: str | None = None):
    """ELPD of each kernel family with its standard error, and the difference to the best (dse)."""
    ax = _axes(ax)
    names = list(table.index)
    positions = np.arange(len(names))[::-1]
    ax.errorbar(table["elpd"], positions, xerr=table["se"], fmt="o", color=COLORS["exact"], label="elpd +- se")
    best = float(table["elpd"].iloc[0])
    ax.errorbar(
        best + table["elpd_diff"],
        positions - 0.2,
        xerr=table["dse"],
        fmt="^",
        color=COLORS["kalman"],
        markersize=4,
        label="difference to best +- dse",
    )
    ax.axvline(best, color="0.5", linestyle=":", linewidth=0.8)
    ax.set_yticks(positions, names)
    ax.set_xlabel("expected log predictive density (one step ahead)")
    if title:
        ax.set_title(title)
    ax.legend(fontsize="small", loc="best")
    return ax


def plot_nees(nees_by_filter: dict[str, np.ndarray], dof: int, ax=None, band: tuple[float, float] | None = None):
    """Mean NEES over time per filter, with the chi-square band of a calibrated filter."""
    ax = _axes(ax)
    for name, values in nees_by_filter.items():
        ax.plot(np.asarray(values), label=name, linewidth=1.0, **method_style(name))
    if band is not None:
        ax.axhspan(*band, color=COLORS["band"], alpha=0.3, label="calibrated (chi-square band)")
    ax.axhline(dof, color="0.3", linewidth=0.7)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("mean NEES")
    ax.legend(fontsize="small", ncols=2)
    return ax


def plot_posterior(tree, var_names: Sequence[str] | None = None, kind: str = "trace"):
    """ArviZ's trace (``kind="trace"``) or pair (``"pair"``) plot of a fit_posterior DataTree; returns the Figure."""
    import arviz as az

    if kind == "trace":
        collection = az.plot_trace_dist(tree, var_names=var_names, backend="matplotlib")
    elif kind == "pair":
        collection = az.plot_pair(tree, var_names=var_names, backend="matplotlib")
    else:
        raise InputError(f"kind: expected 'trace' or 'pair', got {kind!r}")
    return collection.viz.dataset["figure"].item()


def plot_pair(tree, x: str = "variance", y: str | None = None, ax=None, max_points: int = 2000):
    """Posterior draws of two parameters on log axes (default: the noise variance against the motion's
    intensity, for a fit from measurements), with their log-scale correlation in the title."""
    ax = _axes(ax)
    posterior = tree["posterior"]
    if y is None:
        system = tree.attrs.get("gpnoise_system")
        if not system:
            raise InputError("y: name the second parameter (this posterior has no motion model)")
        from gpnoise.families.motion import MOTIONS

        y = MOTIONS[system][1]
    for name in (x, y):
        if name not in posterior.data_vars:
            raise InputError(f"plot_pair: the posterior has no {name!r}")
    xs = np.asarray(posterior[x].values, dtype=float).ravel()
    ys = np.asarray(posterior[y].values, dtype=float).ravel()
    step = max(1, xs.size // max_points)
    ax.scatter(xs[::step], ys[::step], s=4, alpha=0.4, color=COLORS.get("posterior", "C0"))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    corr = float(np.corrcoef(np.log(xs), np.log(ys))[0, 1])
    ax.set_title(f"posterior draws: corr(log {x}, log {y}) = {corr:+.2f}")
    return ax
