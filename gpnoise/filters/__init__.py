"""Filters for linear-Gaussian systems with Gaussian-process measurement noise."""

from gpnoise.filters.api import METHODS, filter, smooth
from gpnoise.filters.result import FilterResult, SmootherResult

__all__ = ["METHODS", "FilterResult", "SmootherResult", "filter", "smooth"]
