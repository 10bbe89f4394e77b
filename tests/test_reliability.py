"""Reliability under bad and large input: no data lost, no silent nonsense, no runaway cost.

Every case of issue 10 has a test here; property-based tests (hypothesis) throw malformed
files, wrong types, extreme magnitudes and random configurations at the command line and
the public API and check the three promises: a one-line error or a finite answer, never a
traceback; never exit 0 with a non-finite output; never an input file changed.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gpnoise
from gpnoise.apps.cli import main
from gpnoise.data import read_noise_csv, write_noise_csv
from gpnoise.errors import CostWarning, DenseLikelihoodWarning, InputError, LengthscaleWarning
from gpnoise.filters.api import filter_chunks
from gpnoise.kernels import Matern32, Matern52, White

NOISE = Matern32(1e-2, 0.5) + White(1e-4)


def _cli(args, capsys) -> tuple[int, str, str]:
    """Run the CLI in process; argparse's own errors exit through SystemExit(2)."""
    try:
        code = main([str(a) for a in args])
    except SystemExit as stop:
        code = stop.code
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(code: int, err: str, fragment: str = "") -> None:
    assert code == 2, err
    assert err.strip().count("\n") == 0, err
    assert "Traceback" not in err
    assert fragment in err, err


@pytest.fixture
def series_csv(tmp_path) -> Path:
    t = 0.1 * np.arange(150)
    v = gpnoise.simulate.noise(NOISE, t, 2, rng=4)
    path = tmp_path / "z.csv"
    write_noise_csv(path, t, v, ("x", "y"))
    return path


@pytest.fixture
def trajectories(tmp_path) -> tuple[Path, Path]:
    rng = np.random.default_rng(1)
    t = np.arange(60) * 0.05
    truth = np.cumsum(rng.normal(scale=0.01, size=(60, 3)), axis=0)
    quat = "0 0 0 1"
    ref = tmp_path / "ref.txt"
    est = tmp_path / "est.txt"
    ref.write_text("\n".join(f"{t[i]} {' '.join(map(str, truth[i]))} {quat}" for i in range(60)) + "\n")
    moved = truth + rng.normal(scale=1e-3, size=truth.shape)
    est.write_text("\n".join(f"{t[i]} {' '.join(map(str, moved[i]))} {quat}" for i in range(60)) + "\n")
    return est, ref


# --- data loss ------------------------------------------------------------------------------


def test_noise_output_equal_to_an_input_is_refused_and_the_input_kept(trajectories, capsys):
    est, ref = trajectories
    before = est.read_bytes()
    code, _, err = _cli(["noise", est, ref, "-o", est], capsys)
    _one_line_error(code, err, "is also an input")
    assert est.read_bytes() == before


def test_an_output_that_links_to_an_input_is_refused(trajectories, tmp_path, capsys):
    est, ref = trajectories
    link = tmp_path / "link.csv"
    link.symlink_to(ref)
    before = ref.read_bytes()
    code, _, err = _cli(["noise", est, ref, "-o", link], capsys)
    _one_line_error(code, err, "is also an input")
    assert ref.read_bytes() == before


def test_filter_output_equal_to_its_measurements_or_config_is_refused(series_csv, tmp_path, capsys):
    config = tmp_path / "m.toml"
    config.write_text('[noise]\nkernel = "white"\nvariance = 1.0\n')
    for target, inputs in ((series_csv, []), (config, ["--config", config])):
        before = target.read_bytes()
        code, _, err = _cli(["filter", series_csv, *inputs, "-o", target], capsys)
        _one_line_error(code, err, "is also an input")
        assert target.read_bytes() == before


def test_fit_out_equal_to_the_series_is_refused_before_sampling(series_csv, capsys):
    before = series_csv.read_bytes()
    code, _, err = _cli(["fit", series_csv, "--method", "nuts", "--out", series_csv], capsys)
    _one_line_error(code, err, "--out")
    assert series_csv.read_bytes() == before


