"""Batched simulation: many series of one kernel from one recursion, the same numbers as one series at a time."""

from __future__ import annotations

import numpy as np
import pytest

import gpnoise
from gpnoise.errors import InputError
from gpnoise.families import family
from gpnoise.fit.checks import simulate_from_fit
from gpnoise.fit.ml2 import fit_ml2
from gpnoise.kernels import LMC, SHO, Coregional, Exponential, Matern32, White

B3 = np.array([[2.0, 0.3, -0.5], [0.3, 1.2, -0.1], [-0.5, -0.1, 0.4]])
TIMES = np.cumsum(np.random.default_rng(3).uniform(0.02, 0.05, 120))
KERNELS = {
    "matern32+white": Matern32(1.0, 0.3) + White(0.1),
    "sho": SHO(1.0, 6.0, 2.0),
    "rbf (approximate form)": family("rbf+white").kernel({"variance": 1.0, "lengthscale": 0.4, "white_variance": 0.1}),
    "rational quadratic+white (dense)": family("rationalquadratic+white").kernel(
        {"variance": 1.0, "lengthscale": 0.4, "alpha": 2.0, "white_variance": 0.1}
    ),
}


def one_series_reference(kernel, times, axes, rng):
    """One series drawn step by step, the normals in the documented order: initial state, each step's
    process noise, the white part (a Cholesky factor's product for a kernel without a state-space form)."""
    if not kernel.has_state_space:
        chol = np.linalg.cholesky(kernel.gram(times))
        return chol @ rng.standard_normal((times.size, axes))
    form = kernel.state_space()
    transition, process = form.transition(np.diff(times))

    def root(cov):
        values, vectors = np.linalg.eigh(cov)
        return vectors * np.sqrt(np.clip(values, 0.0, None))

    state = root(form.stationary_cov) @ rng.standard_normal((form.dim, axes))
    out = [form.observation @ state]
    for k in range(times.size - 1):
        state = transition[k] @ state + root(process[k]) @ rng.standard_normal((form.dim, axes))
        out.append(form.observation @ state)
    return np.array(out) + np.sqrt(form.white_variance) * rng.standard_normal((times.size, axes))


@pytest.mark.parametrize("name", list(KERNELS))
def test_noise_draws_are_the_series_drawn_one_at_a_time(name):
    kernel = KERNELS[name]
    rng = np.random.default_rng(7)
    expected = np.stack([one_series_reference(kernel, TIMES, 2, rng) for _ in range(5)])
    batch = gpnoise.simulate.noise_draws(kernel, TIMES, 5, 2, rng=7)
    assert batch.shape == (5, TIMES.size, 2)
    np.testing.assert_allclose(batch, expected, rtol=0, atol=1e-12)
    assert np.array_equal(gpnoise.simulate.noise(kernel, TIMES, 2, rng=7), batch[0])


def test_noise_draws_have_the_kernel_covariance():
    """Over many draws of one batch the empirical covariance matches the Gram matrix within five Monte
    Carlo standard errors (and the Gram is far above them: the check is sharp)."""
    kernel, times, count = KERNELS["sho"], np.array([0.0, 0.1, 0.25, 0.7]), 20000
    draws = gpnoise.simulate.noise_draws(kernel, times, count, 1, rng=11)[:, :, 0]
    gram = kernel.gram(times)
    standard_error = np.sqrt((np.outer(np.diag(gram), np.diag(gram)) + gram**2) / count)
    assert np.max(np.abs(draws.T @ draws / count - gram) / standard_error) < 5.0
    assert np.max(np.abs(gram)) > 10 * np.max(standard_error)


def test_axes_noise_draws_are_each_axis_in_turn():
    kernels = [Exponential(1.0, 0.3) + White(0.1), Exponential(4.0, 0.3) + White(0.2), Exponential(0.5, 0.3)]
    rng = np.random.default_rng(5)
    expected = np.stack([np.column_stack([one_series_reference(k, TIMES, 1, rng)[:, 0] for k in kernels])
                         for _ in range(4)])  # fmt: skip
    np.testing.assert_allclose(gpnoise.simulate.axes_noise_draws(kernels, TIMES, 4, rng=5), expected, rtol=0,
                               atol=1e-12)  # fmt: skip


