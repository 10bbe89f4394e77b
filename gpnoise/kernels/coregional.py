"""Noise correlated across axes: the intrinsic coregionalisation model (ICM).

K(tau) = B k(tau) + diag(white) delta(tau) for an m-axis noise v_t: every axis has the same
correlation in time (that of ``kernel``), the axes covary as B at each lag. With B = L L^T,
v = (L (x) h) s for m independent copies s of the kernel's state; in the state (L (x) I) s the
model is A = I (x) A_1, Q = B (x) Q_1, P_inf = B (x) P_1, H = I (x) h (Alvarez, Rosasco &
Lawrence 2012, "Kernels for vector-valued functions", sec. 4.1; its state-space form by stacking,
Sarkka & Solin 2019, ch. 12).

The linear model of coregionalisation (LMC, the same paper, sec. 4.2) sums such terms with their own
kernels: K(tau) = sum_q B_q k_q(tau) + diag(white) delta(tau), v = sum_q (L_q (x) h_q) s_q for
independent latent states s_q; its state stacks the terms' states (``Coregional(k1, B1) + Coregional(k2,
B2)``), so the axes may share a slow and a fast (or an oscillating) component in different proportions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpnoise._arrays import read_only
from gpnoise.errors import InputError
from gpnoise.kernels.base import Kernel, check_positive

__all__ = ["LMC", "Coregional"]


@dataclass(frozen=True, eq=False)
class Coregional:
    """m axes of noise with covariance B k(tau) + diag(white) delta(tau), for ``gpnoise.filter``.

    Attributes
    ----------
    kernel : Kernel
        The shared correlation in time (its own variance multiplies B; use unit variance).
    B : ndarray, shape (m, m)
        Symmetric positive semi-definite covariance across the axes.
    white : ndarray, shape (m,)
        Independent white variances per axis (zeros if None).

    Examples
    --------
    >>> import numpy as np
    >>> import gpnoise
    >>> from gpnoise.kernels import Coregional, Exponential
    >>> B = np.array([[1.0, 0.8], [0.8, 1.0]])  # the axes' covariance at lag 0: correlated errors
    >>> model = Coregional(Exponential(1.0, 5.0), B, white=np.array([0.01, 0.01]))
    >>> t = np.arange(100.0)
    >>> v = gpnoise.simulate.coregional_noise(model, t, rng=0)
    >>> v.shape, bool(np.corrcoef(v.T)[0, 1] > 0.5)
    ((100, 2), True)
    """

    kernel: Kernel
    B: np.ndarray
    white: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.kernel, Kernel):
            raise InputError(f"Coregional: kernel must be a gpnoise kernel, got {type(self.kernel).__name__}")
        b = np.asarray(self.B, dtype=float)
        if b.ndim != 2 or b.shape[0] != b.shape[1] or b.shape[0] < 1 or not np.all(np.isfinite(b)):
            raise InputError(f"Coregional: B must be a finite square matrix, got shape {np.shape(self.B)}")
        if not np.allclose(b, b.T, rtol=1e-12, atol=0.0):
            raise InputError("Coregional: B must be symmetric")
        lowest = float(np.min(np.linalg.eigvalsh(b)))
        if lowest < -1e-12 * max(float(np.max(np.abs(b))), 1e-300):
            raise InputError(f"Coregional: B must be positive semi-definite; its smallest eigenvalue is {lowest:.3g}")
        m = b.shape[0]
        white = np.zeros(m) if self.white is None else np.asarray(self.white, dtype=float).ravel()
        if white.size != m:
            raise InputError(f"Coregional: white must have one variance per axis ({m}), got {white.size}")
        for a, value in enumerate(white):
            if value != 0.0:
                check_positive("Coregional", f"white[{a}]", value)
        object.__setattr__(self, "B", read_only(0.5 * (b + b.T)))
        object.__setattr__(self, "white", read_only(white))

    def split_white(self) -> tuple[float, Kernel]:
        """(the smallest white variance of an axis, the kernel): whether every axis has a white part."""
        return float(np.min(self.white)) + self.kernel.split_white()[0] * float(np.min(np.diag(self.B))), self.kernel

    @property
    def axes(self) -> int:
        """m, the number of axes."""
        return int(self.B.shape[0])

    def __call__(self, tau) -> np.ndarray:
        """K(tau), shape (*tau.shape, m, m)."""
        tau = np.abs(np.asarray(tau, dtype=float))
        colored = np.asarray(self.kernel(tau))[..., None, None] * self.B
        return colored + (tau == 0.0)[..., None, None] * np.diag(self.white)

    def gram(self, t: np.ndarray) -> np.ndarray:
        """The (T m) x (T m) covariance of v.ravel() (time-major: index t m + a) at times t."""
        t = np.asarray(t, dtype=float).ravel()
        return np.kron(self.kernel.gram(t), self.B) + np.kron(np.eye(t.size), np.diag(self.white))

    @property
    def terms(self) -> tuple[Coregional, ...]:
        """The model as a sum of ICM terms (this one)."""
        return (self,)

    def __add__(self, other: Coregional | LMC) -> LMC:
        if not isinstance(other, (Coregional, LMC)):
            return NotImplemented
        return LMC((*self.terms, *other.terms))

    def __repr__(self) -> str:
        b = np.array2string(self.B, precision=3, max_line_width=10**6)  # one line
        return f"Coregional({self.kernel!r}, B={b}, white={self.white})"


@dataclass(frozen=True, eq=False)
class LMC:
    """m axes of noise with covariance sum_q B_q k_q(tau) + diag(white) delta(tau), for ``gpnoise.filter``:
    the linear model of coregionalisation, a sum of :class:`Coregional` terms (``term1 + term2``).

    Attributes
    ----------
    terms : tuple of Coregional
        The latent components, each with its own kernel k_q and covariance B_q (m, m) across the axes;
        their white variances add.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import LMC, SHO, Coregional, Exponential
    >>> slow = Coregional(Exponential(1.0, 20.0), np.array([[1.0, 0.5], [0.5, 1.0]]))
    >>> ringing = Coregional(SHO(0.5, 8.0, 5.0), np.array([[1.0, -0.3], [-0.3, 1.0]]))
    >>> model = LMC((slow, ringing))  # two latent processes, each with its own mixing across the axes
    >>> model.axes, len(model.terms)
    (2, 2)
    """

    terms: tuple[Coregional, ...]

    def __post_init__(self) -> None:
        terms = tuple(self.terms) if isinstance(self.terms, (list, tuple)) else (self.terms,)
        if not terms or not all(isinstance(term, Coregional) for term in terms):
            kinds = ", ".join(type(term).__name__ for term in terms) or "none"
            raise InputError(f"LMC: terms must be one or more gpnoise Coregional terms, got {kinds}")
        if len({term.axes for term in terms}) > 1:
            axes = ", ".join(str(term.axes) for term in terms)
            raise InputError(f"LMC: every term must cover the same axes; got terms of {axes} axes")
        object.__setattr__(self, "terms", terms)

    @property
    def axes(self) -> int:
        """m, the number of axes."""
        return self.terms[0].axes

    @property
    def white(self) -> np.ndarray:
        """(m,) the independent white variances of the terms, summed."""
        return read_only(np.sum([term.white for term in self.terms], axis=0))

    def split_white(self) -> tuple[float, LMC]:
        """(the smallest white variance of an axis, the model): whether every axis has a white part."""
        diagonal = sum(term.white + term.kernel.split_white()[0] * np.diag(term.B) for term in self.terms)
        return float(np.min(diagonal)), self

    def __add__(self, other: Coregional | LMC) -> LMC:
        if not isinstance(other, (Coregional, LMC)):
            return NotImplemented
        return LMC((*self.terms, *other.terms))

    def __call__(self, tau) -> np.ndarray:
        """K(tau), shape (*tau.shape, m, m)."""
        return sum(term(tau) for term in self.terms)

    def gram(self, t: np.ndarray) -> np.ndarray:
        """The (T m) x (T m) covariance of v.ravel() (time-major: index t m + a) at times t."""
        return sum(term.gram(t) for term in self.terms)

    def __repr__(self) -> str:
        return " + ".join(repr(term) for term in self.terms)
