"""Fitting the noise from measurements alone on TUM fr1_xyz, with and without a calibration prior.

The first half of the sequence is the calibration run (ground truth available: the noise series
v = estimate - truth); the second half is the "field" run, where only the measurements z (the
SLAM estimate) are used to fit. Constant-velocity motion, exponential + white noise. Prints the
fitted noise variance and accel_var of each fit and the 95% coverage of the truth by the exact
filter run with them on the field half (plug-in at the ML-II optimum or the posterior means):

1. ML-II from the field measurements alone (no truth anywhere);
2. NUTS from the field measurements with the calibration run's noise posterior as the prior
   (log-normal by moments, widened 2x) on the noise parameters;
3. the reference: the noise fitted on the field half's own noise series (uses its truth), accel_var
   by ML with that noise fixed (the case study's procedure).

    uv run --extra test python benchmarks/field_fit_fr1.py
"""

from __future__ import annotations

import logging
import time
import warnings

import numpy as np

import gpnoise
from gpnoise.case_study import _system, fit_accel_var, position_scores
from gpnoise.data.datasets import fr1_xyz_error
from gpnoise.fit.posterior import calibration_priors

FAMILY = "exponential+white"


def _coverage(t, z, truth, params) -> tuple[float, float, float]:
    kernel = gpnoise.fit.family(FAMILY).kernel(params)
    result = gpnoise.filter(_system(t, params["accel_var"], z[0]), z, t, noise=kernel, method="augmented")
    return position_scores(result, truth)


def main() -> None:
    logging.getLogger("pymc").setLevel(logging.WARNING)
    series = fr1_xyz_error()
    cut = series.t.size // 2
    calib_t, field_t = series.t[:cut], series.t[cut:] - series.t[cut]
    calib_v, field_v = series.error[:cut], series.error[cut:]
    field_truth = series.reference[cut:]
    field_z = field_truth + field_v
    print(f"fr1_xyz: calibration half {calib_t.size} poses, field half {field_t.size} poses x 3 axes; {FAMILY}")

    rows = []
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ml = gpnoise.fit_ml2(field_z, field_t, FAMILY, system="constant_velocity")
    rows.append(("ML-II from z alone", dict(ml.params), time.perf_counter() - start))
    for warning in caught:
        print(f"  warning ({type(warning.message).__name__}): {warning.message}")

    start = time.perf_counter()
    calibration = gpnoise.fit_posterior(calib_v, calib_t, FAMILY, draws=1000, tune=1000, chains=4, random_seed=1)
    priors = calibration_priors(calibration, widen=2.0)
    field = gpnoise.fit_posterior(field_z, field_t, FAMILY, system="constant_velocity", priors=priors,
                                  draws=1000, tune=1000, chains=4, random_seed=2)  # fmt: skip
    posterior = field["posterior"]
    means = {
        name: float(posterior[name].mean()) for name in gpnoise.fit.family(FAMILY, "constant_velocity").param_names
    }
    divergences = int(field["sample_stats"]["diverging"].sum())
    rows.append((f"NUTS from z, calibration prior ({divergences} div.)", means, time.perf_counter() - start))
    log_var, log_q = np.log(posterior["variance"].values.ravel()), np.log(posterior["accel_var"].values.ravel())
    print(f"  field posterior: corr(log variance, log accel_var) = {np.corrcoef(log_var, log_q)[0, 1]:+.2f}")

    start = time.perf_counter()
    reference = gpnoise.fit_ml2(field_v, field_t, FAMILY)
    accel_var = fit_accel_var(field_t, field_z, reference.kernel, field_z[0])
    rows.append(("reference: noise series + ML accel_var", {**reference.params, "accel_var": accel_var},
                 time.perf_counter() - start))  # fmt: skip

    print(f"{'fit':48s} {'variance':>10s} {'lengthscale':>11s} {'white':>10s} {'accel_var':>10s} "
          f"{'RMSE mm':>8s} {'NEES':>6s} {'cover95':>7s} {'time s':>7s}")  # fmt: skip
    for label, params, seconds in rows:
        rmse, nees, cover = _coverage(field_t, field_z, field_truth, params)
        print(f"{label:48s} {params['variance']:10.3g} {params['lengthscale']:11.3g} {params['white_variance']:10.3g} "
              f"{params['accel_var']:10.3g} {rmse:8.2f} {nees:6.2f} {cover:7.3f} {seconds:7.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
