"""Filtering S = 500 posterior draws at once against looping filterpy over the same models.

Constant-velocity state (n = 2) measured in position, Matern-3/2 + white noise, T = 1000.
Each draw's exact augmented model (state 4) is built once for filterpy (not timed); the
peer then runs predict/update per step per draw. gpnoise runs all draws in one call
(model construction included in its time; median of 5 calls after a warm-up), each call followed by
filterpy on a fifth of the draws, so the two share the host's conditions. The script checks the
results agree.
"""

from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path

import numpy as np
from filterpy.kalman import KalmanFilter

sys.path.insert(0, str(Path(__file__).parent))

import gpnoise
from gpnoise.filters.model import assemble, kernel_noise, step_classes
from gpnoise.fit import family
from gpnoise.propagation import filter_draws

NUM_DRAWS, NUM_STEPS = 500, 1000
ROUNDS = 5


def problem():
    """(system, family, params (S draws each), times (T,), z (T, 1)): the draws filtered here."""
    rng = np.random.default_rng(0)
    system = gpnoise.constant_velocity(accel_var=0.1)
    fam = family("matern32+white")
    params = {
        "variance": rng.lognormal(np.log(0.5), 0.2, NUM_DRAWS),
        "lengthscale": rng.lognormal(np.log(2.0), 0.2, NUM_DRAWS),
        "white_variance": rng.lognormal(np.log(0.01), 0.2, NUM_DRAWS),
    }
    times = 0.1 * np.arange(NUM_STEPS)
    truth_kernel = fam.kernel({"variance": 0.5, "lengthscale": 2.0, "white_variance": 0.01})
    return system, fam, params, times, gpnoise.simulate.trajectory(system, times, truth_kernel, rng=1).z


def peer_filter(models, z: np.ndarray, out: np.ndarray) -> None:
    """filterpy's predict + update per step for each model; the first two state means into ``out`` (S, T, 2)."""
    for s, model in enumerate(models):
        kf = KalmanFilter(dim_x=model.prior_mean.shape[1], dim_z=1)
        kf.x, kf.P = model.prior_mean[0].copy(), model.prior_cov[0].copy()
        kf.F, kf.Q = model.transition[0, 0], model.process_cov[0, 0]
        kf.H, kf.R = model.measurement[0], model.measurement_cov[0]
        for k in range(NUM_STEPS):
            if k:
                kf.predict()
            kf.update(z[k])
            out[s, k] = kf.x[:2]


def main() -> None:
    system, fam, params, times, z = problem()
    ours = filter_draws(system, z, times, fam, params)  # compiles; a warm-up call
    models = []
    for s in range(NUM_DRAWS):
        kernel = fam.kernel({name: params[name][s] for name in fam.param_names})
        classes = step_classes(system, times)
        models.append(assemble(system, classes, [kernel_noise(kernel, classes)]))
    # Interleaved: each round times our 500 draws, then filterpy on the round's fifth of the draws, so both
    # meet the same host (whose speed drifts by 2x within minutes); filterpy's time is the sum over rounds.
    peer_means = np.empty((NUM_DRAWS, NUM_STEPS, 2))
    ours_seconds, t_peer = [], 0.0
    bounds = np.linspace(0, NUM_DRAWS, ROUNDS + 1).astype(int)
    for lo, hi in itertools.pairwise(bounds):
        start = time.perf_counter()
        filter_draws(system, z, times, fam, params)
        ours_seconds.append(time.perf_counter() - start)
        start = time.perf_counter()
        peer_filter(models[lo:hi], z, peer_means[lo:hi])  # a view: filterpy's means land in peer_means
        t_peer += time.perf_counter() - start
    t_ours = float(np.median(ours_seconds))
    gap = np.max(np.abs(ours.mean - peer_means))
    print(f"S = {NUM_DRAWS} draws x T = {NUM_STEPS} steps, constant velocity + Matern-3/2 + white (augmented n = 4)")
    print(f"  gpnoise filter_draws  : {t_ours:7.2f} s  ({1e6 * t_ours / (NUM_DRAWS * NUM_STEPS):.2f} us per draw-step; "
          f"median of {ROUNDS} rounds, {min(ours_seconds):.2f}-{max(ours_seconds):.2f} s)")  # fmt: skip
    print(f"  filterpy, looped      : {t_peer:7.2f} s  ({1e6 * t_peer / (NUM_DRAWS * NUM_STEPS):.2f} us per draw-step)")
    print(f"  ratio filterpy / gpnoise = {t_peer / t_ours:.1f}x   (max |mean difference| = {gap:.1e})")


if __name__ == "__main__":
    main()
