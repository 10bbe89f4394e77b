"""Bad input, second pass: what a careless new user still broke, each case named, and fuzzers that keep it fixed.

The cases of the second reliability issue are tested one by one (the API's InputError, the command line's one
line and exit 2, or a correct finite answer where the input is legitimate); then property-based tests generate
their kinds (extreme time scales, huge counts, malformed kernel names, nested config values, special files as
outputs) across the public entry points and every subcommand.

Under CI (``CI`` set) hypothesis replays a fixed set of examples (tests/conftest.py). A longer exploratory run
multiplies every fuzzer's examples: ``GPNOISE_FUZZ_SCALE=20 pytest tests/test_bad_input.py`` (CONTRIBUTING.md).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import stat
import threading
import warnings
from pathlib import Path

import numpy as np
import pymc  # noqa: F401  (imported before any fuzzer: importing it raises the recursion limit, which hypothesis flags)
import pytest
import scipy.stats
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gpnoise
from gpnoise.apps.cli import main
from gpnoise.data import read_noise_csv, write_noise_csv
from gpnoise.errors import CostWarning, InputError, LengthscaleWarning
from gpnoise.families import family
from gpnoise.kernels import RBF, Exponential, Matern32, Matern52, White
from gpnoise.kernels.base import Product, Scaled, Sum

#: Every fuzzer's examples times this (1 in the suite; more for an exploratory run).
SCALE = int(os.environ.get("GPNOISE_FUZZ_SCALE", "1"))


def examples(count: int) -> int:
    return count * SCALE


def _cli(args, capsys) -> tuple[int, str, str]:
    """The command line in this process, its warnings shown as it shows them to a user (one prefixed line each),
    not raised as the suite's errors."""
    capsys.readouterr()  # what an earlier example left unread is not this run's
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        try:
            code = main([str(a) for a in args])
        except SystemExit as stop:
            code = stop.code
    out, err = capsys.readouterr()
    return code, out, err


def _one_line(code: int, err: str, fragment: str = "") -> None:
    """Exit 2 and one error line, the last, naming ``fragment`` (before it at most the command's own progress
    and prefixed warnings), never a traceback."""
    assert code == 2, err
    lines = err.strip().splitlines()
    assert [line for line in lines if ": error: " in line] == lines[-1:], err
    assert lines[-1].startswith("gpnoise ") and "Traceback" not in err and fragment in lines[-1], err


def _clean(call):
    """Run ``call``: its answer, or None after an InputError of one line (anything else fails the test)."""
    try:
        return call()
    except InputError as error:
        assert "\n" not in str(error), str(error)
        return None


@pytest.fixture
def series(tmp_path):
    t = 0.1 * np.arange(120)
    v = gpnoise.simulate.noise(Matern32(1.0, 1.0) + White(0.01), t, 2, rng=1)
    path = tmp_path / "good.csv"
    write_noise_csv(path, t, v, ("x", "y"))
    return path, t, v


# --- the API cases, one by one ----------------------------------------------------------

T = np.arange(100.0)
Z = np.random.default_rng(0).normal(size=(100, 1))

