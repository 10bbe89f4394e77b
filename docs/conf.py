"""Sphinx configuration: the guide's Markdown pages (MyST) and the teaching notebooks (myst-nb, executed at
build), built offline with warnings as errors."""

import os
import sys
from pathlib import Path

from gpnoise.apps.notebooks import INLINE_BACKEND

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE / "_ext"))  # the site's own extensions

project = "gpnoise"
author = "the gpnoise developers"
copyright = "2026, the gpnoise developers"  # noqa: A001 (the name Sphinx reads)
extensions = ["myst_nb", "sphinx.ext.autodoc", "sphinx.ext.autosummary", "sphinx.ext.napoleon",
              "sphinx.ext.mathjax", "sphinx-mathjax-offline", "cli_reference"]  # fmt: skip
autosummary_generate = True  # a page per public name, from reference/api.md's lists, into reference/generated/
autodoc_default_options = {"members": False}
autodoc_typehints = "none"  # the numpydoc Parameters sections give types with shapes and units
napoleon_google_docstring = False  # numpydoc sections, rendered by Sphinx's own Napoleon (no extra dependency)
napoleon_use_rtype = False
myst_enable_extensions = ["dollarmath", "amsmath"]  # $...$ and $$...$$, typeset by a local MathJax
myst_heading_anchors = 3  # "page.md#a-heading" links resolve to the heading's anchor
exclude_patterns = ["_build", "_ext", "teaching/README.md"]

# The teaching notebooks (docs/teaching links to gpnoise/apps/teaching, where the wheel ships them) are stored
# without outputs and executed here, once: jupyter-cache keeps each executed copy under docs/_build/.jupyter_cache,
# keyed by its code, so the test suite's own build of the site reuses the CI build's run instead of running them
# again. They run on the quick settings (fewer seeds and draws; the notebooks page says so). A cell that raises
# fails the build, and so does a cell that writes to stderr (a warning), since warnings are errors here.
nb_execution_mode = "cache"
nb_execution_cache_path = str(HERE / "_build" / ".jupyter_cache")
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_output_stderr = "warn"
nb_merge_streams = True
nb_ipywidgets_js: dict = {}  # no require.js or widget manager from a CDN: notebook 01's sliders show as static text
os.environ["GPNOISE_NOTEBOOK_QUICK"] = "1"  # the kernels inherit the build's environment
os.environ.pop("GPNOISE_DATA", None)  # notebook 04 on the embedded fr1_xyz, which its page describes
os.environ["MPLBACKEND"] = INLINE_BACKEND  # as `gpnoise notebooks` runs them
html_theme = "alabaster"
html_static_path: list[str] = []
html_theme_options = {"show_powered_by": False}
html_show_sphinx = False


def _constant_doc(app, what, name, obj, options, lines) -> None:
    """A constant re-exported by a package (gpnoise.METHODS, gpnoise.families.BASES) has its ``#:`` comment in
    the module that defines it, which autodoc does not search: find it there, instead of the docstring of
    ``tuple`` or ``dict``."""
    import importlib
    import pkgutil

    from sphinx.pycode import ModuleAnalyzer

    if what != "data" or not isinstance(obj, (tuple, dict)) or lines != (type(obj).__doc__ or "").splitlines():
        return
    import gpnoise

    attr = name.rsplit(".", 1)[1]
    for info in pkgutil.walk_packages(gpnoise.__path__, "gpnoise."):
        if ".apps" in info.name:
            continue
        module = importlib.import_module(info.name)
        if getattr(module, attr, None) is obj and vars(module).get(attr) is obj:
            found = ModuleAnalyzer.for_module(info.name).find_attr_docs().get(("", attr))
            if found:
                lines[:] = list(found)
                return


def setup(app):
    app.connect("autodoc-process-docstring", _constant_doc)
