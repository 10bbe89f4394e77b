"""The fitting families' compiled builders: one per family, each returning the same record of arrays, so the
likelihood that consumes them compiles once for every family.
"""

from __future__ import annotations

from functools import cache
from typing import NamedTuple

import numpy as np
from numba import njit

from gpnoise.statespace.approximations import periodic_model, rbf_unit_form, unit_scaled_model
from gpnoise.statespace.linalg import TWO, ZERO, place2, place3
from gpnoise.statespace.matern import NILPOTENT, matern_params, nilpotent_parts
from gpnoise.statespace.oscillators import discretise_sho, matern_cosine, sho_params

__all__ = [
    "EXP_COSINE_CODE",
    "MATERN32_COSINE_CODE",
    "PERIODIC_CODE",
    "PERIODIC_HARMONICS",
    "QUASIPERIODIC_CODE",
    "RBF_CODE",
    "RBF_FIT_ORDER",
    "SHO_CODE",
    "ZEROED",
    "NoiseArrays",
    "code_shape",
    "family_model",
    "gap_arrays",
    "rbf_fit_form",
]  # fmt: skip


class NoiseArrays(NamedTuple):
    """The noise model a compiled builder returns, for M = 1 model of N states and m measurement axes with P
    parameters: the record between the builders and the Kalman core (:func:`gpnoise.filters.model.noise_model`).

    transition, process_cov : (1, U, N, N) per step class;  measurement : (1, m, N);  measurement_cov :
    (1, m, m);  prior_cov : (1, N, N) (the stationary covariance);  d_transition, d_process_cov :
    (1, P, U, N, N);  d_measurement_cov : (1, P, m, m);  d_prior_cov : (1, P, N, N);  transition_varies :
    (P,) bool, whether parameter p moves the transitions. The sensitivities are zero-sized without a gradient.
    """

    transition: np.ndarray
    process_cov: np.ndarray
    measurement: np.ndarray
    measurement_cov: np.ndarray
    prior_cov: np.ndarray
    d_transition: np.ndarray
    d_process_cov: np.ndarray
    d_measurement_cov: np.ndarray
    d_prior_cov: np.ndarray
    transition_varies: np.ndarray


#: _empty_model's ``written`` flag, as numpy scalars: a Python bool literal would compile a version per value.
_WRITTEN, ZEROED = np.bool_(True), np.bool_(False)

#: Typed state counts and orders (a literal from compiled code would compile a version of the callee per value).
ONE, THREE = np.int64(1), np.int64(3)

#: The closed form's versions unrolled for a Matern block of 1, 2 and 3 states.
_nilpotent_1, _nilpotent_2, _nilpotent_3 = NILPOTENT[1:]


#: Compiled codes of the fitting families' noise models: -1 white, 0..2 Matern-1/2..5/2, then these.
SHO_CODE = 3


EXP_COSINE_CODE = 4


MATERN32_COSINE_CODE = 5


#: Approximate forms (labelled so wherever they appear): the RBF at RBF_FIT_ORDER states, the periodic
#: kernel and the periodic times an exponential (quasi-periodic) at PERIODIC_HARMONICS resonators.
RBF_CODE = 6


PERIODIC_CODE = 7


QUASIPERIODIC_CODE = 8


#: The fitting families' orders, chosen for DEFAULT_TOL: the RBF's over every lengthscale (the error is
#: scale free); the periodic's for gamma up to PERIODIC_GAMMA_MAX (the error grows with gamma).
RBF_FIT_ORDER = 9


PERIODIC_HARMONICS = 7


