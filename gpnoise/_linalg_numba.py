"""Allocation-free small-matrix products for the compiled (numba) filter loops."""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def mm_into(a, b, out):
    """out = a @ b (square, no allocation)."""
    d = a.shape[0]
    for i in range(d):
        for j in range(d):
            total = 0.0
            for k in range(d):
                total += a[i, k] * b[k, j]
            out[i, j] = total


@njit(cache=True)
def mmt_into(a, b, out):
    """out = a @ b.T (square, no allocation)."""
    d = a.shape[0]
    for i in range(d):
        for j in range(d):
            total = 0.0
            for k in range(d):
                total += a[i, k] * b[j, k]
            out[i, j] = total


@njit(cache=True)
def sandwich_into(a, m, b, scratch, out):
    """out = a @ m @ b.T."""
    mm_into(a, m, scratch)
    mmt_into(scratch, b, out)
