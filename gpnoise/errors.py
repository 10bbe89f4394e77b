"""The one error type gpnoise raises for bad input."""

__all__ = ["AliasingWarning", "ConvergenceWarning", "CostWarning", "DenseLikelihoodWarning",
           "IdentifiabilityWarning", "InputError", "LengthscaleWarning", "LooReliabilityWarning",
           "SamplerFallbackWarning", "shown"]  # fmt: skip


class InputError(ValueError):
    """Bad input: the message is one line that names the argument and what was wrong.

    Subclasses ``ValueError`` so generic handlers still catch it; the command line turns
    it into a one-line message and exit code 2.
    """


class DenseLikelihoodWarning(UserWarning):
    """A dense O(T^3) likelihood was used on a long series (no state-space form)."""


class LengthscaleWarning(UserWarning):
    """A fitted lengthscale ran past the data span: the series looks like drift, not noise."""


class AliasingWarning(UserWarning):
    """A fitted oscillation is faster than the median sampling gap resolves (above pi / gap): on a nearly
    regular grid an alias below that frequency explains the data almost as well."""


class IdentifiabilityWarning(UserWarning):
    """The likelihood barely separates two parameters (noise against motion, fitted from measurements)."""


class CostWarning(UserWarning):
    """A computation is estimated to run long (see :mod:`gpnoise.budget`)."""


class SamplerFallbackWarning(UserWarning):
    """The requested sampler setting failed and the fit was sampled again with a safer one."""


class ConvergenceWarning(UserWarning):
    """A NUTS posterior has not converged (some r_hat >= 1.01 or bulk ESS < 400): its summaries and PSIS-LOO
    are not yet to be trusted (:mod:`gpnoise.fit.convergence`)."""


class LooReliabilityWarning(UserWarning):
    """PSIS-LOO's importance weights are unreliable at some observations (Pareto k above ArviZ's threshold)."""


def shown(value: object) -> str:
    """A value as a message shows it: numpy scalars as plain numbers (1e+16, not np.float64(1e+16))."""
    import numpy as np

    if isinstance(value, np.generic) and np.ndim(value) == 0:
        value = value.item()
    return repr(value)
