"""Noise-series CSV files: round trip, and errors that name the file and line."""

from __future__ import annotations

import numpy as np
import pytest

import gpnoise.data
from gpnoise import InputError
from gpnoise.data import read_noise_csv, write_noise_csv


def test_round_trip_keeps_missing_values(tmp_path):
    t = np.array([0.0, 0.5, 1.25])
    v = np.array([[1.0, 2.0], [np.nan, -1.5], [3.0, 1e-9]])
    write_noise_csv(tmp_path / "n.csv", t, v, ("x", "y"))
    series = read_noise_csv(tmp_path / "n.csv")
    np.testing.assert_array_equal(series.t, t)
    np.testing.assert_array_equal(series.v, v)
    assert series.axes == ("x", "y")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty file"),
        ("x,y\n1,2\n", ":1: no time column 't'"),
        ("t,x\n0,1\n1,abc\n", ":3: not a number in column 'x'"),
        ("t,x\n0,1\n1\n", ":3: expected 2 fields, got 1"),
        ("t,x\n0,1\n2,1\n1,1\n", ":4: times must be strictly increasing"),
        ("t,x\n0,1\n", "expected at least two data rows"),
        ("t,x\n0,1\n1,inf\n", ":3: non-finite value"),
        ("t,x\n0,1\n,1\n", ":3: not a number in column 't'"),
    ],
)
def test_malformed_files_are_one_line_errors(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as caught:
        read_noise_csv(path)
    assert "\n" not in str(caught.value)
    assert str(path) in str(caught.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_noise_csv(tmp_path / "absent.csv")


def test_real_data_is_embedded_with_its_provenance(monkeypatch):
    from pathlib import Path

    from gpnoise.data import find_dataset, fr1_xyz_error

    monkeypatch.delenv("GPNOISE_DATA", raising=False)
    embedded = find_dataset()
    assert embedded == Path(gpnoise.data.__file__).resolve().parent / "tum_fr1_xyz"
    provenance = (embedded / "PROVENANCE.md").read_text()
    assert "CC BY 4.0" in provenance and "Sturm" in provenance
    assert (Path(__file__).resolve().parents[1] / "data" / "tum_fr1_xyz").resolve() == embedded
    assert fr1_xyz_error().error.shape == (786, 3)
