"""Motion models for fitting from measurements: a kinematic state per axis stacked with the noise state."""

from __future__ import annotations

import numpy as np
from numba import njit

from gpnoise.families.builders import NoiseArrays, family_model
from gpnoise.statespace.linalg import ZERO, place2, place3
from gpnoise.statespace.matern import discretise_nilpotent, nilpotent_parts

__all__ = ["MOTIONS", "motion_family_model"]


#: Motion models for fitting from measurements: name -> (k, the parameter's name). k states per axis
#: (position and its first k - 1 derivatives), driven by white noise in the k-th derivative.
MOTIONS = {"random_walk": (1, "position_var"), "constant_velocity": (2, "accel_var"),
           "constant_acceleration": (3, "jerk_var")}  # fmt: skip


def motion_family_model(motion: int, code: int, nugget: bool, params: np.ndarray, gaps: np.ndarray,
                        prior_var: float, with_grad: bool) -> NoiseArrays:  # fmt: skip
    """One axis of a motion model measured in position through a family's noise, with sensitivities.

    The state is [position, its first ``motion - 1`` derivatives, the noise state]; the motion block
    has drift N = the shift matrix (lambda = 0, N^motion = 0) and diffusion q e_k e_k^T, so it is
    discretised by the same closed form as the Matern blocks (for a constant velocity, A = [[1, dt],
    [0, 1]], Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]). params = (noise params..., q); the motion prior is
    N(0, prior_var I). Shapes as :func:`family_model`, with N = motion + d.
    """
    params = np.ascontiguousarray(params, dtype=float)
    noise = family_model(code, nugget, params[:-1], gaps, with_grad)
    return NoiseArrays(*_with_motion(motion, tuple(noise), params[-1], gaps, float(prior_var), bool(with_grad)))


@njit(cache=True, nogil=True, error_model="numpy")
def _with_motion(motion, noise, q, gaps, prior_var, with_grad):
    """The motion model of k = ``motion`` states beside a family's noise model (the tuple of
    :func:`family_model`); the parameters are the noise's, then q."""
    trans_n, proc_n, h_n, r_n, p0_n, dtrans_n, dproc_n, dr_n, dp0_n, varies_n = noise
    num = varies_n.shape[0] + 1
    k = motion
    d = p0_n.shape[1]
    size = k + d
    unique = gaps.shape[0]
    n = np.zeros((k, k))
    for i in range(k - 1):
        n[i, i + 1] = 1.0
    w = np.zeros((k, k))
    w[k - 1, k - 1] = q
    dn = np.zeros((1, k, k))
    dw = np.zeros((1, k, k))
    dw[0, k - 1, k - 1] = 1.0
    powers, gs, dpowers, dgs = nilpotent_parts(n, w, k, dn, dw)
    trans_m = np.zeros((unique, k, k))
    proc_m = np.zeros((unique, k, k))
    dtrans_m = np.zeros((1, unique, k, k))
    dproc_m = np.zeros((1, unique, k, k))
    discretise_nilpotent(0.0, powers, gs, np.zeros(1), dpowers, dgs, gaps, trans_m, proc_m, dtrans_m, dproc_m,
                         with_grad, np.zeros((0, 0)), np.zeros((0, 0, 0)))  # fmt: skip
    trans = np.zeros((1, unique, size, size))
    proc = np.zeros((1, unique, size, size))
    dtrans = np.zeros((1, num, unique if with_grad else 0, size, size))
    dproc = np.zeros((1, num, unique if with_grad else 0, size, size))
    place3(trans[0], trans_m, ZERO, ZERO, 1.0)
    place3(proc[0], proc_m, ZERO, ZERO, 1.0)
    place3(trans[0], trans_n[0], k, k, 1.0)
    place3(proc[0], proc_n[0], k, k, 1.0)
    h = np.zeros((1, 1, size))
    h[0, 0, 0] = 1.0
    for i in range(d):
        h[0, 0, k + i] = h_n[0, 0, i]
    p0 = np.zeros((1, size, size))
    dp0 = np.zeros((1, num, size, size))
    for i in range(k):
        p0[0, i, i] = prior_var
    place2(p0[0], p0_n[0], k, k, 1.0)
    dr = np.zeros((1, num, 1, 1))
    for g in range(num - 1):
        dr[0, g, 0, 0] = dr_n[0, g, 0, 0]
        place2(dp0[0, g], dp0_n[0, g], k, k, 1.0)
        if with_grad:
            place3(dtrans[0, g], dtrans_n[0, g], k, k, 1.0)
            place3(dproc[0, g], dproc_n[0, g], k, k, 1.0)
    if with_grad:
        place3(dproc[0, num - 1], dproc_m[0], ZERO, ZERO, 1.0)
    varies = np.zeros(num, dtype=np.bool_)
    for g in range(num - 1):
        varies[g] = varies_n[g]
    return trans, proc, h, r_n.copy(), p0, dtrans, dproc, dr, dp0, varies
