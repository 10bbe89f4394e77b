"""The paper's rules for its window N (Section 4): k_min from the kernel, p_max from the filtered covariance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize

import gpnoise
from gpnoise import InputError
from gpnoise.filters.windows import correlation_window
from gpnoise.kernels import Cosine, Exponential, Matern32, White


def _brute_force_window(kernels, times, k_min):
    """The smallest N such that every pair (t, j <= t - N) has |k(t_t - t_j) / k(0)| < k_min: all pairs, O(T^2)."""
    lags = times[:, None] - times[None, :]
    steps = np.subtract.outer(np.arange(times.size), np.arange(times.size))  # t - j
    strong = np.zeros(lags.shape, dtype=bool)
    for kernel in kernels:
        strong |= np.abs(kernel(np.abs(lags))) / kernel.variance_at_zero >= k_min
    strong &= steps >= 1
    return int(steps[strong].max()) + 1 if strong.any() else 1


@pytest.mark.parametrize("k_min", [0.5, 0.1, 0.01])
def test_k_min_gives_the_window_by_hand_for_exponential_and_matern32(k_min):
    dt, lengthscale, variance, white = 0.1, 1.3, 0.04, 0.002
    times = dt * np.arange(400)
    # Exponential: rho(tau) = exp(-tau / l) < k_min from tau > l ln(1 / k_min): N = floor(l ln(1 / k_min) / dt) + 1
    tau = lengthscale * math.log(1.0 / k_min)
    assert correlation_window([Exponential(1.0, lengthscale)], times, k_min) == math.floor(tau / dt) + 1
    # Matern-3/2 with a white part: rho(tau) = v / (v + w) (1 + x) exp(-x), x = sqrt(3) tau / l
    share = variance / (variance + white)
    x = scipy.optimize.brentq(lambda x: share * (1.0 + x) * math.exp(-x) - k_min, 0.0, 100.0)
    tau = x * lengthscale / math.sqrt(3.0)
    noise = Matern32(variance, lengthscale) + White(white)
    assert correlation_window([noise], times, k_min) == math.floor(tau / dt) + 1


def test_k_min_bounds_every_neglected_lag_on_irregular_grids_and_for_oscillating_kernels(rng):
    """On irregular times the rule's N is the smallest for which every pair of steps the window leaves out
    correlates less than k_min, for kernels that decay monotonically; with a damped cosine (whose correlation dips
    below k_min and rises again) it bounds every lag from the shortest one left out, so it leaves out no
    strong pair (and on a regular grid, where those lags are the pairs', it is again the smallest)."""
    times = np.cumsum(rng.uniform(0.02, 0.3, 300))
    for kernels in ([Matern32(1.0, 0.8)], [Exponential(0.5, 0.5) + White(0.1), Matern32(1.0, 3.0)]):
        for k_min in (0.3, 0.05):
            assert correlation_window(kernels, times, k_min) == _brute_force_window(kernels, times, k_min)
    damped = [Exponential(1.0, 8.0) * Cosine(period=6.0)]
    for k_min in (0.3, 0.05):
        assert correlation_window(damped, times, k_min) >= _brute_force_window(damped, times, k_min) > 1
    regular = 0.5 * np.arange(200)
    for k_min in (0.3, 0.05):
        assert correlation_window(damped, regular, k_min) == _brute_force_window(damped, regular, k_min)


def test_k_min_edge_cases():
    times = np.arange(50.0)
    assert correlation_window([White(1.0)], times, 0.1) == 1  # no correlation: the white Kalman filter
    assert correlation_window([Matern32(1.0, 1e4)], times, 0.1) == 50  # correlated beyond the series: all of it
    assert correlation_window([Matern32(1.0, 1.0)], np.zeros(1), 0.1) == 1


@pytest.fixture(scope="module")
def moving():
    t = 0.1 * np.arange(300)
    system = gpnoise.constant_velocity(accel_var=0.1)
    noise = Matern32(0.04, 1.0) + White(1e-3)
    return system, noise, t, gpnoise.simulate.trajectory(system, t, noise, rng=3).z


@pytest.mark.parametrize("method", ["paper", "paper_conditioned", "ar"])
def test_window_auto_with_k_min_runs_the_filter_of_that_window(moving, method):
    system, noise, t, z = moving
    chosen = gpnoise.filter(system, z, t, noise=noise, method=method, window="auto", k_min=0.05)
    assert chosen.window == correlation_window([noise], t, 0.05) > 1
    fixed = gpnoise.filter(system, z, t, noise=noise, method=method, window=chosen.window)
    assert fixed.window == chosen.window
    for name in ("mean", "cov", "log_pred"):
        np.testing.assert_array_equal(getattr(chosen, name), getattr(fixed, name))


@pytest.mark.parametrize("method", ["paper", "paper_conditioned"])
def test_p_max_grows_the_history_until_the_covariance_falls_below_it(moving, method):
    system, noise, t, z = moving
    full = gpnoise.filter(system, z, t, noise=noise, method=method)
    assert full.window is None
    threshold = 0.5 * (full.cov[0, 0, 0] + full.cov[-1, 0, 0])
    first = int(np.argmax(full.cov[:, 0, 0] < threshold))  # the step the full history first gets there
    chosen = gpnoise.filter(system, z, t, noise=noise, method=method, window="auto", p_max=[threshold, np.inf])
    assert chosen.window == first + 1 > 2
    # until then the full history; after it a window of the length reached: the fixed window N's filter, exactly
    fixed = gpnoise.filter(system, z, t, noise=noise, method=method, window=chosen.window)
    for name in ("mean", "cov", "log_pred"):
        np.testing.assert_array_equal(getattr(chosen, name), getattr(fixed, name))
    np.testing.assert_array_equal(chosen.mean[: first + 1], full.mean[: first + 1])
    never = gpnoise.filter(system, z, t, noise=noise, method=method, window="auto", p_max=1e-9)
    assert never.window is None
    np.testing.assert_array_equal(never.mean, full.mean)


def test_the_result_reports_the_window(moving):
    system, noise, t, z = moving
    assert gpnoise.filter(system, z, t, noise=noise, method="paper", window=4).window == 4
    assert gpnoise.filter(system, z, t, noise=noise, method="ar", window=3).window == 3
    assert gpnoise.filter(system, z, t, noise=noise).window is None
    chunks = list(gpnoise.filters.api.filter_chunks(system, z, t, noise, "ar", 3, chunk=100))
    assert [piece.window for _, piece in chunks] == [3, 3, 3]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"window": "auto"}, "window: 'auto' needs exactly one of k_min"),
        ({"window": "auto", "k_min": 0.1, "p_max": 1.0}, "window: 'auto' needs exactly one of k_min"),
        ({"window": "auto", "k_min": 1.5}, "k_min: expected a correlation in (0, 1), got 1.5"),
        ({"window": "auto", "k_min": "0.1"}, "k_min: expected a correlation in (0, 1)"),
        ({"window": "auto", "p_max": [1.0, 2.0, 3.0]}, "p_max: expected a variance or 2 of them"),
        ({"window": "auto", "p_max": -1.0}, "p_max: expected positive variances"),
        ({"window": "auto", "p_max": float("nan")}, "p_max: expected positive variances"),
        ({"window": 5, "k_min": 0.1}, "window: k_min and p_max go with window='auto', not with window=5"),
        ({"k_min": 0.1}, "window: k_min and p_max choose the window of window='auto'"),
        ({"window": "wide"}, "window: expected an integer N >= 1 or 'auto'"),
        ({"method": "ar", "window": "auto", "p_max": 1.0}, "p_max: the covariance rule grows the paper filter's"),
        ({"method": "augmented", "window": "auto", "k_min": 0.1}, "window: only the 'paper'"),
    ],
)
def test_bad_window_rules_get_one_line_errors(moving, options, message):
    system, noise, t, z = moving
    options = {"method": "paper", **options}
    with pytest.raises(InputError) as error:
        gpnoise.filter(system, z, t, noise=noise, **options)
    assert str(error.value).startswith(message) and "\n" not in str(error.value)


