"""One discretisation per kernel: the filter path (Kernel objects and their forms) and the fitting path (the
families' compiled builders) run the same closed forms, so a kernel gives the same (A, Q) on both; and every
form is exact at a zero gap. The forms' agreement with the matrix exponential is tested in test_kernels.py."""

from __future__ import annotations

import numpy as np
import pytest

from gpnoise.families.builders import PERIODIC_CODE, PERIODIC_HARMONICS, QUASIPERIODIC_CODE, family_model
from gpnoise.kernels import RBF, SHO, Cosine, Exponential, Matern32, Matern52, Periodic, White
from gpnoise.statespace.approximations import periodic_form
from gpnoise.statespace.form import kronecker, matern_form

#: (family code, the Matern factor) of the families a Matern times a cosine.
ROTATING = {4: Exponential, 5: Matern32}


def gaps_for(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([[0.0, 1e-9, 1e-4], rng.uniform(0.0, 6.0, 40), [60.0, 1e4]])


@pytest.mark.parametrize("code", sorted(ROTATING))
@pytest.mark.parametrize("cosine_first", [False, True])
def test_a_kernel_times_a_cosine_is_discretised_as_its_family_is(code, cosine_first, rng):
    """Matern-1/2 or -3/2 times a cosine, built from kernel objects in either order, gives the family builder's
    A and Q to the last bit: both are the Matern closed form rotated (before, the objects went through the
    general series, within 1e-12 of the closed form)."""
    for _ in range(5):
        variance, lengthscale, period = rng.uniform(0.2, 3.0, 3)
        matern, cosine = ROTATING[code](variance, lengthscale), Cosine(period)
        kernel = cosine * matern if cosine_first else matern * cosine
        gaps = gaps_for(rng)
        transition, process_cov = kernel.state_space().transition(gaps)
        built = family_model(code, False, np.array([variance, lengthscale, period]), gaps, False)
        np.testing.assert_array_equal(transition, built.transition[0])
        np.testing.assert_array_equal(process_cov, built.process_cov[0])


def test_the_periodic_form_is_discretised_as_its_family_is(rng):
    """The periodic kernel's resonators (the filter's form) and the periodic family's builder: the same
    rotations, to the last bit."""
    for _ in range(5):
        variance, gamma, period = rng.uniform(0.2, 3.0, 3)
        gaps = gaps_for(rng)
        form = periodic_form(variance, gamma, period, PERIODIC_HARMONICS)
        transition, process_cov = form.transition(gaps)
        built = family_model(PERIODIC_CODE, False, np.array([variance, gamma, period]), gaps, False)
        np.testing.assert_array_equal(transition, built.transition[0])
        np.testing.assert_array_equal(process_cov, built.process_cov[0])
        np.testing.assert_array_equal(form.stationary_cov, built.prior_cov[0])


def test_the_quasi_periodic_product_matches_its_family(rng):
    """Periodic times exponential from forms (the decay by the Matern closed form, exp(-lambda dt)) and the
    quasi-periodic builder (exp(-dt / l)): the same rotations, equal to rounding."""
    for _ in range(5):
        variance, gamma, period, lengthscale = rng.uniform(0.2, 3.0, 4)
        gaps = gaps_for(rng)
        form = kronecker(periodic_form(variance, gamma, period, PERIODIC_HARMONICS), matern_form(0, 1.0, lengthscale))
        transition, process_cov = form.transition(gaps)
        built = family_model(QUASIPERIODIC_CODE, False, np.array([variance, gamma, period, lengthscale]), gaps, False)
        np.testing.assert_allclose(transition, built.transition[0], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(process_cov, built.process_cov[0], rtol=1e-12, atol=1e-15 * variance)


ZERO_GAP_KERNELS = [
    Exponential(1.3, 0.7),
    Matern32(1.3, 0.7),
    Matern52(0.4, 2.0),
    SHO(1.0, 2.0, 0.3),
    SHO(1.0, 2.0, 0.5),
    SHO(1.0, 2.0, 8.0),
    Matern32(1.0, 1.0) * Cosine(0.7),
    Cosine(0.7) * Exponential(1.0, 1.0),
    Periodic(1.0, 1.0, 2.0),
    Periodic(1.0, 1.0, 2.0) * Matern32(1.0, 3.0),
    RBF(1.0, 1.0),
    Matern52(1.0, 1.0) + SHO(1.0, 1.0, 1.0) + White(0.1),
]


@pytest.mark.parametrize("kernel", ZERO_GAP_KERNELS, ids=repr)
def test_every_form_is_the_identity_at_a_zero_gap(kernel):
    """No time passes: A = I and Q = 0 exactly (the Matern moments and the SHO's closed form divided by the
    gap, giving NaN, before)."""
    transition, process_cov = kernel.state_space().transition(np.array([0.0, 0.5]))
    np.testing.assert_array_equal(transition[0], np.eye(transition.shape[1]))
    np.testing.assert_array_equal(process_cov[0], 0.0)
    assert np.isfinite(process_cov[1]).all()


@pytest.mark.parametrize("code", range(-1, QUASIPERIODIC_CODE + 1))
def test_every_family_builder_is_the_identity_at_a_zero_gap(code):
    from gpnoise.families.builders import code_shape

    params = np.full(code_shape(code)[1], 0.9)
    for with_grad in (False, True):
        built = family_model(code, False, params, np.array([0.0, 0.5]), with_grad)
        d = built.transition.shape[-1]
        np.testing.assert_array_equal(built.transition[0, 0], np.eye(d))
        np.testing.assert_array_equal(built.process_cov[0, 0], 0.0)
        if with_grad:  # nothing moves over no time, whatever the parameters
            np.testing.assert_array_equal(built.d_transition[0, :, 0], 0.0)
            np.testing.assert_array_equal(built.d_process_cov[0, :, 0], 0.0)
