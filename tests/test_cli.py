"""The command line: real runs, and one-line errors with exit code 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from gpnoise.apps.cli import main
from tests.test_html_report import _check_report


def test_demo_without_real_data_writes_figures_and_a_report(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "out"), "--seeds", "3", "--no-real"]) == 0
    report = (tmp_path / "out" / "report.md").read_text()
    for label in ("kalman (white)", "paper N=2", "paper N=5", "paper full", "ar N=5", "exact (augmented)"):
        assert f"| {label} |" in report
    for figure in ("acf_simulated.png", "filters_paper_example.png", "nees_paper_example.png"):
        assert (tmp_path / "out" / figure).stat().st_size > 10_000
        assert f"]({figure})" in report
    assert "exact (augmented)" in capsys.readouterr().out


@pytest.mark.short_chains
@pytest.mark.slow
def test_demo_with_real_data(tmp_path, monkeypatch):
    monkeypatch.delenv("GPNOISE_DATA", raising=False)  # the embedded copy, as on a fresh install
    assert main(["demo", "--out", str(tmp_path / "out"), "--seeds", "2", "--quick"]) == 0
    report = (tmp_path / "out" / "report.md").read_text()
    for figure in ("acf_fr1_xyz.png", "noise_model_fr1_xyz.png", "comparison_fr1_xyz.png", "posterior_fr1_xyz.png"):
        assert (tmp_path / "out" / figure).stat().st_size > 10_000
        assert f"]({figure})" in report
    assert "This is the quick run" in report
    assert "| exponential+white |" in report
    assert "Real-noise filtering" in report
    # NUTS for the three families ML-II ranks first, and the sentence that says what --full adds.
    nuts = report[report.index("### Kernel comparison (NUTS") : report.index("![Posterior trace]")]
    assert nuts.count("+white |") == 3, nuts
    assert "`gpnoise demo --full` samples all of them" in nuts
    assert "## 3. Without ground truth" not in report  # --full only
    # Every posterior the report draws on states its convergence; at --quick's 100 + 100 some have not converged.
    assert "The posterior mixture's draws: NUTS of " in report
    assert "NOT converged (r_hat < 1.01, bulk ESS >= 400): not sampled again here" in report
    _check_report(tmp_path / "out")  # report.html embeds the real-data figures and tables too


@pytest.mark.short_chains
@pytest.mark.slow
def test_demo_full_samples_every_family_stacks_one_and_fits_from_measurements(tmp_path, monkeypatch):
    from gpnoise.apps import demo

    # --full's path on a small scale: two families sampled, one stacked, short chains, two families checked
    monkeypatch.setattr(demo, "NUTS_FAMILIES", ("exponential+white",))
    monkeypatch.setattr(demo, "FULL_ONLY", ("matern32+white",))
    monkeypatch.setattr(demo, "STACKED", "exponential+white")
    monkeypatch.setattr(demo, "CHECK_FAMILIES", ("exponential+white", "matern32+white"))
    monkeypatch.setattr(demo, "DEMO_DRAWS", 60)
    monkeypatch.setattr(demo, "FULL_RETRIES", 0)
    assert main(["demo", "--out", str(tmp_path / "out"), "--seeds", "2", "--full"]) == 0
    report = (tmp_path / "out" / "report.md").read_text()
    assert "This is the full run" in report
    nuts = report[report.index("### Kernel comparison (NUTS") : report.index("![Posterior trace]")]
    assert "| exponential+white |" in nuts and "| matern32+white |" in nuts
    assert "exponential+white, 4 chains stacked (weights " in nuts
    assert "## 3. Without ground truth" in report
    for label in ("| ML-II from z alone |", "| NUTS from z, calibration prior |", "| NUTS from z, default priors |",
                  "| reference: noise series (truth) + ML accel_var |"):  # fmt: skip
        assert label in report
    for opening in ("The calibration posterior (the noise series of the first half), 4 x 60 draws: worst r_hat ",
                    "The field posterior with the calibration prior, 4 x 60 draws", "With the default priors, 4 x 60 "
                    "draws"):  # fmt: skip
        assert opening in report
    assert (tmp_path / "out" / "field_pair_fr1_xyz.png").stat().st_size > 10_000
    assert "| real data: NUTS for exponential+white, its chains stacked |" in report


def test_demo_quick_and_full_exclude_each_other(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["demo", "--quick", "--full"])
    assert exit_.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_with_a_wrong_data_path_is_a_one_line_error(tmp_path):
    done = run_cli("demo", "--out", str(tmp_path / "o"), "--data", str(tmp_path), "--seeds", "1")
    assert done.returncode == 2
    assert "no tum_fr1_xyz dataset here" in done.stderr
    assert done.stderr.strip().count("\n") == 0, done.stderr


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gpnoise.apps.cli", *args], capture_output=True, text=True, check=False
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("demo", "--seeds", "0"), "expected a positive integer"),
        (("fit", "noise.csv", "--draws", "x"), "expected a positive integer"),
        (("nonsense",), "invalid choice"),
    ],
)
@pytest.mark.slow
def test_bad_arguments_exit_2_with_one_line(args, message):
    done = run_cli(*args)
    assert done.returncode == 2
    assert message in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.slow
def test_output_path_that_is_a_file_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    done = run_cli("demo", "--out", str(blocker / "sub"), "--seeds", "1", "--no-real")
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert "--out: cannot create directory" in done.stderr


@pytest.mark.slow
def test_help_gives_an_example():
    done = run_cli("demo", "--help")
    assert done.returncode == 0
    assert "gpnoise demo --out" in done.stdout


@pytest.fixture(scope="module")
def noise_csv(tmp_path_factory):
    import numpy as np

    import gpnoise
    from gpnoise.data import write_noise_csv
    from gpnoise.kernels import Matern32, White

    t = 0.1 * np.arange(200)
    v = gpnoise.simulate.noise(Matern32(1.0, 1.0) + White(0.01), t, 2, rng=1)
    path = tmp_path_factory.mktemp("cli") / "noise.csv"
    write_noise_csv(path, t, v, ("x", "y"))
    return path


@pytest.mark.slow
def test_fit_ml2_json(noise_csv):
    import json

    import gpnoise
    from gpnoise.data import read_noise_csv

    done = run_cli("fit", str(noise_csv), "--kernel", "matern32+white", "--json")
    assert done.returncode == 0, done.stderr
    payload = json.loads(done.stdout)
    assert payload["kernel"] == "matern32+white" and payload["method"] == "ml2"
    # the library's fit of the same file, number for number (JSON keeps a double's shortest round-trip decimal)
    series = read_noise_csv(noise_csv)
    fit = gpnoise.fit_ml2(series.v, series.t, "matern32+white")
    assert payload["params"] == dict(fit.params) and payload["log_likelihood"] == fit.log_likelihood
    assert "restart" not in done.stderr  # --json: the one JSON object and nothing else


@pytest.mark.slow
def test_fit_nuts_json_with_diagnostics_and_saved_posterior(noise_csv, tmp_path):
    import json

    import arviz as az
    import xarray as xr

    out = tmp_path / "post.nc"
    args = ("fit", str(noise_csv), "--kernel", "matern32+white", "--method", "nuts", "--json")
    done = run_cli(*args, "--draws", "150", "--tune", "150", "--chains", "2", "--seed", "3", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "Initializing NUTS" not in done.stderr  # PyMC's set-up chatter is not the command's output
    payload = json.loads(done.stdout)
    assert set(payload["diagnostics"]) == {"r_hat", "ess_bulk", "divergences"}
    tree = xr.open_datatree(out)
    assert tree["log_likelihood"]["v"].shape == (2, 150, 200, 2)
    # the printed summary is the saved posterior's, by ArviZ
    names = ("variance", "lengthscale", "white_variance")
    assert payload["diagnostics"]["divergences"] == int(tree["sample_stats"]["diverging"].sum())
    rhat, ess = az.rhat(tree), az.ess(tree)
    for name in names:
        assert payload["params"][name] == float(tree["posterior"][name].mean())
        assert payload["diagnostics"]["r_hat"][name] == pytest.approx(float(rhat[name]), rel=1e-12)
        assert payload["diagnostics"]["ess_bulk"][name] == pytest.approx(float(ess[name]), rel=1e-12)


@pytest.mark.slow
def test_compare_json_best_first(noise_csv):
    import json

    done = run_cli("compare", str(noise_csv), "--kernels", "white,exponential+white,matern32+white", "--json")
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)
    assert rows[0]["kernel"] == "matern32+white"
    assert set(rows[0]) == {"kernel", "elpd", "elpd_diff", "dse", "weight"}
    assert rows[0]["elpd"] > rows[-1]["elpd"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("fit", "{csv}", "--kernel", "matern33"), "unknown kernel family 'matern33'"),
        (("fit", "{bad}"), "no time column 't'"),
        (("fit", "{unsorted}"), ":4: times must be strictly increasing"),
        (("fit", "/no/such/file.csv"), "no such file"),
        (("fit", "{csv}", "--out", "x.nc"), "--out: saving a posterior needs --method nuts"),
        (("compare", "{csv}", "--kernels", "white"), "at least two"),
    ],
)
@pytest.mark.slow
def test_fit_and_compare_errors_are_one_line_exit_2(noise_csv, tmp_path, args, message):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,x\n0,1\n1,2\n")
    unsorted = tmp_path / "unsorted.csv"
    unsorted.write_text("t,x\n0,1\n2,2\n1,3\n")
    filled = [a.format(csv=noise_csv, bad=bad, unsorted=unsorted) for a in args]
    done = run_cli(*filled)
    assert done.returncode == 2
    assert message in done.stderr
    assert done.stderr.strip().count("\n") == 0, done.stderr


@pytest.mark.slow
def test_noise_command_writes_the_error_series(tmp_path):
    import numpy as np
    from scipy.spatial.transform import Rotation

    from gpnoise.data import read_noise_csv

    rng = np.random.default_rng(0)
    t = np.arange(100) * 0.033
    truth = np.cumsum(rng.normal(scale=0.01, size=(100, 3)), axis=0)
    error = rng.normal(scale=0.002, size=(100, 3))
    rotation = Rotation.from_euler("z", 30, degrees=True)
    moved = rotation.apply(truth + error) + np.array([1.0, 2.0, 3.0])  # the estimate lives in another frame
    quat = np.tile([0, 0, 0, 1.0], (100, 1))
    (tmp_path / "ref.txt").write_text("\n".join(" ".join(map(str, (t[i], *truth[i], *quat[i]))) for i in range(100)))
    lines = [" ".join(map(str, (t[i] + 0.004, *moved[i], *quat[i]))) for i in range(100)]
    (tmp_path / "est.txt").write_text("\n".join([*lines[:50], lines[49], *lines[50:]]))  # one repeated stamp
    out = tmp_path / "noise.csv"
    done = run_cli("noise", str(tmp_path / "est.txt"), str(tmp_path / "ref.txt"), "-o", str(out))
    assert done.returncode == 0, done.stderr
    assert "dropped 1 poses with repeated timestamps" in done.stderr
    series = read_noise_csv(out)
    assert series.axes == ("x", "y", "z")
    centred = error - error.mean(axis=0)
    # Recovered up to what the rigid fit absorbs of the noise itself (a small rotation).
    assert np.max(np.abs(series.v - centred)) < 1e-3
    for axis in range(3):
        assert np.corrcoef(series.v[:, axis], centred[:, axis])[0, 1] > 0.95


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("noise", "/no/est.txt", "{ref}", "-o", "x.csv"), "/no/est.txt: no such file"),
        (("noise", "{garbage}", "{ref}", "-o", "x.csv"), "not a text file"),
        (("noise", "{ref}", "{ref}", "--max-dt", "-1", "-o", "x.csv"), "expected a positive number of seconds"),
        (("noise", "{ref}", "{far}", "-o", "x.csv"), "only 0 estimate poses lie within max_dt"),
    ],
)
@pytest.mark.slow
def test_noise_command_errors(tmp_path, args, message):
    (tmp_path / "ref.txt").write_text("\n".join(f"{i} 0 0 {i} 0 0 0 1" for i in range(20)))
    (tmp_path / "far.txt").write_text("\n".join(f"{i + 1000} 0 0 {i} 0 0 0 1" for i in range(20)))
    (tmp_path / "garbage.txt").write_bytes(b"\x89PNG\r\n\x1a\n")
    filled = [
        a.format(ref=tmp_path / "ref.txt", far=tmp_path / "far.txt", garbage=tmp_path / "garbage.txt") for a in args
    ]
    done = run_cli(*filled)
    assert done.returncode == 2
    assert message in done.stderr
    assert done.stderr.strip().count("\n") == 0, done.stderr


def _measurement_csv(tmp_path):
    import numpy as np

    import gpnoise
    from gpnoise.data import write_noise_csv
    from gpnoise.kernels import Matern32, White

    t = 0.1 * np.arange(120)
    system = gpnoise.constant_velocity(0.1, accel_var=0.5, dims=2)
    kernel = Matern32(0.01, 0.5) + White(1e-4)
    run = gpnoise.simulate.trajectory(system, t, kernel, rng=3)
    z = run.z.copy()
    z[10, 0] = np.nan
    write_noise_csv(tmp_path / "z.csv", t, z, ("x", "y"))
    return t, z, system, kernel


@pytest.mark.slow
def test_filter_command_matches_the_library(tmp_path):
    import numpy as np

    import gpnoise

    t, z, system, kernel = _measurement_csv(tmp_path)
    config = tmp_path / "model.toml"
    config.write_text(
        '[system]\nmodel = "constant_velocity"\naccel_var = 0.5\nprior_var = 1.0\n'
        '[noise]\nkernel = "matern32+white"\nvariance = 0.01\nlengthscale = 0.5\nwhite_variance = 1e-4\n'
        '[filter]\nmethod = "augmented"\n'
    )
    out = tmp_path / "est.csv"
    done = run_cli("filter", str(tmp_path / "z.csv"), "--config", str(config), "-o", str(out))
    assert done.returncode == 0, done.stderr
    lines = out.read_text().splitlines()
    assert lines[0].split(",")[:5] == ["t", "p0", "v0", "p1", "v1"]
    table = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    x0 = np.array([z[0, 0], 0.0, z[0, 1], 0.0])
    reference_system = gpnoise.LinearGaussian(F=system.F, H=system.H, Q=system.Q, x0=x0, P0=np.eye(4))
    irregular = gpnoise.constant_velocity(np.diff(t), 0.5, dims=2)
    reference_system = gpnoise.LinearGaussian(F=irregular.F, H=irregular.H, Q=irregular.Q, x0=x0, P0=np.eye(4))
    expected = gpnoise.filter(reference_system, z, t, noise=kernel)
    np.testing.assert_allclose(table[:, 1:5], expected.mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(table[:, 5], expected.cov[:, 0, 0], rtol=1e-9)
    # Flags override the file.
    paper = tmp_path / "paper.csv"
    done = run_cli(
        "filter",
        str(tmp_path / "z.csv"),
        "--config",
        str(config),
        "--method",
        "paper",
        "--window",
        "3",
        "-o",
        str(paper),
    )
    assert done.returncode == 0, done.stderr
    assert "paper filter" in done.stderr
    # --window auto --k-min: the library's k_min rule for the config's kernel on the file's times
    from gpnoise.filters.windows import correlation_window

    chosen = correlation_window([kernel, kernel], t, 0.1)
    done = run_cli("filter", str(tmp_path / "z.csv"), "--config", str(config), "--method", "paper", "--window", "auto",
                   "--k-min", "0.1", "-o", str(paper))  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"window N = {chosen}," in done.stderr and chosen > 1
    rows = np.array([[float(x) for x in line.split(",")] for line in paper.read_text().splitlines()[1:]])
    expected = gpnoise.filter(reference_system, z, t, noise=kernel, method="paper", window=chosen)
    np.testing.assert_allclose(rows[:, 1:5], expected.mean, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("extra", "config_text", "message"),
    [
        (["--kernel", "bogus"], None, "unknown kernel family 'bogus'"),
        (["--kernel", "matern32"], None, "needs variance, lengthscale"),
        (["--param", "variance"], None, "--param: expected name=value"),
        (["--param", "variance=abc"], None, "--param variance: expected a finite number, got 'abc'"),
        ([], "[system\nmodel=1", "not valid TOML"),
        ([], "[sytem]\nmodel='x'\n", "unknown section(s) sytem"),
        ([], "[system]\nmodel='spline'\n[noise]\nkernel='white'\nvariance=1.0\n", "unknown model 'spline'"),
        (
            ["--method", "kalman", "--window", "3"],
            "[noise]\nkernel='white'\nvariance=1.0\n",
            "only the 'paper', 'paper_conditioned', 'ar' methods take a window",
        ),
        (
            ["--method", "paper", "--window", "auto"],
            "[noise]\nkernel='white'\nvariance=1.0\n",
            "window: 'auto' needs exactly one of k_min",
        ),
        (
            ["--method", "paper", "--window", "auto", "--k-min", "3"],
            "[noise]\nkernel='white'\nvariance=1.0\n",
            "k_min: expected a correlation in (0, 1), got 3.0",
        ),
        (["--method", "paper", "--window", "wide"], None, "--window: expected a positive integer, got 'wide'"),
    ],
)
@pytest.mark.slow
def test_filter_command_errors_are_one_line(tmp_path, extra, config_text, message):
    _measurement_csv(tmp_path)
    args = ["filter", str(tmp_path / "z.csv"), "-o", str(tmp_path / "o.csv"), "--accel-var", "0.5", *extra]
    if config_text is not None:
        (tmp_path / "c.toml").write_text(config_text)
        args += ["--config", str(tmp_path / "c.toml")]
    done = run_cli(*args)
    assert done.returncode == 2
    assert message in done.stderr, done.stderr
    assert done.stderr.strip().count("\n") == 0, done.stderr


def test_a_long_filter_run_shows_progress_and_writes_the_same_rows(tmp_path, monkeypatch, capsys):
    from gpnoise.filters import api

    _measurement_csv(tmp_path)
    args = ["filter", str(tmp_path / "z.csv"), "--kernel", "matern32+white", "--param", "variance=0.01"]
    args += ["--accel-var", "0.5", "--param", "lengthscale=0.5", "--param", "white_variance=1e-4"]
    assert main([*args, "-o", str(tmp_path / "whole.csv")]) == 0
    assert "steps (" not in capsys.readouterr().err  # one piece: nothing to report
    monkeypatch.setattr(api, "CHUNK_STEPS", 50)
    assert main([*args, "-o", str(tmp_path / "pieces.csv")]) == 0
    progress = [line for line in capsys.readouterr().err.splitlines() if " steps (" in line]
    assert [line.split(":")[1].split("(")[0].strip() for line in progress] == [
        "50 / 120 steps",
        "100 / 120 steps",
        "120 / 120 steps",
    ]
    assert (tmp_path / "pieces.csv").read_text() == (tmp_path / "whole.csv").read_text()


@pytest.mark.parametrize(
    ("kernel", "params"),
    [("icm:matern32+white", {"variance_0": 0.01, "variance_1": 0.02, "cpc_odds_1_0": 3.0, "lengthscale": 0.5,
                             "white_variance_0": 1e-4, "white_variance_1": 2e-4}),
     ("scaled:matern32+white", {"variance_0": 0.01, "variance_1": 0.02, "lengthscale": 0.5,
                                "white_variance_0": 1e-4, "white_variance_1": 2e-4})],
)  # fmt: skip
def test_the_filter_command_takes_scaled_and_coregionalised_noise(tmp_path, monkeypatch, capsys, kernel, params):
    # Both were refused: the family was parsed without the series' axes, and a Coregional kernel in one piece
    # was passed on as a list of kernels.
    import numpy as np

    import gpnoise
    from gpnoise.families import family
    from gpnoise.filters import api

    t, z, _, _ = _measurement_csv(tmp_path)
    args = ["filter", str(tmp_path / "z.csv"), "--kernel", kernel, "--model", "random_walk", "--position-var", "0"]
    args += [item for name, value in params.items() for item in ("--param", f"{name}={value}")]
    assert main([*args, "-o", str(tmp_path / "whole.csv")]) == 0
    said = capsys.readouterr().err
    monkeypatch.setattr(api, "CHUNK_STEPS", 50)
    assert main([*args, "-o", str(tmp_path / "pieces.csv")]) == 0
    assert (tmp_path / "pieces.csv").read_text() == (tmp_path / "whole.csv").read_text()
    noise = family(kernel, dims=2).kernels(params)
    first = np.array([z[0, 0], z[0, 1]])
    system = gpnoise.LinearGaussian(F=np.eye(2), H=np.eye(2), Q=np.zeros((2, 2)), x0=first, P0=np.eye(2))
    expected = gpnoise.filter(system, z, t, noise=noise)
    assert f"log-likelihood {expected.log_likelihood:.3f}" in said
    table = np.loadtxt(tmp_path / "whole.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, 1:3], expected.mean, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("command", ["demo", "fit", "compare", "noise", "filter"])
@pytest.mark.slow
def test_every_subcommand_help_has_an_example(command):
    done = run_cli(command, "--help")
    assert done.returncode == 0
    assert f"gpnoise {command} " in done.stdout.split("example")[-1]


@pytest.mark.slow
def test_version_is_the_package_version():
    import gpnoise

    done = run_cli("--version")
    assert done.returncode == 0 and done.stdout.strip() == f"gpnoise {gpnoise.__version__}"


def _fit_json(capsys, *args: str) -> dict:
    import json

    capsys.readouterr()
    assert main(["fit", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _table(path):
    import numpy as np

    return np.loadtxt(path, delimiter=",", skiprows=1)


def _cv_start(z, accel_var: float):
    """The filter command's constant-velocity system, built with the library: the state starts at the first
    observed values with variance 1 (prior_var)."""
    from dataclasses import replace

    import numpy as np

    import gpnoise

    x0 = np.array([z[0, 0], 0.0, z[0, 1], 0.0])
    return replace(gpnoise.constant_velocity(None, accel_var, dims=2, prior_var=1.0), x0=x0)


def test_fit_json_then_filter_noise_is_the_library_filter_with_the_fitted_kernel(tmp_path, capsys):
    import numpy as np

    import gpnoise
    from gpnoise.data import write_noise_csv

    t, z, _, kernel = _measurement_csv(tmp_path)
    write_noise_csv(tmp_path / "noise.csv", t, gpnoise.simulate.noise(kernel, t, 2, rng=5), ("x", "y"))
    payload = _fit_json(capsys, str(tmp_path / "noise.csv"))  # the default family, matern32+white
    (tmp_path / "fit.json").write_text(__import__("json").dumps(payload))
    fit = gpnoise.fit_ml2(gpnoise.data.read_noise_csv(tmp_path / "noise.csv").v, t, "matern32+white")
    assert payload["kernel"] == "matern32+white" and payload["params"] == dict(fit.params)
    out = tmp_path / "est.csv"
    assert main(["filter", str(tmp_path / "z.csv"), "--noise", str(tmp_path / "fit.json"), "--accel-var", "0.5",
                 "-o", str(out)]) == 0  # fmt: skip
    expected = gpnoise.filter(_cv_start(z, 0.5), z, t, noise=fit.kernel)
    assert f"log-likelihood {expected.log_likelihood:.3f}" in capsys.readouterr().err
    table = _table(out)
    np.testing.assert_allclose(table[:, 1:5], expected.mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(table[:, 5], expected.cov[:, 0, 0], rtol=1e-9)


def test_a_posterior_netcdf_is_propagated_by_filter_noise_as_filter_draws_does(tmp_path, capsys):
    import numpy as np
    import xarray as xr

    import gpnoise
    from gpnoise.data import write_noise_csv
    from gpnoise.families import family

    t, z, _, kernel = _measurement_csv(tmp_path)
    write_noise_csv(tmp_path / "noise.csv", t, gpnoise.simulate.noise(kernel, t, 2, rng=5), ("x", "y"))
    post = tmp_path / "post.nc"
    _fit_json(capsys, str(tmp_path / "noise.csv"), "--method", "laplace", "--chains", "2", "--draws", "60",
              "--seed", "1", "--out", str(post))  # fmt: skip
    tree = xr.open_datatree(post).load()
    system = _cv_start(z, 0.5)
    base = ["filter", str(tmp_path / "z.csv"), "--noise", str(post), "--accel-var", "0.5", "-o"]
    # --draws N: that many of the posterior's draws (seed 0), written as their mixture
    assert main([*base, str(tmp_path / "draws.csv"), "--draws", "20"]) == 0
    draws = gpnoise.filter_draws(system, z, t, "matern32+white", tree, num_draws=20, random_seed=0)
    assert draws.mean.shape[0] == 20 and "20 draw(s)" in capsys.readouterr().err
    mixture, table = draws.mixture(), _table(tmp_path / "draws.csv")
    np.testing.assert_allclose(table[:, 1:5], mixture.mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(table[:, 5], mixture.cov[:, 0, 0], rtol=1e-9)
    # the default: 200 draws, or all of them when the posterior holds fewer (here 2 x 60)
    assert main([*base, str(tmp_path / "all.csv")]) == 0
    assert "120 draw(s)" in capsys.readouterr().err
    # --plug-in: the filter at the posterior mean
    assert main([*base, str(tmp_path / "mean.csv"), "--plug-in"]) == 0
    means = {name: float(tree["posterior"][name].mean()) for name in ("variance", "lengthscale", "white_variance")}
    expected = gpnoise.filter(system, z, t, noise=family("matern32+white", dims=2).kernels(means))
    np.testing.assert_allclose(_table(tmp_path / "mean.csv")[:, 1:5], expected.mean, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_a_fit_from_measurements_brings_its_motion_model_to_filter_noise(tmp_path, capsys):
    import json
    import warnings

    import numpy as np

    import gpnoise
    from gpnoise.errors import IdentifiabilityWarning

    t, z, _, _ = _measurement_csv(tmp_path)
    with warnings.catch_warnings():  # 120 steps: the CLI says the noise and motion are hard to tell apart
        warnings.simplefilter("default", IdentifiabilityWarning)
        assert main(["fit", str(tmp_path / "z.csv"), "--system", "constant_velocity", "--json"]) == 0
    said = capsys.readouterr()
    payload = json.loads(said.out)
    assert said.err.startswith("gpnoise fit: warning: fit_ml2: the noise variance's Laplace 95% interval")
    assert payload["system"] == "constant_velocity" and "accel_var" in payload["params"]
    (tmp_path / "fit.json").write_text(json.dumps(payload))
    assert main(["filter", str(tmp_path / "z.csv"), "--noise", str(tmp_path / "fit.json"), "-o",
                 str(tmp_path / "est.csv")]) == 0  # fmt: skip
    said = capsys.readouterr().err
    # the filter of the fitted noise and motion: its log-likelihood is the fit's own
    assert f"log-likelihood {payload['log_likelihood']:.3f}" in said
    params = {name: np.array([value]) for name, value in payload["params"].items()}
    expected = gpnoise.filter_draws("constant_velocity", z, t, "matern32+white", params).mixture()
    np.testing.assert_allclose(_table(tmp_path / "est.csv")[:, 1:5], expected.mean, rtol=1e-9, atol=1e-12)
    # its motion is the fit's: a second one on the command line is refused
    done = run_cli("filter", str(tmp_path / "z.csv"), "--noise", str(tmp_path / "fit.json"), "--accel-var", "1",
                   "-o", str(tmp_path / "x.csv"))  # fmt: skip
    assert done.returncode == 2 and "the fit brings its own constant_velocity motion model" in done.stderr


def test_constant_acceleration_in_the_filter_command_is_the_library_model(tmp_path, capsys):
    from dataclasses import replace

    import numpy as np

    import gpnoise

    t, z, _, kernel = _measurement_csv(tmp_path)
    args = ["filter", str(tmp_path / "z.csv"), "--model", "constant_acceleration", "--jerk-var", "0.2",
            "--prior-var", "2", "--kernel", "matern32+white", "--param", "variance=0.01", "--param",
            "lengthscale=0.5", "--param", "white_variance=1e-4", "-o", str(tmp_path / "est.csv")]  # fmt: skip
    assert main(args) == 0
    header = (tmp_path / "est.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["t", "p0", "v0", "a0", "p1", "v1", "a1"]
    x0 = np.array([z[0, 0], 0.0, 0.0, z[0, 1], 0.0, 0.0])
    system = replace(gpnoise.constant_acceleration(None, 0.2, dims=2, prior_var=2.0), x0=x0)
    expected = gpnoise.filter(system, z, t, noise=kernel)
    np.testing.assert_allclose(_table(tmp_path / "est.csv")[:, 1:7], expected.mean, rtol=1e-9, atol=1e-12)


WHITE = ["--kernel", "white", "--param", "variance=1"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--model", "random_walk", *WHITE], "random_walk model needs its intensity position_var (--position-var or"),
        (["--model", "constant_acceleration", *WHITE], "needs its intensity jerk_var (--jerk-var"),
        (["--draws", "5"], "--draws, --plug-in: only with a NetCDF posterior"),
        (["--noise", "{json}", "--kernel", "white"], "--noise: give the noise model once"),
        (["--noise", "{json}", "--plug-in"], "only with a NetCDF posterior"),
        (["--noise", "{csv}"], "is neither JSON (gpnoise fit --json) nor NetCDF"),
        (["--noise", "{other}"], "is not the JSON of gpnoise fit --json (no kernel and params)"),
        (["--noise", "{bad}"], "--noise {bad}: lengthscale must be positive, got -1"),
    ],
)
@pytest.mark.slow
def test_filter_noise_and_system_errors_are_one_line(tmp_path, extra, message):
    _measurement_csv(tmp_path)
    files = {"json": tmp_path / "fit.json", "csv": tmp_path / "z.csv", "other": tmp_path / "o.json",
             "bad": tmp_path / "bad.json"}  # fmt: skip
    files["json"].write_text('{"kernel": "white", "params": {"variance": 1.0}}')
    files["other"].write_text('{"variance": 1.0}')
    files["bad"].write_text('{"kernel": "matern32", "params": {"variance": 1.0, "lengthscale": -1}}')
    filled = [item.format(**files) for item in extra]
    done = run_cli("filter", str(files["csv"]), *filled, "-o", str(tmp_path / "out.csv"))
    assert done.returncode == 2
    assert message.format(**files) in done.stderr, done.stderr
    assert done.stderr.strip().count("\n") == 0, done.stderr


@pytest.mark.slow
def test_the_starting_covariance_is_prior_var_and_the_old_keys_are_refused(tmp_path):
    _measurement_csv(tmp_path)
    config = tmp_path / "old.toml"
    config.write_text('[system]\nmodel = "constant_velocity"\naccel_var = 0.5\nposition_var = 1.0\n'
                      '[noise]\nkernel = "white"\nvariance = 1.0\n')  # fmt: skip
    done = run_cli("filter", str(tmp_path / "z.csv"), "--config", str(config), "-o", str(tmp_path / "o.csv"))
    assert done.returncode == 2
    assert "unknown setting(s) position_var (accepted: model, accel_var, prior_var)" in done.stderr, done.stderr


@pytest.mark.slow
def test_the_sampler_flag_reaches_fit_posterior(noise_csv, monkeypatch, capsys):
    from gpnoise.fit import posterior

    seen = []

    def stop(*args, **kwargs):
        seen.append(kwargs["sampler"])
        raise SystemExit(7)  # the flag's arrival is what is tested, not a run of the sampler

    monkeypatch.setattr(posterior, "fit_posterior", stop)
    for extra in ([], ["--sampler", "pymc"]):
        with pytest.raises(SystemExit):
            main(["fit", str(noise_csv), "--method", "nuts", *extra])
    assert seen == ["nutpie", "pymc"]
    done = run_cli("fit", str(noise_csv), "--method", "nuts", "--sampler", "stan")
    assert done.returncode == 2 and "invalid choice: 'stan'" in done.stderr


@pytest.mark.slow
def test_help_states_every_family_and_the_one_default(capsys):
    from gpnoise.apps.cli.config import DEFAULT_FAMILY
    from gpnoise.families.registry import ALIASES, BASES

    for command in ("fit", "filter", "compare"):
        done = run_cli(command, "--help")
        text = " ".join(done.stdout.split())
        assert all(name in text for name in BASES if name not in ALIASES), command
        assert all(prefix in text for prefix in ("scaled:", "icm:", "lmc:", "dense:")), command
        if command != "compare":
            assert f"(default {DEFAULT_FAMILY})" in text or f"default {DEFAULT_FAMILY})" in text, command
