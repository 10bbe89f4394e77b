"""The demo's NUTS on the fr1_xyz error (786 x 3): four chains of 300 + 300, and for a posterior that has
not converged, the demo's retries (longer chains sized from the ESS per chain, or four more chains pooled
with the first), against the previous way (a second run of four chains of 1000 + 1000), compilation
included, nutpie on the machine's cores.

Prints, per family: the first run's wall time, worst r_hat and least bulk ESS; after the retries
(``gpnoise.fit_posterior(..., retries=)``, as the demo runs it) the chains x draws, wall time (the first
run's included), r_hat and ESS; with ``--longer`` the 1000 + 1000 run's. Converged: every r_hat < 1.01
and every bulk ESS >= 400.

Run: ``uv run --extra test python benchmarks/nuts_retry_fr1.py [--longer] [family ...]`` (the demo's ten
NUTS families by default: about 12 minutes on 2 cores, 25 more with --longer).
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import time
import warnings

from gpnoise.apps.demo import DEMO_DRAWS, DEMO_SAMPLER, MAX_DRAWS, NUTS_FAMILIES, RETRIES
from gpnoise.data import fr1_xyz_error
from gpnoise.fit.convergence import converged, convergence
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
    totals = {"first": 0.0, "retries": 0.0, "longer": 0.0}
    for name in args.families:
        said: list[tuple[float, str]] = []  # the first report comes right after the first run's convergence check
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            start = time.perf_counter()
            tree = fit_posterior(series.error, series.t, name, draws=DEMO_DRAWS, tune=DEMO_DRAWS, chains=4,
                                 random_seed=0, sampler=DEMO_SAMPLER, retries=RETRIES, max_draws=MAX_DRAWS,
                                 report=lambda text, said=said: said.append((time.perf_counter(), text)))  # fmt: skip
            seconds = time.perf_counter() - start
        first_seconds = said[0][0] - start if said else seconds
        totals["first"] += first_seconds
        totals["retries"] += seconds
        if not said:
            print(_row(f"{name} first run", tree, seconds), flush=True)
            totals["longer"] += seconds
            continue
        r_hat, ess = re.search(r"r_hat ([\d.]+), bulk ESS (\d+)", said[0][1]).groups()
        print(f"{name} first run: 4 x {DEMO_DRAWS}, {first_seconds:.1f} s, r_hat {r_hat}, ESS {ess}, NOT converged")
        for _, text in said:
            print(f"  {text}")
        print("  " + _row("after the demo's retries (first run included)", tree, seconds), flush=True)
        if args.longer:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                start = time.perf_counter()
                longer = fit_posterior(series.error, series.t, name, draws=LONGER, tune=LONGER, chains=4,
                                       random_seed=0, sampler=DEMO_SAMPLER)  # fmt: skip
                longer_seconds = time.perf_counter() - start
            print("  " + _row(f"previous retry, {LONGER} + {LONGER} (after the first run)", longer, longer_seconds),
                  flush=True)  # fmt: skip
            totals["longer"] += first_seconds + longer_seconds
    print(f"total: first runs {totals['first']:.0f} s; with the demo's retries {totals['retries']:.0f} s"
          + (f"; with the previous retries {totals['longer']:.0f} s" if args.longer else ""))  # fmt: skip


if __name__ == "__main__":
    main()
