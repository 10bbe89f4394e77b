"""gpnoise: Kalman filtering with Gaussian-process measurement noise.

Data flows one way: data -> noise series -> fit -> kernel -> filter -> diagnostics.

>>> import numpy as np, gpnoise
>>> from gpnoise.kernels import Matern32
>>> system = gpnoise.LinearGaussian(F=[[1.0]], H=[[1.0]], Q=[[0.0]], x0=[0.0], P0=[[1.0]])
>>> result = gpnoise.filter(system, np.zeros(5), noise=Matern32(lengthscale=5.0))
>>> result.mean.shape
(5, 1)
"""

__version__ = "0.1.0"

#: Where each public name lives. Nothing is imported until it is first used: numba, SciPy, PyMC and pandas
#: cost seconds to import, and ``gpnoise --help`` or a script that only filters should not pay for the rest.
_PUBLIC = {
    "InputError": "gpnoise.errors",
    "METHODS": "gpnoise.filters",
    "FilterResult": "gpnoise.filters",
    "SmootherResult": "gpnoise.filters",
    "filter": "gpnoise.filters",
    "smooth": "gpnoise.filters",
    "log_likelihood": "gpnoise.fit",
    "ML2Result": "gpnoise.fit.ml2",
    "fit_ml2": "gpnoise.fit.ml2",
    "OnlineFilter": "gpnoise.online",
    "DrawsResult": "gpnoise.propagation",
    "filter_draws": "gpnoise.propagation",
    "ContinuousLinear": "gpnoise.system",
    "LinearGaussian": "gpnoise.system",
    "NonlinearSystem": "gpnoise.filters.nonlinear",
    "Sensor": "gpnoise.filters.fusion",
    "FusedResult": "gpnoise.filters.fusion",
    "fuse": "gpnoise.filters.fusion",
    "constant_acceleration": "gpnoise.system",
    "constant_velocity": "gpnoise.system",
    "random_walk": "gpnoise.system",
    "fit_posterior": "gpnoise.fit.posterior",
    "fit_fused": "gpnoise.fit.fused",
    "FusedFit": "gpnoise.fit.fused",
    "pool_chains": "gpnoise.fit.posterior",
    "stack_chains": "gpnoise.fit.stacking",
    "fit_map": "gpnoise.fit.laplace",
    "fit_laplace": "gpnoise.fit.laplace",
    "compare": "gpnoise.comparison",
    "fit_population": "gpnoise.population",
    "fit_many": "gpnoise.batch",
}


def __getattr__(name: str):
    import importlib.util

    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
    elif name.startswith("_") or importlib.util.find_spec(f"gpnoise.{name}") is None:
        raise AttributeError(f"module 'gpnoise' has no attribute {name!r}")
    else:  # a subpackage (gpnoise.fit, gpnoise.filters, ...), as an import of it would have bound it
        value = importlib.import_module(f"gpnoise.{name}")
    globals()[name] = value  # found once; later lookups are plain attribute reads
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = ["METHODS", "ContinuousLinear", "DrawsResult", "FilterResult", "FusedFit", "FusedResult", "InputError",
           "LinearGaussian", "ML2Result", "NonlinearSystem", "OnlineFilter", "Sensor", "SmootherResult", "compare",
           "constant_acceleration", "constant_velocity", "data", "diagnostics", "errors", "filter", "filter_draws",
           "fit_fused", "fit_laplace", "fit_many", "fit_map", "fit_ml2", "fit_population", "fit_posterior", "fuse",
           "interop", "kernels", "log_likelihood", "pool_chains", "random_walk", "simulate", "smooth",
           "stack_chains"]  # fmt: skip
