"""Assembling the augmented linear-Gaussian model that the Kalman core runs on.

For a Markovian noise kernel, v_t = h^T s_t + e_t with s a linear Gauss-Markov process; the
augmented state y = [x; s_1; ...; s_m] follows a linear-Gaussian model with white
measurement noise e (possibly zero), so the Kalman recursion on y is exact (Bryson &
Henrikson 1968 for AR(1), generalised here to any Markovian GP). The white Kalman filter is
the same model with no noise state and R = k(0); the AR(p) window is a discrete-time noise
state of the last p noise values (Yule-Walker).

Everything is built for S noise models at once (S posterior draws; a single kernel is S = 1),
on step classes: U distinct transitions and the class of each gap (one class on a regular
grid, one per gap otherwise).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from gpnoise._constants import DENSE_JITTER, EXACT_GRID_RTOL, GRID_ROUNDING
from gpnoise.families.builders import NoiseArrays, family_model
from gpnoise.families.coregional import coregional_arrays
from gpnoise.families.registry import Family
from gpnoise.filters.kalman import Model
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, is_regular

__all__ = ["CLASS_SAMPLE", "SHARED_CLASS_FRACTION", "SHARED_CLASS_LIMIT", "NoiseBlock", "StepClasses",
           "ar_noise", "arrays_block", "assemble", "coregional_block", "family_noise", "kernel_noise", "method_block",
           "noise_model", "one_step_model", "series_classes", "step_classes", "white_noise"]  # fmt: skip

#: Gaps sampled to decide whether sharing step classes pays; share when the distinct gaps number
#: at most this fraction of the gaps (or SHARED_CLASS_LIMIT).
CLASS_SAMPLE = 1000
SHARED_CLASS_FRACTION = 0.125
SHARED_CLASS_LIMIT = 64


class NoiseBlock(NamedTuple):
    """Discrete models of one axis's noise for S draws: v_t = observation @ s_t + e_t.

    transition, process_cov : (S, U, d, d) per step class;  initial_cov : (S, d, d) (stationary);
    observation : (d,);  white_variance : (S,).
    """

    transition: np.ndarray
    process_cov: np.ndarray
    initial_cov: np.ndarray
    observation: np.ndarray
    white_variance: np.ndarray


class StepClasses(NamedTuple):
    """The distinct gaps (U,) and, for each of the T - 1 gaps, its class."""

    gaps: np.ndarray
    index: np.ndarray


def step_classes(system: LinearGaussian | ContinuousLinear | None, times: np.ndarray) -> StepClasses:
    """One class on a regular grid (gaps equal up to the times' rounding, :func:`_grid_rtol`); one per
    distinct gap when few distinct gaps repeat; else one per gap.

    Distinct gaps are compared exactly, so sharing a class changes no number; timestamps
    quantised by a clock (or a file's decimals) repeat few gap values, and then the model's
    memory and discretisation cost scale with those, not with T. Per-step F, Q stacks keep
    one class per gap.
    """
    gaps = np.diff(times)
    per_step = isinstance(system, LinearGaussian) and (system.F.ndim == 3 or system.Q.ndim == 3)
    if gaps.size and not per_step and is_regular(gaps, _grid_rtol(times, gaps)):
        return StepClasses(np.array([float(np.mean(gaps))]), np.zeros(gaps.size, dtype=np.int64))
    if isinstance(system, LinearGaussian) and not per_step:
        system.discretise(gaps)  # refuses a constant F on irregular gaps (unless F = I, Q = 0)
    if not gaps.size:
        return StepClasses(np.ones(1), np.zeros(0, dtype=np.int64))
    if per_step:
        return StepClasses(gaps, np.arange(gaps.size))
    # Share classes only when few gaps repeat many times: a small table stays in cache, while a
    # large one indexed out of order is slower than one class per gap in time order.
    sample = gaps[:: max(gaps.size // CLASS_SAMPLE, 1)]
    if np.unique(sample).size <= SHARED_CLASS_FRACTION * sample.size:
        distinct, index = np.unique(gaps, return_inverse=True)
        if distinct.size <= max(SHARED_CLASS_LIMIT, SHARED_CLASS_FRACTION * gaps.size):
            return StepClasses(distinct, index.astype(np.int64))
    return StepClasses(gaps, np.arange(gaps.size))


def _grid_rtol(times: np.ndarray, gaps: np.ndarray) -> float:
    """How far (relative) a gap may sit from the mean gap on a regular grid: EXACT_GRID_RTOL, or the
    rounding of the times themselves (each carries up to half an ulp of the largest |t|), if larger."""
    spacing = float(np.mean(gaps))
    largest = max(abs(float(times[0])), abs(float(times[-1])))  # the times increase
    rounding = GRID_ROUNDING * np.finfo(float).eps * largest
    return max(EXACT_GRID_RTOL, rounding / spacing) if spacing > 0 else EXACT_GRID_RTOL


def series_classes(times: np.ndarray) -> StepClasses:
    """Step classes of a noise series (no system)."""
    return step_classes(None, times)


def kernel_noise(kernel: Kernel, classes: StepClasses) -> NoiseBlock:
    """The exact discretisation of a kernel's state-space form (S = 1); a Coregional's or LMC's joint block."""
    from gpnoise.kernels.coregional import LMC, Coregional

    if isinstance(kernel, (Coregional, LMC)):
        return coregional_block(kernel, classes)
    form = kernel.state_space()
    transition, process_cov = form.transition(classes.gaps)
    return NoiseBlock(
        transition[None],
        process_cov[None],
        np.array(form.stationary_cov)[None],
        np.array(form.observation),
        np.array([form.white_variance]),
    )


def noise_model(block: NoiseBlock | NoiseArrays, gap: np.ndarray) -> Model:
    """The core's :class:`~gpnoise.filters.kalman.Model` of one noise process observed alone (S = 1, prior mean
    zero): a :class:`NoiseBlock` (one axis, or the joint block of m axes) or a compiled builder's
    :class:`~gpnoise.families.builders.NoiseArrays` (its sensitivities dropped). ``gap`` (T,) the class of each
    step's gap, -1 at the first step."""
    if isinstance(block, NoiseArrays):
        block = arrays_block(block)
    size = block.transition.shape[-1]
    axes = 1 if block.observation.ndim == 1 else block.observation.shape[0]
    return Model(block.transition, block.process_cov, gap, block.observation.reshape(1, axes, size),
                 block.white_variance.reshape(1, axes, axes), np.zeros((1, size)), block.initial_cov)  # fmt: skip


def coregional_block(noise, classes: StepClasses) -> NoiseBlock:
    """The joint noise block of m correlated axes (:class:`gpnoise.kernels.Coregional` or
    :class:`~gpnoise.kernels.LMC`, S = 1), assembled as the coregionalised families' models are
    (:func:`gpnoise.families.coregional.coregional_arrays`): per term, A = I (x) A_1, Q = B (x) Q_1,
    P_inf = B (x) P_1, observation I (x) h; the terms' states stacked, the white covariances B w + diag(white)
    summed (w a term kernel's own white part)."""
    units, mixing, white = [], [], 0.0
    for term in noise.terms:
        form = term.kernel.state_space()
        units.append((*form.transition(classes.gaps), form.stationary_cov, form.observation))
        mixing.append(term.B)
        white = white + form.white_variance * term.B + np.diag(term.white)
    return arrays_block(coregional_arrays(units, mixing, np.asarray(white, dtype=float), classes.gaps))


def arrays_block(arrays: NoiseArrays) -> NoiseBlock:
    """A compiled builder's :class:`~gpnoise.families.builders.NoiseArrays` (M = 1) as a :class:`NoiseBlock`
    (S = 1): observation (m, N), white_variance the measurement covariance (1, m, m)."""
    return NoiseBlock(arrays.transition, arrays.process_cov, arrays.prior_cov, arrays.measurement[0],
                      arrays.measurement_cov)  # fmt: skip


def white_noise(variance: np.ndarray, classes: StepClasses) -> NoiseBlock:
    """White noise for S draws: no state, variance (S,) (the classical Kalman filter's R)."""
    size = variance.size
    empty = np.zeros((size, classes.gaps.size, 0, 0))
    return NoiseBlock(empty, empty, np.zeros((size, 0, 0)), np.zeros(0), np.asarray(variance, dtype=float))


def family_noise(fam: Family, params: dict[str, np.ndarray], classes: StepClasses) -> NoiseBlock:
    """Exact noise models of a state-space family (Matern, SHO, Matern x cosine; +white) for S draws."""
    if fam.base is None:
        return white_noise(params["variance"], classes)
    names = [name for name in fam.noise_names if name != "white_variance"]
    size = params["variance"].size
    gaps = np.ascontiguousarray(classes.gaps, dtype=float)
    blocks = []
    for s in range(size):
        draw = np.array([params[name][s] for name in names])
        trans, proc, h, _, p0, *_ = family_model(fam.code, False, draw, gaps, False)
        blocks.append((trans[0], proc[0], p0[0]))
    observation = np.ascontiguousarray(h[0, 0])
    white = params["white_variance"] if fam.nugget else np.zeros(size)
    return NoiseBlock(
        np.stack([b[0] for b in blocks]), np.stack([b[1] for b in blocks]), np.stack([b[2] for b in blocks]),
        observation, np.asarray(white, dtype=float),
    )  # fmt: skip


def ar_noise(autocov: np.ndarray, white_variance: np.ndarray, classes: StepClasses) -> NoiseBlock:
    """AR(p) models of S colored processes on a regular grid from autocovariances (S, p + 1).

    Yule-Walker: Toeplitz(gamma_0..gamma_{p-1}) a = gamma_1..gamma_p (a relative jitter on
    gamma_0 keeps smooth kernels' nearly singular systems solvable), innovation variance
    gamma_0 - a^T gamma_{1..p}. State (v_t, ..., v_{t-p+1}), stationary covariance the
    Toeplitz matrix. Exact for the exponential kernel at p = 1; converges to exact as p grows.
    """
    size, order = autocov.shape[0], autocov.shape[1] - 1
    if order == 0:
        return white_noise(white_variance + autocov[:, 0], classes)
    toeplitz = autocov[:, np.abs(np.arange(order)[:, None] - np.arange(order)[None, :])]
    gram = toeplitz.copy()
    gram[:, np.arange(order), np.arange(order)] *= 1.0 + DENSE_JITTER
    coefficients = np.linalg.solve(gram, autocov[:, 1:, None])[..., 0]
    innovation_var = np.clip(autocov[:, 0] - np.sum(coefficients * autocov[:, 1:], axis=1), 0.0, None)
    companion = np.zeros((size, 1, order, order))
    companion[:, 0, 0, :] = coefficients
    companion[:, 0, 1:, :-1] = np.eye(order - 1)
    noise = np.zeros((size, 1, order, order))
    noise[:, 0, 0, 0] = innovation_var
    observation = np.zeros(order)
    observation[0] = 1.0
    return NoiseBlock(companion, noise, toeplitz, observation, np.asarray(white_variance, dtype=float))


def method_block(
    method: str,
    classes: StepClasses,
    lags: np.ndarray,
    exact: Callable[[], NoiseBlock],
    parts: Callable[[], tuple[np.ndarray, np.ndarray, Callable[[np.ndarray], np.ndarray] | None]],
) -> NoiseBlock:
    """One axis's noise block for S draws as a core method runs it: the one mapping from a method to its block,
    for kernel objects (:func:`gpnoise.filters.api.filter`) and for posterior draws (``filter_draws``) alike.

    'augmented': the exact state-space block, ``exact()``. The others read ``parts()`` = (the variance at lag
    0 (S,), the white part (S,), the colored autocovariance as a function of ``lags`` (p + 1,) from 0, giving
    (S, p + 1), or None for no colored part): 'kalman' is white noise of the variance at lag 0; 'ar' the white
    part plus the AR(p) model (:func:`ar_noise`) of the colored autocovariance (white noise of the variance when
    p = 0 or nothing is colored). Each is evaluated only when the method needs it."""
    if method == "augmented":
        return exact()
    variance, white, colored = parts()
    if method == "kalman" or colored is None or lags.size == 1:
        return white_noise(variance, classes)
    return ar_noise(colored(lags), white, classes)


def one_step_model(system: LinearGaussian | ContinuousLinear, kernels: list[Kernel], gap: float) -> Model:
    """The augmented model over one gap (one step class), each axis's noise from its kernel's
    exact state-space form: what an online filter or a filterpy loop steps through."""
    classes = StepClasses(np.array([gap]), np.zeros(1, dtype=np.int64))
    return assemble(system, classes, [kernel_noise(kernel, classes) for kernel in kernels])


def assemble(
    system: LinearGaussian | ContinuousLinear,
    classes: StepClasses,
    blocks: list[NoiseBlock],
    process_scale: np.ndarray | None = None,
) -> Model:
    """The augmented model of every draw: state [x; s_1; ...; s_m], one noise block per axis.

    ``process_scale`` (S,) multiplies the system's Q per draw: draws of a motion model's
    intensity (Q is linear in it), the system given at intensity 1.

    Returns a :class:`gpnoise.filters.kalman.Model` with M = S (the draws) and N = n + sum d_a.
    """
    n = system.state_dim
    if classes.index.size:
        F, Q, _ = system.discretise(classes.gaps)
    else:
        F, Q = np.zeros((1, n, n)), np.zeros((1, n, n))
    if F.shape[0] != classes.gaps.size:  # a constant discrete system on per-gap noise classes
        F, Q = np.broadcast_to(F, (classes.gaps.size, n, n)), np.broadcast_to(Q, (classes.gaps.size, n, n))
    m = system.measurement_dim
    size = max([block.transition.shape[0] for block in blocks] + [np.size(process_scale)])
    dims = [block.observation.shape[-1] for block in blocks]
    total = n + sum(dims)
    unique = classes.gaps.size
    transition = np.zeros((size, unique, total, total))
    process_cov = np.zeros((size, unique, total, total))
    transition[:, :, :n, :n] = F
    process_cov[:, :, :n, :n] = Q if process_scale is None else Q * np.reshape(process_scale, (-1, 1, 1, 1))
    measurement = np.zeros((size, m, total))
    measurement[:, :, :n] = system.H
    prior_cov = np.zeros((size, total, total))
    prior_cov[:, :n, :n] = system.P0
    measurement_cov = np.zeros((size, m, m))
    offset = n
    if len(blocks) == 1 and blocks[0].observation.ndim == 2:  # one joint block over every axis
        block = blocks[0]
        transition[:, :, n:, n:] = block.transition
        process_cov[:, :, n:, n:] = block.process_cov
        measurement[:, :, n:] = block.observation
        prior_cov[:, n:, n:] = block.initial_cov
        measurement_cov[:] = block.white_variance
        blocks, dims = [], []
    for axis, (block, d) in enumerate(zip(blocks, dims, strict=True)):
        part = slice(offset, offset + d)
        transition[:, :, part, part] = block.transition
        process_cov[:, :, part, part] = block.process_cov
        measurement[:, axis, part] = block.observation
        prior_cov[:, part, part] = block.initial_cov
        measurement_cov[:, axis, axis] = block.white_variance
        offset += d
    prior_mean = np.zeros((size, total))
    prior_mean[:, :n] = system.x0
    gap = np.concatenate([[-1], classes.index]).astype(np.int64)
    return Model(transition, process_cov, gap, measurement, measurement_cov, prior_mean, prior_cov)
