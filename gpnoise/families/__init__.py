"""The fitting families: parametric kernels named by a string (``"matern32+white"``, ``"scaled:sho"``,
``"icm:exponential"``), parsed once by :func:`family` into a :class:`Family`, and their compiled builders.

Modules: :mod:`~gpnoise.families.registry` (the names and the parsed family), :mod:`~gpnoise.families.builders`
(one compiled builder per family), :mod:`~gpnoise.families.motion` (motion models fitted with the noise),
:mod:`~gpnoise.families.coregional` (the ICM and LMC builders).
"""

from gpnoise.families.registry import ALIASES, BASES, Family, family

__all__ = ["ALIASES", "BASES", "Family", "family"]
