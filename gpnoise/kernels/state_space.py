"""The state-space (linear SDE) form of a stationary Markovian kernel.

A kernel k(tau) has an exact state-space form when the process it describes is

    ds = drift @ s dt + d beta,      Cov(d beta) = diffusion dt,
    v(t) = observation @ s(t) + e(t),   e white with variance ``white_variance``,

started in its stationary distribution s ~ N(0, stationary_cov). Then
k(tau) = observation @ expm(drift tau) @ stationary_cov @ observation + white_variance * delta(tau).

Source: Hartikainen & Sarkka (2010), "Kalman filtering and smoothing solutions to temporal
Gaussian process regression models"; Sarkka & Solin (2019), "Applied Stochastic
Differential Equations", ch. 12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from gpnoise._arrays import read_only


@dataclass(frozen=True)
class StateSpaceForm:
    """Continuous-time state-space form of a kernel, with a state of dimension d.

    Attributes
    ----------
    drift : ndarray, shape (d, d)
        The feedback matrix A_c of the SDE.
    diffusion : ndarray, shape (d, d)
        L q L^T, the covariance rate of the driving Wiener process.
    stationary_cov : ndarray, shape (d, d)
        P_inf, solving drift P + P drift^T + diffusion = 0.
    observation : ndarray, shape (d,)
        h with v(t) = h @ s(t) + e(t).
    white_variance : float
        Variance of the white (nugget) part e(t); 0 when the kernel has none.
    """

    drift: np.ndarray
    diffusion: np.ndarray
    stationary_cov: np.ndarray
    observation: np.ndarray
    white_variance: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drift", "diffusion", "stationary_cov"):
            object.__setattr__(self, name, read_only(np.reshape(getattr(self, name), (self.dim, self.dim))))
        object.__setattr__(self, "observation", read_only(self.observation))
        object.__setattr__(self, "white_variance", float(self.white_variance))

    @property
    def dim(self) -> int:
        """State dimension d (0 for a purely white kernel)."""
        return int(np.size(self.observation))

    def transition(self, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact discretisation over gaps ``dt``.

        A = expm(drift dt) and Q = P_inf - A P_inf A^T, exact for a stationary process.

        Parameters
        ----------
        dt : array_like, shape (k,)
            Non-negative time gaps.

        Returns
        -------
        transition : ndarray, shape (k, d, d)
        process_cov : ndarray, shape (k, d, d)
        """
        dt = np.atleast_1d(np.asarray(dt, dtype=float))
        d = self.dim
        if d == 0:
            empty = np.zeros((dt.size, 0, 0))
            return empty, empty.copy()
        # Regular grids repeat the same gap: exponentiate each distinct gap once.
        unique_dt, inverse = np.unique(dt, return_inverse=True)
        a_unique = scipy.linalg.expm(self.drift[None] * unique_dt[:, None, None])
        p_inf = self.stationary_cov
        q_unique = p_inf[None] - a_unique @ p_inf @ np.swapaxes(a_unique, -1, -2)
        q_unique = 0.5 * (q_unique + np.swapaxes(q_unique, -1, -2))
        return a_unique[inverse], q_unique[inverse]

    def covariance(self, tau: np.ndarray) -> np.ndarray:
        """k(tau) computed from the state-space form (the colored part plus the white part)."""
        tau = np.abs(np.asarray(tau, dtype=float))
        flat = tau.ravel()
        if self.dim == 0:
            colored = np.zeros_like(flat)
        else:
            a, _ = self.transition(flat)
            colored = np.einsum("i,kij,jl,l->k", self.observation, a, self.stationary_cov, self.observation)
        return (colored + self.white_variance * (flat == 0.0)).reshape(tau.shape)


def block_diagonal(forms: list[StateSpaceForm]) -> StateSpaceForm:
    """State-space form of a sum of kernels: independent states stacked block-diagonally."""
    return StateSpaceForm(
        drift=scipy.linalg.block_diag(*[f.drift for f in forms]),
        diffusion=scipy.linalg.block_diag(*[f.diffusion for f in forms]),
        stationary_cov=scipy.linalg.block_diag(*[f.stationary_cov for f in forms]),
        observation=np.concatenate([f.observation for f in forms]),
        white_variance=sum(f.white_variance for f in forms),
    )


def kronecker(left: StateSpaceForm, right: StateSpaceForm) -> StateSpaceForm:
    """State-space form of a product of two kernels.

    The colored parts multiply through the Kronecker sum of the drifts (expm of it is
    A1 (x) A2) with stationary covariance P1 (x) P2; the white parts combine as
    delta(tau) f(tau) = delta(tau) f(0):
    white = w1 w2 + w1 k2_colored(0) + w2 k1_colored(0).
    """
    k1_zero = float(left.observation @ left.stationary_cov @ left.observation) if left.dim else 0.0
    k2_zero = float(right.observation @ right.stationary_cov @ right.observation) if right.dim else 0.0
    white = left.white_variance * right.white_variance + left.white_variance * k2_zero + right.white_variance * k1_zero
    if left.dim == 0 or right.dim == 0:
        return StateSpaceForm(np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), np.zeros(0), white)
    eye1, eye2 = np.eye(left.dim), np.eye(right.dim)
    p_inf = np.kron(left.stationary_cov, right.stationary_cov)
    diffusion = np.kron(left.diffusion, right.stationary_cov) + np.kron(left.stationary_cov, right.diffusion)
    return StateSpaceForm(
        drift=np.kron(left.drift, eye2) + np.kron(eye1, right.drift),
        diffusion=diffusion,
        stationary_cov=p_inf,
        observation=np.kron(left.observation, right.observation),
        white_variance=white,
    )