API_CASES = [
    ("13 restarts", lambda: gpnoise.fit_ml2(Z, T, "white", restarts=1000), "restarts: expected an integer from 1 to"),
    ("4 restarts", lambda: gpnoise.fit_ml2(Z, T, "white", restarts=10**20), "restarts: expected an integer from 1 to"),
    ("13 huge t", lambda: gpnoise.fit_ml2(Z, T * 1e300), "t: the fitted matern32 is outside"),
    ("13 tiny t", lambda: gpnoise.fit_ml2(Z, T * 1e-300), "t: the fitted matern32 is outside"),
    ("jerk at 1e-100", lambda: gpnoise.fit_ml2(Z, T * 1e-100, "matern32", system="constant_acceleration"),
     "jerk_var of matern32 is outside double precision"),
    ("14 prior int", lambda: gpnoise.fit_map(Z, T, "white", priors={"variance": 5}), "priors: variance must be a"),
    ("14 prior list", lambda: gpnoise.fit_map(Z, T, "white", priors=[1, 2]), "priors: expected a dict"),
    ("15 compare kw", lambda: gpnoise.compare(Z, T, ["white", "exponential"], foo=1),
     "compare: unknown keyword argument(s) foo"),
    ("15 compare nuts kw", lambda: gpnoise.compare(Z, T, ["white", "exponential"], method="nuts", restarts=2),
     "compare: unknown keyword argument(s) restarts"),
    ("16 chunk -5", lambda: _draws(chunk_size=-5), "chunk_size: expected an integer >= 1, got -5"),
    ("16 chunk 0", lambda: _draws(chunk_size=0), "chunk_size: expected an integer >= 1, got 0"),
    ("16 chunk bool", lambda: _draws(chunk_size=True), "chunk_size: expected an integer >= 1, got True"),
    ("16 seed -1", lambda: _draws(random_seed=-1), "random_seed: expected a seed"),
    ("16 unknown param", lambda: _draws(params={**DRAWS, "foo": np.ones(3)}), "has no parameter foo"),
    ("17 Sum()", lambda: Sum(()), "Sum: needs at least one term"),
    ("17 Sum(1, 2)", lambda: Sum((1, 2)), "Sum: terms[0] must be a Kernel, got int 1"),
    ("17 Product(None)", lambda: Product(None, White(1.0)), "Product: left must be a Kernel, got NoneType"),
    ("17 Scaled('x')", lambda: Scaled(2.0, "x"), "Scaled: base must be a Kernel, got str"),
    ("18 read None", lambda: gpnoise.data.read_noise_csv(None), "path: expected a file path"),
    ("18 read 5", lambda: gpnoise.data.read_noise_csv(5), "path: expected a file path"),
    ("18 read bytes", lambda: gpnoise.data.read_noise_csv(b"good.csv"), "path: expected a file path"),
    ("18 trajectory None", lambda: gpnoise.data.read_trajectory(None), "path: expected a file path"),
    ("19 write shape", lambda: write_noise_csv("never.csv", T[:50], np.zeros((30, 1))), "v: expected shape (50, m)"),
    ("19 write order", lambda: write_noise_csv("never.csv", T[::-1], np.zeros(100)), "t: times must be strictly"),
    ("19 write names", lambda: write_noise_csv("never.csv", T, np.zeros((100, 2)), ("x",)), "axes: expected 2"),
    ("19 write t name", lambda: write_noise_csv("never.csv", T, np.zeros((100, 1)), ("t",)), "appears twice"),
    ("21 axes", lambda: gpnoise.simulate.noise(Matern32(1.0, 1.0), T, axes=10**12), "simulating noise: 1 series"),
    ("21 dims", lambda: gpnoise.constant_velocity(None, 1.0, dims=10**6), "motion model over 1000000 axes"),
    ("20 dense", lambda: gpnoise.simulate.noise(RBF(1.0, 1.0), np.arange(50000.0)), "(dense: no state-space form)"),
    ("20 draws", lambda: gpnoise.simulate.noise_draws(Matern32(1.0, 1.0), T, 10**12),
     "simulating noise: 1000000000000 series"),
    ("11 bool matrix", lambda: gpnoise.LinearGaussian(F=[[True, 0], [0, 1]], H=np.eye(2), Q=np.eye(2),
                                                      x0=np.zeros(2), P0=np.eye(2)), "F: expected real numbers"),
    ("10 empty axis", lambda: gpnoise.fit_ml2(np.c_[Z, np.full(100, np.nan)], T, "white"),
     "v: axis 1 (counting from 0) has no observed value"),
    ("8 prefixes", lambda: family("icm:scaled:matern32", dims=2), "repeats or combines the axis prefixes"),
    ("8 dense twice", lambda: family("dense:dense:rbf", dims=1), "repeats 'dense:'"),
    ("kernel type", lambda: family({"a": 1}), "kernel: expected a family name"),
]  # fmt: skip

DRAWS = {"variance": np.ones(3), "lengthscale": np.ones(3)}


def _draws(params=None, **kwargs):
    return gpnoise.filter_draws(gpnoise.random_walk(0.1), Z[:40], T[:40], "matern32", params or DRAWS, **kwargs)


@pytest.mark.parametrize(("label", "call", "fragment"), API_CASES, ids=[case[0] for case in API_CASES])
def test_each_api_case_is_one_input_error_naming_the_argument(monkeypatch, label, call, fragment):
    monkeypatch.setenv("GPNOISE_MEMORY_LIMIT", "4G")  # the size checks refuse before allocating, on any machine
    with pytest.raises(InputError) as caught:
        call()
    assert fragment in str(caught.value) and "\n" not in str(caught.value), str(caught.value)
    assert not Path("never.csv").exists()


