"""The paper's two rules for its window N (Kurtz & Lin, Section 4), parsed once at the edge.

- ``k_min``: the smallest N whose neglected measurements all correlate with the newest one by less than
  k_min: abs(rho(tau)) < k_min for every lag tau the window leaves out, rho = k(tau) / k(0) the noise's
  correlation on each axis (k(0) with its white part). The paper writes k(t, t + l) < k_min; the correlation
  makes the threshold independent of the noise's units.
- ``p_max``: the full history until every filtered variance P_t[i, i] falls below p_max[i], then a sliding
  window of the length reached (the paper's filter only, which is where a history grows).

The window counts time steps: N holds the N - 1 steps before the current one (N = 1 is the white Kalman
filter). On an irregular grid the shortest lag that window N leaves out is min_t (t_t - t_{t-N}), and the
rule bounds the correlation over every lag from there on (the kernels evaluated on a grid as fine as the
shortest gap, at most MAX_LAGS points, and at that lag itself).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gpnoise.errors import InputError
from gpnoise.kernels import Kernel
from gpnoise.validation import shown

__all__ = ["MAX_LAGS", "WINDOWED", "WindowRule", "check_window", "correlation_window"]

#: The methods that take a window N.
WINDOWED = ("paper", "paper_conditioned", "ar")

#: The most lags at which the k_min rule evaluates the kernels on an irregular grid.
MAX_LAGS = 200_000


@dataclass(frozen=True)
class WindowRule:
    """``window="auto"``: the paper's rule for N, one of the two thresholds.

    Attributes
    ----------
    k_min : float or None
        The correlation below which a past measurement is left out, in (0, 1).
    p_max : ndarray, shape (n,), or None
        The filtered variances below which the history stops growing (np.inf: a coordinate not watched).
    """

    k_min: float | None = None
    p_max: np.ndarray | None = None


def check_window(
    method: str, window: object, k_min: object = None, p_max: object = None, state_dim: int = 0, where: str = ""
) -> int | WindowRule | None:
    """The window for the paper's filter (None: full history) and 'ar' (required): an integer N >= 1, or
    ``"auto"`` with exactly one of ``k_min`` (any windowed method) and ``p_max`` (the paper's filter; a
    number or one per state coordinate); InputError otherwise. ``where`` names a caller that takes no rule
    (only an integer N)."""
    if window is None:
        if method == "ar":
            raise InputError("window: the 'ar' method needs window=N >= 1 (AR order N - 1) or window='auto' with k_min")
        if k_min is not None or p_max is not None:
            raise InputError("window: k_min and p_max choose the window of window='auto'; pass window='auto'")
        return None
    if method not in WINDOWED:
        raise InputError(f"window: only the {', '.join(map(repr, WINDOWED))} methods take a window, not {method!r}")
    if isinstance(window, str) and window == "auto":
        if where:
            raise InputError(
                f"window: {where} takes an integer N; window='auto' (with k_min or p_max) is gpnoise.filter's"
            )
        return _rule(method, k_min, p_max, state_dim)
    if k_min is not None or p_max is not None:
        raise InputError(f"window: k_min and p_max go with window='auto', not with window={shown(window)}")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise InputError(f"window: expected an integer N >= 1 or 'auto', got {shown(window)}")
    return int(window)


def _rule(method: str, k_min: object, p_max: object, state_dim: int) -> WindowRule:
    if (k_min is None) == (p_max is None):
        raise InputError("window: 'auto' needs exactly one of k_min (a correlation) and p_max (a filtered variance)")
    if k_min is not None:
        if isinstance(k_min, bool) or not isinstance(k_min, (int, float, np.floating, np.integer)):
            raise InputError(f"k_min: expected a correlation in (0, 1), got {shown(k_min)}")
        if not 0.0 < float(k_min) < 1.0:
            raise InputError(f"k_min: expected a correlation in (0, 1), got {float(k_min)!r}")
        return WindowRule(k_min=float(k_min))
    if method == "ar":
        raise InputError("p_max: the covariance rule grows the paper filter's history; 'ar' takes k_min")
    try:
        thresholds = np.broadcast_to(np.asarray(p_max, dtype=float), (state_dim,)).copy()
    except (TypeError, ValueError):
        raise InputError(
            f"p_max: expected a variance or {state_dim} of them (one per state), got {shown(p_max)}"
        ) from None
    if np.isnan(thresholds).any() or np.any(thresholds <= 0.0):
        raise InputError(f"p_max: expected positive variances (np.inf for a coordinate not watched), got {p_max!r}")
    thresholds.flags.writeable = False
    return WindowRule(p_max=thresholds)


def correlation_window(kernels: Sequence[Kernel], times: np.ndarray, k_min: float) -> int:
    """The k_min rule: the smallest N such that abs(k(tau) / k(0)) < k_min on every axis for every lag tau that a
    window of N steps leaves out; T (the whole series) when even the longest lag correlates more.

    Parameters
    ----------
    kernels : list of m Kernel
        The noise of each axis.
    times : ndarray, shape (T,)
        Strictly increasing times.
    k_min : float
        The correlation threshold, in (0, 1).

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Exponential
    >>> from gpnoise.filters.windows import correlation_window
    >>> # exp(-l / 5) < 0.1 from l = 12 on (exp(-11 / 5) = 0.11, exp(-12 / 5) = 0.09): N = 12 holds 11 past steps
    >>> correlation_window([Exponential(1.0, 5.0)], np.arange(100.0), 0.1)
    12
    """
    steps = times.size
    if steps < 2:
        return 1
    gaps = np.diff(times)
    span = float(times[-1] - times[0])
    grid_step = max(float(gaps.min()), span / MAX_LAGS)
    grid = np.arange(1, int(np.ceil(span / grid_step)) + 1) * grid_step
    correlation = np.zeros(grid.size)
    parts = []
    for kernel in kernels:
        _, colored = kernel.split_white()
        if colored is not None:
            parts.append((colored, float(kernel.variance_at_zero)))
            correlation = np.maximum(correlation, np.abs(colored(grid)) / parts[-1][1])
    if not parts:
        return 1
    tail = np.maximum.accumulate(correlation[::-1])[::-1]  # tail[i] = max over grid points from grid[i] on

    def neglects_only_weak(window: int) -> bool:
        shortest = float(np.min(times[window:] - times[:-window]))  # nondecreasing in the window
        at = max(abs(float(colored(np.array([shortest]))[0])) / k0 for colored, k0 in parts)
        first = np.searchsorted(grid, shortest)
        return max(at, float(tail[first]) if first < grid.size else 0.0) < k_min

    if not neglects_only_weak(steps - 1):
        return steps
    low, high = 1, steps - 1  # the predicate holds at high; find the first window where it does
    while low < high:
        middle = (low + high) // 2
        if neglects_only_weak(middle):
            high = middle
        else:
            low = middle + 1
    return low