@pytest.mark.slow
def test_a_write_that_fails_half_way_leaves_the_previous_file(series_csv, tmp_path):
    """``ulimit -f``: the output exceeds the file-size limit part way; the old file survives."""
    import resource

    out = tmp_path / "estimates.csv"
    previous = "previous results\n" * 4000  # 68 kB
    out.write_text(previous)

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    args = ["filter", str(series_csv), "--kernel", "white", "--param", "variance=1e-2", "--accel-var", "1", "-o",
            str(out)]  # fmt: skip
    done = subprocess.run(
        [sys.executable, "-m", "gpnoise.apps.cli", *args], capture_output=True, text=True, preexec_fn=limit, check=False
    )
    _one_line_error(done.returncode, done.stderr, "the previous file is unchanged")
    assert out.read_text() == previous
    assert sorted(p.name for p in tmp_path.iterdir()) == ["estimates.csv", "z.csv"]  # no partial file left


def test_write_atomically_keeps_the_old_file_when_the_writer_fails(tmp_path):
    from gpnoise._io import write_atomically

    target = tmp_path / "out.txt"
    target.write_text("old")

    def broken(stream) -> None:
        stream.write("half")
        raise RuntimeError("writer failed")

    with pytest.raises(RuntimeError):
        write_atomically(target, broken, "-o")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


# --- silent nonsense -------------------------------------------------------------------------


def test_sim3_on_an_estimate_that_does_not_move_is_an_error(trajectories, tmp_path, capsys):
    _, ref = trajectories
    still = tmp_path / "still.txt"
    still.write_text("\n".join(f"{0.05 * i} 1 2 3 0 0 0 1" for i in range(60)) + "\n")
    code, _, err = _cli(["noise", still, ref, "--align", "sim3", "-o", tmp_path / "n.csv"], capsys)
    _one_line_error(code, err, "sim3 needs an estimate that moves")
    assert not (tmp_path / "n.csv").exists()


@pytest.mark.parametrize("method", ["kalman", "exact", "augmented", "paper", "paper_conditioned", "ar"])
def test_a_measurement_beyond_floating_point_range_is_named(method):
    system = gpnoise.random_walk(1.0, 1)
    z = np.r_[np.zeros(5), 1e300, np.zeros(4)]
    with pytest.raises(InputError, match=r"z: log p\(z_5"):
        gpnoise.filter(system, z, noise=NOISE, method=method, window=3 if method == "ar" else None)


def test_an_overflowing_system_is_named():
    system = gpnoise.LinearGaussian(F=1e10 * np.eye(1), H=[[1.0]], Q=[[1.0]], x0=[0.0], P0=[[1.0]])
    with pytest.raises(InputError, match="system: the filter's moments overflowed"):
        gpnoise.filter(system, np.ones(60), noise=NOISE, method="exact")


def _draws_result():
    system = gpnoise.random_walk(1.0, 1)
    t = 0.1 * np.arange(30)
    z = gpnoise.simulate.noise(NOISE, t, 1, rng=2)
    params = {"variance": np.array([1e-2, 2e-2]), "lengthscale": np.array([0.5, 0.4]),
              "white_variance": np.array([1e-4, 1e-4])}  # fmt: skip
    return gpnoise.filter_draws(system, z, t, "matern32+white", params), system, z, t, params


def test_mixture_weights_must_be_finite_and_likelihood_weights_need_a_finite_draw():
    from dataclasses import replace

    draws, *_ = _draws_result()
    for weights in ([np.inf, 1.0], [np.nan, 1.0], [-1.0, 2.0], [0.0, 0.0], "likelihoods"):
        with pytest.raises(InputError, match="weights"):
            draws.mixture(weights)
    hopeless = replace(draws, result=replace(draws.result, log_pred=np.full(draws.result.log_pred.shape, -np.inf)))
    with pytest.raises(InputError, match="every draw has log-likelihood -inf"):
        hopeless.mixture("likelihood")
    assert np.all(np.isfinite(draws.mixture("likelihood").mean))


