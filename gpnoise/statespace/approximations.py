"""Approximate state-space forms of kernels that have no finite exact one, with their order picked
from an error budget and their achieved error measured.

- RBF: its spectral density with e^{-w^2 l^2 / 2} replaced by a [2/N] Pade approximant, spectrally
  factorised (:func:`rbf_unit_form`; Hartikainen & Sarkka 2010, Sarkka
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
import scipy  # its submodules load on first use (SciPy imports them lazily)
from numba import njit

from gpnoise.errors import InputError
from gpnoise.statespace.form import Approximation, Block, StateSpaceForm, block_diagonal
from gpnoise.statespace.linalg import ZERO, mm, mmt, place2, place3
from gpnoise.statespace.oscillators import expm1_neg, rotate_into
from gpnoise.statespace.series import discretise_series

__all__ = ["DEFAULT_TOL", "ERROR_LAGS", "MAX_HARMONICS", "MAX_NODES", "RBF_ORDERS",
           "approximate_periodic", "approximate_rational_quadratic", "approximate_rbf", "balanced_form",
           "check_tol", "form_error", "measured", "periodic_form", "periodic_gamma_max",
           "periodic_harmonics", "periodic_model", "periodic_weights", "rbf_form", "rbf_order",
           "rbf_unit_error", "rbf_unit_form", "rq_mixture", "unit_scaled_model"]  # fmt: skip


def _pade_exp_neg(m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The [m/n] Pade approximant of e^{-x}: (numerator (m+1,), denominator (n+1,)), coefficients from x^0 up.

    Closed form (Baker & Graves-Morris, "Pade approximants", sec. 1.2): for e^z, P_j = (m+n-j)! m! /
    ((m+n)! j! (m-j)!) and Q_j = (m+n-j)! n! / ((m+n)! j! (n-j)!) (-1)^j; here z = -x.
    """
    f = math.factorial
    num = np.array([f(m + n - j) * f(m) / (f(m + n) * f(j) * f(m - j)) * (-1.0) ** j for j in range(m + 1)])
    den = np.array([f(m + n - j) * f(n) / (f(m + n) * f(j) * f(n - j)) for j in range(n + 1)])
    return num, den


def _stable_factor(coeffs_x: np.ndarray) -> np.ndarray:
    """Monic b(s) (coefficients from s^0 up) with its roots in the left half-plane and |b(i w)|^2
    proportional to p(w^2 / 2), p given by ``coeffs_x`` (x^0 up), positive for x >= 0."""
    degree = coeffs_x.size - 1
    in_s = np.zeros(2 * degree + 1)
    in_s[::2] = coeffs_x * (-0.5) ** np.arange(degree + 1)  # x = w^2 / 2 = -s^2 / 2
    roots = np.roots(in_s[::-1])
    stable = roots[roots.real < 0.0]
    if stable.size != degree:
        raise ValueError("the spectral polynomial has roots on the imaginary axis")
    return np.real(np.poly(stable))[::-1].copy()


def balanced_form(drift: np.ndarray, diffusion: np.ndarray, observation: np.ndarray):
    """(F, W, h) of the same process in coordinates where P_inf = I, scaled to k(0) = 1, and F in
    real Schur form (quasi-upper-triangular).

    With P_inf = L L^T the state L^{-1} s has identity covariance; a companion form's P_inf spans
    many decades (cond ~1e8 at order 9), the balanced one none, so the core's covariances stay well
    conditioned. An orthogonal change of basis keeps P_inf = I; the Schur basis makes F, and so every
    A(dt) = e^{F dt}, zero below its first subdiagonal (exactly: products of such matrices keep the
    zeros), which the core's prediction skips (about half its work at 9 states)."""
    p = scipy.linalg.solve_continuous_lyapunov(drift, -diffusion)
    chol = np.linalg.cholesky(0.5 * (p + p.T))
    inv = np.linalg.inv(chol)
    f, rotation = scipy.linalg.schur(inv @ drift @ chol, output="real")
    f = np.triu(f, -1)  # LAPACK's zeros below the subdiagonal, made exact
    h = observation @ chol @ rotation
    variance = float(h @ h)
    w = -(f + f.T)  # F I + I F^T + W = 0
    return np.ascontiguousarray(f), np.ascontiguousarray(w), h / math.sqrt(variance)


#: State dimensions the spectral RBF approximation is offered at.
RBF_ORDERS = range(3, 13)


