"""Cost per step of the oscillatory families' O(T) likelihood, beside the Matern-3/2, against celerite2.

T = 100,000 irregular times, one thread. For each family: the fitting path
``family_log_likelihood`` (value, and value + gradient), in microseconds per step, and the
ratio to celerite2's ``compute`` + ``log_likelihood`` on the same series where celerite2 has the
same kernel (SHOTerm; ComplexTerm with b = 0 for exponential x cosine; none for Matern-3/2 x
cosine). The two values are printed side by side.

Run: ``NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 uv run --extra test python benchmarks/oscillatory_cost.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_seconds

import gpnoise
from gpnoise.families import family
from gpnoise.fit import family_log_likelihood

STEPS = 100_000
CASES = {
    "matern32+white": {"variance": 1.3, "lengthscale": 1.7, "white_variance": 0.02},
    "sho+white": {"variance": 1.3, "w0": 2.0, "Q": 3.0, "white_variance": 0.02},
    "sho+white (Q = 0.3)": {"variance": 1.3, "w0": 2.0, "Q": 0.3, "white_variance": 0.02},
    "exponential*cosine+white": {"variance": 1.3, "lengthscale": 1.7, "period": 2.5, "white_variance": 0.02},
    "matern32*cosine+white": {"variance": 1.3, "lengthscale": 1.7, "period": 2.5, "white_variance": 0.02},
}


def celerite2_term(name: str, params: dict):
    from celerite2 import terms

    if name.startswith("sho"):
        return terms.SHOTerm(S0=params["variance"] / (params["w0"] * params["Q"]), w0=params["w0"], Q=params["Q"])
    if name.startswith("exponential*cosine"):
        return terms.ComplexTerm(a=params["variance"], b=0.0, c=1.0 / params["lengthscale"],
                                 d=2.0 * np.pi / params["period"])  # fmt: skip
    if name.startswith("matern32+"):
        return terms.Matern32Term(sigma=np.sqrt(params["variance"]), rho=params["lengthscale"], eps=1e-12)
    return None


def main() -> None:
    import celerite2

    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.05, 0.15, STEPS))
    print(f"T = {STEPS} irregular times, one thread; microseconds per step (median of 5)")
    print(
        "| family | value | value + gradient | gradient / value | celerite2 | value / celerite2 | log p (ours, peer) |"
    )
    print("|---|---:|---:|---:|---:|---:|---|")
    for label, params in CASES.items():
        name = label.split(" ")[0]
        fam = family(name)
        theta = np.array([params[n] for n in fam.param_names])
        values = gpnoise.simulate.noise(fam.kernel(params), times, 1, rng=2)
        value = median_seconds(lambda f=fam, p=theta, v=values: family_log_likelihood(f, p, times, v, with_grad=False))
        both = median_seconds(lambda f=fam, p=theta, v=values: family_log_likelihood(f, p, times, v, with_grad=True))
        ours = family_log_likelihood(fam, theta, times, values, with_grad=False)[0]
        term = celerite2_term(label, params)
        peer_text, ratio_text, values_text = "-", "-", f"{ours:.6f}, -"
        if term is not None:

            def peer(term=term, white=params["white_variance"], y=values[:, 0]):
                gp = celerite2.GaussianProcess(term, mean=0.0)
                gp.compute(times, yerr=np.sqrt(white))
                return gp.log_likelihood(y)

            peer_seconds = median_seconds(peer)
            peer_text, ratio_text = f"{1e6 * peer_seconds / STEPS:.3f}", f"{value / peer_seconds:.2f}"
            values_text = f"{ours:.6f}, {peer():.6f}"
        print(f"| {label} | {1e6 * value / STEPS:.3f} | {1e6 * both / STEPS:.3f} | {both / value:.2f} | {peer_text} "
              f"| {ratio_text} | {values_text} |")  # fmt: skip


if __name__ == "__main__":
    main()
