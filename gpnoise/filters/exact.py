"""The batch exact reference: condition the joint Gaussian of (x_1..T, z_1..T).

This is the oracle every other filter is tested against. It needs no Markov structure:
any kernel works. Cost O((T m)^3) time and O(T^2 (n + m)^2) memory: a reference, not a
production filter.

Method. Order the observed measurements by time and factor their joint covariance once,
Sigma_oo = L L^T. The Cholesky factor of a leading block is the leading block of L, so
conditioning on the first j observations is a prefix of one whitened system:
with w = L^{-1}(z_o - mu_o) and B = L^{-1} Sigma_{o,x},

    E[x | first j] = mu_x + B[:j]^T w[:j],     Cov[x | first j] = Sigma_xx - B[:j]^T B[:j],

and log p(z_o) = sum_i (-w_i^2 / 2 - log L_ii - log(2 pi) / 2) splits by time into the
one-step predictive densities.
"""

from __future__ import annotations

import numpy as np

from gpnoise.dense import cholesky_with_jitter, lower_solve, sequential_log_densities
from gpnoise.filters.result import FilterResult, SmootherResult
from gpnoise.kernels import Kernel
from gpnoise.system import ContinuousLinear, LinearGaussian, per_step

__all__ = ["exact_filter", "exact_smoother", "joint_moments", "state_moments"]


def state_moments(system: LinearGaussian | ContinuousLinear, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Prior mean (T, n) and joint covariance (T, T, n, n) of the states x_1..T.

    Cov(x_j, x_k) = F_{j-1} Cov(x_{j-1}, x_k) for j > k; Cov(x_k, x_k) = F P F^T + Q.
    """
    num_steps = times.size
    F, Q = per_step(system, times)
    n = system.state_dim
    mean = np.empty((num_steps, n))
    cov = np.zeros((num_steps, num_steps, n, n))
    mean[0], cov[0, 0] = system.x0, system.P0
    for j in range(1, num_steps):
        mean[j] = F[j - 1] @ mean[j - 1]
        cov[j, :j] = F[j - 1] @ cov[j - 1, :j]
        cov[j, j] = F[j - 1] @ cov[j - 1, j - 1] @ F[j - 1].T + Q[j - 1]
        cov[:j, j] = np.swapaxes(cov[j, :j], -1, -2)
    return mean, cov


def joint_moments(system: LinearGaussian, times: np.ndarray, kernels: list[Kernel]):
    """Joint prior of x (time-major, T n) and z (time-major, T m).

    Returns mean_x (T n,), mean_z (T m,), cov_xx (T n, T n), cov_xz (T n, T m), cov_zz (T m, T m).
    """
    num_steps = times.size
    n, m = system.state_dim, system.measurement_dim
    mean, cov = state_moments(system, times)
    cov_xx = cov.transpose(0, 2, 1, 3).reshape(num_steps * n, num_steps * n)
    big_h = np.kron(np.eye(num_steps), system.H)
    noise = np.zeros((num_steps, m, num_steps, m))
    for axis, kernel in enumerate(kernels):
        noise[:, axis, :, axis] = kernel.gram(times)
    cov_xz = cov_xx @ big_h.T
    cov_zz = big_h @ cov_xz + noise.reshape(num_steps * m, num_steps * m)
    return mean.ravel(), big_h @ mean.ravel(), cov_xx, cov_xz, 0.5 * (cov_zz + cov_zz.T)


def _prefix_counts(observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each time: observations at or before it, and strictly before it."""
    through = np.cumsum(observed.sum(axis=1))
    return through, through - observed.sum(axis=1)


def exact_filter(system: LinearGaussian, z: np.ndarray, times: np.ndarray, kernels: list[Kernel]) -> FilterResult:
    """Exact filtering moments and one-step predictive densities by dense conditioning.

    Parameters
    ----------
    z : (T, m) with NaN for missing entries; times : (T,) increasing; kernels : m kernels.
    """
    num_steps, m = z.shape
    n = system.state_dim
    mean_x, mean_z, cov_xx, cov_xz, cov_zz = joint_moments(system, times, kernels)
    observed = ~np.isnan(z)
    obs = np.flatnonzero(observed.ravel())
    chol = cholesky_with_jitter(cov_zz[np.ix_(obs, obs)])
    white = lower_solve(chol, z.ravel()[obs] - mean_z[obs]) if obs.size else np.zeros(0)
    b_x = lower_solve(chol, cov_xz[:, obs].T) if obs.size else np.zeros((0, num_steps * n))
    b_z = lower_solve(chol, cov_zz[obs, :]) if obs.size else np.zeros((0, num_steps * m))
    through, before = _prefix_counts(observed)
    # Per-observation log density terms, summed per time for log p(z_t | z_<t).
    terms = sequential_log_densities(chol, white)
    time_of_obs = obs // m
    log_pred = np.bincount(time_of_obs, weights=terms, minlength=num_steps) if obs.size else np.zeros(num_steps)

    def condition(block_b: np.ndarray, prior_mean: np.ndarray, prior_cov: np.ndarray, j: int):
        head = block_b[:j]
        return prior_mean + head.T @ white[:j], prior_cov - head.T @ head

    out = {key: [] for key in ("mean", "cov", "pmean", "pcov", "zmean", "zcov")}
    for k in range(num_steps):
        xs, zs = slice(k * n, (k + 1) * n), slice(k * m, (k + 1) * m)
        prior_x, prior_xx = mean_x[xs], cov_xx[xs, xs]
        for key_mean, key_cov, j in (("mean", "cov", through[k]), ("pmean", "pcov", before[k])):
            mu, sigma = condition(b_x[:, xs], prior_x, prior_xx, j)
            out[key_mean].append(mu)
            out[key_cov].append(0.5 * (sigma + sigma.T))
        mu_z, sigma_z = condition(b_z[:, zs], mean_z[zs], cov_zz[zs, zs], before[k])
        out["zmean"].append(mu_z)
        out["zcov"].append(0.5 * (sigma_z + sigma_z.T))
    return FilterResult(
        method="exact",
        mean=np.array(out["mean"]),
        cov=np.array(out["cov"]),
        predicted_mean=np.array(out["pmean"]),
        predicted_cov=np.array(out["pcov"]),
        innovation=z - np.array(out["zmean"]),
        innovation_cov=np.array(out["zcov"]),
        log_pred=log_pred,
    )


def exact_smoother(system: LinearGaussian, z: np.ndarray, times: np.ndarray, kernels: list[Kernel]) -> SmootherResult:
    """E[x_t | all z] and Cov[x_t | all z] by dense conditioning (the smoothing oracle)."""
    num_steps, _ = z.shape
    n = system.state_dim
    mean_x, mean_z, cov_xx, cov_xz, cov_zz = joint_moments(system, times, kernels)
    obs = np.flatnonzero(~np.isnan(z.ravel()))
    chol = cholesky_with_jitter(cov_zz[np.ix_(obs, obs)])
    white = lower_solve(chol, z.ravel()[obs] - mean_z[obs])
    b_x = lower_solve(chol, cov_xz[:, obs].T)
    mean = (mean_x + b_x.T @ white).reshape(num_steps, n)
    full_cov = (cov_xx - b_x.T @ b_x).reshape(num_steps, n, num_steps, n)
    cov = np.array([0.5 * (full_cov[k, :, k] + full_cov[k, :, k].T) for k in range(num_steps)])
    return SmootherResult("exact", mean, cov)
