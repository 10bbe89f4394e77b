"""What oscillatory kernels and per-axis scales do on fr1_xyz (not a speed race).

For each family, shared across the axes and scaled (one variance and white variance per axis):
the ML-II log-likelihood on the whole error series and per observed value, the plug-in predictive
ACF check's p-value per axis (80 lags, 400 simulated series), and the exact filter's position
RMSE, NEES and 95% coverage on the held-out half (:func:`gpnoise.case_study.model_checks`).

Run: ``uv run --extra test python benchmarks/fr1_noise_models.py``.
"""

from __future__ import annotations

import time

from gpnoise.case_study import format_model_checks, model_checks

FAMILIES = ("exponential+white", "matern32+white", "sho+white", "exponential*cosine+white", "matern32*cosine+white")


def main() -> None:
    start = time.perf_counter()
    names = [*FAMILIES, *(f"scaled:{name}" for name in FAMILIES)]
    rows = model_checks(families=names, num_draws=400)
    print(format_model_checks(rows))
    for row in rows:
        if row.family.startswith("scaled:"):
            params = ", ".join(f"{k} {v:.3g}" for k, v in row.params.items())
            print(f"{row.family}: {params}")
    print(f"({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