@pytest.mark.parametrize("scale", [1e300, 1e-301])
def test_extreme_time_scales_fit_white_noise_exactly_as_at_unit_scale(scale):
    """The fit is unit-free: the times' scale changes no number of a white fit (the units are powers of two)."""
    unit = gpnoise.fit_ml2(Z, T, "white")
    scaled = gpnoise.fit_ml2(Z, T * scale, "white")
    assert dict(scaled.params) == dict(unit.params) and scaled.log_likelihood == unit.log_likelihood


@pytest.mark.parametrize("kernel", [Matern32(1.3, 1.0), Matern52(1.3, 2.0), Exponential(1.3, 0.5),
                                    Matern32(1.0, 1.0) + White(0.3)])  # fmt: skip
@pytest.mark.parametrize("scale", [1e3, 1e200, 1e300])
def test_gaps_far_beyond_the_lengthscale_give_independent_values(kernel, scale):
    """Past exp(-lam dt) = 0 the values are independent: the likelihood is the product of the marginals exactly
    (scipy as the oracle), where the closed form's dt^k once overflowed into NaN."""
    got = gpnoise.log_likelihood(Z, T * scale, kernel)
    expected = scipy.stats.norm(0.0, math.sqrt(kernel.variance_at_zero)).logpdf(Z).sum()
    assert got.total == pytest.approx(expected, rel=1e-12)


def test_time_scale_beyond_a_kernel_object_names_t_after_an_otherwise_correct_fit():
    with pytest.raises(InputError, match=r"^t: the fitted matern32\+white is outside what a kernel object holds"):
        gpnoise.fit_ml2(Z, T * 1e-301, "matern32+white")


# --- the command-line cases ----------------------------------------------------------------


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_cli_cases_are_one_line_exit_2(tmp_path, capsys, series):
    good, t, v = series
    white = ["--kernel", "white", "--param", "variance=1"]
    huge = tmp_path / "huge.csv"
    write_noise_csv(huge, T * 1e299, Z, ("x",))
    columns = tmp_path / "column.csv"
    write_noise_csv(columns, t, np.c_[v[:, 0], np.full(t.size, np.nan)], ("x", "y"))
    empty = tmp_path / "empty.csv"
    write_noise_csv(empty, t, np.full((t.size, 1), np.nan), ("x",))
    binary = tmp_path / "binary.csv"
    binary.write_bytes(bytes(range(256)) * 4)
    notnc = _write(tmp_path / "notnc.nc", "hello " * 1000)
    cases = [
        (["filter", good, "--config", _write(tmp_path / "m.toml", "[system]\nmodel = {a = 1}\n"), *white,
          "-o", tmp_path / "o.csv"], "system: unknown model {'a': 1}"),
        (["filter", good, "--config", _write(tmp_path / "k.toml", "[noise]\nkernel = [1, 2]\n"), "-o",
          tmp_path / "o.csv"], "kernel: expected a family name"),
        (["filter", good, "--config", _write(tmp_path / "b.json", json.dumps({"system": {
            "model": "matrices", "F": [[True, 0], [0, 1]], "H": [[1, 0], [0, 1]], "Q": [[1, 0], [0, 1]],
            "x0": [0, 0], "P0": [[1, 0], [0, 1]]}})), *white, "-o", tmp_path / "o.csv"], "F: expected real numbers"),
        (["fit-many", good, "--kernels", "white", "--scheduler", "serial", "-o", binary], "is not a fit-many table"),
        (["fit", good, "--restarts", "1000"], "restarts: expected an integer from 1 to 25"),
        (["fit", good, "--restarts", "99999999999999999999"], "restarts: expected an integer from 1 to 25"),
        (["fit", good, "--kernel", "scaled:scaled:exp"], "repeats or combines the axis prefixes"),
        (["fit", good, "--kernel", "icm:scaled:matern32"], "repeats or combines the axis prefixes"),
        (["fit", good, "--kernel", "icm:icm:matern32"], "repeats or combines the axis prefixes"),
        (["fit", good, "--kernel", "scaled:icm:matern32"], "repeats or combines the axis prefixes"),
        (["fit", columns], "column 'y' has no observed value"),
        (["compare", columns], "column 'y' has no observed value"),
        (["filter", empty, *white, "-o", tmp_path / "o.csv"], "no observed value in any column"),
        (["fit", good, "--method", "nuts", "--out", tmp_path / "nodir" / "p.nc"], "the folder"),
        (["filter", good, *white, "-o", tmp_path / "nodir" / "o.csv"], "does not exist"),
        (["fit", good, "--method", "map", "--prior", notnc], "is not a posterior NetCDF file"),
        (["fit", huge, "--kernel", "matern32", "--json"], "t: the fitted matern32 is outside"),
        (["demo", "--out", tmp_path / "demo", "--seeds", "99999999999999999999"], "give fewer --seeds"),
    ]  # fmt: skip
    for args, fragment in cases:
        code, _, err = _cli(args, capsys)
        _one_line(code, err, fragment)
    assert not (tmp_path / "o.csv").exists() and binary.read_bytes() == bytes(range(256)) * 4
    code, out, err = _cli(["fit", huge, "--kernel", "white", "--json"], capsys)  # legitimate: a finite answer
    assert code == 0 and json.loads(out)["params"]["variance"] == gpnoise.fit_ml2(Z, T, "white").params["variance"]


