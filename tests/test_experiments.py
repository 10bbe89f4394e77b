"""The paper's example (Sec. V): which of its claims hold, in numbers."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

import gpnoise
from gpnoise import diagnostics
from gpnoise.apps.experiments import compare_filters, moving_system, paper_system
from gpnoise.kernels import Matern32

KERNEL = Matern32(variance=1.0, lengthscale=5.0)
TIMES = np.arange(100, dtype=float)


def final_step_nees(method: str, seeds: range, window: int | None = None) -> np.ndarray:
    system = paper_system()
    values = []
    for seed in seeds:
        run = gpnoise.simulate.trajectory(system, TIMES, KERNEL, rng=seed)
        result = gpnoise.filter(system, run.z, TIMES, noise=KERNEL, method=method, window=window)
        values.append(diagnostics.nees(result, run.states)[-1])
    return np.array(values)


def test_exact_filter_is_calibrated_at_the_final_step():
    """Independent seeds: the mean of 300 chi^2(1) values lies in its 99.9% band."""
    seeds = range(300)
    mean_nees = final_step_nees("augmented", seeds).mean()
    low, high = scipy.stats.chi2.ppf([0.0005, 0.9995], df=len(seeds)) / len(seeds)
    assert low < mean_nees < high


def test_white_kalman_filter_is_overconfident():
    seeds = range(300)
    high = scipy.stats.chi2.ppf(0.9995, df=len(seeds)) / len(seeds)
    assert final_step_nees("kalman", seeds).mean() > 3 * high


@pytest.fixture(scope="module")
def table():
    rows = compare_filters(paper_system(), KERNEL, seeds=range(100))
    return {row.label: row for row in rows}


def test_exact_filter_beats_white_kalman_in_rmse_and_coverage(table):
    exact, kalman = table["exact (augmented)"], table["kalman (white)"]
    assert exact.rmse < 0.95 * kalman.rmse
    assert abs(exact.coverage95 - 0.95) < 0.05
    assert kalman.coverage95 < 0.7


def test_ar_window_five_is_close_to_exact(table):
    assert table["ar N=5"].rms_from_exact < 0.01 * table["exact (augmented)"].rmse


@pytest.mark.parametrize("method", ["paper", "paper_conditioned"])
@pytest.mark.slow
def test_paper_filter_window_five_matches_its_full_history(method):
    """The paper's 'virtually indistinguishable' claim holds between its own variants, in both readings."""
    system = paper_system()
    gaps, spreads = [], []
    for seed in range(50):
        run = gpnoise.simulate.trajectory(system, TIMES, KERNEL, rng=seed)
        five = gpnoise.filter(system, run.z, TIMES, noise=KERNEL, method=method, window=5)
        full = gpnoise.filter(system, run.z, TIMES, noise=KERNEL, method=method)
        gaps.append(np.abs(five.mean - full.mean).max())
        spreads.append(np.abs(full.mean - run.states).mean())
    assert np.mean(gaps) < 0.1 * np.mean(spreads)


def test_the_two_readings_of_the_paper_filter(table):
    """What each reading does to the paper's claims, on its own example (the README's words)."""
    exact, white = table["exact (augmented)"], table["kalman (white)"]
    for label in ("paper N=2", "paper N=5", "paper full"):  # as printed ('+')
        assert table[label].nees < white.nees, label  # less overconfident than the white filter ...
        assert table[label].nees > 5 * exact.nees, label  # ... but still far from calibrated
        assert table[label].rmse > white.rmse, label  # and less accurate than the white filter
    for label in ("paper-conditioned N=5", "paper-conditioned full"):  # sign-corrected ('-')
        assert table[label].nees > 10 * white.nees, label  # far more overconfident than the white filter
        assert table[label].rmse > white.rmse, label
    for label in table:
        assert table[label].rmse >= exact.rmse - 1e-12, label  # nothing beats the exact filter


def test_moving_target_exact_filter_is_calibrated():
    rows = {r.label: r for r in compare_filters(moving_system(), KERNEL, seeds=range(60))}
    exact = rows["exact (augmented)"]
    assert 1.5 < exact.nees < 2.6  # n = 2 for a calibrated filter, correlated over time
    assert rows["kalman (white)"].nees > 2 * exact.nees
    assert rows["paper full"].nees > rows["kalman (white)"].nees  # as printed: no longer the less overconfident


