"""Fusing a ~30 Hz odometry and a ~1 Hz GNSS over an hour (about 1.1e5 union steps), against filterpy.

Constant velocity in the plane; the odometry sees both positions through Matern-3/2 + white noise, the GNSS
through exponential (Gauss-Markov) + white noise, each on its own irregular clock. ``gpnoise.fuse`` runs the exact
augmented filter (10 states: the robot's 4, two per odometry axis, one per GNSS axis);
filterpy's ``KalmanFilter`` runs the white-noise filter on the same union grid (the 4 robot states, the rows of H
of the sensors that reported, F and Q per gap), the loop a user would write by hand. Medians of interleaved
rounds; the issue's target is under 1 s for gpnoise.

Run: ``NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 uv run --extra test python benchmarks/fusion.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from filterpy.kalman import KalmanFilter

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved_medians

import gpnoise
from gpnoise.kernels import Exponential, Matern32, White

HOUR = 3600.0


def main() -> None:
    rng = np.random.default_rng(0)
    system = gpnoise.constant_velocity(accel_var=0.01, dims=2)
    fast = np.cumsum(rng.uniform(1 / 33, 1 / 27, int(HOUR * 31)))
    slow = np.cumsum(rng.uniform(0.9, 1.1, int(HOUR * 1.1)))
    fast, slow = fast[fast < HOUR], slow[slow < HOUR]
    H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    noises = [Matern32(0.01, 2.0) + White(1e-4), Exponential(0.25, 60.0) + White(0.01)]
    union = np.union1d(fast, slow)
    stacked = gpnoise.ContinuousLinear(A=system.A, L=system.L, Qc=system.Qc, H=np.vstack([H, H]), x0=system.x0,
                                       P0=system.P0)  # fmt: skip
    run = gpnoise.simulate.trajectory(stacked, union, [noises[0]] * 2 + [noises[1]] * 2, rng=1)
    fast_rows, slow_rows = np.searchsorted(union, fast), np.searchsorted(union, slow)
    sensors = [gpnoise.Sensor("odometry", fast, run.z[fast_rows, :2], H=H, noise=noises[0]),
               gpnoise.Sensor("gnss", slow, run.z[slow_rows, 2:], H=H, noise=noises[1])]  # fmt: skip
    z = np.full((union.size, 4), np.nan)
    z[fast_rows, :2], z[slow_rows, 2:] = sensors[0].z, sensors[1].z
    F, Q = gpnoise.system.per_step(system, union)
    variances = np.array([noises[0].variance_at_zero] * 2 + [noises[1].variance_at_zero] * 2)

    def filterpy_white():
        kf = KalmanFilter(4, 4)
        kf.x, kf.P = system.x0[:, None].copy(), system.P0.copy()
        full_h = np.vstack([H, H])
        for k in range(union.size):
            if k:
                kf.predict(F=F[k - 1], Q=Q[k - 1])
            seen = ~np.isnan(z[k])
            kf.update(z[k, seen][:, None], R=np.diag(variances[seen]), H=full_h[seen])

    runs = {
        "filterpy KalmanFilter, white": filterpy_white,
        "gpnoise.fuse kalman (white)": lambda: gpnoise.fuse(system, sensors, method="kalman"),
        "gpnoise.fuse augmented (GP noise)": lambda: gpnoise.fuse(system, sensors),
    }
    times = interleaved_medians(runs, repeats=3)
    print(f"{fast.size} odometry + {slow.size} GNSS reports, {union.size} union steps over {HOUR:.0f} s "
          "(medians of 3 interleaved rounds, one thread, warm caches)")  # fmt: skip
    for name, seconds in times.items():
        print(f"  {name:<36} {seconds:8.3f} s")
    ours = times["gpnoise.fuse augmented (GP noise)"]
    print(f"  filterpy white / gpnoise GP-noise fusion: {times['filterpy KalmanFilter, white'] / ours:.1f}x "
          f"(above 1: gpnoise faster); target 1 s: {'met' if ours < 1.0 else 'not met'}")  # fmt: skip


if __name__ == "__main__":
    main()
