"""Kernel families the fitting layer knows: names, parameters, and how to build the kernel.

A family name is a base kernel, optionally with a white nugget: "matern32", "matern32+white",
"exponential+white", "sho+white", "matern32*cosine", "rbf", "periodic", "quasiperiodic", "white", ...
The RBF, periodic and quasi-periodic families' O(T) likelihoods are approximations (labelled in
:attr:`Family.approximation`); "dense:rbf+white" selects the exact dense likelihood. Parameters are named
``variance`` (k(0) of the base kernel), ``lengthscale``, ``alpha`` (rational quadratic),
``period`` (the cosine of "exponential*cosine" and "matern32*cosine", and the periodic kernel's),
``gamma`` (the periodic kernel exp(-gamma sin^2(pi tau / period)); MacKay's lengthscale is
sqrt(2 / gamma)), ``w0`` and ``Q`` (the SHO's
undamped angular frequency and quality factor, as in celerite2; its S0 = variance / (w0 Q)), and
``white_variance`` (the nugget); the "white" family has only ``variance``. Prefixes: "scaled:" (per-axis
variances), "icm:" (axes correlated through one B) and "lmc:<base>+<base>" (several latent kernels, each
with its own B_q; see :func:`family`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache

import numpy as np

from gpnoise.errors import InputError
from gpnoise.families.builders import (
    EXP_COSINE_CODE,
    MATERN32_COSINE_CODE,
    PERIODIC_CODE,
    PERIODIC_HARMONICS,
    QUASIPERIODIC_CODE,
    RBF_CODE,
    RBF_FIT_ORDER,
    SHO_CODE,
    code_shape,
)
from gpnoise.families.motion import MOTIONS
from gpnoise.families.names import (
    ALIASES,
    BASE_NAMES,
    COREGIONAL_PREFIX,
    DENSE_BASES,
    DENSE_PREFIX,
    LMC_PREFIX,
    SCALED_PREFIX,
)
from gpnoise.kernels import (
    RBF,
    SHO,
    Cosine,
    Exponential,
    Kernel,
    Matern32,
    Matern52,
    Periodic,
    RationalQuadratic,
    White,
)
from gpnoise.kernels.stationary import sho_covariance
from gpnoise.statespace.approximations import DEFAULT_TOL

__all__ = ["ALIASES", "AXES", "BASES", "COREGIONAL_PREFIX", "CPC_ROOT", "DENSE_BASES", "DENSE_PREFIX",
           "LATENT_ROOT", "LIMIT_SLACK", "LMC_PREFIX", "MAX_LATENTS", "PER_AXIS", "SCALED_PREFIX", "Base",
           "Family", "approximation_of", "axis_of", "beyond_limits", "family", "latent_of",
           "periodic_gamma_limit", "root_name", "upper_limits"]  # fmt: skip


@dataclass(frozen=True)
class Base:
    """A base kernel of the fitting families.

    names: its parameters in the fitting order; code: the compiled O(T) model's code
    (:func:`gpnoise.families.builders.family_model`), None for a dense likelihood; kernel:
    builds the Kernel from the named parameters; covariance: k(tau) with array parameters.
    """

    names: tuple[str, ...]
    code: int | None
    kernel: object
    covariance: object
    approximation: str | None = None


def _cosine_product(cls: type[Kernel]) -> Base:
    return Base(("variance", "lengthscale", "period"), EXP_COSINE_CODE if cls is Exponential else MATERN32_COSINE_CODE,
                lambda variance, lengthscale, period: cls(variance, lengthscale) * Cosine(period),
                lambda tau, variance, lengthscale, period: cls.covariance(tau, variance, lengthscale)
                * Cosine.covariance(tau, period))  # fmt: skip


def _plain(cls: type[Kernel], code: int | None, names=("variance", "lengthscale"), approximation=None) -> Base:
    return Base(names, code, cls, cls.covariance, approximation)


def _periodic_covariance(tau, variance, gamma, period, lengthscale=np.inf):
    return variance * np.exp(-gamma * np.sin(np.pi * tau / period) ** 2 - tau / lengthscale)


def _periodic(decay: bool) -> Base:
    names = ("variance", "gamma", "period", "lengthscale") if decay else ("variance", "gamma", "period")

    def kernel(variance, gamma, period, lengthscale=None):
        periodic = Periodic(variance, float(np.sqrt(2.0 / gamma)), period)
        return periodic * Exponential(1.0, lengthscale) if decay else periodic

    label = f"{PERIODIC_HARMONICS} resonators" + (" times an exponential" if decay else "")
    return Base(names, QUASIPERIODIC_CODE if decay else PERIODIC_CODE, kernel, _periodic_covariance, label)


#: Base kernels by name; ``code`` selects the O(T) likelihood (None: dense).
BASES: dict[str, Base] = {
    "exponential": _plain(Exponential, 0),
    "matern12": _plain(Exponential, 0),
    "matern32": _plain(Matern32, 1),
    "matern52": _plain(Matern52, 2),
    "sho": Base(
        ("variance", "w0", "Q"),
        SHO_CODE,
        lambda variance, w0, Q: SHO(S0=variance / (w0 * Q), w0=w0, Q=Q),
        lambda tau, variance, w0, Q: sho_covariance(tau, variance, w0, Q),
    ),
    "exponential*cosine": _cosine_product(Exponential),
    "matern12*cosine": _cosine_product(Exponential),
    "matern32*cosine": _cosine_product(Matern32),
    "rbf": _plain(RBF, RBF_CODE, approximation=f"[2/{RBF_FIT_ORDER}] Pade spectral form"),
    "periodic": _periodic(False),
    "quasiperiodic": _periodic(True),
    "periodic*exponential": _periodic(True),
    "rationalquadratic": _plain(RationalQuadratic, None, ("variance", "lengthscale", "alpha")),
}
if tuple(BASES) != BASE_NAMES:  # the vocabulary the help text reads must be the registry's
    raise ImportError(f"gpnoise.families.names.BASE_NAMES {BASE_NAMES} differs from the registry's {tuple(BASES)}")


@dataclass(frozen=True)
class Family:
    """A kernel family: base kernel (or pure white noise) plus an optional white nugget.

    Attributes
    ----------
    name : str
        The canonical name, e.g. "matern32+white".
    base : str or None
        Base kernel name; None for pure white noise (the first latent kernel of an LMC).
    nugget : bool
        Whether a White term is added.
    latents : tuple of str
        The linear model of coregionalisation's latent base kernels ("lmc:<base>+<base>[+white]"), in
        order; empty for every other family.

    Examples
    --------
    >>> from gpnoise.fit import Family, family
    >>> fam = family("exponential+white", system="constant_velocity")  # noise and motion fitted together
    >>> isinstance(fam, Family), fam.label, fam.param_names
    (True, 'exponential+white | constant_velocity', ('variance', 'lengthscale', 'white_variance', 'accel_var'))
    """

    name: str
    base: str | None
    nugget: bool
    system: str | None = None
    axes: int = 0
    dense: bool = False
    coregional: bool = False
    latents: tuple[str, ...] = ()

    @property
    def approximation(self) -> str | None:
        """How the O(T) likelihood approximates the kernel (None: exact, or the dense likelihood)."""
        if self.base is None or self.dense:
            return None
        if self.latents:
            labels = [f"{base}: {BASES[base].approximation}" for base in self.latents if BASES[base].approximation]
            return "; ".join(labels) or None
        label = BASES[self.base].approximation
        return None if label is None else f"{self.base}: {label}"

    @property
    def base_noise_names(self) -> tuple[str, ...]:
        """The noise kernel's hyperparameter names for one axis."""
        if self.base is None:
            return ("variance",)
        names = BASES[self.base].names
        return (*names, "white_variance") if self.nugget else names

    @property
    def noise_names(self) -> tuple[str, ...]:
        """The noise model's hyperparameter names: with ``axes`` = m > 0 (the scaled model) the
        variances are per axis, from ``variance_0`` to ``variance_{m-1}`` (and ``white_variance_a``)."""
        if self.latents:
            return self._lmc_names()
        names = []
        for name in self.base_noise_names:
            names += [f"{name}_{a}" for a in range(self.axes)] if self.axes and name in PER_AXIS else [name]
            if self.coregional and name == "variance":
                names += [f"{CPC_ROOT}_{i}_{j}" for i in range(1, self.axes) for j in range(i)]
        return tuple(names)

    def _lmc_names(self) -> tuple[str, ...]:
        """k{q}_variance_a, k{q}_cpc_odds_i_j and k{q}_<shape> for each latent q, then white_variance_a."""
        names = []
        for q, base in enumerate(self.latents):
            names += [f"{LATENT_ROOT}{q}_variance_{a}" for a in range(self.axes)]
            names += [f"{LATENT_ROOT}{q}_{CPC_ROOT}_{i}_{j}" for i in range(1, self.axes) for j in range(i)]
            names += [f"{LATENT_ROOT}{q}_{name}" for name in BASES[base].names[1:]]
        return (*names, *([f"white_variance_{a}" for a in range(self.axes)] if self.nugget else []))

    @property
    def codes(self) -> tuple[int, ...]:
        """The compiled models' codes of the coregionalised model's latent kernels (one for the ICM)."""
        return tuple(BASES[base].code for base in self.latents) if self.latents else (self.code,)

    def latent_params(self, params: dict, latent: int) -> dict:
        """The parameters of latent ``latent`` of an LMC without its prefix ("k1_w0" -> "w0"); of the ICM,
        its parameters as they are (latent 0)."""
        if not self.latents:
            return params
        prefix = f"{LATENT_ROOT}{latent}_"
        return {name.removeprefix(prefix): value for name, value in params.items() if name.startswith(prefix)}

    def coregionalisation(self, params: dict, latent: int = 0) -> np.ndarray:
        """B (m, m) of the coregionalised model (of latent ``latent`` of an LMC): the colored part's
        covariance across the axes at lag 0, B = D C D with D = diag(sqrt(variance_a)) and C the
        correlation matrix of the canonical partial correlations z = (x - 1) / (x + 1) of the
        ``cpc_odds_i_j`` parameters x."""
        from gpnoise.families.coregional import coregionalisation

        if not self.coregional:
            raise InputError(f"kernel: {self.name} is not a coregionalised family")
        own = self.latent_params(params, latent)
        names = [f"variance_{a}" for a in range(self.axes)]
        names += [f"{CPC_ROOT}_{i}_{j}" for i in range(1, self.axes) for j in range(i)]
        return coregionalisation(np.array([float(own[name]) for name in names]), self.axes)[0]

    @property
    def scaled(self) -> bool:
        """Whether each axis has its own variances (shared shape parameters)."""
        return self.axes > 0

    def axis_index(self) -> np.ndarray:
        """(rows, P_axis) int: for each axis (one row when the axes share every parameter), the
        positions in ``param_names`` of that axis' parameters in the order of the unscaled family."""
        names = self.param_names
        base = (*self.base_noise_names, *((MOTIONS[self.system][1],) if self.system else ()))
        if not self.axes:
            return np.arange(len(names), dtype=np.int64)[None, :]
        return np.array([[names.index(f"{n}_{a}" if n in PER_AXIS else n) for n in base] for a in range(self.axes)],
                        dtype=np.int64)  # fmt: skip

    def axis_params(self, params: dict, axis: int = 0) -> dict:
        """The parameters of one axis under the unscaled family's names."""
        if not self.axes:
            return params
        return {n: params[f"{n}_{axis}" if n in PER_AXIS else n] for n in self.base_noise_names}

    @property
    def motion(self) -> int:
        """States per axis of the motion model (1 random walk, 2 constant velocity, 3 acceleration); 0: none."""
        return MOTIONS[self.system][0] if self.system else 0

    @property
    def label(self) -> str:
        """The name with the system, e.g. "exponential+white | constant_velocity"."""
        return f"{self.name} | {self.system}" if self.system else self.name

    @property
    def param_names(self) -> tuple[str, ...]:
        """Hyperparameter names, in the order the fitting code uses: the noise's, then the system's."""
        return (*self.noise_names, MOTIONS[self.system][1]) if self.system else self.noise_names

    @property
    def code(self) -> int | None:
        """The compiled O(T) model's code: -1 white, 0..2 Matern-1/2..5/2, 3 SHO, 4 and 5 Matern-1/2 and
        -3/2 times cosine (:func:`gpnoise.families.builders.family_model`); None for a dense likelihood."""
        if self.base is None:
            return -1
        return None if self.dense else BASES[self.base].code

    @property
    def is_state_space(self) -> bool:
        return self.code is not None

    @property
    def state_dim(self) -> int:
        """States per axis of the noise model (0 for white or a dense family; an LMC's latents summed)."""
        return sum(code_shape(code)[0] for code in self.codes) if self.is_state_space else 0

    def covariance(self, params: dict, lags: np.ndarray, axis: int = 0) -> np.ndarray:
        """k(lag) of ``axis`` for S draws at once: params of shape (S,), lags (L,) -> (S, L), white part at lag 0."""
        tau = np.abs(np.asarray(lags, dtype=float))[None, :]
        if self.latents:  # axis a's marginal: sum_q B_q[a, a] rho_q
            colored = 0.0
            for q, name in enumerate(self.latents):
                own = self.latent_params(params, q)
                base = BASES[name]
                shape = {n: own[f"variance_{axis}"] if n == "variance" else own[n] for n in base.names}
                colored = colored + base.covariance(tau, **{n: value[:, None] for n, value in shape.items()})
            white = params[f"white_variance_{axis}"][:, None] if self.nugget else None
            return colored + (White.covariance(tau, white) if self.nugget else 0.0)
        params = self.axis_params(params, axis)
        if self.base is None:
            return White.covariance(tau, params["variance"][:, None])
        base = BASES[self.base]
        colored = base.covariance(tau, **{name: params[name][:, None] for name in base.names})
        return colored + (White.covariance(tau, params["white_variance"][:, None]) if self.nugget else 0.0)

    def kernels(self, params: dict[str, float]) -> Kernel | list[Kernel]:
        """The kernel with the given hyperparameters; for the scaled model, a list of one per axis; for
        the coregionalised one, a :class:`gpnoise.kernels.Coregional` over all axes."""
        if self.coregional:
            from gpnoise.kernels.coregional import LMC, Coregional

            missing = [name for name in self.noise_names if name not in params]
            if missing:
                raise InputError(f"params: family {self.name!r} needs {', '.join(missing)}")
            white = [params[f"white_variance_{a}"] for a in range(self.axes)] if self.nugget else None
            terms = []
            for q, name in enumerate(self.latents or (self.base,)):
                spec, own = BASES[name], self.latent_params(params, q)
                unit = spec.kernel(**{n: 1.0 if n == "variance" else own[n] for n in spec.names})
                terms.append(Coregional(unit, self.coregionalisation(params, q), white if q == 0 else None))
            return LMC(tuple(terms)) if self.latents else terms[0]
        return [self.kernel(params, a) for a in range(self.axes)] if self.axes else self.kernel(params)

    def kernel(self, params: dict[str, float], axis: int = 0) -> Kernel:
        """The kernel (of ``axis`` for the scaled model) with the given hyperparameters."""
        missing = [name for name in self.noise_names if name not in params]
        if missing:
            raise InputError(f"params: family {self.name!r} needs {', '.join(missing)}")
        if self.latents:  # axis a's marginal kernel: sum_q B_q[a, a] k_q
            parts = []
            for q, name in enumerate(self.latents):
                spec, own = BASES[name], self.latent_params(params, q)
                parts.append(spec.kernel(**{n: own[f"variance_{axis}"] if n == "variance" else own[n]
                                            for n in spec.names}))  # fmt: skip
            total = parts[0]
            for part in parts[1:]:
                total = total + part
            return total + White(variance=params[f"white_variance_{axis}"]) if self.nugget else total
        params = self.axis_params(params, axis)
        if self.base is None:
            return White(variance=params["variance"])
        spec = BASES[self.base]
        base = spec.kernel(**{name: params[name] for name in spec.names})
        return base + White(variance=params["white_variance"]) if self.nugget else base