@pytest.mark.short_chains
@pytest.mark.parametrize("draws", [1, 2])
def test_nuts_runs_too_short_for_any_diagnostic_answer_with_warnings_not_tracebacks(series, capsys, draws):
    good, _, _ = series
    code, out, err = _cli(["fit", good, "--kernel", "matern32", "--method", "nuts", "--sampler", "pymc", "--draws",
                           draws, "--tune", draws, "--chains", draws, "--json", "--seed", "1"], capsys)  # fmt: skip
    assert code == 0, err
    payload = json.loads(out)
    assert payload["diagnostics"]["r_hat"] == {"variance": None, "lengthscale": None}
    assert "Traceback" not in err
    # every line the command prints on stderr is its own, prefixed: PyMC's short-trace note included
    assert all(line.startswith("gpnoise fit: ") for line in err.strip().splitlines()), err
    assert "Only" in err and "samples per chain" in err


# --- outputs that are not plain files ------------------------------------------------------------


def test_character_devices_and_fifos_are_written_in_place_never_replaced(series, tmp_path, capsys):
    good, t, _ = series
    white = ["--kernel", "white", "--param", "variance=1", "--accel-var", "1"]
    code, _, err = _cli(["filter", good, *white, "-o", os.devnull], capsys)
    assert code == 0, err
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_bytes()))
    reader.start()
    code, _, err = _cli(["filter", good, *white, "-o", fifo], capsys)
    reader.join(timeout=60)
    assert code == 0, err
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert received and received[0].decode().count("\n") == t.size + 1


