"""The single engine's speed: the O(T) likelihood against celerite2, gradients, long series, compile time.

1. Matern-3/2 + white log-likelihood at T = 100,000 irregular times, one thread: the public
   ``gpnoise.log_likelihood`` and the fitting path ``family_log_likelihood`` (value, and value +
   gradient) against celerite2's ``GaussianProcess.log_likelihood`` on the same series, in the
   same run (celerite2's compute + log_likelihood, as a user calls it). The values are compared.
2. The public likelihood at T = 10^6, and ML-II on 10^6 points.
3. First-use compile time in a fresh numba cache: a new interpreter fits ML-II on 200 points.

Run: ``NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 uv run --extra test python benchmarks/engine.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved_medians

import gpnoise
from gpnoise.fit import family_log_likelihood
from gpnoise.kernels import Matern32, White

PARAMS = np.array([1.3, 1.7, 0.02])  # variance, lengthscale, white variance


def series(num_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.05, 0.15, num_steps))
    kernel = Matern32(PARAMS[0], PARAMS[1]) + White(PARAMS[2])
    return times, gpnoise.simulate.noise(kernel, times, 1, rng=seed)


def against_celerite2() -> None:
    import celerite2
    from celerite2 import terms

    times, values = series(100_000, 1)
    kernel = Matern32(PARAMS[0], PARAMS[1]) + White(PARAMS[2])
    term = terms.Matern32Term(sigma=np.sqrt(PARAMS[0]), rho=PARAMS[1], eps=1e-12)

    def peer():
        gp = celerite2.GaussianProcess(term, mean=0.0)
        gp.compute(times, yerr=np.sqrt(PARAMS[2]))
        return gp.log_likelihood(values[:, 0])

    def public():
        return gpnoise.log_likelihood(values, times, kernel).total

    def fitting(with_grad: bool):
        return family_log_likelihood("matern32+white", PARAMS, times, values, with_grad=with_grad)[0]

    # Two groups: a gradient call allocates and frees several times the value's memory (sensitivities, stored
    # moments); when the C library returned it to the system, whichever call followed paid page faults (2-3 ms
    # at T = 10^5 here, before the model's arrays became one block). The ratios against celerite2 are timed
    # among calls of like footprint, and the gradient against the value in a group of its own.
    runs = {"peer": peer, "public": public, "value": lambda: fitting(False)}
    medians = interleaved_medians(runs)
    t_peer, t_public, t_value = (medians[name] for name in runs)
    pair = interleaved_medians({"value": lambda: fitting(False), "grad": lambda: fitting(True)})
    print(
        "1. Matern-3/2 + white log-likelihood, T = 100,000 irregular times, one thread (medians of 15 interleaved "
        "rounds; the gradient in a second group with the value)"
    )
    print(f"   celerite2 compute + log_likelihood : {1e3 * t_peer:7.1f} ms   value {peer():.6f}")
    print(f"   gpnoise.log_likelihood             : {1e3 * t_public:7.1f} ms   value {public():.6f}")
    print(f"   family_log_likelihood, value       : {1e3 * t_value:7.1f} ms")
    t_grad, t_again = pair["grad"], pair["value"]
    print(
        f"   family_log_likelihood, + gradient  : {1e3 * t_grad:7.1f} ms (second group; value {1e3 * t_again:.1f} ms)"
    )
    print(f"   ratio gpnoise / celerite2: public {t_public / t_peer:.2f}x, fitting path {t_value / t_peer:.2f}x")
    print(f"   ratio value + gradient / value alone: {t_grad / t_again:.2f}x (interleaved with each other)")


def long_series() -> None:
    times, values = series(1_000_000, 2)
    kernel = Matern32(PARAMS[0], PARAMS[1]) + White(PARAMS[2])
    start = time.perf_counter()
    gpnoise.log_likelihood(values, times, kernel)
    print(f"2. T = 10^6: gpnoise.log_likelihood {time.perf_counter() - start:.2f} s", end="")
    start = time.perf_counter()
    fit = gpnoise.fit_ml2(values, times, "matern32+white")
    fitted = ", ".join(f"{name} {value:.4g}" for name, value in fit.params.items())
    print(f"; ML-II {time.perf_counter() - start:.1f} s ({fit.evaluations} evaluations; {fitted})")


def compile_time() -> None:
    code = (
        "import time; start = time.perf_counter(); import numpy as np, gpnoise; "
        "t = np.arange(200.0); v = gpnoise.simulate.noise(gpnoise.kernels.Matern32(1.0, 5.0), t, 1, rng=0); "
        "gpnoise.fit_ml2(v, t, 'matern32+white'); print(f'{time.perf_counter() - start:.1f}')"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        warm = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    print(
        f"3. first ML-II fit in a new interpreter: {cold.stdout.strip()} s with an empty numba cache, "
        f"{warm.stdout.strip()} s once cached (imports included)"
    )


def main() -> None:
    against_celerite2()
    long_series()
    compile_time()


if __name__ == "__main__":
    main()
