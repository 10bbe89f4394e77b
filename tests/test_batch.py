"""fit_many on a real Dask LocalCluster: equal to the serial loop, fault tolerant, resumable."""

from __future__ import annotations

import os
import signal

import arviz as az
import dask
import numpy as np
import pandas as pd
import pytest
from distributed import Client, LocalCluster

from gpnoise import InputError, fit_ml2
from gpnoise.apps.cli import main
from gpnoise.batch import fit_many, read_results, task_seed
from gpnoise.data.noise_csv import write_noise_csv
from gpnoise.fit.posterior import fit_posterior
from gpnoise.kernels import Exponential, White
from gpnoise.simulate import noise

KERNELS = ["exponential+white", "matern32"]


def _series(count: int, length: int, seed: int = 0) -> list[tuple[str, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    t = np.arange(length) * 0.1
    out = []
    for index in range(count):
        kernel = Exponential(variance=float(rng.uniform(0.5, 2.0)), lengthscale=float(rng.uniform(0.3, 2.0)))
        v = noise(kernel + White(variance=0.1), t, axes=2, rng=rng)
        v[rng.random(v.shape) < 0.05] = np.nan
        out.append((f"run{index}", t, v))
    return out


def _numbers(table: pd.DataFrame) -> pd.DataFrame:
    return table.drop(columns=["wall_time"])


@pytest.fixture(scope="module")
def cluster():
    free_port = {"dashboard_address": ":0"}  # not 8787, which another test's cluster may hold at the same moment
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None, scheduler_kwargs=free_port) as local:
        yield local


@pytest.mark.slow
def test_ml2_on_cluster_equals_serial_loop(cluster):
    items = _series(6, 400)
    with Client(cluster) as client:
        table = fit_many(items, KERNELS, client=client)
    serial = fit_many(items, KERNELS, client="serial")
    pd.testing.assert_frame_equal(_numbers(table), _numbers(serial), check_exact=True)  # to the last bit
    # and the serial loop is the plain one: fit_ml2 per item x family
    for (name, t, v), kernel in [(item, kernel) for item in items for kernel in KERNELS]:
        row = table[(table["item"] == name) & (table["kernel"] == kernel)].iloc[0]
        fit = fit_ml2(v, t, kernel)
        assert row["error"] == ""
        assert row["log_likelihood"] == fit.log_likelihood
        for param, value in fit.params.items():
            assert row[param] == value
        assert row["seed"] == task_seed(0, name, kernel)
    assert list(table["item"]) == [name for name, _, _ in items for _ in KERNELS]


@pytest.mark.short_chains
@pytest.mark.slow
def test_nuts_on_cluster_equals_serial_loop(cluster):
    items = _series(2, 150, seed=4)
    settings = {"draws": 100, "tune": 100, "chains": 2}
    table = fit_many(items, ["exponential+white"], method="nuts", client=cluster.scheduler_address, **settings)
    serial = fit_many(items, ["exponential+white"], method="nuts", client="serial", **settings)
    pd.testing.assert_frame_equal(_numbers(table), _numbers(serial), check_exact=True)  # to the last bit
    name, t, v = items[1]
    tree = fit_posterior(v, t, "exponential+white", random_seed=task_seed(0, name, "exponential+white"), cores=1,
                         **settings)  # fmt: skip
    row = table.iloc[1]
    assert row["variance"] == float(tree["posterior"]["variance"].mean())
    # each diagnostic is ArviZ's on the same posterior (an independent computation of the row's numbers)
    assert row["elpd_loo"] == float(az.loo(tree).elpd) and row["elpd_loo_se"] == float(az.loo(tree).se)
    summary = az.summary(tree, round_to="none")  # ArviZ's table, not the functions the row was computed with
    assert row["r_hat_max"] == pytest.approx(float(summary["r_hat"].max()), rel=1e-12)
    assert row["ess_bulk_min"] == pytest.approx(float(summary["ess_bulk"].min()), rel=1e-12)
    assert row["divergences"] == int(tree["sample_stats"]["diverging"].sum())


@pytest.mark.slow
def test_a_killed_worker_loses_no_item(cluster):
    items = _series(8, 3000, seed=1)
    with Client(cluster) as client:
        before = client.run(os.getpid)
        killed = []

        def kill_a_busy_worker(done, total, row):
            if killed:
                return
            busy = [address for address, keys in client.processing().items() if keys and address in before]
            if busy:
                os.kill(before[busy[0]], signal.SIGKILL)
                killed.append(busy[0])

        table = fit_many(items, KERNELS, client=client, progress=kill_a_busy_worker)
        client.wait_for_workers(2, timeout=60)
        after = client.run(os.getpid)
    assert killed, "no worker was busy to kill"
    assert before[killed[0]] not in after.values()  # that process is gone; the nanny started another
    assert (table["error"] == "").all()
    pd.testing.assert_frame_equal(
        _numbers(table), _numbers(fit_many(items, KERNELS, client="serial")), check_exact=True
    )


@pytest.mark.slow
def test_bad_files_give_error_rows_and_a_rerun_resumes(tmp_path, cluster):
    good = _series(3, 200, seed=2)
    paths = []
    for name, t, v in good:
        paths.append(str(tmp_path / f"{name}.csv"))
        write_noise_csv(paths[-1], t, v, axes=("x", "y"))
    corrupt, empty = tmp_path / "corrupt.csv", tmp_path / "empty.csv"
    corrupt.write_text("t,x\n0,1.0\n1,abc\n")
    empty.write_text("t,x\n0,\n1,\n2,\n")
    paths += [str(corrupt), str(empty)]
    output = tmp_path / "results.csv"
    with Client(cluster) as client:
        table = fit_many(paths, KERNELS, client=client, output=output)
    errors = table.set_index(["item", "kernel"])["error"]
    assert errors[str(corrupt), KERNELS[0]] == f"{corrupt}:3: not a number in column 'x': 'abc'"
    assert "every value is missing" in errors[str(empty), KERNELS[1]]
    assert (errors.drop(index=[str(corrupt), str(empty)], level=0) == "").all()
    on_disk = read_results(output)
    assert len(on_disk) == len(paths) * len(KERNELS)
    # A rerun refits nothing that finished: no task is sent (progress sees only the two error items' rows).
    seen = []
    again = fit_many(paths, KERNELS, client="serial", output=output, progress=lambda d, n, row: seen.append(row))
    assert sorted({row["item"] for row in seen}) == sorted([str(corrupt), str(empty)])
    pd.testing.assert_frame_equal(_numbers(again), _numbers(table), check_exact=False, rtol=1e-15)
    # the numbers read back from the file are the same doubles
    finished = again[again["error"] == ""]
    assert (finished["log_likelihood"].to_numpy() == table[table["error"] == ""]["log_likelihood"].to_numpy()).all()


def test_fit_many_rejects_bad_arguments():
    items = _series(1, 50)
    with pytest.raises(InputError, match="method: expected one of ml2, nuts"):
        fit_many(items, KERNELS, method="laplace", client="serial")
    with pytest.raises(InputError, match="unknown kernel family 'maternn'"):
        fit_many(items, ["maternn"], client="serial")
    with pytest.raises(InputError, match="the name 'run0' appears more than once"):
        fit_many(items + items, KERNELS, client="serial")
    with pytest.raises(InputError, match="scheduler: expected local:N"):
        fit_many(items, KERNELS, client="local:zero")
    with pytest.raises(InputError, match="scheduler: expected None, 'serial'"):
        fit_many(items, KERNELS, client=42)
    for address, why in (("tcp://", "missing port number"), ("abc://host:1", "unknown address scheme")):
        with pytest.raises(InputError, match=rf"^scheduler: '{address}' is not a scheduler address .*{why}"):
            fit_many(items, KERNELS, client=address)  # refused before a Client is made
    assert dask.config.get("scheduler", None) is None  # no half-made Client left as the session's default


def test_cli_fit_many_writes_the_table_and_exits_nonzero_on_error_rows(tmp_path, capsys):
    _, t, v = _series(1, 200, seed=3)[0]
    write_noise_csv(tmp_path / "a.csv", t, v, axes=("x", "y"))
    (tmp_path / "b.csv").write_text("t,x\n0,1\n0,2\n")
    output = tmp_path / "out.csv"
    code = main(["fit-many", str(tmp_path / "*.csv"), "--kernels", "matern32", "--scheduler", "serial",
                 "-o", str(output)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 1
    assert "[###############...............] 1/2" in err and "2/2" in err
    assert "1 rows failed, first" in err and "b.csv matern32" in err
    rows = {row["item"]: row for row in read_results(output)}
    assert rows[str(tmp_path / "a.csv")]["error"] == ""
    assert float(rows[str(tmp_path / "a.csv")]["log_likelihood"]) == fit_ml2(v, t, "matern32").log_likelihood
    assert "strictly increasing" in rows[str(tmp_path / "b.csv")]["error"]
    assert main(["fit-many", str(tmp_path / "none-*.csv"), "-o", str(output)]) == 2
    assert "matches no file" in capsys.readouterr().err


def test_cli_fit_many_axes_scaled_fits_each_family_s_scaled_model(tmp_path, capsys):
    _, t, v = _series(1, 200, seed=3)[0]
    write_noise_csv(tmp_path / "a.csv", t, v, axes=("x", "y"))
    output = tmp_path / "out.csv"
    assert main(["fit-many", str(tmp_path / "a.csv"), "--kernels", "matern32+white", "--axes", "scaled",
                 "--scheduler", "serial", "-o", str(output)]) == 0  # fmt: skip
    (row,) = read_results(output)
    assert row["kernel"] == "scaled:matern32+white" and row["error"] == ""
    fit = fit_ml2(v, t, "scaled:matern32+white")
    assert float(row["log_likelihood"]) == fit.log_likelihood
    assert {name: float(row[name]) for name in fit.params} == dict(fit.params)  # variance_0, variance_1, ...
