"""The SLAM case study on the embedded real data (TUM fr1_xyz)."""

from __future__ import annotations

import numpy as np
import pytest

import gpnoise
from gpnoise.apps.case_study import format_comparison, physical_units, run_case_study


@pytest.fixture(scope="module")
def study():
    return run_case_study(families=("white", "exponential", "matern32"), nuts=False)


def test_error_is_strongly_autocorrelated_unlike_iid(study):
    assert study.error.error.shape == (786, 3)
    assert np.all(study.acf[1:6] > 5 * study.acf_band)  # lags 1-5, every axis
    assert np.mean(np.abs(study.iid_acf[1:]) < 2 * study.acf_band) > 0.9


def test_correlated_kernels_beat_white_by_far(study):
    table = study.comparison_ml2
    assert table.index[0] != "white"
    assert table.loc["white", "elpd_diff"] < -20 * table.loc["white", "dse"]
    assert table.index[0].startswith("exponential")  # the paper's choice of kernel wins here too


def test_units_are_consistent_with_the_fits(study):
    rows = {row.family: row for row in study.units}
    fit = study.ml2["exponential+white"]
    assert rows["exponential+white"].sigma_mm == pytest.approx(1e3 * np.sqrt(fit.params["variance"]))
    median_dt = np.median(np.diff(study.error.t))
    assert rows["exponential+white"].lengthscale_steps == pytest.approx(fit.params["lengthscale"] / median_dt)
    assert physical_units(study.ml2["white"], median_dt).white_sigma_mm == pytest.approx(
        1e3 * np.sqrt(study.ml2["white"].params["variance"])
    )


def test_real_noise_filtering_exact_is_better_calibrated_than_white_and_paper(study):
    rows = {row.label: row for row in study.filtering}
    exact, white = rows["exact (augmented, ML-II)"], rows["kalman (white)"]
    assert exact.nees < white.nees < rows["paper-conditioned full"].nees
    for label in ("paper N=2", "paper N=5", "paper full"):  # as printed: wider bands, larger errors
        assert rows[label].rmse_mm > white.rmse_mm and rows[label].nees > exact.nees, label
    assert exact.coverage95 > white.coverage95
    assert abs(exact.coverage95 - 0.95) < 0.05
    assert study.accel_var > 0


def test_constant_velocity_with_irregular_gaps():
    gaps = np.array([0.1, 0.25, 0.05])
    system = gpnoise.constant_velocity(gaps, accel_var=2.0, dims=2)
    assert system.F.shape == (3, 4, 4)
    np.testing.assert_allclose(system.F[1, 0, 1], 0.25)
    np.testing.assert_allclose(system.Q[2, 2:, 2:], 2.0 * np.array([[0.05**3 / 3, 0.05**2 / 2], [0.05**2 / 2, 0.05]]))
    with pytest.raises(gpnoise.InputError, match="dt: time steps must be positive"):
        gpnoise.constant_velocity(np.array([0.1, -0.1]))


def test_model_checks_nest_the_oscillators_and_state_the_acf_verdict():
    from gpnoise.apps.case_study import format_model_checks, model_checks

    names = ("exponential+white", "matern32+white", "sho+white", "exponential*cosine+white", "matern32*cosine+white")
    rows = {row.family: row for row in model_checks(families=names, num_draws=40)}
    # Each oscillator contains its non-oscillating kernel as a limit (period -> infinity; the SHO's
    # overdamped limit has an OU component), so ML-II cannot do worse than there, up to the optimiser.
    assert rows["exponential*cosine+white"].log_likelihood >= rows["exponential+white"].log_likelihood - 1e-3
    assert rows["matern32*cosine+white"].log_likelihood >= rows["matern32+white"].log_likelihood - 1e-3
    assert rows["sho+white"].log_likelihood >= rows["exponential+white"].log_likelihood - 1.0
    for row in rows.values():
        assert row.acf_p.shape == (3,) and np.all((row.acf_p >= 0) & (row.acf_p <= 1))
        assert 0.5 < row.coverage95 <= 1.0 and row.nees > 0
    text = format_model_checks(list(rows.values()))
    passing = [row.family for row in rows.values() if np.all(row.acf_p >= 0.05)]
    assert ("No family passes" in text) == (not passing)


def test_the_nuts_comparison_reports_pareto_diagnostics_instead_of_hiding_them():
    import pandas as pd

    table = pd.DataFrame(
        {"elpd": [10.0, 8.0], "elpd_diff": [0.0, 2.0], "dse": [0.0, 1.5], "weight": [0.9, 0.1],
         "diag_elpd": ["", "3 k̂ > 0.70"]},
        index=["matern32+white", "exponential+white"],
    )  # fmt: skip
    rows = format_comparison(table).splitlines()
    assert rows[0].endswith("PSIS diagnostic |")
    assert rows[2].endswith("| every k below the threshold |")
    assert rows[3].endswith("| 3 k̂ > 0.70 |")
    assert "PSIS" not in format_comparison(table.drop(columns="diag_elpd"))
    assert "PSIS" not in format_comparison(table, psis=False)  # an ML-II table: the column is only ArviZ's layout
    approximate = format_comparison(table.rename(index={"exponential+white": "scaled:rbf+white"})).splitlines()
    assert approximate[3].startswith("| scaled:rbf+white (approximation: rbf: [2/9] Pade spectral form) |")
    assert approximate[2].startswith("| matern32+white |")  # an exact form carries no label
    exact = format_comparison(table.rename(index={"exponential+white": "dense:rbf+white"})).splitlines()
    assert exact[3].startswith("| dense:rbf+white |")  # the dense likelihood is exact


def test_converged_needs_agreeing_chains_and_enough_effective_draws():
    import arviz as az

    from gpnoise.fit.convergence import converged, convergence

    rng = np.random.default_rng(0)
    agreeing = az.from_dict({"posterior": {"x": rng.normal(size=(4, 500)), "y": rng.normal(size=(4, 500))}})
    shifted = az.from_dict({"posterior": {"x": rng.normal(size=(4, 500)) + np.arange(4)[:, None]}})
    sticky = az.from_dict({"posterior": {"x": np.repeat(rng.normal(size=(4, 25)), 20, axis=1)}})  # 25 distinct a chain
    assert converged(agreeing)
    assert not converged(shifted) and convergence(shifted)[0] > 1.1
    assert not converged(sticky) and convergence(sticky)[1] < 400