def test_a_symlinked_output_is_written_through_to_its_target(series, tmp_path, capsys):
    good, t, v = series
    target = _write(tmp_path / "target.csv", "old\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    dangling = tmp_path / "dangling.csv"
    dangling.symlink_to(tmp_path / "created.csv")
    for output in (link, dangling):
        code, _, err = _cli(["filter", good, "--kernel", "white", "--param", "variance=1", "--accel-var", "1", "-o",
                             output], capsys)  # fmt: skip
        assert code == 0, err
        assert output.is_symlink()
    assert read_noise_csv(target).t.size == t.size and read_noise_csv(tmp_path / "created.csv").t.size == t.size
    write_noise_csv(link, t, v, ("x", "y"))  # the library's writer too
    assert link.is_symlink() and np.array_equal(read_noise_csv(target).v, v)


def test_a_socket_output_is_refused(series, tmp_path, capsys):
    good, _, _ = series
    path = tmp_path / "s"
    with contextlib.closing(socket.socket(socket.AF_UNIX)) as server:
        server.bind(str(path))
        code, _, err = _cli(["filter", good, "--kernel", "white", "--param", "variance=1", "-o", path], capsys)
        _one_line(code, err, "is not a regular file")
        assert stat.S_ISSOCK(os.stat(path).st_mode)


# --- fuzzers ---------------------------------------------------------------------------------------

KERNELS = [Matern32(1.0, 1.0), Matern52(0.5, 3.0) + White(0.1), Exponential(2.0, 0.3), White(1.0),
           Matern32(1.0, 1.0) * gpnoise.kernels.Cosine(2.0)]  # fmt: skip


@settings(max_examples=examples(40), deadline=None)
@given(exponent=st.integers(-305, 305), kernel=st.sampled_from(KERNELS), missing=st.booleans())
def test_time_scales_give_a_finite_likelihood_or_one_line(exponent, kernel, missing):
    times = T * 10.0**exponent
    values = Z.copy()
    if missing:
        values[::7] = np.nan
    answer = _clean(lambda: gpnoise.log_likelihood(values, times, kernel))
    if answer is not None:
        assert np.isfinite(answer.total)


@settings(max_examples=examples(25), deadline=None)
@given(exponent=st.integers(-305, 305), name=st.sampled_from(["white", "exponential", "matern32+white"]))
def test_fits_at_any_time_scale_answer_or_name_t(exponent, name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LengthscaleWarning)  # drift-like fits at some scales: the package's note
        fit = _clean(lambda: gpnoise.fit_ml2(Z[:40], T[:40] * 10.0**exponent, name, restarts=1))
    if fit is not None:
        assert all(np.isfinite(value) for value in fit.params.values()) and np.isfinite(fit.log_likelihood)


COUNTS = st.one_of(
    st.sampled_from([0, -1, -(10**6), True, False, 1.5, "3", None, b"2", 2**63, 10**12, 10**20, float("inf")]),
    st.integers(1, 4),
)
COUNT_SLOTS = {
    "simulate.noise axes": lambda n: gpnoise.simulate.noise(Matern32(1.0, 1.0), T[:20], axes=n, rng=0),
    "noise_draws num": lambda n: gpnoise.simulate.noise_draws(Matern32(1.0, 1.0), T[:20], n, rng=0),
    "constant_velocity dims": lambda n: gpnoise.constant_velocity(None, 1.0, dims=n),
    "random_walk dims": lambda n: gpnoise.random_walk(1.0, dims=n),
    "constant_acceleration dims": lambda n: gpnoise.constant_acceleration(None, 1.0, dims=n),
    "fit_ml2 restarts": lambda n: gpnoise.fit_ml2(Z[:30], T[:30], "white", restarts=n),
    "filter_draws chunk_size": lambda n: _draws(chunk_size=n),
    "filter_draws num_draws": lambda n: _draws(num_draws=n),
    "fit_laplace draws": lambda n: gpnoise.fit_laplace(Z[:30], T[:30], "white", draws=n, chains=1),
    "fit_laplace chains": lambda n: gpnoise.fit_laplace(Z[:30], T[:30], "white", draws=5, chains=n),
    "simulate_runs count": lambda n: _runs(n),
    "chi2_band count": lambda n: np.array(gpnoise.diagnostics.chi2_band(2, n, 0.95)),
    "acf max_lag": lambda n: gpnoise.series.acf(Z[:30], max_lag=n),
}


def _runs(count):
    from gpnoise.population import simulate_runs

    runs = simulate_runs("exponential", {"variance": 0.0, "lengthscale": 0.0}, {"variance": 0.1, "lengthscale": 0.1},
                         count, T[:20], rng=1)  # fmt: skip
    return np.stack([v for _, _, v in runs])


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(slot=st.sampled_from(sorted(COUNT_SLOTS)), count=COUNTS)
def test_counts_are_checked_before_anything_is_allocated(monkeypatch, slot, count):
    monkeypatch.setenv("GPNOISE_MEMORY_LIMIT", "2G")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CostWarning)
        answer = _clean(lambda: COUNT_SLOTS[slot](count))  # a MemoryError or OverflowError fails the test
    if isinstance(answer, np.ndarray):
        assert np.all(np.isfinite(answer))


TOKENS = [
    "scaled:",
    "icm:",
    "lmc:",
    "dense:",
    "exponential",
    "matern32",
    "matern52",
    "rbf",
    "sho",
    "white",
    "+white",
    "+",
    "periodic",
    "*cosine",
    "exponential*cosine",
    "quasiperiodic",
    ":",
    " ",
    "MATERN32",
    "rationalquadratic",
]


@settings(max_examples=examples(300), deadline=None)
@given(
    parts=st.lists(st.sampled_from(TOKENS), min_size=1, max_size=5),
    dims=st.integers(1, 3),
    system=st.sampled_from([None, "constant_velocity"]),
    axes=st.sampled_from([None, "shared", "scaled"]),
)
def test_kernel_names_parse_or_are_refused_in_one_line(parts, dims, system, axes):  # fmt: skip
    name = "".join(parts)
    fam = _clean(lambda: family(name, system, axes, dims=dims))
    if fam is not None:  # a family parsed once names itself again the same way
        assert family(fam.name, system, axes, dims=dims).name == fam.name


