"""The EKF and UKF per step against filterpy's, with plain Python f and h, in the same run.

A constant-velocity robot in the plane measured in range to a beacon, T = 1000 steps of 0.1 s, white noise
(the problem filterpy's filters solve: the same state and the same numbers) and Matern-3/2 + white noise
(ours only: two noise states augment the four). Jacobians given to both. Medians of interleaved rounds. The
same f, h and Jacobians compiled by numba (``numba.njit``) are timed too, for both packages.

Run: ``NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 uv run --extra test python benchmarks/nonlinear_vs_filterpy.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numba
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved_medians

import gpnoise
from gpnoise.kernels import Matern32, White

STEPS, DT = 1000, 0.1
BEACON = np.array([10.0, 0.0])


def f(x, dt):
    return np.array([x[0] + dt * x[2], x[1] + dt * x[3], x[2], x[3]])


def h(x):
    return np.array([np.hypot(x[0] - BEACON[0], x[1] - BEACON[1])])


def h_jacobian(x):
    dx, dy = x[0] - BEACON[0], x[1] - BEACON[1]
    r = np.hypot(dx, dy)
    return np.array([[dx / r, dy / r, 0.0, 0.0]])


def f_jacobian(x, dt):
    return np.array([[1.0, 0.0, dt, 0.0], [0.0, 1.0, 0.0, dt], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def q(dt):
    return 0.01 * dt * np.eye(4)


def _compiled(function):
    """``function`` compiled by numba, with the module's BEACON frozen in as a constant."""
    return numba.njit(cache=False)(function)


def main() -> None:
    t = DT * np.arange(STEPS)
    z = np.hypot(t - BEACON[0], 5.0)[:, None] + 0.1
    x0, p0 = np.array([0.0, 5.0, 1.0, 0.0]), np.eye(4)
    runs = {}
    for label, (fun_f, fun_h, jac_f, jac_h) in {
        "": (f, h, f_jacobian, h_jacobian),
        " (numba f, h)": tuple(_compiled(function) for function in (f, h, f_jacobian, h_jacobian)),
    }.items():
        for function, args in ((fun_f, (x0, DT)), (fun_h, (x0,)), (jac_f, (x0, DT)), (jac_h, (x0,))):
            function(*args)  # compiled before timing
        runs.update(_runs(label, z, t, x0, p0, fun_f, fun_h, jac_f, jac_h))
    times = interleaved_medians(runs, repeats=7)
    print(f"T = {STEPS} steps, per step (medians of 7 interleaved rounds, one thread)")
    for name, seconds in times.items():
        print(f"  {name:<48} {seconds / STEPS * 1e6:8.1f} us")
    for label in ("", " (numba f, h)"):
        for kind in ("EKF", "UKF"):
            ours = times[f"gpnoise {kind.lower()}, white{label}"]
            print(f"  filterpy {kind} / gpnoise {kind.lower()} (white{label}): "
                  f"{times[f'filterpy {kind}{label}'] / ours:.2f}x (above 1: gpnoise faster)")  # fmt: skip


def _runs(label, z, t, x0, p0, f, h, f_jacobian, h_jacobian) -> dict:
    """The six timed runs with these f, h and Jacobians, named with ``label``."""
    system = gpnoise.NonlinearSystem(f=f, h=h, Q=q, x0=x0, P0=p0, f_jacobian=f_jacobian, h_jacobian=h_jacobian)
    white, colored = White(0.01), Matern32(0.01, 2.0) + White(1e-4)

    def filterpy_ekf():
        ekf = ExtendedKalmanFilter(4, 1)
        ekf.x, ekf.P, ekf.R = x0[:, None].copy(), p0.copy(), np.eye(1) * 0.01
        for k in range(STEPS):
            if k:
                ekf.F, ekf.Q = f_jacobian(ekf.x[:, 0], DT), q(DT)
                ekf.predict()
            ekf.update(z[k][:, None], lambda x: h_jacobian(x[:, 0]), lambda x: h(x[:, 0])[:, None])

    def filterpy_ukf():
        points = MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=0.0)
        ukf = UnscentedKalmanFilter(4, 1, DT, h, f, points)
        ukf.x, ukf.P, ukf.R, ukf.Q = x0.copy(), p0.copy(), np.eye(1) * 0.01, q(DT)
        ukf.sigmas_f = points.sigma_points(x0, p0)
        for k in range(STEPS):
            if k:
                ukf.predict()
            ukf.update(z[k])

    return {
        f"filterpy EKF{label}": filterpy_ekf,
        f"gpnoise ekf, white{label}": lambda: gpnoise.filter(system, z, t, noise=white, method="ekf"),
        f"gpnoise ekf, Matern-3/2 + white{label}": lambda: gpnoise.filter(system, z, t, noise=colored, method="ekf"),
        f"filterpy UKF{label}": filterpy_ukf,
        f"gpnoise ukf, white{label}": lambda: gpnoise.filter(system, z, t, noise=white, method="ukf"),
        f"gpnoise ukf, Matern-3/2 + white{label}": lambda: gpnoise.filter(system, z, t, noise=colored, method="ukf"),
    }


if __name__ == "__main__":
    main()
