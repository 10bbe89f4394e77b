"""The fitting families: parametric kernels named by a string (``"matern32+white"``, ``"scaled:sho"``,
``"icm:exponential"``), parsed once by :func:`family` into a :class:`Family`, and their compiled builders.

Modules: :mod:`~gpnoise.families.names` (the grammar's words), :mod:`~gpnoise.families.registry` (the parsed
family), :mod:`~gpnoise.families.builders` (one compiled builder per family), :mod:`~gpnoise.families.motion`
(motion models fitted with the noise), :mod:`~gpnoise.families.coregional` (the ICM and LMC builders).
"""


def __getattr__(name: str):
    # the registry imports the compiled builders (numba); gpnoise.families.names alone does not
    if name in __all__:
        from gpnoise.families import registry

        return getattr(registry, name)
    raise AttributeError(f"module 'gpnoise.families' has no attribute {name!r}")


__all__ = ["ALIASES", "BASES", "Family", "family"]
