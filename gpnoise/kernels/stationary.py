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
from gpnoise.kernels.state_space import StateSpaceForm, matern_form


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
    """White noise: k(tau) = variance * delta(tau). No state; all of it is the white part."""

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
    state-space form (use the exact, paper or AR-window filters).
    """

    variance: float = 1.0
    lengthscale: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return variance * np.exp(-0.5 * (tau / lengthscale) ** 2)


@dataclass(frozen=True)
class Periodic(_Leaf):
    """Periodic (MacKay): k(tau) = variance exp(-2 sin^2(pi tau / period) / l^2)."""

    variance: float = 1.0
    lengthscale: float = 1.0
    period: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale, period) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return variance * np.exp(-2.0 * np.sin(np.pi * tau / period) ** 2 / lengthscale**2)


@dataclass(frozen=True)
class RationalQuadratic(_Leaf):
    """Rational quadratic: k(tau) = variance (1 + tau^2 / (2 alpha l^2))^(-alpha)."""

    variance: float = 1.0
    lengthscale: float = 1.0
    alpha: float = 1.0

    @staticmethod
    def covariance(tau: np.ndarray, variance, lengthscale, alpha) -> np.ndarray:
        """k(tau) for parameters that may be arrays (broadcast against tau)."""
        return variance * (1.0 + tau**2 / (2.0 * alpha * lengthscale**2)) ** (-alpha)
