"""Kernel comparison: the table ArviZ gives, from ML-II plug-in or NUTS posteriors."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import numpy as np
import pytest

import gpnoise
from gpnoise import InputError
from gpnoise._compiled import compiled_version
from gpnoise.comparison import COLUMNS, lfo_ml2
from gpnoise.families import family
from gpnoise.fit.likelihood import family_log_likelihood
from gpnoise.fit.posterior import pointwise_log_likelihood
from gpnoise.kernels import Matern32, White


@pytest.fixture(scope="module")
def series():
    times = 0.2 * np.arange(300)
    return times, gpnoise.simulate.noise(Matern32(1.0, 1.5) + White(0.02), times, 2, rng=11)


def test_ml2_table_ranks_the_generating_family_over_white_and_exponential(series):
    times, values = series
    table = gpnoise.compare(values, times, ["white", "exponential+white", "matern32+white"], method="ml2")
    assert list(table.columns) == COLUMNS
    assert table.index[0] == "matern32+white"
    assert table.index[-1] == "white"
    assert table["weight"].sum() == pytest.approx(1.0)
    assert table.loc["matern32+white", "elpd_diff"] == 0.0
    fit = gpnoise.fit_ml2(values, times, "matern32+white")
    assert table.loc["matern32+white", "elpd"] == pytest.approx(fit.log_likelihood, rel=1e-9)
    assert (table["dse"].iloc[1:] > 0).all()


@pytest.mark.short_chains
@pytest.mark.slow
def test_nuts_table_comes_from_arviz_compare(series):
    times, values = series
    table = gpnoise.compare(
        values[:150], times[:150], ["white", "matern32+white"], method="nuts", draws=200, tune=200, random_seed=2
    )
    assert list(table.columns) == COLUMNS
    assert table.index[0] == "matern32+white"
    assert table.loc["white", "elpd_diff"] < -10 * table.loc["white", "dse"]


def test_exact_lfo_for_ml2_prefers_the_correlated_model(series):
    times, values = series
    elpd_matern, pointwise = lfo_ml2(values[:120], times[:120], "matern32+white", min_observations=100, refit_every=5)
    elpd_white, _ = lfo_ml2(values[:120], times[:120], "white", min_observations=100, refit_every=5)
    assert pointwise.shape == (20, 2)
    assert elpd_matern > elpd_white
    # Independently: with one fit (no refits), each score is a difference of dense log densities
    # under the ML-II fit on the first 100 points, log p(v_<=i) - log p(v_<i).
    from gpnoise.fit import dense_log_likelihood

    _, once = lfo_ml2(values[:110], times[:110], "matern32+white", min_observations=100, refit_every=1000)
    kernel = gpnoise.fit_ml2(values[:100], times[:100], "matern32+white").kernel
    for i in (100, 104, 109):
        upto = dense_log_likelihood(values[: i + 1], times[: i + 1], kernel).log_pred.sum(axis=0)
        before = dense_log_likelihood(values[:i], times[:i], kernel).log_pred.sum(axis=0)
        np.testing.assert_allclose(once[i - 100], upto - before, rtol=1e-8)


@pytest.mark.parametrize("name", ["scaled:matern32+white", "icm:matern32+white"])
def test_exact_lfo_takes_the_scaled_and_coregionalised_models(series, name):
    # It refused them before ("needs the number of axes"). With one fit, each cell's score is that fit's
    # one-step term there, from the dense reference (for the ICM, over the (T m) x (T m) covariance).
    from gpnoise.fit import dense_log_likelihood

    times, values = series
    _, once = lfo_ml2(values[:110], times[:110], name, min_observations=100, refit_every=1000)
    kernel = gpnoise.fit_ml2(values[:100], times[:100], name).kernel
    reference = dense_log_likelihood(values[:110], times[:110], kernel).log_pred[100:]
    np.testing.assert_allclose(once, reference, rtol=1e-8)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kernels": ["matern32"]}, "at least two"),
        ({"kernels": ["matern32", "matern32"]}, "each family may appear once"),
        ({"method": "waic"}, "method: expected one of ml2, map, nuts, laplace"),
    ],
)
def test_compare_rejects_bad_input(series, kwargs, message):
    times, values = series
    arguments = {"kernels": ["white", "matern32"], **kwargs}
    with pytest.raises(InputError, match=message):
        gpnoise.compare(values, times, **arguments)


@pytest.mark.parametrize("axes", ["shared", "scaled"])
def test_pointwise_draws_equal_one_likelihood_per_draw(series, axes):
    times, values = series
    values = values.copy()
    values[40:60, 1] = np.nan  # one axis missing for a while: its own group in the core
    fam = family("matern32+white", axes=axes, dims=2)
    draws = np.exp(np.random.default_rng(5).normal(0.0, 0.3, (3, len(fam.param_names))))
    named = {name: draws[:, i] for i, name in enumerate(fam.param_names)}
    out = pointwise_log_likelihood(fam, named, times, values)
    assert out.shape == (3, *values.shape)
    for s in range(3):
        _, _, log_pred = family_log_likelihood(fam, draws[s], times, values, with_grad=False)
        np.testing.assert_allclose(out[s], log_pred, rtol=1e-12, atol=1e-12)
    assert np.all(out[:, 40:60, 1] == 0.0) and np.all(out[:, :40, 1] != 0.0)


def test_compiled_functions_have_one_version_per_argument_type():
    # A literal constant (False, 0) passed from compiled code makes numba compile the whole callee
    # tree again for that constant; after the fits above no signature may carry one.
    from numba.core.registry import CPUDispatcher

    system = gpnoise.NonlinearSystem(f=lambda x, dt: x, h=lambda x: x, Q=np.eye(1), x0=[0.0], P0=[[1.0]])
    for method in ("ekf", "iekf", "ukf"):  # the nonlinear filters' compiled steps, whatever ran before here
        gpnoise.filter(system, np.ones((4, 1)), noise=Matern32(1.0, 1.0) + White(0.1), method=method)
    literal = [
        f"{module}.{name}{signature}"
        for module, value in list(sys.modules.items())
        if module.startswith("gpnoise")
        for name, dispatcher in vars(value).items()
        if isinstance(dispatcher, CPUDispatcher) and dispatcher.__module__ == module
        for signature in dispatcher.signatures
        if "Literal" in str(signature)
    ]
    compiled = sum(
        len(dispatcher.signatures)
        for module, value in list(sys.modules.items())
        if module.startswith("gpnoise")
        for dispatcher in vars(value).values()
        if isinstance(dispatcher, CPUDispatcher)
    )
    assert compiled > 0  # the module's fits ran compiled code in this process
    assert literal == []


_EVERY_BUILDER = """
import sys, numpy as np
from numba.core.caching import NullCache
from numba.core.registry import CPUDispatcher
import gpnoise
from gpnoise.filters import recursion
from gpnoise.families import builders, coregional
from gpnoise.statespace import matern
for code in range(-1, builders.QUASIPERIODIC_CODE + 1):
    params = np.full(builders.code_shape(code)[1] + 1, 0.7)
    for with_grad in (False, True):
        assert np.isfinite(builders.family_model(code, True, params, np.array([0.3, 1.1]), with_grad)[1]).all()