@settings(max_examples=examples(12), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(parts=st.lists(st.sampled_from(TOKENS), min_size=1, max_size=4))
def test_the_cli_fits_or_refuses_any_kernel_name(tmp_path_factory, capsys, parts):
    path = tmp_path_factory.mktemp("names") / "z.csv"
    t = 0.1 * np.arange(40)
    write_noise_csv(path, t, np.c_[np.sin(t), np.cos(t)], ("x", "y"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LengthscaleWarning)
        code, out, err = _cli(["fit", path, "--kernel", "".join(parts), "--restarts", "1", "--json"], capsys)
    if code:
        _one_line(code, err)
    else:
        assert all(math.isfinite(value) for value in json.loads(out)["params"].values())


NESTED = st.recursive(
    st.one_of(st.booleans(), st.none(), st.floats(-2, 2), st.integers(-3, 3),
              st.sampled_from(["constant_velocity", "random_walk", "matrices", "white", "matern32+white", "paper"])),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.sampled_from(["a", "F", "kernel"]),
                                                                         inner, max_size=2)),
    max_leaves=6,
)  # fmt: skip


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(section=st.sampled_from(["system", "noise", "filter"]),
       key=st.sampled_from(["model", "accel_var", "position_var", "prior_var", "kernel", "variance", "method",
                            "window", "F", "H", "Q", "x0", "P0"]),
       value=NESTED)  # fmt: skip
def test_nested_config_values_give_an_answer_or_one_line(tmp_path_factory, capsys, section, key, value):
    folder = tmp_path_factory.mktemp("config")
    t = 0.1 * np.arange(30)
    path = folder / "z.csv"
    write_noise_csv(path, t, np.sin(t)[:, None], ("x",))
    config = {"system": {"accel_var": 1.0}, "noise": {"kernel": "white", "variance": 1.0}}
    config.setdefault(section, {})[key] = value
    (folder / "m.json").write_text(json.dumps(config))
    out = folder / "out.csv"
    code, _, err = _cli(["filter", path, "--config", folder / "m.json", "-o", out], capsys)
    if code:
        _one_line(code, err)
        assert not out.exists()
    else:
        rows = out.read_text().splitlines()[1:]
        assert len(rows) == 30 and all(math.isfinite(float(cell)) for row in rows for cell in row.split(","))


OUTPUT_KINDS = ["regular", "symlink", "dangling", "devnull", "fifo", "directory", "no folder", "socket"]


def _make_output(folder: Path, kind: str) -> tuple[Path, contextlib.ExitStack]:
    stack = contextlib.ExitStack()
    path = folder / f"out-{kind.replace(' ', '-')}"
    if kind == "regular":
        path.write_text("old\n")
    elif kind == "symlink":
        (folder / "target").write_text("old\n")
        path.symlink_to(folder / "target")
    elif kind == "dangling":
        path.symlink_to(folder / "created")
    elif kind == "devnull":
        path = Path(os.devnull)
    elif kind == "fifo":
        os.mkfifo(path)
        drain = threading.Thread(target=lambda: path.read_bytes(), daemon=True)
        drain.start()
        stack.callback(lambda: (drain.is_alive() and open(path, "wb").close(), drain.join(timeout=30)))
    elif kind == "directory":
        path.mkdir()
    elif kind == "no folder":
        path = folder / "missing" / "out"
    else:
        server = stack.enter_context(contextlib.closing(socket.socket(socket.AF_UNIX)))
        server.bind(str(path))
    return path, stack


def _kind_of(path: Path) -> str:
    if path.is_symlink():
        return "link"
    if not os.path.lexists(path):
        return "none"
    mode = os.lstat(path).st_mode
    return {stat.S_IFREG: "file", stat.S_IFCHR: "char", stat.S_IFIFO: "fifo", stat.S_IFDIR: "dir",
            stat.S_IFSOCK: "socket"}[stat.S_IFMT(mode)]  # fmt: skip


