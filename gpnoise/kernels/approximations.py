"""Approximate state-space forms of kernels that have no finite exact one, with their order picked
from an error budget and their achieved error measured.

- RBF: its spectral density with e^{-w^2 l^2 / 2} replaced by a [2/N] Pade approximant, spectrally
  factorised (:func:`gpnoise.kernels.state_space.rbf_unit_form`; Hartikainen & Sarkka 2010, Sarkka
  & Solin 2019 ch. 12 use the Taylor series, the [0/N] approximant).
- Periodic: the truncated resonator (Bessel) series (Solin & Sarkka 2014); a quasi-periodic kernel is
  its product with a Matern (the kernel algebra's product).
- Rational quadratic: a scale mixture of RBF forms, k = int exp(-tau^2 g / (2 l^2)) Gamma(g; alpha,
  rate alpha) dg, by quadrature (Solin & Sarkka 2014; here the trapezoid rule in log g).

The error of a form is max |k_form(tau) - k(tau)| / k(0) over 2001 lags in [0, 10 l] (three periods
for the periodic kernel), computed from the form's own transition, so what is reported is what the
filter uses.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import scipy.stats

from gpnoise.errors import InputError
from gpnoise.kernels.state_space import (
    DEFAULT_TOL,
    RBF_ORDERS,
    Approximation,
    Block,
    StateSpaceForm,
    block_diagonal,
    periodic_weights,
    rbf_unit_form,
)

#: Most resonators a periodic form may use (a state of 2 J + 1), and most quadrature nodes of the
#: rational quadratic's mixture: beyond these the O(T) cost is no longer the point.
MAX_HARMONICS = 64
MAX_NODES = 40
#: Lags the error is measured on.
ERROR_LAGS = 2001


def check_tol(tol: object) -> float:
    """The error budget as a float in (0, 1), or InputError."""
    if tol is None:
        return DEFAULT_TOL
    try:
        value = float(tol)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"tol: expected a number in (0, 1), got {tol!r}") from None
    if not 0.0 < value < 1.0:
        raise InputError(f"tol: expected a number in (0, 1), got {value!r}")
    return value


def form_error(form: StateSpaceForm, kernel, span: float) -> float:
    """max |k_form(tau) - k(tau)| / k(0) over ERROR_LAGS lags in [0, span], from the form's transition
    A(step) applied repeatedly (k_form(i step) = h A^i P_inf h)."""
    lags = np.linspace(0.0, span, ERROR_LAGS)
    step, _ = form.transition(np.array([lags[1]]))
    state = form.stationary_cov @ form.observation
    values = np.empty(lags.size)
    for i in range(lags.size):
        values[i] = form.observation @ state
        state = step[0] @ state
    values[0] += form.white_variance
    truth = kernel(lags)
    return float(np.max(np.abs(values - truth)) / truth[0])


@cache
def rbf_unit_error(order: int) -> float:
    """The scale-free error of the RBF form of ``order`` states (over [0, 10 l])."""
    f, w, h = rbf_unit_form(order)
    unit = StateSpaceForm(f, w, np.eye(order), h, 0.0, (Block(0, order, 0.0, 0),))
    return form_error(unit, lambda tau: np.exp(-0.5 * np.asarray(tau) ** 2), 10.0)


def rbf_order(tol: float) -> int:
    """The smallest order whose RBF form is within ``tol``; InputError when none is."""
    for order in RBF_ORDERS:
        if rbf_unit_error(order) <= tol:
            return order
    best = RBF_ORDERS[-1]
    raise InputError(
        f"tol: {tol:.3g} is below what the RBF's state-space approximation reaches at a sane order "
        f"(best {rbf_unit_error(best):.2g} at order {best}); use the dense likelihood or method='exact'"
    )


def rbf_form(variance: float, lengthscale: float, order: int) -> StateSpaceForm:
    """The RBF's approximate form at ``order`` states (balanced: P_inf = variance I)."""
    f, w, h = rbf_unit_form(order)
    return StateSpaceForm(f / lengthscale, variance * w / lengthscale, variance * np.eye(order), h, 0.0,
                          (Block(0, order, 0.0, 0),))  # fmt: skip


def approximate_rbf(kernel, tol: float) -> StateSpaceForm:
    """The RBF kernel's form within ``tol``, labelled."""
    order = rbf_order(tol)
    form = rbf_form(kernel.variance, kernel.lengthscale, order)
    label = Approximation(f"RBF: [2/{order}] Pade spectral form", order, rbf_unit_error(order), tol,
                          10.0 * kernel.lengthscale)  # fmt: skip
    return _labelled(form, label)


def periodic_form(variance: float, gamma: float, period: float, harmonics: int) -> StateSpaceForm:
    """The periodic kernel variance exp(-gamma sin^2(pi tau / period)) by ``harmonics`` resonators:
    a constant c_0 and rotations (a_j, b_j) at j 2 pi / period, P_inf = variance diag(w_j), no
    diffusion (:func:`gpnoise.kernels.state_space.periodic_model` is the fitting layer's copy)."""
    weights, dweights = np.zeros(harmonics + 1), np.zeros(harmonics + 1)
    periodic_weights(0.5 * gamma, harmonics, weights, dweights)
    omega = 2.0 * math.pi / period
    forms = [StateSpaceForm(np.zeros((1, 1)), np.zeros((1, 1)), [[variance * weights[0]]], np.ones(1), 0.0,
                            (Block(0, 1, 0.0, 1),))]  # fmt: skip
    for j in range(1, harmonics + 1):
        rotation = j * omega * np.array([[0.0, -1.0], [1.0, 0.0]])
        forms.append(StateSpaceForm(rotation, np.zeros((2, 2)), variance * weights[j] * np.eye(2), np.array([1.0, 0.0]),
                                    0.0, (Block(0, 2, 0.0, 0),)))  # fmt: skip
    return block_diagonal(forms)


