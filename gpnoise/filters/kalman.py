"""The one Kalman core: every exact filter, likelihood, gradient and posterior draw runs here.

A batch of S linear-Gaussian models over one time grid (a single model is S = 1):

    y_k = A[gap[k]] y_{k-1} + u_k,  u_k ~ N(0, Q[gap[k]]),    z_k = H y_k + e_k,  e_k ~ N(0, R),

with any subset of the m measurement axes missing (NaN) at any step. Member s uses model
``model_of[s]`` and measurements ``z[z_of[s]]``: posterior draws share z and differ in the
model, the axes of a noise series share the model and differ in z.

Per step: predict (A P A^T + Q), then a Joseph-form update on the observed axes,
P = (I - K H_o) P (I - K H_o)^T + K R_oo K^T, which keeps P symmetric positive semi-definite
also for a singular R (noise with no white part), and the one-step log predictive density
log p(z_k | z_<k). Optionally, forward sensitivities: given dA, dQ, dR and the derivative of
the prior covariance for P parameters, the derivative of every filter quantity is carried
along, giving the exact gradient of log p(z) (Gupta & Mehra 1974, "Computational aspects of
maximum likelihood estimation and reduction in sensitivity function calculations"). For one series
with several parameters the likelihood takes the reverse mode instead (:func:`adjoint`): the forward
run stores its moments, one backward sweep gives the adjoints of every A, Q, R and the prior, and
their contraction with the same derivatives gives the gradient at a cost that does not grow with P.

On a run of equal gaps with one missing pattern the covariances do not depend on the data and
converge (the Riccati recursion); in floating point they end in a cycle of a few steps that repeats
bit for bit. The core recognises the cycle and from then on runs only the means (and their
sensitivities) with the cycle's stored gains, until the gap or the pattern changes: the steady-state
Kalman filter, with no tolerance, so the result is the full recursion's to the last bit (tested).

Compiled with numba, explicit loops, no allocation inside the time loop; the recursion
(:func:`compiled_recursion`) is the one compiled function, and everything above it is Python, so numba
compiles it for every caller at once: from the one source, a general version and versions for
scalar measurements (one series or several, 1-4 states), whose small loops the compiler unrolls
(see :func:`recursion_for`). The NumPy steps in
:mod:`gpnoise.filters.steps` are its reference; the dense exact filter is the oracle.


The forward recursion is in :mod:`gpnoise.filters.recursion`, the reverse mode in
:mod:`gpnoise.filters.reverse`; this module holds the drivers (batches, threads, the public entry points).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numba
import numpy as np

from gpnoise.filters.recursion import recursion_for
from gpnoise.filters.result import FilterResult
from gpnoise.filters.reverse import adjoint, reverse_mode, row_profile

__all__ = ["Model", "Moments", "in_threads", "kalman", "kalman_loglik", "run_batch"]


def _outputs(size, rhs, num_steps, m, keep, num):
    stored = num_steps if keep > 0 else 0
    return (
        np.zeros((size, rhs, num_steps)),
        np.zeros((size, num)),
        np.zeros(size, dtype=np.int64),
        np.zeros((size, stored, keep)),
        np.zeros((size, stored, keep, keep)),
        np.zeros((size, stored, keep)),
        np.zeros((size, stored, keep, keep)),
        np.zeros((size, stored, m)),
        np.zeros((size, stored, m, m)),
        np.zeros((size, stored, m)),
    )


def _run(s: int, out: tuple, batch: tuple, with_grad: bool, keep: int, recursion) -> None:
    """Member s of the batch through the compiled ``recursion``, its results into row s of ``out``."""
    mean, cov, trans, proc, gap, h, r, z, model_of, z_of, dmean, dcov, dtrans, dproc, dr, varies, lo, hi = batch
    mo, zo = model_of[s], z_of[s]
    out[2][s] = recursion(
        mean[s], cov[s], trans[mo], proc[mo], gap, h[mo], r[mo], z[zo : zo + mean.shape[1]],
        dmean[s], dcov[s], dtrans[mo], dproc[mo], dr[mo], varies, lo, hi, with_grad, keep,
        out[0][s], out[1][s], np.zeros(mean.shape[1]), out[3][s], out[4][s], out[5][s], out[6][s], out[7][s],
        out[8][s], out[9][s],
    )  # fmt: skip


def run_batch(batch: tuple, with_grad: bool, keep: int, parallel: bool = False, sqrt: bool = False) -> tuple:
    """The batch through the one compiled recursion (:mod:`~gpnoise.filters.recursion`), member by member.

    batch = (mean (S, R, N), cov (S, N, N), transition, process_cov (M, U, N, N), gap (T,),
    measurement (M, m, N), measurement_cov (M, m, m), z (Z, T, m), model_of, z_of (S,),
    dmean (S, R, P, N), dcov (S, P, N, N), d_transition, d_process_cov (M, P, U, N, N),
    d_measurement_cov (M, P, m, m), transition_varies (P,), lo, hi (N,) the transitions' row
    profile over all M models (:func:`row_profile`)); member s filters the R series
    z[z_of[s] : z_of[s] + R] (one missing pattern) with shared covariances (see :mod:`~gpnoise.filters.recursion`).
    mean, cov, dmean, dcov are overwritten. Returns log_pred (S, R, T), grad (S, P), failed and
    the stored moments of each member's first series (see :class:`Moments`).

    Python over compiled calls (about 20 microseconds each): one compiled copy of the recursion
    serves every caller (a compiled batch loop would make numba link and generate its machine code
    again, about 7 s a caller); ``parallel`` runs members in threads, the recursion without the GIL.
    ``sqrt``: the square-root form (no gradient).
    """
    size = batch[8].shape[0]
    out = _outputs(size, batch[0].shape[1], batch[7].shape[1], batch[7].shape[2], keep, batch[10].shape[2])
    with_grad = bool(with_grad)
    threads = min(numba.config.NUMBA_NUM_THREADS, size) if parallel else 1  # the recursion releases the GIL
    if sqrt and with_grad:
        raise ValueError("kalman: the square-root form carries no sensitivities")  # an internal invariant
    recursion = recursion_for(batch[0].shape[1], batch[7].shape[2], batch[1].shape[1], with_grad, sqrt)
    in_threads(lambda s: _run(s, out, batch, with_grad, keep, recursion), size, threads)
    return out


def in_threads(task, count: int, threads: int) -> None:
    """task(s) for s < count, on ``threads`` threads when more than one (for compiled work that releases the GIL).

    Each thread takes one contiguous run of s: a future per member cost more than a small member's filter."""
    if threads > 1:
        bounds = np.linspace(0, count, threads + 1).astype(np.int64)

        def run(lo: int, hi: int) -> None:
            for s in range(lo, hi):
                task(s)

        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(run, bounds[:-1], bounds[1:]))
    else:
        for s in range(count):
            task(s)


