"""Fitting the noise from measurements alone on TUM fr1_xyz, with and without a calibration prior.

The first half of the sequence is the calibration run (ground truth available: the noise series
v = estimate - truth); the second half is the "field" run, where only the measurements z (the
SLAM estimate) are used to fit. Constant-velocity motion, exponential + white noise
(gpnoise.apps.case_study.field_fit). Prints, for each fit, the fitted noise variance and accel_var
and the filter's position RMSE, NEES and 95% coverage of the truth on the field half:

1. ML-II from the field measurements alone (no truth anywhere), with its warning;
2. NUTS from the field measurements with the calibration run's noise posterior as the prior
   (log-normal by moments, widened --widen x), the posterior propagated through the filter
   (mixture over 500 draws of noise and motion parameters together);
3. NUTS from the field measurements with the default priors (no calibration);
4. the reference: the noise fitted on the field half's own noise series (uses its truth), accel_var
   by ML with that noise fixed.

    uv run --extra test python benchmarks/field_fit_fr1.py [--widen 1] [--draws 1000]
"""

from __future__ import annotations

import argparse
import logging

from gpnoise.apps.case_study import field_fit, format_field


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--widen", type=float, default=1.0)
    parser.add_argument("--draws", type=int, default=1000)
    args = parser.parse_args()
    logging.getLogger("pymc").setLevel(logging.WARNING)
    fit = field_fit(draws=args.draws, tune=args.draws, widen=args.widen, report=print)
    print(f"fr1_xyz: calibration half {fit.calibration_steps} poses, field half {fit.field_steps} poses x 3 axes; "
          f"{fit.family}, constant velocity; 4 chains x ({args.draws} + {args.draws})")  # fmt: skip
    for warning in fit.warnings:
        print(f"  ML-II warning: {warning}")
    print(
        f"  calibrated field posterior: corr(log variance, log accel_var) = {fit.correlation:+.2f}; "
        f"divergences {fit.divergences[0]} (calibrated), {fit.divergences[1]} (default priors)"
    )
    print(format_field(fit))


if __name__ == "__main__":
    main()
