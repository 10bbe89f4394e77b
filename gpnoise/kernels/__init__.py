"""Covariance kernels for measurement noise and their exact state-space forms.

>>> from gpnoise.kernels import Matern32, White
>>> kernel = Matern32(variance=1e-3, lengthscale=2.0) + White(variance=1e-5)
>>> kernel.has_state_space
True
"""

from gpnoise.kernels.base import Kernel, Product, Scaled, Sum
from gpnoise.kernels.coregional import LMC, Coregional
from gpnoise.kernels.stationary import (
    RBF,
    SHO,
    Cosine,
    Exponential,
    Matern32,
    Matern52,
    Periodic,
    RationalQuadratic,
    White,
)
from gpnoise.statespace.form import StateSpaceForm

#: Kernel families by the names the command line and the fitting layer use.
KERNEL_FAMILIES: dict[str, type[Kernel]] = {
    "white": White,
    "exponential": Exponential,
    "matern12": Exponential,
    "matern32": Matern32,
    "matern52": Matern52,
    "rbf": RBF,
    "periodic": Periodic,
    "rationalquadratic": RationalQuadratic,
    "sho": SHO,
}

__all__ = ["KERNEL_FAMILIES", "LMC", "RBF", "SHO", "Coregional", "Cosine", "Exponential", "Kernel",
           "Matern32", "Matern52", "Periodic", "Product", "RationalQuadratic", "Scaled", "StateSpaceForm",
           "Sum", "White"]  # fmt: skip
