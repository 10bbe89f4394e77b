"""gpnoise: Kalman filtering with Gaussian-process measurement noise.

Data flows one way: data -> noise series -> fit -> kernel -> filter -> diagnostics.

>>> import numpy as np, gpnoise
>>> from gpnoise.kernels import Matern32
>>> system = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])
>>> result = gpnoise.filter(system, np.zeros(5), noise=Matern32(lengthscale=5.0))
>>> result.mean.shape
(5, 1)
"""

from gpnoise import kernels, simulate
from gpnoise.errors import InputError
from gpnoise.filters import METHODS, FilterResult, SmootherResult, filter, smooth
from gpnoise.system import LinearGaussian, constant_velocity

__version__ = "0.1.0"

__all__ = [
    "METHODS",
    "FilterResult",
    "InputError",
    "LinearGaussian",
    "SmootherResult",
    "constant_velocity",
    "filter",
    "kernels",
    "simulate",
    "smooth",
]