@pytest.mark.parametrize(
    "model",
    [Coregional(Exponential(1.0, 0.5) + White(0.1), B3, [0.2, 0.0, 0.05]),
     LMC([Coregional(Exponential(1.0, 0.5), B3), Coregional(SHO(1.0, 5.0, 3.0), np.diag([0.5, 0.2, 0.1]), [0.1] * 3)])],
    ids=["icm", "lmc"],
)  # fmt: skip
def test_coregional_noise_draws_are_the_series_drawn_one_at_a_time(model):
    rng = np.random.default_rng(2)
    expected = np.stack([coregional_reference(model, TIMES, rng) for _ in range(4)])
    batch = gpnoise.simulate.coregional_noise_draws(model, TIMES, 4, rng=2)
    np.testing.assert_allclose(batch, expected, rtol=0, atol=1e-12)
    rng = np.random.default_rng(2)
    assert np.array_equal(np.stack([gpnoise.simulate.coregional_noise(model, TIMES, rng) for _ in range(4)]), batch)


def coregional_reference(model, times, rng):
    """One coregionalised series, term by term: m copies of the base kernel mixed by a root of B, plus white."""
    total = 0.0
    for term in model.terms if isinstance(model, LMC) else [model]:
        copies = one_series_reference(term.kernel, times, term.axes, rng)
        values, vectors = np.linalg.eigh(term.B)
        root = vectors * np.sqrt(np.clip(values, 0.0, None))
        total = total + copies @ root.T + np.sqrt(term.white) * rng.standard_normal(copies.shape)
    return total


@pytest.mark.parametrize("name", ["exponential+white", "scaled:exponential+white", "icm:exponential+white"])
def test_a_plug_in_fit_simulates_its_series_as_one_at_a_time(name):
    """simulate_from_fit of an ML-II fit (every series under one kernel) runs one batched recursion: the
    same numbers as drawing the series one after another from the fit's kernel."""
    values = gpnoise.simulate.coregional_noise(Coregional(Exponential(1.0, 0.4) + White(0.05), B3), TIMES, rng=1)
    fit = fit_ml2(values, TIMES, name)
    fam, rng = family(name, dims=3), np.random.default_rng(4)
    params = dict(fit.params)
    if fam.coregional:
        expected = [coregional_reference(fam.kernels(params), TIMES, rng) for _ in range(6)]
    elif fam.scaled:
        expected = [np.column_stack([one_series_reference(fam.kernel(params, a), TIMES, 1, rng)[:, 0]
                                     for a in range(3)]) for _ in range(6)]  # fmt: skip
    else:
        expected = [one_series_reference(fam.kernel(params), TIMES, 3, rng) for _ in range(6)]
    np.testing.assert_allclose(simulate_from_fit(fit, TIMES, 3, 6, rng=4), np.stack(expected), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "call, message",
    [(lambda: gpnoise.simulate.noise_draws(Exponential(), TIMES, 0), "num: expected an integer >= 1, got 0"),
     (lambda: gpnoise.simulate.noise_draws("exponential", TIMES, 2), "kernel: expected a gpnoise Kernel"),
     (lambda: gpnoise.simulate.axes_noise_draws([], TIMES, 2), "kernels: expected a non-empty sequence"),
     (lambda: gpnoise.simulate.coregional_noise_draws(Exponential(), TIMES, 2), "model: expected a gpnoise Coregional"),
     (lambda: gpnoise.simulate.noise_draws(Exponential(), [0.0, 0.0], 2), "t")],
)  # fmt: skip
def test_batched_simulation_names_bad_input(call, message):
    with pytest.raises(InputError, match=message):
        call()