@pytest.mark.parametrize(("method", "window"), [("paper", 0), ("paper", -3), ("paper", 2.5), ("augmented", 4)])
def test_filter_draws_checks_the_window_as_filter_does(method, window):
    _, system, z, t, params = _draws_result()
    with pytest.raises(InputError, match="window"):
        gpnoise.filter_draws(system, z, t, "matern32+white", params, method=method, window=window)
    with pytest.raises(InputError, match="window"):
        gpnoise.filter(system, z, t, NOISE, method=method, window=window)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t,t,x\n0,1,2\n1,2,3\n", "column name 't' appears twice"),
        ("t,x,\n0,1,\n1,2,\n", "has no name (a trailing comma?)"),
        ("t,x\n0,1_000\n1,2\n", ":2: not a plain number in column 'x': '1_000'"),
        ("t,x\n0,1\n1,inf\n", ":3: non-finite value"),
        ("t,x\n0,1\n\n1,2\n1,3\n", ":5: times must be strictly increasing"),
        ("t,x\n0,NA\n1,2\n", "not a number in column 'x': 'NA'"),
    ],
)
def test_malformed_headers_and_cells_are_errors_with_their_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=re.escape(message)):
        read_noise_csv(path)


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufefft,x\n0,1.5\n1,\n2,3\n".encode())
    series = read_noise_csv(path)
    assert series.axes == ("x",)
    np.testing.assert_array_equal(series.v[:, 0], [1.5, np.nan, 3.0])


def test_an_all_zero_series_is_refused_not_fitted_as_drift():
    with pytest.raises(InputError, match="every observed value is zero"):
        gpnoise.fit_ml2(np.zeros((50, 2)), kernel="matern32+white")


@pytest.mark.parametrize("scale", [1e-80, 1e-140, 1e120])
def test_fits_are_scale_free(scale):
    """One restart on data scaled by 1e-80 reaches the unit-scale optimum, scaled."""
    t = 0.1 * np.arange(300)
    v = gpnoise.simulate.noise(NOISE, t, 2, rng=5)
    unit = gpnoise.fit_ml2(v, t, "matern32+white", restarts=1)
    scaled = gpnoise.fit_ml2(v * scale, t * 1e-3, "matern32+white", restarts=1)
    assert scaled.converged
    np.testing.assert_allclose(scaled.params["variance"] / scale**2, unit.params["variance"], rtol=1e-6)
    np.testing.assert_allclose(scaled.params["white_variance"] / scale**2, unit.params["white_variance"], rtol=1e-6)
    np.testing.assert_allclose(scaled.params["lengthscale"] * 1e3, unit.params["lengthscale"], rtol=1e-6)
    # log p(a v) = log p(v) - n log a exactly
    np.testing.assert_allclose(scaled.log_likelihood + v.size * math.log(scale), unit.log_likelihood, rtol=1e-9)


@pytest.mark.parametrize("scale", [1e-160, 1e200])
def test_series_whose_variance_is_not_a_double_are_refused_with_the_reason(series_csv, tmp_path, capsys, scale):
    series = read_noise_csv(series_csv)
    with pytest.raises(InputError, match="outside double precision"):
        gpnoise.fit_ml2(series.v * scale, series.t)
    path = tmp_path / "scaled.csv"
    write_noise_csv(path, series.t, series.v * scale, series.axes)
    code, _, err = _cli(["fit", path], capsys)
    _one_line_error(code, err, "outside double precision")


@pytest.mark.short_chains
@pytest.mark.slow
def test_fit_json_with_one_chain_is_valid_json(series_csv, capsys):
    code, out, err = _cli(
        ["fit", series_csv, "--kernel", "matern32+white", "--method", "nuts", "--json",
         "--chains", "1", "--draws", "30", "--tune", "30", "--seed", "1"], capsys,
    )  # fmt: skip
    assert code == 0, err

    def refuse(name):
        raise AssertionError(f"bare {name} in the JSON output")

    payload = json.loads(out, parse_constant=refuse)
    assert payload["diagnostics"]["r_hat"]["variance"] is None  # undefined for one chain: null, not NaN
    assert all(math.isfinite(value) for value in payload["params"].values())


# --- strict configs and parameters ------------------------------------------------------------


WHITE = "[noise]\nkernel = 'white'\nvariance = 1.0\n"


