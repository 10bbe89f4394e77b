"""Calibration of the ML-II plug-in against the posterior mixture, by training length.

Not a speed benchmark: the experiment behind the README's table (gpnoise.apps.experiments).
Takes a few minutes (one NUTS fit per seed and training length).
"""

from __future__ import annotations

import sys
import time

from gpnoise.apps.experiments import format_plugin_table, plugin_vs_posterior


def main() -> None:
    seeds = range(int(sys.argv[1])) if len(sys.argv) > 1 else range(8)
    start = time.perf_counter()
    rows = plugin_vs_posterior(seeds=seeds)
    print(format_plugin_table(rows))
    print(f"({len(seeds)} seeds per training length, {time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
