"""What oscillatory kernels and per-axis scales do on fr1_xyz (not a speed race).

For each family, shared across the axes, scaled (one variance and white variance per axis) and
coregionalised (``icm:``, the axes correlated through B):
the ML-II log-likelihood on the whole error series and per observed value, the fitted parameters and
the deepest correlation the fitted kernel reaches (against the data's ACF minimum), the plug-in predictive
ACF check's p-value per axis (80 lags, 400 simulated series), and the exact filter's position
RMSE, NEES and 95% coverage on the held-out half (:func:`gpnoise.apps.case_study.model_checks`).

Run: ``uv run --extra test python benchmarks/fr1_noise_models.py``.
"""

from __future__ import annotations

import time

from gpnoise.apps.case_study import acf_dips, correlation_trough, format_model_checks, model_checks
from gpnoise.data import fr1_xyz_error

FAMILIES = ("exponential+white", "matern32+white", "sho+white", "exponential*cosine+white", "matern32*cosine+white")


def main() -> None:
    start = time.perf_counter()
    names = [*FAMILIES, *(f"scaled:{name}" for name in FAMILIES), *(f"icm:{name}" for name in FAMILIES)]
    rows = model_checks(families=names, num_draws=400)
    print(format_model_checks(rows))
    depth, lag = acf_dips(fr1_xyz_error())
    print(f"data ACF minimum (80 lags): {' / '.join(f'{d:+.2f}' for d in depth)} at "
          f"{' / '.join(f'{s:.2f}' for s in lag)} s (x / y / z)")  # fmt: skip
    for row in rows:
        params = ", ".join(f"{k} {v:.3g}" for k, v in row.params.items())
        print(f"{row.family}: deepest correlation {correlation_trough(row):+.3f}; {params}")
    print(f"({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
