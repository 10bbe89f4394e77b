"""First calls: each entry point in a new interpreter, with empty compilation caches (cold) and again with
the caches it left (warm), against the targets of the first-call issue.

Entry points: ``import gpnoise``; ``gpnoise --help``; the README's first filter (constant velocity, Matern-3/2
+ white, ``method="augmented"``), ``gpnoise.log_likelihood`` and ``gpnoise.fit_ml2`` on the same 300 steps, each
with its imports, each alone in its interpreter (so each pays for all it compiles). Cold: numba's cache in a
new empty folder (``NUMBA_CACHE_DIR``), as in a fresh install; warm: that folder as the cold run left it.
Wall times, medians of ``--repeats`` (default 3) runs each.

Run: ``uv run --extra test python benchmarks/first_call.py``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

#: Each entry point's script (run by ``python -c``) and its targets in seconds: cold, warm.
SETUP = """
import numpy as np
import gpnoise
from gpnoise.kernels import Matern32, White
system = gpnoise.constant_velocity(dt=0.1, accel_var=0.05)
noise = Matern32(variance=0.04, lengthscale=2.0) + White(variance=0.001)
t = 0.1 * np.arange(300)
z = np.cumsum(np.random.default_rng(0).normal(size=300))[:, None] * 0.01
"""
ENTRIES = {
    "import gpnoise": ("import gpnoise", 1.0, 1.0),
    "gpnoise --help": (None, 1.0, 1.0),
    "first filter": (SETUP + "gpnoise.filter(system, z, t, noise=noise, method='augmented')", 10.0, 2.0),
    "first log_likelihood": (SETUP + "gpnoise.log_likelihood(z[:, 0], t, noise)", 10.0, 2.0),
    "first fit_ml2": (SETUP + "gpnoise.fit_ml2(z[:, 0], t, 'matern32+white')", 10.0, 2.0),
}


def wall(script: str | None, cache: str) -> float:
    command = [sys.executable, "-m", "gpnoise.apps.cli", "--help"] if script is None else [sys.executable, "-c", script]
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, env={**os.environ, "NUMBA_CACHE_DIR": cache})
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    repeats = parser.parse_args().repeats
    print(f"{os.cpu_count()} cores; medians of {repeats} runs; cold: an empty NUMBA_CACHE_DIR, warm: as it left")
    print(f"{'entry point':<22} {'cold (s)':>9} {'target':>7} {'warm (s)':>9} {'target':>7}")
    for name, (script, cold_target, warm_target) in ENTRIES.items():
        cold, warm = [], []
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as cache:
                cold.append(wall(script, cache))
                warm.append(wall(script, cache))
        cold_s, warm_s = sorted(cold)[repeats // 2], sorted(warm)[repeats // 2]
        print(f"{name:<22} {cold_s:9.2f} {cold_target:7.1f} {warm_s:9.2f} {warm_target:7.1f}"
              + ("" if cold_s <= cold_target and warm_s <= warm_target else "  (over)"))  # fmt: skip


if __name__ == "__main__":
    main()