#: Parameters that the scaled model gives each axis.
PER_AXIS = ("variance", "white_variance")
#: How the axes of a noise series share the parameters.
AXES = ("shared", "scaled")
#: The coregionalised model's correlation parameters.
CPC_ROOT = "cpc_odds"
#: An LMC's latents' parameters carry the prefix "k<q>_" ("k0_variance_1", "k1_lengthscale").
LATENT_ROOT = "k"
#: Most latent kernels an LMC may have (each adds m(m+1)/2 + its shape parameters and m d_q states).
MAX_LATENTS = 4


def latent_of(name: str) -> int | None:
    """The latent kernel of an LMC parameter ("k1_w0" -> 1); None for any other."""
    head, sep, _ = name.partition("_")
    return int(head[1:]) if sep and head[:1] == LATENT_ROOT and head[1:].isdigit() else None


@cache
def periodic_gamma_limit() -> float:
    """The largest gamma a periodic family takes: where its PERIODIC_HARMONICS resonators stay within the
    default tolerance of the kernel (their error grows with gamma, whose sharper peaks need more harmonics).
    ML-II bounds gamma by it, the default prior is truncated at it, and a likelihood beyond it is refused."""
    from gpnoise.statespace.approximations import periodic_gamma_max

    return periodic_gamma_max(PERIODIC_HARMONICS, DEFAULT_TOL)