def rbf_unit_form(order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The RBF k(tau) = exp(-tau^2 / 2) (unit variance, lengthscale 1) approximated by a state of
    ``order`` dimensions: S(w) = sqrt(2 pi) e^{-w^2/2} with e^{-x} (x = w^2 / 2) replaced by its
    [2/order] Pade approximant, spectrally factorised (Hartikainen & Sarkka 2010 use the Taylor
    series of e^{x}, the [0/order] approximant; the [2/order] one reaches 1e-4 at order 9 against 11),
    renormalised to k(0) = 1 and balanced (P_inf = I). Returns F, W (order, order), h (order,).
    """
    num, den = _pade_exp_neg(2, order)
    a = _stable_factor(den)
    b = _stable_factor(num)
    drift = np.zeros((order, order))
    drift[:-1, 1:] = np.eye(order - 1)
    drift[-1] = -a[:-1]
    diffusion = np.zeros((order, order))
    diffusion[-1, -1] = 1.0
    observation = np.zeros(order)
    observation[: b.size] = b  # v = b(d/dt) x with a(d/dt) x = white noise
    return balanced_form(drift, diffusion, observation)


@njit(cache=True, nogil=True, error_model="numpy")
def unit_scaled_model(f, w, variance, lengthscale, gaps, trans, proc, dtrans, dproc, with_grad):
    """A process whose form in time units of its lengthscale is fixed (F, W with P_inf = I):
    A(dt) = A_1(dt / l), Q(dt) = variance Q_1(dt / l), P_inf = variance I, by the general series.

    Derivatives (slot 0 variance, 1 lengthscale) from d A_1(u) / du = F A_1 and d Q_1 / du = A_1 W A_1^T
    at u = dt / l, du / dl = -u / l. Shapes: trans, proc (U, d, d); dtrans, dproc (2, U, d, d).
    """
    d = f.shape[0]
    unique = gaps.shape[0]
    u = gaps / lengthscale
    none = np.zeros((0, d, d))
    empty = np.zeros((0, unique, d, d))
    a = np.empty((unique, d, d))
    q = np.empty((unique, d, d))
    # np.bool_, not the literal False, so numba compiles one version of the callee (not one per constant)
    discretise_series(f, w, np.ones(d), none, none, u, a, q, empty, empty, np.bool_(False))
    place3(trans, a, ZERO, ZERO, 1.0)
    place3(proc, q, ZERO, ZERO, variance)
    if with_grad:
        place3(dproc[0], q, ZERO, ZERO, 1.0)
        for k in range(unique):
            rate = -u[k] / lengthscale
            place2(dtrans[1, k], mm(f, a[k]), ZERO, ZERO, rate)
            place2(dproc[1, k], mmt(mm(a[k], w), a[k]), ZERO, ZERO, variance * rate)


@njit(cache=True, nogil=True, error_model="numpy")
def periodic_weights(x, harmonics, weights, dweights):
    """Weights of the resonator series e^{x (cos theta - 1)} ~ sum_{j<=J} c_j cos(j theta) and d/dx.

    c_0 = I_0(x) e^{-x}, c_j = 2 I_j(x) e^{-x} (the modified Bessel functions), renormalised over
    j <= J = ``harmonics`` so they sum to 1 (the truncated kernel keeps k(0)). I_j e^{-x} come from
    Miller's backward recurrence I_{j-1} = I_{j+1} + (2 j / x) I_j normalised by I_0 + 2 sum I_j = e^x,
    which is stable for every x > 0; d(I_j e^{-x})/dx = (I_{j-1} + I_{j+1}) / 2 e^{-x} - I_j e^{-x}.
    Source: Solin & Sarkka (2014), "Explicit link between periodic covariance functions and state
    space models". Shapes: weights, dweights (J + 1,).
    """
    top = harmonics + 30 + int(12.0 * math.sqrt(x))
    ive = np.zeros(top + 2)
    ive[top] = 1.0
    for j in range(top, 0, -1):
        ive[j - 1] = ive[j + 1] + (2.0 * j / x) * ive[j]
        if ive[j - 1] > 1e200:  # rescale; the normalisation below removes the factor
            for i in range(j - 1, top + 2):
                ive[i] *= 1e-200
    total = ive[0]
    for j in range(1, top + 1):
        total += 2.0 * ive[j]
    for j in range(top + 2):
        ive[j] /= total
    c_sum = 0.0
    dc_sum = 0.0
    c = np.zeros(harmonics + 1)
    dc = np.zeros(harmonics + 1)
    for j in range(harmonics + 1):
        below = ive[1] if j == 0 else ive[j - 1]
        factor = 1.0 if j == 0 else 2.0
        c[j] = factor * ive[j]
        dc[j] = factor * (0.5 * (below + ive[j + 1]) - ive[j])
        c_sum += c[j]
        dc_sum += dc[j]
    for j in range(harmonics + 1):
        weights[j] = c[j] / c_sum
        dweights[j] = dc[j] / c_sum - c[j] * dc_sum / (c_sum * c_sum)


@njit(cache=True, nogil=True, error_model="numpy")
def periodic_model(harmonics, variance, gamma, period, lengthscale, gaps, trans, proc, h, p0, dtrans, dproc, dp0,
                   with_grad):  # fmt: skip
    """The periodic kernel variance exp(-gamma sin^2(pi tau / period)) by J = ``harmonics`` resonators,
    times exp(-tau / lengthscale) when ``lengthscale`` is finite (the quasi-periodic kernel).

    State: c_0 (one coordinate), then (a_j, b_j) per harmonic j, rotating at j omega (omega = 2 pi /
    period) and, with a decay, each coordinate an Ornstein-Uhlenbeck process of that lengthscale:
    A_j = e^{-dt/l} R(j omega dt), Q_j = variance w_j (1 - e^{-2 dt/l}) I (zero without decay),
    P_inf = variance diag(w_j), h picks the first coordinate of each (w_j: :func:`periodic_weights` at
    x = gamma / 2). MacKay's lengthscale l_p is gamma = 2 / l_p^2. Derivative slots: variance, gamma,
    period, lengthscale. Shapes: trans, proc (U, d, d), d = 2 J + 1; dtrans, dproc (4, U, d, d).
    """
    weights = np.zeros(harmonics + 1)
    dweights = np.zeros(harmonics + 1)
    periodic_weights(0.5 * gamma, harmonics, weights, dweights)
    omega = 2.0 * math.pi / period
    decays = lengthscale < np.inf
    for j in range(harmonics + 1):
        first = 0 if j == 0 else 2 * j - 1
        size = 1 if j == 0 else 2
        h[first] = 1.0
        for c in range(size):
            p0[first + c, first + c] = variance * weights[j]
            dp0[0, first + c, first + c] = weights[j]
            dp0[1, first + c, first + c] = 0.5 * variance * dweights[j]
    envelope = np.ones((gaps.shape[0], 1, 1))  # each coordinate's factor: an OU process, or constant
    spread = np.zeros((gaps.shape[0], 1, 1))
    for k in range(gaps.shape[0]):
        if decays:
            envelope[k, 0, 0] = math.exp(-gaps[k] / lengthscale)
            spread[k, 0, 0] = expm1_neg(2.0 * gaps[k] / lengthscale)  # 1 - e^{-2 dt / l}
        trans[k, 0, 0] = envelope[k, 0, 0]
        proc[k, 0, 0] = variance * weights[0] * spread[k, 0, 0]
    for j in range(1, harmonics + 1):  # each resonator a rotating block, as the filter's forms discretise it
        rotate_into(envelope, variance * weights[j] * spread, j * omega, gaps, trans, proc, np.int64(2 * j - 1))
    if not with_grad:
        return
    for k in range(gaps.shape[0]):
        dt = gaps[k]
        dspread = -2.0 * dt / lengthscale**2 * math.exp(-2.0 * dt / lengthscale) if decays else 0.0
        for j in range(harmonics + 1):
            first = 0 if j == 0 else 2 * j - 1
            size = 1 if j == 0 else 2
            rate = -j * omega * dt / period  # d (j omega dt) / d period
            for c in range(size):
                dproc[0, k, first + c, first + c] = weights[j] * spread[k, 0, 0]
                dproc[1, k, first + c, first + c] = 0.5 * variance * dweights[j] * spread[k, 0, 0]
                if decays:
                    dproc[3, k, first + c, first + c] = variance * weights[j] * dspread
            if size == 2:
                cos, sin = math.cos(j * omega * dt), math.sin(j * omega * dt)
                scaled = envelope[k, 0, 0]
                dtrans[2, k, first, first], dtrans[2, k, first, first + 1] = -scaled * sin * rate, -scaled * cos * rate
                dtrans[2, k, first + 1, first] = scaled * cos * rate
                dtrans[2, k, first + 1, first + 1] = -scaled * sin * rate
            if decays:
                for r in range(size):
                    for c in range(size):
                        dtrans[3, k, first + r, first + c] = trans[k, first + r, first + c] * dt / lengthscale**2


#: Default error budget of an approximate form: max |k_approx(tau) - k(tau)| / k(0).
DEFAULT_TOL = 1e-4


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
    diffusion; each resonator a rotating block, discretised as :func:`periodic_model` discretises it."""
    weights, dweights = np.zeros(harmonics + 1), np.zeros(harmonics + 1)
    periodic_weights(0.5 * gamma, harmonics, weights, dweights)
    omega = 2.0 * math.pi / period
    forms = [StateSpaceForm(np.zeros((1, 1)), np.zeros((1, 1)), [[variance * weights[0]]], np.ones(1), 0.0,
                            (Block(0, 1, 0.0, 1),))]  # fmt: skip
    for j in range(1, harmonics + 1):
        rotation = j * omega * np.array([[0.0, -1.0], [1.0, 0.0]])
        forms.append(StateSpaceForm(rotation, np.zeros((2, 2)), variance * weights[j] * np.eye(2), np.array([1.0, 0.0]),
                                    0.0, (Block(0, 2, 0.0, 1, float(rotation[1, 0])),)))  # fmt: skip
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