def kalman_loglik(mean, cov, trans, proc, gap, h, r, z, dmean, dcov, dtrans, dproc, dr, varies, with_grad):
    """The core for a likelihood: one member (R series through one model, as the recursion), no
    moments stored. mean (R, N), cov (N, N), dmean (R, P, N), dcov (P, N, N) are overwritten.

    Returns (failed, log_pred (R, T), grad (P,), quads (R,)); failed is 0 or k + 1 where step k's
    innovation covariance was not positive definite; quads as the recursion. The gradient of one
    series (R = 1) with enough parameters for its state size comes from the reverse mode
    (:func:`adjoint`, when :func:`reverse_mode` says so); otherwise from forward sensitivities,
    which share the covariance side over R series. Python over the
    compiled recursion: a compiled wrapper was 7% faster per step here and cost one more compile of
    the recursion.
    """
    rhs, steps, m = z.shape
    size, num = cov.shape[0], dmean.shape[1]
    logp = np.zeros((rhs, steps))
    grad = np.zeros(num)
    quads = np.zeros(rhs)
    lo, hi = row_profile(trans, dtrans if with_grad else None, varies)
    recursion = recursion_for(rhs, m, size)
    if with_grad and reverse_mode(rhs, num, gap, size):
        mean0, cov0 = mean[0].copy(), cov.copy()
        f_mean, p_mean = np.zeros((steps, size)), np.zeros((steps, size))
        f_cov, p_cov = np.zeros((steps, size, size)), np.zeros((steps, size, size))
        innov, zhat, icov = np.zeros((steps, m)), np.zeros((steps, m)), np.zeros((steps, m, m))
        no_dmean, no_dcov, no_sens = np.zeros((rhs, 0, size)), np.zeros((0, size, size)), np.zeros((0, *trans.shape))
        failed = recursion(mean, cov, trans, proc, gap, h, r, z, no_dmean, no_dcov, no_sens, no_sens,
                           np.zeros((0, m, m)), np.zeros(0, np.bool_), lo, hi, False, size, logp, np.zeros(0), quads,
                           f_mean, f_cov, p_mean, p_cov, innov, icov, zhat)  # fmt: skip
        if failed == 0:
            adjoint(mean0, cov0, trans, gap, h, z, dmean[0], dcov, dtrans, dproc, dr, varies, lo, hi, f_mean,
                     f_cov, p_cov, innov, icov, grad)  # fmt: skip
        return failed, logp, grad, quads
    none2, none3 = np.zeros((0, 0)), np.zeros((0, 0, 0))
    none_m2, none_m3 = np.zeros((0, m)), np.zeros((0, m, m))
    failed = recursion(mean, cov, trans, proc, gap, h, r, z, dmean, dcov, dtrans, dproc, dr, varies, lo, hi,
                       bool(with_grad), 0, logp, grad, quads, none2, none3, none2, none3, none_m2, none_m3,
                       none_m2)  # fmt: skip
    return failed, logp, grad, quads


