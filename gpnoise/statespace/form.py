"""The state-space form of a kernel (:class:`StateSpaceForm`), its blocks, and its one exact
discretisation (:func:`discretise`); sums (block diagonal) and products (Kronecker) of forms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy  # its submodules load on first use (SciPy imports them lazily)

from gpnoise._arrays import read_only
from gpnoise.statespace.matern import matern_params, nilpotent_for, nilpotent_parts
from gpnoise.statespace.oscillators import discretise_sho, rotate_into
from gpnoise.statespace.series import discretise_series

__all__ = ["Approximation", "Block", "StateSpaceForm", "block_diagonal", "combined_approximation",
           "discretise", "general_form", "kronecker", "matern_form"]  # fmt: skip


@dataclass(frozen=True)
class Block:
    """A diagonal block [start, stop) of a form: drift -decay I + N with N^order = 0 (the closed
    form); ``order`` -1 for an SHO (drift [[0, 1], [-w0^2, -w0 / Q]], its closed form); ``order`` 0
    for a block without known structure (the general series with doubling).

    A ``rotation`` omega != 0 makes a nilpotent block rotate: drift (-decay I + N) (x) I_2 + I (x) omega J and
    diffusion W (x) I_2 (a Matern times a cosine, the periodic kernel's resonators), discretised as the
    nilpotent factor's closed form (x) the rotation (:func:`gpnoise.statespace.oscillators.rotate_into`).

    Examples
    --------
    >>> from gpnoise.kernels import Exponential, Matern32
    >>> form = (Matern32(1.0, 1.0) + Exponential(1.0, 1.0)).state_space()
    >>> [(block.start, block.stop, block.order) for block in form.blocks]  # [start, stop), nilpotent order
    [(0, 2, 2), (2, 3, 1)]
    """

    start: int
    stop: int
    decay: float
    order: int
    rotation: float = 0.0


@dataclass(frozen=True)
class Approximation:
    """How an approximate state-space form departs from its kernel.

    Attributes
    ----------
    method : str
        What was approximated and how, e.g. "RBF: [2/10] Pade spectral form".
    order : int
        The form's state dimension.
    error : float
        The achieved ``max |k_form(tau) - k(tau)| / k(0)``, over ``lags`` (NaN until measured).
    tol : float
        The error budget the order was chosen for.
    lags : float
        The error was measured on 2001 lags spanning [0, lags] (10 lengthscales, or three periods).

    Examples
    --------
    >>> from gpnoise.kernels import RBF
    >>> approximation = RBF(1.0, 1.0).state_space().approximation
    >>> approximation.method
    'RBF: [2/9] Pade spectral form'
    >>> approximation.order, approximation.tol
    (9, 0.0001)
    """

    method: str
    order: int
    error: float
    tol: float
    lags: float


@dataclass(frozen=True)
class StateSpaceForm:
    """Continuous-time state-space form of a kernel, with a state of dimension d.

    Attributes
    ----------
    drift : ndarray, shape (d, d)
        The feedback matrix F of the SDE.
    diffusion : ndarray, shape (d, d)
        W = L q L^T, the covariance rate of the driving Wiener process.
    stationary_cov : ndarray, shape (d, d)
        P_inf, solving F P + P F^T + W = 0.
    observation : ndarray, shape (d,)
        h with v(t) = h @ s(t) + e(t).
    white_variance : float
        Variance of the white (nugget) part e(t); 0 when the kernel has none.
    blocks : tuple of Block
        The lambda-shifted nilpotent diagonal blocks that partition the state (empty: none
        known, the general series with doubling is used).
    approximation : Approximation or None
        None for an exact form; else the approximation and its measured error.

    Examples
    --------
    >>> from gpnoise.kernels import Matern32
    >>> form = Matern32(1.0, 1.0).state_space()  # dx = F x dt + L dw, v = H x: the kernel as a linear SDE
    >>> form.drift.shape, form.diffusion.shape, form.observation.shape
    ((2, 2), (2, 2), (2,))
    """

    drift: np.ndarray
    diffusion: np.ndarray
    stationary_cov: np.ndarray
    observation: np.ndarray
    white_variance: float = 0.0
    blocks: tuple[Block, ...] = ()
    approximation: Approximation | None = None

    @property
    def is_exact(self) -> bool:
        """Whether the form is the kernel's exact one (not an approximation)."""
        return self.approximation is None

    def __post_init__(self) -> None:
        for name in ("drift", "diffusion", "stationary_cov"):
            object.__setattr__(self, name, read_only(np.reshape(getattr(self, name), (self.dim, self.dim))))
        object.__setattr__(self, "observation", read_only(self.observation))
        object.__setattr__(self, "white_variance", float(self.white_variance))

    @property
    def dim(self) -> int:
        """State dimension d (0 for a purely white kernel)."""
        return int(np.size(self.observation))

    def transition(self, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact discretisation over gaps ``dt``: A = expm(F dt) and Q = Cov(s(t + dt) | s(t)).

        Parameters
        ----------
        dt : array_like, shape (k,)
            Non-negative time gaps.

        Returns
        -------
        transition : ndarray, shape (k, d, d)
        process_cov : ndarray, shape (k, d, d), symmetric positive semi-definite
        """
        gaps = np.atleast_1d(np.asarray(dt, dtype=float))
        return discretise(self.drift, self.diffusion, self.blocks, gaps, self.stationary_cov)

    def covariance(self, tau: np.ndarray) -> np.ndarray:
        """k(tau) computed from the state-space form (the colored part plus the white part)."""
        tau = np.abs(np.asarray(tau, dtype=float))
        flat = tau.ravel()
        if self.dim == 0:
            colored = np.zeros_like(flat)
        else:
            a, _ = self.transition(flat)
            colored = np.einsum("i,kij,jl,l->k", self.observation, a, self.stationary_cov, self.observation)
        return (colored + self.white_variance * (flat == 0.0)).reshape(tau.shape)


_NO_GRAD = (np.zeros(0), np.zeros((0, 1, 1, 1)), np.zeros((0, 1, 1)))  # dlam, dpowers or dgs, dp_inf


def _saturated(stationary_cov: np.ndarray | None, part: slice) -> np.ndarray:
    """A block's P_inf for the nilpotent loop's saturated gaps, or (0, 0) when unknown (the gap capped)."""
    if stationary_cov is None:
        return np.zeros((0, 0))
    return np.array(stationary_cov[part, part], dtype=float)  # a writable copy: one compiled version


def discretise(
    drift: np.ndarray,
    diffusion: np.ndarray,
    blocks: tuple[Block, ...],
    gaps: np.ndarray,
    stationary_cov: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(A, Q) per gap, shapes (k, d, d), block by block: the nilpotent closed form, or for general
    blocks (and for no blocks at all) the series with doubling (:func:`discretise_series`), balanced
    by the stationary variances when the ``stationary_cov`` P_inf (d, d) is known; with it, a decaying
    block's gaps past :data:`~gpnoise.statespace.matern.SATURATED_DECAY` give Q = P_inf exactly.

    Examples
    --------
    >>> import numpy as np
    >>> from gpnoise.kernels import Exponential
    >>> from gpnoise.statespace import discretise
    >>> form = Exponential(2.0, 5.0).state_space()
    >>> A, Q = discretise(form.drift, form.diffusion, form.blocks, np.array([1.0]))  # exactly over a gap of 1
    >>> A.round(6).tolist(), Q.round(6).tolist()  # exp(-1/5), 2 (1 - exp(-2/5))
    ([[[0.818731]]], [[[0.65936]]])
    """
    d = drift.shape[0]
    gaps = np.ascontiguousarray(gaps, dtype=float)
    if not d:
        return (np.zeros((gaps.size, 0, 0)),) * 2
    blocks = blocks or (Block(0, d, 0.0, 0),)
    variances = np.ones(d) if stationary_cov is None else np.diag(stationary_cov).astype(float)
    single = len(blocks) == 1 and blocks[0].stop - blocks[0].start == d
    transition = None if single else np.zeros((gaps.size, d, d))
    process_cov = None if single else np.zeros((gaps.size, d, d))
    for block in blocks:
        part = slice(block.start, block.stop)
        size = block.stop - block.start
        w = np.array(diffusion[part, part], dtype=float)  # a writable copy: one compiled version
        a, q = np.empty((2, gaps.size, size, size))  # one allocation (see _empty_model)
        empty = np.zeros((0, gaps.size, size, size))
        if block.order == -1:  # the SHO: w0 and Q from its drift, the variance from P_inf
            w0 = math.sqrt(-drift[block.start + 1, block.start])
            quality = w0 / -drift[block.start + 1, block.start + 1]
            discretise_sho(float(variances[block.start]), w0, quality, gaps, a, q, empty, empty, False)
        elif block.rotation:  # the nilpotent factor on the even coordinates, then the rotation
            factor = slice(block.start, block.stop, 2)
            half = size // 2
            nil = np.ascontiguousarray(drift[factor, factor] + block.decay * np.eye(half))
            w_n = np.ascontiguousarray(diffusion[factor, factor], dtype=float)
            none = np.zeros((0, half, half))
            powers, gs, _, _ = nilpotent_parts(nil, w_n, block.order, none, none)
            a_n, q_n = np.empty((2, gaps.size, half, half))
            empty_n = np.zeros((0, gaps.size, half, half))
            nilpotent_for(powers)(block.decay, powers, gs, _NO_GRAD[0], _NO_GRAD[1], empty_n, gaps, a_n, q_n, empty_n,
                                  empty_n, False, _saturated(stationary_cov, factor), _NO_GRAD[2])  # fmt: skip
            rotate_into(a_n, q_n, block.rotation, gaps, a, q, 0)
        elif block.order == 0:
            scale = np.sqrt(np.where(variances[part] > 0, variances[part], 1.0))
            local = np.array(drift[part, part], dtype=float)
            none = np.zeros((0, size, size))
            discretise_series(local, w, scale, none, none, gaps, a, q, empty, empty, False)
        else:
            nil = np.ascontiguousarray(drift[part, part] + block.decay * np.eye(size))
            powers, gs, _, _ = nilpotent_parts(nil, w, block.order, np.zeros((0, size, size)),
                                               np.zeros((0, size, size)))  # fmt: skip
            nilpotent_for(powers)(block.decay, powers, gs, _NO_GRAD[0], _NO_GRAD[1], empty, gaps, a, q, empty, empty,
                                  False, _saturated(stationary_cov, part), _NO_GRAD[2])  # fmt: skip
        if single:
            return a, q
        transition[:, part, part] = a
        process_cov[:, part, part] = q
    return transition, process_cov


def general_form(drift, diffusion, stationary_cov, observation) -> StateSpaceForm:
    """A form discretised by the general series (one block without nilpotent structure)."""
    dim = np.size(observation)
    return StateSpaceForm(drift, diffusion, stationary_cov, np.asarray(observation, dtype=float), 0.0,
                          (Block(0, dim, 0.0, 0),) if dim else ())  # fmt: skip


def _blocks_of(form: StateSpaceForm) -> tuple[Block, ...]:
    return form.blocks or ((Block(0, form.dim, 0.0, 0),) if form.dim else ())


def matern_form(order: int, variance: float, lengthscale: float) -> StateSpaceForm:
    """The Matern-(order + 1/2) form (companion drift, noise on the highest derivative)."""
    lam, n, w, p, *_ = matern_params(order, variance, lengthscale)
    d = order + 1
    observation = np.zeros(d)
    observation[0] = 1.0
    return StateSpaceForm(n - lam * np.eye(d), w, p, observation, 0.0, (Block(0, d, lam, d),))


def block_diagonal(forms: list[StateSpaceForm]) -> StateSpaceForm:
    """State-space form of a sum of kernels: independent states stacked block-diagonally."""
    blocks, offset = [], 0
    for form in forms:
        blocks.extend(Block(b.start + offset, b.stop + offset, b.decay, b.order, b.rotation) for b in _blocks_of(form))
        offset += form.dim
    return StateSpaceForm(
        drift=scipy.linalg.block_diag(*[f.drift for f in forms]),
        diffusion=scipy.linalg.block_diag(*[f.diffusion for f in forms]),
        stationary_cov=scipy.linalg.block_diag(*[f.stationary_cov for f in forms]),
        observation=np.concatenate([f.observation for f in forms]),
        white_variance=sum(f.white_variance for f in forms),
        blocks=tuple(blocks),
        approximation=combined_approximation([f.approximation for f in forms]),
    )


def combined_approximation(parts: list[Approximation | None]) -> Approximation | None:
    """The label of a sum's or product's form: its parts' methods, the error still to be measured."""
    known = [part for part in parts if part is not None]
    if not known:
        return None
    methods = "; ".join(dict.fromkeys(part.method for part in known))
    return Approximation(methods, sum(part.order for part in known), math.nan, max(part.tol for part in known),
                         max(part.lags for part in known))  # fmt: skip


def _block_form(form: StateSpaceForm, block: Block) -> StateSpaceForm:
    part = slice(block.start, block.stop)
    return StateSpaceForm(
        form.drift[part, part],
        form.diffusion[part, part],
        form.stationary_cov[part, part],
        form.observation[part],
        0.0,
        (Block(0, block.stop - block.start, block.decay, block.order, block.rotation),),
    )


def _kron_colored(left: StateSpaceForm, right: StateSpaceForm, blocks: tuple[Block, ...]) -> StateSpaceForm:
    eye1, eye2 = np.eye(left.dim), np.eye(right.dim)
    return StateSpaceForm(
        drift=np.kron(left.drift, eye2) + np.kron(eye1, right.drift),
        diffusion=np.kron(left.diffusion, right.stationary_cov) + np.kron(left.stationary_cov, right.diffusion),
        stationary_cov=np.kron(left.stationary_cov, right.stationary_cov),
        observation=np.kron(left.observation, right.observation),
        blocks=blocks,
    )


def kronecker(left: StateSpaceForm, right: StateSpaceForm) -> StateSpaceForm:
    """State-space form of a product of two kernels.

    The colored parts multiply through the Kronecker sum of the drifts (expm of it is
    A1 (x) A2) with stationary covariance P1 (x) P2; a product of blocks (-l1 I + N1) and
    (-l2 I + N2) is a block with decay l1 + l2 and nilpotency index K1 + K2 - 1, and a
    product of sums distributes into a sum of block products (general when either factor is). The
    white parts combine as
    delta(tau) f(tau) = delta(tau) f(0): white = w1 w2 + w1 k2_colored(0) + w2 k1_colored(0).
    """
    k1_zero = float(left.observation @ left.stationary_cov @ left.observation) if left.dim else 0.0
    k2_zero = float(right.observation @ right.stationary_cov @ right.observation) if right.dim else 0.0
    white = left.white_variance * right.white_variance + left.white_variance * k2_zero + right.white_variance * k1_zero
    if left.dim == 0 or right.dim == 0:
        return StateSpaceForm(np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), np.zeros(0), white)
    pairs = []
    for a in _blocks_of(left):
        for b in _blocks_of(right):
            if a.rotation and not b.rotation:  # a rotating factor goes last: its coordinate stays innermost
                first, second, a, b = right, left, b, a
            else:
                first, second = left, right
            size = (a.stop - a.start) * (b.stop - b.start)
            # general unless both nilpotent and at most one rotating
            order = 0 if min(a.order, b.order) <= 0 or (a.rotation and b.rotation) else a.order + b.order - 1
            block = (Block(0, size, a.decay + b.decay, order, b.rotation if order else 0.0),)
            pairs.append(_kron_colored(_block_form(first, a), _block_form(second, b), block))
    product = pairs[0] if len(pairs) == 1 else block_diagonal(pairs)
    return StateSpaceForm(
        product.drift, product.diffusion, product.stationary_cov, product.observation, white, product.blocks,
        combined_approximation([left.approximation, right.approximation]),
    )  # fmt: skip
