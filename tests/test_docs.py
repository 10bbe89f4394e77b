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


def test_getting_started_example_is_short_draws_the_figure_shown_and_says_what_it_shows(tmp_path, monkeypatch):
    import matplotlib.image

    page = DOCS / "getting-started.md"
    (block,) = _python_blocks(page)
    assert len(block.splitlines()) <= 21  # "a 20-line first example" (18 lines of code)
    monkeypatch.chdir(tmp_path)
    namespace = _run([page])
    # The committed figure (the page's and the README's) is the one the example draws today: same pixels up
    # to antialiasing, so a change to the library that moves a curve or a NEES in the legend fails here.
    drawn = matplotlib.image.imread(tmp_path / "first-example.png")
    shown = matplotlib.image.imread(DOCS / "_static" / "first-example.png")
    assert drawn.shape == shown.shape and np.abs(drawn - shown).mean() < 2e-3
    assert "first-example.png" in README.read_text()
    gpnoise, system, run, t, noise = (namespace[k] for k in ("gpnoise", "system", "run", "t", "noise"))
    results = {m: gpnoise.filter(system, run.z, t, noise=noise, method=m) for m in ("kalman", "augmented")}
    nees = {m: gpnoise.diagnostics.nees(r, run.states).mean() for m, r in results.items()}
    rmse = {m: gpnoise.diagnostics.rmse(r, run.states)[0] for m, r in results.items()}
    assert nees["kalman"] > 3 * 2 and 1.5 < nees["augmented"] < 2.5  # "several times ... 2"; "near 2"
    assert rmse["augmented"] < rmse["kalman"]  # "follows the truth more closely"


@pytest.mark.short_chains
@pytest.mark.slow
def test_guide_python_blocks_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # getting-started's example saves its figure
    namespace = _run(_toctree_pages())
    assert namespace["exact"].mean.shape == (500, 2)
    assert namespace["rule"].window > 1 and namespace["growing"].window > 1  # the window rules of the filters page
    assert namespace["result"].method == "ukf" and namespace["result"].mean.shape == (500, 4)  # its nonlinear robot
    range_fit = namespace["range_fit"]  # its nonlinear sensor's noise, fitted (simulated lengthscale 5)
    assert range_fit.likelihood == "ekf approximation" and 1.0 < range_fit.params["lengthscale"] < 20.0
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
    assert 10 < np.mean(namespace["nees_white"]) < 30  # correlated-noise.md: "about 20", 20 runs of chi^2(1) x 20
    assert 0.4 < np.mean(namespace["nees_exact"]) < 2  # "about 1": the mean of 20 chi^2(1) has sd 0.32
    assert namespace["ranking"].index[0] == "icm:exponential+white"  # your-data.md: the coregionalised model first
    assert 7.5 < namespace["slam_nees"] < 8.5  # the white filter's, the loop's last: "near 8"


