"""The steady-state ring of the one Kalman core (:mod:`gpnoise.filters.recursion`), compiled: once the covariances
cycle, the core keeps the last RING steps' covariance-side results and copies them back instead of recomputing
them. The ring arrays are indexed, not sliced: a view made per step costs reference counting. The copies made on
every steady step are inlined into the recursion (``inline="always"``): a call passing heap arrays costs numba
an atomic reference increment and decrement per array, and for ring_gains' 18 arrays that was 0.2 us a step,
ten times the mean-only step it serves. Inlining the rarer copies too made the whole recursion slower.
"""

from __future__ import annotations

from numba import njit

__all__ = [
    "RING",
    "RING_BUDGET",
    "copy_back",
    "copy_state",
    "load_moments",
    "ring_gains",
    "same_moments",
    "save_moments",
    "store_moments",
]

#: Steps of covariance-side results the core keeps for its steady state (see
#: :func:`gpnoise.filters.recursion.compiled_recursion`): the longest floating-point cycle it can recognise is
#: RING - 1 steps (the covariance form's cycle on 18 states, three Matern-3/2 axes, is 32-63 steps long; 32
#: slots missed it). Large states keep fewer, so that the stored covariances and sensitivities stay within
#: RING_BUDGET numbers.
RING, RING_BUDGET = 64, 1 << 18


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def store_moments(mean, cov, ring, slot, from_ring, keep, out_mean, out_cov, k):
    """out_mean[k] <- the first series' mean[0, :keep], out_cov[k] <- the leading block of cov, or of
    ring slot ``slot`` when ``from_ring``. Indexed, not sliced: views made per step cost reference counting."""
    for i in range(keep):
        out_mean[k, i] = mean[0, i]
        for j in range(keep):
            out_cov[k, i, j] = ring[slot, i, j] if from_ring else cov[i, j]


@njit(cache=True, nogil=True, error_model="numpy")
def copy_back(source, target):
    """target (N, N) <- source: the square-root form's covariance back into the caller's array."""
    for i in range(source.shape[0]):
        for j in range(source.shape[1]):
            target[i, j] = source[i, j]


@njit(cache=True, nogil=True, error_model="numpy")
def copy_state(mean, cov, out_mean, out_cov):
    """out_mean (R, N), out_cov (N, N) <- mean, cov: a stack-held state back to the caller's arrays."""
    for i in range(cov.shape[0]):
        for j in range(cov.shape[1]):
            out_cov[i, j] = cov[i, j]
        for s in range(mean.shape[0]):
            out_mean[s, i] = mean[s, i]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _swap_matrix(to_ring, slot, a, r):
    """a (I, J) into ring slot ``slot`` of r (ring, I, J) (``to_ring``) or back from it."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if to_ring:
                r[slot, i, j] = a[i, j]
            else:
                a[i, j] = r[slot, i, j]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _swap_stack(to_ring, slot, a, r):
    """a (G, I, J) into ring slot ``slot`` of r (ring, G, I, J) (``to_ring``) or back from it."""
    for g in range(a.shape[0]):
        for i in range(a.shape[1]):
            for j in range(a.shape[2]):
                if to_ring:
                    r[slot, g, i, j] = a[g, i, j]
                else:
                    a[g, i, j] = r[slot, g, i, j]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def ring_gains(to_ring, slot, cross, gain, dgain, s_full, chol, s_inv, ds, traces, r_cross, r_gain, r_dgain,
               r_s_full, r_chol, r_s_inv, r_ds, r_traces):  # fmt: skip
    """Copy the core's working gains into ring slot ``slot`` (``to_ring``) or back from it; the ring
    arrays (ring, ...) are indexed, not sliced (a view per call costs reference counting). Inlined: with a period
    above 1 a steady step calls it every step."""
    _swap_matrix(to_ring, slot, cross, r_cross)
    _swap_matrix(to_ring, slot, gain, r_gain)
    _swap_matrix(to_ring, slot, s_full, r_s_full)
    _swap_matrix(to_ring, slot, chol, r_chol)
    _swap_matrix(to_ring, slot, s_inv, r_s_inv)
    _swap_stack(to_ring, slot, dgain, r_dgain)
    _swap_stack(to_ring, slot, ds, r_ds)
    for g in range(traces.shape[0]):
        if to_ring:
            r_traces[slot, g] = traces[g]
        else:
            traces[g] = r_traces[slot, g]


@njit(cache=True, nogil=True, error_model="numpy")
def same_moments(cov, dcov, ring_cov, ring_dcov, slot):
    """Whether cov (N, N) and dcov (P, N, N) equal ring slot ``slot`` bit for bit (NaN never does).
    The ring (ring, ...) is indexed, not sliced: a view per call costs reference counting."""
    for i in range(cov.shape[0]):
        for j in range(cov.shape[1]):
            if cov[i, j] != ring_cov[slot, i, j]:
                return False
            for g in range(dcov.shape[0]):
                if dcov[g, i, j] != ring_dcov[slot, g, i, j]:
                    return False
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def save_moments(cov, dcov, ring_cov, ring_dcov, slot):
    for i in range(cov.shape[0]):
        for j in range(cov.shape[1]):
            ring_cov[slot, i, j] = cov[i, j]
            for g in range(dcov.shape[0]):
                ring_dcov[slot, g, i, j] = dcov[g, i, j]


@njit(cache=True, nogil=True, error_model="numpy")
def load_moments(ring_cov, ring_dcov, slot, cov, dcov):
    for i in range(cov.shape[0]):
        for j in range(cov.shape[1]):
            cov[i, j] = ring_cov[slot, i, j]
            for g in range(dcov.shape[0]):
                dcov[g, i, j] = ring_dcov[slot, g, i, j]
