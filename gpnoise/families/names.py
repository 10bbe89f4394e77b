"""The family grammar's words, apart from the kernels behind them: the command line's help text reads them
without importing the compiled builders. :mod:`gpnoise.families.registry` gives each base its kernel."""

__all__ = ["ALIASES", "BASE_NAMES", "COREGIONAL_PREFIX", "DENSE_BASES", "DENSE_PREFIX", "LMC_PREFIX", "SCALED_PREFIX"]

#: Base kernels by name, in the order the registry lists them (aliases included).
BASE_NAMES = ("exponential", "matern12", "matern32", "matern52", "sho", "exponential*cosine", "matern12*cosine",
              "matern32*cosine", "rbf", "periodic", "quasiperiodic", "periodic*exponential",
              "rationalquadratic")  # fmt: skip
#: Alternative spellings and their canonical names.
ALIASES = {"matern12": "exponential", "matern12*cosine": "exponential*cosine", "periodic*exponential": "quasiperiodic"}
#: Bases whose dense (exact, O(T^3)) likelihood "dense:<family>" selects instead of the approximation.
DENSE_BASES = ("rbf", "rationalquadratic")
DENSE_PREFIX = "dense:"
#: One variance (and white variance) per axis, the shape shared.
SCALED_PREFIX = "scaled:"
#: The coregionalised model (intrinsic coregionalisation, ICM).
COREGIONAL_PREFIX = "icm:"
#: The linear model of coregionalisation (LMC): latent kernels "lmc:<base>+<base>[+...][+white]".
LMC_PREFIX = "lmc:"