class Model(NamedTuple):
    """M linear-Gaussian models of state size N over one grid, for :func:`kalman`.

    transition, process_cov : (M, U, N, N) per step class;  gap : (T,) class of the transition
    into step k (-1 at k = 0);  measurement : (M, m, N);  measurement_cov : (M, m, m);
    prior_mean : (M, N);  prior_cov : (M, N, N).  Optional sensitivities for P parameters:
    d_transition, d_process_cov (M, P, U, N, N), d_measurement_cov (M, P, m, m),
    d_prior_cov (M, P, N, N), transition_varies (P,) bool.
    """

    transition: np.ndarray
    process_cov: np.ndarray
    gap: np.ndarray
    measurement: np.ndarray
    measurement_cov: np.ndarray
    prior_mean: np.ndarray
    prior_cov: np.ndarray
    d_transition: np.ndarray | None = None
    d_process_cov: np.ndarray | None = None
    d_measurement_cov: np.ndarray | None = None
    d_prior_cov: np.ndarray | None = None
    transition_varies: np.ndarray | None = None


class Moments(NamedTuple):
    """The core's output for S members: ``result`` a batched FilterResult of the first ``keep``
    state coordinates (arrays (S, T, ...); empty when keep = 0 but for log_pred (S, T)),
    predicted_z (S, T, m), grad (S, P) d log p(z) / d params, failed (S,) 0 or k + 1 where
    step k lost positive definiteness; final_mean (S, N), final_cov (S, N, N) the whole state
    filtered at the last step (the prior of a continuation); form "covariance" or "sqrt", the representation
    that ran."""

    result: FilterResult
    predicted_z: np.ndarray
    grad: np.ndarray
    failed: np.ndarray
    final_mean: np.ndarray
    final_cov: np.ndarray
    form: str = "covariance"


def _c(array: np.ndarray, ndim: int) -> np.ndarray:
    """A C-contiguous float array of ``ndim`` dimensions: the one layout the core is compiled for."""
    out = np.ascontiguousarray(array, dtype=float)
    if out.ndim != ndim:
        raise ValueError(f"kalman: expected a {ndim}-d array, got shape {out.shape}")  # an internal invariant
    return out


def kalman(
    model: Model,
    z: np.ndarray,
    model_of: np.ndarray | None = None,
    z_of: np.ndarray | None = None,
    keep: int = 0,
    with_grad: bool = False,
    parallel: bool = False,
    sqrt: bool = False,
) -> Moments:
    """Run the core over a batch; z is (Z, T, m) with NaN for missing entries.

    ``model_of`` / ``z_of`` (S,) pick each member's model and series (default: member s uses
    model s and series 0, or series s when there is one model). ``keep`` leading state
    coordinates are stored per step (0: likelihood only; -1: the whole state). ``with_grad`` needs the model's
    sensitivities; ``sqrt`` runs the square-root form (:func:`~gpnoise.filters.recursion.compiled_recursion`),
    without them.
    """
    num_models = model.transition.shape[0]
    if model_of is None:
        size = max(num_models, z.shape[0])
        model_of = np.arange(size) if num_models == size else np.zeros(size, dtype=np.int64)
        z_of = np.zeros(size, dtype=np.int64) if z.shape[0] == 1 else np.arange(size)
    size, n = model_of.size, model.prior_mean.shape[1]
    m = model.measurement.shape[1]
    keep = n if keep < 0 else keep
    if with_grad:
        sens = [_c(model.d_transition, 5), _c(model.d_process_cov, 5), _c(model.d_measurement_cov, 4)]
        varies, dcov = np.asarray(model.transition_varies, dtype=np.bool_), _c(model.d_prior_cov[model_of], 4).copy()
    else:
        sens = [np.zeros((num_models, 0, *model.transition.shape[1:]))] * 2 + [np.zeros((num_models, 0, m, m))]
        varies, dcov = np.zeros(0, np.bool_), np.zeros((size, 0, n, n))
    arrays = (model.prior_mean[model_of][:, None], model.prior_cov[model_of], model.transition, model.process_cov)
    batch = (
        *(_c(a, a.ndim).copy() for a in arrays[:2]),
        *(_c(a, 4) for a in arrays[2:]),
        np.ascontiguousarray(model.gap, dtype=np.int64),
        _c(model.measurement, 3),
        _c(model.measurement_cov, 3),
        _c(z, 3),
        np.ascontiguousarray(model_of, dtype=np.int64),
        np.ascontiguousarray(z_of, dtype=np.int64),
        np.zeros((size, 1, dcov.shape[1], n)),
        dcov,
        *sens,
        varies,
        *row_profile(model.transition, sens[0] if with_grad else None, varies if with_grad else None),
    )
    out = run_batch(batch, with_grad, keep, parallel, sqrt)
    log_pred, grad, failed, *stored, predicted_z = out
    return Moments(FilterResult("kalman core", *stored, log_pred[:, 0]), predicted_z, grad, failed, batch[0][:, 0],
                   batch[1], "sqrt" if sqrt else "covariance")  # fmt: skip
