"""The families the demo's NUTS comparison leaves out, measured on the fr1_xyz error (786 x 3).

1. periodic+white and quasiperiodic+white by nutpie at the demo's 4 chains x (300 + 300), compile
   included: wall time, r_hat and bulk ESS (converged: every r_hat <= 1.01 and bulk ESS >= 400).
2. One log-likelihood value + gradient at each family's ML-II point, beside exponential+white (the
   cheapest sampled family) and the dense rational quadratic (it has no O(T) fitting form).

Run: ``uv run --extra test python benchmarks/nuts_left_out_fr1.py`` (about 15 minutes on 2 cores).
"""

from __future__ import annotations

import logging
import os
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from nuts_rbf_fr1 import CHAINS, _gradient_seconds, _run

import gpnoise
from gpnoise.data import fr1_xyz_error

SAMPLED = ("periodic+white", "quasiperiodic+white")
COSTED = ("exponential+white", "periodic+white", "quasiperiodic+white", "rationalquadratic+white")


def main() -> None:
    import pymc  # noqa: F401 (its logger exists once imported)

    logging.getLogger("pymc").setLevel(logging.WARNING)
    series = fr1_xyz_error()
    print(f"fr1_xyz ({series.error.shape[0]} x {series.error.shape[1]}), {CHAINS} chains, {os.cpu_count()} cores, "
          "compile included; converged: every r_hat <= 1.01 and bulk ESS >= 400")  # fmt: skip
    print("| family | sampler | tune + draws | wall (s) | verdict | divergences | posterior |")
    print("|---|---|---|---:|---|---:|---|")
    for name in SAMPLED:
        _run(series, name, "nutpie", 300, 300)
    print("\n| family | value + gradient at the ML-II point (ms) | against exponential+white |")
    print("|---|---:|---:|")
    base = None
    for name in COSTED:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = gpnoise.fit_ml2(series.error, series.t, name)
        seconds = _gradient_seconds(series, name, dict(fit.params))
        base = base or seconds
        print(f"| {name}{' (dense)' if not gpnoise.fit.family(name).is_state_space else ''} | {1e3 * seconds:.1f} "
              f"| {seconds / base:.0f}x |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
