"""Noise models from data: O(T) likelihoods, ML-II, PyMC posteriors."""

from gpnoise.fit.likelihood import Likelihood, dense_log_likelihood, family_log_likelihood, log_likelihood
from gpnoise.kernels.families import Family, family

__all__ = ["Family", "Likelihood", "dense_log_likelihood", "family", "family_log_likelihood", "log_likelihood"]
