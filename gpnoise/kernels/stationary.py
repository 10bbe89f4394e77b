"""The catalogue of stationary kernels.

Formulas follow Rasmussen & Williams (2006), "Gaussian Processes for Machine Learning",
ch. 4; the Matern state-space forms follow Hartikainen & Sarkka (2010) and Sarkka & Solin
(2019), ch. 12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from gpnoise.kernels.base import Kernel, check_positive
from gpnoise.statespace.form import Block, StateSpaceForm, matern_form
from gpnoise.statespace.oscillators import sho_params

__all__ = ["RBF", "SHO", "Cosine", "Exponential", "Matern32", "Matern52", "Periodic", "RationalQuadratic",
           "White", "sho_covariance"]  # fmt: skip


@dataclass(frozen=True)
class _Leaf(Kernel):
    """A kernel with named positive parameters, validated on construction."""

    def __post_init__(self) -> None:
        for field in fields(self):
            value = check_positive(type(self).__name__, field.name, getattr(self, field.name))
            object.__setattr__(self, field.name, value)

    @property
    def params(self) -> dict[str, float]:
        """The kernel's parameters by name."""
        return {field.name: getattr(self, field.name) for field in fields(self)}

    def _evaluate(self, tau: np.ndarray) -> np.ndarray:
        return self.covariance(tau, **self.params)


@dataclass(frozen=True)
class White(_Leaf):
    """White noise: k(tau) = variance * delta(tau). No state; all of it is the white part.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Matern32, White
    >>> k = Matern32(1.0, 1.0) + White(0.01)  # a nugget: the variance at lag 0 only
    >>> k(np.array([0.0, 1e-9])).round(4).tolist()
    [1.01, 1.0]
    """

    variance: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return variance * (tau == 0.0)

    def _state_space(self) -> StateSpaceForm:
        empty = np.zeros((0, 0))
        return StateSpaceForm(empty, empty, empty, np.zeros(0), self.variance)

    def split_white(self) -> tuple[float, Kernel | None]:
        return self.variance, None


@dataclass(frozen=True)
class Exponential(_Leaf):
    """Matern-1/2 / Ornstein-Uhlenbeck: k(tau) = variance * exp(-tau / lengthscale).

    State-space form: ds = -lambda s dt + d beta, lambda = 1/lengthscale, diffusion
    2 variance lambda. Its sample paths are continuous but nowhere differentiable.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Exponential
    >>> k = Exponential(variance=1.0, lengthscale=2.0)
    >>> k(np.array([0.0, 2.0])).round(4).tolist()  # variance exp(-tau / l)
    [1.0, 0.3679]
    """

    variance: float = 1.0
    lengthscale: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return variance * np.exp(-tau / lengthscale)

    def _state_space(self) -> StateSpaceForm:
        return matern_form(0, self.variance, self.lengthscale)


@dataclass(frozen=True)
class Matern32(_Leaf):
    """Matern-3/2: k(tau) = variance (1 + sqrt(3) tau / l) exp(-sqrt(3) tau / l).

    State (v, dv/dt), lambda = sqrt(3)/l: drift [[0, 1], [-lambda^2, -2 lambda]],
    diffusion 4 variance lambda^3 on the derivative, P_inf = diag(variance, lambda^2 variance).

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Matern32
    >>> k = Matern32(variance=2.0, lengthscale=0.5)  # units of the data squared, and of t
    >>> k(np.array([0.0, 0.5])).round(4).tolist()  # k(tau) = variance (1 + r) exp(-r), r = sqrt(3) tau / l
    [2.0, 0.9667]
    >>> form = k.state_space()
    >>> form.dim, form.is_exact  # two states, exact
    (2, True)
    """

    variance: float = 1.0
    lengthscale: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        r = math.sqrt(3.0) * tau / lengthscale
        return variance * (1.0 + r) * np.exp(-r)

    def _state_space(self) -> StateSpaceForm:
        return matern_form(1, self.variance, self.lengthscale)