@settings(max_examples=examples(30), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(OUTPUT_KINDS), command=st.sampled_from(["filter", "noise", "fit-many", "fit --out"]))
def test_no_output_kind_is_ever_replaced_or_broken(tmp_path_factory, capsys, kind, command):
    folder = tmp_path_factory.mktemp("outputs")
    t = 0.05 * np.arange(60)
    series = folder / "z.csv"
    write_noise_csv(series, t, np.c_[np.sin(t), np.cos(t)], ("x", "y"))
    quat = "0 0 0 1"
    ref, est = folder / "ref.txt", folder / "est.txt"
    truth = np.cumsum(np.random.default_rng(1).normal(scale=0.01, size=(60, 3)), axis=0)
    ref.write_text("".join(f"{t[i]} {' '.join(map(str, truth[i]))} {quat}\n" for i in range(60)))
    est.write_text("".join(f"{t[i]} {' '.join(map(str, truth[i] + 1e-3 * i))} {quat}\n" for i in range(60)))
    inputs = {path: path.read_bytes() for path in (series, ref, est)}
    output, stack = _make_output(folder, kind)
    before = _kind_of(output)
    args = {
        "filter": ["filter", series, "--kernel", "white", "--param", "variance=1", "-o", output],
        "noise": ["noise", est, ref, "-o", output],
        "fit-many": ["fit-many", series, "--kernels", "white", "--scheduler", "serial", "-o", output],
        "fit --out": ["fit", series, "--kernel", "white", "--method", "laplace", "--draws", "20", "--chains", "1",
                      "--out", output],
    }[command]  # fmt: skip
    with stack:
        code, _, err = _cli(args, capsys)
    assert "Traceback" not in err
    if code:
        _one_line(code, err)
    after = _kind_of(output)
    assert after == before or (before == "none" and after == "file" and kind != "no folder"), (before, after, err)
    assert all(path.read_bytes() == content for path, content in inputs.items())
    if kind in ("directory", "no folder", "socket"):
        _one_line(code, err)


SUBCOMMAND_FLAGS = {
    "fit": ["--kernel", "--axes", "--method", "--restarts", "--system", "--draws", "--tune", "--chains", "--seed"],
    "compare": ["--kernels", "--method", "--draws", "--tune", "--chains", "--seed", "--system", "--axes"],
    "filter": ["--model", "--accel-var", "--kernel", "--param", "--method", "--window", "--config"],
    "noise": ["--format", "--reference-format", "--times", "--max-dt", "--align"],
    "fit-many": ["--kernels", "--method", "--scheduler", "--draws", "--chains", "--system"],
    "demo": ["--seeds", "--data", "--out"],
    "notebooks": ["--out"],
}
VALUES = ["0", "-1", "abc", "", "1e400", "nan", "99999999999999999999", "scaled:icm:x", "{a=1}", "/nonexistent/x",
          "tcp://", "local:0", "x=", "=1", "variance=nan", "--", "-o"]  # fmt: skip


@settings(max_examples=examples(60), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(command=st.sampled_from(sorted(SUBCOMMAND_FLAGS)), data=st.data())
def test_every_subcommand_answers_bad_values_in_one_line(tmp_path_factory, capsys, command, data):
    """One flag of the subcommand with a bad value (the rest valid or absent): exit 2, one line, never a
    traceback, and no output written; the demo and the notebooks are refused before any work starts."""
    folder = tmp_path_factory.mktemp("argv")
    t = 0.1 * np.arange(30)
    series = folder / "z.csv"
    write_noise_csv(series, t, Z[:30], ("x",))
    flag = data.draw(st.sampled_from(SUBCOMMAND_FLAGS[command]))
    value = data.draw(st.sampled_from(VALUES))
    output = folder / "out.csv"
    positional = {"fit": [series], "compare": [series], "filter": [series, "-o", output], "fit-many": [series, "-o",
                  output], "noise": [folder / "missing.txt", series, "-o", output], "demo": ["--out", output],
                  "notebooks": [folder / "missing.ipynb"]}[command]  # fmt: skip
    trailing = ["--seeds", "0"] if command == "demo" else []  # argparse keeps the last: the demo never runs
    if command == "fit-many" and flag != "--scheduler":
        positional = [*positional, "--scheduler", "serial"]  # no Dask cluster for each example
    code, _, err = _cli([command, *positional, flag, value, *trailing], capsys)
    assert "Traceback" not in err
    if command == "fit-many" and code == 1:  # its rows failed one by one: each named, then one closing error line
        assert err.strip().splitlines()[-1].startswith("gpnoise fit-many: error: "), err
    elif code != 0:
        _one_line(code, err)
    else:  # a value that is valid after all (a seed of 0, a kernel name): its answer written, and finite
        assert command in ("fit", "compare", "filter", "fit-many"), (command, flag, value, err)
        if output.exists():
            rows = output.read_text().splitlines()
            assert rows
