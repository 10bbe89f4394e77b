"""The README's example and the guide's Python blocks run as written, and the pages hold together."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"


def _toctree_pages() -> list[Path]:
    """The pages of docs/index.md's toctrees, in reading order."""
    index = (DOCS / "index.md").read_text()
    trees = re.findall(r"```\{toctree\}\n(.*?)```", index, flags=re.DOTALL)
    names = [line.strip() for tree in trees for line in tree.splitlines() if line.strip() and not line.startswith(":")]
    return [DOCS / f"{name}.md" for name in names]


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.DOTALL)


def _run(paths: list[Path]) -> dict:
    namespace: dict = {}
    for path in paths:
        for block in _python_blocks(path):
            exec(compile(block, str(path), "exec"), namespace)
    return namespace


def test_readme_is_short_and_its_example_runs(capsys):
    assert len(README.read_text().splitlines()) <= 200
    namespace = _run([README])
    assert namespace["exact"].mean.shape == (500, 2) and namespace["fit"].family == "matern32+white"
    nees = {name: namespace["gpnoise"].diagnostics.nees(namespace[name], namespace["run"].states).mean()
            for name in ("exact", "white")}  # fmt: skip
    assert nees["exact"] < 4.0 and nees["white"] > 3 * nees["exact"]  # the README's "far above"
    assert namespace["exact"].log_likelihood > namespace["white"].log_likelihood + 200  # "hundreds of nats"
    assert "mean NEES" in capsys.readouterr().out


def test_every_page_is_in_the_toctree_and_every_link_resolves():
    pages = _toctree_pages()
    assert all(page.exists() for page in pages)
    assert set(pages) == set(DOCS.rglob("*.md")) - {DOCS / "index.md"}
    for source in [README, *pages]:
        for target in re.findall(r"\]\(([^)#]+\.md)(?:#[^)]*)?\)", source.read_text()):
            if not target.startswith("http"):
                assert (source.parent / target).resolve().exists(), f"{source.name}: link to {target}"


@pytest.mark.short_chains
def test_guide_python_blocks_run():
    namespace = _run(_toctree_pages())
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


def test_docs_site_builds_offline_with_warnings_as_errors(tmp_path):
    out = tmp_path / "html"
    # A process of its own: Sphinx's extensions may raise Python deprecation warnings, which this suite makes errors.
    build = subprocess.run([sys.executable, "-m", "sphinx", "-q", "-W", "--keep-going", "-b", "html", str(DOCS),
                            str(out)], capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0, build.stderr
    html = {path: path.read_text() for path in out.rglob("*.html")}
    assert {out / "index.html", out / "search.html", out / "guide" / "fitting.html"} <= set(html)
    assert (out / "searchindex.js").exists()
    for path, text in html.items():
        # Resources (scripts, styles, images) are local, so the site opens from disk with no network.
        assert not re.search(r"<(script|img)[^>]*src=\"(https?:)?//", text), path.name
        assert not re.search(r"<link[^>]*href=\"(https?:)?//", text), path.name
        for image in re.findall(r"<img[^>]*src=\"([^\"]+)\"", text):
            assert (path.parent / image).exists(), f"{path.name}: {image}"
