"""fit_many on a LocalCluster with 2 workers against the serial loop, ML-II and NUTS.

32 simulated series (3 axes, exponential + white noise) x one family: T = 3000 for ML-II (a fit
of about 0.1 s, so the task is not all overhead), T = 300 for NUTS. Prints the wall time of
each (about 7 minutes in all on 2 cores), the speed-up (target >= 1.7x on 2 cores), and the
scheduling overhead per task:
(workers x parallel wall - sum of the tasks' own times) / tasks, plus a no-op round trip.

    uv run --extra test python benchmarks/fit_many_dask.py [--quick]
"""

from __future__ import annotations

import sys
import time

import numpy as np
from distributed import Client, LocalCluster

from gpnoise.batch import fit_many
from gpnoise.kernels import Exponential, White
from gpnoise.simulate import noise

SERIES, WORKERS = 32, 2
LENGTH = {"ml2": 3000, "nuts": 300}


def _items(count: int, length: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(0)
    t = np.arange(length) / 30.0
    kernel = Exponential(variance=6e-5, lengthscale=0.4) + White(variance=1e-6)
    return [(f"series{i:02d}", t, noise(kernel, t, axes=3, rng=rng)) for i in range(count)]


def _noop(x: int) -> int:
    return x


def main() -> None:
    quick = "--quick" in sys.argv
    count = 8 if quick else SERIES
    items = _items(count, LENGTH["nuts"])
    # NUTS: 2 chains x (300 + 300) per series, one after the other inside a task (about 5 s each here).
    nuts = {"draws": 300, "tune": 300, "chains": 2}
    print(f"{count} series x 3 axes, exponential+white; LocalCluster({WORKERS} workers x 1 thread)")
    with (
        LocalCluster(n_workers=WORKERS, threads_per_worker=1, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        # Warm both sides (numba's cache, PyTensor's compile cache, imports) so neither pays first-call costs.
        fit_many(items[:2], ["exponential+white"], method="nuts", client="serial", **nuts)
        fit_many(items[:4], ["exponential+white"], method="nuts", client=client, **nuts)
        start = time.perf_counter()
        client.gather(client.map(_noop, range(200), pure=False))
        round_trip = (time.perf_counter() - start) / 200
        for method, settings in (("ml2", {}), ("nuts", nuts)):
            items = _items(count, LENGTH[method])
            start = time.perf_counter()
            serial = fit_many(items, ["exponential+white"], method=method, client="serial", **settings)
            serial_wall = time.perf_counter() - start
            start = time.perf_counter()
            parallel = fit_many(items, ["exponential+white"], method=method, client=client, **settings)
            parallel_wall = time.perf_counter() - start
            same = serial.drop(columns=["wall_time"]).equals(parallel.drop(columns=["wall_time"]))
            overhead = (WORKERS * parallel_wall - parallel["wall_time"].sum()) / len(items)
            label = f"{method}, T={LENGTH[method]}" + (
                f", {settings['chains']} x {settings['draws']}" if settings else ""
            )
            print(f"{label:24s} serial {serial_wall:7.1f} s   LocalCluster {parallel_wall:7.1f} s   "
                  f"speed-up {serial_wall / parallel_wall:4.2f}x   overhead/task {overhead * 1e3:6.1f} ms   "
                  f"rows equal: {same}")  # fmt: skip
    print(f"no-op task round trip: {round_trip * 1e3:.2f} ms per task (200 tasks)")


if __name__ == "__main__":
    main()
