"""The fusion case study: a turning robot, a drifting odometry and a slow GNSS, each on its own clock.

A ground robot follows the constant-turn-rate-and-velocity (CTRV) motion, state (x, y, heading, speed,
turn rate), a nonlinear f. Two sensors report its position on irregular clocks:

- "odometry", about 10 Hz: visual-odometry-like error that drifts for seconds (Matern-3/2, 0.2 m standard
  deviation, lengthscale 3 s, on each axis, plus a 1 cm white part);
- "gnss", about 1 Hz: a Gauss-Markov error (exponential, 0.5 m, 30 s) plus 0.1 m white noise.

The unscented filter fuses them (:func:`gpnoise.fuse`), with the GP noise's states augmented or, as usual,
with white noise of the same variance. Then the noise of both sensors is fitted from one run's fused
measurements alone (:func:`gpnoise.fit_fused` through the EKF's likelihood), the odometry's family with a
calibration prior from a separate run with ground truth (a Laplace posterior of its noise series), and the
fitted model filters every run again.

Run: ``python -m gpnoise.apps.fusion_study`` (``--seeds``, ``--duration``, ``--fit-duration``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass

import numpy as np

from gpnoise import diagnostics
from gpnoise.filters.fusion import Sensor, fuse
from gpnoise.filters.nonlinear import NonlinearSystem
from gpnoise.kernels import Exponential, Kernel, Matern32, White
from gpnoise.simulate import noise as simulate_noise

__all__ = ["GNSS_NOISE", "ODOMETRY_NOISE", "StudyRow", "ctrv", "ctrv_jacobian", "ctrv_system", "fit_study", "main",
           "score", "simulate_run", "white_sensors"]  # fmt: skip

#: The sensors' true noise (m^2, s).
ODOMETRY_NOISE: Kernel = Matern32(variance=0.04, lengthscale=3.0) + White(1e-4)
GNSS_NOISE: Kernel = Exponential(variance=0.25, lengthscale=30.0) + White(0.01)

#: The motion's process-noise densities: speed (m^2/s^3) and turn rate (rad^2/s^3) random walks.
SPEED_DENSITY, TURN_DENSITY = 1e-3, 1e-4

#: Position rows of the state (x, y, heading, speed, turn rate).
POSITION = np.array([[1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0]])


def ctrv(x: np.ndarray, dt: float) -> np.ndarray:
    """Constant turn rate and velocity over dt: the exact arc (a straight line as the turn rate goes to 0)."""
    px, py, heading, speed, rate = x
    turn = rate * dt
    if abs(turn) > 1e-6:
        dx = speed / rate * (np.sin(heading + turn) - np.sin(heading))
        dy = speed / rate * (np.cos(heading) - np.cos(heading + turn))
    else:  # the series of the arc to second order in the turn (complex-step safe)
        dx = speed * dt * (np.cos(heading) - 0.5 * turn * np.sin(heading))
        dy = speed * dt * (np.sin(heading) + 0.5 * turn * np.cos(heading))
    return np.array([px + dx, py + dy, heading + turn, speed, rate])


def ctrv_jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """d ctrv / d x at x, (5, 5)."""
    _, _, heading, speed, rate = x
    jac = np.eye(5)
    jac[2, 4] = dt
    turn = rate * dt
    if abs(turn) > 1e-6:
        sin0, cos0, sin1, cos1 = np.sin(heading), np.cos(heading), np.sin(heading + turn), np.cos(heading + turn)
        jac[0, 2], jac[1, 2] = speed / rate * (cos1 - cos0), speed / rate * (sin1 - sin0)
        jac[0, 3], jac[1, 3] = (sin1 - sin0) / rate, (cos0 - cos1) / rate
        jac[0, 4] = speed * (dt * cos1 / rate - (sin1 - sin0) / rate**2)
        jac[1, 4] = speed * (dt * sin1 / rate - (cos0 - cos1) / rate**2)
    else:
        sin0, cos0 = np.sin(heading), np.cos(heading)
        jac[0, 2] = -speed * dt * (sin0 + 0.5 * turn * cos0)
        jac[1, 2] = speed * dt * (cos0 - 0.5 * turn * sin0)
        jac[0, 3] = dt * (cos0 - 0.5 * turn * sin0)
        jac[1, 3] = dt * (sin0 + 0.5 * turn * cos0)
        jac[0, 4], jac[1, 4] = -0.5 * speed * dt**2 * sin0, 0.5 * speed * dt**2 * cos0
    return jac


def _process_cov(dt: float) -> np.ndarray:
    """White speed and turn-rate accelerations integrated over dt (the heading picks up the turn's part)."""
    q = np.zeros((5, 5))
    q[3, 3] = SPEED_DENSITY * dt
    q[2, 2], q[2, 4], q[4, 2], q[4, 4] = (TURN_DENSITY * dt**3 / 3, TURN_DENSITY * dt**2 / 2,
                                          TURN_DENSITY * dt**2 / 2, TURN_DENSITY * dt)  # fmt: skip
    q[0, 0] = q[1, 1] = 1e-8 * dt  # a jitter: a position never exactly known
    return q


def ctrv_system() -> NonlinearSystem:
    """The robot: starting near the origin heading east at 2 m/s, turning slowly."""
    return NonlinearSystem(f=ctrv, h=lambda x: x[:2], Q=_process_cov, x0=[0.0, 0.0, 0.0, 2.0, 0.05],
                           P0=np.diag([1.0, 1.0, 0.1, 0.1, 0.01]), f_jacobian=ctrv_jacobian)  # fmt: skip


@dataclass(frozen=True)
class Run:
    """One simulated run: the union times (T,), the true states there (T, 5), and the two sensors."""

    t: np.ndarray
    states: np.ndarray
    sensors: tuple


def simulate_run(seed: int, duration: float, odometry_noise: Kernel = ODOMETRY_NOISE,
                 gnss_noise: Kernel = GNSS_NOISE) -> Run:  # fmt: skip
    """A run of ``duration`` s: the robot's path from the CTRV model with its process noise, the odometry's and
    the GNSS's clocks (jittered about 10 Hz and 1 Hz) and their reports with GP noise."""
    rng = np.random.default_rng(seed)
    system = ctrv_system()
    t_odo = np.cumsum(rng.uniform(0.08, 0.12, int(duration / 0.08) + 2))
    t_gnss = np.cumsum(rng.uniform(0.9, 1.1, int(duration / 0.9) + 2))
    t_odo, t_gnss = t_odo[t_odo <= duration], t_gnss[t_gnss <= duration]
    union = np.union1d(t_odo, t_gnss)
    states = np.empty((union.size, 5))
    states[0] = rng.multivariate_normal(system.prior_mean, system.prior_cov)
    for k in range(1, union.size):
        dt = union[k] - union[k - 1]
        states[k] = ctrv(states[k - 1], dt) + rng.multivariate_normal(np.zeros(5), _process_cov(dt))
    odo_rows, gnss_rows = np.searchsorted(union, t_odo), np.searchsorted(union, t_gnss)
    z_odo = states[odo_rows, :2] + simulate_noise(odometry_noise, t_odo, axes=2, rng=rng)
    z_gnss = states[gnss_rows, :2] + simulate_noise(gnss_noise, t_gnss, axes=2, rng=rng)
    sensors = (Sensor("odometry", t_odo, z_odo, H=POSITION, noise=odometry_noise),
               Sensor("gnss", t_gnss, z_gnss, H=POSITION, noise=gnss_noise))  # fmt: skip
    return Run(union, states, sensors)


def white_sensors(sensors) -> list[Sensor]:
    """The same sensors with white noise of each kernel's variance at lag 0 (the usual filter's R)."""
    return [dataclasses.replace(sensor, noise=White(sensor.kernels[0].variance_at_zero)) for sensor in sensors]


@dataclass(frozen=True)
class StudyRow:
    """One filter over the runs: position RMSE (m), mean final-step NEES of the 5 states, the fraction of final
    steps whose position lies in the filter's 95% ellipse, and the mean NIS of each sensor."""

    label: str
    rmse: float
    nees: float
    coverage95: float
    nis_odometry: float
    nis_gnss: float


def score(label: str, runs: list[Run], make_sensors, method: str = "ukf") -> StudyRow:
    """Fuse every run with the sensors ``make_sensors(run)`` gives and score the state against the truth."""
    import scipy.stats

    errors, nees, inside, nis = [], [], [], {"odometry": [], "gnss": []}
    ellipse = scipy.stats.chi2.ppf(0.95, df=2)
    for run in runs:
        fused = fuse(ctrv_system(), make_sensors(run), method=method)
        errors.append(fused.mean[:, :2] - run.states[:, :2])
        nees.append(diagnostics.nees(fused.result, run.states)[-1])
        final = fused.mean[-1, :2] - run.states[-1, :2]
        inside.append(final @ np.linalg.solve(fused.cov[-1, :2, :2], final) < ellipse)
        for name in nis:
            nis[name].append(fused.sensors[name].nis)
    return StudyRow(label, float(np.sqrt(np.mean(np.concatenate(errors) ** 2))), float(np.mean(nees)),
                    float(np.mean(inside)), float(np.mean(np.concatenate(nis["odometry"]))),
                    float(np.mean(np.concatenate(nis["gnss"]))))  # fmt: skip


def fit_study(seed: int, duration: float, calibration_duration: float = 120.0):
    """The noise of both sensors from one run's fused measurements, no ground truth: the odometry's family with a
    prior from a calibration run (its noise series against ground truth, a Laplace posterior), the GNSS's from the
    fused data alone. Returns (the fit, the calibration's posterior)."""
    from gpnoise.fit.fused import fit_fused
    from gpnoise.fit.laplace import fit_laplace

    calibration = simulate_run(seed + 10_000, calibration_duration)
    odometry = calibration.sensors[0]
    rows = np.searchsorted(calibration.t, odometry.t)
    tree = fit_laplace(odometry.z - calibration.states[rows, :2], odometry.t, "matern32+white", draws=400,
                       random_seed=seed)  # fmt: skip
    run = simulate_run(seed, duration)
    start = [dataclasses.replace(run.sensors[0], noise=Matern32(0.1, 1.0) + White(1e-3)),
             dataclasses.replace(run.sensors[1], noise=Exponential(0.1, 10.0) + White(0.05))]  # fmt: skip
    fit = fit_fused(ctrv_system(), start, method="ekf", priors={"odometry": tree}, restarts=1)
    return fit, tree


def _table(rows: list[StudyRow], seeds: int) -> str:
    import scipy.stats

    low, high = scipy.stats.chi2.ppf([0.0005, 0.9995], df=5 * seeds) / seeds
    lines = [f"| filter | position RMSE (m) | final NEES (5 when calibrated; 99.9% band [{low:.2f}, {high:.2f}]) | "
             "95% coverage | mean NIS odometry (2) | mean NIS gnss (2) |", "|---|---|---|---|---|---|"]  # fmt: skip
    for row in rows:
        lines.append(f"| {row.label} | {row.rmse:.3f} | {row.nees:.2f} | {row.coverage95:.2f} | "
                     f"{row.nis_odometry:.2f} | {row.nis_gnss:.2f} |")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gpnoise.apps.fusion_study", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=100, help="simulated runs (default 100)")
    parser.add_argument("--duration", type=float, default=120.0, help="each run's length in s (default 120)")
    parser.add_argument("--fit-duration", type=float, default=300.0, help="the fitted run's length (default 300)")
    args = parser.parse_args(argv)
    runs = [simulate_run(seed, args.duration) for seed in range(args.seeds)]
    steps = sum(run.t.size for run in runs)
    print(f"{args.seeds} runs of {args.duration:g} s ({steps} fused steps), odometry {ODOMETRY_NOISE!r}, "
          f"gnss {GNSS_NOISE!r}\n")  # fmt: skip
    fit, tree = fit_study(1_000_000, args.fit_duration)
    from gpnoise.fit.posterior import log_normal_moments

    prior = ", ".join(f"{name} {np.exp(mu):.4g} x/ {np.exp(sigma):.3g}" for name, (mu, sigma) in
                      log_normal_moments(tree, ("variance", "lengthscale", "white_variance")).items())  # fmt: skip
    print(f"Calibration prior for the odometry (a Laplace posterior of its noise against ground truth, 120 s): "
          f"{prior}")  # fmt: skip
    print(f"Fitted from one {args.fit_duration:g} s run's fused measurements (EKF likelihood, "
          f"{fit.evaluations} evaluations, converged {fit.converged}); truth beside:")  # fmt: skip
    truth = {"odometry": ODOMETRY_NOISE, "gnss": GNSS_NOISE}
    for name, params in fit.params.items():
        true = _params(truth[name])
        shown = ", ".join(f"{key} {value:.4g} ({true[key]:.4g})" for key, value in params.items())
        print(f"  {name} ({fit.families[name]}): {shown}")
    fitted = {sensor.name: sensor.kernels[0] for sensor in fit.sensors}
    rows = [
        score("UKF, GP noise (true kernels)", runs, lambda run: list(run.sensors)),
        score("UKF, GP noise (fitted kernels)", runs,
              lambda run: [dataclasses.replace(s, noise=fitted[s.name]) for s in run.sensors]),
        score("UKF, white noise (R = k(0))", runs, lambda run: white_sensors(run.sensors)),
        score("EKF, GP noise (true kernels)", runs, lambda run: list(run.sensors), method="ekf"),
        score("EKF, white noise (R = k(0))", runs, lambda run: white_sensors(run.sensors), method="ekf"),
    ]  # fmt: skip
    print()
    print(_table(rows, args.seeds))
    return 0


def _params(kernel: Kernel) -> dict[str, float]:
    base, white = kernel.terms
    return {**base.params, "white_variance": white.variance}


if __name__ == "__main__":
    sys.exit(main())