@dataclass(frozen=True)
class Matern52(_Leaf):
    """Matern-5/2: k(tau) = variance (1 + r + r^2/3) exp(-r), r = sqrt(5) tau / l.

    State (v, v', v''), lambda = sqrt(5)/l: companion drift with characteristic polynomial
    (x + lambda)^3, diffusion 16/3 variance lambda^5 on v''.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Matern52
    >>> k = Matern52(variance=1.0, lengthscale=2.0)
    >>> k(np.array([0.0, 2.0])).round(4).tolist()
    [1.0, 0.524]
    >>> k.state_space().dim  # three states, exact
    3
    """

    variance: float = 1.0
    lengthscale: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        r = math.sqrt(5.0) * tau / lengthscale
        return variance * (1.0 + r + r**2 / 3.0) * np.exp(-r)

    def _state_space(self) -> StateSpaceForm:
        return matern_form(2, self.variance, self.lengthscale)


@dataclass(frozen=True)
class RBF(_Leaf):
    """Squared exponential: k(tau) = variance exp(-tau^2 / (2 l^2)).

    The paper prints this without the minus sign. Infinitely smooth; no finite exact
    state-space form: ``state_space(tol)`` gives a spectral (Pade) approximation, labelled, and the
    exact, paper and AR-window filters take the kernel itself.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import RBF
    >>> form = RBF(variance=1.0, lengthscale=1.0).state_space()  # a Pade approximation of its spectral density
    >>> form.is_exact, form.approximation.error <= form.approximation.tol
    (False, True)
    """

    variance: float = 1.0
    lengthscale: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return variance * np.exp(-0.5 * (tau / lengthscale) ** 2)

    def _approximate_form(self, tol: float) -> StateSpaceForm:
        from gpnoise.statespace.approximations import approximate_rbf

        return approximate_rbf(self, tol)


@dataclass(frozen=True)
class Periodic(_Leaf):
    """Periodic (MacKay): k(tau) = variance exp(-2 sin^2(pi tau / period) / l^2) (l dimensionless).

    No finite exact state-space form: ``state_space(tol)`` gives the truncated resonator series
    (Solin & Sarkka 2014), labelled; times a Matern it is the quasi-periodic kernel.

    Examples
    --------
    >>> from gpnoise.kernels import Periodic
    >>> form = Periodic(variance=1.0, lengthscale=1.0, period=2.0).state_space()  # resonators at the harmonics
    >>> form.is_exact, form.approximation.error <= form.approximation.tol
    (False, True)
    """

    variance: float = 1.0
    lengthscale: float = 1.0
    period: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale, period) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return variance * np.exp(-2.0 * np.sin(np.pi * tau / period) ** 2 / lengthscale**2)

    def _approximate_form(self, tol: float) -> StateSpaceForm:
        from gpnoise.statespace.approximations import approximate_periodic

        return approximate_periodic(self, tol)


@dataclass(frozen=True)
class RationalQuadratic(_Leaf):
    """Rational quadratic: k(tau) = variance (1 + tau^2 / (2 alpha l^2))^(-alpha).

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import RationalQuadratic
    >>> k = RationalQuadratic(variance=1.0, lengthscale=1.0, alpha=2.0)  # a scale mixture of RBFs
    >>> k(np.array([0.0, 1.0])).round(4).tolist()  # variance (1 + tau^2 / (2 alpha l^2))^-alpha
    [1.0, 0.64]
    """

    variance: float = 1.0
    lengthscale: float = 1.0
    alpha: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale, alpha) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return variance * (1.0 + tau**2 / (2.0 * alpha * lengthscale**2)) ** (-alpha)

    def _approximate_form(self, tol: float) -> StateSpaceForm:
        from gpnoise.statespace.approximations import approximate_rational_quadratic

        return approximate_rational_quadratic(self, tol)