@pytest.mark.parametrize(
    ("config", "flags", "message"),
    [
        ("[system]\nacel_var = 100\n" + WHITE, [], "unknown setting(s) acel_var (accepted: model, accel_var"),
        ("[filter]\nmethod = 'kalman'\nwndow = 3\n", [],
         "filter: unknown setting(s) wndow (accepted: method, window, k_min)"),
        ("[noise]\nkernel = 'matern32'\nvariance = 1.0\nlengthscale = 1.0\nwhite_variance = 1.0\n", [],
         "noise (kernel matern32): unknown setting(s) white_variance"),
        ("[noise]\nkernel = 'white'\nvariance = true\n", [], "variance must be a finite number, got True"),
        ("[noise]\nkernel = 'white'\nvariance = '1'\n", [], "variance must be a finite number, got '1'"),
        ("[system]\naccel_var = 'fast'\n" + WHITE, [], "accel_var must be a finite number"),
        ("[noise]\nkernel = 'white'\n", [], "kernel white needs variance (missing variance)"),
        ("", ["--kernel", "white", "--param", "=1"], "--param: expected name=value"),
        ("", ["--kernel", "white", "--param", "variance=1_000"], "expected a finite number, got '1_000'"),
        ("", ["--kernel", "white", "--param", "variance=nan"], "expected a finite number, got 'nan'"),
        ("[filter]\nmethod = 'fast'\n", ["--kernel", "white", "--param", "variance=1"], "method must be one of"),
    ],
)  # fmt: skip
def test_configs_and_parameters_are_strict(series_csv, tmp_path, capsys, config, flags, message):
    path = tmp_path / "m.toml"
    path.write_text(config)
    code, _, err = _cli(["filter", series_csv, "--config", path, *flags, "-o", tmp_path / "out.csv"], capsys)
    _one_line_error(code, err, message)
    assert not (tmp_path / "out.csv").exists()


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("m.toml", b"\x89PNG\r\n\x1a\n\x00\x00", "not a text file"),
        ("m.json", b"[1, 2, 3]", "expected a JSON table with sections"),
        ("m.json", b'{"system": 3}', "[system] must be a table"),
        ("m.json", b'{"noise": {"kernel": "white", "variance": [1]}}', "variance must be a finite number"),
    ],
)
def test_config_files_of_the_wrong_kind_are_one_line_errors(series_csv, tmp_path, capsys, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    code, _, err = _cli(["filter", series_csv, "--config", path, "-o", tmp_path / "out.csv"], capsys)
    _one_line_error(code, err, message)


def test_a_kitti_pose_whose_rotation_is_null_is_an_error(tmp_path, trajectories, capsys):
    _, ref = trajectories
    poses = tmp_path / "poses.txt"
    rows = ["1 0 0 0 0 1 0 0 0 0 1 0"] * 20
    rows[7] = "0 0 0 0 0 0 0 0 0 0 0 0"
    poses.write_text("\n".join(rows) + "\n")
    code, _, err = _cli(["noise", poses, ref, "--format", "kitti", "--reference-format", "tum", "-o",
                         tmp_path / "n.csv"], capsys)  # fmt: skip
    _one_line_error(code, err, "pose 8 is not a rotation")


# --- bounded cost -----------------------------------------------------------------------------


def test_dense_requests_past_the_memory_available_are_refused_before_allocating():
    system = gpnoise.random_walk(1.0, 1)
    with pytest.raises(InputError, match=r"dense exact filter at T = 20000 .* needs about \d+(\.\d+)? GiB"):
        gpnoise.filter(system, np.zeros(20_000), noise=NOISE, method="exact")
    with pytest.raises(InputError, match="rbf likelihood on T = 100000 points"):
        gpnoise.fit_ml2(np.random.default_rng(0).standard_normal(100_000), kernel="dense:rbf")


def test_the_paper_filter_with_full_history_warns_of_its_cost():
    system = gpnoise.random_walk(1.0, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CostWarning)
        with pytest.raises(CostWarning, match="paper's filter with a window of 20000 steps"):
            gpnoise.filter(system, np.zeros(20_000), noise=NOISE, method="paper")


def test_an_ar_window_longer_than_the_series_is_capped():
    system = gpnoise.random_walk(1.0, 2)
    z = gpnoise.simulate.noise(NOISE, np.arange(40.0), 2, rng=3)
    capped = gpnoise.filter(system, z, noise=NOISE, method="ar", window=1000)
    exact_cap = gpnoise.filter(system, z, noise=NOISE, method="ar", window=40)
    np.testing.assert_array_equal(capped.mean, exact_cap.mean)


def test_the_memory_limit_of_the_process_is_respected(tmp_path):
    """Under ``ulimit -v`` a dense request that would not fit is refused, not attempted."""
    script = tmp_path / "limited.py"
    script.write_text(
        "import resource, numpy as np, gpnoise\n"
        "from gpnoise.budget import available_memory\n"
        "from gpnoise.kernels import Matern32, White\n"
        "mapped = float(open('/proc/self/status').read().split('VmSize:')[1].split()[0]) * 1024\n"
        "resource.setrlimit(resource.RLIMIT_AS, (int(mapped + 2**30), resource.RLIM_INFINITY))\n"
        "assert available_memory() < 1.1 * 2**30, available_memory()\n"
        "try:\n"
        "    gpnoise.filter(gpnoise.random_walk(1.0, 1), np.zeros(6000), noise=Matern32(1, 1) + White(1),"
        " method='exact')\n"
        "except gpnoise.InputError as error:\n"
        "    print('refused:', error)\n"
    )
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert "refused: the dense exact filter at T = 6000" in done.stdout
    assert "MemoryError" not in done.stderr


def test_the_memory_limit_can_be_set_by_environment(monkeypatch):
    monkeypatch.setenv("GPNOISE_MEMORY_LIMIT", "10M")
    with pytest.raises(InputError, match=re.escape("more than the 0.00977 GiB available")):
        gpnoise.filter(gpnoise.random_walk(1.0, 1), np.zeros(2000), noise=NOISE, method="exact")
    monkeypatch.setenv("GPNOISE_MEMORY_LIMIT", "lots")
    with pytest.raises(InputError, match="GPNOISE_MEMORY_LIMIT"):
        gpnoise.filter(gpnoise.random_walk(1.0, 1), np.zeros(20), noise=NOISE, method="exact")


@pytest.mark.parametrize("method", ["augmented", "kalman", "ar"])
def test_filtering_in_pieces_equals_one_run(method):
    """The streamed filter carries the whole augmented state: its rows are the rows of one run."""
    rng = np.random.default_rng(8)
    regular = method == "ar"
    t = np.arange(53) * 0.1 if regular else np.cumsum(rng.uniform(0.05, 0.15, 53))
    system = gpnoise.constant_velocity(None, 0.5, 2)
    z = gpnoise.simulate.noise(Matern52(1e-2, 0.3) + White(1e-4), t, 2, rng=9)
    z[rng.random(z.shape) < 0.1] = np.nan
    window = 4 if method == "ar" else None
    whole = gpnoise.filter(system, z, t, NOISE, method=method, window=window)
    pieces = list(filter_chunks(system, z, t, NOISE, method=method, window=window, chunk=7))
    assert [start for start, _ in pieces] == list(range(0, 53, 7))
    for field in ("mean", "cov", "predicted_mean", "predicted_cov", "innovation_cov", "log_pred"):
        joined = np.concatenate([getattr(piece, field) for _, piece in pieces])
        np.testing.assert_allclose(joined, getattr(whole, field), rtol=1e-11, atol=1e-14, err_msg=field)


def test_filtering_in_pieces_slices_per_step_systems():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.05, 0.15, 30))
    system = gpnoise.constant_velocity(np.diff(t), 0.5, 1)  # per-step F, Q stacks
    z = gpnoise.simulate.noise(NOISE, t, 1, rng=1)
    whole = gpnoise.filter(system, z, t, NOISE)
    joined = np.concatenate([p.mean for _, p in filter_chunks(system, z, t, NOISE, chunk=4)])
    np.testing.assert_allclose(joined, whole.mean, rtol=1e-11, atol=1e-14)


