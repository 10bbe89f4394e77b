"""PyMC's NUTS against nutpie on fr1_xyz noise-series posteriors: wall time and leapfrog steps per draw.

For each family: ``fit_posterior`` with ``sampler="pymc"`` and ``sampler="nutpie"``, 2 chains x
(300 tune + 300 draws), compilation included, and the posterior means (the two should agree).
Why the demo samples with nutpie: the SHO's w0 and Q trade off along a ridge that a diagonal mass
matrix cannot follow.

Run: ``uv run --extra test python benchmarks/sampler_choice_fr1.py``.
"""

from __future__ import annotations

import logging
import time
import warnings

import numpy as np

import gpnoise
from gpnoise.data import fr1_xyz_error

FAMILIES = ("exponential+white", "sho+white", "scaled:exponential*cosine+white")


def main() -> None:
    import pymc  # noqa: F401 (its logger exists once imported)

    logging.getLogger("pymc").setLevel(logging.WARNING)
    series = fr1_xyz_error()
    print("| family | sampler | wall (s) | leapfrog steps per draw | divergences | posterior means |")
    print("|---|---|---:|---:|---:|---|")
    for name in FAMILIES:
        for sampler in ("pymc", "nutpie"):
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tree = gpnoise.fit_posterior(series.error, series.t, name, draws=300, tune=300, chains=2,
                                             random_seed=1, sampler=sampler)  # fmt: skip
            seconds = time.perf_counter() - start
            stats = tree["sample_stats"]
            steps = float(np.mean(stats["n_steps"].values)) if "n_steps" in stats else float("nan")
            means = ", ".join(f"{k} {float(tree['posterior'][k].mean()):.3g}" for k in tree["posterior"].data_vars)
            print(f"| {name} | {sampler} | {seconds:.1f} | {steps:.1f} | {int(stats['diverging'].sum())} | {means} |")


if __name__ == "__main__":
    main()