@pytest.mark.slow
def test_your_data_in_five_minutes_runs_as_written(tmp_path):
    """The page's commands, verbatim in bash, from fr1_xyz to a ranking and a calibrated filter in six."""
    (block,) = re.findall(r"```bash\n(.*?)```", (DOCS / "your-data.md").read_text(), flags=re.DOTALL)
    commands = [line for line in block.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    assert len(commands) == 6 and all(line.startswith("gpnoise ") for line in commands)
    (tmp_path / "data").symlink_to(ROOT / "data")
    script = f'set -euo pipefail\ngpnoise() {{ "{sys.executable}" -m gpnoise.apps.cli "$@"; }}\n{block}'
    done = subprocess.run(["bash", "-c", script], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[1].split()[0] == "icm:exponential+white"  # ranked first, as the page says
    motion = __import__("json").loads((tmp_path / "motion.json").read_text())
    assert f"{motion['params']['accel_var']:.4f}" == "0.0228"  # the value steps 5 and 6 take
    fitted, white = re.findall(r"mean NEES ([0-9.]+) over 786 steps.*cover ([0-9.]+)%", done.stderr)
    page = (DOCS / "your-data.md").read_text()
    assert f"mean NEES {fitted[0]} over 786 steps (3 dof: 3 when calibrated), 95% intervals cover {fitted[1]}%" in page
    assert 7.5 < float(white[0]) < 8.5 and 75 < float(white[1]) < 85  # "near 8 and 80% coverage"
    header = (tmp_path / "estimates.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["t", "p0", "v0", "p1", "v1", "p2", "v2"]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The site built once for this module (its tests run in one process: --dist loadfile), as `bash .ci/docs`
    builds it. The notebooks' executed copies come from jupyter-cache (docs/_build/.jupyter_cache): after CI's own
    build this build re-executes nothing; on a fresh clone it runs each notebook once."""
    out = tmp_path_factory.mktemp("site") / "html"
    # A process of its own: Sphinx's extensions may raise Python deprecation warnings, which this suite makes errors.
    build = subprocess.run([sys.executable, "-m", "sphinx", "-q", "-W", "--keep-going", "-b", "html", str(DOCS),
                            str(out)], capture_output=True, text=True)  # fmt: skip
    assert build.returncode == 0, build.stderr
    return out


@pytest.mark.slow
def test_docs_site_builds_offline_with_warnings_as_errors(site):
    out = site
    html = {path: path.read_text() for path in out.rglob("*.html")}
    assert {out / "index.html", out / "search.html", out / "guide" / "fitting.html"} <= set(html)
    assert (out / "searchindex.js").exists()
    for path, text in html.items():
        # Resources (scripts, styles, images) are local, so the site opens from disk with no network.
        assert not re.search(r"<(script|img)[^>]*src=\"(https?:)?//", text), path.name
        assert not re.search(r"<link[^>]*href=\"(https?:)?//", text), path.name
        for image in re.findall(r"<img[^>]*src=\"([^\"]+)\"", text):
            assert (path.parent / image).exists(), f"{path.name}: {image}"
    # Equations are typeset by the MathJax copied into the site, so they render offline too.
    correlated = html[out / "guide" / "correlated-noise.html"]
    assert 'class="math' in correlated and 'src="../_static/mathjax/tex-chtml.js"' in correlated
    assert (out / "_static" / "mathjax" / "tex-chtml.js").exists()
    # Every public name has an API page, and the command-line reference has every command.
    for module, name in _public_names():
        page = out / "reference" / "generated" / f"{_documented_as(module, name)}.html"
        assert page.exists(), f"{module}.{name}: no API page"
    cli = html[out / "reference" / "cli.html"]
    from gpnoise.apps.cli.parser import build_parser

    commands = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction").choices
    assert all(f"usage: gpnoise {command}" in cli for command in commands)


PUBLIC_MODULES = ("gpnoise", "gpnoise.kernels", "gpnoise.diagnostics", "gpnoise.simulate", "gpnoise.data",
                  "gpnoise.interop", "gpnoise.errors", "gpnoise.filters", "gpnoise.fit", "gpnoise.families",
                  "gpnoise.statespace")  # fmt: skip


def _public_names() -> list[tuple[str, str]]:
    """(module, name) for every public name: the ``__all__`` of gpnoise and of each public module it exports, and
    of each public subpackage; modules themselves excluded (their names are listed, not documented as objects)."""
    import importlib
    import types

    names = []
    for module in PUBLIC_MODULES:
        loaded = importlib.import_module(module)
        names += [(module, name) for name in loaded.__all__ if not isinstance(getattr(loaded, name), types.ModuleType)]
    return names


def _documented_as(module: str, name: str) -> str:
    """The page name of ``module.name`` in docs/reference/api.md: its own, or the first section's that has the same
    object (the page's "Also here" lines say which)."""
    import importlib

    api = (DOCS / "reference" / "api.md").read_text()
    own = re.findall(r"\.\. currentmodule:: (\S+)\n\n\.\. autosummary::\n(?:   :.*\n)*\n((?:   \S+\n)+)", api)
    listed = {(current, entry.strip()) for current, entries in own for entry in entries.splitlines()}
    if (module, name) in listed:
        return f"{module}.{name}"
    obj = getattr(importlib.import_module(module), name)
    for current, entry in sorted(listed):
        if getattr(importlib.import_module(current), entry) is obj:
            assert f"`{module}.{name}` (= {{py:obj}}`{current}.{entry}`)" in api, f"{module}.{name}: not said"
            return f"{current}.{entry}"
    raise AssertionError(f"{module}.{name} is in no section of docs/reference/api.md")


def test_every_public_name_is_in_the_api_reference_once():
    pages = [_documented_as(module, name) for module, name in _public_names()]
    api = (DOCS / "reference" / "api.md").read_text()
    assert sum(f"   {page.rsplit('.', 1)[1]}\n" in api for page in set(pages)) == len(set(pages))


#: Public functions and classes whose docstrings may lack an Example: none (a new public name needs one).
WITHOUT_EXAMPLES: set[str] = set()


def _public_objects() -> dict[str, object]:
    """Each public object once, by the page name the API reference gives it."""
    import importlib

    objects = {}
    for module, name in _public_names():
        page = _documented_as(module, name)
        current, entry = page.rsplit(".", 1)
        objects[page] = getattr(importlib.import_module(current), entry)
    return objects


def _has_example(obj: object) -> bool:
    return isinstance(obj, type | type(len) | type(_has_example)) and ">>> " in (obj.__doc__ or "")


@pytest.mark.slow
def test_every_public_function_and_class_has_an_example_and_it_runs():
    import doctest
    import inspect

    objects = {page: obj for page, obj in _public_objects().items() if inspect.isclass(obj) or callable(obj)}
    lacking = {page for page, obj in objects.items() if not _has_example(obj)}
    assert lacking == WITHOUT_EXAMPLES, (sorted(lacking - WITHOUT_EXAMPLES), sorted(WITHOUT_EXAMPLES - lacking))
    finder = doctest.DocTestFinder(recurse=False)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for page, obj in sorted(objects.items()):
        for test in finder.find(obj, page, globs={}):
            runner.run(test)
    results = runner.summarize(verbose=False)
    assert results.failed == 0 and results.attempted > 0


NOTEBOOK_NAMES = ("01_correlated_noise_and_kernels", "02_the_papers_filter", "03_bayesian_noise_models",
                  "04_slam_case_study")  # fmt: skip
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"


@pytest.mark.slow  # the site's build (and, on a cold jupyter-cache, the notebooks' execution)
@pytest.mark.parametrize("name", NOTEBOOK_NAMES)
def test_notebook_executed_at_the_build_without_warnings_and_its_figures_are_on_its_page(site, name):
    import nbformat
    from jupyter_cache import get_cache

    from gpnoise.apps.notebooks import warnings_in

    # The executed copy the build used: jupyter-cache's record for the notebook's current code.
    stored = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    _, executed = get_cache(str(DOCS / "_build" / ".jupyter_cache")).merge_match_into_notebook(stored)
    outputs = [o for c in executed.cells if c.cell_type == "code" for o in c.outputs]
    assert outputs and not any(o.output_type == "error" for o in outputs)
    assert warnings_in(executed) == []  # (a cell writing to stderr also fails the build: nb_output_stderr = "warn")
    figures = sum("image/png" in o.get("data", {}) for o in outputs)
    page = (site / "teaching" / f"{name}.html").read_text()
    images = re.findall(r"<img[^>]*src=\"([^\"]+)\"", page)
    assert figures >= 2 and len(images) >= figures  # every figure is on the page (and exists: the test above)
    assert 'class="math' in page  # the notebook's equations are typeset like the guide's
    if name.startswith("01"):  # the widget cell ran headless, and explore() drew without a browser
        assert any(WIDGET_VIEW in o.get("data", {}) for o in outputs)
    if name.startswith("04"):  # the real-data notebook ran on the embedded data
        assert any("associated poses" in o.get("text", "") for o in outputs)
