"""Calibration and accuracy of the EKF, the iterated EKF and the UKF with GP noise, and of the white filters.

Range and bearing to two beacons from a constant-velocity robot (the study of
``tests/test_nonlinear.py::test_the_gp_noise_ukf_is_calibrated_where_the_white_one_is_overconfident``): Matern-3/2 +
white noise on the ranges, exponential + white on the bearings, 200 seeds of 80 steps of 0.5 s. Prints, per
filter, the final-step NEES (mean, median, the seeds above 20) beside the 99.9% chi-square(4) band of a mean over
200 seeds, and the position RMSE (median and mean over seeds). About 40 s on one core.

Run: ``uv run --extra test python benchmarks/nonlinear_nees.py``.
"""

from __future__ import annotations

import numpy as np

import gpnoise
from gpnoise.kernels import Exponential, Matern32, White

BEACONS = np.array([[-10.0, -10.0], [50.0, -20.0]])
SEEDS, STEPS, DT = 200, 80, 0.5


def h(x):
    d = x[:2] - BEACONS
    return np.array([np.hypot(*d[0]), np.arctan2(d[0, 1], d[0, 0]), np.hypot(*d[1]), np.arctan2(d[1, 1], d[1, 0])])


def f(x, dt):
    return np.array([x[0] + dt * x[2], x[1] + dt * x[3], x[2], x[3]])


def q(dt):
    return 0.05 * np.array([[dt**3 / 3, 0, dt**2 / 2, 0], [0, dt**3 / 3, 0, dt**2 / 2],
                            [dt**2 / 2, 0, dt, 0], [0, dt**2 / 2, 0, dt]])  # fmt: skip


def main() -> None:
    x0, p0 = np.array([0.0, 0.0, 1.0, 0.5]), np.diag([1.0, 1.0, 0.1, 0.1])
    ranges, bearings = Matern32(0.25, 3.0) + White(0.01), Exponential(1e-3, 3.0) + White(1e-5)
    noise = [ranges, bearings, ranges, bearings]
    white = [White(kernel.variance_at_zero) for kernel in noise]
    system = gpnoise.NonlinearSystem(f=f, h=h, Q=q, x0=x0, P0=p0)
    t = DT * np.arange(STEPS)
    runs = {f"{method}, {label}": (method, kernels) for label, kernels in (("GP noise", noise), ("white", white))
            for method in ("ekf", "iekf", "ukf")}  # fmt: skip
    nees, rmse = ({name: [] for name in runs} for _ in range(2))
    for seed in range(SEEDS):
        draw = np.random.default_rng(seed)
        states = [draw.multivariate_normal(x0, p0)]
        for _ in range(1, STEPS):
            states.append(f(states[-1], DT) + draw.multivariate_normal(np.zeros(4), q(DT)))
        states = np.array(states)
        errors = np.column_stack([gpnoise.simulate.noise(k, t, rng=7 * seed + a)[:, 0] for a, k in enumerate(noise)])
        z = np.array([h(state) for state in states]) + errors
        for name, (method, kernels) in runs.items():
            result = gpnoise.filter(system, z, t, noise=kernels, method=method)
            nees[name].append(gpnoise.diagnostics.nees(result, states)[-1])
            rmse[name].append(np.sqrt(np.mean((result.mean[:, :2] - states[:, :2]) ** 2)))
    low, high = gpnoise.diagnostics.chi2_band(4, SEEDS, 0.999)
    print(f"{SEEDS} seeds x {STEPS} steps; final-step NEES, 99.9% band of a mean over {SEEDS}: [{low:.2f}, {high:.2f}]")
    for name in runs:
        values, errors = np.array(nees[name]), np.array(rmse[name])
        print(f"  {name:<16} NEES mean {values.mean():9.2f}  median {np.median(values):5.2f}  "
              f"seeds above 20: {int((values > 20).sum()):3d}   position RMSE median {np.median(errors):.3f} m, "
              f"mean {errors.mean():.3f} m")  # fmt: skip


if __name__ == "__main__":
    main()
