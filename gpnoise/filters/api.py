"""The front door: ``gpnoise.filter`` and ``gpnoise.smooth`` with input checks.

Data flow: (system, z, t, noise kernel) -> one of the filters -> FilterResult.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gpnoise.errors import InputError
from gpnoise.filters.augmented import (
    ar_block,
    augment,
    kalman_recursion,
    project,
    smooth_augmented,
    state_space_block,
    white_block,
)
from gpnoise.filters.exact import exact_filter, exact_smoother
from gpnoise.filters.paper import paper_filter
from gpnoise.filters.result import FilterResult, SmootherResult
from gpnoise.kernels import Kernel
from gpnoise.system import LinearGaussian
from gpnoise.validation import check_kernels, check_measurements, check_times, regular_spacing

METHODS = ("kalman", "exact", "augmented", "paper", "ar")


def _check_window(method: str, window: object) -> int | None:
    if window is None:
        if method == "ar":
            raise InputError("window: the 'ar' method needs window=N >= 1 (AR order N - 1)")
        return None
    if method not in ("paper", "ar"):
        raise InputError(f"window: only the 'paper' and 'ar' methods take a window, not {method!r}")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise InputError(f"window: expected an integer N >= 1, got {window!r}")
    return int(window)


def filter(  # noqa: A001 - the public name the design asks for
    system: LinearGaussian,
    z: object,
    t: object = None,
    noise: Kernel | Sequence[Kernel] | None = None,
    method: str = "augmented",
    window: int | None = None,
) -> FilterResult:
    """Filter measurements z of a linear-Gaussian system whose noise is a Gaussian process.

    Parameters
    ----------
    system : LinearGaussian
        x_{k+1} = F x_k + w_k, z_k = H x_k + v_k.
    z : array_like, shape (T, m) or (T,)
        Measurements; NaN entries are missing (predict without update; the noise process
        still advances).
    t : array_like, shape (T,), optional
        Strictly increasing measurement times, default 0..T-1.
    noise : Kernel or list of m Kernels
        Measurement-noise kernel, independent on every axis (one shared kernel, the paper's
        isotropic model), or one kernel per axis.
    method : {"augmented", "exact", "kalman", "paper", "ar"}
        "augmented": exact, O(1) per step, needs a state-space kernel.
        "exact": dense batch conditioning, any kernel, O(T^3): the reference.
        "kalman": white noise with R = k(0) per axis (ignores correlation).
        "paper": Kurtz & Lin Theorem 1, corrected; an approximation (``window`` N or None).
        "ar": AR(N-1) approximation of any stationary kernel on a regular grid.
    window : int, optional
        N for "paper" (None: full history) and "ar" (required).

    Returns
    -------
    FilterResult
    """
    if not isinstance(system, LinearGaussian):
        raise InputError(f"system: expected a gpnoise.LinearGaussian, got {type(system).__name__}")
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if noise is None:
        raise InputError("noise: a noise kernel is required (for example gpnoise.kernels.Matern32(...))")
    z = check_measurements(z, system.measurement_dim)
    num_steps = z.shape[0]
    times = check_times(t, num_steps)
    kernels = check_kernels(noise, system.measurement_dim)
    window = _check_window(method, window)
    system.transitions(num_steps)  # validates per-step F and Q against T
    if method == "exact":
        return exact_filter(system, z, times, kernels)
    if method == "paper":
        return paper_filter(system, z, times, kernels, window)
    if method == "kalman":
        blocks = [white_block(kernel, num_steps) for kernel in kernels]
    elif method == "augmented":
        blocks = [state_space_block(kernel, times) for kernel in kernels]
    else:
        spacing = regular_spacing(times)
        blocks = [ar_block(kernel, spacing, window - 1, num_steps) for kernel in kernels]
    model = augment(system, blocks, num_steps)
    return project(method, kalman_recursion(model, z), system.state_dim)


def smooth(
    system: LinearGaussian,
    z: object,
    t: object = None,
    noise: Kernel | Sequence[Kernel] | None = None,
    method: str = "augmented",
) -> SmootherResult:
    """Exact smoothing E[x_t | z_1..T]: RTS on the augmented model, or the dense reference.

    Parameters as in :func:`filter`; ``method`` is "augmented" (O(T), state-space kernels)
    or "exact" (dense, any kernel).
    """
    if method not in ("augmented", "exact"):
        raise InputError(f"method: smoothing supports 'augmented' or 'exact', got {method!r}")
    if noise is None:
        raise InputError("noise: a noise kernel is required")
    if not isinstance(system, LinearGaussian):
        raise InputError(f"system: expected a gpnoise.LinearGaussian, got {type(system).__name__}")
    z = check_measurements(z, system.measurement_dim)
    times = check_times(t, z.shape[0])
    kernels = check_kernels(noise, system.measurement_dim)
    system.transitions(z.shape[0])
    if method == "exact":
        return exact_smoother(system, z, times, kernels)
    blocks = [state_space_block(kernel, times) for kernel in kernels]
    return smooth_augmented(augment(system, blocks, z.shape[0]), z)
