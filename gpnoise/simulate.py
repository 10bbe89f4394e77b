"""Exact simulation of GP noise series and of systems measured through such noise."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from gpnoise._arrays import as_float_array
from gpnoise.budget import check_simulation
from gpnoise.dense import cholesky_with_jitter
from gpnoise.errors import InputError
from gpnoise.kernels import LMC, Coregional, Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, check_system, per_step
from gpnoise.validation import check_integer, check_kernels, check_rng, check_times

__all__ = ["SimulatedRun", "axes_noise_draws", "coregional_noise", "coregional_noise_draws", "noise",
           "noise_draws", "trajectory"]  # fmt: skip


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


def _normals_per_draw(kernel: Kernel, steps: int, axes: int) -> int:
    """How many standard normals one draw of :func:`noise` takes from its generator (T = ``steps`` times)."""
    if not kernel.has_state_space:
        return steps * axes
    return steps * kernel.state_space().dim * axes + steps * axes  # initial state, T - 1 steps, white part


def _noise_from_normals(kernel: Kernel, times: np.ndarray, axes: int, normals: np.ndarray) -> np.ndarray:
    """S series of :func:`noise` from their standard normals, shape (S, n) (n :func:`_normals_per_draw`,
    each row in the order :func:`noise` draws them): shape (S, T, axes).

    The discretisation and the square roots are computed once for all S, and the state recursion runs
    once over (S, d, axes) states: S draws of one kernel cost about one draw's Python loop."""
    num, steps = normals.shape[0], times.size
    if not kernel.has_state_space:
        chol = cholesky_with_jitter(kernel.gram(times))
        return chol @ normals.reshape(num, steps, axes)
    form = kernel.state_space()
    dim = form.dim
    transition, process_cov = form.transition(np.diff(times))
    initial, shocks, white = np.split(normals, [dim * axes, steps * dim * axes], axis=1)
    # every step's process noise at once: roots[k] z_k for each draw, shape (S, T - 1, d, axes)
    increments = _psd_sqrt(process_cov) @ shocks.reshape(num, steps - 1, dim, axes)
    state = _psd_sqrt(form.stationary_cov) @ initial.reshape(num, dim, axes)
    colored = np.empty((num, steps, axes))
    colored[:, 0] = form.observation @ state
    for k in range(1, steps):
        state = transition[k - 1] @ state + increments[:, k - 1]
        colored[:, k] = form.observation @ state
    return colored + np.sqrt(form.white_variance) * white.reshape(num, steps, axes)


def noise_draws(
    kernel: Kernel, t: np.ndarray, num: int, axes: int = 1, rng: np.random.Generator | int | None = None
) -> np.ndarray:
    """``num`` independent noise series of one kernel: shape (num, T, axes).

    The same numbers as ``np.stack([noise(kernel, t, axes, rng) for _ in range(num)])`` with the same
    generator (the same normals, in the same order), in about the time of one series: a predictive
    check's few hundred series under one fitted kernel (:func:`gpnoise.fit.checks.acf_check`).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32
    >>> gpnoise.simulate.noise_draws(Matern32(1.0, 1.0), np.arange(50.0), num=10, axes=2, rng=0).shape  # (num, T, axes)
    (10, 50, 2)
    """
    rng = check_rng(rng)
    times = _simulation_times(t)
    axes, num = check_integer("axes", axes), check_integer("num", num)
    if not isinstance(kernel, Kernel):
        raise InputError(f"kernel: expected a gpnoise Kernel, got {kernel!r}")
    _check_cost("simulating noise", kernel, times.size, axes, num)
    normals = rng.standard_normal((num, _normals_per_draw(kernel, times.size, axes)))
    return _noise_from_normals(kernel, times, axes, normals)


def _check_cost(what: str, kernel: Kernel, steps: int, axes: int, num: int) -> None:
    check_simulation(what, steps, axes, num, kernel.state_space().dim if kernel.has_state_space else None)


