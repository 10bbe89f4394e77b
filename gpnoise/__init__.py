"""gpnoise: Kalman filtering with Gaussian-process measurement noise.

Data flows one way: data -> noise series -> fit -> kernel -> filter -> diagnostics.

>>> import numpy as np, gpnoise
>>> from gpnoise.kernels import Matern32
>>> system = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])
>>> result = gpnoise.filter(system, np.zeros(5), noise=Matern32(lengthscale=5.0))
>>> result.mean.shape
(5, 1)
"""

from gpnoise import data, diagnostics, errors, interop, kernels, simulate
from gpnoise.errors import InputError
from gpnoise.filters import METHODS, FilterResult, SmootherResult, filter, smooth
from gpnoise.fit import log_likelihood
from gpnoise.fit.ml2 import ML2Result, fit_ml2
from gpnoise.online import OnlineFilter
from gpnoise.propagation import DrawsResult, filter_draws
from gpnoise.system import (
    ContinuousLinear,
    LinearGaussian,
    constant_acceleration,
    constant_velocity,
    random_walk,
)

__version__ = "0.1.0"

_LAZY = {
    "fit_posterior": "gpnoise.fit.posterior",
    "pool_chains": "gpnoise.fit.posterior",
    "stack_chains": "gpnoise.fit.stacking",
    "fit_map": "gpnoise.fit.laplace",
    "fit_laplace": "gpnoise.fit.laplace",
    "compare": "gpnoise.comparison",
    "fit_population": "gpnoise.population",
    "fit_many": "gpnoise.batch",
}


def __getattr__(name: str):
    # PyMC, PyTensor and pandas load only when the posterior or comparison layer is used.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'gpnoise' has no attribute {name!r}")


__all__ = ["METHODS", "ContinuousLinear", "DrawsResult", "FilterResult", "InputError", "LinearGaussian",
           "ML2Result", "OnlineFilter", "SmootherResult", "compare", "constant_acceleration",
           "constant_velocity", "data", "diagnostics", "errors", "filter", "filter_draws", "fit_laplace",
           "fit_many", "fit_map", "fit_ml2", "fit_population", "fit_posterior", "interop", "kernels",
           "log_likelihood", "pool_chains", "random_walk", "simulate", "smooth", "stack_chains"]  # fmt: skip
