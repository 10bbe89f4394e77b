"""``gpnoise fuse``: a configuration with [sensor.NAME] sections and one CSV per sensor; the estimates are
gpnoise.fuse's, and bad configurations give one line and exit code 2."""

from __future__ import annotations

import numpy as np
import pytest

import gpnoise
from gpnoise.apps.cli import main
from gpnoise.kernels import Exponential, Matern32, White

CONFIG = """[system]
model = "constant_velocity"
accel_var = 0.05
prior_var = 4.0

[sensor.odometry]
file = "odometry.csv"
kernel = "matern32+white"
variance = 0.04
lengthscale = 3.0
white_variance = 1e-4

[sensor.gnss]
file = "gnss.csv"
axes = [0]
kernel = "exponential+white"
variance = 0.5
lengthscale = 20.0
white_variance = 0.05
"""


def _write(folder, rng):
    """A 2-axis odometry at ~30 Hz and a GNSS fixing the first axis at ~1 Hz, on irregular clocks, cells missing."""
    fast = np.cumsum(rng.uniform(0.02, 0.05, 400))
    slow = np.cumsum(rng.uniform(0.7, 1.3, int(fast[-1]) - 1))
    odometry = np.column_stack([fast, np.cumsum(rng.normal(0, 0.05, (fast.size, 2)), axis=0)])
    odometry[10, 2] = np.nan
    gnss = np.column_stack([slow, 0.1 * slow + rng.normal(0, 0.2, slow.size)])
    for name, table, header in (("odometry", odometry, "t,x,y"), ("gnss", gnss, "t,x")):
        lines = [header] + [",".join("" if np.isnan(v) else repr(float(v)) for v in row) for row in table]
        (folder / f"{name}.csv").write_text("\n".join(lines) + "\n")
    (folder / "fusion.toml").write_text(CONFIG)
    return odometry, gnss


def _library_result(odometry, gnss, method="augmented"):
    system = gpnoise.constant_velocity(accel_var=0.05, dims=2, prior_var=4.0)
    first = [odometry[0, 1], odometry[0, 2]]  # the state starts at the earliest report of each axis
    system = gpnoise.ContinuousLinear(A=system.A, L=system.L, Qc=system.Qc, H=system.H,
                                      x0=[first[0], 0.0, first[1], 0.0], P0=system.P0)  # fmt: skip
    sensors = [gpnoise.Sensor("odometry", odometry[:, 0], odometry[:, 1:], H=[[1.0, 0, 0, 0], [0, 0, 1.0, 0]],
                              noise=Matern32(0.04, 3.0) + White(1e-4)),
               gpnoise.Sensor("gnss", gnss[:, 0], gnss[:, 1], H=[[1.0, 0, 0, 0]],
                              noise=Exponential(0.5, 20.0) + White(0.05))]  # fmt: skip
    return gpnoise.fuse(system, sensors, method=method)


@pytest.mark.parametrize("method", ["augmented", "kalman"])
def test_fuse_writes_the_libraries_estimates(tmp_path, rng, capsys, method):
    odometry, gnss = _write(tmp_path, rng)
    out = tmp_path / "estimates.csv"
    assert main(["fuse", "--config", str(tmp_path / "fusion.toml"), "--method", method, "-o", str(out)]) == 0
    table = np.genfromtxt(out, delimiter=",", names=True)
    expected = _library_result(odometry, gnss, method)
    np.testing.assert_array_equal(table["t"], expected.t)
    np.testing.assert_allclose(table["p0"], expected.mean[:, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(table["cov_p1_v1"], expected.cov[:, 2, 3], rtol=1e-12, atol=1e-15)
    err = capsys.readouterr().err
    assert "sensor gnss:" in err and f"{method} filter, 2 sensors" in err
    nis = expected.sensors["gnss"].nis
    assert f"mean NIS {np.mean(nis):.3f}" in err


def test_fuse_fit_prints_every_sensors_parameters(tmp_path, rng, capsys):
    _write(tmp_path, rng)
    out = tmp_path / "estimates.csv"
    assert main(["fuse", "--config", str(tmp_path / "fusion.toml"), "--fit", "--restarts", "1", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "fitted odometry: matern32+white variance" in err and "fitted gnss: exponential+white" in err
    assert out.stat().st_size > 0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda text: text.replace('file = "gnss.csv"', 'file = "missing.csv"'), "missing.csv"),
        (
            lambda text: text.replace("axes = [0]", "axes = [3]").replace(
                "prior_var = 4.0", "prior_var = 4.0\naxes = 2"
            ),
            "sensor.gnss: axes must be integers from 0 to 1",
        ),
        (lambda text: text.replace("axes = [0]", "axes = [0, 1]"), "position axis of each of its 1 column"),
        (lambda text: text.replace("lengthscale = 20.0\n", ""), "sensor.gnss: kernel exponential+white needs"),
        (lambda text: text.replace("white_variance = 0.05", "white_variance = 0.05\nperiod = 1.0"), "sensor.gnss"),
        (lambda text: text.split("[sensor.odometry]")[0], "no [sensor.NAME] section"),
        (lambda text: text + '\n[filter]\nmethod = "ukf"\n', "filter: method must be one of"),
        (lambda text: text + '\n[noise]\nkernel = "white"\n', "unknown section(s) noise"),
        (lambda text: text.replace('model = "constant_velocity"', 'model = "matrices"'), "axes goes with a motion"),
    ],
)
def test_fuse_configuration_errors_are_one_line(tmp_path, rng, capsys, change, message):
    _write(tmp_path, rng)
    config = tmp_path / "fusion.toml"
    config.write_text(change(config.read_text()))
    assert main(["fuse", "--config", str(config), "-o", str(tmp_path / "out.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err, err
    assert not (tmp_path / "out.csv").exists()


def test_fuse_refuses_to_overwrite_an_input(tmp_path, rng, capsys):
    _write(tmp_path, rng)
    assert main(["fuse", "--config", str(tmp_path / "fusion.toml"), "-o", str(tmp_path / "gnss.csv")]) == 2
    assert "-o" in capsys.readouterr().err
