"""The one error type gpnoise raises for bad input."""

__all__ = ["AliasingWarning", "ConvergenceWarning", "CostWarning", "DenseLikelihoodWarning",
           "IdentifiabilityWarning", "InputError", "LengthscaleWarning", "LooReliabilityWarning",
           "SamplerFallbackWarning", "shown"]  # fmt: skip


class InputError(ValueError):
    """Bad input: the message is one line that names the argument and what was wrong.

    Subclasses ``ValueError`` so generic handlers still catch it; the command line turns
    it into a one-line message and exit code 2.

    Examples
    --------
    >>> import gpnoise
    >>> try:
    ...     gpnoise.fit_ml2([0.1, 0.2, 0.3], kernel="matern33")
    ... except gpnoise.InputError as error:
    ...     print(error)
    kernel: unknown kernel family 'matern33'; known: exponential, ..., white, each optionally '+white'
    """


class DenseLikelihoodWarning(UserWarning):
    """A dense O(T^3) likelihood was used on a long series (no state-space form).

    Examples
    --------
    >>> import warnings
    >>> import gpnoise.errors
    >>> issubclass(gpnoise.errors.DenseLikelihoodWarning, UserWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", gpnoise.errors.DenseLikelihoodWarning)  # an O(T^3) likelihood
    ...     try:
    ...         warnings.warn("a test of the filter", gpnoise.errors.DenseLikelihoodWarning)
    ...     except gpnoise.errors.DenseLikelihoodWarning as caught:
    ...         print(caught)
    a test of the filter
    """


class LengthscaleWarning(UserWarning):
    """A fitted lengthscale ran past the data span: the series looks like drift, not noise.

    Examples
    --------
    >>> import warnings
    >>> import gpnoise.errors
    >>> issubclass(gpnoise.errors.LengthscaleWarning, UserWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", gpnoise.errors.LengthscaleWarning)  # a lengthscale beyond the data
    ...     try:
    ...         warnings.warn("a test of the filter", gpnoise.errors.LengthscaleWarning)
    ...     except gpnoise.errors.LengthscaleWarning as caught:
    ...         print(caught)
    a test of the filter
    """


class AliasingWarning(UserWarning):
    """A fitted oscillation is faster than the median sampling gap resolves (above pi / gap): on a nearly
    regular grid an alias below that frequency explains the data almost as well.

    Examples
    --------
    >>> import warnings
    >>> import gpnoise.errors
    >>> issubclass(gpnoise.errors.AliasingWarning, UserWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", gpnoise.errors.AliasingWarning)  # a sampling too coarse for the kernel
    ...     try:
    ...         warnings.warn("a test of the filter", gpnoise.errors.AliasingWarning)
    ...     except gpnoise.errors.AliasingWarning as caught:
    ...         print(caught)
    a test of the filter
    """


class IdentifiabilityWarning(UserWarning):
    """The likelihood barely separates two parameters (noise against motion, fitted from measurements).

    Examples
    --------
    >>> import warnings
    >>> import gpnoise.errors
    >>> issubclass(gpnoise.errors.IdentifiabilityWarning, UserWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", gpnoise.errors.IdentifiabilityWarning)  # parameters on a ridge
    ...     try:
    ...         warnings.warn("a test of the filter", gpnoise.errors.IdentifiabilityWarning)
    ...     except gpnoise.errors.IdentifiabilityWarning as caught:
    ...         print(caught)
    a test of the filter
    """


class CostWarning(UserWarning):
    """A computation is estimated to run long (see :mod:`gpnoise.budget`).

    Examples
    --------
    >>> import warnings
    >>> import gpnoise.errors
    >>> issubclass(gpnoise.errors.CostWarning, UserWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", gpnoise.errors.CostWarning)  # a run that will take long
    ...     try:
    ...         warnings.warn("a test of the filter", gpnoise.errors.CostWarning)
    ...     except gpnoise.errors.CostWarning as caught:
    ...         print(caught)
    a test of the filter
    """


class SamplerFallbackWarning(UserWarning):
    """The requested sampler setting failed and the fit was sampled again with a safer one.

    Examples
    --------
    >>> import warnings
    >>> import gpnoise.errors
    >>> issubclass(gpnoise.errors.SamplerFallbackWarning, UserWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", gpnoise.errors.SamplerFallbackWarning)  # nutpie sampled again
    ...     try:
    ...         warnings.warn("a test of the filter", gpnoise.errors.SamplerFallbackWarning)
    ...     except gpnoise.errors.SamplerFallbackWarning as caught:
    ...         print(caught)
    a test of the filter
    """


class ConvergenceWarning(UserWarning):
    """A NUTS posterior has not converged (some r_hat >= 1.01 or bulk ESS < 400): its summaries and PSIS-LOO
    are not yet to be trusted (:mod:`gpnoise.fit.convergence`).

    Examples
    --------
    >>> import warnings
    >>> import gpnoise.errors
    >>> issubclass(gpnoise.errors.ConvergenceWarning, UserWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", gpnoise.errors.ConvergenceWarning)  # a posterior that has not converged
    ...     try:
    ...         warnings.warn("a test of the filter", gpnoise.errors.ConvergenceWarning)
    ...     except gpnoise.errors.ConvergenceWarning as caught:
    ...         print(caught)
    a test of the filter
    """


class LooReliabilityWarning(UserWarning):
    """PSIS-LOO's importance weights are unreliable at some observations (Pareto k above ArviZ's threshold).

    Examples
    --------
    >>> import warnings
    >>> import gpnoise.errors
    >>> issubclass(gpnoise.errors.LooReliabilityWarning, UserWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", gpnoise.errors.LooReliabilityWarning)  # PSIS-LOO's large k-hat
    ...     try:
    ...         warnings.warn("a test of the filter", gpnoise.errors.LooReliabilityWarning)
    ...     except gpnoise.errors.LooReliabilityWarning as caught:
    ...         print(caught)
    a test of the filter
    """


def shown(value: object) -> str:
    """A value as a message shows it: numpy scalars as plain numbers (1e+16, not np.float64(1e+16)).

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.errors import shown
    >>> shown(np.float64(1e16)), shown(np.int64(3))
    ('1e+16', '3')
    """
    import numpy as np

    if isinstance(value, np.generic) and np.ndim(value) == 0:
        value = value.item()
    return repr(value)