@cache
def rbf_fit_form() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The RBF family's form, F, W (RBF_FIT_ORDER, RBF_FIT_ORDER) and h (RBF_FIT_ORDER,), made on first use: it
    needs scipy.linalg, which a filter with any other kernel need not import (0.4 s)."""
    return rbf_unit_form(RBF_FIT_ORDER)


def code_shape(code: int) -> tuple[int, int]:
    """(state dimension, base parameters) of a family code."""
    if code < 0:
        return 0, 1
    if code <= 2:
        return code + 1, 2
    if code == SHO_CODE:
        return 2, 3
    if code <= MATERN32_COSINE_CODE:
        return 2 * (code - 3), 3
    if code == RBF_CODE:
        return RBF_FIT_ORDER, 2
    return 2 * PERIODIC_HARMONICS + 1, 3 if code == PERIODIC_CODE else 4


@njit(cache=True, nogil=True, error_model="numpy")
def gap_arrays(num, d, unique, with_grad, written):
    """The four per-gap arrays of a model, (1, U, d, d) transitions and process covariances and their
    (1, P, U, d, d) sensitivities (U = 0 without ``with_grad``), as views of one zeroed block (the
    transitions and process covariances left uninitialised when ``written``): see :func:`_empty_model`."""
    step = unique * d * d
    sens = num * (unique if with_grad else 0) * d * d
    block = np.empty(2 * step + 2 * sens)
    for i in range(0 if not written else 2 * step, block.size):  # element loops: see place2
        block[i] = 0.0
    trans = block[:step].reshape((1, unique, d, d))
    proc = block[step : 2 * step].reshape((1, unique, d, d))
    dtrans = block[2 * step : 2 * step + sens].reshape((1, num, unique if with_grad else 0, d, d))
    dproc = block[2 * step + sens :].reshape((1, num, unique if with_grad else 0, d, d))
    return trans, proc, dtrans, dproc


@njit(cache=True, nogil=True, error_model="numpy")
def _empty_model(num, d, unique, with_grad, written):
    """Zeroed model arrays for a family of ``num`` parameters and state dimension d (shapes as
    :func:`family_model`); with ``written`` the transitions and process covariances are left
    uninitialised, for a builder that writes each of their entries (zeroing 10^5 gaps costs a twentieth
    of a likelihood). Their derivatives stay zeroed: a parameter that does not enter them reads zeros.

    The four per-gap arrays are views of one block: one allocation, not four. At 10^5 gaps a gradient's
    arrays are about 25 MB; in four pieces the C library returned them to the system after each evaluation,
    and the next one paid about 6,000 page faults, a third of its time here (glibc keeps freed memory for
    reuse only up to about twice the largest block it has released)."""
    trans, proc, dtrans, dproc = gap_arrays(num, d, unique, with_grad, written)
    h = np.zeros((1, 1, d))
    if d:
        h[0, 0, 0] = 1.0
    r = np.zeros((1, 1, 1))
    dr = np.zeros((1, num, 1, 1))
    p0 = np.zeros((1, d, d))
    dp0 = np.zeros((1, num, d, d))
    varies = np.zeros(num, dtype=np.bool_)
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _white_model(params, gaps, with_grad):
    model = _empty_model(params.shape[0], ZERO, gaps.shape[0], with_grad, ZEROED)
    model[3][0, 0, 0] = params[0]
    model[7][0, 0, 0, 0] = 1.0
    return model


@njit(cache=True, nogil=True, error_model="numpy")
def _matern_start(kind, size, params, gaps, with_grad):
    """A Matern-(kind + 1/2) block of ``size`` states: its model arrays with the stationary covariance written,
    and the closed form's parts for its discretisation (:func:`gpnoise.statespace.matern.nilpotent_parts`)."""
    model = _empty_model(params.shape[0], size, gaps.shape[0], with_grad, _WRITTEN)
    lam, n, w, p, dlam, dn, dw, dp = matern_params(kind, params[0], params[1])
    powers, gs, dpowers, dgs = nilpotent_parts(n, w, size, dn, dw)
    place2(model[4][0], p, ZERO, ZERO, 1.0)
    place3(model[8][0], dp, ZERO, ZERO, 1.0)
    model[9][1] = True
    return model, (lam, powers, gs, dlam, dpowers, dgs, p, dp)


# One builder per order, each calling its own unrolled closed form (a caller compiles only the order it fits).
# Module functions, not closures over the closed form: numba keys a closure's disk cache by pickling its cells,
# and a compiled function pickles with an id new in every process, so such a builder compiled again in each
# new interpreter (1.4 s each time here).
@njit(cache=True, nogil=True, error_model="numpy")
def _matern12_model(params, gaps, with_grad):
    model, (lam, powers, gs, dlam, dpowers, dgs, p, dp) = _matern_start(ZERO, ONE, params, gaps, with_grad)
    _nilpotent_1(lam, powers, gs, dlam, dpowers, dgs, gaps, model[0][0], model[1][0], model[5][0], model[6][0],
                 with_grad, p, dp)  # fmt: skip
    return model


@njit(cache=True, nogil=True, error_model="numpy")
def _matern32_model(params, gaps, with_grad):
    model, (lam, powers, gs, dlam, dpowers, dgs, p, dp) = _matern_start(ONE, TWO, params, gaps, with_grad)
    _nilpotent_2(lam, powers, gs, dlam, dpowers, dgs, gaps, model[0][0], model[1][0], model[5][0], model[6][0],
                 with_grad, p, dp)  # fmt: skip
    return model


