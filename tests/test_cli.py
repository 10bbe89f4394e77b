"""The command line: real runs, and one-line errors with exit code 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from gpnoise.cli import main


def test_demo_writes_a_report_with_every_filter(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "out"), "--seeds", "3", "--steps", "40"]) == 0
    report = (tmp_path / "out" / "report.md").read_text()
    for label in ("kalman (white)", "paper N=2", "paper N=5", "paper full", "ar N=5", "exact (augmented)"):
        assert f"| {label} |" in report
    assert "exact (augmented)" in capsys.readouterr().out


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gpnoise.cli", *args], capture_output=True, text=True, check=False)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("demo", "--seeds", "0"), "expected a positive integer"),
        (("demo", "--steps", "x"), "expected a positive integer"),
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
    done = run_cli("demo", "--out", str(blocker / "sub"), "--seeds", "1", "--steps", "5")
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert "--out: cannot create directory" in done.stderr


def test_help_gives_an_example():
    done = run_cli("demo", "--help")
    assert done.returncode == 0
    assert "gpnoise demo --out" in done.stdout
