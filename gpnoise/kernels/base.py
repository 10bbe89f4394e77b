"""Kernel base class and kernel algebra (sums, products, scaling by a constant).

All kernels are stationary: k(t, t') = k(tau) with tau = |t - t'|. A kernel is immutable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from gpnoise.errors import InputError, shown
from gpnoise.statespace.form import StateSpaceForm, block_diagonal, kronecker

__all__ = ["DEFAULT_RANGE", "PARAMETER_RANGE", "Kernel", "Product", "Scaled", "Sum", "check_kernel_parts",
           "check_positive"]  # fmt: skip

#: Parameter magnitudes a kernel accepts: beyond them a discretisation's powers (lambda^5 for
#: Matern-5/2) leave double precision. Variances as any double variance; lengthscales and
#: the rest within 1e-100 .. 1e100 of the time unit.
PARAMETER_RANGE = {"variance": (1e-300, 1e300), "white_variance": (1e-300, 1e300), "scale": (1e-300, 1e300)}
DEFAULT_RANGE = (1e-100, 1e100)


def check_positive(owner: str, name: str, value: object) -> float:
    """Return ``value`` as a float, or raise InputError naming the owner and parameter."""
    if isinstance(value, (bool, str, bytes)):
        raise InputError(f"{owner}: {name} must be a positive number, got {shown(value)}")
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{owner}: {name} must be a positive number, got {shown(value)}") from None
    if not math.isfinite(number) or number <= 0.0:
        raise InputError(f"{owner}: {name} must be positive and finite, got {number!r}")
    low, high = PARAMETER_RANGE.get(name, DEFAULT_RANGE)
    if not low <= number <= high:
        raise InputError(f"{owner}: {name} = {number:.3g} is outside the supported range {low:.0e} to {high:.0e}")
    return number


def check_kernel_parts(owner: str, parts: dict[str, object]) -> None:
    """InputError naming the first of ``parts`` (argument name -> value) that is not a Kernel."""
    for name, part in parts.items():
        if not isinstance(part, Kernel):
            raise InputError(f"{owner}: {name} must be a Kernel, got {type(part).__name__} {shown(part)}")


class Kernel:
    """A stationary covariance function k(tau).

    Subclasses implement ``_evaluate(tau)`` for tau >= 0 and, when the process is
    Markovian, ``_state_space()``.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Kernel, Matern32
    >>> k = Matern32(1.0, 1.0)
    >>> isinstance(k, Kernel), float(k(np.array([0.0]))[0])  # every kernel: k(tau) of lags, and its state-space form
    (True, 1.0)
    """

    def __call__(self, tau: np.ndarray | float) -> np.ndarray:
        """Covariance at lags ``tau`` (any shape; the sign of tau is ignored)."""
        return self._evaluate(np.abs(np.asarray(tau, dtype=float)))

    def gram(self, t: np.ndarray, t2: np.ndarray | None = None) -> np.ndarray:
        """Gram matrix K[i, j] = k(t[i] - t2[j]), shape (len(t), len(t2)); t2 defaults to t."""
        t = np.asarray(t, dtype=float).ravel()
        t2 = t if t2 is None else np.asarray(t2, dtype=float).ravel()
        return self(t[:, None] - t2[None, :])

    @property
    def variance_at_zero(self) -> float:
        """k(0), the marginal variance (white part included)."""
        return float(self(0.0))

    @property
    def has_state_space(self) -> bool:
        """Whether the kernel has an exact finite-dimensional state-space form (approximate forms of
        the others come from ``state_space(tol)``)."""
        try:
            _cached_form(self)
        except NotImplementedError:
            return False
        return True

    def state_space(self, tol: float | None = None) -> StateSpaceForm:
        """The state-space form: the exact one when the kernel has it (``tol`` is then unused), else an
        approximation within ``tol`` (default 1e-4) of ``max |k_form(tau) - k(tau)| / k(0)``, labelled
        in ``form.approximation`` with its order and measured error (RBF, periodic, rational quadratic,
        and sums and products with them: :mod:`gpnoise.statespace.approximations`).

        Kernels are immutable and forms read-only, so a form is built once per distinct kernel
        (building a sum's costs about 0.3 ms, which an online filter would pay on every new gap).
        """
        try:
            return _cached_form(self)
        except NotImplementedError:
            pass
        from gpnoise.statespace.approximations import check_tol

        try:
            return _cached_approximation(self, check_tol(tol))
        except NotImplementedError:
            raise InputError(f"{self!r} has no state-space form; use method='exact', 'paper' or 'ar'") from None

    def _approximate_form(self, tol: float) -> StateSpaceForm:
        """The form with approximations (each within ``tol``) where no exact one exists."""
        return self._state_space()

    def split_white(self) -> tuple[float, Kernel | None]:
        """Split into (white variance, colored kernel or None): k = w delta + colored."""
        return 0.0, self

    def _evaluate(self, tau: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _state_space(self) -> StateSpaceForm:
        raise NotImplementedError

    # Kernel algebra -----------------------------------------------------------------
    def __add__(self, other: object) -> Kernel:
        if isinstance(other, Kernel):
            return Sum((self, other))
        if isinstance(other, (int, float)) and other == 0:
            return self  # lets builtin sum() start from 0
        return NotImplemented

    __radd__ = __add__

    def __mul__(self, other: object) -> Kernel:
        if isinstance(other, Kernel):
            return Product(self, other)
        if isinstance(other, (int, float, np.floating, np.integer)) and not isinstance(other, bool):
            return Scaled(float(other), self)
        return NotImplemented

    __rmul__ = __mul__


@lru_cache(maxsize=1024)
def _cached_form(kernel: Kernel) -> StateSpaceForm:
    return kernel._state_space()


@lru_cache(maxsize=256)
def _cached_approximation(kernel: Kernel, tol: float) -> StateSpaceForm:
    from gpnoise.statespace.approximations import measured

    return measured(kernel._approximate_form(tol), kernel)


@dataclass(frozen=True, repr=False)
class Sum(Kernel):
    """k(tau) = sum_i k_i(tau); state-space form: the terms' states stacked block-diagonally.

    Examples
    --------
    >>> from gpnoise.kernels import Exponential, Matern32, White
    >>> k = Matern32(1.0, 2.0) + Exponential(0.5, 10.0) + White(0.01)
    >>> type(k).__name__, k.state_space().dim  # the states of the parts side by side
    ('Sum', 3)
    """

    terms: tuple[Kernel, ...]

    def __post_init__(self) -> None:
        if isinstance(self.terms, (str, bytes, Kernel)) or not hasattr(self.terms, "__iter__"):
            raise InputError(f"Sum: terms must be a sequence of Kernels, got {shown(self.terms)}")
        terms = tuple(self.terms)
        if not terms:
            raise InputError("Sum: needs at least one term, got none")
        check_kernel_parts("Sum", {f"terms[{i}]": term for i, term in enumerate(terms)})
        flat: list[Kernel] = []
        for term in terms:
            flat.extend(term.terms if isinstance(term, Sum) else (term,))
        object.__setattr__(self, "terms", tuple(flat))

    def __repr__(self) -> str:
        return " + ".join(repr(term) for term in self.terms)

    def _evaluate(self, tau: np.ndarray) -> np.ndarray:
        return sum(term._evaluate(tau) for term in self.terms)

    def _state_space(self) -> StateSpaceForm:
        return block_diagonal([term._state_space() for term in self.terms])

    def _approximate_form(self, tol: float) -> StateSpaceForm:
        return block_diagonal([term._approximate_form(tol) for term in self.terms])

    def split_white(self) -> tuple[float, Kernel | None]:
        parts = [term.split_white() for term in self.terms]
        colored = [c for _, c in parts if c is not None]
        white = sum(w for w, _ in parts)
        if not colored:
            return white, None
        return white, colored[0] if len(colored) == 1 else Sum(tuple(colored))


@dataclass(frozen=True, repr=False)
class Scaled(Kernel):
    """k(tau) = scale * base(tau), scale > 0.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Matern32, Scaled
    >>> k = Scaled(4.0, Matern32(1.0, 1.0))  # 4 k(tau): one axis' kernel in the scaled model
    >>> float(k(np.array([0.0]))[0])
    4.0
    """

    scale: float
    base: Kernel

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", check_positive("Scaled", "scale", self.scale))
        check_kernel_parts("Scaled", {"base": self.base})

    def __repr__(self) -> str:
        base = f"({self.base!r})" if isinstance(self.base, Sum) else repr(self.base)
        return f"{self.scale!r} * {base}"

    def _evaluate(self, tau: np.ndarray) -> np.ndarray:
        return self.scale * self.base._evaluate(tau)

    def _state_space(self) -> StateSpaceForm:
        return self._scaled(self.base._state_space())

    def _approximate_form(self, tol: float) -> StateSpaceForm:
        return self._scaled(self.base._approximate_form(tol))

    def _scaled(self, form: StateSpaceForm) -> StateSpaceForm:
        return StateSpaceForm(
            drift=form.drift,
            diffusion=self.scale * form.diffusion,
            stationary_cov=self.scale * form.stationary_cov,
            observation=form.observation,
            white_variance=self.scale * form.white_variance,
            blocks=form.blocks,
            approximation=form.approximation,
        )

    def split_white(self) -> tuple[float, Kernel | None]:
        white, colored = self.base.split_white()
        return self.scale * white, None if colored is None else Scaled(self.scale, colored)


@dataclass(frozen=True, repr=False)
class Product(Kernel):
    """k(tau) = left(tau) * right(tau); state-space form through Kronecker products.

    Examples
    --------
    >>> from gpnoise.kernels import Cosine, Matern32
    >>> k = Matern32(1.0, 2.0) * Cosine(1.0)
    >>> type(k).__name__, k.state_space().dim  # Matern-3/2's two states, each rotated: four
    ('Product', 4)
    """

    left: Kernel
    right: Kernel

    def __post_init__(self) -> None:
        check_kernel_parts("Product", {"left": self.left, "right": self.right})

    def __repr__(self) -> str:
        return f"({self.left!r}) * ({self.right!r})"

    def _evaluate(self, tau: np.ndarray) -> np.ndarray:
        return self.left._evaluate(tau) * self.right._evaluate(tau)

    def _state_space(self) -> StateSpaceForm:
        return kronecker(self.left._state_space(), self.right._state_space())

    def _approximate_form(self, tol: float) -> StateSpaceForm:
        return kronecker(self.left._approximate_form(tol), self.right._approximate_form(tol))

    def split_white(self) -> tuple[float, Kernel | None]:
        # (w1 delta + c1)(w2 delta + c2) = delta (w1 w2 + w1 c2(0) + w2 c1(0)) + c1 c2
        w1, c1 = self.left.split_white()
        w2, c2 = self.right.split_white()
        c1_zero = c1.variance_at_zero if c1 is not None else 0.0
        c2_zero = c2.variance_at_zero if c2 is not None else 0.0
        white = w1 * w2 + w1 * c2_zero + w2 * c1_zero
        colored = None if c1 is None or c2 is None else Product(c1, c2)
        return white, colored