@njit(cache=True, nogil=True, error_model="numpy")
def _matern52_model(params, gaps, with_grad):
    model, (lam, powers, gs, dlam, dpowers, dgs, p, dp) = _matern_start(TWO, THREE, params, gaps, with_grad)
    _nilpotent_3(lam, powers, gs, dlam, dpowers, dgs, gaps, model[0][0], model[1][0], model[5][0], model[6][0],
                 with_grad, p, dp)  # fmt: skip
    return model


_MATERN_MODELS = (_matern12_model, _matern32_model, _matern52_model)


@njit(cache=True, nogil=True, error_model="numpy")
def _sho_model(params, gaps, with_grad):
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], TWO, gaps.shape[0],
                                                                         with_grad, ZEROED)  # fmt: skip
    _, _, p, _, _, dp = sho_params(params[0], params[1], params[2])
    discretise_sho(params[0], params[1], params[2], gaps, trans[0], proc[0], dtrans[0], dproc[0], with_grad)
    place2(p0[0], p, ZERO, ZERO, 1.0)
    place3(dp0[0], dp, ZERO, ZERO, 1.0)
    varies[1] = varies[2] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _matern_cosine_model(order, params, gaps, with_grad):
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], 2 * (order + 1),
                                                                         gaps.shape[0], with_grad, ZEROED)  # fmt: skip
    matern_cosine(order, params[0], params[1], params[2], gaps, trans[0], proc[0], p0[0], dtrans[0], dproc[0],
                   dp0[0], with_grad)  # fmt: skip
    varies[1] = varies[2] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _rbf_model(drift, diffusion, observation, params, gaps, with_grad):
    d = observation.shape[0]
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], d, gaps.shape[0], with_grad,
                                                                         ZEROED)  # fmt: skip
    unit_scaled_model(drift, diffusion, params[0], params[1], gaps, trans[0], proc[0], dtrans[0], dproc[0], with_grad)
    for i in range(d):
        p0[0, i, i] = params[0]
        dp0[0, 0, i, i] = 1.0
        h[0, 0, i] = observation[i]
    varies[1] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


@njit(cache=True, nogil=True, error_model="numpy")
def _periodic_family_model(harmonics, quasi, params, gaps, with_grad):
    trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies = _empty_model(params.shape[0], 2 * harmonics + 1,
                                                                         gaps.shape[0], with_grad, ZEROED)  # fmt: skip
    decay = params[3] if quasi else np.inf
    periodic_model(harmonics, params[0], params[1], params[2], decay, gaps, trans[0], proc[0], h[0, 0], p0[0],
                   dtrans[0], dproc[0], dp0[0], with_grad)  # fmt: skip
    varies[2] = True
    if quasi:
        varies[3] = True
    return trans, proc, h, r, p0, dtrans, dproc, dr, dp0, varies


def family_model(code: int, nugget: bool, params: np.ndarray, gaps: np.ndarray, with_grad: bool) -> NoiseArrays:
    """The noise model of a fitting family with its sensitivities in ``params``.

    ``code``: -1 white (params (variance,)); 0..2 Matern-(code + 1/2) (variance, lengthscale); 3 the
    SHO (variance, w0, Q); 4, 5 Matern-1/2, -3/2 times cosine (variance, lengthscale, period); the approximate
    forms 6 RBF (variance, lengthscale), 7 periodic (variance, gamma, period), 8 quasi-periodic (variance,
    gamma, period, lengthscale); each followed by white_variance when ``nugget``.

    Returns the :class:`NoiseArrays` of the family's d states and one measurement axis (m = 1).
    """
    params = np.ascontiguousarray(params, dtype=float)
    with_grad = bool(with_grad)
    if code < 0:
        model = _white_model(params, gaps, with_grad)
    elif code <= 2:
        model = _MATERN_MODELS[code](params, gaps, with_grad)
    elif code == SHO_CODE:
        model = _sho_model(params, gaps, with_grad)
    elif code <= MATERN32_COSINE_CODE:
        model = _matern_cosine_model(code - 4, params, gaps, with_grad)
    elif code == RBF_CODE:
        model = _rbf_model(*rbf_fit_form(), params, gaps, with_grad)
    else:
        model = _periodic_family_model(PERIODIC_HARMONICS, code == QUASIPERIODIC_CODE, params, gaps, with_grad)
    model = NoiseArrays(*model)
    if nugget:  # the white part: R = white_variance, its parameter the last
        model.measurement_cov[0, 0, 0] = params[-1]
        model.d_measurement_cov[0, -1, 0, 0] = 1.0
    return model