def sho_covariance(tau: np.ndarray, variance, w0, quality) -> np.ndarray:
    """The SHO kernel variance e^{-a tau} (cosh(eta tau) + (a / eta) sinh(eta tau)), a = w0 / (2 Q),
    eta^2 = a^2 - w0^2, continuous through critical damping (Q = 1/2, where it is the Matern-3/2
    with lengthscale sqrt(3) / w0) and evaluated without overflow; arrays broadcast.
    """
    tau, variance, w0, quality = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (tau, variance, w0,
                                                                                            quality)))  # fmt: skip
    a = w0 / (2.0 * quality)
    kappa = a * a - w0 * w0
    x = kappa * tau * tau
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        # |x| <= 1: cosh and sinh / eta as series in x (their terms shrink at least as 1 / (2n)!)
        c_series, s_series, term = np.ones_like(x), np.ones_like(x), np.ones_like(x)
        for n in range(1, 12):
            term = term * x / ((2 * n - 1) * (2 * n))
            c_series = c_series + term
            s_series = s_series + term / (2 * n + 1)
        near = np.exp(-a * tau) * (c_series + a * tau * s_series)
        eta = np.sqrt(np.abs(kappa))
        slow = w0 * w0 / (a + eta)  # a - eta without cancellation
        over = 0.5 * (1.0 + a / eta) * np.exp(-slow * tau) + 0.5 * (1.0 - a / eta) * np.exp(-(a + eta) * tau)
        under = np.exp(-a * tau) * (np.cos(eta * tau) + a / eta * np.sin(eta * tau))
    shape = np.where(np.abs(x) <= 1.0, near, np.where(x > 0, over, under))
    return variance * shape


@dataclass(frozen=True)
class SHO(_Leaf):
    """Stochastically driven damped simple harmonic oscillator (celerite2's ``SHOTerm``).

    x'' + (w0 / Q) x' + w0^2 x = white noise, with power spectrum
    S(w) = sqrt(2 / pi) S0 w0^4 / ((w^2 - w0^2)^2 + w0^2 w^2 / Q^2) and variance S0 w0 Q:
    k(tau) = S0 w0 Q e^{-w0 tau / (2 Q)} (cos(eta tau) + sin(eta tau) / (2 eta Q)),
    eta = w0 sqrt(1 - 1 / (4 Q^2)), for Q > 1/2 (cosh / sinh below, the Matern-3/2 at Q = 1/2).
    Its autocorrelation dips below zero for Q > 1/2: the oscillating error of a vibrating or
    swaying platform. Exact state-space form: (x, x'), drift [[0, 1], [-w0^2, -w0 / Q]].
    Source: Foreman-Mackey et al. (2017), "Fast and scalable Gaussian process modeling".

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import SHO
    >>> k = SHO(S0=1.0, w0=8.0, Q=5.0)  # a ringing error: damped oscillation at about 8 rad/s
    >>> bool(k(np.array([np.pi / 8]))[0] < 0)  # negative correlation half a period away
    True
    """

    S0: float = 1.0
    w0: float = 1.0
    Q: float = 1.0

    @property
    def variance(self) -> float:
        """k(0) = S0 w0 Q."""
        return self.S0 * self.w0 * self.Q

    @staticmethod
    def covariance(tau: np.ndarray, S0, w0, Q) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return sho_covariance(tau, np.asarray(S0) * w0 * Q, w0, Q)

    def _state_space(self) -> StateSpaceForm:
        f, w, p, *_ = sho_params(self.variance, self.w0, self.Q)
        return StateSpaceForm(f, w, p, np.array([1.0, 0.0]), 0.0, (Block(0, 2, 0.0, -1),))


@dataclass(frozen=True)
class Cosine(_Leaf):
    """k(tau) = cos(2 pi tau / period): a rotation with a random phase, to multiply a Matern with.

    State-space form: drift omega [[0, -1], [1, 0]] (omega = 2 pi / period), no diffusion,
    P_inf = I. Matern-1/2 x Cosine is celerite2's ``ComplexTerm`` with b = 0.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Cosine, Exponential
    >>> k = Exponential(1.0, 5.0) * Cosine(period=2.0)  # a damped oscillation: exact, two states per Matern state
    >>> k(np.array([0.0, 1.0])).round(4).tolist()
    [1.0, -0.8187]
    >>> k.state_space().is_exact
    True
    """

    period: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, period) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return np.cos(2.0 * np.pi * tau / period)

    def _state_space(self) -> StateSpaceForm:
        omega = 2.0 * math.pi / self.period  # a rotating block: its closed form, exactly R(omega dt)
        drift = np.array([[0.0, -omega], [omega, 0.0]])
        return StateSpaceForm(
            drift, np.zeros((2, 2)), np.eye(2), np.array([1.0, 0.0]), 0.0, (Block(0, 2, 0.0, 1, omega),)
        )