def test_filter_draws_and_chunks_refuse_the_rules(moving):
    system, noise, t, z = moving
    with pytest.raises(InputError, match="filter_chunks takes an integer N"):
        list(gpnoise.filters.api.filter_chunks(system, z, t, noise, "paper", "auto"))


def test_the_paper_example_rows_use_the_rules_windows():
    """The window-rule table of the paper's example (python -m gpnoise.apps.experiments): k_min = 0.1 on
    Matern-3/2 with l = 5 and no white part is N = 12 by hand ((1 + x) e^-x = 0.1 at x = 3.890, tau = x l /
    sqrt(3) = 11.23 steps), and each p_max row's N is the first step whose full-history variance is below it."""
    from gpnoise.apps.experiments import paper_system, window_rule_filters

    x = scipy.optimize.brentq(lambda x: (1.0 + x) * math.exp(-x) - 0.1, 0.0, 50.0)
    rows = dict((label, window) for label, _, window in window_rule_filters(p_maxes=(0.2,)))
    assert rows["paper k_min=0.1 (N=12)"] == math.floor(x * 5.0 / math.sqrt(3.0)) + 1 == 12
    t = np.arange(100.0)
    z = gpnoise.simulate.trajectory(paper_system(), t, Matern32(1.0, 5.0), rng=0).z
    full = gpnoise.filter(paper_system(), z, t, noise=Matern32(1.0, 5.0), method="paper")
    first = int(np.argmax(full.cov[:, 0, 0] < 0.2))
    assert rows[f"paper p_max=0.2 (N={first + 1})"] == first + 1