def upper_limits(fam: Family) -> dict[str, float]:
    """Parameters of ``fam`` whose O(T) form holds only below a value, by name: a periodic gamma's
    :func:`periodic_gamma_limit` (empty for every other family, and for a dense one)."""
    if fam.dense:
        return {}
    return {name: periodic_gamma_limit() for name in fam.param_names if root_name(name) == "gamma"}


#: Relative slack above an upper limit: ML-II's bound, exp(log(limit)), may round up by an ulp.
LIMIT_SLACK = 1e-9


def beyond_limits(fam: Family, params: np.ndarray) -> str | None:
    """Why ``params`` (natural scale, in ``fam.param_names`` order) lie outside the family's O(T) form, or None."""
    for name, limit in upper_limits(fam).items():
        value = float(params[fam.param_names.index(name)])
        if value > limit * (1.0 + LIMIT_SLACK):
            return (f"{name} = {value:.4g} exceeds {limit:.4g}, beyond which the {PERIODIC_HARMONICS} resonators "
                    f"of the periodic family's O(T) form leave its {DEFAULT_TOL:g} error budget")  # fmt: skip
    return None


def root_name(name: str) -> str:
    """A parameter's name without its axis or latent: "variance_2" -> "variance", "cpc_odds_2_1" ->
    "cpc_odds", "k1_variance_0" -> "variance"."""
    if latent_of(name) is not None:
        name = name.partition("_")[2]
    if name.startswith(CPC_ROOT + "_"):
        return CPC_ROOT
    head, _, tail = name.rpartition("_")
    return head if head in PER_AXIS and tail.isdigit() else name


