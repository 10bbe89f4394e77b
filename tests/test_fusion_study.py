"""The fusion case study (python -m gpnoise.apps.fusion_study): its motion model, its simulation and a short run."""

from __future__ import annotations

import numpy as np
import pytest

from gpnoise.apps import fusion_study
from gpnoise.filters.nonlinear import numeric_jacobian


@pytest.mark.parametrize("rate", [0.4, -0.25, 1e-9, 0.0])
def test_the_ctrv_jacobian_is_the_derivative(rate):
    x = np.array([1.0, -2.0, 0.7, 1.5, rate])
    for dt in (0.05, 1.3):
        expected = numeric_jacobian(lambda y, dt=dt: fusion_study.ctrv(y, dt), x, 5, "f")  # complex step
        np.testing.assert_allclose(fusion_study.ctrv_jacobian(x, dt), expected, rtol=1e-12, atol=1e-12)


def test_ctrv_is_an_arc_and_a_line_in_the_limit():
    line = fusion_study.ctrv(np.array([0.0, 0.0, np.pi / 4, 2.0, 0.0]), 3.0)
    np.testing.assert_allclose(line[:2], 6.0 / np.sqrt(2.0) * np.ones(2), rtol=1e-15)
    half_turn = fusion_study.ctrv(np.array([0.0, 0.0, 0.0, 1.0, np.pi]), 1.0)  # a half circle of radius 1 / pi
    np.testing.assert_allclose(half_turn[:3], [0.0, 2.0 / np.pi, np.pi], atol=1e-15)


def test_a_simulated_run_has_both_sensors_on_their_own_clocks():
    run = fusion_study.simulate_run(3, 30.0)
    odometry, gnss = run.sensors
    assert run.t.size == np.union1d(odometry.t, gnss.t).size and run.states.shape == (run.t.size, 5)
    assert 0.08 <= np.diff(odometry.t).min() and np.diff(odometry.t).max() <= 0.12
    assert 0.9 <= np.diff(gnss.t).min() and np.diff(gnss.t).max() <= 1.1
    assert odometry.t[-1] <= 30.0 and gnss.t[-1] <= 30.0


@pytest.mark.slow
def test_a_short_study_prints_its_fit_and_table(capsys):
    assert fusion_study.main(["--seeds", "3", "--duration", "30", "--fit-duration", "40"]) == 0
    out = capsys.readouterr().out
    assert "odometry (matern32+white): variance" in out and "gnss (exponential+white): variance" in out
    for label in ("UKF, GP noise (true kernels)", "UKF, GP noise (fitted kernels)", "UKF, white noise (R = k(0))"):
        assert f"| {label} |" in out
