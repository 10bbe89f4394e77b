"""The online filter's cost per measurement against filterpy's predict + update.

Constant velocity (1 axis) measured through Matern-3/2 + white noise: augmented state 4,
T = 5000 regular steps. gpnoise.OnlineFilter.step (exact discretisation cached per gap, one
pass of the compiled core per step, Python call overhead included) against filterpy's
KalmanFilter.predict() + update() on the same augmented matrices (gpnoise.interop.to_filterpy).
Then the same stream on jittered (irregular) times, where every gap is new and is discretised
exactly before its step (filterpy has no counterpart: its F and Q hold for one step).

    uv run --extra test python benchmarks/online_vs_filterpy.py
"""

from __future__ import annotations

import time

import numpy as np

import gpnoise
from gpnoise.interop import to_filterpy
from gpnoise.kernels import Matern32, White


def main(steps: int = 5000) -> None:
    t = 0.1 * np.arange(steps)
    system = gpnoise.constant_velocity(None, 0.5, 1)
    noise = Matern32(1e-2, 0.5) + White(1e-4)
    z = gpnoise.simulate.trajectory(system, t, noise, rng=1).z
    gpnoise.OnlineFilter(system, noise).step(t[0], z[0]).step(t[1], z[1])  # compile / warm the caches
    online = gpnoise.OnlineFilter(system, noise)
    start = time.perf_counter()
    for k in range(steps):
        online.step(t[k], z[k])
    ours = (time.perf_counter() - start) / steps
    kf = to_filterpy(system, noise, 0.1)
    start = time.perf_counter()
    for k in range(steps):
        if k:
            kf.predict()
        kf.update(z[k])
    theirs = (time.perf_counter() - start) / steps
    gap = float(np.max(np.abs(online.mean - kf.x[:2, 0])))
    print(f"online filtering, augmented state 4, T = {steps}")
    print(f"  gpnoise OnlineFilter.step     : {ours * 1e6:7.1f} us per measurement")
    print(f"  filterpy predict + update     : {theirs * 1e6:7.1f} us per measurement")
    print(f"  ratio gpnoise / filterpy = {ours / theirs:.2f}x   (final |mean difference| = {gap:.1e})")
    jittered = np.cumsum(np.random.default_rng(2).uniform(0.05, 0.15, steps))
    online = gpnoise.OnlineFilter(system, noise)
    start = time.perf_counter()
    for k in range(steps):
        online.step(jittered[k], z[k])
    irregular = (time.perf_counter() - start) / steps
    print(f"  gpnoise on irregular times    : {irregular * 1e6:7.1f} us per measurement (a new gap each step)")


if __name__ == "__main__":
    main()
