"""`gpnoise filter` on T = 10^6 steps x 3 axes: wall time and peak memory of the whole command.

Target (issue 10): <= 20 s and <= 2 GB peak resident memory, reading the CSV, filtering
(constant-velocity system, Matern-3/2 + white noise, the exact augmented filter) and writing
the 10^6 x 28-column estimates. The input has the jitter of real timestamps (written with
microsecond decimals), so its gaps are not one exact value.

Runs the command in a child process (as a user would) after a warm-up on a short file that
compiles the numba core into its cache; peak memory is the child's ru_maxrss.

    uv run --extra test python benchmarks/cli_filter_large.py [--steps 1000000]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gpnoise.data import write_noise_csv

COMMAND = [
    "filter",
    "--kernel",
    "matern32+white",
    "--param",
    "variance=1e-4",
    "--param",
    "lengthscale=0.5",
    "--param",
    "white_variance=1e-6",
    "--accel-var",
    "0.1",
]


def make_input(path: Path, steps: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(steps) * 0.01 + rng.uniform(-2e-3, 2e-3, steps), 6)  # microsecond stamps
    t = np.maximum.accumulate(t + np.arange(steps) * 1e-9)
    truth = np.cumsum(rng.standard_normal((steps, 3)) * 1e-3, axis=0)
    z = truth + 1e-2 * rng.standard_normal((steps, 3))
    z[rng.random((steps, 3)) < 0.01] = np.nan  # 1% missing cells
    write_noise_csv(path, t, z, ("x", "y", "z"))


def run(args: list[str]) -> tuple[float, float]:
    """Wall seconds and peak resident GiB of one `gpnoise` child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "gpnoise.apps.cli", *args], capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode:
        raise SystemExit(f"gpnoise {' '.join(args)} failed: {done.stderr.strip()}")
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB, max over children so far
    return seconds, max(peak, before) / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000)
    options = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        make_input(folder / "warm.csv", 1000)
        run([*COMMAND[:1], str(folder / "warm.csv"), *COMMAND[1:], "-o", str(folder / "warm.out.csv")])
        make_input(folder / "z.csv", options.steps)
        size = os.path.getsize(folder / "z.csv") / 2**20
        seconds, peak = run([*COMMAND[:1], str(folder / "z.csv"), *COMMAND[1:], "-o", str(folder / "out.csv")])
        out = os.path.getsize(folder / "out.csv") / 2**20
    print(f"gpnoise filter, T = {options.steps} x 3 axes ({size:.0f} MiB in, {out:.0f} MiB out)")
    print(f"  wall time  {seconds:6.1f} s   (target <= 20 s: {seconds / 20:.2f} of it)")
    print(f"  peak RSS   {peak:6.2f} GiB (target <= 2 GiB: {peak / 2:.2f} of it)")


if __name__ == "__main__":
    main()
