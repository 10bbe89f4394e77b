"""Bounded cost: estimate a computation's memory and time before it starts.

Dense methods grow as T^2 in memory and T^3 in time, the paper's full-history filter as
T^2 and T^3 too, an AR window as N^3 per step. Each entry point asks :func:`check_cost`
first: past the memory available it refuses with an InputError that says how much it would
need and what to use instead; past :data:`WARN_SECONDS` of estimated work it warns
(:class:`gpnoise.errors.CostWarning`).

The memory available is the smallest of: the ``GPNOISE_MEMORY_LIMIT`` environment variable
(bytes, or with a K/M/G suffix), the address-space limit (``ulimit -v``) left after what
the process already maps, and the memory the operating system reports available.
"""

from __future__ import annotations

import math
import os
import warnings

from gpnoise.errors import CostWarning, InputError

__all__ = ["FLOPS", "MEMORY_FRACTION", "WARN_SECONDS", "available_memory", "check_cost", "check_dense",
           "check_draws", "check_simulation", "check_state", "require"]  # fmt: skip

#: Estimated floating-point operations per second of one core (measured order on this
#: project's 2-core machines; the estimates only decide when to warn).
FLOPS = 2e9

#: Warn when a computation is estimated to run longer than this.
WARN_SECONDS = 60.0

#: Refuse when a computation needs more than this fraction of the memory available.
MEMORY_FRACTION = 0.8


def _parse_bytes(text: str) -> float:
    units = {"K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
    text = text.strip().upper().removesuffix("B")
    factor = units.get(text[-1:], 1)
    number = text[:-1] if text[-1:] in units else text
    try:
        value = float(number) * factor
    except ValueError:
        raise InputError(f"GPNOISE_MEMORY_LIMIT: expected bytes such as 8G, got {text!r}") from None
    if not value > 0:
        raise InputError(f"GPNOISE_MEMORY_LIMIT: expected a positive size, got {text!r}")
    return value


def _proc_kib(path: str, key: str) -> float | None:
    try:
        with open(path) as handle:
            for line in handle:
                if line.startswith(key + ":"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        return None
    return None


def available_memory() -> float:
    """Bytes this process may still allocate (see the module docstring); inf if unknown."""
    limits = [math.inf]
    if "GPNOISE_MEMORY_LIMIT" in os.environ:
        limits.append(_parse_bytes(os.environ["GPNOISE_MEMORY_LIMIT"]))
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            mapped = _proc_kib("/proc/self/status", "VmSize") or 0.0
            limits.append(max(float(soft) - mapped, 0.0))
    except (ImportError, OSError, ValueError):
        pass
    system = _proc_kib("/proc/meminfo", "MemAvailable")
    if system is not None:
        limits.append(system)
    return min(limits)


def _gib(size: float) -> str:
    return f"{size / 2**30:.3g} GiB"


def require(what: str, memory_bytes: float, flops: float, instead: str) -> None:
    """Refuse ``what`` if it needs more memory than is available; warn if it will run long."""
    available = available_memory()
    if memory_bytes > MEMORY_FRACTION * available:
        raise InputError(
            f"{what} needs about {_gib(memory_bytes)} of memory, more than the {_gib(available)} available; {instead}"
        )
    seconds = flops / FLOPS
    if seconds > WARN_SECONDS:
        warnings.warn(
            f"{what} is estimated to take about {seconds:.0f} s ({flops:.2g} operations); {instead}",
            CostWarning,
            stacklevel=3,
        )


def check_cost(method: str, system, z, window: int | None) -> None:
    """Estimates for the filters of :func:`gpnoise.filter` (z (T, m) checked; system checked)."""
    steps, m = z.shape
    n = system.state_dim
    if method == "exact":
        # joint covariances of (x, z): (Tn)^2, Tn Tm, (Tm)^2 doubles, about three live copies
        size = steps * (n + m)
        require(
            f"the dense exact filter at T = {steps} (state {n}, {m} axes)",
            3 * 8.0 * size**2,
            (steps * m) ** 3 / 3 + 2 * (steps * n) ** 2 * steps * m,
            "use method='augmented' (exact, O(T)) for a state-space kernel, or a window with 'paper'",
        )
    elif method in ("paper", "paper_conditioned"):
        history = steps if window is None else min(window, steps)
        entries = history * m
        require(
            f"the paper's filter with a window of {history} steps at T = {steps}",
            2 * 8.0 * entries**2 + 8.0 * steps * (2 * n * n + m * m),
            steps * (entries**2 * (n + m) + entries * n * n) / 3,  # the window fills: sum_k k^2
            "give a window N (window=N) or use method='augmented'",
        )
    elif method in ("augmented", "kalman"):
        require(
            f"storing the {method} filter's moments at T = {steps} (state {n})",
            8.0 * steps * (2 * n * n + 2 * n + 2 * m * m + 2 * m + 1),
            0.0,
            "use gpnoise.filters.api.filter_chunks (pieces with bounded memory) or the command line",
        )
    elif method == "ar":
        order = min(window or 1, steps)
        size = n + m * max(order - 1, 1)
        require(
            f"the AR filter with window {order} at T = {steps} (augmented state {size})",
            4 * 8.0 * size**2 + 8.0 * steps * (2 * n * n + 2 * n + m * m + m),
            steps * 6.0 * size**3,
            "use a shorter window or method='augmented'",
        )


def check_dense(what: str, points: int, copies: int = 3) -> None:
    """A dense T x T Gram matrix and its factor (dense likelihoods and fits)."""
    require(
        f"{what} on T = {points} points (dense, no state-space form)",
        copies * 8.0 * points**2,
        points**3 / 3,
        "use a state-space family (exponential, matern32, matern52, each +white) or subsample the series",
    )


def check_simulation(what: str, steps: int, axes: int, num: int, dim: int | None) -> None:
    """Simulating ``num`` series of ``axes`` axes at ``steps`` times: a state-space form of dimension ``dim``
    (its normals, per-step roots and states), or a dense Gram matrix and its Cholesky factor (``dim`` None)."""
    series = float(num) * steps * axes
    if dim is None:
        require(
            f"{what} at T = {steps} times (dense: no state-space form)",
            8.0 * (3.0 * float(steps) ** 2 + 2.0 * series),
            float(steps) ** 3 / 3 + float(steps) ** 2 * num * axes,
            "simulate fewer times, or use a kernel with a state-space form (Matern, SHO, their sums and products)",
        )
    else:
        require(
            f"{what}: {num} series x {steps} times x {axes} axes (state {dim})",
            8.0 * (series * (3.0 * dim + 3.0) + 3.0 * steps * dim * dim),
            series * dim * (2.0 * dim + 4.0),
            "simulate fewer series, times or axes at once",
        )


def check_state(what: str, state_dim: int) -> None:
    """A model whose state has ``state_dim`` entries: its (n, n) covariances (a few copies) must fit."""
    require(f"{what} with a state of {state_dim} entries", 8.0 * 4.0 * float(state_dim) ** 2,
            float(state_dim) ** 3, "use fewer dimensions")  # fmt: skip


def check_draws(what: str, chains: int, draws: int, params: int, cells: int) -> None:
    """A posterior of ``chains`` x ``draws`` draws of ``params`` parameters, with its pointwise log-likelihood
    over ``cells`` observed cells (the log_likelihood group that PSIS-LOO reads): both must fit in memory."""
    total = float(chains) * float(draws)
    require(f"{what} of {chains} chains x {draws} draws ({params} parameters, {cells} cells each)",
            8.0 * total * (3.0 * params + 2.0 * cells), total * cells * 50.0,
            "take fewer draws or chains")  # fmt: skip
