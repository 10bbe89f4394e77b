"""State-space (linear SDE) forms and their one exact discretisation.

A kernel k(tau) has an exact state-space form when the process it describes is

    ds = drift @ s dt + d beta,      Cov(d beta) = diffusion dt,
    v(t) = observation @ s(t) + e(t),   e white with variance ``white_variance``,

started in its stationary distribution s ~ N(0, stationary_cov). Then
k(tau) = observation @ expm(drift tau) @ stationary_cov @ observation + white_variance * delta(tau).

Discretisation. The Matern family, the continuous-time motion models, and sums and products of
them are block diagonal with blocks whose drift is F = -lambda I + N with N nilpotent (N^K = 0).
Then, exactly,

    A(dt) = exp(-lambda dt) sum_{j<K} (N dt)^j / j!,
    Q(dt) = int_0^dt e^{F s} W e^{F^T s} ds = sum_{p<2K-1} gamma_p(dt) G_p,
    G_p   = sum_{i+j=p} N^i W (N^j)^T / (i! j!),    gamma_p(dt) = int_0^dt s^p e^{-2 lambda s} ds,

with W the diffusion. gamma_p is a lower incomplete gamma function, evaluated by its series
(for small 2 lambda dt) or by its complement (for large), so no step subtracts nearly
equal numbers: the textbook Q = P_inf - A P_inf A^T loses every digit of Q[0, 0] ~ dt^5 of
a Matern-5/2 below dt/l ~ 1e-3, this does not. Derivatives with respect to parameters come
from the same sums (d gamma_p / d lambda = -2 gamma_{p+1}). The oscillatory fitting families have
closed forms of their own (the SHO: :func:`sho_unit_step`, derivatives by complex steps; a Matern
times a cosine: the Matern's closed form (x) a rotation). Any other drift
is discretised by its Taylor series on dt / 2^k followed by k doublings of (A, Q) (the general
path: :func:`discretise_series`), which adds positive semi-definite parts and never subtracts.

Sources: Hartikainen & Sarkka (2010), "Kalman filtering and smoothing solutions to temporal
Gaussian process regression models"; Sarkka & Solin (2019), "Applied Stochastic
Differential Equations", ch. 6 and 12; Van Loan (1978), "Computing integrals involving the
matrix exponential".


Modules: :mod:`~gpnoise.statespace.form` (the form and its discretisation), :mod:`~gpnoise.statespace.matern`,
:mod:`~gpnoise.statespace.series`, :mod:`~gpnoise.statespace.oscillators`, :mod:`~gpnoise.statespace.approximations`.
"""

from gpnoise.statespace.form import Approximation, Block, StateSpaceForm, discretise

__all__ = ["Approximation", "Block", "StateSpaceForm", "discretise"]