def test_stored_paper_example_regenerates_as_pinned(tmp_path):
    """A regression pin, not an oracle: data/paper_example.csv was written by this package, so this only says the
    simulation has not changed (its correctness is tested against dense draws in test_simulate.py)."""
    from pathlib import Path

    from gpnoise.apps.experiments import write_paper_example_csv

    stored = Path(__file__).resolve().parents[1] / "data" / "paper_example.csv"
    write_paper_example_csv(tmp_path / "again.csv")
    rows = np.loadtxt(stored, delimiter=",", skiprows=1)
    # The same draws through the same discretisation: equal up to round-off, on any LAPACK.
    np.testing.assert_allclose(np.loadtxt(tmp_path / "again.csv", delimiter=",", skiprows=1), rows, rtol=1e-12)
    assert rows.shape == (100, 3)
    assert np.all(rows[:, 1] == rows[0, 1])  # a constant truth


@pytest.mark.slow
def test_the_paper_filter_ends_less_accurate_than_the_white_filter():
    """The demo's MSE-over-time caption: at t = 100 both readings have a larger MSE than white."""
    system, squared = paper_system(), {"kalman": 0.0, "paper": 0.0, "paper_conditioned": 0.0}
    for seed in range(100):
        run = gpnoise.simulate.trajectory(system, TIMES, KERNEL, rng=seed)
        for method in squared:
            result = gpnoise.filter(system, run.z, TIMES, noise=KERNEL, method=method)
            squared[method] += (result.mean[-1, 0] - run.states[-1, 0]) ** 2
    assert squared["paper"] > 1.5 * squared["kalman"]
    assert squared["paper_conditioned"] > 1.5 * squared["kalman"]


def test_the_scores_are_each_runs_filters_and_the_paper_filter_batches_the_runs():
    """score_filters' per-run scores are those of gpnoise.filter on each run, the paper's filter batched over
    the runs included (a 2-axis constant-velocity target with one missing entry shared by every run)."""
    from gpnoise.apps.experiments import PAPER_FILTERS, score_filters
    from gpnoise.filters.paper import paper_filters

    system = moving_system()
    scores = score_filters(system, KERNEL, seeds=range(4), num_steps=40)
    times = np.arange(40, dtype=float)
    for seed in range(4):
        run = gpnoise.simulate.trajectory(system, times, KERNEL, rng=seed)
        exact = gpnoise.filter(system, run.z, times, noise=KERNEL, method="augmented")
        for label, method, window in PAPER_FILTERS:
            result = gpnoise.filter(system, run.z, times, noise=KERNEL, method=method, window=window)
            np.testing.assert_allclose(scores.sq_err[label][seed], (result.mean[:, 0] - run.states[:, 0]) ** 2,
                                       rtol=1e-12, atol=1e-15)  # fmt: skip
            np.testing.assert_allclose(scores.sq_gap[label][seed], (result.mean[:, 0] - exact.mean[:, 0]) ** 2,
                                       rtol=1e-9, atol=1e-15)  # fmt: skip
            np.testing.assert_allclose(scores.nees[label][seed], diagnostics.nees(result, run.states), rtol=1e-12)
    assert [row.label for row in scores.rows()] == [label for label, _, _ in PAPER_FILTERS]
    two_axes = gpnoise.system.LinearGaussian(F=np.eye(2), H=np.eye(2), Q=1e-3 * np.eye(2), x0=[0.0, 0.0], P0=np.eye(2))
    zs = np.stack([gpnoise.simulate.trajectory(two_axes, times, [KERNEL, KERNEL], rng=s).z for s in range(3)])
    zs[:, 5, 1] = np.nan
    for window, sign in ((None, 1), (4, -1)):
        batched = paper_filters(two_axes, zs, times, [KERNEL, KERNEL], window, sign)
        method = "paper" if sign > 0 else "paper_conditioned"
        for z, result in zip(zs, batched, strict=True):
            alone = gpnoise.filter(two_axes, z, times, noise=[KERNEL, KERNEL], method=method, window=window)
            np.testing.assert_allclose(result.mean, alone.mean, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(result.cov, alone.cov, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(result.log_pred, alone.log_pred, rtol=1e-12)
    zs[0, 7, 0] = np.nan
    with pytest.raises(gpnoise.InputError, match="z: expected 3 series with one missing pattern"):
        paper_filters(two_axes, zs, times, [KERNEL, KERNEL], None, 1)
