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
def test_demo_with_real_data(tmp_path, monkeypatch):
    monkeypatch.delenv("GPNOISE_DATA", raising=False)  # the embedded copy, as on a fresh install
    assert main(["demo", "--out", str(tmp_path / "out"), "--seeds", "2", "--quick"]) == 0
    report = (tmp_path / "out" / "report.md").read_text()
    figures = ("acf_fr1_xyz.png", "noise_model_fr1_xyz.png", "comparison_fr1_xyz.png", "posterior_fr1_xyz.png",
               "field_pair_fr1_xyz.png")  # fmt: skip
    for figure in figures:
        assert (tmp_path / "out" / figure).stat().st_size > 10_000
        assert f"]({figure})" in report
    assert "| exponential+white |" in report
    assert "Real-noise filtering" in report
    # The measurement-only fits, with and without the calibration prior, beside the ground-truth reference.
    assert "## 3. Without ground truth" in report
    for label in ("| ML-II from z alone |", "| NUTS from z, calibration prior |", "| NUTS from z, default priors |",
                  "| reference: noise series (truth) + ML accel_var |"):  # fmt: skip
        assert label in report
    # Every posterior the report draws on states its convergence; at --quick's 100 + 100 some have not converged.
    for opening in ("The posterior mixture's draws: NUTS of ", "The calibration posterior (the noise series of the "
                    "first half), 4 x 100 draws: worst r_hat ", "The field posterior with the calibration prior, 4 x "
                    "100 draws", "With the default priors, 4 x 100 draws"):  # fmt: skip
        assert opening in report
    assert "NOT converged (r_hat < 1.01, bulk ESS >= 400): not sampled again here" in report
    _check_report(tmp_path / "out")  # report.html embeds the real-data figures and tables too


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
def test_bad_arguments_exit_2_with_one_line(args, message):
    done = run_cli(*args)
    assert done.returncode == 2
    assert message in done.stderr
    assert "Traceback" not in done.stderr


def test_output_path_that_is_a_file_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    done = run_cli("demo", "--out", str(blocker / "sub"), "--seeds", "1", "--no-real")
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert "--out: cannot create directory" in done.stderr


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


def test_filter_command_matches_the_library(tmp_path):
    import numpy as np

    import gpnoise

    t, z, system, kernel = _measurement_csv(tmp_path)
    config = tmp_path / "model.toml"
    config.write_text(
        '[system]\nmodel = "constant_velocity"\naccel_var = 0.5\nposition_var = 1.0\nvelocity_var = 1.0\n'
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
    ],
)
def test_filter_command_errors_are_one_line(tmp_path, extra, config_text, message):
    _measurement_csv(tmp_path)
    args = ["filter", str(tmp_path / "z.csv"), "-o", str(tmp_path / "o.csv"), *extra]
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
    args += ["--param", "lengthscale=0.5", "--param", "white_variance=1e-4"]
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
    args = ["filter", str(tmp_path / "z.csv"), "--kernel", kernel, "--model", "random_walk"]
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
def test_every_subcommand_help_has_an_example(command):
    done = run_cli(command, "--help")
    assert done.returncode == 0
    assert f"gpnoise {command} " in done.stdout.split("example")[-1]
