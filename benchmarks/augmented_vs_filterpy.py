"""Per-step time of gpnoise's augmented exact filter against filterpy's KalmanFilter.

Both run the same augmented model (constant-velocity state, position measured through
Matern-3/2 noise, state augmented with the 2-dimensional noise state), so the ratio
compares the recursions, and the script checks the results agree.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from filterpy.kalman import KalmanFilter

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_seconds

import gpnoise
from gpnoise.filters.model import assemble, kernel_noise, step_classes
from gpnoise.kernels import Matern32

NUM_STEPS = 5000


def main() -> None:
    system = gpnoise.constant_velocity(accel_var=0.1)
    kernel = Matern32(variance=0.5, lengthscale=2.0)
    times = 0.1 * np.arange(NUM_STEPS)
    z = gpnoise.simulate.trajectory(system, times, kernel, rng=1).z
    classes = step_classes(system, times)
    model = assemble(system, classes, [kernel_noise(kernel, classes)])

    def ours():
        return gpnoise.filter(system, z, times, noise=kernel, method="augmented")

    def filterpy_loop():
        kf = KalmanFilter(dim_x=model.prior_mean.shape[1], dim_z=1)
        kf.x, kf.P = model.prior_mean[0].copy(), model.prior_cov[0].copy()
        kf.F, kf.Q = model.transition[0, 0], model.process_cov[0, 0]
        kf.H, kf.R = model.measurement[0], model.measurement_cov[0]
        means = np.empty((NUM_STEPS, model.prior_mean.shape[1]))
        for k in range(NUM_STEPS):
            if k:
                kf.predict()
            kf.update(z[k])
            means[k] = kf.x
        return means

    gap = np.max(np.abs(ours().mean - filterpy_loop()[:, :2]))
    t_ours, t_peer = median_seconds(ours), median_seconds(filterpy_loop)
    print(f"augmented exact filter, constant velocity + Matern-3/2 noise, T = {NUM_STEPS}")
    print(f"  gpnoise augmented : {1e6 * t_ours / NUM_STEPS:8.1f} us/step")
    print(f"  filterpy KF       : {1e6 * t_peer / NUM_STEPS:8.1f} us/step")
    print(f"  ratio filterpy / gpnoise = {t_peer / t_ours:.2f}x   (max |mean difference| = {gap:.2e})")


if __name__ == "__main__":
    main()