# --- wrong types at the public entry points ---------------------------------------------------

GARBAGE = st.one_of(
    st.none(),
    st.text(max_size=5),
    st.booleans(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.one_of(st.floats(), st.text(max_size=2), st.none()), max_size=4),
    st.lists(st.lists(st.floats(-1e3, 1e3), max_size=3), max_size=3),  # ragged
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.sampled_from([1e300, -1e300, 1e-300, 0.0, -1.0, complex(1, 1), b"1", [[1.0, 2.0], [3.0]], object()]),
)


def _finite_or_input_error(call) -> None:
    try:
        result = call()
    except InputError as error:
        assert "\n" not in str(error)
        return
    for field in ("mean", "cov", "log_pred"):
        if hasattr(result, field):
            assert np.all(np.isfinite(getattr(result, field)))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(garbage=GARBAGE, slot=st.sampled_from(["z", "t", "F", "Q", "H", "x0", "P0", "variance", "lengthscale"]))
def test_public_entry_points_answer_garbage_with_input_error(garbage, slot):
    z = np.array([0.1, -0.2, 0.05, 0.3])
    matrices = {"F": [[1.0]], "H": [[1.0]], "Q": [[0.1]], "x0": [0.0], "P0": [[1.0]]}
    kernel_params = {"variance": 1e-2, "lengthscale": 0.5}
    args = {"z": z, "t": None}
    if slot in args:
        args[slot] = garbage
    elif slot in matrices:
        matrices[slot] = garbage
    else:
        kernel_params[slot] = garbage

    def run():
        system = gpnoise.LinearGaussian(**matrices)
        noise = Matern32(**kernel_params) + White(1e-4)
        return gpnoise.filter(system, args["z"], args["t"], noise)

    with warnings.catch_warnings():
        for category in (CostWarning, LengthscaleWarning, DenseLikelihoodWarning):
            warnings.simplefilter("ignore", category)  # warnings the package means; numpy's stay errors
        _finite_or_input_error(run)
        if slot in ("z", "t"):
            _finite_or_input_error(lambda: gpnoise.fit_ml2(args["z"], args["t"], "exponential", restarts=1))
            _finite_or_input_error(lambda: gpnoise.log_likelihood(args["z"], args["t"], NOISE))


