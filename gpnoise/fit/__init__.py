"""Noise models from data: O(T) likelihoods, ML-II, PyMC posteriors."""

from gpnoise.families.registry import Family, family
from gpnoise.fit.likelihood import Likelihood, dense_log_likelihood, family_log_likelihood, log_likelihood

__all__ = ["Family", "Likelihood", "dense_log_likelihood", "family", "family_log_likelihood", "log_likelihood"]
