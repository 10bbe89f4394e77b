"""The demo's NUTS on the fr1_xyz error (786 x 3): four chains of 300 + 300, and for a posterior that has
not converged, the demo's retries (longer chains sized from the ESS per chain, or four more chains pooled
with the first), against the previous way (a second run of four chains of 1000 + 1000), compilation
included, nutpie on the machine's cores.

Prints, per family: the first run's wall time, worst r_hat and least bulk ESS; after the retries
(``gpnoise.case_study.sample_until_converged``, as the demo runs it) the chains x draws, wall time (the
first run's included), r_hat and ESS; with ``--longer`` the 1000 + 1000 run's. Converged: every r_hat < 1.01
and every bulk ESS >= 400.

Run: ``uv run --extra test python benchmarks/nuts_retry_fr1.py [--longer] [family ...]`` (the demo's ten
NUTS families by default: about 12 minutes on 2 cores, 25 more with --longer).
"""

from __future__ import annotations

import argparse
import logging
import os
import time
import warnings

from gpnoise.case_study import converged, convergence, sample_until_converged
from gpnoise.data import fr1_xyz_error
from gpnoise.demo import DEMO_DRAWS, DEMO_SAMPLER, MAX_DRAWS, NUTS_FAMILIES, RETRIES
from gpnoise.fit.posterior import fit_posterior

LONGER = 1000


def _row(label: str, tree, seconds: float) -> str:
    r_hat, ess = convergence(tree)
    verdict = "converged" if converged(tree) else "NOT converged"
    size = f"{tree['posterior'].sizes['chain']} x {tree['posterior'].sizes['draw']}"
    return f"{label}: {size}, {seconds:.1f} s, r_hat {r_hat:.4f}, ESS {ess:.0f}, {verdict}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--longer", action="store_true", help=f"also run the previous retry, {LONGER} + {LONGER}")
    parser.add_argument("families", nargs="*", default=list(NUTS_FAMILIES))
    args = parser.parse_args()
    import pymc  # noqa: F401 (its logger exists once imported)

    logging.getLogger("pymc").setLevel(logging.WARNING)
    series = fr1_xyz_error()
    print(f"fr1_xyz ({series.error.shape[0]} x {series.error.shape[1]}), {DEMO_SAMPLER}, {os.cpu_count()} cores, "
          f"{DEMO_DRAWS} + {DEMO_DRAWS} a chain, up to {RETRIES} retries of at most {MAX_DRAWS} draws, seed 0 as in "
          "the demo")  # fmt: skip
    totals = {"first": 0.0, "pooled": 0.0, "longer": 0.0}
    for name in args.families:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            start = time.perf_counter()
            first = fit_posterior(series.error, series.t, name, draws=DEMO_DRAWS, tune=DEMO_DRAWS, chains=4,
                                  random_seed=0, sampler=DEMO_SAMPLER)  # fmt: skip
            first_seconds = time.perf_counter() - start
            print(_row(f"{name} first run", first, first_seconds), flush=True)
            totals["first"] += first_seconds
            if converged(first):
                totals["pooled"] += first_seconds
                totals["longer"] += first_seconds
                continue
            start = time.perf_counter()
            pooled = sample_until_converged(series.error, series.t, name, DEMO_DRAWS, DEMO_DRAWS, 0, DEMO_SAMPLER,
                                            RETRIES, MAX_DRAWS, first=first)  # fmt: skip
            pooled_seconds = first_seconds + time.perf_counter() - start
            print("  " + _row("after the demo's retries (first run included)", pooled, pooled_seconds), flush=True)
            totals["pooled"] += pooled_seconds
            if args.longer:
                start = time.perf_counter()
                longer = fit_posterior(series.error, series.t, name, draws=LONGER, tune=LONGER, chains=4,
                                       random_seed=0, sampler=DEMO_SAMPLER)  # fmt: skip
                longer_seconds = time.perf_counter() - start
                print("  " + _row(f"previous retry, {LONGER} + {LONGER} (after the first run)", longer, longer_seconds),
                      flush=True)  # fmt: skip
                totals["longer"] += first_seconds + longer_seconds
    print(f"total: first runs {totals['first']:.0f} s; with the demo's retries {totals['pooled']:.0f} s"
          + (f"; with the previous retries {totals['longer']:.0f} s" if args.longer else ""))  # fmt: skip


if __name__ == "__main__":
    main()