@pytest.mark.parametrize(
    "call",
    [
        lambda: gpnoise.data.associate(np.arange(3.0), []),
        lambda: gpnoise.data.umeyama(np.zeros((0, 3)), np.zeros((0, 3))),
        lambda: gpnoise.data.umeyama("abc", np.zeros((4, 3))),
        lambda: gpnoise.compare(np.ones(40), None, None),
        lambda: gpnoise.compare(np.ones(40), None, "white"),
        lambda: gpnoise.filter_draws(gpnoise.random_walk(1.0, 1), np.ones(5), None, "matern32+white", {}),
        lambda: Matern32(1.0, 1e-300),
        lambda: Matern32(True, 1.0),
    ],
)
def test_named_bad_calls_raise_input_error(call):
    with pytest.raises(InputError):
        call()


# --- the command line under random input -------------------------------------------------------

CELLS = st.one_of(
    st.floats(-1e6, 1e6).map(repr),
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1_000", "abc", "1e400", "0x10", "+1", ".5", "1e-320", "NA"]),
)


@st.composite
def csv_texts(draw):
    width = draw(st.integers(1, 4))
    names = draw(st.lists(st.sampled_from(["t", "x", "y", "", "t ", "x"]), min_size=width, max_size=width))
    if draw(st.booleans()):
        names[draw(st.integers(0, width - 1))] = "t"
    rows = draw(st.lists(st.lists(CELLS, min_size=width, max_size=width + draw(st.integers(0, 1))), max_size=12))
    if draw(st.booleans()):  # mostly-valid files: increasing times in the 't' column
        for i, row in enumerate(rows):
            if "t" in names and names.index("t") < len(row):
                row[names.index("t")] = repr(0.1 * i)
    bom = "\ufeff" if draw(st.booleans()) else ""
    return bom + "\n".join([",".join(names), *(",".join(row) for row in rows)]) + "\n"


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=csv_texts(), command=st.sampled_from(["fit", "filter"]))
def test_the_cli_never_tracebacks_never_writes_nonsense_never_touches_inputs(tmp_path, capsys, text, command):
    source = tmp_path / "in.csv"
    source.write_text(text, encoding="utf-8")
    before = source.read_bytes()
    out = tmp_path / "out.csv"
    out.unlink(missing_ok=True)
    args = [command, source, "--kernel", "exponential+white"]
    if command == "filter":
        args += ["--param", "variance=1", "--param", "lengthscale=1", "--param", "white_variance=0.1", "--accel-var",
                 "1", "-o", out]  # fmt: skip
    else:
        args += ["--restarts", "1", "--json"]
    with warnings.catch_warnings():
        warnings.simplefilter("always")  # shown as the command line shows a user its warnings, one line each
        code, printed, err = _cli(args, capsys)
    assert source.read_bytes() == before
    assert "Traceback" not in err
    if code != 0:
        _one_line_error(code, err)
        assert not out.exists()
        return
    if command == "fit":
        payload = json.loads(printed, parse_constant=lambda name: pytest.fail(f"bare {name}"))
        assert all(math.isfinite(v) for v in payload["params"].values())
    else:
        lines = out.read_text().splitlines()
        numbers = np.array([[float(cell) for cell in line.split(",")] for line in lines[1:]])
        assert numbers.shape[0] == read_noise_csv(source).t.size and np.all(np.isfinite(numbers))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    config=st.dictionaries(
        st.sampled_from(["system", "noise", "filter", "sistem"]),
        st.dictionaries(
            st.sampled_from(["model", "accel_var", "position_var", "kernel", "variance", "lengthscale",
                             "white_variance", "method", "window", "prior_var", "jerk_var"]),
            st.one_of(st.sampled_from(["constant_velocity", "random_walk", "constant_acceleration", "matern32+white",
                                       "white", "augmented", "kalman", "ar", "paper"]),
                      st.floats(-2, 2), st.integers(-2, 5), st.booleans(), st.none()),
            max_size=5,
        ),
        max_size=3,
    )
)  # fmt: skip
def test_random_configs_give_an_answer_or_one_line(tmp_path, capsys, config):
    t = 0.1 * np.arange(30)
    path = tmp_path / "z.csv"
    write_noise_csv(path, t, np.sin(t)[:, None], ("x",))
    cfg = tmp_path / "m.json"
    cfg.write_text(json.dumps(config))
    out = tmp_path / "out.csv"
    out.unlink(missing_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("always")  # shown as the command line shows a user its warnings, one line each
        code, _, err = _cli(["filter", path, "--config", cfg, "-o", out], capsys)
    assert "Traceback" not in err
    if code:
        _one_line_error(code, err)
        assert not out.exists()
    else:
        lines = out.read_text().splitlines()
        assert len(lines) == 31
        assert all(math.isfinite(float(cell)) for line in lines[1:] for cell in line.split(","))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rows=st.lists(
        st.lists(st.one_of(st.floats(allow_nan=False, allow_infinity=False, width=64), st.just(np.nan)),
                 min_size=2, max_size=2),
        min_size=2, max_size=30,
    )
)  # fmt: skip
def test_written_tables_read_back_exactly(tmp_path, rows):
    """Shortest round-trip decimals: every double (subnormals, 1e308) survives a write and a read."""
    values = np.array(rows)
    t = np.arange(values.shape[0], dtype=float) * 0.1
    path = tmp_path / "round.csv"
    write_noise_csv(path, t, values, ("a", "b"))
    series = read_noise_csv(path)
    np.testing.assert_array_equal(series.v, values)
    np.testing.assert_array_equal(series.t, t)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=csv_texts())
