"""Exact simulation of GP noise series and of systems measured through such noise."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gpnoise._arrays import as_float_array
from gpnoise.errors import InputError
from gpnoise.filters.exact import cholesky_with_jitter
from gpnoise.kernels import LMC, Coregional, Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, check_system, per_step
from gpnoise.validation import check_integer, check_kernels, check_rng, check_times


def _psd_sqrt(cov: np.ndarray) -> np.ndarray:
    """A square root S with S S^T = cov for a PSD (possibly singular) matrix, shape (..., d, d)."""
    values, vectors = np.linalg.eigh(cov)
    return vectors * np.sqrt(np.clip(values, 0.0, None))[..., None, :]


def _simulation_times(t: object) -> np.ndarray:
    if t is None:
        raise InputError("t: simulation needs the times, an increasing array")
    times = as_float_array("t", t).ravel()
    if times.size == 0:
        raise InputError("t: simulation needs at least one time")
    return check_times(times, times.size)


def noise(kernel: Kernel, t: np.ndarray, axes: int = 1, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """Draw a noise series v with independent axes, each ~ GP(0, kernel), at times t.

    Exact in both branches: the state-space recursion s_{k+1} = A s_k + u_k for Markovian
    kernels (O(T)), a Cholesky factor of the Gram matrix otherwise (O(T^3)).

    Parameters
    ----------
    kernel : Kernel
    t : array_like, shape (T,), strictly increasing
    axes : int
        Number of independent axes m.
    rng : Generator or seed

    Returns
    -------
    ndarray, shape (T, axes)
    """
    rng = check_rng(rng)
    times = _simulation_times(t)
    axes = check_integer("axes", axes)
    if not isinstance(kernel, Kernel):
        raise InputError(f"kernel: expected a gpnoise Kernel, got {kernel!r}")
    num_steps = times.size
    if not kernel.has_state_space:
        chol = cholesky_with_jitter(kernel.gram(times))
        return chol @ rng.standard_normal((num_steps, axes))
    form = kernel.state_space()
    transition, process_cov = form.transition(np.diff(times))
    roots = _psd_sqrt(process_cov)
    state = _psd_sqrt(form.stationary_cov) @ rng.standard_normal((form.dim, axes))
    colored = np.empty((num_steps, axes))
    for k in range(num_steps):
        if k > 0:
            state = transition[k - 1] @ state + roots[k - 1] @ rng.standard_normal((form.dim, axes))
        colored[k] = form.observation @ state
    return colored + np.sqrt(form.white_variance) * rng.standard_normal((num_steps, axes))


def coregional_noise(model: Coregional, t: np.ndarray, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """Draw an m-axis noise series with covariance B k(tau) + diag(white) delta(tau) at times t (of an
    :class:`gpnoise.kernels.LMC`, the sum of its terms' independent draws).

    v_t = R s_t + sqrt(white) e_t with R R^T = B and s m independent unit-variance copies of k
    (:func:`noise`), so cov(v_t, v_u) = R k(t - u) I R^T = B k(t - u): exact, and O(T m^2) when k
    has a state-space form, instead of a Cholesky factor of the (T m) x (T m) Gram matrix.

    Returns
    -------
    ndarray, shape (T, m)
    """
    if isinstance(model, LMC):  # independent latent terms: their draws add
        rng = check_rng(rng)
        return sum(coregional_noise(term, t, rng) for term in model.terms)
    if not isinstance(model, Coregional):
        raise InputError(f"model: expected a gpnoise Coregional or LMC, got {model!r}")
    rng = check_rng(rng)
    copies = noise(model.kernel, t, model.axes, rng)
    return copies @ _psd_sqrt(model.B).T + np.sqrt(model.white) * rng.standard_normal(copies.shape)


class Trajectory(NamedTuple):
    """A simulated run: times (T,), states (T, n), noise (T, m), measurements z = H x + v (T, m)."""

    t: np.ndarray
    states: np.ndarray
    noise: np.ndarray
    z: np.ndarray


def trajectory(
    system: LinearGaussian | ContinuousLinear,
    t: np.ndarray,
    noise_kernel: Kernel | list[Kernel],
    rng: np.random.Generator | int | None = None,
) -> Trajectory:
    """Simulate x_0 ~ N(x0, P0), x_{k+1} = F_k x_k + w_k, z_k = H x_k + v_k with GP noise v."""
    rng = check_rng(rng)
    times = _simulation_times(t)
    num_steps = times.size
    system = check_system(system)
    kernels = check_kernels(noise_kernel, system.measurement_dim)
    F, Q = per_step(system, times)
    roots = _psd_sqrt(Q)
    states = np.empty((num_steps, system.state_dim))
    states[0] = system.x0 + _psd_sqrt(system.P0) @ rng.standard_normal(system.state_dim)
    for k in range(1, num_steps):
        states[k] = F[k - 1] @ states[k - 1] + roots[k - 1] @ rng.standard_normal(system.state_dim)
    v = np.column_stack([noise(kernel, times, 1, rng)[:, 0] for kernel in kernels])
    return Trajectory(times, states, v, states @ system.H.T + v)