def axis_of(name: str) -> int | None:
    """The axis of a scaled model's per-axis parameter ("variance_2" -> 2); None for a shared one."""
    root = root_name(name)
    name = name.partition("_")[2] if latent_of(name) is not None else name
    return int(name.rpartition("_")[2]) if root != name and root != CPC_ROOT else None


def family(name: str | Family, system: str | None = None, axes: str | None = None, dims: int | None = None) -> Family:
    """Parse a family name such as "matern32+white"; InputError for an unknown one.

    ``system`` ("random_walk", "constant_velocity", "constant_acceleration") makes it a model of
    measurements: the motion's process-noise intensity joins the parameters. ``axes`` "scaled"
    (or a name "scaled:<family>") gives each of the ``dims`` axes its own variances with the shape
    parameters (lengthscale, ...) shared: k_a = variance_a rho + white_variance_a delta; "shared"
    (the default, the paper's isotropic model) shares everything. "icm:<family>" correlates the axes
    (intrinsic coregionalisation): K(tau) = B rho(tau) + diag(white_variance_a) delta(tau), B = D C D
    from ``variance_a`` and the correlation's canonical partial correlations (``cpc_odds_i_j``, see
    :meth:`Family.coregionalisation`). "lmc:<base>+<base>[+white]" (for example "lmc:exponential+sho+white")
    is the linear model of coregionalisation, sum_q B_q rho_q(tau) + diag(white_variance_a) delta(tau):
    2 to :data:`MAX_LATENTS` state-space latent kernels, each with its own B_q; latent q's parameters carry
    the prefix "k<q>_" ("k0_variance_1", "k0_cpc_odds_1_0", "k1_w0").

    Examples
    --------
    >>> from gpnoise.fit import family
    >>> fam = family("matern32+white")
    >>> fam.name, fam.param_names
    ('matern32+white', ('variance', 'lengthscale', 'white_variance'))
    >>> family("scaled:exponential+white", dims=2).param_names  # a variance and white variance per axis
    ('variance_0', 'variance_1', 'lengthscale', 'white_variance_0', 'white_variance_1')
    """
    if system is not None and system not in MOTIONS:
        raise InputError(f"system: expected one of {', '.join(MOTIONS)}, got {system!r}")
    if axes is not None and axes not in AXES:
        raise InputError(f"axes: expected one of {', '.join(AXES)}, got {axes!r}")
    if isinstance(name, Family):
        fam = name if system is None else replace(name, system=system)
        if axes == "scaled" and not fam.axes:
            fam = family(SCALED_PREFIX + fam.name, fam.system, None, dims)
        if fam.axes and dims is not None and dims != fam.axes:
            raise InputError(f"kernel: {fam.name} was built for {fam.axes} axes; the series has {dims}")
        return fam
    if not isinstance(name, str):
        raise InputError(f"kernel: expected a family name such as 'matern32+white', got {type(name).__name__} {name!r}")
    text = name.strip().lower().replace(" ", "")
    _check_prefixes(name, text)
    if text.startswith(LMC_PREFIX):
        return _lmc_family(name, text, system, dims)
    if text.startswith(COREGIONAL_PREFIX):
        if dims is None or dims < 2:
            raise InputError(f"kernel: the coregionalised model {name!r} needs a series of at least 2 axes")
        if system is not None:
            raise InputError(f"kernel: {name!r}: coregionalised noise is fitted from noise series, not measurements")
        unscaled = family(text.removeprefix(COREGIONAL_PREFIX))
        if unscaled.base is None or not unscaled.is_state_space:
            raise InputError(f"kernel: {name!r}: coregionalisation needs a state-space colored base, not "
                             f"{unscaled.name!r}")  # fmt: skip
        return replace(unscaled, name=COREGIONAL_PREFIX + unscaled.name, axes=int(dims), coregional=True)
    if DENSE_PREFIX in text:
        unprefixed = text.replace(DENSE_PREFIX, "", 1)
        fam = family(unprefixed, system, axes, dims)
        if fam.base not in DENSE_BASES:
            raise InputError(f"kernel: {DENSE_PREFIX!r} selects the dense likelihood of {', '.join(DENSE_BASES)}, "
                             f"not of {name!r}")  # fmt: skip
        if system is not None:
            raise InputError(f"kernel: fitting from measurements needs a state-space family; {name!r} is dense")
        return replace(fam, name=text, dense=True)
    if text.startswith(SCALED_PREFIX) or axes == "scaled":
        if dims is None:
            raise InputError(f"kernel: the scaled model of {name!r} needs the number of axes")
        unscaled = family(text.removeprefix(SCALED_PREFIX), system)
        if unscaled.base is None:
            return replace(unscaled, name=SCALED_PREFIX + "white", axes=int(dims))
        return replace(unscaled, name=SCALED_PREFIX + unscaled.name, axes=int(dims))
    if text == "white":
        return Family("white", None, False, system)
    base, plus, rest = text.partition("+")
    if base not in BASES or (plus and rest != "white"):
        known = ", ".join([*sorted(BASES), "white"])
        raise InputError(f"kernel: unknown kernel family {name!r}; known: {known}, each optionally '+white'")
    canonical = ALIASES.get(base, base)
    fam = Family(canonical + ("+white" if plus else ""), canonical, bool(plus), system)
    if system is not None and not fam.is_state_space:
        raise InputError(f"kernel: fitting from measurements needs a state-space family; {fam.name} has none")
    return fam