def axes_noise_draws(
    kernels: Sequence[Kernel], t: np.ndarray, num: int, rng: np.random.Generator | int | None = None
) -> np.ndarray:
    """``num`` series of independent axes, axis a under ``kernels[a]`` (per-axis scales): shape
    (num, T, len(kernels)), the numbers of ``noise(kernels[a], t, 1, rng)`` for a = 0, 1, ... in turn,
    one series after another, in about the time of one series per axis.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32
    >>> per_axis = [Matern32(1.0, 1.0), Matern32(4.0, 1.0)]  # the scaled model: one kernel per axis
    >>> gpnoise.simulate.axes_noise_draws(per_axis, np.arange(50.0), num=10, rng=0).shape
    (10, 50, 2)
    """
    rng = check_rng(rng)
    times = _simulation_times(t)
    num = check_integer("num", num)
    kernels = list(kernels)
    if not kernels or not all(isinstance(kernel, Kernel) for kernel in kernels):
        raise InputError(f"kernels: expected a non-empty sequence of gpnoise Kernels, got {kernels!r}")
    for kernel in kernels:
        _check_cost("simulating noise", kernel, times.size, len(kernels), num)
    sizes = [_normals_per_draw(kernel, times.size, 1) for kernel in kernels]
    parts = np.split(rng.standard_normal((num, sum(sizes))), np.cumsum(sizes)[:-1], axis=1)
    series = [_noise_from_normals(kernel, times, 1, part) for kernel, part in zip(kernels, parts, strict=True)]
    return np.concatenate(series, axis=2)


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

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32
    >>> t = np.arange(1000) * 0.1
    >>> v = gpnoise.simulate.noise(Matern32(variance=2.0, lengthscale=1.0), t, axes=3, rng=0)  # independent axes
    >>> v.shape, bool(abs(v.var() / 2.0 - 1) < 0.3)
    ((1000, 3), True)
    """
    return noise_draws(kernel, t, 1, axes, rng)[0]


def coregional_noise(model: Coregional, t: np.ndarray, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """Draw an m-axis noise series with covariance B k(tau) + diag(white) delta(tau) at times t (of an
    :class:`gpnoise.kernels.LMC`, the sum of its terms' independent draws).

    v_t = R s_t + sqrt(white) e_t with R R^T = B and s m independent unit-variance copies of k
    (:func:`noise`), so cov(v_t, v_u) = R k(t - u) I R^T = B k(t - u): exact, and O(T m^2) when k
    has a state-space form, instead of a Cholesky factor of the (T m) x (T m) Gram matrix.

    Returns
    -------
    ndarray, shape (T, m)

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Coregional, Matern32
    >>> model = Coregional(Matern32(1.0, 3.0), np.array([[1.0, -0.9], [-0.9, 1.0]]))
    >>> v = gpnoise.simulate.coregional_noise(model, np.arange(300.0), rng=1)
    >>> v.shape, bool(np.corrcoef(v.T)[0, 1] < -0.5)  # the axes' errors move against each other
    ((300, 2), True)
    """
    return coregional_noise_draws(model, t, 1, rng)[0]


def _coregional_normals_per_draw(model: Coregional | LMC, steps: int) -> int:
    """How many standard normals one draw of :func:`coregional_noise` takes (T = ``steps`` times)."""
    if isinstance(model, LMC):
        return sum(_coregional_normals_per_draw(term, steps) for term in model.terms)
    return _normals_per_draw(model.kernel, steps, model.axes) + steps * model.axes


def _coregional_from_normals(model: Coregional | LMC, times: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """S series of :func:`coregional_noise` from their normals, shape (S, n), each row in its order: (S, T, m)."""
    if isinstance(model, LMC):  # independent latent terms, drawn one after the other: their draws add
        sizes = [_coregional_normals_per_draw(term, times.size) for term in model.terms]
        parts = np.split(normals, np.cumsum(sizes)[:-1], axis=1)
        return sum(_coregional_from_normals(term, times, part) for term, part in zip(model.terms, parts, strict=True))
    copies_normals, white = np.split(normals, [_normals_per_draw(model.kernel, times.size, model.axes)], axis=1)
    copies = _noise_from_normals(model.kernel, times, model.axes, copies_normals)
    return copies @ _psd_sqrt(model.B).T + np.sqrt(model.white) * white.reshape(copies.shape)


def coregional_noise_draws(
    model: Coregional | LMC, t: np.ndarray, num: int, rng: np.random.Generator | int | None = None
) -> np.ndarray:
    """``num`` independent series of one coregionalised model: shape (num, T, m), the same numbers as
    stacking ``num`` calls of :func:`coregional_noise` with the same generator, in about the time of one.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Coregional, Matern32
    >>> model = Coregional(Matern32(1.0, 3.0), np.eye(3))
    >>> gpnoise.simulate.coregional_noise_draws(model, np.arange(40.0), num=5, rng=0).shape  # (num, T, axes)
    (5, 40, 3)
    """
    if not isinstance(model, (Coregional, LMC)):
        raise InputError(f"model: expected a gpnoise Coregional or LMC, got {model!r}")
    rng = check_rng(rng)
    times = _simulation_times(t)
    num = check_integer("num", num)
    for term in model.terms if isinstance(model, LMC) else (model,):
        _check_cost("simulating coregionalised noise", term.kernel, times.size, model.axes, num)
    normals = rng.standard_normal((num, _coregional_normals_per_draw(model, times.size)))
    return _coregional_from_normals(model, times, normals)


class SimulatedRun(NamedTuple):
    """A simulated run: times (T,), states (T, n), noise (T, m), measurements z = H x + v (T, m).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import White
    >>> run = gpnoise.simulate.trajectory(gpnoise.random_walk(0.1), np.arange(10.0), White(0.5), rng=0)
    >>> type(run).__name__, run._fields
    ('SimulatedRun', ('t', 'states', 'noise', 'z'))
    >>> bool(np.allclose(run.z, run.states + run.noise))  # z = H x + v, H = I here
    True
    """

    t: np.ndarray
    states: np.ndarray
    noise: np.ndarray
    z: np.ndarray


def trajectory(
    system: LinearGaussian | ContinuousLinear,
    t: np.ndarray,
    noise_kernel: Kernel | list[Kernel],
    rng: np.random.Generator | int | None = None,
) -> SimulatedRun:
    """Simulate x_0 ~ N(x0, P0), x_{k+1} = F_k x_k + w_k, z_k = H x_k + v_k with GP noise v.

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Matern32
    >>> t = np.arange(100) * 0.1
    >>> motion = gpnoise.constant_velocity(accel_var=0.1, dims=2)
    >>> run = gpnoise.simulate.trajectory(motion, t, Matern32(0.01, 0.5), rng=0)
    >>> run.states.shape, run.noise.shape, run.z.shape  # z = H x + v
    ((100, 4), (100, 2), (100, 2))
    """
    rng = check_rng(rng)
    times = _simulation_times(t)
    num_steps = times.size
    system = check_system(system)
    kernels = check_kernels(noise_kernel, system.measurement_dim)
    check_simulation("simulating the states", num_steps, 1, 1, system.state_dim)
    for kernel in kernels:
        if isinstance(kernel, Kernel):
            _check_cost("simulating noise", kernel, num_steps, 1, 1)
    F, Q = per_step(system, times)
    roots = _psd_sqrt(Q)
    states = np.empty((num_steps, system.state_dim))
    states[0] = system.x0 + _psd_sqrt(system.P0) @ rng.standard_normal(system.state_dim)
    for k in range(1, num_steps):
        states[k] = F[k - 1] @ states[k - 1] + roots[k - 1] @ rng.standard_normal(system.state_dim)
    v = np.column_stack([noise(kernel, times, 1, rng)[:, 0] for kernel in kernels])
    return SimulatedRun(times, states, v, states @ system.H.T + v)