for codes in ((0,), (0, builders.SHO_CODE)):  # the coregionalised builders (ICM, LMC) on two axes
    size = sum(2 + 1 + builders.code_shape(code)[1] - 1 for code in codes) + 2
    for with_grad in (False, True):
        out = coregional.icm_model(codes, True, np.full(size, 0.7), 2, np.array([0.3, 1.1]), with_grad)
        assert np.isfinite(out[1]).all()
gpnoise.log_likelihood(np.ones((3, 2)), None, gpnoise.kernels.Matern32(1.0, 1.0) + gpnoise.kernels.White(0.1))
cached = {}
for module in [value for key, value in list(sys.modules.items()) if key.startswith("gpnoise")]:
    for name, value in vars(module).items():
        if isinstance(value, CPUDispatcher):
            for signature in value.signatures:
                if "Literal" in str(signature):
                    print(f"{name}{signature}")
            if not isinstance(value._cache, NullCache):
                cached[name] = value
shapes = ((0, 0, 0), (1, 1, 2), (0, 1, 0), (1, 1, 2, False))
versions = [*matern.NILPOTENT, *(recursion.compiled_recursion(*shape) for shape in shapes)]
for name, value in [*cached.items(), *((f.py_func.__qualname__, f) for f in versions)]:
    if len(value.signatures) > 1:  # versions of one cached function share one index (see compiled_version)
        print(f"{name} cached with {len(value.signatures)} signatures")
bases = [f._cache._impl.filename_base for f in versions]
if len(set(bases)) != len(bases):
    print("versions sharing cache files:", bases)
"""


@pytest.mark.slow
def test_every_family_builder_compiles_one_version_from_a_cold_cache(tmp_path):
    # A cached caller does not recompile its callees, so the literal-constant check above only sees
    # what this process compiled; here every builder compiles from an empty numba cache. No function
    # cached on disk has two signatures, and the recursion's and the Matern blocks' versions have cache
    # files of their own: versions sharing one index can be crossed by two processes compiling at once.
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    run = subprocess.run([sys.executable, "-c", _EVERY_BUILDER], env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split("\n") == [""], run.stdout
    # A new interpreter on that cache loads every one of them and compiles nothing (a closure whose cells held a
    # compiled function was keyed by that function's per-process id, and compiled again in every process).
    again = subprocess.run([sys.executable, "-c", _COUNT_COMPILES + _EVERY_BUILDER + _PRINT_COMPILES], env=env,
                           capture_output=True, text=True, timeout=900)  # fmt: skip
    assert again.returncode == 0, again.stderr[-2000:]
    assert again.stdout.split("\n") == ["compiled: ['counter_probe']", ""], again.stdout


def test_a_version_whose_closure_holds_a_compiled_function_is_refused():
    inner = numba.njit(lambda x: x)

    def outer(x):
        return inner(x)

    with pytest.raises(TypeError, match=r"outer holds the compiled function\(s\) \['inner'\] in its closure"):
        compiled_version(outer, "probe")


#: Records each function numba compiles (not those it loads from its cache).
_COUNT_COMPILES = """
import numba.core.dispatcher
compiled_names = []
_compile_extra = numba.core.dispatcher.compiler.compile_extra
def _counting(typingctx, targetctx, func, *args, **kwargs):
    compiled_names.append(func.__qualname__)
    return _compile_extra(typingctx, targetctx, func, *args, **kwargs)
numba.core.dispatcher.compiler.compile_extra = _counting
"""
_PRINT_COMPILES = """
@numba.njit(cache=False)
def counter_probe():  # compiled here, so that an empty list below means nothing else was, not a dead counter
    return 1
counter_probe()
print("compiled:", compiled_names)
"""