def _check_prefixes(name: str, text: str) -> None:
    """InputError for a name whose axis prefixes (scaled:, icm:, lmc:) repeat, combine or stand inside it, or whose
    dense: repeats: each is one choice, made once, before the family."""
    axis_prefixes = [prefix for prefix in (SCALED_PREFIX, COREGIONAL_PREFIX, LMC_PREFIX)
                     for _ in range(text.count(prefix))]  # fmt: skip
    if len(axis_prefixes) > 1 or (axis_prefixes and not text.removeprefix(DENSE_PREFIX).startswith(axis_prefixes[0])):
        raise InputError(f"kernel: {name!r} repeats or combines the axis prefixes scaled:, icm:, lmc:; give at most "
                         "one, once, before the family (e.g. 'icm:matern32+white')")  # fmt: skip
    if text.count(DENSE_PREFIX) > 1:
        raise InputError(f"kernel: {name!r} repeats {DENSE_PREFIX!r}; give it once")


def _lmc_family(name, text: str, system: str | None, dims: int | None) -> Family:
    """ "lmc:<base>+<base>[+...][+white]": each base a state-space colored kernel, at least two."""
    if dims is None or dims < 2:
        raise InputError(f"kernel: the coregionalised model {name!r} needs a series of at least 2 axes")
    if system is not None:
        raise InputError(f"kernel: {name!r}: coregionalised noise is fitted from noise series, not measurements")
    parts = text.removeprefix(LMC_PREFIX).split("+")
    nugget = parts[-1] == "white"
    latents = [ALIASES.get(part, part) for part in (parts[:-1] if nugget else parts)]
    wrong = [part for part in latents if part not in BASES or BASES[part].code is None]
    if wrong or not 2 <= len(latents) <= MAX_LATENTS:
        known = ", ".join(sorted(base for base, spec in BASES.items() if spec.code is not None))
        raise InputError(f"kernel: {name!r}: an LMC needs 2 to {MAX_LATENTS} state-space latent kernels joined by "
                         f"'+' (then optionally '+white'), from {known}")  # fmt: skip
    canonical = LMC_PREFIX + "+".join(latents) + ("+white" if nugget else "")
    return Family(canonical, latents[0], nugget, None, int(dims), False, True, tuple(latents))


def approximation_of(name: str) -> str | None:
    """How the O(T) likelihood of the family ``name`` approximates its kernel (:attr:`Family.approximation`),
    whatever its prefix: the scaled and coregionalised models use the same form on each axis."""
    text = str(name).strip().lower()
    if text.startswith(LMC_PREFIX):
        return family(text, dims=2).approximation
    return family(text.removeprefix(SCALED_PREFIX).removeprefix(COREGIONAL_PREFIX)).approximation
