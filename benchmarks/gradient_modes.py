"""The likelihood's gradient by reverse mode (one backward sweep) against forward sensitivities.

For each case, one value + gradient of ``family_log_likelihood`` with the gradient by each mode, and
the value alone, in the same run (medians of 5 after a warm-up, one thread). The core picks the
reverse mode for one series with enough parameters and changing gaps (:func:`gpnoise.filters.kalman.
reverse_mode`); this prints both modes, forced, the one the rule picks and what it was given (the sensitivities the
core carries and the state size), so the rule can be checked:

- the fr1_xyz error (786 x 3, irregular times) under the coregionalised, scaled and periodic
  families, at the priors' medians;
- fits from measurements at the fr1_xyz times (simulated positions): a constant-velocity or
  constant-acceleration state beside the noise's, where every parameter carries a sensitivity;
- simulated Matern-3/2 + white and SHO + white series of T = 100,000 points on one axis, irregular and
  on a regular grid (where the forward run's steady state makes the forward sensitivities cheap).

Run: ``NUMBA_NUM_THREADS=1 uv run --extra test python benchmarks/gradient_modes.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_seconds

import gpnoise
import gpnoise.filters.kalman as core
from gpnoise.data import fr1_xyz_error
from gpnoise.fit import family, family_log_likelihood
from gpnoise.fit.posterior import prior_settings


def timings(fam, params, times, values) -> tuple[float, float, float, str, tuple[int, int]]:
    """(value, value + gradient forward, value + gradient reverse) in seconds, the mode the core picks, and
    (sensitivities carried, state size) of the core's first call."""
    run = lambda grad: family_log_likelihood(fam, params, times, values, with_grad=grad)  # noqa: E731
    value = median_seconds(lambda: run(False))
    rule, adjoint, sweeps = core.reverse_mode, core.adjoint, []
    out = []
    for forced in (False, True):
        core.reverse_mode = lambda *args, forced=forced: forced
        out.append(median_seconds(lambda: run(True)))
    shapes = []  # (sensitivities carried, state size) of each call the rule is asked about
    core.reverse_mode = lambda rhs, num, gap, size: shapes.append((num, size)) or rule(rhs, num, gap, size)
    core.adjoint = lambda *args: sweeps.append(1) or adjoint(*args)
    run(True)
    core.reverse_mode, core.adjoint = rule, adjoint
    return value, out[0], out[1], "reverse" if sweeps else "forward", shapes[0]


def main() -> None:
    series = fr1_xyz_error()
    cases = []
    for name, axes in (("icm:exponential+white", 3), ("icm:matern32+white", 3), ("icm:sho+white", 3),
                       ("icm:exponential*cosine+white", 3), ("scaled:sho+white", 3), ("sho+white", 1),
                       ("exponential+white", 1), ("periodic+white", 1), ("quasiperiodic+white", 1)):  # fmt: skip
        values, times = series.error[:, :axes], series.t
        fam = family(name, dims=axes)
        params = np.exp([prior_settings(fam, values, times)[p][0] for p in fam.param_names])
        cases.append((f"fr1_xyz {name} ({axes} ax)", fam, params, times, values))
    rng = np.random.default_rng(0)
    # Fits from measurements: a motion model's state beside the noise's, no scaling identity (every
    # parameter carries a sensitivity); the fr1_xyz times, simulated positions.
    for name, system, params in (("exponential", "constant_velocity", [0.04, 0.3, 0.5]),
                                 ("matern32+white", "constant_velocity", [0.04, 0.3, 1e-4, 0.5]),
                                 ("sho+white", "constant_velocity", [0.04, 3.0, 2.0, 1e-4, 0.5]),
                                 ("matern32+white", "constant_acceleration", [0.04, 0.3, 1e-4, 0.5])):  # fmt: skip
        fam = family(name, system=system)
        motion = gpnoise.constant_velocity(accel_var=params[-1], prior_var=1.0)
        kernel = fam.kernel(dict(zip(fam.noise_names, params[:-1], strict=True)))
        values = gpnoise.simulate.trajectory(motion, series.t, kernel, rng=rng).z
        cases.append((f"fr1_xyz times {name} + {system}", fam, np.array(params), series.t, values))
    for grid in ("irregular", "regular"):
        times = np.cumsum(rng.uniform(0.05, 0.15, 100_000)) if grid == "irregular" else 0.1 * np.arange(100_000)
        for name, params in (("matern32+white", [1.3, 1.7, 0.02]), ("sho+white", [1.0, 2.0, 3.0, 0.02])):
            fam = family(name)
            kernel = fam.kernel(dict(zip(fam.param_names, params, strict=True)))
            values = gpnoise.simulate.noise(kernel, times, 1, rng=rng)
            cases.append((f"T=1e5 {grid} {name}", fam, np.array(params), times, values))
    print(f"{'case':52s} {'sens':>4s} {'N':>3s} {'value ms':>9s} {'fwd ms':>8s} {'rev ms':>8s} {'fwd/val':>7s} "
          f"{'rev/val':>7s} {'fwd/rev':>7s} picked")  # fmt: skip
    for label, fam, params, times, values in cases:
        value, forward, reverse, picked, (sens, size) = timings(fam, params, times, values)
        print(f"{label:52s} {sens:4d} {size:3d} {1e3 * value:9.2f} {1e3 * forward:8.2f} {1e3 * reverse:8.2f} "
              f"{forward / value:7.2f} {reverse / value:7.2f} {forward / reverse:7.2f} {picked}")  # fmt: skip


if __name__ == "__main__":
    main()
