"""Small compiled matrix helpers shared by the discretisations and the fitting families' builders."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["TWO", "ZERO", "mm", "mm_add", "mmt", "mmt_add", "place2", "place3", "settled"]


@njit(cache=True, nogil=True, error_model="numpy")
def mm(a, b):
    """a @ b for small dense matrices."""
    out = np.zeros((a.shape[0], b.shape[1]))
    mm_add(a, b, 1.0, out)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def mm_add(a, b, scale, out):
    """out += scale a @ b for small dense matrices (in place: no temporary, no array expression)."""
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            aik = scale * a[i, k]
            if aik != 0.0:
                for j in range(b.shape[1]):
                    out[i, j] += aik * b[k, j]


@njit(cache=True, nogil=True, error_model="numpy")
def mmt_add(a, b, out):
    """out += a @ b.T for small dense matrices."""
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            total = 0.0
            for k in range(a.shape[1]):
                total += a[i, k] * b[j, k]
            out[i, j] += total


#: A typed zero offset for :func:`place2` / :func:`place3`: a literal 0 from compiled code makes
#: numba compile a separate version for the constant.
ZERO = np.int64(0)


TWO = np.int64(2)


@njit(cache=True, nogil=True, error_model="numpy")
def place2(dst, src, row, col, scale):
    """dst[row:row + a, col:col + b] = scale src for src (a, b): element loops, because numba compiles
    every array assignment with a shape check that formats its error message (seconds each)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[row + i, col + j] = scale * src[i, j]


@njit(cache=True, nogil=True, error_model="numpy")
def place3(dst, src, row, col, scale):
    """:func:`place2` for each of the U leading entries: dst (U, ., .), src (U, a, b)."""
    for u in range(src.shape[0]):
        for i in range(src.shape[1]):
            for j in range(src.shape[2]):
                dst[u, row + i, col + j] = scale * src[u, i, j]


@njit(cache=True, nogil=True, error_model="numpy")
def mmt(a, b):
    """a @ b.T for small dense matrices."""
    out = np.zeros((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            total = 0.0
            for k in range(a.shape[1]):
                total += a[i, k] * b[j, k]
            out[i, j] = total
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def settled(term, total):
    """Whether every entry of a series term is below 1e-17 of its partial sum (or zero)."""
    for i in range(term.shape[0]):
        for j in range(term.shape[1]):
            if term[i, j] != 0.0 and abs(term[i, j]) > 1e-17 * abs(total[i, j]):
                return False
    return True