def test_the_fast_reader_agrees_with_the_strict_parser(tmp_path, text):
    """Arrow's reader is only a fast path: every file reads the same (or fails) as by the strict rules."""
    from gpnoise.data import noise_csv

    path = tmp_path / "x.csv"
    path.write_text(text, encoding="utf-8")
    try:
        fast = read_noise_csv(path)
    except InputError:
        fast = None
    original = noise_csv._fast_table
    noise_csv._fast_table = lambda *args: None
    try:
        strict = read_noise_csv(path)
    except InputError:
        strict = None
    finally:
        noise_csv._fast_table = original
    assert (fast is None) == (strict is None)
    if fast is not None:
        np.testing.assert_array_equal(fast.t, strict.t)
        np.testing.assert_array_equal(fast.v, strict.v)
        assert fast.axes == strict.axes


def test_environment_memory_limit_parser_accepts_units():
    from gpnoise.budget import _parse_bytes

    assert _parse_bytes("2G") == 2 * 2**30
    assert _parse_bytes("512m") == 512 * 2**20
    assert _parse_bytes("1000") == 1000
    assert os.environ.get("GPNOISE_MEMORY_LIMIT") is None


def _entry_points():
    """Every public entry point with valid arguments: name -> (function, kwargs)."""
    t = 0.1 * np.arange(12)
    z = np.sin(t)[:, None] * 0.1
    system = gpnoise.random_walk(1.0, 1)
    result = gpnoise.filter(system, z, t, NOISE)
    truth = np.zeros((12, 1))
    params = {"variance": np.array([1e-2]), "lengthscale": np.array([0.5]), "white_variance": np.array([1e-4])}
    est = gpnoise.data.Trajectory(t, np.c_[np.sin(t), np.cos(t), t], None)
    return {
        "filter": (gpnoise.filter, {"system": system, "z": z, "t": t, "noise": NOISE, "method": "augmented"}),
        "smooth": (gpnoise.smooth, {"system": system, "z": z, "t": t, "noise": NOISE, "method": "augmented"}),
        "filter_draws": (gpnoise.filter_draws, {"system": system, "z": z, "t": t, "kernel": "matern32+white",
                                                "params": params, "method": "augmented"}),
        "log_likelihood": (gpnoise.log_likelihood, {"v": z, "t": t, "kernel": NOISE}),
        "fit_ml2": (gpnoise.fit_ml2, {"v": z, "t": t, "kernel": "exponential", "restarts": 1}),
        "compare": (gpnoise.compare, {"v": z, "t": t, "kernels": ["white", "exponential"], "method": "ml2"}),
        "simulate.noise": (gpnoise.simulate.noise, {"kernel": NOISE, "t": t, "axes": 1, "rng": 0}),
        "simulate.trajectory": (gpnoise.simulate.trajectory, {"system": system, "t": t, "noise_kernel": NOISE,
                                                               "rng": 0}),
        "rmse": (gpnoise.diagnostics.rmse, {"result": result, "truth": truth}),
        "nees": (gpnoise.diagnostics.nees, {"result": result, "truth": truth}),
        "coverage": (gpnoise.diagnostics.coverage, {"result": result, "truth": truth, "level": 0.9}),
        "ljung_box": (gpnoise.diagnostics.ljung_box, {"series": z[:, 0], "lags": 3}),
        "chi2_band": (gpnoise.diagnostics.chi2_band, {"dof": 1, "count": 10, "level": 0.95}),
        "constant_velocity": (gpnoise.constant_velocity, {"dt": None, "accel_var": 1.0, "dims": 2, "prior_var": 1.0}),
        "random_walk": (gpnoise.random_walk, {"position_var": 1.0, "dims": 1, "prior_var": 1.0, "dt": 0.1}),
        "Matern32": (Matern32, {"variance": 1.0, "lengthscale": 1.0}),
        "associate": (gpnoise.data.associate, {"estimate_t": t, "reference_t": t, "max_dt": 0.01}),
        "position_error": (gpnoise.data.position_error, {"estimate": est, "reference": est, "max_dt": 0.01,
                                                         "align": "se3", "min_pairs": 3}),
        "acf": (gpnoise.series.acf, {"v": z, "max_lag": 3}),
    }  # fmt: skip


ENTRY_POINTS = _entry_points()
SLOTS = [(name, arg) for name, (_, kwargs) in ENTRY_POINTS.items() for arg in kwargs]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(slot=st.sampled_from(SLOTS), garbage=GARBAGE)
def test_every_entry_point_answers_garbage_with_input_error_or_a_finite_answer(slot, garbage):
    name, arg = slot
    function, kwargs = ENTRY_POINTS[name]
    with warnings.catch_warnings():
        for category in (CostWarning, LengthscaleWarning, DenseLikelihoodWarning):
            warnings.simplefilter("ignore", category)
        try:
            answer = function(**{**kwargs, arg: garbage})
        except InputError as error:
            assert "\n" not in str(error)
            return
    for field in ("mean", "cov", "log_pred", "total"):
        if not isinstance(answer, np.ndarray) and isinstance(getattr(answer, field, None), (np.ndarray, float)):
            assert np.all(np.isfinite(getattr(answer, field))), (name, arg, field)
    if isinstance(answer, (np.ndarray, float)):
        assert np.all(np.isfinite(answer) | np.isnan(np.asarray(answer))), (name, arg)  # NaN: an undefined ACF
