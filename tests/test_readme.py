"""The README's Python tour runs as written."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.short_chains
def test_readme_python_blocks_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)
    assert blocks, "the README has no Python example"
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
    assert namespace["exact"].mean.shape == (500, 2)
    assert namespace["replicas"].shape == (200, 600, 2)
    assert namespace["smoothed"].mean.shape == (500, 2)
    assert namespace["ringing"].log_likelihood > namespace["damped"].log_likelihood + 100  # "hundreds of nats"
    assert {"variance_0", "variance_1", "lengthscale"} <= set(namespace["per_axis"].params)
    np.testing.assert_allclose(namespace["icm_b"], namespace["b"], rtol=0.3)  # 400 points recover B
    assert namespace["lmc"].kernel.axes == 2 and len(namespace["lmc"].kernel.terms) == 2
    assert namespace["lmc"].log_likelihood > namespace["one_kernel"].log_likelihood + 20
    assert abs(namespace["lmc"].params["k1_w0"] / 8.0 - 1.0) < 0.15  # the simulated ringing, not an alias
    assert namespace["form"].approximation.order == 9 and namespace["form"].approximation.error <= 1e-4
    assert (
        namespace["seasonal"].approximation.error <= 1e-2 and "resonators" in namespace["seasonal"].approximation.method
    )
    assert namespace["draws"].mean.shape == (1200, 500, 2)  # 4 chains x 300 draws of the posterior
    assert namespace["pooled"]["posterior"].sizes == {"chain": 8, "draw": 300}
    assert (
        namespace["stacked"].weights.shape == (4,)
        and namespace["stacked"].elpd >= namespace["stacked"].chain_elpd.max()
    )
    assert namespace["mixed"].mean.shape == (300, 600, 1)  # the stacked draws, one chain of 300
    assert namespace["mix"].mean.shape == (500, 2)
    assert set(namespace["dataset"].dims) >= {"chain", "draw", "time", "state"}
    assert set(namespace["ml_field"].params) == {"variance", "accel_var"}
    assert namespace["ml_field"].family == "white | constant_velocity"
    table = namespace["table"]
    assert (table["error"] == "").all() and len(table) == 8  # 4 runs x 2 families, fitted on a LocalCluster
    assert namespace["shared"]["posterior"]["variance_run0"].shape == (2, 300)
    assert set(namespace["fits"]["partial"]["population"].data_vars) == {
        "mu_variance", "sigma_variance", "mu_lengthscale", "sigma_lengthscale"}  # fmt: skip
    assert namespace["new_draws"].mean.shape == (100, 500, 2)