def _periodic_error(gamma: float, harmonics: int) -> float:
    """max over theta = 2 pi tau / period of |sum_{j<=J} w_j cos(j theta) - exp(-gamma sin^2(theta / 2))|,
    on ERROR_LAGS angles in [0, pi] (the series is even and 2 pi periodic); it is 0 at theta = 0 (the
    renormalised weights sum to 1) and at most twice the dropped weight elsewhere."""
    theta = np.linspace(0.0, math.pi, ERROR_LAGS)
    weights, dweights = np.zeros(harmonics + 1), np.zeros(harmonics + 1)
    periodic_weights(0.5 * gamma, harmonics, weights, dweights)
    approx = np.cos(np.outer(theta, np.arange(harmonics + 1))) @ weights
    truth = np.exp(-gamma * np.sin(0.5 * theta) ** 2)
    return float(np.max(np.abs(approx - truth)))


def periodic_harmonics(gamma: float, tol: float) -> tuple[int, float]:
    """The fewest resonators within ``tol`` at this gamma, with their error; InputError if > MAX_HARMONICS."""
    for harmonics in range(1, MAX_HARMONICS + 1):
        error = _periodic_error(gamma, harmonics)
        if error <= tol:
            return harmonics, error
    raise InputError(
        f"tol: {tol:.3g} needs more than {MAX_HARMONICS} resonators for a periodic kernel with lengthscale "
        f"{math.sqrt(2.0 / gamma):.3g} (gamma {gamma:.3g}); raise tol or the lengthscale"
    )


@cache
def periodic_gamma_max(harmonics: int, tol: float) -> float:
    """The largest gamma (to 1%) at which ``harmonics`` resonators stay within ``tol`` (the error
    grows with gamma: sharper peaks need more harmonics). The fitting layer bounds gamma by it."""
    low, high = 1e-3, 1e3
    while high / low > 1.01:
        mid = math.sqrt(low * high)
        low, high = (mid, high) if _periodic_error(mid, harmonics) <= tol else (low, mid)
    return low


def approximate_periodic(kernel, tol: float) -> StateSpaceForm:
    """The periodic kernel's form within ``tol``, labelled (MacKay's lengthscale l: gamma = 2 / l^2)."""
    gamma = 2.0 / kernel.lengthscale**2
    harmonics, error = periodic_harmonics(gamma, tol)
    form = periodic_form(kernel.variance, gamma, kernel.period, harmonics)
    label = Approximation(f"periodic: {harmonics} resonators", form.dim, error, tol, 3.0 * kernel.period)
    return _labelled(form, label)


def rq_mixture(alpha: float, nodes: int, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(weights, lengthscale factors) of the rational quadratic as a mixture of RBFs: the mixing density
    of g (Gamma, shape alpha, rate alpha) by the trapezoid rule in log g, over the quantiles that leave
    tol / 8 outside on each side (their mass bounds what they change of k); component i has
    lengthscale l / sqrt(g_i); weights normalised to sum 1 (k(0) exact). The trapezoid rule converges
    geometrically in the node count for this smooth, rapidly decaying integrand; Gauss-Laguerre nodes
    miss the heavy tail of k at small alpha."""
    low, high = scipy.stats.gamma.ppf([tol / 8.0, 1.0 - tol / 8.0], alpha, scale=1.0 / alpha)
    log_g = np.linspace(math.log(low), math.log(high), nodes)
    g = np.exp(log_g)
    weights = scipy.stats.gamma.pdf(g, alpha, scale=1.0 / alpha) * g
    return weights / weights.sum(), 1.0 / np.sqrt(g)


def approximate_rational_quadratic(kernel, tol: float) -> StateSpaceForm:
    """The rational quadratic's form within ``tol``: the quadrature within tol / 2 (measured with exact
    RBF components), each RBF form within tol / 2, then the whole form's error measured."""
    lags = np.linspace(0.0, 10.0 * kernel.lengthscale, ERROR_LAGS)
    truth = kernel(lags) / kernel.variance
    for nodes in range(2, MAX_NODES + 1):
        weights, factors = rq_mixture(kernel.alpha, nodes, tol)
        lengths = kernel.lengthscale * factors
        mixture = np.exp(-0.5 * (lags[:, None] / lengths[None, :]) ** 2) @ weights
        if np.max(np.abs(mixture - truth)) <= 0.5 * tol:
            break
    else:
        raise InputError(
            f"tol: {tol:.3g} needs more than {MAX_NODES} quadrature nodes for a rational quadratic with alpha "
            f"{kernel.alpha:.3g}; raise tol or use the dense likelihood"
        )
    order = rbf_order(0.5 * tol)
    form = block_diagonal(
        [rbf_form(kernel.variance * w, length, order) for w, length in zip(weights, lengths, strict=True)]
    )
    label = Approximation(f"rational quadratic: {nodes} RBF forms of order {order}", form.dim, math.nan, tol,
                          10.0 * kernel.lengthscale)  # fmt: skip
    return _labelled(form, label)


def _labelled(form: StateSpaceForm, label: Approximation) -> StateSpaceForm:
    return StateSpaceForm(form.drift, form.diffusion, form.stationary_cov, form.observation, form.white_variance,
                          form.blocks, label)  # fmt: skip


def measured(form: StateSpaceForm, kernel) -> StateSpaceForm:
    """The form with its approximation's error measured against ``kernel`` over the label's lags."""
    label = form.approximation
    if label is None:
        return form
    error = form_error(form, kernel, label.lags)
    return _labelled(form, Approximation(label.method, label.order, error, label.tol, label.lags))
