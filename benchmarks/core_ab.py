"""This checkout's Kalman core against an earlier revision's, paired in one process.

On a host whose speed moves by 2x within minutes, two benchmark runs minutes apart cannot show a
10-20% change. This script loads the core (``gpnoise/filters/kalman.py``) of revision REV from git
as a second module, and times the same workloads through this checkout's compiled recursion and
REV's, alternating call by call; it prints the minimum and median of each and their ratios
(old / new > 1: this checkout is faster). Everything above the recursion (model building,
discretisation) is this checkout's in both, so only the core is compared; REV's recursion must
take the same arguments as this one's. A revision with ``recursion_for`` (versions of the recursion
compiled for fixed sizes) is timed through it, an older one through its one ``_member``.

Workloads, one thread: ``filter_draws``'s core (500 draws x 1000 steps, constant velocity +
Matern-3/2 + white, moments stored), the public likelihood at T = 100,000 irregular times, and the
fitting path's value + gradient on the same series. The order alternates (new first, then old first):
with new always first, this checkout against its own revision printed 0.93-0.94x on the likelihoods.

    NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 uv run --extra test python benchmarks/core_ab.py REV [REPEATS]
"""

from __future__ import annotations

import dataclasses
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from draws_vs_filterpy import problem as draws_problem
from engine import PARAMS, series

import gpnoise
from gpnoise.filters import kalman
from gpnoise.filters.model import assemble, family_noise, step_classes
from gpnoise.fit import family_log_likelihood
from gpnoise.kernels import Matern32, White

ROOT = Path(__file__).resolve().parent.parent


def core_of(revision: str, folder: Path):
    """REV's choice of compiled recursion (rhs, m, size) -> function, from its recursion.py (kalman.py before the
    core's split) loaded as a module of its own."""
    # since the core's split the recursion has a module of its own, which loads alone
    shown = subprocess.run(["git", "show", f"{revision}:gpnoise/filters/recursion.py"], cwd=ROOT,
                           capture_output=True, text=True)  # fmt: skip
    if shown.returncode != 0:
        shown = subprocess.run(["git", "show", f"{revision}:gpnoise/filters/kalman.py"], cwd=ROOT, check=True,
                               capture_output=True, text=True)  # fmt: skip
    source = shown.stdout
    path = folder / "kalman_at_revision.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("kalman_at_revision", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if hasattr(module, "recursion_for"):
        return module.recursion_for
    return lambda *shape: module._member


def workloads() -> dict:
    system, fam, params, times, z = draws_problem()
    classes = step_classes(system, times)
    model = assemble(system, classes, [family_noise(dataclasses.replace(fam, axes=0), params, classes)])
    t, v = series(100_000, 1)
    kernel = Matern32(PARAMS[0], PARAMS[1]) + White(PARAMS[2])
    return {
        "filter_draws core, 500 x 1000": lambda: kalman.kalman(model, z[None], keep=system.state_dim),
        "public likelihood, T = 1e5": lambda: gpnoise.log_likelihood(v, t, kernel).total,
        "fitting value + gradient, T = 1e5": lambda: family_log_likelihood("matern32+white", PARAMS, t, v)[0],
    }


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit("usage: core_ab.py REV [REPEATS]")
    revision, repeats = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 9
    new = kalman.recursion_for
    with tempfile.TemporaryDirectory() as folder:
        old = core_of(revision, Path(folder))
        tasks = workloads()
        for task in tasks.values():  # compile both, and check they agree
            results = []
            for core in (new, old):
                kalman.recursion_for = core
                results.append(task())
            values = [r.result.mean if isinstance(r, kalman.Moments) else r for r in results]
            if not np.allclose(values[0], values[1], rtol=1e-9, atol=0.0):
                sys.exit("the two cores disagree")
        seconds = {(name, label): [] for name in tasks for label in ("new", "old")}
        for repeat in range(repeats):
            for name, task in tasks.items():
                pair = (("new", new), ("old", old))
                for label, core in pair if repeat % 2 == 0 else pair[::-1]:  # ABBA: neither always goes first
                    kalman.recursion_for = core
                    start = time.perf_counter()
                    task()
                    seconds[(name, label)].append(time.perf_counter() - start)
        kalman.recursion_for = new
    print(f"this checkout's core against {revision}'s, {repeats} alternating calls each, one process")
    for name in tasks:
        a, b = seconds[(name, "new")], seconds[(name, "old")]
        mid_a, mid_b = statistics.median(a), statistics.median(b)
        print(f"  {name:34s} new {1e3 * min(a):7.1f} ms (median {1e3 * mid_a:7.1f}), "
              f"old {1e3 * min(b):7.1f} ms (median {1e3 * mid_b:7.1f}): "
              f"old / new {min(b) / min(a):.2f}x (medians {mid_b / mid_a:.2f}x)")  # fmt: skip


if __name__ == "__main__":
    main()
