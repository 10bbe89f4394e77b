"""Shared fixtures: seeded random systems, irregular times, missing data, independent oracles."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings

import gpnoise
from gpnoise.kernels import Exponential, Matern32, Matern52, White

# Under CI the property-based tests replay a fixed set of examples (a landing must not depend on
# the draw); run locally they explore new ones each time.
settings.register_profile("ci", derandomize=True, database=None)
if os.environ.get("CI"):
    settings.load_profile("ci")

#: Agreement demanded between exact methods (augmented vs dense conditioning).
EXACT_RTOL = 1e-8
EXACT_ATOL = 1e-8


def random_system(rng: np.random.Generator, n: int, m: int, num_steps: int, per_step: bool = False, kind: str = ""):
    """A random stable system with PD process noise.

    kind "constant": one discrete F and Q (for regular grids); per_step: discrete F and Q
    stacks; default: a ContinuousLinear with a random stable drift (Van Loan path),
    discretised on whatever gaps it meets.
    """

    def one_transition():
        a = rng.normal(size=(n, n))
        q, _ = np.linalg.qr(a)
        return 0.95 * q @ np.diag(rng.uniform(0.5, 1.0, n)) @ q.T + 0.05 * rng.normal(size=(n, n))

    def one_cov(scale):
        b = rng.normal(size=(n, n))
        return scale * (b @ b.T / n + 0.1 * np.eye(n))

    if per_step:
        F = np.stack([one_transition() for _ in range(num_steps - 1)])
        Q = np.stack([one_cov(0.05) for _ in range(num_steps - 1)])
    elif kind == "constant":
        F, Q = one_transition(), one_cov(0.05)
    else:
        skew, c = rng.normal(size=(n, n)), rng.normal(size=(n, n))
        drift = 0.3 * (skew - skew.T) - 0.1 * (c @ c.T / n + 0.5 * np.eye(n))  # stable: Re(eig) < 0
        return gpnoise.ContinuousLinear(
            A=drift, L=np.eye(n), Qc=one_cov(0.05), H=rng.normal(size=(m, n)), x0=rng.normal(size=n), P0=one_cov(1.0)
        )
    return gpnoise.LinearGaussian(F=F, H=rng.normal(size=(m, n)), Q=Q, x0=rng.normal(size=n), P0=one_cov(1.0))


def family_central_differences(fam, point: np.ndarray, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """d log p / d params of a family by central differences with steps 1e-6 of each parameter (P,)."""
    from gpnoise.fit.likelihood import family_log_likelihood

    numeric = np.empty(point.size)
    for i in range(point.size):
        step = 1e-6 * point[i]
        up, down = point.copy(), point.copy()
        up[i] += step
        down[i] -= step
        numeric[i] = (family_log_likelihood(fam, up, times, values, False)[0]
                      - family_log_likelihood(fam, down, times, values, False)[0]) / (2 * step)  # fmt: skip
    return numeric


def irregular_times(rng: np.random.Generator, num_steps: int) -> np.ndarray:
    return np.cumsum(rng.uniform(0.2, 1.8, num_steps))


def with_missing(rng: np.random.Generator, z: np.ndarray, fraction: float = 0.15) -> np.ndarray:
    z = z.copy()
    z[rng.uniform(size=z.shape) < fraction] = np.nan
    z[3] = np.nan  # always one fully missing step
    return z


def random_noise_kernels(rng: np.random.Generator, m: int):
    """One random Markovian kernel per axis, mixing families, with and without a white part."""
    choices = [
        lambda: Exponential(variance=rng.uniform(0.2, 1.0), lengthscale=rng.uniform(1.0, 5.0)),
        lambda: (
            Matern32(variance=rng.uniform(0.2, 1.0), lengthscale=rng.uniform(1.0, 5.0))
            + White(variance=rng.uniform(0.01, 0.1))
        ),
        lambda: Matern52(variance=rng.uniform(0.2, 1.0), lengthscale=rng.uniform(1.0, 5.0)),
        lambda: White(variance=rng.uniform(0.1, 1.0)),
    ]
    return [choices[int(rng.integers(len(choices)))]() for _ in range(m)]


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def pytest_collection_modifyitems(config, items):
    """A test marked short_chains samples chains too short to converge on purpose: its ConvergenceWarning is
    expected there, and only there (everywhere else an unconverged posterior fails the test)."""
    for item in items:
        if item.get_closest_marker("short_chains"):
            item.add_marker(pytest.mark.filterwarnings("ignore::gpnoise.errors.ConvergenceWarning"))


def pytest_sessionfinish(session, exitstatus):
    """Under CI a skipped test is a failed one: a missing oracle or dataset must not pass silently."""
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = reporter.stats.get("skipped", []) if reporter else []
    if os.environ.get("CI") and skipped and exitstatus == 0:
        reporter.write_line(f"CI: {len(skipped)} test(s) skipped; under CI every test must run", red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
