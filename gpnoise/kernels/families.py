"""Kernel families the fitting layer knows: names, parameters, and how to build the kernel.

A family name is a base kernel, optionally with a white nugget: "matern32", "matern32+white",
"exponential+white", "rbf", "white", ... Parameters are named ``variance``, ``lengthscale``
(for the base kernel) and ``white_variance`` (the nugget); the "white" family has only
``variance``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from gpnoise.errors import InputError
from gpnoise.kernels import (
    RBF,
    Exponential,
    Kernel,
    Matern32,
    Matern52,
    RationalQuadratic,
    White,
)
from gpnoise.kernels.state_space import MOTIONS

#: Base kernels by name; the Matern order (0, 1, 2) selects the O(T) likelihood.
BASES: dict[str, tuple[type[Kernel], int | None]] = {
    "exponential": (Exponential, 0),
    "matern12": (Exponential, 0),
    "matern32": (Matern32, 1),
    "matern52": (Matern52, 2),
    "rbf": (RBF, None),
    "rationalquadratic": (RationalQuadratic, None),
}


@dataclass(frozen=True)
class Family:
    """A kernel family: base kernel (or pure white noise) plus an optional white nugget.

    Attributes
    ----------
    name : str
        The canonical name, e.g. "matern32+white".
    base : str or None
        Base kernel name; None for pure white noise.
    nugget : bool
        Whether a White term is added.
    """

    name: str
    base: str | None
    nugget: bool
    system: str | None = None

    @property
    def noise_names(self) -> tuple[str, ...]:
        """The noise kernel's hyperparameter names."""
        if self.base is None:
            return ("variance",)
        names = ("variance", "lengthscale")
        if self.base == "rationalquadratic":
            names = (*names, "alpha")
        return (*names, "white_variance") if self.nugget else names

    @property
    def motion(self) -> int:
        """States per axis of the motion model (1 random walk, 2 constant velocity, 3 acceleration); 0: none."""
        return MOTIONS[self.system][0] if self.system else 0

    @property
    def label(self) -> str:
        """The name with the system, e.g. "exponential+white | constant_velocity"."""
        return f"{self.name} | {self.system}" if self.system else self.name

    @property
    def param_names(self) -> tuple[str, ...]:
        """Hyperparameter names, in the order the fitting code uses: the noise's, then the system's."""
        return (*self.noise_names, MOTIONS[self.system][1]) if self.system else self.noise_names

    @property
    def matern_order(self) -> int | None:
        """0, 1, 2 for Matern 1/2, 3/2, 5/2 (O(T) likelihood); -1 for white; None for dense."""
        if self.base is None:
            return -1
        return BASES[self.base][1]

    @property
    def is_state_space(self) -> bool:
        return self.matern_order is not None

    def covariance(self, params: dict, lags: np.ndarray) -> np.ndarray:
        """k(lag) for S draws at once: params of shape (S,), lags (L,) -> (S, L), white part at lag 0."""
        tau = np.abs(np.asarray(lags, dtype=float))[None, :]
        if self.base is None:
            return White.covariance(tau, params["variance"][:, None])
        names = [name for name in self.noise_names if name != "white_variance"]
        colored = BASES[self.base][0].covariance(tau, **{name: params[name][:, None] for name in names})
        return colored + (White.covariance(tau, params["white_variance"][:, None]) if self.nugget else 0.0)

    def kernel(self, params: dict[str, float]) -> Kernel:
        """The kernel with the given hyperparameters."""
        missing = [name for name in self.noise_names if name not in params]
        if missing:
            raise InputError(f"params: family {self.name!r} needs {', '.join(missing)}")
        if self.base is None:
            return White(variance=params["variance"])
        cls = BASES[self.base][0]
        base_params = {name: params[name] for name in self.noise_names if name != "white_variance"}
        base = cls(**base_params)
        return base + White(variance=params["white_variance"]) if self.nugget else base


def family(name: str | Family, system: str | None = None) -> Family:
    """Parse a family name such as "matern32+white"; InputError for an unknown one.

    ``system`` ("random_walk", "constant_velocity", "constant_acceleration") makes it a model of
    measurements: the motion's process-noise intensity joins the parameters.
    """
    if system is not None and system not in MOTIONS:
        raise InputError(f"system: expected one of {', '.join(MOTIONS)}, got {system!r}")
    if isinstance(name, Family):
        return name if system is None else replace(name, system=system)
    text = str(name).strip().lower().replace(" ", "")
    if text == "white":
        return Family("white", None, False, system)
    base, plus, rest = text.partition("+")
    if base not in BASES or (plus and rest != "white"):
        known = ", ".join([*sorted(BASES), "white"])
        raise InputError(f"kernel: unknown kernel family {name!r}; known: {known}, each optionally '+white'")
    canonical = "exponential" if base == "matern12" else base
    fam = Family(canonical + ("+white" if plus else ""), canonical, bool(plus), system)
    if system is not None and not fam.is_state_space:
        raise InputError(f"kernel: fitting from measurements needs a state-space family; {fam.name} has none")
    return fam
